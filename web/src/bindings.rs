//! wasm-bindgen classes: `Planner` (one engine on the browser's WebGPU adapter) and `Plan`
//! (one inference's maps, waypoints and timing).
//!
//! Single-frame by design: a page has a frame and a pose but no depth stream or odometry,
//! so it gets the network's candidates on the map, not the crate's `Navigator` (obstacle
//! memory, loop rules, velocity commands). A robot app that runs the navigator in a browser
//! would hand it depth and odometry from its own bridge; the bindings do not offer that.

use std::cell::RefCell;
use std::rc::Rc;

use embodied_diffusion::geometry::WaypointOptions;
use embodied_diffusion::{
    BackendChoice, Engine, EngineOptions, Frame, InferOptions, PixelFormat, Prediction, RobotState,
};
use wasm_bindgen::prelude::*;

fn js_error(e: embodied_diffusion::Error) -> JsError {
    JsError::new(&e.to_string())
}

/// One engine on the page's WebGPU adapter. Inferences run one at a time: a second
/// `plan` while one is in flight is rejected with an error saying so.
#[wasm_bindgen]
pub struct Planner {
    engine: Rc<RefCell<Option<Engine>>>,
    backend: String,
    selection: String,
    embodiments: Vec<String>,
}

#[wasm_bindgen]
impl Planner {
    /// An engine on the weights file's bytes (the engine's safetensors format), on WebGPU.
    pub async fn create(weights: Vec<u8>) -> Result<Planner, JsError> {
        let options = EngineOptions {
            backend: BackendChoice::Gpu,
            ..Default::default()
        };
        let engine = Engine::load_bytes_async(&weights, &options)
            .await
            .map_err(js_error)?;
        // Browsers may hide the adapter's name (an empty string).
        let backend = match engine.backend_name().as_str() {
            "gpu: " => "gpu: WebGPU (the browser does not name its adapter)".to_string(),
            name => name.to_string(),
        };
        Ok(Planner {
            backend,
            selection: engine.selection.clone(),
            embodiments: engine
                .network()
                .config
                .embodiments
                .keys()
                .cloned()
                .collect(),
            engine: Rc::new(RefCell::new(Some(engine))),
        })
    }

    /// "gpu: <adapter>".
    #[wasm_bindgen(getter)]
    pub fn backend(&self) -> String {
        self.backend.clone()
    }

    /// Which adapter was chosen and why.
    #[wasm_bindgen(getter)]
    pub fn selection(&self) -> String {
        self.selection.clone()
    }

    /// The embodiments the weights hold state statistics for.
    #[wasm_bindgen(getter)]
    pub fn embodiments(&self) -> Vec<String> {
        self.embodiments.clone()
    }

    /// One inference on an RGBA8 frame (`ImageData.data`, rows packed): resolves to a
    /// [`Plan`]. `pose` is the camera body's [x, y, z, roll, pitch, yaw].
    #[allow(clippy::too_many_arguments)]
    pub fn plan(
        &self,
        rgba: Vec<u8>,
        width: usize,
        height: usize,
        embodiment: String,
        pose: Vec<f32>,
        candidates: usize,
        steps: usize,
    ) -> js_sys::Promise {
        let slot = self.engine.clone();
        wasm_bindgen_futures::future_to_promise(async move {
            let pose: [f32; 6] = pose.as_slice().try_into().map_err(|_| {
                JsError::new(&format!(
                    "pose has {} values; give [x, y, z, roll, pitch, yaw]",
                    pose.len()
                ))
            })?;
            // The engine leaves its slot while the inference is in flight, so no borrow is
            // held across the await.
            let mut engine = slot.borrow_mut().take().ok_or_else(|| {
                JsError::new("an inference is already running on this planner; await it first")
            })?;
            let frame = Frame::new(width, height, PixelFormat::Rgba8, width * 4, &rgba);
            let state = RobotState {
                pose,
                embodiment: &embodiment,
            };
            let options = InferOptions {
                candidates,
                steps,
                ..Default::default()
            };
            let result = engine.infer_async(&frame, &state, &options).await;
            *slot.borrow_mut() = Some(engine);
            let prediction = result.map_err(js_error)?;
            Ok(JsValue::from(Plan::new(prediction)?))
        })
    }
}

/// One inference: the traversability map, the candidates' heatmaps and waypoints (map
/// cells), start and goal cells, and the timing.
#[wasm_bindgen]
pub struct Plan {
    prediction: Prediction,
    waypoints: Vec<Vec<f32>>,
}

impl Plan {
    fn new(prediction: Prediction) -> Result<Plan, JsError> {
        let waypoints = prediction
            .waypoints(&WaypointOptions::default())
            .map_err(js_error)?
            .iter()
            .map(|w| {
                w.path()
                    .map(|p| p.iter().flat_map(|c| [c.x, c.y]).collect())
                    .unwrap_or_default()
            })
            .collect();
        Ok(Plan {
            prediction,
            waypoints,
        })
    }
}

#[wasm_bindgen]
impl Plan {
    /// Cells per side of the maps.
    #[wasm_bindgen(getter, js_name = mapSize)]
    pub fn map_size(&self) -> usize {
        self.prediction.map_size
    }

    /// Traversability in [0, 1], row-major, `mapSize` x `mapSize`.
    #[wasm_bindgen(getter)]
    pub fn traversability(&self) -> Vec<f32> {
        self.prediction.traversability.clone()
    }

    /// How many candidates were sampled.
    #[wasm_bindgen(getter)]
    pub fn candidates(&self) -> usize {
        self.prediction.heatmaps.len()
    }

    /// Candidate `i`'s heatmap, row-major.
    pub fn heatmap(&self, i: usize) -> Vec<f32> {
        self.prediction.heatmaps.get(i).cloned().unwrap_or_default()
    }

    /// Candidate `i`'s waypoints as [x0, y0, x1, y1, ...] in map cells; empty when its
    /// heatmap draws no path.
    pub fn waypoints(&self, i: usize) -> Vec<f32> {
        self.waypoints.get(i).cloned().unwrap_or_default()
    }

    /// Start cell [x, y].
    #[wasm_bindgen(getter)]
    pub fn start(&self) -> Vec<f32> {
        self.prediction.start.to_vec()
    }

    /// Goal cell [x, y].
    #[wasm_bindgen(getter)]
    pub fn goal(&self) -> Vec<f32> {
        self.prediction.goal.to_vec()
    }

    /// Submission to readback, milliseconds (the first inference includes the plan build).
    #[wasm_bindgen(getter, js_name = inferenceMs)]
    pub fn inference_ms(&self) -> f64 {
        self.prediction.timings.inference_ms
    }

    /// Building the plan (pipelines, buffers, weights), milliseconds; 0 when reused.
    #[wasm_bindgen(getter, js_name = planBuildMs)]
    pub fn plan_build_ms(&self) -> f64 {
        self.prediction.timings.plan_build_ms
    }
}
