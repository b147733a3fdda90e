//! `tune`: times the GEMM tilings on this adapter and writes a table.

use std::path::PathBuf;

use embodied_diffusion::gpu::{GpuOptions, Tuning};
use embodied_diffusion::{
    BackendChoice, Engine, EngineOptions, Frame, InferOptions, Preset, RobotState,
};

use crate::error::{CliError, Result};

#[derive(clap::Args)]
pub(crate) struct TuneArgs {
    /// Weights file (default: weights/default.safetensors); or --init random --preset P.
    #[arg(long, conflicts_with = "init")]
    weights: Option<PathBuf>,
    #[arg(long, value_parser = ["random"])]
    init: Option<String>,
    #[arg(long, value_parser = Preset::parse, default_value = "tiny")]
    preset: Preset,
    #[arg(long, default_value_t = 4)]
    candidates: usize,
    #[arg(long, default_value_t = 20)]
    steps: usize,
    /// Where to write the table (JSON).
    #[arg(long)]
    out: PathBuf,
}

pub(crate) fn run(a: &TuneArgs, base: &EngineOptions) -> Result<()> {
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
        (_, Some(_)) => Engine::random(a.preset, 0, &options),
        (Some(path), None) => Engine::load(path, &options),
        (None, None) => Engine::load("weights/default.safetensors", &options),
    }?;
    let net = engine.network().clone();
    let (h, w) = net.config.input_size;
    let rgb: Vec<u8> = (0..h * w * 3).map(|i| (i * 37 % 251) as u8).collect();
    let frame = Frame::rgb8(w, h, &rgb);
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
    let timed = |engine: &mut Engine| -> Result<(f64, f64)> {
        let built = engine.infer(&frame, &state, &o)?.timings.plan_tuning_ms;
        Ok((
            built,
            engine.infer(&frame, &state, &o)?.timings.inference_ms,
        ))
    };
    eprintln!(
        "measuring GEMM tilings on {} (one plan build)...",
        engine.backend_name()
    );
    let (tuning_ms, tuned_ms) = timed(&mut engine)?;
    let ctx = engine
        .gpu_context()
        .ok_or_else(|| CliError::Input("tuning needs a GPU adapter: --backend gpu".into()))?;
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
    ctx.save_tuning(&a.out)?;
    let untuned = EngineOptions {
        backend: BackendChoice::Gpu,
        gpu: GpuOptions {
            tuning: Tuning::Default,
            tuning_table: None,
            ..gpu
        },
        ..base.clone()
    };
    let (_, default_ms) = timed(&mut Engine::new(net, &untuned)?)?;
    println!(
        "{} problems tuned in {:.1} s; one inference: {tuned_ms:.1} ms tuned, {default_ms:.1} ms with the default tilings; table -> {} (use it with --tuning-table)",
        choices.len(),
        tuning_ms / 1e3,
        a.out.display()
    );
    Ok(())
}
