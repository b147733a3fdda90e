//! CPU mirrors of the WGSL kernels, one function per entry point with the same name,
//! written loop for loop like the shader (same accumulation order), and the CPU
//! reference backend that evaluates a network with them.

// The mirrors index their buffers by invocation id as the shaders do; iterator rewrites
// would hide the correspondence with the WGSL.
#![allow(clippy::needless_range_loop)]

pub mod attention;
pub mod common;
pub mod conv2d;
pub mod elementwise;
pub mod embed;
pub mod matmul;
pub mod norm;
pub mod peak;
pub mod planning;
pub mod reduce;
pub mod resample;
pub mod sampler;

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::ops::{
    self, Activation, AttentionDesc, Backend, BinaryOp, Conv2dDesc, GoalParams, MatmulDesc, Noise,
    SamplerParams, SeqView, StepCoefficients,
};

/// A host tensor: shared data and a shape.
#[derive(Debug, Clone, PartialEq)]
pub struct CpuTensor {
    pub data: Arc<Vec<f32>>,
    pub shape: Vec<usize>,
}

impl CpuTensor {
    pub fn new(data: Vec<f32>, shape: &[usize]) -> Result<Self> {
        crate::error::expect_shape(
            "tensor data length",
            &[data.len()],
            &[shape.iter().product()],
        )?;
        Ok(CpuTensor {
            data: Arc::new(data),
            shape: shape.to_vec(),
        })
    }

    fn filled(shape: &[usize]) -> Vec<f32> {
        vec![0.0; shape.iter().product()]
    }
}

/// The CPU reference backend: evaluates each op immediately.
#[derive(Debug, Default)]
pub struct CpuBackend;

fn data(t: Option<&CpuTensor>) -> Option<&[f32]> {
    t.map(|t| t.data.as_slice())
}

impl Backend for CpuBackend {
    type Tensor = CpuTensor;

    fn shape(&self, t: &CpuTensor) -> Vec<usize> {
        t.shape.clone()
    }

    fn constant(&mut self, _label: &str, data: &[f32], shape: &[usize]) -> Result<CpuTensor> {
        CpuTensor::new(data.to_vec(), shape)
    }

    fn reshape(&mut self, t: &CpuTensor, shape: &[usize]) -> Result<CpuTensor> {
        let (had, want): (usize, usize) = (t.shape.iter().product(), shape.iter().product());
        if had != want {
            return Err(Error::Shape {
                what: "reshape".into(),
                expected: format!("{had} elements"),
                got: format!("{shape:?}"),
            });
        }
        Ok(CpuTensor {
            data: t.data.clone(),
            shape: shape.to_vec(),
        })
    }

    fn matmul(
        &mut self,
        a: &CpuTensor,
        b: &CpuTensor,
        d: MatmulDesc<'_, CpuTensor>,
    ) -> Result<CpuTensor> {
        fn s(t: Option<&CpuTensor>) -> Option<&[usize]> {
            t.map(|t| t.shape.as_slice())
        }
        let (p, out_shape) = ops::matmul_params(
            &a.shape,
            &b.shape,
            d.trans_a,
            d.trans_b,
            d.alpha,
            s(d.bias),
            d.row_bias,
            s(d.residual),
            s(d.scale),
        )?;
        let mut y = CpuTensor::filled(&out_shape);
        matmul::matmul(
            &p,
            d.trans_a,
            d.trans_b,
            d.row_bias,
            d.act,
            &a.data,
            &b.data,
            data(d.bias),
            data(d.scale),
            data(d.residual),
            &mut y,
        );
        CpuTensor::new(y, &out_shape)
    }

    fn layer_norm(
        &mut self,
        x: &CpuTensor,
        w: &CpuTensor,
        b: &CpuTensor,
        eps: f32,
    ) -> Result<CpuTensor> {
        let p = ops::layer_norm_params(&x.shape, &w.shape, &b.shape, eps)?;
        let mut y = CpuTensor::filled(&x.shape);
        norm::layer_norm(&p, &x.data, &w.data, &b.data, &mut y);
        CpuTensor::new(y, &x.shape)
    }

    fn group_norm(
        &mut self,
        x: &CpuTensor,
        w: &CpuTensor,
        b: &CpuTensor,
        groups: usize,
        eps: f32,
        film: Option<&CpuTensor>,
        silu: bool,
    ) -> Result<CpuTensor> {
        let p = ops::group_norm_params(
            &x.shape,
            &w.shape,
            &b.shape,
            groups,
            eps,
            film.map(|f| f.shape.as_slice()),
        )?;
        let mut y = CpuTensor::filled(&x.shape);
        norm::group_norm(&p, &x.data, &w.data, &b.data, data(film), silu, &mut y);
        CpuTensor::new(y, &x.shape)
    }

    fn attention(
        &mut self,
        q: SeqView<'_, CpuTensor>,
        k: SeqView<'_, CpuTensor>,
        v: SeqView<'_, CpuTensor>,
        d: AttentionDesc,
    ) -> Result<CpuTensor> {
        let (p, out_shape) = ops::attention_params(
            &q,
            q.tensor.data.len(),
            &k,
            k.tensor.data.len(),
            &v,
            v.tensor.data.len(),
            &d,
        )?;
        let mut y = CpuTensor::filled(&out_shape);
        attention::attention(&p, &q.tensor.data, &k.tensor.data, &v.tensor.data, &mut y);
        CpuTensor::new(y, &out_shape)
    }

    fn conv2d(
        &mut self,
        x: &CpuTensor,
        w: &CpuTensor,
        d: Conv2dDesc<'_, CpuTensor>,
    ) -> Result<CpuTensor> {
        fn s(t: Option<&CpuTensor>) -> Option<&[usize]> {
            t.map(|t| t.shape.as_slice())
        }
        let (p, out_shape) = ops::conv2d_params(
            &x.shape,
            &w.shape,
            d.stride,
            d.padding,
            s(d.bias),
            s(d.channel_add),
            d.channel_add_row,
            s(d.residual),
            d.out_scale,
        )?;
        let mut y = CpuTensor::filled(&out_shape);
        conv2d::conv2d(
            &p,
            &x.data,
            &w.data,
            data(d.bias),
            data(d.channel_add),
            data(d.residual),
            &mut y,
        );
        CpuTensor::new(y, &out_shape)
    }

    fn resize_nearest(&mut self, x: &CpuTensor, out_h: usize, out_w: usize) -> Result<CpuTensor> {
        let (p, out_shape) = ops::resize_params(&x.shape, out_h, out_w)?;
        let mut y = CpuTensor::filled(&out_shape);
        resample::resize_nearest(&p, &x.data, &mut y);
        CpuTensor::new(y, &out_shape)
    }

    fn resize_bicubic(&mut self, x: &CpuTensor, out_h: usize, out_w: usize) -> Result<CpuTensor> {
        let (p, out_shape) = ops::resize_params(&x.shape, out_h, out_w)?;
        let mut y = CpuTensor::filled(&out_shape);
        resample::resize_bicubic(&p, &x.data, &mut y);
        CpuTensor::new(y, &out_shape)
    }

    fn unary(&mut self, x: &CpuTensor, act: Activation) -> Result<CpuTensor> {
        let p = ops::unary_params(&x.shape)?;
        let mut y = CpuTensor::filled(&x.shape);
        elementwise::unary(&p, act, &x.data, &mut y);
        CpuTensor::new(y, &x.shape)
    }

    fn binary(&mut self, a: &CpuTensor, b: &CpuTensor, op: BinaryOp) -> Result<CpuTensor> {
        let p = ops::binary_params(&a.shape, &b.shape)?;
        let mut y = CpuTensor::filled(&a.shape);
        elementwise::binary(&p, op, &a.data, &b.data, &mut y);
        CpuTensor::new(y, &a.shape)
    }

    fn geglu(&mut self, x: &CpuTensor) -> Result<CpuTensor> {
        let (p, out_shape) = ops::geglu_params(&x.shape)?;
        let mut y = CpuTensor::filled(&out_shape);
        elementwise::geglu(&p, &x.data, &mut y);
        CpuTensor::new(y, &out_shape)
    }

    fn concat_channels(&mut self, a: &CpuTensor, b: &CpuTensor) -> Result<CpuTensor> {
        let (p, out_shape) = ops::concat_params(&a.shape, &b.shape)?;
        let mut y = CpuTensor::filled(&out_shape);
        elementwise::concat_channels(&p, &a.data, &b.data, &mut y);
        CpuTensor::new(y, &out_shape)
    }

    fn vit_tokens(
        &mut self,
        patches: &CpuTensor,
        cls: &CpuTensor,
        pos: &CpuTensor,
    ) -> Result<CpuTensor> {
        let (p, out_shape) = ops::vit_tokens_params(&patches.shape, &cls.shape, &pos.shape)?;
        let mut y = CpuTensor::filled(&out_shape);
        embed::vit_tokens(&p, &patches.data, &cls.data, &pos.data, &mut y);
        CpuTensor::new(y, &out_shape)
    }

    fn vit_patch_map(&mut self, tokens: &CpuTensor, gh: usize, gw: usize) -> Result<CpuTensor> {
        let (p, out_shape) = ops::vit_patch_map_params(&tokens.shape, gh, gw)?;
        let mut y = CpuTensor::filled(&out_shape);
        embed::vit_patch_map(&p, &tokens.data, &mut y);
        CpuTensor::new(y, &out_shape)
    }

    fn film(&mut self, x: &CpuTensor, f: &CpuTensor) -> Result<CpuTensor> {
        let p = ops::film_params(&x.shape, &f.shape)?;
        let mut y = CpuTensor::filled(&x.shape);
        elementwise::film(&p, &x.data, &f.data, &mut y);
        CpuTensor::new(y, &x.shape)
    }

    fn transpose(&mut self, x: &CpuTensor) -> Result<CpuTensor> {
        let (p, out_shape) = ops::transpose_params(&x.shape)?;
        let mut y = CpuTensor::filled(&out_shape);
        elementwise::transpose(&p, &x.data, &mut y);
        CpuTensor::new(y, &out_shape)
    }

    fn softmax_centroid(
        &mut self,
        x: &CpuTensor,
        temperature: f32,
    ) -> Result<(CpuTensor, CpuTensor)> {
        let p = ops::softmax_centroid_params(&x.shape, temperature)?;
        let mut probs = CpuTensor::filled(&x.shape);
        let mut centroid = vec![0.0; 2 * p.maps as usize];
        reduce::softmax_centroid(&p, &x.data, &mut probs, &mut centroid);
        Ok((
            CpuTensor::new(probs, &x.shape)?,
            CpuTensor::new(centroid, &[p.maps as usize, 2])?,
        ))
    }

    fn scheduler_step(
        &mut self,
        x: &CpuTensor,
        model: &CpuTensor,
        model_offset: usize,
        noise: Noise<'_, CpuTensor>,
        coefficients: &CpuTensor,
        step: usize,
    ) -> Result<CpuTensor> {
        let noise_len = match noise {
            Noise::Buffer { tensor, offset } => Some((tensor.data.len(), offset)),
            _ => None,
        };
        let mut p = ops::sampler_params(
            &x.shape,
            model.data.len(),
            model_offset,
            noise_len,
            &coefficients.shape,
            step,
        )?;
        let source = match noise {
            Noise::None => sampler::NoiseSource::None,
            Noise::Buffer { tensor, .. } => sampler::NoiseSource::Buffer(&tensor.data),
            Noise::Seeded { seed, stream } => {
                p.noise_stream = stream;
                sampler::NoiseSource::Seeded(seed_of(seed)?)
            }
        };
        let table: &[StepCoefficients] = bytemuck::cast_slice(&coefficients.data);
        let mut y = CpuTensor::filled(&x.shape);
        sampler::scheduler_step(&p, &x.data, &model.data, source, table, &mut y);
        CpuTensor::new(y, &x.shape)
    }

    fn sample_noise(
        &mut self,
        shape: &[usize],
        seed: &CpuTensor,
        stream: u32,
    ) -> Result<CpuTensor> {
        let n: usize = shape.iter().product();
        ops::check_len("noise", n)?;
        let p = SamplerParams {
            n: n as u32,
            noise_stream: stream,
            ..Default::default()
        };
        let mut y = vec![0.0; n];
        sampler::sample_noise(&p, seed_of(seed)?, &mut y);
        CpuTensor::new(y, shape)
    }

    fn select_goal(
        &mut self,
        t: &CpuTensor,
        request: &CpuTensor,
        p: &GoalParams,
    ) -> Result<CpuTensor> {
        ops::planning_check(&t.shape, &request.shape, None, p)?;
        let mut goal = vec![0.0; 4];
        planning::select_goal(p, &t.data, &request.data, &mut goal);
        CpuTensor::new(goal, &[4])
    }

    fn start_goal_map(
        &mut self,
        t: &CpuTensor,
        request: &CpuTensor,
        goal: &CpuTensor,
        p: &GoalParams,
    ) -> Result<CpuTensor> {
        ops::planning_check(&t.shape, &request.shape, Some(&goal.shape), p)?;
        let shape = [1, 2, p.height as usize, p.width as usize];
        let mut cond = CpuTensor::filled(&shape);
        planning::start_goal_map(p, &t.data, &request.data, &goal.data, &mut cond);
        CpuTensor::new(cond, &shape)
    }
}

/// The seed held by a one-element seed tensor (see `ops::seed_tensor_data`).
fn seed_of(t: &CpuTensor) -> Result<u32> {
    if t.data.len() != 1 {
        return Err(Error::Shape {
            what: "noise seed".into(),
            expected: "[1]".into(),
            got: format!("{:?}", t.shape),
        });
    }
    Ok(t.data[0].to_bits())
}
