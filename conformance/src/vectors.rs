//! Runs the PyTorch conformance vectors (format: `conformance/reference/README.md`) through one
//! of the engine's backends (GPU plan, native CPU plan, CPU reference) and compares every
//! output.

use std::path::Path;

use embodied_diffusion::cpu::{CpuBackend, CpuTensor};
use embodied_diffusion::gpu::{Graph, TensorId};
use embodied_diffusion::model::dinov2::{Dinov2, Dinov2Config};
use embodied_diffusion::model::unet::{UNet, UNetConfig};
use embodied_diffusion::native::{NativeGraph, NativeTensor};
use embodied_diffusion::ops::{coefficient_table, Backend, Noise, STEP_COEFFICIENT_FLOATS};
use embodied_diffusion::sampler::{
    cosine_alphas_cumprod, step_coefficients, SamplerKind, SchedulerConfig,
};
use embodied_diffusion::weights::{HostTensor, TensorStore};
use embodied_diffusion::{Error, Result, Runtime};

use crate::compare::compare;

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
            return Err(Error::Shape {
                what: format!("output `{name}`"),
                expected: format!("{} values", want.len()),
                got: format!("{} values", got.len()),
            });
        }
        let c = compare(got, want);
        Ok(OutputCheck {
            name: name.to_string(),
            rel_l2: c.rel_l2,
            max_abs: c.max_abs,
            tolerance,
            non_finite: c.non_finite,
        })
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
    store
        .metadata
        .get(key)
        .map(|s| s.as_str())
        .ok_or_else(|| Error::Format {
            file: store.file().into(),
            detail: format!("no `{key}` metadata"),
        })
}

fn config(store: &TensorStore) -> Result<serde_json::Value> {
    serde_json::from_str(metadata(store, "config")?).map_err(|e| Error::Format {
        file: store.file().into(),
        detail: format!("metadata `config` is not JSON: {e}"),
    })
}

/// A vector file, parsed and checked on the host: the module built from its `weights.*`
/// tensors, its inputs and the expected outputs. Everything a file can get wrong is found
/// here, before any GPU work (the fuzz target `vectors` calls this).
pub enum Vector {
    Dinov2 {
        model: Box<Dinov2>,
        pixels: HostTensor,
        last_hidden_state: HostTensor,
        pooler_output: HostTensor,
    },
    UNet {
        model: Box<UNet>,
        sample: HostTensor,
        timestep: HostTensor,
        context: HostTensor,
        want: HostTensor,
    },
    Scheduler {
        kind: SamplerKind,
        config: SchedulerConfig,
        steps: usize,
        sample: HostTensor,
        model_outputs: HostTensor,
        noises: HostTensor,
        timesteps: Vec<f64>,
        alphas_cumprod: Vec<f64>,
        trajectory: HostTensor,
    },
}

impl Vector {
    pub fn module(&self) -> &'static str {
        match self {
            Vector::Dinov2 { .. } => "dinov2",
            Vector::UNet { .. } => "unet2d_condition",
            Vector::Scheduler {
                kind: SamplerKind::Ddpm,
                ..
            } => "ddpm_scheduler",
            Vector::Scheduler { .. } => "ddim_scheduler",
        }
    }
}

/// Parses a vector file's bytes; `file` names it in errors.
pub fn parse(bytes: &[u8], file: &str) -> Result<Vector> {
    let mut store = TensorStore::from_bytes(bytes, file)?;
    let module = metadata(&store, "module")?.to_string();
    match module.as_str() {
        "dinov2" => {
            let config = Dinov2Config::from_json(&config(&store)?)?;
            let mut weights = store.split_prefix("weights.");
            let model = Dinov2::from_store(config, &mut weights)?;
            Ok(Vector::Dinov2 {
                model: Box::new(model),
                pixels: store.take_any("inputs.pixel_values")?,
                last_hidden_state: store.take_any("outputs.last_hidden_state")?,
                pooler_output: store.take_any("outputs.pooler_output")?,
            })
        }
        "unet2d_condition" => {
            let config = UNetConfig::from_json(&config(&store)?)?;
            let mut weights = store.split_prefix("weights.");
            let model = UNet::from_store(config, &mut weights)?;
            Ok(Vector::UNet {
                model: Box::new(model),
                sample: store.take_any("inputs.sample")?,
                timestep: store.take_any("inputs.timestep")?,
                context: store.take_any("inputs.encoder_hidden_states")?,
                want: store.take_any("outputs.sample")?,
            })
        }
        "ddpm_scheduler" | "ddim_scheduler" => {
            let kind = if module == "ddpm_scheduler" {
                SamplerKind::Ddpm
            } else {
                SamplerKind::Ddim { eta: 0.0 }
            };
            let cfg_json = config(&store)?;
            let steps = cfg_json["num_inference_steps"]
                .as_u64()
                .ok_or_else(|| Error::Format {
                    file: store.file().into(),
                    detail: "config has no num_inference_steps".into(),
                })? as usize;
            if let SamplerKind::Ddim { .. } = kind {
                if cfg_json.get("eta").and_then(|e| e.as_f64()).unwrap_or(0.0) != 0.0 {
                    return Err(Error::Unsupported {
                        option: "vector eta".into(),
                        value: cfg_json["eta"].to_string(),
                    });
                }
            }
            let config = SchedulerConfig::from_json(&cfg_json, kind)?;
            step_coefficients(&config, steps)?;
            Ok(Vector::Scheduler {
                kind,
                config,
                steps,
                sample: store.take_any("inputs.sample")?,
                model_outputs: store.take_any("inputs.model_outputs")?,
                noises: store.take_any("inputs.noises")?,
                timesteps: store.take_f64("outputs.timesteps")?.1,
                alphas_cumprod: store.take_f64("outputs.alphas_cumprod")?.1,
                trajectory: store.take_any("outputs.trajectory")?,
            })
        }
        other => Err(Error::Unsupported {
            option: "vector module".into(),
            value: other.into(),
        }),
    }
}

/// One backend's way to take inputs, run a recorded computation and read its outputs.
trait Harness {
    type B: Backend;
    fn be(&mut self) -> &mut Self::B;
    fn input(&mut self, label: &str, t: &HostTensor) -> Result<<Self::B as Backend>::Tensor>;
    /// Runs (plans: builds, writes the inputs, poisons the activations, runs) and reads back.
    async fn finish(self, outputs: &[<Self::B as Backend>::Tensor]) -> Result<Vec<Vec<f32>>>;
}

struct GpuHarness {
    g: Graph,
    writes: Vec<(TensorId, Vec<f32>)>,
}

impl Harness for GpuHarness {
    type B = Graph;
    fn be(&mut self) -> &mut Graph {
        &mut self.g
    }
    fn input(&mut self, label: &str, t: &HostTensor) -> Result<TensorId> {
        let id = self.g.input(label, &t.shape);
        self.writes.push((id, t.data.clone()));
        Ok(id)
    }
    async fn finish(mut self, outputs: &[TensorId]) -> Result<Vec<Vec<f32>>> {
        for o in outputs {
            self.g.output(*o)?;
        }
        let mut plan = self.g.build()?;
        for (id, data) in &self.writes {
            plan.write(*id, data)?;
        }
        plan.poison();
        plan.run_async().await
    }
}

struct NativeHarness {
    g: NativeGraph,
    writes: Vec<(NativeTensor, Vec<f32>)>,
}

impl Harness for NativeHarness {
    type B = NativeGraph;
    fn be(&mut self) -> &mut NativeGraph {
        &mut self.g
    }
    fn input(&mut self, label: &str, t: &HostTensor) -> Result<NativeTensor> {
        let id = self.g.input(label, &t.shape);
        self.writes.push((id.clone(), t.data.clone()));
        Ok(id)
    }
    async fn finish(mut self, outputs: &[NativeTensor]) -> Result<Vec<Vec<f32>>> {
        for o in outputs {
            self.g.output(o)?;
        }
        let mut plan = self.g.build()?;
        for (id, data) in &self.writes {
            plan.write(id, data)?;
        }
        plan.poison();
        plan.run();
        Ok(plan.outputs())
    }
}

struct ReferenceHarness(CpuBackend);

impl Harness for ReferenceHarness {
    type B = CpuBackend;
    fn be(&mut self) -> &mut CpuBackend {
        &mut self.0
    }
    fn input(&mut self, _label: &str, t: &HostTensor) -> Result<CpuTensor> {
        CpuTensor::new(t.data.clone(), &t.shape)
    }
    async fn finish(self, outputs: &[CpuTensor]) -> Result<Vec<Vec<f32>>> {
        Ok(outputs.iter().map(|t| t.data.to_vec()).collect())
    }
}

/// Runs one vector file on a target.
pub fn run_file(target: &Runtime, path: &Path) -> Result<FileReport> {
    let bytes = std::fs::read(path).map_err(|e| Error::Io {
        path: path.display().to_string(),
        detail: e.to_string(),
    })?;
    pollster::block_on(run_bytes(target, &bytes, &path.display().to_string()))
}

/// Runs one vector file's bytes on a target without blocking (`file` names it in the
/// report): the form a browser runs, where the GPU answers on the event loop.
pub async fn run_bytes(target: &Runtime, bytes: &[u8], file: &str) -> Result<FileReport> {
    let vector = parse(bytes, file)?;
    let module = vector.module().to_string();
    let checks = match target {
        Runtime::Gpu(ctx) => {
            run_vector(
                GpuHarness {
                    g: Graph::new(ctx),
                    writes: Vec::new(),
                },
                vector,
            )
            .await?
        }
        Runtime::Native(pool) => {
            run_vector(
                NativeHarness {
                    g: NativeGraph::new(pool),
                    writes: Vec::new(),
                },
                vector,
            )
            .await?
        }
        Runtime::Reference => run_vector(ReferenceHarness(CpuBackend), vector).await?,
    };
    Ok(FileReport {
        file: file.to_string(),
        module,
        checks,
    })
}

async fn run_vector<H: Harness>(h: H, vector: Vector) -> Result<Vec<OutputCheck>> {
    Ok(match vector {
        Vector::Dinov2 {
            model,
            pixels,
            last_hidden_state,
            pooler_output,
        } => run_dinov2(h, &model, &pixels, &last_hidden_state, &pooler_output).await?,
        Vector::UNet {
            model,
            sample,
            timestep,
            context,
            want,
        } => run_unet(h, &model, &sample, &timestep, &context, &want).await?,
        Vector::Scheduler {
            config,
            steps,
            sample,
            model_outputs,
            noises,
            timesteps,
            alphas_cumprod,
            trajectory,
            ..
        } => {
            run_scheduler(
                h,
                &config,
                steps,
                &sample,
                &model_outputs,
                &noises,
                &timesteps,
                &alphas_cumprod,
                &trajectory,
            )
            .await?
        }
    })
}

async fn run_dinov2<H: Harness>(
    mut h: H,
    model: &Dinov2,
    pixels: &HostTensor,
    lhs: &HostTensor,
    pooler: &HostTensor,
) -> Result<Vec<OutputCheck>> {
    let x = h.input("pixel_values", pixels)?;
    let out = model.forward(h.be(), &x)?;
    let got = h.finish(&[out.last_hidden_state]).await?.remove(0);

    let (b, t, d) = (lhs.shape[0], lhs.shape[1], lhs.shape[2]);
    let got_pooler: Vec<f32> = (0..b)
        .flat_map(|i| got[i * t * d..i * t * d + d].to_vec())
        .collect();
    Ok(vec![
        OutputCheck::new("last_hidden_state", &got, &lhs.data, MODULE_TOLERANCE)?,
        OutputCheck::new("pooler_output", &got_pooler, &pooler.data, MODULE_TOLERANCE)?,
    ])
}

async fn run_unet<H: Harness>(
    mut h: H,
    model: &UNet,
    sample: &HostTensor,
    timestep: &HostTensor,
    context: &HostTensor,
    want: &HostTensor,
) -> Result<Vec<OutputCheck>> {
    let features = model.timestep_features(&timestep.data);
    let x = h.input("sample", sample)?;
    let features = HostTensor {
        shape: vec![
            timestep.data.len(),
            features.len() / timestep.data.len().max(1),
        ],
        data: features,
    };
    let t = h.input("timestep_features", &features)?;
    let c = h.input("encoder_hidden_states", context)?;
    let y = model.forward(h.be(), &x, &t, &c)?;
    let got = h.finish(&[y]).await?.remove(0);
    Ok(vec![OutputCheck::new(
        "sample",
        &got,
        &want.data,
        MODULE_TOLERANCE,
    )?])
}

#[allow(clippy::too_many_arguments)]
async fn run_scheduler<H: Harness>(
    mut h: H,
    cfg: &SchedulerConfig,
    steps: usize,
    sample: &HostTensor,
    model_outputs: &HostTensor,
    noises: &HostTensor,
    want_timesteps: &[f64],
    want_alphas: &[f64],
    trajectory: &HostTensor,
) -> Result<Vec<OutputCheck>> {
    let (timesteps, coefficients) = step_coefficients(cfg, steps)?;
    let n = sample.data.len();

    let x0 = h.input("sample", sample)?;
    let m = h.input("model_outputs", model_outputs)?;
    let noise = h.input("noises", noises)?;
    let table = coefficient_table(&coefficients);
    let table = h.be().constant(
        "step coefficients",
        &table,
        &[steps, STEP_COEFFICIENT_FLOATS],
    )?;
    let mut x = x0;
    let mut states = Vec::new();
    for i in 0..steps {
        x = h.be().scheduler_step(
            &x,
            &m,
            i * n,
            Noise::Buffer {
                tensor: &noise,
                offset: i * n,
            },
            &table,
            i,
        )?;
        states.push(x.clone());
    }
    let states = h.finish(&states).await?;
    let mut got = sample.data.clone();
    for s in states {
        got.extend(s);
    }
    let got_t: Vec<f32> = timesteps.iter().map(|&t| t as f32).collect();
    let want_t: Vec<f32> = want_timesteps.iter().map(|&t| t as f32).collect();
    let alphas: Vec<f32> = cosine_alphas_cumprod(cfg.num_train_timesteps)
        .iter()
        .map(|&a| a as f32)
        .collect();
    let want_a: Vec<f32> = want_alphas.iter().map(|&a| a as f32).collect();
    Ok(vec![
        OutputCheck::new("timesteps", &got_t, &want_t, f64::MIN_POSITIVE)?,
        OutputCheck::new("alphas_cumprod", &alphas, &want_a, SCHEDULER_TOLERANCE)?,
        OutputCheck::new("trajectory", &got, &trajectory.data, SCHEDULER_TOLERANCE)?,
    ])
}
