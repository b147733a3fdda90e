//! `embodied-diffusion`: the command line of the engine.

mod render;

use embodied_diffusion_cli::args::{
    parse_embodiment_weights, parse_intrinsics, parse_pair, parse_state, parse_triple,
};
use embodied_diffusion_cli::depth;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use embodied_diffusion::geometry::{
    camera_to_base_from_state, CandidateStatus, Intrinsics, Mobility, Plan, PlanOptions,
    WaypointOptions, Waypoints,
};
use embodied_diffusion::gpu::{GpuContext, GpuOptions, Tuning};
use embodied_diffusion::model::network::Preset;
use embodied_diffusion::native::NativeOptions;
use embodied_diffusion::sampler::SamplerKind;
use embodied_diffusion::{
    BackendChoice, Engine, EngineOptions, Frame, InferOptions, RobotState, Runtime,
};
use embodied_diffusion_conformance::vectors;
use serde_json::json;

#[derive(Parser)]
#[command(
    name = "embodied-diffusion",
    version,
    about = "Traversability-guided visual diffusion navigation on wgpu"
)]
struct Cli {
    /// Use the first GPU adapter whose name contains this (e.g. "llvmpipe", "nvidia").
    #[arg(long, global = true)]
    adapter: Option<String>,
    /// Time the GEMM kernels' candidate tilings on this adapter when a plan is built and
    /// keep the fastest per problem (a slower first inference, faster ones after).
    #[arg(long, global = true)]
    tune: bool,
    /// A GEMM tiling table written by `tune` on this adapter: its choices are used instead
    /// of the default tiling (and, with --tune, instead of measuring again).
    #[arg(long, global = true)]
    tuning_table: Option<PathBuf>,
    /// Worker threads of the native CPU backend (default: RAYON_NUM_THREADS, else one per core).
    #[arg(long, global = true, default_value_t = 0)]
    threads: usize,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run PyTorch conformance vectors (shared/reference format) on a backend and compare.
    Conformance {
        /// Vector files (.safetensors).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// `auto` here: a hardware GPU, else the native CPU backend.
        #[arg(long, value_enum, default_value = "gpu")]
        backend: BackendArg,
    },
    /// Print the GPU adapter the engine would use.
    Adapter,
    /// Predict traversability and K candidate trajectories for one frame.
    Infer(InferArgs),
    /// Generate a dataset of procedural scenes: frames, depth, teacher maps, trajectories.
    Dataset(DatasetArgs),
    /// Render one procedural scene: frame.png, depth.png (16-bit mm), teacher.png, scene.json.
    Render(RenderArgs),
    /// Train (no expert demonstrations) on a dataset and export the engine's weights format.
    Train(TrainArgs),
    /// Many inferences on one engine: latency p50/p99, host and GPU memory, pipelines and
    /// bind groups after warm-up vs at the end, determinism (a robot runs for hours).
    Soak(SoakArgs),
    /// Closed-loop navigation in generated scenes: success, clearance, baselines and
    /// ablations of a suite (eval/suites/*.json) -> report.md, episodes.csv, plots/.
    Eval(EvalArgs),
    /// Time every GEMM tiling candidate on this adapter for one network and inference
    /// configuration, print the choices and write them as a table for --tuning-table.
    Tune(TuneArgs),
}

#[derive(clap::Args)]
struct TuneArgs {
    /// Weights file (default: weights/default.safetensors); or --init random --preset P.
    #[arg(long, conflicts_with = "init")]
    weights: Option<PathBuf>,
    #[arg(long, value_parser = ["random"])]
    init: Option<String>,
    #[arg(long, value_enum, default_value = "tiny")]
    preset: PresetArg,
    #[arg(long, default_value_t = 4)]
    candidates: usize,
    #[arg(long, default_value_t = 20)]
    steps: usize,
    /// Where to write the table (JSON).
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args)]
struct EvalArgs {
    /// Suite file (JSON; eval/suites/smoke.json, eval/suites/full.json or your own).
    #[arg(long)]
    suite: PathBuf,
    /// Weights for the diffusion policies (default: weights/default.safetensors).
    #[arg(long)]
    weights: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "auto")]
    backend: BackendArg,
    /// Output folder: report.md, episodes.csv, plots/*.png.
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args)]
struct SoakArgs {
    /// Weights file; default: random weights of --preset.
    #[arg(long)]
    weights: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "tiny")]
    preset: PresetArg,
    /// RGB frame (PNG or JPEG); default: a generated 224x224 pattern.
    #[arg(long)]
    image: Option<PathBuf>,
    #[arg(long, default_value_t = 2000)]
    iterations: usize,
    #[arg(long, default_value_t = 50)]
    warmup: usize,
    #[arg(long, default_value_t = 4)]
    candidates: usize,
    #[arg(long, default_value_t = 20)]
    steps: usize,
    #[arg(long, value_enum, default_value = "auto")]
    backend: BackendArg,
}

#[derive(Clone, Copy, ValueEnum)]
enum ModeArg {
    Full,
    FrozenBackbone,
    Adapt,
}

#[derive(clap::Args)]
struct TrainArgs {
    /// Dataset folder (from `dataset`); frames are resized to the preset's input size.
    #[arg(long, required_unless_present = "generate")]
    data: Option<PathBuf>,
    /// Generate this many training samples (ugv + uav, every scene kind, at the preset's
    /// input size, seed 1000 + --seed) into OUT/data first, instead of --data.
    #[arg(long, conflicts_with = "data")]
    generate: Option<usize>,
    /// Generate this many held-out samples (seed 9000 + --seed) into OUT/held-out and
    /// evaluate on them, instead of --eval-data.
    #[arg(long, conflicts_with = "eval_data")]
    generate_eval: Option<usize>,
    /// Held-out dataset for the final metrics (traversability L1 and IoU per embodiment).
    #[arg(long)]
    eval_data: Option<PathBuf>,
    /// Also sample trajectories (4 candidates, 20 DDIM steps) on this many held-out frames
    /// per embodiment: heat on traversable cells, reaching the goal, gate openings crossed.
    #[arg(long, default_value_t = 0)]
    eval_paths: usize,
    #[arg(long, value_enum, default_value = "tiny")]
    preset: PresetArg,
    /// Training steps; 0 with --init only evaluates those weights on the held-out data.
    #[arg(long, default_value_t = 1000)]
    steps: usize,
    #[arg(long, default_value_t = 16)]
    batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// What trains: `full` (the default), `frozen-backbone` (the default with --backbone)
    /// or `adapt` (only the student: adapter, FiLM heads, state encoder, decoder).
    #[arg(long, value_enum)]
    mode: Option<ModeArg>,
    /// Start from these weights (engine format): required by adapt, and by frozen-backbone
    /// without --backbone.
    #[arg(long)]
    init: Option<PathBuf>,
    /// A pretrained DINOv2 as the backbone: HF `model.safetensors` (`facebook/dinov2-small`
    /// and the like) with its `config.json` beside it, a timm / facebookresearch state dict
    /// with a `config.json`, or an engine weights file. Its position table is resampled to
    /// the preset's input size as HF does; the student reads its hidden size.
    #[arg(long, conflicts_with = "init")]
    backbone: Option<PathBuf>,
    /// Continue from OUT/checkpoint.* (same options).
    #[arg(long)]
    resume: bool,
    #[arg(long, default_value_t = 250)]
    checkpoint_every: usize,
    /// Loss weights lambda_trav, lambda_distil, lambda_g.
    #[arg(long, value_parser = parse_triple, default_value = "0.1,1.0,0.05")]
    loss_weights: [f32; 3],
    /// What the UNet predicts: `epsilon` (the method's L_noise) or `sample` (x0; the
    /// denoising term becomes the x0 MSE). The shipped weights use `sample`: see
    /// weights/README.md.
    #[arg(long, value_enum, default_value = "epsilon")]
    prediction: PredictionArg,
    /// Sampling weight per embodiment, e.g. `uav:2,ugv:1` (two thirds of the draws are uav
    /// samples); default: uniform over the data.
    #[arg(long, value_parser = parse_embodiment_weights)]
    embodiment_weights: Option<std::collections::BTreeMap<String, f64>>,
    /// Output folder: weights.safetensors, checkpoint.*, losses.csv, losses.png, metrics.json.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum PredictionArg {
    Epsilon,
    Sample,
}

#[derive(clap::Args)]
struct RenderArgs {
    /// Scene kind: room, corridor, gate, two_gates, gate_obstacle, narrow_gap, overhang.
    #[arg(long, default_value = "gate")]
    kind: String,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value = "ugv")]
    embodiment: String,
    #[arg(long, default_value_t = 224)]
    size: usize,
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args)]
struct DatasetArgs {
    /// `ugv`, `uav` or `both` (alternating).
    #[arg(long, required_unless_present = "from_list")]
    embodiment: Option<String>,
    #[arg(long, required_unless_present = "from_list")]
    count: Option<usize>,
    /// Real frames with external teacher maps instead of generated scenes: a JSON Lines
    /// file, one {"image", "teacher", "state", "embodiment", optional "depth"} per line.
    #[arg(long, conflicts_with_all = ["embodiment", "count", "kinds"])]
    from_list: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Frame width and height in pixels.
    #[arg(long, default_value_t = 224)]
    size: usize,
    /// Synthetic trajectories per frame.
    #[arg(long, default_value_t = 1)]
    paths_per_frame: usize,
    #[arg(long, default_value_t = 256)]
    shard_size: usize,
    /// Scene kinds, comma-separated (default: all): room, corridor, gate, two_gates,
    /// gate_obstacle, narrow_gap, overhang.
    #[arg(long, value_delimiter = ',')]
    kinds: Vec<String>,
    /// Teacher tables JSON (default: the built-in scenes/teacher_tables.json).
    #[arg(long)]
    tables: Option<PathBuf>,
    #[arg(long)]
    out: PathBuf,
}

#[derive(Clone, Copy, ValueEnum)]
enum Sampler {
    Ddim,
    Ddpm,
}

/// `gpu`: any wgpu adapter, software ones included; `cpu`: the native CPU backend;
/// `reference`: the kernels' CPU mirrors (slow); `auto`: a hardware GPU, else `cpu`.
#[derive(Clone, Copy, ValueEnum)]
enum BackendArg {
    Gpu,
    Cpu,
    Reference,
    Auto,
}

impl BackendArg {
    fn choice(self) -> BackendChoice {
        match self {
            BackendArg::Gpu => BackendChoice::Gpu,
            BackendArg::Cpu => BackendChoice::Cpu,
            BackendArg::Reference => BackendChoice::Reference,
            BackendArg::Auto => BackendChoice::Auto,
        }
    }

    fn options(self, base: &EngineOptions) -> EngineOptions {
        EngineOptions {
            backend: self.choice(),
            ..base.clone()
        }
    }
}

/// Prints which backend an engine runs on and why, and any warning about it.
fn announce(engine: &Engine) {
    eprintln!("backend: {}", engine.selection);
    if let Some(w) = &engine.warning {
        eprintln!("warning: {w}");
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum MobilityArg {
    Ground,
    Aerial,
}

#[derive(Clone, Copy, ValueEnum)]
enum PresetArg {
    Tiny,
    Paper,
}

impl PresetArg {
    fn preset(self) -> Preset {
        match self {
            PresetArg::Tiny => Preset::Tiny,
            PresetArg::Paper => Preset::Paper,
        }
    }
}

#[derive(clap::Args)]
struct InferArgs {
    /// Weights file (safetensors, see README). Required unless --init random.
    #[arg(long, required_unless_present = "init")]
    weights: Option<PathBuf>,
    /// `random`: run the pipeline on random (untrained) weights of --preset.
    #[arg(long, value_parser = ["random"], conflicts_with = "weights")]
    init: Option<String>,
    #[arg(long, value_enum, default_value = "tiny")]
    preset: PresetArg,
    /// RGB frame (PNG or JPEG), any size.
    #[arg(long)]
    image: PathBuf,
    /// Camera pose x,y,z,roll,pitch,yaw (metres, radians).
    #[arg(long, value_parser = parse_state, allow_hyphen_values = true)]
    state: [f32; 6],
    #[arg(long, default_value = "ugv")]
    embodiment: String,
    #[arg(long, default_value_t = 4)]
    candidates: usize,
    #[arg(long, default_value_t = 20)]
    steps: usize,
    #[arg(long, value_enum, default_value = "ddim")]
    sampler: Sampler,
    #[arg(long, default_value_t = 0)]
    seed: u32,
    /// Goal cell x,y on the 64x64 map (default: chosen from the traversability map).
    #[arg(long, value_parser = parse_pair)]
    goal: Option<[f32; 2]>,
    #[arg(long, value_enum, default_value = "auto")]
    backend: BackendArg,
    /// Depth of the same frame: 16-bit PNG in millimetres, or .safetensors with an f32 tensor
    /// `depth` [height, width] in metres. Lifts the candidates to 3D and selects one.
    #[arg(long, requires = "intrinsics")]
    depth: Option<PathBuf>,
    /// Pinhole intrinsics fx,fy,cx,cy of the frame (pixels).
    #[arg(long, value_parser = parse_intrinsics, requires = "depth")]
    intrinsics: Option<[f32; 4]>,
    /// What counts as an obstacle: ground robots ignore the floor. Default: aerial for `uav`.
    #[arg(long, value_enum)]
    mobility: Option<MobilityArg>,
    /// Output folder for traversability.png, trajectories.png and prediction.json.
    #[arg(long)]
    out: PathBuf,
}

/// A finite number for JSON (which has no infinity): `null` when there is none.
fn finite(v: f32) -> serde_json::Value {
    if v.is_finite() {
        json!(v)
    } else {
        serde_json::Value::Null
    }
}

fn status_text(s: &CandidateStatus) -> String {
    match s {
        CandidateStatus::Scored => "scored".into(),
        CandidateStatus::NoPath(why) => format!("no path: {why}"),
        CandidateStatus::NoDepth { waypoint } => {
            format!("no valid depth under waypoint {waypoint}")
        }
    }
}

fn plan_json(plan: &Plan) -> serde_json::Value {
    let v3 = |p: glam::Vec3| json!([p.x, p.y, p.z]);
    json!({
        "frame": "base: x forward, y left, z up, metres; origin on the floor below the camera",
        "selected": plan.selected,
        "best_scored": plan.best_scored,
        "robot": v3(plan.robot),
        "goal": v3(plan.goal_base),
        "goal_depth_valid": plan.goal_depth_valid,
        "obstacle_points": plan.obstacle_points,
        "candidates": plan.candidates.iter().map(|c| json!({
            "status": status_text(&c.status),
            "waypoints": c.waypoints_base.iter().map(|&p| v3(p)).collect::<Vec<_>>(),
            "score": c.score.map(|s| s.score),
            "progress": c.score.map(|s| s.progress),
            "repulsion": c.score.map(|s| s.repulsion),
            "min_clearance": c.score.map(|s| finite(s.min_clearance)),
            "mean_clearance": c.score.map(|s| finite(s.mean_clearance)),
            "safe_fraction": c.score.map(|s| s.safe_fraction),
            "safe": c.score.map(|s| s.safe),
            "safe_length": c.score.map(|s| finite(s.safe_length)),
        })).collect::<Vec<_>>(),
    })
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let tuning = if cli.tune {
        Tuning::Measure
    } else {
        Tuning::Default
    };
    let options = GpuOptions {
        adapter_name: cli.adapter.clone(),
        backends: None,
        tuning,
        tuning_table: cli.tuning_table.clone(),
    };
    let engine_options = EngineOptions {
        backend: BackendChoice::Auto,
        gpu: options.clone(),
        cpu: NativeOptions {
            threads: cli.threads,
        },
    };
    // Commands that do not need a GPU context up front.
    let host_only = match &cli.command {
        Command::Train(a) => Some(train(a)),
        Command::Render(a) => Some(render_scene(a)),
        Command::Dataset(a) => Some(dataset(a)),
        Command::Infer(a) => Some(infer(a, &engine_options)),
        Command::Soak(a) => Some(soak(a, &engine_options)),
        Command::Eval(a) => Some(eval(a, &engine_options)),
        Command::Tune(a) => Some(tune(a, &engine_options)),
        Command::Conformance { files, backend } => {
            return conformance(files, *backend, &engine_options)
        }
        Command::Adapter => None,
    };
    if let Some(result) = host_only {
        return match result {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::FAILURE
            }
        };
    }
    let ctx = match GpuContext::new(&options) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    match cli.command {
        Command::Adapter => {
            println!("{}", ctx.report);
            ExitCode::SUCCESS
        }
        Command::Infer(_)
        | Command::Dataset(_)
        | Command::Render(_)
        | Command::Train(_)
        | Command::Soak(_)
        | Command::Eval(_)
        | Command::Tune(_) => unreachable!("handled above"),
        Command::Conformance { .. } => unreachable!("handled above"),
    }
}

fn conformance(files: &[PathBuf], backend: BackendArg, base: &EngineOptions) -> ExitCode {
    let (target, selection) = match Runtime::open(&backend.options(base)) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    eprintln!("backend: {selection}");
    let (mut passed, mut failed) = (0usize, 0usize);
    for f in files {
        match vectors::run_file(&target, f) {
            Ok(report) => {
                for c in &report.checks {
                    let ok = c.passed();
                    if ok {
                        passed += 1
                    } else {
                        failed += 1
                    }
                    println!(
                        "{} {} [{}] {}: rel L2 {:.3e}, max abs {:.3e} (tolerance {:e}){}",
                        if ok { "PASS" } else { "FAIL" },
                        f.display(),
                        report.module,
                        c.name,
                        c.rel_l2,
                        c.max_abs,
                        c.tolerance,
                        if c.non_finite > 0 {
                            format!(", {} non-finite", c.non_finite)
                        } else {
                            String::new()
                        }
                    );
                }
            }
            Err(e) => {
                failed += 1;
                println!("FAIL {}: {e}", f.display());
            }
        }
    }
    println!("{passed} passed, {failed} failed");
    if failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

fn eval(a: &EvalArgs, base: &EngineOptions) -> Result<(), String> {
    use embodied_diffusion_eval::{report, run_suite, Suite};
    let suite = Suite::load(&a.suite).map_err(|e| e.to_string())?;
    let mut engine = if suite.needs_engine() {
        let path = a
            .weights
            .clone()
            .unwrap_or_else(|| PathBuf::from("weights/default.safetensors"));
        let e = Engine::load(&path, &a.backend.options(base))
            .map_err(|e| format!("{}: {e}", path.display()))?;
        announce(&e);
        eprintln!(
            "suite `{}`: {} episodes, weights {} on {}",
            suite.name,
            suite.episode_count(),
            path.display(),
            e.backend_name()
        );
        Some((e, path))
    } else {
        eprintln!(
            "suite `{}`: {} episodes (no diffusion policy)",
            suite.name,
            suite.episode_count()
        );
        None
    };
    let bar = indicatif::ProgressBar::new(suite.episode_count() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30} {pos}/{len} episodes {msg} [{elapsed_precise}, ETA {eta}]",
        )
        .expect("valid template"),
    );
    let started = std::time::Instant::now();
    let results = run_suite(
        &suite,
        engine.as_mut().map(|(e, _)| e),
        &mut |done, _, r| {
            bar.set_position(done as u64);
            bar.set_message(format!(
                "{} {} seed {} {}: {:?}",
                r.embodiment, r.scenario, r.seed, r.policy, r.outcome
            ));
        },
    )
    .map_err(|e| e.to_string())?;
    bar.finish_and_clear();
    let header = match &engine {
        Some((e, path)) => format!(
            "Weights `{}` on {}; {} episodes in {:.0} s wall time.",
            path.display(),
            e.backend_name(),
            results.len(),
            started.elapsed().as_secs_f64()
        ),
        None => format!(
            "{} episodes in {:.0} s wall time.",
            results.len(),
            started.elapsed().as_secs_f64()
        ),
    };
    report::write_all(&a.out, &suite, &results, &header).map_err(|e| e.to_string())?;
    println!(
        "{} episodes -> {}",
        results.len(),
        a.out.join("report.md").display()
    );
    Ok(())
}

fn soak(a: &SoakArgs, base: &EngineOptions) -> Result<(), String> {
    let options = a.backend.options(base);
    let preset = a.preset.preset();
    let mut engine = match &a.weights {
        Some(path) => Engine::load(path, &options),
        None => Engine::random(preset, 0, &options),
    }
    .map_err(|e| e.to_string())?;
    announce(&engine);
    let frame = match &a.image {
        Some(p) => embodied_diffusion_cli::frame::load(p)?,
        None => image::RgbImage::from_fn(224, 224, |x, y| {
            image::Rgb([
                (x * 255 / 223) as u8,
                (y * 255 / 223) as u8,
                ((x + y) % 256) as u8,
            ])
        }),
    };
    let (w, h) = frame.dimensions();
    let f = Frame {
        width: w as usize,
        height: h as usize,
        rgb: frame.as_raw(),
    };
    let state = RobotState {
        pose: [0.0, 0.0, 0.3, 0.0, 0.05, 0.0],
        embodiment: "ugv",
    };
    let o = InferOptions {
        candidates: a.candidates,
        steps: a.steps,
        ..Default::default()
    };
    eprintln!(
        "soak on {}: {} inferences, K = {}, {} steps",
        engine.backend_name(),
        a.iterations,
        a.candidates,
        a.steps
    );
    let bar = indicatif::ProgressBar::new(a.iterations as u64);
    let r = embodied_diffusion_conformance::soak::soak(
        &mut engine,
        &f,
        &state,
        &o,
        embodied_diffusion_conformance::soak::SoakOptions {
            iterations: a.iterations,
            warmup: a.warmup,
            seeds: 4,
        },
        &mut |i| bar.set_position(i as u64),
    )
    .map_err(|e| e.to_string())?;
    bar.finish_and_clear();
    println!("{r}");
    if r.mismatches > 0 || r.resources_end != r.resources_after_warmup {
        return Err("results or GPU resources changed during the soak".into());
    }
    Ok(())
}

fn tune(a: &TuneArgs, base: &EngineOptions) -> Result<(), String> {
    let gpu = base.gpu.clone();
    let options = EngineOptions {
        backend: BackendChoice::Gpu,
        gpu: GpuOptions {
            tuning: Tuning::Measure,
            ..gpu.clone()
        },
        ..base.clone()
    };
    let mut engine = match (&a.weights, &a.init) {
        (_, Some(_)) => Engine::random(a.preset.preset(), 0, &options),
        (Some(path), None) => Engine::load(path, &options),
        (None, None) => Engine::load("weights/default.safetensors", &options),
    }
    .map_err(|e| e.to_string())?;
    let net = engine.network().clone();
    let (h, w) = net.config.input_size;
    let rgb: Vec<u8> = (0..h * w * 3).map(|i| (i * 37 % 251) as u8).collect();
    let frame = Frame {
        width: w,
        height: h,
        rgb: &rgb,
    };
    let embodiment = net
        .config
        .embodiments
        .keys()
        .next()
        .cloned()
        .unwrap_or_else(|| "ugv".into());
    let state = RobotState {
        pose: [0.0, 0.0, 0.3, 0.0, 0.0, 0.0],
        embodiment: &embodiment,
    };
    let o = InferOptions {
        candidates: a.candidates,
        steps: a.steps,
        goal: Some([32.0, 20.0]),
        ..Default::default()
    };
    // The first inference builds the plan (and tunes); the second is the timed one.
    let timed = |engine: &mut Engine| -> Result<(f64, f64), String> {
        let built = engine
            .infer(&frame, &state, &o)
            .map_err(|e| e.to_string())?
            .timings
            .plan_tuning_ms;
        Ok((
            built,
            engine
                .infer(&frame, &state, &o)
                .map_err(|e| e.to_string())?
                .timings
                .inference_ms,
        ))
    };
    eprintln!(
        "measuring GEMM tilings on {} (one plan build)...",
        engine.backend_name()
    );
    let (tuning_ms, tuned_ms) = timed(&mut engine)?;
    let ctx = engine.gpu_context().ok_or("tuning needs a GPU adapter")?;
    let choices = ctx.tuning_report();
    for c in &choices {
        println!(
            "{:7} {:80} {} ({:.2}x the default)",
            c.kernel,
            c.problem,
            c.chosen,
            c.speedup_over_baseline()
        );
    }
    ctx.save_tuning(&a.out).map_err(|e| e.to_string())?;
    let untuned = EngineOptions {
        backend: BackendChoice::Gpu,
        gpu: GpuOptions {
            tuning: Tuning::Default,
            tuning_table: None,
            ..gpu
        },
        ..base.clone()
    };
    let (_, default_ms) = timed(&mut Engine::new(net, &untuned).map_err(|e| e.to_string())?)?;
    println!(
        "{} problems tuned in {:.1} s; one inference: {tuned_ms:.1} ms tuned, {default_ms:.1} ms with the default tilings; table -> {} (use it with --tuning-table)",
        choices.len(),
        tuning_ms / 1e3,
        a.out.display()
    );
    Ok(())
}

fn infer(a: &InferArgs, base: &EngineOptions) -> Result<(), String> {
    let options = a.backend.options(base);
    let (mut engine, weights_label) = match &a.weights {
        Some(path) => (
            Engine::load(path, &options).map_err(|e| e.to_string())?,
            path.display().to_string(),
        ),
        None => {
            let preset = a.preset.preset();
            eprintln!("warning: RANDOM (untrained) {} weights: the outputs show the pipeline, not a trained model", preset.name());
            (
                Engine::random(preset, 0, &options).map_err(|e| e.to_string())?,
                format!("random (untrained) {} preset, seed 0", preset.name()),
            )
        }
    };
    announce(&engine);
    let frame = embodied_diffusion_cli::frame::load(&a.image)?;
    let (w, h) = frame.dimensions();
    let o = InferOptions {
        candidates: a.candidates,
        steps: a.steps,
        sampler: match a.sampler {
            Sampler::Ddim => SamplerKind::Ddim { eta: 0.0 },
            Sampler::Ddpm => SamplerKind::Ddpm,
        },
        seed: a.seed,
        goal: a.goal,
        ..Default::default()
    };
    let state = RobotState {
        pose: a.state,
        embodiment: &a.embodiment,
    };
    // Read the depth before the (slow) inference so that a bad file fails fast.
    let depth = match (&a.depth, a.intrinsics) {
        (Some(path), Some([fx, fy, cx, cy])) => {
            let d = depth::load(path)?;
            if (d.width, d.height) != (w as usize, h as usize) {
                return Err(format!("{}: depth is {}x{} but the frame is {w}x{h}; register the depth to the colour frame first", path.display(), d.width, d.height));
            }
            Some((
                d,
                Intrinsics {
                    fx,
                    fy,
                    cx,
                    cy,
                    width: w as usize,
                    height: h as usize,
                },
            ))
        }
        _ => None,
    };
    let p = engine
        .infer(
            &Frame {
                width: w as usize,
                height: h as usize,
                rgb: frame.as_raw(),
            },
            &state,
            &o,
        )
        .map_err(|e| e.to_string())?;
    let waypoints = p
        .waypoints(&WaypointOptions::default())
        .map_err(|e| e.to_string())?;
    let plan = match &depth {
        Some((d, k)) => {
            let mobility = match a.mobility {
                Some(MobilityArg::Ground) => Mobility::Ground,
                Some(MobilityArg::Aerial) => Mobility::Aerial,
                None => Mobility::of_embodiment(&a.embodiment),
            };
            let po = match mobility {
                Mobility::Ground => PlanOptions::ground(0.5),
                Mobility::Aerial => PlanOptions::aerial(),
            };
            let camera_to_base = camera_to_base_from_state(&a.state).map_err(|e| e.to_string())?;
            Some(
                p.plan(d, k, &camera_to_base, &po)
                    .map_err(|e| format!("{}: {e}", a.depth.as_ref().unwrap().display()))?,
            )
        }
        None => None,
    };
    std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    let save = |img: image::RgbImage, name: &str| {
        img.save(a.out.join(name))
            .map_err(|e| format!("{name}: {e}"))
    };
    save(render::traversability(&p, 4), "traversability.png")?;
    save(
        render::trajectories(
            &frame,
            &p,
            &waypoints,
            plan.as_ref().and_then(|pl| pl.selected),
        ),
        "trajectories.png",
    )?;
    let rows = |v: &[f32]| v.chunks(p.map_size).map(|r| r.to_vec()).collect::<Vec<_>>();
    let stats = engine.last_stats().map(|s| json!({
        "dispatches": s.dispatches_per_run, "submissions_total": s.submissions, "bytes_read_back": s.bytes_read_back_per_run,
        "plan_memory_bytes": s.memory_bytes(), "gemm_tilings": s.gemm_tilings,
    }));
    let doc = json!({
        "weights": weights_label,
        "backend": p.backend,
        "image": a.image.display().to_string(),
        "embodiment": a.embodiment,
        "state": a.state,
        "options": { "candidates": o.candidates, "steps": o.steps, "sampler": format!("{:?}", o.sampler), "seed": o.seed },
        "map_size": p.map_size,
        "start": p.start,
        "goal": p.goal,
        "goal_from_caller": p.goal_from_caller,
        "timings_ms": { "plan_build": p.timings.plan_build_ms, "inference": p.timings.inference_ms },
        "gpu_plan": stats,
        "waypoints_map": waypoints.iter().map(|w| match w {
            Waypoints::Path(pts) => json!(pts.iter().map(|c| [c.x, c.y]).collect::<Vec<_>>()),
            Waypoints::NoPath(why) => json!(format!("no path: {why}")),
        }).collect::<Vec<_>>(),
        "path_plan": plan.as_ref().map(plan_json),
        "traversability": rows(&p.traversability),
        "heatmaps": p.heatmaps.iter().map(|h| rows(h)).collect::<Vec<_>>(),
    });
    let text = serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?;
    std::fs::write(a.out.join("prediction.json"), text)
        .map_err(|e| format!("prediction.json: {e}"))?;
    println!(
        "{}: goal ({}, {}){}, {} candidates x {} steps in {:.0} ms (+{:.0} ms plan build) -> {}",
        p.backend,
        p.goal[0],
        p.goal[1],
        if p.goal_from_caller { " (given)" } else { "" },
        o.candidates,
        o.steps,
        p.timings.inference_ms,
        p.timings.plan_build_ms,
        a.out.display()
    );
    if let Some(plan) = &plan {
        match plan.selected_candidate() {
            Some(c) => {
                let s = c.score.expect("a selected candidate is scored");
                println!(
                    "selected candidate {}: score {:.3}, progress {:.2}, min clearance {} m, safe {:.0}% ({} obstacle points)",
                    plan.selected.unwrap(), s.score, s.progress,
                    if s.min_clearance.is_finite() { format!("{:.2}", s.min_clearance) } else { "inf".into() },
                    100.0 * s.safe_fraction, plan.obstacle_points
                );
            }
            None => println!(
                "no candidate draws a usable path: {}",
                plan.candidates
                    .iter()
                    .map(|c| status_text(&c.status))
                    .collect::<Vec<_>>()
                    .join("; ")
            ),
        }
    }
    Ok(())
}

fn dataset(a: &DatasetArgs) -> Result<(), String> {
    use embodied_diffusion_scenes::teacher::TeacherTables;
    use embodied_diffusion_scenes::{DatasetOptions, SceneKind};
    let embodiments = DatasetOptions::parse_embodiments(a.embodiment.as_deref().unwrap_or("both"))
        .map_err(|e| e.to_string())?;
    let frames = match &a.from_list {
        Some(list) => Some(
            embodied_diffusion_scenes::dataset::ExternalFrame::read_list(list)
                .map_err(|e| e.to_string())?,
        ),
        None => None,
    };
    let count = frames.as_ref().map_or(a.count.unwrap_or(0), Vec::len);
    let mut o = DatasetOptions::new(embodiments, count, a.seed);
    o.size = a.size;
    o.paths_per_frame = a.paths_per_frame;
    o.shard_size = a.shard_size;
    if !a.kinds.is_empty() {
        o.kinds = a
            .kinds
            .iter()
            .map(|k| {
                SceneKind::parse(k).ok_or_else(|| {
                    format!(
                        "unknown scene kind `{k}`; known: {}",
                        SceneKind::ALL.map(|k| k.name()).join(", ")
                    )
                })
            })
            .collect::<Result<_, _>>()?;
    }
    if let Some(path) = &a.tables {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        o.tables =
            TeacherTables::from_json(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    o.validate().map_err(|e| e.to_string())?;
    let bar = indicatif::ProgressBar::new(count as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} samples, {per_sec}, ETA {eta}",
        )
        .expect("valid template"),
    );
    let progress = |done: usize| bar.set_position(done as u64);
    let m = match &frames {
        Some(f) => {
            embodied_diffusion_scenes::dataset::write_external_dataset(&a.out, f, &o, &progress)
        }
        None => embodied_diffusion_scenes::dataset::write_dataset(&a.out, &o, &progress),
    }
    .map_err(|e| e.to_string())?;
    bar.finish_and_clear();
    println!(
        "{} samples ({}) in {:.1} s ({:.0} samples/s), {} shards, {} paths and {} frames redrawn -> {}",
        m.count,
        m.per_embodiment.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", "),
        m.seconds, m.count as f64 / m.seconds, m.shards.len(), m.rejected_paths, m.rejected_frames, a.out.display()
    );
    Ok(())
}

fn render_scene(a: &RenderArgs) -> Result<(), String> {
    use embodied_diffusion_scenes::render::{intrinsics_for, render};
    use embodied_diffusion_scenes::teacher::{teacher_map, TeacherTables};
    use embodied_diffusion_scenes::{generate, Embodiment, SceneKind};
    use rand::SeedableRng;
    let kind = SceneKind::parse(&a.kind).ok_or_else(|| {
        format!(
            "unknown scene kind `{}`; known: {}",
            a.kind,
            SceneKind::ALL.map(|k| k.name()).join(", ")
        )
    })?;
    let e = Embodiment::named(&a.embodiment).map_err(|e| e.to_string())?;
    if !(8..=4096).contains(&a.size) {
        return Err(format!("size {} must be 8-4096", a.size));
    }
    let scene = generate(kind, a.seed);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(a.seed);
    let state = e.sample_pose(&scene, &mut rng);
    let k = intrinsics_for(a.size, a.size, 70.0);
    let r = render(&scene, &state, &k);
    let tables = TeacherTables::builtin();
    let t = teacher_map(
        &r,
        &scene,
        &e,
        state[2],
        tables.get(e.name).map_err(|e| e.to_string())?,
        64,
    );
    std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    let n = a.size as u32;
    let err = |f: &str, e: image::ImageError| format!("{f}: {e}");
    image::RgbImage::from_raw(n, n, r.rgb)
        .expect("size matches")
        .save(a.out.join("frame.png"))
        .map_err(|e| err("frame.png", e))?;
    let mm = embodied_diffusion_scenes::render::depth_millimetres(&r.depth);
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(n, n, mm)
        .expect("size matches")
        .save(a.out.join("depth.png"))
        .map_err(|e| err("depth.png", e))?;
    image::GrayImage::from_fn(64, 64, |x, y| {
        image::Luma([(t[(y * 64 + x) as usize] * 255.0).round() as u8])
    })
    .save(a.out.join("teacher.png"))
    .map_err(|e| err("teacher.png", e))?;
    std::fs::write(
        a.out.join("scene.json"),
        serde_json::to_string_pretty(
            &json!({ "scene": scene, "state": state, "embodiment": e.name }),
        )
        .expect("serialises"),
    )
    .map_err(|e| format!("scene.json: {e}"))?;
    println!("state {}", state.map(|v| format!("{v:.4}")).join(","));
    println!("intrinsics {:.4},{:.4},{:.4},{:.4}", k.fx, k.fy, k.cx, k.cy);
    Ok(())
}

fn train(a: &TrainArgs) -> Result<(), String> {
    use embodied_diffusion::model::network::NetworkConfig;
    use embodied_diffusion::sampler::Prediction;
    use embodied_diffusion_train::trainer::{load_checkpoint, Mode, TrainData, TrainOptions};
    // Reuse freed memory instead of returning it to the kernel: the trainer allocates and
    // frees large tensors every op, and fresh pages cost page faults (about 25% here).
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, i32::MAX);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
    let preset = a.preset.preset();
    let mode = match a.mode {
        Some(ModeArg::Full) => Mode::Full,
        Some(ModeArg::FrozenBackbone) => Mode::FrozenBackbone,
        Some(ModeArg::Adapt) => Mode::Adapt,
        None if a.backbone.is_some() => Mode::FrozenBackbone,
        None => Mode::Full,
    };
    if mode == Mode::Adapt && a.init.is_none() && !a.resume {
        return Err("--mode adapt starts from trained weights: pass --init FILE".into());
    }
    if mode == Mode::FrozenBackbone && a.init.is_none() && a.backbone.is_none() && !a.resume {
        return Err("--mode frozen-backbone needs a trained backbone: pass --backbone DINOV2_FILE or --init FILE".into());
    }
    let mut config = NetworkConfig::preset(preset);
    config.scheduler.prediction = match a.prediction {
        PredictionArg::Epsilon => Prediction::Epsilon,
        PredictionArg::Sample => Prediction::Sample,
    };
    let generate = |count: usize, seed: u64, dir: PathBuf| -> Result<PathBuf, String> {
        let mut o = embodied_diffusion_scenes::DatasetOptions::new(
            embodied_diffusion_scenes::DatasetOptions::parse_embodiments("both")
                .map_err(|e| e.to_string())?,
            count,
            seed,
        );
        o.size = config.input_size.0;
        let m = embodied_diffusion_scenes::dataset::write_dataset(&dir, &o, &|_| {})
            .map_err(|e| e.to_string())?;
        eprintln!(
            "generated {} samples in {:.1} s -> {}",
            m.count,
            m.seconds,
            dir.display()
        );
        Ok(dir)
    };
    let data_dir = match (&a.data, a.generate) {
        (Some(d), _) => d.clone(),
        (None, Some(n)) => generate(n, 1000 + a.seed, a.out.join("data"))?,
        (None, None) => return Err("pass --data DIR or --generate COUNT".into()),
    };
    let eval_dir = match (&a.eval_data, a.generate_eval) {
        (Some(d), _) => Some(d.clone()),
        (None, Some(n)) => Some(generate(n, 9000 + a.seed, a.out.join("held-out"))?),
        (None, None) => None,
    };
    // Data-parallel workers with one thread each (see TrainOptions::workers); candle's
    // matmul reads this to run its gemm single-threaded inside a worker.
    std::env::set_var("RAYON_NUM_THREADS", "1");
    let t0 = std::time::Instant::now();
    let data = TrainData::load(&data_dir, config.input_size).map_err(|e| e.to_string())?;
    eprintln!(
        "loaded {} samples in {:.1} s",
        data.len(),
        t0.elapsed().as_secs_f64()
    );
    // State normalisation: from the training data, or the checkpoint's when resuming. With
    // --init, embodiments the weights already know keep their statistics (the network was
    // trained on those inputs); only new ones take the data's.
    let init_config = match &a.init {
        Some(init) => Some(
            embodied_diffusion::model::network::Network::load(init)
                .map_err(|e| format!("{}: {e}", init.display()))?
                .config,
        ),
        None => None,
    };
    config.embodiments = data.state_stats();
    if let Some(c) = &init_config {
        config.embodiments.extend(c.embodiments.clone());
    }
    if a.resume {
        let info = std::fs::read_to_string(a.out.join("checkpoint.json"))
            .map_err(|e| format!("{}: {e}", a.out.join("checkpoint.json").display()))?;
        let v: serde_json::Value =
            serde_json::from_str(&info).map_err(|e| format!("checkpoint.json: {e}"))?;
        config =
            NetworkConfig::from_json(&v["config"]).map_err(|e| format!("checkpoint.json: {e}"))?;
    }
    if let (0, Some(c)) = (a.steps, init_config) {
        // Evaluating existing weights: their own config (prediction type, state statistics).
        config = c;
    }
    std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    let model = match &a.backbone {
        Some(path) if !a.resume => {
            let backbone = embodied_diffusion::model::dinov2::Dinov2::load_checkpoint(path)
                .map_err(|e| format!("--backbone {}: {e}", path.display()))?;
            eprintln!(
                "backbone: DINOv2 from {} (hidden {}, {} layers, trained grid {} -> {})",
                path.display(),
                backbone.config.hidden_size,
                backbone.config.num_hidden_layers,
                backbone.config.trained_grid(),
                config.input_size.0 / backbone.config.patch_size
            );
            embodied_diffusion_train::Model::with_pretrained_backbone(config, &backbone, a.seed)
                .map_err(|e| format!("--backbone {}: {e}", path.display()))?
        }
        _ => embodied_diffusion_train::Model::new(config, a.seed).map_err(|e| e.to_string())?,
    };
    if let Some(init) = &a.init {
        let bytes = std::fs::read(init).map_err(|e| format!("{}: {e}", init.display()))?;
        let n = model
            .load_tensors(&bytes, "")
            .map_err(|e| format!("{}: {e}", init.display()))?;
        eprintln!("initialised {n} tensors from {}", init.display());
    }
    let first = if a.resume {
        load_checkpoint(&model, &a.out).map_err(|e| e.to_string())?
    } else {
        0
    };
    let mut o = TrainOptions {
        steps: a.steps,
        batch: a.batch,
        learning_rate: a.lr,
        seed: a.seed,
        mode,
        checkpoint_every: a.checkpoint_every.max(1),
        embodiment_weights: a.embodiment_weights.clone().unwrap_or_default(),
        ..Default::default()
    };
    (o.losses.trav, o.losses.distil, o.losses.path) = (
        a.loss_weights[0] as f64,
        a.loss_weights[1] as f64,
        a.loss_weights[2] as f64,
    );
    let bar = indicatif::ProgressBar::new(a.steps as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30} {pos}/{len} steps {msg} [{elapsed_precise}, ETA {eta}]",
        )
        .expect("valid template"),
    );
    bar.set_position(first as u64);
    let started = std::time::Instant::now();
    // --steps 0 with --init: no training, only the export and the held-out evaluation.
    let history = if a.steps == 0 {
        if a.init.is_none() {
            return Err("--steps 0 evaluates existing weights: pass --init FILE".into());
        }
        Vec::new()
    } else {
        embodied_diffusion_train::trainer::train(&model, &data, &o, first, &a.out, &mut |r| {
            bar.set_position(r.step as u64 + 1);
            bar.set_message(format!(
                "loss {:.4} (noise {:.4}, trav {:.3}, distil {:.4}, path {:.3})",
                r.total, r.noise, r.trav, r.distil, r.path
            ));
        })
        .map_err(|e| e.to_string())?
    };
    bar.finish();
    let seconds = started.elapsed().as_secs_f64();
    let weights = a.out.join("weights.safetensors");
    std::fs::write(
        &weights,
        model.to_weights_bytes().map_err(|e| e.to_string())?,
    )
    .map_err(|e| format!("{}: {e}", weights.display()))?;
    let all = embodied_diffusion_train::trainer::read_losses(&a.out.join("losses.csv"));
    embodied_diffusion_train::plot::loss_curves(&all, 800, 400)
        .save(a.out.join("losses.png"))
        .map_err(|e| format!("losses.png: {e}"))?;
    let (metrics, paths) = match &eval_dir {
        Some(dir) => {
            let held_out =
                TrainData::load(dir, model.config.input_size).map_err(|e| e.to_string())?;
            let t =
                embodied_diffusion_train::evaluate::traversability_metrics(&model, &held_out, 16)
                    .map_err(|e| e.to_string())?;
            let p = if a.eval_paths > 0 {
                Some(
                    embodied_diffusion_train::evaluate::path_metrics(
                        &model,
                        &held_out,
                        a.eval_paths,
                        4,
                        20,
                        o.workers,
                    )
                    .map_err(|e| e.to_string())?,
                )
            } else {
                None
            };
            (Some(t), p)
        }
        None => (None, None),
    };
    let doc = json!({
        "preset": preset.name(), "mode": format!("{:?}", o.mode), "prediction": model.config.to_json()["scheduler"]["prediction_type"].clone(), "steps": a.steps, "batch": a.batch, "lr": a.lr, "seed": a.seed,
        "train_samples": data.len(), "seconds": seconds, "samples_per_second": (history.len() * a.batch) as f64 / seconds,
        "final_losses": history.last(), "held_out": metrics, "held_out_paths": paths,
    });
    std::fs::write(
        a.out.join("metrics.json"),
        serde_json::to_string_pretty(&doc).expect("serialises"),
    )
    .map_err(|e| format!("metrics.json: {e}"))?;
    println!(
        "{} steps in {:.0} s ({:.1} samples/s) -> {}",
        history.len(),
        seconds,
        (history.len() * a.batch) as f64 / seconds,
        weights.display()
    );
    if let Some(m) = metrics {
        for (e, v) in m {
            println!(
                "held-out {e}: traversability L1 {:.4}, IoU(T > 0.5) {:.3} over {} samples",
                v.l1, v.iou, v.samples
            );
        }
    }
    if let Some(m) = paths {
        for (e, v) in m {
            println!(
                "held-out {e} paths: heat on traversable {:.3}, reach the goal {:.3} (supervision traces {:.3}), through a gate opening {} ({} candidates of {} frames)",
                v.mass_on_traversable, v.reaches_goal, v.supervision_reaches_goal, v.through_gate_opening.map_or("n/a".into(), |f| format!("{f:.3} of {}", v.gate_candidates)), v.candidates, v.frames
            );
        }
    }
    Ok(())
}
