use super::dispatch;
use crate::error::Result;
use crate::gpu::graph::Bind;
use crate::gpu::{Graph, TensorId};
use crate::ops::{attention_params, AttentionDesc, SeqView};

pub(crate) const WG: u32 = 64;

/// `shaders/attention.wgsl::attention`: fused multi-head attention with online softmax.
pub fn attention(
    g: &mut Graph,
    q: SeqView<'_, TensorId>,
    k: SeqView<'_, TensorId>,
    v: SeqView<'_, TensorId>,
    d: AttentionDesc,
) -> Result<TensorId> {
    let len = |t: &TensorId| g.shape_of(*t).iter().product::<usize>();
    let (p, out_shape) = attention_params(&q, len(q.tensor), &k, len(k.tensor), &v, len(v.tensor), &d)?;
    let out = g.activation("attention", &out_shape);
    dispatch(
        g, "attention", "attention", &[("WG", WG as f64)], &p,
        &[(1, Bind::Tensor(*q.tensor)), (2, Bind::Tensor(*k.tensor)), (3, Bind::Tensor(*v.tensor)), (4, Bind::Tensor(out))],
        [p.q_len.div_ceil(WG), p.heads, p.batch],
    );
    Ok(out)
}
