use super::dispatch;
use crate::error::Result;
use crate::gpu::graph::Bind;
use crate::gpu::{Graph, TensorId};
use crate::ops::softmax_centroid_params;

pub(crate) const WG: u32 = 256;

/// `shaders/reduce.wgsl::softmax_centroid`: per-map softmax and weighted centroid (x, y).
pub fn softmax_centroid(
    g: &mut Graph,
    x: &TensorId,
    temperature: f32,
) -> Result<(TensorId, TensorId)> {
    let p = softmax_centroid_params(g.shape_of(*x), temperature)?;
    let shape = g.shape_of(*x).to_vec();
    let probs = g.activation("softmax", &shape);
    let centroid = g.activation("centroid", &[p.maps as usize, 2]);
    dispatch(
        g,
        "reduce",
        "softmax_centroid",
        &[("WG", WG as f64)],
        &p,
        &[
            (1, Bind::Tensor(*x)),
            (2, Bind::Tensor(probs)),
            (3, Bind::Tensor(centroid)),
        ],
        [p.maps, 1, 1],
    );
    Ok((probs, centroid))
}
