//! The shape rules, checked once here for every backend: each op's operand shapes to its
//! uniform block (or an error naming the operand and the shape it needs).

use super::desc::*;
use super::packing::GOAL_REQUEST_FLOATS;
use crate::error::{check_len, to_u32, Error, Result};
use crate::frame::FrameLayout;
use crate::uniforms::{AttentionParams, Conv2dParams, ElementwiseParams, EmbedParams, GoalParams, MatmulParams, NormParams, ReduceParams, ResampleParams, SamplerParams, STEP_COEFFICIENT_FLOATS};

pub(crate) fn shape_err(what: &str, expected: impl Into<String>, got: &[usize]) -> Error {
    Error::Shape {
        what: what.to_string(),
        expected: expected.into(),
        got: format!("{got:?}"),
    }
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

/// Most cells a map may have for the goal selection (its reached-floor bit set, one
/// workgroup's memory on the GPU).
pub const MAX_GOAL_CELLS: usize = 128 * 128;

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
    if p.width as usize * p.height as usize > MAX_GOAL_CELLS {
        return Err(Error::InvalidValue {
            what: "traversability map size".into(),
            detail: format!(
                "{} x {} cells: goal selection takes maps of at most {MAX_GOAL_CELLS} cells \
                 (128 x 128); set the student's map_size to 128 or less",
                p.width, p.height
            ),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A map past the goal selection's bit set is an error that says what to change.
    #[test]
    fn a_map_too_large_for_the_goal_selection_is_an_error_naming_map_size() {
        let p = |side: usize| crate::pipeline::goal_params(side);
        let check = |side: usize| {
            planning_check(&[1, 1, side, side], &[GOAL_REQUEST_FLOATS], None, &p(side))
        };
        assert!(check(128).is_ok());
        let e = check(129).unwrap_err().to_string();
        assert!(e.contains("map_size") && e.contains("129 x 129"), "{e}");
    }
}
