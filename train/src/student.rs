//! The student (adapter, state encoder, FiLM, state-modulated decoder) in candle, exactly
//! as `engine/src/model/STUDENT.md` specifies it.

use candle_core::{Module, Result, Tensor};
use candle_nn::{linear, Linear, VarBuilder};

use crate::fused::{group_norm, GroupNorm};
use embodied_diffusion::model::student::{StudentConfig, STATE_DIM};

struct AdapterBlock {
    norm1: GroupNorm,
    conv1: crate::conv::Conv,
    norm2: GroupNorm,
    conv2: crate::conv::Conv,
}

struct Stage {
    conv: crate::conv::Conv,
    film: Linear,
    norm: GroupNorm,
}

pub struct Student {
    config: StudentConfig,
    proj: crate::conv::Conv,
    blocks: Vec<AdapterBlock>,
    fc1: Linear,
    fc2: Linear,
    film: Linear,
    stages: Vec<Stage>,
    out: crate::conv::Conv,
}

pub struct StudentOutput {
    /// [B, 1, M, M] in (0, 1).
    pub traversability: Tensor,
    /// Pre-sigmoid logits of the same.
    pub logits: Tensor,
    /// [B, h*w, C].
    pub z_film: Tensor,
}

/// x * (1 + gamma) + beta with gamma, beta [B, C] per sample and channel.
pub fn film(x: &Tensor, gamma_beta: &Tensor, c: usize) -> Result<Tensor> {
    let b = x.dim(0)?;
    let gamma = gamma_beta.narrow(1, 0, c)?.reshape((b, c, 1, 1))?;
    let beta = gamma_beta.narrow(1, c, c)?.reshape((b, c, 1, 1))?;
    x.broadcast_mul(&(gamma + 1.0)?)?.broadcast_add(&beta)
}

impl Student {
    pub fn new(
        config: &StudentConfig,
        d: usize,
        grid: (usize, usize),
        vb: VarBuilder,
    ) -> Result<Self> {
        let (c, e, g, eps) = (
            config.channels,
            config.state_dim,
            config.norm_groups,
            config.norm_eps as f64,
        );
        let proj = crate::conv::conv(d, c, 1, 1, 0, vb.pp("adapter").pp("proj"))?;
        let mut blocks = Vec::new();
        for i in 0..config.adapter_blocks {
            let p = vb.pp("adapter").pp("blocks").pp(i);
            blocks.push(AdapterBlock {
                norm1: group_norm(g, c, eps, p.pp("norm1"))?,
                conv1: crate::conv::conv(c, c, 3, 1, 1, p.pp("conv1"))?,
                norm2: group_norm(g, c, eps, p.pp("norm2"))?,
                conv2: crate::conv::conv(c, c, 3, 1, 1, p.pp("conv2"))?,
            });
        }
        let fc1 = linear(STATE_DIM, e, vb.pp("state").pp("fc1"))?;
        let fc2 = linear(e, e, vb.pp("state").pp("fc2"))?;
        let film = linear(e, 2 * c, vb.pp("film"))?;
        let stages_n = config.stages_for(grid.0, grid.1);
        assert_eq!(
            stages_n,
            config.decoder_channels.len(),
            "validated by the engine's NetworkConfig"
        );
        let mut stages = Vec::new();
        let mut cin = c;
        for (j, &cj) in config.decoder_channels.iter().enumerate() {
            let p = vb.pp("decoder").pp("stages").pp(j);
            stages.push(Stage {
                conv: crate::conv::conv(cin, cj, 3, 1, 1, p.pp("conv"))?,
                film: linear(e, 2 * cj, p.pp("film"))?,
                norm: group_norm(g, cj, eps, p.pp("norm"))?,
            });
            cin = cj;
        }
        let out = crate::conv::conv(cin, 1, 1, 1, 0, vb.pp("decoder").pp("out"))?;
        Ok(Student {
            config: config.clone(),
            proj,
            blocks,
            fc1,
            fc2,
            film,
            stages,
            out,
        })
    }

    /// `features` [B, D, h, w], normalised `state` [B, 6].
    pub fn forward(&self, features: &Tensor, state: &Tensor) -> Result<StudentOutput> {
        let c = self.config.channels;
        let mut f = self.proj.forward(features)?;
        for b in &self.blocks {
            let h = b.conv1.forward(&b.norm1.forward_silu(&f)?)?;
            f = (b.conv2.forward(&b.norm2.forward_silu(&h)?)? + f)?;
        }
        let e = self
            .fc2
            .forward(&self.fc1.forward(state)?.silu()?)?
            .silu()?;
        let modulated = film(&f, &self.film.forward(&e)?, c)?;
        let (bsz, _, gh, gw) = modulated.dims4()?;
        let z_film = modulated
            .reshape((bsz, c, gh * gw))?
            .transpose(1, 2)?
            .contiguous()?;
        let mut x = modulated;
        for st in &self.stages {
            let (h, w) = (x.dim(2)? * 2, x.dim(3)? * 2);
            x = st.conv.forward(&x.upsample_nearest2d(h, w)?)?;
            let cj = x.dim(1)?;
            x = film(&st.norm.forward(&x)?, &st.film.forward(&e)?, cj)?.silu()?;
        }
        assert_eq!(
            x.dim(2)?,
            self.config.map_size,
            "grids that need the bicubic resize are not trained here"
        );
        let logits = self.out.forward(&x)?;
        Ok(StudentOutput {
            traversability: candle_nn::ops::sigmoid(&logits)?,
            logits,
            z_film,
        })
    }
}
