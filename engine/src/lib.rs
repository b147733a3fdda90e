//! EmbodiedDiffusion: an inference engine (wgpu + hand-written WGSL, and a native CPU
//! backend) for traversability-guided visual diffusion navigation.
//!
//! From one RGB frame and the robot's camera pose, an [`Engine`] predicts a traversability
//! map, picks a goal and denoises K candidate trajectory heatmaps; a [`Prediction`] lifts
//! them through a depth image into 3D paths and selects one ([`Prediction::plan`]).
//!
//! ```
//! use embodied_diffusion::{
//!     BackendChoice, Engine, EngineOptions, Frame, InferOptions, RobotState,
//! };
//!
//! # fn main() -> embodied_diffusion::Result<()> {
//! let weights = concat!(env!("CARGO_MANIFEST_DIR"), "/../weights/default.safetensors");
//! let options = EngineOptions {
//!     backend: BackendChoice::Cpu, // `Auto` (the default): a hardware GPU, else the CPU
//!     ..Default::default()
//! };
//! let mut engine = Engine::load(weights, &options)?;
//! let rgb = vec![128u8; 160 * 120 * 3]; // a camera frame, tightly packed RGB8
//! let state = RobotState {
//!     pose: [0.0, 0.0, 0.3, 0.0, 0.0, 0.0], // x, y, z, roll, pitch, yaw
//!     embodiment: "ugv",
//! };
//! let o = InferOptions {
//!     candidates: 2,
//!     steps: 4,
//!     ..Default::default() // the method's settings: K = 4, 20 DDIM steps
//! };
//! let prediction = engine.infer(&Frame::rgb8(160, 120, &rgb), &state, &o)?;
//! assert_eq!(prediction.heatmaps.len(), 2);
//! assert_eq!(prediction.traversability.len(), 64 * 64);
//! # Ok(())
//! # }
//! ```
//!
//! - Frames in the camera's own layout: [`Frame`] ([`PixelFormat`] RGB8, BGR8, RGBA8,
//!   BGRA8 with a row stride); depth as it arrives: [`DepthImage::from_bytes`].
//! - Blocking ([`Engine::infer`], [`Engine::infer_into`]), non-blocking
//!   ([`Engine::submit`], [`Engine::try_collect`], [`Engine::collect`] with a deadline) and
//!   async ([`Engine::infer_async`]) inference.
//! - An application's own wgpu device: [`GpuContext::from_device`], [`Engine::on_runtime`].
//! - Paths: [`geometry`]; navigating to a goal frame after frame, with obstacle memory,
//!   the loop rules and a velocity command: [`Navigator`] (what `eval` measures and the
//!   ROS 2 node runs).
//!
//! The engine's internals (kernels and their CPU mirrors, the op set, the model modules)
//! are public only with the `internals` feature, which the workspace's own tools
//! (conformance tests, training, evaluation, benchmarks) enable. It is not a stable API.

// The facade is documented (CI: clippy -D warnings); the internal modules are not held to
// it (`internal_modules!` allows them), nor are the types re-exported from them yet.
#![warn(missing_docs)]

mod engine;
mod error;
mod frame;
pub mod geometry;
mod infer_async;
pub mod navigator;
mod submission;

/// Declares modules that are public with the `internals` feature and private otherwise.
macro_rules! internal_modules {
    ($($name:ident),* $(,)?) => {$(
        #[cfg(feature = "internals")]
        #[doc(hidden)]
        #[allow(missing_docs)]
        pub mod $name;
        #[cfg(not(feature = "internals"))]
        #[allow(dead_code, unused_imports, missing_docs)]
        mod $name;
    )*};
}

internal_modules!(
    cost, cpu, gpu, kernels, model, native, ops, pipeline, plan_cache, rng, sampler, shaders,
    uniforms, weights,
);

/// The glam version the geometry API speaks (`Vec2`, `Vec3`, `Affine3A`).
pub use glam;

pub use engine::{
    BackendChoice, Engine, EngineOptions, Prediction, Resources, RobotState, Runtime, Timings,
    IMAGENET_MEAN, IMAGENET_STD,
};
pub use error::{Error, Result};
pub use frame::{Frame, FrameLayout, PixelFormat};
pub use geometry::{DepthEncoding, DepthImage, DepthLayout, Intrinsics, Plan, PlanOptions};
pub use gpu::{AdapterReport, GemmTiling, GpuContext, GpuOptions, PlanStats, Tuning, TuningChoice};
pub use model::network::{Network, NetworkConfig, Preset, StateNormalization};
pub use native::{NativeOptions, NativePlanStats, OpTime};
pub use navigator::{Action, Navigator, NavigatorOptions, Pose, Step, Velocity, View};
pub use pipeline::{Conditioning, InferOptions};
pub use sampler::{PredictionType, SamplerKind};
pub use submission::Pending;

/// The model's configuration types, as read from a weights file's metadata
/// ([`NetworkConfig`]).
pub mod config {
    pub use crate::model::dinov2::Dinov2Config;
    pub use crate::model::student::StudentConfig;
    pub use crate::model::unet::{DownBlockType, UNetConfig, UpBlockType};
    pub use crate::sampler::{SchedulerConfig, TimestepSpacing};
}
