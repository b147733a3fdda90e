//! The native CPU backend against the CPU mirror, op by op, on fresh random inputs at shapes
//! that cross the native tiles (64 x 256 matmul tiles, 256-pixel conv tiles, 64-query
//! attention tiles); and the same bits on 1, 2 and 3 threads.

use std::sync::{Arc, OnceLock};

use embodied_diffusion::ops::{
    self, Activation, Backend, BinaryOp, GoalParams, GoalRequest, Noise, GOAL_REQUEST_FLOATS,
    STEP_COEFFICIENT_FLOATS,
};
use embodied_diffusion::sampler::{
    step_coefficients, PredictionType, SamplerKind, SchedulerConfig,
};
use embodied_diffusion_conformance::cases::{AttentionCase, ConvCase, MatmulCase};
use embodied_diffusion_conformance::{
    assert_close, native_pool, run_cpu, run_native, seed_for, Input,
};

const TOL: f64 = 1e-5;

fn pools() -> &'static [Arc<rayon::ThreadPool>] {
    static POOLS: OnceLock<Vec<Arc<rayon::ThreadPool>>> = OnceLock::new();
    POOLS.get_or_init(|| [1, 2, 3].into_iter().map(native_pool).collect())
}

/// Runs a case written once for any backend on the mirror and on the native backend at
/// every thread count: native within `tol` of the mirror, and bit-identical across threads.
macro_rules! check {
    ($what:expr, $seed:expr, $inputs:expr, $tol:expr, |$be:ident, $x:ident| $body:expr) => {{
        let (what, inputs): (String, &[Input]) = ($what, &$inputs);
        let want = run_cpu(&what, inputs, |$be, $x| $body);
        let mut runs: Vec<Vec<Vec<f32>>> = pools()
            .iter()
            .map(|p| run_native(p, &what, inputs, |$be, $x| $body))
            .collect();
        for (k, w) in want.iter().enumerate() {
            assert_close(&format!("{what} output {k}"), $seed, &runs[0][k], w, $tol);
        }
        for (t, run) in runs.iter().enumerate().skip(1) {
            for (k, (a, b)) in run.iter().zip(&runs[0]).enumerate() {
                let differ = a
                    .iter()
                    .zip(b)
                    .position(|(a, b)| a.to_bits() != b.to_bits());
                assert!(
                    differ.is_none(),
                    "{what} output {k}: {} threads differ from 1 at index {differ:?}",
                    pools()[t].current_num_threads()
                );
            }
        }
        (want, runs.swap_remove(0))
    }};
}

#[test]
fn native_matmul_matches_cpu_mirror() {
    let seed = seed_for("native matmul");
    let base = MatmulCase::BASE;
    let cases = [
        base,
        MatmulCase {
            m: 130,
            n: 300,
            k: 70,
            ..base
        },
        MatmulCase {
            batch: 3,
            b_batched: true,
            m: 5,
            n: 513,
            k: 33,
            trans_a: true,
            ..base
        },
        MatmulCase {
            batch: 2,
            m: 257,
            n: 24,
            k: 64,
            trans_b: true,
            bias: true,
            act: Activation::Gelu,
            ..base
        },
        MatmulCase {
            m: 100,
            n: 19,
            k: 7,
            trans_a: true,
            trans_b: true,
            bias: true,
            act: Activation::Silu,
            residual: true,
            ..base
        },
        MatmulCase {
            batch: 2,
            m: 65,
            n: 384,
            k: 96,
            trans_b: true,
            bias: true,
            residual: true,
            scale: true,
            act: Activation::Sigmoid,
            ..base
        },
        MatmulCase {
            m: 1,
            n: 1,
            k: 1,
            ..base
        },
        MatmulCase {
            batch: 2,
            a_batched: false,
            b_batched: true,
            m: 32,
            n: 300,
            k: 32,
            trans_b: true,
            bias: true,
            row_bias: true,
            residual: true,
            ..base
        },
    ];
    for (i, c) in cases.into_iter().enumerate() {
        let s = seed.wrapping_add(i as u32);
        let _ = check!(
            format!("native matmul {c:?}"),
            s,
            c.inputs(s),
            TOL,
            |be, x| c.run(be, x)
        );
    }
}

/// 3x3 stride-1 pad-1 convolutions with a constant weight and more than 64 channels in
/// or out run as Winograd F(2x2, 3x3) (`native::winograd`; fewer run direct): odd sizes
/// (a last half tile), one tile row and several per block, blocks across samples, the
/// epilogue's addends.
#[test]
fn native_winograd_conv2d_matches_cpu_mirror() {
    let seed = seed_for("native winograd conv2d");
    let base = ConvCase {
        cin: 72,
        cout: 8,
        ..ConvCase::BASE
    };
    let cases = [
        base,
        ConvCase {
            batch: 3,
            cin: 24,
            cout: 72,
            h: 23,
            w: 19,
            channel_add: true,
            residual: true,
            out_scale: 0.5,
            ..base
        },
        ConvCase {
            batch: 2,
            cin: 16,
            cout: 66,
            h: 9,
            w: 150,
            ..base
        },
        ConvCase {
            batch: 4,
            cin: 80,
            cout: 16,
            h: 32,
            w: 32,
            bias: false,
            channel_add: true,
            residual: true,
            broadcast: true,
            ..base
        },
        ConvCase {
            batch: 1,
            cin: 9,
            cout: 70,
            h: 1,
            w: 3,
            ..base
        },
    ];
    for (i, c) in cases.into_iter().enumerate() {
        let s = seed.wrapping_add(i as u32);
        let mut inputs = c.inputs(s);
        let weight = inputs.remove(1);
        let _ = check!(
            format!("native winograd conv2d {c:?}"),
            s,
            inputs,
            TOL,
            |be, x| {
                let w = be.constant("w", &weight.data, &weight.shape)?;
                let mut all = x.to_vec();
                all.insert(1, w);
                c.run(be, &all)
            }
        );
    }
}

#[test]
fn native_conv2d_matches_cpu_mirror() {
    let seed = seed_for("native conv2d");
    let base = ConvCase::BASE;
    let cases = [
        base,
        ConvCase {
            batch: 3,
            cin: 16,
            cout: 16,
            h: 64,
            w: 64,
            channel_add: true,
            residual: true,
            out_scale: 0.5,
            ..base
        },
        ConvCase {
            batch: 2,
            cin: 16,
            cout: 32,
            h: 23,
            w: 19,
            stride: 2,
            ..base
        },
        ConvCase {
            batch: 2,
            cin: 48,
            cout: 16,
            h: 23,
            w: 19,
            k: 1,
            pad: 0,
            channel_add: true,
            residual: true,
            ..base
        },
        ConvCase {
            batch: 1,
            cin: 3,
            cout: 64,
            h: 112,
            w: 112,
            k: 14,
            stride: 14,
            pad: 0,
            ..base
        },
        ConvCase {
            batch: 3,
            cin: 5,
            cout: 70,
            h: 11,
            w: 13,
            channel_add: true,
            residual: true,
            bias: false,
            ..base
        },
        ConvCase {
            batch: 4,
            cin: 1,
            cout: 32,
            h: 64,
            w: 64,
            channel_add: true,
            residual: true,
            broadcast: true,
            ..base
        },
        ConvCase {
            batch: 1,
            cin: 4,
            cout: 3,
            h: 9,
            w: 9,
            k: 5,
            pad: 2,
            stride: 3,
            ..base
        },
        // Stride 1 with at most 64 channels runs direct (`native::direct`): 5x5 with
        // padding 2, 3x3 without, widths that end in partial tiles.
        ConvCase {
            batch: 2,
            cin: 9,
            cout: 7,
            h: 23,
            w: 19,
            k: 5,
            pad: 2,
            channel_add: true,
            residual: true,
            ..base
        },
        ConvCase {
            batch: 1,
            cin: 32,
            cout: 16,
            h: 40,
            w: 70,
            k: 3,
            pad: 0,
            ..base
        },
        // More than 64 channels: per-tap GEMMs over a padded input (5x5 with padding 2,
        // 3x3 with a run-time weight and none), and 1x1 as one GEMM.
        ConvCase {
            batch: 2,
            cin: 9,
            cout: 70,
            h: 13,
            w: 11,
            k: 5,
            pad: 2,
            channel_add: true,
            residual: true,
            ..base
        },
        ConvCase {
            batch: 1,
            cin: 72,
            cout: 16,
            h: 20,
            w: 35,
            k: 3,
            pad: 0,
            ..base
        },
        ConvCase {
            batch: 2,
            cin: 80,
            cout: 16,
            h: 23,
            w: 19,
            k: 1,
            pad: 0,
            channel_add: true,
            residual: true,
            ..base
        },
    ];
    for (i, c) in cases.into_iter().enumerate() {
        let s = seed.wrapping_add(i as u32);
        let _ = check!(
            format!("native conv2d {c:?}"),
            s,
            c.inputs(s),
            TOL,
            |be, x| c.run(be, x)
        );
    }
}

#[test]
fn native_attention_matches_cpu_mirror() {
    let seed = seed_for("native attention");
    let base = AttentionCase::BASE;
    let cases = [
        base,
        AttentionCase {
            batch: 2,
            heads: 6,
            head_dim: 64,
            q_len: 65,
            kv_len: 65,
            fused_qkv: true,
            ..base
        },
        AttentionCase {
            batch: 3,
            heads: 2,
            head_dim: 16,
            q_len: 130,
            kv_len: 77,
            broadcast_kv: true,
            ..base
        },
        AttentionCase {
            batch: 1,
            heads: 8,
            head_dim: 4,
            q_len: 256,
            kv_len: 300,
            ..base
        },
        AttentionCase {
            batch: 2,
            heads: 1,
            head_dim: 128,
            q_len: 33,
            kv_len: 20,
            ..base
        },
        AttentionCase {
            batch: 1,
            heads: 2,
            head_dim: 8,
            q_len: 300,
            kv_len: 4096,
            ..base
        },
        // Small heads across two 1024-query tiles.
        AttentionCase {
            batch: 2,
            heads: 2,
            head_dim: 8,
            q_len: 1100,
            kv_len: 40,
            ..base
        },
        // Small-head kernel remainders: dimensions past the groups of four, fewer keys than
        // a register block, a query block cut short.
        AttentionCase {
            batch: 2,
            heads: 3,
            head_dim: 7,
            q_len: 5,
            kv_len: 50,
            ..base
        },
        AttentionCase {
            batch: 1,
            heads: 1,
            head_dim: 1,
            q_len: 1,
            kv_len: 1,
            ..base
        },
    ];
    for (i, c) in cases.into_iter().enumerate() {
        let s = seed.wrapping_add(i as u32);
        let _ = check!(
            format!("native attention {c:?}"),
            s,
            c.inputs(s, 1.0),
            TOL,
            |be, x| c.run(be, x)
        );
    }
    // Scores near 1e3: the softmax must subtract the row maximum (wide heads through the
    // GEMM crate; small heads with keys past the register blocks).
    for head_dim in [32, 8] {
        let c = AttentionCase {
            heads: 2,
            head_dim,
            q_len: 40,
            kv_len: 90,
            ..base
        };
        let _ = check!(
            format!("native attention, large scores, head_dim {head_dim}"),
            seed,
            c.inputs(seed, 30.0),
            1e-4,
            |be, x| c.run(be, x)
        );
    }
}

#[test]
fn native_norms_match_cpu_mirror() {
    let seed = seed_for("native norms");
    for (i, (rows, dim)) in [(1usize, 1usize), (65, 64), (300, 384), (7, 1000)]
        .into_iter()
        .enumerate()
    {
        let s = seed.wrapping_add(i as u32);
        let mut x = Input::randn("x", &[rows, dim], s, 0, 2.0);
        x.data.iter_mut().for_each(|v| *v += 3.0); // a large mean tests the two-pass variance
        let inputs = [
            x,
            Input::randn("w", &[dim], s, 1, 1.0),
            Input::randn("b", &[dim], s, 2, 1.0),
        ];
        let _ = check!(
            format!("native layer_norm {rows}x{dim}"),
            s,
            inputs,
            TOL,
            |be, x| Ok(vec![be.layer_norm(&x[0], &x[1], &x[2], 1e-6)?])
        );
    }
    for (i, (b, c, h, w, groups, film, silu)) in [
        (1usize, 16usize, 8usize, 8usize, 8usize, false, false),
        (2, 48, 5, 7, 8, true, true),
        (4, 32, 64, 64, 8, false, true),
        (2, 6, 3, 3, 3, true, false),
    ]
    .into_iter()
    .enumerate()
    {
        let s = seed.wrapping_add(10 + i as u32);
        let mut x = Input::randn("x", &[b, c, h, w], s, 0, 1.5);
        x.data.iter_mut().for_each(|v| *v -= 2.0);
        let inputs = [
            x,
            Input::randn("w", &[c], s, 1, 1.0),
            Input::randn("b", &[c], s, 2, 1.0),
            Input::randn("film", &[b, 2 * c], s, 3, 0.5),
        ];
        let _ = check!(
            format!("native group_norm [{b},{c},{h},{w}] groups {groups} film {film} silu {silu}"),
            s,
            inputs,
            TOL,
            |be, x| {
                Ok(vec![be.group_norm(
                    &x[0],
                    &x[1],
                    &x[2],
                    groups,
                    1e-5,
                    film.then_some(&x[3]),
                    silu,
                )?])
            }
        );
    }
}

/// Ops whose native version does the mirror's arithmetic (or is the mirror): the same bits.
fn assert_identical(what: &str, want: &[Vec<f32>], got: &[Vec<f32>]) {
    for (k, (w, g)) in want.iter().zip(got).enumerate() {
        let differ = w
            .iter()
            .zip(g)
            .position(|(a, b)| a.to_bits() != b.to_bits());
        assert!(
            differ.is_none(),
            "{what} output {k} differs from the mirror at {differ:?}"
        );
    }
}

#[test]
fn native_mirror_run_ops_are_wired_as_the_mirror() {
    let seed = seed_for("native wiring");
    let (b, c, h, w) = (3usize, 5usize, 7usize, 9usize);
    let inputs = [
        Input::randn("x", &[b, c, h, w], seed, 0, 2.0),
        Input::randn("y", &[b, 3, h, w], seed, 1, 1.0),
        Input::randn("film", &[b, 2 * c], seed, 2, 0.5),
        Input::randn("tokens", &[b, 1 + h * w, 2 * c], seed, 3, 1.0),
        Input::randn("cls", &[2 * c], seed, 4, 1.0),
        Input::randn("pos", &[1 + h * w, 2 * c], seed, 5, 1.0),
        Input::randn("bias", &[w], seed, 6, 1.0),
    ];
    let (want, got) = check!(
        "native elementwise, embed, resample".to_string(),
        seed,
        inputs,
        TOL,
        |be, x| {
            let flat = be.reshape(&x[0], &[b, c, h * w])?;
            let patches = be.vit_patch_map(&x[3], h, w)?;
            let maps = be.reshape(&x[0], &[b * c, h, w])?;
            let (probs, centroid) = be.softmax_centroid(&maps, 0.3)?;
            Ok(vec![
                be.binary(&x[0], &x[6], BinaryOp::Add)?,
                be.binary(&x[0], &x[0], BinaryOp::Mul)?,
                be.concat_channels(&x[0], &x[1])?,
                be.film(&x[0], &x[2])?,
                be.transpose(&flat)?,
                patches.clone(),
                be.vit_tokens(&patches, &x[4], &x[5])?,
                be.resize_nearest(&x[0], 11, 4)?,
                // The UNet's exact 2x upsampling (its own copy loop).
                be.resize_nearest(&x[0], 2 * h, 2 * w)?,
                be.resize_bicubic(&x[0], 4, 13)?,
                probs,
                centroid,
            ])
        }
    );
    assert_identical("copies, products and mirror-run ops", &want, &got);
    // The activations use the native backend's vectorised exp: close, not identical.
    let _ = check!(
        "native activations".to_string(),
        seed,
        inputs,
        TOL,
        |be, x| {
            Ok(vec![
                be.unary(&x[0], Activation::Gelu)?,
                be.unary(&x[0], Activation::Silu)?,
                be.unary(&x[0], Activation::Sigmoid)?,
                be.geglu(&x[3])?,
            ])
        }
    );

    let cfg = SchedulerConfig {
        kind: SamplerKind::Ddim { eta: 1.0 },
        prediction: PredictionType::Epsilon,
        ..Default::default()
    };
    let (_, coeffs) = step_coefficients(&cfg, 5).unwrap();
    let n = 4 * 64 * 64 + 3;
    let mut t = Input::randn("t", &[1, 1, 64, 64], seed, 0, 1.0);
    t.data
        .iter_mut()
        .for_each(|v| *v = 1.0 / (1.0 + (-*v).exp()));
    let inputs = [
        Input::randn("x", &[n], seed, 0, 1.0),
        Input::randn("model", &[2 * n], seed, 1, 1.0),
        Input::randn("noise", &[n], seed, 2, 1.0),
        Input {
            name: "coefficients",
            shape: vec![5, STEP_COEFFICIENT_FLOATS],
            data: ops::coefficient_table(&coeffs),
        },
        Input {
            name: "seed",
            shape: vec![1],
            data: ops::seed_tensor_data(seed).to_vec(),
        },
        t,
        Input {
            name: "request",
            shape: vec![GOAL_REQUEST_FLOATS],
            data: GoalRequest {
                traversability_gain: 0.5,
                ..GoalRequest::new([31.5, 63.0], 2.0)
            }
            .to_floats()
            .to_vec(),
        },
    ];
    let p = GoalParams {
        width: 64,
        height: 64,
        smooth_radius: 2,
        exclude_radius: 12.0,
        distance_weight: 0.5,
        hint_sigma: 16.0,
        floor_threshold: 0.5,
        floor_seed_radius: 4,
    };
    let (want, got) = check!(
        "native sampler and planning".to_string(),
        seed,
        inputs,
        TOL,
        |be, x| {
            let goal = be.select_goal(&x[5], &x[6], &p)?;
            Ok(vec![
                be.scheduler_step(
                    &x[0],
                    &x[1],
                    n,
                    Noise::Buffer {
                        tensor: &x[2],
                        offset: 0,
                    },
                    &x[3],
                    1,
                )?,
                be.scheduler_step(
                    &x[0],
                    &x[1],
                    0,
                    Noise::Seeded {
                        seed: &x[4],
                        stream: 3,
                    },
                    &x[3],
                    2,
                )?,
                be.scheduler_step(&x[0], &x[1], 0, Noise::None, &x[3], 4)?,
                be.sample_noise(&[n], &x[4], 7)?,
                be.start_goal_map(&x[5], &x[6], &goal, &p)?,
                goal,
            ])
        }
    );
    assert_identical("sampler and planning", &want, &got);
}
