//! `train`: trains the network without expert demonstrations and exports its weights.

use std::path::PathBuf;

use clap::ValueEnum;
use embodied_diffusion::Preset;
use embodied_diffusion_cli::args::{parse_embodiment_weights, parse_triple};
use serde_json::json;

use crate::error::{CliError, Result};

#[derive(clap::Args)]
pub(crate) struct TrainArgs {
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
    /// With --generate / --generate-eval: the fraction of frames posed anywhere along the
    /// route, headings spread, instead of near the start (see `dataset --roam-fraction`).
    #[arg(long, default_value_t = 0.0)]
    roam_fraction: f32,
    /// Held-out dataset for the final metrics (traversability L1 and IoU per embodiment).
    #[arg(long)]
    eval_data: Option<PathBuf>,
    /// Also sample trajectories (4 candidates, 20 DDIM steps) on this many held-out frames
    /// per embodiment: heat on traversable cells, reaching the goal, gate openings crossed.
    #[arg(long, default_value_t = 0)]
    eval_paths: usize,
    #[arg(long, value_parser = Preset::parse, default_value = "tiny")]
    preset: Preset,
    /// Training steps; 0 with --init only evaluates those weights on the held-out data, 0
    /// without writes the preset's freshly initialised network (--seed; with --backbone,
    /// its pretrained backbone) with the data's state statistics: the start for another
    /// trainer (train/torch/train.py).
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
    /// What the UNet predicts: `epsilon` (the method's L_noise), `sample` (x0; the
    /// denoising term becomes the x0 MSE) or `v` (the v MSE). The shipped weights use
    /// `sample`: see weights/README.md.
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

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum ModeArg {
    Full,
    FrozenBackbone,
    Adapt,
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub(crate) enum PredictionArg {
    /// The noise (the method's choice).
    Epsilon,
    /// x0 itself.
    Sample,
    /// v = sqrt(ab) eps - sqrt(1 - ab) x0 (diffusers' v_prediction).
    V,
}

pub(crate) fn run(a: &TrainArgs) -> Result<()> {
    use embodied_diffusion::model::network::NetworkConfig;
    use embodied_diffusion::sampler::PredictionType;
    use embodied_diffusion_train::trainer::{load_checkpoint, Mode, TrainData, TrainOptions};
    // Reuse freed memory instead of returning it to the kernel: the trainer allocates and
    // frees large tensors every op, and fresh pages cost page faults (about 25% here).
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, i32::MAX);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
    let preset = a.preset;
    let mode = match a.mode {
        Some(ModeArg::Full) => Mode::Full,
        Some(ModeArg::FrozenBackbone) => Mode::FrozenBackbone,
        Some(ModeArg::Adapt) => Mode::Adapt,
        None if a.backbone.is_some() => Mode::FrozenBackbone,
        None => Mode::Full,
    };
    if mode == Mode::Adapt && a.init.is_none() && !a.resume {
        return Err(CliError::Input(
            "--mode adapt starts from trained weights: pass --init FILE".into(),
        ));
    }
    if mode == Mode::FrozenBackbone && a.init.is_none() && a.backbone.is_none() && !a.resume {
        return Err(CliError::Input("--mode frozen-backbone needs a trained backbone: pass --backbone DINOV2_FILE or --init FILE".into()));
    }
    let mut config = NetworkConfig::preset(preset);
    config.scheduler.prediction = match a.prediction {
        PredictionArg::Epsilon => PredictionType::Epsilon,
        PredictionArg::Sample => PredictionType::Sample,
        PredictionArg::V => PredictionType::V,
    };
    let generate = |count: usize, seed: u64, dir: PathBuf| -> Result<PathBuf> {
        let mut o = embodied_diffusion_scenes::DatasetOptions::new(
            embodied_diffusion_scenes::DatasetOptions::parse_embodiments("both")?,
            count,
            seed,
        );
        o.size = config.input_size.0;
        o.roam_fraction = a.roam_fraction;
        let m = embodied_diffusion_scenes::dataset::write_dataset(&dir, &o, &|_| {})?;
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
        (None, None) => {
            return Err(CliError::Input(
                "pass --data DIR or --generate COUNT".into(),
            ))
        }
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
    let data = TrainData::load(&data_dir, config.input_size)?;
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
                .map_err(|e| CliError::file(init.display(), e))?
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
            .map_err(|e| CliError::file(a.out.join("checkpoint.json").display(), e))?;
        let v: serde_json::Value =
            serde_json::from_str(&info).map_err(|e| CliError::file("checkpoint.json", e))?;
        config = NetworkConfig::from_json(&v["config"])
            .map_err(|e| CliError::file("checkpoint.json", e))?;
    }
    if let (0, Some(c)) = (a.steps, init_config) {
        // Evaluating existing weights: their own config (prediction type, state statistics).
        config = c;
    }
    std::fs::create_dir_all(&a.out).map_err(|e| CliError::file(a.out.display(), e))?;
    let model = match &a.backbone {
        Some(path) if !a.resume => {
            let backbone = embodied_diffusion::model::dinov2::Dinov2::load_checkpoint(path)
                .map_err(|e| CliError::file(format!("--backbone {}", path.display()), e))?;
            eprintln!(
                "backbone: DINOv2 from {} (hidden {}, {} layers, trained grid {} -> {})",
                path.display(),
                backbone.config.hidden_size,
                backbone.config.num_hidden_layers,
                backbone.config.trained_grid(),
                config.input_size.0 / backbone.config.patch_size
            );
            embodied_diffusion_train::Model::with_pretrained_backbone(config, &backbone, a.seed)
                .map_err(|e| CliError::file(format!("--backbone {}", path.display()), e))?
        }
        _ => embodied_diffusion_train::Model::new(config, a.seed)
            .map_err(|e| CliError::Train(embodied_diffusion_train::Error(e.to_string())))?,
    };
    if let Some(init) = &a.init {
        let bytes = std::fs::read(init).map_err(|e| CliError::file(init.display(), e))?;
        let n = model
            .load_tensors(&bytes, "")
            .map_err(|e| CliError::file(init.display(), e))?;
        eprintln!("initialised {n} tensors from {}", init.display());
    }
    let first = if a.resume {
        load_checkpoint(&model, &a.out)?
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
    let bar = crate::progress::Progress::new(
        a.steps as u64,
        "steps",
        "{bar:30} {pos}/{len} steps {msg} [{elapsed_precise}, ETA {eta}]",
    );
    bar.set_position(first as u64);
    let started = std::time::Instant::now();
    // --steps 0: no training, only the export and the held-out evaluation (with --init, of
    // those weights; without, of a freshly initialised network: the start for another
    // trainer, such as train/torch/train.py).
    let history = if a.steps == 0 {
        Vec::new()
    } else {
        embodied_diffusion_train::trainer::train(&model, &data, &o, first, &a.out, &mut |r| {
            bar.set_position(r.step as u64 + 1);
            bar.set_message(format!(
                "loss {:.4} (noise {:.4}, trav {:.3}, distil {:.4}, path {:.3})",
                r.total, r.noise, r.trav, r.distil, r.path
            ));
        })?
    };
    bar.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    let weights = a.out.join("weights.safetensors");
    std::fs::write(
        &weights,
        model
            .to_weights_bytes()
            .map_err(|e| CliError::Train(embodied_diffusion_train::Error(e.to_string())))?,
    )
    .map_err(|e| CliError::file(weights.display(), e))?;
    let all = embodied_diffusion_train::trainer::read_losses(&a.out.join("losses.csv"));
    embodied_diffusion_train::plot::loss_curves(&all, 800, 400)
        .save(a.out.join("losses.png"))
        .map_err(|e| CliError::file("losses.png", e))?;
    let (metrics, paths) = match &eval_dir {
        Some(dir) => {
            let held_out = TrainData::load(dir, model.config.input_size)?;
            let t =
                embodied_diffusion_train::evaluate::traversability_metrics(&model, &held_out, 16)?;
            let p = if a.eval_paths > 0 {
                Some(embodied_diffusion_train::evaluate::path_metrics(
                    &model,
                    &held_out,
                    a.eval_paths,
                    4,
                    20,
                    o.workers,
                )?)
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
    .map_err(|e| CliError::file("metrics.json", e))?;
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
                "held-out {e} paths: heat on traversable {:.3}, reach the goal {:.3} (supervision traces {:.3}), through a gate opening {}, through the low passage {} ({} candidates of {} frames)",
                v.mass_on_traversable, v.reaches_goal, v.supervision_reaches_goal, v.through_gate_opening.map_or("n/a".into(), |f| format!("{f:.3} of {}", v.gate_candidates)), v.through_passage.map_or("n/a".into(), |f| format!("{f:.3} of {}", v.passage_candidates)), v.candidates, v.frames
            );
        }
    }
    Ok(())
}
