use super::dispatch;
use crate::error::Result;
use crate::gpu::graph::{flat_groups, Bind};
use crate::gpu::{Graph, TensorId};
use crate::ops::vit_tokens_params;

const WG: u32 = 256;

/// `shaders/embed.wgsl::vit_tokens`: [cls; patches^T] + position embeddings.
pub fn vit_tokens(g: &mut Graph, patches: &TensorId, cls: &TensorId, pos: &TensorId) -> Result<TensorId> {
    let (p, out_shape) = vit_tokens_params(g.shape_of(*patches), g.shape_of(*cls), g.shape_of(*pos))?;
    let out = g.activation("vit_tokens", &out_shape);
    dispatch(
        g, "embed", "vit_tokens", &[("WG", WG as f64)], &p,
        &[(1, Bind::Tensor(*patches)), (2, Bind::Tensor(*cls)), (3, Bind::Tensor(*pos)), (4, Bind::Tensor(out))],
        flat_groups(out_shape.iter().product(), WG),
    );
    Ok(out)
}
