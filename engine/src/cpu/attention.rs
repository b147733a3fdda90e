use crate::ops::{attention_tile_keys, AttentionParams, ATTENTION_MAX_TILE_KEYS as MAX_TILE_KEYS};

/// CPU mirror of `shaders/attention.wgsl::attention` (online softmax over key tiles, per
/// split) followed, when the keys are split, by `attention_combine`.
pub fn attention(p: &AttentionParams, q: &[f32], k: &[f32], v: &[f32], o: &mut [f32]) {
    let dh = p.head_dim as usize;
    let tile_keys = attention_tile_keys(dh);
    let u = |x: u32| x as usize;
    let splits = u(p.splits);
    let mut partials = vec![
        0.0f32;
        if splits > 1 {
            u(p.batch) * u(p.heads) * splits * u(p.q_len) * (dh + 2)
        } else {
            0
        }
    ];
    for b in 0..u(p.batch) {
        for head in 0..u(p.heads) {
            for split in 0..splits {
                let key_begin = split * u(p.keys_per_split);
                let key_end = u(p.kv_len).min(key_begin + u(p.keys_per_split));
                let k_base = u(p.k_offset) + b * u(p.k_batch_stride) + head * dh;
                let v_base = u(p.v_offset) + b * u(p.v_batch_stride) + head * dh;
                for row in 0..u(p.q_len) {
                    let q_base = u(p.q_offset)
                        + b * u(p.q_batch_stride)
                        + row * u(p.q_row_stride)
                        + head * dh;
                    let qv: Vec<f32> = (0..dh).map(|d| q[q_base + d] * p.scale).collect();
                    let mut acc = vec![0.0f32; dh];
                    let mut running_max = -3.0e38f32;
                    let mut running_sum = 0.0f32;
                    let mut j0 = key_begin;
                    while j0 < key_end {
                        let n_keys = tile_keys.min(key_end - j0);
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
                        for a in acc.iter_mut() {
                            *a *= correction;
                        }
                        for j in 0..n_keys {
                            let w = (scores[j] - new_max).exp();
                            running_sum += w;
                            for d in 0..dh {
                                acc[d] =
                                    w.mul_add(v[v_base + (j0 + j) * u(p.v_row_stride) + d], acc[d]);
                            }
                        }
                        running_max = new_max;
                        j0 += tile_keys;
                    }
                    if splits == 1 {
                        let o_base = u(p.o_offset)
                            + b * u(p.o_batch_stride)
                            + row * u(p.o_row_stride)
                            + head * dh;
                        let inv = 1.0 / running_sum;
                        for d in 0..dh {
                            o[o_base + d] = acc[d] * inv;
                        }
                    } else {
                        let part = (((b * u(p.heads) + head) * splits + split) * u(p.q_len) + row)
                            * (dh + 2);
                        partials[part..part + dh].copy_from_slice(&acc);
                        partials[part + dh] = running_max;
                        partials[part + dh + 1] = running_sum;
                    }
                }
            }
        }
    }
    if splits > 1 {
        attention_combine(p, &partials, o);
    }
}

/// CPU mirror of `shaders/attention.wgsl::attention_combine`.
pub fn attention_combine(p: &AttentionParams, partials: &[f32], o: &mut [f32]) {
    let u = |x: u32| x as usize;
    let (dh, splits, q_len) = (u(p.head_dim), u(p.splits), u(p.q_len));
    let stride = q_len * (dh + 2);
    for b in 0..u(p.batch) {
        for head in 0..u(p.heads) {
            for row in 0..q_len {
                let first = ((b * u(p.heads) + head) * splits * q_len + row) * (dh + 2);
                let global_max =
                    (0..splits).fold(-3.0e38f32, |m, s| m.max(partials[first + s * stride + dh]));
                let total: f32 = (0..splits)
                    .map(|s| {
                        let part = first + s * stride;
                        partials[part + dh + 1] * (partials[part + dh] - global_max).exp()
                    })
                    .fold(0.0, |a, x| a + x);
                let o_base =
                    u(p.o_offset) + b * u(p.o_batch_stride) + row * u(p.o_row_stride) + head * dh;
                for d in 0..dh {
                    let mut v = 0.0f32;
                    for s in 0..splits {
                        let part = first + s * stride;
                        v += partials[part + d] * (partials[part + dh] - global_max).exp();
                    }
                    o[o_base + d] = v / total;
                }
            }
        }
    }
}
