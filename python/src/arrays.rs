//! numpy arrays and Python sequences in: frames, depth, poses, transforms, intrinsics. Each
//! is read in place where numpy's layout allows (rows may be padded: a row stride), and
//! refused with a message naming the expected dtype, shape and layout otherwise.

use embodied_diffusion::glam::{Affine3A, EulerRot, Mat3, Quat, Vec3};
use embodied_diffusion::{
    DepthEncoding, DepthImage, DepthLayout, Frame, FrameLayout, Intrinsics, PixelFormat,
};
use numpy::{PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::errors::{bad_input, wrong_type, IntoPy};

/// A camera frame borrowed from a numpy array (no copy): keep it alive while the engine reads.
pub struct FrameView<'py> {
    _array: PyReadonlyArrayDyn<'py, u8>,
    ptr: *const u8,
    len: usize,
    pub layout: FrameLayout,
}

impl FrameView<'_> {
    /// The frame the engine reads; its bytes are the array's.
    pub fn frame(&self) -> Frame<'_> {
        // SAFETY: `ptr` and `len` span the array's pixels (checked against its shape and
        // strides in `frame_view`), and `_array` keeps the array alive and borrowed
        // read-only (numpy refuses to resize an array that is referenced) for `&self`.
        let data = unsafe { std::slice::from_raw_parts(self.ptr, self.len) };
        Frame {
            layout: self.layout,
            data,
        }
    }

    /// (width, height) in pixels.
    pub fn size(&self) -> (usize, usize) {
        (self.layout.width, self.layout.height)
    }
}

// SAFETY: the view only reads the array's bytes; the GIL-free inference reads them on
// another thread while the calling thread holds the borrow (`py.detach` returns first).
unsafe impl Send for FrameView<'_> {}
unsafe impl Sync for FrameView<'_> {}

/// The pixel format of an `(H, W, C)` array: `rgb` / `bgr` (or the ROS names `rgb8`,
/// `bgr8`, `rgba8`, `bgra8`), the fourth channel (C = 4) ignored.
fn pixel_format(name: &str, channels: usize) -> PyResult<PixelFormat> {
    let blue_first = match name {
        "rgb" | "rgb8" | "rgba" | "rgba8" => false,
        "bgr" | "bgr8" | "bgra" | "bgra8" => true,
        other => {
            return Err(bad_input(
                "pixel_format",
                format!("`{other}` is not one of rgb, bgr (or rgb8, bgr8, rgba8, bgra8)"),
            ))
        }
    };
    if name.contains('a') && channels != 4 {
        return Err(bad_input(
            "pixel_format",
            format!("`{name}` has 4 channels but the array has {channels}"),
        ));
    }
    Ok(match (channels, blue_first) {
        (3, false) => PixelFormat::Rgb8,
        (3, true) => PixelFormat::Bgr8,
        (_, false) => PixelFormat::Rgba8,
        (_, true) => PixelFormat::Bgra8,
    })
}

/// A `(H, W, 3)` or `(H, W, 4)` uint8 array whose pixels are contiguous within each row.
pub fn frame_view<'py>(rgb: &Bound<'py, PyAny>, format: &str) -> PyResult<FrameView<'py>> {
    const EXPECTED: &str = "a uint8 numpy array of shape (H, W, 3) or (H, W, 4)";
    let array = rgb
        .cast::<PyArrayDyn<u8>>()
        .map_err(|_| wrong_type("rgb", EXPECTED, rgb))?;
    let shape = array.shape().to_vec();
    if shape.len() != 3 || !(shape[2] == 3 || shape[2] == 4) {
        return Err(bad_input(
            "rgb",
            format!("shape {shape:?}; expected {EXPECTED} (a grey image: np.dstack([g] * 3))"),
        ));
    }
    let (h, w, c) = (shape[0], shape[1], shape[2]);
    let format = pixel_format(format, c)?;
    if h == 0 || w == 0 {
        return Err(bad_input("rgb", format!("the frame is empty ({w}x{h})")));
    }
    let strides = array.strides().to_vec();
    let row = w * c;
    let in_rows = strides[2] == 1 && strides[1] == c as isize;
    if !in_rows || strides[0] < row as isize {
        return Err(bad_input(
            "rgb",
            format!(
                "strides {strides:?} (bytes): the engine reads rows of contiguous pixels, \
                 rows at least {row} bytes apart, top to bottom; pass \
                 numpy.ascontiguousarray(rgb)"
            ),
        ));
    }
    let row_stride = strides[0] as usize;
    let len = (h - 1) * row_stride + row;
    let readonly = array
        .try_readonly()
        .map_err(|e| bad_input("rgb", format!("{e}")))?;
    Ok(FrameView {
        ptr: array.data() as *const u8,
        len,
        _array: readonly,
        layout: FrameLayout {
            width: w,
            height: h,
            format,
            row_stride,
        },
    })
}

/// Reads a 2-D depth array: uint16 millimetres (0: no return) or float32 metres (0 or NaN:
/// none), rows possibly padded.
pub fn depth_image(depth: &Bound<'_, PyAny>) -> PyResult<DepthImage> {
    const EXPECTED: &str = "a 2-D numpy array of uint16 millimetres or float32 metres";
    if let Ok(a) = depth.cast::<PyArrayDyn<u16>>() {
        depth_from(a, DepthEncoding::MillimetresU16)
    } else if let Ok(a) = depth.cast::<PyArrayDyn<f32>>() {
        depth_from(a, DepthEncoding::MetresF32)
    } else {
        let dtype = depth
            .getattr("dtype")
            .map(|d| d.to_string())
            .unwrap_or_default();
        Err(wrong_type(
            "depth",
            &format!(
                "{EXPECTED}{}",
                if dtype.is_empty() {
                    String::new()
                } else {
                    format!(" (this one is {dtype}: convert with .astype(numpy.float32) if it is metres)")
                }
            ),
            depth,
        ))
    }
}

fn depth_from<T: numpy::Element>(
    array: &Bound<'_, PyArrayDyn<T>>,
    encoding: DepthEncoding,
) -> PyResult<DepthImage> {
    let shape = array.shape().to_vec();
    if shape.len() != 2 {
        return Err(bad_input(
            "depth",
            format!("shape {shape:?}; expected (H, W), the frame's size"),
        ));
    }
    if shape[0] == 0 || shape[1] == 0 {
        return Err(bad_input(
            "depth",
            format!("the image is empty ({}x{})", shape[1], shape[0]),
        ));
    }
    let item = encoding.bytes_per_pixel() as isize;
    let strides = array.strides().to_vec();
    let row = shape[1] as isize * item;
    if strides[1] != item || strides[0] < row {
        return Err(bad_input(
            "depth",
            format!(
                "strides {strides:?} (bytes): rows of contiguous pixels, top to bottom; \
                 pass numpy.ascontiguousarray(depth)"
            ),
        ));
    }
    let readonly = array
        .try_readonly()
        .map_err(|e| bad_input("depth", format!("{e}")))?;
    let layout = DepthLayout {
        width: shape[1],
        height: shape[0],
        row_stride: strides[0] as usize,
        encoding,
        big_endian: cfg!(target_endian = "big"),
    };
    let len = (shape[0] - 1) * strides[0] as usize + row as usize;
    // SAFETY: `len` bytes from the array's start hold its rows (shape and strides checked);
    // `readonly` keeps it borrowed while they are read.
    let bytes = unsafe { std::slice::from_raw_parts(array.data() as *const u8, len) };
    let image = DepthImage::from_bytes(&layout, bytes).py();
    drop(readonly);
    image
}

/// `n` finite numbers from any Python sequence (list, tuple, 1-D numpy array).
pub fn numbers(what: &str, expected: &str, v: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<f32>> {
    let values: Vec<f64> = v
        .extract()
        .map_err(|_| wrong_type(what, &format!("{n} numbers ({expected})"), v))?;
    if values.len() != n {
        return Err(bad_input(
            what,
            format!("{} numbers; expected {n} ({expected})", values.len()),
        ));
    }
    if let Some(bad) = values.iter().find(|x| !x.is_finite()) {
        return Err(bad_input(what, format!("{bad} is not finite ({expected})")));
    }
    Ok(values.into_iter().map(|x| x as f32).collect())
}

/// [x, y, z, roll, pitch, yaw]: metres and radians.
pub fn pose6(what: &str, v: &Bound<'_, PyAny>) -> PyResult<[f32; 6]> {
    let p = numbers(
        what,
        "x, y, z, roll, pitch, yaw in metres and radians",
        v,
        6,
    )?;
    Ok([p[0], p[1], p[2], p[3], p[4], p[5]])
}

/// A map cell (x, y).
pub fn cell(what: &str, v: &Bound<'_, PyAny>) -> PyResult<[f32; 2]> {
    let c = numbers(what, "x, y of a map cell", v, 2)?;
    Ok([c[0], c[1]])
}

/// A point in metres.
pub fn point3(what: &str, v: &Bound<'_, PyAny>) -> PyResult<Vec3> {
    let p = numbers(what, "x, y, z in metres", v, 3)?;
    Ok(Vec3::new(p[0], p[1], p[2]))
}

/// A rigid transform: a 4x4 homogeneous matrix (rows), or [x, y, z, roll, pitch, yaw]
/// (rotation Rz(yaw) Ry(pitch) Rx(roll), as ROS's RPY).
pub fn transform(what: &str, v: &Bound<'_, PyAny>) -> PyResult<Affine3A> {
    const EXPECTED: &str = "a 4x4 homogeneous matrix or [x, y, z, roll, pitch, yaw]";
    if let Ok(rows) = v.extract::<Vec<Vec<f64>>>() {
        if rows.len() != 4 || rows.iter().any(|r| r.len() != 4) {
            return Err(bad_input(
                what,
                format!(
                    "a matrix of {} rows of {:?} columns; expected {EXPECTED}",
                    rows.len(),
                    rows.iter().map(|r| r.len()).collect::<Vec<_>>()
                ),
            ));
        }
        let m = |r: usize, c: usize| rows[r][c] as f32;
        let last = [rows[3][0], rows[3][1], rows[3][2], rows[3][3]];
        if last != [0.0, 0.0, 0.0, 1.0] {
            return Err(bad_input(
                what,
                format!("last row {last:?}; a rigid transform's is [0, 0, 0, 1]"),
            ));
        }
        let rotation = Mat3::from_cols(
            Vec3::new(m(0, 0), m(1, 0), m(2, 0)),
            Vec3::new(m(0, 1), m(1, 1), m(2, 1)),
            Vec3::new(m(0, 2), m(1, 2), m(2, 2)),
        );
        return Ok(Affine3A::from_mat3_translation(
            rotation,
            Vec3::new(m(0, 3), m(1, 3), m(2, 3)),
        ));
    }
    let p = numbers(what, EXPECTED, v, 6)?;
    Ok(Affine3A::from_rotation_translation(
        Quat::from_euler(EulerRot::ZYX, p[5], p[4], p[3]),
        Vec3::new(p[0], p[1], p[2]),
    ))
}

/// Pinhole intrinsics for a `width` x `height` frame: (fx, fy, cx, cy) or a 3x3 matrix K.
pub fn intrinsics(v: &Bound<'_, PyAny>, width: usize, height: usize) -> PyResult<Intrinsics> {
    let (fx, fy, cx, cy) = if let Ok(k) = v.extract::<Vec<Vec<f64>>>() {
        if k.len() != 3 || k.iter().any(|r| r.len() != 3) {
            return Err(bad_input(
                "intrinsics",
                "expected (fx, fy, cx, cy) or a 3x3 camera matrix K",
            ));
        }
        (k[0][0], k[1][1], k[0][2], k[1][2])
    } else {
        let k = numbers(
            "intrinsics",
            "fx, fy, cx, cy in pixels, or a 3x3 camera matrix K",
            v,
            4,
        )?;
        (k[0] as f64, k[1] as f64, k[2] as f64, k[3] as f64)
    };
    let k = Intrinsics {
        fx: fx as f32,
        fy: fy as f32,
        cx: cx as f32,
        cy: cy as f32,
        width,
        height,
    };
    k.validate().py()?;
    Ok(k)
}

/// The depth image aligned with a `(width, height)` frame and the frame's intrinsics.
pub fn depth_of_frame(
    depth: &Bound<'_, PyAny>,
    intrinsics_of: &Bound<'_, PyAny>,
    (width, height): (usize, usize),
) -> PyResult<(DepthImage, Intrinsics)> {
    let depth = depth_image(depth)?;
    if (depth.width, depth.height) != (width, height) {
        return Err(bad_input(
            "depth",
            format!(
                "{}x{} but the frame is {width}x{height}; register the depth to the colour frame first",
                depth.width, depth.height
            ),
        ));
    }
    let k = intrinsics(intrinsics_of, width, height)?;
    Ok((depth, k))
}
