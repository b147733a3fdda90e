//! What a network costs, op by op, without running it: [`CostBackend`] implements
//! [`Backend`] on shapes alone and counts, per op, the dense arithmetic (matmul, convolution
//! and attention, 2 FLOPs per multiply-add, the convention of FLOP counters such as
//! PyTorch's) and the compulsory memory traffic (every operand read once and the result
//! written once, in f32). Any network written against `Backend` (the whole inference of
//! `pipeline::run_inference` included) runs on it unchanged, so the counts follow the code.
//!
//! From the counts, [`CostReport::floor_seconds`] gives the roofline floor on a device of
//! known peak FLOP/s and bandwidth: the sum over ops of max(FLOPs / peak, bytes / bandwidth).

use std::collections::BTreeMap;

use crate::error::{Error, Result};
use crate::ops::{
    self, Activation, AttentionDesc, Backend, BinaryOp, Conv2dDesc, GoalParams, MatmulDesc, Noise,
    SeqView,
};

/// A tensor as the cost backend sees it: a shape.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShapeOnly {
    pub shape: Vec<usize>,
}

impl ShapeOnly {
    pub fn new(shape: &[usize]) -> Self {
        ShapeOnly {
            shape: shape.to_vec(),
        }
    }

    fn bytes(&self) -> u64 {
        4 * self.shape.iter().product::<usize>() as u64
    }
}

/// One op's cost.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OpCost {
    /// The `Backend` method (`matmul`, `conv2d`, ...).
    pub op: &'static str,
    /// Dense FLOPs (0 for ops without a multiply-add core: norms, elementwise, resampling).
    pub flops: u64,
    /// Bytes read and written at least once.
    pub bytes: u64,
}

/// Counts the cost of every op run on it.
#[derive(Debug, Default)]
pub struct CostBackend {
    pub ops: Vec<OpCost>,
}

/// Totals per op kind and overall.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CostReport {
    pub ops: usize,
    pub flops: u64,
    pub bytes: u64,
    /// (op count, FLOPs, bytes) per op kind.
    pub by_op: BTreeMap<&'static str, (usize, u64, u64)>,
    op_list: Vec<OpCost>,
}

impl CostReport {
    /// The roofline floor in seconds on a device with `peak_flops` FLOP/s and
    /// `peak_bytes_per_second` of memory bandwidth: each op bound by the slower of the two.
    pub fn floor_seconds(&self, peak_flops: f64, peak_bytes_per_second: f64) -> f64 {
        self.op_list
            .iter()
            .map(|o| (o.flops as f64 / peak_flops).max(o.bytes as f64 / peak_bytes_per_second))
            .sum()
    }

    /// Arithmetic intensity of the whole run (FLOPs per byte).
    pub fn intensity(&self) -> f64 {
        self.flops as f64 / self.bytes.max(1) as f64
    }
}

impl CostBackend {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn report(&self) -> CostReport {
        let mut r = CostReport {
            ops: self.ops.len(),
            op_list: self.ops.clone(),
            ..Default::default()
        };
        for o in &self.ops {
            r.flops += o.flops;
            r.bytes += o.bytes;
            let e = r.by_op.entry(o.op).or_default();
            e.0 += 1;
            e.1 += o.flops;
            e.2 += o.bytes;
        }
        r
    }

    fn record(
        &mut self,
        op: &'static str,
        flops: u64,
        operands: &[Option<&ShapeOnly>],
        out: &ShapeOnly,
    ) {
        let bytes = operands.iter().flatten().map(|t| t.bytes()).sum::<u64>() + out.bytes();
        self.ops.push(OpCost { op, flops, bytes });
    }
}

fn shape_of(t: Option<&ShapeOnly>) -> Option<&[usize]> {
    t.map(|t| t.shape.as_slice())
}

/// Bytes of the elements an attention operand view reads.
fn view_bytes(v: &SeqView<'_, ShapeOnly>, d: &AttentionDesc) -> u64 {
    let batches = if v.batch_stride == 0 { 1 } else { d.batch };
    4 * (batches * v.len * d.heads * d.head_dim) as u64
}

impl Backend for CostBackend {
    type Tensor = ShapeOnly;

    fn shape(&self, t: &ShapeOnly) -> Vec<usize> {
        t.shape.clone()
    }

    fn constant(&mut self, _label: &str, data: &[f32], shape: &[usize]) -> Result<ShapeOnly> {
        crate::error::expect_shape(
            "constant data length",
            &[data.len()],
            &[shape.iter().product()],
        )?;
        Ok(ShapeOnly::new(shape))
    }

    fn reshape(&mut self, t: &ShapeOnly, shape: &[usize]) -> Result<ShapeOnly> {
        let (had, want): (usize, usize) = (t.shape.iter().product(), shape.iter().product());
        if had != want {
            return Err(Error::Shape {
                what: "reshape".into(),
                expected: format!("{had} elements"),
                got: format!("{shape:?}"),
            });
        }
        Ok(ShapeOnly::new(shape))
    }

    fn matmul(
        &mut self,
        a: &ShapeOnly,
        b: &ShapeOnly,
        d: MatmulDesc<'_, ShapeOnly>,
    ) -> Result<ShapeOnly> {
        let (p, out_shape) = ops::matmul_params(
            &a.shape,
            &b.shape,
            d.trans_a,
            d.trans_b,
            d.alpha,
            shape_of(d.bias),
            d.row_bias,
            shape_of(d.residual),
            shape_of(d.scale),
        )?;
        let out = ShapeOnly::new(&out_shape);
        let flops = 2 * p.m as u64 * p.n as u64 * p.k as u64 * p.batch as u64;
        self.record(
            "matmul",
            flops,
            &[Some(a), Some(b), d.bias, d.residual, d.scale],
            &out,
        );
        Ok(out)
    }

    fn layer_norm(
        &mut self,
        x: &ShapeOnly,
        w: &ShapeOnly,
        b: &ShapeOnly,
        eps: f32,
    ) -> Result<ShapeOnly> {
        ops::layer_norm_params(&x.shape, &w.shape, &b.shape, eps)?;
        let out = x.clone();
        self.record("layer_norm", 0, &[Some(x), Some(w), Some(b)], &out);
        Ok(out)
    }

    fn group_norm(
        &mut self,
        x: &ShapeOnly,
        w: &ShapeOnly,
        b: &ShapeOnly,
        groups: usize,
        eps: f32,
        film: Option<&ShapeOnly>,
        _silu: bool,
    ) -> Result<ShapeOnly> {
        ops::group_norm_params(&x.shape, &w.shape, &b.shape, groups, eps, shape_of(film))?;
        let out = x.clone();
        self.record("group_norm", 0, &[Some(x), Some(w), Some(b), film], &out);
        Ok(out)
    }

    fn attention(
        &mut self,
        q: SeqView<'_, ShapeOnly>,
        k: SeqView<'_, ShapeOnly>,
        v: SeqView<'_, ShapeOnly>,
        d: AttentionDesc,
    ) -> Result<ShapeOnly> {
        let len = |t: &ShapeOnly| t.shape.iter().product::<usize>();
        let (_, out_shape) =
            ops::attention_params(&q, len(q.tensor), &k, len(k.tensor), &v, len(v.tensor), &d)?;
        let out = ShapeOnly::new(&out_shape);
        // QK^T and PV: 2 multiply-adds per (query, key, head channel).
        let flops = 4 * (d.batch * d.heads * q.len * k.len * d.head_dim) as u64;
        let bytes = view_bytes(&q, &d) + view_bytes(&k, &d) + view_bytes(&v, &d) + out.bytes();
        self.ops.push(OpCost {
            op: "attention",
            flops,
            bytes,
        });
        Ok(out)
    }

    fn conv2d(
        &mut self,
        x: &ShapeOnly,
        w: &ShapeOnly,
        d: Conv2dDesc<'_, ShapeOnly>,
    ) -> Result<ShapeOnly> {
        let (p, out_shape) = ops::conv2d_params(
            &x.shape,
            &w.shape,
            d.stride,
            d.padding,
            shape_of(d.bias),
            shape_of(d.channel_add),
            d.channel_add_row,
            shape_of(d.residual),
            d.out_scale,
        )?;
        let out = ShapeOnly::new(&out_shape);
        let flops = 2
            * (p.batch as u64)
            * (p.out_channels as u64)
            * (p.out_h as u64)
            * (p.out_w as u64)
            * (p.in_channels as u64)
            * (p.kernel_h as u64)
            * (p.kernel_w as u64);
        self.record(
            "conv2d",
            flops,
            &[Some(x), Some(w), d.bias, d.channel_add, d.residual],
            &out,
        );
        Ok(out)
    }

    fn resize_nearest(&mut self, x: &ShapeOnly, out_h: usize, out_w: usize) -> Result<ShapeOnly> {
        let (_, out_shape) = ops::resize_params(&x.shape, out_h, out_w)?;
        let out = ShapeOnly::new(&out_shape);
        self.record("resize_nearest", 0, &[Some(x)], &out);
        Ok(out)
    }

    fn resize_bicubic(&mut self, x: &ShapeOnly, out_h: usize, out_w: usize) -> Result<ShapeOnly> {
        let (_, out_shape) = ops::resize_params(&x.shape, out_h, out_w)?;
        let out = ShapeOnly::new(&out_shape);
        self.record("resize_bicubic", 0, &[Some(x)], &out);
        Ok(out)
    }

    fn unary(&mut self, x: &ShapeOnly, _act: Activation) -> Result<ShapeOnly> {
        ops::unary_params(&x.shape)?;
        let out = x.clone();
        self.record("unary", 0, &[Some(x)], &out);
        Ok(out)
    }

    fn binary(&mut self, a: &ShapeOnly, b: &ShapeOnly, _op: BinaryOp) -> Result<ShapeOnly> {
        ops::binary_params(&a.shape, &b.shape)?;
        let out = a.clone();
        self.record("binary", 0, &[Some(a), Some(b)], &out);
        Ok(out)
    }

    fn geglu(&mut self, x: &ShapeOnly) -> Result<ShapeOnly> {
        let (_, out_shape) = ops::geglu_params(&x.shape)?;
        let out = ShapeOnly::new(&out_shape);
        self.record("geglu", 0, &[Some(x)], &out);
        Ok(out)
    }

    fn concat_channels(&mut self, a: &ShapeOnly, b: &ShapeOnly) -> Result<ShapeOnly> {
        let (_, out_shape) = ops::concat_params(&a.shape, &b.shape)?;
        let out = ShapeOnly::new(&out_shape);
        self.record("concat_channels", 0, &[Some(a), Some(b)], &out);
        Ok(out)
    }

    fn vit_tokens(
        &mut self,
        patches: &ShapeOnly,
        cls: &ShapeOnly,
        pos: &ShapeOnly,
    ) -> Result<ShapeOnly> {
        let (_, out_shape) = ops::vit_tokens_params(&patches.shape, &cls.shape, &pos.shape)?;
        let out = ShapeOnly::new(&out_shape);
        self.record(
            "vit_tokens",
            0,
            &[Some(patches), Some(cls), Some(pos)],
            &out,
        );
        Ok(out)
    }

    fn vit_patch_map(&mut self, tokens: &ShapeOnly, gh: usize, gw: usize) -> Result<ShapeOnly> {
        let (_, out_shape) = ops::vit_patch_map_params(&tokens.shape, gh, gw)?;
        let out = ShapeOnly::new(&out_shape);
        // Reads the patch tokens only (the CLS row is skipped).
        self.ops.push(OpCost {
            op: "vit_patch_map",
            flops: 0,
            bytes: 2 * out.bytes(),
        });
        Ok(out)
    }

    fn film(&mut self, x: &ShapeOnly, f: &ShapeOnly) -> Result<ShapeOnly> {
        ops::film_params(&x.shape, &f.shape)?;
        let out = x.clone();
        self.record("film", 0, &[Some(x), Some(f)], &out);
        Ok(out)
    }

    fn transpose(&mut self, x: &ShapeOnly) -> Result<ShapeOnly> {
        let (_, out_shape) = ops::transpose_params(&x.shape)?;
        let out = ShapeOnly::new(&out_shape);
        self.record("transpose", 0, &[Some(x)], &out);
        Ok(out)
    }

    fn softmax_centroid(
        &mut self,
        x: &ShapeOnly,
        temperature: f32,
    ) -> Result<(ShapeOnly, ShapeOnly)> {
        let p = ops::softmax_centroid_params(&x.shape, temperature)?;
        let centroid = ShapeOnly::new(&[p.maps as usize, 2]);
        self.ops.push(OpCost {
            op: "softmax_centroid",
            flops: 0,
            bytes: 2 * x.bytes() + centroid.bytes(),
        });
        Ok((x.clone(), centroid))
    }

    fn sample_noise(
        &mut self,
        shape: &[usize],
        _seed: &ShapeOnly,
        _stream: u32,
    ) -> Result<ShapeOnly> {
        ops::check_len("noise", shape.iter().product())?;
        let out = ShapeOnly::new(shape);
        self.record("sample_noise", 0, &[], &out);
        Ok(out)
    }

    fn select_goal(
        &mut self,
        t: &ShapeOnly,
        request: &ShapeOnly,
        p: &GoalParams,
    ) -> Result<ShapeOnly> {
        ops::planning_check(&t.shape, &request.shape, None, p)?;
        let out = ShapeOnly::new(&[4]);
        self.record("select_goal", 0, &[Some(t), Some(request)], &out);
        Ok(out)
    }

    fn start_goal_map(
        &mut self,
        t: &ShapeOnly,
        request: &ShapeOnly,
        goal: &ShapeOnly,
        p: &GoalParams,
    ) -> Result<ShapeOnly> {
        ops::planning_check(&t.shape, &request.shape, Some(&goal.shape), p)?;
        let out = ShapeOnly::new(&[1, 2, p.height as usize, p.width as usize]);
        self.record(
            "start_goal_map",
            0,
            &[Some(t), Some(request), Some(goal)],
            &out,
        );
        Ok(out)
    }

    fn scheduler_step(
        &mut self,
        x: &ShapeOnly,
        model: &ShapeOnly,
        model_offset: usize,
        noise: Noise<'_, ShapeOnly>,
        coefficients: &ShapeOnly,
        step: usize,
    ) -> Result<ShapeOnly> {
        let n: usize = model.shape.iter().product();
        let noise_len = match noise {
            Noise::Buffer { tensor, offset } => Some((tensor.shape.iter().product(), offset)),
            _ => None,
        };
        ops::sampler_params(
            &x.shape,
            n,
            model_offset,
            noise_len,
            &coefficients.shape,
            step,
        )?;
        let out = x.clone();
        // x, the model's output for x, stored noise when there is any, the result.
        let noise_bytes = if matches!(noise, Noise::Buffer { .. }) {
            out.bytes()
        } else {
            0
        };
        self.ops.push(OpCost {
            op: "scheduler_step",
            flops: 0,
            bytes: 3 * out.bytes() + noise_bytes,
        });
        Ok(out)
    }
}

/// The cost of one inference and of its parts, for `net` at the given options.
#[derive(Debug, Clone)]
pub struct InferenceCost {
    /// DINOv2 on one frame.
    pub backbone: CostReport,
    /// Adapter, state encoder, FiLM and decoder on one frame.
    pub student: CostReport,
    /// One UNet evaluation of all K candidates at one denoising step.
    pub unet_step: CostReport,
    /// The whole recorded inference (`pipeline::run_inference`): perception, goal, start-goal
    /// map, the conditioning prepared once, every denoising step and sampler update.
    pub whole: CostReport,
}

/// Counts [`InferenceCost`] by running the network's own code on [`CostBackend`] (nothing is
/// computed; weights are only read for their shapes).
pub fn inference_cost(
    net: &crate::model::network::Network,
    o: &crate::pipeline::InferOptions,
) -> Result<InferenceCost> {
    use crate::pipeline::{run_inference, InferenceInputs, StepPlan};
    let (h, w) = net.config.input_size;
    let pixels = ShapeOnly::new(&[1, 3, h, w]);
    let state = ShapeOnly::new(&[1, crate::model::student::STATE_DIM]);

    let mut be = CostBackend::new();
    let out = net.backbone.forward(&mut be, &pixels)?;
    let backbone = be.report();
    let features = be.vit_patch_map(&out.last_hidden_state, out.grid.0, out.grid.1)?;
    let mut be = CostBackend::new();
    let student = net.student.forward(&mut be, &features, &state)?;
    let student_cost = be.report();

    let plan = StepPlan::new(net, o)?;
    let map = net.config.student.map_size;
    let cond = ShapeOnly::new(&[1, 2, map, map]);
    let mut be = CostBackend::new();
    let mut prepared =
        net.unet
            .prepare_denoising(&mut be, &cond, &student.z_film, &plan.time_tables)?;
    let mut be = CostBackend::new();
    net.unet.denoise(
        &mut be,
        &ShapeOnly::new(&[o.candidates, 1, map, map]),
        &mut prepared,
        0,
    )?;
    let unet_step = be.report();

    let mut be = CostBackend::new();
    run_inference(
        &mut be,
        net,
        &plan,
        o.candidates,
        InferenceInputs {
            pixels: &pixels,
            state: &state,
            request: &ShapeOnly::new(&[ops::GOAL_REQUEST_FLOATS]),
            seed: &ShapeOnly::new(&[1]),
        },
    )?;
    Ok(InferenceCost {
        backbone,
        student: student_cost,
        unet_step,
        whole: be.report(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_linear_layer_costs_2mnk_flops_and_reads_each_operand_once() {
        let mut be = CostBackend::new();
        let x = ShapeOnly::new(&[2, 10, 48]);
        let w = be.constant("w", &vec![0.0; 32 * 48], &[32, 48]).unwrap();
        let b = be.constant("b", &[0.0; 32], &[32]).unwrap();
        let y = be.linear(&x, &w, Some(&b), Activation::Gelu).unwrap();
        assert_eq!(y.shape, vec![2, 10, 32]);
        let r = be.report();
        assert_eq!(r.ops, 1);
        assert_eq!(r.flops, 2 * 20 * 32 * 48);
        assert_eq!(r.bytes, 4 * (20 * 48 + 32 * 48 + 32 + 20 * 32));
        // Compute-bound at 1 FLOP/s and infinite bandwidth, memory-bound the other way round.
        assert_eq!(r.floor_seconds(1.0, f64::INFINITY), r.flops as f64);
        assert_eq!(r.floor_seconds(f64::INFINITY, 1.0), r.bytes as f64);
    }

    #[test]
    fn convolution_and_attention_count_their_multiply_adds() {
        let mut be = CostBackend::new();
        let x = ShapeOnly::new(&[4, 8, 16, 16]);
        let w = ShapeOnly::new(&[12, 8, 3, 3]);
        let y = be
            .conv2d(
                &x,
                &w,
                Conv2dDesc {
                    padding: 1,
                    ..Default::default()
                },
            )
            .unwrap();
        assert_eq!(y.shape, vec![4, 12, 16, 16]);
        let q = ShapeOnly::new(&[2, 5, 3 * 16]);
        let kv = ShapeOnly::new(&[2, 7, 16]);
        let view = |t, len, offset, stride| SeqView {
            tensor: t,
            len,
            offset,
            row_stride: stride,
            batch_stride: len * stride,
        };
        let d = AttentionDesc {
            batch: 2,
            heads: 2,
            head_dim: 8,
            scale: 0.3,
        };
        be.attention(
            view(&q, 5, 0, 48),
            view(&kv, 7, 0, 16),
            view(&kv, 7, 0, 16),
            d,
        )
        .unwrap();
        let r = be.report();
        assert_eq!(r.by_op["conv2d"].1, 2 * 4 * 12 * 16 * 16 * 8 * 9);
        assert_eq!(r.by_op["attention"].1, 4 * 2 * 2 * 5 * 7 * 8);
        // The query view reads its 16 channels of the 48-wide rows, not the whole tensor.
        assert_eq!(
            r.by_op["attention"].2,
            4 * (2 * 5 * 16 + 2 * 2 * 7 * 16 + 2 * 5 * 16)
        );
        assert!(
            be.conv2d(&x, &ShapeOnly::new(&[12, 7, 3, 3]), Conv2dDesc::default())
                .is_err(),
            "shape rules are the backends' own"
        );
    }

    #[test]
    fn the_whole_inference_is_perception_plus_one_unet_evaluation_per_step() {
        use crate::model::network::{Network, Preset};
        let net = Network::random(Preset::Tiny, 1).unwrap();
        let o = |k, steps| crate::pipeline::InferOptions {
            candidates: k,
            steps,
            ..Default::default()
        };
        let c = inference_cost(&net, &o(4, 20)).unwrap();
        // The backbone's matmuls by hand: per layer qkv, out, fc1, fc2 over 1 + 64 tokens.
        let (d, t, layers) = (64u64, 65u64, 2u64);
        let per_layer = 2 * t * d * (3 * d + d + 4 * d + 4 * d);
        assert_eq!(c.backbone.by_op["matmul"].1, layers * per_layer);
        // Dense FLOPs grow linearly in steps, by one UNet evaluation each.
        let c10 = inference_cost(&net, &o(4, 10)).unwrap();
        assert_eq!(c.whole.flops - c10.whole.flops, 10 * c.unet_step.flops);
        assert!(
            c.whole.flops > c.backbone.flops + c.student.flops + 20 * c.unet_step.flops,
            "the prepared conditioning costs too"
        );
        // K candidates cost K times the UNet's per-candidate work (the context is shared).
        let k1 = inference_cost(&net, &o(1, 20)).unwrap();
        let ratio = c.unet_step.flops as f64 / k1.unet_step.flops as f64;
        assert!((3.5..=4.0).contains(&ratio), "K = 4 vs 1: {ratio}");
    }
}
