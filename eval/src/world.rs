//! One scenario: a generated scene, the robot's start, the goal (a world position), and the
//! obstacle clearance that decides collisions.

use embodied_diffusion_scenes::{generate, Embodiment, Scene, SceneKind};
use glam::{Vec2, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub use crate::clearance::{
    clearance, footprint_distance, hazard_distance, keep_out_clearance, on_floor,
};
use crate::reach::{Reachability, GRID_CELL_M};
use crate::robot::RobotPose;

/// Clearance beyond the body radius that a route from start to goal must keep on the true
/// geometry for a scenario to be accepted (metres).
pub const REACHABLE_MARGIN: f32 = 0.05;
use crate::Error;

/// A scene with a start and a goal for one embodiment.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// The suite's name for it (e.g. "G", "2G").
    pub name: String,
    pub seed: u64,
    pub embodiment: Embodiment,
    pub scene: Scene,
    pub start: RobotPose,
    /// World position; z is the floor (ugv) or the flight height (uav).
    pub goal: Vec3,
}

impl Scenario {
    /// The scene of (kind, seed); the robot starts near x = 0 facing +x (the generators keep
    /// that area clear), the goal lies 0.8 m before the far wall where the body fits and
    /// can get to (a route that keeps [`REACHABLE_MARGIN`] exists), its lateral position
    /// drawn from the seed. Drones fly at 1.2 m.
    pub fn new(
        name: &str,
        kind: SceneKind,
        seed: u64,
        embodiment: &str,
    ) -> Result<Scenario, Error> {
        let e = Embodiment::named(embodiment)?;
        let scene = generate(kind, seed);
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xE7A1_0000 ^ (e.index() as u64) << 40);
        let height = match e.mobility {
            embodied_diffusion::geometry::Mobility::Ground => e.camera_height.0,
            embodied_diffusion::geometry::Mobility::Aerial => 1.2,
        };
        let band = e.body_band(height);
        let r = &scene.room;
        let start_y = rng
            .random_range(-0.3..0.3f32)
            .clamp(r.min.y + e.radius + 0.1, r.max.y - e.radius - 0.1);
        let start = RobotPose {
            position: Vec3::new(0.0, start_y, height),
            yaw: 0.0,
        };
        let goal_x = r.max.x - 0.8;
        let margin = e.radius + 0.25;
        let routes = Reachability::new(&scene, band, GRID_CELL_M);
        let mut goal_y = None;
        for _ in 0..64 {
            let y = rng
                .random_range((r.min.y + margin)..(r.max.y - margin).max(r.min.y + margin + 1e-3));
            let at = Vec2::new(goal_x, y);
            // Free, and reachable from the start by the body with a margin (on the true
            // geometry: the oracle's grid), so that no episode is impossible.
            if scene.body_stands(at, e.radius + 0.1, band.0, band.1)
                && routes.reachable(start.position.truncate(), at, e.radius + REACHABLE_MARGIN)
            {
                goal_y = Some(y);
                break;
            }
        }
        let goal_y = goal_y.ok_or_else(|| Error(format!("scenario {name} ({} seed {seed}): no goal position near the far wall that {embodiment} can reach with a {REACHABLE_MARGIN} m margin; try another seed", kind.name())))?;
        let goal = Vec3::new(
            goal_x,
            goal_y,
            match e.mobility {
                embodied_diffusion::geometry::Mobility::Ground => 0.0,
                _ => height,
            },
        );
        Ok(Scenario {
            name: name.to_string(),
            seed,
            embodiment: e,
            scene,
            start,
            goal,
        })
    }

    /// Whether the body at `pose` has entered a floor hazard: a body on the floor within its
    /// radius of one (the judge's `Hazard`; the Python simulator asks the same).
    pub fn in_hazard(&self, pose: &RobotPose) -> bool {
        on_floor(self.body_band(pose))
            && hazard_distance(&self.scene, pose.position.truncate()) < self.embodiment.radius
    }

    /// The body's height band for a robot pose (its z is the camera height).
    pub fn body_band(&self, pose: &RobotPose) -> (f32, f32) {
        self.embodiment.body_band(pose.position.z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embodied_diffusion_scenes::scene::{Class, Obb};

    #[test]
    fn footprint_distance_is_signed_and_respects_rotation() {
        let b = Obb::new(Vec3::new(2.0, 0.0, 0.5), Vec3::new(1.0, 0.5, 0.5), 0.0);
        assert!((footprint_distance(&b, Vec2::new(4.0, 0.0)) - 1.0).abs() < 1e-6);
        assert!((footprint_distance(&b, Vec2::new(2.0, 0.0)) + 0.5).abs() < 1e-6);
        assert!((footprint_distance(&b, Vec2::new(4.0, 1.5)) - 2f32.sqrt()).abs() < 1e-5);
        let r = Obb::new(
            Vec3::new(0.0, 0.0, 0.5),
            Vec3::new(1.0, 0.1, 0.5),
            std::f32::consts::FRAC_PI_2,
        );
        // Rotated 90 degrees: long along y.
        assert!((footprint_distance(&r, Vec2::new(0.0, 1.5)) - 0.5).abs() < 1e-5);
        assert!((footprint_distance(&r, Vec2::new(0.6, 0.0)) - 0.5).abs() < 1e-5);
    }

    #[test]
    fn clearance_counts_only_solids_in_the_body_band() {
        let s = Scenario::new("G", SceneKind::Gate, 3, "ugv").unwrap();
        let gate_x = s
            .scene
            .solids
            .iter()
            .find(|o| o.class == Class::Gate)
            .unwrap()
            .shape
            .center
            .x;
        let window = s
            .scene
            .portals
            .iter()
            .find(|p| p.class == embodied_diffusion_scenes::scene::PortalClass::GateOpening)
            .unwrap()
            .shape;
        let passage = s
            .scene
            .portals
            .iter()
            .find(|p| p.class == embodied_diffusion_scenes::scene::PortalClass::Passage)
            .unwrap()
            .shape;
        let at = |p: &Obb| Vec2::new(gate_x, p.center.y);
        let ground = (0.05, 0.4);
        let flight = (1.05, 1.35);
        // The low passage is free for the ground robot, the elevated window for the drone;
        // each one's band hits the barrier in the other opening.
        assert!(
            clearance(&s.scene, at(&passage), ground) > 0.2,
            "ugv in the passage"
        );
        assert!(
            clearance(&s.scene, at(&window), ground) < 0.0,
            "ugv in the window (below it is a wall)"
        );
        assert!(
            clearance(&s.scene, at(&window), flight) > 0.2,
            "uav in the window"
        );
        assert!(
            clearance(&s.scene, at(&passage), flight) < 0.0,
            "uav in the passage (above it is a wall)"
        );
    }

    #[test]
    fn scenarios_are_seeded_and_goals_free() {
        for kind in [
            SceneKind::Gate,
            SceneKind::TwoGates,
            SceneKind::GateObstacle,
            SceneKind::Corridor,
            SceneKind::Room,
        ] {
            for e in ["ugv", "uav"] {
                for seed in 0..5 {
                    let a = Scenario::new("x", kind, seed, e).unwrap();
                    let b = Scenario::new("x", kind, seed, e).unwrap();
                    assert_eq!((a.start, a.goal), (b.start, b.goal));
                    let band = a.body_band(&a.start);
                    assert!(
                        clearance(&a.scene, a.goal.truncate(), band) > a.embodiment.radius,
                        "{kind:?} {e} {seed}: goal not free"
                    );
                    assert!(
                        clearance(&a.scene, a.start.position.truncate(), band)
                            > a.embodiment.radius,
                        "{kind:?} {e} {seed}: start not free"
                    );
                }
            }
        }
    }
}
