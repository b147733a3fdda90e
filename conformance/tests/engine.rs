//! The public inference API: the fused GPU plan and the native CPU plan against the CPU
//! reference sampler, the one-submission / one-readback contract, weights bound once,
//! determinism (thread counts included), and bad input.

use embodied_diffusion::model::network::Preset;
use embodied_diffusion::sampler::SamplerKind;
use embodied_diffusion::{
    BackendChoice, Engine, EngineOptions, Error, Frame, InferOptions, RobotState,
};
use embodied_diffusion_conformance::{assert_close, encode_frame, seed_for};

fn frame(seed: u32, w: usize, h: usize) -> Vec<u8> {
    (0..w * h * 3)
        .map(|i| (embodied_diffusion::cpu::common::pcg_hash(seed ^ i as u32) & 0xff) as u8)
        .collect()
}

fn engine(backend: BackendChoice, seed: u32) -> Engine {
    Engine::random(
        Preset::Tiny,
        seed,
        &EngineOptions {
            backend,
            ..Default::default()
        },
    )
    .unwrap_or_else(|e| panic!("{e}"))
}

const STATE: RobotState<'static> = RobotState {
    pose: [0.0, 0.0, 0.3, 0.0, 0.02, 0.1],
    embodiment: "ugv",
};

#[test]
fn gpu_sampler_matches_cpu_reference_sampler() {
    sampler_matches_cpu_reference_sampler(BackendChoice::Gpu, "gpu");
}

#[test]
fn native_sampler_matches_cpu_reference_sampler() {
    sampler_matches_cpu_reference_sampler(BackendChoice::Cpu, "cpu: native");
}

fn sampler_matches_cpu_reference_sampler(backend: BackendChoice, name: &str) {
    let seed = seed_for(&format!("engine {name} vs reference"));
    let rgb = frame(seed, 96, 80);
    let f = Frame::rgb8(96, 80, &rgb);
    let mut gpu = engine(backend, seed);
    let mut cpu = engine(BackendChoice::Reference, seed);
    for (sampler, goal) in [
        (SamplerKind::Ddim { eta: 0.0 }, None),
        (SamplerKind::Ddpm, Some([20.0, 8.0])),
    ] {
        let o = InferOptions {
            candidates: 2,
            steps: 2,
            sampler,
            seed: seed ^ 77,
            goal,
            ..Default::default()
        };
        let g = gpu.infer(&f, &STATE, &o).unwrap();
        let c = cpu.infer(&f, &STATE, &o).unwrap();
        assert!(
            g.backend.starts_with(name) && c.backend == "cpu reference",
            "{} / {}",
            g.backend,
            c.backend
        );
        assert_close(
            &format!("{sampler:?} traversability"),
            seed,
            &g.traversability,
            &c.traversability,
            1e-5,
        );
        assert_eq!(g.goal, c.goal, "goal cells differ");
        assert_eq!(g.goal_from_caller, goal.is_some());
        if let Some(goal) = goal {
            assert_eq!(g.goal, goal);
        }
        assert_eq!(g.heatmaps.len(), 2);
        // The first step starts at t = 999, where the cosine schedule's alpha_bar is tiny:
        // x0 = (x - sqrt(1 - ab) eps) / sqrt(ab) multiplies the UNet's ~1e-6 GPU/CPU
        // difference by 1e2-1e4 wherever x0 is not clipped, so the heatmaps agree to ~1e-4
        // (seen: up to 1.3e-4) while every network output agrees to ~1e-6.
        for k in 0..2 {
            assert_close(
                &format!("{sampler:?} heatmap {k}"),
                seed,
                &g.heatmaps[k],
                &c.heatmaps[k],
                1e-3,
            );
            assert!(g.heatmaps[k].iter().all(|v| (0.0..=1.0).contains(v)));
        }
    }
}

#[test]
fn one_submission_and_one_readback_per_inference_and_plans_are_reused() {
    let mut e = engine(BackendChoice::Gpu, 3);
    let rgb = frame(1, 64, 48);
    let f = Frame::rgb8(64, 48, &rgb);
    let o = InferOptions {
        candidates: 2,
        steps: 2,
        ..Default::default()
    };
    let a = e.infer(&f, &STATE, &o).unwrap();
    let first = e.last_stats().unwrap().clone();
    let b = e.infer(&f, &STATE, &o).unwrap();
    let second = e.last_stats().unwrap().clone();
    assert_eq!((first.submissions, first.readbacks), (1, 1));
    assert_eq!(
        (second.submissions, second.readbacks, second.runs),
        (2, 2, 2)
    );
    assert_eq!(
        e.plan_count(),
        1,
        "the second inference must reuse the plan"
    );
    assert!(second.dispatches_per_run > 50, "{second:?}");
    // Read back: T (64x64), goal (4), K heatmaps; nothing else.
    assert_eq!(second.bytes_read_back_per_run, (4096 + 4 + 2 * 4096) * 4);
    assert!(b.timings.plan_build_ms == 0.0 && a.timings.plan_build_ms > 0.0);
    assert!(
        a.timings.plan_record_ms > 0.0
            && a.timings.plan_record_ms < a.timings.plan_build_ms
            && b.timings.plan_record_ms == 0.0,
        "{:?}",
        a.timings
    );
    assert_eq!(a.heatmaps, b.heatmaps, "same seed, same output");
    let c = e
        .infer(
            &f,
            &STATE,
            &InferOptions {
                seed: 99,
                ..o.clone()
            },
        )
        .unwrap();
    assert_ne!(
        a.heatmaps, c.heatmaps,
        "another seed must change the samples"
    );
    assert_eq!(
        e.plan_count(),
        1,
        "the seed is a run input, not part of the plan"
    );
}

#[test]
fn native_inference_is_identical_on_any_thread_count() {
    use embodied_diffusion::native::NativeOptions;
    let rgb = frame(6, 64, 48);
    let f = Frame::rgb8(64, 48, &rgb);
    let o = InferOptions {
        candidates: 3,
        steps: 3,
        seed: 5,
        sampler: SamplerKind::Ddim { eta: 1.0 },
        ..Default::default()
    };
    let run = |threads: usize| {
        let options = EngineOptions {
            backend: BackendChoice::Cpu,
            cpu: NativeOptions { threads },
            ..Default::default()
        };
        let mut e = Engine::random(Preset::Tiny, 8, &options).unwrap();
        assert!(
            e.backend_name().contains(&format!("{threads} threads")),
            "{}",
            e.backend_name()
        );
        e.infer(&f, &STATE, &o).unwrap()
    };
    let one = run(1);
    for threads in [2, 3] {
        let p = run(threads);
        assert!(
            p.traversability == one.traversability
                && p.heatmaps == one.heatmaps
                && p.goal == one.goal,
            "{threads} threads change the output"
        );
    }
}

/// Plan memory of a K = 1 inference at `steps` steps on a backend.
fn plan_memory(backend: BackendChoice, steps: usize) -> (u64, u64) {
    let mut e = engine(backend, 9);
    let rgb = frame(2, 32, 32);
    e.infer(
        &Frame::rgb8(32, 32, &rgb),
        &STATE,
        &InferOptions {
            candidates: 1,
            steps,
            ..Default::default()
        },
    )
    .unwrap();
    match backend {
        BackendChoice::Gpu => {
            let s = e.last_stats().unwrap();
            (s.constant_bytes, s.memory_bytes())
        }
        _ => {
            let s = e.native_stats()[0];
            (s.constant_bytes, s.memory_bytes())
        }
    }
}

#[test]
fn plans_hold_one_copy_of_the_weights_whatever_the_step_count() {
    // Each added step adds one row to the coefficient table and to every resnet's time
    // table, and nothing else: the UNet's weights are bound once per graph.
    use embodied_diffusion::pipeline::StepPlan;
    let net = embodied_diffusion::model::network::Network::random(Preset::Tiny, 9).unwrap();
    let plan = StepPlan::new(
        &net,
        &InferOptions {
            candidates: 1,
            steps: 1,
            ..Default::default()
        },
    )
    .unwrap();
    let per_step = 4
        * (8 + plan
            .time_tables
            .iter()
            .map(|t| t.shape[1] as u64)
            .sum::<u64>());
    for backend in [BackendChoice::Cpu, BackendChoice::Gpu] {
        let (c6, m6) = plan_memory(backend, 6);
        let (c20, m20) = plan_memory(backend, 20);
        assert_eq!(
            c20 - c6,
            14 * per_step,
            "{backend:?}: constants grow by {} bytes from 6 to 20 steps",
            c20 - c6
        );
        // Activations reuse the same arena slots step after step (the first steps' edges
        // aside, hence 6 and not 1 as the baseline).
        assert_eq!(
            m20 - m6,
            c20 - c6,
            "{backend:?}: plan memory grows by {} bytes from 6 to 20 steps",
            m20 - m6
        );
    }
}

#[test]
fn auto_takes_a_hardware_gpu_or_else_the_native_cpu_backend() {
    use embodied_diffusion::gpu::context::{adapter_infos, hardware_adapter, is_software_adapter};
    use embodied_diffusion::gpu::GpuOptions;
    let e = engine(BackendChoice::Auto, 1);
    match hardware_adapter(&GpuOptions::default()) {
        Ok(name) => assert!(
            e.backend_name() == format!("gpu: {name}")
                && e.selection.starts_with("auto: hardware GPU"),
            "{}",
            e.selection
        ),
        Err(found) => {
            assert!(
                e.backend_name().starts_with("cpu: native")
                    && e.selection.contains("no hardware GPU")
                    && e.selection.contains(&found),
                "{}",
                e.selection
            );
            // The adapter the GPU tests use is then a software one.
            let ctx = embodied_diffusion_conformance::gpu();
            let info = adapter_infos(&GpuOptions::default())
                .into_iter()
                .find(|i| i.name == ctx.report.name);
            assert!(
                info.is_some_and(|i| is_software_adapter(&i)),
                "{} is not classed as software",
                ctx.report.name
            );
        }
    }
    let e = engine(BackendChoice::Reference, 1);
    assert!(e.backend_name() == "cpu reference" && e.warning.is_some());
}

#[test]
fn bad_inputs_are_clear_errors() {
    let mut e = engine(BackendChoice::Cpu, 5);
    let rgb = frame(1, 32, 32);
    let f = Frame::rgb8(32, 32, &rgb);
    let o = InferOptions {
        candidates: 1,
        steps: 1,
        ..Default::default()
    };
    let msg = |r: Result<_, Error>| {
        r.map(|_: embodied_diffusion::Prediction| ())
            .unwrap_err()
            .to_string()
    };
    assert!(msg(e.infer(
        &f,
        &STATE,
        &InferOptions {
            candidates: 0,
            ..o.clone()
        }
    ))
    .contains("candidates"));
    assert!(msg(e.infer(
        &f,
        &STATE,
        &InferOptions {
            steps: 0,
            ..o.clone()
        }
    ))
    .contains("inference steps"));
    assert!(msg(e.infer(
        &f,
        &STATE,
        &InferOptions {
            goal: Some([70.0, 3.0]),
            ..o.clone()
        }
    ))
    .contains("outside"));
    assert!(msg(e.infer(&Frame::rgb8(32, 31, &rgb), &STATE, &o)).contains("needs 2976 bytes"));
    assert!(msg(e.infer(&Frame::rgb8(0, 0, &[]), &STATE, &o)).contains("frame"));
    assert!(msg(e.infer(
        &f,
        &RobotState {
            pose: [f32::INFINITY, 0.0, 0.0, 0.0, 0.0, 0.0],
            embodiment: "ugv"
        },
        &o
    ))
    .contains("component 0"));
    assert!(msg(e.infer(
        &f,
        &RobotState {
            pose: [0.0; 6],
            embodiment: "boat"
        },
        &o
    ))
    .contains("boat"));
}

#[test]
fn engine_is_send_and_network_is_shareable() {
    fn assert_send<T: Send>() {}
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send::<Engine>();
    assert_send_sync::<embodied_diffusion::model::network::Network>();
    assert_send_sync::<embodied_diffusion::gpu::GpuContext>();
    // An engine moved to another thread serves there.
    let handle = std::thread::spawn(|| {
        let mut e = engine(BackendChoice::Cpu, 2);
        let rgb = frame(4, 16, 16);
        e.infer(
            &Frame::rgb8(16, 16, &rgb),
            &STATE,
            &InferOptions {
                candidates: 1,
                steps: 1,
                ..Default::default()
            },
        )
        .map(|p| p.heatmaps.len())
    });
    assert_eq!(handle.join().unwrap().unwrap(), 1);
}

#[test]
fn every_gemm_tiling_gives_the_same_inference_bits() {
    // Tilings only regroup the work; each output sums over k in the same order, so a
    // whole inference (backbone, student, 2 UNet steps) is bit-identical across them.
    use embodied_diffusion::gpu::{GemmTiling, GpuOptions, Tuning};
    let rgb = frame(5, 64, 48);
    let f = Frame::rgb8(64, 48, &rgb);
    let o = InferOptions {
        candidates: 2,
        steps: 2,
        seed: 11,
        ..Default::default()
    };
    let mut reference = engine(BackendChoice::Gpu, 4);
    let want = reference.infer(&f, &STATE, &o).unwrap();
    assert_eq!(
        want.timings.plan_tuning_ms, 0.0,
        "the default tiling measures nothing"
    );
    for t in [
        GemmTiling::DEFAULT,
        GemmTiling::CANDIDATES[5],
        GemmTiling::CANDIDATES[7],
    ] {
        assert!(GemmTiling::CANDIDATES.contains(&t));
        let options = EngineOptions {
            backend: BackendChoice::Gpu,
            gpu: GpuOptions {
                tuning: Tuning::Fixed(t),
                ..Default::default()
            },
            ..Default::default()
        };
        let mut e = Engine::random(Preset::Tiny, 4, &options).unwrap();
        let got = e.infer(&f, &STATE, &o).unwrap();
        assert!(
            got.traversability == want.traversability && got.heatmaps == want.heatmaps,
            "tiling {t} changes the output against the default tilings"
        );
    }
}

/// A camera's BGRA8 frame with padded rows (as ROS drivers deliver them) gives the same
/// prediction, bit for bit, as the same picture in packed RGB8, on the GPU and native plans.
#[test]
fn every_pixel_format_and_row_stride_gives_the_rgb8_prediction() {
    use embodied_diffusion::PixelFormat;
    let (w, h) = (37, 29);
    let rgb = frame(seed_for("pixel formats"), w, h);
    let o = InferOptions {
        candidates: 2,
        steps: 2,
        ..Default::default()
    };
    for backend in [BackendChoice::Gpu, BackendChoice::Cpu] {
        let mut e = engine(backend, 4);
        let want = e.infer(&Frame::rgb8(w, h, &rgb), &STATE, &o).unwrap();
        for format in [PixelFormat::Bgr8, PixelFormat::Rgba8, PixelFormat::Bgra8] {
            let pad = 12;
            let stride = w * format.bytes_per_pixel() + pad;
            let bytes = encode_frame(&rgb, w, h, format, pad);
            let got = e
                .infer(&Frame::new(w, h, format, stride, &bytes), &STATE, &o)
                .unwrap();
            assert!(
                got.traversability == want.traversability && got.heatmaps == want.heatmaps,
                "{backend:?} {}: the prediction differs from RGB8",
                format.name()
            );
        }
    }
}

/// An application's own wgpu device (default limits, as a renderer would open it) serves
/// two engines sharing one context and one network: the same predictions as an engine on
/// its own device, and the second engine's plan builds no new pipeline.
#[test]
fn engines_share_an_application_device_context_and_network() {
    use embodied_diffusion::gpu::{GpuContext, GpuOptions};
    use embodied_diffusion::model::network::Network;
    use embodied_diffusion::Runtime;
    use std::sync::Arc;
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter =
        pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
            .expect("an adapter (lavapipe in CI)");
    let (device, queue) =
        pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor::default()))
            .expect("a device with default limits");
    // Adapter info of another device is refused by name.
    let other = wgpu::AdapterInfo {
        name: "another adapter".into(),
        ..adapter.get_info()
    };
    let e = GpuContext::from_device(
        &other,
        device.clone(),
        queue.clone(),
        &GpuOptions::default(),
    )
    .err()
    .expect("info of another adapter accepted");
    assert!(e.to_string().contains("another adapter"), "{e}");
    let ctx = GpuContext::from_device(&adapter.get_info(), device, queue, &GpuOptions::default())
        .unwrap();
    let net = Arc::new(Network::random(Preset::Tiny, 3).unwrap());
    let mut first = Engine::on_runtime(net.clone(), Runtime::Gpu(ctx.clone()), "app device");
    let mut second = Engine::on_runtime(
        first.shared_network(),
        Runtime::Gpu(ctx.clone()),
        "app device",
    );
    let mut own = Engine::new(
        net.clone(),
        &EngineOptions {
            backend: BackendChoice::Gpu,
            ..Default::default()
        },
    )
    .unwrap();
    let rgb = frame(seed_for("shared device"), 48, 40);
    let f = Frame::rgb8(48, 40, &rgb);
    let o = InferOptions {
        candidates: 2,
        steps: 2,
        ..Default::default()
    };
    let a = first.infer(&f, &STATE, &o).unwrap();
    let pipelines = ctx.pipeline_count();
    let b = second.infer(&f, &STATE, &o).unwrap();
    assert_eq!(
        ctx.pipeline_count(),
        pipelines,
        "the second engine compiled pipelines again"
    );
    let c = own.infer(&f, &STATE, &o).unwrap();
    assert!(a.heatmaps == b.heatmaps && a.heatmaps == c.heatmaps);
    assert!(a.traversability == c.traversability);
    assert_eq!(Arc::strong_count(&net), 4, "one network for three engines");
}

/// Plans are bounded: a new frame size beyond the capacity drops the least recently used
/// plan (and its memory), a plan in use is kept, and `clear_plans` drops them all.
#[test]
fn plans_are_kept_in_a_bounded_cache() {
    for backend in [BackendChoice::Gpu, BackendChoice::Cpu] {
        let mut e = engine(backend, 6);
        e.set_plan_capacity(2);
        let o = InferOptions {
            candidates: 1,
            steps: 1,
            ..Default::default()
        };
        let run = |e: &mut Engine, w: usize| {
            let rgb = frame(w as u32, w, 24);
            e.infer(&Frame::rgb8(w, 24, &rgb), &STATE, &o).unwrap()
        };
        let first = run(&mut e, 30);
        run(&mut e, 31);
        run(&mut e, 30); // 30 is now the most recent
        let two = e.resources();
        run(&mut e, 32); // drops 31
        assert_eq!(e.plan_count(), 2, "{backend:?}");
        let again = run(&mut e, 30);
        assert_eq!(again.timings.plan_build_ms, 0.0, "{backend:?}: 30 was kept");
        assert!(again.heatmaps == first.heatmaps);
        assert!(
            run(&mut e, 31).timings.plan_build_ms > 0.0,
            "{backend:?}: 31 was dropped"
        );
        assert!(
            e.resources().plan_memory_bytes <= two.plan_memory_bytes * 11 / 10,
            "{backend:?}: plan memory grew past two plans"
        );
        e.clear_plans();
        assert_eq!(e.plan_count(), 0);
        assert_eq!(e.resources().plan_memory_bytes, 0);
    }
}

/// Per-frame values are run inputs, not plan keys: one plan serves every start, goal, hint,
/// blob sigma, conditioning ablation and seed, and each result equals a fresh engine's (on
/// the GPU and the native backend), so nothing of an earlier run's values stays behind.
#[test]
fn per_frame_values_run_on_one_plan() {
    use embodied_diffusion::Conditioning;
    let rgb = frame(9, 40, 30);
    let f = Frame::rgb8(40, 30, &rgb);
    let base = InferOptions {
        candidates: 2,
        steps: 2,
        ..Default::default()
    };
    let variants = [
        base.clone(),
        InferOptions {
            start: Some([10.0, 60.0]),
            blob_sigma: 3.5,
            seed: 5,
            ..base.clone()
        },
        InferOptions {
            goal: Some([40.0, 12.0]),
            conditioning: Conditioning {
                start_goal: true,
                traversability: false,
            },
            ..base.clone()
        },
        InferOptions {
            goal_hint: Some([50.0, 20.0]),
            start: Some([31.5, 50.0]),
            conditioning: Conditioning {
                start_goal: false,
                traversability: true,
            },
            ..base.clone()
        },
    ];
    for backend in [BackendChoice::Gpu, BackendChoice::Cpu] {
        let mut shared = engine(backend, 12);
        let mut results = Vec::new();
        for o in &variants {
            let p = shared.infer(&f, &STATE, o).unwrap();
            let fresh = engine(backend, 12).infer(&f, &STATE, o).unwrap();
            assert_eq!(
                (&p.heatmaps, p.goal, p.start),
                (&fresh.heatmaps, fresh.goal, fresh.start),
                "{backend:?} {o:?}: the shared plan differs from a fresh one"
            );
            results.push(p.heatmaps);
        }
        assert_eq!(shared.plan_count(), 1, "{backend:?}: one plan for all");
        for (i, r) in results.iter().enumerate().skip(1) {
            assert_ne!(r, &results[0], "{backend:?}: variant {i} changed nothing");
        }
    }
}
