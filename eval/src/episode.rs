//! One closed-loop episode: render -> decide -> track for one planning period -> repeat,
//! until the goal region is reached, the body collides (clearance below its radius) or the
//! time limit passes. Without a usable path the robot turns in place to look around (a
//! sweep around the goal's bearing) and plans again. Two loop rules apply to the policies
//! that plan from the camera: near a goal it sees, the robot drives straight to it where the
//! body fits (the final approach), and a path that leads away from the goal is not
//! followed (after a sweep toward the side or back, a candidate ahead points away); both
//! the candidates and the final approach keep clear of what earlier frames saw; a path too
//! short to move the body is no usable path either, measured after the path is cut where
//! it turns back; a sweep goes on through short moves and restarts only once the robot has
//! moved on. Optionally a robot stuck at its safety margin backs off before it scans.

use embodied_diffusion::geometry::{camera_to_base_from_state, RefineOptions};
use embodied_diffusion::Engine;
use embodied_diffusion_scenes::render::{intrinsics_for, render};
use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};

use crate::memory::ObstacleMemory;
use crate::policy::{
    back_off, base_to_world, decide, final_approach, leads_away, obstacle_points, plan_options,
    CandidateNote, Observation, PolicySpec,
};
use crate::robot::{path_length, pursuit_point, tight_pursuit_point, MotionLimits};
use crate::suite::{Settings, Tracking};
use crate::world::{clearance, Scenario};
use crate::Error;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Success,
    Collision,
    Timeout,
}

/// The candidates and the chosen path of one planning step, for the plots.
#[derive(Debug, Clone)]
pub struct Snapshot {
    pub at: Vec3,
    pub candidates: Vec<Vec<Vec3>>,
    pub chosen: Option<Vec<Vec3>>,
}

/// What the loop did at one replan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Followed the policy's path (for scored selection, a safe candidate's safe prefix).
    Path,
    /// Drove straight to the goal it sees ([`Settings::final_approach_m`]).
    FinalApproach,
    /// Followed the safe prefix of an unsafe candidate ([`Settings::partial_prefix_m`]).
    Partial,
    /// Backed off from the obstacles at its margin ([`Settings::back_off`]).
    BackOff,
    /// Had no usable path and turned in place to look around.
    Scan,
}

impl Action {
    pub fn name(self) -> &'static str {
        match self {
            Action::Path => "path",
            Action::FinalApproach => "final_approach",
            Action::Partial => "partial",
            Action::BackOff => "back_off",
            Action::Scan => "scan",
        }
    }
}

/// One replan of an episode (the report's `replans.csv`): where the robot stood, what
/// became of each candidate and what the loop did.
#[derive(Debug, Clone)]
pub struct Replan {
    /// Simulated seconds since the start.
    pub time_s: f32,
    pub position: Vec3,
    pub yaw: f32,
    /// Horizontal distance to the goal.
    pub goal_distance_m: f32,
    pub candidates: Vec<CandidateNote>,
    pub action: Action,
    /// Length of the path the loop followed (metres); `None` for a scan.
    pub path_m: Option<f32>,
}

#[derive(Debug, Clone)]
pub struct EpisodeResult {
    pub embodiment: String,
    pub scenario: String,
    pub kind: String,
    pub seed: u64,
    pub policy: String,
    pub group: String,
    pub outcome: Outcome,
    /// Simulated seconds until the episode ended.
    pub time_s: f32,
    pub path_length_m: f32,
    /// Smallest clearance along the trajectory (metres, body centre to obstacle).
    pub min_clearance_m: f32,
    /// Fraction of trajectory points whose body surface stays more than `safe_margin_m`
    /// from every obstacle (clearance - radius > margin).
    pub safe_fraction: f32,
    pub replans: usize,
    /// Replans that gave no usable path (the robot turned toward the goal instead).
    pub no_path: usize,
    pub mean_inference_ms: Option<f64>,
    pub final_goal_distance_m: f32,
    pub trace: Vec<Vec3>,
    pub snapshots: Vec<Snapshot>,
    pub replan_log: Vec<Replan>,
}

/// Beyond one planning period's drive, the part of a path that must also be safe (metres).
pub const STOPPING_ROOM_M: f32 = 0.25;

/// Whether the loop follows a perception policy's path: not one that leads away from the
/// goal ([`Settings::away_fraction`]), nor one shorter than [`Settings::min_path_m`] (at a
/// barrier the candidates can collapse onto the robot, and following them holds it there).
pub fn followable(path: &[Vec3], goal: Vec3, settings: &Settings) -> bool {
    let away = settings
        .away_fraction
        .is_some_and(|f| leads_away(path, goal, f));
    !away && path_length(path) >= settings.min_path_m
}

/// What the loop follows of a perception policy's path: the path cut where it turns back
/// ([`Settings::cut_turning_back`]), if that is [`followable`]; `None`: the robot scans.
pub fn to_follow(mut path: Vec<Vec3>, goal: Vec3, settings: &Settings) -> Option<Vec<Vec3>> {
    if settings.cut_turning_back {
        cut_turning_back(&mut path);
    }
    followable(&path, goal, settings).then_some(path)
}

/// Cuts a path at its point farthest (horizontally) from its start: the rest leads back
/// toward where the robot stands ([`Settings::cut_turning_back`]; a candidate bent onto a
/// barrier's face can run out along it and back, and following it returns the robot to
/// where it planned).
pub fn cut_turning_back(path: &mut Vec<Vec3>) {
    let Some(start) = path.first().map(|p| p.truncate()) else {
        return;
    };
    let farthest = path
        .iter()
        .enumerate()
        .map(|(i, p)| (i, p.truncate().distance(start)))
        .fold((0, 0.0f32), |best, d| if d.1 > best.1 { d } else { best })
        .0;
    path.truncate(farthest + 1);
}

/// Whether the scan's sweep starts again from its first heading at this replan: once the
/// robot stands `reset_m` or more from where the sweep began ([`Settings::sweep_reset_m`]),
/// or, at `reset_m` 0, whenever a path is usable.
pub fn sweep_restarts(from: Option<Vec2>, here: Vec2, usable: bool, reset_m: f32) -> bool {
    if reset_m > 0.0 {
        from.is_some_and(|p| here.distance(p) >= reset_m)
    } else {
        usable
    }
}

/// Runs one episode. `engine` is needed by diffusion policies only.
pub fn run_episode(
    s: &Scenario,
    policy: &PolicySpec,
    mut engine: Option<&mut Engine>,
    settings: &Settings,
) -> Result<EpisodeResult, Error> {
    let k = intrinsics_for(
        settings.frame_size,
        settings.frame_size,
        settings.hfov_degrees,
    );
    let mobility = s.embodiment.mobility;
    let limits = MotionLimits::for_mobility(mobility);
    let pitch = s.embodiment.pitch.0;
    let radius = s.embodiment.radius;
    let straight = s.start.position.truncate().distance(s.goal.truncate());
    let limit = settings
        .time_limit_s
        .unwrap_or(settings.time_limit_factor * straight / limits.speed + 10.0);
    let dt = settings.dt_s;
    // Time in whole integration steps, so that periods and the limit do not drift.
    let limit_steps = (limit / dt).round().max(1.0) as usize;
    let period_steps = (settings.planning_period_s / dt).round().max(1.0) as usize;
    let mut robot = s.start;
    let mut step = 0usize;
    let mut trace = vec![robot.position];
    let (mut min_clearance, mut safe, mut points) = (f32::INFINITY, 0usize, 0usize);
    let (mut replans, mut no_path) = (0usize, 0usize);
    // Replans without a usable path since the sweep began: the scan's step.
    let mut stuck = 0usize;
    // Where the current sweep began.
    let mut sweep_from: Option<Vec2> = None;
    let mut inference = Vec::new();
    let mut snapshots = Vec::new();
    let mut replan_log = Vec::new();
    let mut memory = ObstacleMemory::default();
    let goal_xy = s.goal.truncate();
    let mut outcome = Outcome::Timeout;
    // The part of a path that must be safe, the planner's options and the loop rules that
    // apply to this policy: the same at every replan.
    let horizon = limits.speed * settings.planning_period_s + STOPPING_ROOM_M;
    let mut options = plan_options(s);
    options.score.safety_margin = settings.safety_margin_m;
    options.score.safety_horizon = horizon;
    options.refine = settings.refine_candidates.then(RefineOptions::default);
    let perceives = policy.perceives();
    let remember = settings.obstacle_memory && perceives;
    'episode: while step < limit_steps {
        let pose = robot.camera_state(pitch);
        let obs = Observation {
            pose,
            render: render(&s.scene, &pose, &k),
            intrinsics: k,
        };
        let seed = (s.seed as u32)
            .wrapping_mul(7919)
            .wrapping_add(replans as u32);
        let to_world = base_to_world(&pose);
        // Earlier frames' obstacles within reach of this period's paths.
        let remembered = if remember {
            let reach = horizon + settings.final_approach_m + 1.0;
            memory.near(robot.position, reach, &to_world)
        } else {
            Vec::new()
        };
        let mut d = decide(
            policy,
            engine.as_deref_mut(),
            s,
            &robot,
            &obs,
            seed,
            &options,
            settings.narrow_margin_m,
            &remembered,
        )?;
        let mut action = if d.path.is_some() {
            Action::Path
        } else {
            Action::Scan
        };
        if perceives {
            // This frame's obstacle points, computed once for the memory, the approach and
            // the recovery.
            let seen = obstacle_points(s, &obs)?;
            let obstacles: Vec<Vec3> = seen.iter().chain(&remembered).copied().collect();
            if settings.final_approach_m > 0.0 {
                let reach = settings.final_approach_m;
                if let Some(p) = final_approach(s, &robot, &obs, reach, &obstacles, &options)? {
                    d.path = Some(p);
                    action = Action::FinalApproach;
                }
            }
            if remember {
                memory.add(&seen, &to_world);
            }
            if let Some(p) = d.path.take() {
                d.path = to_follow(p, s.goal, settings);
                if d.path.is_none() {
                    action = Action::Scan;
                }
            }
            if let (None, Some(min), Some(prefix)) =
                (&d.path, settings.partial_prefix_m, d.partial.take())
            {
                // The prefix's length as followed, after the cut.
                if let Some(p) =
                    to_follow(prefix, s.goal, settings).filter(|p| path_length(p) >= min)
                {
                    d.path = Some(p);
                    action = Action::Partial;
                }
            }
            if settings.back_off && d.path.is_none() {
                let origin = mobility.path_origin(&camera_to_base_from_state(&pose)?);
                if let Some(to) = back_off(origin, &obstacles, &options.score)? {
                    d.path = Some(vec![robot.position, to_world.transform_point3(to)]);
                    action = Action::BackOff;
                }
            }
        }
        replan_log.push(Replan {
            time_s: step as f32 * dt,
            position: robot.position,
            yaw: robot.yaw,
            goal_distance_m: robot.position.truncate().distance(goal_xy),
            candidates: std::mem::take(&mut d.notes),
            action,
            path_m: d.path.as_deref().map(path_length),
        });
        replans += 1;
        if let Some(ms) = d.inference_ms {
            inference.push(ms);
        }
        // No usable path: turn in place and look again, sweeping wider each time around
        // the goal's bearing (+45, -45, +90, -90, +135, -135 degrees, then from the start);
        // a back-off is no usable path either, and keeps the sweep where it was. The sweep
        // restarts once the robot has moved on from where it began.
        let usable = d.path.is_some() && action != Action::BackOff;
        no_path += !usable as usize;
        let here = robot.position.truncate();
        if sweep_restarts(sweep_from, here, usable, settings.sweep_reset_m) {
            stuck = 0;
            sweep_from = None;
        }
        let scan_heading = d.path.is_none().then(|| {
            stuck += 1;
            sweep_from.get_or_insert(here);
            let sweep = [45f32, -45.0, 90.0, -90.0, 135.0, -135.0][(stuck - 1) % 6];
            let to_goal = goal_xy - here;
            to_goal.y.atan2(to_goal.x) + sweep.to_radians()
        });
        if snapshots.len() < settings.snapshots {
            snapshots.push(Snapshot {
                at: robot.position,
                candidates: d.candidates.clone(),
                chosen: d.path.clone(),
            });
        }
        let path: Option<Vec<Vec2>> = d.path.map(|p| p.iter().map(|q| q.truncate()).collect());
        let period_end = (step + period_steps).min(limit_steps);
        while step < period_end {
            let at = robot.position.truncate();
            let target = path.as_deref().and_then(|p| match settings.tracking {
                Tracking::Pursuit => pursuit_point(p, at, limits.lookahead),
                Tracking::CornerKeeping => tight_pursuit_point(
                    p,
                    at,
                    limits.lookahead,
                    limits.min_lookahead,
                    limits.corner_tolerance,
                ),
            });
            match target {
                Some(target) => robot.step_toward(target, dt, mobility, &limits),
                None => {
                    let h = scan_heading.expect("no path means a scan heading");
                    let look = robot.position.truncate() + Vec2::new(h.cos(), h.sin());
                    robot.turn_toward(look, dt, &limits)
                }
            }
            step += 1;
            trace.push(robot.position);
            let c = clearance(&s.scene, robot.position.truncate(), s.body_band(&robot));
            min_clearance = min_clearance.min(c);
            points += 1;
            safe += (c - radius > settings.safe_margin_m) as usize;
            if c < radius {
                outcome = Outcome::Collision;
                break 'episode;
            }
            if robot.position.truncate().distance(goal_xy) < settings.goal_radius_m {
                outcome = Outcome::Success;
                break 'episode;
            }
        }
    }
    Ok(EpisodeResult {
        embodiment: s.embodiment.name.to_string(),
        scenario: s.name.clone(),
        kind: s.scene.kind.name().to_string(),
        seed: s.seed,
        policy: policy.name.clone(),
        group: policy.group.clone(),
        outcome,
        time_s: step as f32 * dt,
        path_length_m: path_length(&trace),
        min_clearance_m: min_clearance,
        safe_fraction: if points == 0 {
            1.0
        } else {
            safe as f32 / points as f32
        },
        replans,
        no_path,
        mean_inference_ms: (!inference.is_empty())
            .then(|| inference.iter().sum::<f64>() / inference.len() as f64),
        final_goal_distance_m: robot.position.truncate().distance(goal_xy),
        trace,
        snapshots,
        replan_log,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::PolicyKind;
    use embodied_diffusion_scenes::SceneKind;

    fn straight() -> PolicySpec {
        PolicySpec {
            name: "straight line".into(),
            group: "baseline".into(),
            kind: PolicyKind::StraightLine,
        }
    }

    /// A path of a few centimetres is not followed (the freeze at a barrier), one of a metre
    /// toward the goal is, one leading back is not; without the minimum the short one is.
    #[test]
    fn short_and_away_paths_are_not_followed() {
        let settings = Settings::default();
        let goal = Vec3::new(5.0, 0.0, 0.0);
        let ahead = |l: f32| vec![Vec3::ZERO, Vec3::new(l * 0.6, l * 0.8, 0.0)];
        assert!(followable(&ahead(1.0), goal, &settings));
        assert!(!followable(&ahead(0.05), goal, &settings));
        assert!(!followable(
            &ahead(settings.min_path_m - 0.01),
            goal,
            &settings
        ));
        assert!(!followable(
            &[Vec3::ZERO, Vec3::new(-1.0, 0.0, 0.0)],
            goal,
            &settings
        ));
        let every = Settings {
            min_path_m: 0.0,
            ..Settings::default()
        };
        assert!(followable(&ahead(0.05), goal, &every));
    }

    /// Out along a barrier's face and back: cut where it is farthest from the start, so its
    /// length is what it gains; a path that only moves away is left whole.
    #[test]
    fn a_path_turning_back_is_cut_where_it_is_farthest() {
        let out_and_back: Vec<Vec3> = [0.0, 0.06, 0.12, 0.09, 0.03]
            .iter()
            .map(|&y| Vec3::new(2.0, y, 1.2))
            .collect();
        let mut cut = out_and_back.clone();
        cut_turning_back(&mut cut);
        assert_eq!(cut, out_and_back[..3]);
        assert!(path_length(&out_and_back) >= 0.15 && path_length(&cut) < 0.15);
        let ahead: Vec<Vec3> = (0..5)
            .map(|i| Vec3::new(i as f32 * 0.1, 0.0, 0.3))
            .collect();
        let mut whole = ahead.clone();
        cut_turning_back(&mut whole);
        assert_eq!(whole, ahead);
        let mut empty = Vec::new();
        cut_turning_back(&mut empty);
        assert!(empty.is_empty());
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

    /// A corridor is clear along its middle: the straight line reaches the goal; through a
    /// gate barrier it collides at the barrier, unless the line happens to pass the
    /// embodiment's own opening.
    #[test]
    fn straight_line_reaches_an_open_goal_and_collides_with_a_barrier() {
        let settings = Settings {
            frame_size: 32,
            ..Settings::default()
        };
        let mut hits = 0;
        for seed in 0..5 {
            let s = Scenario::new("G", SceneKind::Gate, seed, "ugv").unwrap();
            let r = run_episode(&s, &straight(), None, &settings).unwrap();
            let barrier = s
                .scene
                .solids
                .iter()
                .find(|o| o.class == embodied_diffusion_scenes::Class::Gate)
                .unwrap()
                .shape
                .center
                .x;
            if r.outcome == Outcome::Collision {
                hits += 1;
                let at = r.trace.last().unwrap();
                assert!(
                    (at.x - barrier).abs() < 0.05 + s.embodiment.radius + 0.05,
                    "seed {seed}: collided at {at}, barrier at x = {barrier}"
                );
                assert!(r.min_clearance_m < s.embodiment.radius);
            } else {
                assert!(r.min_clearance_m >= s.embodiment.radius);
            }
        }
        assert!(
            hits >= 3,
            "the straight line through a gate barrier collided in only {hits} of 5 scenes"
        );
        let empty = embodied_diffusion_scenes::Scene {
            solids: vec![],
            ..Scenario::new("R", SceneKind::Room, 1, "ugv").unwrap().scene
        };
        let s = Scenario {
            scene: empty,
            ..Scenario::new("R", SceneKind::Room, 1, "ugv").unwrap()
        };
        let r = run_episode(&s, &straight(), None, &settings).unwrap();
        assert_eq!(r.outcome, Outcome::Success, "{r:?}");
        assert_eq!(r.replan_log.len(), r.replans);
        assert!(r
            .replan_log
            .iter()
            .all(|p| p.action == Action::Path && p.candidates.is_empty()));
        let first = &r.replan_log[0];
        assert_eq!((first.time_s, first.position), (0.0, s.start.position));
        let last = r.replan_log.last().unwrap();
        assert!(last.goal_distance_m < first.goal_distance_m);
        let direct = s.start.position.truncate().distance(s.goal.truncate());
        assert!(
            r.path_length_m < direct + 0.5
                && r.path_length_m > direct - settings.goal_radius_m - 0.05,
            "length {} vs straight {direct}",
            r.path_length_m
        );
        assert!(r.safe_fraction > 0.5 && r.time_s > 0.0);
    }
}
