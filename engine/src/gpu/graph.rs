//! Record, then submit. A [`Graph`] records ops (pipelines, bindings, uniform params) into
//! a description; [`Graph::build`] turns it into a [`GpuPlan`] with every pipeline, buffer and
//! bind group created once. [`GpuPlan::run`] then costs one submission and one readback.

use std::num::NonZeroU64;
use std::sync::{Arc, Mutex};
use std::task::Waker;
use std::time::Duration;

#[cfg(not(target_arch = "wasm32"))]
use web_time::Instant;

use super::arena::{plan_arena, Lifetime};
use super::context::GpuContext;
use super::pipeline_key::PipelineKey;
use super::tuning::GemmTiling;
use crate::error::{Error, Result};

/// A tensor in a graph (and in the plan built from it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TensorId(usize);

/// Element type of a tensor's storage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DType {
    F32,
    /// Raw 32-bit words (packed RGB8 frames).
    U32,
}

#[derive(Debug)]
enum StorageKind {
    /// Written by ops; shares an arena slot with activations of disjoint lifetime.
    Activation,
    /// Written by the host before each run.
    Input,
    /// Uploaded once at record time.
    Constant(wgpu::Buffer),
}

#[derive(Debug)]
struct Storage {
    label: String,
    bytes: u64,
    kind: StorageKind,
    first_use: usize,
    last_use: usize,
    is_output: bool,
}

#[derive(Debug, Clone)]
struct TensorInfo {
    shape: Vec<usize>,
    dtype: DType,
    storage: usize,
}

/// What a binding slot of a recorded op refers to.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Bind {
    Tensor(TensorId),
    /// An optional operand the op does not use this time (the kernel never reads it).
    Unused,
}

#[derive(Debug)]
pub(crate) struct OpRecord {
    pub key: PipelineKey,
    pub params: Vec<u8>,
    pub binds: Vec<(u32, Bind)>,
    pub workgroups: [u32; 3],
}

/// The recording side: tensors, ops and their lifetimes.
pub struct Graph {
    ctx: Arc<GpuContext>,
    tensors: Vec<TensorInfo>,
    storages: Vec<Storage>,
    ops: Vec<OpRecord>,
    outputs: Vec<TensorId>,
    gemm_tilings: std::collections::BTreeMap<String, usize>,
}

/// Workgroup counts for `threads` threads in groups of `wg`, folded into y past 65535.
pub(crate) fn flat_groups(threads: usize, wg: u32) -> [u32; 3] {
    let groups = threads.div_ceil(wg as usize).max(1);
    let x = groups.min(65535);
    [x as u32, groups.div_ceil(65535) as u32, 1]
}

impl Graph {
    pub fn new(ctx: &Arc<GpuContext>) -> Self {
        Graph {
            ctx: ctx.clone(),
            tensors: Vec::new(),
            storages: Vec::new(),
            ops: Vec::new(),
            outputs: Vec::new(),
            gemm_tilings: Default::default(),
        }
    }

    /// Counts one GEMM-shaped dispatch under the tiling it was recorded with.
    pub(crate) fn note_gemm_tiling(&mut self, family: &str, tiling: GemmTiling) {
        *self
            .gemm_tilings
            .entry(format!("{family} {tiling}"))
            .or_default() += 1;
    }

    pub fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    fn new_tensor(
        &mut self,
        label: &str,
        shape: &[usize],
        dtype: DType,
        kind: StorageKind,
    ) -> TensorId {
        let bytes = (shape.iter().product::<usize>() as u64) * 4;
        self.storages.push(Storage {
            label: label.to_string(),
            bytes,
            kind,
            first_use: self.ops.len(),
            last_use: self.ops.len(),
            is_output: false,
        });
        self.tensors.push(TensorInfo {
            shape: shape.to_vec(),
            dtype,
            storage: self.storages.len() - 1,
        });
        TensorId(self.tensors.len() - 1)
    }

    /// A tensor the host writes before each run (`GpuPlan::write`).
    pub fn input(&mut self, label: &str, shape: &[usize]) -> TensorId {
        self.new_tensor(label, shape, DType::F32, StorageKind::Input)
    }

    /// An input of raw u32 words (e.g. a packed RGB8 frame, see `ops::pack_rgb8`).
    pub fn input_words(&mut self, label: &str, words: usize) -> TensorId {
        self.new_tensor(label, &[words], DType::U32, StorageKind::Input)
    }

    /// A fresh activation written by the next recorded op.
    pub(crate) fn activation(&mut self, label: &str, shape: &[usize]) -> TensorId {
        self.new_tensor(label, shape, DType::F32, StorageKind::Activation)
    }

    /// Uploads a constant tensor now; it lives as long as the plan.
    pub fn upload_constant(
        &mut self,
        label: &str,
        data: &[f32],
        shape: &[usize],
    ) -> Result<TensorId> {
        crate::error::expect_shape_of(
            || format!("constant `{label}` data length"),
            &[data.len()],
            &[shape.iter().product()],
        )?;
        let buffer = self.ctx.create_buffer(
            label,
            (data.len() * 4) as u64,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
        )?;
        if !data.is_empty() {
            self.ctx
                .queue
                .write_buffer(&buffer, 0, bytemuck::cast_slice(data));
        }
        Ok(self.new_tensor(label, shape, DType::F32, StorageKind::Constant(buffer)))
    }

    /// Marks a tensor for readback after each run; outputs come back in marking order.
    pub fn output(&mut self, t: TensorId) -> Result<()> {
        let s = self.tensors[t.0].storage;
        if !matches!(self.storages[s].kind, StorageKind::Activation) {
            return Err(Error::InvalidValue {
                what: format!("graph output `{}`", self.storages[s].label),
                detail: "only tensors computed by ops can be outputs".into(),
            });
        }
        self.storages[s].is_output = true;
        self.outputs.push(t);
        Ok(())
    }

    pub fn shape_of(&self, t: TensorId) -> &[usize] {
        &self.tensors[t.0].shape
    }

    /// Bytes of the storage behind a tensor (a view binds all of it).
    pub(crate) fn storage_bytes_of(&self, t: TensorId) -> u64 {
        self.storages[self.tensors[t.0].storage].bytes
    }

    pub fn dtype_of(&self, t: TensorId) -> DType {
        self.tensors[t.0].dtype
    }

    /// A view of the same storage with another shape of equal element count.
    pub fn view(&mut self, t: TensorId, shape: &[usize]) -> Result<TensorId> {
        let info = self.tensors[t.0].clone();
        let (had, want): (usize, usize) = (info.shape.iter().product(), shape.iter().product());
        if had != want {
            return Err(Error::Shape {
                what: "reshape".into(),
                expected: format!("{had} elements"),
                got: format!("{shape:?} ({want} elements)"),
            });
        }
        self.tensors.push(TensorInfo {
            shape: shape.to_vec(),
            dtype: info.dtype,
            storage: info.storage,
        });
        Ok(TensorId(self.tensors.len() - 1))
    }

    /// Number of ops recorded so far.
    pub fn op_count(&self) -> usize {
        self.ops.len()
    }

    /// Records one dispatch. Every tensor it binds is live at this op.
    pub(crate) fn record(&mut self, op: OpRecord) {
        let index = self.ops.len();
        for (_, b) in &op.binds {
            if let Bind::Tensor(t) = b {
                let s = &mut self.storages[self.tensors[t.0].storage];
                s.first_use = s.first_use.min(index);
                s.last_use = s.last_use.max(index);
            }
        }
        self.ops.push(op);
    }

    /// Creates every buffer, pipeline and bind group of the plan.
    pub fn build(self) -> Result<GpuPlan> {
        let ctx = self.ctx.clone();
        let n_ops = self.ops.len();
        // Activations in the arena; inputs and outputs get buffers of their own.
        let arena_members: Vec<usize> = (0..self.storages.len())
            .filter(|&s| {
                matches!(self.storages[s].kind, StorageKind::Activation)
                    && !self.storages[s].is_output
            })
            .collect();
        let lifetimes: Vec<Lifetime> = arena_members
            .iter()
            .map(|&s| Lifetime {
                first_use: self.storages[s].first_use,
                last_use: self.storages[s].last_use,
                bytes: self.storages[s].bytes,
            })
            .collect();
        let layout = plan_arena(&lifetimes);
        let storage_usage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST;
        let mut slots = Vec::new();
        for (i, bytes) in layout.slot_bytes.iter().enumerate() {
            slots.push(ctx.create_buffer(&format!("arena slot {i}"), *bytes, storage_usage)?);
        }
        let mut buffers: Vec<Option<wgpu::Buffer>> = vec![None; self.storages.len()];
        for (i, &s) in arena_members.iter().enumerate() {
            buffers[s] = Some(slots[layout.slot_of[i]].clone());
        }
        let mut stats = PlanStats {
            arena_bytes: layout.total_bytes(),
            gemm_tilings: self.gemm_tilings.clone(),
            ..Default::default()
        };
        let mut inputs = Vec::new();
        for (s, st) in self.storages.iter().enumerate() {
            match &st.kind {
                StorageKind::Constant(b) => {
                    buffers[s] = Some(b.clone());
                    stats.constant_bytes += st.bytes;
                }
                StorageKind::Input => {
                    buffers[s] = Some(ctx.create_buffer(&st.label, st.bytes, storage_usage)?);
                    stats.io_bytes += st.bytes;
                    inputs.push(s);
                }
                StorageKind::Activation if st.is_output => {
                    buffers[s] = Some(ctx.create_buffer(
                        &st.label,
                        st.bytes,
                        storage_usage | wgpu::BufferUsages::COPY_SRC,
                    )?);
                    stats.io_bytes += st.bytes;
                }
                StorageKind::Activation => {}
            }
        }
        let mut outputs = Vec::new();
        let mut staging_bytes = 0u64;
        for &t in &self.outputs {
            let s = self.tensors[t.0].storage;
            outputs.push(PlanOutput {
                storage: s,
                staging_offset: staging_bytes,
                bytes: self.storages[s].bytes,
            });
            staging_bytes += self.storages[s].bytes.next_multiple_of(8);
        }
        let staging = ctx.create_buffer(
            "readback",
            staging_bytes,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        )?;

        // All uniform params in one buffer, each op's block at an aligned offset.
        let align = ctx.device.limits().min_uniform_buffer_offset_alignment as usize;
        let mut params = Vec::new();
        let mut param_offsets = Vec::with_capacity(n_ops);
        for op in &self.ops {
            param_offsets.push(params.len());
            params.extend_from_slice(&op.params);
            params.resize(params.len().next_multiple_of(align), 0);
        }
        let uniforms = ctx.create_buffer(
            "op params",
            params.len() as u64,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        )?;
        if !params.is_empty() {
            ctx.queue.write_buffer(&uniforms, 0, &params);
        }
        let unused = ctx.create_buffer("unused operand", 16, wgpu::BufferUsages::STORAGE)?;

        let scope = ctx.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let mut dispatches = Vec::with_capacity(n_ops);
        for (op, &offset) in self.ops.iter().zip(&param_offsets) {
            let pipeline = ctx.pipeline(&op.key)?;
            let mut entries = vec![wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &uniforms,
                    offset: offset as u64,
                    size: NonZeroU64::new(op.params.len() as u64),
                }),
            }];
            for (binding, b) in &op.binds {
                let buffer = match b {
                    Bind::Tensor(t) => buffers[self.tensors[t.0].storage]
                        .as_ref()
                        .expect("every storage has a buffer"),
                    Bind::Unused => &unused,
                };
                entries.push(wgpu::BindGroupEntry {
                    binding: *binding,
                    resource: buffer.as_entire_binding(),
                });
            }
            let bind_group = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(op.key.entry),
                layout: &pipeline.get_bind_group_layout(0),
                entries: &entries,
            });
            dispatches.push(Dispatch {
                pipeline,
                bind_group,
                workgroups: op.workgroups,
            });
        }
        ctx.end_scope(scope, |e| Error::Gpu(format!("building the plan: {e}")))?;
        ctx.check()?;
        stats.dispatches_per_run = dispatches.len();
        stats.bind_groups = dispatches.len();
        stats.bytes_read_back_per_run = staging_bytes;
        let input_written = vec![false; inputs.len()];
        Ok(GpuPlan {
            ctx,
            tensors: self.tensors,
            labels: self.storages.iter().map(|s| s.label.clone()).collect(),
            buffers,
            slots,
            inputs,
            input_written,
            outputs,
            staging,
            dispatches,
            stats,
            readback: Arc::new(Mutex::new(Readback::default())),
        })
    }
}

/// The readback mapping of a submitted run, shared with wgpu's `map_async` callback.
#[derive(Default)]
struct Readback {
    /// True from `submit` until the run is read (`finish_into`).
    in_flight: bool,
    /// Set by the callback: the mapping's outcome.
    mapped: Option<std::result::Result<(), wgpu::BufferAsyncError>>,
    /// Woken by the callback (an async collect).
    waker: Option<Waker>,
}

struct Dispatch {
    pipeline: wgpu::ComputePipeline,
    bind_group: wgpu::BindGroup,
    workgroups: [u32; 3],
}

struct PlanOutput {
    storage: usize,
    staging_offset: u64,
    bytes: u64,
}

/// Counters of a plan (a test asserts one submission and one readback per run).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PlanStats {
    pub dispatches_per_run: usize,
    /// Bind groups the plan holds (created once at build, one per dispatch).
    pub bind_groups: usize,
    pub bytes_read_back_per_run: u64,
    pub runs: u64,
    pub submissions: u64,
    pub readbacks: u64,
    pub arena_bytes: u64,
    pub constant_bytes: u64,
    pub io_bytes: u64,
    /// The GEMM tilings the plan's dispatches were recorded with ("matmul 32x64x8 (...)"
    /// -> dispatches): what a tuning table or measurement actually changed.
    pub gemm_tilings: std::collections::BTreeMap<String, usize>,
}

impl PlanStats {
    /// GPU memory the plan holds.
    pub fn memory_bytes(&self) -> u64 {
        self.arena_bytes + self.constant_bytes + self.io_bytes + self.bytes_read_back_per_run
    }
}

/// A built execution plan: run it as often as needed.
pub struct GpuPlan {
    ctx: Arc<GpuContext>,
    tensors: Vec<TensorInfo>,
    labels: Vec<String>,
    buffers: Vec<Option<wgpu::Buffer>>,
    slots: Vec<wgpu::Buffer>,
    inputs: Vec<usize>,
    input_written: Vec<bool>,
    outputs: Vec<PlanOutput>,
    staging: wgpu::Buffer,
    dispatches: Vec<Dispatch>,
    stats: PlanStats,
    readback: Arc<Mutex<Readback>>,
}

impl GpuPlan {
    pub fn stats(&self) -> &PlanStats {
        &self.stats
    }

    pub fn shape_of(&self, t: TensorId) -> &[usize] {
        &self.tensors[t.0].shape
    }

    fn input_index(&self, t: TensorId, dtype: DType, len: usize) -> Result<usize> {
        let info = self.tensors.get(t.0).ok_or_else(|| Error::InvalidValue {
            what: "plan input".into(),
            detail: format!("{t:?} is not a tensor of this plan"),
        })?;
        let s = info.storage;
        let i = self
            .inputs
            .iter()
            .position(|&x| x == s)
            .ok_or_else(|| Error::InvalidValue {
                what: format!("plan input `{}`", self.labels[s]),
                detail: "this tensor is not an input".into(),
            })?;
        let expected: usize = info.shape.iter().product();
        if info.dtype != dtype || len != expected {
            return Err(Error::Shape {
                what: format!("input `{}`", self.labels[s]),
                expected: format!(
                    "{expected} {:?} values (shape {:?})",
                    info.dtype, info.shape
                ),
                got: format!("{len} {dtype:?} values"),
            });
        }
        Ok(i)
    }

    /// Sets an f32 input for the next runs.
    pub fn write(&mut self, t: TensorId, data: &[f32]) -> Result<()> {
        let i = self.input_index(t, DType::F32, data.len())?;
        self.write_bytes(i, bytemuck::cast_slice(data));
        Ok(())
    }

    /// Sets a u32 input (packed frame) for the next runs.
    pub fn write_words(&mut self, t: TensorId, data: &[u32]) -> Result<()> {
        let i = self.input_index(t, DType::U32, data.len())?;
        self.write_bytes(i, bytemuck::cast_slice(data));
        Ok(())
    }

    fn write_bytes(&mut self, i: usize, bytes: &[u8]) {
        if !bytes.is_empty() {
            let buffer = self.buffers[self.inputs[i]]
                .as_ref()
                .expect("inputs have buffers");
            self.ctx.queue.write_buffer(buffer, 0, bytes);
        }
        self.input_written[i] = true;
    }

    /// Fills every activation and output with NaN, so that a kernel that skips an element
    /// cannot pass a test on stale data.
    pub fn poison(&self) {
        let outputs = self.outputs.iter().map(|o| {
            self.buffers[o.storage]
                .as_ref()
                .expect("outputs have buffers")
        });
        for b in self.slots.iter().chain(outputs) {
            let nan = vec![f32::NAN; (b.size() / 4) as usize];
            self.ctx
                .queue
                .write_buffer(b, 0, bytemuck::cast_slice(&nan));
        }
    }

    /// Runs every op in one compute pass and one submission, then reads all outputs back
    /// in one mapping. Returns them in the order they were marked.
    pub fn run(&mut self) -> Result<Vec<Vec<f32>>> {
        let mut out = vec![Vec::new(); self.outputs.len()];
        self.run_into(&mut out)?;
        Ok(out)
    }

    /// [`GpuPlan::run`] into the caller's vectors, one per output: no allocation once they
    /// have the outputs' sizes.
    pub fn run_into(&mut self, out: &mut [Vec<f32>]) -> Result<()> {
        self.submit()?;
        if !self.wait(None)? {
            return Err(self.fault_or(Error::DeviceLost("the readback never completed".into())));
        }
        self.finish_into(out)
    }

    /// [`GpuPlan::run`] without blocking: the future completes when the device has
    /// delivered the readback (see [`GpuPlan::poll_ready`]).
    pub async fn run_async(&mut self) -> Result<Vec<Vec<f32>>> {
        self.submit()?;
        std::future::poll_fn(|cx| match self.poll_ready(Some(cx.waker())) {
            Ok(true) => std::task::Poll::Ready(Ok(())),
            Ok(false) => std::task::Poll::Pending,
            Err(e) => std::task::Poll::Ready(Err(e)),
        })
        .await?;
        let mut out = vec![Vec::new(); self.outputs.len()];
        self.finish_into(&mut out)?;
        Ok(out)
    }

    fn readback(&self) -> std::sync::MutexGuard<'_, Readback> {
        self.readback.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Whether a submitted run has not been read yet.
    pub fn in_flight(&self) -> bool {
        self.readback().in_flight
    }

    /// Records every op into one compute pass, submits it with the copies to the readback
    /// buffer and asks for its mapping; returns without waiting. Read the outputs with
    /// [`GpuPlan::finish_into`] once [`GpuPlan::poll_ready`] or [`GpuPlan::wait`] says so.
    pub fn submit(&mut self) -> Result<()> {
        if self.in_flight() {
            return Err(Error::InvalidValue {
                what: "plan submission".into(),
                detail: "the previous run of this plan was not read yet; finish it first".into(),
            });
        }
        if let Some(i) = self.input_written.iter().position(|w| !w) {
            return Err(Error::InvalidValue {
                what: format!("plan input `{}`", self.labels[self.inputs[i]]),
                detail: "was never written; call GpuPlan::write before run".into(),
            });
        }
        self.ctx.check()?;
        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("plan"),
            });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("plan"),
                timestamp_writes: None,
            });
            for d in &self.dispatches {
                pass.set_pipeline(&d.pipeline);
                pass.set_bind_group(0, &d.bind_group, &[]);
                pass.dispatch_workgroups(d.workgroups[0], d.workgroups[1], d.workgroups[2]);
            }
        }
        for o in &self.outputs {
            let src = self.buffers[o.storage]
                .as_ref()
                .expect("outputs have buffers");
            encoder.copy_buffer_to_buffer(src, 0, &self.staging, o.staging_offset, o.bytes);
        }
        self.ctx.queue.submit([encoder.finish()]);
        self.stats.submissions += 1;
        self.stats.runs += 1;
        {
            let mut r = self.readback();
            r.in_flight = true;
            r.mapped = None;
        }
        let shared = self.readback.clone();
        self.staging
            .slice(..)
            .map_async(wgpu::MapMode::Read, move |result| {
                let mut r = shared.lock().unwrap_or_else(|p| p.into_inner());
                r.mapped = Some(result);
                if let Some(w) = r.waker.take() {
                    w.wake();
                }
            });
        Ok(())
    }

    /// Checks the device once without blocking and says whether the submitted run can be
    /// read. `waker`, when given, is woken once the mapping completes: in a browser by the
    /// mapping itself, on native wgpu by the context's poller thread, which polls the device
    /// for it while the run is not ready.
    pub fn poll_ready(&self, waker: Option<&Waker>) -> Result<bool> {
        let ready = self.poll_once(waker)?;
        #[cfg(not(target_arch = "wasm32"))]
        if let (false, Some(w)) = (ready, waker) {
            self.ctx.wake_after_progress(w);
        }
        Ok(ready)
    }

    fn poll_once(&self, waker: Option<&Waker>) -> Result<bool> {
        if let Some(w) = waker {
            let mut r = self.readback();
            match &mut r.waker {
                Some(old) if old.will_wake(w) => {}
                slot => *slot = Some(w.clone()),
            }
        }
        if self.readback().mapped.is_some() {
            return Ok(true);
        }
        self.ctx
            .device
            .poll(wgpu::PollType::Poll)
            .map_err(|e| self.fault_or(Error::DeviceLost(e.to_string())))?;
        Ok(self.readback().mapped.is_some())
    }

    /// Blocks until the submitted run can be read or `timeout` passes (`None`: no limit);
    /// returns whether it can be read.
    pub fn wait(&self, timeout: Option<Duration>) -> Result<bool> {
        #[cfg(target_arch = "wasm32")]
        {
            // The browser maps the buffer on its event loop, which a wait here would block.
            let _ = timeout;
            if self.readback().mapped.is_some() {
                return Ok(true);
            }
            Err(Error::Blocking {
                call: "a blocking wait for the GPU (Engine::infer, Engine::collect)".into(),
                instead: "Engine::infer_async, or Engine::submit with Engine::try_collect".into(),
            })
        }
        #[cfg(not(target_arch = "wasm32"))]
        self.wait_blocking(timeout)
    }

    #[cfg(not(target_arch = "wasm32"))]
    fn wait_blocking(&self, timeout: Option<Duration>) -> Result<bool> {
        let deadline = timeout.map(|t| Instant::now() + t);
        // Polls after the queue has drained, for a mapping callback that a finished wait
        // did not deliver (seen on lavapipe under load); bounded, then "not ready".
        let mut drained_polls = 0;
        loop {
            if self.readback().mapped.is_some() {
                return Ok(true);
            }
            let left = deadline.map(|d| d.saturating_duration_since(Instant::now()));
            if left.is_some_and(|l| l.is_zero()) || drained_polls == 200 {
                return Ok(false);
            }
            let poll = if drained_polls > 0 {
                std::thread::sleep(Duration::from_millis(1));
                wgpu::PollType::Poll
            } else {
                // The most recent submission: this plan's run, or a later one on a
                // shared device.
                wgpu::PollType::Wait {
                    submission_index: None,
                    timeout: left,
                }
            };
            match self.ctx.device.poll(poll) {
                Ok(status) if status.is_queue_empty() || drained_polls > 0 => drained_polls += 1,
                Ok(_) => {}
                Err(wgpu::PollError::Timeout) => return Ok(self.readback().mapped.is_some()),
                Err(e) => return Err(self.fault_or(Error::DeviceLost(e.to_string()))),
            }
        }
    }

    /// The context's recorded fault (a lost device reports its loss), else `otherwise`.
    fn fault_or(&self, otherwise: Error) -> Error {
        self.ctx.check().err().unwrap_or(otherwise)
    }

    /// Reads a completed run's outputs into the caller's vectors (one per output, in
    /// marking order) and releases the readback buffer for the next run.
    pub fn finish_into(&mut self, out: &mut [Vec<f32>]) -> Result<()> {
        if out.len() != self.outputs.len() {
            return Err(Error::InvalidValue {
                what: "plan outputs".into(),
                detail: format!("{} vectors for {} outputs", out.len(), self.outputs.len()),
            });
        }
        let mapped = {
            let mut r = self.readback();
            if !r.in_flight {
                return Err(Error::InvalidValue {
                    what: "plan readback".into(),
                    detail: "no run was submitted; call GpuPlan::submit first".into(),
                });
            }
            let Some(m) = r.mapped.take() else {
                return Err(Error::InvalidValue {
                    what: "plan readback".into(),
                    detail: "the run has not completed; wait for it (GpuPlan::wait)".into(),
                });
            };
            r.in_flight = false;
            r.waker = None;
            m
        };
        // A fault during the run (validation, out of memory, a lost device, which fails
        // the mapping too) is reported instead of its outputs; the plan can run again.
        if let Err(e) = self.ctx.check() {
            if mapped.is_ok() {
                self.staging.unmap();
            }
            return Err(e);
        }
        if let Err(e) = mapped {
            return Err(Error::Gpu(format!("mapping the readback buffer: {e}")));
        }
        self.stats.readbacks += 1;
        let slice = self.staging.slice(..);
        let data = slice
            .get_mapped_range()
            .map_err(|e| Error::Gpu(format!("reading the readback buffer: {e}")))?;
        for (o, v) in self.outputs.iter().zip(out.iter_mut()) {
            let bytes = &data[o.staging_offset as usize..(o.staging_offset + o.bytes) as usize];
            v.clear();
            v.extend(
                bytes
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])),
            );
        }
        drop(data);
        self.staging.unmap();
        Ok(())
    }
}
