//! The navigator: a stateful local planner for one robot and one goal, the loop that the
//! closed-loop evaluation measures (eval/RESULTS.md) and that the ROS 2 node runs.
//!
//! Per step it takes the frame's depth, the intrinsics and the robot's odometry pose
//! ([`View`]), with the goal in the odometry (world) frame ([`Navigator::set_goal`]), and
//! returns what to do ([`Step`]): the path to follow in the world and base frames and the
//! [`Action`]. Between steps [`Navigator::command`] turns the current path (or the scan
//! heading) into a velocity command at any control rate. It uses only what a robot has:
//! the camera, its depth, odometry and the goal.
//!
//! What it adds to the engine's single-frame planner ([`crate::Prediction::plan`]), each a
//! [`NavigatorOptions`] field with the default the evaluation measured:
//! - the goal projected into each frame, as a hint where it is occluded
//!   ([`GoalUse`]); candidates bent clear of obstacles before they are scored
//!   ([`crate::geometry::PlanOptions::refine`]);
//! - an obstacle memory of earlier frames ([`ObstacleMemory`]), registered by odometry;
//! - optionally, for a robot on the floor, keep-out points where the traversability map
//!   marks floor that depth shows nothing on (water, mud: [`crate::geometry::keep_out`]),
//!   obstacles beside the depth cloud's;
//! - optionally, seen space ([`SeenSpace`]): a path is cut where the body would enter
//!   space no frame has seen, and the robot turns to look along a path cut short;
//! - a narrow margin where no candidate keeps the full one (an opening narrower than the
//!   body plus its margins on both sides);
//! - the final approach to a goal in view, straight where the body fits;
//! - paths cut where they turn back, and rejected when they lead away from the goal or are
//!   too short to move the body;
//! - a scan (turning in place through a sweep around the goal's bearing) where no path is
//!   usable, and optionally a back-off from obstacles at the margin;
//! - the tracking controller ([`control`]).

pub mod control;
pub mod memory;
pub mod path;
pub mod rules;
pub mod seen;

use glam::{Affine3A, EulerRot, Vec2, Vec3};

pub use control::{MotionLimits, Tracking, Velocity};
pub use memory::ObstacleMemory;
pub use seen::{SeenBand, SeenOptions, SeenSpace};

use crate::engine::{Engine, Prediction, RobotState};
use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::geometry::camera::optical_to_body;
use crate::geometry::{
    camera_to_base_from_state, goal_view, keep_out_points, point_cloud, CandidatePlan,
    CandidateStatus, DepthImage, Intrinsics, KeepOutOptions, Mobility, Plan, PlanOptions,
    RefineOptions,
};
use crate::pipeline::{Conditioning, InferOptions};
use crate::sampler::SamplerKind;
use path::{nearest_safe_prefix, path_length, truncate_polyline};
use rules::{
    approach_is_clear, back_off, base_to_world_from_state, goal_at_body, plan_with_narrow_margin,
    sweep_restarts, to_follow, visible, SWEEP_DEGREES,
};

/// Beyond one planning period's drive, the part of a path that must also be safe (metres).
pub const STOPPING_ROOM_M: f32 = 0.25;

/// A robot this close (metres) to its path's end, the end its nearest path point, is done
/// with the path ([`Navigator::idle`]); the tracker reaches the end exactly when aligned.
const PATH_END_REACHED_M: f32 = 0.02;

/// A robot facing its scan heading to within this (radians, about 1 degree) is done turning.
const SCAN_HEADING_REACHED_RAD: f32 = 0.02;

/// How the planner chooses among its candidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "snake_case")
)]
pub enum Selection {
    /// The geometry module's score (goal progress and obstacle clearance); the navigator
    /// follows the selected candidate's safe prefix.
    #[default]
    Score,
    /// The first candidate, unscored and whole (as NoMaD does): a baseline.
    First,
}

/// How the world goal's map cell reaches the planner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "snake_case")
)]
pub enum GoalUse {
    /// As a hint: the cell itself where the map finds it traversable, else the deepest
    /// traversable region in its direction ([`InferOptions::goal_hint`]). A goal behind a
    /// barrier becomes the opening toward it.
    #[default]
    Hint,
    /// The cell as the goal, even on a wall.
    Exact,
    /// The cell as the goal where the camera sees the goal point ([`rules::visible`]), a
    /// hint where it is occluded.
    ExactWhereVisible,
}

impl GoalUse {
    /// Whether the goal cell of the world point `target` goes to the planner as a hint.
    pub fn as_hint(
        self,
        target: Vec3,
        pose: &[f32; 6],
        k: &Intrinsics,
        depth: &DepthImage,
    ) -> bool {
        match self {
            GoalUse::Hint => true,
            GoalUse::Exact => false,
            GoalUse::ExactWhereVisible => !visible(target, pose, k, depth),
        }
    }
}

/// Everything the navigator does, with the defaults the evaluation measured
/// ([`NavigatorOptions::for_embodiment`]).
#[derive(Debug, Clone, PartialEq)]
pub struct NavigatorOptions {
    /// The embodiment the weights condition on (`ugv`, `uav` in the shipped file).
    pub embodiment: String,
    /// The body, the obstacle cloud, lifting, scoring (body radius, safety margin) and
    /// refinement. Its `score.safety_horizon` is set by the navigator: the robot's drive
    /// over one planning period plus [`STOPPING_ROOM_M`].
    pub plan: PlanOptions,
    /// Candidates K per inference.
    pub candidates: usize,
    /// Denoising steps per inference.
    pub steps: usize,
    /// The sampler.
    pub sampler: SamplerKind,
    /// The UNet's conditioning inputs (both by default; ablations turn one off).
    pub conditioning: Conditioning,
    /// How a candidate is chosen.
    pub selection: Selection,
    /// How the world goal enters the image-space goal.
    pub goal_use: GoalUse,
    /// The seed of the first inference; each step after adds one.
    pub seed: u32,
    /// Seconds the robot follows one plan before the next (the evaluation's period; a node
    /// replans as fast as it infers, and this sets how much of a path must be safe).
    pub planning_period_s: f32,
    /// A robot done with its step before the period ends (standing at its path's end,
    /// facing its scan heading, or without a path) plans again then instead of standing
    /// until the period is over, but no sooner than this many seconds after the frame it
    /// last planned on (the evaluation's stand-in for the time an inference takes; a node's
    /// inference takes its own time). `None`: every `planning_period_s` only.
    /// [`Navigator::wants_plan`] applies it.
    pub replan_when_idle_s: Option<f32>,
    /// Arrived: the robot within this horizontal distance of the goal (metres).
    pub goal_radius_m: f32,
    /// Final approach: within this distance (metres) of a goal the camera sees, drive the
    /// straight segment to it when that keeps the body's safety margin from every known
    /// obstacle (0: never).
    pub final_approach_m: f32,
    /// A path whose end is farther from the goal than its start by more than this fraction
    /// of its length leads away from the goal (about 120 degrees off at 0.5) and is not
    /// followed. `None`: every path is followed.
    pub away_fraction: Option<f32>,
    /// Candidates and the final approach keep clear of what earlier frames saw, not only
    /// the current frame ([`ObstacleMemory`], registered by the odometry pose).
    pub obstacle_memory: bool,
    /// Floor the traversability map marks as not traversable, where no depth obstacle
    /// explains it, becomes obstacle points beside the depth cloud's (scored, bent around,
    /// kept for a few frames): what depth cannot see (water, mud, keep-out paint) keeps a
    /// ground robot out (a drone flies over the floor: leave it `None`). `None` by default:
    /// with the teacher's map it takes the ugv past every floor hazard of the evaluation,
    /// but the shipped model's map does not mark them, and its errors at barriers' feet
    /// cost the ugv 5 of 25 goals of the full suite (eval/RESULTS.md, "Floor hazards").
    /// `Some(KeepOutOptions::default())` where the map earns it.
    pub keep_out: Option<KeepOutOptions>,
    /// Obstacle points farther than this from the camera (metres) count for their own
    /// frame but are not remembered: stereo depth noise grows with the square of range (a
    /// D435's 4 m points scatter by about 16 cm), and an outlier remembered stays for the
    /// whole episode; what is far now is seen again, better, when near. `None`: every
    /// point is remembered.
    pub memory_range_m: Option<f32>,
    /// Where no candidate keeps the safety margin, one that keeps this smaller margin
    /// (metres) is accepted; ignored where not below the safety margin. `None`: the full
    /// margin only.
    pub narrow_margin_m: Option<f32>,
    /// A path shorter than this (metres) is no usable path (0: every path is).
    pub min_path_m: f32,
    /// A scan's sweep starts again from its first heading only once the robot has moved
    /// this far (metres) from where it began (0: any usable path restarts it).
    pub sweep_reset_m: f32,
    /// A path is cut at its point farthest from the robot before the rules judge it.
    pub cut_turning_back: bool,
    /// Without a usable path, a robot at or inside its safety margin backs off straight
    /// away from the obstacles near it ([`rules::back_off`]) before it scans.
    pub back_off: bool,
    /// Where no candidate is safe, follow the safe prefix of the candidate that ends nearest
    /// the goal when it is at least this long (metres). `None`: scan instead.
    pub partial_prefix_m: Option<f32>,
    /// Without a usable path, turn in place through the sweep (+45, -45, +90, -90, +135,
    /// -135 degrees around the goal's bearing) and plan again. False: stand still
    /// ([`Action::NoPath`]).
    pub scan: bool,
    /// Space no frame has seen is unknown, not free ([`SeenSpace`]): a path is cut where,
    /// within the safety horizon, the body would first reach into it; a cut path shorter
    /// than `min_path_m` makes the robot turn toward where it led and look (a scan step
    /// whose heading is the path's, once; again there it scans as usual). On by default
    /// (no collision in the evaluation's 150 episodes of seeds 0-14 against 2, eval/RESULTS.md,
    /// "Sensors a robot has"); `None`: what the camera has not seen counts as free.
    pub seen_space: Option<SeenOptions>,
    /// How the controller follows a path.
    pub tracking: Tracking,
    /// The robot's speed and turn-rate limits and the tracker's look-ahead.
    pub limits: MotionLimits,
}

impl NavigatorOptions {
    /// The defaults for a body: `mobility`, `body_height` metres tall (ground robots) and
    /// `radius` metres wide.
    pub fn for_body(embodiment: &str, mobility: Mobility, body_height: f32, radius: f32) -> Self {
        let mut plan = match mobility {
            Mobility::Ground => PlanOptions::ground(body_height),
            Mobility::Aerial => PlanOptions::aerial(),
        }
        .with_body_radius(radius);
        plan.refine = Some(RefineOptions::default());
        NavigatorOptions {
            embodiment: embodiment.to_string(),
            plan,
            candidates: 4,
            steps: 20,
            sampler: SamplerKind::default(),
            conditioning: Conditioning::default(),
            selection: Selection::default(),
            goal_use: GoalUse::default(),
            seed: 0,
            planning_period_s: 2.0,
            replan_when_idle_s: Some(0.5),
            goal_radius_m: 0.5,
            final_approach_m: 2.0,
            away_fraction: Some(0.5),
            obstacle_memory: true,
            keep_out: None,
            memory_range_m: None,
            narrow_margin_m: Some(0.05),
            min_path_m: 0.15,
            sweep_reset_m: 0.5,
            cut_turning_back: true,
            back_off: false,
            partial_prefix_m: None,
            scan: true,
            seen_space: Some(SeenOptions::for_body(mobility, body_height)),
            tracking: Tracking::default(),
            limits: MotionLimits::for_mobility(mobility),
        }
    }

    /// The defaults for the built-in embodiments (the evaluation's bodies): `uav` (and
    /// `drone`) fly, 0.3 m tall and 0.25 m in radius; the others walk, 0.4 m tall and 0.25 m
    /// in radius.
    pub fn for_embodiment(name: &str) -> Self {
        let mobility = Mobility::of_embodiment(name);
        let height = match mobility {
            Mobility::Aerial => 0.3,
            Mobility::Ground => 0.4,
        };
        Self::for_body(name, mobility, height, 0.25)
    }

    /// Keep-out points on (their defaults) or off. Only for a robot on the floor: a drone
    /// flies over floor hazards, and its keep-out stays off whatever `on` says. The node's
    /// parameter, the Python binding and the evaluation's setting all go through here.
    pub fn set_keep_out(&mut self, on: bool) {
        self.keep_out =
            (on && self.plan.mobility == Mobility::Ground).then(KeepOutOptions::default);
    }

    /// The checks a path passes before it is followed.
    pub fn path_checks(&self) -> rules::PathChecks {
        rules::PathChecks {
            away_fraction: self.away_fraction,
            min_path_m: self.min_path_m,
            cut_turning_back: self.cut_turning_back,
        }
    }

    /// Checks every option; the error names the field and what it accepts.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, detail: String| Error::InvalidValue {
            what: format!("navigator option `{field}`"),
            detail,
        };
        if self.candidates == 0 || self.steps == 0 {
            return Err(bad(
                "candidates / steps",
                format!("{} / {}: need at least 1 each", self.candidates, self.steps),
            ));
        }
        let distances = [
            ("planning_period_s", self.planning_period_s, true),
            ("goal_radius_m", self.goal_radius_m, true),
            ("final_approach_m", self.final_approach_m, false),
            ("min_path_m", self.min_path_m, false),
            ("sweep_reset_m", self.sweep_reset_m, false),
        ];
        for (field, v, positive) in distances {
            if !v.is_finite() || v < 0.0 || (positive && v == 0.0) {
                let need = if positive { "positive" } else { ">= 0" };
                return Err(bad(field, format!("{v}: need a finite number {need}")));
            }
        }
        let optional = [
            ("away_fraction", self.away_fraction, false),
            ("narrow_margin_m", self.narrow_margin_m, false),
            ("replan_when_idle_s", self.replan_when_idle_s, true),
            ("memory_range_m", self.memory_range_m, true),
            ("partial_prefix_m", self.partial_prefix_m, true),
        ];
        for (field, v, positive) in optional {
            if let Some(v) = v.filter(|&v| !v.is_finite() || v < 0.0 || (positive && v == 0.0)) {
                return Err(bad(
                    field,
                    format!("{v}: need a finite number >= 0, or None"),
                ));
            }
        }
        self.plan.score.validate()?;
        if let Some(k) = &self.keep_out {
            k.validate()?;
        }
        if let Some(r) = &self.plan.refine {
            r.validate()?;
        }
        self.limits.validate()
    }
}

/// Where the robot is when a frame is taken: the engine's camera state, the base frame's
/// pose in the odometry (world) frame and the camera's optical frame in the base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// The camera body's pose [x, y, z, roll, pitch, yaw] in the world (the network's s).
    pub camera_state: [f32; 6],
    /// Base frame to world (odometry).
    pub base_to_world: Affine3A,
    /// The camera's optical frame (z forward, x right, y down) to the base frame.
    pub camera_to_base: Affine3A,
}

impl Pose {
    /// From the camera state alone (no calibrated mount): the base frame is gravity-aligned
    /// on the floor (z = 0) below the camera, heading along its yaw
    /// ([`camera_to_base_from_state`]).
    pub fn from_camera_state(camera_state: [f32; 6]) -> Result<Pose> {
        Ok(Pose {
            camera_to_base: camera_to_base_from_state(&camera_state)?,
            base_to_world: base_to_world_from_state(&camera_state),
            camera_state,
        })
    }

    /// From odometry (the base frame in the world) and the camera's mount (its optical
    /// frame in the base frame, as TF gives it).
    pub fn from_odometry(base_to_world: Affine3A, camera_to_base: Affine3A) -> Result<Pose> {
        crate::geometry::camera::validate_extrinsics(&camera_to_base)?;
        crate::geometry::camera::validate_extrinsics(&base_to_world).map_err(|_| {
            Error::InvalidValue {
                what: "odometry pose".into(),
                detail: format!("{base_to_world:?} is not a finite rigid transform"),
            }
        })?;
        let body =
            base_to_world * camera_to_base * Affine3A::from_mat3(optical_to_body()).inverse();
        let (_, rotation, t) = body.to_scale_rotation_translation();
        let (yaw, pitch, roll) = rotation.to_euler(EulerRot::ZYX);
        Ok(Pose {
            camera_state: [t.x, t.y, t.z, roll, pitch, yaw],
            base_to_world,
            camera_to_base,
        })
    }

    /// The camera's position in the world.
    pub fn camera_world(&self) -> Vec3 {
        self.base_to_world
            .transform_point3(self.camera_to_base.translation.into())
    }

    /// The base frame's position and heading in the world (x, y, yaw).
    pub fn planar(&self) -> (Vec2, f32) {
        Self::planar_of(&self.base_to_world)
    }

    /// The position and heading (x, y, yaw) of a base-to-world transform, as
    /// [`Navigator::command`] takes them from odometry.
    pub fn planar_of(base_to_world: &Affine3A) -> (Vec2, f32) {
        let x = base_to_world.matrix3.x_axis;
        (
            Vec3::from(base_to_world.translation).truncate(),
            x.y.atan2(x.x),
        )
    }
}

/// What the navigator plans from at one step: the depth aligned with the frame the
/// inference saw, its intrinsics, and where the robot was when it was taken.
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    /// Depth aligned with the colour frame (metres; 0 or NaN where there is none).
    pub depth: &'a DepthImage,
    /// The colour camera's intrinsics, at the frame's size.
    pub intrinsics: Intrinsics,
    /// The robot's pose when the frame was taken.
    pub pose: Pose,
}

/// What the navigator decided at a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Follow the planner's path (a safe candidate's safe prefix).
    Follow,
    /// Drive straight to the goal in view ([`NavigatorOptions::final_approach_m`]).
    FinalApproach,
    /// Follow the safe prefix of an unsafe candidate ([`NavigatorOptions::partial_prefix_m`]).
    Partial,
    /// Back off from the obstacles at the margin ([`NavigatorOptions::back_off`]).
    BackOff,
    /// No usable path: turn in place toward the next heading of the sweep.
    Scan,
    /// No usable path and scanning is off: stand still.
    NoPath,
    /// Within [`NavigatorOptions::goal_radius_m`] of the goal: stand still.
    Arrived,
}

impl Action {
    /// The name in logs, CSV files and the ROS 2 status topic.
    pub fn name(self) -> &'static str {
        match self {
            Action::Follow => "follow",
            Action::FinalApproach => "final_approach",
            Action::Partial => "partial",
            Action::BackOff => "back_off",
            Action::Scan => "scan",
            Action::NoPath => "no_path",
            Action::Arrived => "arrived",
        }
    }
}

/// What became of one candidate at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CandidateNote {
    /// Lifted and scored, or why not.
    pub status: CandidateStatus,
    /// Scored and safe over the horizon.
    pub safe: bool,
    /// The length of its prefix that keeps the safety margin (metres), when scored.
    pub safe_length: Option<f32>,
    /// Bent clear of the obstacles.
    pub refined: bool,
}

/// A planner's proposal before the navigator's rules judge it: from the diffusion model
/// ([`Navigator::step_predicted`]), or from another planner in the same loop (a
/// baseline, [`Navigator::step_proposed`]).
#[derive(Debug, Clone, Default)]
pub struct Proposal {
    /// The path to follow (world, starting at the robot); `None`: no usable path.
    pub path: Option<Vec<Vec3>>,
    /// Every candidate that got a 3D path (world), for display.
    pub candidates: Vec<Vec<Vec3>>,
    /// What became of each candidate, in the order of the heatmaps.
    pub notes: Vec<CandidateNote>,
    /// Where no candidate is safe: the safe prefix (world) of the candidate whose prefix
    /// ends nearest the goal ([`NavigatorOptions::partial_prefix_m`]).
    pub partial: Option<Vec<Vec3>>,
    /// The inference's time (milliseconds).
    pub inference_ms: Option<f64>,
    /// The geometry module's plan (base frame), when the diffusion model proposed.
    pub plan: Option<Plan>,
    /// A traversability map over the step's frame (map side, row-major values), whose
    /// keep-out points count beside the depth's ([`NavigatorOptions::keep_out`]); the
    /// diffusion model's comes with its prediction.
    pub traversability: Option<(usize, Vec<f32>)>,
}

/// The navigator's decision at one step.
#[derive(Debug, Clone)]
pub struct Step {
    /// What the robot does until the next step.
    pub action: Action,
    /// The path it follows (world frame, from the robot); `None` when it scans or stands.
    pub path_world: Option<Vec<Vec3>>,
    /// The same path in the base frame of the step's pose.
    pub path_base: Option<Vec<Vec3>>,
    /// The heading (world, radians) a scan turns toward.
    pub scan_heading: Option<f32>,
    /// Horizontal distance from the robot to the goal (metres).
    pub goal_distance_m: f32,
    /// Every candidate (world), for display.
    pub candidates: Vec<Vec<Vec3>>,
    /// What became of each candidate.
    pub notes: Vec<CandidateNote>,
    /// The inference's time (milliseconds).
    pub inference_ms: Option<f64>,
    /// The geometry module's plan (base frame), when the diffusion model proposed.
    pub plan: Option<Plan>,
}

impl Step {
    /// Whether the robot has a path that leads on (a back-off does not).
    pub fn usable(&self) -> bool {
        self.path_world.is_some() && self.action != Action::BackOff
    }
}

/// A stateful local planner for one robot: see the module documentation.
#[derive(Debug, Clone)]
pub struct Navigator {
    options: NavigatorOptions,
    /// `options.plan` with the safety horizon of one planning period.
    plan_options: PlanOptions,
    goal: Option<Vec3>,
    memory: ObstacleMemory,
    /// The keep-out points (world) of the last frames ([`KeepOutOptions::remember_frames`]),
    /// the newest last.
    recent_keep_out: std::collections::VecDeque<Vec<Vec3>>,
    seen: SeenSpace,
    /// The last step turned to look along a path cut short by unseen space.
    looked: bool,
    /// Steps taken toward this goal (the next inference's seed offset).
    steps: u32,
    /// Steps without a usable path since the sweep began: the sweep's position.
    stuck: usize,
    /// Where the current sweep began.
    sweep_from: Option<Vec2>,
    /// What the controller follows (world x, y).
    path: Option<Vec<Vec2>>,
    scan_heading: Option<f32>,
    arrived: bool,
}

impl Navigator {
    /// A navigator with `options` (checked) and no goal yet.
    pub fn new(options: NavigatorOptions) -> Result<Navigator> {
        options.validate()?;
        let mut plan_options = options.plan;
        plan_options.score.safety_horizon =
            options.limits.speed * options.planning_period_s + STOPPING_ROOM_M;
        Ok(Navigator {
            options,
            plan_options,
            goal: None,
            memory: ObstacleMemory::default(),
            recent_keep_out: Default::default(),
            seen: SeenSpace::default(),
            looked: false,
            steps: 0,
            stuck: 0,
            sweep_from: None,
            path: None,
            scan_heading: None,
            arrived: false,
        })
    }

    /// The options it runs with.
    pub fn options(&self) -> &NavigatorOptions {
        &self.options
    }

    /// The geometry options of every step (the body, margins and the safety horizon).
    pub fn plan_options(&self) -> &PlanOptions {
        &self.plan_options
    }

    /// The goal (world frame), if one is set.
    pub fn goal(&self) -> Option<Vec3> {
        self.goal
    }

    /// What it remembers of earlier frames.
    pub fn memory(&self) -> &ObstacleMemory {
        &self.memory
    }

    /// The space its frames have seen (filled only with `seen_space` on).
    pub fn seen(&self) -> &SeenSpace {
        &self.seen
    }

    /// Sets the goal (world frame: z the floor for ground robots, the flight height for
    /// drones). A goal more than 1 cm from the current one starts over: no path, the sweep
    /// and the seed from the start. The obstacle memory stays (it is in the world frame).
    pub fn set_goal(&mut self, goal: Vec3) -> Result<()> {
        if !goal.is_finite() {
            return Err(Error::InvalidValue {
                what: "navigation goal".into(),
                detail: format!("{goal} has a NaN or infinite entry"),
            });
        }
        if self.goal.is_none_or(|g| g.distance(goal) > 0.01) {
            self.goal = Some(goal);
            self.start_over();
        }
        Ok(())
    }

    /// Forgets the goal, the obstacle memory and every step (odometry was reset, or the
    /// robot was carried elsewhere).
    pub fn reset(&mut self) {
        self.goal = None;
        self.memory.clear();
        self.recent_keep_out.clear();
        self.seen.clear();
        self.start_over();
    }

    fn start_over(&mut self) {
        self.steps = 0;
        self.stuck = 0;
        self.sweep_from = None;
        self.path = None;
        self.scan_heading = None;
        self.arrived = false;
        self.looked = false;
    }

    fn goal_or_error(&self) -> Result<Vec3> {
        self.goal.ok_or_else(|| Error::InvalidValue {
            what: "navigation goal".into(),
            detail: "no goal is set: call Navigator::set_goal with the goal in the odometry \
                     frame before the first step"
                .into(),
        })
    }

    /// Whether the robot at `position` (world x, y) is within the goal radius.
    pub fn arrived_at(&self, position: Vec2) -> bool {
        self.goal
            .is_some_and(|g| position.distance(g.truncate()) < self.options.goal_radius_m)
    }

    /// The engine's inputs for the frame of `view`: the inference options (the goal
    /// projected into the frame, a hint or exact by [`NavigatorOptions::goal_use`], and
    /// this step's seed) for a map of `map_size` cells, and the robot state. Submit them
    /// with the frame ([`Engine::submit`]) and pass the prediction to
    /// [`Navigator::step_predicted`] with the same view.
    pub fn infer_options(&self, view: &View, map_size: usize) -> Result<InferOptions> {
        let goal = self.goal_or_error()?;
        let pose = &view.pose.camera_state;
        let (cell, target) = goal_view(goal, pose, &view.intrinsics, map_size);
        // A goal in plain view is the goal; an occluded one only a hint.
        let hint = self
            .options
            .goal_use
            .as_hint(target, pose, &view.intrinsics, view.depth);
        let cell: [f32; 2] = cell.into();
        Ok(InferOptions {
            candidates: self.options.candidates,
            steps: self.options.steps,
            sampler: self.options.sampler,
            seed: self.options.seed.wrapping_add(self.steps),
            goal: (!hint).then_some(cell),
            goal_hint: hint.then_some(cell),
            conditioning: self.options.conditioning,
            ..Default::default()
        })
    }

    /// The network's robot state for `view`.
    pub fn robot_state(&self, view: &View) -> RobotState<'_> {
        RobotState {
            pose: view.pose.camera_state,
            embodiment: &self.options.embodiment,
        }
    }

    /// One step, blocking on the inference: the frame through the engine, then
    /// [`Navigator::step_predicted`]. At the goal it returns [`Action::Arrived`] without
    /// inferring.
    pub fn step(&mut self, engine: &mut Engine, frame: &Frame, view: &View) -> Result<Step> {
        if let Some(arrived) = self.arrival(&view.pose)? {
            return Ok(arrived);
        }
        if self.depth_missing(view) {
            return self.blind_step(&view.pose);
        }
        let map = engine.network().config.student.map_size;
        let o = self.infer_options(view, map)?;
        let prediction = engine.infer(frame, &self.robot_state(view), &o)?;
        self.step_predicted(view, &prediction)
    }

    /// One step on an inference of the frame of `view` (made with
    /// [`Navigator::infer_options`]): lift and score the candidates among what the robot
    /// remembers, then the rules.
    pub fn step_predicted(&mut self, view: &View, prediction: &Prediction) -> Result<Step> {
        if let Some(arrived) = self.arrival(&view.pose)? {
            return Ok(arrived);
        }
        if self.depth_missing(view) {
            return self.blind_step(&view.pose);
        }
        let goal = self.goal_or_error()?;
        let remembered = self.remembered(view);
        let keep_out = self.keep_out(
            view,
            Some((prediction.map_size, &prediction.traversability)),
        )?;
        // Scored among what the robot remembers and the map's keep-out points.
        let among: Vec<Vec3> = remembered.iter().chain(&keep_out).copied().collect();
        let to_world = view.pose.base_to_world;
        let plan = plan_with_narrow_margin(
            &self.plan_options,
            self.options.narrow_margin_m,
            |o| {
                prediction.plan_among(
                    view.depth,
                    &view.intrinsics,
                    &view.pose.camera_to_base,
                    &among,
                    o,
                )
            },
            |plan| plan.selected.is_some(),
        )?;
        let lift = |c: &CandidatePlan| -> Option<Vec<Vec3>> {
            (!c.waypoints_base.is_empty()).then(|| {
                std::iter::once(plan.robot)
                    .chain(c.waypoints_base.iter().copied())
                    .map(|b| to_world.transform_point3(b))
                    .collect()
            })
        };
        // Scored selection follows only the safe prefix of its path (receding horizon);
        // the unscored baseline follows its first candidate whole.
        let selection = self.options.selection;
        let path = match selection {
            Selection::Score => plan.selected_candidate().and_then(|c| {
                let safe = c.score.map_or(f32::INFINITY, |s| s.safe_length);
                lift(c).map(|p| truncate_polyline(&p, safe))
            }),
            Selection::First => plan.candidates.first().and_then(lift),
        };
        let partial = (plan.selected.is_none() && selection == Selection::Score)
            .then(|| {
                let scored = plan
                    .candidates
                    .iter()
                    .filter_map(|c| Some((lift(c)?, c.score?.safe_length)));
                nearest_safe_prefix(scored, goal)
            })
            .flatten()
            .map(|(prefix, _)| prefix);
        let proposal = Proposal {
            path: path.filter(|p| p.len() > 1),
            candidates: plan.candidates.iter().filter_map(lift).collect(),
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
            inference_ms: Some(prediction.timings.inference_ms),
            plan: Some(plan),
            traversability: None,
        };
        self.conclude(&view.pose, Some(view), proposal, &remembered, &keep_out)
    }

    /// One step on another planner's proposal (a baseline in the same loop): the same rules,
    /// memory and scan as the diffusion model's.
    pub fn step_proposed(&mut self, view: &View, proposal: Proposal) -> Result<Step> {
        if let Some(arrived) = self.arrival(&view.pose)? {
            return Ok(arrived);
        }
        if self.depth_missing(view) {
            return self.blind_step(&view.pose);
        }
        let remembered = self.remembered(view);
        let map = proposal
            .traversability
            .as_ref()
            .map(|(size, values)| (*size, values.as_slice()));
        let keep_out = self.keep_out(view, map)?;
        self.conclude(&view.pose, Some(view), proposal, &remembered, &keep_out)
    }

    /// The depth obstacle points of the frame of `view` (base frame).
    fn frame_cloud(&self, view: &View) -> Result<Vec<Vec3>> {
        point_cloud(
            view.depth,
            &view.intrinsics,
            &view.pose.camera_to_base,
            &self.plan_options.cloud,
        )
    }

    /// The keep-out points (base frame of `view`) of a traversability map over its frame
    /// (side, values), explained by this frame's depth obstacles where near them, with
    /// those of the last frames kept ([`KeepOutOptions::remember_frames`]); none without a
    /// map or with [`NavigatorOptions::keep_out`] off.
    fn keep_out(&mut self, view: &View, map: Option<(usize, &[f32])>) -> Result<Vec<Vec3>> {
        let (Some(o), Some((size, values))) = (self.options.keep_out, map) else {
            return Ok(Vec::new());
        };
        let seen = self.frame_cloud(view)?;
        let mut points = keep_out_points(
            values,
            size,
            view.depth,
            &view.intrinsics,
            &view.pose.camera_to_base,
            &seen,
            self.plan_options.score.body_radius,
            &o,
        )?;
        let to_world = view.pose.base_to_world;
        let to_base = to_world.inverse();
        let this_frame: Vec<Vec3> = points
            .iter()
            .map(|&p| to_world.transform_point3(p))
            .collect();
        points.extend(
            self.recent_keep_out
                .iter()
                .flatten()
                .map(|&w| to_base.transform_point3(w)),
        );
        if o.remember_frames > 0 {
            if self.recent_keep_out.len() == o.remember_frames {
                self.recent_keep_out.pop_front();
            }
            self.recent_keep_out.push_back(this_frame);
        }
        Ok(points)
    }

    /// Whether the frame of `view` holds no depth the planner can use: every pixel outside
    /// the depth range (a wall nearer than a stereo camera's minimum range, glare, open sky).
    /// The navigator's steps then propose no path and the robot scans ([`Action::Scan`]): a
    /// turn brings something into range. A robot that gets only such frames is misconfigured
    /// (depth in the wrong units: millimetres as 16-bit, metres as float).
    pub fn depth_missing(&self, view: &View) -> bool {
        let o = &self.plan_options;
        view.depth.valid_count(&o.projection.range) == 0
            || view.depth.valid_count(&o.cloud.range) == 0
    }

    /// A step on a frame without usable depth: no path, nothing seen or remembered.
    fn blind_step(&mut self, pose: &Pose) -> Result<Step> {
        self.conclude(pose, None, Proposal::default(), &[], &[])
    }

    /// One step that follows `path` (world) as given, without the rules or the memory: for
    /// references that know the scene (an oracle, a straight line). `None`: scan.
    pub fn step_unchecked(&mut self, pose: &Pose, path: Option<Vec<Vec3>>) -> Result<Step> {
        if let Some(arrived) = self.arrival(pose)? {
            return Ok(arrived);
        }
        let proposal = Proposal {
            path,
            ..Default::default()
        };
        self.conclude(pose, None, proposal, &[], &[])
    }

    /// The velocity command for a robot at `position` (world x, y of its base) facing `yaw`
    /// over the next `dt` seconds: tracking the current path, turning toward the scan
    /// heading, or zero (arrived, no path, no step yet, or the robot has passed the path's
    /// end: [`control::passed_end`]).
    pub fn command(&self, position: Vec2, yaw: f32, dt: f32) -> Velocity {
        let mobility = self.plan_options.mobility;
        let l = &self.options.limits;
        if self.arrived || self.arrived_at(position) || !(dt.is_finite() && dt > 0.0) {
            return Velocity::ZERO;
        }
        match (&self.path, self.scan_heading) {
            // Passed its end (the plan came late): wait for the next instead of turning back.
            (Some(path), _) if control::passed_end(path, position, l.min_lookahead) => {
                Velocity::ZERO
            }
            (Some(path), _) => {
                match control::tracking_point(path, position, self.options.tracking, l) {
                    Some(t) => control::drive_toward(position, yaw, t, dt, mobility, l),
                    None => Velocity::ZERO,
                }
            }
            (None, Some(heading)) => control::turn_toward(position, yaw, heading, dt, l),
            (None, None) => Velocity::ZERO,
        }
    }

    /// Whether the robot at `position` facing `yaw` is done with the current step: it
    /// stands at (or has passed) its path's end, faces its scan heading, or has no step to
    /// follow. A plan now interrupts nothing. With the goal reached nothing is left to plan
    /// (false), and so without a goal.
    pub fn idle(&self, position: Vec2, yaw: f32) -> bool {
        if self.goal.is_none() || self.arrived || self.arrived_at(position) {
            return false;
        }
        let l = &self.options.limits;
        match (&self.path, self.scan_heading) {
            (Some(path), _) => {
                control::at_end(path, position, PATH_END_REACHED_M)
                    || control::passed_end(path, position, l.min_lookahead)
            }
            (None, Some(heading)) => {
                control::wrap_angle(heading - yaw).abs() < SCAN_HEADING_REACHED_RAD
            }
            (None, None) => true,
        }
    }

    /// Whether to plan on a new frame now, `since_frame_s` seconds after the frame of the
    /// last plan (`None`: no plan yet): the planning period is over, or the robot is
    /// [`idle`](Self::idle) and `replan_when_idle_s` has passed (an arrived robot keeps the
    /// period: it checks its arrival, and a new goal starts over). Without a goal, never.
    pub fn wants_plan(&self, position: Vec2, yaw: f32, since_frame_s: Option<f32>) -> bool {
        if self.goal.is_none() {
            return false;
        }
        let Some(since) = since_frame_s else {
            return true;
        };
        since >= self.options.planning_period_s
            || self
                .options
                .replan_when_idle_s
                .is_some_and(|gap| since >= gap && self.idle(position, yaw))
    }

    /// The remembered obstacles within reach of this step's paths (base frame of `view`).
    fn remembered(&self, view: &View) -> Vec<Vec3> {
        if !self.options.obstacle_memory {
            return Vec::new();
        }
        let reach = self.plan_options.score.safety_horizon + self.options.final_approach_m + 1.0;
        let to_world = &view.pose.base_to_world;
        self.memory
            .near(to_world.translation.into(), reach, to_world)
    }

    /// [`Action::Arrived`] when the robot stands within the goal radius.
    fn arrival(&mut self, pose: &Pose) -> Result<Option<Step>> {
        let goal = self.goal_or_error()?;
        let here = pose.camera_world().truncate();
        if !self.arrived_at(here) {
            return Ok(None);
        }
        self.arrived = true;
        self.path = None;
        self.scan_heading = None;
        self.steps += 1;
        Ok(Some(Step {
            action: Action::Arrived,
            path_world: None,
            path_base: None,
            scan_heading: None,
            goal_distance_m: here.distance(goal.truncate()),
            candidates: Vec::new(),
            notes: Vec::new(),
            inference_ms: None,
            plan: None,
        }))
    }

    /// The final approach: the straight segment from the robot to the goal when the goal is
    /// within reach, in view, and the body keeps its margin along all of it.
    fn final_approach(
        &self,
        view: &View,
        goal: Vec3,
        obstacles: &[Vec3],
    ) -> Result<Option<Vec<Vec3>>> {
        let mobility = self.plan_options.mobility;
        let camera = view.pose.camera_world();
        let floor = view.pose.base_to_world.translation.z;
        let goal = goal_at_body(goal, mobility, floor, camera.z);
        if camera.truncate().distance(goal.truncate()) > self.options.final_approach_m {
            return Ok(None);
        }
        let pose = &view.pose.camera_state;
        if !visible(goal, pose, &view.intrinsics, view.depth) {
            return Ok(None);
        }
        let origin = mobility.path_origin(&view.pose.camera_to_base);
        let mut goal_base = view.pose.base_to_world.inverse().transform_point3(goal);
        if mobility == Mobility::Aerial {
            goal_base.z = origin.z;
        }
        let clear = approach_is_clear(origin, goal_base, obstacles, &self.plan_options.score)?;
        Ok(clear.then(|| vec![camera, goal]))
    }

    /// The rules on a proposal for the frame of `view` (`None`: followed as given), then
    /// the scan's bookkeeping; sets what the controller follows. `keep_out`: the keep-out
    /// points of the frame and the last ones (base frame), obstacles beside the depth's.
    fn conclude(
        &mut self,
        pose: &Pose,
        view: Option<&View>,
        proposal: Proposal,
        remembered: &[Vec3],
        keep_out: &[Vec3],
    ) -> Result<Step> {
        let goal = self.goal_or_error()?;
        let o = &self.options;
        let to_world = pose.base_to_world;
        let camera = pose.camera_world();
        let Proposal {
            mut path,
            candidates,
            notes,
            mut partial,
            inference_ms,
            plan,
            traversability: _,
        } = proposal;
        let mut action = if path.is_some() {
            Action::Follow
        } else {
            Action::Scan
        };
        let mut look = None;
        if let Some(view) = view {
            // This frame's obstacle points, computed once for the memory, the approach and
            // the recovery.
            let seen = self.frame_cloud(view)?;
            let obstacles: Vec<Vec3> = seen
                .iter()
                .chain(keep_out)
                .chain(remembered)
                .copied()
                .collect();
            if o.final_approach_m > 0.0 {
                if let Some(p) = self.final_approach(view, goal, &obstacles)? {
                    path = Some(p);
                    action = Action::FinalApproach;
                }
            }
            if o.obstacle_memory {
                let camera_base = Vec3::from(view.pose.camera_to_base.translation);
                let near = |p: &&Vec3| {
                    o.memory_range_m
                        .is_none_or(|r| p.distance(camera_base) <= r)
                };
                self.memory.add(seen.iter().filter(near), &to_world);
            }
            let o = &self.options;
            let checks = o.path_checks();
            if let Some(p) = path.take() {
                path = to_follow(p, goal, &checks);
                if path.is_none() {
                    action = Action::Scan;
                }
            }
            if let (None, Some(min), Some(prefix)) = (&path, o.partial_prefix_m, partial.take()) {
                // The prefix's length as followed, after the cut.
                if let Some(p) = to_follow(prefix, goal, &checks).filter(|p| path_length(p) >= min)
                {
                    path = Some(p);
                    action = Action::Partial;
                }
            }
            if let Some(so) = o.seen_space {
                let radius = self.plan_options.score.body_radius;
                self.seen.add_view(
                    view.depth,
                    &view.intrinsics,
                    &view.pose.camera_to_base,
                    &to_world,
                    &so,
                );
                self.seen.add_body(pose.planar().0, radius);
                if let Some(p) = path.take() {
                    let horizon = self.plan_options.score.safety_horizon;
                    path = match self.seen.first_unseen(&p, radius, horizon) {
                        None => Some(p),
                        Some((d, _)) => {
                            let cut = truncate_polyline(&p, d);
                            if path_length(&cut) >= o.min_path_m {
                                Some(cut)
                            } else {
                                // Look where the path led (its point 0.5 m along), once.
                                let toward = truncate_polyline(&p, 0.5);
                                let to = toward
                                    .last()
                                    .map_or(Vec2::ZERO, |t| t.truncate() - camera.truncate());
                                if !self.looked && to.length() > 0.05 {
                                    look = Some(to.y.atan2(to.x));
                                }
                                action = Action::Scan;
                                None
                            }
                        }
                    };
                }
            }
            if o.back_off && path.is_none() {
                let origin = self
                    .plan_options
                    .mobility
                    .path_origin(&view.pose.camera_to_base);
                if let Some(to) = back_off(origin, &obstacles, &self.plan_options.score)? {
                    path = Some(vec![camera, to_world.transform_point3(to)]);
                    action = Action::BackOff;
                }
            }
        }
        // No usable path: turn in place and look again, sweeping wider each time around the
        // goal's bearing, from the start once the robot has moved on from where the sweep
        // began; a back-off is no usable path either, and keeps the sweep where it was.
        let usable = path.is_some() && action != Action::BackOff;
        let here = camera.truncate();
        if sweep_restarts(self.sweep_from, here, usable, self.options.sweep_reset_m) {
            self.stuck = 0;
            self.sweep_from = None;
        }
        let scan_heading = if look.is_some() {
            look
        } else if path.is_none() && self.options.scan {
            self.stuck += 1;
            self.sweep_from.get_or_insert(here);
            let sweep = SWEEP_DEGREES[(self.stuck - 1) % SWEEP_DEGREES.len()];
            let to_goal = goal.truncate() - here;
            Some(to_goal.y.atan2(to_goal.x) + sweep.to_radians())
        } else {
            None
        };
        if path.is_none() && !self.options.scan {
            action = Action::NoPath;
        }
        self.path = path.as_deref().map(control::planar);
        self.scan_heading = scan_heading;
        self.looked = look.is_some();
        self.steps += 1;
        let to_base = to_world.inverse();
        Ok(Step {
            action,
            path_base: path
                .as_ref()
                .map(|p| p.iter().map(|&w| to_base.transform_point3(w)).collect()),
            path_world: path,
            scan_heading,
            goal_distance_m: here.distance(goal.truncate()),
            candidates,
            notes,
            inference_ms,
            plan,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The node's route (odometry and the camera's mount) and the evaluation's (the camera
    /// state) describe the same pose.
    #[test]
    fn odometry_and_the_camera_state_give_the_same_pose() {
        let state = [1.0, 2.0, 0.3, 0.01, 0.12, 0.5];
        let a = Pose::from_camera_state(state).unwrap();
        let b = Pose::from_odometry(a.base_to_world, a.camera_to_base).unwrap();
        for (x, y) in a.camera_state.iter().zip(b.camera_state) {
            assert!(
                (x - y).abs() < 1e-5,
                "{:?} vs {:?}",
                a.camera_state,
                b.camera_state
            );
        }
        assert!((a.camera_world() - Vec3::new(1.0, 2.0, 0.3)).length() < 1e-6);
        let (p, yaw) = a.planar();
        assert!((p - Vec2::new(1.0, 2.0)).length() < 1e-6 && (yaw - 0.5).abs() < 1e-6);
        assert!(Pose::from_camera_state([f32::NAN, 0.0, 0.3, 0.0, 0.0, 0.0]).is_err());
        let skewed = Affine3A::from_cols_array(&[
            1.0, 0.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0,
        ]);
        let e = Pose::from_odometry(skewed, a.camera_to_base)
            .unwrap_err()
            .to_string();
        assert!(e.contains("odometry"), "{e}");
    }

    /// A robot at its path's end or facing its scan heading is idle and plans again once
    /// `replan_when_idle_s` has passed; a robot on its way waits for the period's end; an
    /// arrived robot or one without a goal never asks.
    #[test]
    fn an_idle_robot_plans_again_before_the_period_ends() {
        let mut n = Navigator::new(NavigatorOptions::for_embodiment("ugv")).unwrap();
        let pose = Pose::from_camera_state([0.0, 0.0, 0.3, 0.0, 0.12, 0.0]).unwrap();
        assert!(!n.wants_plan(Vec2::ZERO, 0.0, None), "no goal yet");
        n.set_goal(Vec3::new(3.0, 0.0, 0.0)).unwrap();
        assert!(n.wants_plan(Vec2::ZERO, 0.0, None), "no plan yet");
        let path = vec![Vec3::ZERO, Vec3::new(1.0, 0.0, 0.0)];
        n.step_unchecked(&pose, Some(path)).unwrap();
        let (start, middle, end) = (Vec2::ZERO, Vec2::new(0.5, 0.0), Vec2::new(1.0, 0.0));
        assert!(!n.idle(start, 0.0) && !n.idle(middle, 0.0) && n.idle(end, 0.0));
        assert!(!n.wants_plan(middle, 0.0, Some(1.0)));
        assert!(n.wants_plan(middle, 0.0, Some(2.0)), "the period is over");
        assert!(
            !n.wants_plan(end, 0.0, Some(0.3)),
            "too soon after the frame"
        );
        assert!(n.wants_plan(end, 0.0, Some(0.6)));
        // No usable path: the scan turns 45 degrees left of the goal's bearing.
        n.step_unchecked(&pose, None).unwrap();
        let quarter = std::f32::consts::FRAC_PI_4;
        assert!(!n.idle(start, 0.0) && n.idle(start, quarter));
        let mut fixed = n.clone();
        fixed.options.replan_when_idle_s = None;
        assert!(!fixed.wants_plan(start, quarter, Some(1.0)));
        let near_goal = Pose::from_camera_state([2.9, 0.0, 0.3, 0.0, 0.12, 0.0]).unwrap();
        n.step_unchecked(&near_goal, None).unwrap();
        let there = Vec2::new(2.9, 0.0);
        assert!(!n.idle(there, 0.0) && !n.wants_plan(there, 0.0, Some(1.0)));
    }

    /// A frame whose every pixel is nearer than the depth range (a wall in the stereo
    /// camera's blind zone) is a step without a path, not an error: the robot scans.
    #[test]
    fn a_frame_without_depth_in_range_makes_the_robot_scan() {
        let mut n = Navigator::new(NavigatorOptions::for_embodiment("ugv")).unwrap();
        n.set_goal(Vec3::new(3.0, 0.0, 0.0)).unwrap();
        let blind = DepthImage::from_metres(16, 16, vec![0.01; 256]).unwrap();
        let view = level_view(&blind);
        assert!(n.depth_missing(&view));
        let proposal = Proposal {
            path: Some(vec![Vec3::ZERO, Vec3::new(1.0, 0.0, 0.0)]),
            ..Default::default()
        };
        let step = n.step_proposed(&view, proposal).unwrap();
        assert_eq!(step.action, Action::Scan);
        assert!(step.path_world.is_none() && step.scan_heading.is_some());
        let open = DepthImage::from_metres(16, 16, vec![5.0; 256]).unwrap();
        assert!(!n.depth_missing(&level_view(&open)));
    }

    /// A 16x16 frame of `depth` from a camera 0.3 m up at the origin, pitched 0.12 rad.
    fn level_view(depth: &DepthImage) -> View<'_> {
        View {
            depth,
            intrinsics: Intrinsics {
                fx: 11.4,
                fy: 11.4,
                cx: 7.5,
                cy: 7.5,
                width: 16,
                height: 16,
            },
            pose: Pose::from_camera_state([0.0, 0.0, 0.3, 0.0, 0.12, 0.0]).unwrap(),
        }
    }

    /// Each step's inference gets the next seed; the goal in plain view on the floor goes
    /// in as a hint by default and as the goal where the options say so.
    /// Keep-out is off by default, on for a ground robot when asked, never for a drone.
    #[test]
    fn keep_out_turns_on_only_for_a_robot_on_the_floor() {
        let mut ugv = NavigatorOptions::for_embodiment("ugv");
        assert!(ugv.keep_out.is_none());
        ugv.set_keep_out(true);
        assert_eq!(ugv.keep_out, Some(KeepOutOptions::default()));
        ugv.set_keep_out(false);
        assert!(ugv.keep_out.is_none());
        let mut uav = NavigatorOptions::for_embodiment("uav");
        uav.set_keep_out(true);
        assert!(uav.keep_out.is_none());
    }

    #[test]
    fn inference_options_carry_the_goal_rule_and_the_step_seed() {
        let mut n = Navigator::new(NavigatorOptions {
            seed: 7,
            ..NavigatorOptions::for_embodiment("ugv")
        })
        .unwrap();
        let depth = DepthImage::from_metres(16, 16, vec![5.0; 256]).unwrap();
        let view = level_view(&depth);
        assert!(n.infer_options(&view, 64).is_err(), "no goal yet");
        n.set_goal(Vec3::new(3.0, 0.0, 0.0)).unwrap();
        let o = n.infer_options(&view, 64).unwrap();
        assert_eq!((o.seed, o.goal, o.candidates, o.steps), (7, None, 4, 20));
        let hint = o.goal_hint.unwrap();
        assert!((hint[0] - 31.5).abs() < 1.0, "{hint:?}");
        n.step_unchecked(&view.pose, None).unwrap();
        assert_eq!(n.infer_options(&view, 64).unwrap().seed, 8);
        n.options.goal_use = GoalUse::Exact;
        let exact = n.infer_options(&view, 64).unwrap();
        assert_eq!((exact.goal, exact.goal_hint), (Some(hint), None));
    }
}
