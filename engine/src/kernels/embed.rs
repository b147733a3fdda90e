use super::dispatch;
use crate::error::Result;
use crate::gpu::graph::{flat_groups, Bind};
use crate::gpu::{Graph, TensorId};
use crate::ops::{vit_patch_map_params, vit_tokens_params};

const WG: u32 = 256;

/// `shaders/embed.wgsl::vit_tokens`: [cls; patches^T] + position embeddings.
pub fn vit_tokens(
    g: &mut Graph,
    patches: &TensorId,
    cls: &TensorId,
    pos: &TensorId,
) -> Result<TensorId> {
    let (p, out_shape) =
        vit_tokens_params(g.shape_of(*patches), g.shape_of(*cls), g.shape_of(*pos))?;
    let out = g.activation("vit_tokens", &out_shape);
    dispatch(
        g,
        "embed",
        "vit_tokens",
        &[("WG", WG as f64)],
        &p,
        &[
            (1, Bind::Tensor(*patches)),
            (2, Bind::Tensor(*cls)),
            (3, Bind::Tensor(*pos)),
            (4, Bind::Tensor(out)),
        ],
        flat_groups(out_shape.iter().product(), WG),
    );
    Ok(out)
}

/// `shaders/embed.wgsl::vit_patch_map`: tokens [B, 1 + N, D] -> feature map [B, D, gh, gw].
pub fn vit_patch_map(g: &mut Graph, tokens: &TensorId, gh: usize, gw: usize) -> Result<TensorId> {
    let (p, out_shape) = vit_patch_map_params(g.shape_of(*tokens), gh, gw)?;
    let out = g.activation("vit_patch_map", &out_shape);
    dispatch(
        g,
        "embed",
        "vit_patch_map",
        &[("WG", WG as f64)],
        &p,
        &[(1, Bind::Tensor(*tokens)), (5, Bind::Tensor(out))],
        flat_groups(out_shape.iter().product(), WG),
    );
    Ok(out)
}
