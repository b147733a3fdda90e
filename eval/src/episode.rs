//! One closed-loop episode: render -> the navigator decides -> the robot integrates the
//! navigator's velocity commands for one planning period -> repeat, until the goal region
//! is reached, the body collides (clearance below its radius) or the time limit passes.
//! Every decision (the loop rules, the obstacle memory, the scan, the tracking controller)
//! is the crate's `Navigator`, the same code the ROS 2 node runs; this module keeps the
//! world: rendering, the robot models and the scoring.

use embodied_diffusion::navigator::path::path_length;
use embodied_diffusion::navigator::{CandidateNote, Navigator};
use embodied_diffusion::{Engine, Velocity};
use embodied_diffusion_scenes::render::{intrinsics_for, render};
use glam::Vec3;
use serde::{Deserialize, Serialize};

/// What the navigator did at one replan.
pub use embodied_diffusion::Action;

use crate::policy::{Observation, PolicySpec};
use crate::robot::RobotPose;
use crate::sensors::Sensors;
use crate::suite::Settings;
use crate::world::{clearance, Scenario};
use crate::Error;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Success,
    Collision,
    /// A body on the floor entered a floor hazard (water, mud, keep-out paint): a failure
    /// counted like a collision.
    Hazard,
    Timeout,
}

/// The candidates and the chosen path of one planning step, for the plots.
#[derive(Debug, Clone)]
pub struct Snapshot {
    pub at: Vec3,
    pub candidates: Vec<Vec<Vec3>>,
    pub chosen: Option<Vec<Vec3>>,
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

/// The world's verdict on a trajectory, one integration step at a time: a collision is a
/// clearance below the body radius, a hazard entry a body on the floor within its radius of
/// a floor hazard, success the body centre within the goal radius; the
/// smallest clearance and the share of points that keep the safe margin. The evaluation
/// and the ROS 2 simulator judge with it alike.
#[derive(Debug, Clone)]
pub struct Judge {
    /// Smallest clearance so far (metres, body centre to obstacle).
    pub min_clearance: f32,
    safe: usize,
    points: usize,
    /// Every position so far, the start first.
    pub trace: Vec<Vec3>,
}

impl Judge {
    /// A trajectory that starts at `start`.
    pub fn new(start: Vec3) -> Judge {
        Judge {
            min_clearance: f32::INFINITY,
            safe: 0,
            points: 0,
            trace: vec![start],
        }
    }

    /// Records the robot's new position; the outcome when it collided or arrived.
    pub fn observe(&mut self, s: &Scenario, robot: &RobotPose, st: &Settings) -> Option<Outcome> {
        self.trace.push(robot.position);
        let c = clearance(&s.scene, robot.position.truncate(), s.body_band(robot));
        self.min_clearance = self.min_clearance.min(c);
        self.points += 1;
        self.safe += (c - s.embodiment.radius > st.safe_margin_m) as usize;
        if c < s.embodiment.radius {
            return Some(Outcome::Collision);
        }
        if s.in_hazard(robot) {
            return Some(Outcome::Hazard);
        }
        if robot.position.truncate().distance(s.goal.truncate()) < st.goal_radius_m {
            return Some(Outcome::Success);
        }
        None
    }

    /// The share of points whose body surface kept `safe_margin_m` (1 before any).
    pub fn safe_fraction(&self) -> f32 {
        if self.points == 0 {
            1.0
        } else {
            self.safe as f32 / self.points as f32
        }
    }
}

/// The simulated robot between plans: its true pose, its sensors, the judge and the
/// latest command, at integration step `step`.
struct Plant<'a> {
    s: &'a Scenario,
    settings: &'a Settings,
    robot: RobotPose,
    sensors: Sensors,
    judge: Judge,
    velocity: Velocity,
    step: usize,
}

impl Plant<'_> {
    /// Integration steps under the navigator's commands (from the pose odometry reports)
    /// until step `end`, or, with `frame_at` (the step of the last plan's frame), until the
    /// navigator wants a new plan ([`Navigator::wants_plan`]); the outcome if the episode
    /// ended.
    fn drive_until(
        &mut self,
        end: usize,
        navigator: &mut Navigator,
        frame_at: Option<usize>,
    ) -> Option<Outcome> {
        let dt = self.settings.dt_s;
        while self.step < end {
            let believed = self.sensors.odometry();
            let (position, yaw) = (believed.position.truncate(), believed.yaw);
            let since = frame_at.map(|f| (self.step - f) as f32 * dt);
            if since.is_some() && navigator.wants_plan(position, yaw, since) {
                break;
            }
            self.step += 1;
            self.velocity = navigator.command(position, yaw, dt);
            let before = self.robot;
            self.robot
                .integrate(self.velocity, dt, self.s.embodiment.mobility);
            self.sensors.moved(&before, &self.robot);
            if let Some(o) = self.judge.observe(self.s, &self.robot, self.settings) {
                return Some(o);
            }
        }
        None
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
    let mut navigator = Navigator::new(settings.navigator_options(s, policy))?;
    navigator.set_goal(s.goal)?;
    let speed = navigator.options().limits.speed;
    let pitch = s.embodiment.pitch.0;
    let limit = settings.time_limit(s, speed);
    let dt = settings.dt_s;
    // Time in whole integration steps, so that periods and the limit do not drift.
    let limit_steps = (limit / dt).round().max(1.0) as usize;
    let period_steps = (settings.planning_period_s / dt).round().max(1.0) as usize;
    let (mut replans, mut no_path) = (0usize, 0usize);
    let mut inference = Vec::new();
    let mut snapshots = Vec::new();
    let mut replan_log = Vec::new();
    let goal_xy = s.goal.truncate();
    let mut outcome = Outcome::Timeout;
    let mut plant = Plant {
        s,
        settings,
        robot: s.start,
        // The navigator knows only what the sensors give it: the degraded frame and the
        // pose odometry reports (the true ones with every model off); the world judges the
        // truth.
        sensors: Sensors::for_scenario(settings.sensor_models(), s),
        judge: Judge::new(s.start.position),
        velocity: Velocity::default(),
        step: 0,
    };
    let latency_steps = (plant.sensors.latency_s() / dt).round() as usize;
    'episode: while plant.step < limit_steps {
        let taken = plant.step;
        let believed = plant.sensors.odometry();
        let seen_at = plant.robot;
        // Only the perception policies look (the references know the scene).
        let obs = policy.perceives().then(|| {
            let mut frame = render(&s.scene, &seen_at.camera_state(pitch), &k);
            plant.sensors.degrade(&mut frame, &k, plant.velocity);
            Observation {
                pose: believed.camera_state(pitch),
                render: frame,
                intrinsics: k,
            }
        });
        // Latency: the robot goes on along its previous path while the plan is computed.
        let decided = (taken + latency_steps).min(limit_steps);
        if let Some(o) = plant.drive_until(decided, &mut navigator, None) {
            outcome = o;
            break 'episode;
        }
        let d = crate::policy::step(
            policy,
            &mut navigator,
            engine.as_deref_mut(),
            s,
            &believed,
            obs.as_ref(),
        )?;
        replan_log.push(Replan {
            time_s: taken as f32 * dt,
            position: seen_at.position,
            yaw: seen_at.yaw,
            goal_distance_m: seen_at.position.truncate().distance(goal_xy),
            candidates: d.notes.clone(),
            action: d.action,
            path_m: d.path_world.as_deref().map(path_length),
        });
        replans += 1;
        if let Some(ms) = d.inference_ms {
            inference.push(ms);
        }
        no_path += !d.usable() as usize;
        if snapshots.len() < settings.snapshots {
            snapshots.push(Snapshot {
                at: seen_at.position,
                candidates: d.candidates,
                chosen: d.path_world,
            });
        }
        let period_end = (taken + period_steps).min(limit_steps).max(plant.step);
        if let Some(o) = plant.drive_until(period_end, &mut navigator, Some(taken)) {
            outcome = o;
            break 'episode;
        }
    }
    let Plant {
        robot, judge, step, ..
    } = plant;
    Ok(EpisodeResult {
        embodiment: s.embodiment.name.to_string(),
        scenario: s.name.clone(),
        kind: s.scene.kind.name().to_string(),
        seed: s.seed,
        policy: policy.name.clone(),
        group: policy.group.clone(),
        outcome,
        time_s: step as f32 * dt,
        path_length_m: path_length(&judge.trace),
        min_clearance_m: judge.min_clearance,
        safe_fraction: judge.safe_fraction(),
        replans,
        no_path,
        mean_inference_ms: (!inference.is_empty())
            .then(|| inference.iter().sum::<f64>() / inference.len() as f64),
        final_goal_distance_m: robot.position.truncate().distance(goal_xy),
        trace: judge.trace,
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
            .all(|p| p.action == Action::Follow && p.candidates.is_empty()));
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

    /// Across a floor hazard the straight line takes a ground robot into it (outcome
    /// `Hazard`, where the judge saw the body reach it) while a drone flies over to the
    /// goal; the oracle, which knows the hazards, walks around them.
    #[test]
    fn a_ground_robot_on_the_straight_line_enters_a_floor_hazard_and_a_drone_flies_over() {
        let settings = Settings {
            frame_size: 32,
            ..Settings::default()
        };
        let oracle = PolicySpec {
            name: "oracle".into(),
            group: "baseline".into(),
            kind: PolicyKind::Oracle { margin: 0.12 },
        };
        let mut entered = 0;
        for seed in 0..5 {
            let s = Scenario::new("HF", SceneKind::HazardFloor, seed, "ugv").unwrap();
            let r = run_episode(&s, &straight(), None, &settings).unwrap();
            if r.outcome == Outcome::Hazard {
                entered += 1;
                let at = r.trace.last().unwrap().truncate();
                assert!(
                    crate::clearance::hazard_distance(&s.scene, at) < s.embodiment.radius,
                    "seed {seed}: a hazard entry at {at}, away from every hazard"
                );
            }
            let around = run_episode(&s, &oracle, None, &settings).unwrap();
            assert_eq!(
                around.outcome,
                Outcome::Success,
                "seed {seed}: oracle {around:?}"
            );
            let uav = Scenario::new("HF", SceneKind::HazardFloor, seed, "uav").unwrap();
            let r = run_episode(&uav, &straight(), None, &settings).unwrap();
            assert_eq!(
                r.outcome,
                Outcome::Success,
                "seed {seed}: the drone flies over"
            );
        }
        assert!(
            entered >= 4,
            "the straight line entered the hazard in only {entered} of 5 scenes"
        );
    }

    /// Keep-out points carry what the map knows into the loop: the geometry-only baseline
    /// walks into the floor hazard with its map of ones, and so it does with the teacher's
    /// map while keep-out is off; with keep-out on, the teacher's map takes it around.
    #[test]
    fn keep_out_points_of_the_teachers_map_take_a_ground_robot_around_a_floor_hazard() {
        let s = Scenario::new("HF", SceneKind::HazardFloor, 0, "ugv").unwrap();
        let geometric = |teacher_map| PolicySpec {
            name: "geometric".into(),
            group: "baseline".into(),
            kind: PolicyKind::Geometric {
                candidates: 4,
                teacher_map,
            },
        };
        let with = |keep_out| Settings {
            keep_out,
            ..Settings::default()
        };
        let run = |teacher_map, keep_out| {
            run_episode(&s, &geometric(teacher_map), None, &with(keep_out))
                .unwrap()
                .outcome
        };
        assert_eq!(
            run(false, true),
            Outcome::Hazard,
            "no map, no keep-out points"
        );
        assert_eq!(run(true, false), Outcome::Hazard, "keep-out off");
        assert_eq!(
            run(true, true),
            Outcome::Success,
            "the teacher's map, kept out"
        );
    }

    /// Latency: the first plan arrives `latency.seconds` after its frame, and until then
    /// the robot (with no path yet) stands; later plans start from where the robot got to
    /// meanwhile, the replan log keeping where each frame was taken.
    #[test]
    fn latency_delays_each_plan_by_its_seconds() {
        let empty = |latency: Option<f32>| {
            let r = Scenario::new("R", SceneKind::Room, 1, "ugv").unwrap();
            let s = Scenario {
                scene: embodied_diffusion_scenes::Scene {
                    solids: vec![],
                    ..r.scene.clone()
                },
                ..r
            };
            let settings = Settings {
                frame_size: 32,
                latency: latency.map(|seconds| {
                    crate::sensors::Switch::With(crate::sensors::Latency { seconds })
                }),
                ..Settings::default()
            };
            (run_episode(&s, &straight(), None, &settings).unwrap(), s)
        };
        let (now, s) = empty(None);
        let (late, _) = empty(Some(1.0));
        assert_eq!(late.outcome, Outcome::Success);
        // 20 steps of 0.05 s: standing without latency would be a stuck robot.
        assert!(now.trace[20].distance(s.start.position) > 0.1);
        assert_eq!(
            late.trace[20], s.start.position,
            "moved before the first plan"
        );
        assert!(late.trace[21].distance(s.start.position) > 0.0);
        assert!(late.time_s > now.time_s);
        let second = &late.replan_log[1];
        assert_eq!(second.time_s, Settings::default().planning_period_s);
    }
}
