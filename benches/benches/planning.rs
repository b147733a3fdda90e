//! The host planning step of one replan, beside the inference it follows: K = 4 heatmaps of
//! the shipped weights (native CPU backend, 20 DDIM steps) on a 112x112 frame in front of a
//! gate barrier (the closed loop's frame size and a scene where candidates need bending),
//! lifted through depth, scored, and bent clear of the obstacles (`PlanOptions::refine`) or
//! scored as drawn. Set `RAYON_NUM_THREADS=1` for the closed loop's one-thread cost.

use criterion::{criterion_group, criterion_main, Criterion};
use embodied_diffusion::geometry::{
    camera_to_base_from_state, DepthImage, PlanOptions, RefineOptions,
};
use embodied_diffusion::pipeline::InferOptions;
use embodied_diffusion::{BackendChoice, Engine, EngineOptions, Frame, RobotState};
use embodied_diffusion_scenes::render::{intrinsics_for, render};
use embodied_diffusion_scenes::{generate, SceneKind};

fn replan(c: &mut Criterion) {
    let weights = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../weights/default.safetensors"
    );
    let mut engine = Engine::load(
        weights,
        &EngineOptions {
            backend: BackendChoice::Cpu,
            ..Default::default()
        },
    )
    .expect("the shipped weights load");
    // A ground robot 1.4 m before the first barrier of a gate scene, facing it.
    let scene = generate(SceneKind::Gate, 3);
    let pose = [1.4, -0.1, 0.3, 0.0, 0.15, 0.0];
    let k = intrinsics_for(112, 112, 70.0);
    let view = render(&scene, &pose, &k);
    let frame = Frame::rgb8(view.width, view.height, &view.rgb);
    let state = RobotState {
        pose,
        embodiment: "ugv",
    };
    let o = InferOptions {
        candidates: 4,
        steps: 20,
        goal: Some([32.0, 20.0]),
        ..Default::default()
    };
    let prediction = engine.infer(&frame, &state, &o).expect("inference");
    let depth = DepthImage::from_metres(view.width, view.height, view.depth.clone()).unwrap();
    let camera_to_base = camera_to_base_from_state(&pose).unwrap();
    let drawn = PlanOptions::ground(0.4).with_body_radius(0.25);
    let refined = PlanOptions {
        refine: Some(RefineOptions::default()),
        ..drawn
    };
    let bent = prediction
        .plan(&depth, &k, &camera_to_base, &refined)
        .unwrap()
        .candidates
        .iter()
        .filter(|c| c.refined)
        .count();
    let mut group = c.benchmark_group("replan_ugv_gate_112");
    group
        .sample_size(10)
        .warm_up_time(std::time::Duration::from_millis(500))
        .measurement_time(std::time::Duration::from_secs(3));
    group.bench_function("inference_k4_20_steps", |b| {
        b.iter(|| engine.infer(&frame, &state, &o).unwrap())
    });
    group.bench_function("plan_k4_as_drawn", |b| {
        b.iter(|| {
            prediction
                .plan(&depth, &k, &camera_to_base, &drawn)
                .unwrap()
        })
    });
    group.bench_function(format!("plan_k4_refined_{bent}_of_4_bent"), |b| {
        b.iter(|| {
            prediction
                .plan(&depth, &k, &camera_to_base, &refined)
                .unwrap()
        })
    });
    group.finish();
}

criterion_group!(planning, replan);
criterion_main!(planning);
