//! The loop rules that turn the planner's candidates into something a robot can follow:
//! the final approach to a goal in view, the narrow margin for tight openings, the back-off
//! from obstacles at the margin, and the checks that reject paths that go nowhere or away.
//! Each is measured in closed loop (eval/RESULTS.md); each is a navigator option
//! (`NavigatorOptions`) that turns it off.

use glam::{Affine3A, Vec2, Vec3};

use super::path::{cut_turning_back, leads_away, path_length};
use crate::error::Result;
use crate::geometry::{
    camera_to_world, score_path, DepthImage, DepthRange, Intrinsics, Mobility, PlanOptions,
    ScoreOptions,
};

/// The checks a path passes before it is followed (the navigator's options of the same
/// names, `NavigatorOptions`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathChecks {
    /// A path whose end is farther from the goal than its start by more than this fraction
    /// of its length leads away; `None`: no such check.
    pub away_fraction: Option<f32>,
    /// A path shorter than this (metres) goes nowhere.
    pub min_path_m: f32,
    /// Cut a path where it turns back before it is judged.
    pub cut_turning_back: bool,
}

/// Whether the navigator follows a path: not one that leads away from the goal, nor one
/// shorter than the minimum (at a barrier the candidates can collapse onto the robot, and
/// following them holds it there).
pub fn followable(path: &[Vec3], goal: Vec3, c: &PathChecks) -> bool {
    let away = c.away_fraction.is_some_and(|f| leads_away(path, goal, f));
    !away && path_length(path) >= c.min_path_m
}

/// What the navigator follows of a planner's path: the path cut where it turns back (where
/// the checks say so), if that is [`followable`]; `None`: the robot scans.
pub fn to_follow(mut path: Vec<Vec3>, goal: Vec3, c: &PathChecks) -> Option<Vec<Vec3>> {
    if c.cut_turning_back {
        cut_turning_back(&mut path);
    }
    followable(&path, goal, c).then_some(path)
}

/// Whether the scan's sweep starts again from its first heading: once the robot stands
/// `reset_m` or more from where the sweep began (`NavigatorOptions::sweep_reset_m`), or,
/// at `reset_m` 0, whenever a path is usable.
pub fn sweep_restarts(from: Option<Vec2>, here: Vec2, usable: bool, reset_m: f32) -> bool {
    if reset_m > 0.0 {
        from.is_some_and(|p| here.distance(p) >= reset_m)
    } else {
        usable
    }
}

/// The scan's headings around the goal's bearing, in the order it looks (degrees).
pub const SWEEP_DEGREES: [f32; 6] = [45.0, -45.0, 90.0, -90.0, 135.0, -135.0];

/// Whether the camera at `pose` (the engine's state) sees `point` (world) rather than a
/// surface in front of it: the depth at its pixel is no nearer than the point (within 0.2
/// m), or there is no depth there. An occluded goal needs a way around; a visible one is
/// where to go.
pub fn visible(point: Vec3, pose: &[f32; 6], k: &Intrinsics, depth: &DepthImage) -> bool {
    let optical = camera_to_world(pose).inverse().transform_point3(point);
    let Some(pixel) = k.project(optical).filter(|_| optical.z > 0.1) else {
        return false;
    };
    match depth.robust_depth(pixel, 2, &DepthRange::default()) {
        Some(z) => z >= optical.z - 0.2,
        None => true,
    }
}

/// Plans with `options`; where that selects no candidate and `narrow_margin` is below the
/// options' safety margin, plans again keeping only the narrow margin and takes that plan
/// where it selects one. An opening narrower than 2 x (radius + margin) has no candidate
/// that keeps the full margin through it; elsewhere the full margin decides.
pub fn plan_with_narrow_margin<P, E>(
    options: &PlanOptions,
    narrow_margin: Option<f32>,
    plan: impl Fn(&PlanOptions) -> std::result::Result<P, E>,
    selects: impl Fn(&P) -> bool,
) -> std::result::Result<P, E> {
    let full = plan(options)?;
    match narrow_margin.filter(|&m| m < options.score.safety_margin && !selects(&full)) {
        Some(m) => {
            let mut o = *options;
            o.score.safety_margin = m;
            let narrow = plan(&o)?;
            Ok(if selects(&narrow) { narrow } else { full })
        }
        None => Ok(full),
    }
}

/// The goal as the robot drives to it: on the floor under it for ground robots, at the
/// camera's height for drones (world frame).
pub fn goal_at_body(goal: Vec3, mobility: Mobility, floor_z: f32, camera_z: f32) -> Vec3 {
    match mobility {
        Mobility::Ground => goal.with_z(floor_z),
        Mobility::Aerial => goal.with_z(camera_z),
    }
}

/// The final approach (`NavigatorOptions::final_approach_m`): the straight segment from
/// `origin` (base frame: where paths start) to `goal_base`, when the body keeps
/// `options`' safety margin along all of it from every point of `obstacles` (base frame:
/// the frame's obstacle points and what earlier frames saw). The caller checks reach and
/// visibility.
pub fn approach_is_clear(
    origin: Vec3,
    goal_base: Vec3,
    obstacles: &[Vec3],
    score: &ScoreOptions,
) -> Result<bool> {
    let whole = ScoreOptions {
        safety_horizon: f32::INFINITY,
        ..*score
    };
    Ok(score_path(&[origin, goal_base], goal_base, obstacles, &whole)?.safe)
}

/// How far beyond the safety margin a [`back_off`] retreats (metres): enough that the next
/// plan's first samples do not fall inside the margin again. A robot that followed a safe
/// prefix to its end stands right at the margin, not inside it.
pub const BACK_OFF_BEYOND_M: f32 = 0.15;

/// The recovery (`NavigatorOptions::back_off`): where a robot standing within
/// [`BACK_OFF_BEYOND_M`] of its safety margin (body radius + margin of `score`), or inside
/// it, retreats to: straight and horizontally away from the obstacle points within that
/// band (each weighted by how far inside it is), until the nearest is the band's width
/// away. `origin` and `obstacles` in the base frame (distances in the floor plane where
/// `score.planar`). `None` when the robot is clear of the band, when the points in it
/// surround it (no way away), or when the retreat would bring the body closer to any
/// obstacle than it stands.
pub fn back_off(origin: Vec3, obstacles: &[Vec3], score: &ScoreOptions) -> Result<Option<Vec3>> {
    let band = score.body_radius + score.safety_margin + BACK_OFF_BEYOND_M;
    let distance = |p: Vec3| {
        if score.planar {
            p.truncate().distance(origin.truncate())
        } else {
            p.distance(origin)
        }
    };
    let (mut away, mut nearest) = (Vec2::ZERO, f32::INFINITY);
    for &p in obstacles {
        let d = distance(p);
        nearest = nearest.min(d);
        let flat = origin.truncate() - p.truncate();
        if d < band && flat.length() > 1e-4 {
            away += flat.normalize() * (band - d);
        }
    }
    // Opposite pushes cancel: boxed in, there is no way out to back off along.
    if nearest >= band || away.length() < 0.25 * (band - nearest) {
        return Ok(None);
    }
    let target = origin + (away.normalize() * (band - nearest)).extend(0.0);
    let whole = ScoreOptions {
        safety_horizon: f32::INFINITY,
        ..*score
    };
    let retreat = score_path(&[origin, target], target, obstacles, &whole)?;
    Ok(retreat.safe.then_some(target))
}

/// Base frame to world for a gravity-aligned base under a camera at `pose` (the engine's
/// state [x, y, z, roll, pitch, yaw]): on the floor (z = 0), heading along the camera's yaw.
pub fn base_to_world_from_state(pose: &[f32; 6]) -> Affine3A {
    Affine3A::from_rotation_translation(
        glam::Quat::from_rotation_z(pose[5]),
        Vec3::new(pose[0], pose[1], 0.0),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A path of a few centimetres is not followed (the freeze at a barrier), one of a metre
    /// toward the goal is, one leading back is not; without the minimum the short one is.
    #[test]
    fn short_and_away_paths_are_not_followed() {
        let o = crate::navigator::NavigatorOptions::for_embodiment("ugv").path_checks();
        let goal = Vec3::new(5.0, 0.0, 0.0);
        let ahead = |l: f32| vec![Vec3::ZERO, Vec3::new(l * 0.6, l * 0.8, 0.0)];
        assert!(followable(&ahead(1.0), goal, &o));
        assert!(!followable(&ahead(0.05), goal, &o));
        assert!(!followable(&ahead(o.min_path_m - 0.01), goal, &o));
        assert!(!followable(
            &[Vec3::ZERO, Vec3::new(-1.0, 0.0, 0.0)],
            goal,
            &o
        ));
        let every = PathChecks {
            min_path_m: 0.0,
            ..o
        };
        assert!(followable(&ahead(0.05), goal, &every));
    }

    /// Short paths near where a sweep began keep its place (so the next look turns to the
    /// other side); moving on restarts it; at 0 m any usable path restarts it.
    #[test]
    fn the_sweep_restarts_only_once_the_robot_has_moved_on() {
        let began = Some(Vec2::new(2.0, 0.0));
        let crawled = Vec2::new(2.0, 0.2);
        let moved_on = Vec2::new(2.0, 0.6);
        assert!(!sweep_restarts(began, crawled, true, 0.5));
        assert!(!sweep_restarts(began, crawled, false, 0.5));
        assert!(sweep_restarts(began, moved_on, true, 0.5));
        assert!(sweep_restarts(began, moved_on, false, 0.5));
        assert!(!sweep_restarts(None, moved_on, true, 0.5));
        assert!(sweep_restarts(began, crawled, true, 0.0));
        assert!(!sweep_restarts(began, moved_on, false, 0.0));
    }

    /// The narrow margin is tried only where the full margin selects nothing, kept only
    /// where it selects something, and never above the full margin.
    #[test]
    fn the_narrow_margin_applies_only_where_the_full_margin_finds_nothing() {
        let options = PlanOptions::ground(0.3).with_body_radius(0.25);
        let full = options.score.safety_margin;
        // A plan "selects" when the margin used is at most `fits`; it returns that margin.
        let plan_for = |fits: f32| {
            move |o: &PlanOptions| -> std::result::Result<(f32, bool), ()> {
                Ok((o.score.safety_margin, o.score.safety_margin <= fits))
            }
        };
        let selects = |p: &(f32, bool)| p.1;
        let margin = |fits: f32, narrow: Option<f32>| {
            plan_with_narrow_margin(&options, narrow, plan_for(fits), selects)
                .unwrap()
                .0
        };
        assert_eq!(margin(1.0, Some(0.05)), full, "the full margin fits");
        assert_eq!(margin(0.06, Some(0.05)), 0.05, "only the narrow one fits");
        assert_eq!(margin(0.01, Some(0.05)), full, "neither fits");
        assert_eq!(margin(0.06, None), full, "no narrow margin");
        assert_eq!(margin(1.0, Some(full + 0.1)), full, "above the full margin");
    }

    /// A wall 0.3 m ahead, inside the 0.35 m of body radius + margin, or 0.4 m ahead, just
    /// outside it: the robot backs off straight away from it to 0.15 m beyond the margin;
    /// not when it stands that far already, when walls ahead and behind box it in, or when
    /// a post behind is in the way.
    #[test]
    fn back_off_retreats_from_an_obstacle_inside_the_margin_only_where_the_way_is_clear() {
        let wall = |x: f32| -> Vec<Vec3> {
            (0..=100)
                .flat_map(|i| {
                    let y = -1.0 + 0.02 * i as f32;
                    [0.1f32, 0.3].map(|z| Vec3::new(x, y, z))
                })
                .collect()
        };
        for planar in [true, false] {
            let score = ScoreOptions {
                planar,
                ..Default::default()
            };
            let origin = Vec3::new(0.0, 0.0, if planar { 0.0 } else { 0.3 });
            let to = back_off(origin, &wall(0.3), &score)
                .unwrap()
                .expect("inside the margin");
            let expected = origin + Vec3::new(-(0.35 - 0.3 + BACK_OFF_BEYOND_M), 0.0, 0.0);
            assert!(to.distance(expected) < 0.01, "planar {planar}: {to}");
            let to = back_off(origin, &wall(0.4), &score).unwrap();
            let expected = origin + Vec3::new(-0.1, 0.0, 0.0);
            assert!(to.is_some_and(|t| t.distance(expected) < 0.01), "{to:?}");
            assert_eq!(back_off(origin, &wall(0.51), &score).unwrap(), None);
            let boxed_in: Vec<Vec3> = wall(0.3).into_iter().chain(wall(-0.3)).collect();
            assert_eq!(back_off(origin, &boxed_in, &score).unwrap(), None);
            let post = [Vec3::new(-0.45, 0.0, origin.z)];
            let blocked: Vec<Vec3> = wall(0.3).into_iter().chain(post).collect();
            assert_eq!(back_off(origin, &blocked, &score).unwrap(), None);
        }
    }
}
