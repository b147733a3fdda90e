//! The tracking controller: from the robot's pose and the path it follows (or the heading it
//! scans toward) to a velocity command, for a unicycle (ground robots: forward speed and
//! turn rate) or a holonomic body at constant height (drones: planar velocity and yaw
//! rate). The same law drives the evaluation's simulated robots and the ROS 2 node's
//! `/cmd_vel`.

use glam::{Vec2, Vec3};
use std::f32::consts::FRAC_1_SQRT_2;

use crate::geometry::Mobility;

/// How the robot follows its path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "snake_case")
)]
pub enum Tracking {
    /// Pure pursuit at the full look-ahead: cuts corners by up to the look-ahead.
    Pursuit,
    /// Pursuit whose look-ahead shrinks at corners so that the chord stays within the
    /// corner tolerance of the path ([`tight_pursuit_point`]).
    #[default]
    CornerKeeping,
}

/// Motion limits and the tracker's look-ahead.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(deny_unknown_fields)
)]
pub struct MotionLimits {
    /// Metres per second.
    pub speed: f32,
    /// Radians per second (ground robots turning; drones yawing toward their motion).
    pub turn_rate: f32,
    /// Pursuit point distance ahead along the path (metres).
    pub lookahead: f32,
    /// Shortest look-ahead of the corner-keeping tracker (metres).
    pub min_lookahead: f32,
    /// How far the corner-keeping tracker's chord may pass from a path vertex (metres).
    pub corner_tolerance: f32,
}

impl MotionLimits {
    /// The limits the evaluation measured with: 0.5 m/s and 1.5 rad/s on the ground, 0.8 m/s
    /// and 2 rad/s in the air.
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

    /// Checks that every limit is a positive finite number (the look-aheads and tolerance
    /// non-negative).
    pub fn validate(&self) -> crate::Result<()> {
        let positive = [self.speed, self.turn_rate, self.lookahead];
        let non_negative = [self.min_lookahead, self.corner_tolerance];
        if positive.iter().any(|v| !(v.is_finite() && *v > 0.0))
            || non_negative.iter().any(|v| !(v.is_finite() && *v >= 0.0))
        {
            return Err(crate::Error::InvalidValue {
                what: "motion limits".into(),
                detail: format!(
                    "{self:?}: speed, turn_rate and lookahead must be positive, \
                     min_lookahead and corner_tolerance non-negative"
                ),
            });
        }
        Ok(())
    }
}

/// A velocity command in the robot's base frame (REP 103: x forward, y left, yaw
/// counter-clockwise), as `geometry_msgs/Twist` on `/cmd_vel` carries it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Velocity {
    /// Metres per second; a unicycle's y is always 0.
    pub linear: Vec2,
    /// Yaw rate, radians per second.
    pub angular: f32,
}

impl Velocity {
    /// Standing still.
    pub const ZERO: Velocity = Velocity {
        linear: Vec2::ZERO,
        angular: 0.0,
    };
}

/// An angle in (-pi, pi].
pub fn wrap_angle(a: f32) -> f32 {
    let t = std::f32::consts::TAU;
    (a + std::f32::consts::PI).rem_euclid(t) - std::f32::consts::PI
}

/// The command that moves a robot at `position` (world x, y) facing `yaw` toward `target`
/// over the next `dt` seconds.
///
/// Ground (unicycle): turn toward the target at up to `turn_rate`; drive forward only,
/// slower the larger the heading error, not at all beyond 45 degrees (a body that drives
/// while it turns sweeps toward what it faces), never past the target in one `dt`. The
/// command is meant to be integrated as turn first, then drive along the new heading.
///
/// Aerial (holonomic at constant height): fly straight at the target at up to `speed`
/// (never past it in one `dt`), yawing toward the motion at up to `turn_rate`.
pub fn drive_toward(
    position: Vec2,
    yaw: f32,
    target: Vec2,
    dt: f32,
    mobility: Mobility,
    l: &MotionLimits,
) -> Velocity {
    let to = target - position;
    let distance = to.length();
    match mobility {
        Mobility::Ground => {
            let error = if distance > 1e-4 {
                wrap_angle(to.y.atan2(to.x) - yaw)
            } else {
                0.0
            };
            let w = (2.5 * error).clamp(-l.turn_rate, l.turn_rate);
            let aligned = ((error.cos() - FRAC_1_SQRT_2) / (1.0 - FRAC_1_SQRT_2)).clamp(0.0, 1.0);
            let v = (l.speed * aligned).min(distance / dt);
            Velocity {
                linear: Vec2::new(v, 0.0),
                angular: w,
            }
        }
        Mobility::Aerial => {
            if distance <= 1e-4 {
                return Velocity::ZERO;
            }
            let v = l.speed.min(distance / dt);
            let world = to / distance * v;
            let error = wrap_angle(to.y.atan2(to.x) - yaw);
            Velocity {
                linear: Vec2::from_angle(-yaw).rotate(world),
                angular: error.clamp(-l.turn_rate * dt, l.turn_rate * dt) / dt,
            }
        }
    }
}

/// The command that turns a robot in place toward the heading `heading` (world, radians)
/// over the next `dt` seconds, at up to `turn_rate` (no usable path: look for one).
pub fn turn_toward(position: Vec2, yaw: f32, heading: f32, dt: f32, l: &MotionLimits) -> Velocity {
    let look = position + Vec2::new(heading.cos(), heading.sin());
    let to = look - position;
    let error = wrap_angle(to.y.atan2(to.x) - yaw);
    Velocity {
        linear: Vec2::ZERO,
        angular: error.clamp(-l.turn_rate * dt, l.turn_rate * dt) / dt,
    }
}

/// The point to steer at along `path` (world x, y) from `at`, by `tracking`.
pub fn tracking_point(
    path: &[Vec2],
    at: Vec2,
    tracking: Tracking,
    l: &MotionLimits,
) -> Option<Vec2> {
    match tracking {
        Tracking::Pursuit => pursuit_point(path, at, l.lookahead),
        Tracking::CornerKeeping => {
            tight_pursuit_point(path, at, l.lookahead, l.min_lookahead, l.corner_tolerance)
        }
    }
}

/// Whether the robot at `at` has passed the end of `path`: the path's nearest point to it
/// is the end, and the robot stands more than `tolerance` from it. A plan that arrives
/// after its frame (inference latency) can end behind a robot that kept moving; turning
/// back to reach its end would undo the progress, so the path is done instead.
pub fn passed_end(path: &[Vec2], at: Vec2, tolerance: f32) -> bool {
    let Some((nearest, vertex_s)) = nearest_on_path(path, at) else {
        return false;
    };
    let length = vertex_s[vertex_s.len() - 1];
    nearest >= length - 1e-4 && at.distance(path[path.len() - 1]) > tolerance
}

/// Whether the robot at `at` stands at the end of `path`: the path's nearest point to it
/// is the end, within `tolerance`.
pub fn at_end(path: &[Vec2], at: Vec2, tolerance: f32) -> bool {
    // The distance first: the nearest-point walk is asked only near the end.
    if path.last().is_none_or(|end| at.distance(*end) > tolerance) {
        return false;
    }
    nearest_on_path(path, at).is_some_and(|(nearest, s)| nearest >= s[s.len() - 1] - 1e-4)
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
    path[path.len() - 1]
}

/// The horizontal part of a world path, as the tracker follows it.
pub fn planar(path: &[Vec3]) -> Vec<Vec2> {
    path.iter().map(|p| p.truncate()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Integrates a command as a unicycle: turn, then drive along the new heading.
    fn unicycle(p: &mut Vec2, yaw: &mut f32, v: Velocity, dt: f32) {
        *yaw = wrap_angle(*yaw + v.angular * dt);
        *p += Vec2::from_angle(*yaw) * v.linear.x * dt;
    }

    #[test]
    fn the_unicycle_law_respects_its_limits_and_reaches_a_target_behind_it() {
        let l = MotionLimits::for_mobility(Mobility::Ground);
        let (mut p, mut yaw) = (Vec2::ZERO, 0.0f32);
        let target = Vec2::new(-2.0, 0.5);
        let dt = 0.05;
        for _ in 0..400 {
            let v = drive_toward(p, yaw, target, dt, Mobility::Ground, &l);
            assert!(v.linear.x >= 0.0 && v.linear.x <= l.speed && v.linear.y == 0.0);
            assert!(v.angular.abs() <= l.turn_rate + 1e-5);
            unicycle(&mut p, &mut yaw, v, dt);
        }
        assert!(p.distance(target) < 0.05, "ended at {p}");
        // Facing away: turn in place, no forward motion.
        let v = drive_toward(
            Vec2::ZERO,
            0.0,
            Vec2::new(-1.0, 0.0),
            dt,
            Mobility::Ground,
            &l,
        );
        assert_eq!(v.linear, Vec2::ZERO);
        assert!(v.angular.abs() == l.turn_rate);
    }

    #[test]
    fn the_holonomic_law_flies_sideways_in_the_base_frame_at_its_speed_limit() {
        let l = MotionLimits::for_mobility(Mobility::Aerial);
        // Facing +x, the target to the left (+y): the base frame's +y.
        let v = drive_toward(
            Vec2::ZERO,
            0.0,
            Vec2::new(0.0, 5.0),
            0.1,
            Mobility::Aerial,
            &l,
        );
        assert!(
            (v.linear - Vec2::new(0.0, l.speed)).length() < 1e-5,
            "{v:?}"
        );
        assert!(
            (v.angular - l.turn_rate).abs() < 1e-4,
            "yaws toward the motion"
        );
        // Facing +y, the same target straight ahead.
        let v = drive_toward(
            Vec2::ZERO,
            std::f32::consts::FRAC_PI_2,
            Vec2::new(0.0, 5.0),
            0.1,
            Mobility::Aerial,
            &l,
        );
        assert!(
            (v.linear - Vec2::new(l.speed, 0.0)).length() < 1e-5,
            "{v:?}"
        );
        assert!(v.angular.abs() < 1e-5);
        // Never past the target in one step.
        let v = drive_toward(
            Vec2::ZERO,
            0.0,
            Vec2::new(0.02, 0.0),
            0.1,
            Mobility::Aerial,
            &l,
        );
        assert!((v.linear.x * 0.1 - 0.02).abs() < 1e-6);
    }

    #[test]
    fn turning_in_place_is_rate_limited_and_stops_at_the_heading() {
        let l = MotionLimits::for_mobility(Mobility::Ground);
        let v = turn_toward(Vec2::ZERO, 0.0, 2.0, 0.05, &l);
        assert_eq!(v.linear, Vec2::ZERO);
        assert!((v.angular - l.turn_rate).abs() < 1e-5);
        let v = turn_toward(Vec2::ZERO, 0.0, -0.01, 0.05, &l);
        assert!((v.angular * 0.05 + 0.01).abs() < 1e-6, "{v:?}");
    }

    /// Beside the end of a path or past it: done; before it, or at the end: not.
    #[test]
    fn a_path_whose_end_the_robot_passed_is_done() {
        let path = [Vec2::new(0.0, 0.0), Vec2::new(1.0, 0.0)];
        assert!(!passed_end(&path, Vec2::new(0.5, 0.1), 0.15));
        assert!(!passed_end(&path, Vec2::new(1.05, 0.0), 0.15), "at the end");
        assert!(passed_end(&path, Vec2::new(1.5, 0.0), 0.15), "past it");
        assert!(
            passed_end(&path, Vec2::new(1.3, 0.4), 0.15),
            "beside and past"
        );
        assert!(
            !passed_end(&path, Vec2::new(-0.5, 0.0), 0.15),
            "before the start"
        );
        assert!(!passed_end(&[], Vec2::ZERO, 0.15));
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
}
