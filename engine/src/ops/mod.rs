//! The op set shared by the GPU graph and the CPU backends: descriptors ([`desc`]), the
//! shape rules (checked once, here, for every backend: [`shapes`]), which produce the
//! uniform blocks of [`crate::uniforms`], the packing of run inputs ([`packing`]) and the
//! [`Backend`] trait ([`backend`]). A network written against [`Backend`] runs unchanged on
//! each.

pub mod backend;
pub mod desc;
pub mod packing;
pub mod shapes;

pub use crate::error::check_len;
pub use crate::uniforms::{
    coefficient_table, AttentionParams, Conv2dParams, ElementwiseParams, EmbedParams, GoalParams,
    MatmulParams, NormParams, PeakParams, ReduceParams, ResampleParams, SamplerParams,
    StepCoefficients, STEP_COEFFICIENT_FLOATS,
};
pub use backend::Backend;
pub use desc::*;
pub use packing::*;
pub use shapes::*;
