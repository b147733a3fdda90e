//! What each op is asked to do: activations, binary ops, the matmul / convolution /
//! attention descriptors, the attention kernel's tiling constants, the peak probes'
//! parameters and where a sampler step's noise comes from.

use crate::error::{check_len, Error, Result};
use crate::uniforms::{PeakParams};

/// Activation fused into an op's epilogue. Values match `ACT_*` in `shaders/common.wgsl`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Activation {
    #[default]
    None = 0,
    /// Exact (erf) GELU, as PyTorch's `gelu` with `approximate="none"`.
    Gelu = 1,
    Silu = 2,
    Sigmoid = 3,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BinaryOp {
    Add,
    Mul,
}

/// Options of a matmul `epilogue(alpha * op(A) op(B))`.
#[derive(Debug, Clone, Copy)]
pub struct MatmulDesc<'a, T> {
    pub trans_a: bool,
    pub trans_b: bool,
    pub alpha: f32,
    /// Bias [N] per column, or [M] per row when `row_bias`.
    pub bias: Option<&'a T>,
    pub row_bias: bool,
    pub act: Activation,
    /// Added after the activation: `residual + scale * value`, same shape as the output.
    pub residual: Option<&'a T>,
    /// Per-column scale [N] of the value added to the residual (LayerScale).
    pub scale: Option<&'a T>,
}

impl<T> Default for MatmulDesc<'_, T> {
    fn default() -> Self {
        MatmulDesc {
            trans_a: false,
            trans_b: false,
            alpha: 1.0,
            bias: None,
            row_bias: false,
            act: Activation::None,
            residual: None,
            scale: None,
        }
    }
}

/// Options of a 2-D convolution over NCHW.
#[derive(Debug, Clone, Copy)]
pub struct Conv2dDesc<'a, T> {
    pub stride: usize,
    pub padding: usize,
    pub bias: Option<&'a T>,
    /// Per (sample, output channel) addend [B, Cout], e.g. a projected time embedding; or,
    /// with `channel_add_row`, a table [R, Cout] whose row is added to every sample.
    pub channel_add: Option<&'a T>,
    pub channel_add_row: Option<usize>,
    /// Same shape as the output, or batch 1 (broadcast over the batch).
    pub residual: Option<&'a T>,
    /// Multiplies the result after all additions.
    pub out_scale: f32,
}

impl<T> Default for Conv2dDesc<'_, T> {
    fn default() -> Self {
        Conv2dDesc {
            stride: 1,
            padding: 0,
            bias: None,
            channel_add: None,
            channel_add_row: None,
            residual: None,
            out_scale: 1.0,
        }
    }
}

/// A sequence operand of attention: element (b, i, h, d) sits at
/// `offset + b * batch_stride + i * row_stride + h * head_dim + d`.
#[derive(Debug, Clone, Copy)]
pub struct SeqView<'a, T> {
    pub tensor: &'a T,
    pub len: usize,
    pub offset: usize,
    pub row_stride: usize,
    /// 0 broadcasts one sequence over the batch.
    pub batch_stride: usize,
}

impl<'a, T> SeqView<'a, T> {
    /// A contiguous [batch, len, width] tensor.
    pub fn contiguous(tensor: &'a T, len: usize, width: usize) -> Self {
        SeqView {
            tensor,
            len,
            offset: 0,
            row_stride: width,
            batch_stride: len * width,
        }
    }
}

#[derive(Debug, Clone, Copy)]
pub struct AttentionDesc {
    pub batch: usize,
    pub heads: usize,
    pub head_dim: usize,
    pub scale: f32,
}

/// Largest head dimension the attention kernel holds in registers.
pub const MAX_HEAD_DIM: usize = 128;

/// Loop iterations one attention invocation may spend on keys before the sequence is split.
pub const ATTENTION_LOOP_BUDGET: usize = 16384;

/// Workgroup-memory floats per K (and per V) tile, and the most keys a tile holds; the same
/// constants as `KV_TILE_FLOATS` and `MAX_TILE_KEYS` in `shaders/attention.wgsl`.
pub const ATTENTION_KV_TILE_FLOATS: usize = 2048;
pub const ATTENTION_MAX_TILE_KEYS: usize = 64;

/// Keys per tile of the attention kernel for a head dimension.
pub fn attention_tile_keys(head_dim: usize) -> usize {
    ATTENTION_MAX_TILE_KEYS.min(ATTENTION_KV_TILE_FLOATS / head_dim)
}

/// How split-KV attention divides `kv_len` keys: (splits, keys per split). Each
/// invocation's loop work (about 2 * head_dim + 4 iterations per key) is bounded by
/// ATTENTION_LOOP_BUDGET; keys per split are a multiple of the kernel's key tile.
pub fn attention_splits(head_dim: usize, kv_len: usize) -> (usize, usize) {
    let tile = attention_tile_keys(head_dim);
    let keys_per_split = ((ATTENTION_LOOP_BUDGET / (2 * head_dim + 4)) / tile * tile).max(tile);
    (kv_len.div_ceil(keys_per_split), keys_per_split)
}

/// FLOPs of one `fma_peak` dispatch: 8 vec4 FMA chains of 2 FLOPs per lane per round.
pub fn fma_peak_flops(p: &PeakParams) -> u64 {
    p.n as u64 * p.iterations as u64 * 64
}

/// `fma_peak` over `threads` threads reading `x_len` floats: its parameters (the seeds and
/// coefficients need at least 3 vec4s).
pub fn fma_peak_params(threads: usize, iterations: u32, x_len: usize) -> Result<PeakParams> {
    if !x_len.is_multiple_of(4) || x_len < 12 {
        return Err(Error::Shape {
            what: "fma_peak input".into(),
            expected: "a multiple of 4 floats, at least 12".into(),
            got: format!("{x_len} floats"),
        });
    }
    check_len("fma_peak threads", threads)?;
    Ok(PeakParams {
        n: threads as u32,
        iterations,
        x_len: (x_len / 4) as u32,
        _pad: 0,
    })
}

/// `copy_peak` of `len` floats (a multiple of 4).
pub fn copy_peak_params(len: usize) -> Result<PeakParams> {
    if !len.is_multiple_of(4) || len == 0 {
        return Err(Error::Shape {
            what: "copy_peak input".into(),
            expected: "a positive multiple of 4 floats".into(),
            got: format!("{len} floats"),
        });
    }
    check_len("copy_peak", len)?;
    Ok(PeakParams {
        n: (len / 4) as u32,
        iterations: 0,
        x_len: (len / 4) as u32,
        _pad: 0,
    })
}

/// Where a sampler step's noise comes from.
#[derive(Debug, Clone, Copy)]
pub enum Noise<'a, T> {
    None,
    /// Values at `offset..offset + n` of a tensor (conformance vectors).
    Buffer {
        tensor: &'a T,
        offset: usize,
    },
    /// The counter-based normal `rng::normal(seed, stream, element)`, with the seed read from
    /// a one-word tensor (see [`seed_tensor_data`]) so that plans take a new seed per run.
    Seeded {
        seed: &'a T,
        stream: u32,
    },
}

/// The f32 payload of a seed tensor on the CPU backend: the seed's bits (the GPU reads the
/// same word as a u32).
pub fn seed_tensor_data(seed: u32) -> [f32; 1] {
    [f32::from_bits(seed)]
}
