use crate::ops::{SamplerParams, StepCoefficients};
use crate::rng::normal;

/// Noise of a CPU sampler step, mirroring the kernel's NOISE_SOURCE.
pub enum NoiseSource<'a> {
    None,
    Buffer(&'a [f32]),
    Seeded(u32),
}

/// CPU mirror of `shaders/sampler.wgsl::scheduler_step`.
pub fn scheduler_step(
    p: &SamplerParams,
    x: &[f32],
    model_out: &[f32],
    noise: NoiseSource<'_>,
    coefficients: &[StepCoefficients],
    y: &mut [f32],
) {
    let c = coefficients[p.step as usize];
    for i in 0..p.n as usize {
        let xv = x[i];
        let m = model_out[p.model_offset as usize + i];
        let mut x0 = c.x0_from_x * xv + c.x0_from_model * m;
        if c.clip > 0.0 {
            x0 = x0.clamp(-c.clip, c.clip);
        }
        let mut prev = c.c_x0 * x0 + c.c_x * xv + c.c_model * m;
        match noise {
            NoiseSource::None => {}
            NoiseSource::Buffer(n) => prev += c.sigma * n[p.noise_offset as usize + i],
            NoiseSource::Seeded(seed) => prev += c.sigma * normal(seed, p.noise_stream, i as u32),
        }
        y[i] = prev;
    }
}

/// CPU mirror of `shaders/sampler.wgsl::sample_noise`.
pub fn sample_noise(p: &SamplerParams, seed: u32, y: &mut [f32]) {
    for (i, v) in y.iter_mut().enumerate().take(p.n as usize) {
        *v = normal(seed, p.noise_stream, i as u32);
    }
}
