//! Conditional UNet with the semantics and tensor names of diffusers'
//! `UNet2DConditionModel`, for the subset the navigation model uses: down blocks
//! `CrossAttnDownBlock2D` / `DownBlock2D`, mid `UNetMidBlock2DCrossAttn` (or none), up blocks
//! `UpBlock2D` / `CrossAttnUpBlock2D`, `ResnetBlock2D` ("default" time embedding add),
//! `Transformer2DModel` with `BasicTransformerBlock` (LayerNorm, self-attention,
//! cross-attention, GEGLU), both `use_linear_projection` values, positional timestep
//! embedding. Any other option is refused by name.
//!
//! Mind diffusers' naming quirk: when `num_attention_heads` is unset (it must be, diffusers
//! refuses it), `attention_head_dim` is the number of heads of each block, and each head
//! has `channels / heads` dimensions.

use std::collections::HashMap;

use serde_json::{json, Value};

use super::concat_rows;
use super::config::Json;
use crate::error::{Error, Result};
use crate::ops::{Activation, AttentionDesc, Backend, Conv2dDesc, MatmulDesc, SeqView};
use crate::weights::{HostTensor, TensorStore};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DownBlockType {
    CrossAttnDown,
    Down,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpBlockType {
    CrossAttnUp,
    Up,
}

/// The options of `UNet2DConditionModel`'s config that the engine implements.
#[derive(Debug, Clone, PartialEq)]
pub struct UNetConfig {
    pub in_channels: usize,
    pub out_channels: usize,
    pub block_out_channels: Vec<usize>,
    pub down_block_types: Vec<DownBlockType>,
    pub up_block_types: Vec<UpBlockType>,
    /// `UNetMidBlock2DCrossAttn` when true, no mid block when false.
    pub mid_block: bool,
    pub layers_per_block: Vec<usize>,
    /// `BasicTransformerBlock`s per `Transformer2DModel`, per level (diffusers'
    /// `transformer_layers_per_block`; up blocks read it reversed, the mid block the last).
    pub transformer_layers_per_block: Vec<usize>,
    /// Heads per block (from `attention_head_dim`, see the module docs).
    pub attention_heads: Vec<usize>,
    pub cross_attention_dim: usize,
    pub norm_num_groups: usize,
    pub norm_eps: f32,
    pub flip_sin_to_cos: bool,
    pub freq_shift: f32,
    pub use_linear_projection: bool,
    pub downsample_padding: usize,
    pub mid_block_scale_factor: f32,
    pub resnet_out_scale_factor: f32,
    pub time_embed_dim: usize,
    pub conv_in_kernel: usize,
    pub conv_out_kernel: usize,
}

impl UNetConfig {
    /// Reads a diffusers config, refusing unsupported options by name.
    pub fn from_json(v: &Value) -> Result<Self> {
        let j = Json::new("UNet config", v)?;
        let null = Value::Null;
        for key in [
            "class_embed_type",
            "addition_embed_type",
            "encoder_hid_dim",
            "encoder_hid_dim_type",
            "time_cond_proj_dim",
            "timestep_post_act",
            "time_embedding_act_fn",
            "num_class_embeds",
            "cross_attention_norm",
            "reverse_transformer_layers_per_block",
            "projection_class_embeddings_input_dim",
        ] {
            j.require(key, std::slice::from_ref(&null))?;
        }
        if j.has("num_attention_heads") {
            return Err(Error::Unsupported {
                option: "num_attention_heads".into(),
                value: format!(
                    "{} (diffusers itself refuses it; set attention_head_dim)",
                    v["num_attention_heads"]
                ),
            });
        }
        j.require("act_fn", &[json!("silu")])?;
        j.require("resnet_time_scale_shift", &[json!("default")])?;
        j.require("time_embedding_type", &[json!("positional")])?;
        j.require("attention_type", &[json!("default")])?;
        for key in [
            "dual_cross_attention",
            "only_cross_attention",
            "center_input_sample",
            "resnet_skip_time_act",
            "class_embeddings_concat",
        ] {
            j.require(key, &[json!(false)])?;
        }
        j.require(
            "mid_block_only_cross_attention",
            &[null.clone(), json!(false)],
        )?;
        let block_out_channels: Vec<usize> =
            serde_json::from_value(v["block_out_channels"].clone()).map_err(|_| Error::Format {
                file: "UNet config".into(),
                detail: "block_out_channels must be a list of integers".into(),
            })?;
        let n = block_out_channels.len();
        if n == 0 {
            return Err(Error::Unsupported {
                option: "block_out_channels".into(),
                value: "[]".into(),
            });
        }
        let down_block_types = j
            .strings("down_block_types")?
            .iter()
            .map(|s| match s.as_str() {
                "CrossAttnDownBlock2D" => Ok(DownBlockType::CrossAttnDown),
                "DownBlock2D" => Ok(DownBlockType::Down),
                other => Err(Error::Unsupported {
                    option: "down_block_types".into(),
                    value: other.into(),
                }),
            })
            .collect::<Result<Vec<_>>>()?;
        let up_block_types = j
            .strings("up_block_types")?
            .iter()
            .map(|s| match s.as_str() {
                "CrossAttnUpBlock2D" => Ok(UpBlockType::CrossAttnUp),
                "UpBlock2D" => Ok(UpBlockType::Up),
                other => Err(Error::Unsupported {
                    option: "up_block_types".into(),
                    value: other.into(),
                }),
            })
            .collect::<Result<Vec<_>>>()?;
        if down_block_types.len() != n || up_block_types.len() != n {
            return Err(Error::Unsupported {
                option: "down_block_types / up_block_types".into(),
                value: format!("lengths must equal block_out_channels ({n})"),
            });
        }
        // Absent means diffusers' default mid block; an explicit null means none.
        let mid_block = match v.get("mid_block_type") {
            None => true,
            Some(Value::Null) => false,
            Some(Value::String(s)) if s == "UNetMidBlock2DCrossAttn" => true,
            Some(other) => {
                return Err(Error::Unsupported {
                    option: "mid_block_type".into(),
                    value: other.to_string(),
                })
            }
        };
        // An int or one int per block; per-layer lists (nested) come with
        // `reverse_transformer_layers_per_block`, which this engine refuses by name above.
        let transformer_layers_per_block = if j.has("transformer_layers_per_block") {
            j.usizes_or_one("transformer_layers_per_block", n)?
        } else {
            vec![1; n]
        };
        let cross_attention_dim = match &v["cross_attention_dim"] {
            Value::Array(a) if !a.is_empty() && a.iter().all(|x| *x == a[0]) => {
                a[0].as_u64().unwrap_or(0) as usize
            }
            x => x
                .as_u64()
                .map(|x| x as usize)
                .ok_or_else(|| Error::Unsupported {
                    option: "cross_attention_dim".into(),
                    value: x.to_string(),
                })?,
        };
        let time_embed_dim = if j.has("time_embedding_dim") {
            j.usize("time_embedding_dim")?
        } else {
            4 * block_out_channels[0]
        };
        let attention_heads = if j.has("attention_head_dim") {
            j.usizes_or_one("attention_head_dim", n)?
        } else {
            vec![8; n]
        };
        let c = UNetConfig {
            in_channels: j.usize_or("in_channels", 4)?,
            out_channels: j.usize_or("out_channels", 4)?,
            layers_per_block: if j.has("layers_per_block") {
                j.usizes_or_one("layers_per_block", n)?
            } else {
                vec![2; n]
            },
            attention_heads,
            transformer_layers_per_block,
            cross_attention_dim,
            norm_num_groups: j.usize_or("norm_num_groups", 32)?,
            norm_eps: j.f32_or("norm_eps", 1e-5)?,
            flip_sin_to_cos: j.bool_or("flip_sin_to_cos", true)?,
            freq_shift: j.f32_or("freq_shift", 0.0)?,
            use_linear_projection: j.bool_or("use_linear_projection", false)?,
            downsample_padding: j.usize_or("downsample_padding", 1)?,
            mid_block_scale_factor: j.f32_or("mid_block_scale_factor", 1.0)?,
            resnet_out_scale_factor: j.f32_or("resnet_out_scale_factor", 1.0)?,
            time_embed_dim,
            conv_in_kernel: j.usize_or("conv_in_kernel", 3)?,
            conv_out_kernel: j.usize_or("conv_out_kernel", 3)?,
            block_out_channels,
            down_block_types,
            up_block_types,
            mid_block,
        };
        c.validate()?;
        Ok(c)
    }

    fn validate(&self) -> Result<()> {
        let bad = |option: &str, value: String| {
            Err(Error::Unsupported {
                option: option.into(),
                value,
            })
        };
        if self.downsample_padding == 0 {
            return bad("downsample_padding", "0 (asymmetric padding)".into());
        }
        for (name, k) in [
            ("conv_in_kernel", self.conv_in_kernel),
            ("conv_out_kernel", self.conv_out_kernel),
        ] {
            if k % 2 == 0 {
                return bad(name, format!("{k} (must be odd)"));
            }
        }
        let n = self.block_out_channels.len();
        for (i, &c) in self.block_out_channels.iter().enumerate() {
            if c == 0 || !c.is_multiple_of(self.norm_num_groups) {
                return bad(
                    "block_out_channels / norm_num_groups",
                    format!("{c} channels in {} groups", self.norm_num_groups),
                );
            }
            // diffusers reads the heads of level i only where that level has attention:
            // down block i, up block n - 1 - i (reversed lists), the mid block at n - 1. Each
            // head has channels // heads dimensions (the remainder is dropped by proj_in).
            let attention = self.down_block_types[i] == DownBlockType::CrossAttnDown
                || self.up_block_types[n - 1 - i] == UpBlockType::CrossAttnUp
                || (self.mid_block && i == n - 1);
            let h = self.attention_heads[i];
            if attention && (h == 0 || c / h == 0) {
                return bad(
                    "attention_head_dim",
                    format!("{h} heads for {c} channels (each head needs at least one)"),
                );
            }
            if attention && c / h > crate::ops::MAX_HEAD_DIM {
                return bad(
                    "attention_head_dim",
                    format!(
                        "{h} heads for {c} channels: {} dimensions per head, above this engine's attention kernels' {} (use more heads)",
                        c / h,
                        crate::ops::MAX_HEAD_DIM
                    ),
                );
            }
        }
        if self.layers_per_block.contains(&0) {
            return bad("layers_per_block", "0".into());
        }
        Ok(())
    }

    pub fn to_json(&self) -> Value {
        json!({
            "in_channels": self.in_channels, "out_channels": self.out_channels,
            "block_out_channels": self.block_out_channels,
            "down_block_types": self.down_block_types.iter().map(|t| match t { DownBlockType::CrossAttnDown => "CrossAttnDownBlock2D", DownBlockType::Down => "DownBlock2D" }).collect::<Vec<_>>(),
            "up_block_types": self.up_block_types.iter().map(|t| match t { UpBlockType::CrossAttnUp => "CrossAttnUpBlock2D", UpBlockType::Up => "UpBlock2D" }).collect::<Vec<_>>(),
            "mid_block_type": if self.mid_block { json!("UNetMidBlock2DCrossAttn") } else { Value::Null },
            "layers_per_block": self.layers_per_block, "attention_head_dim": self.attention_heads,
            "cross_attention_dim": self.cross_attention_dim, "norm_num_groups": self.norm_num_groups, "norm_eps": self.norm_eps,
            "flip_sin_to_cos": self.flip_sin_to_cos, "freq_shift": self.freq_shift, "use_linear_projection": self.use_linear_projection,
            "downsample_padding": self.downsample_padding, "mid_block_scale_factor": self.mid_block_scale_factor,
            "resnet_out_scale_factor": self.resnet_out_scale_factor, "time_embedding_dim": self.time_embed_dim,
            "conv_in_kernel": self.conv_in_kernel, "conv_out_kernel": self.conv_out_kernel,
            "act_fn": "silu", "time_embedding_type": "positional", "resnet_time_scale_shift": "default", "transformer_layers_per_block": self.transformer_layers_per_block,
        })
    }
}

/// diffusers' `get_timestep_embedding` (max_period 10000, scale 1) in float32, on the host:
/// GPU `sin` of arguments up to ~1000 rad is not accurate on every vendor, and the schedule's
/// timesteps are known when a plan is built.
pub fn timestep_embedding(
    timesteps: &[f32],
    dim: usize,
    flip_sin_to_cos: bool,
    freq_shift: f32,
) -> Vec<f32> {
    let half = dim / 2;
    let freqs: Vec<f32> = (0..half)
        .map(|i| {
            let exponent = -(10000f64.ln() as f32) * i as f32 / (half as f32 - freq_shift);
            (exponent as f64).exp() as f32
        })
        .collect();
    let mut out = vec![0.0f32; timesteps.len() * dim];
    for (b, &t) in timesteps.iter().enumerate() {
        for (i, &f) in freqs.iter().enumerate() {
            let arg = (t * f) as f64;
            let (s, c) = (arg.sin() as f32, arg.cos() as f32);
            let row = &mut out[b * dim..(b + 1) * dim];
            if flip_sin_to_cos {
                row[i] = c;
                row[half + i] = s;
            } else {
                row[i] = s;
                row[half + i] = c;
            }
        }
    }
    out
}

#[derive(Debug, Clone)]
struct Affine {
    weight: HostTensor,
    bias: Option<HostTensor>,
}

fn take_affine(
    s: &mut TensorStore,
    name: &str,
    w: &[usize],
    bias: Option<usize>,
) -> Result<Affine> {
    Ok(Affine {
        weight: s.take(&format!("{name}.weight"), w)?,
        bias: bias
            .map(|n| s.take(&format!("{name}.bias"), &[n]))
            .transpose()?,
    })
}

/// A bias that diffusers makes optional (`attention_bias`): taken when present.
fn take_optional_bias(s: &mut TensorStore, name: &str, n: usize) -> Result<HostTensor> {
    if s.contains(&format!("{name}.bias")) {
        s.take(&format!("{name}.bias"), &[n])
    } else {
        Ok(HostTensor {
            shape: vec![n],
            data: vec![0.0; n],
        })
    }
}

#[derive(Debug, Clone)]
struct Resnet {
    norm1: Affine,
    conv1: Affine,
    time_emb_proj: Affine,
    norm2: Affine,
    conv2: Affine,
    conv_shortcut: Option<Affine>,
    output_scale_factor: f32,
}

impl Resnet {
    fn load(
        s: &mut TensorStore,
        p: &str,
        cin: usize,
        cout: usize,
        temb: usize,
        output_scale_factor: f32,
    ) -> Result<Self> {
        Ok(Resnet {
            norm1: take_affine(s, &format!("{p}.norm1"), &[cin], Some(cin))?,
            conv1: take_affine(s, &format!("{p}.conv1"), &[cout, cin, 3, 3], Some(cout))?,
            time_emb_proj: take_affine(
                s,
                &format!("{p}.time_emb_proj"),
                &[cout, temb],
                Some(cout),
            )?,
            norm2: take_affine(s, &format!("{p}.norm2"), &[cout], Some(cout))?,
            conv2: take_affine(s, &format!("{p}.conv2"), &[cout, cout, 3, 3], Some(cout))?,
            conv_shortcut: if cin != cout {
                Some(take_affine(
                    s,
                    &format!("{p}.conv_shortcut"),
                    &[cout, cin, 1, 1],
                    Some(cout),
                )?)
            } else {
                None
            },
            output_scale_factor,
        })
    }
}

#[derive(Debug, Clone)]
struct TransformerBlock {
    norm1: Affine,
    /// to_q, to_k, to_v of the self-attention fused into [3C, C].
    attn1_qkv: Affine,
    attn1_out: Affine,
    norm2: Affine,
    attn2_q: Affine,
    /// to_k, to_v of the cross-attention fused into [2C, cross_attention_dim].
    attn2_kv: Affine,
    attn2_out: Affine,
    norm3: Affine,
    ff_proj: Affine,
    ff_out: Affine,
}

#[derive(Debug, Clone)]
struct Transformer {
    heads: usize,
    /// Token width: heads x (channels / heads), as diffusers' blocks build
    /// `Transformer2DModel(heads, channels // heads, in_channels=channels)`; less than the
    /// channels when they are not a multiple of the heads. proj_in maps the channels to it,
    /// proj_out back.
    inner: usize,
    norm: Affine,
    proj_in: Affine,
    blocks: Vec<TransformerBlock>,
    proj_out: Affine,
}

impl Transformer {
    fn load(
        s: &mut TensorStore,
        p: &str,
        c: usize,
        heads: usize,
        layers: usize,
        cfg: &UNetConfig,
    ) -> Result<Self> {
        let dc = cfg.cross_attention_dim;
        let width = heads * (c / heads);
        // (out, in) of a projection: a 1x1 conv or a Linear, the same matrix.
        let proj = |s: &mut TensorStore, n: &str, out: usize, inp: usize| -> Result<Affine> {
            let shape = if cfg.use_linear_projection {
                vec![out, inp]
            } else {
                vec![out, inp, 1, 1]
            };
            let mut a = take_affine(s, &format!("{p}.{n}"), &shape, Some(out))?;
            a.weight.shape = vec![out, inp];
            Ok(a)
        };
        let proj_in = proj(s, "proj_in", width, c)?;
        let proj_out = proj(s, "proj_out", c, width)?;
        let blocks = (0..layers)
            .map(|k| Self::load_block(s, &format!("{p}.transformer_blocks.{k}"), width, dc))
            .collect::<Result<Vec<_>>>()?;
        Ok(Transformer {
            heads,
            inner: width,
            norm: take_affine(s, &format!("{p}.norm"), &[c], Some(c))?,
            proj_in,
            blocks,
            proj_out,
        })
    }

    /// One `BasicTransformerBlock` of token width `c` (`dc`: the context's width).
    fn load_block(s: &mut TensorStore, b: &str, c: usize, dc: usize) -> Result<TransformerBlock> {
        let attn = |s: &mut TensorStore, n: &str, kin: usize| -> Result<(HostTensor, HostTensor)> {
            Ok((
                s.take(&format!("{b}.{n}.weight"), &[c, kin])?,
                take_optional_bias(s, &format!("{b}.{n}"), c)?,
            ))
        };
        let (q1, k1, v1) = (
            attn(s, "attn1.to_q", c)?,
            attn(s, "attn1.to_k", c)?,
            attn(s, "attn1.to_v", c)?,
        );
        let (q2, k2, v2) = (
            attn(s, "attn2.to_q", c)?,
            attn(s, "attn2.to_k", dc)?,
            attn(s, "attn2.to_v", dc)?,
        );
        let inner = 4 * c;
        let block = TransformerBlock {
            norm1: take_affine(s, &format!("{b}.norm1"), &[c], Some(c))?,
            attn1_qkv: Affine {
                weight: concat_rows(&[&q1.0, &k1.0, &v1.0]),
                bias: Some(concat_rows(&[&q1.1, &k1.1, &v1.1])),
            },
            attn1_out: take_affine(s, &format!("{b}.attn1.to_out.0"), &[c, c], Some(c))?,
            norm2: take_affine(s, &format!("{b}.norm2"), &[c], Some(c))?,
            attn2_q: Affine {
                weight: q2.0,
                bias: Some(q2.1),
            },
            attn2_kv: Affine {
                weight: concat_rows(&[&k2.0, &v2.0]),
                bias: Some(concat_rows(&[&k2.1, &v2.1])),
            },
            attn2_out: take_affine(s, &format!("{b}.attn2.to_out.0"), &[c, c], Some(c))?,
            norm3: take_affine(s, &format!("{b}.norm3"), &[c], Some(c))?,
            ff_proj: take_affine(
                s,
                &format!("{b}.ff.net.0.proj"),
                &[2 * inner, c],
                Some(2 * inner),
            )?,
            ff_out: take_affine(s, &format!("{b}.ff.net.2"), &[c, inner], Some(c))?,
        };
        Ok(block)
    }
}

#[derive(Debug, Clone)]
struct Block {
    resnets: Vec<Resnet>,
    attentions: Vec<Transformer>,
    /// Downsample2D / Upsample2D convolution.
    resample: Option<Affine>,
}

/// UNet weights on the host.
#[derive(Debug, Clone)]
pub struct UNet {
    pub config: UNetConfig,
    conv_in: Affine,
    time_linear_1: Affine,
    time_linear_2: Affine,
    down: Vec<Block>,
    mid: Option<Block>,
    up: Vec<Block>,
    norm_out: Affine,
    conv_out: Affine,
}

/// Binds host weights as backend constants. With a cache (denoising), each weight is bound
/// once per graph however many steps use it; without, once per call (single forwards).
struct Bound<'m, B: Backend> {
    be: &'m mut B,
    prefix: &'static str,
    cache: Option<&'m mut HashMap<String, B::Tensor>>,
}

impl<B: Backend> Bound<'_, B> {
    fn w(&mut self, label: &str, t: &HostTensor) -> Result<B::Tensor> {
        let name = format!("{}{label}", self.prefix);
        let Some(cache) = self.cache.as_deref_mut() else {
            return self.be.constant(&name, &t.data, &t.shape);
        };
        if let Some(bound) = cache.get(&name) {
            return Ok(bound.clone());
        }
        let bound = self.be.constant(&name, &t.data, &t.shape)?;
        cache.insert(name, bound.clone());
        Ok(bound)
    }
    fn affine(&mut self, label: &str, a: &Affine) -> Result<(B::Tensor, Option<B::Tensor>)> {
        let w = self.w(&format!("{label}.weight"), &a.weight)?;
        let b = a
            .bias
            .as_ref()
            .map(|b| self.w(&format!("{label}.bias"), b))
            .transpose()?;
        Ok((w, b))
    }
}

impl UNet {
    pub fn from_store(config: UNetConfig, s: &mut TensorStore) -> Result<Self> {
        let c = &config;
        let ch = &c.block_out_channels;
        let n = ch.len();
        let temb = c.time_embed_dim;
        let kin = c.conv_in_kernel;
        let conv_in = take_affine(s, "conv_in", &[ch[0], c.in_channels, kin, kin], Some(ch[0]))?;
        let time_linear_1 = take_affine(s, "time_embedding.linear_1", &[temb, ch[0]], Some(temb))?;
        let time_linear_2 = take_affine(s, "time_embedding.linear_2", &[temb, temb], Some(temb))?;
        let osf = c.resnet_out_scale_factor;
        let mut down = Vec::new();
        let mut out_c = ch[0];
        for (i, t) in c.down_block_types.iter().enumerate() {
            let in_c = out_c;
            out_c = ch[i];
            let mut block = Block {
                resnets: vec![],
                attentions: vec![],
                resample: None,
            };
            for j in 0..c.layers_per_block[i] {
                let p = format!("down_blocks.{i}");
                block.resnets.push(Resnet::load(
                    s,
                    &format!("{p}.resnets.{j}"),
                    if j == 0 { in_c } else { out_c },
                    out_c,
                    temb,
                    osf,
                )?);
                if *t == DownBlockType::CrossAttnDown {
                    block.attentions.push(Transformer::load(
                        s,
                        &format!("{p}.attentions.{j}"),
                        out_c,
                        c.attention_heads[i],
                        c.transformer_layers_per_block[i],
                        c,
                    )?);
                }
            }
            if i + 1 < n {
                block.resample = Some(take_affine(
                    s,
                    &format!("down_blocks.{i}.downsamplers.0.conv"),
                    &[out_c, out_c, 3, 3],
                    Some(out_c),
                )?);
            }
            down.push(block);
        }
        let last = ch[n - 1];
        let mid = if c.mid_block {
            let msf = c.mid_block_scale_factor;
            Some(Block {
                resnets: vec![
                    Resnet::load(s, "mid_block.resnets.0", last, last, temb, msf)?,
                    Resnet::load(s, "mid_block.resnets.1", last, last, temb, msf)?,
                ],
                attentions: vec![Transformer::load(
                    s,
                    "mid_block.attentions.0",
                    last,
                    c.attention_heads[n - 1],
                    c.transformer_layers_per_block[n - 1],
                    c,
                )?],
                resample: None,
            })
        } else {
            None
        };
        let rev: Vec<usize> = ch.iter().rev().copied().collect();
        let rev_heads: Vec<usize> = c.attention_heads.iter().rev().copied().collect();
        let rev_layers: Vec<usize> = c.layers_per_block.iter().rev().copied().collect();
        let rev_transformer_layers: Vec<usize> = c
            .transformer_layers_per_block
            .iter()
            .rev()
            .copied()
            .collect();
        let mut up = Vec::new();
        let mut out_c = rev[0];
        for (i, t) in c.up_block_types.iter().enumerate() {
            let prev_c = out_c;
            out_c = rev[i];
            let in_c = rev[(i + 1).min(n - 1)];
            let layers = rev_layers[i] + 1;
            let p = format!("up_blocks.{i}");
            let mut block = Block {
                resnets: vec![],
                attentions: vec![],
                resample: None,
            };
            for j in 0..layers {
                let skip = if j == layers - 1 { in_c } else { out_c };
                let res_in = if j == 0 { prev_c } else { out_c };
                block.resnets.push(Resnet::load(
                    s,
                    &format!("{p}.resnets.{j}"),
                    res_in + skip,
                    out_c,
                    temb,
                    osf,
                )?);
                if *t == UpBlockType::CrossAttnUp {
                    block.attentions.push(Transformer::load(
                        s,
                        &format!("{p}.attentions.{j}"),
                        out_c,
                        rev_heads[i],
                        rev_transformer_layers[i],
                        c,
                    )?);
                }
            }
            if i + 1 < n {
                block.resample = Some(take_affine(
                    s,
                    &format!("{p}.upsamplers.0.conv"),
                    &[out_c, out_c, 3, 3],
                    Some(out_c),
                )?);
            }
            up.push(block);
        }
        let kout = c.conv_out_kernel;
        let norm_out = take_affine(s, "conv_norm_out", &[ch[0]], Some(ch[0]))?;
        let conv_out = take_affine(
            s,
            "conv_out",
            &[c.out_channels, ch[0], kout, kout],
            Some(c.out_channels),
        )?;
        s.finish()?;
        Ok(UNet {
            config,
            conv_in,
            time_linear_1,
            time_linear_2,
            down,
            mid,
            up,
            norm_out,
            conv_out,
        })
    }

    /// Random weights (tests and benchmarks).
    pub fn random(config: UNetConfig, seed: u32) -> Result<Self> {
        Self::from_store(config, &mut TensorStore::random("random UNet", seed))
    }

    /// Sinusoidal embedding [B, block_out_channels[0]] of the timesteps (the forward's input).
    pub fn timestep_features(&self, timesteps: &[f32]) -> Vec<f32> {
        let c = &self.config;
        timestep_embedding(
            timesteps,
            c.block_out_channels[0],
            c.flip_sin_to_cos,
            c.freq_shift,
        )
    }

    /// `SiLU(time_embedding(features))` [B, time_embed_dim]: what every resnet consumes.
    pub fn time_embedding<B: Backend>(
        &self,
        be: &mut B,
        features: &B::Tensor,
    ) -> Result<B::Tensor> {
        let mut w = Bound {
            be,
            prefix: "unet.",
            cache: None,
        };
        let (w1, b1) = w.affine("time_embedding.linear_1", &self.time_linear_1)?;
        let (w2, b2) = w.affine("time_embedding.linear_2", &self.time_linear_2)?;
        let h = w.be.linear(features, &w1, b1.as_ref(), Activation::Silu)?;
        w.be.linear(&h, &w2, b2.as_ref(), Activation::Silu)
    }

    /// The forward pass: `sample` [B, in, H, W], `timestep_features` [B, C0] (see
    /// [`UNet::timestep_features`]), `context` [B, L, cross_attention_dim]. Returns [B, out, H, W].
    pub fn forward<B: Backend>(
        &self,
        be: &mut B,
        sample: &B::Tensor,
        timestep_features: &B::Tensor,
        context: &B::Tensor,
    ) -> Result<B::Tensor> {
        let temb = self.time_embedding(be, timestep_features)?;
        self.forward_with_time_embedding(be, sample, &temb, context)
    }

    /// The forward pass from a precomputed `SiLU(time embedding)` [B, time_embed_dim].
    pub fn forward_with_time_embedding<B: Backend>(
        &self,
        be: &mut B,
        sample: &B::Tensor,
        temb: &B::Tensor,
        context: &B::Tensor,
    ) -> Result<B::Tensor> {
        let c = &self.config;
        let s = be.shape(sample);
        if s.len() != 4 || s[1] != c.in_channels {
            return Err(Error::Shape {
                what: "UNet sample".into(),
                expected: format!("[B, {}, H, W]", c.in_channels),
                got: format!("{s:?}"),
            });
        }
        let cs = be.shape(context);
        if cs.len() != 3 || cs[0] != s[0] || cs[2] != c.cross_attention_dim {
            return Err(Error::Shape {
                what: "UNet encoder_hidden_states".into(),
                expected: format!("[{}, L, {}]", s[0], c.cross_attention_dim),
                got: format!("{cs:?}"),
            });
        }
        let mut w = Bound {
            be,
            prefix: "unet.",
            cache: None,
        };
        let (wi, bi) = w.affine("conv_in", &self.conv_in)?;
        let h = w.be.conv2d(
            sample,
            &wi,
            Conv2dDesc {
                padding: c.conv_in_kernel / 2,
                bias: bi.as_ref(),
                ..Default::default()
            },
        )?;
        self.walk(
            &mut w,
            h,
            &TimeSource::PerSample(temb),
            &ContextSource::Raw(context),
        )
    }

    /// Per-resnet time projections for every inference timestep, [steps, Cout] each, in the
    /// order the forward pass visits the resnets. They depend only on the weights and the
    /// schedule, so a sampler plan computes them once, on the host, at build.
    pub fn time_tables(&self, timesteps: &[f32]) -> Result<Vec<HostTensor>> {
        let mut cpu = crate::cpu::CpuBackend;
        let features = self.timestep_features(timesteps);
        let f = cpu.constant(
            "t",
            &features,
            &[timesteps.len(), self.config.block_out_channels[0]],
        )?;
        let temb = self.time_embedding(&mut cpu, &f)?;
        let mut tables = Vec::new();
        for r in self.resnets_in_order() {
            let w = cpu.constant(
                "w",
                &r.time_emb_proj.weight.data,
                &r.time_emb_proj.weight.shape,
            )?;
            let b = r
                .time_emb_proj
                .bias
                .as_ref()
                .map(|b| cpu.constant("b", &b.data, &b.shape))
                .transpose()?;
            let t = cpu.linear(&temb, &w, b.as_ref(), Activation::None)?;
            tables.push(HostTensor {
                shape: t.shape.clone(),
                data: t.data.to_vec(),
            });
        }
        Ok(tables)
    }

    fn resnets_in_order(&self) -> Vec<&Resnet> {
        let mid = self.mid.iter().flat_map(|m| m.resnets.iter());
        self.down
            .iter()
            .flat_map(|b| b.resnets.iter())
            .chain(mid)
            .chain(self.up.iter().flat_map(|b| b.resnets.iter()))
            .collect()
    }

    fn transformers_in_order(&self) -> Vec<&Transformer> {
        let mid = self.mid.iter().flat_map(|m| m.attentions.iter());
        self.down
            .iter()
            .flat_map(|b| b.attentions.iter())
            .chain(mid)
            .chain(self.up.iter().flat_map(|b| b.attentions.iter()))
            .collect()
    }

    /// Everything of a denoising step that does not change between steps and candidates,
    /// computed once per inference: the conv_in contribution of the conditioning channels
    /// `cond` [1, 2, H, W] (S_g, T), the cross-attention keys and values of `context`
    /// [1, L, Dc] for every transformer, and the time tables (uploaded).
    pub fn prepare_denoising<B: Backend>(
        &self,
        be: &mut B,
        cond: &B::Tensor,
        context: &B::Tensor,
        tables: &[HostTensor],
    ) -> Result<Denoising<B::Tensor>> {
        let c = &self.config;
        let cs = be.shape(cond);
        if cs.len() != 4 || cs[0] != 1 || cs[1] != c.in_channels - 1 {
            return Err(Error::Shape {
                what: "denoising conditioning".into(),
                expected: format!("[1, {}, H, W]", c.in_channels - 1),
                got: format!("{cs:?}"),
            });
        }
        let mut w = Bound {
            be,
            prefix: "unet.",
            cache: None,
        };
        let (split_x, split_c) = split_input_channels(&self.conv_in.weight, 1);
        let wc = w.w("conv_in.weight.cond", &split_c)?;
        let bias = w.w(
            "conv_in.bias",
            self.conv_in.bias.as_ref().expect("conv_in has a bias"),
        )?;
        let cond_features = w.be.conv2d(
            cond,
            &wc,
            Conv2dDesc {
                padding: c.conv_in_kernel / 2,
                bias: Some(&bias),
                ..Default::default()
            },
        )?;
        let conv_in_x = w.w("conv_in.weight.sample", &split_x)?;
        let mut context_kv = Vec::new();
        // One projection per transformer block, in the order `walk` meets them.
        let blocks = self
            .transformers_in_order()
            .into_iter()
            .flat_map(|t| t.blocks.iter());
        for (i, b) in blocks.enumerate() {
            let (kvw, kvb) = w.affine(&format!("transformer_block{i}.attn2.kv"), &b.attn2_kv)?;
            context_kv.push(w.be.linear(context, &kvw, kvb.as_ref(), Activation::None)?);
        }
        let mut time_tables = Vec::new();
        for (i, t) in tables.iter().enumerate() {
            time_tables.push(w.w(&format!("time_table.{i}"), t)?);
        }
        if time_tables.len() != self.resnets_in_order().len() {
            return Err(Error::InvalidValue {
                what: "time tables".into(),
                detail: format!(
                    "{} tables for {} resnets",
                    time_tables.len(),
                    self.resnets_in_order().len()
                ),
            });
        }
        Ok(Denoising {
            conv_in_x,
            cond_features,
            context_kv,
            time_tables,
            weights: HashMap::new(),
        })
    }

    /// Predicts the noise of `x_t` [K, 1, H, W] at inference step `step` with the prepared
    /// conditioning, which all K candidates share (broadcast, never copied).
    /// The UNet's weights are bound on the first step and reused by every later one (the
    /// cache in `prepared`), so a plan holds one copy of them whatever the step count.
    pub fn denoise<B: Backend>(
        &self,
        be: &mut B,
        x_t: &B::Tensor,
        prepared: &mut Denoising<B::Tensor>,
        step: usize,
    ) -> Result<B::Tensor> {
        let c = &self.config;
        let Denoising {
            conv_in_x,
            cond_features,
            context_kv,
            time_tables,
            weights,
        } = prepared;
        let mut w = Bound {
            be,
            prefix: "unet.",
            cache: Some(weights),
        };
        let h = w.be.conv2d(
            x_t,
            conv_in_x,
            Conv2dDesc {
                padding: c.conv_in_kernel / 2,
                residual: Some(cond_features),
                ..Default::default()
            },
        )?;
        self.walk(
            &mut w,
            h,
            &TimeSource::Table {
                tables: time_tables,
                row: step,
            },
            &ContextSource::Projected(context_kv),
        )
    }

    fn walk<B: Backend>(
        &self,
        w: &mut Bound<'_, B>,
        mut h: B::Tensor,
        time: &TimeSource<'_, B::Tensor>,
        ctx: &ContextSource<'_, B::Tensor>,
    ) -> Result<B::Tensor> {
        let c = &self.config;
        let mut counters = (0usize, 0usize);
        let mut skips = vec![h.clone()];
        for (i, block) in self.down.iter().enumerate() {
            for j in 0..block.resnets.len() {
                h = self.resnet(
                    w,
                    &format!("down_blocks.{i}.resnets.{j}"),
                    &block.resnets[j],
                    &h,
                    time,
                    &mut counters.0,
                )?;
                if let Some(t) = block.attentions.get(j) {
                    h = self.transformer(
                        w,
                        &format!("down_blocks.{i}.attentions.{j}"),
                        t,
                        &h,
                        ctx,
                        &mut counters.1,
                    )?;
                }
                skips.push(h.clone());
            }
            if let Some(conv) = &block.resample {
                let (cw, cb) = w.affine(&format!("down_blocks.{i}.downsamplers.0.conv"), conv)?;
                h = w.be.conv2d(
                    &h,
                    &cw,
                    Conv2dDesc {
                        stride: 2,
                        padding: c.downsample_padding,
                        bias: cb.as_ref(),
                        ..Default::default()
                    },
                )?;
                skips.push(h.clone());
            }
        }
        if let Some(mid) = &self.mid {
            h = self.resnet(
                w,
                "mid_block.resnets.0",
                &mid.resnets[0],
                &h,
                time,
                &mut counters.0,
            )?;
            h = self.transformer(
                w,
                "mid_block.attentions.0",
                &mid.attentions[0],
                &h,
                ctx,
                &mut counters.1,
            )?;
            h = self.resnet(
                w,
                "mid_block.resnets.1",
                &mid.resnets[1],
                &h,
                time,
                &mut counters.0,
            )?;
        }
        for (i, block) in self.up.iter().enumerate() {
            for j in 0..block.resnets.len() {
                let skip = skips.pop().expect("one skip per up-block resnet");
                h = w.be.concat_channels(&h, &skip)?;
                h = self.resnet(
                    w,
                    &format!("up_blocks.{i}.resnets.{j}"),
                    &block.resnets[j],
                    &h,
                    time,
                    &mut counters.0,
                )?;
                if let Some(t) = block.attentions.get(j) {
                    h = self.transformer(
                        w,
                        &format!("up_blocks.{i}.attentions.{j}"),
                        t,
                        &h,
                        ctx,
                        &mut counters.1,
                    )?;
                }
            }
            if let Some(conv) = &block.resample {
                // diffusers upsamples to the next skip's size when the input was not a
                // multiple of 2^levels; that is 2x otherwise.
                let target =
                    w.be.shape(skips.last().expect("skips remain below the last up block"));
                h = w.be.resize_nearest(&h, target[2], target[3])?;
                let (cw, cb) = w.affine(&format!("up_blocks.{i}.upsamplers.0.conv"), conv)?;
                h = w.be.conv2d(
                    &h,
                    &cw,
                    Conv2dDesc {
                        padding: 1,
                        bias: cb.as_ref(),
                        ..Default::default()
                    },
                )?;
            }
        }
        let (nw, nb) = w.affine("conv_norm_out", &self.norm_out)?;
        h = w.be.group_norm(
            &h,
            &nw,
            nb.as_ref().expect("norm bias"),
            c.norm_num_groups,
            c.norm_eps,
            None,
            true,
        )?;
        let (ow, ob) = w.affine("conv_out", &self.conv_out)?;
        w.be.conv2d(
            &h,
            &ow,
            Conv2dDesc {
                padding: c.conv_out_kernel / 2,
                bias: ob.as_ref(),
                ..Default::default()
            },
        )
    }

    fn resnet<B: Backend>(
        &self,
        w: &mut Bound<'_, B>,
        p: &str,
        r: &Resnet,
        x: &B::Tensor,
        time: &TimeSource<'_, B::Tensor>,
        index: &mut usize,
    ) -> Result<B::Tensor> {
        let k = *index;
        *index += 1;
        let c = &self.config;
        let (n1w, n1b) = w.affine(&format!("{p}.norm1"), &r.norm1)?;
        let h = w.be.group_norm(
            x,
            &n1w,
            n1b.as_ref().unwrap(),
            c.norm_num_groups,
            c.norm_eps,
            None,
            true,
        )?;
        let (c1w, c1b) = w.affine(&format!("{p}.conv1"), &r.conv1)?;
        let h = match time {
            TimeSource::PerSample(temb) => {
                let (tw, tb) = w.affine(&format!("{p}.time_emb_proj"), &r.time_emb_proj)?;
                let t = w.be.linear(temb, &tw, tb.as_ref(), Activation::None)?;
                w.be.conv2d(
                    &h,
                    &c1w,
                    Conv2dDesc {
                        padding: 1,
                        bias: c1b.as_ref(),
                        channel_add: Some(&t),
                        ..Default::default()
                    },
                )?
            }
            TimeSource::Table { tables, row } => w.be.conv2d(
                &h,
                &c1w,
                Conv2dDesc {
                    padding: 1,
                    bias: c1b.as_ref(),
                    channel_add: Some(&tables[k]),
                    channel_add_row: Some(*row),
                    ..Default::default()
                },
            )?,
        };
        let (n2w, n2b) = w.affine(&format!("{p}.norm2"), &r.norm2)?;
        let h = w.be.group_norm(
            &h,
            &n2w,
            n2b.as_ref().unwrap(),
            c.norm_num_groups,
            c.norm_eps,
            None,
            true,
        )?;
        let shortcut = match &r.conv_shortcut {
            Some(sc) => {
                let (sw, sb) = w.affine(&format!("{p}.conv_shortcut"), sc)?;
                w.be.conv2d(
                    x,
                    &sw,
                    Conv2dDesc {
                        bias: sb.as_ref(),
                        ..Default::default()
                    },
                )?
            }
            None => x.clone(),
        };
        let (c2w, c2b) = w.affine(&format!("{p}.conv2"), &r.conv2)?;
        w.be.conv2d(
            &h,
            &c2w,
            Conv2dDesc {
                padding: 1,
                bias: c2b.as_ref(),
                residual: Some(&shortcut),
                out_scale: 1.0 / r.output_scale_factor,
                ..Default::default()
            },
        )
    }

    fn transformer<B: Backend>(
        &self,
        w: &mut Bound<'_, B>,
        p: &str,
        t: &Transformer,
        x: &B::Tensor,
        ctx: &ContextSource<'_, B::Tensor>,
        index: &mut usize,
    ) -> Result<B::Tensor> {
        let s = w.be.shape(x);
        let (batch, channels, hw) = (s[0], s[1], s[2] * s[3]);
        // Token width from here to proj_out.
        let ch = t.inner;
        let head_dim = ch / t.heads;
        let attn = AttentionDesc {
            batch,
            heads: t.heads,
            head_dim,
            scale: 1.0 / (head_dim as f32).sqrt(),
        };
        let (nw, nb) = w.affine(&format!("{p}.norm"), &t.norm)?;
        let h = w.be.group_norm(
            x,
            &nw,
            nb.as_ref().unwrap(),
            self.config.norm_num_groups,
            1e-6,
            None,
            false,
        )?;
        let h = w.be.reshape(&h, &[batch, channels, hw])?;
        // proj_in over channels (1x1 conv or Linear, the same matrix), NCHW -> tokens [B, HW, inner].
        let (piw, pib) = w.affine(&format!("{p}.proj_in"), &t.proj_in)?;
        let mut tok = w.be.matmul(
            &h,
            &piw,
            MatmulDesc {
                trans_a: true,
                trans_b: true,
                bias: pib.as_ref(),
                ..Default::default()
            },
        )?;
        for (k, b) in t.blocks.iter().enumerate() {
            // Index of this block among all the UNet's transformer blocks (context_kv).
            let block_index = *index;
            *index += 1;
            let q = format!("{p}.transformer_blocks.{k}");
            let ln = |w: &mut Bound<'_, B>,
                      name: &str,
                      a: &Affine,
                      x: &B::Tensor|
             -> Result<B::Tensor> {
                let (lw, lb) = w.affine(&format!("{q}.{name}"), a)?;
                w.be.layer_norm(x, &lw, lb.as_ref().unwrap(), 1e-5)
            };
            let n = ln(w, "norm1", &b.norm1, &tok)?;
            let (qkv_w, qkv_b) = w.affine(&format!("{q}.attn1.qkv"), &b.attn1_qkv)?;
            let qkv = w.be.linear(&n, &qkv_w, qkv_b.as_ref(), Activation::None)?;
            let view = |offset| SeqView {
                tensor: &qkv,
                len: hw,
                offset,
                row_stride: 3 * ch,
                batch_stride: hw * 3 * ch,
            };
            let a = w.be.attention(view(0), view(ch), view(2 * ch), attn)?;
            let (ow, ob) = w.affine(&format!("{q}.attn1.to_out.0"), &b.attn1_out)?;
            tok =
                w.be.linear_residual(&a, &ow, ob.as_ref(), Activation::None, Some(&tok), None)?;

            let n = ln(w, "norm2", &b.norm2, &tok)?;
            let (qw, qb) = w.affine(&format!("{q}.attn2.to_q"), &b.attn2_q)?;
            let qt = w.be.linear(&n, &qw, qb.as_ref(), Activation::None)?;
            let kv = match ctx {
                ContextSource::Raw(context) => {
                    let (kvw, kvb) = w.affine(&format!("{q}.attn2.kv"), &b.attn2_kv)?;
                    w.be.linear(context, &kvw, kvb.as_ref(), Activation::None)?
                }
                ContextSource::Projected(kvs) => kvs[block_index].clone(),
            };
            let ks = w.be.shape(&kv);
            let ctx_len = ks[1];
            // A single projected context serves every sample of the batch.
            let kv_batch_stride = if ks[0] == 1 { 0 } else { ctx_len * 2 * ch };
            let kv_view = |offset| SeqView {
                tensor: &kv,
                len: ctx_len,
                offset,
                row_stride: 2 * ch,
                batch_stride: kv_batch_stride,
            };
            let a = w.be.attention(
                SeqView::contiguous(&qt, hw, ch),
                kv_view(0),
                kv_view(ch),
                attn,
            )?;
            let (ow, ob) = w.affine(&format!("{q}.attn2.to_out.0"), &b.attn2_out)?;
            tok =
                w.be.linear_residual(&a, &ow, ob.as_ref(), Activation::None, Some(&tok), None)?;

            let n = ln(w, "norm3", &b.norm3, &tok)?;
            let (fw, fb) = w.affine(&format!("{q}.ff.net.0.proj"), &b.ff_proj)?;
            let f = w.be.linear(&n, &fw, fb.as_ref(), Activation::None)?;
            let g = w.be.geglu(&f)?;
            let (ow, ob) = w.affine(&format!("{q}.ff.net.2"), &b.ff_out)?;
            tok =
                w.be.linear_residual(&g, &ow, ob.as_ref(), Activation::None, Some(&tok), None)?;
        }
        // proj_out back to NCHW: out[b, c, p] = W[c, :] . tok[b, p, :] + bias[c] + x[b, c, p].
        let (pow_, pob) = w.affine(&format!("{p}.proj_out"), &t.proj_out)?;
        let residual = w.be.reshape(x, &[batch, channels, hw])?;
        let out = w.be.matmul(
            &pow_,
            &tok,
            MatmulDesc {
                trans_b: true,
                bias: pob.as_ref(),
                row_bias: true,
                residual: Some(&residual),
                ..Default::default()
            },
        )?;
        w.be.reshape(&out, &s)
    }
}

/// Where a resnet's time-embedding addend comes from.
enum TimeSource<'a, T> {
    /// `SiLU(time embedding)` [B, E], projected by each resnet.
    PerSample(&'a T),
    /// Precomputed projections [steps, Cout] per resnet, one row for the whole batch.
    Table { tables: &'a [T], row: usize },
}

/// Where the cross-attention keys and values come from.
enum ContextSource<'a, T> {
    /// encoder_hidden_states [B, L, Dc], projected by each transformer.
    Raw(&'a T),
    /// Keys and values [1 or B, L, 2C] per transformer block, projected once per inference.
    Projected(&'a [T]),
}

/// The step-invariant part of denoising (see [`UNet::prepare_denoising`]).
pub struct Denoising<T> {
    conv_in_x: T,
    cond_features: T,
    context_kv: Vec<T>,
    time_tables: Vec<T>,
    /// The step-shared weights, bound by the first `denoise` (by label).
    weights: HashMap<String, T>,
}

/// Splits an OIHW conv weight along its input channels at `at`.
fn split_input_channels(w: &HostTensor, at: usize) -> (HostTensor, HostTensor) {
    let (o, i, kh, kw) = (w.shape[0], w.shape[1], w.shape[2], w.shape[3]);
    let taps = kh * kw;
    let mut a = Vec::with_capacity(o * at * taps);
    let mut b = Vec::with_capacity(o * (i - at) * taps);
    for oc in 0..o {
        let row = &w.data[oc * i * taps..(oc + 1) * i * taps];
        a.extend_from_slice(&row[..at * taps]);
        b.extend_from_slice(&row[at * taps..]);
    }
    (
        HostTensor {
            shape: vec![o, at, kh, kw],
            data: a,
        },
        HostTensor {
            shape: vec![o, i - at, kh, kw],
            data: b,
        },
    )
}
