//! The whole network (DINOv2 backbone, student, UNet), its weights format and presets.
//!
//! Weights format: one safetensors file with tensors `backbone.*` (HF Dinov2 names, or the
//! alternatives `dinov2.rs` maps), `student.*` (`STUDENT.md`) and `unet.*` (diffusers names),
//! f32, f16 or bf16; metadata `embodied_diffusion` holds the JSON config:
//!
//! ```json
//! { "format_version": 1, "preset": "tiny",
//!   "input_size": [112, 112],
//!   "backbone": { Dinov2Config fields }, "student": { ... }, "unet": { diffusers config },
//!   "scheduler": { "num_train_timesteps": 1000, "timestep_spacing": "trailing", ... },
//!   "embodiments": { "ugv": { "state_mean": [6 floats], "state_std": [6 floats] }, ... } }
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::{json, Value};

use super::dinov2::{Dinov2, Dinov2Config};
use super::student::{Student, StudentConfig, StudentOutput, STATE_DIM};
use super::unet::{DownBlockType, UNet, UNetConfig, UpBlockType};
use crate::error::{Error, Result};
use crate::ops::Backend;
use crate::sampler::{SamplerKind, SchedulerConfig};
use crate::weights::TensorStore;

pub use super::config::METADATA_KEY;

/// Named model sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// Test size: 112x112 input, hidden 64, UNet (16, 16, 32) with attention at 16x16.
    Tiny,
    /// The tiny widths on a 16x16 token grid (patch 7 instead of 14): four times the
    /// backbone's spatial resolution under the 64x64 map, for openings a few patches wide.
    TinyFine,
    /// The method's size: ViT-S/14 at 224x224, C = 128, UNet (32, 64, 128).
    Paper,
}

impl Preset {
    pub fn name(self) -> &'static str {
        match self {
            Preset::Tiny => "tiny",
            Preset::TinyFine => "tiny-fine",
            Preset::Paper => "paper",
        }
    }

    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "tiny" => Ok(Preset::Tiny),
            "tiny-fine" => Ok(Preset::TinyFine),
            "paper" => Ok(Preset::Paper),
            other => Err(Error::InvalidValue {
                what: "preset".into(),
                detail: format!("`{other}` (expected tiny, tiny-fine or paper)"),
            }),
        }
    }
}

/// One embodiment's normalisation of the 6-D camera state (its statistics in the training
/// data), keyed by the embodiment's name in [`NetworkConfig::embodiments`].
#[derive(Debug, Clone, PartialEq)]
pub struct StateNormalization {
    pub state_mean: [f32; STATE_DIM],
    pub state_std: [f32; STATE_DIM],
}

#[derive(Debug, Clone, PartialEq)]
pub struct NetworkConfig {
    pub preset: Option<String>,
    /// Backbone input (height, width) in pixels.
    pub input_size: (usize, usize),
    pub backbone: Dinov2Config,
    pub student: StudentConfig,
    pub unet: UNetConfig,
    pub scheduler: SchedulerConfig,
    pub embodiments: BTreeMap<String, StateNormalization>,
    /// The DDIM step count the UNet was distilled to sample in (metadata
    /// `distillation.student_steps`, written by `train/torch/distill.py`); `None`: a UNet
    /// trained on the denoising objective, for any step count. Not written back by
    /// [`NetworkConfig::to_json`]: training the UNet again undoes the distillation.
    pub distilled_steps: Option<usize>,
}

fn default_embodiments() -> BTreeMap<String, StateNormalization> {
    let pi = std::f32::consts::PI;
    BTreeMap::from([
        (
            "ugv".to_string(),
            StateNormalization {
                state_mean: [0.0, 0.0, 0.3, 0.0, 0.0, 0.0],
                state_std: [2.0, 2.0, 0.05, 0.05, 0.05, pi],
            },
        ),
        (
            "uav".to_string(),
            StateNormalization {
                state_mean: [0.0, 0.0, 1.25, 0.0, 0.0, 0.0],
                state_std: [2.0, 2.0, 0.25, 0.1, 0.1, pi],
            },
        ),
    ])
}

impl NetworkConfig {
    pub fn preset(p: Preset) -> Self {
        let (backbone, student, input_size, unet) = match p {
            Preset::Tiny => (
                Dinov2Config {
                    hidden_size: 64,
                    num_hidden_layers: 2,
                    num_attention_heads: 2,
                    mlp_ratio: 4,
                    patch_size: 14,
                    image_size: 112,
                    num_channels: 3,
                    layer_norm_eps: 1e-6,
                    qkv_bias: true,
                },
                StudentConfig::tiny(),
                (112, 112),
                UNetConfig {
                    in_channels: 3,
                    out_channels: 1,
                    block_out_channels: vec![16, 16, 32],
                    down_block_types: vec![
                        DownBlockType::Down,
                        DownBlockType::Down,
                        DownBlockType::CrossAttnDown,
                    ],
                    up_block_types: vec![
                        UpBlockType::CrossAttnUp,
                        UpBlockType::Up,
                        UpBlockType::Up,
                    ],
                    mid_block: true,
                    layers_per_block: vec![1, 1, 1],
                    attention_heads: vec![2, 2, 4],
                    transformer_layers_per_block: vec![1, 1, 1],
                    cross_attention_dim: 64,
                    norm_num_groups: 8,
                    norm_eps: 1e-5,
                    flip_sin_to_cos: true,
                    freq_shift: 0.0,
                    use_linear_projection: false,
                    downsample_padding: 1,
                    mid_block_scale_factor: 1.0,
                    resnet_out_scale_factor: 1.0,
                    time_embed_dim: 64,
                    conv_in_kernel: 3,
                    conv_out_kernel: 3,
                },
            ),
            Preset::TinyFine => {
                let NetworkConfig {
                    mut backbone,
                    mut student,
                    input_size,
                    unet,
                    ..
                } = NetworkConfig::preset(Preset::Tiny);
                backbone.patch_size = 7;
                // A 16x16 grid reaches the 64x64 map in two stages.
                student.decoder_channels = vec![32, 16];
                (backbone, student, input_size, unet)
            }
            Preset::Paper => (
                Dinov2Config::small(),
                StudentConfig::paper(),
                (224, 224),
                UNetConfig {
                    in_channels: 3,
                    out_channels: 1,
                    block_out_channels: vec![32, 64, 128],
                    down_block_types: vec![
                        DownBlockType::Down,
                        DownBlockType::CrossAttnDown,
                        DownBlockType::CrossAttnDown,
                    ],
                    up_block_types: vec![
                        UpBlockType::CrossAttnUp,
                        UpBlockType::CrossAttnUp,
                        UpBlockType::Up,
                    ],
                    mid_block: true,
                    layers_per_block: vec![1, 1, 1],
                    attention_heads: vec![8, 8, 8],
                    transformer_layers_per_block: vec![1, 1, 1],
                    cross_attention_dim: 128,
                    norm_num_groups: 8,
                    norm_eps: 1e-5,
                    flip_sin_to_cos: true,
                    freq_shift: 0.0,
                    use_linear_projection: false,
                    downsample_padding: 1,
                    mid_block_scale_factor: 1.0,
                    resnet_out_scale_factor: 1.0,
                    time_embed_dim: 128,
                    conv_in_kernel: 3,
                    conv_out_kernel: 3,
                },
            ),
        };
        NetworkConfig {
            preset: Some(p.name().into()),
            input_size,
            backbone,
            student,
            unet,
            scheduler: SchedulerConfig::default(),
            embodiments: default_embodiments(),
            distilled_steps: None,
        }
    }

    pub fn from_json(v: &Value) -> Result<Self> {
        let bad = |detail: String| Error::Format {
            file: format!("`{METADATA_KEY}` metadata"),
            detail,
        };
        let size: Vec<usize> = serde_json::from_value(v["input_size"].clone())
            .map_err(|_| bad("input_size must be [height, width]".into()))?;
        if size.len() != 2 {
            return Err(bad("input_size must be [height, width]".into()));
        }
        let mut embodiments = BTreeMap::new();
        let list = v["embodiments"]
            .as_object()
            .ok_or_else(|| bad("embodiments must be an object".into()))?;
        for (name, e) in list {
            let vec6 = |key: &str| -> Result<[f32; STATE_DIM]> {
                let v: Vec<f32> = serde_json::from_value(e[key].clone())
                    .map_err(|_| bad(format!("embodiments.{name}.{key} must be 6 numbers")))?;
                v.try_into()
                    .map_err(|_| bad(format!("embodiments.{name}.{key} must be 6 numbers")))
            };
            let emb = StateNormalization {
                state_mean: vec6("state_mean")?,
                state_std: vec6("state_std")?,
            };
            if emb.state_std.iter().any(|s| !(s.is_finite() && *s > 0.0))
                || emb.state_mean.iter().any(|m| !m.is_finite())
            {
                return Err(bad(format!(
                    "embodiments.{name}: state_std must be positive and finite"
                )));
            }
            embodiments.insert(name.clone(), emb);
        }
        let distilled_steps = match &v["distillation"] {
            Value::Null => None,
            d => Some(
                d["student_steps"]
                    .as_u64()
                    .filter(|&n| n >= 1)
                    .map(|n| n as usize)
                    .ok_or_else(|| {
                        bad(format!(
                            "distillation.student_steps must be a step count of at least 1, is {}",
                            d["student_steps"]
                        ))
                    })?,
            ),
        };
        Ok(NetworkConfig {
            preset: v["preset"].as_str().map(String::from),
            input_size: (size[0], size[1]),
            backbone: Dinov2Config::from_json(&v["backbone"])?,
            student: StudentConfig::from_json(&v["student"])?,
            unet: UNetConfig::from_json(&v["unet"])?,
            scheduler: if v["scheduler"].is_null() {
                SchedulerConfig::default()
            } else {
                SchedulerConfig::from_json(&v["scheduler"], SamplerKind::Ddim { eta: 0.0 })?
            },
            embodiments,
            distilled_steps,
        })
    }

    /// The DDIM step count to sample with when the caller names none: the distilled
    /// count, else the method's 20.
    pub fn default_steps(&self) -> usize {
        self.distilled_steps.unwrap_or(20)
    }

    /// A warning for sampling distilled weights in another step count than theirs (it runs,
    /// outside what they were trained for); `None` when the count is theirs or they are
    /// not distilled. The CLI, the evaluation and the ROS 2 node print it.
    pub fn steps_warning(&self, steps: usize) -> Option<String> {
        self.distilled_steps.filter(|&n| n != steps).map(|n| {
            format!("these weights were distilled to sample in {n} DDIM steps; {steps} steps are outside what they were trained for")
        })
    }

    pub fn to_json(&self) -> Value {
        let s = &self.scheduler;
        json!({
            "format_version": 1,
            "preset": self.preset,
            "input_size": [self.input_size.0, self.input_size.1],
            "backbone": self.backbone.to_json(),
            "student": self.student.to_json(),
            "unet": self.unet.to_json(),
            "scheduler": {
                "beta_schedule": "squaredcos_cap_v2", "num_train_timesteps": s.num_train_timesteps,
                "timestep_spacing": match s.spacing { crate::sampler::TimestepSpacing::Trailing => "trailing", crate::sampler::TimestepSpacing::Leading => "leading", crate::sampler::TimestepSpacing::Linspace => "linspace" },
                "steps_offset": s.steps_offset,
                "prediction_type": s.prediction.diffusers_name(),
                "clip_sample": s.clip_sample_range.is_some(), "clip_sample_range": s.clip_sample_range.unwrap_or(1.0),
            },
            "embodiments": self.embodiments.iter().map(|(k, e)| (k.clone(), json!({"state_mean": e.state_mean, "state_std": e.state_std}))).collect::<serde_json::Map<_, _>>(),
        })
    }

    /// The backbone's patch grid at the configured input size.
    pub fn grid(&self) -> (usize, usize) {
        (
            self.input_size.0 / self.backbone.patch_size,
            self.input_size.1 / self.backbone.patch_size,
        )
    }

    /// Whether the parts fit together (patch grid, student and UNet widths, channels).
    pub fn validate(&self) -> Result<()> {
        let (gh, gw) = self.grid();
        if gh == 0 || gw == 0 {
            return Err(Error::Unsupported {
                option: "input_size".into(),
                value: format!("{:?} is smaller than one patch", self.input_size),
            });
        }
        self.student.validate(self.backbone.hidden_size, gh, gw)?;
        if self.unet.cross_attention_dim != self.student.channels {
            return Err(Error::Unsupported {
                option: "unet.cross_attention_dim".into(),
                value: format!(
                    "{} (must equal student.channels = {})",
                    self.unet.cross_attention_dim, self.student.channels
                ),
            });
        }
        if self.unet.in_channels != 3 || self.unet.out_channels != 1 {
            return Err(Error::Unsupported {
                option: "unet.in_channels / out_channels".into(),
                value: format!(
                    "{} / {} (the navigation UNet takes [x_t, S_g, T] and predicts 1 channel)",
                    self.unet.in_channels, self.unet.out_channels
                ),
            });
        }
        Ok(())
    }
}

/// The whole network's weights on the host.
#[derive(Debug, Clone)]
pub struct Network {
    pub config: NetworkConfig,
    #[doc(hidden)]
    pub backbone: Dinov2,
    #[doc(hidden)]
    pub student: Student,
    #[doc(hidden)]
    pub unet: UNet,
}

/// What perception produces for the planner.
pub struct Perception<T> {
    /// Backbone tokens [B, 1 + h*w, D].
    pub tokens: T,
    pub student: StudentOutput<T>,
}

impl Network {
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        Self::from_store(TensorStore::load(path)?)
    }

    pub fn from_bytes(bytes: &[u8], label: &str) -> Result<Self> {
        Self::from_store(TensorStore::from_bytes(bytes, label)?)
    }

    fn from_store(mut store: TensorStore) -> Result<Self> {
        let text = store
            .metadata
            .get(METADATA_KEY)
            .cloned()
            .ok_or_else(|| Error::Format {
                file: store.file().into(),
                detail: format!(
                    "no `{METADATA_KEY}` metadata: not an embodied-diffusion weights file"
                ),
            })?;
        let v: Value = serde_json::from_str(&text).map_err(|e| Error::Format {
            file: store.file().into(),
            detail: format!("metadata `{METADATA_KEY}` is not JSON: {e}"),
        })?;
        let config = NetworkConfig::from_json(&v)?;
        Self::build(config, &mut store)
    }

    /// Random tensors of every part of a preset, in one store with the file's names.
    fn random_store(config: &NetworkConfig, seed: u32) -> Result<TensorStore> {
        config.validate()?;
        let mut b = TensorStore::random("random backbone", seed);
        Dinov2::from_store(config.backbone.clone(), &mut b)?;
        let mut s = TensorStore::random("random student", seed ^ 1);
        Student::from_store(
            config.student.clone(),
            config.backbone.hidden_size,
            config.grid(),
            &mut s,
        )?;
        let mut u = TensorStore::random("random unet", seed ^ 2);
        UNet::from_store(config.unet.clone(), &mut u)?;
        let mut all = TensorStore::empty("random weights");
        all.absorb("backbone.", b);
        all.absorb("student.", s);
        all.absorb("unet.", u);
        Ok(all)
    }

    /// A weights file of random weights for a preset, in the engine's format (tests, and a
    /// template for exporters: every tensor name and shape the config needs).
    pub fn random_file(preset: Preset, seed: u32) -> Result<Vec<u8>> {
        let config = NetworkConfig::preset(preset);
        let metadata = std::collections::HashMap::from([(
            METADATA_KEY.to_string(),
            config.to_json().to_string(),
        )]);
        Self::random_store(&config, seed)?.to_safetensors("", Some(metadata))
    }

    /// Random weights for a preset (tests, benchmarks, the CLI's `--init random`); the same
    /// tensors as [`Network::random_file`] with that seed.
    pub fn random(preset: Preset, seed: u32) -> Result<Self> {
        let config = NetworkConfig::preset(preset);
        let mut store = Self::random_store(&config, seed)?;
        Self::build(config, &mut store)
    }

    fn build(config: NetworkConfig, store: &mut TensorStore) -> Result<Self> {
        config.validate()?;
        let mut b = store.split_prefix("backbone.");
        let mut s = store.split_prefix("student.");
        let mut u = store.split_prefix("unet.");
        store.finish()?;
        let backbone = Dinov2::from_store(config.backbone.clone(), &mut b)?;
        let student = Student::from_store(
            config.student.clone(),
            config.backbone.hidden_size,
            config.grid(),
            &mut s,
        )?;
        s.finish()?;
        let unet = UNet::from_store(config.unet.clone(), &mut u)?;
        Ok(Network {
            config,
            backbone,
            student,
            unet,
        })
    }

    /// `(state - mean) / std` for a named embodiment; NaN or infinite poses are refused.
    pub fn normalize_state(
        &self,
        embodiment: &str,
        state: &[f32; STATE_DIM],
    ) -> Result<[f32; STATE_DIM]> {
        let e = self
            .config
            .embodiments
            .get(embodiment)
            .ok_or_else(|| Error::InvalidValue {
                what: "embodiment".into(),
                detail: format!(
                    "`{embodiment}` is not in the weights (known: {})",
                    self.config
                        .embodiments
                        .keys()
                        .cloned()
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            })?;
        if let Some(i) = state.iter().position(|v| !v.is_finite()) {
            return Err(Error::InvalidValue {
                what: "state".into(),
                detail: format!(
                    "component {i} of [x, y, z, roll, pitch, yaw] is {}",
                    state[i]
                ),
            });
        }
        Ok(std::array::from_fn(|i| {
            (state[i] - e.state_mean[i]) / e.state_std[i]
        }))
    }

    /// Backbone and student on normalised pixels [B, 3, H, W] and normalised states [B, 6].
    #[doc(hidden)]
    pub fn perceive<B: Backend>(
        &self,
        be: &mut B,
        pixels: &B::Tensor,
        state: &B::Tensor,
    ) -> Result<Perception<B::Tensor>> {
        let out = self.backbone.forward(be, pixels)?;
        let (gh, gw) = out.grid;
        let features = be.vit_patch_map(&out.last_hidden_state, gh, gw)?;
        let student = self.student.forward(be, &features, state)?;
        Ok(Perception {
            tokens: out.last_hidden_state,
            student,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_distilled_models_step_count_is_read_and_checked() {
        let mut v = NetworkConfig::preset(Preset::Tiny).to_json();
        let plain = NetworkConfig::from_json(&v).unwrap();
        assert_eq!((plain.distilled_steps, plain.default_steps()), (None, 20));
        v["distillation"] = json!({"teacher": "default.safetensors", "teacher_steps": 20, "student_steps": 4});
        let fast = NetworkConfig::from_json(&v).unwrap();
        assert_eq!((fast.distilled_steps, fast.default_steps()), (Some(4), 4));
        assert_eq!((fast.steps_warning(4), plain.steps_warning(2)), (None, None));
        assert!(fast.steps_warning(20).unwrap().contains("distilled to sample in 4 DDIM steps; 20"));
        // Training the UNet again undoes the distillation: not written back.
        assert!(fast.to_json()["distillation"].is_null());
        for bad in [json!({"student_steps": 0}), json!({"teacher_steps": 20}), json!("4")] {
            v["distillation"] = bad.clone();
            let e = NetworkConfig::from_json(&v).unwrap_err().to_string();
            assert!(e.contains("distillation.student_steps"), "{bad}: {e}");
        }
    }
}
