//! Embodiments: body size, how they move, and where their camera sits, with pose sampling.

use embodied_diffusion::geometry::Mobility;
use rand::Rng;
use rand_distr::{Distribution, Normal};

use crate::scene::Scene;
use crate::Error;

/// A robot body and its camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Embodiment {
    pub name: &'static str,
    pub mobility: Mobility,
    /// Body radius (metres).
    pub radius: f32,
    /// Ground robots: the body spans heights [0.05, body_height]. Drones: the body spans
    /// the flight height (the camera's) plus or minus body_height / 2.
    pub body_height: f32,
    /// Camera height range (uniform), metres.
    pub camera_height: (f32, f32),
    /// Camera height jitter (standard deviation) on top of the range.
    pub height_jitter: f32,
    /// Pitch mean and standard deviation (radians, positive looks down).
    pub pitch: (f32, f32),
    pub roll_sd: f32,
    pub yaw_sd: f32,
}

pub const EMBODIMENTS: [&str; 2] = ["ugv", "uav"];

impl Embodiment {
    /// `ugv` (quadruped: camera at about 0.3 m, cannot climb) or `uav` (drone, flight height
    /// 1.0-1.5 m).
    pub fn named(name: &str) -> Result<Embodiment, Error> {
        match name {
            "ugv" => Ok(Embodiment {
                name: "ugv",
                mobility: Mobility::Ground,
                radius: 0.25,
                body_height: 0.4,
                camera_height: (0.3, 0.3),
                height_jitter: 0.02,
                pitch: (0.12, 0.04),
                roll_sd: 0.02,
                yaw_sd: 0.15,
            }),
            "uav" => Ok(Embodiment {
                name: "uav",
                mobility: Mobility::Aerial,
                radius: 0.25,
                body_height: 0.3,
                camera_height: (1.0, 1.5),
                height_jitter: 0.0,
                pitch: (0.05, 0.05),
                roll_sd: 0.04,
                yaw_sd: 0.15,
            }),
            other => Err(Error::Invalid(format!(
                "unknown embodiment `{other}`; known: {}",
                EMBODIMENTS.join(", ")
            ))),
        }
    }

    /// Index in [`EMBODIMENTS`] (stored in datasets).
    pub fn index(&self) -> u8 {
        EMBODIMENTS
            .iter()
            .position(|n| *n == self.name)
            .expect("built-in") as u8
    }

    /// The body's height band [z0, z1] when the camera is at height `camera_z`.
    pub fn body_band(&self, camera_z: f32) -> (f32, f32) {
        match self.mobility {
            Mobility::Ground => (0.05, self.body_height),
            Mobility::Aerial => (
                camera_z - 0.5 * self.body_height,
                camera_z + 0.5 * self.body_height,
            ),
        }
    }

    /// The rest of a camera pose at (x, y): height, roll, pitch and a heading spread by
    /// `yaw_sd`, drawn in this order (a dataset's bytes depend on it).
    fn pose_at(&self, x: f32, y: f32, yaw_sd: f32, rng: &mut impl Rng) -> [f32; 6] {
        let n = |sd: f32| Normal::new(0.0f32, sd.max(1e-9)).expect("positive sd");
        let z = if self.camera_height.0 < self.camera_height.1 {
            rng.random_range(self.camera_height.0..self.camera_height.1)
        } else {
            self.camera_height.0
        } + n(self.height_jitter).sample(rng);
        [
            x,
            y,
            z,
            n(self.roll_sd).sample(rng),
            self.pitch.0 + n(self.pitch.1).sample(rng),
            n(yaw_sd).sample(rng),
        ]
    }

    /// A camera pose [x, y, z, roll, pitch, yaw] near the scene's start, looking down the
    /// room, with realistic jitter; the body fits where it stands.
    pub fn sample_pose(&self, scene: &Scene, rng: &mut impl Rng) -> [f32; 6] {
        for _ in 0..32 {
            let x = rng.random_range(-0.4..0.4f32);
            let y = rng.random_range(-0.4..0.4f32) * (scene.room.max.y - 0.5).clamp(0.0, 1.0);
            let pose = self.pose_at(x, y, self.yaw_sd, rng);
            let (z0, z1) = self.body_band(pose[2]);
            if scene.body_stands(glam::Vec2::new(x, y), self.radius, z0, z1) {
                return pose;
            }
        }
        [0.0, 0.0, self.camera_height.0, 0.0, self.pitch.0, 0.0]
    }

    /// A camera pose anywhere along the route, where a robot in closed loop finds itself:
    /// x from the start area to [`ROAM_END_M`] before the far wall, y across the room, the
    /// heading spread by [`ROAM_YAW_SD`] (scans turn the robot well off the room's axis), the
    /// body keeping [`ROAM_CLEARANCE_M`] beyond its radius. Frames from the start alone
    /// never show a barrier from up close, where the loop spends most of its time.
    /// Falls back to [`Embodiment::sample_pose`] when no drawn position fits.
    pub fn sample_roaming_pose(&self, scene: &Scene, rng: &mut impl Rng) -> [f32; 6] {
        let room = &scene.room;
        let (x0, x1) = (-0.4f32, (room.max.x - ROAM_END_M).max(0.0));
        let keep = self.radius + ROAM_CLEARANCE_M;
        let (y0, y1) = (room.min.y + keep, room.max.y - keep);
        for _ in 0..32 {
            let x = rng.random_range(x0..=x1);
            let y = if y0 < y1 {
                rng.random_range(y0..y1)
            } else {
                0.0
            };
            let pose = self.pose_at(x, y, ROAM_YAW_SD, rng);
            let (z0, z1) = self.body_band(pose[2]);
            if scene.body_stands(glam::Vec2::new(x, y), keep, z0, z1) {
                return pose;
            }
        }
        self.sample_pose(scene, rng)
    }
}

/// Roaming poses ([`Embodiment::sample_roaming_pose`]) stop this far before the far wall,
/// so that a frame still looks down a route toward a distant goal.
pub const ROAM_END_M: f32 = 1.5;
/// Standard deviation of a roaming pose's heading (radians, about 34 degrees).
pub const ROAM_YAW_SD: f32 = 0.6;
/// A roaming pose keeps the body this far (metres) beyond its radius from every solid: the
/// loop's planner keeps a 0.1 m margin.
pub const ROAM_CLEARANCE_M: f32 = 0.1;
