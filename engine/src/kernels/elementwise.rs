use super::{dispatch, flag};
use crate::error::Result;
use crate::gpu::graph::{flat_groups, Bind};
use crate::gpu::{Graph, TensorId};
use crate::ops::{
    binary_params, concat_params, film_params, geglu_params, transpose_params, unary_params,
    Activation, BinaryOp,
};

const WG: u32 = 256;

/// `shaders/elementwise.wgsl::unary`.
pub fn unary(g: &mut Graph, x: &TensorId, act: Activation) -> Result<TensorId> {
    let p = unary_params(g.shape_of(*x))?;
    let shape = g.shape_of(*x).to_vec();
    let out = g.activation("unary", &shape);
    dispatch(
        g,
        "elementwise",
        "unary",
        &[("WG", WG as f64), ("ACT", act as u32 as f64)],
        &p,
        &[(1, Bind::Tensor(*x)), (3, Bind::Tensor(out))],
        flat_groups(p.n as usize, WG),
    );
    Ok(out)
}

/// `shaders/elementwise.wgsl::binary`: `a op b`, b broadcast when it is a suffix of a.
pub fn binary(g: &mut Graph, a: &TensorId, b: &TensorId, op: BinaryOp) -> Result<TensorId> {
    let p = binary_params(g.shape_of(*a), g.shape_of(*b))?;
    let shape = g.shape_of(*a).to_vec();
    let out = g.activation("binary", &shape);
    dispatch(
        g,
        "elementwise",
        "binary",
        &[("WG", WG as f64), ("BINARY_MUL", flag(op == BinaryOp::Mul))],
        &p,
        &[
            (1, Bind::Tensor(*a)),
            (2, Bind::Tensor(*b)),
            (3, Bind::Tensor(out)),
        ],
        flat_groups(p.n as usize, WG),
    );
    Ok(out)
}

/// `shaders/elementwise.wgsl::geglu`: [..., 2F] -> [..., F].
pub fn geglu(g: &mut Graph, x: &TensorId) -> Result<TensorId> {
    let (p, out_shape) = geglu_params(g.shape_of(*x))?;
    let out = g.activation("geglu", &out_shape);
    dispatch(
        g,
        "elementwise",
        "geglu",
        &[("WG", WG as f64)],
        &p,
        &[(1, Bind::Tensor(*x)), (3, Bind::Tensor(out))],
        flat_groups(p.n as usize, WG),
    );
    Ok(out)
}

/// `shaders/elementwise.wgsl::concat_channels`.
pub fn concat_channels(g: &mut Graph, a: &TensorId, b: &TensorId) -> Result<TensorId> {
    let (p, out_shape) = concat_params(g.shape_of(*a), g.shape_of(*b))?;
    let out = g.activation("concat_channels", &out_shape);
    dispatch(
        g,
        "elementwise",
        "concat_channels",
        &[("WG", WG as f64)],
        &p,
        &[
            (1, Bind::Tensor(*a)),
            (2, Bind::Tensor(*b)),
            (3, Bind::Tensor(out)),
        ],
        flat_groups(p.n as usize, WG),
    );
    Ok(out)
}

/// `shaders/elementwise.wgsl::film`.
pub fn film(g: &mut Graph, x: &TensorId, film: &TensorId) -> Result<TensorId> {
    let p = film_params(g.shape_of(*x), g.shape_of(*film))?;
    let shape = g.shape_of(*x).to_vec();
    let out = g.activation("film", &shape);
    dispatch(
        g,
        "elementwise",
        "film",
        &[("WG", WG as f64)],
        &p,
        &[
            (1, Bind::Tensor(*x)),
            (2, Bind::Tensor(*film)),
            (3, Bind::Tensor(out)),
        ],
        flat_groups(p.n as usize, WG),
    );
    Ok(out)
}

/// `shaders/elementwise.wgsl::transpose`: [..., R, C] -> [..., C, R].
pub fn transpose(g: &mut Graph, x: &TensorId) -> Result<TensorId> {
    let (p, out_shape) = transpose_params(g.shape_of(*x))?;
    let out = g.activation("transpose", &out_shape);
    dispatch(
        g,
        "elementwise",
        "transpose",
        &[("WG", WG as f64)],
        &p,
        &[(1, Bind::Tensor(*x)), (3, Bind::Tensor(out))],
        flat_groups(p.n as usize, WG),
    );
    Ok(out)
}
