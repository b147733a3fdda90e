//! `embodied_diffusion.sim`: one evaluation scenario (`eval`'s scene, start, goal, renderer,
//! collision rule and robot models) for navigation loops driven from Python, with the
//! evaluation's default settings (frame size, field of view, goal radius, time limit).

use embodied_diffusion::geometry::Intrinsics;
use embodied_diffusion::glam::Vec3;
use embodied_diffusion_eval::clearance::clearance;
use embodied_diffusion_eval::robot::RobotPose;
use embodied_diffusion_eval::suite::Settings;
use embodied_diffusion_eval::world::Scenario;
use embodied_diffusion_scenes::render::{intrinsics_for, render};
use embodied_diffusion_scenes::SceneKind;
use numpy::ndarray::{Array2, Array3};
use numpy::{IntoPyArray, PyArray2, PyArray3};
use pyo3::prelude::*;

use crate::arrays::{numbers, pose6};
use crate::errors::bad_input;
use crate::navigator::PyVelocity;

/// A robot in a scenario: its camera position (x, y, camera height z) and heading (yaw).
type Robot = (f32, f32, f32, f32);

fn robot_pose(what: &str, v: &Bound<'_, PyAny>) -> PyResult<RobotPose> {
    let r = numbers(what, "x, y, z (camera height), yaw", v, 4)?;
    Ok(RobotPose {
        position: Vec3::new(r[0], r[1], r[2]),
        yaw: r[3],
    })
}

fn as_tuple(p: &RobotPose) -> Robot {
    (p.position.x, p.position.y, p.position.z, p.yaw)
}

/// One scenario of the evaluation's suites: a generated scene, the robot's start and the
/// goal, rendered at the evaluation's frame size; the judge's collision and success rules.
#[pyclass(module = "embodied_diffusion._native.sim", name = "Scenario", frozen)]
pub struct PyScenario {
    scenario: Scenario,
    settings: Settings,
    intrinsics: Intrinsics,
}

#[pymethods]
impl PyScenario {
    #[new]
    #[pyo3(signature = (kind, seed=0, embodiment="ugv"))]
    fn new(kind: &str, seed: u64, embodiment: &str) -> PyResult<Self> {
        let scene_kind = SceneKind::parse(kind).ok_or_else(|| {
            bad_input(
                "kind",
                format!(
                    "`{kind}` is not a scene kind; known: {}",
                    SceneKind::ALL.map(|k| k.name()).join(", ")
                ),
            )
        })?;
        let scenario = Scenario::new(kind, scene_kind, seed, embodiment)
            .map_err(|e| bad_input("scenario", e.0))?;
        let settings = Settings::default();
        let intrinsics = intrinsics_for(
            settings.frame_size,
            settings.frame_size,
            settings.hfov_degrees,
        );
        Ok(PyScenario {
            scenario,
            settings,
            intrinsics,
        })
    }

    /// Where the robot starts: (x, y, z, yaw) of its camera.
    #[getter]
    fn start(&self) -> Robot {
        as_tuple(&self.scenario.start)
    }

    /// The goal (x, y, z): z the floor for ground robots, the flight height for drones.
    #[getter]
    fn goal(&self) -> (f32, f32, f32) {
        self.scenario.goal.into()
    }

    /// The camera's intrinsics (fx, fy, cx, cy) at the rendered size.
    #[getter]
    fn intrinsics(&self) -> (f32, f32, f32, f32) {
        let k = &self.intrinsics;
        (k.fx, k.fy, k.cx, k.cy)
    }

    /// The body's radius (metres): a collision is a clearance below it.
    #[getter]
    fn body_radius(&self) -> f32 {
        self.scenario.embodiment.radius
    }

    /// The evaluation's time limit for this scenario at `speed` m/s.
    #[pyo3(signature = (speed=0.5))]
    fn time_limit_s(&self, speed: f32) -> f32 {
        self.settings.time_limit(&self.scenario, speed)
    }

    /// The camera pose [x, y, z, roll, pitch, yaw] of a robot (the embodiment's pitch).
    fn camera_pose(&self, robot: &Bound<'_, PyAny>) -> PyResult<[f32; 6]> {
        Ok(robot_pose("robot", robot)?.camera_state(self.scenario.embodiment.pitch.0))
    }

    /// Renders the camera at `camera_pose`: (rgb (H, W, 3) uint8, depth (H, W) float32
    /// metres along the optical axis, 0 where nothing was hit).
    #[allow(clippy::type_complexity)]
    fn render<'py>(
        &self,
        py: Python<'py>,
        camera_pose: &Bound<'_, PyAny>,
    ) -> PyResult<(Bound<'py, PyArray3<u8>>, Bound<'py, PyArray2<f32>>)> {
        let pose = pose6("camera_pose", camera_pose)?;
        let r = py.detach(|| render(&self.scenario.scene, &pose, &self.intrinsics));
        let rgb = Array3::from_shape_vec((r.height, r.width, 3), r.rgb)
            .map_err(|e| bad_input("render", e))?;
        let depth = Array2::from_shape_vec((r.height, r.width), r.depth)
            .map_err(|e| bad_input("render", e))?;
        Ok((rgb.into_pyarray(py), depth.into_pyarray(py)))
    }

    /// The body's clearance at `robot` (metres to the nearest wall or solid in its height
    /// band, negative inside one).
    fn clearance(&self, robot: &Bound<'_, PyAny>) -> PyResult<f32> {
        let r = robot_pose("robot", robot)?;
        Ok(clearance(
            &self.scenario.scene,
            r.position.truncate(),
            self.scenario.body_band(&r),
        ))
    }

    /// Whether the body at `robot` touches an obstacle (the evaluation's collision).
    fn collides(&self, robot: &Bound<'_, PyAny>) -> PyResult<bool> {
        Ok(self.clearance(robot)? < self.scenario.embodiment.radius)
    }

    /// Whether the body at `robot` stands in a floor hazard (water, mud, keep-out paint):
    /// the evaluation's hazard entry, for bodies on the floor only (a drone flies over).
    fn in_hazard(&self, robot: &Bound<'_, PyAny>) -> PyResult<bool> {
        Ok(self.scenario.in_hazard(&robot_pose("robot", robot)?))
    }

    /// Whether `robot` is within the evaluation's goal radius of the goal.
    fn reached(&self, robot: &Bound<'_, PyAny>) -> PyResult<bool> {
        let r = robot_pose("robot", robot)?;
        Ok(r.position
            .truncate()
            .distance(self.scenario.goal.truncate())
            < self.settings.goal_radius_m)
    }

    /// The robot after `dt` seconds under `velocity` (a unicycle for ground robots, a
    /// holonomic body at constant height for drones: the evaluation's models).
    fn moved(&self, robot: &Bound<'_, PyAny>, velocity: &PyVelocity, dt: f32) -> PyResult<Robot> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(bad_input("dt", format!("{dt}; give seconds > 0")));
        }
        let mut r = robot_pose("robot", robot)?;
        r.integrate(velocity.0, dt, self.scenario.embodiment.mobility);
        Ok(as_tuple(&r))
    }

    fn __repr__(&self) -> String {
        let s = &self.scenario;
        format!(
            "Scenario(kind={:?}, seed={}, embodiment={:?}, goal={:?})",
            s.name,
            s.seed,
            s.embodiment.name,
            s.goal.to_array()
        )
    }
}

/// The `sim` submodule.
pub fn module<'py>(py: Python<'py>) -> PyResult<Bound<'py, PyModule>> {
    let m = PyModule::new(py, "sim")?;
    m.add_class::<PyScenario>()?;
    Ok(m)
}
