//! Stride-1 convolutions with few channels (the tiny preset's 16-64 on 16x16 to 64x64
//! maps) as a direct, register-tiled kernel: each tile is MR output channels x NV vectors
//! of output pixels along one row, summed over (input channel, ky, kx) with the weight
//! broadcast and the input row read in place from one zero-padded copy of the input. No
//! im2col, no Winograd transforms, no packing: with 16-64 channels those passes cost more
//! than the products (the Winograd GEMMs' depth is the input channels, 16-32 here).
//!
//! Arithmetic: every output element sums its products in (input channel, ky, kx) order
//! with one fused multiply-add each, from zero, then the shared epilogue
//! (`conv_epilogue`). The tile shape (per instruction set) only decides which elements
//! are computed together, so AVX-512, AVX2 and the portable kernel give the same bits
//! (tested), whatever the thread count.

use rayon::prelude::*;

#[cfg(test)]
use super::gemm::fma1;
use super::gemm::{Isa, Lanes, Portable, SharedOut};
#[cfg(target_arch = "x86_64")]
use super::gemm::{Avx2, Avx512};
use super::kernels::{conv_epilogue, pad_planes, ConvOperands, Scratch, ScratchSize};
use crate::ops::Conv2dParams;

/// Most input channels and output channels the direct kernel takes; wider convolutions'
/// GEMMs are deep enough for Winograd's 2.25x fewer products to win.
const MAX_CHANNELS: u32 = 64;
/// Output channels of one work item (a multiple of every kernel's MR).
const ITEM_CHANNELS: usize = 16;
/// Output rows of one work item, at most.
const ITEM_ROWS: usize = 16;
/// Floats past the padded input that a row's last, partial tile may read (its results
/// are not stored): the widest tile (2 x 16 lanes) plus the widest kernel.
const SLACK: usize = 2 * 16 + 8;

/// Whether a convolution runs here: stride 1, a kernel of at most 7x7, at most
/// [`MAX_CHANNELS`] channels in and out (from the shape alone, so the choice, and with it
/// the bits, do not depend on the CPU). Measured against Winograd on the UNet's shapes
/// (`benches/examples/conv_probe.rs`): 1.2-2.2x faster up to 64 channels, level at 64.
pub fn applies(p: &Conv2dParams) -> bool {
    p.stride == 1
        && p.kernel_h <= 7
        && p.kernel_w <= 7
        && p.in_channels <= MAX_CHANNELS
        && p.out_channels <= MAX_CHANNELS
}

/// The padded input's row width and rows per plane.
fn padded(p: &Conv2dParams) -> (usize, usize) {
    let u = |v: u32| v as usize;
    (u(p.in_w) + 2 * u(p.pad), u(p.in_h) + 2 * u(p.pad))
}

/// Scratch: the zero-padded input, once per op.
pub fn scratch(p: &Conv2dParams) -> ScratchSize {
    let (wp, hp) = padded(p);
    ScratchSize {
        per_thread: 0,
        shared: p.batch as usize * p.in_channels as usize * hp * wp + SLACK,
    }
}

/// What a tile reads and writes.
#[derive(Clone, Copy)]
struct Job {
    /// The padded input: plane (b, ci) at `(b * ci_n + ci) * hp * wp`.
    x: *const f32,
    /// The weight, [co][ci][kh][kw] as given.
    w: *const f32,
    y: *mut f32,
    ci_n: usize,
    co_n: usize,
    kh: usize,
    kw: usize,
    wp: usize,
    hp: usize,
    oh: usize,
    ow: usize,
}

// SAFETY: the pointers are read-only inputs and one output whose work items write
// disjoint (channel, row) ranges.
unsafe impl Send for Job {}
unsafe impl Sync for Job {}

/// Native stride-1 `conv2d`, direct. Any padding; the epilogue is the other methods'.
pub fn conv2d(p: &Conv2dParams, o: &ConvOperands<'_>, y: &mut [f32], scratch: &Scratch) {
    conv2d_on(Isa::detected(), p, o, y, scratch)
}

/// [`conv2d`] with the tiles of instruction set `isa` (which the CPU must have).
fn conv2d_on(isa: Isa, p: &Conv2dParams, o: &ConvOperands<'_>, y: &mut [f32], scratch: &Scratch) {
    let u = |v: u32| v as usize;
    let (batch, ci_n, ih, iw, co_n) = (
        u(p.batch),
        u(p.in_channels),
        u(p.in_h),
        u(p.in_w),
        u(p.out_channels),
    );
    let (oh, ow, pad) = (u(p.out_h), u(p.out_w), u(p.pad));
    let (wp, hp) = padded(p);
    let out = SharedOut::new(y);
    scratch.with_shared(batch * ci_n * hp * wp + SLACK, |x_pad| {
        let (planes, slack) = x_pad.split_at_mut(batch * ci_n * hp * wp);
        slack.fill(0.0);
        pad_planes(planes, o.x, ih, iw, pad);
        let job = Job {
            x: x_pad.as_ptr(),
            w: o.weight.as_ptr(),
            y: out.ptr(),
            ci_n,
            co_n,
            kh: u(p.kernel_h),
            kw: u(p.kernel_w),
            wp,
            hp,
            oh,
            ow,
        };
        let groups = co_n.div_ceil(ITEM_CHANNELS);
        let row_blocks = oh.div_ceil(ITEM_ROWS);
        (0..batch * groups * row_blocks)
            .into_par_iter()
            .for_each(|item| {
                let (b, group, block) = (
                    item / (groups * row_blocks),
                    item / row_blocks % groups,
                    item % row_blocks,
                );
                let (c0, c1) = (group * ITEM_CHANNELS, ((group + 1) * ITEM_CHANNELS).min(co_n));
                let (r0, r1) = (block * ITEM_ROWS, ((block + 1) * ITEM_ROWS).min(oh));
                // SAFETY: the padded input holds every plane plus SLACK floats, the weight
                // co_n x ci_n x kh x kw floats, and this item alone writes rows r0..r1 of
                // channels c0..c1 of sample b.
                unsafe { tiles(isa, &job, b, (c0, c1), (r0, r1)) };
                for co in c0..c1 {
                    // SAFETY: as above, this item's rows of channel co.
                    let dst = unsafe {
                        std::slice::from_raw_parts_mut(
                            out.ptr().add((b * co_n + co) * oh * ow + r0 * ow),
                            (r1 - r0) * ow,
                        )
                    };
                    conv_epilogue(p, o, b, co, r0 * ow, dst);
                }
            });
    });
}

/// The item's tiles with the widest kernel this CPU runs.
unsafe fn tiles(isa: Isa, job: &Job, b: usize, cs: (usize, usize), rs: (usize, usize)) {
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => tiles_avx512(job, b, cs, rs),
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => tiles_avx2(job, b, cs, rs),
        _ => by_width::<Portable, 4>(job, b, cs, rs),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn tiles_avx512(job: &Job, b: usize, cs: (usize, usize), rs: (usize, usize)) {
    by_width::<Avx512, 8>(job, b, cs, rs)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn tiles_avx2(job: &Job, b: usize, cs: (usize, usize), rs: (usize, usize)) {
    by_width::<Avx2, 4>(job, b, cs, rs)
}

/// [`item`] with two vectors per tile, or one where a row fits in one.
#[inline(always)]
unsafe fn by_width<V: Lanes, const MR: usize>(
    job: &Job,
    b: usize,
    cs: (usize, usize),
    rs: (usize, usize),
) {
    if job.ow <= V::LANES {
        item::<V, MR, 1>(job, b, cs, rs)
    } else {
        item::<V, MR, 2>(job, b, cs, rs)
    }
}

/// Output channels c0..c1, rows r0..r1 of sample b, in MR x (NV vectors) tiles.
#[inline(always)]
unsafe fn item<V: Lanes, const MR: usize, const NV: usize>(
    job: &Job,
    b: usize,
    (c0, c1): (usize, usize),
    (r0, r1): (usize, usize),
) {
    let nr = NV * V::LANES;
    let taps = job.ci_n * job.kh * job.kw;
    for co in (c0..c1).step_by(MR) {
        let rows = MR.min(c1 - co);
        // The weight rows of the tile; a last, partial tile repeats its last channel
        // (computed, not stored).
        let w_rows: [*const f32; MR] =
            std::array::from_fn(|i| job.w.add((co + i.min(rows - 1)) * taps));
        for y in r0..r1 {
            for x0 in (0..job.ow).step_by(nr) {
                let cols = nr.min(job.ow - x0);
                let acc = tile::<V, MR, NV>(job, b, &w_rows, y, x0);
                let at = job.y.add((b * job.co_n + co) * job.oh * job.ow + y * job.ow + x0);
                if cols == nr {
                    for (i, row) in acc.iter().enumerate().take(rows) {
                        for (v, reg) in row.iter().enumerate() {
                            V::store(at.add(i * job.oh * job.ow + v * V::LANES), *reg);
                        }
                    }
                } else {
                    for (i, row) in acc.iter().enumerate().take(rows) {
                        let sums = row.as_ptr().cast::<f32>();
                        for j in 0..cols {
                            *at.add(i * job.oh * job.ow + j) = *sums.add(j);
                        }
                    }
                }
            }
        }
    }
}

/// One tile's sums: output row y, columns x0..x0 + NV * LANES, MR channels.
#[inline(always)]
unsafe fn tile<V: Lanes, const MR: usize, const NV: usize>(
    job: &Job,
    b: usize,
    w_rows: &[*const f32; MR],
    y: usize,
    x0: usize,
) -> [[V::R; NV]; MR] {
    let mut acc = [[V::zero(); NV]; MR];
    let mut tap = 0;
    for ci in 0..job.ci_n {
        let plane = job.x.add((b * job.ci_n + ci) * job.hp * job.wp);
        for ky in 0..job.kh {
            let row = plane.add((y + ky) * job.wp + x0);
            for kx in 0..job.kw {
                let mut xv = [V::zero(); NV];
                for (v, reg) in xv.iter_mut().enumerate() {
                    *reg = V::load(row.add(kx + v * V::LANES));
                }
                for (i, acc_row) in acc.iter_mut().enumerate() {
                    let wv = V::splat(*w_rows[i].add(tap));
                    for (reg, x) in acc_row.iter_mut().zip(&xv) {
                        *reg = V::fma(wv, *x, *reg);
                    }
                }
                tap += 1;
            }
        }
    }
    acc
}

/// The direct sum of one output element, as the tiles compute it (for the tests).
#[cfg(test)]
fn reference(x: &[f32], w: &[f32], p: &Conv2dParams, b: usize, co: usize, y: usize, x0: usize) -> f32 {
    let u = |v: u32| v as usize;
    let (ci_n, ih, iw, kh, kw, pad) = (
        u(p.in_channels),
        u(p.in_h),
        u(p.in_w),
        u(p.kernel_h),
        u(p.kernel_w),
        u(p.pad) as isize,
    );
    let mut acc = 0.0f32;
    for ci in 0..ci_n {
        for ky in 0..kh {
            for kx in 0..kw {
                let (r, c) = (y as isize + ky as isize - pad, x0 as isize + kx as isize - pad);
                let v = if r >= 0 && c >= 0 && (r as usize) < ih && (c as usize) < iw {
                    x[((b * ci_n + ci) * ih + r as usize) * iw + c as usize]
                } else {
                    0.0
                };
                acc = fma1(w[((co * ci_n + ci) * kh + ky) * kw + kx], v, acc);
            }
        }
    }
    acc
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::native::kernels::Scratch;

    fn params(b: u32, ci: u32, co: u32, hw: u32, k: u32, pad: u32) -> Conv2dParams {
        Conv2dParams {
            batch: b,
            in_channels: ci,
            in_h: hw,
            in_w: hw + 3,
            out_channels: co,
            out_h: hw + 2 * pad - k + 1,
            out_w: hw + 3 + 2 * pad - k + 1,
            kernel_h: k,
            kernel_w: k,
            stride: 1,
            pad,
            out_scale: 1.0,
            ..Default::default()
        }
    }

    /// Every instruction set's tiles give the element-by-element sum's exact bits, over
    /// widths that leave partial tiles and channel counts that leave partial MR blocks.
    #[test]
    fn every_instruction_set_gives_the_direct_sums_bits() {
        let pool = crate::native::thread_pool(&crate::native::NativeOptions { threads: 2 }).unwrap();
        for (b, ci, co, hw, k, pad) in [(2, 5, 19, 9, 3, 1), (1, 16, 16, 20, 3, 1), (1, 3, 6, 7, 1, 0), (1, 2, 9, 6, 5, 2)] {
            let p = params(b, ci, co, hw, k, pad);
            let x: Vec<f32> = (0..(b * ci * p.in_h * p.in_w) as usize)
                .map(|i| ((i * 7919 % 1013) as f32 / 507.0 - 1.0) * 1.37)
                .collect();
            let w: Vec<f32> = (0..(co * ci * k * k) as usize)
                .map(|i| ((i * 104_729 % 997) as f32 / 498.0 - 1.0) * 0.61)
                .collect();
            let n = (b * co * p.out_h * p.out_w) as usize;
            let operands = ConvOperands { x: &x, weight: &w, bias: None, channel_add: None, residual: None };
            let want: Vec<f32> = (0..n)
                .map(|i| {
                    let (ow, oh) = (p.out_w as usize, p.out_h as usize);
                    let (bb, c, yy, xx) = (i / (co as usize * oh * ow), i / (oh * ow) % co as usize, i / ow % oh, i % ow);
                    reference(&x, &w, &p, bb, c, yy, xx)
                })
                .collect();
            for isa in [Isa::Portable, Isa::Avx2, Isa::Avx512] {
                if !isa.available() {
                    continue;
                }
                let scratch = Scratch::new(2, scratch(&p));
                let mut y = vec![f32::NAN; n];
                pool.install(|| conv2d_on(isa, &p, &operands, &mut y, &scratch));
                let differ = y.iter().zip(&want).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
                assert_eq!(differ, 0, "{isa:?}, shape {p:?}: {differ} of {n} outputs differ");
            }
        }
    }
}
