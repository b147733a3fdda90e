//! What picks the robot's next path: the diffusion planner (the engine's `infer`, then the
//! geometry module's lifting and potential-field selection, or its first candidate without
//! scoring, as NoMaD does) and baselines in the same loop: candidates without the network
//! (a fan of arcs, the geometry-only baseline), a potential field on the teacher map and a
//! straight line to the goal.
//!
//! How the world goal enters the image-space goal ([`goal_cell`]): the goal (on the floor
//! for ground robots, at flight height for drones) is projected into the current frame;
//! when it lies in front of the camera and inside the image its map cell is the goal. Else
//! the goal is replaced by the point 2.5 m away in its direction, its bearing clamped to
//! the field of view minus 5 degrees, and that point's cell is used: the planner heads
//! toward the goal and the goal comes into view as the robot turns.

use embodied_diffusion::geometry::{
    camera_to_base_from_state, project_cell, DepthImage, Intrinsics,
};
use embodied_diffusion::navigator::{Navigator, NavigatorOptions, Pose, Proposal, Step, View};
use embodied_diffusion::pipeline::default_start;
use embodied_diffusion::sampler::SamplerKind;
use embodied_diffusion::{Engine, Frame, Prediction};
use embodied_diffusion_scenes::teacher::{teacher_map, TeacherTables};
use embodied_diffusion_scenes::trajectory::{natural_spline, rasterise, SupervisionOptions};
use embodied_diffusion_scenes::Render;
use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};

use crate::oracle::{oracle_path, OracleOptions};
use crate::robot::RobotPose;
use crate::world::Scenario;
use crate::Error;

/// The navigator's goal and selection rules, as suites name them.
pub use embodied_diffusion::navigator::{GoalUse, Selection};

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
    /// Candidates without the network, the geometry-only baseline: a fan of arcs on the map
    /// from the start cell to the goal cell ([`geometric_prediction`]), then exactly the
    /// method's navigator: lifted through depth, refined, scored among what the robot
    /// remembers, the same rules. What the method gains over it is what the model earns.
    Geometric {
        #[serde(default = "four")]
        candidates: usize,
        /// The teacher's map (which knows every class) in place of the all-ones map: the
        /// loop with a perfect traversability map and no network, the bound of what a
        /// learned map can add through it.
        #[serde(default)]
        teacher_map: bool,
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
        if let PolicyKind::Geometric { candidates: 0, .. } = self.kind {
            return Err(Error(format!(
                "policy `{}`: a geometric policy needs at least 1 candidate",
                self.name
            )));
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

/// The goal rule lives in the engine (robot apps and the ROS 2 node use it too).
pub use embodied_diffusion::geometry::{goal_cell, goal_view};
/// Whether the camera sees a point (the navigator's visibility rule).
pub use embodied_diffusion::navigator::rules::visible;

/// The plan options of a scenario's body (the navigator's defaults).
pub fn plan_options(s: &Scenario) -> embodied_diffusion::PlanOptions {
    let e = &s.embodiment;
    NavigatorOptions::for_body(e.name, e.mobility, e.body_height, e.radius).plan
}

/// One step of a policy through the navigator: the diffusion planner runs the navigator
/// whole; the teacher baseline proposes its path to the navigator's rules; the references
/// (straight line, oracle) are followed as given.
pub fn step(
    policy: &PolicySpec,
    navigator: &mut Navigator,
    engine: Option<&mut Engine>,
    s: &Scenario,
    robot: &RobotPose,
    obs: Option<&Observation>,
) -> Result<Step, Error> {
    let pose = Pose::from_camera_state(robot.camera_state(s.embodiment.pitch.0))?;
    let Some(obs) = obs.filter(|_| policy.perceives()) else {
        let path = match &policy.kind {
            PolicyKind::Oracle { margin } => {
                let o = OracleOptions {
                    margin: *margin,
                    ..Default::default()
                };
                oracle_path(s, robot.position.truncate(), robot.position.z, &o)
            }
            _ => Some(vec![
                robot.position,
                Vec3::new(s.goal.x, s.goal.y, robot.position.z),
            ]),
        };
        return Ok(navigator.step_unchecked(&pose, path)?);
    };
    let depth = obs.depth()?;
    let view = View {
        depth: &depth,
        intrinsics: obs.intrinsics,
        pose,
    };
    match &policy.kind {
        PolicyKind::Diffusion { .. } => {
            let engine = engine.ok_or_else(|| {
                Error(format!(
                    "policy `{}` needs an engine (pass --weights)",
                    policy.name
                ))
            })?;
            let frame = Frame::rgb8(obs.render.width, obs.render.height, &obs.render.rgb);
            Ok(navigator.step(engine, &frame, &view)?)
        }
        PolicyKind::Geometric {
            candidates,
            teacher_map,
        } => {
            let mut prediction = geometric_prediction(navigator, &view, *candidates)?;
            if *teacher_map {
                prediction.traversability = teacher_traversability(s, obs)?;
            }
            let mut step = navigator.step_predicted(&view, &prediction)?;
            // Nothing was inferred.
            step.inference_ms = None;
            Ok(step)
        }
        PolicyKind::TeacherPotentialField { goal } => {
            // Without usable depth the navigator scans whatever is proposed.
            let proposal = if navigator.depth_missing(&view) {
                Proposal::default()
            } else {
                teacher_proposal(s, obs, &depth, *goal, navigator)?
            };
            Ok(navigator.step_proposed(&view, proposal)?)
        }
        _ => unreachable!("the references do not perceive"),
    }
}

/// Side of the maps the baselines draw on (the shipped model's).
const MAP: usize = 64;

/// The geometry-only baseline's stand-in for an inference: `candidates` arcs from the map's
/// start cell to the navigator's goal cell for this frame (the projected goal, or its hint
/// where the goal is occluded: no learned map moves it), drawn as the trainer draws its
/// synthetic paths (a natural spline through the training's number of control points,
/// rasterised). Arc i of K bows sideways at its middle by (2 i / (K - 1) - 1) times twice
/// the training paths' offset sd (`SupervisionOptions::sigma_fraction` of |goal - start|):
/// the fan spans the supervision's +-2 sd, straight for K = 1. The traversability map is
/// all ones: the loop sees only depth.
pub fn geometric_prediction(
    navigator: &Navigator,
    view: &View,
    candidates: usize,
) -> Result<Prediction, Error> {
    let o = navigator.infer_options(view, MAP)?;
    let start = Vec2::from(default_start(MAP));
    let goal = o
        .goal
        .or(o.goal_hint)
        .map(Vec2::from)
        .ok_or_else(|| Error("the navigator gave no goal cell for this frame".into()))?;
    let supervision = SupervisionOptions::default();
    let axis = goal - start;
    let side = Vec2::new(-axis.y, axis.x).normalize_or_zero();
    let heatmaps = (0..candidates)
        .map(|i| {
            let spread = if candidates == 1 {
                0.0
            } else {
                2.0 * i as f32 / (candidates - 1) as f32 - 1.0
            };
            let bow = spread * 2.0 * supervision.sigma_fraction * axis.length();
            let n = supervision.waypoints;
            let control: Vec<Vec2> = std::iter::once(start)
                .chain((1..=n).map(|k| {
                    let f = k as f32 / (n + 1) as f32;
                    start + axis * f + side * bow * 4.0 * f * (1.0 - f)
                }))
                .chain(std::iter::once(goal))
                .collect();
            rasterise(&natural_spline(&control, 0.25), MAP)
                .into_iter()
                .map(f32::from)
                .collect()
        })
        .collect();
    Ok(Prediction {
        map_size: MAP,
        traversability: vec![1.0; MAP * MAP],
        heatmaps,
        start: start.into(),
        goal: goal.into(),
        goal_from_caller: true,
        backend: "none (geometric baseline)".into(),
        ..Default::default()
    })
}

/// The teacher's map of the observation's frame on the baselines' grid.
fn teacher_traversability(s: &Scenario, obs: &Observation) -> Result<Vec<f32>, Error> {
    // The built-in tables, parsed once per process rather than per planning step.
    static TABLES: std::sync::OnceLock<TeacherTables> = std::sync::OnceLock::new();
    let table = TABLES
        .get_or_init(TeacherTables::builtin)
        .get(s.embodiment.name)?;
    Ok(teacher_map(
        &obs.render,
        &s.scene,
        &s.embodiment,
        obs.pose[2],
        table,
        MAP,
    ))
}

/// The teacher baseline's path: steepest descent on the teacher map's potential field,
/// lifted through depth like the diffusion candidates.
fn teacher_proposal(
    s: &Scenario,
    obs: &Observation,
    depth: &DepthImage,
    goal_use: GoalUse,
    navigator: &Navigator,
) -> Result<Proposal, Error> {
    let to_world = embodied_diffusion::navigator::rules::base_to_world_from_state(&obs.pose);
    let camera_to_base = camera_to_base_from_state(&obs.pose)?;
    let options = navigator.plan_options();
    let map = MAP;
    let teacher = teacher_traversability(s, obs)?;
    let start = Vec2::new((map as f32 - 1.0) / 2.0, map as f32 - 1.0);
    let (cell, target) = goal_view(s.goal, &obs.pose, &obs.intrinsics, map);
    let goal = if goal_use.as_hint(target, &obs.pose, &obs.intrinsics, depth) {
        hinted_goal(&teacher, map, start, cell)
    } else {
        cell
    };
    let cells = potential_field_path(&teacher, map, start, goal, &PotentialField::default());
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
                depth,
                &obs.intrinsics,
                &camera_to_base,
                &options.projection,
            )
        })
        .collect();
    let path: Vec<Vec3> = std::iter::once(s.embodiment.mobility.path_origin(&camera_to_base))
        .chain(lifted)
        .map(|b| to_world.transform_point3(b))
        .collect();
    let path = (path.len() > 1).then_some(path);
    Ok(Proposal {
        candidates: path.iter().cloned().collect(),
        path,
        // The teacher's map keeps the body out of what it marks, as the model's does.
        traversability: Some((map, teacher)),
        ..Default::default()
    })
}

impl PolicySpec {
    /// Whether the loop's final approach and away check apply: policies that plan from the
    /// camera (the oracle knows the scene, the straight line is a reference).
    pub fn perceives(&self) -> bool {
        matches!(
            self.kind,
            PolicyKind::Diffusion { .. }
                | PolicyKind::Geometric { .. }
                | PolicyKind::TeacherPotentialField { .. }
        )
    }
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

    /// The fan: K arcs from the start cell to the goal cell, ordered from one side to the
    /// other, the outer ones bowing by 2 sd of the training paths' offsets, symmetric about
    /// the straight line; each draws waypoints that end at the goal.
    #[test]
    fn the_geometric_fan_spans_the_supervision_offsets_symmetrically() {
        use embodied_diffusion::geometry::{heatmap_waypoints, WaypointOptions};
        let s = Scenario::new(
            "C",
            embodied_diffusion_scenes::SceneKind::Corridor,
            0,
            "ugv",
        )
        .unwrap();
        let pose = s.start.camera_state(s.embodiment.pitch.0);
        let k = k();
        let r = embodied_diffusion_scenes::render::render(&s.scene, &pose, &k);
        let depth = DepthImage::from_metres(r.width, r.height, r.depth).unwrap();
        let mut nav = Navigator::new(NavigatorOptions::for_body(
            s.embodiment.name,
            s.embodiment.mobility,
            s.embodiment.body_height,
            s.embodiment.radius,
        ))
        .unwrap();
        nav.set_goal(Vec3::new(s.goal.x, s.goal.y, 0.0)).unwrap();
        let view = View {
            depth: &depth,
            intrinsics: k,
            pose: Pose::from_camera_state(pose).unwrap(),
        };
        let p = geometric_prediction(&nav, &view, 5).unwrap();
        let (start, goal) = (Vec2::from(p.start), Vec2::from(p.goal));
        let side = Vec2::new(-(goal - start).y, (goal - start).x).normalize();
        let apex = |h: &[f32]| {
            let w = heatmap_waypoints(h, 64, start, goal, &WaypointOptions::default()).unwrap();
            let path = w.path().expect("a drawn arc").to_vec();
            assert!(
                path.last().unwrap().distance(goal) < 1.5,
                "ends at the goal: {path:?}"
            );
            path.iter()
                .map(|c| (*c - start).dot(side))
                .fold(0.0f32, |a, d| if d.abs() > a.abs() { d } else { a })
        };
        let bows: Vec<f32> = p.heatmaps.iter().map(|h| apex(h)).collect();
        let expected = 2.0 * SupervisionOptions::default().sigma_fraction * (goal - start).length();
        assert!(bows.windows(2).all(|w| w[0] < w[1]), "ordered: {bows:?}");
        assert!(bows[2].abs() < 1.0, "the middle arc is straight: {bows:?}");
        assert!((bows[4] + bows[0]).abs() < 1.0, "symmetric: {bows:?}");
        assert!(
            (bows[4] - expected).abs() < 1.5,
            "outer bow {} vs {expected}",
            bows[4]
        );
        assert!(p.traversability.iter().all(|&t| t == 1.0));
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
