//! DINOv2 ViT backbone with the semantics and tensor names of `transformers.Dinov2Model`.
//!
//! Accepted tensor names (mapped to the HF 5.x names on load):
//!
//! | HF transformers 5.x (canonical)       | HF transformers 4.x                          | facebookresearch / timm       |
//! |---------------------------------------|----------------------------------------------|-------------------------------|
//! | embeddings.cls_token                  | same                                         | cls_token                     |
//! | embeddings.mask_token                 | same                                         | mask_token                    |
//! | embeddings.position_embeddings        | same                                         | pos_embed                     |
//! | embeddings.patch_embeddings.projection.* | same                                      | patch_embed.proj.*            |
//! | encoder.layer.N.norm1.* / norm2.*     | same                                         | blocks.N.norm1.* / norm2.*    |
//! | encoder.layer.N.attention.q_proj.*    | encoder.layer.N.attention.attention.query.*  | blocks.N.attn.qkv.* (rows 0..D) |
//! | encoder.layer.N.attention.k_proj.*    | ...attention.attention.key.*                 | blocks.N.attn.qkv.* (D..2D)   |
//! | encoder.layer.N.attention.v_proj.*    | ...attention.attention.value.*               | blocks.N.attn.qkv.* (2D..3D)  |
//! | encoder.layer.N.attention.o_proj.*    | ...attention.output.dense.*                  | blocks.N.attn.proj.*          |
//! | encoder.layer.N.layer_scale1.lambda1  | same                                         | blocks.N.ls1.gamma            |
//! | encoder.layer.N.layer_scale2.lambda1  | same                                         | blocks.N.ls2.gamma            |
//! | encoder.layer.N.mlp.fc1.* / fc2.*     | same                                         | blocks.N.mlp.fc1.* / fc2.*    |
//! | layernorm.*                           | same                                         | norm.*                        |
//!
//! The mask token is only used in masked pre-training and is ignored here.

use serde_json::{json, Value};

use super::config::Json;
use super::{concat_rows, constant};
use crate::cpu::resample::resize_bicubic;
use crate::error::{Error, Result};
use crate::ops::{resize_params, Activation, AttentionDesc, Backend, Conv2dDesc, SeqView};
use crate::weights::{HostTensor, TensorStore};

/// The options of `Dinov2Config` that the engine reads.
#[derive(Debug, Clone, PartialEq)]
pub struct Dinov2Config {
    pub hidden_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub mlp_ratio: usize,
    pub patch_size: usize,
    pub image_size: usize,
    pub num_channels: usize,
    pub layer_norm_eps: f32,
    pub qkv_bias: bool,
}

impl Dinov2Config {
    /// `facebook/dinov2-small` (ViT-S/14).
    pub fn small() -> Self {
        Dinov2Config {
            hidden_size: 384,
            num_hidden_layers: 12,
            num_attention_heads: 6,
            mlp_ratio: 4,
            patch_size: 14,
            image_size: 518,
            num_channels: 3,
            layer_norm_eps: 1e-6,
            qkv_bias: true,
        }
    }

    /// Reads HF `config.json` fields, refusing options the engine does not implement.
    pub fn from_json(v: &Value) -> Result<Self> {
        let j = Json::new("DINOv2 config", v)?;
        j.require("hidden_act", &[json!("gelu")])?;
        j.require("use_swiglu_ffn", &[json!(false)])?;
        j.require("apply_layernorm", &[json!(true)])?;
        let c = Dinov2Config {
            hidden_size: j.usize("hidden_size")?,
            num_hidden_layers: j.usize("num_hidden_layers")?,
            num_attention_heads: j.usize("num_attention_heads")?,
            mlp_ratio: j.usize_or("mlp_ratio", 4)?,
            patch_size: j.usize_or("patch_size", 14)?,
            image_size: j.usize_or("image_size", 518)?,
            num_channels: j.usize_or("num_channels", 3)?,
            layer_norm_eps: j.f32_or("layer_norm_eps", 1e-6)?,
            qkv_bias: j.bool_or("qkv_bias", true)?,
        };
        if c.hidden_size == 0
            || c.num_attention_heads == 0
            || !c.hidden_size.is_multiple_of(c.num_attention_heads)
        {
            return Err(Error::Unsupported {
                option: "hidden_size / num_attention_heads".into(),
                value: format!("{} / {}", c.hidden_size, c.num_attention_heads),
            });
        }
        if c.patch_size == 0 || c.image_size < c.patch_size {
            return Err(Error::Unsupported {
                option: "patch_size / image_size".into(),
                value: format!("{} / {}", c.patch_size, c.image_size),
            });
        }
        Ok(c)
    }

    pub fn to_json(&self) -> Value {
        json!({
            "model_type": "dinov2", "hidden_size": self.hidden_size, "num_hidden_layers": self.num_hidden_layers,
            "num_attention_heads": self.num_attention_heads, "mlp_ratio": self.mlp_ratio, "patch_size": self.patch_size,
            "image_size": self.image_size, "num_channels": self.num_channels, "layer_norm_eps": self.layer_norm_eps,
            "qkv_bias": self.qkv_bias, "hidden_act": "gelu", "layerscale_value": 1.0, "use_swiglu_ffn": false,
        })
    }

    pub fn head_dim(&self) -> usize {
        self.hidden_size / self.num_attention_heads
    }

    /// Side of the trained position-embedding grid.
    pub fn trained_grid(&self) -> usize {
        self.image_size / self.patch_size
    }
}

#[derive(Debug, Clone)]
struct Layer {
    norm1: (HostTensor, HostTensor),
    /// q, k, v projections fused into one [3D, D] matrix (and [3D] bias).
    qkv: (HostTensor, HostTensor),
    out: (HostTensor, HostTensor),
    ls1: HostTensor,
    norm2: (HostTensor, HostTensor),
    fc1: (HostTensor, HostTensor),
    fc2: (HostTensor, HostTensor),
    ls2: HostTensor,
}

/// DINOv2 weights on the host.
#[derive(Debug, Clone)]
pub struct Dinov2 {
    pub config: Dinov2Config,
    cls_token: HostTensor,
    position_embeddings: HostTensor,
    patch_weight: HostTensor,
    patch_bias: HostTensor,
    layers: Vec<Layer>,
    final_norm: (HostTensor, HostTensor),
}

/// The outputs of a forward pass.
pub struct Dinov2Output<T> {
    /// [B, 1 + gh * gw, D] after the final layernorm.
    pub last_hidden_state: T,
    pub grid: (usize, usize),
}

/// Renames 4.x and timm tensors to the canonical names (see the module docs).
fn canonicalize(store: &mut TensorStore, c: &Dinov2Config) -> Result<()> {
    let d = c.hidden_size;
    for (from, to) in [
        ("cls_token", "embeddings.cls_token"),
        ("mask_token", "embeddings.mask_token"),
        ("pos_embed", "embeddings.position_embeddings"),
        (
            "patch_embed.proj.weight",
            "embeddings.patch_embeddings.projection.weight",
        ),
        (
            "patch_embed.proj.bias",
            "embeddings.patch_embeddings.projection.bias",
        ),
        ("norm.weight", "layernorm.weight"),
        ("norm.bias", "layernorm.bias"),
    ] {
        store.rename(from, to);
    }
    for i in 0..c.num_hidden_layers {
        let hf = format!("encoder.layer.{i}.");
        let tm = format!("blocks.{i}.");
        for p in ["weight", "bias"] {
            for (old, new) in [("query", "q_proj"), ("key", "k_proj"), ("value", "v_proj")] {
                store.rename(
                    &format!("{hf}attention.attention.{old}.{p}"),
                    &format!("{hf}attention.{new}.{p}"),
                );
            }
            store.rename(
                &format!("{hf}attention.output.dense.{p}"),
                &format!("{hf}attention.o_proj.{p}"),
            );
            for n in ["norm1", "norm2", "mlp.fc1", "mlp.fc2"] {
                store.rename(&format!("{tm}{n}.{p}"), &format!("{hf}{n}.{p}"));
            }
            store.rename(
                &format!("{tm}attn.proj.{p}"),
                &format!("{hf}attention.o_proj.{p}"),
            );
            if let Some(qkv) = store.remove(&format!("{tm}attn.qkv.{p}")) {
                if qkv.shape[0] != 3 * d {
                    return Err(Error::Shape {
                        what: format!("{tm}attn.qkv.{p}"),
                        expected: format!("[{}, ...]", 3 * d),
                        got: format!("{:?}", qkv.shape),
                    });
                }
                let per = qkv.data.len() / 3;
                for (k, name) in ["q_proj", "k_proj", "v_proj"].iter().enumerate() {
                    let mut shape = qkv.shape.clone();
                    shape[0] = d;
                    store.insert(
                        &format!("{hf}attention.{name}.{p}"),
                        HostTensor {
                            shape,
                            data: qkv.data[k * per..(k + 1) * per].to_vec(),
                        },
                    );
                }
            }
        }
        store.rename(
            &format!("{tm}ls1.gamma"),
            &format!("{hf}layer_scale1.lambda1"),
        );
        store.rename(
            &format!("{tm}ls2.gamma"),
            &format!("{hf}layer_scale2.lambda1"),
        );
    }
    Ok(())
}

impl Dinov2 {
    /// Loads from a store holding exactly the backbone's tensors (prefix already removed).
    pub fn from_store(config: Dinov2Config, store: &mut TensorStore) -> Result<Self> {
        canonicalize(store, &config)?;
        let c = &config;
        let d = c.hidden_size;
        let mlp = d * c.mlp_ratio;
        let n_pos = c.trained_grid() * c.trained_grid() + 1;
        let pair = |s: &mut TensorStore,
                    name: &str,
                    w: &[usize],
                    b: &[usize]|
         -> Result<(HostTensor, HostTensor)> {
            Ok((
                s.take(&format!("{name}.weight"), w)?,
                s.take(&format!("{name}.bias"), b)?,
            ))
        };
        store.ignore("embeddings.mask_token");
        let cls_token = store.take("embeddings.cls_token", &[d])?;
        let position_embeddings = store.take("embeddings.position_embeddings", &[n_pos, d])?;
        let (patch_weight, patch_bias) = pair(
            store,
            "embeddings.patch_embeddings.projection",
            &[d, c.num_channels, c.patch_size, c.patch_size],
            &[d],
        )?;
        let mut layers = Vec::new();
        for i in 0..c.num_hidden_layers {
            let p = format!("encoder.layer.{i}");
            let proj = |s: &mut TensorStore, n: &str| -> Result<(HostTensor, HostTensor)> {
                let w = s.take(&format!("{p}.attention.{n}.weight"), &[d, d])?;
                let b = if c.qkv_bias {
                    s.take(&format!("{p}.attention.{n}.bias"), &[d])?
                } else {
                    HostTensor {
                        shape: vec![d],
                        data: vec![0.0; d],
                    }
                };
                Ok((w, b))
            };
            let (q, k, v) = (
                proj(store, "q_proj")?,
                proj(store, "k_proj")?,
                proj(store, "v_proj")?,
            );
            layers.push(Layer {
                norm1: pair(store, &format!("{p}.norm1"), &[d], &[d])?,
                qkv: (
                    concat_rows(&[&q.0, &k.0, &v.0]),
                    concat_rows(&[&q.1, &k.1, &v.1]),
                ),
                out: pair(store, &format!("{p}.attention.o_proj"), &[d, d], &[d])?,
                ls1: store.take(&format!("{p}.layer_scale1.lambda1"), &[d])?,
                norm2: pair(store, &format!("{p}.norm2"), &[d], &[d])?,
                fc1: pair(store, &format!("{p}.mlp.fc1"), &[mlp, d], &[mlp])?,
                fc2: pair(store, &format!("{p}.mlp.fc2"), &[d, mlp], &[d])?,
                ls2: store.take(&format!("{p}.layer_scale2.lambda1"), &[d])?,
            });
        }
        let final_norm = pair(store, "layernorm", &[d], &[d])?;
        store.finish()?;
        Ok(Dinov2 {
            config,
            cls_token,
            position_embeddings,
            patch_weight,
            patch_bias,
            layers,
            final_norm,
        })
    }

    /// Random weights (for tests and benchmarks).
    pub fn random(config: Dinov2Config, seed: u32) -> Result<Self> {
        Self::from_store(config, &mut TensorStore::random("random DINOv2", seed))
    }

    /// Patch grid of an input of `height` x `width` pixels (HF floors partial patches).
    pub fn grid_for(&self, height: usize, width: usize) -> Result<(usize, usize)> {
        let p = self.config.patch_size;
        if height < p || width < p {
            return Err(Error::InvalidValue {
                what: "backbone input".into(),
                detail: format!("{width}x{height} is smaller than one {p}x{p} patch"),
            });
        }
        Ok((height / p, width / p))
    }

    /// Position embeddings [1 + gh * gw, D] for a patch grid: the trained table, or its
    /// bicubic interpolation as HF does (`size=(gh, gw)`, `align_corners=False`). Computed
    /// once per input size, at plan build, with the CPU mirror of the resize kernel.
    pub fn position_embeddings_for(&self, gh: usize, gw: usize) -> Result<HostTensor> {
        let d = self.config.hidden_size;
        let g = self.config.trained_grid();
        let pos = &self.position_embeddings.data;
        if gh * gw == g * g && gh == gw {
            return Ok(HostTensor {
                shape: vec![1 + gh * gw, d],
                data: pos.clone(),
            });
        }
        // [g*g, D] -> planes [D, g, g] -> resize -> back to [gh*gw, D].
        let mut planes = vec![0.0f32; d * g * g];
        for p in 0..g * g {
            for c in 0..d {
                planes[c * g * g + p] = pos[(1 + p) * d + c];
            }
        }
        let (params, _) = resize_params(&[d, g, g], gh, gw)?;
        let mut resized = vec![0.0f32; d * gh * gw];
        resize_bicubic(&params, &planes, &mut resized);
        let mut data = pos[..d].to_vec();
        data.resize((1 + gh * gw) * d, 0.0);
        for p in 0..gh * gw {
            for c in 0..d {
                data[(1 + p) * d + c] = resized[c * gh * gw + p];
            }
        }
        Ok(HostTensor {
            shape: vec![1 + gh * gw, d],
            data,
        })
    }

    /// Reads a DINOv2 checkpoint as published: HF `model.safetensors` (`Dinov2Model`, or
    /// `Dinov2For*` with a `dinov2.` prefix; transformers 4.x or 5.x names) with its
    /// `config.json` beside it, a facebookresearch / timm state dict (with `config.json`), a
    /// conformance vector (`weights.` prefix, metadata `config`) or an engine weights file
    /// (`backbone.` prefix, metadata `embodied_diffusion`). Heads and tensors outside the
    /// backbone are ignored; a missing or wrong backbone tensor is an error.
    pub fn load_checkpoint(path: &std::path::Path) -> Result<Self> {
        let mut store = TensorStore::load(path)?;
        let config_file = path.with_file_name("config.json");
        let config_json: Value = if let Some(c) = store.metadata.get(super::config::METADATA_KEY) {
            let v: Value = serde_json::from_str(c).map_err(|e| Error::Format {
                file: path.display().to_string(),
                detail: format!("metadata `{}`: {e}", super::config::METADATA_KEY),
            })?;
            v["backbone"].clone()
        } else if let Some(c) = store.metadata.get("config") {
            serde_json::from_str(c).map_err(|e| Error::Format {
                file: path.display().to_string(),
                detail: format!("metadata `config`: {e}"),
            })?
        } else {
            let text = std::fs::read_to_string(&config_file).map_err(|e| Error::Io {
                path: config_file.display().to_string(),
                detail: format!("{e}: a DINOv2 checkpoint needs its HF `config.json` beside it (as the model repository ships it)"),
            })?;
            serde_json::from_str(&text).map_err(|e| Error::Format {
                file: config_file.display().to_string(),
                detail: e.to_string(),
            })?
        };
        let config = Dinov2Config::from_json(&config_json)?;
        let has = |s: &TensorStore, prefix: &str| {
            s.contains(&format!("{prefix}embeddings.cls_token"))
                || s.contains(&format!("{prefix}cls_token"))
        };
        let prefix = ["", "dinov2.", "backbone.", "weights.", "model."].into_iter().find(|p| has(&store, p)).ok_or_else(|| Error::Format {
            file: path.display().to_string(),
            detail: "no DINOv2 backbone in it: expected `embeddings.cls_token` (HF) or `cls_token` (timm), optionally under `dinov2.`, `backbone.`, `weights.` or `model.`".into(),
        })?;
        let mut backbone = store.split_prefix(prefix);
        // The rest of the file (a classifier head, the student and UNet of an engine file) is
        // not the backbone's concern.
        for name in backbone
            .names()
            .filter(|n| {
                n.starts_with("head") || n.starts_with("classifier") || n.starts_with("pooler")
            })
            .map(String::from)
            .collect::<Vec<_>>()
        {
            backbone.ignore(&name);
        }
        Self::from_store(config, &mut backbone)
    }

    /// The backbone as a checkpoint trained at a `grid` x `grid` patch grid: HF 5.x names,
    /// the position table resampled as HF does at run time (bicubic, `align_corners=False`)
    /// and `image_size = grid * patch_size`, so it computes what this one computes at that
    /// grid without interpolating. What a trainer that keeps the position table at its input
    /// size (no interpolation in the graph) loads.
    pub fn at_grid(&self, grid: usize) -> Result<(Dinov2Config, Vec<(String, HostTensor)>)> {
        let c = &self.config;
        let d = c.hidden_size;
        let config = Dinov2Config {
            image_size: grid * c.patch_size,
            ..c.clone()
        };
        let mut out = vec![
            ("embeddings.cls_token".to_string(), self.cls_token.clone()),
            (
                "embeddings.position_embeddings".to_string(),
                self.position_embeddings_for(grid, grid)?,
            ),
            (
                "embeddings.patch_embeddings.projection.weight".to_string(),
                self.patch_weight.clone(),
            ),
            (
                "embeddings.patch_embeddings.projection.bias".to_string(),
                self.patch_bias.clone(),
            ),
            ("layernorm.weight".to_string(), self.final_norm.0.clone()),
            ("layernorm.bias".to_string(), self.final_norm.1.clone()),
        ];
        let rows = |t: &HostTensor, k: usize| {
            let per = t.data.len() / 3;
            let mut shape = t.shape.clone();
            shape[0] = d;
            HostTensor {
                shape,
                data: t.data[k * per..(k + 1) * per].to_vec(),
            }
        };
        for (i, l) in self.layers.iter().enumerate() {
            let p = format!("encoder.layer.{i}.");
            for (k, n) in ["q_proj", "k_proj", "v_proj"].iter().enumerate() {
                out.push((format!("{p}attention.{n}.weight"), rows(&l.qkv.0, k)));
                out.push((format!("{p}attention.{n}.bias"), rows(&l.qkv.1, k)));
            }
            for (n, (w, b)) in [
                ("attention.o_proj", &l.out),
                ("norm1", &l.norm1),
                ("norm2", &l.norm2),
                ("mlp.fc1", &l.fc1),
                ("mlp.fc2", &l.fc2),
            ] {
                out.push((format!("{p}{n}.weight"), w.clone()));
                out.push((format!("{p}{n}.bias"), b.clone()));
            }
            out.push((format!("{p}layer_scale1.lambda1"), l.ls1.clone()));
            out.push((format!("{p}layer_scale2.lambda1"), l.ls2.clone()));
        }
        Ok((config, out))
    }

    /// The forward pass on normalised pixels [B, C, H, W].
    pub fn forward<B: Backend>(
        &self,
        be: &mut B,
        pixels: &B::Tensor,
    ) -> Result<Dinov2Output<B::Tensor>> {
        let c = &self.config;
        let shape = be.shape(pixels);
        if shape.len() != 4 || shape[1] != c.num_channels {
            return Err(Error::Shape {
                what: "backbone pixel_values".into(),
                expected: format!("[B, {}, H, W]", c.num_channels),
                got: format!("{shape:?}"),
            });
        }
        let batch = shape[0];
        let (gh, gw) = self.grid_for(shape[2], shape[3])?;
        let d = c.hidden_size;
        let tokens = 1 + gh * gw;

        let patch_w = constant(be, "backbone.patch.weight", &self.patch_weight)?;
        let patch_b = constant(be, "backbone.patch.bias", &self.patch_bias)?;
        let patches = be.conv2d(
            pixels,
            &patch_w,
            Conv2dDesc {
                stride: c.patch_size,
                bias: Some(&patch_b),
                ..Default::default()
            },
        )?;
        let cls = constant(be, "backbone.cls_token", &self.cls_token)?;
        let pos = constant(
            be,
            "backbone.position_embeddings",
            &self.position_embeddings_for(gh, gw)?,
        )?;
        let mut x = be.vit_tokens(&patches, &cls, &pos)?;

        let attn = AttentionDesc {
            batch,
            heads: c.num_attention_heads,
            head_dim: c.head_dim(),
            scale: 1.0 / (c.head_dim() as f32).sqrt(),
        };
        for (i, l) in self.layers.iter().enumerate() {
            let name = |n: &str| format!("backbone.layer.{i}.{n}");
            let up = |be: &mut B, n: &str, t: &HostTensor| constant(be, &name(n), t);
            let (n1w, n1b) = (
                up(be, "norm1.weight", &l.norm1.0)?,
                up(be, "norm1.bias", &l.norm1.1)?,
            );
            let h = be.layer_norm(&x, &n1w, &n1b, c.layer_norm_eps)?;
            let (qkv_w, qkv_b) = (
                up(be, "qkv.weight", &l.qkv.0)?,
                up(be, "qkv.bias", &l.qkv.1)?,
            );
            let qkv = be.linear(&h, &qkv_w, Some(&qkv_b), Activation::None)?;
            let view = |offset| SeqView {
                tensor: &qkv,
                len: tokens,
                offset,
                row_stride: 3 * d,
                batch_stride: tokens * 3 * d,
            };
            let a = be.attention(view(0), view(d), view(2 * d), attn)?;
            let (ow, ob, ls1) = (
                up(be, "o_proj.weight", &l.out.0)?,
                up(be, "o_proj.bias", &l.out.1)?,
                up(be, "ls1", &l.ls1)?,
            );
            x = be.linear_residual(&a, &ow, Some(&ob), Activation::None, Some(&x), Some(&ls1))?;
            let (n2w, n2b) = (
                up(be, "norm2.weight", &l.norm2.0)?,
                up(be, "norm2.bias", &l.norm2.1)?,
            );
            let h = be.layer_norm(&x, &n2w, &n2b, c.layer_norm_eps)?;
            let (f1w, f1b) = (
                up(be, "fc1.weight", &l.fc1.0)?,
                up(be, "fc1.bias", &l.fc1.1)?,
            );
            let m = be.linear(&h, &f1w, Some(&f1b), Activation::Gelu)?;
            let (f2w, f2b, ls2) = (
                up(be, "fc2.weight", &l.fc2.0)?,
                up(be, "fc2.bias", &l.fc2.1)?,
                up(be, "ls2", &l.ls2)?,
            );
            x = be.linear_residual(&m, &f2w, Some(&f2b), Activation::None, Some(&x), Some(&ls2))?;
        }
        let (nw, nb) = (
            constant(be, "backbone.layernorm.weight", &self.final_norm.0)?,
            constant(be, "backbone.layernorm.bias", &self.final_norm.1)?,
        );
        let last_hidden_state = be.layer_norm(&x, &nw, &nb, c.layer_norm_eps)?;
        Ok(Dinov2Output {
            last_hidden_state,
            grid: (gh, gw),
        })
    }
}
