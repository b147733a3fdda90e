//! Obstacle points: a subsampled back-projection of the depth image into the base frame,
//! with the floor (and, for a robot that passes under things, what is above it) removed by
//! height.

use glam::{Affine3A, Vec2, Vec3};

use super::camera::{validate_depth, validate_extrinsics, DepthImage, DepthRange, Intrinsics};
use crate::error::{Error, Result};

/// How depth pixels become obstacle points.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct CloudOptions {
    /// Take every `stride`-th pixel in x and y.
    pub stride: usize,
    /// Depths used.
    pub range: DepthRange,
    /// Drop points below this height in the base frame (the floor, for ground robots).
    pub min_height: Option<f32>,
    /// Drop points above this height (what a ground robot passes under).
    pub max_height: Option<f32>,
}

impl Default for CloudOptions {
    fn default() -> Self {
        CloudOptions {
            stride: 4,
            range: DepthRange::default(),
            min_height: None,
            max_height: None,
        }
    }
}

/// The obstacle points of a depth image, in the base frame.
pub fn point_cloud(
    depth: &DepthImage,
    intrinsics: &Intrinsics,
    camera_to_base: &Affine3A,
    o: &CloudOptions,
) -> Result<Vec<Vec3>> {
    validate_depth(depth, intrinsics, &o.range)?;
    validate_extrinsics(camera_to_base)?;
    if o.stride == 0 {
        return Err(Error::InvalidValue {
            what: "point cloud stride".into(),
            detail: "0 (need at least 1)".into(),
        });
    }
    let mut points =
        Vec::with_capacity(depth.width.div_ceil(o.stride) * depth.height.div_ceil(o.stride));
    for v in (0..depth.height).step_by(o.stride) {
        for u in (0..depth.width).step_by(o.stride) {
            let z = depth.metres[v * depth.width + u];
            if !o.range.contains(z) {
                continue;
            }
            let p = camera_to_base
                .transform_point3(intrinsics.back_project(Vec2::new(u as f32, v as f32), z));
            if o.min_height.is_some_and(|h| p.z < h) || o.max_height.is_some_and(|h| p.z > h) {
                continue;
            }
            points.push(p);
        }
    }
    Ok(points)
}
