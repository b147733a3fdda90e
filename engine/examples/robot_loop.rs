//! A minimal robot loop around the engine. A camera thread delivers RGB-D frames at camera
//! rate; the planner keeps only the latest one (a frame that arrives while an inference
//! runs replaces the one waiting, nothing queues), submits it without blocking, and when
//! the inference completes lifts the candidates through the frame's depth and publishes
//! the selected path. The control loop itself never waits on the engine.
//!
//! ```sh
//! cargo run --release -p embodied-diffusion --example robot_loop -- [seconds] [camera_hz]
//! ```
//!
//! The "camera" replays `examples/gate_ugv.png` and its depth (a gate scene seen by the
//! quadruped), as a driver would hand them over: BGRA8 rows padded to a 64-byte stride,
//! depth as u16 millimetres.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use embodied_diffusion::geometry::camera_to_base_from_state;
use embodied_diffusion::{
    BackendChoice, DepthEncoding, DepthImage, DepthLayout, Engine, EngineOptions, Frame,
    InferOptions, Intrinsics, Pending, PixelFormat, PlanOptions, Prediction, RobotState,
};

/// What to run.
pub struct LoopConfig {
    pub seconds: f64,
    pub camera_hz: f64,
    pub inference: InferOptions,
    pub backend: BackendChoice,
}

/// What happened.
#[derive(Debug, Default)]
pub struct LoopStats {
    /// Frames the camera delivered.
    pub frames: u64,
    /// Frames replaced in the slot before the planner took them (the latest-frame policy).
    pub dropped: u64,
    /// Paths published (inferences completed and planned).
    pub plans: u64,
    /// Of those, plans with a safe candidate to follow.
    pub safe_paths: u64,
    /// For each submission: how many frames the camera had delivered after the submitted
    /// one (0: the newest).
    pub staleness: Vec<u64>,
    /// Candidates per published plan.
    pub candidates: Vec<usize>,
    /// Frame-to-path latency of each plan, milliseconds.
    pub latency_ms: Vec<f64>,
}

/// One camera frame as a driver hands it over.
struct CameraFrame {
    seq: u64,
    stamp: Instant,
    bgra: Vec<u8>,
    depth_mm: Vec<u8>,
}

const WIDTH: usize = 224;
const HEIGHT: usize = 224;
/// BGRA rows padded to a multiple of 64 bytes, as many drivers deliver them.
const ROW_STRIDE: usize = (WIDTH * 4).next_multiple_of(64) + 64;
const INTRINSICS: Intrinsics = Intrinsics {
    fx: 159.9526,
    fy: 159.9526,
    cx: 111.5,
    cy: 111.5,
    width: WIDTH,
    height: HEIGHT,
};
/// The camera pose the frame was rendered at [x, y, z, roll, pitch, yaw].
const POSE: [f32; 6] = [0.0395, -0.0780, 0.2718, 0.0067, 0.0749, -0.0501];

/// The recorded frame and depth, in the driver's layouts.
fn recorded_frame() -> Result<(Vec<u8>, Vec<u8>), Box<dyn std::error::Error>> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../examples");
    let rgb = image::open(format!("{dir}/gate_ugv.png"))?.to_rgb8();
    let mut bgra = vec![0u8; ROW_STRIDE * HEIGHT];
    for (y, row) in rgb.rows().enumerate() {
        for (x, p) in row.enumerate() {
            let at = y * ROW_STRIDE + 4 * x;
            bgra[at..at + 4].copy_from_slice(&[p[2], p[1], p[0], 255]);
        }
    }
    let depth = match image::open(format!("{dir}/gate_ugv_depth.png"))? {
        image::DynamicImage::ImageLuma16(d) => d,
        other => return Err(format!("the depth PNG is {:?}, not 16-bit", other.color()).into()),
    };
    let depth_mm = depth
        .as_raw()
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    Ok((bgra, depth_mm))
}

/// The latest-frame slot: the camera overwrites what the planner has not taken yet.
#[derive(Default)]
struct LatestFrame {
    slot: Mutex<Option<CameraFrame>>,
    delivered: AtomicU64,
    dropped: AtomicU64,
}

impl LatestFrame {
    fn put(&self, frame: CameraFrame) {
        let replaced = self.slot.lock().unwrap().replace(frame);
        self.delivered.fetch_add(1, Ordering::SeqCst);
        if replaced.is_some() {
            self.dropped.fetch_add(1, Ordering::SeqCst);
        }
    }

    fn take(&self) -> Option<CameraFrame> {
        self.slot.lock().unwrap().take()
    }
}

pub fn run(config: &LoopConfig) -> Result<LoopStats, Box<dyn std::error::Error>> {
    let weights = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../weights/default.safetensors"
    );
    let mut engine = Engine::load(
        weights,
        &EngineOptions {
            backend: config.backend,
            ..Default::default()
        },
    )?;
    eprintln!("backend: {}", engine.selection);
    let (bgra, depth_mm) = recorded_frame()?;

    let latest = Arc::new(LatestFrame::default());
    let stop = Arc::new(AtomicBool::new(false));
    let camera = {
        let (latest, stop) = (latest.clone(), stop.clone());
        let period = Duration::from_secs_f64(1.0 / config.camera_hz);
        std::thread::spawn(move || {
            let mut seq = 0;
            while !stop.load(Ordering::SeqCst) {
                latest.put(CameraFrame {
                    seq,
                    stamp: Instant::now(),
                    bgra: bgra.clone(),
                    depth_mm: depth_mm.clone(),
                });
                seq += 1;
                std::thread::sleep(period);
            }
        })
    };

    let state = RobotState {
        pose: POSE,
        embodiment: "ugv",
    };
    let depth_layout = DepthLayout::packed(WIDTH, HEIGHT, DepthEncoding::MillimetresU16);
    let camera_to_base = camera_to_base_from_state(&POSE)?;
    let plan_options = PlanOptions::ground(0.5);
    let mut stats = LoopStats::default();
    let mut prediction = Prediction::default();
    let mut depth = DepthImage::from_metres(1, 1, vec![0.0])?;
    let mut in_flight: Option<(Pending, CameraFrame)> = None;
    let end = Instant::now() + Duration::from_secs_f64(config.seconds);
    while Instant::now() < end {
        match in_flight.take() {
            None => {
                if let Some(f) = latest.take() {
                    let newest = latest.delivered.load(Ordering::SeqCst) - 1;
                    stats.staleness.push(newest - f.seq);
                    let frame = Frame::new(WIDTH, HEIGHT, PixelFormat::Bgra8, ROW_STRIDE, &f.bgra);
                    let pending = engine.submit(&frame, &state, &config.inference)?;
                    in_flight = Some((pending, f));
                }
            }
            Some((pending, f)) => {
                if engine.try_collect(&pending, &mut prediction)? {
                    depth.fill_from_bytes(&depth_layout, &f.depth_mm)?;
                    let plan =
                        prediction.plan(&depth, &INTRINSICS, &camera_to_base, &plan_options)?;
                    stats.plans += 1;
                    stats.candidates.push(plan.candidates.len());
                    stats.latency_ms.push(f.stamp.elapsed().as_secs_f64() * 1e3);
                    match plan.selected_candidate() {
                        Some(c) => {
                            stats.safe_paths += 1;
                            let last = c.waypoints_base.last().copied().unwrap_or_default();
                            println!(
                                "frame {}: path of {} waypoints to ({:.2}, {:.2}) m, {:.0} ms after capture",
                                f.seq,
                                c.waypoints_base.len(),
                                last.x,
                                last.y,
                                stats.latency_ms.last().unwrap()
                            );
                        }
                        None => println!("frame {}: no safe path: stop and turn", f.seq),
                    }
                } else {
                    in_flight = Some((pending, f));
                }
            }
        }
        // The rest of the control loop (state estimation, tracking the last path) runs here.
        std::thread::sleep(Duration::from_millis(2));
    }
    stop.store(true, Ordering::SeqCst);
    camera.join().map_err(|_| "the camera thread panicked")?;
    if let Some((pending, _)) = in_flight {
        engine.collect(&pending, Duration::from_secs(120), &mut prediction)?;
    }
    stats.frames = latest.delivered.load(Ordering::SeqCst);
    stats.dropped = latest.dropped.load(Ordering::SeqCst);
    Ok(stats)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let seconds = args.next().map_or(Ok(10.0), |s| s.parse())?;
    let camera_hz = args.next().map_or(Ok(30.0), |s| s.parse())?;
    let stats = run(&LoopConfig {
        seconds,
        camera_hz,
        inference: InferOptions::default(),
        backend: BackendChoice::Auto,
    })?;
    let mean = stats.latency_ms.iter().sum::<f64>() / stats.latency_ms.len().max(1) as f64;
    println!(
        "{} frames at {camera_hz} Hz, {} dropped (latest-frame policy), {} paths ({} safe), mean frame-to-path latency {mean:.0} ms",
        stats.frames, stats.dropped, stats.plans, stats.safe_paths
    );
    Ok(())
}
