//! The one place the native backend calls its GEMM crate: `gemm` with its AVX-512 kernels
//! (`x86-v4`, chosen at run time; AVX2 / FMA, NEON or scalar elsewhere), chosen over
//! `matrixmultiply` (AVX2 at most) by measurement on the network's shapes
//! (`benches/examples/gemm_crates.rs`, BENCHMARKS.md). Attention with small heads has its
//! own fused kernel (`small_heads`).
//!
//! Every call is single-threaded: the native kernels split their work into tiles of fixed
//! size and spread the tiles over rayon's pool. Each output element is then summed over k by
//! the same microkernel in the same order whatever the thread count, so results are
//! identical seed for seed on 1 or 16 threads.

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

/// `c = alpha * a @ b + beta * c` for an m x k `a` and a k x n `b` (with beta 0, c is
/// only written).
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
    if m == 0 || n == 0 || k == 0 {
        return;
    }
    product(m, n, k, alpha, a, b, Some(beta), c);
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
    product(m, n, k, alpha, a, b, None, c);
}

/// The crate call: `c = alpha * a @ b (+ beta * c)`, on the calling thread.
#[allow(clippy::too_many_arguments)]
#[inline]
unsafe fn product(
    m: usize,
    n: usize,
    k: usize,
    alpha: f32,
    a: MatRef,
    b: MatRef,
    beta: Option<f32>,
    c: MatMut,
) {
    // gemm computes dst = alpha * dst + beta * lhs @ rhs, dst read only with read_dst.
    gemm::gemm(
        m,
        n,
        k,
        c.ptr,
        c.cs,
        c.rs,
        beta.is_some(),
        a.ptr,
        a.cs,
        a.rs,
        b.ptr,
        b.cs,
        b.rs,
        beta.unwrap_or(0.0),
        alpha,
        false,
        false,
        false,
        gemm::Parallelism::None,
    );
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
