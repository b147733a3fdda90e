//! Every kernel on the GPU adapter against its CPU mirror, on fresh random inputs, at
//! several shapes including ones that are no multiple of any tile size.

use embodied_diffusion::ops::{Activation, Backend, BinaryOp, MatmulDesc};
use std::sync::Arc;

use embodied_diffusion::gpu::{GemmTiling, GpuContext, GpuOptions, Graph, TensorId, Tuning};
use embodied_diffusion::PixelFormat;
use embodied_diffusion_conformance::cases::{AttentionCase, ConvCase, MatmulCase};
use embodied_diffusion_conformance::{
    check_gpu_against_cpu, check_gpu_against_cpu_on, seed_for, Input,
};

const TOL: f64 = 1e-5;

/// One context per GEMM tiling candidate, each pinned to it.
fn tiling_contexts() -> Vec<(GemmTiling, Arc<GpuContext>)> {
    GemmTiling::CANDIDATES
        .iter()
        .map(|&t| {
            (
                t,
                GpuContext::new(&GpuOptions {
                    tuning: Tuning::Fixed(t),
                    ..Default::default()
                })
                .unwrap_or_else(|e| panic!("GPU tests need an adapter: {e}")),
            )
        })
        .collect()
}

/// The GPU outputs of a case on one context (outputs poisoned first).
fn run_on(
    ctx: &Arc<GpuContext>,
    inputs: &[Input],
    case: impl Fn(&mut Graph, &[TensorId]) -> embodied_diffusion::Result<Vec<TensorId>>,
) -> Vec<Vec<f32>> {
    let mut g = Graph::new(ctx);
    let ids: Vec<TensorId> = inputs.iter().map(|i| g.input(i.name, &i.shape)).collect();
    for o in case(&mut g, &ids).unwrap() {
        g.output(o).unwrap();
    }
    let mut plan = g.build().unwrap();
    for (id, i) in ids.iter().zip(inputs) {
        plan.write(*id, &i.data).unwrap();
    }
    plan.poison();
    plan.run().unwrap()
}

/// Every tiling candidate matches the CPU mirror, and all give the same bits as the
/// default tiling: they sum each output over k in the same order.
fn check_every_tiling(
    what: &str,
    seed: u32,
    inputs: &[Input],
    contexts: &[(GemmTiling, Arc<GpuContext>)],
    gpu_case: impl Fn(&mut Graph, &[TensorId]) -> embodied_diffusion::Result<Vec<TensorId>> + Copy,
    cpu_case: impl Fn(
            &mut embodied_diffusion::cpu::CpuBackend,
            &[embodied_diffusion::cpu::CpuTensor],
        ) -> embodied_diffusion::Result<Vec<embodied_diffusion::cpu::CpuTensor>>
        + Copy,
) {
    let reference = run_on(&contexts[0].1, inputs, gpu_case);
    for (t, ctx) in contexts {
        check_gpu_against_cpu_on(
            ctx,
            &format!("{what} tiling {t}"),
            seed,
            inputs,
            gpu_case,
            cpu_case,
            TOL,
        );
        let got = run_on(ctx, inputs, gpu_case);
        for (k, (g, r)) in got.iter().zip(&reference).enumerate() {
            let differ = g
                .iter()
                .zip(r)
                .position(|(a, b)| a.to_bits() != b.to_bits());
            assert!(
                differ.is_none(),
                "{what} output {k}: tiling {t} differs from {} at index {differ:?} (seed {seed})",
                contexts[0].0
            );
        }
    }
}

#[test]
fn matmul_matches_cpu_mirror() {
    let seed = seed_for("matmul");
    let base = MatmulCase::BASE;
    let cases = [
        base,
        MatmulCase {
            m: 67,
            n: 45,
            k: 33,
            ..base
        },
        MatmulCase {
            batch: 3,
            b_batched: true,
            m: 5,
            n: 130,
            k: 70,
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
            ..base
        },
        MatmulCase {
            m: 1,
            n: 1,
            k: 1,
            act: Activation::Sigmoid,
            ..base
        },
        // Transformer2DModel's proj_out: a weight [C, K] against batched tokens^T, bias per row.
        MatmulCase {
            batch: 2,
            a_batched: false,
            b_batched: true,
            m: 32,
            n: 64,
            k: 32,
            trans_b: true,
            bias: true,
            row_bias: true,
            residual: true,
            ..base
        },
    ];
    let contexts = tiling_contexts();
    for (i, c) in cases.iter().enumerate() {
        let s = seed.wrapping_add(i as u32);
        let c = *c;
        check_every_tiling(
            &format!("matmul {c:?}"),
            s,
            &c.inputs(s),
            &contexts,
            move |g, x| c.run(g, x),
            move |cpu, x| c.run(cpu, x),
        );
    }
}

#[test]
fn layer_norm_matches_cpu_mirror() {
    let seed = seed_for("layer_norm");
    for (i, (rows, dim)) in [(1usize, 1usize), (65, 64), (3, 384), (7, 1000)]
        .into_iter()
        .enumerate()
    {
        let s = seed.wrapping_add(i as u32);
        let mut x = Input::randn("x", &[rows, dim], s, 0, 2.0);
        x.data.iter_mut().for_each(|v| *v += 3.0); // a large mean tests the two-pass variance
        let inputs = vec![
            x,
            Input::randn("w", &[dim], s, 1, 1.0),
            Input::randn("b", &[dim], s, 2, 1.0),
        ];
        fn case<B: Backend>(
            be: &mut B,
            x: &[B::Tensor],
        ) -> embodied_diffusion::Result<Vec<B::Tensor>> {
            Ok(vec![be.layer_norm(&x[0], &x[1], &x[2], 1e-6)?])
        }
        check_gpu_against_cpu(
            &format!("layer_norm {rows}x{dim}"),
            s,
            &inputs,
            case,
            case,
            TOL,
        );
    }
}

#[test]
fn group_norm_with_film_and_silu_matches_cpu_mirror() {
    let seed = seed_for("group_norm");
    for (i, (b, c, h, w, groups, film, silu)) in [
        (1usize, 16usize, 8usize, 8usize, 8usize, false, false),
        (2, 48, 5, 7, 8, true, true),
        (3, 32, 16, 16, 32, false, true),
        (2, 6, 3, 3, 3, true, false),
    ]
    .into_iter()
    .enumerate()
    {
        let s = seed.wrapping_add(i as u32);
        let inputs = vec![
            Input::randn("x", &[b, c, h, w], s, 0, 1.5),
            Input::randn("w", &[c], s, 1, 1.0),
            Input::randn("b", &[c], s, 2, 1.0),
            Input::randn("film", &[b, 2 * c], s, 3, 0.5),
        ];
        check_gpu_against_cpu(
            &format!("group_norm [{b},{c},{h},{w}] groups {groups} film {film} silu {silu}"),
            s,
            &inputs,
            |g, x| {
                Ok(vec![g.group_norm(
                    &x[0],
                    &x[1],
                    &x[2],
                    groups,
                    1e-5,
                    film.then_some(&x[3]),
                    silu,
                )?])
            },
            |cpu, x| {
                Ok(vec![cpu.group_norm(
                    &x[0],
                    &x[1],
                    &x[2],
                    groups,
                    1e-5,
                    film.then_some(&x[3]),
                    silu,
                )?])
            },
            TOL,
        );
    }
}

#[test]
fn attention_matches_cpu_mirror() {
    let seed = seed_for("attention");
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
        // The tiny UNet's level-0 self-attention: 64x64 tokens, 2 heads of 8 (lavapipe caps
        // runtime-bounded loop iterations; this length once tripped it).
        AttentionCase {
            batch: 1,
            heads: 2,
            head_dim: 8,
            q_len: 4096,
            kv_len: 4096,
            fused_qkv: true,
            ..base
        },
        // ViT-S/14 at 518x518: 1370 tokens, 6 heads of 64.
        AttentionCase {
            batch: 1,
            heads: 6,
            head_dim: 64,
            q_len: 1370,
            kv_len: 1370,
            fused_qkv: true,
            ..base
        },
    ];
    for (i, c) in cases.iter().enumerate() {
        let s = seed.wrapping_add(i as u32);
        check_gpu_against_cpu(
            &format!("attention {c:?}"),
            s,
            &c.inputs(s, 1.0),
            |g, x| c.run(g, x),
            |cpu, x| c.run(cpu, x),
            TOL,
        );
    }
}

#[test]
fn attention_is_stable_for_large_scores() {
    // Scores around 1e3 overflow a naive exp; the online softmax must stay finite.
    let seed = seed_for("attention_large");
    let c = AttentionCase {
        heads: 2,
        head_dim: 32,
        q_len: 40,
        kv_len: 90,
        ..AttentionCase::BASE
    };
    check_gpu_against_cpu(
        "attention large scores",
        seed,
        &c.inputs(seed, 30.0),
        |g, x| c.run(g, x),
        |cpu, x| c.run(cpu, x),
        1e-4,
    );
}

#[test]
fn conv2d_matches_cpu_mirror() {
    let seed = seed_for("conv2d");
    let base = ConvCase::BASE;
    let cases = [
        base,
        ConvCase {
            batch: 2,
            cin: 16,
            cout: 32,
            h: 9,
            w: 7,
            stride: 2,
            ..base
        },
        ConvCase {
            batch: 2,
            cin: 48,
            cout: 16,
            h: 8,
            w: 8,
            k: 1,
            pad: 0,
            channel_add: true,
            residual: true,
            out_scale: 0.5,
            ..base
        },
        // The DINOv2 patch embedding: 14x14 stride 14 on a 112x112 frame.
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
    ];
    let contexts = tiling_contexts();
    for (i, c) in cases.iter().enumerate() {
        let s = seed.wrapping_add(i as u32);
        let c = *c;
        check_every_tiling(
            &format!("conv2d {c:?}"),
            s,
            &c.inputs(s),
            &contexts,
            move |g, x| c.run(g, x),
            move |cpu, x| c.run(cpu, x),
        );
    }
}

#[test]
fn measured_tuning_times_every_candidate_once_per_problem() {
    let ctx = GpuContext::new(&GpuOptions {
        tuning: Tuning::Measure,
        ..Default::default()
    })
    .unwrap_or_else(|e| panic!("GPU tests need an adapter: {e}"));
    let seed = seed_for("tuning");
    let mc = MatmulCase {
        batch: 2,
        a_batched: true,
        b_batched: false,
        row_bias: false,
        m: 96,
        n: 80,
        k: 48,
        trans_a: false,
        trans_b: true,
        bias: true,
        act: Activation::Gelu,
        residual: false,
        scale: false,
    };
    let cc = ConvCase {
        batch: 2,
        cin: 8,
        cout: 24,
        h: 20,
        w: 20,
        k: 3,
        stride: 1,
        pad: 1,
        bias: true,
        channel_add: false,
        residual: false,
        out_scale: 1.0,
        broadcast: false,
    };
    let mut inputs = mc.inputs(seed);
    let conv_x = inputs.len();
    inputs.push(Input::randn(
        "x",
        &[cc.batch, cc.cin, cc.h, cc.w],
        seed,
        5,
        1.0,
    ));
    inputs.push(Input::randn("w", &[cc.cout, cc.cin, 3, 3], seed, 6, 0.3));
    inputs.push(Input::randn("conv_bias", &[cc.cout], seed, 7, 1.0));
    // The matmul twice (one problem), then the conv: two decisions.
    fn both<B: embodied_diffusion::ops::Backend>(
        be: &mut B,
        x: &[B::Tensor],
        mc: MatmulCase,
        cc: ConvCase,
        conv_x: usize,
    ) -> embodied_diffusion::Result<Vec<B::Tensor>> {
        let first = mc.run(be, x)?;
        let again = mc.run(be, x)?;
        let conv_inputs = [
            x[conv_x].clone(),
            x[conv_x + 1].clone(),
            x[conv_x + 2].clone(),
            x[conv_x + 2].clone(),
            x[conv_x + 2].clone(),
        ];
        let conv = cc.run(be, &conv_inputs)?;
        Ok([first, again, conv].concat())
    }
    check_gpu_against_cpu_on(
        &ctx,
        "tuned matmul and conv2d",
        seed,
        &inputs,
        |g, x| both(g, x, mc, cc, conv_x),
        |cpu, x| both(cpu, x, mc, cc, conv_x),
        TOL,
    );
    let report = ctx.tuning_report();
    assert_eq!(
        report.len(),
        2,
        "one decision per distinct problem: {report:#?}"
    );
    // The plan reuses the pipelines compiled while measuring: no key of its own.
    assert_eq!(ctx.pipeline_count(), 2 * GemmTiling::CANDIDATES.len());
    for choice in &report {
        assert_eq!(
            choice.candidates.len(),
            GemmTiling::CANDIDATES.len(),
            "lavapipe fits every candidate: {choice:#?}"
        );
        assert!(
            choice
                .candidates
                .iter()
                .all(|(_, s)| s.is_finite() && *s > 0.0),
            "{choice:#?}"
        );
        let fastest = choice
            .candidates
            .iter()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap()
            .0;
        assert_eq!(choice.chosen, fastest, "{choice:#?}");
        assert!(choice.speedup_over_baseline() >= 1.0);
        eprintln!(
            "{} {}: {} ({:.2}x the default; measured in {:.0} ms)",
            choice.kernel,
            choice.problem,
            choice.chosen,
            choice.speedup_over_baseline(),
            choice.measure_seconds * 1e3
        );
    }
    assert!(
        report.iter().any(|c| c.kernel == "matmul"
            && c.problem
                .contains("M 96, N 80, K 48, batch 2, B transposed")),
        "{report:#?}"
    );
    assert!(
        report
            .iter()
            .any(|c| c.kernel == "conv2d" && c.problem.contains("8 -> 24 channels, 3x3 kernel")),
        "{report:#?}"
    );
    // A second plan of the same problems measures nothing new.
    let spent = ctx.tuning_seconds();
    check_gpu_against_cpu_on(
        &ctx,
        "tuned again",
        seed,
        &inputs,
        |g, x| both(g, x, mc, cc, conv_x),
        |cpu, x| both(cpu, x, mc, cc, conv_x),
        TOL,
    );
    assert_eq!(ctx.tuning_report().len(), 2);
    assert_eq!(ctx.tuning_seconds(), spent);

    // Saved, then loaded by a fresh context: the same choices, nothing measured.
    let dir = std::env::temp_dir().join(format!("ed-tuning-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let table = dir.join("tuning.json");
    ctx.save_tuning(&table).unwrap();
    let loaded = GpuContext::new(&GpuOptions {
        tuning: Tuning::Measure,
        tuning_table: Some(table.clone()),
        ..Default::default()
    })
    .unwrap();
    check_gpu_against_cpu_on(
        &loaded,
        "tuned from a table",
        seed,
        &inputs,
        |g, x| both(g, x, mc, cc, conv_x),
        |cpu, x| both(cpu, x, mc, cc, conv_x),
        TOL,
    );
    let (before, after) = (ctx.tuning_report(), loaded.tuning_report());
    assert_eq!(after.len(), 2);
    assert_eq!(
        loaded.tuning_seconds(),
        0.0,
        "a loaded table measures nothing"
    );
    for (b, a) in before.iter().zip(&after) {
        assert_eq!((&b.problem, b.chosen), (&a.problem, a.chosen));
    }

    // A table from another adapter, or not a table at all, is an error that says what to do.
    let text = std::fs::read_to_string(&table).unwrap();
    let other = dir.join("other.json");
    std::fs::write(&other, text.replacen(&ctx.report.name, "Some Other GPU", 1)).unwrap();
    let err = GpuContext::new(&GpuOptions {
        tuning_table: Some(other),
        ..Default::default()
    })
    .err()
    .expect("another adapter's table is refused")
    .to_string();
    assert!(
        err.contains("Some Other GPU") && err.contains("tune again"),
        "{err}"
    );
    let junk = dir.join("junk.json");
    std::fs::write(&junk, "{ not json").unwrap();
    let err = GpuContext::new(&GpuOptions {
        tuning_table: Some(junk),
        ..Default::default()
    })
    .err()
    .expect("junk is refused")
    .to_string();
    assert!(
        err.contains("not a tuning table") && err.contains("tune --out"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_tiling_the_adapter_cannot_run_is_an_error() {
    let too_big = GemmTiling {
        threads_x: 16,
        threads_y: 16,
        per_thread_m: 8,
        per_thread_n: 8,
        tile_k: 64,
    };
    let ctx = GpuContext::new(&GpuOptions {
        tuning: Tuning::Fixed(too_big),
        ..Default::default()
    })
    .unwrap_or_else(|e| panic!("GPU tests need an adapter: {e}"));
    let mut g = Graph::new(&ctx);
    let a = g.input("a", &[8, 8]);
    let err = g
        .matmul(&a, &a, MatmulDesc::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("workgroup memory") && err.contains("CANDIDATES"),
        "{err}"
    );
}

#[test]
fn resize_matches_cpu_mirror() {
    let seed = seed_for("resize");
    // (planes, in, out): x2 upsampling, DINOv2's 37 -> 16 and 5 -> 8 position grids, odd sizes.
    for (i, (planes, ih, iw, oh, ow)) in [
        (4usize, 8usize, 8usize, 16usize, 16usize),
        (6, 37, 37, 16, 16),
        (64, 5, 5, 8, 8),
        (3, 7, 5, 11, 3),
    ]
    .into_iter()
    .enumerate()
    {
        let s = seed.wrapping_add(i as u32);
        let inputs = vec![Input::randn("x", &[1, planes, ih, iw], s, 0, 1.0)];
        check_gpu_against_cpu(
            &format!("resize {planes}x{ih}x{iw} -> {oh}x{ow}"),
            s,
            &inputs,
            |g, x| {
                Ok(vec![
                    g.resize_nearest(&x[0], oh, ow)?,
                    g.resize_bicubic(&x[0], oh, ow)?,
                ])
            },
            |cpu, x| {
                Ok(vec![
                    cpu.resize_nearest(&x[0], oh, ow)?,
                    cpu.resize_bicubic(&x[0], oh, ow)?,
                ])
            },
            TOL,
        );
    }
}

#[test]
fn bicubic_reproduces_pytorch_on_an_asymmetric_case() {
    // An input with no symmetry, up (3x5 -> 4x7) and down (3x5 -> 2x3), so that a tap
    // mirrored or shifted on either axis shows. Numbers printed by torch 2.15.0:
    // F.interpolate(x, size=s, mode="bicubic", align_corners=False). The GPU and native
    // kernels are checked against this mirror at other shapes (`resize_*` above, native.rs).
    use embodied_diffusion::cpu::{CpuBackend, CpuTensor};
    #[rustfmt::skip]
    let x = [
        0.3f32, -1.2, 2.5, 0.0, 4.1,
        1.7, 0.4, -0.6, 3.3, -2.2,
        -0.9, 2.8, 1.1, -3.5, 0.6,
    ];
    let x = CpuTensor::new(x.to_vec(), &[1, 1, 3, 5]).unwrap();
    #[rustfmt::skip]
    let up = [
        0.318718f32, -1.102825, -0.2857389, 2.72251, 0.1969355, 1.463097, 4.929182,
        1.632399, 0.2855367, -0.557524, 0.3303222, 2.563117, 1.823707, -0.4810576,
        0.8756682, 1.406375, 0.9638879, -0.3279785, 1.066861, 0.0743158, -2.12681,
        -1.406127, 1.451943, 3.182069, 1.222021, -3.213535, -2.524351, 1.17796,
    ];
    let down = [
        0.04753361f32,
        1.737891,
        2.032717,
        0.6434969,
        0.6058594,
        -0.891696,
    ];
    for ((oh, ow), want) in [((4, 7), &up[..]), ((2, 3), &down[..])] {
        let y = CpuBackend.resize_bicubic(&x, oh, ow).unwrap();
        for (i, (g, w)) in y.data.iter().zip(want).enumerate() {
            assert!(
                (g - w).abs() < 2e-6 * (1.0 + w.abs()),
                "{oh}x{ow} element {i}: {g} vs PyTorch {w}"
            );
        }
    }
}

#[test]
fn bicubic_reproduces_pytorch_on_a_known_case() {
    // torch.nn.functional.interpolate(torch.arange(16.).reshape(1,1,4,4), size=(2,2),
    // mode="bicubic", align_corners=False), computed by hand from PyTorch's formula.
    use embodied_diffusion::cpu::{CpuBackend, CpuTensor};
    let x = CpuTensor::new((0..16).map(|v| v as f32).collect(), &[1, 1, 4, 4]).unwrap();
    let y = CpuBackend.resize_bicubic(&x, 2, 2).unwrap();
    // Downscaling 4 -> 2: source centres at 0.5 and 2.5, t = 0.5, weights (-0.09375, 0.59375, 0.59375, -0.09375).
    let row = |r: f32| {
        let w = [-0.09375f32, 0.59375, 0.59375, -0.09375];
        let taps = |c: i32| {
            (0..4)
                .map(|i| w[i] * (r * 4.0 + ((c - 1 + i as i32).clamp(0, 3)) as f32))
                .sum::<f32>()
        };
        [taps(0), taps(2)]
    };
    let w = [-0.09375f32, 0.59375, 0.59375, -0.09375];
    let mut want = [0.0f32; 4];
    for (oy, cy) in [0i32, 2].into_iter().enumerate() {
        for ox in 0..2 {
            want[oy * 2 + ox] = (0..4)
                .map(|i| w[i] * row(((cy - 1 + i as i32).clamp(0, 3)) as f32)[ox])
                .sum();
        }
    }
    for (g, w) in y.data.iter().zip(want) {
        assert!((g - w).abs() < 1e-5, "{:?} vs {want:?}", y.data);
    }
}

#[test]
fn elementwise_ops_match_cpu_mirror() {
    let seed = seed_for("elementwise");
    for (i, shape) in [vec![1usize], vec![3, 70, 33], vec![2, 4096, 5]]
        .into_iter()
        .enumerate()
    {
        let s = seed.wrapping_add(i as u32);
        let last = *shape.last().unwrap();
        let inputs = vec![
            Input::randn("a", &shape, s, 0, 3.0),
            Input::randn("b", &shape, s, 1, 1.0),
            Input::randn("bias", &[last], s, 2, 1.0),
        ];
        check_gpu_against_cpu(
            &format!("elementwise {shape:?}"),
            s,
            &inputs,
            |g, x| {
                Ok(vec![
                    g.unary(&x[0], Activation::Gelu)?,
                    g.unary(&x[0], Activation::Silu)?,
                    g.unary(&x[0], Activation::Sigmoid)?,
                    g.binary(&x[0], &x[1], BinaryOp::Add)?,
                    g.binary(&x[0], &x[1], BinaryOp::Mul)?,
                    g.binary(&x[0], &x[2], BinaryOp::Add)?,
                ])
            },
            |cpu, x| {
                Ok(vec![
                    cpu.unary(&x[0], Activation::Gelu)?,
                    cpu.unary(&x[0], Activation::Silu)?,
                    cpu.unary(&x[0], Activation::Sigmoid)?,
                    cpu.binary(&x[0], &x[1], BinaryOp::Add)?,
                    cpu.binary(&x[0], &x[1], BinaryOp::Mul)?,
                    cpu.binary(&x[0], &x[2], BinaryOp::Add)?,
                ])
            },
            TOL,
        );
    }
}

#[test]
fn geglu_and_concat_match_cpu_mirror() {
    let seed = seed_for("geglu_concat");
    for (i, (b, ca, cb, h, w)) in [
        (1usize, 1usize, 1usize, 1usize, 1usize),
        (2, 32, 16, 8, 8),
        (3, 5, 7, 9, 11),
    ]
    .into_iter()
    .enumerate()
    {
        let s = seed.wrapping_add(i as u32);
        let inputs = vec![
            Input::randn("a", &[b, ca, h, w], s, 0, 1.0),
            Input::randn("b", &[b, cb, h, w], s, 1, 1.0),
            Input::randn("ff", &[b, h * w, 2 * ca], s, 2, 2.0),
        ];
        check_gpu_against_cpu(
            &format!("geglu/concat b{b} ca{ca} cb{cb} {h}x{w}"),
            s,
            &inputs,
            |g, x| Ok(vec![g.concat_channels(&x[0], &x[1])?, g.geglu(&x[2])?]),
            |cpu, x| Ok(vec![cpu.concat_channels(&x[0], &x[1])?, cpu.geglu(&x[2])?]),
            TOL,
        );
    }
}

#[test]
fn vit_tokens_match_cpu_mirror() {
    let seed = seed_for("vit_tokens");
    for (i, (b, d, gh, gw)) in [
        (1usize, 64usize, 8usize, 8usize),
        (2, 384, 16, 16),
        (3, 5, 3, 7),
    ]
    .into_iter()
    .enumerate()
    {
        let s = seed.wrapping_add(i as u32);
        let inputs = vec![
            Input::randn("patches", &[b, d, gh, gw], s, 0, 1.0),
            Input::randn("cls", &[1, 1, d], s, 1, 1.0),
            Input::randn("pos", &[1, 1 + gh * gw, d], s, 2, 1.0),
        ];
        check_gpu_against_cpu(
            &format!("vit_tokens b{b} d{d} {gh}x{gw}"),
            s,
            &inputs,
            |g, x| Ok(vec![g.vit_tokens(&x[0], &x[1], &x[2])?]),
            |cpu, x| Ok(vec![cpu.vit_tokens(&x[0], &x[1], &x[2])?]),
            TOL,
        );
    }
}

#[test]
fn softmax_centroid_matches_cpu_mirror() {
    let seed = seed_for("softmax_centroid");
    for (i, (n, h, w, t)) in [
        (1usize, 64usize, 64usize, 0.1f32),
        (4, 64, 64, 1.0),
        (3, 7, 13, 0.5),
    ]
    .into_iter()
    .enumerate()
    {
        let s = seed.wrapping_add(i as u32);
        let inputs = vec![Input::randn("x", &[n, h, w], s, 0, 1.0)];
        check_gpu_against_cpu(
            &format!("softmax_centroid {n}x{h}x{w} t {t}"),
            s,
            &inputs,
            |g, x| {
                let (p, c) = g.softmax_centroid(&x[0], t)?;
                Ok(vec![p, c])
            },
            |cpu, x| {
                let (p, c) = cpu.softmax_centroid(&x[0], t)?;
                Ok(vec![p, c])
            },
            TOL,
        );
    }
}

#[test]
fn softmax_centroid_finds_a_peak() {
    // A single hot cell at (x 10, y 40) dominates at low temperature.
    use embodied_diffusion::cpu::{CpuBackend, CpuTensor};
    let mut map = vec![0.0f32; 64 * 64];
    map[40 * 64 + 10] = 5.0;
    let (_, c) = CpuBackend
        .softmax_centroid(&CpuTensor::new(map, &[1, 64, 64]).unwrap(), 0.05)
        .unwrap();
    assert!(
        (c.data[0] - 10.0).abs() < 1e-3 && (c.data[1] - 40.0).abs() < 1e-3,
        "centroid {:?}",
        c.data
    );
}

#[test]
fn preprocess_frame_matches_cpu_mirror_in_every_format_and_stride() {
    use embodied_diffusion::cpu::resample::preprocess_frame as cpu_preprocess;
    use embodied_diffusion::gpu::Graph;
    use embodied_diffusion::kernels::preprocess_frame;
    use embodied_diffusion::ops::{pack_frame, preprocess_params};
    use embodied_diffusion::{Frame, FrameLayout};
    use embodied_diffusion_conformance::{assert_close, encode_frame, gpu};
    let seed = seed_for("preprocess");
    let (mean, std) = ([0.485f32, 0.456, 0.406], [0.229f32, 0.224, 0.225]);
    let ctx = gpu();
    for (i, (h, w, oh, ow)) in [
        (480usize, 640usize, 224usize, 224usize),
        (31, 17, 56, 42),
        (1, 1, 14, 14),
    ]
    .into_iter()
    .enumerate()
    {
        let s = seed.wrapping_add(i as u32);
        let rgb: Vec<u8> = (0..h * w * 3)
            .map(|j| (embodied_diffusion::cpu::common::pcg_hash(s ^ j as u32) & 0xff) as u8)
            .collect();
        let reference = {
            let p = preprocess_params(&FrameLayout::rgb8(w, h), oh, ow, mean, std).unwrap();
            let mut y = vec![0.0f32; 3 * oh * ow];
            cpu_preprocess(&p, &rgb, &mut y);
            y
        };
        for format in PixelFormat::ALL {
            for pad in [0usize, 3, 64] {
                let bytes = encode_frame(&rgb, w, h, format, pad);
                let stride = w * format.bytes_per_pixel() + pad;
                let frame = Frame::new(w, h, format, stride, &bytes);
                let used = frame.checked_bytes().unwrap();
                let what = format!("preprocess {w}x{h} {} stride {stride}", format.name());
                let p = preprocess_params(&frame.layout, oh, ow, mean, std).unwrap();
                let mut want = vec![0.0f32; 3 * oh * ow];
                cpu_preprocess(&p, used, &mut want);
                // The same picture in any layout gives the same tensor, bit for bit.
                assert!(want == reference, "{what}: the mirror differs from RGB8");
                let words = pack_frame(used);
                let mut g = Graph::new(&ctx);
                let t = g.input_words("frame", words.len());
                let y = preprocess_frame(&mut g, &t, &frame.layout, (oh, ow), mean, std).unwrap();
                g.output(y).unwrap();
                let mut plan = g.build().unwrap();
                plan.write_words(t, &words).unwrap();
                plan.poison();
                let got = plan.run().unwrap().remove(0);
                assert_close(&what, s, &got, &want, TOL);
            }
        }
    }
}

#[test]
fn scheduler_step_matches_cpu_mirror() {
    use embodied_diffusion::ops::{Noise, STEP_COEFFICIENT_FLOATS};
    use embodied_diffusion::sampler::{
        step_coefficients, PredictionType, SamplerKind, SchedulerConfig,
    };
    let seed = seed_for("scheduler_step");
    for (i, (kind, prediction)) in [
        (SamplerKind::Ddpm, PredictionType::Epsilon),
        (SamplerKind::Ddim { eta: 0.0 }, PredictionType::Epsilon),
        (SamplerKind::Ddim { eta: 1.0 }, PredictionType::Sample),
    ]
    .into_iter()
    .enumerate()
    {
        let s = seed.wrapping_add(i as u32);
        let cfg = SchedulerConfig {
            kind,
            prediction,
            ..Default::default()
        };
        let (_, coeffs) = step_coefficients(&cfg, 5).unwrap();
        let table = embodied_diffusion::ops::coefficient_table(&coeffs);
        let n = 4 * 64 * 64 + 3;
        let inputs = vec![
            Input::randn("x", &[n], s, 0, 1.0),
            Input::randn("model", &[2 * n], s, 1, 1.0),
            Input::randn("noise", &[n], s, 2, 1.0),
            Input {
                name: "coefficients",
                shape: vec![5, STEP_COEFFICIENT_FLOATS],
                data: table,
            },
            Input {
                name: "seed",
                shape: vec![1],
                data: embodied_diffusion::ops::seed_tensor_data(s).to_vec(),
            },
        ];
        fn case<B: Backend>(
            be: &mut B,
            x: &[B::Tensor],
        ) -> embodied_diffusion::Result<Vec<B::Tensor>> {
            let n = be.shape(&x[0])[0];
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
            ])
        }
        check_gpu_against_cpu(
            &format!("scheduler_step {kind:?} {prediction:?}"),
            s,
            &inputs,
            case,
            case,
            TOL,
        );
    }
}

#[test]
fn film_transpose_and_patch_map_match_cpu_mirror() {
    let seed = seed_for("film_transpose");
    for (i, (b, c, h, w)) in [
        (1usize, 1usize, 1usize, 1usize),
        (2, 128, 16, 16),
        (3, 5, 7, 9),
    ]
    .into_iter()
    .enumerate()
    {
        let s = seed.wrapping_add(i as u32);
        let inputs = vec![
            Input::randn("x", &[b, c, h, w], s, 0, 1.0),
            Input::randn("film", &[b, 2 * c], s, 1, 0.5),
            Input::randn("tokens", &[b, 1 + h * w, c], s, 2, 1.0),
        ];
        fn case<B: Backend>(
            be: &mut B,
            x: &[B::Tensor],
        ) -> embodied_diffusion::Result<Vec<B::Tensor>> {
            let s = be.shape(&x[0]);
            let flat = be.reshape(&x[0], &[s[0], s[1], s[2] * s[3]])?;
            Ok(vec![
                be.film(&x[0], &x[1])?,
                be.transpose(&flat)?,
                be.vit_patch_map(&x[2], s[2], s[3])?,
            ])
        }
        check_gpu_against_cpu(
            &format!("film/transpose/patch_map [{b},{c},{h},{w}]"),
            s,
            &inputs,
            case,
            case,
            TOL,
        );
    }
}

#[test]
fn goal_selection_and_start_goal_map_match_cpu_mirror() {
    use embodied_diffusion::ops::{GoalParams, GoalRequest, GOAL_REQUEST_FLOATS};
    let seed = seed_for("planning");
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
    let bottom = GoalRequest::new([31.5, 63.0], 2.0);
    // Choose; the caller's goal; a hint (kept or moved, as the random map decides); a start
    // off the bottom centre with a wider blob (run inputs, not plan parameters).
    for (i, request) in [
        bottom,
        GoalRequest {
            goal: Some([10.0, 5.0]),
            ..bottom
        },
        GoalRequest {
            hint: Some([10.0, 5.0]),
            ..bottom
        },
        GoalRequest {
            hint: Some([40.0, 20.0]),
            ..bottom
        },
        GoalRequest::new([12.0, 50.0], 3.5),
    ]
    .into_iter()
    .enumerate()
    {
        let s = seed.wrapping_add(i as u32);
        let mut t = Input::randn("t", &[1, 1, 64, 64], s, 0, 1.0);
        t.data
            .iter_mut()
            .for_each(|v| *v = 1.0 / (1.0 + (-*v).exp()));
        let inputs = |r: &GoalRequest| {
            vec![
                t.clone(),
                Input {
                    name: "request",
                    shape: vec![GOAL_REQUEST_FLOATS],
                    data: r.to_floats().to_vec(),
                },
            ]
        };
        fn run<B: Backend>(
            be: &mut B,
            x: &[B::Tensor],
            p: &GoalParams,
        ) -> embodied_diffusion::Result<Vec<B::Tensor>> {
            let goal = be.select_goal(&x[0], &x[1], p)?;
            let cond = be.start_goal_map(&x[0], &x[1], &goal, p)?;
            Ok(vec![goal, cond])
        }
        let c = check_gpu_against_cpu(
            &format!("planning request {request:?}"),
            s,
            &inputs(&request),
            |g, x| run(g, x, &p),
            |cpu, x| run(cpu, x, &p),
            TOL,
        );
        assert_eq!(c.len(), 2);
        // Conditioning gains (input ablations): GPU against CPU, and the CPU output is the
        // gains times the full conditioning.
        let ablated = GoalRequest {
            start_goal_gain: 0.5,
            traversability_gain: 0.0,
            ..request
        };
        check_gpu_against_cpu(
            &format!("planning ablated request {request:?}"),
            s,
            &inputs(&ablated),
            |g, x| run(g, x, &p),
            |cpu, x| run(cpu, x, &p),
            TOL,
        );
        let mut cpu = embodied_diffusion::cpu::CpuBackend;
        let tensors = |inputs: Vec<Input>| -> Vec<_> {
            inputs
                .iter()
                .map(|i| embodied_diffusion::cpu::CpuTensor::new(i.data.clone(), &i.shape).unwrap())
                .collect()
        };
        let (full, half) = (
            run(&mut cpu, &tensors(inputs(&request)), &p).unwrap(),
            run(&mut cpu, &tensors(inputs(&ablated)), &p).unwrap(),
        );
        let n = 64 * 64;
        assert!(
            half[1].data[..n]
                .iter()
                .zip(&full[1].data[..n])
                .all(|(h, f)| *h == 0.5 * f),
            "S_g gain 0.5"
        );
        assert!(
            half[1].data[n..].iter().all(|v| *v == 0.0)
                && full[1].data[n..].iter().any(|v| *v != 0.0),
            "T gain 0"
        );
        // The start blob peaks at the request's start.
        let [sx, sy] = request.start.map(|v| v.round() as usize);
        assert!(
            (full[1].data[sy * 64 + sx] - 1.0).abs() < 0.2,
            "no start blob at {:?}",
            request.start
        );
    }
}

/// The robot's floor through one-cell channels: up from the floor the robot stands on,
/// across the top and down into a room (reached only by growing up, sideways and down,
/// lanes racing on the GPU), beside a detached room that scores higher. The GPU's chosen
/// goal is the mirror's, in the reached room.
#[test]
fn goal_on_the_robots_floor_matches_cpu_mirror() {
    use embodied_diffusion::ops::{GoalRequest, GOAL_REQUEST_FLOATS};
    let seed = seed_for("planning floor");
    let room = |x: usize, y: usize| (46..63).contains(&x) && (20..31).contains(&y);
    let map: Vec<f32> = (0..64 * 64)
        .map(|i| {
            let (x, y): (usize, usize) = (i % 64, i / 64);
            let floor = (10..45).contains(&x) && y >= 50;
            let channels =
                (x == 10 && y < 50) || (y == 0 && (10..55).contains(&x)) || (x == 54 && y < 20);
            let detached = (25..41).contains(&x) && (2..13).contains(&y);
            if floor || channels || room(x, y) || detached {
                0.9
            } else {
                0.1
            }
        })
        .collect();
    let p = embodied_diffusion::pipeline::goal_params(64);
    let inputs = vec![
        Input {
            name: "t",
            shape: vec![1, 1, 64, 64],
            data: map,
        },
        Input {
            name: "request",
            shape: vec![GOAL_REQUEST_FLOATS],
            data: GoalRequest::new([31.5, 63.0], 2.0).to_floats().to_vec(),
        },
    ];
    check_gpu_against_cpu(
        "goal on the robot's floor",
        seed,
        &inputs,
        |g, x| Ok(vec![g.select_goal(&x[0], &x[1], &p)?]),
        |cpu, x| Ok(vec![cpu.select_goal(&x[0], &x[1], &p)?]),
        TOL,
    );
    let tensor =
        |i: &Input| embodied_diffusion::cpu::CpuTensor::new(i.data.clone(), &i.shape).unwrap();
    let goal = embodied_diffusion::cpu::CpuBackend
        .select_goal(&tensor(&inputs[0]), &tensor(&inputs[1]), &p)
        .unwrap();
    let (x, y) = (goal.data[0], goal.data[1]);
    assert!(
        room(x as usize, y as usize),
        "goal ({x}, {y}) is not in the reached room"
    );
}

#[test]
fn goal_selection_prefers_distant_traversable_cells() {
    use embodied_diffusion::cpu::{CpuBackend, CpuTensor};
    use embodied_diffusion::ops::{GoalRequest, GOAL_REQUEST_FLOATS};
    // Traversable only in a corridor x in 40..48 up to y >= 10; the goal must land in it, far from the start.
    let map: Vec<f32> = (0..64 * 64)
        .map(|i| {
            let (x, y) = (i % 64, i / 64);
            if (40..48).contains(&x) && y >= 10 {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    let p = embodied_diffusion::ops::GoalParams {
        exclude_radius: 12.0,
        ..embodied_diffusion::pipeline::goal_params(64)
    };
    let t = CpuTensor::new(map, &[1, 1, 64, 64]).unwrap();
    let request = GoalRequest::new([44.0, 63.0], 2.0).to_floats().to_vec();
    let req = CpuTensor::new(request, &[GOAL_REQUEST_FLOATS]).unwrap();
    let g = CpuBackend.select_goal(&t, &req, &p).unwrap();
    let (x, y) = (g.data[0], g.data[1]);
    assert!(
        (42.0..=45.0).contains(&x) && y <= 14.0,
        "goal at ({x}, {y})"
    );
    assert_eq!(g.data[3], 0.0);
}

#[test]
fn device_limit_kernels_match_cpu_mirror() {
    use embodied_diffusion::cpu::{peak, CpuTensor};
    use embodied_diffusion::kernels::peak as gpu_peak;
    use embodied_diffusion::ops::{copy_peak_params, fma_peak_params};
    let seed = seed_for("peak");
    // Contracting coefficients (|a| < 1) keep 300 rounds finite and the chains distinct.
    let mut x = Input::randn("x", &[4 * 37], seed, 0, 1.0);
    for l in 0..4 {
        x.data[l] = 0.9 + 0.02 * l as f32;
        x.data[4 + l] = 0.01 * (l as f32 - 1.5);
    }
    let (threads, iterations) = (1000, 300);
    check_gpu_against_cpu(
        "fma_peak",
        seed,
        std::slice::from_ref(&x),
        |g, ids| Ok(vec![gpu_peak::fma_peak(g, &ids[0], threads, iterations)?]),
        |_, xs| {
            let p = fma_peak_params(threads, iterations, xs[0].data.len())?;
            let mut y = vec![0.0; threads * 4];
            peak::fma_peak(&p, &xs[0].data, &mut y);
            Ok(vec![CpuTensor::new(y, &[threads * 4])?])
        },
        TOL,
    );
    let big = Input::randn("x", &[4 * 70001], seed, 1, 1.0);
    check_gpu_against_cpu(
        "copy_peak",
        seed,
        std::slice::from_ref(&big),
        |g, ids| Ok(vec![gpu_peak::copy_peak(g, &ids[0])?]),
        |_, xs| {
            let p = copy_peak_params(xs[0].data.len())?;
            let mut y = vec![0.0; xs[0].data.len()];
            peak::copy_peak(&p, &xs[0].data, &mut y);
            Ok(vec![CpuTensor::new(y, &xs[0].shape)?])
        },
        1e-12,
    );
    assert!(
        fma_peak_params(10, 1, 8).is_err() && copy_peak_params(6).is_err(),
        "bad lengths are errors"
    );
}
