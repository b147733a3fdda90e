use super::dispatch;
use crate::error::{Error, Result};
use crate::gpu::graph::{flat_groups, Bind};
use crate::gpu::{Graph, TensorId};
use crate::ops::{check_len, sampler_params, Noise, SamplerParams};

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
    let noise_len = match noise {
        Noise::Buffer { tensor, offset } => Some((len(tensor), offset)),
        _ => None,
    };
    let mut p = sampler_params(
        g.shape_of(*x),
        len(model),
        model_offset,
        noise_len,
        g.shape_of(*coefficients),
        step,
    )?;
    let (source, noise_bind, seed_bind) = match noise {
        Noise::None => (0.0, Bind::Unused, Bind::Unused),
        Noise::Buffer { tensor, .. } => (1.0, Bind::Tensor(*tensor), Bind::Unused),
        Noise::Seeded { seed, stream } => {
            check_seed(g, seed)?;
            p.noise_stream = stream;
            (2.0, Bind::Unused, Bind::Tensor(*seed))
        }
    };
    let shape = g.shape_of(*x).to_vec();
    let out = g.activation("scheduler_step", &shape);
    dispatch(
        g,
        "sampler",
        "scheduler_step",
        &[("WG", WG as f64), ("NOISE_SOURCE", source)],
        &p,
        &[
            (1, Bind::Tensor(*x)),
            (2, Bind::Tensor(*model)),
            (3, noise_bind),
            (4, Bind::Tensor(*coefficients)),
            (5, Bind::Tensor(out)),
            (6, seed_bind),
        ],
        flat_groups(p.n as usize, WG),
    );
    Ok(out)
}

fn check_seed(g: &Graph, seed: &TensorId) -> Result<()> {
    // One 32-bit word, written as u32 or as the f32 of `ops::seed_tensor_data` (same bytes).
    if g.shape_of(*seed) != [1] {
        return Err(Error::Shape {
            what: "noise seed".into(),
            expected: "[1] (one 32-bit word)".into(),
            got: format!("{:?}", g.shape_of(*seed)),
        });
    }
    Ok(())
}

/// `shaders/sampler.wgsl::sample_noise`: N(0, 1) of `shape` keyed by (seed, stream, element).
pub fn sample_noise(
    g: &mut Graph,
    shape: &[usize],
    seed: &TensorId,
    stream: u32,
) -> Result<TensorId> {
    check_seed(g, seed)?;
    let n: usize = shape.iter().product();
    check_len("noise", n)?;
    let p = SamplerParams {
        n: n as u32,
        noise_stream: stream,
        ..Default::default()
    };
    let out = g.activation("noise", shape);
    dispatch(
        g,
        "sampler",
        "sample_noise",
        &[("WG", WG as f64)],
        &p,
        &[(5, Bind::Tensor(out)), (6, Bind::Tensor(*seed))],
        flat_groups(n, WG),
    );
    Ok(out)
}
