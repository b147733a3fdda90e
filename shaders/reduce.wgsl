// Reductions over 2-D maps, one workgroup per map:
// softmax_centroid: probs = softmax(map / temperature) over all H*W cells, and the
// probability-weighted centroid (x, y) in cell units (cell centres at integer coordinates).

struct ReduceParams { maps: u32, height: u32, width: u32, inv_temperature: f32 }

override WG: u32 = 256u;

@group(0) @binding(0) var<uniform> p: ReduceParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> probs: array<f32>;
@group(0) @binding(3) var<storage, read_write> centroid: array<f32>;

var<workgroup> red: array<f32, WG>;

fn workgroup_reduce(v: f32, lid: u32, take_max: bool) -> f32 {
    red[lid] = v;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s >>= 1u) {
        if (lid < s) {
            if (take_max) { red[lid] = max(red[lid], red[lid + s]); } else { red[lid] += red[lid + s]; }
        }
        workgroupBarrier();
    }
    let total = red[0];
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(WG)
fn softmax_centroid(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let m = wg.x;
    let n = p.height * p.width;
    let base = m * n;
    var mx = -3.0e38;
    for (var i = lid; i < n; i += WG) { mx = max(mx, x[base + i] * p.inv_temperature); }
    let global_max = workgroup_reduce(mx, lid, true);
    var s = 0.0;
    for (var i = lid; i < n; i += WG) { s += exp(x[base + i] * p.inv_temperature - global_max); }
    let inv_sum = 1.0 / workgroup_reduce(s, lid, false);
    var cx = 0.0;
    var cy = 0.0;
    for (var i = lid; i < n; i += WG) {
        let w = exp(x[base + i] * p.inv_temperature - global_max) * inv_sum;
        probs[base + i] = w;
        cx += w * f32(i % p.width);
        cy += w * f32(i / p.width);
    }
    let total_x = workgroup_reduce(cx, lid, false);
    let total_y = workgroup_reduce(cy, lid, false);
    if (lid == 0u) {
        centroid[2u * m] = total_x;
        centroid[2u * m + 1u] = total_y;
    }
}
