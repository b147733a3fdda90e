//! The operations a network is written in, one trait every backend implements.

use super::desc::*;
use super::shapes::shape_err;
use crate::error::Result;
use crate::uniforms::{GoalParams};

/// The operations a network is written in. `gpu::Graph` records them into a plan;
/// `cpu::CpuBackend` evaluates them at once with the kernels' CPU mirrors.
pub trait Backend {
    type Tensor: Clone;

    fn shape(&self, t: &Self::Tensor) -> Vec<usize>;
    /// A constant tensor (weights); uploaded once when the plan is built.
    fn constant(&mut self, label: &str, data: &[f32], shape: &[usize]) -> Result<Self::Tensor>;
    /// Same data, new shape (same element count): free on both backends.
    fn reshape(&mut self, t: &Self::Tensor, shape: &[usize]) -> Result<Self::Tensor>;

    fn matmul(
        &mut self,
        a: &Self::Tensor,
        b: &Self::Tensor,
        d: MatmulDesc<'_, Self::Tensor>,
    ) -> Result<Self::Tensor>;
    fn layer_norm(
        &mut self,
        x: &Self::Tensor,
        weight: &Self::Tensor,
        bias: &Self::Tensor,
        eps: f32,
    ) -> Result<Self::Tensor>;
    #[allow(clippy::too_many_arguments)]
    fn group_norm(
        &mut self,
        x: &Self::Tensor,
        weight: &Self::Tensor,
        bias: &Self::Tensor,
        groups: usize,
        eps: f32,
        film: Option<&Self::Tensor>,
        silu: bool,
    ) -> Result<Self::Tensor>;
    fn attention(
        &mut self,
        q: SeqView<'_, Self::Tensor>,
        k: SeqView<'_, Self::Tensor>,
        v: SeqView<'_, Self::Tensor>,
        d: AttentionDesc,
    ) -> Result<Self::Tensor>;
    fn conv2d(
        &mut self,
        x: &Self::Tensor,
        weight: &Self::Tensor,
        d: Conv2dDesc<'_, Self::Tensor>,
    ) -> Result<Self::Tensor>;
    fn resize_nearest(
        &mut self,
        x: &Self::Tensor,
        out_h: usize,
        out_w: usize,
    ) -> Result<Self::Tensor>;
    fn resize_bicubic(
        &mut self,
        x: &Self::Tensor,
        out_h: usize,
        out_w: usize,
    ) -> Result<Self::Tensor>;
    fn unary(&mut self, x: &Self::Tensor, act: Activation) -> Result<Self::Tensor>;
    fn binary(&mut self, a: &Self::Tensor, b: &Self::Tensor, op: BinaryOp) -> Result<Self::Tensor>;
    fn geglu(&mut self, x: &Self::Tensor) -> Result<Self::Tensor>;
    fn concat_channels(&mut self, a: &Self::Tensor, b: &Self::Tensor) -> Result<Self::Tensor>;
    fn vit_tokens(
        &mut self,
        patches: &Self::Tensor,
        cls: &Self::Tensor,
        pos: &Self::Tensor,
    ) -> Result<Self::Tensor>;
    fn vit_patch_map(
        &mut self,
        tokens: &Self::Tensor,
        gh: usize,
        gw: usize,
    ) -> Result<Self::Tensor>;
    /// `x * (1 + gamma) + beta` per (sample, channel), `film` = [B, 2C].
    fn film(&mut self, x: &Self::Tensor, film: &Self::Tensor) -> Result<Self::Tensor>;
    fn transpose(&mut self, x: &Self::Tensor) -> Result<Self::Tensor>;
    fn softmax_centroid(
        &mut self,
        x: &Self::Tensor,
        temperature: f32,
    ) -> Result<(Self::Tensor, Self::Tensor)>;
    /// Standard normal noise of `shape` keyed by (seed, stream, element).
    fn sample_noise(
        &mut self,
        shape: &[usize],
        seed: &Self::Tensor,
        stream: u32,
    ) -> Result<Self::Tensor>;
    /// Goal selection on a traversability map [1, 1, H, W] for a request
    /// [`GOAL_REQUEST_FLOATS`] ([`GoalRequest::to_floats`]): returns [4] = (x, y, score,
    /// source: 0 chosen, 1 the caller's cell, 2 moved from the hint).
    fn select_goal(
        &mut self,
        traversability: &Self::Tensor,
        request: &Self::Tensor,
        p: &GoalParams,
    ) -> Result<Self::Tensor>;
    /// Conditioning [1, 2, H, W]: Gaussian blobs at the request's start and the goal, then
    /// the map itself, each times the request's gain.
    fn start_goal_map(
        &mut self,
        traversability: &Self::Tensor,
        request: &Self::Tensor,
        goal: &Self::Tensor,
        p: &GoalParams,
    ) -> Result<Self::Tensor>;
    /// One sampler step (see `shaders/sampler.wgsl`).
    fn scheduler_step(
        &mut self,
        x: &Self::Tensor,
        model: &Self::Tensor,
        model_offset: usize,
        noise: Noise<'_, Self::Tensor>,
        coefficients: &Self::Tensor,
        step: usize,
    ) -> Result<Self::Tensor>;

    /// `x @ weight^T + bias` over the last dim of x ([..., K] -> [..., N]), PyTorch `Linear`
    /// layout (weight [N, K]); rows of all leading dims form one GEMM.
    fn linear(
        &mut self,
        x: &Self::Tensor,
        weight: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        act: Activation,
    ) -> Result<Self::Tensor> {
        self.linear_residual(x, weight, bias, act, None, None)
    }

    /// `residual + scale * act(x @ weight^T + bias)`.
    fn linear_residual(
        &mut self,
        x: &Self::Tensor,
        weight: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        act: Activation,
        residual: Option<&Self::Tensor>,
        scale: Option<&Self::Tensor>,
    ) -> Result<Self::Tensor> {
        let shape = self.shape(x);
        let k = *shape
            .last()
            .ok_or_else(|| shape_err("linear input", "[..., K]", &shape))?;
        let rows: usize = shape[..shape.len() - 1].iter().product();
        let n = self.shape(weight)[0];
        let x2 = self.reshape(x, &[rows, k])?;
        let r2 = match residual {
            Some(r) => Some(self.reshape(r, &[rows, n])?),
            None => None,
        };
        let y = self.matmul(
            &x2,
            weight,
            MatmulDesc {
                trans_b: true,
                bias,
                row_bias: false,
                act,
                residual: r2.as_ref(),
                scale,
                ..Default::default()
            },
        )?;
        let mut out = shape.clone();
        *out.last_mut().unwrap() = n;
        self.reshape(&y, &out)
    }
}
