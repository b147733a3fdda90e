// Helpers shared by every shader family; the engine prepends this file to each family
// before compiling it. Each function has a CPU twin in engine/src/cpu/common.rs.

// erf(x) from the Chebyshev fit of erfc in Numerical Recipes (fractional error < 1.2e-7),
// so that exact-erf GELU matches PyTorch's to float32 noise on every GPU.
fn erf_nr(x: f32) -> f32 {
    let z = abs(x);
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -1.26551223 + t * (1.00002368 + t * (0.37409196 + t * (0.09678418 + t * (-0.18628806
        + t * (0.27886807 + t * (-1.13520398 + t * (1.48851587 + t * (-0.82215223 + t * 0.17087277))))))));
    let erfc = t * exp(-z * z + poly);
    return select(erfc - 1.0, 1.0 - erfc, x >= 0.0);
}

fn gelu_erf(x: f32) -> f32 {
    return 0.5 * x * (1.0 + erf_nr(x * 0.70710678118654752));
}

fn silu(x: f32) -> f32 {
    return x / (1.0 + exp(-x));
}

fn sigmoid(x: f32) -> f32 {
    return 1.0 / (1.0 + exp(-x));
}

const ACT_NONE: u32 = 0u;
const ACT_GELU: u32 = 1u;
const ACT_SILU: u32 = 2u;
const ACT_SIGMOID: u32 = 3u;

fn activate(x: f32, act: u32) -> f32 {
    switch act {
        case 1u: { return gelu_erf(x); }
        case 2u: { return silu(x); }
        case 3u: { return sigmoid(x); }
        default: { return x; }
    }
}

// PCG hash (O'Neill; the "pcg3d"-style 32-bit output permutation used by Jarzynski & Olano)
// for counter-based random numbers: the same key gives the same number on CPU and GPU.
fn pcg_hash(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}
