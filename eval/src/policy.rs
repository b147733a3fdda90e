//! What picks the robot's next path: the diffusion planner (the engine's `infer`, then the
//! geometry module's lifting and potential-field selection, or its first candidate without
//! scoring, as NoMaD does) and two baselines in the same loop: a potential field on the
//! teacher map and a straight line to the goal.
//!
//! How the world goal enters the image-space goal ([`goal_cell`]): the goal (on the floor
//! for ground robots, at flight height for drones) is projected into the current frame;
//! when it lies in front of the camera and inside the image its map cell is the goal. Else
//! the goal is replaced by the point 2.5 m away in its direction, its bearing clamped to
//! the field of view minus 5 degrees, and that point's cell is used: the planner heads
//! toward the goal and the goal comes into view as the robot turns.

use embodied_diffusion::geometry::{
    camera_to_base_from_state, camera_to_world, point_cloud, project_cell, score_path,
    CandidateStatus, DepthImage, Intrinsics, Mobility, PlanOptions, ScoreOptions,
};
use embodied_diffusion::sampler::SamplerKind;
use embodied_diffusion::{Conditioning, Engine, Frame, InferOptions, RobotState};
use embodied_diffusion_scenes::teacher::{teacher_map, TeacherTables};
use embodied_diffusion_scenes::Render;
use glam::{Affine3A, Vec2, Vec3};
use serde::{Deserialize, Serialize};

use crate::oracle::{oracle_path, OracleOptions};
use crate::robot::{truncate_polyline, RobotPose};
use crate::world::Scenario;
use crate::Error;

/// How the diffusion planner chooses among its candidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Selection {
    /// The geometry module's score (goal progress and obstacle clearance).
    #[default]
    Score,
    /// The first candidate, unscored.
    First,
}

/// How the world goal's map cell ([`goal_cell`]) reaches the planner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GoalUse {
    /// As a hint: the cell itself where the map finds it traversable, else the deepest
    /// traversable region in its direction (the engine's `InferOptions::goal_hint`; for the
    /// teacher baseline the same rule on the teacher map). A goal behind a barrier becomes
    /// the opening toward it.
    #[default]
    Hint,
    /// The cell as the goal, even on a wall.
    Exact,
    /// The cell as the goal where the camera sees the goal point (the depth at its pixel is
    /// not nearer, [`visible`]), a hint where it is occluded. A drone's goal in plain view
    /// at flight height shows the wall behind it: an untraversable cell that the model
    /// draws no path to (measured in eval/RESULTS.md).
    ExactWhereVisible,
}

impl GoalUse {
    /// Whether the goal cell of the world point `target` goes to the planner as a hint.
    fn as_hint(self, target: Vec3, obs: &Observation, depth: &DepthImage) -> bool {
        match self {
            GoalUse::Hint => true,
            GoalUse::Exact => false,
            GoalUse::ExactWhereVisible => !visible(target, &obs.pose, &obs.intrinsics, depth),
        }
    }
}

fn yes() -> bool {
    true
}
fn four() -> usize {
    4
}
fn twenty() -> usize {
    20
}

/// A policy as a suite names it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum PolicyKind {
    Diffusion {
        #[serde(default = "four")]
        candidates: usize,
        #[serde(default = "twenty")]
        steps: usize,
        /// The engine's own sampler type: `"ddim"`, `"ddpm"` or `{"ddim": {"eta": 0.5}}`.
        #[serde(default)]
        sampler: SamplerKind,
        #[serde(default)]
        selection: Selection,
        /// Feed S_g to the UNet (false: zeros, an inference-time input ablation).
        #[serde(default = "yes")]
        start_goal: bool,
        /// Feed T to the UNet (false: zeros).
        #[serde(default = "yes")]
        traversability: bool,
        #[serde(default)]
        goal: GoalUse,
    },
    /// Gradient descent on an attractive (goal) plus repulsive (teacher-untraversable cells)
    /// potential over the teacher map, lifted through depth like the diffusion paths.
    TeacherPotentialField {
        #[serde(default)]
        goal: GoalUse,
    },
    /// The straight segment to the goal, obstacles ignored.
    StraightLine,
    /// A* on the scene's true geometry ([`crate::oracle`]): the fairness check of a suite.
    Oracle {
        /// Distance kept beyond the body radius (metres).
        #[serde(default = "oracle_margin")]
        margin: f32,
    },
}

fn oracle_margin() -> f32 {
    OracleOptions::default().margin
}

/// A named policy of a suite; `group` sorts it into the report's tables ("method",
/// "baseline", "ablation").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicySpec {
    pub name: String,
    #[serde(default = "method")]
    pub group: String,
    #[serde(flatten)]
    pub kind: PolicyKind,
}

fn method() -> String {
    "method".into()
}

impl PolicySpec {
    pub fn uses_engine(&self) -> bool {
        matches!(self.kind, PolicyKind::Diffusion { .. })
    }

    pub fn validate(&self) -> Result<(), Error> {
        if let PolicyKind::Diffusion {
            candidates, steps, ..
        } = self.kind
        {
            if candidates == 0 || steps == 0 {
                return Err(Error(format!(
                    "policy `{}`: candidates {candidates} and steps {steps} must be at least 1",
                    self.name
                )));
            }
        }
        if let PolicyKind::Oracle { margin } = self.kind {
            if !(margin.is_finite() && margin >= 0.0) {
                return Err(Error(format!(
                    "policy `{}`: oracle margin {margin} must be a finite distance >= 0 (metres)",
                    self.name
                )));
            }
        }
        Ok(())
    }
}

/// What the robot sees: the render at its camera and the camera model.
pub struct Observation {
    pub pose: [f32; 6],
    pub render: Render,
    pub intrinsics: Intrinsics,
}

impl Observation {
    /// The render's depth as the geometry module takes it.
    pub fn depth(&self) -> Result<DepthImage, Error> {
        Ok(DepthImage::from_metres(
            self.render.width,
            self.render.height,
            self.render.depth.clone(),
        )?)
    }
}

/// One planning decision.
#[derive(Debug, Clone, Default)]
pub struct Decision {
    /// The path to track (world, starting at the robot); `None`: no usable path.
    pub path: Option<Vec<Vec3>>,
    /// Every candidate that got a 3D path (world), for the plots.
    pub candidates: Vec<Vec<Vec3>>,
    /// Inference time of the engine (milliseconds), diffusion only.
    pub inference_ms: Option<f64>,
    /// What became of each candidate, in the order of the heatmaps (diffusion only).
    pub notes: Vec<CandidateNote>,
    /// Where no candidate is safe: the safe prefix (world, starting at the robot) of the
    /// scored candidate whose prefix ends nearest the world goal. The loop follows it only
    /// where its settings allow ([`crate::suite::Settings::partial_prefix_m`]), judging its
    /// length after the cut where it turns back.
    pub partial: Option<Vec<Vec3>>,
}

/// What became of one candidate at one replan, for the replan log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CandidateNote {
    pub status: CandidateStatus,
    /// Scored and safe over the horizon.
    pub safe: bool,
    /// The length of its prefix that keeps the safety margin (metres), when scored.
    pub safe_length: Option<f32>,
    /// Bent clear of the obstacles ([`crate::suite::Settings::refine_candidates`]).
    pub refined: bool,
}

/// Base frame (floor under the camera, heading along its yaw) to world.
pub fn base_to_world(pose: &[f32; 6]) -> Affine3A {
    Affine3A::from_rotation_translation(
        glam::Quat::from_rotation_z(pose[5]),
        Vec3::new(pose[0], pose[1], 0.0),
    )
}

/// The goal rule lives in the engine (robot apps and the ROS 2 node use it too).
pub use embodied_diffusion::geometry::{goal_cell, goal_view};

/// Whether the camera sees `point` (world) rather than a surface in front of it: the depth
/// at its pixel is no nearer than the point (within 0.2 m), or there is no depth there.
/// An occluded goal needs a way around; a visible one is where to go.
pub fn visible(point: Vec3, pose: &[f32; 6], k: &Intrinsics, depth: &DepthImage) -> bool {
    let optical = camera_to_world(pose).inverse().transform_point3(point);
    let Some(pixel) = k.project(optical).filter(|_| optical.z > 0.1) else {
        return false;
    };
    let range = embodied_diffusion::geometry::DepthRange::default();
    match depth.robust_depth(pixel, 2, &range) {
        Some(z) => z >= optical.z - 0.2,
        None => true,
    }
}

/// The geometry module's options for an embodiment's body.
pub fn plan_options(s: &Scenario) -> PlanOptions {
    match s.embodiment.mobility {
        Mobility::Ground => PlanOptions::ground(s.embodiment.body_height),
        Mobility::Aerial => PlanOptions::aerial(),
    }
    .with_body_radius(s.embodiment.radius)
}

/// Plans with `options`; where that selects no candidate and `narrow_margin` is below the
/// options' safety margin, plans again keeping only the narrow margin and takes that plan
/// where it selects one. An opening narrower than 2 x (radius + margin) has no candidate
/// that keeps the full margin through it; elsewhere the full margin decides.
pub fn plan_with_narrow_margin<P, E>(
    options: &PlanOptions,
    narrow_margin: Option<f32>,
    plan: impl Fn(&PlanOptions) -> Result<P, E>,
    selects: impl Fn(&P) -> bool,
) -> Result<P, E> {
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

/// Runs a policy on an observation. `options`: the embodiment's [`plan_options`] with the
/// loop's safety margin and horizon (how far along its path the robot drives before it
/// plans again, plus room to stop: the part of a candidate that must be safe).
/// `remembered`: obstacle points of earlier frames (base frame of `obs`), which the
/// diffusion planner's candidates must also keep clear of. `narrow_margin`: where no
/// candidate keeps the safety margin, the diffusion planner accepts one that keeps this
/// smaller margin ([`crate::suite::Settings::narrow_margin_m`]).
#[allow(clippy::too_many_arguments)]
pub fn decide(
    policy: &PolicySpec,
    engine: Option<&mut Engine>,
    s: &Scenario,
    robot: &RobotPose,
    obs: &Observation,
    seed: u32,
    options: &PlanOptions,
    narrow_margin: Option<f32>,
    remembered: &[Vec3],
) -> Result<Decision, Error> {
    let to_world = base_to_world(&obs.pose);
    let depth = obs.depth()?;
    let camera_to_base = camera_to_base_from_state(&obs.pose)?;
    match &policy.kind {
        PolicyKind::StraightLine => Ok(Decision {
            path: Some(vec![
                robot.position,
                Vec3::new(s.goal.x, s.goal.y, robot.position.z),
            ]),
            ..Default::default()
        }),
        PolicyKind::Oracle { margin } => {
            let o = OracleOptions {
                margin: *margin,
                ..Default::default()
            };
            let path = oracle_path(s, robot.position.truncate(), robot.position.z, &o);
            Ok(Decision {
                candidates: path.iter().cloned().collect(),
                path,
                ..Default::default()
            })
        }
        PolicyKind::Diffusion {
            candidates,
            steps,
            sampler,
            selection,
            start_goal,
            traversability,
            goal,
        } => {
            let engine = engine.ok_or_else(|| {
                Error(format!(
                    "policy `{}` needs an engine (pass --weights)",
                    policy.name
                ))
            })?;
            let map = engine.network().config.student.map_size;
            let (cell, target) = goal_view(s.goal, &obs.pose, &obs.intrinsics, map);
            // A goal in plain view is the goal; an occluded one only a hint.
            let hint = goal.as_hint(target, obs, &depth);
            let cell: [f32; 2] = cell.into();
            let o = InferOptions {
                candidates: *candidates,
                steps: *steps,
                sampler: *sampler,
                seed,
                goal: (!hint).then_some(cell),
                goal_hint: hint.then_some(cell),
                conditioning: Conditioning {
                    start_goal: *start_goal,
                    traversability: *traversability,
                },
                ..Default::default()
            };
            let frame = Frame::rgb8(obs.render.width, obs.render.height, &obs.render.rgb);
            let p = engine.infer(
                &frame,
                &RobotState {
                    pose: obs.pose,
                    embodiment: s.embodiment.name,
                },
                &o,
            )?;
            let plan = plan_with_narrow_margin(
                options,
                narrow_margin,
                |o| p.plan_among(&depth, &obs.intrinsics, &camera_to_base, remembered, o),
                |plan| plan.selected.is_some(),
            )?;
            let lift = |c: &embodied_diffusion::geometry::CandidatePlan| -> Option<Vec<Vec3>> {
                (!c.waypoints_base.is_empty()).then(|| {
                    std::iter::once(plan.robot)
                        .chain(c.waypoints_base.iter().copied())
                        .map(|b| to_world.transform_point3(b))
                        .collect()
                })
            };
            // Scored selection follows only the safe prefix of its path (receding horizon);
            // the unscored baseline follows its first candidate whole.
            let path = match selection {
                Selection::Score => plan.selected_candidate().and_then(|c| {
                    let safe = c.score.map_or(f32::INFINITY, |s| s.safe_length);
                    lift(c).map(|p| truncate_polyline(&p, safe))
                }),
                Selection::First => plan.candidates.first().and_then(lift),
            };
            let partial = (plan.selected.is_none() && *selection == Selection::Score)
                .then(|| {
                    let scored = plan
                        .candidates
                        .iter()
                        .filter_map(|c| Some((lift(c)?, c.score?.safe_length)));
                    nearest_safe_prefix(scored, s.goal)
                })
                .flatten()
                .map(|(prefix, _)| prefix);
            Ok(Decision {
                path: path.filter(|p| p.len() > 1),
                candidates: plan.candidates.iter().filter_map(lift).collect(),
                inference_ms: Some(p.timings.inference_ms),
                notes: plan
                    .candidates
                    .iter()
                    .map(|c| CandidateNote {
                        status: c.status,
                        safe: c.score.is_some_and(|s| s.safe),
                        safe_length: c.score.map(|s| s.safe_length),
                        refined: c.refined,
                    })
                    .collect(),
                partial,
            })
        }
        PolicyKind::TeacherPotentialField { goal: goal_use } => {
            let map = 64;
            // The built-in tables, parsed once per process rather than per planning step.
            static TABLES: std::sync::OnceLock<TeacherTables> = std::sync::OnceLock::new();
            let table = TABLES
                .get_or_init(TeacherTables::builtin)
                .get(s.embodiment.name)?;
            let teacher = teacher_map(
                &obs.render,
                &s.scene,
                &s.embodiment,
                obs.pose[2],
                table,
                map,
            );
            let start = Vec2::new((map as f32 - 1.0) / 2.0, map as f32 - 1.0);
            let (cell, target) = goal_view(s.goal, &obs.pose, &obs.intrinsics, map);
            let goal = if goal_use.as_hint(target, obs, &depth) {
                hinted_goal(&teacher, map, start, cell)
            } else {
                cell
            };
            let cells =
                potential_field_path(&teacher, map, start, goal, &PotentialField::default());
            // Up to 8 points evenly along the descent, each lifted like a waypoint.
            let picks: Vec<Vec2> = (1..=8)
                .map(|i| cells[(i * (cells.len() - 1)) / 8])
                .collect();
            let lifted: Vec<Vec3> = picks
                .iter()
                .filter_map(|&c| {
                    project_cell(
                        c,
                        map,
                        &depth,
                        &obs.intrinsics,
                        &camera_to_base,
                        &options.projection,
                    )
                })
                .collect();
            let path: Vec<Vec3> =
                std::iter::once(s.embodiment.mobility.path_origin(&camera_to_base))
                    .chain(lifted)
                    .map(|b| to_world.transform_point3(b))
                    .collect();
            let path = (path.len() > 1).then_some(path);
            Ok(Decision {
                candidates: path.iter().cloned().collect(),
                path,
                ..Default::default()
            })
        }
    }
}

impl PolicySpec {
    /// Whether the loop's final approach and away check apply: policies that plan from the
    /// camera (the oracle knows the scene, the straight line is a reference).
    pub fn perceives(&self) -> bool {
        matches!(
            self.kind,
            PolicyKind::Diffusion { .. } | PolicyKind::TeacherPotentialField { .. }
        )
    }
}

/// The final approach ([`crate::suite::Settings::final_approach_m`]): the straight segment
/// from the robot to the goal (world), when the goal lies within `reach`, the camera sees
/// it, and the body keeps `options`' safety margin along the whole segment from every
/// point of `obstacles` (base frame: the frame's [`obstacle_points`] and what earlier
/// frames saw). `None` otherwise.
pub fn final_approach(
    s: &Scenario,
    robot: &RobotPose,
    obs: &Observation,
    reach: f32,
    obstacles: &[Vec3],
    options: &PlanOptions,
) -> Result<Option<Vec<Vec3>>, Error> {
    let goal = match s.embodiment.mobility {
        Mobility::Ground => s.goal.with_z(0.0),
        Mobility::Aerial => s.goal.with_z(robot.position.z),
    };
    if robot.position.truncate().distance(goal.truncate()) > reach {
        return Ok(None);
    }
    let depth = obs.depth()?;
    if !visible(goal, &obs.pose, &obs.intrinsics, &depth) {
        return Ok(None);
    }
    let camera_to_base = camera_to_base_from_state(&obs.pose)?;
    let to_base = base_to_world(&obs.pose).inverse();
    let origin = s.embodiment.mobility.path_origin(&camera_to_base);
    let mut goal_base = to_base.transform_point3(goal);
    if s.embodiment.mobility == Mobility::Aerial {
        goal_base.z = origin.z;
    }
    let whole = ScoreOptions {
        safety_horizon: f32::INFINITY,
        ..options.score
    };
    let score = score_path(&[origin, goal_base], goal_base, obstacles, &whole)?;
    Ok(score.safe.then(|| vec![robot.position, goal]))
}

/// How far beyond the safety margin a [`back_off`] retreats (metres): enough that the next
/// plan's first samples do not fall inside the margin again. A robot that followed a safe
/// prefix to its end stands right at the margin, not inside it.
pub const BACK_OFF_BEYOND_M: f32 = 0.15;

/// The loop's recovery ([`crate::suite::Settings::back_off`]): where a robot standing
/// within [`BACK_OFF_BEYOND_M`] of its safety margin (body radius + margin of `score`), or
/// inside it, retreats to: straight and horizontally away from the obstacle points within
/// that band (each weighted by how far inside it is), until the nearest is the band's
/// width away. `origin` and `obstacles` in the base frame (distances in the floor plane
/// where `score.planar`). `None` when the robot is clear of the band, when the points in
/// it surround it (no way away), or when the retreat would bring the body closer to any
/// obstacle than it stands.
pub fn back_off(
    origin: Vec3,
    obstacles: &[Vec3],
    score: &ScoreOptions,
) -> Result<Option<Vec3>, Error> {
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

/// Among `(path, safe length)` pairs (world paths starting at the robot), the safe prefix
/// that ends nearest `goal` (horizontally), with its length; a prefix of no length counts
/// for nothing. `None` when no path has one.
pub fn nearest_safe_prefix(
    paths: impl IntoIterator<Item = (Vec<Vec3>, f32)>,
    goal: Vec3,
) -> Option<(Vec<Vec3>, f32)> {
    let end_distance = |p: &[Vec3]| p[p.len() - 1].truncate().distance(goal.truncate());
    paths
        .into_iter()
        .filter_map(|(path, safe)| {
            let prefix = truncate_polyline(&path, safe);
            (prefix.len() > 1 && safe > 0.0).then_some((prefix, safe))
        })
        .min_by(|a, b| end_distance(&a.0).total_cmp(&end_distance(&b.0)))
}

/// The obstacle points of an observation's depth (base frame), as the planner sees them.
pub fn obstacle_points(s: &Scenario, obs: &Observation) -> Result<Vec<Vec3>, Error> {
    let depth = obs.depth()?;
    let camera_to_base = camera_to_base_from_state(&obs.pose)?;
    Ok(point_cloud(
        &depth,
        &obs.intrinsics,
        &camera_to_base,
        &plan_options(s).cloud,
    )?)
}

/// Whether a path (world, starting at the robot) leads away from `goal`: its end is farther
/// from the goal (horizontally) than its start by more than `fraction` of its length.
pub fn leads_away(path: &[Vec3], goal: Vec3, fraction: f32) -> bool {
    let (Some(first), Some(last)) = (path.first(), path.last()) else {
        return false;
    };
    let goal = goal.truncate();
    let length: f32 = path
        .windows(2)
        .map(|w| w[0].truncate().distance(w[1].truncate()))
        .sum();
    last.truncate().distance(goal) - first.truncate().distance(goal) > fraction * length
}

/// The engine's goal rule for a hint ([`GoalUse::Hint`]) applied to a map on the host,
/// through the CPU mirror of its kernel with the engine's parameters.
pub fn hinted_goal(t: &[f32], map: usize, start: Vec2, hint: Vec2) -> Vec2 {
    let p = embodied_diffusion::pipeline::goal_params(map);
    let request = embodied_diffusion::ops::GoalRequest {
        hint: Some(hint.into()),
        ..embodied_diffusion::ops::GoalRequest::new(start.into(), 2.0)
    };
    let mut goal = [0.0f32; 4];
    embodied_diffusion::cpu::planning::select_goal(&p, t, &request.to_floats(), &mut goal);
    Vec2::new(goal[0], goal[1])
}

/// Gains of the map-space potential field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PotentialField {
    /// Untraversable: teacher value below this.
    pub obstacle_below: f32,
    /// Repulsion acts within this many cells.
    pub influence: f32,
    pub attraction: f32,
    pub repulsion: f32,
    pub max_steps: usize,
}

impl Default for PotentialField {
    fn default() -> Self {
        PotentialField {
            obstacle_below: 0.5,
            influence: 6.0,
            attraction: 1.0,
            repulsion: 40.0,
            max_steps: 256,
        }
    }
}

/// Steepest descent over the 8-neighbourhood of U = attraction |c - goal| + sum over
/// obstacle cells within `influence` of 0.5 repulsion (1/d - 1/influence)^2, from `start`
/// until the goal cell or a local minimum (the classic failure of potential fields, kept:
/// this is the baseline). Returns the visited cells, `start` first.
pub fn potential_field_path(
    teacher: &[f32],
    map: usize,
    start: Vec2,
    goal: Vec2,
    o: &PotentialField,
) -> Vec<Vec2> {
    let r = o.influence.ceil() as i32;
    let obstacles: Vec<(i32, i32)> = (0..map * map)
        .filter(|&i| teacher[i] < o.obstacle_below)
        .map(|i| ((i % map) as i32, (i / map) as i32))
        .collect();
    let mut near = vec![Vec::new(); map * map];
    for &(x, y) in &obstacles {
        for dy in -r..=r {
            for dx in -r..=r {
                let (cx, cy) = (x + dx, y + dy);
                if cx >= 0 && cy >= 0 && (cx as usize) < map && (cy as usize) < map {
                    near[cy as usize * map + cx as usize].push((dx * dx + dy * dy) as f32);
                }
            }
        }
    }
    let potential = |x: i32, y: i32| -> f32 {
        let c = Vec2::new(x as f32, y as f32);
        let rep: f32 = near[y as usize * map + x as usize]
            .iter()
            .map(|&d2| {
                let d = d2.sqrt().max(0.5);
                if d < o.influence {
                    0.5 * o.repulsion * (1.0 / d - 1.0 / o.influence).powi(2)
                } else {
                    0.0
                }
            })
            .sum();
        o.attraction * c.distance(goal) + rep
    };
    let (mut x, mut y) = (start.x.round() as i32, start.y.round() as i32);
    let (gx, gy) = (goal.x.round() as i32, goal.y.round() as i32);
    let mut path = vec![Vec2::new(x as f32, y as f32)];
    for _ in 0..o.max_steps {
        if (x, y) == (gx, gy) {
            break;
        }
        let here = potential(x, y);
        let best = (-1..=1)
            .flat_map(|dy| (-1..=1).map(move |dx| (dx, dy)))
            .filter(|&(dx, dy)| (dx, dy) != (0, 0))
            .map(|(dx, dy)| (x + dx, y + dy))
            .filter(|&(nx, ny)| nx >= 0 && ny >= 0 && (nx as usize) < map && (ny as usize) < map)
            .map(|(nx, ny)| (potential(nx, ny), nx, ny))
            .min_by(|a, b| a.0.total_cmp(&b.0));
        match best {
            Some((u, nx, ny)) if u < here => {
                (x, y) = (nx, ny);
                path.push(Vec2::new(x as f32, y as f32));
            }
            _ => break,
        }
    }
    path
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k() -> Intrinsics {
        embodied_diffusion_scenes::render::intrinsics_for(112, 112, 70.0)
    }

    #[test]
    fn a_goal_ahead_projects_into_the_map_and_one_behind_is_clamped_toward_it() {
        let pose = [0.0, 0.0, 0.3, 0.0, 0.12, 0.0];
        // On the floor ahead: centre column; 4 m away it sits 0.075 rad below the horizon,
        // above the optical axis (pitched down 0.12), 1.5 m away 0.2 rad, below the axis.
        let far = goal_cell(Vec3::new(4.0, 0.0, 0.0), &pose, &k(), 64);
        let near = goal_cell(Vec3::new(1.5, 0.0, 0.0), &pose, &k(), 64);
        let row = |angle_below_axis: f32| 31.5 + angle_below_axis.tan() * k().fy * 64.0 / 112.0;
        assert!(
            (far.x - 31.5).abs() < 0.6 && (far.y - row(0.075 - 0.12)).abs() < 0.5,
            "{far} vs row {}",
            row(0.075 - 0.12)
        );
        assert!(
            (near.y - row((0.3f32 / 1.5).atan() - 0.12)).abs() < 0.5,
            "{near}"
        );
        // To the left (+y) and behind: clamped to the left edge of the view.
        let l = goal_cell(Vec3::new(-2.0, 3.0, 0.0), &pose, &k(), 64);
        assert!(l.x < 8.0, "{l}");
        let r = goal_cell(Vec3::new(1.0, -5.0, 0.0), &pose, &k(), 64);
        assert!(r.x > 56.0, "{r}");
        // A goal to the right of a robot turned left projects right of centre.
        let turned = [0.0, 0.0, 0.3, 0.0, 0.12, 0.5];
        assert!(goal_cell(Vec3::new(4.0, 0.0, 0.0), &turned, &k(), 64).x > 40.0);
    }

    /// Behind a gate barrier the goal is occluded (the camera sees the barrier nearer than
    /// the goal); in an empty room it is in plain view.
    #[test]
    fn an_occluded_goal_is_not_visible_and_an_open_one_is() {
        use embodied_diffusion_scenes::render::render;
        let s = Scenario::new("G", embodied_diffusion_scenes::SceneKind::Gate, 0, "ugv").unwrap();
        let pose = s.start.camera_state(s.embodiment.pitch.0);
        let k = k();
        let seen = |scene: &embodied_diffusion_scenes::Scene| {
            let r = render(scene, &pose, &k);
            let depth = DepthImage::from_metres(r.width, r.height, r.depth).unwrap();
            visible(goal_view(s.goal, &pose, &k, 64).1, &pose, &k, &depth)
        };
        assert!(!seen(&s.scene), "the goal behind the barrier");
        let empty = embodied_diffusion_scenes::Scene {
            solids: vec![],
            ..s.scene.clone()
        };
        assert!(seen(&empty), "the goal in an empty room");
    }

    /// An empty room with the goal 1.5 m ahead of the start: the final approach drives
    /// straight there; not with a post too close beside the segment, a goal out of reach,
    /// or one behind.
    #[test]
    fn final_approach_takes_a_clear_visible_goal_in_reach_only() {
        use embodied_diffusion_scenes::render::render;
        use embodied_diffusion_scenes::scene::{Class, Obb, Solid};
        for e in ["ugv", "uav"] {
            let base =
                Scenario::new("R", embodied_diffusion_scenes::SceneKind::Room, 1, e).unwrap();
            let robot = base.start;
            let ahead = Vec3::new(robot.yaw.cos(), robot.yaw.sin(), 0.0);
            let at_with = |scene: &embodied_diffusion_scenes::Scene,
                           goal: Vec3,
                           reach: f32,
                           options: &PlanOptions| {
                let s = Scenario {
                    scene: scene.clone(),
                    goal,
                    ..base.clone()
                };
                let pose = robot.camera_state(s.embodiment.pitch.0);
                let obs = Observation {
                    pose,
                    render: render(&s.scene, &pose, &k()),
                    intrinsics: k(),
                };
                let seen = obstacle_points(&s, &obs).unwrap();
                final_approach(&s, &robot, &obs, reach, &seen, options).unwrap()
            };
            let at = |scene: &embodied_diffusion_scenes::Scene, goal: Vec3, reach: f32| {
                at_with(scene, goal, reach, &plan_options(&base))
            };
            let empty = embodied_diffusion_scenes::Scene {
                solids: vec![],
                ..base.scene.clone()
            };
            let goal = (robot.position + 1.5 * ahead).with_z(base.goal.z);
            let path = at(&empty, goal, 2.0).unwrap_or_else(|| panic!("{e}: a clear goal"));
            assert_eq!(path, vec![robot.position, goal], "{e}");
            assert!(at(&empty, goal, 1.0).is_none(), "{e}: out of reach");
            let behind = (robot.position - 1.5 * ahead).with_z(base.goal.z);
            assert!(at(&empty, behind, 2.0).is_none(), "{e}: not seen");
            // A 0.1 m post beside the segment (not hiding the goal), its centre `off` from
            // the segment's line.
            let beside = Vec3::new(-ahead.y, ahead.x, 0.0);
            let post_at = |off: f32| {
                let c = robot.position + 0.9 * ahead + off * beside;
                embodied_diffusion_scenes::Scene {
                    solids: vec![Solid {
                        class: Class::Box,
                        shape: Obb::from_bounds(
                            Vec3::new(c.x - 0.05, c.y - 0.05, 0.0),
                            Vec3::new(c.x + 0.05, c.y + 0.05, 2.0),
                        ),
                        material: 0,
                    }],
                    ..base.scene.clone()
                }
            };
            // Its surface 0.2 m from the line: the body would pass closer than radius + margin.
            assert!(
                at(&post_at(0.25), goal, 2.0).is_none(),
                "{e}: a post beside the way"
            );
            // Its surface 0.3 m from the line: the body passes 0.05 m from it, inside the
            // default 0.1 m margin, outside a 0.02 m one (the loop's `safety_margin_m`).
            let near = post_at(0.35);
            assert!(at(&near, goal, 2.0).is_none(), "{e}: inside the margin");
            let mut small = plan_options(&base);
            small.score.safety_margin = 0.02;
            assert!(
                at_with(&near, goal, 2.0, &small).is_some(),
                "{e}: outside a 0.02 m margin"
            );
        }
    }

    /// The narrow margin is tried only where the full margin selects nothing, kept only
    /// where it selects something, and never above the full margin.
    #[test]
    fn the_narrow_margin_applies_only_where_the_full_margin_finds_nothing() {
        let options = PlanOptions::ground(0.3).with_body_radius(0.25);
        let full = options.score.safety_margin;
        // A plan "selects" when the margin used is at most `fits`; it returns that margin.
        let plan_for = |fits: f32| {
            move |o: &PlanOptions| -> Result<(f32, bool), ()> {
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

    /// Two unsafe candidates toward a goal 4 m ahead: the one whose safe prefix ends nearer
    /// the goal wins, though its whole path ends farther away; a prefix of no length never.
    #[test]
    fn the_partial_step_is_the_safe_prefix_that_ends_nearest_the_goal() {
        let goal = Vec3::new(4.0, 0.0, 0.0);
        let o = Vec3::ZERO;
        let short = vec![o, Vec3::new(3.5, 0.0, 0.0)];
        let long = vec![o, Vec3::new(1.0, 1.0, 0.0), Vec3::new(2.0, 0.0, 0.0)];
        let (prefix, length) =
            nearest_safe_prefix([(short.clone(), 0.5), (long.clone(), 2.0)], goal).unwrap();
        assert_eq!(length, 2.0);
        assert_eq!(prefix.len(), 3, "{prefix:?}");
        assert!(prefix[2].distance(Vec3::new(1.0, 1.0, 0.0).lerp(long[2], 0.414)) < 0.01);
        let (prefix, _) = nearest_safe_prefix([(short.clone(), 3.0), (long, 2.0)], goal).unwrap();
        assert_eq!(prefix, vec![o, Vec3::new(3.0, 0.0, 0.0)]);
        assert_eq!(nearest_safe_prefix([(short, 0.0)], goal), None);
    }

    #[test]
    fn a_path_that_turns_its_back_on_the_goal_leads_away() {
        let goal = Vec3::new(5.0, 0.0, 0.0);
        let o = Vec3::ZERO;
        let toward = [o, Vec3::new(1.0, 0.0, 0.0)];
        let sideways = [o, Vec3::new(0.0, 1.0, 0.0)];
        let back = [o, Vec3::new(-0.7, 0.7, 0.0)];
        assert!(!leads_away(&toward, goal, 0.3));
        assert!(
            !leads_away(&sideways, goal, 0.3),
            "a detour beside an obstacle"
        );
        assert!(leads_away(&back, goal, 0.3));
        assert!(!leads_away(&[o], goal, 0.3));
    }

    #[test]
    fn potential_field_walks_around_a_wall_or_stops_in_a_local_minimum() {
        let m = 64;
        // Free map: a straight descent to the goal.
        let free = vec![1.0; m * m];
        let p = potential_field_path(
            &free,
            m,
            Vec2::new(31.0, 63.0),
            Vec2::new(31.0, 10.0),
            &PotentialField::default(),
        );
        assert_eq!(*p.last().unwrap(), Vec2::new(31.0, 10.0));
        assert_eq!(p.len(), 54);
        // A wall across the middle with a gap on the right: the straight line is blocked;
        // the descent must never enter an obstacle cell.
        let mut wall = vec![1.0; m * m];
        for x in 0..50 {
            for y in 30..33 {
                wall[y * m + x] = 0.0;
            }
        }
        let p = potential_field_path(
            &wall,
            m,
            Vec2::new(31.0, 63.0),
            Vec2::new(31.0, 10.0),
            &PotentialField::default(),
        );
        assert!(p
            .iter()
            .all(|c| wall[c.y as usize * m + c.x as usize] > 0.5));
        let end = *p.last().unwrap();
        assert!(
            end.y > 32.0,
            "a wide wall traps the field below it (local minimum), ended at {end}"
        );
    }
}
