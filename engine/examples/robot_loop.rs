//! A minimal robot loop around the engine and its navigator. A camera thread delivers RGB-D
//! frames at camera rate; the planner keeps only the latest one (a frame that arrives while
//! an inference runs replaces the one waiting, nothing queues), submits it without blocking
//! with the navigator's options (the goal projected into the frame), and when the inference
//! completes hands it to the navigator, which lifts the candidates through the frame's
//! depth, applies its rules and memory and decides what to do. The control loop never waits
//! on the engine: at every tick it asks the navigator for a velocity command (the robot
//! here stands still: the frame is a recording).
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

use embodied_diffusion::glam::Vec3;
use embodied_diffusion::navigator::{Action, Navigator, NavigatorOptions, Pose, View};
use embodied_diffusion::{
    BackendChoice, DepthEncoding, DepthImage, DepthLayout, Engine, EngineOptions, Frame,
    Intrinsics, Pending, PixelFormat, Prediction,
};

/// What to run.
pub struct LoopConfig {
    pub seconds: f64,
    pub camera_hz: f64,
    /// Candidates and denoising steps per inference (the method's: 4 and 20).
    pub candidates: usize,
    pub steps: usize,
    pub backend: BackendChoice,
}

/// What happened.
#[derive(Debug, Default)]
pub struct LoopStats {
    /// Frames the camera delivered.
    pub frames: u64,
    /// Frames replaced in the slot before the planner took them (the latest-frame policy).
    pub dropped: u64,
    /// Navigator steps (inferences completed and planned).
    pub plans: u64,
    /// Of those, steps with a path to follow.
    pub paths: u64,
    /// What the navigator decided at each step.
    pub actions: Vec<Action>,
    /// Control ticks whose velocity command moves the robot (drive or turn).
    pub moving_commands: u64,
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

    // Odometry would give the pose; without a calibrated mount the base is the floor below
    // the camera. The goal: 3 m ahead, on the floor, in the odometry frame.
    let pose = Pose::from_camera_state(POSE)?;
    let navigator_options = NavigatorOptions {
        candidates: config.candidates,
        steps: config.steps,
        ..NavigatorOptions::for_embodiment("ugv")
    };
    let mut navigator = Navigator::new(navigator_options)?;
    let (start, yaw) = pose.planar();
    navigator
        .set_goal((start + 3.0 * embodied_diffusion::glam::Vec2::from_angle(yaw)).extend(0.0))?;
    let map = engine.network().config.student.map_size;
    let depth_layout = DepthLayout::packed(WIDTH, HEIGHT, DepthEncoding::MillimetresU16);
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
                    // The goal rule reads the frame's depth (is the goal in view?).
                    depth.fill_from_bytes(&depth_layout, &f.depth_mm)?;
                    let view = View {
                        depth: &depth,
                        intrinsics: INTRINSICS,
                        pose,
                    };
                    let options = navigator.infer_options(&view, map)?;
                    let frame = Frame::new(WIDTH, HEIGHT, PixelFormat::Bgra8, ROW_STRIDE, &f.bgra);
                    let pending = engine.submit(&frame, &navigator.robot_state(&view), &options)?;
                    in_flight = Some((pending, f));
                }
            }
            Some((pending, f)) => {
                if engine.try_collect(&pending, &mut prediction)? {
                    let view = View {
                        depth: &depth,
                        intrinsics: INTRINSICS,
                        pose,
                    };
                    let step = navigator.step_predicted(&view, &prediction)?;
                    stats.plans += 1;
                    stats.candidates.push(step.notes.len());
                    stats.actions.push(step.action);
                    stats.latency_ms.push(f.stamp.elapsed().as_secs_f64() * 1e3);
                    match &step.path_base {
                        Some(path) => {
                            stats.paths += 1;
                            let last = path.last().copied().unwrap_or(Vec3::ZERO);
                            println!(
                                "frame {}: {} along {} points to ({:.2}, {:.2}) m, {:.0} ms after capture",
                                f.seq,
                                step.action.name(),
                                path.len(),
                                last.x,
                                last.y,
                                stats.latency_ms.last().unwrap()
                            );
                        }
                        None => println!("frame {}: {}", f.seq, step.action.name()),
                    }
                } else {
                    in_flight = Some((pending, f));
                }
            }
        }
        // The control loop: odometry in, the navigator's velocity command out (to the motor
        // controller; the recorded robot does not move).
        let v = navigator.command(start, yaw, 0.002);
        if v.linear.length() > 1e-6 || v.angular.abs() > 1e-6 {
            stats.moving_commands += 1;
        }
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
        candidates: 4,
        steps: 20,
        backend: BackendChoice::Auto,
    })?;
    let mean = stats.latency_ms.iter().sum::<f64>() / stats.latency_ms.len().max(1) as f64;
    println!(
        "{} frames at {camera_hz} Hz, {} dropped (latest-frame policy), {} steps ({} with a path), mean frame-to-step latency {mean:.0} ms",
        stats.frames, stats.dropped, stats.plans, stats.paths
    );
    Ok(())
}
