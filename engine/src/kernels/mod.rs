//! GPU wrappers: one function per WGSL entry point, recording its dispatch into a
//! [`Graph`]. Shapes are checked by the shared rules in [`crate::ops`]. [`Graph`]
//! implements [`Backend`] through them.

pub(crate) mod attention;
pub(crate) mod conv2d;
pub(crate) mod elementwise;
pub(crate) mod embed;
pub(crate) mod matmul;
pub(crate) mod norm;
pub mod peak;
pub(crate) mod planning;
pub(crate) mod reduce;
pub(crate) mod resample;
pub(crate) mod sampler;

pub use attention::attention;
pub use conv2d::conv2d;
pub use elementwise::{binary, concat_channels, film, geglu, transpose, unary};
pub use embed::{vit_patch_map, vit_tokens};
pub use matmul::matmul;
pub use norm::{group_norm, layer_norm};
pub use planning::{select_goal, start_goal_map};
pub use reduce::softmax_centroid;
pub use resample::{preprocess_frame, resize_bicubic, resize_nearest};
pub use sampler::{sample_noise, scheduler_step};

use crate::error::Result;
use crate::gpu::pipeline_key::PipelineKey;
use crate::gpu::graph::{Bind, OpRecord};
use crate::gpu::tuning::{GemmProblem, GemmTiling};
use crate::gpu::{Graph, TensorId};
use crate::ops::{
    Activation, AttentionDesc, Backend, BinaryOp, Conv2dDesc, GoalParams, MatmulDesc, Noise,
    SeqView,
};

/// The pipeline key of `family::entry` with these override constants (kept sorted).
fn pipeline_key(
    family: &'static str,
    entry: &'static str,
    constants: &[(&'static str, f64)],
) -> PipelineKey {
    let mut constants: Vec<(&'static str, u64)> =
        constants.iter().map(|(n, v)| (*n, v.to_bits())).collect();
    constants.sort();
    PipelineKey {
        family,
        entry,
        constants,
    }
}

/// Records one dispatch of `family::entry` with override constants and uniform params.
pub(crate) fn dispatch<P: bytemuck::Pod>(
    g: &mut Graph,
    family: &'static str,
    entry: &'static str,
    constants: &[(&'static str, f64)],
    params: &P,
    binds: &[(u32, Bind)],
    workgroups: [u32; 3],
) {
    g.record(OpRecord {
        key: pipeline_key(family, entry, constants),
        params: bytemuck::bytes_of(params).to_vec(),
        binds: binds.to_vec(),
        workgroups,
    });
}

/// Records one dispatch of a GEMM-shaped kernel, its tiling chosen by the context
/// (`gpu::tuning`): `workgroups` gives the grid for a tiling, (rows, cols) the GEMM's
/// output size per batch entry, `describe` the problem in words.
#[allow(clippy::too_many_arguments)]
pub(crate) fn dispatch_gemm<P: bytemuck::Pod>(
    g: &mut Graph,
    family: &'static str,
    entry: &'static str,
    constants: &[(&'static str, f64)],
    params: &P,
    binds: &[(u32, Bind)],
    workgroups: impl Fn(GemmTiling) -> [u32; 3],
    (rows, cols): (u32, u32),
    flops: u64,
    describe: impl Fn() -> String,
) -> Result<()> {
    let key = pipeline_key(family, entry, constants);
    let buffers: Vec<(u32, Option<u64>)> = binds
        .iter()
        .map(|(binding, b)| {
            (
                *binding,
                match b {
                    Bind::Tensor(t) => Some(g.storage_bytes_of(*t)),
                    Bind::Unused => None,
                },
            )
        })
        .collect();
    let problem = GemmProblem {
        key: &key,
        params: bytemuck::bytes_of(params),
        buffers: &buffers,
        workgroups: &workgroups,
        rows,
        cols,
        flops,
        describe: &describe,
    };
    let tiling = g.context().gemm_tiling(&problem)?;
    g.note_gemm_tiling(family, tiling);
    dispatch(
        g,
        family,
        entry,
        &[constants, &tiling.constants()].concat(),
        params,
        binds,
        workgroups(tiling),
    );
    Ok(())
}

pub(crate) fn bind(t: Option<&TensorId>) -> Bind {
    t.map_or(Bind::Unused, |t| Bind::Tensor(*t))
}

pub(crate) fn flag(b: bool) -> f64 {
    if b {
        1.0
    } else {
        0.0
    }
}

impl Backend for Graph {
    type Tensor = TensorId;

    fn shape(&self, t: &TensorId) -> Vec<usize> {
        self.shape_of(*t).to_vec()
    }
    fn constant(&mut self, label: &str, data: &[f32], shape: &[usize]) -> Result<TensorId> {
        self.upload_constant(label, data, shape)
    }
    fn reshape(&mut self, t: &TensorId, shape: &[usize]) -> Result<TensorId> {
        self.view(*t, shape)
    }
    fn matmul(
        &mut self,
        a: &TensorId,
        b: &TensorId,
        d: MatmulDesc<'_, TensorId>,
    ) -> Result<TensorId> {
        matmul(self, a, b, d)
    }
    fn layer_norm(
        &mut self,
        x: &TensorId,
        w: &TensorId,
        b: &TensorId,
        eps: f32,
    ) -> Result<TensorId> {
        layer_norm(self, x, w, b, eps)
    }
    fn group_norm(
        &mut self,
        x: &TensorId,
        w: &TensorId,
        b: &TensorId,
        groups: usize,
        eps: f32,
        film: Option<&TensorId>,
        silu: bool,
    ) -> Result<TensorId> {
        group_norm(self, x, w, b, groups, eps, film, silu)
    }
    fn attention(
        &mut self,
        q: SeqView<'_, TensorId>,
        k: SeqView<'_, TensorId>,
        v: SeqView<'_, TensorId>,
        d: AttentionDesc,
    ) -> Result<TensorId> {
        attention(self, q, k, v, d)
    }
    fn conv2d(
        &mut self,
        x: &TensorId,
        w: &TensorId,
        d: Conv2dDesc<'_, TensorId>,
    ) -> Result<TensorId> {
        conv2d(self, x, w, d)
    }
    fn resize_nearest(&mut self, x: &TensorId, out_h: usize, out_w: usize) -> Result<TensorId> {
        resize_nearest(self, x, out_h, out_w)
    }
    fn resize_bicubic(&mut self, x: &TensorId, out_h: usize, out_w: usize) -> Result<TensorId> {
        resize_bicubic(self, x, out_h, out_w)
    }
    fn unary(&mut self, x: &TensorId, act: Activation) -> Result<TensorId> {
        unary(self, x, act)
    }
    fn binary(&mut self, a: &TensorId, b: &TensorId, op: BinaryOp) -> Result<TensorId> {
        binary(self, a, b, op)
    }
    fn geglu(&mut self, x: &TensorId) -> Result<TensorId> {
        geglu(self, x)
    }
    fn concat_channels(&mut self, a: &TensorId, b: &TensorId) -> Result<TensorId> {
        concat_channels(self, a, b)
    }
    fn vit_tokens(
        &mut self,
        patches: &TensorId,
        cls: &TensorId,
        pos: &TensorId,
    ) -> Result<TensorId> {
        vit_tokens(self, patches, cls, pos)
    }
    fn vit_patch_map(&mut self, tokens: &TensorId, gh: usize, gw: usize) -> Result<TensorId> {
        vit_patch_map(self, tokens, gh, gw)
    }
    fn film(&mut self, x: &TensorId, f: &TensorId) -> Result<TensorId> {
        film(self, x, f)
    }
    fn transpose(&mut self, x: &TensorId) -> Result<TensorId> {
        transpose(self, x)
    }
    fn softmax_centroid(&mut self, x: &TensorId, temperature: f32) -> Result<(TensorId, TensorId)> {
        softmax_centroid(self, x, temperature)
    }
    fn sample_noise(&mut self, shape: &[usize], seed: &TensorId, stream: u32) -> Result<TensorId> {
        sample_noise(self, shape, seed, stream)
    }
    fn select_goal(
        &mut self,
        t: &TensorId,
        request: &TensorId,
        p: &GoalParams,
    ) -> Result<TensorId> {
        select_goal(self, t, request, p)
    }
    fn start_goal_map(
        &mut self,
        t: &TensorId,
        request: &TensorId,
        goal: &TensorId,
        p: &GoalParams,
    ) -> Result<TensorId> {
        start_goal_map(self, t, request, goal, p)
    }
    fn scheduler_step(
        &mut self,
        x: &TensorId,
        model: &TensorId,
        model_offset: usize,
        noise: Noise<'_, TensorId>,
        coefficients: &TensorId,
        step: usize,
    ) -> Result<TensorId> {
        scheduler_step(self, x, model, model_offset, noise, coefficients, step)
    }
}
