//! `Engine` and what one inference returns: `Prediction` (maps, heatmaps, cells) and the
//! 3D `Plan` through a depth image.

use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard};
use std::time::Duration;

use embodied_diffusion::geometry::{
    camera_to_base_from_state, CandidatePlan, Mobility, Plan, PlanOptions, WaypointOptions,
    Waypoints,
};
use embodied_diffusion::glam::{Vec2, Vec3};
use embodied_diffusion::{
    BackendChoice, Engine, EngineOptions, Error, InferOptions, NativeOptions, Pending, Prediction,
    RobotState, SamplerKind,
};
use numpy::ndarray::{Array2, Array3};
use numpy::{IntoPyArray, PyArray2, PyArray3};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{cell, depth_of_frame, frame_view, pose6, transform, FrameView};
use crate::errors::{bad_input, IntoPy};

/// The shipped weights (`weights/default.safetensors`, see `weights/README.md`), built in.
pub static SHIPPED_WEIGHTS: &[u8] = include_bytes!("../../weights/default.safetensors");

pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// An engine and the inference a timed-out call left in flight.
pub(crate) struct EngineState {
    pub engine: Engine,
    /// Submitted by an `infer(timeout_s=...)` that gave up waiting: collected (and dropped)
    /// before the next inference.
    abandoned: Option<Pending>,
}

impl EngineState {
    /// Waits for an inference a timed-out call left behind.
    pub fn settle(&mut self) -> Result<(), Error> {
        if let Some(p) = self.abandoned.take() {
            let mut dropped = Prediction::default();
            loop {
                match self
                    .engine
                    .collect(&p, Duration::from_secs(3600), &mut dropped)
                {
                    Err(Error::Timeout { .. }) => continue,
                    other => return other,
                }
            }
        }
        Ok(())
    }
}

/// The inference engine: one network on one backend. Thread-safe; one inference at a time
/// per engine (others wait), and the GIL is released while it runs.
#[pyclass(
    module = "embodied_diffusion._native",
    name = "Engine",
    subclass,
    frozen
)]
pub struct PyEngine {
    pub(crate) state: Mutex<EngineState>,
    backend: String,
    selection: String,
    warning: Option<String>,
    embodiments: Vec<String>,
    map_size: usize,
    pub(crate) default_steps: usize,
}

#[pymethods]
impl PyEngine {
    #[new]
    #[pyo3(signature = (weights=None, backend="auto", threads=0))]
    fn new(
        py: Python<'_>,
        weights: Option<PathBuf>,
        backend: &str,
        threads: usize,
    ) -> PyResult<Self> {
        let options = EngineOptions {
            backend: BackendChoice::parse(backend).py()?,
            cpu: NativeOptions { threads },
            ..Default::default()
        };
        let engine = py
            .detach(|| match &weights {
                Some(path) => Engine::load(path, &options),
                None => Engine::load_bytes(SHIPPED_WEIGHTS, &options),
            })
            .py()?;
        let config = &engine.network().config;
        let mut embodiments: Vec<String> = config.embodiments.keys().cloned().collect();
        embodiments.sort();
        Ok(PyEngine {
            backend: engine.backend_name(),
            selection: engine.selection.clone(),
            warning: engine.warning.clone(),
            map_size: config.student.map_size,
            default_steps: config.default_steps(),
            embodiments,
            state: Mutex::new(EngineState {
                engine,
                abandoned: None,
            }),
        })
    }

    /// The backend that runs inference (`cpu`, `reference`, or the GPU adapter).
    #[getter]
    fn backend(&self) -> &str {
        &self.backend
    }

    /// Why this backend was chosen.
    #[getter]
    fn selection(&self) -> &str {
        &self.selection
    }

    /// A warning about the choice (a software GPU, say), if any.
    #[getter]
    fn warning(&self) -> Option<&str> {
        self.warning.as_deref()
    }

    /// The embodiments the weights hold state statistics for.
    #[getter]
    fn embodiments(&self) -> Vec<String> {
        self.embodiments.clone()
    }

    /// Side of the square maps (64 for the shipped model).
    #[getter]
    fn map_size(&self) -> usize {
        self.map_size
    }

    /// The DDIM step count used when none is given: the count distilled weights were made
    /// for (`weights/fast.safetensors`: 4), else 20.
    #[getter]
    fn default_steps(&self) -> usize {
        self.default_steps
    }

    /// One inference on one frame. `rgb`: uint8 (H, W, 3) or (H, W, 4), read in place
    /// (rows may be padded); `pixel_format`: "rgb" or "bgr". `pose`: the camera's
    /// [x, y, z, roll, pitch, yaw]. `goal`: a map cell (None: chosen from the map);
    /// `goal_hint`: a cell to head for where traversable. `candidates` K x `steps` N of
    /// `sampler` ("ddim", "ddim:<eta>", "ddpm"; `steps` None: `default_steps`). `timeout_s`: raise TimeoutError past it
    /// (the inference stays in flight; the next call waits for it). Releases the GIL.
    #[pyo3(signature = (rgb, pose, embodiment, goal=None, candidates=4, steps=None, seed=0, *,
                        sampler="ddim", pixel_format="rgb", goal_hint=None, start=None,
                        timeout_s=None))]
    #[allow(clippy::too_many_arguments)]
    fn infer(
        &self,
        py: Python<'_>,
        rgb: &Bound<'_, PyAny>,
        pose: &Bound<'_, PyAny>,
        embodiment: &str,
        goal: Option<&Bound<'_, PyAny>>,
        candidates: usize,
        steps: Option<usize>,
        seed: u32,
        sampler: &str,
        pixel_format: &str,
        goal_hint: Option<&Bound<'_, PyAny>>,
        start: Option<&Bound<'_, PyAny>>,
        timeout_s: Option<f64>,
    ) -> PyResult<PyPrediction> {
        let frame = frame_view(rgb, pixel_format)?;
        let pose = pose6("pose", pose)?;
        let options = InferOptions {
            candidates,
            steps: steps.unwrap_or(self.default_steps),
            sampler: SamplerKind::parse(sampler).py()?,
            seed,
            goal: goal.map(|g| cell("goal", g)).transpose()?,
            goal_hint: goal_hint.map(|g| cell("goal_hint", g)).transpose()?,
            start: start.map(|s| cell("start", s)).transpose()?,
            ..Default::default()
        };
        let deadline = match timeout_s {
            None => None,
            Some(t) if t.is_finite() && t > 0.0 => Some(Duration::from_secs_f64(t)),
            Some(t) => {
                return Err(bad_input(
                    "timeout_s",
                    format!("{t}; give a positive number of seconds, or None to wait"),
                ))
            }
        };
        let prediction = py
            .detach(|| self.run(&frame, &pose, embodiment, &options, deadline))
            .py()?;
        Ok(PyPrediction {
            prediction,
            pose,
            embodiment: embodiment.to_string(),
            frame_size: frame.size(),
        })
    }

    fn __repr__(&self) -> String {
        format!(
            "Engine(backend={:?}, embodiments={:?}, map_size={})",
            self.backend, self.embodiments, self.map_size
        )
    }
}

impl PyEngine {
    /// Runs one inference without the GIL: blocking, or within `deadline` (a timeout leaves
    /// it in flight, collected before the next).
    fn run(
        &self,
        frame: &FrameView<'_>,
        pose: &[f32; 6],
        embodiment: &str,
        options: &InferOptions,
        deadline: Option<Duration>,
    ) -> Result<Prediction, Error> {
        let mut state = lock(&self.state);
        state.settle()?;
        let robot = RobotState {
            pose: *pose,
            embodiment,
        };
        match deadline {
            None => state.engine.infer(&frame.frame(), &robot, options),
            Some(within) => {
                let pending = state.engine.submit(&frame.frame(), &robot, options)?;
                let mut out = Prediction::default();
                match state.engine.collect(&pending, within, &mut out) {
                    Ok(()) => Ok(out),
                    Err(e @ Error::Timeout { .. }) => {
                        state.abandoned = Some(pending);
                        Err(e)
                    }
                    Err(e) => Err(e),
                }
            }
        }
    }
}

/// What one inference returns. Arrays are new, owned numpy arrays on each access.
#[pyclass(module = "embodied_diffusion._native", name = "Prediction", frozen)]
pub struct PyPrediction {
    prediction: Prediction,
    pose: [f32; 6],
    embodiment: String,
    frame_size: (usize, usize),
}

fn map_array<'py>(py: Python<'py>, v: &[f32], n: usize) -> PyResult<Bound<'py, PyArray2<f32>>> {
    Array2::from_shape_vec((n, n), v.to_vec())
        .map(|a| a.into_pyarray(py))
        .map_err(|e| bad_input("map", e))
}

/// Points as an (N, D) float32 array.
pub(crate) fn points_array<'py, const D: usize>(
    py: Python<'py>,
    points: impl ExactSizeIterator<Item = [f32; D]>,
) -> Bound<'py, PyArray2<f32>> {
    let n = points.len();
    let flat: Vec<f32> = points.flat_map(|p| p.into_iter()).collect();
    Array2::from_shape_vec((n, D), flat)
        .expect("n rows of D values")
        .into_pyarray(py)
}

pub(crate) fn path3<'py>(py: Python<'py>, path: &[Vec3]) -> Bound<'py, PyArray2<f32>> {
    points_array(py, path.iter().map(|p| p.to_array()))
}

fn path2<'py>(py: Python<'py>, path: &[Vec2]) -> Bound<'py, PyArray2<f32>> {
    points_array(py, path.iter().map(|p| p.to_array()))
}

#[pymethods]
impl PyPrediction {
    /// Traversability in [0, 1], (map_size, map_size) float32, row 0 at the top.
    #[getter]
    fn traversability<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        map_array(
            py,
            &self.prediction.traversability,
            self.prediction.map_size,
        )
    }

    /// The K candidate heatmaps, (K, map_size, map_size) float32.
    #[getter]
    fn heatmaps<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let n = self.prediction.map_size;
        let k = self.prediction.heatmaps.len();
        let flat: Vec<f32> = self.prediction.heatmaps.concat();
        Array3::from_shape_vec((k, n, n), flat)
            .map(|a| a.into_pyarray(py))
            .map_err(|e| bad_input("heatmaps", e))
    }

    /// The start cell (x, y).
    #[getter]
    fn start(&self) -> (f32, f32) {
        (self.prediction.start[0], self.prediction.start[1])
    }

    /// The goal cell (x, y).
    #[getter]
    fn goal(&self) -> (f32, f32) {
        (self.prediction.goal[0], self.prediction.goal[1])
    }

    /// Whether the goal is the caller's cell (or hint), else chosen from the map.
    #[getter]
    fn goal_from_caller(&self) -> bool {
        self.prediction.goal_from_caller
    }

    /// Side of the square maps.
    #[getter]
    fn map_size(&self) -> usize {
        self.prediction.map_size
    }

    /// The backend that ran it.
    #[getter]
    fn backend(&self) -> &str {
        &self.prediction.backend
    }

    /// Milliseconds: `inference_ms`, and `plan_build_ms`, `plan_record_ms`,
    /// `plan_tuning_ms` (non-zero on the first inference of a shape).
    #[getter]
    fn timings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let t = &self.prediction.timings;
        let d = PyDict::new(py);
        d.set_item("inference_ms", t.inference_ms)?;
        d.set_item("plan_build_ms", t.plan_build_ms)?;
        d.set_item("plan_record_ms", t.plan_record_ms)?;
        d.set_item("plan_tuning_ms", t.plan_tuning_ms)?;
        Ok(d)
    }

    /// The waypoints each heatmap draws: an (N, 2) float32 array of map cells (x, y), or
    /// `None` where it draws no path.
    fn waypoints<'py>(&self, py: Python<'py>) -> PyResult<Vec<Option<Bound<'py, PyArray2<f32>>>>> {
        let all = self
            .prediction
            .waypoints(&WaypointOptions::default())
            .py()?;
        Ok(all
            .iter()
            .map(|w| match w {
                Waypoints::Path(points) => Some(path2(py, points)),
                Waypoints::NoPath(_) => None,
            })
            .collect())
    }

    /// Lifts the candidates to 3D through `depth` (H, W: uint16 millimetres or float32
    /// metres, aligned with the frame) and selects one. `intrinsics`: (fx, fy, cx, cy) or
    /// a 3x3 K. `camera_to_base`: 4x4 or [x, y, z, roll, pitch, yaw] (None: from the
    /// inference's pose). `mobility`: "ground" or "aerial" (None: by the embodiment).
    #[pyo3(signature = (depth, intrinsics, camera_to_base=None, *, mobility=None, body_height=0.5))]
    fn plan(
        &self,
        py: Python<'_>,
        depth: &Bound<'_, PyAny>,
        intrinsics: &Bound<'_, PyAny>,
        camera_to_base: Option<&Bound<'_, PyAny>>,
        mobility: Option<&str>,
        body_height: f32,
    ) -> PyResult<PyPlan> {
        let (depth, k) = depth_of_frame(depth, intrinsics, self.frame_size)?;
        let camera_to_base = match camera_to_base {
            Some(t) => transform("camera_to_base", t)?,
            None => camera_to_base_from_state(&self.pose).py()?,
        };
        let mobility = match mobility {
            None => Mobility::of_embodiment(&self.embodiment),
            Some("ground") => Mobility::Ground,
            Some("aerial") => Mobility::Aerial,
            Some(other) => {
                return Err(bad_input(
                    "mobility",
                    format!(
                        "`{other}`; expected \"ground\" or \"aerial\" (or None: by the embodiment)"
                    ),
                ))
            }
        };
        if !(body_height.is_finite() && body_height > 0.0) {
            return Err(bad_input(
                "body_height",
                format!("{body_height}; give the body's height in metres (> 0)"),
            ));
        }
        let options = match mobility {
            Mobility::Ground => PlanOptions::ground(body_height),
            Mobility::Aerial => PlanOptions::aerial(),
        };
        let plan = py
            .detach(|| self.prediction.plan(&depth, &k, &camera_to_base, &options))
            .py()?;
        Ok(PyPlan { plan })
    }

    fn __repr__(&self) -> String {
        let p = &self.prediction;
        format!(
            "Prediction(goal=({}, {}), candidates={}, backend={:?}, inference_ms={:.1})",
            p.goal[0],
            p.goal[1],
            p.heatmaps.len(),
            p.backend,
            p.timings.inference_ms
        )
    }
}

/// The candidates lifted to 3D in the robot's base frame (x forward, y left, z up; the
/// origin on the floor below the camera), scored, and the one selected.
#[pyclass(module = "embodied_diffusion._native", name = "Plan", frozen)]
pub struct PyPlan {
    plan: Plan,
}

fn candidate_dict<'py>(py: Python<'py>, c: &CandidatePlan) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("status", c.status.to_string())?;
    d.set_item("waypoints", path3(py, &c.waypoints_base))?;
    d.set_item("waypoints_map", path2(py, &c.waypoints_map))?;
    d.set_item("refined", c.refined)?;
    let score = match &c.score {
        None => None,
        Some(s) => {
            let sd = PyDict::new(py);
            sd.set_item("score", s.score)?;
            sd.set_item("progress", s.progress)?;
            sd.set_item("repulsion", s.repulsion)?;
            sd.set_item("min_clearance", s.min_clearance)?;
            sd.set_item("mean_clearance", s.mean_clearance)?;
            sd.set_item("safe_fraction", s.safe_fraction)?;
            sd.set_item("safe", s.safe)?;
            sd.set_item("safe_length", s.safe_length)?;
            Some(sd)
        }
    };
    d.set_item("score", score)?;
    Ok(d)
}

#[pymethods]
impl PyPlan {
    /// The selected candidate's index, `None` when none is safe.
    #[getter]
    fn selected(&self) -> Option<usize> {
        self.plan.selected
    }

    /// The best-scored candidate, safe or not.
    #[getter]
    fn best_scored(&self) -> Option<usize> {
        self.plan.best_scored
    }

    /// The selected candidate's waypoints, (N, 3) float32 metres in the base frame, or `None`.
    #[getter]
    fn path<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f32>>> {
        self.plan
            .selected_candidate()
            .map(|c| path3(py, &c.waypoints_base))
    }

    /// Every candidate: a dict with `status`, `waypoints` (N, 3), `waypoints_map` (N, 2),
    /// `refined` and `score` (a dict, or `None` when not scored).
    #[getter]
    fn candidates<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        self.plan
            .candidates
            .iter()
            .map(|c| candidate_dict(py, c))
            .collect()
    }

    /// The robot's path origin in the base frame (metres).
    #[getter]
    fn robot(&self) -> (f32, f32, f32) {
        self.plan.robot.into()
    }

    /// The goal cell lifted into the base frame (metres).
    #[getter]
    fn goal(&self) -> (f32, f32, f32) {
        self.plan.goal_base.into()
    }

    /// Whether the goal cell had valid depth.
    #[getter]
    fn goal_depth_valid(&self) -> bool {
        self.plan.goal_depth_valid
    }

    /// How many depth points counted as obstacles.
    #[getter]
    fn obstacle_points(&self) -> usize {
        self.plan.obstacle_points
    }

    fn __repr__(&self) -> String {
        format!(
            "Plan(selected={:?}, candidates={}, obstacle_points={})",
            self.plan.selected,
            self.plan.candidates.len(),
            self.plan.obstacle_points
        )
    }
}

impl PyEngine {
    /// The embodiments the weights hold.
    pub(crate) fn embodiments_list(&self) -> &[String] {
        &self.embodiments
    }
}
