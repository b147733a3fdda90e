//! One planning step of the method explained: the goal it used and each candidate's score,
//! safety and safe prefix, at a scenario's start (or after moving the robot).
//! `cargo run --release -p embodied-diffusion-eval --example plan_step -- gate 0 ugv [x y yaw]`

use embodied_diffusion::geometry::{camera_to_base_from_state, DepthImage};
use embodied_diffusion::navigator::{GoalUse, Navigator, NavigatorOptions, Pose, View};
use embodied_diffusion::{BackendChoice, Engine, EngineOptions, Frame};
use embodied_diffusion_eval::policy::plan_options;
use embodied_diffusion_eval::world::Scenario;
use embodied_diffusion_scenes::render::{intrinsics_for, render};
use embodied_diffusion_scenes::SceneKind;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let kind = SceneKind::parse(a.first().map_or("gate", |s| s)).ok_or("unknown scene kind")?;
    let seed: u64 = a.get(1).map_or(Ok(0), |s| s.parse())?;
    let e = a.get(2).map_or("ugv", |s| s);
    let mut s = Scenario::new("x", kind, seed, e)?;
    if a.len() >= 6 {
        s.start.position.x = a[3].parse()?;
        s.start.position.y = a[4].parse()?;
        s.start.yaw = a[5].parse()?;
    }
    let k = intrinsics_for(112, 112, 70.0);
    let pose = s.start.camera_state(s.embodiment.pitch.0);
    let r = render(&s.scene, &pose, &k);
    let mut engine = Engine::load(
        std::path::Path::new("weights/default.safetensors"),
        &EngineOptions {
            backend: BackendChoice::Cpu,
            ..Default::default()
        },
    )?;
    let depth = DepthImage::from_metres(r.width, r.height, r.depth.clone())?;
    // The navigator's goal rule. PLAN_STEP_GOAL=exact_where_visible: a visible goal is the
    // goal, an occluded one a hint; else (the method's default) always a hint.
    let mut options = NavigatorOptions::for_body(
        s.embodiment.name,
        s.embodiment.mobility,
        s.embodiment.body_height,
        s.embodiment.radius,
    );
    if std::env::var("PLAN_STEP_GOAL").as_deref() == Ok("exact_where_visible") {
        options.goal_use = GoalUse::ExactWhereVisible;
    }
    let mut navigator = Navigator::new(options)?;
    navigator.set_goal(s.goal)?;
    let view = View {
        depth: &depth,
        intrinsics: k,
        pose: Pose::from_camera_state(pose)?,
    };
    let o = navigator.infer_options(&view, 64)?;
    let p = engine.infer(
        &Frame::rgb8(r.width, r.height, &r.rgb),
        &navigator.robot_state(&view),
        &o,
    )?;
    let hint = o.goal_hint.is_some();
    let cell = o.goal.or(o.goal_hint).unwrap_or_default();
    println!(
        "start {:?} goal {:?}; cell {cell:?} (as a hint: {hint}) -> goal cell {:?} (caller's: {})",
        s.start, s.goal, p.goal, p.goal_from_caller
    );
    if let Ok(dir) = std::env::var("PLAN_STEP_OUT") {
        let t: Vec<u8> = p.traversability.iter().map(|v| (v * 255.0) as u8).collect();
        image::GrayImage::from_raw(64, 64, t)
            .unwrap()
            .save(format!("{dir}/t.png"))?;
        image::RgbImage::from_raw(r.width as u32, r.height as u32, r.rgb.clone())
            .unwrap()
            .save(format!("{dir}/frame.png"))?;
        let tables = embodied_diffusion_scenes::teacher::TeacherTables::builtin();
        let teacher = embodied_diffusion_scenes::teacher::teacher_map(
            &r,
            &s.scene,
            &s.embodiment,
            pose[2],
            tables.get(s.embodiment.name)?,
            64,
        );
        let t: Vec<u8> = teacher.iter().map(|v| (v * 255.0) as u8).collect();
        image::GrayImage::from_raw(64, 64, t)
            .unwrap()
            .save(format!("{dir}/teacher.png"))?;
    }
    let plan = p.plan(
        &depth,
        &k,
        &camera_to_base_from_state(&pose)?,
        &plan_options(&s),
    )?;
    println!(
        "goal_base {} obstacle points {} selected {:?} best {:?}",
        plan.goal_base, plan.obstacle_points, plan.selected, plan.best_scored
    );
    for (i, c) in plan.candidates.iter().enumerate() {
        match c.score {
            Some(sc) => println!(
                "  {i}: score {:.3} progress {:.2} safe {} safe_length {:.2} min clearance {:.2} end {}",
                sc.score,
                sc.progress,
                sc.safe,
                sc.safe_length,
                sc.min_clearance,
                c.waypoints_base.last().unwrap()
            ),
            None => println!("  {i}: {:?}", c.status),
        }
    }
    Ok(())
}
