//! Recent odometry, so that a frame is registered with the pose at its own stamp: a robot
//! turning at 1.5 rad/s turns 0.15 rad between a 10 Hz frame and the next odometry message,
//! which puts an obstacle 2 m away 0.3 m off where it is.

use std::collections::VecDeque;

use embodied_diffusion::glam::Affine3A;

/// Odometry messages of the last few seconds, oldest first, by stamp (nanoseconds).
#[derive(Debug, Clone)]
pub struct OdometryHistory {
    poses: VecDeque<(i64, Affine3A)>,
    /// How much history is kept (nanoseconds).
    keep_ns: i64,
}

impl Default for OdometryHistory {
    /// The node's: the last [`KEEP_NS`].
    fn default() -> Self {
        OdometryHistory {
            poses: VecDeque::new(),
            keep_ns: KEEP_NS,
        }
    }
}

/// How much history the node keeps (nanoseconds).
const KEEP_NS: i64 = 3_000_000_000;

impl OdometryHistory {
    /// A history that keeps every pose (a whole recording, `bag`).
    pub fn unbounded() -> Self {
        OdometryHistory {
            poses: VecDeque::new(),
            keep_ns: i64::MAX,
        }
    }

    /// Adds a pose; a stamp older than the newest (a restarted source) starts over.
    pub fn push(&mut self, stamp_ns: i64, pose: Affine3A) {
        if self.poses.back().is_some_and(|&(t, _)| stamp_ns < t) {
            self.poses.clear();
        }
        self.poses.push_back((stamp_ns, pose));
        while self
            .poses
            .front()
            .is_some_and(|&(t, _)| stamp_ns.saturating_sub(t) > self.keep_ns)
        {
            self.poses.pop_front();
        }
    }

    /// The newest pose.
    pub fn latest(&self) -> Option<Affine3A> {
        self.poses.back().map(|&(_, p)| p)
    }

    /// The pose at `stamp_ns`: interpolated between the two poses around it (translation
    /// linearly, rotation by slerp), the nearest end when it lies outside the history.
    pub fn at(&self, stamp_ns: i64) -> Option<Affine3A> {
        let after = self.poses.iter().position(|&(t, _)| t >= stamp_ns);
        match after {
            None => self.latest(),
            Some(0) => self.poses.front().map(|&(_, p)| p),
            Some(i) => {
                let (t0, a) = self.poses[i - 1];
                let (t1, b) = self.poses[i];
                let f = ((stamp_ns - t0) as f64 / (t1 - t0).max(1) as f64) as f32;
                let (_, qa, ta) = a.to_scale_rotation_translation();
                let (_, qb, tb) = b.to_scale_rotation_translation();
                Some(Affine3A::from_rotation_translation(
                    qa.slerp(qb, f),
                    ta.lerp(tb, f),
                ))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embodied_diffusion::glam::{Quat, Vec3};

    fn pose(x: f32, yaw: f32) -> Affine3A {
        Affine3A::from_rotation_translation(Quat::from_rotation_z(yaw), Vec3::new(x, 0.0, 0.0))
    }

    #[test]
    fn a_stamp_between_two_poses_gets_the_pose_between_them() {
        let mut h = OdometryHistory::default();
        assert!(h.at(0).is_none());
        h.push(1_000, pose(0.0, 0.0));
        h.push(2_000, pose(1.0, 0.4));
        let mid = h.at(1_500).unwrap();
        assert!((Vec3::from(mid.translation) - Vec3::new(0.5, 0.0, 0.0)).length() < 1e-5);
        let yaw = mid.matrix3.x_axis.y.atan2(mid.matrix3.x_axis.x);
        assert!((yaw - 0.2).abs() < 1e-5, "{yaw}");
        assert_eq!(h.at(500), Some(pose(0.0, 0.0)), "before: the oldest");
        assert_eq!(h.at(9_000), Some(pose(1.0, 0.4)), "after: the newest");
        // Old poses go; a stamp from the past starts over.
        h.push(2_000 + KEEP_NS, pose(2.0, 0.0));
        assert_eq!(h.at(0), Some(pose(1.0, 0.4)));
        h.push(5, pose(7.0, 0.0));
        assert_eq!(h.at(0), Some(pose(7.0, 0.0)));
    }
}
