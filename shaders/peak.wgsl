// Device limits, so that every kernel's throughput reads as a fraction of what this adapter
// reaches (benchmarks only; the networks never dispatch these):
// - fma_peak: each thread runs `iterations` rounds of 8 independent vec4 FMA chains,
//   v = fma(v, a, b), i.e. 8 * 4 lanes * 2 FLOPs = 64 FLOPs per round, and writes the sum
//   of its chains (nothing is dead code; a and b come from memory, so nothing folds);
// - copy_peak: y[i] = x[i] over vec4 elements, one thread each (2 * 16 bytes per thread).

struct PeakParams {
    n: u32, iterations: u32, x_len: u32, _pad: u32,
}

override WG: u32 = 256u;

@group(0) @binding(0) var<uniform> p: PeakParams;
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> y: array<vec4<f32>>;

fn flat_index(gid: vec3<u32>) -> u32 { return gid.x + gid.y * 65535u * WG; }

@compute @workgroup_size(WG)
fn fma_peak(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = flat_index(gid);
    if (i >= p.n) { return; }
    let a = x[0];
    let b = x[1];
    let s = x[2 + i % (p.x_len - 2u)];
    var v0 = s;
    var v1 = s + vec4<f32>(1.0);
    var v2 = s + vec4<f32>(2.0);
    var v3 = s + vec4<f32>(3.0);
    var v4 = s - vec4<f32>(1.0);
    var v5 = s - vec4<f32>(2.0);
    var v6 = s - vec4<f32>(3.0);
    var v7 = s * vec4<f32>(0.5);
    for (var r = 0u; r < p.iterations; r = r + 1u) {
        v0 = fma(v0, a, b);
        v1 = fma(v1, a, b);
        v2 = fma(v2, a, b);
        v3 = fma(v3, a, b);
        v4 = fma(v4, a, b);
        v5 = fma(v5, a, b);
        v6 = fma(v6, a, b);
        v7 = fma(v7, a, b);
    }
    y[i] = ((v0 + v1) + (v2 + v3)) + ((v4 + v5) + (v6 + v7));
}

@compute @workgroup_size(WG)
fn copy_peak(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = flat_index(gid);
    if (i >= p.n) { return; }
    y[i] = x[i];
}
