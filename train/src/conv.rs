//! 2-D convolution for training: stride-1 convolutions as im2col (`fused::im2col`) times a
//! matrix, so that the backward pass is two matrix products and a col2im instead of
//! candle's CPU transposed convolution (about 4x slower here); other strides use candle's
//! conv2d.
//! Weights are OIHW with bias, the engine's layout.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

pub struct Conv {
    weight: Tensor,
    bias: Tensor,
    kernel: usize,
    stride: usize,
    padding: usize,
}

pub fn conv(
    cin: usize,
    cout: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
    vb: VarBuilder,
) -> Result<Conv> {
    let weight = vb.get_with_hints((cout, cin, kernel, kernel), "weight", Init::Const(0.0))?;
    let bias = vb.get_with_hints(cout, "bias", Init::Const(0.0))?;
    Ok(Conv {
        weight,
        bias,
        kernel,
        stride,
        padding,
    })
}

impl Module for Conv {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c, h, w) = x.dims4()?;
        let o = self.weight.dim(0)?;
        let k = self.kernel;
        if self.stride == 1 && 2 * self.padding + 1 == k {
            let cols = if k == 1 {
                x.reshape((b, c, h * w))?
            } else {
                crate::fused::im2col(x, k, self.padding)?
            };
            let wm = self.weight.reshape((o, c * k * k))?;
            let y = wm
                .broadcast_matmul(&cols)?
                .broadcast_add(&self.bias.reshape((1, o, 1))?)?;
            return y.reshape((b, o, h, w));
        }
        let y = x.conv2d(&self.weight, self.padding, self.stride, 1, 1)?;
        y.broadcast_add(&self.bias.reshape((1, o, 1, 1))?)
    }
}
