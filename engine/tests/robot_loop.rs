//! The robot-loop example, run as CI runs it: frames arrive faster than the engine plans,
//! the planner always takes the newest frame (never a queued one), paths keep coming out,
//! and the control loop never blocks on the engine.

#[path = "../examples/robot_loop.rs"]
#[allow(dead_code)]
mod robot_loop;

use embodied_diffusion::{BackendChoice, InferOptions};

#[test]
fn the_robot_loop_plans_on_the_latest_frame_and_publishes_paths() {
    let stats = robot_loop::run(&robot_loop::LoopConfig {
        seconds: 4.0,
        camera_hz: 60.0,
        inference: InferOptions {
            candidates: 2,
            steps: 4,
            ..Default::default()
        },
        backend: BackendChoice::Cpu,
    })
    .unwrap_or_else(|e| panic!("{e}"));
    eprintln!("{stats:?}");
    assert!(stats.plans >= 3, "only {} paths in 4 s", stats.plans);
    assert!(
        stats.dropped > 0,
        "the camera outpaces inference here, so frames must have been replaced"
    );
    // Submitted frames are the newest (at most one more may arrive between the two reads).
    assert!(
        stats.staleness.iter().all(|&s| s <= 1),
        "a stale frame was submitted: {:?}",
        stats.staleness
    );
    assert!(stats.candidates.iter().all(|&k| k == 2));
    assert!(stats.safe_paths >= 1, "no plan had a safe candidate");
}
