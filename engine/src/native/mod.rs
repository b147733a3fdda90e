//! The native CPU backend: record, then run, like the GPU plan. A [`NativeGraph`] records
//! the ops a network issues (shapes checked by `ops`, kernels chosen, weights copied once);
//! [`NativeGraph::build`] plans the activation memory (tensors of disjoint lifetime share a
//! slot) and the per-thread scratch, so that [`NativePlan::run`] allocates nothing.
//!
//! GEMM-shaped ops (matmul, conv2d, attention) and the norms have native kernels
//! ([`kernels`]; stride-1 convolutions of at most 64 channels direct, [`direct`]; wider 3x3
//! convolutions with constant weights as Winograd F(2x2, 3x3), [`winograd`], their weights
//! transformed once per graph), the memory-bound ops that run
//! per step too ([`elementwise`]); the ones that run once per inference (embedding, bicubic
//! resampling, goal selection, softmax centroid, sampler steps) run the CPU mirrors
//! themselves and agree with them bit for bit.

pub mod direct;
pub mod elementwise;
pub mod gemm;
pub mod kernels;
pub mod math;
pub mod small_heads;
pub mod winograd;

use std::sync::Arc;

use crate::cpu::{embed, planning, reduce, resample, sampler};
use crate::error::{Error, Result};
use crate::gpu::arena::{plan_arena, Lifetime};
use crate::ops::{
    self, Activation, AttentionDesc, Backend, BinaryOp, Conv2dDesc, GoalParams, MatmulDesc, Noise,
    SamplerParams, SeqView, StepCoefficients,
};
use kernels::{Scratch, ScratchSize};

/// Options of the native backend.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct NativeOptions {
    /// Worker threads; 0 = rayon's default (`RAYON_NUM_THREADS`, else one per core).
    pub threads: usize,
}

/// The worker pool a native engine runs its plans on.
pub fn thread_pool(o: &NativeOptions) -> Result<Arc<rayon::ThreadPool>> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(o.threads)
        .thread_name(|i| format!("embodied-diffusion-cpu-{i}"))
        .build()
        .map(Arc::new)
        .map_err(|e| Error::InvalidValue {
            what: "CPU thread pool".into(),
            detail: format!("{e}; lower the thread count"),
        })
}

/// A tensor of a native graph: a storage and the shape it is viewed with.
#[derive(Debug, Clone, PartialEq)]
pub struct NativeTensor {
    storage: usize,
    shape: Vec<usize>,
}

#[derive(Debug)]
enum StorageKind {
    /// Written by ops; shares an arena slot with activations of disjoint lifetime.
    Activation,
    /// Written by the host before each run.
    Input,
    /// Copied in once when recorded.
    Constant(Arc<Vec<f32>>),
}

#[derive(Debug)]
struct Storage {
    label: String,
    len: usize,
    kind: StorageKind,
    first_use: usize,
    last_use: usize,
}

/// An op's work: inputs in recording order, outputs, the plan's scratch.
type Kernel = Box<dyn Fn(&[&[f32]], &mut [&mut [f32]], &Scratch) + Send + Sync>;

/// Most inputs and outputs one op has (the matmul: A, B, bias, scale, residual).
const MAX_INPUTS: usize = 6;
const MAX_OUTPUTS: usize = 2;

struct OpRecord {
    name: &'static str,
    inputs: Vec<usize>,
    outputs: Vec<usize>,
    kernel: Kernel,
}

/// The recording side of the native backend.
pub struct NativeGraph {
    pool: Arc<rayon::ThreadPool>,
    storages: Vec<Storage>,
    ops: Vec<OpRecord>,
    outputs: Vec<usize>,
    scratch: ScratchSize,
    /// Constants derived from constant weights (Winograd-transformed conv weights,
    /// transposed matmul weights), by (what, the weight's storage, its two dimensions): made
    /// once per graph however many ops (denoising steps) use them.
    derived: std::collections::HashMap<(&'static str, usize, u32, u32), NativeTensor>,
}

impl NativeGraph {
    pub fn new(pool: &Arc<rayon::ThreadPool>) -> Self {
        NativeGraph {
            pool: pool.clone(),
            storages: Vec::new(),
            ops: Vec::new(),
            outputs: Vec::new(),
            scratch: ScratchSize::NONE,
            derived: Default::default(),
        }
    }

    fn new_storage(&mut self, label: &str, shape: &[usize], kind: StorageKind) -> NativeTensor {
        let at = self.ops.len();
        self.storages.push(Storage {
            label: label.to_string(),
            len: shape.iter().product(),
            kind,
            first_use: at,
            last_use: at,
        });
        NativeTensor {
            storage: self.storages.len() - 1,
            shape: shape.to_vec(),
        }
    }

    /// A tensor the host writes before each run ([`NativePlan::write`]).
    pub fn input(&mut self, label: &str, shape: &[usize]) -> NativeTensor {
        self.new_storage(label, shape, StorageKind::Input)
    }

    /// Marks a tensor for reading after each run; outputs keep their marking order.
    pub fn output(&mut self, t: &NativeTensor) -> Result<()> {
        let s = &self.storages[t.storage];
        if !matches!(s.kind, StorageKind::Activation) {
            return Err(Error::InvalidValue {
                what: format!("graph output `{}`", s.label),
                detail: "only tensors written by ops can be outputs".into(),
            });
        }
        self.outputs.push(t.storage);
        Ok(())
    }

    /// Records one op: it reads `inputs`, writes fresh tensors of `out_shapes`, and needs
    /// `scratch`.
    fn record(
        &mut self,
        label: &'static str,
        inputs: &[&NativeTensor],
        out_shapes: &[&[usize]],
        scratch: ScratchSize,
        kernel: impl Fn(&[&[f32]], &mut [&mut [f32]], &Scratch) + Send + Sync + 'static,
    ) -> Vec<NativeTensor> {
        debug_assert!(inputs.len() <= MAX_INPUTS && out_shapes.len() <= MAX_OUTPUTS);
        let at = self.ops.len();
        for t in inputs {
            let s = &mut self.storages[t.storage];
            s.last_use = s.last_use.max(at);
        }
        let outs: Vec<NativeTensor> = out_shapes
            .iter()
            .map(|s| self.new_storage(label, s, StorageKind::Activation))
            .collect();
        self.scratch = self.scratch.max(scratch);
        self.ops.push(OpRecord {
            name: label,
            inputs: inputs.iter().map(|t| t.storage).collect(),
            outputs: outs.iter().map(|t| t.storage).collect(),
            kernel: Box::new(kernel),
        });
        outs
    }

    fn record1(
        &mut self,
        label: &'static str,
        inputs: &[&NativeTensor],
        out_shape: &[usize],
        scratch: ScratchSize,
        kernel: impl Fn(&[&[f32]], &mut [f32], &Scratch) + Send + Sync + 'static,
    ) -> NativeTensor {
        self.record(label, inputs, &[out_shape], scratch, move |ins, outs, s| {
            kernel(ins, outs[0], s)
        })
        .remove(0)
    }

    /// `make(data)` of constant weight `w`, as a constant of `shape`, labelled `what` (made on
    /// first use, then shared by every op that reads `w` with the same `dims`); `None` for a
    /// weight computed at run time. An unread plain copy leaves the plan at build.
    fn derived_constant(
        &mut self,
        what: &'static str,
        w: &NativeTensor,
        dims: (u32, u32),
        make: impl FnOnce(&[f32]) -> (Vec<f32>, Vec<usize>),
    ) -> Option<NativeTensor> {
        let key = (what, w.storage, dims.0, dims.1);
        if let Some(t) = self.derived.get(&key) {
            return Some(t.clone());
        }
        let StorageKind::Constant(data) = &self.storages[w.storage].kind else {
            return None;
        };
        let (values, shape) = make(data);
        let label = format!("{} ({what})", self.storages[w.storage].label);
        let t = self.new_storage(&label, &shape, StorageKind::Constant(Arc::new(values)));
        self.derived.insert(key, t.clone());
        Some(t)
    }

    /// The Winograd transform of weight `w` when it is a constant; `None` for a weight
    /// computed at run time, which keeps the direct methods.
    fn winograd_weight(&mut self, w: &NativeTensor, p: &ops::Conv2dParams) -> Option<NativeTensor> {
        let (co, ci) = (p.out_channels, p.in_channels);
        self.derived_constant("winograd", w, (co, ci), |data| {
            let u = winograd::transform_weight(data, co as usize, ci as usize);
            let len = u.len();
            (u, vec![len])
        })
    }

    /// B^T of a constant, unbatched matmul weight as a row-major [k, n] copy, so that the
    /// GEMM reads B in place instead of packing its transpose in every tile: with the
    /// network's 64-128-deep products the packing cost as much as the products. The GEMM
    /// sums the same products in the same order either way: the bits do not change. `None`
    /// where B is computed at run time, batched, or not transposed.
    fn transposed_weight(
        &mut self,
        b: &NativeTensor,
        p: &ops::MatmulParams,
        trans_b: bool,
    ) -> Option<NativeTensor> {
        if !trans_b || p.b_batch_stride != 0 {
            return None;
        }
        let (k, n, ldb) = (p.k as usize, p.n as usize, p.ldb as usize);
        self.derived_constant("transposed", b, (p.k, p.n), |data| {
            // op(B)[kk][j] = data[j * ldb + kk].
            let mut t = vec![0.0f32; k * n];
            for (j, row) in data.chunks(ldb).take(n).enumerate() {
                for (kk, v) in row[..k].iter().enumerate() {
                    t[kk * n + j] = *v;
                }
            }
            (t, vec![k, n])
        })
    }

    /// Plans memory and returns the executable plan.
    pub fn build(self) -> Result<NativePlan> {
        let end = self.ops.len();
        let mut activations = Vec::new();
        let mut lifetimes = Vec::new();
        for (i, s) in self.storages.iter().enumerate() {
            if matches!(s.kind, StorageKind::Activation) {
                let last_use = if self.outputs.contains(&i) {
                    end
                } else {
                    s.last_use
                };
                activations.push(i);
                lifetimes.push(Lifetime {
                    first_use: s.first_use,
                    last_use,
                    bytes: s.len as u64 * 4,
                });
            }
        }
        let layout = plan_arena(&lifetimes);
        let mut location = vec![Location::Slot(0); self.storages.len()];
        for (a, &s) in activations.iter().enumerate() {
            location[s] = Location::Slot(layout.slot_of[a]);
        }
        let mut inputs = Vec::new();
        let mut constants = Vec::new();
        // Constants no op reads (weights that only their Winograd copy serves) stay out.
        let mut read = vec![false; self.storages.len()];
        self.ops
            .iter()
            .flat_map(|op| &op.inputs)
            .for_each(|&s| read[s] = true);
        for (i, s) in self.storages.iter().enumerate() {
            match &s.kind {
                StorageKind::Activation => {}
                StorageKind::Input => {
                    location[i] = Location::Input(inputs.len());
                    inputs.push(vec![0.0; s.len]);
                }
                StorageKind::Constant(_) if !read[i] => {}
                StorageKind::Constant(data) => {
                    location[i] = Location::Constant(constants.len());
                    constants.push(data.clone());
                }
            }
        }
        let slots = layout
            .slot_bytes
            .iter()
            .map(|&b| vec![0.0f32; b as usize / 4])
            .collect();
        let lens = self.storages.iter().map(|s| s.len).collect();
        let labels = self.storages.iter().map(|s| s.label.clone()).collect();
        let scratch = Scratch::new(self.pool.current_num_threads(), self.scratch);
        Ok(NativePlan {
            pool: self.pool,
            ops: self.ops,
            location,
            lens,
            labels,
            slots,
            inputs,
            constants,
            outputs: self.outputs,
            scratch,
            runs: 0,
        })
    }
}

#[derive(Debug, Clone, Copy)]
enum Location {
    Slot(usize),
    Input(usize),
    Constant(usize),
}

/// Time one op family took in a profiled run ([`NativePlan::profile`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OpTime {
    /// The `ops::Backend` method's name, as the cost model names it.
    pub op: &'static str,
    pub count: usize,
    pub seconds: f64,
}

/// Memory a native plan holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NativePlanStats {
    pub ops_per_run: usize,
    pub arena_bytes: u64,
    pub constant_bytes: u64,
    pub input_bytes: u64,
    pub scratch_bytes: u64,
    pub threads: usize,
    pub runs: u64,
}

impl NativePlanStats {
    pub fn memory_bytes(&self) -> u64 {
        self.arena_bytes + self.constant_bytes + self.input_bytes + self.scratch_bytes
    }
}

/// A built native plan: write the inputs, run, read the outputs; as often as needed.
pub struct NativePlan {
    pool: Arc<rayon::ThreadPool>,
    ops: Vec<OpRecord>,
    location: Vec<Location>,
    lens: Vec<usize>,
    labels: Vec<String>,
    slots: Vec<Vec<f32>>,
    inputs: Vec<Vec<f32>>,
    constants: Vec<Arc<Vec<f32>>>,
    outputs: Vec<usize>,
    scratch: Scratch,
    runs: u64,
}

impl NativePlan {
    fn input_index(&self, t: &NativeTensor) -> Result<usize> {
        match self.location.get(t.storage) {
            Some(Location::Input(i)) => Ok(*i),
            _ => Err(Error::InvalidValue {
                what: format!(
                    "plan tensor `{}`",
                    self.labels.get(t.storage).map_or("?", |l| l.as_str())
                ),
                detail:
                    "is not an input of this plan; write only tensors made by `NativeGraph::input`"
                        .into(),
            }),
        }
    }

    /// The input's buffer, to fill in place (e.g. by the preprocessing).
    pub fn input_mut(&mut self, t: &NativeTensor) -> Result<&mut [f32]> {
        let i = self.input_index(t)?;
        Ok(&mut self.inputs[i])
    }

    pub fn write(&mut self, t: &NativeTensor, data: &[f32]) -> Result<()> {
        let i = self.input_index(t)?;
        crate::error::expect_shape_of(
            || format!("input `{}` data length", self.labels[t.storage]),
            &[data.len()],
            &[self.inputs[i].len()],
        )?;
        self.inputs[i].copy_from_slice(data);
        Ok(())
    }

    /// Fills every activation with NaN, so that an output no op wrote shows.
    pub fn poison(&mut self) {
        for s in &mut self.slots {
            s.fill(f32::NAN);
        }
    }

    fn data(&self, storage: usize) -> &[f32] {
        let len = self.lens[storage];
        match self.location[storage] {
            Location::Slot(s) => &self.slots[s][..len],
            Location::Input(i) => &self.inputs[i],
            Location::Constant(c) => &self.constants[c][..],
        }
    }

    /// Runs every op on the plan's pool.
    pub fn run(&mut self) {
        let pool = self.pool.clone();
        pool.install(|| {
            for i in 0..self.ops.len() {
                self.run_op(i);
            }
        });
        self.runs += 1;
    }

    /// Runs once, timing each op: time per op family, in order of first appearance.
    pub fn profile(&mut self) -> Vec<OpTime> {
        let pool = self.pool.clone();
        let mut times: Vec<OpTime> = Vec::new();
        pool.install(|| {
            for i in 0..self.ops.len() {
                let t0 = web_time::Instant::now();
                self.run_op(i);
                let seconds = t0.elapsed().as_secs_f64();
                let op = self.ops[i].name;
                match times.iter_mut().find(|t| t.op == op) {
                    Some(t) => {
                        t.count += 1;
                        t.seconds += seconds;
                    }
                    None => times.push(OpTime {
                        op,
                        count: 1,
                        seconds,
                    }),
                }
            }
        });
        self.runs += 1;
        times
    }

    fn run_op(&mut self, index: usize) {
        let op = &self.ops[index];
        let mut taken: [Vec<f32>; MAX_OUTPUTS] = Default::default();
        for (k, &s) in op.outputs.iter().enumerate() {
            let Location::Slot(slot) = self.location[s] else {
                unreachable!("op outputs are activations")
            };
            taken[k] = std::mem::take(&mut self.slots[slot]);
        }
        {
            let mut ins: [&[f32]; MAX_INPUTS] = [&[]; MAX_INPUTS];
            for (k, &s) in op.inputs.iter().enumerate() {
                ins[k] = self.data(s);
            }
            let [first, second] = &mut taken;
            let lens = [
                op.outputs.first().map_or(0, |&s| self.lens[s]),
                op.outputs.get(1).map_or(0, |&s| self.lens[s]),
            ];
            let mut outs: [&mut [f32]; MAX_OUTPUTS] =
                [&mut first[..lens[0]], &mut second[..lens[1]]];
            (op.kernel)(
                &ins[..op.inputs.len()],
                &mut outs[..op.outputs.len()],
                &self.scratch,
            );
        }
        for (k, &s) in self.ops[index].outputs.iter().enumerate() {
            let Location::Slot(slot) = self.location[s] else {
                unreachable!()
            };
            self.slots[slot] = std::mem::take(&mut taken[k]);
        }
    }

    /// Output `i` (marking order) of the last run.
    pub fn output(&self, i: usize) -> &[f32] {
        self.data(self.outputs[i])
    }

    /// Every output of the last run, copied (tests and tools; `output` borrows instead).
    pub fn outputs(&self) -> Vec<Vec<f32>> {
        (0..self.outputs.len())
            .map(|i| self.output(i).to_vec())
            .collect()
    }

    pub fn stats(&self) -> NativePlanStats {
        let floats = |v: &[Vec<f32>]| v.iter().map(|x| x.len() as u64 * 4).sum::<u64>();
        NativePlanStats {
            ops_per_run: self.ops.len(),
            arena_bytes: floats(&self.slots),
            constant_bytes: self.constants.iter().map(|c| c.len() as u64 * 4).sum(),
            input_bytes: floats(&self.inputs),
            scratch_bytes: self.scratch.bytes(),
            threads: self.pool.current_num_threads(),
            runs: self.runs,
        }
    }
}

fn opt_shape(t: Option<&NativeTensor>) -> Option<&[usize]> {
    t.map(|t| t.shape.as_slice())
}

/// Appends an optional operand to `inputs` and returns its position there.
fn push_opt<'a>(inputs: &mut Vec<&'a NativeTensor>, t: Option<&'a NativeTensor>) -> Option<usize> {
    t.map(|t| {
        inputs.push(t);
        inputs.len() - 1
    })
}

fn check_seed(t: &NativeTensor) -> Result<()> {
    crate::error::expect_shape("noise seed", &t.shape, &[1])
}

impl Backend for NativeGraph {
    type Tensor = NativeTensor;

    fn shape(&self, t: &NativeTensor) -> Vec<usize> {
        t.shape.clone()
    }

    fn constant(&mut self, label: &str, data: &[f32], shape: &[usize]) -> Result<NativeTensor> {
        crate::error::expect_shape_of(
            || format!("constant `{label}` data length"),
            &[data.len()],
            &[shape.iter().product()],
        )?;
        Ok(self.new_storage(label, shape, StorageKind::Constant(Arc::new(data.to_vec()))))
    }

    fn reshape(&mut self, t: &NativeTensor, shape: &[usize]) -> Result<NativeTensor> {
        let (had, want): (usize, usize) = (t.shape.iter().product(), shape.iter().product());
        if had != want {
            return Err(Error::Shape {
                what: "reshape".into(),
                expected: format!("{had} elements"),
                got: format!("{shape:?}"),
            });
        }
        Ok(NativeTensor {
            storage: t.storage,
            shape: shape.to_vec(),
        })
    }

    fn matmul(
        &mut self,
        a: &NativeTensor,
        b: &NativeTensor,
        d: MatmulDesc<'_, NativeTensor>,
    ) -> Result<NativeTensor> {
        let (p, out) = ops::matmul_params(
            &a.shape,
            &b.shape,
            d.trans_a,
            d.trans_b,
            d.alpha,
            opt_shape(d.bias),
            d.row_bias,
            opt_shape(d.residual),
            opt_shape(d.scale),
        )?;
        let (mut p, mut trans_b) = (p, d.trans_b);
        let transposed = self.transposed_weight(b, &p, trans_b);
        if transposed.is_some() {
            (p.ldb, trans_b) = (p.n, false);
        }
        let b = transposed.as_ref().unwrap_or(b);
        let mut inputs = vec![a, b];
        let bias = push_opt(&mut inputs, d.bias);
        let scale = push_opt(&mut inputs, d.scale);
        let residual = push_opt(&mut inputs, d.residual);
        let (ta, tb, rb, act) = (d.trans_a, trans_b, d.row_bias, d.act);
        Ok(self.record1(
            "matmul",
            &inputs,
            &out,
            ScratchSize::NONE,
            move |i, y, _| {
                kernels::matmul(
                    &p,
                    ta,
                    tb,
                    rb,
                    act,
                    i[0],
                    i[1],
                    bias.map(|k| i[k]),
                    scale.map(|k| i[k]),
                    residual.map(|k| i[k]),
                    y,
                )
            },
        ))
    }

    fn layer_norm(
        &mut self,
        x: &NativeTensor,
        w: &NativeTensor,
        b: &NativeTensor,
        eps: f32,
    ) -> Result<NativeTensor> {
        let p = ops::layer_norm_params(&x.shape, &w.shape, &b.shape, eps)?;
        Ok(self.record1(
            "layer_norm",
            &[x, w, b],
            &x.shape.clone(),
            ScratchSize::NONE,
            move |i, y, _| kernels::layer_norm(&p, i[0], i[1], i[2], y),
        ))
    }

    fn group_norm(
        &mut self,
        x: &NativeTensor,
        w: &NativeTensor,
        b: &NativeTensor,
        groups: usize,
        eps: f32,
        film: Option<&NativeTensor>,
        silu: bool,
    ) -> Result<NativeTensor> {
        let p = ops::group_norm_params(&x.shape, &w.shape, &b.shape, groups, eps, opt_shape(film))?;
        let mut inputs = vec![x, w, b];
        let film = push_opt(&mut inputs, film);
        Ok(self.record1(
            "group_norm",
            &inputs,
            &x.shape.clone(),
            ScratchSize::NONE,
            move |i, y, _| kernels::group_norm(&p, i[0], i[1], i[2], film.map(|k| i[k]), silu, y),
        ))
    }

    fn attention(
        &mut self,
        q: SeqView<'_, NativeTensor>,
        k: SeqView<'_, NativeTensor>,
        v: SeqView<'_, NativeTensor>,
        d: AttentionDesc,
    ) -> Result<NativeTensor> {
        let len = |t: &NativeTensor| t.shape.iter().product::<usize>();
        let (p, out) =
            ops::attention_params(&q, len(q.tensor), &k, len(k.tensor), &v, len(v.tensor), &d)?;
        let scratch = kernels::attention_scratch(&p);
        Ok(self.record1(
            "attention",
            &[q.tensor, k.tensor, v.tensor],
            &out,
            scratch,
            move |i, y, s| kernels::attention(&p, i[0], i[1], i[2], y, s),
        ))
    }

    fn conv2d(
        &mut self,
        x: &NativeTensor,
        w: &NativeTensor,
        d: Conv2dDesc<'_, NativeTensor>,
    ) -> Result<NativeTensor> {
        let (p, out) = ops::conv2d_params(
            &x.shape,
            &w.shape,
            d.stride,
            d.padding,
            opt_shape(d.bias),
            opt_shape(d.channel_add),
            d.channel_add_row,
            opt_shape(d.residual),
            d.out_scale,
        )?;
        // Few channels run direct; else a constant 3x3 weight runs as Winograd F(2x2, 3x3)
        // from its transformed copy.
        let direct = direct::applies(&p);
        let transformed = (!direct && winograd::applies(&p))
            .then(|| self.winograd_weight(w, &p))
            .flatten();
        type ConvKernel = fn(&ops::Conv2dParams, &kernels::ConvOperands, &mut [f32], &Scratch);
        let (kernel, scratch): (ConvKernel, _) = match transformed {
            _ if direct => (direct::conv2d, direct::scratch(&p)),
            Some(_) => (winograd::conv2d, winograd::scratch(&p)),
            None => (kernels::conv2d, kernels::conv2d_scratch(&p)),
        };
        let w = transformed.as_ref().unwrap_or(w);
        let mut inputs = vec![x, w];
        let bias = push_opt(&mut inputs, d.bias);
        let add = push_opt(&mut inputs, d.channel_add);
        let residual = push_opt(&mut inputs, d.residual);
        Ok(
            self.record1("conv2d", &inputs, &out, scratch, move |i, y, s| {
                let operands = kernels::ConvOperands {
                    x: i[0],
                    weight: i[1],
                    bias: bias.map(|k| i[k]),
                    channel_add: add.map(|k| i[k]),
                    residual: residual.map(|k| i[k]),
                };
                kernel(&p, &operands, y, s)
            }),
        )
    }

    fn resize_nearest(
        &mut self,
        x: &NativeTensor,
        out_h: usize,
        out_w: usize,
    ) -> Result<NativeTensor> {
        let (p, out) = ops::resize_params(&x.shape, out_h, out_w)?;
        Ok(self.record1(
            "resize_nearest",
            &[x],
            &out,
            ScratchSize::NONE,
            move |i, y, _| elementwise::resize_nearest(&p, i[0], y),
        ))
    }

    fn resize_bicubic(
        &mut self,
        x: &NativeTensor,
        out_h: usize,
        out_w: usize,
    ) -> Result<NativeTensor> {
        let (p, out) = ops::resize_params(&x.shape, out_h, out_w)?;
        Ok(self.record1(
            "resize_bicubic",
            &[x],
            &out,
            ScratchSize::NONE,
            move |i, y, _| resample::resize_bicubic(&p, i[0], y),
        ))
    }

    fn unary(&mut self, x: &NativeTensor, act: Activation) -> Result<NativeTensor> {
        let p = ops::unary_params(&x.shape)?;
        Ok(self.record1(
            "unary",
            &[x],
            &x.shape.clone(),
            ScratchSize::NONE,
            move |i, y, _| elementwise::unary(&p, act, i[0], y),
        ))
    }

    fn binary(&mut self, a: &NativeTensor, b: &NativeTensor, op: BinaryOp) -> Result<NativeTensor> {
        let p = ops::binary_params(&a.shape, &b.shape)?;
        Ok(self.record1(
            "binary",
            &[a, b],
            &a.shape.clone(),
            ScratchSize::NONE,
            move |i, y, _| elementwise::binary(&p, op, i[0], i[1], y),
        ))
    }

    fn geglu(&mut self, x: &NativeTensor) -> Result<NativeTensor> {
        let (p, out) = ops::geglu_params(&x.shape)?;
        Ok(
            self.record1("geglu", &[x], &out, ScratchSize::NONE, move |i, y, _| {
                elementwise::geglu(&p, i[0], y)
            }),
        )
    }

    fn concat_channels(&mut self, a: &NativeTensor, b: &NativeTensor) -> Result<NativeTensor> {
        let (p, out) = ops::concat_params(&a.shape, &b.shape)?;
        Ok(self.record1(
            "concat_channels",
            &[a, b],
            &out,
            ScratchSize::NONE,
            move |i, y, _| elementwise::concat_channels(&p, i[0], i[1], y),
        ))
    }

    fn vit_tokens(
        &mut self,
        patches: &NativeTensor,
        cls: &NativeTensor,
        pos: &NativeTensor,
    ) -> Result<NativeTensor> {
        let (p, out) = ops::vit_tokens_params(&patches.shape, &cls.shape, &pos.shape)?;
        Ok(self.record1(
            "vit_tokens",
            &[patches, cls, pos],
            &out,
            ScratchSize::NONE,
            move |i, y, _| embed::vit_tokens(&p, i[0], i[1], i[2], y),
        ))
    }

    fn vit_patch_map(
        &mut self,
        tokens: &NativeTensor,
        gh: usize,
        gw: usize,
    ) -> Result<NativeTensor> {
        let (p, out) = ops::vit_patch_map_params(&tokens.shape, gh, gw)?;
        Ok(self.record1(
            "vit_patch_map",
            &[tokens],
            &out,
            ScratchSize::NONE,
            move |i, y, _| embed::vit_patch_map(&p, i[0], y),
        ))
    }

    fn film(&mut self, x: &NativeTensor, f: &NativeTensor) -> Result<NativeTensor> {
        let p = ops::film_params(&x.shape, &f.shape)?;
        Ok(self.record1(
            "film",
            &[x, f],
            &x.shape.clone(),
            ScratchSize::NONE,
            move |i, y, _| elementwise::film(&p, i[0], i[1], y),
        ))
    }

    fn transpose(&mut self, x: &NativeTensor) -> Result<NativeTensor> {
        let (p, out) = ops::transpose_params(&x.shape)?;
        Ok(self.record1(
            "transpose",
            &[x],
            &out,
            ScratchSize::NONE,
            move |i, y, _| crate::cpu::elementwise::transpose(&p, i[0], y),
        ))
    }

    fn softmax_centroid(
        &mut self,
        x: &NativeTensor,
        temperature: f32,
    ) -> Result<(NativeTensor, NativeTensor)> {
        let p = ops::softmax_centroid_params(&x.shape, temperature)?;
        let centroid_shape = [p.maps as usize, 2];
        let mut outs = self.record(
            "softmax_centroid",
            &[x],
            &[&x.shape.clone(), &centroid_shape],
            ScratchSize::NONE,
            move |i, o, _| {
                let [probs, centroid] = o else {
                    unreachable!("two outputs")
                };
                reduce::softmax_centroid(&p, i[0], probs, centroid)
            },
        );
        let centroid = outs.pop().expect("two outputs");
        Ok((outs.pop().expect("two outputs"), centroid))
    }

    fn sample_noise(
        &mut self,
        shape: &[usize],
        seed: &NativeTensor,
        stream: u32,
    ) -> Result<NativeTensor> {
        let n: usize = shape.iter().product();
        ops::check_len("noise", n)?;
        check_seed(seed)?;
        let p = SamplerParams {
            n: n as u32,
            noise_stream: stream,
            ..Default::default()
        };
        Ok(self.record1(
            "sample_noise",
            &[seed],
            shape,
            ScratchSize::NONE,
            move |i, y, _| sampler::sample_noise(&p, i[0][0].to_bits(), y),
        ))
    }

    fn select_goal(
        &mut self,
        t: &NativeTensor,
        request: &NativeTensor,
        p: &GoalParams,
    ) -> Result<NativeTensor> {
        ops::planning_check(&t.shape, &request.shape, None, p)?;
        let p = *p;
        Ok(self.record1(
            "select_goal",
            &[t, request],
            &[4],
            ScratchSize::NONE,
            move |i, y, _| planning::select_goal(&p, i[0], i[1], y),
        ))
    }

    fn start_goal_map(
        &mut self,
        t: &NativeTensor,
        request: &NativeTensor,
        goal: &NativeTensor,
        p: &GoalParams,
    ) -> Result<NativeTensor> {
        ops::planning_check(&t.shape, &request.shape, Some(&goal.shape), p)?;
        let p = *p;
        let shape = [1, 2, p.height as usize, p.width as usize];
        Ok(self.record1(
            "start_goal_map",
            &[t, request, goal],
            &shape,
            ScratchSize::NONE,
            move |i, y, _| planning::start_goal_map(&p, i[0], i[1], i[2], y),
        ))
    }

    fn scheduler_step(
        &mut self,
        x: &NativeTensor,
        model: &NativeTensor,
        model_offset: usize,
        noise: Noise<'_, NativeTensor>,
        coefficients: &NativeTensor,
        step: usize,
    ) -> Result<NativeTensor> {
        let noise_len = match noise {
            Noise::Buffer { tensor, offset } => Some((tensor.shape.iter().product(), offset)),
            _ => None,
        };
        let mut p = ops::sampler_params(
            &x.shape,
            model.shape.iter().product(),
            model_offset,
            noise_len,
            &coefficients.shape,
            step,
        )?;
        let mut inputs = vec![x, model, coefficients];
        let (source, at) = match noise {
            Noise::None => (0, None),
            Noise::Buffer { tensor, .. } => (1, push_opt(&mut inputs, Some(tensor))),
            Noise::Seeded { seed, stream } => {
                check_seed(seed)?;
                p.noise_stream = stream;
                (2, push_opt(&mut inputs, Some(seed)))
            }
        };
        Ok(self.record1(
            "scheduler_step",
            &inputs,
            &x.shape.clone(),
            ScratchSize::NONE,
            move |i, y, _| {
                let source = match (source, at) {
                    (1, Some(k)) => sampler::NoiseSource::Buffer(i[k]),
                    (2, Some(k)) => sampler::NoiseSource::Seeded(i[k][0].to_bits()),
                    _ => sampler::NoiseSource::None,
                };
                let table: &[StepCoefficients] = bytemuck::cast_slice(i[2]);
                sampler::scheduler_step(&p, i[0], i[1], source, table, y)
            },
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::{thread_pool, NativeGraph, NativeOptions};
    use crate::ops::{Activation, Backend, MatmulDesc};

    /// A constant weight read as B^T (a linear layer's [out, in]) is stored transposed once,
    /// replacing its plain copy, and gives the run-time weight's bits (the GEMM sums the
    /// same products in the same order, packed or in place).
    #[test]
    fn a_constant_transposed_weight_is_stored_once_and_keeps_the_bits() {
        let pool = thread_pool(&NativeOptions { threads: 2 }).unwrap();
        let (m, k, n) = (130, 72, 300);
        let a: Vec<f32> = (0..m * k).map(|i| (i * 7919 % 1013) as f32 / 506.0 - 1.0).collect();
        let w: Vec<f32> = (0..n * k).map(|i| (i * 104_729 % 997) as f32 / 498.0 - 1.0).collect();
        let bias: Vec<f32> = (0..n).map(|i| i as f32 * 0.01).collect();
        let run = |constant: bool| {
            let mut g = NativeGraph::new(&pool);
            let x = g.input("x", &[m, k]);
            let wt = if constant {
                g.constant("w", &w, &[n, k]).unwrap()
            } else {
                g.input("w", &[n, k])
            };
            let b = g.constant("b", &bias, &[n]).unwrap();
            let desc = || MatmulDesc {
                trans_b: true,
                bias: Some(&b),
                act: Activation::Gelu,
                ..Default::default()
            };
            let y = g.matmul(&x, &wt, desc()).unwrap();
            let y2 = g.matmul(&x, &wt, desc()).unwrap();
            g.output(&y).unwrap();
            g.output(&y2).unwrap();
            let mut plan = g.build().unwrap();
            plan.write(&x, &a).unwrap();
            if !constant {
                plan.write(&wt, &w).unwrap();
            }
            plan.run();
            (plan.outputs(), plan.stats().constant_bytes)
        };
        let ((got, bytes), (want, plain_bytes)) = (run(true), run(false));
        assert_eq!(bytes, ((n * k + n) * 4) as u64, "one transposed copy, no plain one");
        assert_eq!(plain_bytes, (n * 4) as u64);
        for (g, w) in got.iter().zip(&want) {
            let differ = g.iter().zip(w).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
            assert_eq!(differ, 0, "{differ} of {} outputs differ", g.len());
        }
    }
}
