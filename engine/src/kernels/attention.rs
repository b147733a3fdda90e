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
    let (p, out_shape) =
        attention_params(&q, len(q.tensor), &k, len(k.tensor), &v, len(v.tensor), &d)?;
    let out = g.activation("attention", &out_shape);
    let constants = [("WG", WG as f64), ("HEAD_DIM", p.head_dim as f64)];
    let groups = [p.q_len.div_ceil(WG), p.heads, p.batch * p.splits];
    let qkv = [
        (1, Bind::Tensor(*q.tensor)),
        (2, Bind::Tensor(*k.tensor)),
        (3, Bind::Tensor(*v.tensor)),
    ];
    if p.splits == 1 {
        dispatch(
            g,
            "attention",
            "attention",
            &constants,
            &p,
            &[
                qkv[0],
                qkv[1],
                qkv[2],
                (4, Bind::Tensor(out)),
                (5, Bind::Unused),
            ],
            groups,
        );
        return Ok(out);
    }
    let partials = g.activation(
        "attention partials",
        &[(p.batch * p.heads * p.splits * p.q_len * (p.head_dim + 2)) as usize],
    );
    dispatch(
        g,
        "attention",
        "attention",
        &constants,
        &p,
        &[
            qkv[0],
            qkv[1],
            qkv[2],
            (4, Bind::Unused),
            (5, Bind::Tensor(partials)),
        ],
        groups,
    );
    dispatch(
        g,
        "attention",
        "attention_combine",
        &constants,
        &p,
        &[(4, Bind::Tensor(out)), (6, Bind::Tensor(partials))],
        [p.q_len.div_ceil(WG), p.heads, p.batch],
    );
    Ok(out)
}
