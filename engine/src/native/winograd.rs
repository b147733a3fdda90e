//! 3x3 stride-1 convolutions as Winograd F(2x2, 3x3) (Lavin and Gray, "Fast Algorithms for
//! Convolutional Neural Networks", 2016): each 2x2 block of output pixels comes from a 4x4
//! input patch as Y = A^T [U . V] A with U = G g G^T (the weight, transformed once when the
//! plan is recorded) and V = B^T d B (the patch). Summed over input channels, the product
//! U . V is 16 GEMMs (out channels x in channels x tiles) through the GEMM crate: 16
//! multiply-adds per 4 outputs instead of 36, i.e. 2.25x fewer than the shifted taps.
//!
//! The transforms' coefficients are 0, +-1 and 1/2, so the result differs from the direct
//! sum (the mirror's) by rounding only (well inside the conformance tests' 1e-5 relative).
//! Work items are blocks of tile rows fixed by the shape, so the bits do not depend on the
//! thread count.

use rayon::prelude::*;

use super::gemm::{sgemm, MatMut, MatRef, SharedOut};
use super::kernels::{conv_epilogue, ConvOperands, Scratch, ScratchSize};
use super::math::multiversion;
use crate::ops::Conv2dParams;

/// Winograd components per tile (the 4x4 transformed patch).
const COMPONENTS: usize = 16;
/// Output tiles per work item, about: whole tile rows, so that a block's output rows are
/// one contiguous span per channel (the epilogue's unit).
const TILES_PER_BLOCK: usize = 128;
/// Work items a convolution is split into at least (where it has the output channels):
/// small maps at K = 1 have fewer blocks than the pool has threads, so their output
/// channels are split too. From the shape alone, so the bits do not depend on the pool.
const MIN_ITEMS: usize = 4;
/// Fewest output channels in one part of such a split.
const MIN_PART_CHANNELS: usize = 16;
/// Widest padded half row (tiles across + 1) the row transform keeps on the stack; wider
/// convolutions take the direct methods.
const MAX_HALF: usize = 256;
/// Input channels from which the transforms pay for themselves (as the shifted taps').
const MIN_CHANNELS: u32 = 8;

/// Whether a convolution runs as Winograd F(2x2, 3x3): 3x3 kernel, stride 1, padding 1
/// (the UNet's and decoder's convolutions), enough channels for the GEMMs to dominate.
pub fn applies(p: &Conv2dParams) -> bool {
    p.kernel_h == 3
        && p.kernel_w == 3
        && p.stride == 1
        && p.pad == 1
        && p.in_channels >= MIN_CHANNELS
        && p.out_channels >= MIN_CHANNELS
        && (p.out_w as usize).div_ceil(2) < MAX_HALF
}

/// U = G g G^T of every (out, in) channel pair of a [out, in, 3, 3] weight, stored
/// component-major: [16][out][in], so that component xi is an out x in row-major matrix.
pub fn transform_weight(weight: &[f32], out_channels: usize, in_channels: usize) -> Vec<f32> {
    let pairs = out_channels * in_channels;
    let mut u = vec![0.0; COMPONENTS * pairs];
    for (pair, g) in weight.chunks_exact(9).enumerate().take(pairs) {
        // t = G g (4 x 3), G = [[1, 0, 0], [1/2, 1/2, 1/2], [1/2, -1/2, 1/2], [0, 0, 1]].
        let mut t = [[0f32; 3]; 4];
        for j in 0..3 {
            let (g0, g1, g2) = (g[j], g[3 + j], g[6 + j]);
            t[0][j] = g0;
            t[1][j] = 0.5 * (g0 + g1 + g2);
            t[2][j] = 0.5 * (g0 - g1 + g2);
            t[3][j] = g2;
        }
        // U = t G^T (4 x 4).
        for (i, row) in t.iter().enumerate() {
            let (t0, t1, t2) = (row[0], row[1], row[2]);
            let values = [t0, 0.5 * (t0 + t1 + t2), 0.5 * (t0 - t1 + t2), t2];
            for (j, v) in values.into_iter().enumerate() {
                u[(i * 4 + j) * pairs + pair] = v;
            }
        }
    }
    u
}

/// Output tiles across and down, tile rows per block, and parts the output channels are
/// split into.
fn tiling(p: &Conv2dParams) -> (usize, usize, usize, usize) {
    let (tiles_h, tiles_w) = ((p.out_h as usize).div_ceil(2), (p.out_w as usize).div_ceil(2));
    let block_rows = (TILES_PER_BLOCK / tiles_w).clamp(1, tiles_h);
    let blocks = p.batch as usize * tiles_h.div_ceil(block_rows);
    let parts = MIN_ITEMS
        .div_ceil(blocks)
        .min(p.out_channels as usize / MIN_PART_CHANNELS)
        .max(1);
    (tiles_h, tiles_w, block_rows, parts)
}

/// Scratch: the zero-padded input (whole tiles of 4x4 patches) once per op, and per worker
/// a block's transformed patches V and products M.
pub fn scratch(p: &Conv2dParams) -> ScratchSize {
    let (tiles_h, tiles_w, block_rows, parts) = tiling(p);
    let tiles = block_rows * tiles_w;
    let u = |v: u32| v as usize;
    ScratchSize {
        per_thread: COMPONENTS * (u(p.in_channels) + u(p.out_channels).div_ceil(parts)) * tiles,
        shared: u(p.batch) * u(p.in_channels) * (2 * tiles_h + 2) * (2 * tiles_w + 2),
    }
}

/// Native 3x3 stride-1 pad-1 `conv2d` by Winograd F(2x2, 3x3); `o.weight` is
/// [`transform_weight`]'s output. The epilogue is the other methods' (`conv_epilogue`).
pub fn conv2d(p: &Conv2dParams, o: &ConvOperands<'_>, y: &mut [f32], scratch: &Scratch) {
    let u = |v: u32| v as usize;
    let (batch, ci_n, ih, iw, co_n) = (
        u(p.batch),
        u(p.in_channels),
        u(p.in_h),
        u(p.in_w),
        u(p.out_channels),
    );
    let (oh, ow) = (u(p.out_h), u(p.out_w));
    let (tiles_h, tiles_w, block_rows, parts) = tiling(p);
    let (hp, wp) = (2 * tiles_h + 2, 2 * tiles_w + 2);
    let blocks = tiles_h.div_ceil(block_rows);
    let part_channels = co_n.div_ceil(parts);
    let out = SharedOut::new(y);
    scratch.with_shared(batch * ci_n * hp * wp, |padded| {
        // Input row r, column c at padded row r + 1, column c + 1, each padded row stored as
        // its even columns then its odd ones (`half` each); zeros around and past the last
        // whole tile.
        let half = wp / 2;
        padded
            .par_chunks_mut(hp * wp)
            .zip(o.x.par_chunks(ih * iw))
            .for_each(|(dst, src)| {
                dst.fill(0.0);
                for (row, s) in dst[wp..].chunks_exact_mut(wp).zip(src.chunks_exact(iw)) {
                    let (even, odd) = row.split_at_mut(half);
                    // Column c + 1: odd columns from even c, even ones from odd c.
                    let pairs = s.chunks_exact(2);
                    if let [x] = pairs.remainder() {
                        odd[iw / 2] = *x;
                    }
                    for ((pair, o), e) in pairs.zip(&mut odd[..]).zip(&mut even[1..]) {
                        *o = pair[0];
                        *e = pair[1];
                    }
                }
            });
        let padded: &[f32] = padded;
        (0..batch * blocks * parts).into_par_iter().for_each(|item| {
            let (b, block, part) = (item / (blocks * parts), item / parts % blocks, item % parts);
            let ty0 = block * block_rows;
            let rows = block_rows.min(tiles_h - ty0);
            let tiles = rows * tiles_w;
            // Output channels c0..c0 + cn of this part.
            let c0 = part * part_channels;
            let cn = part_channels.min(co_n - c0);
            let plane = |ci: usize| &padded[(b * ci_n + ci) * hp * wp..][..hp * wp];
            let floats = COMPONENTS * (ci_n + cn) * tiles;
            scratch.with(floats, |block| {
                let (v, m) = block.split_at_mut(COMPONENTS * ci_n * tiles);
                // The transforms' row buffers, once per block (zeroing them per row or per
                // channel cost as much as the transforms).
                let mut rows_buf = [[0f32; 2 * MAX_HALF]; 4];
                for ci in 0..ci_n {
                    let at = Patches { half, ty0, rows, tiles_w, ci, ci_n };
                    transform_patches(plane(ci), at, &mut rows_buf, v);
                }
                for xi in 0..COMPONENTS {
                    // SAFETY: rows c0..c0 + cn of U's component xi (co_n x ci_n), V's
                    // ci_n x tiles and M's cn x tiles lie inside their buffers; M is this
                    // worker's scratch.
                    unsafe {
                        sgemm(
                            cn,
                            tiles,
                            ci_n,
                            1.0,
                            MatRef {
                                ptr: o.weight.as_ptr().add((xi * co_n + c0) * ci_n),
                                rs: ci_n as isize,
                                cs: 1,
                            },
                            MatRef {
                                ptr: v.as_ptr().add(xi * ci_n * tiles),
                                rs: tiles as isize,
                                cs: 1,
                            },
                            MatMut {
                                ptr: m.as_mut_ptr().add(xi * cn * tiles),
                                rs: tiles as isize,
                                cs: 1,
                            },
                        );
                    }
                }
                let (r0, r1) = (2 * ty0, (2 * (ty0 + rows)).min(oh));
                for k in 0..cn {
                    let co = c0 + k;
                    // SAFETY: this item alone writes output rows r0..r1 of channel co of
                    // sample b.
                    let dst = unsafe {
                        std::slice::from_raw_parts_mut(
                            out.ptr().add((b * co_n + co) * oh * ow + r0 * ow),
                            (r1 - r0) * ow,
                        )
                    };
                    let at = Outputs { co: k, co_n: cn, tiles, rows, tiles_w, ow };
                    inverse_transform(m, at, &mut rows_buf, dst);
                    conv_epilogue(p, o, b, co, r0 * ow, dst);
                }
            });
        });
    });
}

/// Where [`transform_patches`] reads and writes: the padded plane's half row, the block's
/// tile rows ty0..ty0 + rows of `tiles_w` tiles, and input channel ci of ci_n.
#[derive(Clone, Copy)]
struct Patches {
    half: usize,
    ty0: usize,
    rows: usize,
    tiles_w: usize,
    ci: usize,
    ci_n: usize,
}

multiversion! {
/// V = B^T d B for every tile of tile rows ty0..ty0 + rows of one padded input plane,
/// written to v[xi][ci][tile]. B^T = [[1, 0, -1, 0], [0, 1, 1, 0], [0, -1, 1, 0],
/// [0, 1, 0, -1]]. Each padded row holds its even columns, then its odd ones (`half` each),
/// so that a tile's four columns 2tx..2tx + 4 are even[tx], odd[tx], even[tx + 1],
/// odd[tx + 1]: every step below runs along contiguous rows of tiles. `s` is the caller's
/// row buffer (every element used is written first). Compiled per instruction set; the
/// arithmetic is the same in each.
fn transform_patches(plane: &[f32], at: Patches, s: &mut [[f32; 2 * MAX_HALF]; 4], v: &mut [f32]) {
    let Patches { half, ty0, rows, tiles_w, ci, ci_n } = at;
    let wp = 2 * half;
    let tiles = rows * tiles_w;
    for r in 0..rows {
        let top = 2 * (ty0 + r) * wp;
        let row = |k: usize| &plane[top + k * wp..][..wp];
        let (d0, d1, d2, d3) = (row(0), row(1), row(2), row(3));
        // s = B^T d along the rows, each combination as (even, odd) halves.
        let [s0, s1, s2, s3] = s;
        for c in 0..wp {
            s0[c] = d0[c] - d2[c];
            s1[c] = d1[c] + d2[c];
            s2[c] = d2[c] - d1[c];
            s3[c] = d1[c] - d3[c];
        }
        for (i, si) in s.iter().enumerate() {
            let (even, odd) = (&si[..half], &si[half..wp]);
            let at = |j: usize| ((i * 4 + j) * ci_n + ci) * tiles + r * tiles_w;
            let (e0, e1, o0, o1) = (
                &even[..tiles_w],
                &even[1..=tiles_w],
                &odd[..tiles_w],
                &odd[1..=tiles_w],
            );
            for (j, dst) in [at(0), at(1), at(2), at(3)].into_iter().enumerate() {
                let dst = &mut v[dst..][..tiles_w];
                match j {
                    0 => dst.iter_mut().zip(e0.iter().zip(e1)).for_each(|(d, (a, b))| *d = a - b),
                    1 => dst.iter_mut().zip(o0.iter().zip(e1)).for_each(|(d, (a, b))| *d = a + b),
                    2 => dst.iter_mut().zip(e1.iter().zip(o0)).for_each(|(d, (a, b))| *d = a - b),
                    _ => dst.iter_mut().zip(o0.iter().zip(o1)).for_each(|(d, (a, b))| *d = a - b),
                }
            }
        }
    }
}
}

/// Where [`inverse_transform`] reads and writes: output channel co of the co_n in the
/// products M, the block's `tiles` (rows x tiles_w), the output's width ow.
#[derive(Clone, Copy)]
struct Outputs {
    co: usize,
    co_n: usize,
    tiles: usize,
    rows: usize,
    tiles_w: usize,
    ow: usize,
}

multiversion! {
/// Y = A^T m A of output channel co for every tile of the block, written to its output rows
/// (`dst`: the block's rows of the channel, `ow` wide; a last odd row or column is
/// dropped). A^T = [[1, 1, 1, 0], [0, 1, -1, -1]]. `q` is the caller's row buffer (its
/// first halves; every element used is written first). Compiled per instruction set.
fn inverse_transform(m: &[f32], at: Outputs, q: &mut [[f32; 2 * MAX_HALF]; 4], dst: &mut [f32]) {
    let Outputs { co, co_n, tiles, rows, tiles_w, ow } = at;
    let out_rows = dst.len() / ow;
    let pairs = ow / 2;
    for r in 0..rows {
        let comp: [&[f32]; COMPONENTS] =
            std::array::from_fn(|xi| &m[(xi * co_n + co) * tiles + r * tiles_w..][..tiles_w]);
        for i in 0..2 {
            let y = 2 * r + i;
            if y >= out_rows {
                break;
            }
            // q_j = (A^T m)[i][j] along the tile row.
            for (j, qj) in q.iter_mut().enumerate() {
                let (m0, m1, m2, m3) = (comp[j], comp[4 + j], comp[8 + j], comp[12 + j]);
                let qj = &mut qj[..tiles_w];
                if i == 0 {
                    for (((q, a), b), c) in qj.iter_mut().zip(m0).zip(m1).zip(m2) {
                        *q = a + b + c;
                    }
                } else {
                    for (((q, b), c), d) in qj.iter_mut().zip(m1).zip(m2).zip(m3) {
                        *q = b - c - d;
                    }
                }
            }
            let out = &mut dst[y * ow..][..ow];
            let (q0, q1, q2, q3) = (&q[0][..pairs], &q[1][..pairs], &q[2][..pairs], &q[3][..pairs]);
            for ((((pair, a), b), c), d) in out.chunks_exact_mut(2).zip(q0).zip(q1).zip(q2).zip(q3) {
                pair[0] = a + b + c;
                pair[1] = b - c - d;
            }
            if ow % 2 == 1 {
                let tx = tiles_w - 1;
                out[ow - 1] = q[0][tx] + q[1][tx] + q[2][tx];
            }
        }
    }
}
}

#[cfg(test)]
mod tests {
    use crate::native::{thread_pool, NativeGraph, NativeOptions};
    use crate::ops::{Backend, Conv2dDesc};

    /// A constant 3x3 weight read by several convolutions (one per denoising step, say) is
    /// transformed once and its plain copy leaves the plan; a weight computed at run time
    /// is not transformed.
    #[test]
    fn a_constant_weight_is_transformed_once_and_replaces_its_plain_copy() {
        let pool = thread_pool(&NativeOptions { threads: 1 }).unwrap();
        // More than 64 output channels: fewer run direct, untransformed.
        let (co, ci) = (72, 8);
        let conv = || Conv2dDesc {
            padding: 1,
            ..Default::default()
        };
        let mut g = NativeGraph::new(&pool);
        let x = g.input("x", &[1, ci, 10, 10]);
        let w = g.constant("w", &vec![0.1; co * ci * 9], &[co, ci, 3, 3]).unwrap();
        let mut y = g.conv2d(&x, &w, conv()).unwrap();
        let w2 = g.constant("w2", &vec![0.1; ci * co * 9], &[ci, co, 3, 3]).unwrap();
        for _ in 0..5 {
            let back = g.conv2d(&y, &w2, conv()).unwrap();
            y = g.conv2d(&back, &w, conv()).unwrap();
        }
        g.output(&y).unwrap();
        let stats = g.build().unwrap().stats();
        assert_eq!(stats.constant_bytes, 2 * (16 * co * ci * 4) as u64);

        let mut g = NativeGraph::new(&pool);
        let x = g.input("x", &[1, ci, 10, 10]);
        let w = g.input("w", &[co, ci, 3, 3]);
        let y = g.conv2d(&x, &w, conv()).unwrap();
        g.output(&y).unwrap();
        assert_eq!(g.build().unwrap().stats().constant_bytes, 0);
    }
}
