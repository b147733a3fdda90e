use super::dispatch;
use crate::error::Result;
use crate::gpu::graph::{flat_groups, Bind};
use crate::gpu::{Graph, TensorId};
use crate::ops::{sampler_params, Noise};

pub(crate) const WG: u32 = 256;

/// `shaders/sampler.wgsl::scheduler_step`.
pub fn scheduler_step(
    g: &mut Graph,
    x: &TensorId,
    model: &TensorId,
    model_offset: usize,
    noise: Noise<'_, TensorId>,
    coefficients: &TensorId,
    step: usize,
) -> Result<TensorId> {
    let len = |t: &TensorId| g.shape_of(*t).iter().product::<usize>();
    let noise_len = match noise { Noise::Buffer { tensor, offset } => Some((len(tensor), offset)), _ => None };
    let mut p = sampler_params(g.shape_of(*x), len(model), model_offset, noise_len, g.shape_of(*coefficients), step)?;
    let (source, noise_bind) = match noise {
        Noise::None => (0.0, Bind::Unused),
        Noise::Buffer { tensor, .. } => (1.0, Bind::Tensor(*tensor)),
        Noise::Seeded { seed, stream } => {
            p.seed = seed;
            p.noise_stream = stream;
            (2.0, Bind::Unused)
        }
    };
    let out = g.activation("scheduler_step", &g.shape_of(*x).to_vec());
    dispatch(
        g, "sampler", "scheduler_step", &[("WG", WG as f64), ("NOISE_SOURCE", source)], &p,
        &[(1, Bind::Tensor(*x)), (2, Bind::Tensor(*model)), (3, noise_bind), (4, Bind::Tensor(*coefficients)), (5, Bind::Tensor(out))],
        flat_groups(p.n as usize, WG),
    );
    Ok(out)
}
