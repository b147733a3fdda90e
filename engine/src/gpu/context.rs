//! The GPU context: adapter choice, device, queue, error capture and the pipeline cache.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::pipeline_key::PipelineKey;
use super::tuning::{Tuning, TuningTable};
use crate::error::{Error, Result};
use crate::shaders;

/// How to choose the GPU adapter.
#[derive(Debug, Clone, Default)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct GpuOptions {
    /// Pick the first adapter whose name contains this (case-insensitive), e.g. "llvmpipe".
    pub adapter_name: Option<String>,
    /// Backends to consider. `None`: the `WGPU_BACKEND` environment variable, else all.
    /// (Not serialised: set it in code, or with `WGPU_BACKEND`.)
    #[cfg_attr(feature = "serde", serde(skip))]
    pub backends: Option<wgpu::Backends>,
    /// How the GEMM kernels' tiling is chosen (see [`Tuning`]).
    pub tuning: Tuning,
    /// A table saved by `GpuContext::save_tuning` on this adapter, loaded at creation.
    pub tuning_table: Option<std::path::PathBuf>,
    /// Open the device with WebGPU's default limits (8 storage buffers per stage, 16 KiB of
    /// workgroup storage, 256 invocations, 128 MiB per binding), which every WebGPU device
    /// grants, instead of the adapter's own: to check that a network fits the smallest.
    pub default_limits: bool,
}

/// What was chosen, for logs and benchmark reports.
#[derive(Debug, Clone)]
pub struct AdapterReport {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
    /// What the engine uses (WebGPU core only), then the optional features the adapter
    /// offers that kernel variants could use (subgroups, f16, timestamp queries).
    pub features: String,
    pub max_storage_buffer_binding_size: u64,
    pub max_buffer_size: u64,
    pub max_compute_workgroup_storage_size: u32,
    pub max_compute_invocations_per_workgroup: u32,
    pub max_storage_buffers_per_shader_stage: u32,
}

impl std::fmt::Display for AdapterReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} ({}, {}, driver {}; max binding {} MiB, workgroup storage {} KiB, {} invocations, {} storage buffers; features {})",
            self.name,
            self.backend,
            self.device_type,
            self.driver,
            self.max_storage_buffer_binding_size >> 20,
            self.max_compute_workgroup_storage_size >> 10,
            self.max_compute_invocations_per_workgroup,
            self.max_storage_buffers_per_shader_stage,
            self.features
        )
    }
}

/// Names of adapters that emulate a GPU on the CPU, whatever device type they report.
const SOFTWARE_ADAPTERS: [&str; 4] = ["llvmpipe", "lavapipe", "swiftshader", "softpipe"];

/// Whether an adapter is a CPU emulation of a GPU (lavapipe, llvmpipe through GL, ...).
pub fn is_software_adapter(info: &wgpu::AdapterInfo) -> bool {
    let name = info.name.to_lowercase();
    info.device_type == wgpu::DeviceType::Cpu || SOFTWARE_ADAPTERS.iter().any(|s| name.contains(s))
}

/// What wgpu reports of every adapter on the options' backends (no device is opened).
/// Blocks, so native only.
#[cfg(not(target_arch = "wasm32"))]
pub fn adapter_infos(options: &GpuOptions) -> Vec<wgpu::AdapterInfo> {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    if let Some(b) = options.backends {
        desc.backends = b;
    }
    let backends = desc.backends;
    let instance = wgpu::Instance::new(desc);
    pollster::block_on(instance.enumerate_adapters(backends))
        .iter()
        .map(|a| a.get_info())
        .collect()
}

/// The name of the first hardware adapter on the options' backends (the options' adapter
/// name, when given, must match too); else, as the error, a list of what was found.
/// Enumerates without opening a device. Blocks, so native only.
#[cfg(not(target_arch = "wasm32"))]
pub fn hardware_adapter(options: &GpuOptions) -> std::result::Result<String, String> {
    let infos = adapter_infos(options);
    let wanted = options.adapter_name.as_ref().map(|n| n.to_lowercase());
    let hardware = infos
        .iter()
        .filter(|i| {
            wanted
                .as_ref()
                .is_none_or(|n| i.name.to_lowercase().contains(n))
        })
        .find(|i| !is_software_adapter(i));
    match hardware {
        Some(i) => Ok(i.name.clone()),
        None if infos.is_empty() => Err("no adapters at all".into()),
        None => Err(format!(
            "found only {}",
            infos
                .iter()
                .map(|i| format!("{} ({:?}, {:?})", i.name, i.backend, i.device_type))
                .collect::<Vec<_>>()
                .join(", ")
        )),
    }
}

/// Keeps the first fault the device reports outside a call's own result: an uncaptured
/// error, a lost device, or what an error scope caught in a browser.
fn keep_first_fault(sink: &Mutex<Option<Error>>, err: Error) {
    let mut slot = sink.lock().unwrap_or_else(|p| p.into_inner());
    slot.get_or_insert(err);
}

/// One wgpu device with the engine's caches. Cheap to share behind an `Arc`.
pub struct GpuContext {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub report: AdapterReport,
    modules: Mutex<HashMap<&'static str, wgpu::ShaderModule>>,
    pipelines: Mutex<HashMap<PipelineKey, wgpu::ComputePipeline>>,
    pub(crate) tuning: Tuning,
    pub(crate) device_type: wgpu::DeviceType,
    pub(crate) tuning_table: Mutex<TuningTable>,
    /// First uncaptured error or device loss, taken by `check`.
    fault: Arc<Mutex<Option<Error>>>,
    /// Wakers of async collects, woken by a thread that polls the device (native only:
    /// in a browser, WebGPU delivers mappings by itself). Started on first use.
    #[cfg(not(target_arch = "wasm32"))]
    poller: Mutex<Option<std::sync::mpsc::Sender<std::task::Waker>>>,
}

impl GpuContext {
    /// Opens the default high-performance adapter, or the one the options name. Blocks;
    /// in a browser (WebGPU) use [`GpuContext::new_async`].
    pub fn new(options: &GpuOptions) -> Result<Arc<Self>> {
        #[cfg(target_arch = "wasm32")]
        {
            let _ = options;
            Err(Error::Blocking {
                call: "GpuContext::new".into(),
                instead: "GpuContext::new_async (or Engine::new_async)".into(),
            })
        }
        #[cfg(not(target_arch = "wasm32"))]
        pollster::block_on(Self::new_async(options))
    }

    /// [`GpuContext::new`] without blocking: the one to use in a browser.
    pub async fn new_async(options: &GpuOptions) -> Result<Arc<Self>> {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        if let Some(b) = options.backends {
            desc.backends = b;
        }
        let backends = desc.backends;
        let instance = wgpu::Instance::new(desc);
        let requested = match &options.adapter_name {
            Some(n) => format!("name containing {n:?} on backends {backends:?}"),
            None => format!("a high-performance adapter on backends {backends:?}"),
        };
        let all = instance.enumerate_adapters(backends).await;
        let available: Vec<String> = all
            .iter()
            .map(|a| {
                let i = a.get_info();
                format!("{} ({:?})", i.name, i.backend)
            })
            .collect();
        let adapter = match &options.adapter_name {
            Some(needle) => {
                let needle = needle.to_lowercase();
                all.into_iter()
                    .find(|a| a.get_info().name.to_lowercase().contains(&needle))
            }
            None => instance
                .request_adapter(&wgpu::RequestAdapterOptions {
                    power_preference: wgpu::PowerPreference::HighPerformance,
                    force_fallback_adapter: false,
                    compatible_surface: None,
                    ..Default::default()
                })
                .await
                .ok(),
        };
        let adapter = adapter.ok_or(Error::NoAdapter {
            requested,
            available,
        })?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        // The engine asks for the adapter's own limits (large bindings for big activations)
        // unless told to keep to WebGPU's defaults.
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("embodied-diffusion"),
                required_features: wgpu::Features::empty(),
                required_limits: if options.default_limits {
                    wgpu::Limits::default()
                } else {
                    limits.clone()
                },
                experimental_features: wgpu::ExperimentalFeatures::disabled(),
                memory_hints: wgpu::MemoryHints::Performance,
                trace: wgpu::Trace::Off,
            })
            .await
            .map_err(|e| Error::DeviceRequest(e.to_string()))?;

        let fault: Arc<Mutex<Option<Error>>> = Arc::new(Mutex::new(None));
        let sink = fault.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            let err = match &e {
                wgpu::Error::OutOfMemory { .. } => Error::OutOfMemory(e.to_string()),
                _ => Error::Gpu(e.to_string()),
            };
            keep_first_fault(&sink, err);
        }));
        let sink = fault.clone();
        device.set_device_lost_callback(move |reason, msg| {
            keep_first_fault(&sink, Error::DeviceLost(format!("{reason:?}: {msg}")));
        });
        Self::assemble(&info, adapter.features(), device, queue, options, fault)
    }

    /// A context on a device the application already has (its renderer's, say), so that
    /// the engine and the app share one device and queue, and several engines share one
    /// context (pipelines, shader modules, tuning). `info` is the adapter's
    /// (`Adapter::get_info`): the tuning's defaults depend on the device type. The
    /// device's granted limits bound the kernels' tilings.
    ///
    /// `info` must describe the device's own adapter (checked: an error names both).
    ///
    /// The engine installs no uncaptured-error or device-lost handler on a device it did
    /// not create (wgpu keeps one of each, the app's): GPU faults reach the app's handlers,
    /// and [`GpuContext::check`] reports none.
    pub fn from_device(
        info: &wgpu::AdapterInfo,
        device: wgpu::Device,
        queue: wgpu::Queue,
        options: &GpuOptions,
    ) -> Result<Arc<Self>> {
        let own = device.adapter_info();
        if (&own.name, own.vendor, own.device, own.backend, own.device_type)
            != (&info.name, info.vendor, info.device, info.backend, info.device_type)
        {
            return Err(Error::InvalidValue {
                what: "GPU context".into(),
                detail: format!(
                    "the adapter info names {} ({:?}) but the device is on {} ({:?}): pass \
                     `adapter.get_info()` of the adapter that created this device",
                    info.name, info.backend, own.name, own.backend
                ),
            });
        }
        let features = device.features();
        Self::assemble(
            info,
            features,
            device,
            queue,
            options,
            Arc::new(Mutex::new(None)),
        )
    }

    fn assemble(
        info: &wgpu::AdapterInfo,
        offered: wgpu::Features,
        device: wgpu::Device,
        queue: wgpu::Queue,
        options: &GpuOptions,
        fault: Arc<Mutex<Option<Error>>>,
    ) -> Result<Arc<Self>> {
        let limits = device.limits();
        let report = AdapterReport {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver: format!("{} {}", info.driver, info.driver_info),
            features: {
                let optional: Vec<&str> = [
                    (wgpu::Features::SUBGROUP, "subgroup"),
                    (wgpu::Features::SHADER_F16, "shader-f16"),
                    (wgpu::Features::TIMESTAMP_QUERY, "timestamp-query"),
                ]
                .iter()
                .filter(|(f, _)| offered.contains(*f))
                .map(|(_, name)| *name)
                .collect();
                let optional = if optional.is_empty() {
                    "none".to_string()
                } else {
                    optional.join(", ")
                };
                format!("WebGPU core in use; adapter also offers: {optional}")
            },
            max_storage_buffer_binding_size: limits.max_storage_buffer_binding_size,
            max_buffer_size: limits.max_buffer_size,
            max_compute_workgroup_storage_size: limits.max_compute_workgroup_storage_size,
            max_compute_invocations_per_workgroup: limits.max_compute_invocations_per_workgroup,
            max_storage_buffers_per_shader_stage: limits.max_storage_buffers_per_shader_stage,
        };
        let ctx = GpuContext {
            device,
            queue,
            report,
            modules: Mutex::new(HashMap::new()),
            pipelines: Mutex::new(HashMap::new()),
            tuning: options.tuning,
            device_type: info.device_type,
            tuning_table: Mutex::new(TuningTable::new()),
            fault,
            #[cfg(not(target_arch = "wasm32"))]
            poller: Mutex::new(None),
        };
        if let Some(path) = &options.tuning_table {
            ctx.load_tuning(path)?;
        }
        Ok(Arc::new(ctx))
    }

    /// Returns the first GPU fault seen since the last check (device loss, OOM, validation).
    pub fn check(&self) -> Result<()> {
        let mut slot = self.fault.lock().unwrap_or_else(|p| p.into_inner());
        match slot.take() {
            // A lost device stays lost: keep reporting it.
            Some(e @ Error::DeviceLost(_)) => {
                *slot = Some(e.clone());
                Err(e)
            }
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// Destroys the device, as a driver reset or GPU removal would: every later use of
    /// this context returns `Error::DeviceLost`. For fault-injection tests and drills.
    pub fn force_device_loss(&self) {
        self.device.destroy();
        let _ = self.device.poll(wgpu::PollType::Poll);
    }

    /// Number of distinct compiled pipelines (a soak test watches it stay flat).
    pub fn pipeline_count(&self) -> usize {
        self.pipelines
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .len()
    }

    /// The compute pipeline for a shader family entry point with the given override constants.
    pub(crate) fn pipeline(&self, key: &PipelineKey) -> Result<wgpu::ComputePipeline> {
        if let Some(p) = self
            .pipelines
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(key)
        {
            return Ok(p.clone());
        }
        let module = {
            let mut modules = self.modules.lock().unwrap_or_else(|p| p.into_inner());
            match modules.get(key.family) {
                Some(m) => m.clone(),
                None => {
                    let source = shaders::source(key.family).ok_or_else(|| {
                        Error::Gpu(format!("unknown shader family {}", key.family))
                    })?;
                    let m = self
                        .device
                        .create_shader_module(wgpu::ShaderModuleDescriptor {
                            label: Some(key.family),
                            source: wgpu::ShaderSource::Wgsl(source.into()),
                        });
                    modules.insert(key.family, m.clone());
                    m
                }
            }
        };
        let constants: Vec<(&str, f64)> = key
            .constants
            .iter()
            .map(|(n, bits)| (*n, f64::from_bits(*bits)))
            .collect();
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let pipeline = self
            .device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(key.entry),
                layout: None,
                module: &module,
                entry_point: Some(key.entry),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: &constants,
                    zero_initialize_workgroup_memory: false,
                },
                cache: None,
            });
        let (family, entry) = (key.family, key.entry);
        self.end_scope(scope, move |e| {
            Error::Gpu(format!("pipeline {family}::{entry}: {e}"))
        })?;
        self.pipelines
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(key.clone(), pipeline.clone());
        Ok(pipeline)
    }

    /// Creates a buffer, turning an allocation failure into `Error::OutOfMemory`.
    pub(crate) fn create_buffer(
        &self,
        label: &str,
        size: u64,
        usage: wgpu::BufferUsages,
    ) -> Result<wgpu::Buffer> {
        if size > self.report.max_buffer_size {
            return Err(Error::OutOfMemory(format!(
                "buffer `{label}` needs {size} bytes, the adapter allows at most {}",
                self.report.max_buffer_size
            )));
        }
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let buffer = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: size.max(16).next_multiple_of(4),
            usage,
            mapped_at_creation: false,
        });
        let label = label.to_string();
        self.end_scope(scope, move |e| {
            Error::OutOfMemory(format!("buffer `{label}` of {size} bytes: {e}"))
        })?;
        Ok(buffer)
    }

    /// Has the device polled until the latest submission completes (or 50 ms pass), then
    /// wakes `waker`: the mapping callbacks of an async collect fire from that poll. One
    /// thread per context, started on first use and ended with the context.
    #[cfg(not(target_arch = "wasm32"))]
    pub(crate) fn wake_after_progress(&self, waker: &std::task::Waker) {
        let mut slot = self.poller.lock().unwrap_or_else(|p| p.into_inner());
        if slot.is_none() {
            let (tx, rx) = std::sync::mpsc::channel::<std::task::Waker>();
            let device = self.device.clone();
            let started = std::thread::Builder::new()
                .name("embodied-diffusion device poll".into())
                .spawn(move || {
                    while let Ok(w) = rx.recv() {
                        let _ = device.poll(wgpu::PollType::Wait {
                            submission_index: None,
                            timeout: Some(std::time::Duration::from_millis(50)),
                        });
                        w.wake();
                    }
                });
            if started.is_ok() {
                *slot = Some(tx);
            }
        }
        match slot.as_ref() {
            Some(tx) if tx.send(waker.clone()).is_ok() => {}
            // No thread (it could not start): poll again soon.
            _ => waker.wake_by_ref(),
        }
    }

    /// Ends an error scope; what it caught becomes `error(caught)`. Native wgpu answers at
    /// once, and the error is returned. In a browser the answer comes later on the event
    /// loop, so the error becomes the context's fault instead, which the next
    /// [`GpuContext::check`] reports (at the latest when the inference is read).
    pub(crate) fn end_scope(
        &self,
        scope: wgpu::ErrorScopeGuard,
        error: impl FnOnce(wgpu::Error) -> Error + 'static,
    ) -> Result<()> {
        #[cfg(not(target_arch = "wasm32"))]
        {
            pollster::block_on(scope.pop()).map_or(Ok(()), |e| Err(error(e)))
        }
        #[cfg(target_arch = "wasm32")]
        {
            let (sink, answer) = (self.fault.clone(), scope.pop());
            wasm_bindgen_futures::spawn_local(async move {
                if let Some(e) = answer.await {
                    keep_first_fault(&sink, error(e));
                }
            });
            Ok(())
        }
    }

    /// Blocks until the queue is idle, reporting device loss.
    pub(crate) fn wait_idle(&self) -> Result<()> {
        #[cfg(target_arch = "wasm32")]
        {
            Err(Error::Blocking {
                call: "waiting for the GPU queue".into(),
                instead: "the async inference (Engine::infer_async)".into(),
            })
        }
        #[cfg(not(target_arch = "wasm32"))]
        {
            self.device
                .poll(wgpu::PollType::wait_indefinitely())
                .map_err(|e| Error::DeviceLost(e.to_string()))?;
            self.check()
        }
    }
}
