// Fused multi-head attention O = softmax(Q K^T * scale) V, self or cross, any lengths.
// One thread per query row of one (batch, head); keys and values stream through
// workgroup memory in tiles, with an online (running max) softmax so that no
// score matrix is ever stored. Q, K, V and O are addressed by offset and strides, so
// fused QKV projections and broadcast contexts (batch stride 0) need no copies.
// Long key sequences are split (split-KV, as in flash-decoding): workgroup z covers
// (batch, split); with one split the output is written directly, otherwise each split
// writes (running max, running sum, unnormalised accumulator) and attention_combine
// merges them. Splitting bounds the work of one invocation (lavapipe caps loop
// iterations per invocation) and adds parallelism when there are few queries.

struct AttentionParams {
    batch: u32, heads: u32, q_len: u32, kv_len: u32,
    head_dim: u32, scale: f32, keys_per_split: u32, splits: u32,
    q_offset: u32, q_row_stride: u32, q_batch_stride: u32, _pad2: u32,
    k_offset: u32, k_row_stride: u32, k_batch_stride: u32, _pad3: u32,
    v_offset: u32, v_row_stride: u32, v_batch_stride: u32, _pad4: u32,
    o_offset: u32, o_row_stride: u32, o_batch_stride: u32, _pad5: u32,
}

override WG: u32 = 64u;
// The head dimension is a pipeline constant so that the per-dimension loops have constant
// trip counts and unroll (lavapipe also caps runtime-bounded loop iterations per
// invocation, which long key sequences would otherwise exceed).
override HEAD_DIM: u32 = 64u;
const MAX_HEAD_DIM: u32 = 128u;
const KV_TILE_FLOATS: u32 = 2048u;
const MAX_TILE_KEYS: u32 = 64u;

@group(0) @binding(0) var<uniform> p: AttentionParams;
@group(0) @binding(1) var<storage, read> q: array<f32>;
@group(0) @binding(2) var<storage, read> k: array<f32>;
@group(0) @binding(3) var<storage, read> v: array<f32>;
@group(0) @binding(4) var<storage, read_write> o: array<f32>;
// Partials [batch, heads, splits, q_len, head_dim + 2]: accumulator, then max and sum.
@group(0) @binding(5) var<storage, read_write> partials: array<f32>;
@group(0) @binding(6) var<storage, read> partials_in: array<f32>;

var<workgroup> k_tile: array<f32, KV_TILE_FLOATS>;
var<workgroup> v_tile: array<f32, KV_TILE_FLOATS>;

@compute @workgroup_size(WG)
fn attention(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let head = wg.y;
    let b = wg.z / p.splits;
    let split = wg.z % p.splits;
    let key_begin = split * p.keys_per_split;
    let key_end = min(p.kv_len, key_begin + p.keys_per_split);
    let row = wg.x * WG + lid;
    let valid = row < p.q_len;
    let dh = HEAD_DIM;
    let tile_keys = min(MAX_TILE_KEYS, KV_TILE_FLOATS / dh);

    var qv: array<f32, MAX_HEAD_DIM>;
    var acc: array<f32, MAX_HEAD_DIM>;
    let q_base = p.q_offset + b * p.q_batch_stride + row * p.q_row_stride + head * dh;
    for (var d = 0u; d < dh; d++) {
        acc[d] = 0.0;
        qv[d] = 0.0;
        if (valid) { qv[d] = q[q_base + d] * p.scale; }
    }
    var running_max = -3.0e38;
    var running_sum = 0.0;
    let k_base = p.k_offset + b * p.k_batch_stride + head * dh;
    let v_base = p.v_offset + b * p.v_batch_stride + head * dh;

    for (var j0 = key_begin; j0 < key_end; j0 += tile_keys) {
        let n_keys = min(tile_keys, key_end - j0);
        for (var e = lid; e < n_keys * dh; e += WG) {
            let j = e / dh;
            let d = e % dh;
            k_tile[e] = k[k_base + (j0 + j) * p.k_row_stride + d];
            v_tile[e] = v[v_base + (j0 + j) * p.v_row_stride + d];
        }
        workgroupBarrier();
        var scores: array<f32, MAX_TILE_KEYS>;
        var tile_max = -3.0e38;
        for (var j = 0u; j < n_keys; j++) {
            var s = 0.0;
            for (var d = 0u; d < dh; d++) { s = fma(qv[d], k_tile[j * dh + d], s); }
            scores[j] = s;
            tile_max = max(tile_max, s);
        }
        let new_max = max(running_max, tile_max);
        let correction = exp(running_max - new_max);
        running_sum *= correction;
        for (var d = 0u; d < dh; d++) { acc[d] *= correction; }
        for (var j = 0u; j < n_keys; j++) {
            let w = exp(scores[j] - new_max);
            running_sum += w;
            for (var d = 0u; d < dh; d++) { acc[d] = fma(w, v_tile[j * dh + d], acc[d]); }
        }
        running_max = new_max;
        workgroupBarrier();
    }

    if (!valid) { return; }
    if (p.splits == 1u) {
        let o_base = p.o_offset + b * p.o_batch_stride + row * p.o_row_stride + head * dh;
        let inv = 1.0 / running_sum;
        for (var d = 0u; d < dh; d++) { o[o_base + d] = acc[d] * inv; }
        return;
    }
    let part = (((b * p.heads + head) * p.splits + split) * p.q_len + row) * (dh + 2u);
    for (var d = 0u; d < dh; d++) { partials[part + d] = acc[d]; }
    partials[part + dh] = running_max;
    partials[part + dh + 1u] = running_sum;
}

@compute @workgroup_size(WG)
fn attention_combine(@builtin(global_invocation_id) gid: vec3<u32>) {
    let row = gid.x;
    let head = gid.y;
    let b = gid.z;
    if (row >= p.q_len) { return; }
    let dh = HEAD_DIM;
    let stride = p.q_len * (dh + 2u);
    let first = ((b * p.heads + head) * p.splits * p.q_len + row) * (dh + 2u);
    var global_max = -3.0e38;
    for (var s = 0u; s < p.splits; s++) { global_max = max(global_max, partials_in[first + s * stride + dh]); }
    var total = 0.0;
    for (var s = 0u; s < p.splits; s++) {
        let part = first + s * stride;
        total += partials_in[part + dh + 1u] * exp(partials_in[part + dh] - global_max);
    }
    let o_base = p.o_offset + b * p.o_batch_stride + row * p.o_row_stride + head * dh;
    for (var d = 0u; d < dh; d++) {
        var v = 0.0;
        for (var s = 0u; s < p.splits; s++) {
            let part = first + s * stride;
            v += partials_in[part + d] * exp(partials_in[part + dh] - global_max);
        }
        o[o_base + d] = v / total;
    }
}
