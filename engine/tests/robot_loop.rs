//! The robot-loop example, run as CI runs it: frames arrive faster than the engine plans,
//! the planner always takes the newest frame (never a queued one), the navigator keeps
//! deciding, and the control loop never blocks on the engine and keeps the robot moving.

#[path = "../examples/robot_loop.rs"]
#[allow(dead_code)]
mod robot_loop;

use embodied_diffusion::navigator::Action;
use embodied_diffusion::BackendChoice;

#[test]
fn the_robot_loop_plans_on_the_latest_frame_and_publishes_paths() {
    let stats = robot_loop::run(&robot_loop::LoopConfig {
        seconds: 4.0,
        camera_hz: 60.0,
        candidates: 2,
        steps: 4,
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
    // Every step follows a path or scans for one (the goal 3 m ahead is not reached, the
    // navigator scans rather than stands): the robot is always told to move.
    assert!(
        stats
            .actions
            .iter()
            .all(|a| matches!(a, Action::Follow | Action::FinalApproach | Action::Scan)),
        "{:?}",
        stats.actions
    );
    assert!(
        stats.moving_commands > 0,
        "the robot was never told to move"
    );
}
