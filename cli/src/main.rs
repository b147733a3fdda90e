//! `embodied-diffusion`: the command line of the engine.

mod commands;
mod error;
mod options;
mod progress;
mod render;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use embodied_diffusion::gpu::{GpuContext, GpuOptions, Tuning};
use embodied_diffusion::native::NativeOptions;
use embodied_diffusion::{BackendChoice, EngineOptions};

use commands::{conformance, dataset, eval, infer, render_scene, soak, train, tune};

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
    /// Run PyTorch conformance vectors (conformance/reference/README.md format) on a backend and compare.
    Conformance {
        /// Vector files (.safetensors).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Default `gpu` (any adapter, software ones included); `auto`: a hardware GPU, else
        /// the native CPU backend.
        #[arg(long, value_parser = BackendChoice::parse, default_value = "gpu")]
        backend: BackendChoice,
    },
    /// Print the GPU adapter the engine would use.
    Adapter,
    /// Predict traversability and K candidate trajectories for one frame.
    Infer(infer::InferArgs),
    /// Generate a dataset of procedural scenes: frames, depth, teacher maps, trajectories.
    Dataset(dataset::DatasetArgs),
    /// Render one procedural scene: frame.png, depth.png (16-bit mm), teacher.png, scene.json.
    Render(render_scene::RenderArgs),
    /// Train (no expert demonstrations) on a dataset and export the engine's weights format.
    Train(train::TrainArgs),
    /// Many inferences on one engine: latency p50/p99, host and GPU memory, pipelines and
    /// bind groups after warm-up vs at the end, determinism (a robot runs for hours).
    Soak(soak::SoakArgs),
    /// Closed-loop navigation in generated scenes: success, clearance, baselines and
    /// ablations of a suite (eval/suites/*.json) -> report.md, episodes.csv, plots/.
    Eval(eval::EvalArgs),
    /// Time every GEMM tiling candidate on this adapter for one network and inference
    /// configuration, print the choices and write them as a table for --tuning-table.
    Tune(tune::TuneArgs),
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
        ..Default::default()
    };
    let engine_options = EngineOptions {
        backend: BackendChoice::Auto,
        gpu: options.clone(),
        cpu: NativeOptions {
            threads: cli.threads,
        },
    };
    let result = match &cli.command {
        Command::Train(a) => train::run(a),
        Command::Render(a) => render_scene::run(a),
        Command::Dataset(a) => dataset::run(a),
        Command::Infer(a) => infer::run(a, &engine_options),
        Command::Soak(a) => soak::run(a, &engine_options),
        Command::Eval(a) => eval::run(a, &engine_options),
        Command::Tune(a) => tune::run(a, &engine_options),
        Command::Conformance { files, backend } => {
            conformance::run(files, *backend, &engine_options)
        }
        Command::Adapter => GpuContext::new(&options)
            .map(|ctx| println!("{}", ctx.report))
            .map_err(Into::into),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
