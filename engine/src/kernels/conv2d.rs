use super::{bind, dispatch_gemm, flag};
use crate::error::Result;
use crate::gpu::graph::Bind;
use crate::gpu::{Graph, TensorId};
use crate::ops::{conv2d_params, Conv2dDesc};

/// `shaders/conv2d.wgsl::conv2d`: implicit-GEMM convolution with fused epilogue
/// (GEMM rows: output channels; columns: output pixels; depth: input channel x taps).
pub fn conv2d(
    g: &mut Graph,
    x: &TensorId,
    w: &TensorId,
    d: Conv2dDesc<'_, TensorId>,
) -> Result<TensorId> {
    let shape = |t: Option<&TensorId>| t.map(|t| g.shape_of(*t).to_vec());
    let (bias_s, add_s, res_s) = (shape(d.bias), shape(d.channel_add), shape(d.residual));
    let (p, out_shape) = conv2d_params(
        g.shape_of(*x),
        g.shape_of(*w),
        d.stride,
        d.padding,
        bias_s.as_deref(),
        add_s.as_deref(),
        d.channel_add_row,
        res_s.as_deref(),
        d.out_scale,
    )?;
    let out = g.activation("conv2d", &out_shape);
    dispatch_gemm(
        g,
        "conv2d",
        "conv2d",
        &[
            ("HAS_BIAS", flag(d.bias.is_some())),
            ("HAS_CHANNEL_ADD", flag(d.channel_add.is_some())),
            ("HAS_RESIDUAL", flag(d.residual.is_some())),
            ("KERNEL_H", p.kernel_h as f64),
            ("KERNEL_W", p.kernel_w as f64),
            ("STRIDE", p.stride as f64),
        ],
        &p,
        &[
            (1, Bind::Tensor(*x)),
            (2, Bind::Tensor(*w)),
            (3, bind(d.bias)),
            (4, bind(d.channel_add)),
            (5, bind(d.residual)),
            (6, Bind::Tensor(out)),
        ],
        |t| {
            [
                (p.out_h * p.out_w).div_ceil(t.tile_n()),
                p.out_channels.div_ceil(t.tile_m()),
                p.batch,
            ]
        },
        (p.out_channels, p.out_h * p.out_w),
        2 * [
            p.batch,
            p.out_channels,
            p.out_h * p.out_w,
            p.in_channels * p.kernel_h * p.kernel_w,
        ]
        .iter()
        .map(|&v| v as u64)
        .product::<u64>(),
        || {
            let epilogue: Vec<&str> = [
                d.bias.map(|_| "bias"),
                d.channel_add.map(|_| "channel add"),
                d.residual.map(|_| "residual"),
            ]
            .into_iter()
            .flatten()
            .collect();
            let epilogue = if epilogue.is_empty() {
                String::new()
            } else {
                format!("; {}", epilogue.join(", "))
            };
            format!(
                "{} -> {} channels, {}x{} kernel stride {} pad {}, {}x{} -> {}x{}, batch {}{epilogue}",
                p.in_channels, p.out_channels, p.kernel_h, p.kernel_w, p.stride, p.pad, p.in_h, p.in_w, p.out_h, p.out_w, p.batch
            )
        },
    )?;
    Ok(out)
}
