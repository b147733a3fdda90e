//! LayerNorm over the last dimension with a gradient. candle-nn's `LayerNorm` runs its fused
//! kernel (`ops::layer_norm`) on contiguous inputs, and that kernel has no backward pass:
//! nothing before it (a whole ViT, a transformer block's input) and neither of its own
//! parameters would train. These are the same numerics in composed, differentiable ops.

use candle_core::{Result, Tensor, D};
use candle_nn::VarBuilder;

#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl LayerNorm {
    /// `weight` (ones) and `bias` (zeros) of width `d` under `vb`.
    pub fn new(d: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        Ok(LayerNorm {
            weight: vb.get_with_hints(d, "weight", candle_nn::Init::Const(1.0))?,
            bias: vb.get_with_hints(d, "bias", candle_nn::Init::Const(0.0))?,
            eps,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let centred = x.broadcast_sub(&x.mean_keepdim(D::Minus1)?)?;
        let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
        centred
            .broadcast_div(&(var + self.eps)?.sqrt()?)?
            .broadcast_mul(&self.weight)?
            .broadcast_add(&self.bias)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

    /// The same values as candle-nn's fused LayerNorm, and gradients that reach the input
    /// and both parameters (the fused one gives none).
    #[test]
    fn matches_candles_layer_norm_and_has_a_gradient() {
        let d = Device::Cpu;
        let varmap = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &d);
        let ours = LayerNorm::new(8, 1e-5, vb.pp("n")).unwrap();
        let fused = candle_nn::layer_norm(8, 1e-5, vb.pp("n")).unwrap();
        let x = Var::from_tensor(
            &Tensor::arange(0f32, 24.0, &d)
                .unwrap()
                .reshape((3, 8))
                .unwrap()
                .sin()
                .unwrap(),
        )
        .unwrap();
        let (a, b) = (
            ours.forward(x.as_tensor()).unwrap(),
            candle_nn::Module::forward(&fused, x.as_tensor()).unwrap(),
        );
        let diff = (a.clone() - b).unwrap().abs().unwrap().max_all().unwrap();
        assert!(diff.to_scalar::<f32>().unwrap() < 1e-5);
        let grads = (a * Tensor::arange(0f32, 24.0, &d)
            .unwrap()
            .reshape((3, 8))
            .unwrap())
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .unwrap();
        for (name, t) in [
            ("input", x.as_tensor()),
            ("weight", &ours.weight),
            ("bias", &ours.bias),
        ] {
            let g = grads
                .get(t)
                .unwrap_or_else(|| panic!("no gradient for the {name}"));
            assert!(
                g.abs()
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap()
                    > 0.0,
                "{name}"
            );
        }
    }
}
