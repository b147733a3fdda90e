//! EmbodiedDiffusion: a GPU inference engine (wgpu + hand-written WGSL) for
//! traversability-guided visual diffusion navigation.
//!
//! - [`ops`]: the op set, its parameter blocks and shape rules, and the [`ops::Backend`]
//!   trait that networks are written against;
//! - [`gpu`]: device context, the recording [`gpu::Graph`] and the executable [`gpu::GpuPlan`];
//! - [`kernels`]: GPU wrappers, one per WGSL kernel, that record dispatches;
//! - [`cpu`]: CPU mirrors of the kernels, loop for loop, and the CPU reference backend;
//! - [`native`]: the fast CPU backend (SIMD GEMM, threads), recorded into a plan like the GPU's;
//! - [`geometry`]: heatmaps -> waypoints -> 3D paths through depth, and candidate selection.

pub mod cost;
pub mod cpu;
pub mod engine;
pub mod error;
pub mod frame;
pub mod geometry;
pub mod gpu;
pub mod kernels;
pub mod model;
pub mod native;
pub mod ops;
pub mod pipeline;
pub mod plan_cache;
pub mod rng;
pub mod sampler;
pub mod shaders;
pub mod submission;
pub mod uniforms;
pub mod weights;

pub use engine::{
    BackendChoice, Engine, EngineOptions, Prediction, Resources, RobotState, Runtime,
};
pub use error::{Error, Result};
pub use frame::{Frame, FrameLayout, PixelFormat};
pub use geometry::{DepthEncoding, DepthImage, DepthLayout, Intrinsics, Plan, PlanOptions};
pub use pipeline::{Conditioning, InferOptions};
pub use submission::Pending;
