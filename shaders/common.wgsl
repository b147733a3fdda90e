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
        case ACT_GELU: { return gelu_erf(x); }
        case ACT_SILU: { return silu(x); }
        case ACT_SIGMOID: { return sigmoid(x); }
        case ACT_NONE, default: { return x; }
    }
}

// PCG hash (O'Neill; the "pcg3d"-style 32-bit output permutation used by Jarzynski & Olano)
// for counter-based random numbers: the same key gives the same number on CPU and GPU.
fn pcg_hash(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

// The GEMM kernels' register block (matmul.wgsl, conv2d.wgsl): up to 8 x 8 accumulators as
// named vec4 members, rows x (4 or 8) of them used. An array of accumulators indexed in
// loops stayed in memory on lavapipe (half the speed, measured); named members are
// registers. Each accumulator sums over k in order, whatever the block shape.
struct GemmBlock {
    r0a: vec4<f32>, r0b: vec4<f32>,
    r1a: vec4<f32>, r1b: vec4<f32>,
    r2a: vec4<f32>, r2b: vec4<f32>,
    r3a: vec4<f32>, r3b: vec4<f32>,
    r4a: vec4<f32>, r4b: vec4<f32>,
    r5a: vec4<f32>, r5b: vec4<f32>,
    r6a: vec4<f32>, r6b: vec4<f32>,
    r7a: vec4<f32>, r7b: vec4<f32>,
}

// One k step: acc[i][j] = fma(a_i, b_j, acc[i][j]) for i < rows and j < 4 (b0), or < 8 with
// wide (b1). `rows` and `wide` are the callers' override constants: the branches fold away.
fn gemm_block_step(acc: ptr<function, GemmBlock>, rows: u32, wide: bool,
                   a0: f32, a1: f32, a2: f32, a3: f32, a4: f32, a5: f32, a6: f32, a7: f32,
                   b0: vec4<f32>, b1: vec4<f32>) {
    (*acc).r0a = fma(vec4<f32>(a0), b0, (*acc).r0a);
    if (wide) { (*acc).r0b = fma(vec4<f32>(a0), b1, (*acc).r0b); }
    if (rows > 1u) {
        (*acc).r1a = fma(vec4<f32>(a1), b0, (*acc).r1a);
        if (wide) { (*acc).r1b = fma(vec4<f32>(a1), b1, (*acc).r1b); }
    }
    if (rows > 2u) {
        (*acc).r2a = fma(vec4<f32>(a2), b0, (*acc).r2a);
        if (wide) { (*acc).r2b = fma(vec4<f32>(a2), b1, (*acc).r2b); }
    }
    if (rows > 3u) {
        (*acc).r3a = fma(vec4<f32>(a3), b0, (*acc).r3a);
        if (wide) { (*acc).r3b = fma(vec4<f32>(a3), b1, (*acc).r3b); }
    }
    if (rows > 4u) {
        (*acc).r4a = fma(vec4<f32>(a4), b0, (*acc).r4a);
        if (wide) { (*acc).r4b = fma(vec4<f32>(a4), b1, (*acc).r4b); }
    }
    if (rows > 5u) {
        (*acc).r5a = fma(vec4<f32>(a5), b0, (*acc).r5a);
        if (wide) { (*acc).r5b = fma(vec4<f32>(a5), b1, (*acc).r5b); }
    }
    if (rows > 6u) {
        (*acc).r6a = fma(vec4<f32>(a6), b0, (*acc).r6a);
        if (wide) { (*acc).r6b = fma(vec4<f32>(a6), b1, (*acc).r6b); }
    }
    if (rows > 7u) {
        (*acc).r7a = fma(vec4<f32>(a7), b0, (*acc).r7a);
        if (wide) { (*acc).r7b = fma(vec4<f32>(a7), b1, (*acc).r7b); }
    }
}

// Accumulator (i, j) of the block.
fn gemm_block_value(acc: ptr<function, GemmBlock>, i: u32, j: u32) -> f32 {
    var lo = (*acc).r0a;
    var hi = (*acc).r0b;
    switch i {
        case 1u: { lo = (*acc).r1a; hi = (*acc).r1b; }
        case 2u: { lo = (*acc).r2a; hi = (*acc).r2b; }
        case 3u: { lo = (*acc).r3a; hi = (*acc).r3b; }
        case 4u: { lo = (*acc).r4a; hi = (*acc).r4b; }
        case 5u: { lo = (*acc).r5a; hi = (*acc).r5b; }
        case 6u: { lo = (*acc).r6a; hi = (*acc).r6b; }
        case 7u: { lo = (*acc).r7a; hi = (*acc).r7b; }
        default: {}
    }
    if (j < 4u) { return lo[j]; }
    return hi[j - 4u];
}
