use super::dispatch;
use crate::error::{Error, Result};
use crate::frame::FrameLayout;
use crate::gpu::graph::{flat_groups, Bind, DType};
use crate::gpu::{Graph, TensorId};
use crate::ops::{frame_words, preprocess_params, resize_params};

const WG: u32 = 256;

fn resize(
    g: &mut Graph,
    entry: &'static str,
    x: &TensorId,
    out_h: usize,
    out_w: usize,
) -> Result<TensorId> {
    let (p, out_shape) = resize_params(g.shape_of(*x), out_h, out_w)?;
    let out = g.activation(entry, &out_shape);
    dispatch(
        g,
        "resample",
        entry,
        &[("WG", WG as f64)],
        &p,
        &[(1, Bind::Tensor(*x)), (2, Bind::Tensor(out))],
        flat_groups(out_shape.iter().product(), WG),
    );
    Ok(out)
}

/// `shaders/resample.wgsl::resize_nearest` (PyTorch `mode="nearest"`).
pub fn resize_nearest(g: &mut Graph, x: &TensorId, out_h: usize, out_w: usize) -> Result<TensorId> {
    resize(g, "resize_nearest", x, out_h, out_w)
}

/// `shaders/resample.wgsl::resize_bicubic` (PyTorch `mode="bicubic", align_corners=False`).
pub fn resize_bicubic(g: &mut Graph, x: &TensorId, out_h: usize, out_w: usize) -> Result<TensorId> {
    resize(g, "resize_bicubic", x, out_h, out_w)
}

/// `shaders/resample.wgsl::preprocess_frame`: a frame's bytes (u32 input, see
/// `ops::pack_frame`) in any [`FrameLayout`] to a normalised [1, 3, out_h, out_w] tensor.
pub fn preprocess_frame(
    g: &mut Graph,
    frame: &TensorId,
    layout: &FrameLayout,
    (out_h, out_w): (usize, usize),
    mean: [f32; 3],
    std: [f32; 3],
) -> Result<TensorId> {
    let p = preprocess_params(layout, out_h, out_w, mean, std)?;
    let words = frame_words(layout.min_bytes());
    if g.dtype_of(*frame) != DType::U32 || g.shape_of(*frame) != [words] {
        return Err(Error::Shape {
            what: "frame".into(),
            expected: format!("{words} packed u32 words for {layout:?}"),
            got: format!("{:?} {:?}", g.dtype_of(*frame), g.shape_of(*frame)),
        });
    }
    let out = g.activation("preprocess_frame", &[1, 3, out_h, out_w]);
    dispatch(
        g,
        "resample",
        "preprocess_frame",
        &[("WG", WG as f64)],
        &p,
        &[(3, Bind::Tensor(*frame)), (2, Bind::Tensor(out))],
        flat_groups(3 * out_h * out_w, WG),
    );
    Ok(out)
}
