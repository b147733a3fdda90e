//! The native backend's hot kernels: GEMM-shaped work through the GEMM crate in tiles of
//! fixed size spread over rayon's pool, with each op's epilogue applied to a tile while it
//! is still in cache. The reference for every one is the CPU mirror of the same name
//! (`crate::cpu`); the conformance tests check them against it at odd shapes.

use std::sync::Mutex;

use rayon::prelude::*;

use super::gemm::{sgemm, sgemm_beta, MatMut, MatRef, SharedOut};
use super::small_heads;
use super::math::{activate_slice, exp_sum, mean_var, row_max, scale_shift};
use crate::ops::{Activation, AttentionParams, Conv2dParams, MatmulParams, NormParams};

/// Output rows and columns per matmul tile.
pub const MATMUL_TILE_ROWS: usize = 64;
pub const MATMUL_TILE_COLS: usize = 256;
/// Output pixels per convolution tile (its im2col block is in_channels * taps x this).
pub const CONV_TILE_PIXELS: usize = 256;
/// Queries per attention tile (its score block is this x keys).
pub const ATTENTION_TILE_QUERIES: usize = 256;
/// Queries per small-head attention tile: each tile transposes its head's keys and values
/// once, so longer tiles copy less (the 32x32 maps' 1024 queries in one). A query's
/// arithmetic does not depend on its tile.
pub const SMALL_HEAD_TILE_QUERIES: usize = 1024;

/// Scratch floats an op needs: per worker thread, and once for the whole op.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ScratchSize {
    pub per_thread: usize,
    pub shared: usize,
}

impl ScratchSize {
    pub const NONE: ScratchSize = ScratchSize {
        per_thread: 0,
        shared: 0,
    };

    pub fn max(self, o: ScratchSize) -> ScratchSize {
        ScratchSize {
            per_thread: self.per_thread.max(o.per_thread),
            shared: self.shared.max(o.shared),
        }
    }
}

/// Scratch memory (im2col columns, attention scores, padded inputs), sized when the plan
/// is built so that running it allocates nothing.
pub struct Scratch {
    blocks: Vec<Mutex<Vec<f32>>>,
    shared: Mutex<Vec<f32>>,
}

impl Scratch {
    pub fn new(threads: usize, size: ScratchSize) -> Self {
        Scratch {
            blocks: (0..threads.max(1))
                .map(|_| Mutex::new(vec![0.0; size.per_thread]))
                .collect(),
            shared: Mutex::new(vec![0.0; size.shared]),
        }
    }

    pub fn bytes(&self) -> u64 {
        let len = |b: &Mutex<Vec<f32>>| b.lock().map_or(0, |b| b.len() as u64 * 4);
        self.blocks.iter().map(len).sum::<u64>() + len(&self.shared)
    }

    /// Runs `f` on the op-wide block (its first `floats` elements); called outside the tiles.
    pub(super) fn with_shared<R>(&self, floats: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
        let mut block = self.shared.lock().unwrap_or_else(|p| p.into_inner());
        f(&mut block[..floats])
    }

    /// Runs `f` on the calling worker's block (its first `floats` elements).
    pub(super) fn with<R>(&self, floats: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
        let i = rayon::current_thread_index().unwrap_or(0) % self.blocks.len();
        let mut block = self.blocks[i].lock().unwrap_or_else(|p| p.into_inner());
        f(&mut block[..floats])
    }
}

/// Scratch a conv2d needs: the padded input and a tile's accumulator (shifted taps), or a
/// tile's im2col columns.
pub fn conv2d_scratch(p: &Conv2dParams) -> ScratchSize {
    let u = |v: u32| v as usize;
    match conv_method(p) {
        ConvMethod::Pointwise => ScratchSize::NONE,
        ConvMethod::ShiftedTaps => {
            let (hp, wp) = (u(p.in_h) + 2 * u(p.pad), u(p.in_w) + 2 * u(p.pad));
            ScratchSize {
                per_thread: u(p.out_channels) * shifted_tile_rows(p).min(u(p.out_h)) * wp,
                shared: u(p.batch) * u(p.in_channels) * hp * wp,
            }
        }
        ConvMethod::Im2col => ScratchSize {
            per_thread: u(p.in_channels * p.kernel_h * p.kernel_w)
                * CONV_TILE_PIXELS.min(u(p.out_h * p.out_w)),
            shared: 0,
        },
    }
}

/// Scratch floats one attention tile needs.
pub fn attention_scratch(p: &AttentionParams) -> ScratchSize {
    let (dh, kv_len) = (p.head_dim as usize, p.kv_len as usize);
    ScratchSize {
        per_thread: if dh <= small_heads::MAX_HEAD_DIM {
            small_heads::scratch_floats(dh, kv_len)
        } else {
            ATTENTION_TILE_QUERIES.min(p.q_len as usize) * kv_len
        },
        shared: 0,
    }
}

/// How a convolution becomes GEMMs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ConvMethod {
    /// 1x1, stride 1, no padding: the input is the GEMM's B operand as it is.
    Pointwise,
    /// Stride 1 with enough input channels: one GEMM per kernel tap over a zero-padded copy
    /// of the input (a strided view, no im2col), accumulated in a tile of padded width.
    ShiftedTaps,
    /// Anything else (strided, few input channels, the patch embedding): im2col columns.
    Im2col,
}

/// Input channels from which per-tap GEMMs (inner dimension = channels) beat im2col's one.
const SHIFTED_TAPS_MIN_CHANNELS: u32 = 8;

fn conv_method(p: &Conv2dParams) -> ConvMethod {
    if p.kernel_h == 1 && p.kernel_w == 1 && p.stride == 1 && p.pad == 0 {
        ConvMethod::Pointwise
    } else if p.stride == 1 && p.in_channels >= SHIFTED_TAPS_MIN_CHANNELS {
        ConvMethod::ShiftedTaps
    } else {
        ConvMethod::Im2col
    }
}

/// Output rows per shifted-taps tile: about `CONV_TILE_PIXELS` padded pixels.
fn shifted_tile_rows(p: &Conv2dParams) -> usize {
    (CONV_TILE_PIXELS / (p.in_w + 2 * p.pad) as usize).max(1)
}

/// Native `matmul`: `epilogue(alpha * op(A) op(B))` in tiles of output rows x columns.
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    p: &MatmulParams,
    trans_a: bool,
    trans_b: bool,
    row_bias: bool,
    act: Activation,
    a: &[f32],
    b: &[f32],
    bias: Option<&[f32]>,
    scale: Option<&[f32]>,
    residual: Option<&[f32]>,
    c: &mut [f32],
) {
    let u = |v: u32| v as usize;
    let (m, n, k) = (u(p.m), u(p.n), u(p.k));
    let (row_tiles, col_tiles) = (m.div_ceil(MATMUL_TILE_ROWS), n.div_ceil(MATMUL_TILE_COLS));
    let tiles = u(p.batch) * row_tiles * col_tiles;
    let out = SharedOut::new(c);
    let (lda, ldb, ldc) = (p.lda as isize, p.ldb as isize, u(p.ldc));
    let (a_rs, a_cs) = if trans_a { (1, lda) } else { (lda, 1) };
    let (b_rs, b_cs) = if trans_b { (1, ldb) } else { (ldb, 1) };
    (0..tiles).into_par_iter().for_each(|t| {
        let batch = t / (row_tiles * col_tiles);
        let (r0, c0) = (
            (t / col_tiles) % row_tiles * MATMUL_TILE_ROWS,
            t % col_tiles * MATMUL_TILE_COLS,
        );
        let (rows, cols) = (MATMUL_TILE_ROWS.min(m - r0), MATMUL_TILE_COLS.min(n - c0));
        let c_base = batch * u(p.c_batch_stride) + r0 * ldc + c0;
        // SAFETY: `ops::matmul_params` checked that every view lies inside its operand, and
        // this tile alone writes rows r0.. x columns c0.. of the output.
        unsafe {
            let a_ptr = a
                .as_ptr()
                .add(batch * u(p.a_batch_stride))
                .offset(r0 as isize * a_rs);
            let b_ptr = b
                .as_ptr()
                .add(batch * u(p.b_batch_stride))
                .offset(c0 as isize * b_cs);
            let c_ptr = out.ptr().add(c_base);
            sgemm(
                rows,
                cols,
                k,
                p.alpha,
                MatRef {
                    ptr: a_ptr,
                    rs: a_rs,
                    cs: a_cs,
                },
                MatRef {
                    ptr: b_ptr,
                    rs: b_rs,
                    cs: b_cs,
                },
                MatMut {
                    ptr: c_ptr,
                    rs: ldc as isize,
                    cs: 1,
                },
            );
            if bias.is_none() && act == Activation::None && residual.is_none() {
                return;
            }
            for r in 0..rows {
                let row = std::slice::from_raw_parts_mut(c_ptr.add(r * ldc), cols);
                // One pass per epilogue stage over the row while it is in L1: each vectorises.
                match (bias, row_bias) {
                    (Some(bias), true) => row.iter_mut().for_each(|v| *v += bias[r0 + r]),
                    (Some(bias), false) => row
                        .iter_mut()
                        .zip(&bias[c0..c0 + cols])
                        .for_each(|(v, b)| *v += b),
                    (None, _) => {}
                }
                activate_slice(row, act);
                if let Some(res) = residual {
                    let r_row =
                        &res[batch * u(p.r_batch_stride) + (r0 + r) * u(p.ldr) + c0..][..cols];
                    match scale {
                        Some(scale) => row
                            .iter_mut()
                            .zip(r_row.iter().zip(&scale[c0..c0 + cols]))
                            .for_each(|(v, (r, s))| *v = r + s * *v),
                        None => row.iter_mut().zip(r_row).for_each(|(v, r)| *v += r),
                    }
                }
            }
        }
    });
}

/// A convolution's operands: input, weight and the epilogue's optional addends.
#[derive(Clone, Copy)]
pub struct ConvOperands<'a> {
    pub x: &'a [f32],
    pub weight: &'a [f32],
    pub bias: Option<&'a [f32]>,
    pub channel_add: Option<&'a [f32]>,
    pub residual: Option<&'a [f32]>,
}

/// The epilogue on output pixels at..at + values.len() of (sample b, channel co), in place:
/// `(acc + bias + channel_add + residual) * out_scale`, the mirror's order.
pub(super) fn conv_epilogue(
    p: &Conv2dParams,
    o: &ConvOperands<'_>,
    b: usize,
    co: usize,
    at: usize,
    values: &mut [f32],
) {
    let u = |v: u32| v as usize;
    let mut add = o.bias.map_or(0.0, |bias| bias[co]);
    if let Some(ca) = o.channel_add {
        add += ca[u(p.channel_add_offset) + b * u(p.channel_add_stride) + co];
    }
    match o.residual {
        Some(r) => {
            let r = &r[b * u(p.residual_batch_stride) + co * u(p.out_h * p.out_w) + at..]
                [..values.len()];
            values
                .iter_mut()
                .zip(r)
                .for_each(|(v, rv)| *v = (*v + add + rv) * p.out_scale);
        }
        None => values
            .iter_mut()
            .for_each(|v| *v = (*v + add) * p.out_scale),
    }
}

/// Native `conv2d`: implicit GEMM per (sample, block of output pixels); the block's im2col
/// columns live in per-thread scratch, 1x1 stride-1 convolutions read the input directly.
/// (3x3 convolutions with a constant weight run as `winograd::conv2d` instead; the graph
/// chooses when it records them.)
pub fn conv2d(p: &Conv2dParams, o: &ConvOperands<'_>, y: &mut [f32], scratch: &Scratch) {
    let (x, weight) = (o.x, o.weight);
    let u = |v: u32| v as usize;
    let (ci_n, ih, iw, co_n) = (u(p.in_channels), u(p.in_h), u(p.in_w), u(p.out_channels));
    let (kh, kw, stride, pad) = (u(p.kernel_h), u(p.kernel_w), u(p.stride), u(p.pad) as isize);
    let (oh, ow) = (u(p.out_h), u(p.out_w));
    let k_total = ci_n * kh * kw;
    let pixels = oh * ow;
    let method = conv_method(p);
    if method == ConvMethod::ShiftedTaps {
        return conv2d_shifted_taps(p, o, y, scratch);
    }
    let pixel_tiles = pixels.div_ceil(CONV_TILE_PIXELS);
    let pointwise = method == ConvMethod::Pointwise;
    let out = SharedOut::new(y);
    (0..u(p.batch) * pixel_tiles).into_par_iter().for_each(|t| {
        let (b, px0) = (t / pixel_tiles, t % pixel_tiles * CONV_TILE_PIXELS);
        let len = CONV_TILE_PIXELS.min(pixels - px0);
        let x_sample = &x[b * ci_n * ih * iw..(b + 1) * ci_n * ih * iw];
        let run = |cols: MatRef| {
            // SAFETY: this tile alone writes pixels px0..px0 + len of sample b; the shapes
            // were checked by `ops::conv2d_params`.
            unsafe {
                let y_ptr = out.ptr().add(b * co_n * pixels + px0);
                sgemm(
                    co_n,
                    len,
                    k_total,
                    1.0,
                    MatRef {
                        ptr: weight.as_ptr(),
                        rs: k_total as isize,
                        cs: 1,
                    },
                    cols,
                    MatMut {
                        ptr: y_ptr,
                        rs: pixels as isize,
                        cs: 1,
                    },
                );
                for co in 0..co_n {
                    conv_epilogue(
                        p,
                        o,
                        b,
                        co,
                        px0,
                        std::slice::from_raw_parts_mut(y_ptr.add(co * pixels), len),
                    );
                }
            }
        };
        if pointwise {
            run(MatRef {
                ptr: x_sample[px0..].as_ptr(),
                rs: pixels as isize,
                cs: 1,
            });
            return;
        }
        scratch.with(k_total * len, |cols| {
            im2col(
                x_sample,
                (ih, iw),
                (kh, kw),
                stride,
                pad,
                ow,
                px0,
                len,
                cols,
            );
            run(MatRef {
                ptr: cols.as_ptr(),
                rs: len as isize,
                cs: 1,
            });
        });
    });
}

/// Copies each `ih` x `iw` plane of `x` into `padded` with `pad` zeros on every side (planes
/// of (ih + 2 pad) x (iw + 2 pad), one after another), planes in parallel.
pub(super) fn pad_planes(padded: &mut [f32], x: &[f32], ih: usize, iw: usize, pad: usize) {
    let (hp, wp) = (ih + 2 * pad, iw + 2 * pad);
    padded
        .par_chunks_mut(hp * wp)
        .zip(x.par_chunks(ih * iw))
        .for_each(|(dst, src)| {
            dst[..pad * wp].fill(0.0);
            dst[(pad + ih) * wp..].fill(0.0);
            for (row, s) in dst[pad * wp..(pad + ih) * wp]
                .chunks_exact_mut(wp)
                .zip(src.chunks_exact(iw))
            {
                row[..pad].fill(0.0);
                row[pad..pad + iw].copy_from_slice(s);
                row[pad + iw..].fill(0.0);
            }
        });
}

/// Stride-1 convolution as kh * kw GEMMs per tile of output rows: W[:, :, ky, kx] (Cout x Cin,
/// a strided view of the weight) times the padded input shifted by (ky, kx) (Cin x pixels,
/// a strided view), accumulated over the taps in a tile of padded width whose valid columns
/// the epilogue writes out.
fn conv2d_shifted_taps(p: &Conv2dParams, o: &ConvOperands<'_>, y: &mut [f32], scratch: &Scratch) {
    let (x, weight) = (o.x, o.weight);
    let u = |v: u32| v as usize;
    let (batch, ci_n, ih, iw, co_n) = (
        u(p.batch),
        u(p.in_channels),
        u(p.in_h),
        u(p.in_w),
        u(p.out_channels),
    );
    let (kh, kw, pad) = (u(p.kernel_h), u(p.kernel_w), u(p.pad));
    let (oh, ow) = (u(p.out_h), u(p.out_w));
    let (hp, wp) = (ih + 2 * pad, iw + 2 * pad);
    let (taps, pixels) = (kh * kw, oh * ow);
    let tile_rows = shifted_tile_rows(p);
    let row_tiles = oh.div_ceil(tile_rows);
    let out = SharedOut::new(y);
    scratch.with_shared(batch * ci_n * hp * wp, |padded| {
        pad_planes(padded, x, ih, iw, pad);
        let padded: &[f32] = padded;
        (0..batch * row_tiles).into_par_iter().for_each(|t| {
            let (b, r0) = (t / row_tiles, t % row_tiles * tile_rows);
            let rows = tile_rows.min(oh - r0);
            // The last row stops at the last valid column, so no view leaves the plane.
            let n = (rows - 1) * wp + ow;
            scratch.with(co_n * n, |acc| {
                // SAFETY: every view lies inside `padded`, `weight` or this tile's scratch,
                // and this tile alone writes output rows r0..r0 + rows of sample b.
                unsafe {
                    for tap in 0..taps {
                        let (ky, kx) = (tap / kw, tap % kw);
                        let w = MatRef {
                            ptr: weight.as_ptr().add(tap),
                            rs: (ci_n * taps) as isize,
                            cs: taps as isize,
                        };
                        let xs = MatRef {
                            ptr: padded
                                .as_ptr()
                                .add(b * ci_n * hp * wp + (r0 + ky) * wp + kx),
                            rs: (hp * wp) as isize,
                            cs: 1,
                        };
                        sgemm_beta(
                            co_n,
                            n,
                            ci_n,
                            1.0,
                            w,
                            xs,
                            if tap == 0 { 0.0 } else { 1.0 },
                            MatMut {
                                ptr: acc.as_mut_ptr(),
                                rs: n as isize,
                                cs: 1,
                            },
                        );
                    }
                    for co in 0..co_n {
                        for r in 0..rows {
                            let at = (r0 + r) * ow;
                            let dst = std::slice::from_raw_parts_mut(
                                out.ptr().add((b * co_n + co) * pixels + at),
                                ow,
                            );
                            dst.copy_from_slice(&acc[co * n + r * wp..][..ow]);
                            conv_epilogue(p, o, b, co, at, dst);
                        }
                    }
                }
            });
        });
    });
}

/// Columns [ci * kh * kw, len] of output pixels px0.. of one sample, in the mirror's k order
/// (ci, ky, kx); taps outside the input are zero.
#[allow(clippy::too_many_arguments)]
fn im2col(
    x: &[f32],
    (ih, iw): (usize, usize),
    (kh, kw): (usize, usize),
    stride: usize,
    pad: isize,
    ow: usize,
    px0: usize,
    len: usize,
    cols: &mut [f32],
) {
    for (kk, col) in cols.chunks_exact_mut(len).enumerate() {
        let (ci, r) = (kk / (kh * kw), kk % (kh * kw));
        let (ky, kx) = ((r / kw) as isize, (r % kw) as isize);
        let plane = &x[ci * ih * iw..(ci + 1) * ih * iw];
        let mut j = 0;
        while j < len {
            let (oy, ox0) = ((px0 + j) / ow, (px0 + j) % ow);
            let run = (ow - ox0).min(len - j);
            let iy = (oy * stride) as isize + ky - pad;
            let dst = &mut col[j..j + run];
            if iy < 0 || iy >= ih as isize {
                dst.fill(0.0);
            } else {
                let src = &plane[iy as usize * iw..(iy as usize + 1) * iw];
                // Taps t with 0 <= (ox0 + t) * stride + kx - pad < iw read the row; the rest
                // fall in the padding.
                let first = (pad - kx).max(0) as usize;
                let lo = (first.div_ceil(stride)).saturating_sub(ox0).min(run);
                let end = (iw as isize + pad - kx).max(0) as usize;
                let hi = (end.div_ceil(stride)).saturating_sub(ox0).clamp(lo, run);
                dst[..lo].fill(0.0);
                dst[hi..].fill(0.0);
                let start = ((ox0 + lo) * stride) as isize + kx - pad;
                if stride == 1 {
                    dst[lo..hi].copy_from_slice(&src[start as usize..start as usize + (hi - lo)]);
                } else {
                    for (t, d) in dst[lo..hi].iter_mut().enumerate() {
                        *d = src[start as usize + t * stride];
                    }
                }
            }
            j += run;
        }
    }
}

/// Native `attention`, in tiles of (sample, head, block of queries). Heads up to
/// [`small_heads::MAX_HEAD_DIM`] run the fused small-head kernel; wider ones compute the
/// scores S = scale * Q K^T as one GEMM into scratch, a row softmax, then O = P V as a
/// second GEMM.
pub fn attention(
    p: &AttentionParams,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    o: &mut [f32],
    scratch: &Scratch,
) {
    let u = |x: u32| x as usize;
    let (dh, q_len, kv_len, heads) = (u(p.head_dim), u(p.q_len), u(p.kv_len), u(p.heads));
    let tile_queries = if dh <= small_heads::MAX_HEAD_DIM {
        SMALL_HEAD_TILE_QUERIES
    } else {
        ATTENTION_TILE_QUERIES
    };
    let q_tiles = q_len.div_ceil(tile_queries);
    let out = SharedOut::new(o);
    (0..u(p.batch) * heads * q_tiles)
        .into_par_iter()
        .for_each(|t| {
            let (b, head, q0) = (
                t / (heads * q_tiles),
                t / q_tiles % heads,
                t % q_tiles * tile_queries,
            );
            let rows = tile_queries.min(q_len - q0);
            // SAFETY: `ops::attention_params` checked each view against its tensor; this tile
            // alone writes rows q0.. x head `head` of the output.
            let tile = unsafe {
                small_heads::HeadTile {
                    q: q.as_ptr().add(
                        u(p.q_offset)
                            + b * u(p.q_batch_stride)
                            + q0 * u(p.q_row_stride)
                            + head * dh,
                    ),
                    q_row_stride: u(p.q_row_stride),
                    k: k
                        .as_ptr()
                        .add(u(p.k_offset) + b * u(p.k_batch_stride) + head * dh),
                    k_row_stride: u(p.k_row_stride),
                    v: v
                        .as_ptr()
                        .add(u(p.v_offset) + b * u(p.v_batch_stride) + head * dh),
                    v_row_stride: u(p.v_row_stride),
                    o: out.ptr().add(
                        u(p.o_offset)
                            + b * u(p.o_batch_stride)
                            + q0 * u(p.o_row_stride)
                            + head * dh,
                    ),
                    o_row_stride: u(p.o_row_stride),
                    rows,
                    kv_len,
                    head_dim: dh,
                    scale: p.scale,
                }
            };
            if dh <= small_heads::MAX_HEAD_DIM {
                scratch.with(small_heads::scratch_floats(dh, kv_len), |s| {
                    // SAFETY: as above.
                    unsafe { small_heads::attention_tile(&tile, s) }
                });
            } else {
                // SAFETY: as above.
                scratch.with(rows * kv_len, |s| unsafe { wide_head_tile(&tile, s) });
            }
        });
}

/// One tile of a head wider than the small-head kernel takes, through the GEMM crate.
///
/// # Safety
/// As [`small_heads::attention_tile`], with `scores` of `rows * kv_len` floats.
unsafe fn wide_head_tile(t: &small_heads::HeadTile, scores: &mut [f32]) {
    let (rows, kv_len, dh) = (t.rows, t.kv_len, t.head_dim);
    sgemm(
        rows,
        kv_len,
        dh,
        t.scale,
        MatRef {
            ptr: t.q,
            rs: t.q_row_stride as isize,
            cs: 1,
        },
        MatRef {
            ptr: t.k,
            rs: 1,
            cs: t.k_row_stride as isize,
        },
        MatMut {
            ptr: scores.as_mut_ptr(),
            rs: kv_len as isize,
            cs: 1,
        },
    );
    let mut inv_sum = [0.0f32; ATTENTION_TILE_QUERIES];
    for (row, inv) in scores.chunks_exact_mut(kv_len).zip(inv_sum.iter_mut()) {
        *inv = 1.0 / exp_sum(row, row_max(row));
    }
    sgemm(
        rows,
        dh,
        kv_len,
        1.0,
        MatRef {
            ptr: scores.as_ptr(),
            rs: kv_len as isize,
            cs: 1,
        },
        MatRef {
            ptr: t.v,
            rs: t.v_row_stride as isize,
            cs: 1,
        },
        MatMut {
            ptr: t.o,
            rs: t.o_row_stride as isize,
            cs: 1,
        },
    );
    for (r, inv) in inv_sum.iter().enumerate().take(rows) {
        let row = std::slice::from_raw_parts_mut(t.o.add(r * t.o_row_stride), dh);
        for x in row {
            *x *= inv;
        }
    }
}

/// Native `layer_norm`, rows in parallel.
pub fn layer_norm(p: &NormParams, x: &[f32], weight: &[f32], bias: &[f32], y: &mut [f32]) {
    let d = p.channels as usize;
    y.par_chunks_mut(d)
        .zip(x.par_chunks(d))
        .with_min_len(16)
        .for_each(|(yr, xr)| {
            let (mean, var) = mean_var(xr);
            let inv = 1.0 / (var + p.eps).sqrt();
            for i in 0..d {
                yr[i] = (xr[i] - mean) * inv * weight[i] + bias[i];
            }
        });
}

/// Native `group_norm` with its FiLM and SiLU fused, one (sample, group) per task.
pub fn group_norm(
    p: &NormParams,
    x: &[f32],
    weight: &[f32],
    bias: &[f32],
    film: Option<&[f32]>,
    fuse_silu: bool,
    y: &mut [f32],
) {
    let (channels, hw, groups) = (p.channels as usize, p.hw as usize, p.groups as usize);
    let cpg = channels / groups;
    let count = cpg * hw;
    y.par_chunks_mut(count)
        .zip(x.par_chunks(count))
        .enumerate()
        .for_each(|(t, (yg, xg))| {
            let (b, g) = (t / groups, t % groups);
            let (mean, var) = mean_var(xg);
            let inv = 1.0 / (var + p.eps).sqrt();
            for ((yc, xc), c) in yg
                .chunks_exact_mut(hw)
                .zip(xg.chunks_exact(hw))
                .zip(g * cpg..)
            {
                // (x - mean) * inv * w + b, then FiLM: one multiply-add per element.
                let (mut mul, mut add) = (inv * weight[c], bias[c] - mean * inv * weight[c]);
                if let Some(film) = film {
                    let f = b * p.film_stride as usize + c;
                    let (gamma, beta) = (film[f], film[f + p.film_beta_offset as usize]);
                    (mul, add) = (mul * (1.0 + gamma), add * (1.0 + gamma) + beta);
                }
                scale_shift(yc, xc, mul, add, fuse_silu);
            }
        });
}
