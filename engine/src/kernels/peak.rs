//! The device-limit kernels (`shaders/peak.wgsl`): what the adapter reaches on FMAs and on a
//! plain copy, the denominators of the benchmarks' achieved / peak figures.

use super::dispatch;
use crate::error::Result;
use crate::gpu::graph::{flat_groups, Bind};
use crate::gpu::{Graph, TensorId};
use crate::ops::{copy_peak_params, fma_peak_params};

const WG: u32 = 256;

/// `shaders/peak.wgsl::fma_peak`: `threads` threads of `iterations` rounds over `x`
/// (coefficients a = x[0..4], b = x[4..8], seeds after); output [threads * 4].
pub fn fma_peak(g: &mut Graph, x: &TensorId, threads: usize, iterations: u32) -> Result<TensorId> {
    let p = fma_peak_params(threads, iterations, g.shape_of(*x).iter().product())?;
    let out = g.activation("fma_peak", &[threads * 4]);
    dispatch(
        g,
        "peak",
        "fma_peak",
        &[("WG", WG as f64)],
        &p,
        &[(1, Bind::Tensor(*x)), (3, Bind::Tensor(out))],
        flat_groups(threads, WG),
    );
    Ok(out)
}

/// `shaders/peak.wgsl::copy_peak`: a copy of `x` (its length a multiple of 4).
pub fn copy_peak(g: &mut Graph, x: &TensorId) -> Result<TensorId> {
    let shape = g.shape_of(*x).to_vec();
    let p = copy_peak_params(shape.iter().product())?;
    let out = g.activation("copy_peak", &shape);
    dispatch(
        g,
        "peak",
        "copy_peak",
        &[("WG", WG as f64)],
        &p,
        &[(1, Bind::Tensor(*x)), (3, Bind::Tensor(out))],
        flat_groups(p.n as usize, WG),
    );
    Ok(out)
}
