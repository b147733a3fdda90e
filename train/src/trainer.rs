//! The training loop: batches from a scenes dataset, the method's losses, AdamW, checkpoints
//! and resume, loss curves. A step's batch (samples, paths, timesteps, noise) is a pure
//! function of (seed, step), so a run resumed from a checkpoint draws what the uninterrupted
//! run would have drawn.

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use embodied_diffusion::model::network::{NetworkConfig, StateNormalization as StateStats};
use embodied_diffusion::model::unet::timestep_embedding;
use embodied_diffusion::ops::preprocess_params;
use embodied_diffusion::sampler::cosine_alphas_cumprod;
use embodied_diffusion::FrameLayout;
use embodied_diffusion::{IMAGENET_MEAN, IMAGENET_STD};
use embodied_diffusion_scenes::embodiment::EMBODIMENTS;
use embodied_diffusion_scenes::{Dataset, Sample};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::losses::{bin_masks, cell_coordinates, losses, LossWeights};
use crate::model::Model;
use crate::Error;

/// What trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Backbone, student and UNet.
    Full,
    /// Full, but the backbone (loaded from a checkpoint, e.g. real DINOv2) stays frozen.
    FrozenBackbone,
    /// Embodiment adaptation: backbone and UNet frozen; adapter, FiLM heads, state encoder
    /// and decoder (the student) train.
    Adapt,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    pub steps: usize,
    pub batch: usize,
    pub learning_rate: f64,
    pub weight_decay: f64,
    pub seed: u64,
    pub mode: Mode,
    #[serde(skip)]
    pub losses: LossWeights,
    /// Sigma (cells) of the start and goal blobs of S_g, as at inference.
    pub blob_sigma: f32,
    pub checkpoint_every: usize,
    /// Data-parallel workers, each on its own share of the batch with one thread (candle's
    /// ops on these small tensors do not scale across threads: one thread per op ran faster
    /// than two here). The gradient is their size-weighted mean, so results do not depend on
    /// the count beyond float rounding. Set `RAYON_NUM_THREADS=1` before candle's first op
    /// (the CLI does) so that candle's gemm does not split work inside a worker.
    #[serde(default = "default_workers")]
    pub workers: usize,
    /// Relative sampling weight per embodiment name (e.g. uav 2, ugv 1: two thirds of each
    /// batch's draws are uav samples); empty draws samples uniformly from the whole set.
    #[serde(default)]
    pub embodiment_weights: BTreeMap<String, f64>,
}

fn default_workers() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            steps: 1000,
            batch: 16,
            learning_rate: 1e-3,
            weight_decay: 1e-4,
            seed: 0,
            mode: Mode::Full,
            losses: LossWeights::default(),
            blob_sigma: 2.0,
            checkpoint_every: 500,
            workers: default_workers(),
            embodiment_weights: BTreeMap::new(),
        }
    }
}

/// The training set in memory, preprocessed for the network's input size.
pub struct TrainData {
    pub pixels: Vec<Vec<f32>>,
    pub states: Vec<[f32; 6]>,
    pub embodiment: Vec<u8>,
    pub teacher: Vec<Vec<f32>>,
    pub traces: Vec<Vec<Vec<u8>>>,
    pub starts: Vec<Vec<[f32; 2]>>,
    pub goals: Vec<Vec<[f32; 2]>>,
    /// The generated scene of each sample (None for real frames), for evaluation.
    pub scenes: Vec<Option<embodied_diffusion_scenes::Scene>>,
    /// Side of the dataset's frames.
    pub frame_size: usize,
    pub map_size: usize,
}

impl TrainData {
    /// Reads every sample of a dataset, resizing frames to `input_size` with the engine's
    /// own preprocessing (bilinear, ImageNet normalisation).
    pub fn load(dir: &Path, input_size: (usize, usize)) -> Result<Self, Error> {
        let mut ds = Dataset::open(dir).map_err(|e| Error(e.to_string()))?;
        let m = ds.manifest.clone();
        let p = preprocess_params(
            &FrameLayout::rgb8(m.width, m.height),
            input_size.0,
            input_size.1,
            IMAGENET_MEAN,
            IMAGENET_STD,
        )
        .map_err(|e| Error(e.to_string()))?;
        let mut d = TrainData {
            pixels: vec![],
            states: vec![],
            embodiment: vec![],
            teacher: vec![],
            traces: vec![],
            starts: vec![],
            goals: vec![],
            scenes: vec![],
            frame_size: m.width,
            map_size: m.map_size,
        };
        for i in 0..ds.len() {
            let s: Sample = ds.get(i).map_err(|e| Error(e.to_string()))?;
            let mut px = vec![0.0; 3 * input_size.0 * input_size.1];
            embodied_diffusion::cpu::resample::preprocess_frame(&p, &s.rgb, &mut px);
            d.pixels.push(px);
            d.states.push(s.state);
            d.embodiment.push(s.embodiment);
            d.teacher.push(s.teacher);
            d.traces.push(s.trajectories);
            d.starts.push(s.start);
            d.goals.push(s.goal);
            d.scenes.push(s.scene);
        }
        if d.pixels.is_empty() {
            return Err(Error(format!("{}: the dataset is empty", dir.display())));
        }
        Ok(d)
    }

    pub fn len(&self) -> usize {
        self.pixels.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pixels.is_empty()
    }

    /// Per-embodiment state mean and std (std floored at 0.05 so that a nearly constant
    /// component, such as a ground robot's camera height, does not blow up small deviations).
    pub fn state_stats(&self) -> BTreeMap<String, StateStats> {
        let mut out = BTreeMap::new();
        for (k, name) in EMBODIMENTS.iter().enumerate() {
            let rows: Vec<&[f32; 6]> = self
                .states
                .iter()
                .zip(&self.embodiment)
                .filter(|(_, &e)| e as usize == k)
                .map(|(s, _)| s)
                .collect();
            if rows.is_empty() {
                continue;
            }
            let n = rows.len() as f64;
            let mut mean = [0.0f32; 6];
            let mut std = [0.0f32; 6];
            for c in 0..6 {
                let m = rows.iter().map(|r| r[c] as f64).sum::<f64>() / n;
                let v = rows.iter().map(|r| (r[c] as f64 - m).powi(2)).sum::<f64>() / n;
                mean[c] = m as f32;
                std[c] = (v.sqrt() as f32).max(0.05);
            }
            out.insert(
                name.to_string(),
                StateStats {
                    state_mean: mean,
                    state_std: std,
                },
            );
        }
        out
    }
}

/// One step's losses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepReport {
    pub step: usize,
    pub total: f32,
    pub noise: f32,
    pub trav: f32,
    pub distil: f32,
    pub path: f32,
}

/// A batch, as tensors.
pub struct Batch {
    pub pixels: Tensor,
    pub state: Tensor,
    pub teacher: Tensor,
    pub x0: Tensor,
    pub eps: Tensor,
    pub cond: Tensor,
    pub timestep_features: Tensor,
    pub sqrt_ab: Tensor,
    pub sqrt_1mab: Tensor,
    pub starts: Vec<[f32; 2]>,
    pub goals: Vec<[f32; 2]>,
}

/// The start-goal map S_g [map * map]: the engine's own `start_goal_map` (max of Gaussian
/// blobs at start and goal).
pub fn start_goal_map(start: [f32; 2], goal: [f32; 2], map: usize, sigma: f32) -> Vec<f32> {
    let p = embodied_diffusion::pipeline::goal_params(map);
    let request = embodied_diffusion::ops::GoalRequest::new(start, sigma).to_floats();
    let mut cond = vec![0.0; 2 * map * map];
    embodied_diffusion::cpu::planning::start_goal_map(
        &p,
        &vec![0.0; map * map],
        &request,
        &goal,
        &mut cond,
    );
    cond.truncate(map * map);
    cond
}

/// One sample of a batch as drawn: which sample, which of its paths, the timestep and the
/// noise.
#[derive(Debug, Clone, PartialEq)]
pub struct Draw {
    pub index: usize,
    pub path: usize,
    pub timestep: usize,
    /// N(0, 1) noise, map_size^2.
    pub eps: Vec<f32>,
}

/// The draws of step `step`'s batch, a pure function of (seed, step): with embodiment
/// weights an embodiment is drawn by its weight, then one of its samples uniformly; without,
/// a sample uniformly; then the path, the noise and the timestep.
pub fn draw_batch(
    data: &TrainData,
    o: &TrainOptions,
    step: usize,
    num_timesteps: usize,
) -> Result<Vec<Draw>, Error> {
    let mut rng = ChaCha8Rng::seed_from_u64(o.seed);
    rng.set_stream(step as u64 + 1);
    let map = data.map_size;
    // Per embodiment, its samples and its share of the draws (when weights are given).
    let pools: Vec<(Vec<usize>, f64)> = if o.embodiment_weights.is_empty() {
        Vec::new()
    } else {
        EMBODIMENTS
            .iter()
            .enumerate()
            .map(|(k, name)| {
                let idx: Vec<usize> = (0..data.len())
                    .filter(|&i| data.embodiment[i] as usize == k)
                    .collect();
                let w = if idx.is_empty() {
                    0.0
                } else {
                    o.embodiment_weights
                        .get(*name)
                        .copied()
                        .unwrap_or(0.0)
                        .max(0.0)
                };
                (idx, w)
            })
            .collect()
    };
    let total_weight: f64 = pools.iter().map(|p| p.1).sum();
    if !pools.is_empty() && (total_weight.is_nan() || total_weight <= 0.0) {
        return Err(Error(format!(
            "embodiment weights {:?} give no embodiment of the data a positive weight",
            o.embodiment_weights
        )));
    }
    let mut draws = Vec::with_capacity(o.batch);
    for _ in 0..o.batch {
        let index = if pools.is_empty() {
            rng.random_range(0..data.len())
        } else {
            let mut u = rng.random::<f64>() * total_weight;
            let pool = pools
                .iter()
                .find(|p| {
                    u -= p.1;
                    u < 0.0 && p.1 > 0.0
                })
                .or_else(|| pools.iter().rev().find(|p| p.1 > 0.0))
                .expect("a positive weight");
            pool.0[rng.random_range(0..pool.0.len())]
        };
        let path = rng.random_range(0..data.traces[index].len());
        let eps = (0..map * map)
            .map(|_| {
                let v: f32 = StandardNormal.sample(&mut rng);
                v
            })
            .collect();
        let timestep = rng.random_range(0..num_timesteps);
        draws.push(Draw {
            index,
            path,
            timestep,
            eps,
        });
    }
    Ok(draws)
}

/// The tensors of a batch of `draws`: frames, normalised states, teacher maps, x0 from the
/// traces, S_g, timestep features and noise scales.
pub fn assemble_batch(
    data: &TrainData,
    config: &NetworkConfig,
    draws: &[Draw],
    blob_sigma: f32,
    alphas_cumprod: &[f64],
    device: &Device,
) -> Result<Batch, Error> {
    let map = data.map_size;
    let (h, w) = config.input_size;
    let c0 = config.unet.block_out_channels[0];
    let b = draws.len();
    let mut pixels = Vec::with_capacity(b * 3 * h * w);
    let (mut state, mut teacher, mut x0, mut eps, mut cond, mut tfeat) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    let (mut sab, mut s1mab, mut starts, mut goals) = (vec![], vec![], vec![], vec![]);
    for d in draws {
        let (i, k, t) = (d.index, d.path, d.timestep);
        let e = EMBODIMENTS[data.embodiment[i] as usize];
        let stats = config.embodiments.get(e).ok_or_else(|| {
            Error(format!(
                "the network has no state statistics for embodiment `{e}` of the data"
            ))
        })?;
        pixels.extend_from_slice(&data.pixels[i]);
        state
            .extend((0..6).map(|c| (data.states[i][c] - stats.state_mean[c]) / stats.state_std[c]));
        teacher.extend_from_slice(&data.teacher[i]);
        x0.extend(data.traces[i][k].iter().map(|&v| 2.0 * v as f32 - 1.0));
        eps.extend_from_slice(&d.eps);
        cond.extend(start_goal_map(
            data.starts[i][k],
            data.goals[i][k],
            map,
            blob_sigma,
        ));
        tfeat.extend(timestep_embedding(
            &[t as f32],
            c0,
            config.unet.flip_sin_to_cos,
            config.unet.freq_shift,
        ));
        sab.push(alphas_cumprod[t].sqrt() as f32);
        s1mab.push((1.0 - alphas_cumprod[t]).sqrt() as f32);
        starts.push(data.starts[i][k]);
        goals.push(data.goals[i][k]);
    }
    let t = |v: Vec<f32>, shape: &[usize]| Tensor::from_vec(v, shape, device).map_err(Error::from);
    Ok(Batch {
        pixels: t(pixels, &[b, 3, h, w])?,
        state: t(state, &[b, 6])?,
        teacher: t(teacher, &[b, 1, map, map])?,
        x0: t(x0, &[b, 1, map, map])?,
        eps: t(eps, &[b, 1, map, map])?,
        cond: t(cond, &[b, 1, map, map])?,
        timestep_features: t(tfeat, &[b, c0])?,
        sqrt_ab: t(sab, &[b, 1, 1, 1])?,
        sqrt_1mab: t(s1mab, &[b, 1, 1, 1])?,
        starts,
        goals,
    })
}

/// Step `step`'s batch: [`draw_batch`], then [`assemble_batch`].
pub fn make_batch(
    data: &TrainData,
    config: &NetworkConfig,
    o: &TrainOptions,
    step: usize,
    alphas_cumprod: &[f64],
    device: &Device,
) -> Result<Batch, Error> {
    let draws = draw_batch(data, o, step, alphas_cumprod.len())?;
    assemble_batch(data, config, &draws, o.blob_sigma, alphas_cumprod, device)
}

impl Batch {
    pub fn len(&self) -> usize {
        self.starts.len()
    }

    pub fn is_empty(&self) -> bool {
        self.starts.is_empty()
    }

    /// Samples `start .. start + len` of the batch.
    pub fn slice(&self, start: usize, len: usize) -> Result<Batch, Error> {
        let n = |t: &Tensor| t.narrow(0, start, len).map_err(Error::from);
        Ok(Batch {
            pixels: n(&self.pixels)?,
            state: n(&self.state)?,
            teacher: n(&self.teacher)?,
            x0: n(&self.x0)?,
            eps: n(&self.eps)?,
            cond: n(&self.cond)?,
            timestep_features: n(&self.timestep_features)?,
            sqrt_ab: n(&self.sqrt_ab)?,
            sqrt_1mab: n(&self.sqrt_1mab)?,
            starts: self.starts[start..start + len].to_vec(),
            goals: self.goals[start..start + len].to_vec(),
        })
    }
}

/// Losses and the gradient of one batch, split over `pools` (one worker each): the loss
/// components and gradients are the size-weighted means of the shares', i.e. those of the
/// whole batch (every loss is a mean over samples).
pub fn batch_gradients(
    model: &Model,
    batch: &Batch,
    w: &LossWeights,
    vars: &[Var],
    pools: &[rayon::ThreadPool],
) -> Result<(StepReport, candle_core::backprop::GradStore), Error> {
    let b = batch.len();
    let workers = pools.len().clamp(1, b.max(1));
    let shares: Vec<(usize, usize)> = (0..workers)
        .map(|i| (i * b / workers, (i + 1) * b / workers - i * b / workers))
        .collect();
    let results: Vec<Result<(crate::losses::Losses, candle_core::backprop::GradStore), Error>> =
        std::thread::scope(|scope| {
            let handles: Vec<_> = shares
                .iter()
                .zip(pools)
                .map(|(&(start, len), pool)| {
                    scope.spawn(move || {
                        pool.install(|| {
                            let part = batch.slice(start, len)?;
                            let l = batch_losses(model, &part, w)?;
                            let g = l.total.backward()?;
                            Ok((l, g))
                        })
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| Err(Error("a training worker panicked".into())))
                })
                .collect()
        });
    let mut report = StepReport {
        step: 0,
        total: 0.0,
        noise: 0.0,
        trav: 0.0,
        distil: 0.0,
        path: 0.0,
    };
    let mut parts = Vec::new();
    for (r, &(_, len)) in results.into_iter().zip(&shares) {
        let (l, g) = r?;
        let f = len as f32 / b as f32;
        report.total += f * l.total.to_scalar::<f32>()?;
        report.noise += f * l.noise;
        report.trav += f * l.trav;
        report.distil += f * l.distil;
        report.path += f * l.path;
        parts.push((f as f64, g));
    }
    // Weighted sum per variable, stored back into the first share's gradient store.
    let mut sums = Vec::with_capacity(vars.len());
    for v in vars {
        let mut sum: Option<Tensor> = None;
        for (f, g) in &parts {
            if let Some(t) = g.get(v.as_tensor()) {
                let t = (t * *f)?;
                sum = Some(match sum {
                    Some(s) => (s + t)?,
                    None => t,
                });
            }
        }
        sums.push(sum);
    }
    let mut combined = parts.into_iter().next().expect("at least one worker").1;
    for (v, sum) in vars.iter().zip(sums) {
        if let Some(s) = sum {
            combined.insert(v.as_tensor(), s);
        }
    }
    Ok((report, combined))
}

/// Forward pass and losses of one batch.
pub fn batch_losses(
    model: &Model,
    batch: &Batch,
    w: &LossWeights,
) -> Result<crate::losses::Losses, Error> {
    let map = model.config.student.map_size;
    let p = model.perceive(&batch.pixels, &batch.state)?;
    let x_t =
        (batch.x0.broadcast_mul(&batch.sqrt_ab)? + batch.eps.broadcast_mul(&batch.sqrt_1mab)?)?;
    // The UNet sees the student's own map, as at inference (no gradient into the student
    // from the denoiser through T; Z_film still carries the UNet's gradient).
    let input = Tensor::cat(&[&x_t, &batch.cond, &p.student.traversability.detach()], 1)?;
    let output = model
        .unet
        .forward(&input, &batch.timestep_features, &p.student.z_film)?;
    let masks = bin_masks(&batch.starts, &batch.goals, map, w.waypoints, &model.device)?;
    let coords = cell_coordinates(map, &model.device)?;
    Ok(losses(
        model.config.scheduler.prediction,
        &output,
        &batch.eps,
        &batch.x0,
        &x_t,
        &batch.sqrt_ab,
        &batch.sqrt_1mab,
        &p.student.traversability,
        &batch.teacher,
        &masks,
        &coords,
        w,
    )?)
}

/// The variables a mode trains.
pub fn trainable(model: &Model, mode: Mode) -> Vec<Var> {
    let data = model.varmap.data().lock().expect("varmap lock");
    let mut v: Vec<(String, Var)> = data
        .iter()
        .filter(|(name, _)| match mode {
            Mode::Full => true,
            Mode::FrozenBackbone => !name.starts_with("backbone."),
            Mode::Adapt => name.starts_with("student."),
        })
        .map(|(n, v)| (n.clone(), v.clone()))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v.into_iter().map(|(_, v)| v).collect()
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CheckpointInfo {
    pub step: usize,
    pub options: TrainOptions,
    pub config: serde_json::Value,
}

/// Trains `model` from step `first_step`; calls `report` after every step and writes a
/// checkpoint (`checkpoint.safetensors` + `checkpoint.json`) to `dir` every
/// `checkpoint_every` steps and at the end. Loss rows go to `dir/losses.csv`.
pub fn train(
    model: &Model,
    data: &TrainData,
    o: &TrainOptions,
    first_step: usize,
    dir: &Path,
    report: &mut dyn FnMut(&StepReport),
) -> Result<Vec<StepReport>, Error> {
    if o.batch == 0 || o.steps == 0 {
        return Err(Error(format!(
            "batch {} and steps {} must be at least 1",
            o.batch, o.steps
        )));
    }
    std::fs::create_dir_all(dir).map_err(|e| Error(format!("{}: {e}", dir.display())))?;
    let alphas = cosine_alphas_cumprod(model.config.scheduler.num_train_timesteps);
    let vars = trainable(model, o.mode);
    model
        .backbone_frozen
        .store(o.mode != Mode::Full, std::sync::atomic::Ordering::Relaxed);
    let pools: Vec<rayon::ThreadPool> = (0..o.workers.max(1))
        .map(|_| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .map_err(|e| Error(format!("training worker pool: {e}")))
        })
        .collect::<Result<_, _>>()?;
    let mut opt = AdamW::new(
        vars.clone(),
        ParamsAdamW {
            lr: o.learning_rate,
            weight_decay: o.weight_decay,
            ..Default::default()
        },
    )?;
    let csv_path = dir.join("losses.csv");
    let mut csv = if first_step == 0 {
        String::from("step,total,noise,trav,distil,path\n")
    } else {
        std::fs::read_to_string(&csv_path).unwrap_or_default()
    };
    let mut history = Vec::new();
    for step in first_step..o.steps {
        // Cosine decay to 10% of the learning rate, after 2% warm-up.
        let warm = (o.steps / 50).max(1);
        let lr = if step < warm {
            o.learning_rate * (step + 1) as f64 / warm as f64
        } else {
            let f = (step - warm) as f64 / (o.steps - warm).max(1) as f64;
            o.learning_rate * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * f).cos()))
        };
        opt.set_learning_rate(lr);
        let batch = make_batch(data, &model.config, o, step, &alphas, &model.device)?;
        let (mut r, grads) = batch_gradients(model, &batch, &o.losses, &vars, &pools)?;
        r.step = step;
        if !r.total.is_finite() {
            return Err(Error(format!(
                "step {step}: the loss is {}; lower the learning rate",
                r.total
            )));
        }
        opt.step(&grads)?;
        csv.push_str(&format!(
            "{},{},{},{},{},{}\n",
            r.step, r.total, r.noise, r.trav, r.distil, r.path
        ));
        report(&r);
        history.push(r);
        if (step + 1) % o.checkpoint_every == 0 || step + 1 == o.steps {
            save_checkpoint(model, o, step + 1, dir)?;
            std::fs::write(&csv_path, &csv)
                .map_err(|e| Error(format!("{}: {e}", csv_path.display())))?;
        }
    }
    Ok(history)
}

/// The rows of a `losses.csv` that `train` wrote (empty when there is none).
pub fn read_losses(path: &Path) -> Vec<StepReport> {
    let csv = std::fs::read_to_string(path).unwrap_or_default();
    csv.lines()
        .skip(1)
        .filter_map(|l| {
            let v: Vec<f32> = l.split(',').filter_map(|x| x.parse().ok()).collect();
            (v.len() == 6).then(|| StepReport {
                step: v[0] as usize,
                total: v[1],
                noise: v[2],
                trav: v[3],
                distil: v[4],
                path: v[5],
            })
        })
        .collect()
}

pub fn save_checkpoint(
    model: &Model,
    o: &TrainOptions,
    step: usize,
    dir: &Path,
) -> Result<(), Error> {
    let bytes = model.to_weights_bytes()?;
    let path = dir.join("checkpoint.safetensors");
    std::fs::write(&path, bytes).map_err(|e| Error(format!("{}: {e}", path.display())))?;
    let info = CheckpointInfo {
        step,
        options: o.clone(),
        config: model.config.to_json(),
    };
    let path = dir.join("checkpoint.json");
    std::fs::write(
        &path,
        serde_json::to_string_pretty(&info).expect("serialises"),
    )
    .map_err(|e| Error(format!("{}: {e}", path.display())))
}

/// Restores a checkpoint into `model`; returns the step to continue from. The optimizer's
/// moments restart (AdamW state is not saved): resumed runs match uninterrupted ones in
/// their data but not bit for bit in their weights.
pub fn load_checkpoint(model: &Model, dir: &Path) -> Result<usize, Error> {
    let info: CheckpointInfo = serde_json::from_str(
        &std::fs::read_to_string(dir.join("checkpoint.json"))
            .map_err(|e| Error(format!("{}: {e}", dir.join("checkpoint.json").display())))?,
    )
    .map_err(|e| Error(format!("checkpoint.json: {e}")))?;
    let bytes = std::fs::read(dir.join("checkpoint.safetensors"))
        .map_err(|e| Error(format!("checkpoint.safetensors: {e}")))?;
    model.load_tensors(&bytes, "")?;
    Ok(info.step)
}

#[cfg(test)]
mod tests {
    use super::*;
    use embodied_diffusion::model::network::Preset;

    /// `n` samples alternating ugv, uav, with blank frames and one flat trace each.
    fn synthetic(n: usize, config: &NetworkConfig) -> TrainData {
        let (h, w) = config.input_size;
        let map = config.student.map_size;
        TrainData {
            pixels: vec![vec![0.0; 3 * h * w]; n],
            states: vec![[0.0, 0.0, 0.3, 0.0, 0.0, 0.0]; n],
            embodiment: (0..n).map(|i| (i % 2) as u8).collect(),
            teacher: vec![vec![1.0; map * map]; n],
            traces: vec![vec![vec![0; map * map]]; n],
            starts: vec![vec![[31.5, 63.0]]; n],
            goals: vec![vec![[31.5, 20.0]]; n],
            scenes: vec![None; n],
            frame_size: w,
            map_size: map,
        }
    }

    /// Every tensor trains: each gets a gradient, and a non-zero one (but the attention key
    /// biases, whose gradient is zero in exact arithmetic). An op without a backward pass
    /// (candle-nn's fused LayerNorm and `softmax_last_dim`) silently cuts everything
    /// before it off.
    #[test]
    fn every_tensor_of_the_network_gets_a_gradient() {
        let mut config = NetworkConfig::preset(Preset::Tiny);
        let mut data = synthetic(4, &config);
        for (i, px) in data.pixels.iter_mut().enumerate() {
            px.iter_mut()
                .enumerate()
                .for_each(|(j, v)| *v = ((i * 31 + j * 7) % 13) as f32 / 6.0 - 1.0);
        }
        data.traces = vec![vec![(0..64 * 64).map(|c| (c % 64 == 31) as u8).collect()]; 4];
        for (i, s) in data.states.iter_mut().enumerate() {
            *s = [i as f32, 0.1 * i as f32, 0.3, 0.0, 0.1, 0.2 * i as f32];
        }
        config.embodiments = data.state_stats();
        let model = Model::new(config, 0).unwrap();
        let o = TrainOptions {
            batch: 4,
            ..Default::default()
        };
        let alphas = cosine_alphas_cumprod(1000);
        let batch = make_batch(&data, &model.config, &o, 0, &alphas, &Device::Cpu).unwrap();
        let vars = trainable(&model, Mode::Full);
        let pools = [rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()];
        let (_, grads) = batch_gradients(&model, &batch, &o.losses, &vars, &pools).unwrap();
        let mut none = Vec::new();
        for (name, t) in model.named_tensors() {
            let norm = grads.get(&t).map(|g| {
                g.sqr()
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap()
            });
            if !norm.is_some_and(|n| n > 0.0 || name.ends_with("k_proj.bias")) {
                none.push(name);
            }
        }
        assert!(
            none.is_empty(),
            "no gradient for {} tensors: {none:?}",
            none.len()
        );
    }

    #[test]
    fn embodiment_weights_set_each_embodiments_share_of_the_draws() {
        let config = NetworkConfig::preset(Preset::Tiny);
        let data = synthetic(10, &config);
        let alphas = cosine_alphas_cumprod(1000);
        let share_of_uav = |weights: &[(&str, f64)]| -> f64 {
            let o = TrainOptions {
                batch: 50,
                embodiment_weights: weights.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
                ..Default::default()
            };
            let mut count = 0;
            for step in 0..20 {
                let b = make_batch(&data, &config, &o, step, &alphas, &Device::Cpu).unwrap();
                // The state's z, normalised with the drawn sample's embodiment statistics, tells which one it was.
                let z: Vec<f32> = b
                    .state
                    .narrow(1, 2, 1)
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1()
                    .unwrap();
                let uav_z = (0.3 - config.embodiments["uav"].state_mean[2])
                    / config.embodiments["uav"].state_std[2];
                count += z.iter().filter(|v| (**v - uav_z).abs() < 1e-6).count();
            }
            count as f64 / 1000.0
        };
        assert_eq!(share_of_uav(&[("uav", 1.0), ("ugv", 0.0)]), 1.0);
        assert_eq!(share_of_uav(&[("uav", 0.0), ("ugv", 2.0)]), 0.0);
        let s = share_of_uav(&[("uav", 3.0), ("ugv", 2.0)]);
        assert!((0.55..0.65).contains(&s), "uav share {s} for 3 : 2");
        let uniform = share_of_uav(&[]);
        assert!(
            (0.44..0.56).contains(&uniform),
            "uniform draws: uav share {uniform}"
        );
        let o = TrainOptions {
            embodiment_weights: [("drone".to_string(), 1.0)].into(),
            ..Default::default()
        };
        assert!(
            make_batch(&data, &config, &o, 0, &alphas, &Device::Cpu).is_err(),
            "weights for no embodiment of the data are an error"
        );
    }
}
