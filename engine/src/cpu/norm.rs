use super::common::{silu, workgroup_tree_sum};
use crate::kernels::norm::WG;
use crate::ops::NormParams;

/// Mean and variance over `values`, reduced lane by lane as the kernel's workgroup does.
fn mean_var(values: impl Fn(usize) -> f32, count: usize) -> (f32, f32) {
    let wg = WG as usize;
    let mut lanes = vec![0.0f32; wg];
    for (lane, s) in lanes.iter_mut().enumerate() {
        let mut i = lane;
        while i < count {
            *s += values(i);
            i += wg;
        }
    }
    let mean = workgroup_tree_sum(&mut lanes) / count as f32;
    for (lane, s) in lanes.iter_mut().enumerate() {
        *s = 0.0;
        let mut i = lane;
        while i < count {
            let d = values(i) - mean;
            *s += d * d;
            i += wg;
        }
    }
    (mean, workgroup_tree_sum(&mut lanes) / count as f32)
}

/// CPU mirror of `shaders/norm.wgsl::layer_norm`.
pub fn layer_norm(p: &NormParams, x: &[f32], weight: &[f32], bias: &[f32], y: &mut [f32]) {
    let d = p.channels as usize;
    for row in 0..p.batch as usize {
        let base = row * d;
        let (mean, variance) = mean_var(|i| x[base + i], d);
        let inv = 1.0 / (variance + p.eps).sqrt();
        for i in 0..d {
            y[base + i] = (x[base + i] - mean) * inv * weight[i] + bias[i];
        }
    }
}

/// CPU mirror of `shaders/norm.wgsl::group_norm`.
pub fn group_norm(
    p: &NormParams,
    x: &[f32],
    weight: &[f32],
    bias: &[f32],
    film: Option<&[f32]>,
    fuse_silu: bool,
    y: &mut [f32],
) {
    let (channels, hw, groups) = (p.channels as usize, p.hw as usize, p.groups as usize);
    let cpg = channels / groups;
    let count = cpg * hw;
    for b in 0..p.batch as usize {
        for g in 0..groups {
            let base = (b * channels + g * cpg) * hw;
            let (mean, variance) = mean_var(|i| x[base + i], count);
            let inv = 1.0 / (variance + p.eps).sqrt();
            for i in 0..count {
                let c = g * cpg + i / hw;
                let mut v = (x[base + i] - mean) * inv * weight[c] + bias[c];
                if let Some(film) = film {
                    let f = b * p.film_stride as usize + c;
                    v = v * (1.0 + film[f]) + film[f + p.film_beta_offset as usize];
                }
                if fuse_silu {
                    v = silu(v);
                }
                y[base + i] = v;
            }
        }
    }
}
