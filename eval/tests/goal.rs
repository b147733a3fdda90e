//! Without a caller's goal the engine picks the most traversable *distant* region: on
//! corridor, room and gate frames rendered at the suites' starts, the goal lies well ahead
//! of the start (at least 20 of the map's 63 rows up), on traversable floor, not in a
//! bottom corner beside the robot. Checked on the teacher's true traversability with the
//! CPU mirror of `select_goal`, and on the shipped model's own map through the engine.

use embodied_diffusion::cpu::planning::{select_goal, smoothed};
use embodied_diffusion::ops::{GoalParams, GoalRequest};
use embodied_diffusion::{BackendChoice, Engine, EngineOptions, Frame, InferOptions, RobotState};
use embodied_diffusion_eval::world::Scenario;
use embodied_diffusion_scenes::render::{intrinsics_for, render};
use embodied_diffusion_scenes::teacher::{teacher_map, TeacherTables};
use embodied_diffusion_scenes::SceneKind;

const MAP: usize = 64;
/// At least this many rows between the goal and the start (bottom row).
const AHEAD: f32 = 20.0;

fn params() -> GoalParams {
    // The engine's own parameters.
    embodied_diffusion::pipeline::goal_params(MAP)
}

#[test]
fn the_chosen_goal_lies_well_ahead_of_the_start() {
    let tables = TeacherTables::builtin();
    let k = intrinsics_for(112, 112, 70.0);
    let mut engine = Engine::load(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/default.safetensors"),
        &EngineOptions {
            backend: BackendChoice::Cpu,
            ..Default::default()
        },
    )
    .unwrap();
    let mut failures = Vec::new();
    for kind in [
        SceneKind::Corridor,
        SceneKind::Room,
        SceneKind::Gate,
        SceneKind::TwoGates,
        SceneKind::GateObstacle,
    ] {
        for seed in 0..10 {
            let s = Scenario::new("x", kind, seed, "ugv").unwrap();
            let pose = s.start.camera_state(s.embodiment.pitch.0);
            let r = render(&s.scene, &pose, &k);
            let t = teacher_map(
                &r,
                &s.scene,
                &s.embodiment,
                pose[2],
                tables.get("ugv").unwrap(),
                MAP,
            );
            let p = params();
            let mut goal = [0.0f32; 4];
            let request = GoalRequest::new([31.5, 63.0], 2.0).to_floats();
            select_goal(&p, &t, &request, &mut goal);
            let floor = smoothed(&p, &t, goal[0] as i32, goal[1] as i32);
            if 63.0 - goal[1] < AHEAD || floor < 0.5 {
                failures.push(format!(
                    "{kind:?} seed {seed}, teacher map: goal ({}, {}), smoothed T {floor:.2}",
                    goal[0], goal[1]
                ));
            }
            let prediction = engine
                .infer(
                    &Frame::rgb8(r.width, r.height, &r.rgb),
                    &RobotState {
                        pose,
                        embodiment: "ugv",
                    },
                    &InferOptions {
                        candidates: 1,
                        steps: 1,
                        ..Default::default()
                    },
                )
                .unwrap();
            assert!(!prediction.goal_from_caller);
            if 63.0 - prediction.goal[1] < AHEAD {
                failures.push(format!(
                    "{kind:?} seed {seed}, shipped model's map: goal {:?}",
                    prediction.goal
                ));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "goals too close to the start: {failures:#?}"
    );
}
