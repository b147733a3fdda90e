//! The PyTorch trainer (train/torch) against the candle trainer, and run as its users run
//! it: one step's equivalence (train/torch/equivalence.py compares the batch, the loss
//! terms, the gradients and the weights after one AdamW step), a two-process gloo run
//! under torchrun whose weights file the engine loads and runs, an interrupted run resumed,
//! bad input named without a traceback, and the few-step distillation (train/torch/distill.py)
//! writing weights the engine runs at their step count with the teacher's map.
//!
//! Python with torch, transformers, diffusers and safetensors: `ED_TORCH_PYTHON`, else
//! `target/torch-venv/bin/python` (test.sh makes it).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use embodied_diffusion::model::network::Network;
use embodied_diffusion::sampler::{cosine_alphas_cumprod, PredictionType};
use embodied_diffusion_scenes::dataset::{write_dataset, DatasetOptions};
use embodied_diffusion_train::trainer::{
    assemble_batch, batch_gradients, draw_batch, trainable, Mode, TrainData, TrainOptions,
};
use embodied_diffusion_train::Model;
use safetensors::tensor::TensorView;
use safetensors::Dtype;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn python() -> PathBuf {
    let python = std::env::var_os("ED_TORCH_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace().join("target/torch-venv/bin/python"));
    assert!(
        python.exists(),
        "the PyTorch trainer's tests need Python with torch, transformers, diffusers and \
         safetensors at {} (or ED_TORCH_PYTHON): python3 -m venv target/torch-venv && \
         target/torch-venv/bin/pip install torch transformers diffusers safetensors numpy",
        python.display()
    );
    python
}

fn run(cmd: &mut Command) -> Output {
    let out = cmd.output().expect("runs");
    eprintln!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A small generated dataset at the tiny preset's input size, in two shards.
fn dataset(dir: &Path) -> PathBuf {
    let data = dir.join("data");
    if !data.join("manifest.json").exists() {
        let mut o = DatasetOptions::new(DatasetOptions::parse_embodiments("both").unwrap(), 8, 5);
        o.size = 112;
        o.shard_size = 5;
        write_dataset(&data, &o, &|_| {}).unwrap();
    }
    data
}

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ed-torch-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn shipped() -> PathBuf {
    workspace().join("weights/default.safetensors")
}

/// A 112x112 frame and a ugv pose for one inference on a trained file.
fn probe_input() -> (Vec<u8>, embodied_diffusion::RobotState<'static>) {
    let rgb = (0..112 * 112 * 3).map(|i| (i * 7 % 251) as u8).collect();
    let state = embodied_diffusion::RobotState {
        pose: [0.0, 0.0, 0.3, 0.0, 0.1, 0.0],
        embodiment: "ugv",
    };
    (rgb, state)
}

fn view<'a>(dtype: Dtype, shape: Vec<usize>, bytes: &'a [u8]) -> TensorView<'a> {
    TensorView::new(dtype, shape, bytes).unwrap()
}

/// One candle step on one batch, written for equivalence.py.
fn reference(dir: &Path, prediction: PredictionType, mode: Mode) -> PathBuf {
    let data_dir = dataset(dir);
    let mut config = Network::load(shipped()).unwrap().config;
    config.scheduler.prediction = prediction;
    let model = Model::new(config, 0).unwrap();
    model
        .load_tensors(&std::fs::read(shipped()).unwrap(), "")
        .unwrap();
    let init = dir.join("init.safetensors");
    std::fs::write(&init, model.to_weights_bytes().unwrap()).unwrap();
    let data = TrainData::load(&data_dir, model.config.input_size).unwrap();
    let o = TrainOptions {
        batch: 4,
        learning_rate: 1e-4,
        seed: 3,
        mode,
        workers: 1,
        ..Default::default()
    };
    let alphas = cosine_alphas_cumprod(model.config.scheduler.num_train_timesteps);
    let draws = draw_batch(&data, &o, 7, alphas.len()).unwrap();
    let batch = assemble_batch(
        &data,
        &model.config,
        &draws,
        o.blob_sigma,
        &alphas,
        &model.device,
    )
    .unwrap();
    model
        .backbone_frozen
        .store(mode != Mode::Full, std::sync::atomic::Ordering::Relaxed);
    let vars = trainable(&model, mode);
    let pools = [rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()];
    let (report, grads) = batch_gradients(&model, &batch, &o.losses, &vars, &pools).unwrap();
    let mut opt = AdamW::new(
        vars.clone(),
        ParamsAdamW {
            lr: o.learning_rate,
            weight_decay: o.weight_decay,
            ..Default::default()
        },
    )
    .unwrap();
    // The gradients by name, before the step changes the variables.
    let mut named_grads = Vec::new();
    for (name, t) in model.named_tensors() {
        if let Some(g) = grads.get(&t) {
            named_grads.push((format!("grad.{name}"), g.dims().to_vec(), values(g)));
        }
    }
    opt.step(&grads).unwrap();
    let after = dir.join("after.safetensors");
    std::fs::write(&after, model.to_weights_bytes().unwrap()).unwrap();

    let f32s = |v: &[f32]| bytemuck_bytes(v);
    let i64s = |v: Vec<i64>| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let b = draws.len();
    let map = model.config.student.map_size;
    let indices = i64s(draws.iter().map(|d| d.index as i64).collect());
    let paths = i64s(draws.iter().map(|d| d.path as i64).collect());
    let timesteps = i64s(draws.iter().map(|d| d.timestep as i64).collect());
    let eps: Vec<f32> = draws.iter().flat_map(|d| d.eps.iter().copied()).collect();
    let losses = [
        report.total,
        report.noise,
        report.trav,
        report.distil,
        report.path,
    ];
    let tensors: Vec<(String, Vec<usize>, Vec<f32>)> = [
        ("pixels", &batch.pixels),
        ("state", &batch.state),
        ("teacher", &batch.teacher),
        ("x0", &batch.x0),
        ("cond", &batch.cond),
        ("sqrt_ab", &batch.sqrt_ab),
        ("sqrt_1mab", &batch.sqrt_1mab),
    ]
    .into_iter()
    .map(|(n, t)| (n.to_string(), t.dims().to_vec(), values(t)))
    .chain(named_grads)
    .collect();
    let float_bytes: Vec<Vec<u8>> = tensors.iter().map(|t| f32s(&t.2)).collect();
    let eps_bytes = f32s(&eps);
    let loss_bytes = f32s(&losses);
    let mut views = vec![
        ("indices".to_string(), view(Dtype::I64, vec![b], &indices)),
        ("paths".to_string(), view(Dtype::I64, vec![b], &paths)),
        (
            "timesteps".to_string(),
            view(Dtype::I64, vec![b], &timesteps),
        ),
        (
            "eps".to_string(),
            view(Dtype::F32, vec![b, 1, map, map], &eps_bytes),
        ),
        ("losses".to_string(), view(Dtype::F32, vec![5], &loss_bytes)),
    ];
    for (t, bytes) in tensors.iter().zip(&float_bytes) {
        views.push((t.0.clone(), view(Dtype::F32, t.1.clone(), bytes)));
    }
    let meta = serde_json::json!({
        "init": init, "data": data_dir, "after": after,
        "mode": match mode { Mode::Full => "full", Mode::FrozenBackbone => "frozen-backbone", Mode::Adapt => "adapt" },
        "lr": o.learning_rate, "weight_decay": o.weight_decay,
        "loss_weights": [o.losses.trav, o.losses.distil, o.losses.path],
    });
    let path = dir.join("reference.safetensors");
    let bytes = safetensors::serialize(
        views,
        Some(std::collections::HashMap::from([(
            "reference".to_string(),
            meta.to_string(),
        )])),
    )
    .unwrap();
    std::fs::write(&path, bytes).unwrap();
    path
}

fn values(t: &candle_core::Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

fn bytemuck_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn equivalence(name: &str, prediction: PredictionType, mode: Mode) {
    let dir = temp(name);
    let reference = reference(&dir, prediction, mode);
    let out = run(Command::new(python())
        .arg(workspace().join("train/torch/equivalence.py"))
        .arg(&reference));
    assert!(
        out.status.success(),
        "the PyTorch trainer disagrees with the candle trainer ({name}): see the table above"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn one_step_matches_the_candle_trainer_with_x0_prediction() {
    equivalence("sample-full", PredictionType::Sample, Mode::Full);
}

#[test]
fn one_step_matches_the_candle_trainer_adapting_with_epsilon_prediction() {
    equivalence("epsilon-adapt", PredictionType::Epsilon, Mode::Adapt);
}

fn torch_train(dir: &Path, data: &Path, out: &Path, extra: &[&str]) -> Output {
    run(Command::new(python())
        .arg(workspace().join("train/torch/train.py"))
        .args(["--init".as_ref(), shipped().as_os_str()])
        .args(["--data".as_ref(), data.as_os_str()])
        .args(["--out".as_ref(), out.as_os_str()])
        .args(["--batch", "4", "--log-every", "1"])
        .args(extra)
        .current_dir(dir))
}

/// A run of 4 steps, and one stopped after 2 and resumed: the same weights, bit for bit
/// (the draws are a function of (seed, step); model, optimiser and step are checkpointed).
#[test]
fn a_resumed_run_ends_with_the_uninterrupted_runs_weights() {
    let dir = temp("resume");
    let data = dataset(&dir);
    let whole = torch_train(&dir, &data, &dir.join("whole"), &["--steps", "4"]);
    assert!(whole.status.success());
    let part = torch_train(
        &dir,
        &data,
        &dir.join("parts"),
        &["--steps", "4", "--stop-after", "2"],
    );
    assert!(part.status.success());
    assert!(
        !dir.join("parts/weights.safetensors").exists(),
        "an interrupted run exports nothing"
    );
    let rest = torch_train(
        &dir,
        &data,
        &dir.join("parts"),
        &["--steps", "4", "--resume"],
    );
    assert!(rest.status.success());
    let a = std::fs::read(dir.join("whole/weights.safetensors")).unwrap();
    let b = std::fs::read(dir.join("parts/weights.safetensors")).unwrap();
    let (a, b) = (
        Network::from_bytes(&a, "whole").unwrap(),
        Network::from_bytes(&b, "resumed").unwrap(),
    );
    assert_eq!(a.config, b.config);
    let losses = |run: &str| std::fs::read_to_string(dir.join(run).join("losses.csv")).unwrap();
    assert_eq!(
        losses("whole"),
        losses("parts"),
        "the loss rows of both runs"
    );
    let sa = safetensors::SafeTensors::deserialize(
        &std::fs::read(dir.join("whole/weights.safetensors")).unwrap(),
    )
    .unwrap()
    .tensors()
    .into_iter()
    .map(|(n, t)| (n, t.data().to_vec()))
    .collect::<std::collections::BTreeMap<_, _>>();
    let sb = safetensors::SafeTensors::deserialize(
        &std::fs::read(dir.join("parts/weights.safetensors")).unwrap(),
    )
    .unwrap()
    .tensors()
    .into_iter()
    .map(|(n, t)| (n, t.data().to_vec()))
    .collect::<std::collections::BTreeMap<_, _>>();
    assert_eq!(sa.len(), sb.len());
    for (name, bytes) in &sa {
        assert!(
            sb[name] == *bytes,
            "{name} differs between the whole and the resumed run"
        );
    }
    // A resume with other options is refused, naming them.
    let other = torch_train(
        &dir,
        &data,
        &dir.join("parts"),
        &["--steps", "4", "--resume", "--lr", "0.5"],
    );
    let err = String::from_utf8_lossy(&other.stderr);
    assert!(
        !other.status.success() && err.contains("lr") && !err.contains("Traceback"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `torchrun --nproc_per_node 2` on gloo: the first step's loss is the one-process run's
/// (each process a half of the global batch, DDP averaging the gradients), and the exported
/// file loads in the engine and runs.
#[test]
fn two_processes_on_gloo_train_weights_the_engine_runs() {
    use embodied_diffusion::{BackendChoice, Engine, EngineOptions, Frame, InferOptions};
    let dir = temp("ddp");
    let data = dataset(&dir);
    let one = torch_train(&dir, &data, &dir.join("one"), &["--steps", "2"]);
    assert!(one.status.success());
    let two = run(Command::new(python())
        .args([
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node",
            "2",
        ])
        .arg(workspace().join("train/torch/train.py"))
        .args(["--init".as_ref(), shipped().as_os_str()])
        .args(["--data".as_ref(), data.as_os_str()])
        .args(["--out".as_ref(), dir.join("two").as_os_str()])
        .args(["--batch", "4", "--steps", "2", "--log-every", "1"])
        .env("OMP_NUM_THREADS", "1")
        .current_dir(&dir));
    assert!(two.status.success(), "torchrun failed");
    assert!(String::from_utf8_lossy(&two.stdout).contains("2 process(es)"));
    let first_row = |run: &str| -> Vec<f64> {
        let csv = std::fs::read_to_string(dir.join(run).join("losses.csv")).unwrap();
        csv.lines()
            .nth(1)
            .unwrap()
            .split(',')
            .map(|v| v.parse().unwrap())
            .collect()
    };
    let (a, b) = (first_row("one"), first_row("two"));
    for (i, (x, y)) in a.iter().zip(&b).enumerate().skip(1) {
        assert!(
            (x - y).abs() <= 1e-5 * y.abs().max(1e-3),
            "loss column {i}: one process {x}, two {y}"
        );
    }
    let weights = dir.join("two/weights.safetensors");
    let mut engine = Engine::load(
        &weights,
        &EngineOptions {
            backend: BackendChoice::Cpu,
            ..Default::default()
        },
    )
    .expect("the engine loads the PyTorch trainer's weights");
    let (rgb, state) = probe_input();
    let o = InferOptions {
        candidates: 2,
        steps: 2,
        ..Default::default()
    };
    let p = engine
        .infer(&Frame::rgb8(112, 112, &rgb), &state, &o)
        .expect("an inference");
    assert!(p
        .traversability
        .iter()
        .all(|v| v.is_finite() && (0.0..=1.0).contains(v)));
    assert_eq!(p.heatmaps.len(), 2);
    assert!(p.heatmaps.iter().flatten().all(|v| v.is_finite()));
    // Trained: not the shipped weights any more.
    let shipped = Network::load(shipped()).unwrap();
    let trained = Network::load(&weights).unwrap();
    assert_eq!(
        shipped.config.embodiments, trained.config.embodiments,
        "state statistics kept from --init"
    );
    assert_ne!(
        std::fs::read(&weights).unwrap(),
        std::fs::read(self::shipped()).unwrap()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Bad input is an error naming the file and what to do, never a traceback.
#[test]
fn bad_input_names_the_file() {
    let dir = temp("bad");
    let data = dataset(&dir);
    let copy = |name: &str| -> PathBuf {
        let to = dir.join(name);
        std::fs::create_dir_all(&to).unwrap();
        for f in std::fs::read_dir(&data).unwrap() {
            let f = f.unwrap().path();
            std::fs::copy(&f, to.join(f.file_name().unwrap())).unwrap();
        }
        to
    };
    let no_shard = copy("no-shard");
    std::fs::remove_file(no_shard.join("shard-00001.safetensors")).unwrap();
    let other_format = copy("other-format");
    let m = std::fs::read_to_string(other_format.join("manifest.json")).unwrap();
    std::fs::write(
        other_format.join("manifest.json"),
        m.replacen("\"format_version\": 1", "\"format_version\": 7", 1),
    )
    .unwrap();
    let small_maps = dir.join("small-maps");
    let mut o = DatasetOptions::new(DatasetOptions::parse_embodiments("ugv").unwrap(), 2, 1);
    (o.size, o.map_size) = (112, 32);
    write_dataset(&small_maps, &o, &|_| {}).unwrap();
    for (data, wants) in [
        (no_shard, vec!["shard-00001.safetensors", "missing"]),
        (other_format, vec!["manifest.json", "format_version 7"]),
        (small_maps, vec!["manifest.json", "map size 32"]),
        (dir.join("nowhere"), vec!["nowhere", "not found"]),
    ] {
        let out = torch_train(&dir, &data, &dir.join("out"), &["--steps", "1"]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(!err.contains("Traceback"), "{err}");
        for w in wants {
            assert!(err.contains(w), "`{w}` not in: {err}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn distil(dir: &Path, data: &Path, teacher: &Path, out: &str, extra: &[&str]) -> Output {
    run(Command::new(python())
        .arg(workspace().join("train/torch/distill.py"))
        .args(["--teacher".as_ref(), teacher.as_os_str()])
        .args(["--data".as_ref(), data.as_os_str()])
        .args(["--out".as_ref(), dir.join(out).as_os_str()])
        .args([
            "--steps",
            "2",
            "--batch",
            "2",
            "--held-out",
            "2",
            "--log-every",
            "1",
        ])
        .args(extra)
        .current_dir(dir))
}

/// Two distillation steps from the shipped weights: only the UNet's tensors change (the
/// backbone and the student, so the map, are the teacher's bit for bit), the file says its
/// step count, and the engine loads it, defaults to that count and plans with it. The
/// script checks its DDIM step against diffusers' and its target against the step it
/// inverts before training (a wrong target fails this test).
#[test]
fn distillation_writes_few_step_weights_the_engine_runs() {
    use embodied_diffusion::{BackendChoice, Engine, EngineOptions, Frame, InferOptions};
    let dir = temp("distil");
    let data = dataset(&dir);
    let out = distil(
        &dir,
        &data,
        &shipped(),
        "fast",
        &["--student-steps", "4", "--teacher-steps", "20"],
    );
    assert!(out.status.success(), "distill.py failed");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("teacher at 4 steps"), "{stdout}");
    let weights = dir.join("fast/weights.safetensors");
    let (teacher, fast) = (
        std::fs::read(shipped()).unwrap(),
        std::fs::read(&weights).unwrap(),
    );
    let (teacher, fast) = (
        safetensors::SafeTensors::deserialize(&teacher).unwrap(),
        safetensors::SafeTensors::deserialize(&fast).unwrap(),
    );
    let mut changed = 0;
    for (name, t) in teacher.tensors() {
        let f = fast
            .tensor(&name)
            .unwrap_or_else(|_| panic!("{name} missing"));
        assert_eq!(t.shape(), f.shape(), "{name}");
        if name.starts_with("unet.") {
            changed += usize::from(t.data() != f.data());
        } else {
            assert_eq!(t.data(), f.data(), "{name}: only the UNet trains");
        }
    }
    assert!(changed > 10, "{changed} UNet tensors changed");
    let network = Network::load(&weights).unwrap();
    assert_eq!(network.config.distilled_steps, Some(4));
    assert_eq!(network.config.default_steps(), 4);
    assert_eq!(
        network.config.embodiments,
        Network::load(shipped()).unwrap().config.embodiments
    );
    let options = EngineOptions {
        backend: BackendChoice::Cpu,
        ..Default::default()
    };
    let (rgb, state) = probe_input();
    let o = InferOptions {
        candidates: 2,
        steps: network.config.default_steps(),
        ..Default::default()
    };
    let frame = Frame::rgb8(112, 112, &rgb);
    let p = Engine::load(&weights, &options)
        .unwrap()
        .infer(&frame, &state, &o)
        .unwrap();
    let q = Engine::load(shipped(), &options)
        .unwrap()
        .infer(&frame, &state, &o)
        .unwrap();
    assert_eq!(p.traversability, q.traversability, "the teacher's map");
    assert!(p.heatmaps.iter().flatten().all(|v| v.is_finite()));
    assert_ne!(p.heatmaps, q.heatmaps, "the distilled UNet's candidates");

    // Training its UNet again undoes the distillation: the PyTorch trainer drops the claim.
    let retrained = run(Command::new(python())
        .arg(workspace().join("train/torch/train.py"))
        .args(["--init".as_ref(), weights.as_os_str()])
        .args(["--data".as_ref(), data.as_os_str()])
        .args(["--out".as_ref(), dir.join("retrained").as_os_str()])
        .args(["--steps", "1", "--batch", "2"])
        .current_dir(&dir));
    assert!(retrained.status.success());
    let again = Network::load(dir.join("retrained/weights.safetensors")).unwrap();
    assert_eq!(again.config.distilled_steps, None);

    // Bad input: step counts that do not nest, a model distilled already.
    let odd = distil(&dir, &data, &shipped(), "odd", &["--student-steps", "3"]);
    assert_eq!(odd.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&odd.stderr).contains("not a multiple of --student-steps 3"));
    let again = distil(&dir, &data, &weights, "again", &[]);
    assert_eq!(again.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(
        stderr.contains("already distilled") && !stderr.contains("Traceback"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
