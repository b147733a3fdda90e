//! `Navigator`: the crate's stateful local planner (obstacle memory, refinement, the loop
//! rules, the tracking controller), the one `eval` measures and the ROS 2 node runs.

use std::sync::Mutex;

use embodied_diffusion::glam::{Affine3A, Vec2};
use embodied_diffusion::navigator::{Navigator, NavigatorOptions, Pose, Step, Velocity, View};
use numpy::PyArray2;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{depth_of_frame, frame_view, point3, pose6, transform};
use crate::engine::{lock, path3, PyEngine};
use crate::errors::{bad_input, IntoPy};

/// Navigates one robot to goals in its odometry (world) frame, frame after frame: the
/// crate's Navigator (obstacle memory, refinement, loop rules, tracking controller), as
/// the evaluation measures it and the ROS 2 node runs it. With `camera_to_base` (the
/// camera's optical frame in the base frame, 4x4 or 6 numbers) poses are the base's
/// odometry; without, they are the camera's [x, y, z, roll, pitch, yaw]. Options not given
/// keep the evaluated defaults (the ROS 2 node's parameter names and meanings).
#[pyclass(
    module = "embodied_diffusion._native",
    name = "Navigator",
    subclass,
    frozen
)]
pub struct PyNavigator {
    engine: Py<PyEngine>,
    navigator: Mutex<Navigator>,
    /// The camera's optical frame in the base frame; `None`: poses are the camera's.
    camera_to_base: Option<Affine3A>,
}

fn positive(what: &str, v: Option<f32>) -> PyResult<Option<f32>> {
    match v {
        Some(x) if !(x.is_finite() && x >= 0.0) => {
            Err(bad_input(what, format!("{x}; give a finite number >= 0")))
        }
        other => Ok(other),
    }
}

#[pymethods]
impl PyNavigator {
    #[new]
    #[pyo3(signature = (engine, embodiment="ugv", *, camera_to_base=None, goal=None,
                        candidates=None, steps=None, seed=None, planning_period_s=None,
                        replan_when_idle_s=None, goal_radius_m=None, memory_range_m=None,
                        seen_space=None, keep_out=None, speed=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        engine: Bound<'_, PyEngine>,
        embodiment: &str,
        camera_to_base: Option<&Bound<'_, PyAny>>,
        goal: Option<&Bound<'_, PyAny>>,
        candidates: Option<usize>,
        steps: Option<usize>,
        seed: Option<u32>,
        planning_period_s: Option<f32>,
        replan_when_idle_s: Option<f32>,
        goal_radius_m: Option<f32>,
        memory_range_m: Option<f32>,
        seen_space: Option<bool>,
        keep_out: Option<bool>,
        speed: Option<f32>,
    ) -> PyResult<Self> {
        let known = engine.get().embodiments_list();
        if !known.iter().any(|e| e == embodiment) {
            return Err(bad_input(
                "embodiment",
                format!(
                    "`{embodiment}` is not in the weights (they hold: {})",
                    known.join(", ")
                ),
            ));
        }
        // The evaluated defaults; the same overrides (and meanings of 0) as the ROS 2 node's
        // parameters.
        let mut o = NavigatorOptions::for_embodiment(embodiment);
        o.candidates = candidates.unwrap_or(o.candidates);
        // The weights' own step count (distilled ones were made for one) unless given.
        o.steps = steps.unwrap_or(engine.get().default_steps);
        o.seed = seed.unwrap_or(o.seed);
        o.planning_period_s = planning_period_s.unwrap_or(o.planning_period_s);
        if let Some(gap) = positive("replan_when_idle_s", replan_when_idle_s)? {
            o.replan_when_idle_s = (gap > 0.0).then_some(gap);
        }
        o.goal_radius_m = goal_radius_m.unwrap_or(o.goal_radius_m);
        if let Some(range) = positive("memory_range_m", memory_range_m)? {
            o.memory_range_m = (range > 0.0).then_some(range);
        }
        if seen_space == Some(false) {
            o.seen_space = None;
        }
        if let Some(on) = keep_out {
            o.set_keep_out(on);
        }
        o.limits.speed = speed.unwrap_or(o.limits.speed);
        let mut navigator = Navigator::new(o).py()?;
        if let Some(g) = goal {
            navigator.set_goal(point3("goal", g)?).py()?;
        }
        Ok(PyNavigator {
            engine: engine.unbind(),
            navigator: Mutex::new(navigator),
            camera_to_base: camera_to_base
                .map(|t| transform("camera_to_base", t))
                .transpose()?,
        })
    }

    /// Sets the goal [x, y, z] in the odometry frame (z: the floor for ground robots, the
    /// flight height for drones); a goal moved by more than 1 cm starts over.
    fn set_goal(&self, goal: &Bound<'_, PyAny>) -> PyResult<()> {
        let g = point3("goal", goal)?;
        lock(&self.navigator).set_goal(g).py()
    }

    /// The goal (x, y, z), or `None`.
    #[getter]
    fn goal(&self) -> Option<(f32, f32, f32)> {
        lock(&self.navigator).goal().map(Into::into)
    }

    /// Forgets the goal, the obstacle memory and every step (odometry was reset).
    fn reset(&self) {
        lock(&self.navigator).reset();
    }

    /// Obstacle points remembered from earlier frames.
    #[getter]
    fn remembered_points(&self) -> usize {
        lock(&self.navigator).memory().len()
    }

    /// The options it runs with (a summary).
    #[getter]
    fn options<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let nav = lock(&self.navigator);
        let o = nav.options();
        let d = PyDict::new(py);
        d.set_item("embodiment", &o.embodiment)?;
        d.set_item("candidates", o.candidates)?;
        d.set_item("steps", o.steps)?;
        d.set_item("seed", o.seed)?;
        d.set_item("planning_period_s", o.planning_period_s)?;
        d.set_item("replan_when_idle_s", o.replan_when_idle_s)?;
        d.set_item("goal_radius_m", o.goal_radius_m)?;
        d.set_item("memory_range_m", o.memory_range_m)?;
        d.set_item("seen_space", o.seen_space.is_some())?;
        d.set_item("keep_out", o.keep_out.is_some())?;
        d.set_item("speed", o.limits.speed)?;
        d.set_item("turn_rate", o.limits.turn_rate)?;
        d.set_item("body_radius", o.plan.score.body_radius)?;
        Ok(d)
    }

    /// One step: the frame through the engine (GIL released), the candidates lifted through
    /// `depth` (aligned, uint16 mm or float32 m) with `intrinsics`, judged by the rules
    /// among what the robot remembers. `odom_pose`: the base's pose (with a mount) or the
    /// camera's [x, y, z, roll, pitch, yaw]; `goal_world` sets the goal first. The step's
    /// `velocity` is the command at `odom_pose` for `dt` seconds.
    #[pyo3(signature = (rgb, depth, intrinsics, odom_pose, goal_world=None, *,
                        pixel_format="rgb", dt=0.1))]
    #[allow(clippy::too_many_arguments)]
    fn step(
        &self,
        py: Python<'_>,
        rgb: &Bound<'_, PyAny>,
        depth: &Bound<'_, PyAny>,
        intrinsics: &Bound<'_, PyAny>,
        odom_pose: &Bound<'_, PyAny>,
        goal_world: Option<&Bound<'_, PyAny>>,
        pixel_format: &str,
        dt: f32,
    ) -> PyResult<PyStep> {
        let frame = frame_view(rgb, pixel_format)?;
        let (depth, k) = depth_of_frame(depth, intrinsics, frame.size())?;
        let pose = self.pose(odom_pose)?;
        let goal = goal_world.map(|g| point3("goal_world", g)).transpose()?;
        let engine = self.engine.get();
        let (step, velocity) = py
            .detach(|| {
                let mut state = lock(&engine.state);
                state.settle()?;
                let mut nav = lock(&self.navigator);
                if let Some(g) = goal {
                    nav.set_goal(g)?;
                }
                let view = View {
                    depth: &depth,
                    intrinsics: k,
                    pose,
                };
                let step = nav.step(&mut state.engine, &frame.frame(), &view)?;
                let (position, yaw) = pose.planar();
                Ok((step, nav.command(position, yaw, dt)))
            })
            .py()?;
        Ok(PyStep { step, velocity })
    }

    /// The velocity command at `odom_pose` for the next `dt` seconds, following the last
    /// step's path (or turning toward its scan heading); zero when there is nothing to do.
    #[pyo3(signature = (odom_pose, dt=0.1))]
    fn command(&self, odom_pose: &Bound<'_, PyAny>, dt: f32) -> PyResult<PyVelocity> {
        let (position, yaw) = self.pose(odom_pose)?.planar();
        Ok(PyVelocity(lock(&self.navigator).command(position, yaw, dt)))
    }

    /// Whether to plan on a new frame now, `since_frame_s` seconds after the frame of the
    /// last step (`None`: no step yet): the planning period is over, or the robot is done
    /// with its step.
    #[pyo3(signature = (odom_pose, since_frame_s=None))]
    fn wants_plan(
        &self,
        odom_pose: &Bound<'_, PyAny>,
        since_frame_s: Option<f32>,
    ) -> PyResult<bool> {
        let (position, yaw) = self.pose(odom_pose)?.planar();
        Ok(lock(&self.navigator).wants_plan(position, yaw, since_frame_s))
    }

    /// Whether the robot at `odom_pose` is within the goal radius.
    fn arrived(&self, odom_pose: &Bound<'_, PyAny>) -> PyResult<bool> {
        let here: Vec2 = self.pose(odom_pose)?.camera_world().truncate();
        Ok(lock(&self.navigator).arrived_at(here))
    }

    fn __repr__(&self) -> String {
        let nav = lock(&self.navigator);
        format!(
            "Navigator(embodiment={:?}, goal={:?})",
            nav.options().embodiment,
            nav.goal().map(|g| g.to_array())
        )
    }
}

impl PyNavigator {
    /// Odometry as the navigator reads it: the base's pose with a camera mount, else the
    /// camera's own pose.
    fn pose(&self, odom_pose: &Bound<'_, PyAny>) -> PyResult<Pose> {
        match self.camera_to_base {
            Some(mount) => Pose::from_odometry(transform("odom_pose", odom_pose)?, mount).py(),
            None => Pose::from_camera_state(pose6("odom_pose", odom_pose)?).py(),
        }
    }
}

/// A velocity command in the base frame (REP 103, as `geometry_msgs/Twist` on `/cmd_vel`).
#[pyclass(module = "embodied_diffusion._native", name = "Velocity", frozen)]
pub struct PyVelocity(pub(crate) Velocity);

#[pymethods]
impl PyVelocity {
    /// A command of your own (to drive a simulated robot, say).
    #[new]
    #[pyo3(signature = (linear_x=0.0, linear_y=0.0, angular=0.0))]
    fn new(linear_x: f32, linear_y: f32, angular: f32) -> Self {
        PyVelocity(Velocity {
            linear: Vec2::new(linear_x, linear_y),
            angular,
        })
    }

    /// Forward speed, m/s.
    #[getter]
    fn linear_x(&self) -> f32 {
        self.0.linear.x
    }

    /// Sideways speed (left), m/s; 0 for a unicycle.
    #[getter]
    fn linear_y(&self) -> f32 {
        self.0.linear.y
    }

    /// Yaw rate, rad/s (counter-clockwise).
    #[getter]
    fn angular(&self) -> f32 {
        self.0.angular
    }

    fn __repr__(&self) -> String {
        format!(
            "Velocity(linear_x={:.3}, linear_y={:.3}, angular={:.3})",
            self.0.linear.x, self.0.linear.y, self.0.angular
        )
    }
}

/// What the navigator decided at one step.
#[pyclass(module = "embodied_diffusion._native", name = "Step", frozen)]
pub struct PyStep {
    step: Step,
    velocity: Velocity,
}

#[pymethods]
impl PyStep {
    /// `follow`, `final_approach`, `partial`, `back_off`, `scan`, `no_path` or `arrived`.
    #[getter]
    fn action(&self) -> &'static str {
        self.step.action.name()
    }

    /// The path to follow, (N, 3) float32 metres in the odometry frame, or `None`.
    #[getter]
    fn path_world<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f32>>> {
        self.step.path_world.as_ref().map(|p| path3(py, p))
    }

    /// The same path in the base frame of the step's pose.
    #[getter]
    fn path_base<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f32>>> {
        self.step.path_base.as_ref().map(|p| path3(py, p))
    }

    /// The heading (odometry frame, radians) a scan turns toward, or `None`.
    #[getter]
    fn scan_heading(&self) -> Option<f32> {
        self.step.scan_heading
    }

    /// Horizontal distance to the goal, metres.
    #[getter]
    fn goal_distance_m(&self) -> f32 {
        self.step.goal_distance_m
    }

    /// Every candidate that got a 3D path, (N, 3) arrays in the odometry frame.
    #[getter]
    fn candidates<'py>(&self, py: Python<'py>) -> Vec<Bound<'py, PyArray2<f32>>> {
        self.step.candidates.iter().map(|p| path3(py, p)).collect()
    }

    /// What became of each candidate: dicts with `status`, `safe`, `safe_length`, `refined`.
    #[getter]
    fn notes<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        self.step
            .notes
            .iter()
            .map(|n| {
                let d = PyDict::new(py);
                d.set_item("status", n.status.to_string())?;
                d.set_item("safe", n.safe)?;
                d.set_item("safe_length", n.safe_length)?;
                d.set_item("refined", n.refined)?;
                Ok(d)
            })
            .collect()
    }

    /// The inference's time, ms (`None` when the step ran none).
    #[getter]
    fn inference_ms(&self) -> Option<f64> {
        self.step.inference_ms
    }

    /// The velocity command at the step's pose (`Navigator.command` gives it later).
    #[getter]
    fn velocity(&self) -> PyVelocity {
        PyVelocity(self.velocity)
    }

    /// Whether the robot has a path that leads on.
    #[getter]
    fn usable(&self) -> bool {
        self.step.usable()
    }

    fn __repr__(&self) -> String {
        format!(
            "Step(action={:?}, goal_distance_m={:.2}, path_points={})",
            self.step.action.name(),
            self.step.goal_distance_m,
            self.step.path_world.as_ref().map_or(0, |p| p.len())
        )
    }
}
