//! The static transform tree from `/tf_static` (`tf2_msgs/TFMessage`), as
//! `robot_state_publisher` or `static_transform_publisher` send it: the camera's mount on
//! the base, through any chain of frames (base_link -> camera_link -> camera_optical_frame).

use std::collections::HashMap;

use embodied_diffusion::glam::Affine3A;

use crate::convert;
use crate::msg::{Point, Pose, TfMessage};

/// Each frame's pose in its parent frame.
#[derive(Debug, Clone, Default)]
pub struct StaticTree {
    parent: HashMap<String, (String, Affine3A)>,
}

/// A frame name without the leading slash tf2 ignores.
fn frame(name: &str) -> &str {
    name.trim_start_matches('/')
}

impl StaticTree {
    /// Adds a message's transforms (a later one for the same child replaces the earlier).
    /// A malformed transform (NaN, not a unit quaternion) is an error naming its frames;
    /// the others are kept.
    pub fn add(&mut self, m: &TfMessage) -> Result<(), String> {
        let mut bad = Vec::new();
        for t in &m.transforms {
            let pose = Pose {
                position: Point {
                    x: t.transform.translation.x,
                    y: t.transform.translation.y,
                    z: t.transform.translation.z,
                },
                orientation: t.transform.rotation,
            };
            let what = format!("transform {} -> {}", t.header.frame_id, t.child_frame_id);
            match convert::pose(&pose, &what) {
                Ok(a) => {
                    self.parent.insert(
                        frame(&t.child_frame_id).to_string(),
                        (frame(&t.header.frame_id).to_string(), a),
                    );
                }
                Err(e) => bad.push(e),
            }
        }
        if bad.is_empty() {
            Ok(())
        } else {
            Err(bad.join("; "))
        }
    }

    /// `child`'s pose in `ancestor` (the transform that maps `child` coordinates into
    /// `ancestor`'s), composed along the chain of parents; `None` when `child` does not
    /// lead to `ancestor`.
    pub fn lookup(&self, ancestor: &str, child: &str) -> Option<Affine3A> {
        let (ancestor, mut at) = (frame(ancestor), frame(child));
        let mut t = Affine3A::IDENTITY;
        for _ in 0..64 {
            if at == ancestor {
                return Some(t);
            }
            let (parent, in_parent) = self.parent.get(at)?;
            t = *in_parent * t;
            at = parent;
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Header, Transform, TransformStamped};
    use embodied_diffusion::glam::{Quat, Vec3};

    fn stamped(parent: &str, child: &str, t: Vec3, q: Quat) -> TransformStamped {
        TransformStamped {
            header: Header {
                frame_id: parent.into(),
                ..Default::default()
            },
            child_frame_id: child.into(),
            transform: Transform {
                translation: t.into(),
                rotation: q.into(),
            },
        }
    }

    /// base_link -> camera_link (0.2 m ahead, 0.3 m up) -> optical frame (the REP 103
    /// optical rotation): a point 1 m along the optical z axis is 1 m ahead of the camera.
    #[test]
    fn a_chain_of_static_transforms_composes_from_child_to_ancestor() {
        let optical = Quat::from_mat3(&embodied_diffusion::geometry::camera::optical_to_body());
        let mut tree = StaticTree::default();
        tree.add(&TfMessage {
            transforms: vec![
                stamped(
                    "base_link",
                    "camera_link",
                    Vec3::new(0.2, 0.0, 0.3),
                    Quat::IDENTITY,
                ),
                stamped("camera_link", "/camera_optical", Vec3::ZERO, optical),
            ],
        })
        .unwrap();
        let t = tree.lookup("/base_link", "camera_optical").unwrap();
        let p = t.transform_point3(Vec3::new(0.0, 0.0, 1.0));
        assert!((p - Vec3::new(1.2, 0.0, 0.3)).length() < 1e-5, "{p}");
        assert!(tree.lookup("base_link", "nowhere").is_none());
        assert!(tree.lookup("odom", "camera_optical").is_none());
        assert_eq!(
            tree.lookup("base_link", "base_link"),
            Some(Affine3A::IDENTITY)
        );
        let mut nan = stamped("base_link", "x", Vec3::ZERO, Quat::IDENTITY);
        nan.transform.translation.x = f64::NAN;
        let e = tree
            .add(&TfMessage {
                transforms: vec![nan],
            })
            .unwrap_err();
        assert!(e.contains("base_link -> x"), "{e}");
    }
}
