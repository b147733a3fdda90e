use super::{bind, dispatch, flag};
use crate::error::Result;
use crate::gpu::graph::Bind;
use crate::gpu::{Graph, TensorId};
use crate::ops::{group_norm_params, layer_norm_params};

pub(crate) const WG: u32 = 256;

/// `shaders/norm.wgsl::layer_norm`: one workgroup per row.
pub fn layer_norm(
    g: &mut Graph,
    x: &TensorId,
    w: &TensorId,
    b: &TensorId,
    eps: f32,
) -> Result<TensorId> {
    let p = layer_norm_params(g.shape_of(*x), g.shape_of(*w), g.shape_of(*b), eps)?;
    let shape = g.shape_of(*x).to_vec();
    let out = g.activation("layer_norm", &shape);
    let rows = p.batch.max(1);
    dispatch(
        g,
        "norm",
        "layer_norm",
        &[("WG", WG as f64)],
        &p,
        &[
            (1, Bind::Tensor(*x)),
            (2, Bind::Tensor(*w)),
            (3, Bind::Tensor(*b)),
            (5, Bind::Tensor(out)),
        ],
        [rows.min(65535), rows.div_ceil(65535), 1],
    );
    Ok(out)
}

/// `shaders/norm.wgsl::group_norm`: one workgroup per (sample, group), fused FiLM and SiLU.
#[allow(clippy::too_many_arguments)]
pub fn group_norm(
    g: &mut Graph,
    x: &TensorId,
    w: &TensorId,
    b: &TensorId,
    groups: usize,
    eps: f32,
    film: Option<&TensorId>,
    silu: bool,
) -> Result<TensorId> {
    let film_shape = film.map(|f| g.shape_of(*f).to_vec());
    let p = group_norm_params(
        g.shape_of(*x),
        g.shape_of(*w),
        g.shape_of(*b),
        groups,
        eps,
        film_shape.as_deref(),
    )?;
    let shape = g.shape_of(*x).to_vec();
    let out = g.activation("group_norm", &shape);
    dispatch(
        g,
        "norm",
        "group_norm",
        &[
            ("WG", WG as f64),
            ("HAS_FILM", flag(film.is_some())),
            ("FUSE_SILU", flag(silu)),
        ],
        &p,
        &[
            (1, Bind::Tensor(*x)),
            (2, Bind::Tensor(*w)),
            (3, Bind::Tensor(*b)),
            (4, bind(film)),
            (5, Bind::Tensor(out)),
        ],
        [p.groups, p.batch, 1],
    );
    Ok(out)
}
