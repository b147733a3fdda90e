//! Obstacle memory: the obstacle points of every frame of an episode, in the world frame,
//! one per 5 cm voxel. The camera sees 70 degrees ahead; after a turn the box beside the
//! body is out of view, and a path scored on the current frame alone grazes it. A robot
//! registers its frames by odometry (the navigator's pose input).

use std::collections::HashSet;

use glam::{Affine3A, Vec3};

/// Remembered obstacle points (world frame).
#[derive(Debug, Clone, Default)]
pub struct ObstacleMemory {
    points: Vec<Vec3>,
    voxels: HashSet<[i32; 3]>,
}

/// Edge of the voxels that keep one point each (metres).
const VOXEL_M: f32 = 0.05;

impl ObstacleMemory {
    /// Forgets every point (a new map: odometry was reset, or the robot was moved).
    pub fn clear(&mut self) {
        self.points.clear();
        self.voxels.clear();
    }

    /// Adds a frame's obstacle points (base frame, `base_to_world` its pose).
    pub fn add<'a>(
        &mut self,
        points: impl IntoIterator<Item = &'a Vec3>,
        base_to_world: &Affine3A,
    ) {
        for &p in points {
            let w = base_to_world.transform_point3(p);
            let key = (w / VOXEL_M).floor().as_ivec3().to_array();
            if self.voxels.insert(key) {
                self.points.push(w);
            }
        }
    }

    /// How many points (voxels) are remembered.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether nothing is remembered.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The remembered points within `radius` (horizontally) of `centre` (world), in the
    /// base frame of `base_to_world`: only what a path from there can reach is scored.
    pub fn near(&self, centre: Vec3, radius: f32, base_to_world: &Affine3A) -> Vec<Vec3> {
        let to_base = base_to_world.inverse();
        let r2 = radius * radius;
        self.points
            .iter()
            .filter(|p| p.truncate().distance_squared(centre.truncate()) <= r2)
            .map(|&p| to_base.transform_point3(p))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_are_kept_once_per_voxel_and_come_back_in_the_base_frame() {
        let mut m = ObstacleMemory::default();
        let pose = Affine3A::from_rotation_translation(
            glam::Quat::from_rotation_z(std::f32::consts::FRAC_PI_2),
            Vec3::new(1.02, 2.0, 0.0),
        );
        // About 1 m ahead of a robot at (1.02, 2) facing +y: world (1.04, 3.02).
        let ahead = [Vec3::new(1.02, -0.02, 0.22), Vec3::new(1.03, -0.01, 0.23)];
        m.add(&ahead, &pose);
        assert_eq!(m.len(), 1, "two points in one voxel");
        let expected = Vec3::new(1.04, 3.02, 0.22);
        assert!((m.points[0] - expected).length() < 1e-5, "{}", m.points[0]);
        m.add(&[Vec3::new(1.02, 0.1, 0.22)], &pose);
        assert_eq!(m.len(), 2, "the next voxel");
        // Seen again from the origin facing +x.
        let home = Affine3A::IDENTITY;
        let b = m.near(Vec3::ZERO, 5.0, &home);
        assert_eq!(b.len(), 2);
        assert!((b[0] - expected).length() < 1e-5);
        assert!(
            m.near(Vec3::ZERO, 3.0, &home).is_empty(),
            "beyond the radius"
        );
    }
}
