//! DINOv2 (HF `Dinov2Model` names and semantics) in candle, at the configured input size
//! (the trained position grid: no interpolation), exact GELU, LayerScale.

use candle_core::{Module, Result, Tensor};
use candle_nn::{conv2d, linear, Conv2d, Conv2dConfig, Linear, VarBuilder};

use crate::layer_norm::LayerNorm;
use embodied_diffusion::model::dinov2::Dinov2Config;

struct Layer {
    norm1: LayerNorm,
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
    ls1: Tensor,
    norm2: LayerNorm,
    fc1: Linear,
    fc2: Linear,
    ls2: Tensor,
}

pub struct Vit {
    config: Dinov2Config,
    cls: Tensor,
    pos: Tensor,
    patch: Conv2d,
    layers: Vec<Layer>,
    norm: LayerNorm,
}

/// Multi-head attention of q [B, Tq, H*dh] over k, v [B, Tk, H*dh].
pub fn attention(q: &Tensor, k: &Tensor, v: &Tensor, heads: usize) -> Result<Tensor> {
    let (b, tq, c) = q.dims3()?;
    let tk = k.dim(1)?;
    let dh = c / heads;
    let split = |x: &Tensor, t: usize| x.reshape((b, t, heads, dh))?.transpose(1, 2)?.contiguous();
    let (q, k, v) = (split(q, tq)?, split(k, tk)?, split(v, tk)?);
    let scores = (q.matmul(&k.t()?)? * (1.0 / (dh as f64).sqrt()))?;
    let p = candle_nn::ops::softmax(&scores, candle_core::D::Minus1)?;
    p.matmul(&v)?.transpose(1, 2)?.reshape((b, tq, c))
}

impl Vit {
    pub fn new(config: &Dinov2Config, vb: VarBuilder) -> Result<Self> {
        let d = config.hidden_size;
        let g = config.image_size / config.patch_size;
        let eps = config.layer_norm_eps as f64;
        let emb = vb.pp("embeddings");
        let cls = emb.get_with_hints(
            (1, 1, d),
            "cls_token",
            candle_nn::Init::Randn {
                mean: 0.0,
                stdev: 0.02,
            },
        )?;
        let pos = emb.get_with_hints(
            (1, 1 + g * g, d),
            "position_embeddings",
            candle_nn::Init::Randn {
                mean: 0.0,
                stdev: 0.02,
            },
        )?;
        let patch = conv2d(
            config.num_channels,
            d,
            config.patch_size,
            Conv2dConfig {
                stride: config.patch_size,
                ..Default::default()
            },
            emb.pp("patch_embeddings").pp("projection"),
        )?;
        let mut layers = Vec::new();
        for i in 0..config.num_hidden_layers {
            let l = vb.pp("encoder").pp("layer").pp(i);
            let a = l.pp("attention");
            let mlp = d * config.mlp_ratio;
            layers.push(Layer {
                norm1: LayerNorm::new(d, eps, l.pp("norm1"))?,
                q: linear(d, d, a.pp("q_proj"))?,
                k: linear(d, d, a.pp("k_proj"))?,
                v: linear(d, d, a.pp("v_proj"))?,
                o: linear(d, d, a.pp("o_proj"))?,
                ls1: l.pp("layer_scale1").get_with_hints(
                    d,
                    "lambda1",
                    candle_nn::Init::Const(1.0),
                )?,
                norm2: LayerNorm::new(d, eps, l.pp("norm2"))?,
                fc1: linear(d, mlp, l.pp("mlp").pp("fc1"))?,
                fc2: linear(mlp, d, l.pp("mlp").pp("fc2"))?,
                ls2: l.pp("layer_scale2").get_with_hints(
                    d,
                    "lambda1",
                    candle_nn::Init::Const(1.0),
                )?,
            });
        }
        let norm = LayerNorm::new(d, eps, vb.pp("layernorm"))?;
        Ok(Vit {
            config: config.clone(),
            cls,
            pos,
            patch,
            layers,
            norm,
        })
    }

    /// last_hidden_state [B, 1 + gh*gw, D] of normalised pixels [B, 3, H, W].
    pub fn forward(&self, pixels: &Tensor) -> Result<Tensor> {
        let b = pixels.dim(0)?;
        let patches = self
            .patch
            .forward(pixels)?
            .flatten_from(2)?
            .transpose(1, 2)?;
        let cls = self.cls.broadcast_as((b, 1, self.config.hidden_size))?;
        let mut x = Tensor::cat(&[&cls, &patches], 1)?.broadcast_add(&self.pos)?;
        let heads = self.config.num_attention_heads;
        for l in &self.layers {
            let h = l.norm1.forward(&x)?;
            let a = attention(
                &l.q.forward(&h)?,
                &l.k.forward(&h)?,
                &l.v.forward(&h)?,
                heads,
            )?;
            x = (x + l.o.forward(&a)?.broadcast_mul(&l.ls1)?)?;
            let h = l.norm2.forward(&x)?;
            let m = l.fc2.forward(&l.fc1.forward(&h)?.gelu_erf()?)?;
            x = (x + m.broadcast_mul(&l.ls2)?)?;
        }
        self.norm.forward(&x)
    }

    /// Patch tokens as a map [B, D, gh, gw] (CLS dropped), what the student consumes.
    pub fn patch_map(tokens: &Tensor, gh: usize, gw: usize) -> Result<Tensor> {
        let (b, t, d) = tokens.dims3()?;
        tokens
            .narrow(1, 1, t - 1)?
            .transpose(1, 2)?
            .reshape((b, d, gh, gw))
    }
}
