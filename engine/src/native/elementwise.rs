//! Native versions of the memory-bound ops that dominate once the GEMMs are fast: the same
//! results as the mirrors (`crate::cpu::elementwise`, `resample`), written as contiguous
//! loops over rows and planes in parallel, with the vectorisable activations of [`math`].

use rayon::prelude::*;

use super::math::{activate_slice, geglu_row};
use crate::ops::{Activation, BinaryOp, ElementwiseParams, ResampleParams};

/// Elements per parallel chunk of the flat loops (big enough to amortise a task).
const CHUNK: usize = 16 * 1024;

pub fn unary(p: &ElementwiseParams, act: Activation, a: &[f32], y: &mut [f32]) {
    let n = p.n as usize;
    y[..n]
        .par_chunks_mut(CHUNK)
        .zip(a[..n].par_chunks(CHUNK))
        .for_each(|(y, a)| {
            y.copy_from_slice(a);
            activate_slice(y, act);
        });
}

pub fn binary(p: &ElementwiseParams, op: BinaryOp, a: &[f32], b: &[f32], y: &mut [f32]) {
    let (n, bl) = (p.n as usize, p.b_len as usize);
    let rows = CHUNK.div_ceil(bl).max(1) * bl;
    y[..n]
        .par_chunks_mut(rows)
        .zip(a[..n].par_chunks(rows))
        .for_each(|(y, a)| {
            for (y, a) in y.chunks_mut(bl).zip(a.chunks(bl)) {
                let b = &b[..a.len()];
                match op {
                    BinaryOp::Add => y
                        .iter_mut()
                        .zip(a.iter().zip(b))
                        .for_each(|(y, (a, b))| *y = a + b),
                    BinaryOp::Mul => y
                        .iter_mut()
                        .zip(a.iter().zip(b))
                        .for_each(|(y, (a, b))| *y = a * b),
                }
            }
        });
}

/// `a[.., :F] * gelu(a[.., F:])` row by row.
pub fn geglu(p: &ElementwiseParams, a: &[f32], y: &mut [f32]) {
    let width = p.width as usize;
    y[..p.n as usize]
        .par_chunks_mut(width)
        .zip(a.par_chunks(2 * width))
        .with_min_len(16)
        .for_each(|(y, a)| {
            let (value, gate) = a.split_at(width);
            geglu_row(y, value, gate);
        });
}

/// Channel concat as one copy per (sample, channel) plane.
pub fn concat_channels(p: &ElementwiseParams, a: &[f32], b: &[f32], y: &mut [f32]) {
    let (ca, cb, hw) = (p.channels_a as usize, p.channels_b as usize, p.hw as usize);
    y[..p.n as usize]
        .par_chunks_mut((ca + cb) * hw)
        .enumerate()
        .for_each(|(s, y)| {
            let (ya, yb) = y.split_at_mut(ca * hw);
            ya.copy_from_slice(&a[s * ca * hw..(s + 1) * ca * hw]);
            yb.copy_from_slice(&b[s * cb * hw..(s + 1) * cb * hw]);
        });
}

/// `x * (1 + gamma) + beta` per (sample, channel) plane.
pub fn film(p: &ElementwiseParams, a: &[f32], film: &[f32], y: &mut [f32]) {
    let (c_n, hw) = (p.channels_a as usize, p.hw as usize);
    y[..p.n as usize]
        .par_chunks_mut(hw)
        .zip(a.par_chunks(hw))
        .enumerate()
        .for_each(|(plane, (y, a))| {
            let (s, c) = (plane / c_n, plane % c_n);
            let (gamma, beta) = (film[s * 2 * c_n + c], film[s * 2 * c_n + c_n + c]);
            y.iter_mut()
                .zip(a)
                .for_each(|(y, a)| *y = a * (1.0 + gamma) + beta);
        });
}

/// PyTorch `nearest`, plane by plane, with the mirror's source-index formula.
pub fn resize_nearest(p: &ResampleParams, x: &[f32], y: &mut [f32]) {
    let u = |v: u32| v as usize;
    let (ih, iw, oh, ow) = (u(p.in_h), u(p.in_w), u(p.out_h), u(p.out_w));
    let (sy_scale, sx_scale) = (
        p.in_h as f32 / p.out_h as f32,
        p.in_w as f32 / p.out_w as f32,
    );
    if oh == 2 * ih && ow == 2 * iw {
        // The UNet's upsampling: the index rule above is exactly oy / 2, ox / 2 here (the
        // scale is 1/2, exact in f32), so rows of pairs are copied, without the per-element
        // index arithmetic.
        y[..u(p.planes) * oh * ow]
            .par_chunks_mut(oh * ow)
            .zip(x.par_chunks(ih * iw))
            .for_each(|(y, x)| {
                for (rows, src) in y.chunks_exact_mut(2 * ow).zip(x.chunks_exact(iw)) {
                    let (top, bottom) = rows.split_at_mut(ow);
                    for (pair, v) in top.chunks_exact_mut(2).zip(src) {
                        pair[0] = *v;
                        pair[1] = *v;
                    }
                    bottom.copy_from_slice(top);
                }
            });
        return;
    }
    y[..u(p.planes) * oh * ow]
        .par_chunks_mut(oh * ow)
        .zip(x.par_chunks(ih * iw))
        .for_each(|(y, x)| {
            for (oy, row) in y.chunks_exact_mut(ow).enumerate() {
                // `as usize` truncates, which is the mirror's floor for these non-negative values
                // (and, unlike `floor` on a baseline x86 target, no library call per element).
                let sy = ((oy as f32 * sy_scale) as usize).min(ih - 1);
                let src = &x[sy * iw..(sy + 1) * iw];
                for (ox, v) in row.iter_mut().enumerate() {
                    *v = src[((ox as f32 * sx_scale) as usize).min(iw - 1)];
                }
            }
        });
}
