use super::common::{activate, gelu_erf};
use crate::ops::{Activation, BinaryOp, ElementwiseParams};

/// CPU mirror of `shaders/elementwise.wgsl::unary`.
pub fn unary(p: &ElementwiseParams, act: Activation, a: &[f32], y: &mut [f32]) {
    for i in 0..p.n as usize {
        y[i] = activate(a[i], act);
    }
}

/// CPU mirror of `shaders/elementwise.wgsl::binary`.
pub fn binary(p: &ElementwiseParams, op: BinaryOp, a: &[f32], b: &[f32], y: &mut [f32]) {
    for i in 0..p.n as usize {
        let rhs = b[i % p.b_len as usize];
        y[i] = match op {
            BinaryOp::Mul => a[i] * rhs,
            BinaryOp::Add => a[i] + rhs,
        };
    }
}

/// CPU mirror of `shaders/elementwise.wgsl::geglu`.
pub fn geglu(p: &ElementwiseParams, a: &[f32], y: &mut [f32]) {
    let width = p.width as usize;
    for i in 0..p.n as usize {
        let (row, col) = (i / width, i % width);
        let base = row * 2 * width;
        y[i] = a[base + col] * gelu_erf(a[base + width + col]);
    }
}

/// CPU mirror of `shaders/elementwise.wgsl::concat_channels`.
pub fn concat_channels(p: &ElementwiseParams, a: &[f32], b: &[f32], y: &mut [f32]) {
    let (ca, cb, hw) = (p.channels_a as usize, p.channels_b as usize, p.hw as usize);
    let channels = ca + cb;
    for i in 0..p.n as usize {
        let s = i / (channels * hw);
        let c = (i / hw) % channels;
        let px = i % hw;
        y[i] = if c < ca {
            a[(s * ca + c) * hw + px]
        } else {
            b[(s * cb + (c - ca)) * hw + px]
        };
    }
}

/// CPU mirror of `shaders/elementwise.wgsl::film`.
pub fn film(p: &ElementwiseParams, a: &[f32], film: &[f32], y: &mut [f32]) {
    let (c_n, hw) = (p.channels_a as usize, p.hw as usize);
    for i in 0..p.n as usize {
        let c = (i / hw) % c_n;
        let s = i / (hw * c_n);
        let f = s * 2 * c_n + c;
        y[i] = a[i] * (1.0 + film[f]) + film[f + c_n];
    }
}

/// CPU mirror of `shaders/elementwise.wgsl::transpose`.
pub fn transpose(p: &ElementwiseParams, a: &[f32], y: &mut [f32]) {
    let (rows, width) = (p.rows as usize, p.width as usize);
    for i in 0..p.n as usize {
        let r = i % rows;
        let c = (i / rows) % width;
        let s = i / (rows * width);
        y[i] = a[(s * rows + r) * width + c];
    }
}
