//! The native backend's single-threaded SGEMM, BLIS-style: `k` in blocks of [`KC`], B's
//! block packed into panels of NR columns, A's into panels of MR rows, and a register-tile
//! microkernel per (panel, panel). It replaced the `matrixmultiply` crate, which allocates
//! its packing buffers on every call (about 14k allocations per tiny-preset inference) and
//! packs B even where A has a handful of rows (the network's 16-64 channels, 8-dim heads),
//! where the copy costs as much as the products. Packing space is per worker thread, of a
//! fixed size, allocated on the thread's first GEMM: inferences after the first allocate
//! nothing. Speeds per shape: `benches/examples/gemm_crates.rs`, BENCHMARKS.md.
//!
//! The arithmetic is fixed: each element sums its products in k order with one fused
//! multiply-add per product, from zero, one sum per block of [`KC`]; then
//! `c = alpha * sum` (beta 0, c never read) or `c = fma(alpha, sum, beta * c)`, later blocks
//! with beta 1. Every instruction set computes exactly that, so AVX-512, AVX2 and the
//! portable kernel give the same bits (tested), and with alpha 1 they are
//! `matrixmultiply`'s bits on FMA machines: the engine's outputs did not move.
//!
//! Every call is single-threaded: the native kernels split their work into tiles of fixed
//! size and spread the tiles over rayon's pool. Each output element is then summed by the
//! same microkernel in the same order whatever the thread count, so results are identical
//! seed for seed on 1 or 16 threads.

use std::cell::RefCell;

/// Depth of one k block (matrixmultiply's, so that alpha-1 products keep its bits).
pub const KC: usize = 256;
/// Rows of A packed at once (a multiple of every kernel's MR): about 96 KB, in L2.
const MC: usize = 96;
/// Columns of B packed at once: its panels (KC x NR, 24-32 KB) stream through L1.
const NC: usize = 1024;
/// The widest panel any kernel packs (AVX-512's 32 columns), for the buffer's size.
const MAX_NR: usize = 32;
/// Floats of one thread's packing space: A's block, B's block, 64-byte alignment.
const PACK_FLOATS: usize = MC * KC + (NC + MAX_NR) * KC + 16;

thread_local! {
    static PACKING: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// A strided matrix view: element (r, c) at `ptr[r * rs + c * cs]`.
#[derive(Debug, Clone, Copy)]
pub struct MatRef {
    pub ptr: *const f32,
    pub rs: isize,
    pub cs: isize,
}

#[derive(Debug, Clone, Copy)]
pub struct MatMut {
    pub ptr: *mut f32,
    pub rs: isize,
    pub cs: isize,
}

/// The instruction sets the microkernel is built for, chosen at run time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// Plain Rust over 8-lane arrays (`f32::mul_add`: NEON's `fmla` on aarch64).
    Portable,
    /// AVX2 + FMA: 4 x 16 tiles, 8 accumulators (with 12, in 4 x 24 or 6 x 16 tiles, the
    /// compiler spilled one or the 16- and 8-row products wasted rows: measured slower).
    Avx2,
    /// AVX-512F: 8 x 32 tiles, 16 accumulators.
    Avx512,
}

impl Isa {
    /// The fastest kernel this CPU runs (detected once per process).
    pub fn detected() -> Isa {
        static DETECTED: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
        *DETECTED.get_or_init(|| {
            [Isa::Avx512, Isa::Avx2]
                .into_iter()
                .find(|isa| isa.available())
                .unwrap_or(Isa::Portable)
        })
    }

    /// Whether this CPU runs the kernel.
    pub fn available(self) -> bool {
        match self {
            Isa::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            Isa::Avx2 | Isa::Avx512 => false,
        }
    }
}

/// `c = alpha * a @ b + beta * c` for an m x k `a` and a k x n `b` (with beta 0, c is
/// only written). With k 0, c is left as it is.
///
/// # Safety
/// As [`sgemm`].
#[allow(clippy::too_many_arguments)]
pub unsafe fn sgemm_beta(
    m: usize,
    n: usize,
    k: usize,
    alpha: f32,
    a: MatRef,
    b: MatRef,
    beta: f32,
    c: MatMut,
) {
    sgemm_on(Isa::detected(), m, n, k, alpha, a, b, beta, c);
}

/// `c = alpha * a @ b` for an m x k `a` and a k x n `b` (c is overwritten).
///
/// # Safety
/// The views must address valid, in-bounds memory for the given sizes, and `c` must not
/// overlap `a` or `b` nor be written by another thread meanwhile.
pub unsafe fn sgemm(m: usize, n: usize, k: usize, alpha: f32, a: MatRef, b: MatRef, c: MatMut) {
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        for r in 0..m as isize {
            for col in 0..n as isize {
                *c.ptr.offset(r * c.rs + col * c.cs) = 0.0;
            }
        }
        return;
    }
    sgemm_on(Isa::detected(), m, n, k, alpha, a, b, 0.0, c);
}

/// [`sgemm_beta`] on a given kernel (the tests compare them); an `isa` this CPU does not
/// run falls back to the portable kernel.
///
/// # Safety
/// As [`sgemm`].
#[allow(clippy::too_many_arguments)]
pub unsafe fn sgemm_on(
    isa: Isa,
    m: usize,
    n: usize,
    k: usize,
    alpha: f32,
    a: MatRef,
    b: MatRef,
    beta: f32,
    c: MatMut,
) {
    if m == 0 || n == 0 || k == 0 {
        return;
    }
    let g = Gemm {
        m,
        n,
        k,
        alpha,
        a,
        b,
        beta,
        c,
    };
    PACKING.with(|packing| {
        let mut packing = packing.borrow_mut();
        if packing.len() < PACK_FLOATS {
            *packing = vec![0.0; PACK_FLOATS];
        }
        let offset = packing.as_ptr().align_offset(64).min(16);
        let pack = packing[offset..].as_mut_ptr();
        match isa {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 if isa.available() => gemm_avx512(&g, pack),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 if isa.available() => gemm_avx2(&g, pack),
            _ => gemm::<Portable, 4, 2>(&g, pack),
        }
    });
}

/// One call's operands.
struct Gemm {
    m: usize,
    n: usize,
    k: usize,
    alpha: f32,
    a: MatRef,
    b: MatRef,
    beta: f32,
    c: MatMut,
}

/// A SIMD register of `LANES` floats, as the microkernels (this GEMM's, the direct
/// convolution's) use it.
pub(super) trait Lanes {
    type R: Copy;
    const LANES: usize;
    unsafe fn zero() -> Self::R;
    unsafe fn splat(x: f32) -> Self::R;
    unsafe fn load(p: *const f32) -> Self::R;
    unsafe fn store(p: *mut f32, v: Self::R);
    unsafe fn mul(a: Self::R, b: Self::R) -> Self::R;
    /// `a * b + c` with one rounding.
    unsafe fn fma(a: Self::R, b: Self::R, c: Self::R) -> Self::R;
}

/// The scalar form of [`Lanes::fma`] (edge tiles), the same rounding.
#[inline(always)]
pub(super) fn fma1(a: f32, b: f32, c: f32) -> f32 {
    a.mul_add(b, c)
}

pub(super) struct Portable;

impl Lanes for Portable {
    type R = [f32; 8];
    const LANES: usize = 8;
    #[inline(always)]
    unsafe fn zero() -> Self::R {
        [0.0; 8]
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> Self::R {
        [x; 8]
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self::R {
        p.cast::<[f32; 8]>().read_unaligned()
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: Self::R) {
        p.cast::<[f32; 8]>().write_unaligned(v)
    }
    #[inline(always)]
    unsafe fn mul(a: Self::R, b: Self::R) -> Self::R {
        std::array::from_fn(|i| a[i] * b[i])
    }
    #[inline(always)]
    unsafe fn fma(a: Self::R, b: Self::R, c: Self::R) -> Self::R {
        std::array::from_fn(|i| fma1(a[i], b[i], c[i]))
    }
}

// The x86 kernels (not an inline module: its `use super::` would read as an import of
// native/mod.rs to the repository's import-circle check).
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// A [`Lanes`] register type of `std::arch`, from its intrinsics.
macro_rules! x86_lanes {
    ($name:ident, $reg:ty, $lanes:expr, $zero:ident, $splat:ident, $load:ident, $store:ident,
     $mul:ident, $fma:ident) => {
        #[cfg(target_arch = "x86_64")]
        pub(super) struct $name;

        #[cfg(target_arch = "x86_64")]
        impl Lanes for $name {
            type R = $reg;
            const LANES: usize = $lanes;
            #[inline(always)]
            unsafe fn zero() -> $reg {
                $zero()
            }
            #[inline(always)]
            unsafe fn splat(x: f32) -> $reg {
                $splat(x)
            }
            #[inline(always)]
            unsafe fn load(p: *const f32) -> $reg {
                $load(p)
            }
            #[inline(always)]
            unsafe fn store(p: *mut f32, v: $reg) {
                $store(p, v)
            }
            #[inline(always)]
            unsafe fn mul(a: $reg, b: $reg) -> $reg {
                $mul(a, b)
            }
            #[inline(always)]
            unsafe fn fma(a: $reg, b: $reg, c: $reg) -> $reg {
                $fma(a, b, c)
            }
        }
    };
}

x86_lanes!(
    Avx2,
    __m256,
    8,
    _mm256_setzero_ps,
    _mm256_set1_ps,
    _mm256_loadu_ps,
    _mm256_storeu_ps,
    _mm256_mul_ps,
    _mm256_fmadd_ps
);
x86_lanes!(
    Avx512,
    __m512,
    16,
    _mm512_setzero_ps,
    _mm512_set1_ps,
    _mm512_loadu_ps,
    _mm512_storeu_ps,
    _mm512_mul_ps,
    _mm512_fmadd_ps
);

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn gemm_avx2(g: &Gemm, pack: *mut f32) {
    gemm::<Avx2, 4, 2>(g, pack)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn gemm_avx512(g: &Gemm, pack: *mut f32) {
    gemm::<Avx512, 8, 2>(g, pack)
}

/// The blocked loops around the microkernel: tiles of MR x (NV vectors) over packed
/// panels; `pack` holds [`PACK_FLOATS`] floats. A row-major B under one block of A's rows
/// (the usual case) is read in place, not packed: only its last, partial panel is. Taller
/// products pack it (each panel then serves several blocks, and rows 4 KB apart would
/// share L1 sets).
#[inline(always)]
unsafe fn gemm<V: Lanes, const MR: usize, const NV: usize>(g: &Gemm, pack: *mut f32) {
    let nr = NV * V::LANES;
    let (a_pack, b_pack) = (pack, pack.add(MC * KC));
    let b_in_place = g.b.cs == 1 && g.m <= MC;
    for jc in (0..g.n).step_by(NC) {
        let nc = NC.min(g.n - jc);
        let full_panels = nc / nr * nr;
        for pc in (0..g.k).step_by(KC) {
            let kc = KC.min(g.k - pc);
            let b = g.b.ptr.offset(pc as isize * g.b.rs + jc as isize * g.b.cs);
            if b_in_place {
                if full_panels < nc {
                    let last = b.add(full_panels);
                    pack_b(kc, nc - full_panels, nr, last, g.b.rs, 1, b_pack);
                }
            } else {
                pack_b(kc, nc, nr, b, g.b.rs, g.b.cs, b_pack);
            }
            let beta = if pc == 0 { g.beta } else { 1.0 };
            for ic in (0..g.m).step_by(MC) {
                let mc = MC.min(g.m - ic);
                let a = g.a.ptr.offset(ic as isize * g.a.rs + pc as isize * g.a.cs);
                pack_a::<MR>(kc, mc, a, g.a.rs, g.a.cs, a_pack);
                for jr in (0..nc).step_by(nr) {
                    let panel = match (b_in_place, jr < full_panels) {
                        (true, true) => (b.add(jr), g.b.rs),
                        (true, false) => (b_pack as *const f32, nr as isize),
                        (false, _) => (b_pack.add(jr * kc) as *const f32, nr as isize),
                    };
                    for ir in (0..mc).step_by(MR) {
                        let c = g
                            .c
                            .ptr
                            .offset((ic + ir) as isize * g.c.rs + (jc + jr) as isize * g.c.cs);
                        tile::<V, MR, NV>(
                            kc,
                            a_pack.add(ir * kc),
                            panel,
                            g.alpha,
                            beta,
                            (c, g.c.rs, g.c.cs),
                            (MR.min(mc - ir), nr.min(nc - jr)),
                        );
                    }
                }
            }
        }
    }
}

/// B's kc x nc block as panels of `nr` columns, each kc rows of `nr` floats, the last one
/// zero-padded.
#[inline(always)]
unsafe fn pack_b(
    kc: usize,
    nc: usize,
    nr: usize,
    b: *const f32,
    rs: isize,
    cs: isize,
    out: *mut f32,
) {
    for j0 in (0..nc).step_by(nr) {
        let cols = nr.min(nc - j0);
        let panel = out.add(j0 * kc);
        for p in 0..kc {
            let src = b.offset(p as isize * rs + j0 as isize * cs);
            let dst = panel.add(p * nr);
            if cs == 1 {
                std::ptr::copy_nonoverlapping(src, dst, cols);
            } else {
                for j in 0..cols {
                    *dst.add(j) = *src.offset(j as isize * cs);
                }
            }
            for j in cols..nr {
                *dst.add(j) = 0.0;
            }
        }
    }
}

/// A's mc x kc block as panels of MR rows, each kc columns of MR floats, the last one
/// zero-padded.
#[inline(always)]
unsafe fn pack_a<const MR: usize>(
    kc: usize,
    mc: usize,
    a: *const f32,
    rs: isize,
    cs: isize,
    out: *mut f32,
) {
    for i0 in (0..mc).step_by(MR) {
        let rows = MR.min(mc - i0);
        let panel = out.add(i0 * kc);
        if rows == MR && rs == 1 {
            // A transposed: MR consecutive floats per column.
            for p in 0..kc {
                let src = a.offset(i0 as isize + p as isize * cs);
                std::ptr::copy_nonoverlapping(src, panel.add(p * MR), MR);
            }
            continue;
        }
        for i in 0..MR {
            if i < rows {
                let src = a.offset((i0 + i) as isize * rs);
                for p in 0..kc {
                    *panel.add(p * MR + i) = *src.offset(p as isize * cs);
                }
            } else {
                for p in 0..kc {
                    *panel.add(p * MR + i) = 0.0;
                }
            }
        }
    }
}

/// One MR x (NV vectors) tile of C from a packed A panel and a B panel (row p of it at
/// `b + p * b_rs`); `rows` x `cols` of it are inside C.
#[inline(always)]
unsafe fn tile<V: Lanes, const MR: usize, const NV: usize>(
    kc: usize,
    a: *const f32,
    (b, b_rs): (*const f32, isize),
    alpha: f32,
    beta: f32,
    (c, rs, cs): (*mut f32, isize, isize),
    (rows, cols): (usize, usize),
) {
    let nr = NV * V::LANES;
    let mut acc = [[V::zero(); NV]; MR];
    for p in 0..kc {
        let mut bv = [V::zero(); NV];
        for (v, reg) in bv.iter_mut().enumerate() {
            *reg = V::load(b.offset(p as isize * b_rs).add(v * V::LANES));
        }
        for (i, row) in acc.iter_mut().enumerate() {
            let av = V::splat(*a.add(p * MR + i));
            for (reg, bv) in row.iter_mut().zip(&bv) {
                *reg = V::fma(av, *bv, *reg);
            }
        }
    }
    if rows == MR && cols == nr && cs == 1 {
        let alphav = V::splat(alpha);
        let betav = V::splat(beta);
        for (i, row) in acc.iter().enumerate() {
            let c_row = c.offset(i as isize * rs);
            for (v, reg) in row.iter().enumerate() {
                let at = c_row.add(v * V::LANES);
                let out = if beta == 0.0 {
                    V::mul(alphav, *reg)
                } else {
                    V::fma(alphav, *reg, V::mul(V::load(at), betav))
                };
                V::store(at, out);
            }
        }
        return;
    }
    // The edge: the same arithmetic per element, from the accumulators in memory (row i,
    // column j at i * nr + j).
    let sums = acc.as_ptr().cast::<f32>();
    for i in 0..rows {
        for j in 0..cols {
            let ab = *sums.add(i * nr + j);
            let at = c.offset(i as isize * rs + j as isize * cs);
            *at = if beta == 0.0 {
                alpha * ab
            } else {
                fma1(alpha, ab, beta * *at)
            };
        }
    }
}

/// A raw pointer that tiles running on several threads write through, each to its own
/// disjoint part of one output.
#[derive(Debug, Clone, Copy)]
pub struct SharedOut(pub *mut f32);

// SAFETY: the kernels hand each tile a disjoint region of the output; no two threads
// write the same element and nothing reads the output while the tiles run.
unsafe impl Send for SharedOut {}
unsafe impl Sync for SharedOut {}

impl SharedOut {
    pub fn new(out: &mut [f32]) -> Self {
        SharedOut(out.as_mut_ptr())
    }

    /// The pointer (a method, so that closures capture the `Sync` wrapper, not the field).
    pub fn ptr(&self) -> *mut f32 {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Odd shapes and strides (edges in every direction, k over two blocks, transposed
    /// operands, beta 0, 1 and 0.5): every kernel this CPU runs against a plain triple loop
    /// with the documented arithmetic, bit for bit.
    #[test]
    fn every_kernel_computes_the_documented_sums() {
        let shapes = [(1, 1, 1), (5, 23, 7), (9, 33, 300), (17, 50, 513), (100, 1030, 3)];
        for &(m, n, k) in &shapes {
            for &(trans_a, trans_b) in &[(false, false), (true, false), (false, true)] {
                for &(alpha, beta) in &[(1.0f32, 0.0f32), (0.37, 1.0), (1.0, 0.5)] {
                    let a: Vec<f32> = (0..m * k).map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.013).collect();
                    let b: Vec<f32> = (0..k * n).map(|i| ((i * 53 % 97) as f32 - 48.0) * 0.021).collect();
                    let c0: Vec<f32> = (0..m * n).map(|i| (i % 13) as f32 * 0.1).collect();
                    let (a_rs, a_cs) = if trans_a { (1, m as isize) } else { (k as isize, 1) };
                    let (b_rs, b_cs) = if trans_b { (1, k as isize) } else { (n as isize, 1) };
                    let at = |r: usize, p: usize| a[(r as isize * a_rs + p as isize * a_cs) as usize];
                    let bt = |p: usize, j: usize| b[(p as isize * b_rs + j as isize * b_cs) as usize];
                    let mut want = c0.clone();
                    for r in 0..m {
                        for j in 0..n {
                            for (block, p0) in (0..k).step_by(KC).enumerate() {
                                let mut sum = 0.0f32;
                                for p in p0..(p0 + KC).min(k) {
                                    sum = at(r, p).mul_add(bt(p, j), sum);
                                }
                                let beta = if block == 0 { beta } else { 1.0 };
                                let c = &mut want[r * n + j];
                                *c = if beta == 0.0 { alpha * sum } else { alpha.mul_add(sum, beta * *c) };
                            }
                        }
                    }
                    for isa in [Isa::Portable, Isa::Avx2, Isa::Avx512] {
                        if !isa.available() {
                            continue;
                        }
                        let mut c = c0.clone();
                        // SAFETY: the views address the vectors above at their sizes.
                        unsafe {
                            sgemm_on(
                                isa,
                                m,
                                n,
                                k,
                                alpha,
                                MatRef { ptr: a.as_ptr(), rs: a_rs, cs: a_cs },
                                MatRef { ptr: b.as_ptr(), rs: b_rs, cs: b_cs },
                                beta,
                                MatMut { ptr: c.as_mut_ptr(), rs: n as isize, cs: 1 },
                            );
                        }
                        let differ = c.iter().zip(&want).filter(|(x, y)| x.to_bits() != y.to_bits()).count();
                        assert_eq!(
                            differ, 0,
                            "{isa:?} {m}x{n}x{k} trans {trans_a}/{trans_b} alpha {alpha} beta {beta}: {differ} elements differ"
                        );
                    }
                }
            }
        }
    }

    /// With alpha 1 the engine's bits are matrixmultiply's (the crate it replaced) on FMA
    /// machines, whatever the shape, strides or beta: what was measured with it still holds.
    #[test]
    fn alpha_one_products_are_the_replaced_crates_bits() {
        if !Isa::Avx2.available() {
            eprintln!("skipped: matrixmultiply fuses multiply-adds only with AVX2 + FMA");
            return;
        }
        for &(m, n, k) in &[(16, 256, 144), (64, 96, 32), (8, 64, 256), (33, 270, 600), (3, 5, 2)] {
            for &(beta, trans_b) in &[(0.0f32, false), (1.0, false), (0.0, true)] {
                let a: Vec<f32> = (0..m * k).map(|i| ((i * 29 % 89) as f32 - 44.0) * 0.017).collect();
                let b: Vec<f32> = (0..k * n).map(|i| ((i * 31 % 83) as f32 - 41.0) * 0.019).collect();
                let c0: Vec<f32> = (0..m * n).map(|i| (i % 17) as f32 * 0.05).collect();
                let (b_rs, b_cs) = if trans_b { (1, k as isize) } else { (n as isize, 1) };
                let (mut ours, mut theirs) = (c0.clone(), c0.clone());
                // SAFETY: the views address the vectors above at their sizes.
                unsafe {
                    sgemm_beta(
                        m,
                        n,
                        k,
                        1.0,
                        MatRef { ptr: a.as_ptr(), rs: k as isize, cs: 1 },
                        MatRef { ptr: b.as_ptr(), rs: b_rs, cs: b_cs },
                        beta,
                        MatMut { ptr: ours.as_mut_ptr(), rs: n as isize, cs: 1 },
                    );
                    matrixmultiply::sgemm(
                        m, k, n, 1.0, a.as_ptr(), k as isize, 1, b.as_ptr(), b_rs, b_cs, beta,
                        theirs.as_mut_ptr(), n as isize, 1,
                    );
                }
                let differ = ours.iter().zip(&theirs).filter(|(x, y)| x.to_bits() != y.to_bits()).count();
                assert_eq!(differ, 0, "{m}x{n}x{k} beta {beta} trans_b {trans_b}: {differ} elements differ");
            }
        }
    }

    /// A column-strided C (the edge path's scalar stores everywhere) equals the row-major one.
    #[test]
    fn a_strided_output_gets_the_same_values() {
        let (m, n, k) = (7, 19, 40);
        let a: Vec<f32> = (0..m * k).map(|i| (i % 11) as f32 * 0.3 - 1.0).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i % 7) as f32 * 0.2 - 0.5).collect();
        let (mut row_major, mut col_major) = (vec![0.0; m * n], vec![0.0; m * n]);
        // SAFETY: the views address the vectors above at their sizes.
        unsafe {
            let (a, b) = (
                MatRef { ptr: a.as_ptr(), rs: k as isize, cs: 1 },
                MatRef { ptr: b.as_ptr(), rs: n as isize, cs: 1 },
            );
            sgemm(m, n, k, 1.0, a, b, MatMut { ptr: row_major.as_mut_ptr(), rs: n as isize, cs: 1 });
            sgemm(m, n, k, 1.0, a, b, MatMut { ptr: col_major.as_mut_ptr(), rs: 1, cs: m as isize });
        }
        for r in 0..m {
            for j in 0..n {
                assert_eq!(row_major[r * n + j].to_bits(), col_major[j * m + r].to_bits());
            }
        }
    }
}
