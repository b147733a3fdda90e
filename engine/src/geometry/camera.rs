//! Pinhole camera, depth images and frames: map cells -> frame pixels -> camera rays ->
//! 3D points in the robot's base frame.
//!
//! Conventions. Map cells have their centres at integer coordinates (cell (0, 0) is the top
//! left; the default start (31.5, 63) sits between the two middle cells of the bottom row).
//! Frame pixels follow OpenCV: pixel (u, v) has its centre at integer (u, v). The camera's
//! optical frame is x right, y down, z forward; the base frame is x forward, y left, z up
//! (ROS REP 103).

use glam::{Affine3A, EulerRot, Mat3, Quat, Vec2, Vec3};

use crate::error::{Error, Result};

/// Pinhole intrinsics of the original frame (before any resizing for the network).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point x, pixels (0 at the first pixel centre).
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
    /// Image width the intrinsics are for, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
}

impl Intrinsics {
    /// Checks that the focal lengths are positive, the centre finite and the size non-zero.
    pub fn validate(&self) -> Result<()> {
        let ok = self.fx.is_finite()
            && self.fy.is_finite()
            && self.fx > 0.0
            && self.fy > 0.0
            && self.cx.is_finite()
            && self.cy.is_finite();
        if !ok {
            return Err(Error::InvalidValue {
                what: "intrinsics".into(),
                detail: format!("fx {}, fy {}, cx {}, cy {}: focal lengths must be finite and positive and the principal point finite", self.fx, self.fy, self.cx, self.cy),
            });
        }
        if self.width == 0 || self.height == 0 {
            return Err(Error::InvalidValue {
                what: "intrinsics".into(),
                detail: format!("image size {}x{} is empty", self.width, self.height),
            });
        }
        Ok(())
    }

    /// The optical-frame point at depth `z` (metres along the optical axis) under pixel (u, v).
    pub fn back_project(&self, pixel: Vec2, z: f32) -> Vec3 {
        Vec3::new(
            (pixel.x - self.cx) / self.fx * z,
            (pixel.y - self.cy) / self.fy * z,
            z,
        )
    }

    /// The pixel of an optical-frame point, `None` behind the camera.
    pub fn project(&self, p: Vec3) -> Option<Vec2> {
        (p.z > 0.0).then(|| Vec2::new(self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }
}

/// The frame pixel at the centre of a map cell.
pub fn map_to_pixel(cell: Vec2, map_size: usize, width: usize, height: usize) -> Vec2 {
    let m = map_size as f32;
    Vec2::new(
        (cell.x + 0.5) * width as f32 / m - 0.5,
        (cell.y + 0.5) * height as f32 / m - 0.5,
    )
}

/// The rotation that takes optical-frame vectors (x right, y down, z forward) to a body
/// frame (x forward, y left, z up) with the same origin.
pub fn optical_to_body() -> Mat3 {
    Mat3::from_cols(
        Vec3::new(0.0, -1.0, 0.0),
        Vec3::new(0.0, 0.0, -1.0),
        Vec3::new(1.0, 0.0, 0.0),
    )
}

/// Camera-to-world of the method's state [x, y, z, roll, pitch, yaw]: the camera's position
/// and orientation in the world (body rotation Rz(yaw) Ry(pitch) Rx(roll), positive pitch
/// looks down), composed with the optical-to-body axes.
pub fn camera_to_world(pose: &[f32; 6]) -> Affine3A {
    let body = Quat::from_euler(EulerRot::ZYX, pose[5], pose[4], pose[3]);
    Affine3A::from_mat3_translation(
        Mat3::from_quat(body) * optical_to_body(),
        Vec3::new(pose[0], pose[1], pose[2]),
    )
}

/// Camera-to-base transform from the method's state vector [x, y, z, roll, pitch, yaw] when
/// the robot gives no calibrated extrinsics: the base frame is gravity-aligned, on the floor
/// (z = 0) right below the camera, heading along the camera's yaw. So only z (the camera's
/// height), roll and pitch (positive pitch looks down) matter.
pub fn camera_to_base_from_state(pose: &[f32; 6]) -> Result<Affine3A> {
    if pose.iter().any(|v| !v.is_finite()) {
        return Err(Error::InvalidValue {
            what: "camera pose".into(),
            detail: format!("{pose:?} has a NaN or infinite entry"),
        });
    }
    Ok(camera_to_world(&[0.0, 0.0, pose[2], pose[3], pose[4], 0.0]))
}

/// Checks that a camera-to-base transform is finite and its rotation part is a rotation.
pub fn validate_extrinsics(t: &Affine3A) -> Result<()> {
    let m = Mat3::from(t.matrix3);
    let finite = m.is_finite() && t.translation.is_finite();
    if !finite || !(m * m.transpose()).abs_diff_eq(Mat3::IDENTITY, 1e-3) || m.determinant() < 0.0 {
        return Err(Error::InvalidValue {
            what: "camera-to-base extrinsics".into(),
            detail: format!(
                "{t:?} is not a finite rigid transform (rotation must be orthonormal, det +1)"
            ),
        });
    }
    Ok(())
}

/// The depths that count as measurements; 0, NaN and anything outside are "no return".
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct DepthRange {
    /// Nearest valid depth, metres.
    pub min: f32,
    /// Farthest valid depth, metres.
    pub max: f32,
}

impl Default for DepthRange {
    fn default() -> Self {
        DepthRange {
            min: 0.1,
            max: 20.0,
        }
    }
}

impl DepthRange {
    /// Whether `z` is a finite depth inside the range.
    pub fn contains(&self, z: f32) -> bool {
        z.is_finite() && z >= self.min && z <= self.max
    }

    /// Checks 0 < min < max.
    pub fn validate(&self) -> Result<()> {
        if !(self.min.is_finite() && self.max.is_finite() && self.min > 0.0 && self.max > self.min)
        {
            return Err(Error::InvalidValue {
                what: "depth range".into(),
                detail: format!("[{}, {}] m: need 0 < min < max", self.min, self.max),
            });
        }
        Ok(())
    }
}

/// How a camera encodes depth: the two encodings ROS depth cameras publish.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "snake_case")
)]
pub enum DepthEncoding {
    /// `u16` millimetres, 0 for no return (`16UC1`, RealSense's aligned depth).
    MillimetresU16,
    /// `f32` metres, NaN or 0 for no return (`32FC1`).
    MetresF32,
}

impl DepthEncoding {
    /// 2 or 4.
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            DepthEncoding::MillimetresU16 => 2,
            DepthEncoding::MetresF32 => 4,
        }
    }

    /// From a ROS `sensor_msgs/Image` encoding name (`16UC1`, `mono16`, `32FC1`).
    pub fn from_ros(encoding: &str) -> Result<Self> {
        match encoding {
            "16UC1" | "mono16" => Ok(DepthEncoding::MillimetresU16),
            "32FC1" => Ok(DepthEncoding::MetresF32),
            other => Err(Error::InvalidValue {
                what: "depth encoding".into(),
                detail: format!("`{other}`; depth must be 16UC1 (millimetres) or 32FC1 (metres)"),
            }),
        }
    }
}

/// The layout of a camera's depth bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct DepthLayout {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Bytes from one row's start to the next's, at least `width * bytes_per_pixel`.
    pub row_stride: usize,
    /// How each pixel is encoded.
    pub encoding: DepthEncoding,
    /// Whether pixels are big-endian (ROS `is_bigendian`).
    pub big_endian: bool,
}

impl DepthLayout {
    /// Tightly packed rows, little-endian.
    pub fn packed(width: usize, height: usize, encoding: DepthEncoding) -> Self {
        DepthLayout {
            width,
            height,
            row_stride: width * encoding.bytes_per_pixel(),
            encoding,
            big_endian: false,
        }
    }

    /// Checks the layout and that `len` bytes hold it.
    pub fn check(&self, len: usize) -> Result<()> {
        let too_large = || Error::InvalidValue {
            what: "depth image size".into(),
            detail: format!(
                "{}x{} with a {}-byte stride overflows the address space",
                self.width, self.height, self.row_stride
            ),
        };
        let row = self
            .width
            .checked_mul(self.encoding.bytes_per_pixel())
            .ok_or_else(too_large)?;
        if self.width == 0 || self.height == 0 {
            return Err(Error::InvalidValue {
                what: "depth image size".into(),
                detail: format!("{}x{}: need at least 1x1", self.width, self.height),
            });
        }
        if self.row_stride < row {
            return Err(Error::InvalidValue {
                what: "depth row stride".into(),
                detail: format!(
                    "{} bytes is shorter than a row ({} pixels x {} bytes = {row}); give the \
                     distance between row starts in bytes",
                    self.row_stride,
                    self.width,
                    self.encoding.bytes_per_pixel()
                ),
            });
        }
        let needed = (self.height - 1)
            .checked_mul(self.row_stride)
            .and_then(|b| b.checked_add(row))
            .ok_or_else(too_large)?;
        if len < needed {
            return Err(Error::Shape {
                what: "depth bytes".into(),
                expected: format!(
                    "at least {needed} bytes ({} rows {} bytes apart, {row} bytes each)",
                    self.height, self.row_stride
                ),
                got: format!("{len} bytes"),
            });
        }
        Ok(())
    }
}

/// A depth image in metres along the optical axis (z-depth, as RealSense and most RGB-D
/// cameras report), row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Depth per pixel, metres, row-major; 0 or NaN where there is no return.
    pub metres: Vec<f32>,
}

impl DepthImage {
    /// Depth in metres, `width * height` values, row-major.
    pub fn from_metres(width: usize, height: usize, metres: Vec<f32>) -> Result<Self> {
        if width == 0 || height == 0 || metres.len() != width * height {
            return Err(Error::Shape {
                what: "depth image".into(),
                expected: format!("{width}x{height} = {} values", width * height),
                got: format!("{} values", metres.len()),
            });
        }
        Ok(DepthImage {
            width,
            height,
            metres,
        })
    }

    /// 16-bit depth in millimetres (the RealSense convention; 0 means no return).
    pub fn from_millimetres(width: usize, height: usize, millimetres: &[u16]) -> Result<Self> {
        Self::from_metres(
            width,
            height,
            millimetres.iter().map(|&d| d as f32 / 1000.0).collect(),
        )
    }

    /// A camera's depth bytes as it delivers them: `u16` millimetres or `f32` metres, rows
    /// `layout.row_stride` bytes apart (ROS `sensor_msgs/Image` `16UC1` / `32FC1` with its
    /// `step` and `is_bigendian`).
    pub fn from_bytes(layout: &DepthLayout, bytes: &[u8]) -> Result<Self> {
        let mut d = DepthImage {
            width: 0,
            height: 0,
            metres: Vec::new(),
        };
        d.fill_from_bytes(layout, bytes)?;
        Ok(d)
    }

    /// [`DepthImage::from_bytes`] into this image, reusing its buffer: no allocation once
    /// it has held an image of the size.
    pub fn fill_from_bytes(&mut self, layout: &DepthLayout, bytes: &[u8]) -> Result<()> {
        layout.check(bytes.len())?;
        let (w, h) = (layout.width, layout.height);
        let bpp = layout.encoding.bytes_per_pixel();
        let decode: fn(&[u8]) -> f32 = match (layout.encoding, layout.big_endian) {
            (DepthEncoding::MillimetresU16, false) => {
                |c| u16::from_le_bytes([c[0], c[1]]) as f32 / 1000.0
            }
            (DepthEncoding::MillimetresU16, true) => {
                |c| u16::from_be_bytes([c[0], c[1]]) as f32 / 1000.0
            }
            (DepthEncoding::MetresF32, false) => |c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]),
            (DepthEncoding::MetresF32, true) => |c| f32::from_be_bytes([c[0], c[1], c[2], c[3]]),
        };
        self.metres.clear();
        self.metres.reserve(w * h);
        for row in bytes.chunks(layout.row_stride).take(h) {
            self.metres
                .extend(row[..w * bpp].chunks_exact(bpp).map(decode));
        }
        self.width = w;
        self.height = h;
        Ok(())
    }

    /// Pixels whose depth lies in `range`.
    pub fn valid_count(&self, range: &DepthRange) -> usize {
        self.metres.iter().filter(|&&z| range.contains(z)).count()
    }

    /// The median of the valid depths in the (2 radius + 1)^2 window around `pixel` (rounded
    /// to the nearest pixel), `None` when the window holds none: one robust lookup that
    /// ignores speckle and holes at edges.
    pub fn robust_depth(&self, pixel: Vec2, radius: usize, range: &DepthRange) -> Option<f32> {
        if !pixel.is_finite() {
            return None;
        }
        let (u, v) = (pixel.x.round() as i64, pixel.y.round() as i64);
        let r = radius as i64;
        let mut window = Vec::with_capacity(((2 * r + 1) * (2 * r + 1)) as usize);
        for y in (v - r).max(0)..=(v + r).min(self.height as i64 - 1) {
            for x in (u - r).max(0)..=(u + r).min(self.width as i64 - 1) {
                let z = self.metres[y as usize * self.width + x as usize];
                if range.contains(z) {
                    window.push(z);
                }
            }
        }
        if window.is_empty() {
            return None;
        }
        window.sort_by(f32::total_cmp);
        let n = window.len();
        Some(if n % 2 == 1 {
            window[n / 2]
        } else {
            0.5 * (window[n / 2 - 1] + window[n / 2])
        })
    }
}

/// Checks that a depth image matches the intrinsics and holds at least one measurement.
pub fn validate_depth(
    depth: &DepthImage,
    intrinsics: &Intrinsics,
    range: &DepthRange,
) -> Result<()> {
    intrinsics.validate()?;
    range.validate()?;
    if depth.width != intrinsics.width || depth.height != intrinsics.height {
        return Err(Error::Shape {
            what: "depth image".into(),
            expected: format!(
                "{}x{} (the intrinsics' image size)",
                intrinsics.width, intrinsics.height
            ),
            got: format!("{}x{}", depth.width, depth.height),
        });
    }
    if depth.valid_count(range) == 0 {
        return Err(Error::InvalidValue {
            what: "depth image".into(),
            detail: format!(
                "no pixel has a depth in [{}, {}] m; check the units (16-bit PNG must be millimetres, float depth metres)",
                range.min, range.max
            ),
        });
    }
    Ok(())
}

/// A world goal as a map cell for [`crate::InferOptions::goal_hint`], for a camera at
/// `pose` ([x, y, z, roll, pitch, yaw], the engine's state): the goal's own pixel when the
/// camera sees it in front of it, else a point 2.5 m toward it at the edge of the view (a
/// goal behind or beside the robot is steered toward). Always inside the map.
pub fn goal_cell(goal: Vec3, pose: &[f32; 6], k: &Intrinsics, map: usize) -> Vec2 {
    goal_view(goal, pose, k, map).0
}

/// [`goal_cell`] and the world point the cell shows: the goal itself when in view, else
/// the stand-in 2.5 m toward it.
pub fn goal_view(goal: Vec3, pose: &[f32; 6], k: &Intrinsics, map: usize) -> (Vec2, Vec3) {
    let world_to_camera = camera_to_world(pose).inverse();
    let to_cell = |pixel: Vec2| {
        let m = map as f32;
        Vec2::new(
            ((pixel.x + 0.5) * m / k.width as f32 - 0.5).clamp(0.0, m - 1.0),
            ((pixel.y + 0.5) * m / k.height as f32 - 0.5).clamp(0.0, m - 1.0),
        )
    };
    let in_image = |p: Vec2| {
        p.x >= 0.0 && p.y >= 0.0 && p.x <= k.width as f32 - 1.0 && p.y <= k.height as f32 - 1.0
    };
    let optical = world_to_camera.transform_point3(goal);
    if let Some(pixel) = k
        .project(optical)
        .filter(|&p| optical.z > 0.1 && in_image(p))
    {
        return (to_cell(pixel), goal);
    }
    let camera = Vec2::new(pose[0], pose[1]);
    let to_goal = goal.truncate() - camera;
    let half_fov = (k.width as f32 * 0.5 / k.fx).atan() - 5f32.to_radians();
    let bearing = (to_goal.y.atan2(to_goal.x) - pose[5] + std::f32::consts::PI)
        .rem_euclid(std::f32::consts::TAU)
        - std::f32::consts::PI;
    let b = pose[5] + bearing.clamp(-half_fov, half_fov);
    let d = to_goal.length().min(2.5);
    let toward = Vec3::new(camera.x + d * b.cos(), camera.y + d * b.sin(), goal.z);
    let optical = world_to_camera.transform_point3(toward);
    match k.project(optical).filter(|_| optical.z > 0.1) {
        Some(pixel) => (to_cell(pixel), toward),
        // Straight down or behind (cannot happen with a level camera): the map's centre.
        None => (Vec2::splat((map as f32 - 1.0) * 0.5), toward),
    }
}
