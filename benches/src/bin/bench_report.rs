//! The figures BENCHMARKS.md tabulates, in one run on one adapter: the adapter's measured
//! limits (FMA throughput, copy bandwidth), then per preset and candidate count the cost
//! model's FLOPs and bytes, the roofline floor at the measured limits, host-side figures
//! (recording, plan build, dispatches, readback, plan memory) and the measured inference
//! time with its achieved throughput. `--peer-vectors FILE` also writes the engine's outputs
//! on fixed inputs for `benches/peer/peer.py check`.

use std::path::PathBuf;

use clap::Parser;
use embodied_diffusion::cost::inference_cost;
use embodied_diffusion::gpu::{GemmTiling, GpuOptions, Tuning, TuningChoice};
use embodied_diffusion::model::network::{Network, Preset};
use embodied_diffusion::pipeline::InferOptions;
use embodied_diffusion::Timings;
use embodied_diffusion::{BackendChoice, Engine, EngineOptions, Frame, RobotState};
use embodied_diffusion_benches::{gpu, measure_limits, DeviceLimits};
use serde_json::json;

#[derive(Parser)]
#[command(
    about = "Engine figures for BENCHMARKS.md on the first (or ED_ADAPTER) GPU adapter, or on the native CPU backend"
)]
struct Args {
    /// `gpu`: the first (or ED_ADAPTER) wgpu adapter; `cpu`: the native CPU backend (limits:
    /// the GEMM crate's square-product rate; a per-op-family table against it).
    #[arg(long, default_value = "gpu", value_parser = ["gpu", "cpu"])]
    backend: String,
    /// Threads of the native CPU backend (0: RAYON_NUM_THREADS, else one per core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Weights files to measure.
    #[arg(long, value_delimiter = ',')]
    weights: Vec<PathBuf>,
    /// Presets to measure with random weights: tiny, paper (default: both, when no
    /// --weights is given).
    #[arg(long, value_delimiter = ',')]
    presets: Option<Vec<String>>,
    /// Also write each preset's random weights here as `<preset>-random.safetensors` (the
    /// PyTorch peer loads the same file).
    #[arg(long)]
    save_weights: Option<PathBuf>,
    #[arg(long, value_delimiter = ',', default_value = "1,4,8")]
    candidates: Vec<usize>,
    #[arg(long, default_value_t = 20)]
    steps: usize,
    /// Timed inferences per configuration (after one warm-up).
    #[arg(long, default_value_t = 5)]
    reps: usize,
    /// Skip the device-limit microbenchmarks (achieved / peak then reads n/a).
    #[arg(long)]
    skip_limits: bool,
    /// Only the cost model (no adapter needed): FLOPs, bytes and the roofline floor at
    /// --peak-tflops and --peak-tbps (a card's datasheet figures).
    #[arg(long)]
    cost_only: bool,
    /// Datasheet fp32 peak for --cost-only, TFLOP/s (H100 SXM: 67).
    #[arg(long, default_value_t = 67.0)]
    peak_tflops: f64,
    /// Datasheet memory bandwidth for --cost-only, TB/s (H100 SXM: 3.35).
    #[arg(long, default_value_t = 3.35)]
    peak_tbps: f64,
    /// Write every figure as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the engine's outputs on fixed inputs (CPU reference) for the PyTorch peer's
    /// `check`, for the first network measured.
    #[arg(long)]
    peer_vectors: Option<PathBuf>,
    /// GEMM tilings, each network once per entry: `default` (the adapter type's),
    /// `measure` (tuned per problem at plan build, the choices tabulated), or `cN`
    /// (GemmTiling::CANDIDATES[N] everywhere).
    #[arg(long, value_delimiter = ',', default_value = "default", value_parser = parse_tuning)]
    tuning: Vec<Tuning>,
    /// Write the measured tilings of every network (one table, JSON) here, for
    /// `--tuning-table` / `ED_TUNING_TABLE`.
    #[arg(long)]
    save_tuning: Option<PathBuf>,
}

fn networks(a: &Args) -> Result<Vec<(String, Network)>, String> {
    let mut out: Vec<(String, Network)> = a
        .weights
        .iter()
        .map(|p| {
            Network::load(p)
                .map(|n| (p.display().to_string(), n))
                .map_err(|e| format!("{}: {e}", p.display()))
        })
        .collect::<Result<_, _>>()?;
    let default = if a.weights.is_empty() {
        vec!["tiny".to_string(), "paper".to_string()]
    } else {
        Vec::new()
    };
    for p in a.presets.as_ref().unwrap_or(&default) {
        let preset = match p.as_str() {
            "tiny" => Preset::Tiny,
            "paper" => Preset::Paper,
            other => return Err(format!("unknown preset `{other}` (tiny, paper)")),
        };
        if let Some(dir) = &a.save_weights {
            std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
            let path = dir.join(format!("{p}-random.safetensors"));
            std::fs::write(
                &path,
                Network::random_file(preset, 7).map_err(|e| e.to_string())?,
            )
            .map_err(|e| format!("{}: {e}", path.display()))?;
        }
        out.push((
            format!("{p} (random weights)"),
            Network::random(preset, 7).map_err(|e| e.to_string())?,
        ));
    }
    Ok(out)
}

/// A fixed frame at the network's input size and the first embodiment it knows.
fn bench_inputs(net: &Network) -> (Vec<u8>, String) {
    let (h, w) = net.config.input_size;
    let rgb = (0..h * w * 3).map(|i| (i * 37 % 251) as u8).collect();
    (
        rgb,
        net.config
            .embodiments
            .keys()
            .next()
            .cloned()
            .unwrap_or_else(|| "ugv".into()),
    )
}

/// The first inference's timings (it builds the plan), then the median inference time of
/// `reps` more, each with its own seed.
fn time_inference(
    engine: &mut Engine,
    frame: &Frame<'_>,
    state: &RobotState<'_>,
    o: &InferOptions,
    reps: usize,
) -> Result<(Timings, f64), String> {
    let first = engine
        .infer(frame, state, o)
        .map_err(|e| e.to_string())?
        .timings;
    let times = (0..reps.max(1))
        .map(|i| {
            let o = InferOptions {
                seed: i as u32 + 1,
                ..o.clone()
            };
            engine
                .infer(frame, state, &o)
                .map(|p| p.timings.inference_ms)
        })
        .collect::<Result<Vec<f64>, _>>()
        .map_err(|e| e.to_string())?;
    Ok((first, median(times)))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn write_peer_vectors(net: &Network, path: &PathBuf) -> Result<(), String> {
    use embodied_diffusion::cpu::{CpuBackend, CpuTensor};
    use embodied_diffusion::model::unet::timestep_embedding;
    use embodied_diffusion::ops::Backend;
    use embodied_diffusion::weights::{HostTensor, TensorStore};
    let e = |e: embodied_diffusion::Error| e.to_string();
    let (h, w) = net.config.input_size;
    let map = net.config.student.map_size;
    let randn = |stream: u32, n: usize, s: f32| {
        (0..n)
            .map(|i| s * embodied_diffusion::rng::normal(99, stream, i as u32))
            .collect::<Vec<f32>>()
    };
    let pixels = randn(0, 2 * 3 * h * w, 1.0);
    let state = randn(1, 12, 1.0);
    let xs = randn(2, 2 * 2 * map * map, 0.7);
    let timesteps = [17.0f32, 803.0];
    let c0 = net.config.unet.block_out_channels[0];
    let tfeat = timestep_embedding(
        &timesteps,
        c0,
        net.config.unet.flip_sin_to_cos,
        net.config.unet.freq_shift,
    );
    let mut cpu = CpuBackend;
    let t = |d: &[f32], s: &[usize]| CpuTensor::new(d.to_vec(), s).map_err(e);
    let p = net
        .perceive(&mut cpu, &t(&pixels, &[2, 3, h, w])?, &t(&state, &[2, 6])?)
        .map_err(e)?;
    let input = cpu
        .concat_channels(&t(&xs, &[2, 2, map, map])?, &p.student.traversability)
        .map_err(e)?;
    let out = net
        .unet
        .forward(&mut cpu, &input, &t(&tfeat, &[2, c0])?, &p.student.z_film)
        .map_err(e)?;
    let mut store = TensorStore::empty("peer vectors");
    for (name, shape, data) in [
        ("pixels", vec![2, 3, h, w], pixels),
        ("state", vec![2, 6], state),
        ("x_t_and_s_g", vec![2, 2, map, map], xs),
        ("timestep", vec![2], timesteps.to_vec()),
        (
            "last_hidden_state",
            p.tokens.shape.clone(),
            p.tokens.data.to_vec(),
        ),
        (
            "traversability",
            p.student.traversability.shape.clone(),
            p.student.traversability.data.to_vec(),
        ),
        (
            "z_film",
            p.student.z_film.shape.clone(),
            p.student.z_film.data.to_vec(),
        ),
        ("unet_output", out.shape.clone(), out.data.to_vec()),
    ] {
        store.insert(name, HostTensor { shape, data });
    }
    std::fs::write(path, store.to_safetensors("", None).map_err(e)?)
        .map_err(|err| format!("{}: {err}", path.display()))
}

/// The cost model's table: per network and K, FLOPs (whole, and per part), bytes, and the
/// floors at the given peaks.
fn cost_table(a: &Args, nets: &[(String, Network)]) -> Result<(), String> {
    let (flops, bw) = (a.peak_tflops * 1e12, a.peak_tbps * 1e12);
    println!("| network | K | steps | GFLOP | backbone | student | UNet step | MB moved | FLOP/byte | FLOP floor ms | roofline floor ms |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for (name, net) in nets {
        for &k in &a.candidates {
            let o = InferOptions {
                candidates: k,
                steps: a.steps,
                goal: Some([20.0, 30.0]),
                ..Default::default()
            };
            let c = inference_cost(net, &o).map_err(|e| e.to_string())?;
            let g = |r: &embodied_diffusion::cost::CostReport| r.flops as f64 / 1e9;
            println!(
                "| {name} | {k} | {} | {:.2} | {:.3} | {:.3} | {:.3} | {:.1} | {:.1} | {:.3} | {:.3} |",
                a.steps, g(&c.whole), g(&c.backbone), g(&c.student), g(&c.unet_step), c.whole.bytes as f64 / 1e6, c.whole.intensity(),
                1e3 * c.whole.flops as f64 / flops, 1e3 * c.whole.floor_seconds(flops, bw)
            );
        }
    }
    println!(
        "(peaks: {} TFLOP/s fp32, {} TB/s)",
        a.peak_tflops, a.peak_tbps
    );
    Ok(())
}

fn parse_tuning(s: &str) -> Result<Tuning, String> {
    match s {
        "default" => Ok(Tuning::Default),
        "measure" => Ok(Tuning::Measure),
        _ => s
            .strip_prefix('c')
            .and_then(|n| n.parse::<usize>().ok())
            .and_then(|n| GemmTiling::CANDIDATES.get(n).copied())
            .map(Tuning::Fixed)
            .ok_or_else(|| {
                format!(
                    "`{s}`: expected default, measure or c0..c{}",
                    GemmTiling::CANDIDATES.len() - 1
                )
            }),
    }
}

fn engine_tuning(engine: &Engine) -> Vec<TuningChoice> {
    engine
        .gpu_context()
        .map(|c| c.tuning_report())
        .unwrap_or_default()
}

/// Per tuned problem: the choice, its throughput, and the default tiling's.
fn print_tuning(network: &str, choices: &[TuningChoice]) {
    let gflops = |s: f64, flops: u64| flops as f64 / s / 1e9;
    println!(
        "\ntuned GEMM tilings, {network} ({} problems, {:.1} s measuring):",
        choices.len(),
        choices.iter().map(|c| c.measure_seconds).sum::<f64>()
    );
    println!("| kernel | problem | chosen | GFLOP/s | unmeasured default GFLOP/s | x default |");
    println!("| --- | --- | --- | --- | --- | --- |");
    for c in choices {
        let fmt = |s: Option<f64>| s.map_or("n/a".into(), |s| format!("{:.2}", gflops(s, c.flops)));
        println!(
            "| {} | {} | {} | {} | {} | {:.2} |",
            c.kernel,
            c.problem,
            c.chosen,
            fmt(c.seconds_of(c.chosen)),
            fmt(c.seconds_of(c.baseline)),
            c.speedup_over_baseline()
        );
    }
}

/// The native CPU backend's figures: the GEMM peak, then per network and K the inference
/// time against it, and per op family the time and throughput of one profiled inference.
fn run_cpu(a: &Args, nets: &[(String, Network)]) -> Result<(), String> {
    use embodied_diffusion::native::NativeOptions;
    let e = |e: embodied_diffusion::Error| e.to_string();
    let cpu = NativeOptions { threads: a.threads };
    let pool = embodied_diffusion::native::thread_pool(&cpu).map_err(e)?;
    let threads = pool.current_num_threads();
    let peak = if a.skip_limits {
        None
    } else {
        Some(embodied_diffusion_benches::cpu_gemm_peak(&pool, 1024, 5).map_err(e)?)
    };
    if let Some((single, all)) = peak {
        println!("GEMM peak (1024^3, the native backend's GEMM crate): {single:.1} GFLOP/s on 1 thread (one call), {all:.1} GFLOP/s on {threads} threads (the native tiled matmul)");
    }
    let mut rows = Vec::new();
    let mut op_tables = Vec::new();
    println!("| network | backend | K | steps | GFLOP | build ms | ops | plan MB | inference ms | GFLOP/s | of GEMM peak |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for (name, net) in nets {
        let mut engine = Engine::new(
            net.clone(),
            &EngineOptions {
                backend: BackendChoice::Cpu,
                cpu: cpu.clone(),
                ..Default::default()
            },
        )
        .map_err(e)?;
        let (rgb, embodiment) = bench_inputs(net);
        let (h, w) = net.config.input_size;
        let frame = Frame::rgb8(w, h, &rgb);
        let state = RobotState {
            pose: [0.0, 0.0, 0.3, 0.0, 0.05, 0.0],
            embodiment: &embodiment,
        };
        for &k in &a.candidates {
            let o = InferOptions {
                candidates: k,
                steps: a.steps,
                goal: Some([20.0, 30.0]),
                ..Default::default()
            };
            let cost = inference_cost(net, &o).map_err(e)?;
            let (first, ms) = time_inference(&mut engine, &frame, &state, &o, a.reps)?;
            let build_ms = first.plan_build_ms;
            let plan = engine.last_native_stats().unwrap_or_default();
            let gflop = cost.whole.flops as f64 / 1e9;
            let achieved = gflop / (ms / 1e3);
            let of_peak = peak.map_or("n/a".into(), |(_, all)| {
                format!("{:.1}%", 100.0 * achieved / all)
            });
            println!("| {name} | cpu, {threads} threads | {k} | {} | {gflop:.2} | {build_ms:.0} | {} | {:.1} | {ms:.1} | {achieved:.1} | {of_peak} |", a.steps, plan.ops_per_run, plan.memory_bytes() as f64 / 1e6);
            let profile = engine.profile_native(&frame, &state, &o).map_err(e)?;
            op_tables.push((
                format!("{name}, K = {k}"),
                profile.clone(),
                cost.whole.by_op.clone(),
            ));
            rows.push(json!({
                "network": name, "backend": "cpu", "threads": threads, "candidates": k, "steps": a.steps, "flops": cost.whole.flops, "build_ms": build_ms,
                "ops": plan.ops_per_run, "plan_memory_bytes": plan.memory_bytes(), "inference_ms": ms, "achieved_gflops": achieved,
                "by_op": profile.iter().map(|t| (t.op.to_string(), json!({"count": t.count, "seconds": t.seconds, "flops": cost.whole.by_op.get(t.op).map_or(0, |v| v.1)}))).collect::<serde_json::Map<_, _>>(),
            }));
        }
    }
    for (what, profile, by_op) in &op_tables {
        let total: f64 = profile.iter().map(|t| t.seconds).sum();
        println!(
            "\nper op family, {what} (one profiled inference, {:.1} ms):",
            total * 1e3
        );
        println!("| op | ops | ms | share | GFLOP | GFLOP/s | of GEMM peak | GB/s |");
        println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
        for t in profile {
            let flops = by_op.get(t.op).map_or(0, |v| v.1) as f64;
            let bytes = by_op.get(t.op).map_or(0, |v| v.2) as f64;
            let (gflop, rate) = (flops / 1e9, flops / t.seconds / 1e9);
            let of_peak = match peak {
                Some((_, all)) if flops > 0.0 => format!("{:.1}%", 100.0 * rate / all),
                _ => "-".into(),
            };
            let rate = if flops > 0.0 {
                format!("{rate:.1}")
            } else {
                "-".into()
            };
            let bandwidth = if bytes > 0.0 {
                format!("{:.1}", bytes / t.seconds / 1e9)
            } else {
                "-".into()
            };
            println!(
                "| {} | {} | {:.2} | {:.1}% | {gflop:.3} | {rate} | {of_peak} | {bandwidth} |",
                t.op,
                t.count,
                t.seconds * 1e3,
                100.0 * t.seconds / total
            );
        }
    }
    if let Some(path) = &a.json {
        let doc = json!({ "backend": "cpu", "threads": threads, "gemm_peak": peak.map(|(s, m)| json!({"single_thread_gflops": s, "all_threads_gflops": m})), "rows": rows });
        std::fs::write(
            path,
            serde_json::to_string_pretty(&doc).expect("serialises"),
        )
        .map_err(|err| format!("{}: {err}", path.display()))?;
    }
    Ok(())
}

fn main() -> Result<(), String> {
    let a = Args::parse();
    if a.cost_only {
        return cost_table(&a, &networks(&a)?);
    }
    if a.backend == "cpu" {
        let nets = networks(&a)?;
        if let (Some(path), Some((_, net))) = (&a.peer_vectors, nets.first()) {
            write_peer_vectors(net, path)?;
        }
        return run_cpu(&a, &nets);
    }
    let ctx = gpu();
    let limits = if a.skip_limits {
        None
    } else {
        Some(measure_limits(&ctx).map_err(|e| e.to_string())?)
    };
    if let Some(DeviceLimits {
        fma_flops,
        copy_bytes_per_second,
        ..
    }) = limits
    {
        println!(
            "device limits: FMA {:.1} GFLOP/s, copy {:.1} GB/s",
            fma_flops / 1e9,
            copy_bytes_per_second / 1e9
        );
    }
    let nets = networks(&a)?;
    if let (Some(path), Some((_, net))) = (&a.peer_vectors, nets.first()) {
        write_peer_vectors(net, path)?;
        println!("peer vectors -> {}", path.display());
    }
    let modes = &a.tuning;
    let mut rows = Vec::new();
    let mut tuning_rows = Vec::new();
    let mut table_written = false;
    println!("| network | tiling | K | steps | GFLOP | MB moved | floor ms | record ms | tuning ms | build ms | dispatches | readback KB | plan MB | inference ms | GFLOP/s | of FMA peak | x floor |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    let runs: Vec<(&String, &Network, Tuning)> = nets
        .iter()
        .flat_map(|(n, net)| modes.iter().map(move |&m| (n, net, m)))
        .collect();
    for (name, net, mode) in runs {
        let tiling = match mode {
            Tuning::Measure => "tuned".to_string(),
            Tuning::Default => "default".to_string(),
            Tuning::Fixed(t) => t.to_string(),
        };
        // One engine per network and tiling mode: the first K's plan build compiles the
        // pipelines (and tunes), later ones reuse them, as an embedding application would.
        let options = GpuOptions {
            tuning: mode,
            ..embodied_diffusion_benches::gpu_options()
        };
        let mut engine = Engine::new(
            net.clone(),
            &EngineOptions {
                backend: BackendChoice::Gpu,
                gpu: options,
                ..Default::default()
            },
        )
        .map_err(|e| e.to_string())?;
        // The table accumulates: an earlier network's choices are loaded (problems they
        // share are not measured twice), then saved with this network's.
        let accumulate = match (&a.save_tuning, mode) {
            (Some(path), Tuning::Measure) => {
                if table_written {
                    engine
                        .gpu_context()
                        .expect("GPU engine")
                        .load_tuning(path)
                        .map_err(|e| e.to_string())?;
                }
                Some(path.clone())
            }
            _ => None,
        };
        let (rgb, embodiment) = bench_inputs(net);
        let (h, w) = net.config.input_size;
        let frame = Frame::rgb8(w, h, &rgb);
        let state = RobotState {
            pose: [0.0, 0.0, 0.3, 0.0, 0.05, 0.0],
            embodiment: &embodiment,
        };
        for &k in &a.candidates {
            let o = InferOptions {
                candidates: k,
                steps: a.steps,
                goal: Some([20.0, 30.0]),
                ..Default::default()
            };
            let cost = inference_cost(net, &o).map_err(|e| e.to_string())?;
            let floor_ms = limits.map(|l| {
                1e3 * cost
                    .whole
                    .floor_seconds(l.fma_flops, l.copy_bytes_per_second)
            });
            let (first, ms) = time_inference(&mut engine, &frame, &state, &o, a.reps)?;
            let (record_ms, tuning_ms, build_ms) = (
                first.plan_record_ms,
                first.plan_tuning_ms,
                first.plan_build_ms,
            );
            let stats = engine.last_stats().cloned().unwrap_or_default();
            let gflops = cost.whole.flops as f64 / 1e9;
            let achieved = gflops / (ms / 1e3);
            let of_peak = limits.map(|l| achieved * 1e9 / l.fma_flops);
            let fmt = |v: Option<f64>, p: usize| v.map_or("n/a".into(), |v| format!("{v:.p$}"));
            println!(
                "| {name} | {tiling} | {k} | {} | {gflops:.2} | {:.1} | {} | {record_ms:.1} | {tuning_ms:.0} | {build_ms:.0} | {} | {:.1} | {:.1} | {ms:.1} | {achieved:.1} | {} | {} |",
                a.steps, cost.whole.bytes as f64 / 1e6, fmt(floor_ms, 2), stats.dispatches_per_run, stats.bytes_read_back_per_run as f64 / 1e3, stats.memory_bytes() as f64 / 1e6,
                of_peak.map_or("n/a".into(), |p| format!("{:.1}%", 100.0 * p)), fmt(floor_ms.map(|f| ms / f), 1)
            );
            rows.push(json!({
                "network": name, "tiling": tiling, "tuning_ms": tuning_ms, "candidates": k, "steps": a.steps, "flops": cost.whole.flops, "bytes": cost.whole.bytes,
                "backbone_flops": cost.backbone.flops, "student_flops": cost.student.flops, "unet_step_flops": cost.unet_step.flops,
                "flops_by_op": cost.whole.by_op.iter().map(|(k, v)| (k.to_string(), json!({"ops": v.0, "flops": v.1, "bytes": v.2}))).collect::<serde_json::Map<_, _>>(),
                "floor_ms": floor_ms, "record_ms": record_ms, "build_ms": build_ms, "dispatches": stats.dispatches_per_run,
                "readback_bytes": stats.bytes_read_back_per_run, "plan_memory_bytes": stats.memory_bytes(), "inference_ms": ms, "achieved_gflops": achieved,
            }));
        }
        if mode == Tuning::Measure {
            tuning_rows.push((name.clone(), engine_tuning(&engine)));
        }
        if let Some(path) = accumulate {
            engine
                .gpu_context()
                .expect("GPU engine")
                .save_tuning(&path)
                .map_err(|e| e.to_string())?;
            table_written = true;
        }
    }
    for (name, choices) in &tuning_rows {
        print_tuning(name, choices);
    }
    if let Some(path) = &a.json {
        let doc = json!({
            "adapter": ctx.report.to_string(),
            "limits": limits.map(|l| json!({"fma_flops": l.fma_flops, "copy_bytes_per_second": l.copy_bytes_per_second, "fma_ms": l.fma_ms, "copy_ms": l.copy_ms})),
            "rows": rows,
            "tuning": tuning_rows.iter().map(|(name, choices)| json!({"network": name, "choices": choices.iter().map(|c| json!({
                "kernel": c.kernel, "problem": c.problem, "chosen": c.chosen.to_string(), "baseline": c.baseline.to_string(), "flops": c.flops, "measure_seconds": c.measure_seconds,
                "candidates": c.candidates.iter().map(|(t, s)| json!({"tiling": t.to_string(), "seconds": s})).collect::<Vec<_>>(),
            })).collect::<Vec<_>>()})).collect::<Vec<_>>(),
        });
        std::fs::write(
            path,
            serde_json::to_string_pretty(&doc).expect("serialises"),
        )
        .map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(())
}
