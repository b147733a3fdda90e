//! Fused attention for small heads (head dimension <= [`MAX_HEAD_DIM`]), the UNet's 8- and
//! 16-dimensional ones. Through a GEMM crate such a head is two products with an inner
//! (Q K^T) or outer (P V) size of 8, which no crate packs and runs well: both spent more time
//! packing than multiplying and the head ran at a third of the crate's rate
//! (BENCHMARKS.md). Here the keys and values of one head are copied once per tile into
//! dimension-major rows, and every inner loop runs along the keys, so each vector lane holds
//! a different key whatever the head dimension: scores for [`QUERY_BLOCK`] queries at once
//! (one load of a key row feeds them all), the row softmax in place, then P V as dot
//! products along the keys.
//!
//! The arithmetic order is fixed by the shapes alone (not by the thread count or the CPU),
//! so results are identical seed for seed; against the mirror (`cpu::attention`, online
//! softmax with FMAs) they agree to rounding.

// Index loops spell out the register blocking (which accumulator takes which lane).
#![allow(clippy::needless_range_loop)]

use super::math::{exp_sum, multiversion};

/// Largest head dimension this kernel takes; wider heads go through the GEMM crate.
pub const MAX_HEAD_DIM: usize = 16;
/// Queries whose scores are computed together (each key row loaded once for all of them).
pub const QUERY_BLOCK: usize = 4;
/// Keys per register block of the score loop: `QUERY_BLOCK` x this accumulators, which
/// with the key row fills half of AVX-512's 32 registers.
const KEY_BLOCK: usize = 64;
/// Lanes of the P V dot products' partial sums.
const LANES: usize = 16;

/// Scratch floats one tile needs: the head's keys and values, dimension-major, a block's
/// queries and its scores.
pub fn scratch_floats(head_dim: usize, kv_len: usize) -> usize {
    2 * head_dim * kv_len + QUERY_BLOCK * (head_dim + kv_len)
}

/// One head's operands for a block of queries, as strided views of the op's tensors.
pub struct HeadTile {
    /// Query row r, dimension d at `q[r * q_row_stride + d]`, `rows` rows.
    pub q: *const f32,
    pub q_row_stride: usize,
    pub k: *const f32,
    pub k_row_stride: usize,
    pub v: *const f32,
    pub v_row_stride: usize,
    pub o: *mut f32,
    pub o_row_stride: usize,
    pub rows: usize,
    pub kv_len: usize,
    pub head_dim: usize,
    pub scale: f32,
}

/// `o = softmax(scale * q k^T) v` for one tile, with `scratch` of at least
/// [`scratch_floats`] floats.
///
/// # Safety
/// Each view must address `rows` (q, o) or `kv_len` (k, v) rows of `head_dim` valid floats
/// at its stride, and no other thread may touch the tile's output rows meanwhile.
pub unsafe fn attention_tile(t: &HeadTile, scratch: &mut [f32]) {
    let (dh, kv) = (t.head_dim, t.kv_len);
    let (kt, rest) = scratch.split_at_mut(dh * kv);
    let (vt, rest) = rest.split_at_mut(dh * kv);
    let (qs, rest) = rest.split_at_mut(QUERY_BLOCK * dh);
    let scores = &mut rest[..QUERY_BLOCK * kv];
    // Dimension by dimension: the writes run along the rows (key by key, a row of
    // 4 KB at 1024 keys put every write of the other order in the same cache set).
    for d in 0..dh {
        let (kt_row, vt_row) = (&mut kt[d * kv..][..kv], &mut vt[d * kv..][..kv]);
        for (j, (kt, vt)) in kt_row.iter_mut().zip(vt_row.iter_mut()).enumerate() {
            *kt = *t.k.add(j * t.k_row_stride + d);
            *vt = *t.v.add(j * t.v_row_stride + d);
        }
    }
    for r0 in (0..t.rows).step_by(QUERY_BLOCK) {
        let n = QUERY_BLOCK.min(t.rows - r0);
        // Queries past the tile's end are zero: their scores are computed and discarded.
        qs.fill(0.0);
        for r in 0..n {
            let q_row = t.q.add((r0 + r) * t.q_row_stride);
            for d in 0..dh {
                qs[r * dh + d] = *q_row.add(d);
            }
        }
        let max = block_scores(qs, kt, dh, kv, t.scale, scores);
        let mut inv_sum = [0.0f32; QUERY_BLOCK];
        for ((row, inv), max) in scores.chunks_exact_mut(kv).zip(&mut inv_sum).zip(max).take(n) {
            *inv = 1.0 / exp_sum(row, max);
        }
        let mut out = [[0.0f32; MAX_HEAD_DIM]; QUERY_BLOCK];
        block_values(scores, vt, dh, kv, &mut out);
        for r in 0..n {
            let o_row = t.o.add((r0 + r) * t.o_row_stride);
            for d in 0..dh {
                *o_row.add(d) = out[r][d] * inv_sum[r];
            }
        }
    }
}

multiversion! {
    /// `scores[r][j] = scale * sum_d qs[r][d] * kt[d][j]` for the block's queries, keys in
    /// register blocks of `KEY_BLOCK` (each key vector loaded once for all the queries);
    /// returns each query's largest score.
    pub fn block_scores(qs: &[f32], kt: &[f32], dh: usize, kv: usize, scale: f32, scores: &mut [f32]) -> [f32; QUERY_BLOCK] {
        assert!(qs.len() >= QUERY_BLOCK * dh && kt.len() >= dh * kv && scores.len() >= QUERY_BLOCK * kv);
        let full = kv / KEY_BLOCK * KEY_BLOCK;
        let mut max = [[f32::NEG_INFINITY; LANES]; QUERY_BLOCK];
        for j0 in (0..full).step_by(KEY_BLOCK) {
            let mut acc = [[[0.0f32; LANES]; KEY_BLOCK / LANES]; QUERY_BLOCK];
            for d in 0..dh {
                for c in 0..KEY_BLOCK / LANES {
                    for r in 0..QUERY_BLOCK {
                        // SAFETY: r < QUERY_BLOCK, d < dh and j0 + c * LANES + l < full <= kv:
                        // within the lengths asserted above.
                        let q = unsafe { *qs.get_unchecked(r * dh + d) };
                        for l in 0..LANES {
                            let k = unsafe { *kt.get_unchecked(d * kv + j0 + c * LANES + l) };
                            acc[r][c][l] = q.mul_add(k, acc[r][c][l]);
                        }
                    }
                }
            }
            for r in 0..QUERY_BLOCK {
                for c in 0..KEY_BLOCK / LANES {
                    let out = &mut scores[r * kv + j0 + c * LANES..][..LANES];
                    for l in 0..LANES {
                        let s = acc[r][c][l] * scale;
                        out[l] = s;
                        max[r][l] = if s > max[r][l] { s } else { max[r][l] };
                    }
                }
            }
        }
        let mut row_max = [f32::NEG_INFINITY; QUERY_BLOCK];
        for r in 0..QUERY_BLOCK {
            for j in full..kv {
                let mut a = 0.0f32;
                for d in 0..dh {
                    a = qs[r * dh + d].mul_add(kt[d * kv + j], a);
                }
                let s = a * scale;
                scores[r * kv + j] = s;
                row_max[r] = if s > row_max[r] { s } else { row_max[r] };
            }
            row_max[r] = max[r].iter().fold(row_max[r], |m, &s| if s > m { s } else { m });
        }
        row_max
    }
}

multiversion! {
    /// `out[r][d] = sum_j p[r][j] * vt[d][j]` (unnormalised softmax weights times values),
    /// over `LANES` interleaved partial sums per query and dimension, then the lanes and the
    /// tail in order. Dimensions in groups of `VALUE_DIMS` (one load of a weight vector feeds
    /// them all), the rest one at a time.
    pub fn block_values(p: &[f32], vt: &[f32], dh: usize, kv: usize, out: &mut [[f32; MAX_HEAD_DIM]; QUERY_BLOCK]) {
        let mut d = 0;
        while d + VALUE_DIMS <= dh {
            value_dims::<VALUE_DIMS>(p, vt, d, kv, out);
            d += VALUE_DIMS;
        }
        while d < dh {
            value_dims::<1>(p, vt, d, kv, out);
            d += 1;
        }
    }
}

/// Value dimensions accumulated together: `QUERY_BLOCK` x this vector accumulators.
const VALUE_DIMS: usize = 4;

/// [`block_values`] for dimensions `d0..d0 + DIMS`.
#[inline(always)]
fn value_dims<const DIMS: usize>(
    p: &[f32],
    vt: &[f32],
    d0: usize,
    kv: usize,
    out: &mut [[f32; MAX_HEAD_DIM]; QUERY_BLOCK],
) {
    assert!(p.len() >= QUERY_BLOCK * kv && vt.len() >= (d0 + DIMS) * kv);
    let full = kv / LANES * LANES;
    let mut acc = [[[0.0f32; LANES]; DIMS]; QUERY_BLOCK];
    for j0 in (0..full).step_by(LANES) {
        for i in 0..DIMS {
            for r in 0..QUERY_BLOCK {
                for l in 0..LANES {
                    // SAFETY: j0 + l < full <= kv, r < QUERY_BLOCK and d0 + i < d0 + DIMS,
                    // so both indices are within the lengths asserted above.
                    let (w, v) = unsafe {
                        (
                            *p.get_unchecked(r * kv + j0 + l),
                            *vt.get_unchecked((d0 + i) * kv + j0 + l),
                        )
                    };
                    acc[r][i][l] = w.mul_add(v, acc[r][i][l]);
                }
            }
        }
    }
    for r in 0..QUERY_BLOCK {
        for i in 0..DIMS {
            let tail = (full..kv).fold(0.0f32, |t, j| p[r * kv + j].mul_add(vt[(d0 + i) * kv + j], t));
            out[r][d0 + i] = acc[r][i].iter().sum::<f32>() + tail;
        }
    }
}
