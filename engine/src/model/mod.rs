//! The networks, written once against [`crate::ops::Backend`] so that the GPU graph and the
//! CPU reference run the same code.

pub mod config;
pub mod dinov2;
pub mod network;
pub mod student;
pub mod unet;

use crate::error::Result;
use crate::ops::Backend;
use crate::weights::HostTensor;

/// Uploads a host tensor as a backend constant.
pub(crate) fn constant<B: Backend>(be: &mut B, label: &str, t: &HostTensor) -> Result<B::Tensor> {
    be.constant(label, &t.data, &t.shape)
}

/// Concatenates row-major matrices along dim 0 (fused projections: [q; k; v]).
pub(crate) fn concat_rows(parts: &[&HostTensor]) -> HostTensor {
    let cols: usize = parts[0].shape[1..].iter().product();
    let rows: usize = parts.iter().map(|p| p.shape[0]).sum();
    let mut shape = parts[0].shape.clone();
    shape[0] = rows;
    let data = parts
        .iter()
        .flat_map(|p| p.data.iter().copied())
        .collect::<Vec<_>>();
    debug_assert_eq!(data.len(), rows * cols);
    HostTensor { shape, data }
}
