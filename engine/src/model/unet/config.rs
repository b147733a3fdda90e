//! The UNet's diffusers config: block types, sizes and options, read from and written to
//! diffusers' JSON, every unsupported option refused by name.

use serde_json::{json, Value};

use crate::error::{Error, Result};
use crate::model::config::Json;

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
