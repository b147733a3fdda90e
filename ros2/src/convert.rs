//! ROS messages to the engine's inputs, checked: a malformed message is an error naming
//! what is wrong (the node logs it and skips the message).

use embodied_diffusion::glam::{Affine3A, EulerRot, Quat, Vec3};
use embodied_diffusion::{DepthEncoding, DepthImage, DepthLayout, Frame, Intrinsics, PixelFormat};

use crate::msg::{CameraInfo, Image, Odometry, Pose};

/// The colour image as an engine frame, in its own layout (no copy).
pub fn frame(image: &Image) -> Result<Frame<'_>, String> {
    let format = PixelFormat::parse(&image.encoding).map_err(|e| format!("colour image: {e}"))?;
    let f = Frame::new(
        image.width as usize,
        image.height as usize,
        format,
        image.step as usize,
        &image.data,
    );
    f.checked_bytes()
        .map_err(|e| format!("colour image: {e}"))?;
    Ok(f)
}

/// Decodes the depth image into `out` (reusing its buffer).
pub fn depth(image: &Image, out: &mut DepthImage) -> Result<(), String> {
    let encoding =
        DepthEncoding::from_ros(&image.encoding).map_err(|e| format!("depth image: {e}"))?;
    let layout = DepthLayout {
        width: image.width as usize,
        height: image.height as usize,
        row_stride: image.step as usize,
        encoding,
        big_endian: image.is_bigendian != 0,
    };
    out.fill_from_bytes(&layout, &image.data)
        .map_err(|e| format!("depth image: {e}"))
}

/// The pinhole intrinsics of `info`, rescaled to an image of `width` x `height` when the
/// calibration was made at another resolution.
pub fn intrinsics(info: &CameraInfo, width: usize, height: usize) -> Result<Intrinsics, String> {
    if info.width == 0 || info.height == 0 {
        return Err("camera info: zero image size".into());
    }
    let k = [info.k[0], info.k[4], info.k[2], info.k[5]];
    rescaled(
        k,
        (info.width as usize, info.height as usize),
        width,
        height,
    )
    .map_err(|e| format!("camera info: {e}"))
}

/// Intrinsics `k` (fx, fy, cx, cy) of an image of size `from`, for the same view resized
/// to `width` x `height` (pixel centres kept: c' = (c + 0.5) s - 0.5).
pub fn rescaled(
    k: [f64; 4],
    from: (usize, usize),
    width: usize,
    height: usize,
) -> Result<Intrinsics, String> {
    let (sx, sy) = (width as f64 / from.0 as f64, height as f64 / from.1 as f64);
    let k = Intrinsics {
        fx: (k[0] * sx) as f32,
        fy: (k[1] * sy) as f32,
        cx: ((k[2] + 0.5) * sx - 0.5) as f32,
        cy: ((k[3] + 0.5) * sy - 0.5) as f32,
        width,
        height,
    };
    k.validate().map_err(|e| e.to_string())?;
    Ok(k)
}

/// A pose message as a transform, refusing NaN, infinities and non-unit quaternions.
pub fn pose(p: &Pose, what: &str) -> Result<Affine3A, String> {
    let o = p.orientation;
    let q = Quat::from_xyzw(o.x as f32, o.y as f32, o.z as f32, o.w as f32);
    let t = Vec3::new(
        p.position.x as f32,
        p.position.y as f32,
        p.position.z as f32,
    );
    if !(q.is_finite() && t.is_finite()) {
        return Err(format!("{what}: the pose has a NaN or infinite entry"));
    }
    if (q.length() - 1.0).abs() > 1e-2 {
        return Err(format!(
            "{what}: the orientation is not a unit quaternion (norm {})",
            q.length()
        ));
    }
    Ok(Affine3A::from_rotation_translation(q.normalize(), t))
}

/// The engine's state [x, y, z, roll, pitch, yaw] of the camera body (REP 103 axes) in the
/// odometry frame: the robot's pose composed with the camera's mount.
pub fn camera_state(odom: &Odometry, camera_body_in_base: &Affine3A) -> Result<[f32; 6], String> {
    let base = pose(&odom.pose.pose, "odometry")?;
    let camera = base * *camera_body_in_base;
    let (scale, rotation, t) = camera.to_scale_rotation_translation();
    debug_assert!((scale - Vec3::ONE).abs().max_element() < 1e-3);
    let (yaw, pitch, roll) = rotation.to_euler(EulerRot::ZYX);
    Ok([t.x, t.y, t.z, roll, pitch, yaw])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Header, Point, PoseWithCovariance, Quaternion, TwistWithCovariance};

    fn image(encoding: &str, w: u32, h: u32, step: u32) -> Image {
        Image {
            header: Header::default(),
            height: h,
            width: w,
            encoding: encoding.into(),
            is_bigendian: 0,
            step,
            data: vec![7; (step * h) as usize],
        }
    }

    #[test]
    fn images_in_every_encoding_and_bad_ones_are_named() {
        for (enc, bpp) in [("rgb8", 3), ("bgr8", 3), ("rgba8", 4), ("bgra8", 4)] {
            assert!(frame(&image(enc, 10, 4, 10 * bpp + 6)).is_ok(), "{enc}");
        }
        let e = frame(&image("yuv422", 10, 4, 20)).unwrap_err();
        assert!(e.contains("yuv422"), "{e}");
        let mut short = image("rgb8", 10, 4, 30);
        short.data.truncate(50);
        assert!(frame(&short).unwrap_err().contains("bytes"));
        let mut d = DepthImage::from_metres(1, 1, vec![0.0]).unwrap();
        depth(&image("16UC1", 10, 4, 24), &mut d).unwrap();
        assert_eq!((d.width, d.height), (10, 4));
        assert!((d.metres[0] - 1.799).abs() < 1e-6, "0x0707 mm");
        assert!(depth(&image("rgb8", 10, 4, 30), &mut d).is_err());
    }

    #[test]
    fn odometry_and_mount_give_the_camera_state() {
        let yaw = 0.5f64;
        let odom = Odometry {
            header: Header::default(),
            child_frame_id: "base_link".into(),
            pose: PoseWithCovariance {
                pose: Pose {
                    position: Point {
                        x: 1.0,
                        y: 2.0,
                        z: 0.0,
                    },
                    orientation: Quaternion {
                        x: 0.0,
                        y: 0.0,
                        z: (yaw / 2.0).sin(),
                        w: (yaw / 2.0).cos(),
                    },
                },
                covariance: [0.0; 36],
            },
            twist: TwistWithCovariance {
                twist: Default::default(),
                covariance: [0.0; 36],
            },
        };
        let mount = Affine3A::from_translation(Vec3::new(0.0, 0.0, 0.3));
        let s = camera_state(&odom, &mount).unwrap();
        let want = [1.0, 2.0, 0.3, 0.0, 0.0, 0.5];
        assert!(
            s.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-5),
            "{s:?}"
        );
        let mut nan = odom.clone();
        nan.pose.pose.position.x = f64::NAN;
        assert!(camera_state(&nan, &mount).unwrap_err().contains("NaN"));
    }
}
