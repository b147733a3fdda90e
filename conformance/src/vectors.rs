//! Runs the PyTorch conformance vectors (format: `shared/reference/README.md`) through the
//! engine's GPU path and compares every output.

use std::path::Path;
use std::sync::Arc;

use embodied_diffusion::gpu::{GpuContext, Graph};
use embodied_diffusion::model::dinov2::{Dinov2, Dinov2Config};
use embodied_diffusion::model::unet::{UNet, UNetConfig};
use embodied_diffusion::ops::{coefficient_table, Backend, Noise, STEP_COEFFICIENT_FLOATS};
use embodied_diffusion::sampler::{cosine_alphas_cumprod, step_coefficients, SamplerKind, SchedulerConfig};
use embodied_diffusion::weights::TensorStore;
use embodied_diffusion::{Error, Result};

use crate::compare;

/// Relative L2 under which a module output passes.
pub const MODULE_TOLERANCE: f64 = 1e-4;
/// Relative L2 under which a scheduler trajectory passes.
pub const SCHEDULER_TOLERANCE: f64 = 1e-5;

/// One compared output.
#[derive(Debug, Clone)]
pub struct OutputCheck {
    pub name: String,
    pub rel_l2: f64,
    pub max_abs: f64,
    pub tolerance: f64,
    pub non_finite: usize,
}

impl OutputCheck {
    pub fn passed(&self) -> bool {
        self.non_finite == 0 && self.rel_l2 < self.tolerance
    }

    fn new(name: &str, got: &[f32], want: &[f32], tolerance: f64) -> Result<Self> {
        if got.len() != want.len() {
            return Err(Error::Shape { what: format!("output `{name}`"), expected: format!("{} values", want.len()), got: format!("{} values", got.len()) });
        }
        let c = compare(got, want);
        Ok(OutputCheck { name: name.to_string(), rel_l2: c.rel_l2, max_abs: c.max_abs, tolerance, non_finite: c.non_finite })
    }
}

/// The checks of one vector file.
#[derive(Debug, Clone)]
pub struct FileReport {
    pub file: String,
    pub module: String,
    pub checks: Vec<OutputCheck>,
}

fn metadata<'a>(store: &'a TensorStore, key: &str) -> Result<&'a str> {
    store.metadata.get(key).map(|s| s.as_str()).ok_or_else(|| Error::Format { file: store.file().into(), detail: format!("no `{key}` metadata") })
}

fn config(store: &TensorStore) -> Result<serde_json::Value> {
    serde_json::from_str(metadata(store, "config")?).map_err(|e| Error::Format { file: store.file().into(), detail: format!("metadata `config` is not JSON: {e}") })
}

/// Runs one vector file on the GPU.
pub fn run_file(ctx: &Arc<GpuContext>, path: &Path) -> Result<FileReport> {
    let mut store = TensorStore::load(path)?;
    let module = metadata(&store, "module")?.to_string();
    let checks = match module.as_str() {
        "dinov2" => run_dinov2(ctx, &mut store)?,
        "unet2d_condition" => run_unet(ctx, &mut store)?,
        "ddpm_scheduler" => run_scheduler(ctx, &mut store, SamplerKind::Ddpm)?,
        "ddim_scheduler" => run_scheduler(ctx, &mut store, SamplerKind::Ddim { eta: 0.0 })?,
        other => return Err(Error::Unsupported { option: "vector module".into(), value: other.into() }),
    };
    Ok(FileReport { file: path.display().to_string(), module, checks })
}

fn run_dinov2(ctx: &Arc<GpuContext>, store: &mut TensorStore) -> Result<Vec<OutputCheck>> {
    let config = Dinov2Config::from_json(&config(store)?)?;
    let mut weights = store.split_prefix("weights.");
    let model = Dinov2::from_store(config, &mut weights)?;
    let pixels = store.take_any("inputs.pixel_values")?;
    let lhs = store.take_any("outputs.last_hidden_state")?;
    let pooler = store.take_any("outputs.pooler_output")?;

    let mut g = Graph::new(ctx);
    let x = g.input("pixel_values", &pixels.shape);
    let out = model.forward(&mut g, &x)?;
    g.output(out.last_hidden_state)?;
    let mut plan = g.build()?;
    plan.write(x, &pixels.data)?;
    plan.poison();
    let got = plan.run()?.remove(0);

    let (b, t, d) = (lhs.shape[0], lhs.shape[1], lhs.shape[2]);
    let got_pooler: Vec<f32> = (0..b).flat_map(|i| got[i * t * d..i * t * d + d].to_vec()).collect();
    Ok(vec![
        OutputCheck::new("last_hidden_state", &got, &lhs.data, MODULE_TOLERANCE)?,
        OutputCheck::new("pooler_output", &got_pooler, &pooler.data, MODULE_TOLERANCE)?,
    ])
}

fn run_unet(ctx: &Arc<GpuContext>, store: &mut TensorStore) -> Result<Vec<OutputCheck>> {
    let config = UNetConfig::from_json(&config(store)?)?;
    let mut weights = store.split_prefix("weights.");
    let model = UNet::from_store(config, &mut weights)?;
    let sample = store.take_any("inputs.sample")?;
    let timestep = store.take_any("inputs.timestep")?;
    let context = store.take_any("inputs.encoder_hidden_states")?;
    let want = store.take_any("outputs.sample")?;
    let features = model.timestep_features(&timestep.data);

    let mut g = Graph::new(ctx);
    let x = g.input("sample", &sample.shape);
    let t = g.input("timestep_features", &[timestep.data.len(), features.len() / timestep.data.len().max(1)]);
    let c = g.input("encoder_hidden_states", &context.shape);
    let y = model.forward(&mut g, &x, &t, &c)?;
    g.output(y)?;
    let mut plan = g.build()?;
    plan.write(x, &sample.data)?;
    plan.write(t, &features)?;
    plan.write(c, &context.data)?;
    plan.poison();
    let got = plan.run()?.remove(0);
    Ok(vec![OutputCheck::new("sample", &got, &want.data, MODULE_TOLERANCE)?])
}

fn run_scheduler(ctx: &Arc<GpuContext>, store: &mut TensorStore, kind: SamplerKind) -> Result<Vec<OutputCheck>> {
    let cfg_json = config(store)?;
    let steps = cfg_json["num_inference_steps"].as_u64().ok_or_else(|| Error::Format { file: store.file().into(), detail: "config has no num_inference_steps".into() })? as usize;
    if let SamplerKind::Ddim { .. } = kind {
        if cfg_json.get("eta").and_then(|e| e.as_f64()).unwrap_or(0.0) != 0.0 {
            return Err(Error::Unsupported { option: "vector eta".into(), value: cfg_json["eta"].to_string() });
        }
    }
    let cfg = SchedulerConfig::from_json(&cfg_json, kind)?;
    let (timesteps, coefficients) = step_coefficients(&cfg, steps)?;
    let sample = store.take_any("inputs.sample")?;
    let model_outputs = store.take_any("inputs.model_outputs")?;
    let noises = store.take_any("inputs.noises")?;
    let (_, want_timesteps) = store.take_f64("outputs.timesteps")?;
    let (_, want_alphas) = store.take_f64("outputs.alphas_cumprod")?;
    let trajectory = store.take_any("outputs.trajectory")?;
    let n = sample.data.len();

    let mut g = Graph::new(ctx);
    let x0 = g.input("sample", &sample.shape);
    let m = g.input("model_outputs", &model_outputs.shape);
    let noise = g.input("noises", &noises.shape);
    let table = coefficient_table(&coefficients);
    let table = g.constant("step coefficients", &table, &[steps, STEP_COEFFICIENT_FLOATS])?;
    let mut x = x0;
    for i in 0..steps {
        x = g.scheduler_step(&x, &m, i * n, Noise::Buffer { tensor: &noise, offset: i * n }, &table, i)?;
        g.output(x)?;
    }
    let mut plan = g.build()?;
    plan.write(x0, &sample.data)?;
    plan.write(m, &model_outputs.data)?;
    plan.write(noise, &noises.data)?;
    plan.poison();
    let states = plan.run()?;
    let mut got = sample.data.clone();
    for s in states {
        got.extend(s);
    }
    let got_t: Vec<f32> = timesteps.iter().map(|&t| t as f32).collect();
    let want_t: Vec<f32> = want_timesteps.iter().map(|&t| t as f32).collect();
    let alphas: Vec<f32> = cosine_alphas_cumprod(cfg.num_train_timesteps).iter().map(|&a| a as f32).collect();
    let want_a: Vec<f32> = want_alphas.iter().map(|&a| a as f32).collect();
    Ok(vec![
        OutputCheck::new("timesteps", &got_t, &want_t, f64::MIN_POSITIVE)?,
        OutputCheck::new("alphas_cumprod", &alphas, &want_a, SCHEDULER_TOLERANCE)?,
        OutputCheck::new("trajectory", &got, &trajectory.data, SCHEDULER_TOLERANCE)?,
    ])
}
