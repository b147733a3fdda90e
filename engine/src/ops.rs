//! The op set shared by the GPU graph and the CPU backends: descriptors and the shape
//! rules (checked once, here, for every backend), which produce the uniform blocks of
//! [`crate::uniforms`]. A network written against [`Backend`] runs unchanged on each.

use crate::error::{Error, Result};
use crate::frame::FrameLayout;
pub use crate::uniforms::{
    coefficient_table, AttentionParams, Conv2dParams, ElementwiseParams, EmbedParams, GoalParams,
    MatmulParams, NormParams, PeakParams, ReduceParams, ResampleParams, SamplerParams,
    StepCoefficients, STEP_COEFFICIENT_FLOATS,
};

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

// ---- shape rules ----

fn shape_err(what: &str, expected: impl Into<String>, got: &[usize]) -> Error {
    Error::Shape {
        what: what.to_string(),
        expected: expected.into(),
        got: format!("{got:?}"),
    }
}

fn to_u32(what: &str, v: usize) -> Result<u32> {
    u32::try_from(v).map_err(|_| Error::InvalidValue {
        what: what.to_string(),
        detail: format!("{v} exceeds the kernels' 32-bit indexing"),
    })
}

/// Checks that a tensor of `len` elements is addressable by the kernels' u32 indices.
pub fn check_len(what: &str, len: usize) -> Result<()> {
    to_u32(what, len).map(|_| ())
}

fn expect(what: &str, got: &[usize], expected: &[usize]) -> Result<()> {
    crate::error::expect_shape(what, got, expected)
}

/// Splits `[..., r, c]` into (leading dims, r, c).
fn matrix_dims<'s>(what: &str, shape: &'s [usize]) -> Result<(&'s [usize], usize, usize)> {
    if shape.len() < 2 {
        return Err(shape_err(what, "at least 2 dims [..., rows, cols]", shape));
    }
    let n = shape.len();
    Ok((&shape[..n - 2], shape[n - 2], shape[n - 1]))
}

/// Params and output shape of a matmul. A is [..., M, K] ([..., K, M] transposed), B is
/// [..., K, N] ([..., N, K] transposed); an operand with a single matrix broadcasts over
/// the other's batch.
#[allow(clippy::too_many_arguments)]
pub fn matmul_params(
    a: &[usize],
    b: &[usize],
    trans_a: bool,
    trans_b: bool,
    alpha: f32,
    bias: Option<&[usize]>,
    row_bias: bool,
    residual: Option<&[usize]>,
    scale: Option<&[usize]>,
) -> Result<(MatmulParams, Vec<usize>)> {
    let (lead_a, ar, ac) = matrix_dims("matmul A", a)?;
    let (lead_b, br, bc) = matrix_dims("matmul B", b)?;
    let batch_a: usize = lead_a.iter().product();
    let batch_b: usize = lead_b.iter().product();
    if batch_a != 1 && batch_b != 1 && batch_b != batch_a {
        return Err(shape_err(
            "matmul B batch",
            format!("1 or {batch_a} matrices"),
            b,
        ));
    }
    // The output keeps the batched operand's leading dims (the longer ones when neither is).
    let b_leads = batch_b > batch_a || (batch_b == batch_a && lead_b.len() > lead_a.len());
    let (batch, lead) = if b_leads {
        (batch_b, lead_b)
    } else {
        (batch_a, lead_a)
    };
    let (m, k) = if trans_a { (ac, ar) } else { (ar, ac) };
    let (kb, n) = if trans_b { (bc, br) } else { (br, bc) };
    if k != kb {
        return Err(Error::Shape {
            what: "matmul inner dimension".into(),
            expected: format!("B with K = {k} (A is {a:?}, trans_a {trans_a})"),
            got: format!("{b:?} (trans_b {trans_b})"),
        });
    }
    let mut out = lead.to_vec();
    out.extend([m, n]);
    if let Some(s) = bias {
        expect("matmul bias", s, &[if row_bias { m } else { n }])?;
    }
    if let Some(s) = scale {
        expect("matmul scale", s, &[n])?;
    }
    if let Some(s) = residual {
        expect("matmul residual", s, &out)?;
    }
    if scale.is_some() && residual.is_none() {
        return Err(Error::InvalidValue {
            what: "matmul".into(),
            detail: "a scale needs a residual".into(),
        });
    }
    check_len("matmul output", batch * m * n)?;
    check_len("matmul A", a.iter().product())?;
    let p = MatmulParams {
        m: to_u32("m", m)?,
        n: to_u32("n", n)?,
        k: to_u32("k", k)?,
        batch: to_u32("batch", batch)?,
        lda: ac as u32,
        ldb: bc as u32,
        ldc: n as u32,
        ldr: n as u32,
        a_batch_stride: if batch_a == 1 { 0 } else { (ar * ac) as u32 },
        b_batch_stride: if batch_b == 1 { 0 } else { (br * bc) as u32 },
        c_batch_stride: (m * n) as u32,
        r_batch_stride: (m * n) as u32,
        alpha,
        _pad: [0; 3],
    };
    Ok((p, out))
}

/// LayerNorm over the last dim of `x`; weight and bias are [D].
pub fn layer_norm_params(
    x: &[usize],
    weight: &[usize],
    bias: &[usize],
    eps: f32,
) -> Result<NormParams> {
    let d = *x
        .last()
        .ok_or_else(|| shape_err("layer_norm input", "at least 1 dim", x))?;
    expect("layer_norm weight", weight, &[d])?;
    expect("layer_norm bias", bias, &[d])?;
    let rows: usize = x[..x.len() - 1].iter().product();
    check_len("layer_norm input", rows * d)?;
    Ok(NormParams {
        batch: rows as u32,
        channels: d as u32,
        hw: 1,
        groups: 1,
        eps,
        ..Default::default()
    })
}

/// GroupNorm over NCHW `x`; weight and bias are [C]; FiLM, when present, is [B, 2C]
/// holding (gamma, beta).
pub fn group_norm_params(
    x: &[usize],
    weight: &[usize],
    bias: &[usize],
    groups: usize,
    eps: f32,
    film: Option<&[usize]>,
) -> Result<NormParams> {
    if x.len() < 2 {
        return Err(shape_err("group_norm input", "[B, C, ...]", x));
    }
    let (b, c) = (x[0], x[1]);
    let hw: usize = x[2..].iter().product();
    if groups == 0 || c % groups != 0 {
        return Err(Error::InvalidValue {
            what: "group_norm groups".into(),
            detail: format!("{c} channels do not split into {groups} groups"),
        });
    }
    expect("group_norm weight", weight, &[c])?;
    expect("group_norm bias", bias, &[c])?;
    if let Some(f) = film {
        expect("group_norm FiLM (gamma, beta)", f, &[b, 2 * c])?;
    }
    check_len("group_norm input", b * c * hw)?;
    Ok(NormParams {
        batch: b as u32,
        channels: c as u32,
        hw: hw as u32,
        groups: groups as u32,
        eps,
        film_stride: (2 * c) as u32,
        film_beta_offset: c as u32,
        _pad: 0,
    })
}

/// Attention over views; returns params and the output shape [B, Lq, heads * head_dim].
pub fn attention_params<T>(
    q: &SeqView<T>,
    q_shape_len: usize,
    k: &SeqView<T>,
    k_shape_len: usize,
    v: &SeqView<T>,
    v_shape_len: usize,
    d: &AttentionDesc,
) -> Result<(AttentionParams, Vec<usize>)> {
    if d.head_dim == 0 || d.head_dim > MAX_HEAD_DIM {
        return Err(Error::Unsupported {
            option: "attention head_dim".into(),
            value: format!("{} (1..={MAX_HEAD_DIM})", d.head_dim),
        });
    }
    if d.heads == 0 || d.batch == 0 || q.len == 0 || k.len == 0 {
        return Err(Error::InvalidValue {
            what: "attention".into(),
            detail: "batch, heads and lengths must be positive".into(),
        });
    }
    if k.len != v.len {
        return Err(Error::Shape {
            what: "attention values".into(),
            expected: format!("{} rows", k.len),
            got: format!("{} rows", v.len),
        });
    }
    let width = d.heads * d.head_dim;
    for (name, view, len) in [
        ("query", q, q_shape_len),
        ("key", k, k_shape_len),
        ("value", v, v_shape_len),
    ] {
        let last = view.offset
            + (d.batch - 1) * view.batch_stride
            + (view.len - 1) * view.row_stride
            + width;
        if last > len {
            return Err(Error::Shape {
                what: format!("attention {name} view"),
                expected: format!("a tensor of at least {last} elements"),
                got: format!("{len} elements"),
            });
        }
        check_len("attention operand", last)?;
    }
    let out = vec![d.batch, q.len, width];
    check_len("attention output", out.iter().product())?;
    let (splits, keys_per_split) = attention_splits(d.head_dim, k.len);
    check_len(
        "attention partials",
        d.batch * d.heads * splits * q.len * (d.head_dim + 2),
    )?;
    let p = AttentionParams {
        batch: d.batch as u32,
        heads: d.heads as u32,
        q_len: q.len as u32,
        kv_len: k.len as u32,
        head_dim: d.head_dim as u32,
        scale: d.scale,
        keys_per_split: keys_per_split as u32,
        splits: splits as u32,
        q_offset: q.offset as u32,
        q_row_stride: q.row_stride as u32,
        q_batch_stride: q.batch_stride as u32,
        _pad1: 0,
        k_offset: k.offset as u32,
        k_row_stride: k.row_stride as u32,
        k_batch_stride: k.batch_stride as u32,
        _pad2: 0,
        v_offset: v.offset as u32,
        v_row_stride: v.row_stride as u32,
        v_batch_stride: v.batch_stride as u32,
        _pad3: 0,
        o_offset: 0,
        o_row_stride: width as u32,
        o_batch_stride: (q.len * width) as u32,
        _pad4: 0,
    };
    Ok((p, out))
}

/// Convolution of NCHW `x` by OIHW `weight`; returns params and the output shape.
#[allow(clippy::too_many_arguments)]
pub fn conv2d_params(
    x: &[usize],
    weight: &[usize],
    stride: usize,
    padding: usize,
    bias: Option<&[usize]>,
    channel_add: Option<&[usize]>,
    channel_add_row: Option<usize>,
    residual: Option<&[usize]>,
    out_scale: f32,
) -> Result<(Conv2dParams, Vec<usize>)> {
    if x.len() != 4 {
        return Err(shape_err("conv2d input", "[B, C, H, W]", x));
    }
    if weight.len() != 4 {
        return Err(shape_err("conv2d weight", "[Cout, Cin, kH, kW]", weight));
    }
    let (b, ci, h, w) = (x[0], x[1], x[2], x[3]);
    let (co, wci, kh, kw) = (weight[0], weight[1], weight[2], weight[3]);
    if wci != ci {
        return Err(shape_err(
            "conv2d weight",
            format!("[Cout, {ci}, kH, kW] for a {ci}-channel input"),
            weight,
        ));
    }
    if stride == 0 {
        return Err(Error::InvalidValue {
            what: "conv2d stride".into(),
            detail: "must be >= 1".into(),
        });
    }
    if h + 2 * padding < kh || w + 2 * padding < kw {
        return Err(shape_err(
            "conv2d input",
            format!("at least {kh}x{kw} after padding {padding}"),
            x,
        ));
    }
    let oh = (h + 2 * padding - kh) / stride + 1;
    let ow = (w + 2 * padding - kw) / stride + 1;
    let out = vec![b, co, oh, ow];
    if let Some(s) = bias {
        expect("conv2d bias", s, &[co])?;
    }
    let (channel_add_stride, channel_add_offset) = match (channel_add, channel_add_row) {
        (Some(s), Some(r)) => {
            if s.len() != 2 || s[1] != co || r >= s[0] {
                return Err(shape_err(
                    "conv2d channel_add table",
                    format!("[rows > {r}, {co}]"),
                    s,
                ));
            }
            (0, r * co)
        }
        (Some(s), None) => {
            expect("conv2d channel_add", s, &[b, co])?;
            (co, 0)
        }
        _ => (co, 0),
    };
    let mut residual_batch_stride = co * oh * ow;
    if let Some(s) = residual {
        if s.len() == 4 && s[0] == 1 && s[1..] == out[1..] && b > 1 {
            residual_batch_stride = 0;
        } else {
            expect("conv2d residual", s, &out)?;
        }
    }
    check_len("conv2d output", out.iter().product())?;
    check_len("conv2d input", x.iter().product())?;
    let p = Conv2dParams {
        batch: b as u32,
        in_channels: ci as u32,
        in_h: h as u32,
        in_w: w as u32,
        out_channels: co as u32,
        out_h: oh as u32,
        out_w: ow as u32,
        kernel_h: kh as u32,
        kernel_w: kw as u32,
        stride: stride as u32,
        pad: padding as u32,
        channel_add_stride: channel_add_stride as u32,
        out_scale,
        residual_batch_stride: residual_batch_stride as u32,
        channel_add_offset: channel_add_offset as u32,
        _pad: 0,
    };
    Ok((p, out))
}

/// Resize of the last two dims of `x` (planes = product of the leading dims).
pub fn resize_params(
    x: &[usize],
    out_h: usize,
    out_w: usize,
) -> Result<(ResampleParams, Vec<usize>)> {
    if x.len() < 2 {
        return Err(shape_err("resize input", "[..., H, W]", x));
    }
    let n = x.len();
    let (h, w) = (x[n - 2], x[n - 1]);
    if h == 0 || w == 0 || out_h == 0 || out_w == 0 {
        return Err(Error::InvalidValue {
            what: "resize".into(),
            detail: format!("empty size {h}x{w} -> {out_h}x{out_w}"),
        });
    }
    let planes: usize = x[..n - 2].iter().product();
    let mut out = x[..n - 2].to_vec();
    out.extend([out_h, out_w]);
    check_len("resize output", out.iter().product())?;
    Ok((
        ResampleParams {
            planes: planes as u32,
            in_h: h as u32,
            in_w: w as u32,
            out_h: out_h as u32,
            out_w: out_w as u32,
            ..Default::default()
        },
        out,
    ))
}

/// Preprocessing of a frame (any pixel format, rows `row_stride` bytes apart) into a
/// normalised RGB tensor [1, 3, out_h, out_w].
pub fn preprocess_params(
    frame: &FrameLayout,
    out_h: usize,
    out_w: usize,
    mean: [f32; 3],
    std: [f32; 3],
) -> Result<ResampleParams> {
    frame.check()?;
    let (height, width) = (frame.height, frame.width);
    if out_h == 0 || out_w == 0 {
        return Err(Error::InvalidValue {
            what: "frame".into(),
            detail: format!("empty output size {out_w}x{out_h}"),
        });
    }
    if std.iter().any(|s| !(s.is_finite() && *s > 0.0)) || mean.iter().any(|m| !m.is_finite()) {
        return Err(Error::InvalidValue {
            what: "normalisation".into(),
            detail: format!("mean {mean:?}, std {std:?}"),
        });
    }
    Ok(ResampleParams {
        planes: 3,
        in_h: height as u32,
        in_w: width as u32,
        out_h: out_h as u32,
        out_w: out_w as u32,
        row_stride: frame.row_stride as u32,
        pixel_bytes: frame.format.bytes_per_pixel() as u32,
        blue_first: frame.format.blue_first() as u32,
        mean: [mean[0], mean[1], mean[2], 0.0],
        inv_std: [1.0 / std[0], 1.0 / std[1], 1.0 / std[2], 0.0],
    })
}

/// Number of u32 words holding `bytes` bytes of a frame.
pub fn frame_words(bytes: usize) -> usize {
    bytes.div_ceil(4)
}

/// Packs a frame's bytes into little-endian u32 words (the layout `preprocess_frame` reads).
pub fn pack_frame(bytes: &[u8]) -> Vec<u32> {
    let mut words = Vec::new();
    pack_frame_into(bytes, &mut words);
    words
}

/// [`pack_frame`] into a reused buffer (no allocation once it has the frame's size).
pub fn pack_frame_into(bytes: &[u8], words: &mut Vec<u32>) {
    words.clear();
    words.extend(bytes.chunks(4).map(|c| {
        let mut w = [0u8; 4];
        w[..c.len()].copy_from_slice(c);
        u32::from_le_bytes(w)
    }));
}

pub fn binary_params(a: &[usize], b: &[usize]) -> Result<ElementwiseParams> {
    let n: usize = a.iter().product();
    let bl: usize = b.iter().product();
    // b broadcasts when its shape is a suffix of a's (e.g. a bias over the last dim).
    if bl == 0 || b.len() > a.len() || a[a.len() - b.len()..] != *b {
        return Err(shape_err(
            "elementwise rhs",
            format!("{a:?} or a suffix of it"),
            b,
        ));
    }
    check_len("elementwise", n)?;
    Ok(ElementwiseParams {
        n: n as u32,
        b_len: bl as u32,
        ..Default::default()
    })
}

pub fn unary_params(x: &[usize]) -> Result<ElementwiseParams> {
    let n: usize = x.iter().product();
    check_len("elementwise", n)?;
    Ok(ElementwiseParams {
        n: n as u32,
        b_len: 1,
        ..Default::default()
    })
}

/// GEGLU of [..., 2F] into [..., F].
pub fn geglu_params(x: &[usize]) -> Result<(ElementwiseParams, Vec<usize>)> {
    let last = *x
        .last()
        .ok_or_else(|| shape_err("geglu input", "[..., 2F]", x))?;
    if last % 2 != 0 {
        return Err(shape_err("geglu input", "an even last dim [..., 2F]", x));
    }
    let mut out = x.to_vec();
    *out.last_mut().unwrap() = last / 2;
    let n: usize = out.iter().product();
    check_len("geglu", 2 * n)?;
    Ok((
        ElementwiseParams {
            n: n as u32,
            b_len: 1,
            width: (last / 2) as u32,
            ..Default::default()
        },
        out,
    ))
}

/// Channel concat of NCHW tensors that agree on every dim but C.
pub fn concat_params(a: &[usize], b: &[usize]) -> Result<(ElementwiseParams, Vec<usize>)> {
    if a.len() < 2 || a.len() != b.len() || a[0] != b[0] || a[2..] != b[2..] {
        return Err(Error::Shape {
            what: "concat_channels".into(),
            expected: format!(
                "[{}, C, {:?}]",
                a.first().unwrap_or(&0),
                a.get(2..).unwrap_or(&[])
            ),
            got: format!("{b:?}"),
        });
    }
    let hw: usize = a[2..].iter().product();
    let mut out = a.to_vec();
    out[1] = a[1] + b[1];
    let n: usize = out.iter().product();
    check_len("concat_channels", n)?;
    Ok((
        ElementwiseParams {
            n: n as u32,
            b_len: 1,
            width: 0,
            hw: hw as u32,
            channels_a: a[1] as u32,
            channels_b: b[1] as u32,
            rows: 0,
            _pad: 0,
        },
        out,
    ))
}

/// FiLM of NCHW `x` [B, C, ...] by `film` [B, 2C] (gamma, beta).
pub fn film_params(x: &[usize], film: &[usize]) -> Result<ElementwiseParams> {
    if x.len() < 2 {
        return Err(shape_err("film input", "[B, C, ...]", x));
    }
    expect("film (gamma, beta)", film, &[x[0], 2 * x[1]])?;
    let n: usize = x.iter().product();
    check_len("film", n)?;
    Ok(ElementwiseParams {
        n: n as u32,
        b_len: 1,
        hw: x[2..].iter().product::<usize>() as u32,
        channels_a: x[1] as u32,
        ..Default::default()
    })
}

/// Transpose of the last two dims: [..., R, C] -> [..., C, R].
pub fn transpose_params(x: &[usize]) -> Result<(ElementwiseParams, Vec<usize>)> {
    let (lead, r, c) = matrix_dims("transpose input", x)?;
    let mut out = lead.to_vec();
    out.extend([c, r]);
    let n: usize = x.iter().product();
    check_len("transpose", n)?;
    Ok((
        ElementwiseParams {
            n: n as u32,
            b_len: 1,
            width: c as u32,
            rows: r as u32,
            ..Default::default()
        },
        out,
    ))
}

/// Patch feature map [B, D, gh, gw] from ViT tokens [B, 1 + gh*gw, D] (CLS dropped).
pub fn vit_patch_map_params(
    tokens: &[usize],
    gh: usize,
    gw: usize,
) -> Result<(EmbedParams, Vec<usize>)> {
    if tokens.len() != 3 || tokens[1] != 1 + gh * gw {
        return Err(shape_err(
            "vit_patch_map tokens",
            format!("[B, {}, D]", 1 + gh * gw),
            tokens,
        ));
    }
    let out = vec![tokens[0], tokens[2], gh, gw];
    check_len("vit_patch_map", tokens.iter().product())?;
    Ok((
        EmbedParams {
            batch: tokens[0] as u32,
            dim: tokens[2] as u32,
            patches: (gh * gw) as u32,
            _pad: 0,
        },
        out,
    ))
}

/// ViT tokens from NCHW patches [B, D, gh, gw], cls [D] (or [1, 1, D]) and pos [1 + gh*gw, D]
/// (or [1, 1 + gh*gw, D]); output [B, 1 + gh*gw, D].
pub fn vit_tokens_params(
    patches: &[usize],
    cls: &[usize],
    pos: &[usize],
) -> Result<(EmbedParams, Vec<usize>)> {
    if patches.len() != 4 {
        return Err(shape_err("vit_tokens patches", "[B, D, gh, gw]", patches));
    }
    let (b, d) = (patches[0], patches[1]);
    let np = patches[2] * patches[3];
    if cls.iter().product::<usize>() != d || cls.last() != Some(&d) {
        return Err(shape_err("vit_tokens cls token", format!("[{d}]"), cls));
    }
    if pos.iter().product::<usize>() != (np + 1) * d || pos.last() != Some(&d) {
        return Err(shape_err(
            "vit_tokens position embeddings",
            format!("[{}, {d}]", np + 1),
            pos,
        ));
    }
    let out = vec![b, np + 1, d];
    check_len("vit_tokens", out.iter().product())?;
    Ok((
        EmbedParams {
            batch: b as u32,
            dim: d as u32,
            patches: np as u32,
            _pad: 0,
        },
        out,
    ))
}

/// Softmax with temperature and centroid over maps [N, H, W]; outputs [N, H, W] and [N, 2].
pub fn softmax_centroid_params(x: &[usize], temperature: f32) -> Result<ReduceParams> {
    if x.len() != 3 {
        return Err(shape_err("softmax_centroid input", "[N, H, W]", x));
    }
    if !(temperature.is_finite() && temperature > 0.0) {
        return Err(Error::InvalidValue {
            what: "softmax temperature".into(),
            detail: format!("{temperature} (must be > 0)"),
        });
    }
    check_len("softmax_centroid", x.iter().product())?;
    Ok(ReduceParams {
        maps: x[0] as u32,
        height: x[1] as u32,
        width: x[2] as u32,
        inv_temperature: 1.0 / temperature,
    })
}

/// One sampler step over `x` (n elements): model output at `model_offset` of `model`,
/// coefficients row `step` of a [steps, 8] table.
pub fn sampler_params(
    x: &[usize],
    model_len: usize,
    model_offset: usize,
    noise_len: Option<(usize, usize)>,
    coefficients: &[usize],
    step: usize,
) -> Result<SamplerParams> {
    let n: usize = x.iter().product();
    if model_offset + n > model_len {
        return Err(Error::Shape {
            what: "sampler model output".into(),
            expected: format!("at least {} elements", model_offset + n),
            got: format!("{model_len}"),
        });
    }
    if let Some((len, offset)) = noise_len {
        if offset + n > len {
            return Err(Error::Shape {
                what: "sampler noise".into(),
                expected: format!("at least {} elements", offset + n),
                got: format!("{len}"),
            });
        }
    }
    if coefficients.len() != 2
        || coefficients[1] != STEP_COEFFICIENT_FLOATS
        || step >= coefficients[0]
    {
        return Err(Error::Shape {
            what: "sampler coefficients".into(),
            expected: format!("[steps > {step}, {STEP_COEFFICIENT_FLOATS}]"),
            got: format!("{coefficients:?}"),
        });
    }
    check_len("sampler", model_len.max(n))?;
    Ok(SamplerParams {
        n: n as u32,
        step: step as u32,
        model_offset: model_offset as u32,
        noise_offset: noise_len.map_or(0, |(_, o)| o as u32),
        ..Default::default()
    })
}

/// Floats of the goal request tensor (see [`GoalRequest::to_floats`]).
pub const GOAL_REQUEST_FLOATS: usize = 8;
/// Indices into the goal request, as the `REQUEST_*` constants of `shaders/planning.wgsl`.
pub const REQUEST_FLAG: usize = 0;
pub const REQUEST_X: usize = 1;
pub const REQUEST_Y: usize = 2;
pub const REQUEST_START_X: usize = 3;
pub const REQUEST_START_Y: usize = 4;
pub const REQUEST_BLOB_SIGMA: usize = 5;
pub const REQUEST_START_GOAL_GAIN: usize = 6;
pub const REQUEST_TRAVERSABILITY_GAIN: usize = 7;

/// The planning kernels' run inputs, written into the plan's request tensor before each
/// inference (never part of a plan key): a robot whose start, goal or gains change every
/// frame runs one plan. Layout (`shaders/planning.wgsl`): [flag (0 none, 1 goal, 2 hint),
/// x, y, start_x, start_y, blob_sigma, start_goal_gain, traversability_gain].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalRequest {
    /// The caller's goal cell; wins over `hint`.
    pub goal: Option<[f32; 2]>,
    /// Where the caller wants to go; the goal is chosen toward it.
    pub hint: Option<[f32; 2]>,
    pub start: [f32; 2],
    /// Sigma (cells) of the Gaussian blobs of the start-goal map.
    pub blob_sigma: f32,
    /// Gains of the UNet's two conditioning channels, S_g and T: 1 as trained; 0 removes
    /// the input (the input ablations of closed-loop evaluation).
    pub start_goal_gain: f32,
    pub traversability_gain: f32,
}

impl GoalRequest {
    /// No goal or hint, both conditioning inputs on.
    pub fn new(start: [f32; 2], blob_sigma: f32) -> Self {
        GoalRequest {
            goal: None,
            hint: None,
            start,
            blob_sigma,
            start_goal_gain: 1.0,
            traversability_gain: 1.0,
        }
    }

    /// Checks the cells lie on a `map` x `map` map and the sigma and gains are usable.
    pub fn check(&self, map: usize) -> Result<()> {
        for (what, p) in [
            ("start", Some(self.start)),
            ("goal", self.goal),
            ("goal hint", self.hint),
        ] {
            if let Some([x, y]) = p {
                if !(x.is_finite()
                    && y.is_finite()
                    && (0.0..map as f32).contains(&x)
                    && (0.0..map as f32).contains(&y))
                {
                    return Err(Error::InvalidValue {
                        what: what.into(),
                        detail: format!(
                            "({x}, {y}) is outside the {map}x{map} map; give a cell with 0 <= x, y < {map}"
                        ),
                    });
                }
            }
        }
        if !(self.blob_sigma.is_finite() && self.blob_sigma > 0.0) {
            return Err(Error::InvalidValue {
                what: "blob sigma".into(),
                detail: format!("{} (need a finite sigma > 0 cells)", self.blob_sigma),
            });
        }
        for (what, g) in [
            ("start-goal gain", self.start_goal_gain),
            ("traversability gain", self.traversability_gain),
        ] {
            if !g.is_finite() {
                return Err(Error::InvalidValue {
                    what: what.into(),
                    detail: format!("{g} (need a finite gain; 1 as trained, 0 ablates)"),
                });
            }
        }
        Ok(())
    }

    pub fn to_floats(self) -> [f32; GOAL_REQUEST_FLOATS] {
        let (flag, [x, y]) = match (self.goal, self.hint) {
            (Some(g), _) => (1.0, g),
            (None, Some(h)) => (2.0, h),
            (None, None) => (0.0, [0.0; 2]),
        };
        let mut r = [0.0; GOAL_REQUEST_FLOATS];
        r[REQUEST_FLAG] = flag;
        r[REQUEST_X] = x;
        r[REQUEST_Y] = y;
        r[REQUEST_START_X] = self.start[0];
        r[REQUEST_START_Y] = self.start[1];
        r[REQUEST_BLOB_SIGMA] = self.blob_sigma;
        r[REQUEST_START_GOAL_GAIN] = self.start_goal_gain;
        r[REQUEST_TRAVERSABILITY_GAIN] = self.traversability_gain;
        r
    }
}

/// Shape checks shared by the planning kernels.
pub fn planning_check(
    trav: &[usize],
    request: &[usize],
    goal: Option<&[usize]>,
    p: &GoalParams,
) -> Result<()> {
    expect(
        "traversability map",
        trav,
        &[1, 1, p.height as usize, p.width as usize],
    )?;
    expect("goal request", request, &[GOAL_REQUEST_FLOATS])?;
    if let Some(g) = goal {
        expect("goal", g, &[4])?;
    }
    if p.width == 0 || p.height == 0 || !p.hint_sigma.is_finite() || p.hint_sigma <= 0.0 {
        return Err(Error::InvalidValue {
            what: "goal parameters".into(),
            detail: format!("{p:?}"),
        });
    }
    Ok(())
}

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
