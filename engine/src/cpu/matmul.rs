use super::common::activate;
use crate::ops::{Activation, MatmulParams};

/// CPU mirror of `shaders/matmul.wgsl::matmul` (same fma order over k).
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
    let (m, n, k) = (p.m as usize, p.n as usize, p.k as usize);
    let (lda, ldb, ldc, ldr) = (
        p.lda as usize,
        p.ldb as usize,
        p.ldc as usize,
        p.ldr as usize,
    );
    for batch in 0..p.batch as usize {
        let a_base = batch * p.a_batch_stride as usize;
        let b_base = batch * p.b_batch_stride as usize;
        for row in 0..m {
            for col in 0..n {
                let mut acc = 0.0f32;
                for kk in 0..k {
                    let av = if trans_a {
                        a[a_base + kk * lda + row]
                    } else {
                        a[a_base + row * lda + kk]
                    };
                    let bv = if trans_b {
                        b[b_base + col * ldb + kk]
                    } else {
                        b[b_base + kk * ldb + col]
                    };
                    acc = av.mul_add(bv, acc);
                }
                let mut v = p.alpha * acc;
                if let Some(bias) = bias {
                    v += bias[if row_bias { row } else { col }];
                }
                v = activate(v, act);
                if let Some(residual) = residual {
                    let s = scale.map_or(1.0, |s| s[col]);
                    v = residual[batch * p.r_batch_stride as usize + row * ldr + col] + s * v;
                }
                c[batch * p.c_batch_stride as usize + row * ldc + col] = v;
            }
        }
    }
}
