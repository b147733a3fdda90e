// One denoising step of a DDPM / DDIM sampler, elementwise over a batch of samples.
// Every scheduler variant is the same affine form, with per-step coefficients computed on
// the host at plan build (engine/src/sampler.rs) and stored in one buffer:
//   x0   = x0_from_x * x + x0_from_model * m          (epsilon or sample prediction)
//   x0   = clamp(x0, -clip, clip)                      (when clip > 0)
//   prev = c_x0 * x0 + c_x * x + c_model * m + sigma * noise
// Noise comes from a buffer (conformance vectors) or from the counter-based PCG normal
// keyed by (seed, stream = step, element), identical to engine/src/rng.rs. The seed is
// read from a one-word buffer so that a built plan takes a new seed per run.
// sample_noise draws the initial x_T the same way.

struct StepCoefficients {
    x0_from_x: f32, x0_from_model: f32, clip: f32, c_x0: f32,
    c_x: f32, c_model: f32, sigma: f32, _pad: f32,
}

struct SamplerParams {
    n: u32, step: u32, model_offset: u32, noise_offset: u32,
    noise_stream: u32, _pad0: u32, _pad1: u32, _pad2: u32,
}

override WG: u32 = 256u;
// 0: no noise term, 1: noise from the buffer, 2: noise from the seed.
override NOISE_SOURCE: u32 = 0u;

@group(0) @binding(0) var<uniform> p: SamplerParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> model_out: array<f32>;
@group(0) @binding(3) var<storage, read> noise: array<f32>;
@group(0) @binding(4) var<storage, read> coefficients: array<StepCoefficients>;
@group(0) @binding(5) var<storage, read_write> y: array<f32>;
@group(0) @binding(6) var<storage, read> seed: array<u32>;

fn uniform01(key: u32) -> f32 {
    return (f32(pcg_hash(key) >> 8u) + 0.5) / 16777216.0;
}

fn normal(seed: u32, stream: u32, index: u32) -> f32 {
    let k = pcg_hash(seed ^ pcg_hash((stream * 0x9e3779b9u) ^ pcg_hash(index)));
    let u1 = uniform01(k);
    let u2 = uniform01(k ^ 0x5bd1e995u);
    return sqrt(-2.0 * log(u1)) * cos(6.28318530717958647 * u2);
}

@compute @workgroup_size(WG)
fn scheduler_step(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * 65535u * WG;
    if (i >= p.n) { return; }
    let c = coefficients[p.step];
    let xv = x[i];
    let m = model_out[p.model_offset + i];
    var x0 = c.x0_from_x * xv + c.x0_from_model * m;
    if (c.clip > 0.0) { x0 = clamp(x0, -c.clip, c.clip); }
    var prev = c.c_x0 * x0 + c.c_x * xv + c.c_model * m;
    if (NOISE_SOURCE == 1u) { prev += c.sigma * noise[p.noise_offset + i]; }
    if (NOISE_SOURCE == 2u) { prev += c.sigma * normal(seed[0], p.noise_stream, i); }
    y[i] = prev;
}

@compute @workgroup_size(WG)
fn sample_noise(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * 65535u * WG;
    if (i >= p.n) { return; }
    y[i] = normal(seed[0], p.noise_stream, i);
}
