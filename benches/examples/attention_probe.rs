//! One attention head of the paper preset's UNet (1024 tokens at 32x32, head dimension 8;
//! 256 tokens at 16x16, head dimension 16), one thread: the native backend's fused
//! small-head kernel part by part, against the same head as two `matrixmultiply` products
//! around the same softmax (the route wide heads take):
//! `cargo run --release -p embodied-diffusion-benches --example attention_probe`.

use std::time::Instant;

use embodied_diffusion::native::gemm::{sgemm, MatMut, MatRef};
use embodied_diffusion::native::math::{exp_sum, row_max};
use embodied_diffusion::native::small_heads::{
    block_scores, block_values, MAX_HEAD_DIM, QUERY_BLOCK,
};

/// Best of `reps` timings of `f`, in microseconds.
fn best_us(reps: usize, mut f: impl FnMut()) -> f64 {
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e6
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    println!("| tokens | head dim | fused: scores | exp + sum | P V | total | GEMM route: Q K^T | softmax | P V | total |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for (tokens, dh) in [(1024usize, 8usize), (256, 16)] {
        let fill = |n: usize| -> Vec<f32> {
            (0..n)
                .map(|i| ((i * 37 % 101) as f32) / 101.0 - 0.5)
                .collect()
        };
        let (q, k, v) = (fill(tokens * dh), fill(tokens * dh), fill(tokens * dh));
        let scale = 1.0 / (dh as f32).sqrt();
        // Fused kernel: keys and values dimension-major, queries in blocks.
        let kt: Vec<f32> = (0..dh * tokens)
            .map(|i| k[(i % tokens) * dh + i / tokens])
            .collect();
        let vt: Vec<f32> = (0..dh * tokens)
            .map(|i| v[(i % tokens) * dh + i / tokens])
            .collect();
        let mut scores = vec![0.0f32; QUERY_BLOCK * tokens];
        let mut out = [[0.0f32; MAX_HEAD_DIM]; QUERY_BLOCK];
        let blocks = tokens / QUERY_BLOCK;
        let mut max = [0.0; QUERY_BLOCK];
        let fused_scores = best_us(5, || {
            for b in 0..blocks {
                max = block_scores(
                    &q[b * QUERY_BLOCK * dh..],
                    &kt,
                    dh,
                    tokens,
                    scale,
                    &mut scores,
                );
            }
        });
        let kept = scores.clone();
        let copy = best_us(5, || {
            for _ in 0..blocks {
                scores.copy_from_slice(&kept);
            }
        });
        let fused_exp = best_us(5, || {
            for _ in 0..blocks {
                scores.copy_from_slice(&kept);
                for (row, m) in scores.chunks_exact_mut(tokens).zip(max) {
                    std::hint::black_box(exp_sum(row, m));
                }
            }
        }) - copy;
        let fused_values = best_us(5, || {
            for _ in 0..blocks {
                block_values(&scores, &vt, dh, tokens, &mut out);
            }
        });
        // GEMM route, in 256-query tiles as the wide-head path runs.
        let rows = 256.min(tokens);
        let mut s = vec![0.0f32; rows * tokens];
        let mut o = vec![0.0f32; tokens * dh];
        let tiles = tokens / rows;
        // SAFETY (both closures): every view lies inside its vector for these sizes.
        let gemm_scores = best_us(5, || unsafe {
            for t in 0..tiles {
                sgemm(
                    rows,
                    tokens,
                    dh,
                    scale,
                    MatRef {
                        ptr: q.as_ptr().add(t * rows * dh),
                        rs: dh as isize,
                        cs: 1,
                    },
                    MatRef {
                        ptr: k.as_ptr(),
                        rs: 1,
                        cs: dh as isize,
                    },
                    MatMut {
                        ptr: s.as_mut_ptr(),
                        rs: tokens as isize,
                        cs: 1,
                    },
                );
            }
        });
        let kept = s.clone();
        let copy = best_us(5, || {
            for _ in 0..tiles {
                s.copy_from_slice(&kept);
            }
        });
        let gemm_softmax = best_us(5, || {
            for _ in 0..tiles {
                s.copy_from_slice(&kept);
                for row in s.chunks_exact_mut(tokens) {
                    std::hint::black_box(exp_sum(row, row_max(row)));
                }
            }
        }) - copy;
        let gemm_values = best_us(5, || unsafe {
            for t in 0..tiles {
                sgemm(
                    rows,
                    dh,
                    tokens,
                    1.0,
                    MatRef {
                        ptr: s.as_ptr(),
                        rs: tokens as isize,
                        cs: 1,
                    },
                    MatRef {
                        ptr: v.as_ptr(),
                        rs: dh as isize,
                        cs: 1,
                    },
                    MatMut {
                        ptr: o.as_mut_ptr().add(t * rows * dh),
                        rs: dh as isize,
                        cs: 1,
                    },
                );
            }
        });
        let us = |x: f64| format!("{x:.0} us");
        println!(
            "| {tokens} | {dh} | {} | {} | {} | {} | {} | {} | {} | {} |",
            us(fused_scores),
            us(fused_exp),
            us(fused_values),
            us(fused_scores + fused_exp + fused_values),
            us(gemm_scores),
            us(gemm_softmax),
            us(gemm_values),
            us(gemm_scores + gemm_softmax + gemm_values),
        );
        std::hint::black_box((&out, &o));
    }
}
