//! The diffusers `UNet2DConditionModel` subset of `engine/src/model/unet.rs`, in candle,
//! with the same names, channel bookkeeping and numerics.

use candle_core::{Module, Result, Tensor};
use candle_nn::{linear, linear_no_bias, Linear, VarBuilder};

use crate::layer_norm::LayerNorm;

use crate::fused::{group_norm, GroupNorm};
use embodied_diffusion::model::unet::{DownBlockType, UNetConfig, UpBlockType};

use crate::vit::attention;

struct Resnet {
    norm1: GroupNorm,
    conv1: crate::conv::Conv,
    time_emb_proj: Linear,
    norm2: GroupNorm,
    conv2: crate::conv::Conv,
    shortcut: Option<crate::conv::Conv>,
    output_scale_factor: f64,
}

impl Resnet {
    fn new(cin: usize, cout: usize, cfg: &UNetConfig, osf: f32, vb: VarBuilder) -> Result<Self> {
        let (g, eps) = (cfg.norm_num_groups, cfg.norm_eps as f64);
        Ok(Resnet {
            norm1: group_norm(g, cin, eps, vb.pp("norm1"))?,
            conv1: crate::conv::conv(cin, cout, 3, 1, 1, vb.pp("conv1"))?,
            time_emb_proj: linear(cfg.time_embed_dim, cout, vb.pp("time_emb_proj"))?,
            norm2: group_norm(g, cout, eps, vb.pp("norm2"))?,
            conv2: crate::conv::conv(cout, cout, 3, 1, 1, vb.pp("conv2"))?,
            shortcut: if cin != cout {
                Some(crate::conv::conv(
                    cin,
                    cout,
                    1,
                    1,
                    0,
                    vb.pp("conv_shortcut"),
                )?)
            } else {
                None
            },
            output_scale_factor: osf as f64,
        })
    }

    /// `temb` is SiLU(time embedding) [B, E].
    fn forward(&self, x: &Tensor, temb: &Tensor) -> Result<Tensor> {
        let h = self.conv1.forward(&self.norm1.forward_silu(x)?)?;
        let t = self
            .time_emb_proj
            .forward(temb)?
            .unsqueeze(2)?
            .unsqueeze(3)?;
        let h = h.broadcast_add(&t)?;
        let h = self.conv2.forward(&self.norm2.forward_silu(&h)?)?;
        let shortcut = match &self.shortcut {
            Some(s) => s.forward(x)?,
            None => x.clone(),
        };
        (h + shortcut)? / self.output_scale_factor
    }
}

struct Transformer {
    heads: usize,
    norm: GroupNorm,
    proj_in: crate::conv::Conv,
    norm1: LayerNorm,
    attn1: [Linear; 3],
    attn1_out: Linear,
    norm2: LayerNorm,
    attn2: [Linear; 3],
    attn2_out: Linear,
    norm3: LayerNorm,
    ff_proj: Linear,
    ff_out: Linear,
    proj_out: crate::conv::Conv,
}

impl Transformer {
    fn new(c: usize, heads: usize, cfg: &UNetConfig, vb: VarBuilder) -> Result<Self> {
        assert!(
            !cfg.use_linear_projection,
            "the presets use 1x1 conv projections"
        );
        let dc = cfg.cross_attention_dim;
        let b = vb.pp("transformer_blocks").pp(0);
        let (a1, a2) = (b.pp("attn1"), b.pp("attn2"));
        let inner = 4 * c;
        Ok(Transformer {
            heads,
            norm: group_norm(cfg.norm_num_groups, c, 1e-6, vb.pp("norm"))?,
            proj_in: crate::conv::conv(c, c, 1, 1, 0, vb.pp("proj_in"))?,
            norm1: LayerNorm::new(c, 1e-5, b.pp("norm1"))?,
            attn1: [
                linear_no_bias(c, c, a1.pp("to_q"))?,
                linear_no_bias(c, c, a1.pp("to_k"))?,
                linear_no_bias(c, c, a1.pp("to_v"))?,
            ],
            attn1_out: linear(c, c, a1.pp("to_out").pp(0))?,
            norm2: LayerNorm::new(c, 1e-5, b.pp("norm2"))?,
            attn2: [
                linear_no_bias(c, c, a2.pp("to_q"))?,
                linear_no_bias(dc, c, a2.pp("to_k"))?,
                linear_no_bias(dc, c, a2.pp("to_v"))?,
            ],
            attn2_out: linear(c, c, a2.pp("to_out").pp(0))?,
            norm3: LayerNorm::new(c, 1e-5, b.pp("norm3"))?,
            ff_proj: linear(c, 2 * inner, b.pp("ff").pp("net").pp(0).pp("proj"))?,
            ff_out: linear(inner, c, b.pp("ff").pp("net").pp(2))?,
            proj_out: crate::conv::conv(c, c, 1, 1, 0, vb.pp("proj_out"))?,
        })
    }

    fn forward(&self, x: &Tensor, context: &Tensor) -> Result<Tensor> {
        let (b, c, h, w) = x.dims4()?;
        let t = self.proj_in.forward(&self.norm.forward(x)?)?;
        let mut tok = t.reshape((b, c, h * w))?.transpose(1, 2)?.contiguous()?;
        let n = self.norm1.forward(&tok)?;
        let a = attention(
            &self.attn1[0].forward(&n)?,
            &self.attn1[1].forward(&n)?,
            &self.attn1[2].forward(&n)?,
            self.heads,
        )?;
        tok = (self.attn1_out.forward(&a)? + tok)?;
        let n = self.norm2.forward(&tok)?;
        let a = attention(
            &self.attn2[0].forward(&n)?,
            &self.attn2[1].forward(context)?,
            &self.attn2[2].forward(context)?,
            self.heads,
        )?;
        tok = (self.attn2_out.forward(&a)? + tok)?;
        let n = self.norm3.forward(&tok)?;
        let f = self.ff_proj.forward(&n)?;
        let half = f.dim(2)? / 2;
        let g = (f.narrow(2, 0, half)? * f.narrow(2, half, half)?.gelu_erf()?)?;
        tok = (self.ff_out.forward(&g)? + tok)?;
        let out = tok.transpose(1, 2)?.reshape((b, c, h, w))?;
        self.proj_out.forward(&out)? + x
    }
}

struct Block {
    resnets: Vec<Resnet>,
    attentions: Vec<Transformer>,
    resample: Option<crate::conv::Conv>,
}

pub struct UNet {
    config: UNetConfig,
    conv_in: crate::conv::Conv,
    time_1: Linear,
    time_2: Linear,
    down: Vec<Block>,
    mid: Option<(Resnet, Transformer, Resnet)>,
    up: Vec<Block>,
    norm_out: GroupNorm,
    conv_out: crate::conv::Conv,
}

impl UNet {
    pub fn new(cfg: &UNetConfig, vb: VarBuilder) -> Result<Self> {
        let ch = &cfg.block_out_channels;
        let n = ch.len();
        let osf = cfg.resnet_out_scale_factor;
        let conv_in = crate::conv::conv(
            cfg.in_channels,
            ch[0],
            cfg.conv_in_kernel,
            1,
            cfg.conv_in_kernel / 2,
            vb.pp("conv_in"),
        )?;
        let time_1 = linear(
            ch[0],
            cfg.time_embed_dim,
            vb.pp("time_embedding").pp("linear_1"),
        )?;
        let time_2 = linear(
            cfg.time_embed_dim,
            cfg.time_embed_dim,
            vb.pp("time_embedding").pp("linear_2"),
        )?;
        let mut down = Vec::new();
        let mut out_c = ch[0];
        for (i, t) in cfg.down_block_types.iter().enumerate() {
            let in_c = out_c;
            out_c = ch[i];
            let p = vb.pp("down_blocks").pp(i);
            let mut block = Block {
                resnets: vec![],
                attentions: vec![],
                resample: None,
            };
            for j in 0..cfg.layers_per_block[i] {
                block.resnets.push(Resnet::new(
                    if j == 0 { in_c } else { out_c },
                    out_c,
                    cfg,
                    osf,
                    p.pp("resnets").pp(j),
                )?);
                if *t == DownBlockType::CrossAttnDown {
                    block.attentions.push(Transformer::new(
                        out_c,
                        cfg.attention_heads[i],
                        cfg,
                        p.pp("attentions").pp(j),
                    )?);
                }
            }
            if i + 1 < n {
                block.resample = Some(crate::conv::conv(
                    out_c,
                    out_c,
                    3,
                    2,
                    cfg.downsample_padding,
                    p.pp("downsamplers").pp(0).pp("conv"),
                )?);
            }
            down.push(block);
        }
        let last = ch[n - 1];
        let mid = if cfg.mid_block {
            let m = vb.pp("mid_block");
            let msf = cfg.mid_block_scale_factor;
            Some((
                Resnet::new(last, last, cfg, msf, m.pp("resnets").pp(0))?,
                Transformer::new(
                    last,
                    cfg.attention_heads[n - 1],
                    cfg,
                    m.pp("attentions").pp(0),
                )?,
                Resnet::new(last, last, cfg, msf, m.pp("resnets").pp(1))?,
            ))
        } else {
            None
        };
        let rev: Vec<usize> = ch.iter().rev().copied().collect();
        let mut up = Vec::new();
        let mut out_c = rev[0];
        for (i, t) in cfg.up_block_types.iter().enumerate() {
            let prev_c = out_c;
            out_c = rev[i];
            let in_c = rev[(i + 1).min(n - 1)];
            let layers = cfg.layers_per_block[n - 1 - i] + 1;
            let heads = cfg.attention_heads[n - 1 - i];
            let p = vb.pp("up_blocks").pp(i);
            let mut block = Block {
                resnets: vec![],
                attentions: vec![],
                resample: None,
            };
            for j in 0..layers {
                let skip = if j == layers - 1 { in_c } else { out_c };
                let res_in = if j == 0 { prev_c } else { out_c };
                block.resnets.push(Resnet::new(
                    res_in + skip,
                    out_c,
                    cfg,
                    osf,
                    p.pp("resnets").pp(j),
                )?);
                if *t == UpBlockType::CrossAttnUp {
                    block.attentions.push(Transformer::new(
                        out_c,
                        heads,
                        cfg,
                        p.pp("attentions").pp(j),
                    )?);
                }
            }
            if i + 1 < n {
                block.resample = Some(crate::conv::conv(
                    out_c,
                    out_c,
                    3,
                    1,
                    1,
                    p.pp("upsamplers").pp(0).pp("conv"),
                )?);
            }
            up.push(block);
        }
        let norm_out = group_norm(
            cfg.norm_num_groups,
            ch[0],
            cfg.norm_eps as f64,
            vb.pp("conv_norm_out"),
        )?;
        let conv_out = crate::conv::conv(
            ch[0],
            cfg.out_channels,
            cfg.conv_out_kernel,
            1,
            cfg.conv_out_kernel / 2,
            vb.pp("conv_out"),
        )?;
        Ok(UNet {
            config: cfg.clone(),
            conv_in,
            time_1,
            time_2,
            down,
            mid,
            up,
            norm_out,
            conv_out,
        })
    }

    /// `sample` [B, in, H, W], `timestep_features` [B, C0] (the engine's sinusoidal
    /// embedding of the timesteps), `context` [B, L, Dc] -> [B, out, H, W].
    pub fn forward(
        &self,
        sample: &Tensor,
        timestep_features: &Tensor,
        context: &Tensor,
    ) -> Result<Tensor> {
        let temb = self
            .time_2
            .forward(&self.time_1.forward(timestep_features)?.silu()?)?
            .silu()?;
        let mut h = self.conv_in.forward(sample)?;
        let mut skips = vec![h.clone()];
        for b in &self.down {
            for (j, r) in b.resnets.iter().enumerate() {
                h = r.forward(&h, &temb)?;
                if let Some(t) = b.attentions.get(j) {
                    h = t.forward(&h, context)?;
                }
                skips.push(h.clone());
            }
            if let Some(conv) = &b.resample {
                h = conv.forward(&h)?;
                skips.push(h.clone());
            }
        }
        if let Some((r0, t, r1)) = &self.mid {
            h = r1.forward(&t.forward(&r0.forward(&h, &temb)?, context)?, &temb)?;
        }
        for b in &self.up {
            for (j, r) in b.resnets.iter().enumerate() {
                let skip = skips.pop().expect("one skip per up-block resnet");
                h = r.forward(&Tensor::cat(&[&h, &skip], 1)?, &temb)?;
                if let Some(t) = b.attentions.get(j) {
                    h = t.forward(&h, context)?;
                }
            }
            if let Some(conv) = &b.resample {
                let target = skips.last().expect("skips remain below the last up block");
                h = conv.forward(&h.upsample_nearest2d(target.dim(2)?, target.dim(3)?)?)?;
            }
        }
        self.conv_out.forward(&self.norm_out.forward_silu(&h)?)
    }

    pub fn config(&self) -> &UNetConfig {
        &self.config
    }
}
