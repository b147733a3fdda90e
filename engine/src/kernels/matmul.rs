use super::{bind, dispatch_gemm, flag};
use crate::error::Result;
use crate::gpu::graph::Bind;
use crate::gpu::{Graph, TensorId};
use crate::ops::{matmul_params, MatmulDesc};

/// `shaders/matmul.wgsl::matmul`: batched GEMM with fused bias, activation, residual, scale.
pub fn matmul(
    g: &mut Graph,
    a: &TensorId,
    b: &TensorId,
    d: MatmulDesc<'_, TensorId>,
) -> Result<TensorId> {
    let shape = |t: Option<&TensorId>| t.map(|t| g.shape_of(*t).to_vec());
    let (bias_s, res_s, scale_s) = (shape(d.bias), shape(d.residual), shape(d.scale));
    let (p, out_shape) = matmul_params(
        g.shape_of(*a),
        g.shape_of(*b),
        d.trans_a,
        d.trans_b,
        d.alpha,
        bias_s.as_deref(),
        d.row_bias,
        res_s.as_deref(),
        scale_s.as_deref(),
    )?;
    let out = g.activation("matmul", &out_shape);
    dispatch_gemm(
        g,
        "matmul",
        "matmul",
        &[
            ("TRANS_A", flag(d.trans_a)),
            ("TRANS_B", flag(d.trans_b)),
            ("ACT", d.act as u32 as f64),
            ("HAS_BIAS", flag(d.bias.is_some())),
            ("BIAS_PER_ROW", flag(d.row_bias)),
            ("HAS_RESIDUAL", flag(d.residual.is_some())),
            ("HAS_SCALE", flag(d.scale.is_some())),
        ],
        &p,
        &[
            (1, Bind::Tensor(*a)),
            (2, Bind::Tensor(*b)),
            (3, bind(d.bias)),
            (4, bind(d.scale)),
            (5, bind(d.residual)),
            (6, Bind::Tensor(out)),
        ],
        |t| [p.n.div_ceil(t.tile_n()), p.m.div_ceil(t.tile_m()), p.batch],
        (p.m, p.n),
        2 * [p.m, p.n, p.k, p.batch]
            .iter()
            .map(|&v| v as u64)
            .product::<u64>(),
        || {
            let trans = match (d.trans_a, d.trans_b) {
                (false, false) => "",
                (true, false) => ", A transposed",
                (false, true) => ", B transposed",
                (true, true) => ", A and B transposed",
            };
            let epilogue: Vec<String> = [
                d.bias.map(|_| {
                    if d.row_bias {
                        "row bias".to_string()
                    } else {
                        "bias".to_string()
                    }
                }),
                (d.act != crate::ops::Activation::None)
                    .then(|| format!("{:?}", d.act).to_lowercase()),
                d.residual.map(|_| {
                    if d.scale.is_some() {
                        "scaled residual".to_string()
                    } else {
                        "residual".to_string()
                    }
                }),
            ]
            .into_iter()
            .flatten()
            .collect();
            let epilogue = if epilogue.is_empty() {
                String::new()
            } else {
                format!("; {}", epilogue.join(", "))
            };
            format!(
                "M {}, N {}, K {}, batch {}{trans}{epilogue}",
                p.m, p.n, p.k, p.batch
            )
        },
    )?;
    Ok(out)
}
