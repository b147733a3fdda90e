//! The network's parts and the whole inference, per preset: the backbone on one frame, the
//! student, one UNet evaluation of K = 4 candidates, and the whole recorded inference at
//! K = 1, 4, 8 and 20 steps (`Engine::infer`: one submission, one readback). Throughput is
//! the cost model's dense FLOPs (`embodied_diffusion::cost`), so "elem/s" reads as FLOP/s.
//! `ED_BENCH_PRESETS` picks presets (default `tiny,paper`; on lavapipe use `tiny`),
//! `ED_BENCH_CANDIDATES` the K of the whole inference (default `1,4,8`), and
//! `ED_BENCH_BACKEND` its backend: `gpu` (default) or `cpu` (the native CPU backend, with
//! `RAYON_NUM_THREADS` threads; the parts then are skipped, they are GPU plans).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use embodied_diffusion::cost::inference_cost;
use embodied_diffusion::gpu::{GpuPlan, Graph, TensorId};
use embodied_diffusion::model::network::{Network, Preset};
use embodied_diffusion::pipeline::{InferOptions, StepPlan};
use embodied_diffusion::{BackendChoice, Engine, EngineOptions, Frame, RobotState};
use embodied_diffusion_benches::gpu;

fn presets() -> Vec<(&'static str, Preset)> {
    let want = std::env::var("ED_BENCH_PRESETS").unwrap_or_else(|_| "tiny,paper".into());
    [("tiny", Preset::Tiny), ("paper", Preset::Paper)]
        .into_iter()
        .filter(|(n, _)| want.split(',').any(|w| w.trim() == *n))
        .collect()
}

fn candidate_counts() -> Vec<usize> {
    std::env::var("ED_BENCH_CANDIDATES")
        .unwrap_or_else(|_| "1,4,8".into())
        .split(',')
        .filter_map(|k| k.trim().parse().ok())
        .collect()
}

/// A plan of one network part on random inputs, written once.
fn part_plan(
    inputs: &[(&str, Vec<usize>)],
    record: impl Fn(&mut Graph, &[TensorId]) -> embodied_diffusion::Result<TensorId>,
) -> GpuPlan {
    let ctx = gpu();
    let mut g = Graph::new(&ctx);
    let ids: Vec<TensorId> = inputs.iter().map(|(n, s)| g.input(n, s)).collect();
    let out = record(&mut g, &ids).expect("recording the part");
    g.output(out).unwrap();
    let mut plan = g.build().expect("building the part's plan");
    for ((_, shape), id) in inputs.iter().zip(&ids) {
        let n: usize = shape.iter().product();
        plan.write(
            *id,
            &(0..n)
                .map(|i| 0.5 * embodied_diffusion::rng::normal(3, 0, i as u32))
                .collect::<Vec<f32>>(),
        )
        .unwrap();
    }
    plan
}

fn native() -> bool {
    std::env::var("ED_BENCH_BACKEND").is_ok_and(|b| b == "cpu")
}

fn parts(c: &mut Criterion) {
    if native() {
        return;
    }
    for (name, preset) in presets() {
        let net = Network::random(preset, 7).unwrap();
        let o = InferOptions {
            candidates: 4,
            ..Default::default()
        };
        let cost = inference_cost(&net, &o).unwrap();
        let (h, w) = net.config.input_size;
        let (gh, gw) = net.config.grid();
        let d = net.config.backbone.hidden_size;
        let map = net.config.student.map_size;
        let mut group = c.benchmark_group(format!("network_flops_{name}"));
        group
            .sample_size(10)
            .warm_up_time(std::time::Duration::from_millis(500))
            .measurement_time(std::time::Duration::from_secs(3));

        let mut plan = part_plan(&[("pixels", vec![1, 3, h, w])], |g, x| {
            net.backbone.forward(g, &x[0]).map(|o| o.last_hidden_state)
        });
        group.throughput(Throughput::Elements(cost.backbone.flops));
        group.bench_function("backbone", |b| b.iter(|| plan.run().unwrap()));

        let mut plan = part_plan(
            &[("features", vec![1, d, gh, gw]), ("state", vec![1, 6])],
            |g, x| {
                net.student
                    .forward(g, &x[0], &x[1])
                    .map(|o| o.traversability)
            },
        );
        group.throughput(Throughput::Elements(cost.student.flops));
        group.bench_function("student", |b| b.iter(|| plan.run().unwrap()));

        let steps = StepPlan::new(&net, &o).unwrap();
        let tokens = gh * gw;
        let c_ctx = net.config.student.channels;
        let mut plan = part_plan(
            &[
                ("cond", vec![1, 2, map, map]),
                ("z_film", vec![1, tokens, c_ctx]),
                ("x_t", vec![4, 1, map, map]),
            ],
            |g, x| {
                let mut prepared =
                    net.unet
                        .prepare_denoising(g, &x[0], &x[1], &steps.time_tables)?;
                net.unet.denoise(g, &x[2], &mut prepared, 0)
            },
        );
        group.throughput(Throughput::Elements(cost.unet_step.flops));
        group.bench_function("unet_step_k4", |b| b.iter(|| plan.run().unwrap()));
        group.finish();
    }
}

fn whole_inference(c: &mut Criterion) {
    for (name, preset) in presets() {
        let net = Network::random(preset, 7).unwrap();
        let (h, w) = net.config.input_size;
        let rgb: Vec<u8> = (0..h * w * 3).map(|i| (i * 37 % 251) as u8).collect();
        let frame = Frame::rgb8(w, h, &rgb);
        let state = RobotState {
            pose: [0.0, 0.0, 0.3, 0.0, 0.05, 0.0],
            embodiment: "ugv",
        };
        let backend = if native() {
            BackendChoice::Cpu
        } else {
            BackendChoice::Gpu
        };
        let mut engine = Engine::new(
            net.clone(),
            &EngineOptions {
                backend,
                gpu: embodied_diffusion_benches::gpu_options(),
                ..Default::default()
            },
        )
        .unwrap();
        let suffix = if native() { "_cpu" } else { "" };
        let mut group = c.benchmark_group(format!("inference_flops_{name}{suffix}"));
        group
            .sample_size(10)
            .warm_up_time(std::time::Duration::from_millis(500))
            .measurement_time(std::time::Duration::from_secs(5));
        for k in candidate_counts() {
            let o = InferOptions {
                candidates: k,
                steps: 20,
                goal: Some([20.0, 30.0]),
                ..Default::default()
            };
            let cost = inference_cost(&net, &o).unwrap();
            engine.infer(&frame, &state, &o).unwrap();
            group.throughput(Throughput::Elements(cost.whole.flops));
            group.bench_function(format!("k{k}_20_steps"), |b| {
                b.iter(|| engine.infer(&frame, &state, &o).unwrap())
            });
        }
        group.finish();
    }
}

criterion_group!(inference, parts, whole_inference);
criterion_main!(inference);
