// Normalisations: LayerNorm over the last dim, GroupNorm over NCHW with an optional fused
// FiLM modulation y * (1 + gamma) + beta per (sample, channel) and an optional SiLU.
// One workgroup per row (LayerNorm) or per (sample, group) (GroupNorm); two passes
// (mean, then variance of the centred values) as PyTorch does, for accuracy.

override WG: u32 = 256u;
override HAS_FILM: bool = false;
override FUSE_SILU: bool = false;

// LayerNorm reads rows = batch, dim = channels; GroupNorm reads them all.
struct NormParams {
    batch: u32, channels: u32, hw: u32, groups: u32,
    eps: f32, film_stride: u32, film_beta_offset: u32, _pad: u32,
}

@group(0) @binding(0) var<uniform> p: NormParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> weight: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read> film: array<f32>;
@group(0) @binding(5) var<storage, read_write> y: array<f32>;

var<workgroup> red: array<f32, WG>;

fn workgroup_sum(v: f32, lid: u32) -> f32 {
    red[lid] = v;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s >>= 1u) {
        if (lid < s) { red[lid] += red[lid + s]; }
        workgroupBarrier();
    }
    let total = red[0];
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(WG)
fn layer_norm(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let row = wg.x + wg.y * 65535u;
    if (row >= p.batch) { return; } // uniform per workgroup
    let base = row * p.channels;
    var s = 0.0;
    for (var i = lid; i < p.channels; i += WG) { s += x[base + i]; }
    let mean = workgroup_sum(s, lid) / f32(p.channels);
    var q = 0.0;
    for (var i = lid; i < p.channels; i += WG) { let d = x[base + i] - mean; q += d * d; }
    let variance = workgroup_sum(q, lid) / f32(p.channels);
    let inv = 1.0 / sqrt(variance + p.eps);
    for (var i = lid; i < p.channels; i += WG) {
        y[base + i] = (x[base + i] - mean) * inv * weight[i] + bias[i];
    }
}

@compute @workgroup_size(WG)
fn group_norm(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let g = wg.x;
    let b = wg.y;
    let cpg = p.channels / p.groups;
    let count = cpg * p.hw;
    let base = (b * p.channels + g * cpg) * p.hw;
    var s = 0.0;
    for (var i = lid; i < count; i += WG) { s += x[base + i]; }
    let mean = workgroup_sum(s, lid) / f32(count);
    var q = 0.0;
    for (var i = lid; i < count; i += WG) { let d = x[base + i] - mean; q += d * d; }
    let variance = workgroup_sum(q, lid) / f32(count);
    let inv = 1.0 / sqrt(variance + p.eps);
    for (var i = lid; i < count; i += WG) {
        let c = g * cpg + i / p.hw;
        var v = (x[base + i] - mean) * inv * weight[c] + bias[c];
        if (HAS_FILM) {
            let f = b * p.film_stride + c;
            v = v * (1.0 + film[f]) + film[f + p.film_beta_offset];
        }
        if (FUSE_SILU) { v = silu(v); }
        y[base + i] = v;
    }
}
