//! Robot motion: a unicycle with speed and turn-rate limits (ugv) and a holonomic body with a
//! speed limit at constant flight height (uav), each tracking a world path by pursuing a
//! point a fixed distance ahead along it.

use embodied_diffusion::geometry::Mobility;
use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};

/// Where the robot is: its camera position (x, y, camera height) and heading.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RobotPose {
    pub position: Vec3,
    pub yaw: f32,
}

/// Motion limits and the tracker's look-ahead.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MotionLimits {
    /// Metres per second.
    pub speed: f32,
    /// Radians per second (ugv turning; uav yawing toward its motion).
    pub turn_rate: f32,
    /// Pursuit point distance ahead along the path (metres).
    pub lookahead: f32,
}

impl MotionLimits {
    pub fn for_mobility(m: Mobility) -> MotionLimits {
        match m {
            Mobility::Ground => MotionLimits {
                speed: 0.5,
                turn_rate: 1.5,
                lookahead: 0.5,
            },
            Mobility::Aerial => MotionLimits {
                speed: 0.8,
                turn_rate: 2.0,
                lookahead: 0.6,
            },
        }
    }
}

fn wrap_angle(a: f32) -> f32 {
    let t = std::f32::consts::TAU;
    (a + std::f32::consts::PI).rem_euclid(t) - std::f32::consts::PI
}

impl RobotPose {
    /// The method's camera state [x, y, z, roll, pitch, yaw] for a level body with the
    /// camera pitched down by `pitch`.
    pub fn camera_state(&self, pitch: f32) -> [f32; 6] {
        [
            self.position.x,
            self.position.y,
            self.position.z,
            0.0,
            pitch,
            self.yaw,
        ]
    }

    /// One integration step of `dt` seconds toward `target` (world; only x, y are used).
    pub fn step_toward(&mut self, target: Vec2, dt: f32, mobility: Mobility, l: &MotionLimits) {
        let to = target - self.position.truncate();
        let distance = to.length();
        match mobility {
            Mobility::Ground => {
                // Unicycle: turn toward the target at most turn_rate; drive forward only, slower
                // the larger the heading error, and stop at the target.
                let error = if distance > 1e-4 {
                    wrap_angle(to.y.atan2(to.x) - self.yaw)
                } else {
                    0.0
                };
                let w = (2.5 * error).clamp(-l.turn_rate, l.turn_rate);
                let v = (l.speed * error.cos().max(0.0)).min(distance / dt);
                self.yaw = wrap_angle(self.yaw + w * dt);
                self.position.x += v * self.yaw.cos() * dt;
                self.position.y += v * self.yaw.sin() * dt;
            }
            Mobility::Aerial => {
                // Holonomic at constant height; the camera yaws toward the motion.
                if distance > 1e-4 {
                    let v = l.speed.min(distance / dt);
                    let d = to / distance * v * dt;
                    self.position.x += d.x;
                    self.position.y += d.y;
                    let error = wrap_angle(to.y.atan2(to.x) - self.yaw);
                    self.yaw =
                        wrap_angle(self.yaw + error.clamp(-l.turn_rate * dt, l.turn_rate * dt));
                }
            }
        }
    }

    /// Turns in place toward `target` for `dt` (no usable path: look for one).
    pub fn turn_toward(&mut self, target: Vec2, dt: f32, l: &MotionLimits) {
        let to = target - self.position.truncate();
        let error = wrap_angle(to.y.atan2(to.x) - self.yaw);
        self.yaw = wrap_angle(self.yaw + error.clamp(-l.turn_rate * dt, l.turn_rate * dt));
    }
}

/// The point `lookahead` metres past the path point nearest to `at`, along the polyline
/// (x, y); the last point when the path ends sooner. `None` for an empty path.
pub fn pursuit_point(path: &[Vec2], at: Vec2, lookahead: f32) -> Option<Vec2> {
    let (&first, rest) = path.split_first()?;
    if rest.is_empty() {
        return Some(first);
    }
    // Nearest point on the polyline: segment index and arc length to it.
    let (mut best, mut best_s, mut s) = (f32::INFINITY, 0.0f32, 0.0f32);
    for w in path.windows(2) {
        let (a, b) = (w[0], w[1]);
        let ab = b - a;
        let len = ab.length();
        let t = if len > 1e-6 {
            ((at - a).dot(ab) / (len * len)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let d = at.distance(a + ab * t);
        if d < best {
            (best, best_s) = (d, s + t * len);
        }
        s += len;
    }
    let target = best_s + lookahead;
    let mut s = 0.0f32;
    for w in path.windows(2) {
        let len = w[0].distance(w[1]);
        if s + len >= target && len > 1e-6 {
            return Some(w[0] + (w[1] - w[0]) * ((target - s) / len));
        }
        s += len;
    }
    path.last().copied()
}

/// Length of a polyline.
pub fn path_length(points: &[Vec3]) -> f32 {
    points.windows(2).map(|w| w[0].distance(w[1])).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unicycle_respects_its_limits_and_reaches_a_target_behind_it() {
        let l = MotionLimits::for_mobility(Mobility::Ground);
        let mut p = RobotPose {
            position: Vec3::new(0.0, 0.0, 0.3),
            yaw: 0.0,
        };
        let target = Vec2::new(-2.0, 0.5);
        let dt = 0.05;
        for _ in 0..400 {
            let before = p;
            p.step_toward(target, dt, Mobility::Ground, &l);
            assert!(
                p.position.truncate().distance(before.position.truncate()) <= l.speed * dt + 1e-5
            );
            assert!(wrap_angle(p.yaw - before.yaw).abs() <= l.turn_rate * dt + 1e-5);
            // A unicycle never moves sideways.
            let d = p.position.truncate() - before.position.truncate();
            if d.length() > 1e-6 {
                assert!(d.normalize().dot(Vec2::new(p.yaw.cos(), p.yaw.sin())) > 0.999);
            }
        }
        assert!(
            p.position.truncate().distance(target) < 0.05,
            "ended at {:?}",
            p.position
        );
        assert_eq!(p.position.z, 0.3);
    }

    #[test]
    fn holonomic_body_moves_sideways_at_its_speed_limit() {
        let l = MotionLimits::for_mobility(Mobility::Aerial);
        let mut p = RobotPose {
            position: Vec3::new(0.0, 0.0, 1.2),
            yaw: 0.0,
        };
        p.step_toward(Vec2::new(0.0, 5.0), 0.1, Mobility::Aerial, &l);
        assert!((p.position.y - l.speed * 0.1).abs() < 1e-5 && p.position.x.abs() < 1e-6);
        assert!(
            (p.yaw - l.turn_rate * 0.1).abs() < 1e-5,
            "yaws toward the motion at the turn-rate limit"
        );
        assert_eq!(p.position.z, 1.2);
    }

    #[test]
    fn pursuit_point_walks_along_the_path() {
        let path = [
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(1.0, 1.0),
        ];
        assert_eq!(
            pursuit_point(&path, Vec2::new(0.2, 0.1), 0.5),
            Some(Vec2::new(0.7, 0.0))
        );
        let p = pursuit_point(&path, Vec2::new(0.9, 0.0), 0.5).unwrap();
        assert!(p.distance(Vec2::new(1.0, 0.4)) < 1e-5, "{p}");
        assert_eq!(
            pursuit_point(&path, Vec2::new(1.0, 0.9), 2.0),
            Some(Vec2::new(1.0, 1.0))
        );
        assert_eq!(pursuit_point(&[], Vec2::ZERO, 1.0), None);
    }
}
