//! The UNet's weights on the host, by block: affine layers, resnets, transformers, the
//! down / mid / up blocks, loaded from diffusers' tensor names with every shape checked.

use super::config::{DownBlockType, UNetConfig, UpBlockType};
use crate::error::Result;
use crate::model::concat_rows;
use crate::weights::{HostTensor, TensorStore};

#[derive(Debug, Clone)]
pub(super) struct Affine {
    pub(super) weight: HostTensor,
    pub(super) bias: Option<HostTensor>,
}

pub(super) fn take_affine(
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
pub(super) fn take_optional_bias(s: &mut TensorStore, name: &str, n: usize) -> Result<HostTensor> {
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
pub(super) struct Resnet {
    pub(super) norm1: Affine,
    pub(super) conv1: Affine,
    pub(super) time_emb_proj: Affine,
    pub(super) norm2: Affine,
    pub(super) conv2: Affine,
    pub(super) conv_shortcut: Option<Affine>,
    pub(super) output_scale_factor: f32,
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
pub(super) struct TransformerBlock {
    pub(super) norm1: Affine,
    /// to_q, to_k, to_v of the self-attention fused into [3C, C].
    pub(super) attn1_qkv: Affine,
    pub(super) attn1_out: Affine,
    pub(super) norm2: Affine,
    pub(super) attn2_q: Affine,
    /// to_k, to_v of the cross-attention fused into [2C, cross_attention_dim].
    pub(super) attn2_kv: Affine,
    pub(super) attn2_out: Affine,
    pub(super) norm3: Affine,
    pub(super) ff_proj: Affine,
    pub(super) ff_out: Affine,
}

#[derive(Debug, Clone)]
pub(super) struct Transformer {
    pub(super) heads: usize,
    /// Token width: heads x (channels / heads), as diffusers' blocks build
    /// `Transformer2DModel(heads, channels // heads, in_channels=channels)`; less than the
    /// channels when they are not a multiple of the heads. proj_in maps the channels to it,
    /// proj_out back.
    pub(super) inner: usize,
    pub(super) norm: Affine,
    pub(super) proj_in: Affine,
    pub(super) blocks: Vec<TransformerBlock>,
    pub(super) proj_out: Affine,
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
pub(super) struct Block {
    pub(super) resnets: Vec<Resnet>,
    pub(super) attentions: Vec<Transformer>,
    /// Downsample2D / Upsample2D convolution.
    pub(super) resample: Option<Affine>,
}

/// UNet weights on the host.
#[derive(Debug, Clone)]
pub struct UNet {
    pub config: UNetConfig,
    pub(super) conv_in: Affine,
    pub(super) time_linear_1: Affine,
    pub(super) time_linear_2: Affine,
    pub(super) down: Vec<Block>,
    pub(super) mid: Option<Block>,
    pub(super) up: Vec<Block>,
    pub(super) norm_out: Affine,
    pub(super) conv_out: Affine,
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

}
