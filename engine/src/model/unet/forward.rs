//! The UNet's forward on a backend: the time embedding, one forward, and denoising with the
//! step-invariant work hoisted out of the steps ([`UNet::prepare_denoising`],
//! [`UNet::denoise`]).

use std::collections::HashMap;

use super::blocks::{Affine, Resnet, Transformer, UNet};
use crate::error::{Error, Result};
use crate::ops::{Activation, AttentionDesc, Backend, Conv2dDesc, MatmulDesc, SeqView};
use crate::weights::HostTensor;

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
    pub(super) conv_in_x: T,
    pub(super) cond_features: T,
    pub(super) context_kv: Vec<T>,
    pub(super) time_tables: Vec<T>,
    /// The step-shared weights, bound by the first `denoise` (by label).
    pub(super) weights: HashMap<String, T>,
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
