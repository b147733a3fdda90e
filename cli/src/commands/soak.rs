//! `soak`: many inferences on one engine, watching memory, resources and determinism.

use std::path::PathBuf;

use embodied_diffusion::{
    BackendChoice, Engine, EngineOptions, Frame, InferOptions, Preset, RobotState,
};

use crate::error::{CliError, Result};
use crate::options::{announce, with_backend};

#[derive(clap::Args)]
pub(crate) struct SoakArgs {
    /// Weights file; default: random weights of --preset.
    #[arg(long)]
    weights: Option<PathBuf>,
    #[arg(long, value_parser = Preset::parse, default_value = "tiny")]
    preset: Preset,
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
    #[arg(long, value_parser = BackendChoice::parse, default_value = "auto")]
    backend: BackendChoice,
}

pub(crate) fn run(a: &SoakArgs, base: &EngineOptions) -> Result<()> {
    let options = with_backend(base, a.backend);
    let preset = a.preset;
    let mut engine = match &a.weights {
        Some(path) => Engine::load(path, &options),
        None => Engine::random(preset, 0, &options),
    }?;
    announce(&engine);
    let frame = match &a.image {
        Some(p) => embodied_diffusion_cli::frame::load(p).map_err(CliError::Input)?,
        None => image::RgbImage::from_fn(224, 224, |x, y| {
            image::Rgb([
                (x * 255 / 223) as u8,
                (y * 255 / 223) as u8,
                ((x + y) % 256) as u8,
            ])
        }),
    };
    let (w, h) = frame.dimensions();
    let f = Frame::rgb8(w as usize, h as usize, frame.as_raw());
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
    let bar = crate::progress::Progress::new(
        a.iterations as u64,
        "iterations",
        "{bar:30} {pos}/{len} iterations [{elapsed_precise}, ETA {eta}]",
    );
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
    )?;
    bar.finish_and_clear();
    println!("{r}");
    if r.mismatches > 0 || r.resources_end != r.resources_after_warmup {
        return Err(CliError::Check(
            "results or GPU resources changed during the soak".into(),
        ));
    }
    Ok(())
}
