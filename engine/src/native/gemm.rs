//! The one place the native backend calls its GEMM crate: `matrixmultiply`, chosen over
//! `gemm` by measurement (`benches/examples/gemm_crates.rs`, BENCHMARKS.md): `gemm` with
//! its AVX-512 kernels is faster per call on most tile shapes, but the whole inference on
//! two threads was within 2-5%, and `matrixmultiply` is the lighter dependency. Attention
//! with small heads has its own fused kernel (`small_heads`).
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
    matrixmultiply::sgemm(
        m, k, n, alpha, a.ptr, a.rs, a.cs, b.ptr, b.rs, b.cs, beta, c.ptr, c.rs, c.cs,
    );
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
    matrixmultiply::sgemm(
        m, k, n, alpha, a.ptr, a.rs, a.cs, b.ptr, b.rs, b.cs, 0.0, c.ptr, c.rs, c.cs,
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
