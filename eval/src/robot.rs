//! Robot motion: a unicycle with speed and turn-rate limits (ugv) and a holonomic body with a
//! speed limit at constant flight height (uav), each tracking a world path by pursuing a
//! point a fixed distance ahead along it.

use embodied_diffusion::geometry::Mobility;
use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};
use std::f32::consts::FRAC_1_SQRT_2;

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
    /// Shortest look-ahead of the corner-keeping tracker (metres).
    pub min_lookahead: f32,
    /// How far the corner-keeping tracker's chord may pass from a path vertex (metres).
    pub corner_tolerance: f32,
}

impl MotionLimits {
    pub fn for_mobility(m: Mobility) -> MotionLimits {
        match m {
            Mobility::Ground => MotionLimits {
                speed: 0.5,
                turn_rate: 1.5,
                lookahead: 0.5,
                min_lookahead: 0.15,
                corner_tolerance: 0.03,
            },
            Mobility::Aerial => MotionLimits {
                speed: 0.8,
                turn_rate: 2.0,
                lookahead: 0.6,
                min_lookahead: 0.15,
                corner_tolerance: 0.03,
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
                // the larger the heading error, not at all beyond 45 degrees (turn first: a
                // body that drives while it turns sweeps toward what it faces), and stop at
                // the target.
                let error = if distance > 1e-4 {
                    wrap_angle(to.y.atan2(to.x) - self.yaw)
                } else {
                    0.0
                };
                let w = (2.5 * error).clamp(-l.turn_rate, l.turn_rate);
                let aligned =
                    ((error.cos() - FRAC_1_SQRT_2) / (1.0 - FRAC_1_SQRT_2)).clamp(0.0, 1.0);
                let v = (l.speed * aligned).min(distance / dt);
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
    let (nearest, _) = nearest_on_path(path, at)?;
    Some(point_at(path, nearest + lookahead))
}

/// Like [`pursuit_point`], but the look-ahead shrinks (down to `min_lookahead`) until the
/// straight chord from `at` to the pursuit point passes within `tolerance` of every path
/// vertex it cuts off. A body that heads straight for its pursuit point then stays near
/// the path at corners instead of cutting them by up to the look-ahead; on straight legs it
/// pursues the full distance.
pub fn tight_pursuit_point(
    path: &[Vec2],
    at: Vec2,
    lookahead: f32,
    min_lookahead: f32,
    tolerance: f32,
) -> Option<Vec2> {
    let (nearest, vertex_s) = nearest_on_path(path, at)?;
    let steps = 16;
    for k in 0..=steps {
        let l = lookahead - (lookahead - min_lookahead).max(0.0) * k as f32 / steps as f32;
        let target = point_at(path, nearest + l);
        let cut_off = vertex_s
            .iter()
            .zip(path)
            .filter(|(&s, _)| s > nearest && s < nearest + l);
        if cut_off
            .map(|(_, &v)| distance_to_segment(v, at, target))
            .all(|d| d <= tolerance)
        {
            return Some(target);
        }
    }
    Some(point_at(path, nearest + min_lookahead))
}

fn distance_to_segment(p: Vec2, a: Vec2, b: Vec2) -> f32 {
    let ab = b - a;
    let t = if ab.length_squared() > 1e-12 {
        ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    p.distance(a + ab * t)
}

/// The arc length of the path point nearest to `at`, and the arc length of every vertex;
/// `None` for an empty path.
fn nearest_on_path(path: &[Vec2], at: Vec2) -> Option<(f32, Vec<f32>)> {
    let first = *path.first()?;
    let mut vertex_s = vec![0.0f32];
    let (mut best, mut best_s, mut s) = (at.distance(first), 0.0f32, 0.0f32);
    for w in path.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = a.distance(b);
        let t = if len > 1e-6 {
            ((at - a).dot(b - a) / (len * len)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let d = at.distance(a + (b - a) * t);
        if d < best {
            (best, best_s) = (d, s + t * len);
        }
        s += len;
        vertex_s.push(s);
    }
    Some((best_s, vertex_s))
}

/// The point at arc length `target` along the polyline, its last point past the end.
fn point_at(path: &[Vec2], target: f32) -> Vec2 {
    let mut s = 0.0f32;
    for w in path.windows(2) {
        let len = w[0].distance(w[1]);
        if s + len >= target && len > 1e-6 {
            return w[0] + (w[1] - w[0]) * ((target - s) / len).max(0.0);
        }
        s += len;
    }
    *path.last().expect("non-empty")
}

/// The first `length` metres of a polyline (all of it when shorter).
pub fn truncate_polyline(points: &[Vec3], length: f32) -> Vec<Vec3> {
    let mut out: Vec<Vec3> = points.first().copied().into_iter().collect();
    let mut s = 0.0f32;
    for w in points.windows(2) {
        let l = w[0].distance(w[1]);
        if s + l >= length {
            if l > 1e-6 && length > s {
                out.push(w[0].lerp(w[1], (length - s) / l));
            }
            return out;
        }
        s += l;
        out.push(w[1]);
    }
    out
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

    #[test]
    fn corner_keeping_pursuit_shrinks_its_lookahead_at_corners_only() {
        let path = [
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(1.0, 1.0),
        ];
        // On the straight leg, far from the corner: the full look-ahead.
        let at = Vec2::new(0.1, 0.0);
        assert_eq!(
            tight_pursuit_point(&path, at, 0.5, 0.15, 0.03),
            pursuit_point(&path, at, 0.5)
        );
        // Just before the corner: plain pursuit aims past it (its chord passes 0.17 m from
        // the corner); the corner-keeping point keeps the chord within the tolerance.
        let at = Vec2::new(0.8, 0.0);
        let loose = pursuit_point(&path, at, 0.5).unwrap();
        assert!(distance_to_segment(Vec2::new(1.0, 0.0), at, loose) > 0.15);
        let tight = tight_pursuit_point(&path, at, 0.5, 0.15, 0.03).unwrap();
        assert!(
            distance_to_segment(Vec2::new(1.0, 0.0), at, tight) <= 0.03,
            "{tight}"
        );
        assert!(
            tight.distance(at) >= 0.15 - 1e-5,
            "at least the shortest look-ahead"
        );
        assert_eq!(tight_pursuit_point(&[], at, 0.5, 0.15, 0.03), None);
    }

    #[test]
    fn truncation_keeps_the_first_metres_of_a_path() {
        let p = [
            Vec3::ZERO,
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(1.0, 2.0, 0.0),
        ];
        let t = truncate_polyline(&p, 1.5);
        assert_eq!(t, vec![p[0], p[1], Vec3::new(1.0, 0.5, 0.0)]);
        assert_eq!(truncate_polyline(&p, 10.0), p.to_vec());
        assert_eq!(truncate_polyline(&p, 0.0), vec![p[0]]);
        assert!((path_length(&truncate_polyline(&p, 2.2)) - 2.2).abs() < 1e-5);
    }
}
