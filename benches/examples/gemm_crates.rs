//! The engine's own GEMM (engine/src/native/gemm.rs) beside the two SIMD GEMM crates on the
//! network's real product shapes, one thread each (the native backend calls its GEMM
//! single-threaded, tile by tile, and spreads tiles over rayon):
//! `cargo run --release -p embodied-diffusion-benches --example gemm_crates`.
//! Shapes are (m, n, k) of C[m, n] = A[m, k] B[k, n] with row-major operands, plus the
//! attention products in the layouts the backend uses.

use std::time::Instant;

use embodied_diffusion::native::gemm::{self as engine_gemm, MatMut, MatRef};

/// Best seconds per call over 5 rounds of >= 50 ms each.
fn seconds(mut f: impl FnMut()) -> f64 {
    f();
    (0..5)
        .map(|_| {
            let t = Instant::now();
            let mut calls = 0;
            while t.elapsed().as_secs_f64() < 0.05 {
                f();
                calls += 1;
            }
            t.elapsed().as_secs_f64() / calls as f64
        })
        .fold(f64::MAX, f64::min)
}

fn main() {
    let shapes = [
        (
            16,
            256,
            144,
            "conv tile: 16 -> 16 channels, 3x3 im2col, 256 px",
        ),
        (16, 256, 288, "conv tile: 32 -> 16 channels, 3x3 im2col"),
        (32, 256, 288, "conv tile: 32 -> 32 channels, 3x3 im2col"),
        (
            16,
            264,
            16,
            "conv tap: 16 -> 16 channels, one tap of 4 padded rows",
        ),
        (64, 256, 576, "student conv tile: 64 -> 64 channels"),
        (64, 96, 32, "linear tile: 64 tokens, C 32 -> qkv"),
        (64, 192, 64, "ViT qkv tile: 64 tokens, D 64"),
        (
            64,
            256,
            8,
            "attention S tile: 64 queries x 256 keys, head 8",
        ),
        (
            8,
            64,
            256,
            "attention O^T tile: head 8 x 64 queries, 256 keys",
        ),
        (
            64,
            1024,
            8,
            "attention S tile: 64 queries x 1024 keys, head 8 (paper)",
        ),
        (8, 64, 1024, "attention O^T tile: head 8, 1024 keys (paper)"),
        (1024, 1024, 1024, "square 1024 (the practical peak)"),
    ];
    println!(
        "| shape (m x n x k) | what | engine ({:?}) GFLOP/s | engine (Avx2) GFLOP/s | matrixmultiply GFLOP/s | gemm GFLOP/s |",
        engine_gemm::Isa::detected()
    );
    println!("| --- | --- | --- | --- | --- | --- |");
    for (m, n, k, what) in shapes {
        let a: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.1).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 * 0.1).collect();
        let mut c = vec![0f32; m * n];
        let flops = 2.0 * (m * n * k) as f64;
        let mut engine_on = |isa: engine_gemm::Isa| {
            // SAFETY: the operands are contiguous row-major buffers of the given sizes.
            seconds(|| unsafe {
                engine_gemm::sgemm_on(
                    isa,
                    m,
                    n,
                    k,
                    1.0,
                    MatRef {
                        ptr: a.as_ptr(),
                        rs: k as isize,
                        cs: 1,
                    },
                    MatRef {
                        ptr: b.as_ptr(),
                        rs: n as isize,
                        cs: 1,
                    },
                    0.0,
                    MatMut {
                        ptr: c.as_mut_ptr(),
                        rs: n as isize,
                        cs: 1,
                    },
                )
            })
        };
        let ours = engine_on(engine_gemm::Isa::detected());
        let avx2 = engine_on(engine_gemm::Isa::Avx2);
        // SAFETY: as above.
        let mm = seconds(|| unsafe {
            matrixmultiply::sgemm(
                m,
                k,
                n,
                1.0,
                a.as_ptr(),
                k as isize,
                1,
                b.as_ptr(),
                n as isize,
                1,
                0.0,
                c.as_mut_ptr(),
                n as isize,
                1,
            )
        });
        let gm = seconds(|| unsafe {
            gemm::gemm(
                m,
                n,
                k,
                c.as_mut_ptr(),
                1,
                n as isize,
                false,
                a.as_ptr(),
                1,
                k as isize,
                b.as_ptr(),
                1,
                n as isize,
                0.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            )
        });
        println!(
            "| {m} x {n} x {k} | {what} | {:.1} | {:.1} | {:.1} | {:.1} |",
            flops / ours / 1e9,
            flops / avx2 / 1e9,
            flops / mm / 1e9,
            flops / gm / 1e9
        );
    }
}
