//! The whole network in candle, built from the engine's `NetworkConfig` so that names,
//! shapes and the exported metadata are the engine's.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use embodied_diffusion::model::dinov2::Dinov2;
use embodied_diffusion::model::network::{NetworkConfig, METADATA_KEY};
use embodied_diffusion::weights::{HostTensor, TensorStore};

use crate::student::{Student, StudentOutput};
use crate::unet::UNet;
use crate::vit::Vit;

pub struct Model {
    pub config: NetworkConfig,
    pub varmap: VarMap,
    pub vit: Vit,
    pub student: Student,
    pub unet: UNet,
    pub device: Device,
    /// When set, the backbone's output is detached: no gradient flows into (or is computed
    /// through) it. `trainer::train` sets it from the mode.
    pub backbone_frozen: AtomicBool,
}

pub struct Perception {
    pub tokens: Tensor,
    pub student: StudentOutput,
}

impl Model {
    /// A freshly initialised model; the same seed gives the same weights (see
    /// [`Model::initialise`]).
    pub fn new(config: NetworkConfig, seed: u64) -> Result<Self> {
        let device = Device::Cpu;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &device);
        let vit = Vit::new(&config.backbone, vb.pp("backbone"))?;
        let (gh, gw) = config.grid();
        let student = Student::new(
            &config.student,
            config.backbone.hidden_size,
            (gh, gw),
            vb.pp("student"),
        )?;
        let unet = UNet::new(&config.unet, vb.pp("unet"))?;
        let model = Model {
            config,
            varmap,
            vit,
            student,
            unet,
            device,
            backbone_frozen: AtomicBool::new(false),
        };
        model.initialise(seed)?;
        Ok(model)
    }

    /// Deterministic initialisation (candle's CPU initialisers cannot be seeded): PyTorch's
    /// defaults, drawn from a ChaCha stream per tensor name: conv and linear weights and
    /// their biases uniform in +-1/sqrt(fan_in), norm scales 1 and shifts 0, CLS token and
    /// position embeddings N(0, 0.02^2), LayerScale 1.
    pub fn initialise(&self, seed: u64) -> Result<()> {
        use rand::{Rng, SeedableRng};
        use rand_distr::{Distribution, Normal};
        let data = self.varmap.data().lock().expect("varmap lock");
        let dims_of = |name: &str| data.get(name).map(|v| v.dims().to_vec());
        let mut names: Vec<&String> = data.keys().collect();
        names.sort();
        for name in names {
            let var = &data[name];
            let dims = var.dims().to_vec();
            let n: usize = dims.iter().product();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
            }));
            let uniform = |rng: &mut rand_chacha::ChaCha8Rng, fan_in: usize| -> Vec<f32> {
                let b = 1.0 / (fan_in.max(1) as f32).sqrt();
                (0..n).map(|_| rng.random_range(-b..=b)).collect()
            };
            let values: Vec<f32> = if name.ends_with("cls_token")
                || name.ends_with("position_embeddings")
            {
                let d = Normal::new(0.0f32, 0.02).expect("valid");
                (0..n).map(|_| d.sample(&mut rng)).collect()
            } else if name.ends_with("lambda1") || (name.ends_with(".weight") && dims.len() == 1) {
                vec![1.0; n]
            } else if name.ends_with(".weight") {
                uniform(&mut rng, dims[1..].iter().product())
            } else if let Some(stem) = name.strip_suffix(".bias") {
                match dims_of(&format!("{stem}.weight")) {
                    Some(w) if w.len() > 1 => uniform(&mut rng, w[1..].iter().product()),
                    _ => vec![0.0; n],
                }
            } else {
                return Err(candle_core::Error::Msg(format!(
                    "no initialiser for `{name}`"
                )));
            };
            var.set(&Tensor::from_vec(values, dims.as_slice(), &self.device)?)?;
        }
        Ok(())
    }

    /// Normalised pixels [B, 3, H, W] and normalised states [B, 6] -> tokens, T, Z_film.
    pub fn perceive(&self, pixels: &Tensor, state: &Tensor) -> Result<Perception> {
        let tokens = self.vit.forward(pixels)?;
        let tokens = if self.backbone_frozen.load(Ordering::Relaxed) {
            tokens.detach()
        } else {
            tokens
        };
        let (gh, gw) = self.config.grid();
        let features = Vit::patch_map(&tokens, gh, gw)?;
        let student = self.student.forward(&features, state)?;
        Ok(Perception { tokens, student })
    }

    /// A fresh model whose backbone is a pretrained DINOv2 (`Dinov2::load_checkpoint`): the
    /// config's backbone becomes the checkpoint's, re-gridded to the input size as HF
    /// interpolates at run time (`Dinov2::at_grid`), and every backbone tensor loads. The
    /// student reads the checkpoint's hidden size; the rest initialises from `seed`.
    pub fn with_pretrained_backbone(
        mut config: NetworkConfig,
        backbone: &Dinov2,
        seed: u64,
    ) -> Result<Self> {
        let (h, w) = config.input_size;
        let p = backbone.config.patch_size;
        if h != w || h % p != 0 {
            return Err(candle_core::Error::Msg(format!("a pretrained backbone needs a square input that is a multiple of its patch size {p}: the preset's input is {w}x{h}")));
        }
        let (backbone_config, tensors) = backbone
            .at_grid(h / p)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        config.backbone = backbone_config;
        config
            .validate()
            .map_err(|e| candle_core::Error::Msg(format!("the preset with this backbone: {e}")))?;
        let model = Model::new(config, seed)?;
        {
            let data = model.varmap.data().lock().expect("varmap lock");
            let expected = data.keys().filter(|n| n.starts_with("backbone.")).count();
            if expected != tensors.len() {
                return Err(candle_core::Error::Msg(format!(
                    "the backbone has {expected} tensors, the checkpoint gave {}",
                    tensors.len()
                )));
            }
            for (name, t) in tensors {
                let var = data.get(&format!("backbone.{name}")).ok_or_else(|| {
                    candle_core::Error::Msg(format!("the trainer has no backbone tensor `{name}`"))
                })?;
                if var.elem_count() != t.data.len() {
                    return Err(candle_core::Error::Msg(format!("backbone tensor `{name}`: the trainer's shape is {:?}, the checkpoint's {:?}", var.dims(), t.shape)));
                }
                var.set(&Tensor::from_vec(t.data, var.dims(), &model.device)?)?;
            }
        }
        Ok(model)
    }

    /// Every trainable tensor by its weights-file name.
    pub fn named_tensors(&self) -> Vec<(String, Tensor)> {
        let data = self.varmap.data().lock().expect("varmap lock");
        let mut v: Vec<(String, Tensor)> = data
            .iter()
            .map(|(k, var)| (k.clone(), var.as_tensor().clone()))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// The engine's weights format: every tensor f32 under its name, the config as metadata.
    pub fn to_weights_bytes(&self) -> Result<Vec<u8>> {
        let mut store = TensorStore::empty("trained weights");
        for (name, t) in self.named_tensors() {
            store.insert(
                &name,
                HostTensor {
                    shape: t.dims().to_vec(),
                    data: t.flatten_all()?.to_vec1::<f32>()?,
                },
            );
        }
        let metadata =
            HashMap::from([(METADATA_KEY.to_string(), self.config.to_json().to_string())]);
        store
            .to_safetensors("", Some(metadata))
            .map_err(|e| candle_core::Error::Msg(e.to_string()))
    }

    /// Loads the tensors under `prefix` (every one when empty) of a weights file or
    /// checkpoint into the model: each must be present, of the model's shape, and finite.
    pub fn load_tensors(&self, bytes: &[u8], prefix: &str) -> Result<usize> {
        let mut store = TensorStore::from_bytes(bytes, "weights")
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let data = self.varmap.data().lock().expect("varmap lock");
        let mut loaded = 0;
        for (name, var) in data.iter().filter(|(n, _)| n.starts_with(prefix)) {
            let t = store
                .take(name, var.dims())
                .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
            var.set(&Tensor::from_vec(t.data, var.dims(), &self.device)?)?;
            loaded += 1;
        }
        Ok(loaded)
    }
}
