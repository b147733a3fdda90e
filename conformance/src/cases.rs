//! Op cases shared by the GPU and the native conformance tests: each case builds its random
//! inputs and records itself on any backend, so both tests run the very same op.

use embodied_diffusion::ops::{
    Activation, AttentionDesc, Backend, Conv2dDesc, MatmulDesc, SeqView,
};
use embodied_diffusion::Result;

use crate::Input;

/// `epilogue(0.75 * op(A) op(B))` with every epilogue option.
#[derive(Clone, Copy, Debug)]
pub struct MatmulCase {
    pub batch: usize,
    pub a_batched: bool,
    pub b_batched: bool,
    pub row_bias: bool,
    pub m: usize,
    pub n: usize,
    pub k: usize,
    pub trans_a: bool,
    pub trans_b: bool,
    pub bias: bool,
    pub act: Activation,
    pub residual: bool,
    pub scale: bool,
}

impl MatmulCase {
    pub const BASE: MatmulCase = MatmulCase {
        batch: 1,
        a_batched: true,
        b_batched: false,
        row_bias: false,
        m: 64,
        n: 64,
        k: 16,
        trans_a: false,
        trans_b: false,
        bias: false,
        act: Activation::None,
        residual: false,
        scale: false,
    };

    /// a, b, bias, scale, residual.
    pub fn inputs(&self, seed: u32) -> Vec<Input> {
        let a2 = if self.trans_a {
            [self.k, self.m]
        } else {
            [self.m, self.k]
        };
        let b2 = if self.trans_b {
            [self.n, self.k]
        } else {
            [self.k, self.n]
        };
        let lead = |batched: bool| if batched { vec![self.batch] } else { vec![] };
        vec![
            Input::randn(
                "a",
                &[lead(self.a_batched), a2.to_vec()].concat(),
                seed,
                0,
                1.0,
            ),
            Input::randn(
                "b",
                &[lead(self.b_batched), b2.to_vec()].concat(),
                seed,
                1,
                1.0,
            ),
            Input::randn(
                "bias",
                &[if self.row_bias { self.m } else { self.n }],
                seed,
                2,
                1.0,
            ),
            Input::randn("scale", &[self.n], seed, 3, 1.0),
            Input::randn("residual", &[self.batch, self.m, self.n], seed, 4, 1.0),
        ]
    }

    pub fn run<B: Backend>(&self, be: &mut B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        let d = MatmulDesc {
            trans_a: self.trans_a,
            trans_b: self.trans_b,
            alpha: 0.75,
            bias: self.bias.then_some(&x[2]),
            row_bias: self.row_bias,
            act: self.act,
            residual: self.residual.then_some(&x[4]),
            scale: self.scale.then_some(&x[3]),
        };
        Ok(vec![be.matmul(&x[0], &x[1], d)?])
    }
}

/// Multi-head attention over contiguous, fused or broadcast operands.
#[derive(Clone, Copy, Debug)]
pub struct AttentionCase {
    pub batch: usize,
    pub heads: usize,
    pub head_dim: usize,
    pub q_len: usize,
    pub kv_len: usize,
    /// Q, K and V as slices of one fused [B, L, 3 * width] projection (self-attention).
    pub fused_qkv: bool,
    /// One context broadcast over the batch (batch stride 0).
    pub broadcast_kv: bool,
}

impl AttentionCase {
    pub const BASE: AttentionCase = AttentionCase {
        batch: 1,
        heads: 1,
        head_dim: 8,
        q_len: 1,
        kv_len: 1,
        fused_qkv: false,
        broadcast_kv: false,
    };

    /// The fused projection, or q, k, v; queries and keys of standard deviation `qk_scale`.
    pub fn inputs(&self, seed: u32, qk_scale: f32) -> Vec<Input> {
        let width = self.heads * self.head_dim;
        let kv_batch = if self.broadcast_kv { 1 } else { self.batch };
        if self.fused_qkv {
            return vec![Input::randn(
                "qkv",
                &[self.batch, self.q_len, 3 * width],
                seed,
                0,
                qk_scale,
            )];
        }
        vec![
            Input::randn("q", &[self.batch, self.q_len, width], seed, 0, qk_scale),
            Input::randn("k", &[kv_batch, self.kv_len, width], seed, 1, qk_scale),
            Input::randn("v", &[kv_batch, self.kv_len, width], seed, 2, 1.0),
        ]
    }

    pub fn run<B: Backend>(&self, be: &mut B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        let c = self;
        let width = c.heads * c.head_dim;
        let d = AttentionDesc {
            batch: c.batch,
            heads: c.heads,
            head_dim: c.head_dim,
            scale: 1.0 / (c.head_dim as f32).sqrt(),
        };
        if c.fused_qkv {
            let view = |offset| SeqView {
                tensor: &x[0],
                len: c.q_len,
                offset,
                row_stride: 3 * width,
                batch_stride: c.q_len * 3 * width,
            };
            return Ok(vec![be.attention(
                view(0),
                view(width),
                view(2 * width),
                d,
            )?]);
        }
        let kv = |t| SeqView {
            tensor: t,
            len: c.kv_len,
            offset: 0,
            row_stride: width,
            batch_stride: if c.broadcast_kv { 0 } else { c.kv_len * width },
        };
        Ok(vec![be.attention(
            SeqView::contiguous(&x[0], c.q_len, width),
            kv(&x[1]),
            kv(&x[2]),
            d,
        )?])
    }
}

/// A 2-D convolution with every epilogue option.
#[derive(Clone, Copy, Debug)]
pub struct ConvCase {
    pub batch: usize,
    pub cin: usize,
    pub cout: usize,
    pub h: usize,
    pub w: usize,
    pub k: usize,
    pub stride: usize,
    pub pad: usize,
    pub bias: bool,
    pub channel_add: bool,
    pub residual: bool,
    pub out_scale: f32,
    /// Broadcast forms: one row of a [3, Cout] channel_add table, a batch-1 residual.
    pub broadcast: bool,
}

impl ConvCase {
    pub const BASE: ConvCase = ConvCase {
        batch: 1,
        cin: 3,
        cout: 16,
        h: 16,
        w: 16,
        k: 3,
        stride: 1,
        pad: 1,
        bias: true,
        channel_add: false,
        residual: false,
        out_scale: 1.0,
        broadcast: false,
    };

    pub fn out_hw(&self) -> (usize, usize) {
        (
            (self.h + 2 * self.pad - self.k) / self.stride + 1,
            (self.w + 2 * self.pad - self.k) / self.stride + 1,
        )
    }

    /// x, w, bias, channel_add, residual.
    pub fn inputs(&self, seed: u32) -> Vec<Input> {
        let (oh, ow) = self.out_hw();
        vec![
            Input::randn("x", &[self.batch, self.cin, self.h, self.w], seed, 0, 1.0),
            Input::randn("w", &[self.cout, self.cin, self.k, self.k], seed, 1, 0.3),
            Input::randn("bias", &[self.cout], seed, 2, 1.0),
            Input::randn(
                "channel_add",
                &[if self.broadcast { 3 } else { self.batch }, self.cout],
                seed,
                3,
                1.0,
            ),
            Input::randn(
                "residual",
                &[
                    if self.broadcast { 1 } else { self.batch },
                    self.cout,
                    oh,
                    ow,
                ],
                seed,
                4,
                1.0,
            ),
        ]
    }

    pub fn run<B: Backend>(&self, be: &mut B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        let d = Conv2dDesc {
            stride: self.stride,
            padding: self.pad,
            bias: self.bias.then_some(&x[2]),
            channel_add: self.channel_add.then_some(&x[3]),
            channel_add_row: self.broadcast.then_some(2),
            residual: self.residual.then_some(&x[4]),
            out_scale: self.out_scale,
        };
        Ok(vec![be.conv2d(&x[0], &x[1], d)?])
    }
}
