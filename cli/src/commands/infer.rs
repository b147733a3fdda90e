//! `infer`: one frame in; traversability, candidates and (with depth) a 3D path out.

use std::path::PathBuf;

use clap::ValueEnum;
use embodied_diffusion::geometry::{
    camera_to_base_from_state, Intrinsics, Mobility, Plan, PlanOptions, WaypointOptions, Waypoints,
};
use embodied_diffusion::SamplerKind;
use embodied_diffusion::{
    BackendChoice, Engine, EngineOptions, Frame, InferOptions, Preset, RobotState,
};
use embodied_diffusion_cli::args::{parse_intrinsics, parse_pair, parse_state};
use embodied_diffusion_cli::depth;
use serde_json::json;

use crate::error::{CliError, Result};
use crate::options::{announce, with_backend};
use crate::render;

#[derive(clap::Args)]
pub(crate) struct InferArgs {
    /// Weights file (safetensors, see docs/design.md). Required unless --init random.
    #[arg(long, required_unless_present = "init")]
    weights: Option<PathBuf>,
    /// `random`: run the pipeline on random (untrained) weights of --preset.
    #[arg(long, value_parser = ["random"], conflicts_with = "weights")]
    init: Option<String>,
    #[arg(long, value_parser = Preset::parse, default_value = "tiny")]
    preset: Preset,
    /// RGB frame (PNG or JPEG), any size.
    #[arg(long)]
    image: PathBuf,
    /// Camera pose x,y,z,roll,pitch,yaw (metres, radians).
    #[arg(long, value_parser = parse_state, allow_hyphen_values = true)]
    state: [f32; 6],
    #[arg(long, default_value = "ugv")]
    embodiment: String,
    #[arg(long, default_value_t = 4)]
    candidates: usize,
    /// DDIM steps (default: the count a distilled weights file was made for, else 20).
    #[arg(long)]
    steps: Option<usize>,
    /// `ddim` (deterministic), `ddim:<eta>` or `ddpm`.
    #[arg(long, value_parser = SamplerKind::parse, default_value = "ddim")]
    sampler: SamplerKind,
    #[arg(long, default_value_t = 0)]
    seed: u32,
    /// Goal cell x,y on the 64x64 map (default: chosen from the traversability map).
    #[arg(long, value_parser = parse_pair)]
    goal: Option<[f32; 2]>,
    #[arg(long, value_parser = BackendChoice::parse, default_value = "auto")]
    backend: BackendChoice,
    /// Depth of the same frame: 16-bit PNG in millimetres, or .safetensors with an f32 tensor
    /// `depth` [height, width] in metres. Lifts the candidates to 3D and selects one.
    #[arg(long, requires = "intrinsics")]
    depth: Option<PathBuf>,
    /// Pinhole intrinsics fx,fy,cx,cy of the frame (pixels).
    #[arg(long, value_parser = parse_intrinsics, requires = "depth")]
    intrinsics: Option<[f32; 4]>,
    /// What counts as an obstacle: ground robots ignore the floor. Default: aerial for `uav`.
    #[arg(long, value_enum)]
    mobility: Option<MobilityArg>,
    /// Output folder for traversability.png, trajectories.png and prediction.json.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum MobilityArg {
    Ground,
    Aerial,
}

/// A finite number for JSON (which has no infinity): `null` when there is none.
pub(crate) fn finite(v: f32) -> serde_json::Value {
    if v.is_finite() {
        json!(v)
    } else {
        serde_json::Value::Null
    }
}

pub(crate) fn plan_json(plan: &Plan) -> serde_json::Value {
    let v3 = |p: glam::Vec3| json!([p.x, p.y, p.z]);
    json!({
        "frame": "base: x forward, y left, z up, metres; origin on the floor below the camera",
        "selected": plan.selected,
        "best_scored": plan.best_scored,
        "robot": v3(plan.robot),
        "goal": v3(plan.goal_base),
        "goal_depth_valid": plan.goal_depth_valid,
        "obstacle_points": plan.obstacle_points,
        "candidates": plan.candidates.iter().map(|c| json!({
            "status": c.status.to_string(),
            "waypoints": c.waypoints_base.iter().map(|&p| v3(p)).collect::<Vec<_>>(),
            "score": c.score.map(|s| s.score),
            "progress": c.score.map(|s| s.progress),
            "repulsion": c.score.map(|s| s.repulsion),
            "min_clearance": c.score.map(|s| finite(s.min_clearance)),
            "mean_clearance": c.score.map(|s| finite(s.mean_clearance)),
            "safe_fraction": c.score.map(|s| s.safe_fraction),
            "safe": c.score.map(|s| s.safe),
            "safe_length": c.score.map(|s| finite(s.safe_length)),
        })).collect::<Vec<_>>(),
    })
}

pub(crate) fn run(a: &InferArgs, base: &EngineOptions) -> Result<()> {
    let options = with_backend(base, a.backend);
    let (mut engine, weights_label) = match &a.weights {
        Some(path) => (Engine::load(path, &options)?, path.display().to_string()),
        None => {
            let preset = a.preset;
            eprintln!("warning: RANDOM (untrained) {} weights: the outputs show the pipeline, not a trained model", preset.name());
            (
                Engine::random(preset, 0, &options)?,
                format!("random (untrained) {} preset, seed 0", preset.name()),
            )
        }
    };
    announce(&engine);
    let frame = embodied_diffusion_cli::frame::load(&a.image).map_err(CliError::Input)?;
    let (w, h) = frame.dimensions();
    let config = &engine.network().config;
    let steps = a.steps.unwrap_or(config.default_steps());
    if let Some(w) = config.steps_warning(steps) {
        eprintln!("warning: {w}");
    }
    let o = InferOptions {
        candidates: a.candidates,
        steps,
        sampler: a.sampler,
        seed: a.seed,
        goal: a.goal,
        ..Default::default()
    };
    let state = RobotState {
        pose: a.state,
        embodiment: &a.embodiment,
    };
    // Read the depth before the (slow) inference so that a bad file fails fast.
    let depth = match (&a.depth, a.intrinsics) {
        (Some(path), Some([fx, fy, cx, cy])) => {
            let d = depth::load(path).map_err(CliError::Input)?;
            if (d.width, d.height) != (w as usize, h as usize) {
                return Err(CliError::file(
                    path.display(),
                    format!("depth is {}x{} but the frame is {w}x{h}; register the depth to the colour frame first", d.width, d.height),
                ));
            }
            Some((
                d,
                Intrinsics {
                    fx,
                    fy,
                    cx,
                    cy,
                    width: w as usize,
                    height: h as usize,
                },
            ))
        }
        _ => None,
    };
    let p = engine.infer(
        &Frame::rgb8(w as usize, h as usize, frame.as_raw()),
        &state,
        &o,
    )?;
    let waypoints = p.waypoints(&WaypointOptions::default())?;
    let plan = match &depth {
        Some((d, k)) => {
            let mobility = match a.mobility {
                Some(MobilityArg::Ground) => Mobility::Ground,
                Some(MobilityArg::Aerial) => Mobility::Aerial,
                None => Mobility::of_embodiment(&a.embodiment),
            };
            let po = match mobility {
                Mobility::Ground => PlanOptions::ground(0.5),
                Mobility::Aerial => PlanOptions::aerial(),
            };
            let camera_to_base = camera_to_base_from_state(&a.state)?;
            Some(
                p.plan(d, k, &camera_to_base, &po)
                    .map_err(|e| CliError::file(a.depth.as_ref().unwrap().display(), e))?,
            )
        }
        None => None,
    };
    std::fs::create_dir_all(&a.out).map_err(|e| CliError::file(a.out.display(), e))?;
    let save = |img: image::RgbImage, name: &str| {
        img.save(a.out.join(name))
            .map_err(|e| CliError::file(name, e))
    };
    save(render::traversability(&p, 4), "traversability.png")?;
    save(
        render::trajectories(
            &frame,
            &p,
            &waypoints,
            plan.as_ref().and_then(|pl| pl.selected),
        ),
        "trajectories.png",
    )?;
    let rows = |v: &[f32]| v.chunks(p.map_size).map(|r| r.to_vec()).collect::<Vec<_>>();
    let stats = engine.last_stats().map(|s| json!({
        "dispatches": s.dispatches_per_run, "submissions_total": s.submissions, "bytes_read_back": s.bytes_read_back_per_run,
        "plan_memory_bytes": s.memory_bytes(), "gemm_tilings": s.gemm_tilings,
    }));
    let doc = json!({
        "weights": weights_label,
        "backend": p.backend,
        "image": a.image.display().to_string(),
        "embodiment": a.embodiment,
        "state": a.state,
        "options": { "candidates": o.candidates, "steps": o.steps, "sampler": format!("{:?}", o.sampler), "seed": o.seed },
        "map_size": p.map_size,
        "start": p.start,
        "goal": p.goal,
        "goal_from_caller": p.goal_from_caller,
        "timings_ms": { "plan_build": p.timings.plan_build_ms, "inference": p.timings.inference_ms },
        "gpu_plan": stats,
        "waypoints_map": waypoints.iter().map(|w| match w {
            Waypoints::Path(pts) => json!(pts.iter().map(|c| [c.x, c.y]).collect::<Vec<_>>()),
            Waypoints::NoPath(why) => json!(format!("no path: {why}")),
        }).collect::<Vec<_>>(),
        "path_plan": plan.as_ref().map(plan_json),
        "traversability": rows(&p.traversability),
        "heatmaps": p.heatmaps.iter().map(|h| rows(h)).collect::<Vec<_>>(),
    });
    let text =
        serde_json::to_string_pretty(&doc).map_err(|e| CliError::file("prediction.json", e))?;
    std::fs::write(a.out.join("prediction.json"), text)
        .map_err(|e| CliError::file("prediction.json", e))?;
    println!(
        "{}: goal ({}, {}){}, {} candidates x {} steps in {:.0} ms (+{:.0} ms plan build) -> {}",
        p.backend,
        p.goal[0],
        p.goal[1],
        if p.goal_from_caller { " (given)" } else { "" },
        o.candidates,
        o.steps,
        p.timings.inference_ms,
        p.timings.plan_build_ms,
        a.out.display()
    );
    if let Some(plan) = &plan {
        match plan.selected_candidate() {
            Some(c) => {
                let s = c.score.expect("a selected candidate is scored");
                println!(
                    "selected candidate {}: score {:.3}, progress {:.2}, min clearance {} m, safe {:.0}% ({} obstacle points)",
                    plan.selected.unwrap(), s.score, s.progress,
                    if s.min_clearance.is_finite() { format!("{:.2}", s.min_clearance) } else { "inf".into() },
                    100.0 * s.safe_fraction, plan.obstacle_points
                );
            }
            None => println!(
                "no candidate draws a usable path: {}",
                plan.candidates
                    .iter()
                    .map(|c| c.status.to_string())
                    .collect::<Vec<_>>()
                    .join("; ")
            ),
        }
    }
    Ok(())
}
