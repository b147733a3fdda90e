use crate::ops::Conv2dParams;

/// CPU mirror of `shaders/conv2d.wgsl::conv2d` (same k order: ci, ky, kx).
pub fn conv2d(
    p: &Conv2dParams,
    x: &[f32],
    weight: &[f32],
    bias: Option<&[f32]>,
    channel_add: Option<&[f32]>,
    residual: Option<&[f32]>,
    y: &mut [f32],
) {
    let u = |v: u32| v as usize;
    let (ci_n, ih, iw) = (u(p.in_channels), u(p.in_h), u(p.in_w));
    let (kh, kw, stride, pad) = (u(p.kernel_h), u(p.kernel_w), u(p.stride), u(p.pad) as isize);
    let k_total = ci_n * kh * kw;
    let pixels = u(p.out_h) * u(p.out_w);
    for b in 0..u(p.batch) {
        for co in 0..u(p.out_channels) {
            for px in 0..pixels {
                let (oy, ox) = (px / u(p.out_w), px % u(p.out_w));
                let mut acc = 0.0f32;
                for kk in 0..k_total {
                    let (ci, r) = (kk / (kh * kw), kk % (kh * kw));
                    let (ky, kx) = (r / kw, r % kw);
                    let iy = (oy * stride + ky) as isize - pad;
                    let ix = (ox * stride + kx) as isize - pad;
                    if iy < 0 || ix < 0 || iy >= ih as isize || ix >= iw as isize {
                        continue;
                    }
                    let xv = x[((b * ci_n + ci) * ih + iy as usize) * iw + ix as usize];
                    acc = weight[co * k_total + kk].mul_add(xv, acc);
                }
                let mut v = acc;
                if let Some(bias) = bias {
                    v += bias[co];
                }
                if let Some(add) = channel_add {
                    v += add[u(p.channel_add_offset) + b * u(p.channel_add_stride) + co];
                }
                let out_index = (b * u(p.out_channels) + co) * pixels + px;
                if let Some(r) = residual {
                    v += r[b * u(p.residual_batch_stride) + co * pixels + px];
                }
                y[out_index] = v * p.out_scale;
            }
        }
    }
}
