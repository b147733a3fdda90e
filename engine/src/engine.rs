//! The public inference API: [`Engine`] holds the network and one built plan per (frame
//! size, options): on the GPU, each inference is one submission and one readback; on the
//! native CPU backend, one pass over the recorded kernels that allocates no tensors.
//!
//! Threading: `Engine` is `Send` (move it to a worker thread) and takes `&mut self`; share
//! one engine across threads behind a `Mutex`, or give each thread its own. `infer` blocks
//! until the result is read back; `submit` + `try_collect` / `collect` (with a deadline)
//! and `infer_async` do not. One inference is in flight per engine.

use std::sync::{Arc, Mutex, MutexGuard};
use std::task::Waker;
use std::time::Duration;

use web_time::Instant;

use crate::cpu::resample::preprocess_frame as cpu_preprocess;
use crate::cpu::{CpuBackend, CpuTensor};
use crate::error::{Error, Result};
use crate::frame::{Frame, FrameLayout};
use crate::gpu::{GpuContext, GpuOptions, GpuPlan, Graph, PlanStats, TensorId};
use crate::kernels::preprocess_frame;
use crate::model::network::{Network, Preset};
use crate::native::{
    NativeGraph, NativeOptions, NativePlan, NativePlanStats, NativeTensor, OpTime,
};
use crate::ops::{
    frame_words, pack_frame_into, preprocess_params, seed_tensor_data, ResampleParams,
    GOAL_REQUEST_FLOATS,
};
use crate::pipeline::{goal_request, run_inference, InferOptions, InferenceInputs, StepPlan};
use crate::plan_cache::{PlanCache, DEFAULT_PLAN_CAPACITY};
use crate::sampler::SamplerKind;
use crate::submission::{next_engine_id, Completion, Pending};

/// ImageNet normalisation (mean, then standard deviation per RGB channel), as DINOv2 was
/// trained with.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// See [`IMAGENET_MEAN`].
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Which backend runs inference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "snake_case")
)]
pub enum BackendChoice {
    /// A wgpu adapter, software ones (lavapipe, llvmpipe) included; fails without one.
    Gpu,
    /// The native CPU backend (SIMD GEMM on all cores).
    Cpu,
    /// The CPU reference: the kernels' loop-for-loop mirrors (slow; for conformance).
    Reference,
    /// A hardware GPU when wgpu finds one (adapter type not `Cpu`), else the native CPU
    /// backend: a CPU-emulated GPU is much slower than the native backend on the same cores.
    #[default]
    Auto,
}

impl BackendChoice {
    /// `gpu`, `cpu`, `reference` or `auto`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "gpu" => Ok(BackendChoice::Gpu),
            "cpu" => Ok(BackendChoice::Cpu),
            "reference" => Ok(BackendChoice::Reference),
            "auto" => Ok(BackendChoice::Auto),
            other => Err(Error::InvalidValue {
                what: "backend".into(),
                detail: format!("`{other}` (expected gpu, cpu, reference or auto)"),
            }),
        }
    }
}

#[derive(Debug, Clone, Default)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
/// How an engine is opened.
pub struct EngineOptions {
    /// Which backend runs inference (default `Auto`).
    pub backend: BackendChoice,
    /// Which GPU adapter, and how its kernels are tuned.
    pub gpu: GpuOptions,
    /// The native CPU backend's options (threads).
    pub cpu: NativeOptions,
}

/// The robot's camera pose [x, y, z, roll, pitch, yaw] and its embodiment's name.
#[derive(Debug, Clone, Copy)]
pub struct RobotState<'a> {
    /// The camera body's pose [x, y, z, roll, pitch, yaw] (metres, radians; REP 103 axes).
    pub pose: [f32; 6],
    /// A name the weights hold state statistics for (`ugv`, `uav` in the shipped file).
    pub embodiment: &'a str,
}

#[derive(Debug, Clone, Default, PartialEq)]
/// Where an inference's time went.
pub struct Timings {
    /// Building the plan (first inference of a frame size and option set only), milliseconds.
    pub plan_build_ms: f64,
    /// The part of `plan_build_ms` spent recording the ops into a graph (GPU; the rest
    /// creates pipelines, buffers and bind groups), milliseconds.
    pub plan_record_ms: f64,
    /// The part of `plan_record_ms` spent timing GEMM tilings (`Tuning::Measure`, for
    /// problems this context had not tuned yet), milliseconds.
    pub plan_tuning_ms: f64,
    /// The inference itself (upload, execution, readback), milliseconds.
    pub inference_ms: f64,
}

/// The result of one inference.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Prediction {
    /// Side of the square maps (64 in the shipped model).
    pub map_size: usize,
    /// Traversability [map_size * map_size] in [0, 1], row-major, row 0 at the top.
    pub traversability: Vec<f32>,
    /// K candidate heatmaps, each [map_size * map_size] in [0, 1].
    pub heatmaps: Vec<Vec<f32>>,
    /// Start and goal cells (x, y).
    pub start: [f32; 2],
    /// See `start`.
    pub goal: [f32; 2],
    /// Whether the goal is the caller's cell (its goal, or its hint where traversable),
    /// else chosen from the map.
    pub goal_from_caller: bool,
    /// Where the inference's time went.
    pub timings: Timings,
    /// The backend that ran it (see [`Engine::backend_name`]).
    pub backend: String,
}

/// One inference's host-side inputs: the frame and its bytes (checked once, in
/// `infer_into`), the normalised state, the goal request.
#[derive(Clone, Copy)]
struct HostInputs<'a> {
    frame: &'a Frame<'a>,
    bytes: &'a [u8],
    state: &'a [f32; 6],
    request: &'a [f32; GOAL_REQUEST_FLOATS],
}

struct BuiltGpuPlan {
    plan: GpuPlan,
    /// The packed frame, reused across inferences.
    frame_words: Vec<u32>,
    frame: TensorId,
    state: TensorId,
    request: TensorId,
    seed: TensorId,
    /// Time spent recording it (see `Timings::plan_record_ms`).
    record_ms: f64,
}

/// What a plan is built for: shapes, steps and the sampler. Per-frame values (start, goal,
/// hint, blob sigma, conditioning gains, seed) are run inputs written before each run.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
struct PlanKey {
    frame: FrameLayout,
    candidates: usize,
    steps: usize,
    sampler: SamplerKey,
}

/// [`SamplerKind`] as a hashable key (DDIM's eta by its bits).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum SamplerKey {
    Ddpm,
    Ddim { eta_bits: u32 },
}

impl From<SamplerKind> for SamplerKey {
    fn from(kind: SamplerKind) -> Self {
        match kind {
            SamplerKind::Ddpm => SamplerKey::Ddpm,
            SamplerKind::Ddim { eta } => SamplerKey::Ddim {
                eta_bits: eta.to_bits(),
            },
        }
    }
}

/// An inference submitted and not collected yet.
struct InFlight {
    id: u64,
    key: PlanKey,
    started: Instant,
    /// The plan-build part of the timings.
    built: Timings,
    start: [f32; 2],
    /// Its future was dropped: the next submission discards it.
    abandoned: bool,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "no message".into())
}

/// A built native plan and its input tensors.
struct BuiltNativePlan {
    plan: NativePlan,
    pixels: NativeTensor,
    state: NativeTensor,
    request: NativeTensor,
    seed: NativeTensor,
    /// The frame -> pixels resampling of this plan's frame size.
    preprocess: ResampleParams,
    record_ms: f64,
}

/// Where inference runs: what [`BackendChoice`] resolves to on this machine.
#[derive(Clone)]
pub enum Runtime {
    /// A wgpu device and the engine's caches on it.
    Gpu(Arc<GpuContext>),
    /// The native CPU backend's thread pool.
    Native(Arc<rayon::ThreadPool>),
    /// The kernels' CPU mirrors.
    Reference,
}

impl Runtime {
    /// Resolves the options' backend (`Auto`: a hardware GPU, else the native CPU backend)
    /// and says what was chosen and why.
    pub fn open(options: &EngineOptions) -> Result<(Self, String)> {
        let native = |why: String| -> Result<(Runtime, String)> {
            let pool = crate::native::thread_pool(&options.cpu)?;
            let why = format!("{why}; {} threads", pool.current_num_threads());
            Ok((Runtime::Native(pool), why))
        };
        let gpu = |gpu: &GpuOptions, why: &str| Ok(Self::on_gpu(GpuContext::new(gpu)?, why));
        match options.backend {
            BackendChoice::Cpu => native("native CPU backend, as asked".into()),
            BackendChoice::Reference => Ok((
                Runtime::Reference,
                "CPU reference (the kernels' mirrors), as asked".into(),
            )),
            BackendChoice::Gpu => gpu(&options.gpu, "GPU, as asked:"),
            #[cfg(target_arch = "wasm32")]
            BackendChoice::Auto => Err(Error::Blocking {
                call: "Engine::new with the `auto` backend".into(),
                instead: "Engine::new_async (Runtime::open_async)".into(),
            }),
            #[cfg(not(target_arch = "wasm32"))]
            BackendChoice::Auto => match crate::gpu::context::hardware_adapter(&options.gpu) {
                Ok(name) => gpu(
                    &GpuOptions {
                        adapter_name: Some(name),
                        ..options.gpu.clone()
                    },
                    "auto: hardware GPU",
                ),
                Err(found) => native(format!(
                    "auto: no hardware GPU ({found}), native CPU backend"
                )),
            },
        }
    }

    /// [`Runtime::open`] without blocking, the one to use in a browser: there `auto` is the
    /// browser's WebGPU adapter (the native CPU backend needs threads a page does not have).
    pub async fn open_async(options: &EngineOptions) -> Result<(Self, String)> {
        let gpu_why = match options.backend {
            BackendChoice::Gpu => Some("GPU, as asked:"),
            #[cfg(target_arch = "wasm32")]
            BackendChoice::Auto => Some("auto: the browser's WebGPU adapter"),
            _ => None,
        };
        match gpu_why {
            Some(why) => Ok(Self::on_gpu(
                GpuContext::new_async(&options.gpu).await?,
                why,
            )),
            None => Self::open(options),
        }
    }

    /// The GPU runtime on `c`, and why: `why` then the adapter.
    fn on_gpu(c: Arc<GpuContext>, why: &str) -> (Self, String) {
        let why = format!("{why} {} ({})", c.report.name, c.report.device_type);
        (Runtime::Gpu(c), why)
    }

    /// "gpu: <adapter>", "cpu: native, N threads" or "cpu reference".
    pub fn name(&self) -> String {
        match self {
            Runtime::Gpu(c) => format!("gpu: {}", c.report.name),
            Runtime::Native(pool) => format!("cpu: native, {} threads", pool.current_num_threads()),
            Runtime::Reference => "cpu reference".into(),
        }
    }
}

/// GPU resources an engine holds (see `Engine::resources`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Resources {
    /// Built plans, all backends.
    pub plans: usize,
    /// Compiled compute pipelines of the GPU context.
    pub pipelines: usize,
    /// Bind groups the GPU plans hold.
    pub bind_groups: usize,
    /// Memory the plans hold (GPU buffers, native activations and scratch), bytes.
    pub plan_memory_bytes: u64,
}

/// The inference engine. Reusable across frames.
pub struct Engine {
    network: Arc<Network>,
    runtime: Runtime,
    plans: PlanCache<PlanKey, BuiltGpuPlan>,
    /// Behind a mutex: a submitted run holds its plan on the pool.
    native_plans: PlanCache<PlanKey, Arc<Mutex<BuiltNativePlan>>>,
    /// The CPU reference's host-side plans (coefficients, time tables), built once per key.
    cpu_steps: PlanCache<PlanKey, StepPlan>,
    /// The plan the last GPU inference ran (its stats are read from it, not copied).
    last_gpu: Option<PlanKey>,
    /// The plan the last native-backend inference ran.
    last_native: Option<PlanKey>,
    /// Readback vectors, reused by every inference.
    outputs: [Vec<f32>; 3],
    /// This engine's number (see `Pending`) and its submissions so far.
    id: u64,
    submissions: u64,
    /// The inference submitted and not collected yet.
    in_flight: Option<InFlight>,
    /// Signalled by a native run on the pool.
    completion: Arc<Completion>,
    /// `Runtime::name`, once.
    backend_label: String,
    /// Which backend runs and why (e.g. what `Auto` found).
    pub selection: String,
    /// Set when the chosen backend is a slow one the caller may not have meant.
    pub warning: Option<String>,
}

impl Engine {
    /// An engine on the backend the options choose. The network may be shared with other
    /// engines (`Arc<Network>`): weights are held once on the host.
    pub fn new(network: impl Into<Arc<Network>>, options: &EngineOptions) -> Result<Self> {
        let (runtime, selection) = Runtime::open(options)?;
        Ok(Self::on_runtime(network, runtime, selection))
    }

    /// [`Engine::new`] without blocking: the one to use in a browser (WebGPU), where the
    /// adapter and device arrive asynchronously.
    pub async fn new_async(
        network: impl Into<Arc<Network>>,
        options: &EngineOptions,
    ) -> Result<Self> {
        let (runtime, selection) = Runtime::open_async(options).await?;
        Ok(Self::on_runtime(network, runtime, selection))
    }

    /// An engine on a runtime opened once and shared: several engines on one
    /// [`GpuContext`] (see [`GpuContext::from_device`] for an application's own device)
    /// share its pipelines and tuning; on one native pool, its threads. `selection` says
    /// what runs and why (kept in [`Engine::selection`]).
    pub fn on_runtime(
        network: impl Into<Arc<Network>>,
        runtime: Runtime,
        selection: impl Into<String>,
    ) -> Self {
        let warning = matches!(runtime, Runtime::Reference).then(|| "the CPU reference is slow (minutes per inference at the method's settings); use `cpu` for the native backend".to_string());
        Engine {
            network: network.into(),
            backend_label: runtime.name(),
            outputs: Default::default(),
            id: next_engine_id(),
            submissions: 0,
            in_flight: None,
            completion: Arc::default(),
            runtime,
            plans: PlanCache::new(DEFAULT_PLAN_CAPACITY),
            native_plans: PlanCache::new(DEFAULT_PLAN_CAPACITY),
            cpu_steps: PlanCache::new(DEFAULT_PLAN_CAPACITY),
            last_gpu: None,
            last_native: None,
            selection: selection.into(),
            warning,
        }
    }

    /// Loads a weights file (see `model::network` for the format).
    pub fn load(path: impl AsRef<std::path::Path>, options: &EngineOptions) -> Result<Self> {
        Self::new(Network::load(path)?, options)
    }

    /// [`Engine::load`] from a weights file's bytes.
    pub fn load_bytes(bytes: &[u8], options: &EngineOptions) -> Result<Self> {
        Self::new(Network::from_bytes(bytes, "weights bytes")?, options)
    }

    /// [`Engine::load_bytes`] without blocking (see [`Engine::new_async`]).
    pub async fn load_bytes_async(bytes: &[u8], options: &EngineOptions) -> Result<Self> {
        Self::new_async(Network::from_bytes(bytes, "weights bytes")?, options).await
    }

    /// An engine on random weights of a preset (benchmarks, demos before training).
    pub fn random(preset: Preset, seed: u32, options: &EngineOptions) -> Result<Self> {
        Self::new(Network::random(preset, seed)?, options)
    }

    /// The network: its configuration (input size, map size, embodiments) and weights.
    pub fn network(&self) -> &Network {
        &self.network
    }

    /// Keeps at most `plans` built plans per backend (default [`DEFAULT_PLAN_CAPACITY`]):
    /// a new frame layout or option set beyond it drops the least recently used plan and
    /// its buffers.
    pub fn set_plan_capacity(&mut self, plans: usize) {
        self.plans.set_capacity(plans);
        self.native_plans.set_capacity(plans);
        self.cpu_steps.set_capacity(plans);
    }

    /// Drops every built plan (their GPU buffers and bind groups with them); the next
    /// inference builds its plan again.
    pub fn clear_plans(&mut self) {
        self.plans.clear();
        self.native_plans.clear();
        self.cpu_steps.clear();
        self.last_native = None;
        self.last_gpu = None;
    }

    /// The network, to share with another engine.
    pub fn shared_network(&self) -> Arc<Network> {
        self.network.clone()
    }

    /// "gpu: <adapter>", "cpu: native, N threads" or "cpu reference".
    pub fn backend_name(&self) -> String {
        self.backend_label.clone()
    }

    /// Counters of the native plans (one per frame size and options), in no particular order.
    pub fn native_stats(&self) -> Vec<NativePlanStats> {
        self.native_plans
            .values()
            .map(|p| lock(p).plan.stats())
            .collect()
    }

    /// Counters of the plan used by the last native-backend inference.
    pub fn last_native_stats(&self) -> Option<NativePlanStats> {
        self.last_native
            .as_ref()
            .and_then(|k| self.native_plans.get(k))
            .map(|p| lock(p).plan.stats())
    }

    /// The GPU context (adapter report, tuning report); `None` on the CPU backends.
    pub fn gpu_context(&self) -> Option<&Arc<GpuContext>> {
        match &self.runtime {
            Runtime::Gpu(c) => Some(c),
            _ => None,
        }
    }

    /// Counters of the plan used by the last GPU inference.
    pub fn last_stats(&self) -> Option<&PlanStats> {
        self.last_gpu
            .as_ref()
            .and_then(|k| self.plans.get(k))
            .map(|p| p.plan.stats())
    }

    /// Number of GPU plans built so far (one per frame size and options).
    pub fn plan_count(&self) -> usize {
        self.plans.len() + self.native_plans.len()
    }

    /// What the engine holds on the GPU: plans, compiled pipelines, bind groups and plan
    /// memory. After the first inference of each frame size and option set these stay
    /// constant however long the engine serves (the soak test checks it).
    pub fn resources(&self) -> Resources {
        Resources {
            plans: self.plan_count(),
            pipelines: self.gpu_context().map_or(0, |c| c.pipeline_count()),
            bind_groups: self
                .plans
                .values()
                .map(|p| p.plan.stats().bind_groups)
                .sum(),
            plan_memory_bytes: self
                .plans
                .values()
                .map(|p| p.plan.stats().memory_bytes())
                .sum::<u64>()
                + self
                    .native_plans
                    .values()
                    .map(|p| lock(p).plan.stats().memory_bytes())
                    .sum::<u64>(),
        }
    }

    /// Destroys this engine's GPU device, as a driver reset would: the next `infer`
    /// returns `Error::DeviceLost`, and a new engine (which opens its own device) serves
    /// again. For fault-injection tests; does nothing on the CPU backend.
    pub fn force_device_loss(&self) {
        if let Some(c) = self.gpu_context() {
            c.force_device_loss();
        }
    }

    /// One inference: traversability, goal and K candidate heatmaps. Blocks until the
    /// result is read back (see [`Engine::submit`] for a call that does not).
    pub fn infer(
        &mut self,
        frame: &Frame<'_>,
        state: &RobotState<'_>,
        options: &InferOptions,
    ) -> Result<Prediction> {
        let mut p = Prediction::default();
        self.infer_into(frame, state, options, &mut p)?;
        Ok(p)
    }

    /// [`Engine::infer`] into the caller's prediction, reusing its vectors: after the
    /// first call with a plan, the result costs no allocation of the caller's.
    pub fn infer_into(
        &mut self,
        frame: &Frame<'_>,
        state: &RobotState<'_>,
        options: &InferOptions,
        out: &mut Prediction,
    ) -> Result<()> {
        // The native backend runs on the caller's thread here: no hand-off to the pool.
        let pending = self.submit_inner(frame, state, options, true)?;
        if !self.wait_in_flight(None)? {
            self.in_flight = None;
            return Err(Error::DeviceLost("the inference never completed".into()));
        }
        self.finish(&pending, out)
    }

    /// Starts an inference and returns at once (GPU: recorded plan submitted, readback
    /// requested; native: the plan runs on the engine's thread pool; reference: computed
    /// here). Collect it with [`Engine::try_collect`] (never blocks) or
    /// [`Engine::collect`] (waits up to a deadline). One inference is in flight per engine:
    /// submitting another before collecting is an error.
    ///
    /// ```
    /// # use embodied_diffusion::*;
    /// # use std::time::Duration;
    /// # fn main() -> Result<()> {
    /// let options = EngineOptions { backend: BackendChoice::Cpu, ..Default::default() };
    /// let mut engine = Engine::random(Preset::Tiny, 0, &options)?;
    /// let rgb = vec![90u8; 64 * 48 * 3];
    /// let state = RobotState { pose: [0.0, 0.0, 0.3, 0.0, 0.0, 0.0], embodiment: "ugv" };
    /// let o = InferOptions { candidates: 1, steps: 2, ..Default::default() };
    /// let mut prediction = Prediction::default();
    ///
    /// let pending = engine.submit(&Frame::rgb8(64, 48, &rgb), &state, &o)?;
    /// // ... the control loop goes on; later, without blocking:
    /// if !engine.try_collect(&pending, &mut prediction)? {
    ///     // Or wait, but never longer than the control period allows.
    ///     match engine.collect(&pending, Duration::from_secs(10), &mut prediction) {
    ///         Err(Error::Timeout { .. }) => { /* still in flight: keep the last plan */ }
    ///         other => other?,
    ///     }
    /// }
    /// assert_eq!(prediction.heatmaps.len(), 1);
    /// # Ok(())
    /// # }
    /// ```
    pub fn submit(
        &mut self,
        frame: &Frame<'_>,
        state: &RobotState<'_>,
        options: &InferOptions,
    ) -> Result<Pending> {
        self.submit_inner(frame, state, options, false)
    }

    /// Collects a submitted inference if it has completed: `Ok(true)` with `out` filled,
    /// `Ok(false)` while it runs. Never blocks.
    pub fn try_collect(&mut self, pending: &Pending, out: &mut Prediction) -> Result<bool> {
        self.poll_collect(pending, out, None)
    }

    /// Waits up to `within` for a submitted inference and fills `out`. When the deadline
    /// passes it returns [`Error::Timeout`] and the inference stays in flight: collect it
    /// again, or drop the engine if its device is wedged.
    pub fn collect(
        &mut self,
        pending: &Pending,
        within: Duration,
        out: &mut Prediction,
    ) -> Result<()> {
        self.check_pending(pending)?;
        if within.is_zero() {
            return Err(Error::InvalidValue {
                what: "collect deadline".into(),
                detail:
                    "zero; give a positive duration, or call try_collect to check without waiting"
                        .into(),
            });
        }
        if !self.wait_in_flight(Some(within))? {
            return Err(Error::Timeout {
                what: format!("inference {}", pending.id),
                waited_ms: within.as_secs_f64() * 1e3,
            });
        }
        self.finish(pending, out)
    }

    /// Whether a submitted inference has not been collected yet.
    pub fn in_flight(&self) -> bool {
        self.in_flight.is_some()
    }

    fn submit_inner(
        &mut self,
        frame: &Frame<'_>,
        state: &RobotState<'_>,
        options: &InferOptions,
        inline: bool,
    ) -> Result<Pending> {
        match &self.in_flight {
            Some(f) if f.abandoned => self.discard_in_flight()?,
            Some(f) => {
                return Err(Error::InvalidValue {
                    what: "submission".into(),
                    detail: format!(
                        "inference {} is still in flight on this engine; collect it \
                         (try_collect or collect) before submitting the next",
                        f.id
                    ),
                })
            }
            None => {}
        }
        let bytes = frame.checked_bytes()?;
        let norm_state = self
            .network
            .normalize_state(state.embodiment, &state.pose)?;
        let map = self.network.config.student.map_size;
        let goal_request = goal_request(options, map)?;
        let request = goal_request.to_floats();
        let key = Self::plan_key(frame, options);
        let inputs = HostInputs {
            frame,
            bytes,
            state: &norm_state,
            request: &request,
        };
        let started = Instant::now();
        let built = match &self.runtime {
            Runtime::Gpu(ctx) => {
                let ctx = ctx.clone();
                self.submit_gpu(&ctx, &key, inputs, options)?
            }
            Runtime::Native(pool) => {
                let pool = pool.clone();
                self.submit_native(&pool, &key, inputs, options, inline)?
            }
            Runtime::Reference => self.run_reference(&key, inputs, options)?,
        };
        self.submissions += 1;
        self.in_flight = Some(InFlight {
            id: self.submissions,
            key,
            started,
            built,
            start: goal_request.start,
            abandoned: false,
        });
        Ok(Pending {
            engine: self.id,
            id: self.submissions,
        })
    }

    fn check_pending(&self, pending: &Pending) -> Result<()> {
        let current = self.in_flight.as_ref().map(|f| f.id);
        if pending.engine != self.id || current != Some(pending.id) {
            return Err(Error::InvalidValue {
                what: "inference handle".into(),
                detail: if pending.engine != self.id {
                    "it belongs to another engine; collect it there".into()
                } else {
                    format!("inference {} was already collected", pending.id)
                },
            });
        }
        Ok(())
    }

    /// One non-blocking look at the inference in flight; fills `out` when it completed.
    pub(crate) fn poll_collect(
        &mut self,
        pending: &Pending,
        out: &mut Prediction,
        waker: Option<&Waker>,
    ) -> Result<bool> {
        self.check_pending(pending)?;
        let key = &self.in_flight.as_ref().expect("checked").key;
        let ready = match &self.runtime {
            Runtime::Gpu(_) => {
                let Some(gp) = self.plans.get(key) else {
                    return self.finish(pending, out).map(|_| true);
                };
                match gp.plan.poll_ready(waker) {
                    Ok(r) => r,
                    Err(e) => {
                        self.in_flight = None;
                        return Err(e);
                    }
                }
            }
            Runtime::Native(_) => self.completion.poll(waker),
            Runtime::Reference => true,
        };
        if ready {
            self.finish(pending, out)?;
        }
        Ok(ready)
    }

    /// Blocks until the inference in flight completes or `timeout` passes.
    fn wait_in_flight(&mut self, timeout: Option<Duration>) -> Result<bool> {
        let Some(f) = &self.in_flight else {
            return Ok(true);
        };
        match &self.runtime {
            Runtime::Gpu(_) => match self.plans.get(&f.key) {
                Some(gp) => gp.plan.wait(timeout).inspect_err(|_| self.in_flight = None),
                None => Ok(true),
            },
            Runtime::Native(_) => Ok(self.completion.wait(timeout)),
            Runtime::Reference => Ok(true),
        }
    }

    /// Marks the inference in flight as given up by its caller (a dropped future).
    pub(crate) fn abandon_in_flight(&mut self) {
        if let Some(f) = &mut self.in_flight {
            f.abandoned = true;
        }
    }

    /// Waits for an abandoned inference and drops its result.
    fn discard_in_flight(&mut self) -> Result<()> {
        let Some(f) = &self.in_flight else {
            return Ok(());
        };
        let pending = Pending {
            engine: self.id,
            id: f.id,
        };
        if !self.wait_in_flight(None)? {
            self.in_flight = None;
            return Ok(());
        }
        self.finish(&pending, &mut Prediction::default())
    }

    /// Reads the completed inference in flight into `out`; the engine is free afterwards,
    /// whatever the outcome.
    fn finish(&mut self, pending: &Pending, out: &mut Prediction) -> Result<()> {
        self.check_pending(pending)?;
        let f = self.in_flight.take().expect("checked");
        let cleared = || Error::InvalidValue {
            what: "inference in flight".into(),
            detail: "its plan was cleared before it was collected; submit it again".into(),
        };
        // The engine's readback vectors, lent to the backend for this call.
        let mut raw = std::mem::take(&mut self.outputs);
        let read = match &self.runtime {
            Runtime::Gpu(_) => match self.plans.get_mut(&f.key) {
                Some(gp) => {
                    self.last_gpu = Some(f.key.clone());
                    gp.plan.finish_into(&mut raw)
                }
                None => Err(cleared()),
            },
            Runtime::Native(_) => {
                match (self.completion.outcome(), self.native_plans.get(&f.key)) {
                    (Some(Err(panic)), _) => Err(Error::InvalidValue {
                        what: "native inference".into(),
                        detail: format!(
                            "a kernel panicked ({panic}); an engine bug, please report it"
                        ),
                    }),
                    (_, Some(plan)) => {
                        let cp = lock(plan);
                        for (i, v) in raw.iter_mut().enumerate() {
                            v.clear();
                            v.extend_from_slice(cp.plan.output(i));
                        }
                        self.last_native = Some(f.key.clone());
                        Ok(())
                    }
                    (_, None) => Err(cleared()),
                }
            }
            // Computed at submission, into the readback vectors.
            Runtime::Reference => Ok(()),
        };
        let result = read.map(|()| {
            let inference_ms = f.started.elapsed().as_secs_f64() * 1e3 - f.built.plan_build_ms;
            let [t, goal, samples] = &raw;
            let map = self.network.config.student.map_size;
            out.map_size = map;
            out.traversability.clear();
            out.traversability.extend_from_slice(t);
            let k = samples.len() / (map * map);
            out.heatmaps.truncate(k);
            out.heatmaps.resize_with(k, Vec::new);
            for (h, c) in out.heatmaps.iter_mut().zip(samples.chunks(map * map)) {
                h.clear();
                h.extend(c.iter().map(|v| ((v + 1.0) / 2.0).clamp(0.0, 1.0)));
            }
            out.start = f.start;
            out.goal = [goal[0], goal[1]];
            out.goal_from_caller = (0.5..1.5).contains(&goal[3]);
            out.timings = Timings {
                inference_ms,
                ..f.built
            };
            if out.backend != self.backend_label {
                out.backend.clear();
                out.backend.push_str(&self.backend_label);
            }
        });
        self.outputs = raw;
        result
    }

    /// The CPU reference computes the whole inference here, into the readback vectors.
    fn run_reference(
        &mut self,
        key: &PlanKey,
        HostInputs {
            frame,
            bytes,
            state,
            request,
        }: HostInputs<'_>,
        o: &InferOptions,
    ) -> Result<Timings> {
        let mut build_ms = 0.0;
        if !self.cpu_steps.contains(key) {
            let t0 = Instant::now();
            let steps = StepPlan::new(&self.network, o)?;
            build_ms = t0.elapsed().as_secs_f64() * 1e3;
            self.cpu_steps.insert(key.clone(), steps);
        }
        let plan: &StepPlan = self.cpu_steps.get_mut(key).expect("plan just built");
        let net = &self.network;
        let (h, w) = net.config.input_size;
        let p = preprocess_params(&frame.layout, h, w, IMAGENET_MEAN, IMAGENET_STD)?;
        let mut pixels = vec![0.0; 3 * h * w];
        cpu_preprocess(&p, bytes, &mut pixels);
        let mut cpu = CpuBackend;
        let pixels = CpuTensor::new(pixels, &[1, 3, h, w])?;
        let state = CpuTensor::new(state.to_vec(), &[1, 6])?;
        let request = CpuTensor::new(request.to_vec(), &[GOAL_REQUEST_FLOATS])?;
        let seed = CpuTensor::new(seed_tensor_data(o.seed).to_vec(), &[1])?;
        let out = run_inference(
            &mut cpu,
            net,
            plan,
            o.candidates,
            InferenceInputs {
                pixels: &pixels,
                state: &state,
                request: &request,
                seed: &seed,
            },
        )?;
        for (v, t) in self
            .outputs
            .iter_mut()
            .zip([&out.traversability, &out.goal, &out.samples])
        {
            v.clear();
            v.extend_from_slice(&t.data);
        }
        Ok(Timings {
            plan_build_ms: build_ms,
            ..Default::default()
        })
    }

    fn plan_key(frame: &Frame<'_>, options: &InferOptions) -> PlanKey {
        PlanKey {
            frame: frame.layout,
            candidates: options.candidates,
            steps: options.steps,
            sampler: options.sampler.into(),
        }
    }

    /// The native backend only: one inference as `infer` runs it, timed op by op (time per
    /// op family, for benchmark reports; slower than `infer` by the timing).
    pub fn profile_native(
        &mut self,
        frame: &Frame<'_>,
        state: &RobotState<'_>,
        options: &InferOptions,
    ) -> Result<Vec<OpTime>> {
        if !matches!(self.runtime, Runtime::Native(_)) {
            return Err(Error::InvalidValue {
                what: "profile_native".into(),
                detail: format!(
                    "the engine runs on {}; profiling needs the native CPU backend",
                    self.backend_name()
                ),
            });
        }
        self.infer(frame, state, options)?;
        let plan = self
            .native_plans
            .get_mut(&Self::plan_key(frame, options))
            .expect("infer built the plan");
        Ok(lock(plan).plan.profile())
    }

    /// Builds the plan if needed, writes the inputs and runs it: here (`inline`) or on
    /// the pool, signalling `self.completion` at the end.
    fn submit_native(
        &mut self,
        pool: &Arc<rayon::ThreadPool>,
        key: &PlanKey,
        HostInputs {
            frame,
            bytes,
            state,
            request,
        }: HostInputs<'_>,
        o: &InferOptions,
        inline: bool,
    ) -> Result<Timings> {
        let mut built = Timings::default();
        if !self.native_plans.contains(key) {
            let t0 = Instant::now();
            let plan = self.build_native_plan(pool, frame, o)?;
            built.plan_build_ms = t0.elapsed().as_secs_f64() * 1e3;
            built.plan_record_ms = plan.record_ms;
            self.native_plans
                .insert(key.clone(), Arc::new(Mutex::new(plan)));
        }
        // `get_mut` marks the plan as recently used.
        let shared = self
            .native_plans
            .get_mut(key)
            .expect("plan just built")
            .clone();
        {
            let mut cp = lock(&shared);
            let cp = &mut *cp;
            cpu_preprocess(&cp.preprocess, bytes, cp.plan.input_mut(&cp.pixels)?);
            cp.plan.write(&cp.state, state)?;
            cp.plan.write(&cp.request, request)?;
            cp.plan.write(&cp.seed, &seed_tensor_data(o.seed))?;
            if inline {
                cp.plan.run();
            }
        }
        self.completion.start();
        if inline {
            self.completion.finish(Ok(()));
        } else {
            let completion = self.completion.clone();
            pool.spawn(move || {
                let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    lock(&shared).plan.run();
                }));
                completion.finish(run.map_err(|p| panic_message(p.as_ref())));
            });
        }
        Ok(built)
    }

    fn build_native_plan(
        &self,
        pool: &Arc<rayon::ThreadPool>,
        frame: &Frame<'_>,
        o: &InferOptions,
    ) -> Result<BuiltNativePlan> {
        let net = &self.network;
        let (h, w) = net.config.input_size;
        let preprocess = preprocess_params(&frame.layout, h, w, IMAGENET_MEAN, IMAGENET_STD)?;
        let steps = StepPlan::new(net, o)?;
        let recording = Instant::now();
        let mut g = NativeGraph::new(pool);
        let pixels = g.input("pixels", &[1, 3, h, w]);
        let state = g.input("state", &[1, 6]);
        let request = g.input("goal request", &[GOAL_REQUEST_FLOATS]);
        let seed = g.input("seed", &[1]);
        let out = run_inference(
            &mut g,
            net,
            &steps,
            o.candidates,
            InferenceInputs {
                pixels: &pixels,
                state: &state,
                request: &request,
                seed: &seed,
            },
        )?;
        g.output(&out.traversability)?;
        g.output(&out.goal)?;
        g.output(&out.samples)?;
        let record_ms = recording.elapsed().as_secs_f64() * 1e3;
        Ok(BuiltNativePlan {
            plan: g.build()?,
            pixels,
            state,
            request,
            seed,
            preprocess,
            record_ms,
        })
    }

    /// Builds the plan if needed, writes the inputs and submits it; returns the plan-build
    /// part of the timings (zero when the plan was cached).
    fn submit_gpu(
        &mut self,
        ctx: &Arc<GpuContext>,
        key: &PlanKey,
        HostInputs {
            frame,
            bytes,
            state,
            request,
        }: HostInputs<'_>,
        o: &InferOptions,
    ) -> Result<Timings> {
        let mut built = Timings::default();
        if !self.plans.contains(key) {
            let t0 = Instant::now();
            let tuned_before = ctx.tuning_seconds();
            let plan = self.build_plan(ctx, frame, o)?;
            built.plan_build_ms = t0.elapsed().as_secs_f64() * 1e3;
            built.plan_record_ms = plan.record_ms;
            built.plan_tuning_ms = (ctx.tuning_seconds() - tuned_before) * 1e3;
            self.plans.insert(key.clone(), plan);
        }
        let gp = self.plans.get_mut(key).expect("plan just built");
        pack_frame_into(bytes, &mut gp.frame_words);
        gp.plan.write_words(gp.frame, &gp.frame_words)?;
        gp.plan.write(gp.state, state)?;
        gp.plan.write(gp.request, request)?;
        gp.plan.write_words(gp.seed, &[o.seed])?;
        gp.plan.submit()?;
        Ok(built)
    }

    fn build_plan(
        &self,
        ctx: &Arc<GpuContext>,
        frame: &Frame<'_>,
        o: &InferOptions,
    ) -> Result<BuiltGpuPlan> {
        let net = &self.network;
        let (h, w) = net.config.input_size;
        let steps = StepPlan::new(net, o)?;
        let recording = Instant::now();
        let mut g = Graph::new(ctx);
        let frame_t = g.input_words("frame", frame_words(frame.layout.min_bytes()));
        let state = g.input("state", &[1, 6]);
        let request = g.input("goal request", &[GOAL_REQUEST_FLOATS]);
        let seed = g.input_words("seed", 1);
        let pixels = preprocess_frame(
            &mut g,
            &frame_t,
            &frame.layout,
            (h, w),
            IMAGENET_MEAN,
            IMAGENET_STD,
        )?;
        let out = run_inference(
            &mut g,
            net,
            &steps,
            o.candidates,
            InferenceInputs {
                pixels: &pixels,
                state: &state,
                request: &request,
                seed: &seed,
            },
        )?;
        g.output(out.traversability)?;
        g.output(out.goal)?;
        g.output(out.samples)?;
        let record_ms = recording.elapsed().as_secs_f64() * 1e3;
        let plan = g.build()?;
        Ok(BuiltGpuPlan {
            plan,
            frame_words: Vec::new(),
            frame: frame_t,
            state,
            request,
            seed,
            record_ms,
        })
    }
}

impl Prediction {
    /// The waypoints each candidate heatmap draws (map cell coordinates).
    pub fn waypoints(
        &self,
        o: &crate::geometry::WaypointOptions,
    ) -> Result<Vec<crate::geometry::Waypoints>> {
        let (start, goal) = (glam::Vec2::from(self.start), glam::Vec2::from(self.goal));
        self.heatmaps
            .iter()
            .map(|h| crate::geometry::heatmap_waypoints(h, self.map_size, start, goal, o))
            .collect()
    }

    /// Lifts the candidates to 3D through a depth image of the same frame and selects one.
    /// `camera_to_base` maps the camera's optical frame into the robot's base frame (see
    /// [`crate::geometry::camera_to_base_from_state`] when there is no calibration).
    ///
    /// ```
    /// # use embodied_diffusion::*;
    /// # use embodied_diffusion::geometry::camera_to_base_from_state;
    /// # fn main() -> Result<()> {
    /// # let options = EngineOptions { backend: BackendChoice::Cpu, ..Default::default() };
    /// # let mut engine = Engine::random(Preset::Tiny, 0, &options)?;
    /// # let rgb = vec![90u8; 64 * 48 * 3];
    /// let pose = [0.0, 0.0, 0.3, 0.0, 0.0, 0.0];
    /// # let state = RobotState { pose, embodiment: "ugv" };
    /// # let o = InferOptions { candidates: 2, steps: 2, ..Default::default() };
    /// let prediction = engine.infer(&Frame::rgb8(64, 48, &rgb), &state, &o)?;
    /// // The camera's aligned depth as it arrives: u16 millimetres, rows 136 bytes apart.
    /// let mm: Vec<u8> = (0..48).flat_map(|_| [0xB8, 0x0B].repeat(64).into_iter().chain([0; 8]))
    ///     .collect(); // 3000 mm everywhere
    /// let depth = DepthImage::from_bytes(
    ///     &DepthLayout { row_stride: 136, ..DepthLayout::packed(64, 48, DepthEncoding::MillimetresU16) },
    ///     &mm,
    /// )?;
    /// let k = Intrinsics { fx: 40.0, fy: 40.0, cx: 31.5, cy: 23.5, width: 64, height: 48 };
    /// let plan = prediction.plan(&depth, &k, &camera_to_base_from_state(&pose)?, &PlanOptions::ground(0.3))?;
    /// match plan.selected_candidate() {
    ///     Some(path) => println!("follow {} waypoints (metres, base frame)", path.waypoints_base.len()),
    ///     None => println!("no safe path: stop, turn and plan again"),
    /// }
    /// # Ok(())
    /// # }
    /// ```
    pub fn plan(
        &self,
        depth: &crate::geometry::DepthImage,
        intrinsics: &crate::geometry::Intrinsics,
        camera_to_base: &glam::Affine3A,
        o: &crate::geometry::PlanOptions,
    ) -> Result<crate::geometry::Plan> {
        self.plan_among(depth, intrinsics, camera_to_base, &[], o)
    }

    /// [`Prediction::plan`] that also keeps the body clear of `remembered` obstacle points
    /// (base frame): what earlier frames saw, registered by odometry
    /// ([`crate::geometry::plan_paths_among`]).
    pub fn plan_among(
        &self,
        depth: &crate::geometry::DepthImage,
        intrinsics: &crate::geometry::Intrinsics,
        camera_to_base: &glam::Affine3A,
        remembered: &[glam::Vec3],
        o: &crate::geometry::PlanOptions,
    ) -> Result<crate::geometry::Plan> {
        crate::geometry::plan_paths_among(
            &self.heatmaps,
            self.map_size,
            self.start.into(),
            self.goal.into(),
            depth,
            intrinsics,
            camera_to_base,
            remembered,
            o,
        )
    }
}
