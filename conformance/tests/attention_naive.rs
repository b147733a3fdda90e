//! Split-KV attention against a naive softmax(Q K^T / sqrt(d)) V in f64, written here from
//! the definition (not the online-softmax, split and combine algorithm that the kernels and
//! their mirror share), on the GPU, the native backend and the CPU mirror. The cases put the
//! key count on each side of every split boundary (one split, exactly full splits, a last
//! split with one key, many splits) for head widths from 4 to 128; the test checks that they
//! reach those configurations.

use std::collections::BTreeSet;

use embodied_diffusion::ops::attention_splits;
use embodied_diffusion_conformance::cases::AttentionCase;
use embodied_diffusion_conformance::{
    assert_close, gpu, native_pool, run_cpu, run_gpu, run_native, seed_for, Input,
};

/// softmax(scale q k^T) v per batch entry and head, in f64, from the case's inputs.
fn naive(c: &AttentionCase, x: &[Input]) -> Vec<f32> {
    let w = c.heads * c.head_dim;
    // (tensor, offset, row stride, batch stride) of q, k, v.
    let (q, k, v) = if c.fused_qkv {
        let d = &x[0].data;
        let bs = c.q_len * 3 * w;
        ((d, 0, 3 * w, bs), (d, w, 3 * w, bs), (d, 2 * w, 3 * w, bs))
    } else {
        let kv_bs = if c.broadcast_kv { 0 } else { c.kv_len * w };
        (
            (&x[0].data, 0, w, c.q_len * w),
            (&x[1].data, 0, w, kv_bs),
            (&x[2].data, 0, w, kv_bs),
        )
    };
    let at = |t: &(&Vec<f32>, usize, usize, usize), b: usize, row: usize, col: usize| {
        t.0[t.1 + b * t.3 + row * t.2 + col] as f64
    };
    let scale = 1.0 / (c.head_dim as f64).sqrt();
    let mut out = vec![0.0f32; c.batch * c.q_len * w];
    let mut scores = vec![0.0f64; c.kv_len];
    for b in 0..c.batch {
        for h in 0..c.heads {
            let col = h * c.head_dim;
            for i in 0..c.q_len {
                for (j, s) in scores.iter_mut().enumerate() {
                    *s = (0..c.head_dim)
                        .map(|d| at(&q, b, i, col + d) * at(&k, b, j, col + d))
                        .sum::<f64>()
                        * scale;
                }
                let max = scores.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                let denom: f64 = scores.iter().map(|s| (s - max).exp()).sum();
                for d in 0..c.head_dim {
                    let num: f64 = scores
                        .iter()
                        .enumerate()
                        .map(|(j, s)| (s - max).exp() * at(&v, b, j, col + d))
                        .sum();
                    out[(b * c.q_len + i) * w + col + d] = (num / denom) as f32;
                }
            }
        }
    }
    out
}

/// (splits, keys per split) that the kernels use for a case.
fn split_of(c: &AttentionCase) -> (usize, usize) {
    attention_splits(c.head_dim, c.kv_len)
}

#[test]
fn split_kv_attention_matches_naive_softmax_in_f64() {
    let seed = seed_for("attention vs naive");
    let base = AttentionCase {
        batch: 2,
        heads: 2,
        q_len: 70,
        ..AttentionCase::BASE
    };
    let mut cases = Vec::new();
    for head_dim in [4, 8, 16, 40, 64, 128] {
        let (_, per) = split_of(&AttentionCase {
            head_dim,
            kv_len: 1,
            ..base
        });
        for kv_len in [
            1,
            per - 1,
            per,
            per + 1,
            per + per / 2,
            2 * per,
            3 * per + 7,
        ] {
            cases.push(AttentionCase {
                head_dim,
                kv_len,
                ..base
            });
        }
    }
    // The engine's long sequences: DINOv2's 1370 tokens (37 x 37 + 1) in fused self-
    // attention, and 4096 map cells with a context broadcast over the batch.
    cases.push(AttentionCase {
        batch: 1,
        heads: 2,
        head_dim: 32,
        q_len: 1370,
        kv_len: 1370,
        fused_qkv: true,
        ..base
    });
    cases.push(AttentionCase {
        batch: 3,
        heads: 1,
        head_dim: 8,
        q_len: 65,
        kv_len: 4096,
        broadcast_kv: true,
        ..base
    });

    let mut reached = BTreeSet::new();
    for (i, c) in cases.iter().enumerate() {
        let s = seed.wrapping_add(i as u32);
        let (splits, per) = split_of(c);
        let last = c.kv_len - (splits - 1) * per;
        reached.insert(match (splits, last) {
            (1, _) => "one split",
            (_, 1) => "a last split of one key",
            (_, l) if l == per => "full splits only",
            (2, _) => "two splits, the last partial",
            _ => "three or more splits, the last partial",
        });
        let inputs = c.inputs(s, 1.0);
        let want = naive(c, &inputs);
        let what = format!("attention {c:?} ({splits} splits of {per} keys)");
        for (on, got) in [
            ("gpu", run_gpu(&gpu(), &what, &inputs, |be, x| c.run(be, x))),
            (
                "native",
                run_native(&native_pool(0), &what, &inputs, |be, x| c.run(be, x)),
            ),
            ("cpu mirror", run_cpu(&what, &inputs, |be, x| c.run(be, x))),
        ] {
            assert_close(&format!("{what} on {on}"), s, &got[0], &want, 1e-5);
        }
    }
    assert_eq!(
        reached.len(),
        5,
        "the cases must reach every split configuration: {reached:?}"
    );
}
