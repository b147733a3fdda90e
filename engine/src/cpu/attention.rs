use crate::ops::AttentionParams;

/// Same tiling constants as `shaders/attention.wgsl`.
const KV_TILE_FLOATS: usize = 2048;
const MAX_TILE_KEYS: usize = 64;

/// CPU mirror of `shaders/attention.wgsl::attention`: online softmax over key tiles.
pub fn attention(p: &AttentionParams, q: &[f32], k: &[f32], v: &[f32], o: &mut [f32]) {
    let dh = p.head_dim as usize;
    let tile_keys = MAX_TILE_KEYS.min(KV_TILE_FLOATS / dh);
    let u = |x: u32| x as usize;
    for b in 0..u(p.batch) {
        for head in 0..u(p.heads) {
            let k_base = u(p.k_offset) + b * u(p.k_batch_stride) + head * dh;
            let v_base = u(p.v_offset) + b * u(p.v_batch_stride) + head * dh;
            for row in 0..u(p.q_len) {
                let q_base = u(p.q_offset) + b * u(p.q_batch_stride) + row * u(p.q_row_stride) + head * dh;
                let qv: Vec<f32> = (0..dh).map(|d| q[q_base + d] * p.scale).collect();
                let mut acc = vec![0.0f32; dh];
                let mut running_max = -3.0e38f32;
                let mut running_sum = 0.0f32;
                let mut j0 = 0;
                while j0 < u(p.kv_len) {
                    let n_keys = tile_keys.min(u(p.kv_len) - j0);
                    let mut scores = [0.0f32; MAX_TILE_KEYS];
                    let mut tile_max = -3.0e38f32;
                    for j in 0..n_keys {
                        let mut s = 0.0f32;
                        for d in 0..dh {
                            s = qv[d].mul_add(k[k_base + (j0 + j) * u(p.k_row_stride) + d], s);
                        }
                        scores[j] = s;
                        tile_max = tile_max.max(s);
                    }
                    let new_max = running_max.max(tile_max);
                    let correction = (running_max - new_max).exp();
                    running_sum *= correction;
                    for a in acc.iter_mut() { *a *= correction; }
                    for j in 0..n_keys {
                        let w = (scores[j] - new_max).exp();
                        running_sum += w;
                        for d in 0..dh {
                            acc[d] = w.mul_add(v[v_base + (j0 + j) * u(p.v_row_stride) + d], acc[d]);
                        }
                    }
                    running_max = new_max;
                    j0 += tile_keys;
                }
                let o_base = u(p.o_offset) + b * u(p.o_batch_stride) + row * u(p.o_row_stride) + head * dh;
                let inv = 1.0 / running_sum;
                for d in 0..dh { o[o_base + d] = acc[d] * inv; }
            }
        }
    }
}
