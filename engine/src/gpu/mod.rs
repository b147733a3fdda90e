//! GPU plumbing: device context, recording graph and execution plan, activation arena.
pub mod arena;
pub mod context;
pub mod graph;
pub(crate) mod pipeline_key;
mod tuner;
pub mod tuning;

pub use context::{AdapterReport, GpuContext, GpuOptions};
pub use graph::{DType, GpuPlan, Graph, PlanStats, TensorId};
pub use tuning::{GemmTiling, Tuning, TuningChoice};
