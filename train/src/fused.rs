//! Fused CPU ops with hand-written backward passes, for the two places where candle's
//! composed ops cost most of a training step: im2col (shifted copies through `narrow`,
//! whose backward pads full-size zero tensors once per tap) and GroupNorm (+ SiLU), which
//! candle builds from about ten broadcast ops, each allocating a full tensor forward and
//! again backward. Both compute what the composed versions compute (checked in the tests
//! below against them, values and gradients).

use candle_core::{CpuStorage, CustomOp1, CustomOp3, Layout, Module, Result, Shape, Tensor};
use candle_nn::{Init, VarBuilder};
use rayon::prelude::*;

fn contiguous<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let (start, end) = l
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg(format!("{what}: input must be contiguous")))?;
    Ok(&s.as_slice::<f32>()?[start..end])
}

/// [B, C, H, W] -> [B, C*k*k, H*W] columns ordered (c, ky, kx), zero padding `pad`
/// (stride 1, dilation 1): the OIHW weight reshaped to [O, C*k*k] multiplies them.
struct Im2col {
    k: usize,
    pad: usize,
}

/// The adjoint of `Im2col`: sums every column entry back onto the pixel it was copied from.
struct Col2im {
    k: usize,
    pad: usize,
    h: usize,
    w: usize,
}

/// The copies of a stride-1 k x k im2col of one h x w channel, as row runs: for each tap
/// (ky, kx) and output row y, `f(tap, column, pixel, len)` pairs `len` consecutive entries
/// of column row `tap` starting at `column` (= y * w + x0) with the pixels starting at
/// `pixel` (= sy * w + sx0). Im2col copies along the runs, col2im adds back along them.
fn tap_runs(
    k: usize,
    pad: usize,
    h: usize,
    w: usize,
    mut f: impl FnMut(usize, usize, usize, usize),
) {
    let p = pad as isize;
    for ky in 0..k {
        for kx in 0..k {
            // Output columns x in [x0, x1) whose tap reads inside the row (x + kx - p in [0, w)).
            let x0 = (p - kx as isize).max(0) as usize;
            let x1 = (w as isize + p - kx as isize).clamp(0, w as isize) as usize;
            for y in 0..h {
                let sy = y as isize + ky as isize - p;
                if sy < 0 || sy >= h as isize || x0 >= x1 {
                    continue;
                }
                let sx0 = (x0 as isize + kx as isize - p) as usize;
                f(ky * k + kx, y * w + x0, sy as usize * w + sx0, x1 - x0);
            }
        }
    }
}

impl CustomOp1 for Im2col {
    fn name(&self) -> &'static str {
        "im2col"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = l.shape().dims4()?;
        let x = contiguous(s, l, "im2col")?;
        let k = self.k;
        let mut out = vec![0.0f32; b * c * k * k * h * w];
        out.par_chunks_mut(k * k * h * w)
            .enumerate()
            .for_each(|(bc, dst)| {
                let src = &x[bc * h * w..(bc + 1) * h * w];
                tap_runs(k, self.pad, h, w, |tap, col, pixel, len| {
                    let row = tap * h * w + col;
                    dst[row..row + len].copy_from_slice(&src[pixel..pixel + len]);
                });
            });
        Ok((CpuStorage::F32(out), Shape::from((b, c * k * k, h * w))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (_, _, h, w) = arg.dims4()?;
        Ok(Some(grad.contiguous()?.apply_op1_no_bwd(&Col2im {
            k: self.k,
            pad: self.pad,
            h,
            w,
        })?))
    }
}

impl CustomOp1 for Col2im {
    fn name(&self) -> &'static str {
        "col2im"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, ckk, hw) = l.shape().dims3()?;
        let (k, h, w) = (self.k, self.h, self.w);
        let c = ckk / (k * k);
        let g = contiguous(s, l, "col2im")?;
        debug_assert_eq!(hw, h * w);
        let mut out = vec![0.0f32; b * c * h * w];
        out.par_chunks_mut(h * w).enumerate().for_each(|(bc, dst)| {
            let src = &g[bc * k * k * h * w..(bc + 1) * k * k * h * w];
            tap_runs(k, self.pad, h, w, |tap, col, pixel, len| {
                let row = tap * h * w + col;
                for (d, g) in dst[pixel..pixel + len].iter_mut().zip(&src[row..row + len]) {
                    *d += g;
                }
            });
        });
        Ok((CpuStorage::F32(out), Shape::from((b, c, h, w))))
    }
}

/// Columns for a stride-1 k x k convolution with zero padding `pad` (see `Im2col`).
pub fn im2col(x: &Tensor, k: usize, pad: usize) -> Result<Tensor> {
    x.contiguous()?.apply_op1(Im2col { k, pad })
}

/// GroupNorm over [B, C, ...] (biased variance, like torch and the engine), optionally
/// followed by SiLU, as one op.
struct GroupNormOp {
    groups: usize,
    eps: f32,
    silu: bool,
}

/// Mean and 1/sqrt(var + eps) of one (sample, group) slice.
fn moments(x: &[f32], eps: f32) -> (f32, f32) {
    let n = x.len() as f64;
    let mean = x.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = x
        .iter()
        .map(|&v| (v as f64 - mean) * (v as f64 - mean))
        .sum::<f64>()
        / n;
    (mean as f32, 1.0 / (var as f32 + eps).sqrt())
}

fn sigmoid(z: f32) -> f32 {
    1.0 / (1.0 + (-z).exp())
}

impl GroupNormOp {
    fn dims(&self, l: &Layout) -> Result<(usize, usize, usize)> {
        let d = l.shape().dims();
        if d.len() < 2 || !d[1].is_multiple_of(self.groups) {
            candle_core::bail!("group_norm: shape {d:?} with {} groups", self.groups);
        }
        Ok((d[0], d[1], d[2..].iter().product()))
    }
}

impl CustomOp3 for GroupNormOp {
    fn name(&self) -> &'static str {
        "group_norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (_, c, hw) = self.dims(l1)?;
        let (x, gamma, beta) = (
            contiguous(s1, l1, "group_norm x")?,
            contiguous(s2, l2, "group_norm weight")?,
            contiguous(s3, l3, "group_norm bias")?,
        );
        let cg = c / self.groups;
        let mut out = vec![0.0f32; x.len()];
        out.par_chunks_mut(cg * hw)
            .zip(x.par_chunks(cg * hw))
            .enumerate()
            .for_each(|(bg, (dst, src))| {
                let g = bg % self.groups;
                let (mean, inv) = moments(src, self.eps);
                for j in 0..cg {
                    let ch = g * cg + j;
                    let (a, b) = (gamma[ch] * inv, beta[ch] - gamma[ch] * inv * mean);
                    for i in j * hw..(j + 1) * hw {
                        let z = src[i] * a + b;
                        dst[i] = if self.silu { z * sigmoid(z) } else { z };
                    }
                }
            });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        beta: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let c = gamma.dim(0)?;
        let n = x.elem_count();
        // One op returns [dx (N), dgamma (C), dbeta (C)] flattened.
        let packed = x.apply_op3_no_bwd(
            &gamma.contiguous()?,
            &Tensor::cat(
                &[&grad.contiguous()?.flatten_all()?, &beta.contiguous()?],
                0,
            )?,
            &GroupNormGrad {
                groups: self.groups,
                eps: self.eps,
                silu: self.silu,
                shape: x.shape().clone(),
            },
        )?;
        Ok((
            Some(packed.narrow(0, 0, n)?.reshape(x.shape())?),
            Some(packed.narrow(0, n, c)?),
            Some(packed.narrow(0, n + c, c)?),
        ))
    }
}

/// Backward of `GroupNormOp`; its third input is [grad (N), beta (C)].
struct GroupNormGrad {
    groups: usize,
    eps: f32,
    silu: bool,
    shape: Shape,
}

impl CustomOp3 for GroupNormGrad {
    fn name(&self) -> &'static str {
        "group_norm_grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let d = self.shape.dims();
        let (c, hw) = (d[1], d[2..].iter().product::<usize>());
        let (x, gamma, gb) = (
            contiguous(s1, l1, "group_norm x")?,
            contiguous(s2, l2, "group_norm weight")?,
            contiguous(s3, l3, "group_norm grad")?,
        );
        let n = x.len();
        let (grad, beta) = (&gb[..n], &gb[n..]);
        let cg = c / self.groups;
        // Per (sample, group): dx, and this slice's share of dgamma / dbeta.
        let parts: Vec<(Vec<f32>, Vec<f32>, Vec<f32>)> = x
            .par_chunks(cg * hw)
            .zip(grad.par_chunks(cg * hw))
            .enumerate()
            .map(|(bg, (xs, gs))| {
                let g = bg % self.groups;
                let (mean, inv) = moments(xs, self.eps);
                let (mut dgamma, mut dbeta) = (vec![0.0f32; cg], vec![0.0f32; cg]);
                // dz (gradient at the affine output), then dxhat = dz * gamma.
                let mut dxhat = vec![0.0f32; cg * hw];
                let (mut sum_d, mut sum_dx) = (0.0f64, 0.0f64);
                for j in 0..cg {
                    let ch = g * cg + j;
                    let (mut dg, mut db) = (0.0f64, 0.0f64);
                    for i in j * hw..(j + 1) * hw {
                        let xhat = (xs[i] - mean) * inv;
                        let mut dz = gs[i];
                        if self.silu {
                            let z = xhat * gamma[ch] + beta[ch];
                            let s = sigmoid(z);
                            dz *= s * (1.0 + z * (1.0 - s));
                        }
                        dg += (dz * xhat) as f64;
                        db += dz as f64;
                        let d = dz * gamma[ch];
                        dxhat[i] = d;
                        sum_d += d as f64;
                        sum_dx += (d * xhat) as f64;
                    }
                    dgamma[j] = dg as f32;
                    dbeta[j] = db as f32;
                }
                let m = (cg * hw) as f64;
                let (mean_d, mean_dx) = ((sum_d / m) as f32, (sum_dx / m) as f32);
                let dx: Vec<f32> = (0..cg * hw)
                    .map(|i| inv * (dxhat[i] - mean_d - (xs[i] - mean) * inv * mean_dx))
                    .collect();
                (dx, dgamma, dbeta)
            })
            .collect();
        let mut out = Vec::with_capacity(n + 2 * c);
        for p in &parts {
            out.extend_from_slice(&p.0);
        }
        let (mut dgamma, mut dbeta) = (vec![0.0f32; c], vec![0.0f32; c]);
        for (bg, p) in parts.iter().enumerate() {
            let g = bg % self.groups;
            for j in 0..cg {
                dgamma[g * cg + j] += p.1[j];
                dbeta[g * cg + j] += p.2[j];
            }
        }
        out.extend_from_slice(&dgamma);
        out.extend_from_slice(&dbeta);
        Ok((CpuStorage::F32(out), Shape::from(n + 2 * c)))
    }
}

/// GroupNorm with the names and defaults of `candle_nn::group_norm` (weight 1, bias 0).
pub struct GroupNorm {
    weight: Tensor,
    bias: Tensor,
    groups: usize,
    eps: f32,
}

pub fn group_norm(groups: usize, channels: usize, eps: f64, vb: VarBuilder) -> Result<GroupNorm> {
    if !channels.is_multiple_of(groups) {
        candle_core::bail!("group_norm: {channels} channels do not split into {groups} groups");
    }
    let weight = vb.get_with_hints(channels, "weight", Init::Const(1.0))?;
    let bias = vb.get_with_hints(channels, "bias", Init::Const(0.0))?;
    Ok(GroupNorm {
        weight,
        bias,
        groups,
        eps: eps as f32,
    })
}

impl GroupNorm {
    fn apply(&self, x: &Tensor, silu: bool) -> Result<Tensor> {
        x.contiguous()?.apply_op3(
            &self.weight,
            &self.bias,
            GroupNormOp {
                groups: self.groups,
                eps: self.eps,
                silu,
            },
        )
    }

    /// SiLU(GroupNorm(x)) in one op.
    pub fn forward_silu(&self, x: &Tensor) -> Result<Tensor> {
        self.apply(x, true)
    }
}

impl Module for GroupNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.apply(x, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn random(shape: &[usize], seed: u64) -> Tensor {
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| StandardNormal.sample(&mut rng)).collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn rel(a: &Tensor, b: &Tensor) -> f32 {
        let d = (a - b)
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
            .sqrt();
        d / b
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
            .sqrt()
            .max(1e-30)
    }

    /// candle's composed im2col (the one `conv.rs` used before).
    fn im2col_reference(x: &Tensor, k: usize, p: usize) -> Tensor {
        let (b, c, h, w) = x.dims4().unwrap();
        let padded = x
            .pad_with_zeros(2, p, p)
            .unwrap()
            .pad_with_zeros(3, p, p)
            .unwrap();
        let shifted: Vec<Tensor> = (0..k * k)
            .map(|i| {
                padded
                    .narrow(2, i / k, h)
                    .unwrap()
                    .narrow(3, i % k, w)
                    .unwrap()
            })
            .collect();
        Tensor::stack(&shifted, 2)
            .unwrap()
            .reshape((b, c * k * k, h * w))
            .unwrap()
    }

    #[test]
    fn im2col_and_its_gradient_match_the_composed_ops() {
        for (k, p) in [(3, 1), (5, 2)] {
            let x = Var::from_tensor(&random(&[2, 3, 5, 7], 1)).unwrap();
            let probe = random(&[2, 3 * k * k, 35], 2);
            let (ours, reference) = (im2col(&x, k, p).unwrap(), im2col_reference(&x, k, p));
            assert_eq!(rel(&ours, &reference), 0.0, "k {k}");
            let g1 = (ours * &probe)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let g2 = (reference * &probe)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let e = rel(g1.get(&x).unwrap(), g2.get(&x).unwrap());
            assert!(e < 1e-6, "k {k}: im2col gradient relative L2 {e:.2e}");
        }
    }

    #[test]
    fn group_norm_and_its_gradients_match_candle_nn() {
        for silu in [false, true] {
            let x = Var::from_tensor(&random(&[3, 8, 4, 5], 3).affine(2.0, 0.5).unwrap()).unwrap();
            let w = Var::from_tensor(&random(&[8], 4).affine(0.5, 1.0).unwrap()).unwrap();
            let b = Var::from_tensor(&random(&[8], 5)).unwrap();
            let ours = GroupNorm {
                weight: w.as_tensor().clone(),
                bias: b.as_tensor().clone(),
                groups: 4,
                eps: 1e-5,
            };
            let reference =
                candle_nn::GroupNorm::new(w.as_tensor().clone(), b.as_tensor().clone(), 8, 4, 1e-5)
                    .unwrap();
            let (mut y1, mut y2) = (ours.forward(&x).unwrap(), reference.forward(&x).unwrap());
            if silu {
                (y1, y2) = (ours.forward_silu(&x).unwrap(), y2.silu().unwrap());
            }
            let e = rel(&y1, &y2);
            assert!(e < 1e-6, "silu {silu}: forward relative L2 {e:.2e}");
            let probe = random(&[3, 8, 4, 5], 6);
            let g1 = (y1 * &probe)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let g2 = (y2 * &probe)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            for (name, v) in [("x", &x), ("weight", &w), ("bias", &b)] {
                let e = rel(g1.get(v).unwrap(), g2.get(v).unwrap());
                assert!(e < 1e-5, "silu {silu}: d{name} relative L2 {e:.2e}");
            }
        }
    }
}
