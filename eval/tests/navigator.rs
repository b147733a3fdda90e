//! The crate's navigator on rendered frames: the final approach takes a clear goal in view
//! and reach only, a scan turns toward the sweep's headings, arrival stops the robot, and a
//! new goal starts over. (The rules' own unit tests live beside them in the engine.)

use embodied_diffusion::geometry::{DepthImage, Intrinsics};
use embodied_diffusion::navigator::{Action, Navigator, NavigatorOptions, Pose, Proposal, View};
use embodied_diffusion_eval::world::Scenario;
use embodied_diffusion_scenes::render::{intrinsics_for, render};
use embodied_diffusion_scenes::scene::{Class, Obb, Solid};
use embodied_diffusion_scenes::{Scene, SceneKind};
use glam::{Vec2, Vec3};

fn options(s: &Scenario) -> NavigatorOptions {
    let e = &s.embodiment;
    NavigatorOptions::for_body(e.name, e.mobility, e.body_height, e.radius)
}

/// The depth, intrinsics and pose of the scenario's start in `scene`.
fn start_view(s: &Scenario, scene: &Scene) -> (DepthImage, Intrinsics, Pose) {
    let k = intrinsics_for(112, 112, 70.0);
    let state = s.start.camera_state(s.embodiment.pitch.0);
    let r = render(scene, &state, &k);
    let depth = DepthImage::from_metres(r.width, r.height, r.depth).unwrap();
    (depth, k, Pose::from_camera_state(state).unwrap())
}

/// One step on a proposal without a path, at the scenario's start: the final approach or a
/// scan.
fn step_at_start(
    s: &Scenario,
    scene: &Scene,
    goal: Vec3,
    o: NavigatorOptions,
) -> (Action, Option<Vec<Vec3>>) {
    let (step, _) = navigator_after_start(s, scene, goal, o);
    (step.action, step.path_world)
}

/// A navigator after that one step, and the step.
fn navigator_after_start(
    s: &Scenario,
    scene: &Scene,
    goal: Vec3,
    o: NavigatorOptions,
) -> (embodied_diffusion::navigator::Step, Navigator) {
    let (depth, k, pose) = start_view(s, scene);
    let view = View {
        depth: &depth,
        intrinsics: k,
        pose,
    };
    let mut n = Navigator::new(o).unwrap();
    n.set_goal(goal).unwrap();
    (n.step_proposed(&view, Proposal::default()).unwrap(), n)
}

/// An empty room with the goal 1.5 m ahead of the start: the final approach drives straight
/// there; not with a post too close beside the segment, a goal out of reach, or one behind.
#[test]
fn the_final_approach_takes_a_clear_visible_goal_in_reach_only() {
    for e in ["ugv", "uav"] {
        let base = Scenario::new("R", SceneKind::Room, 1, e).unwrap();
        let robot = base.start;
        let ahead = Vec3::new(robot.yaw.cos(), robot.yaw.sin(), 0.0);
        let empty = Scene {
            solids: vec![],
            ..base.scene.clone()
        };
        let goal = (robot.position + 1.5 * ahead).with_z(base.goal.z);
        let at = |scene: &Scene, goal: Vec3, reach: f32| {
            // The approach as planned, before the seen-space cut (at the start the body's
            // sides ahead are outside the view: eval/tests/unseen.rs tests the cut).
            let o = NavigatorOptions {
                final_approach_m: reach,
                seen_space: None,
                ..options(&base)
            };
            step_at_start(&base, scene, goal, o)
        };
        let (action, path) = at(&empty, goal, 2.0);
        assert_eq!(action, Action::FinalApproach, "{e}: a clear goal");
        let path = path.unwrap();
        assert!(path[0].distance(robot.position) < 1e-5, "{e}: {path:?}");
        assert!(
            path[1].truncate().distance(goal.truncate()) < 1e-5,
            "{e}: {path:?}"
        );
        assert_eq!(at(&empty, goal, 1.0).0, Action::Scan, "{e}: out of reach");
        let behind = (robot.position - 1.5 * ahead).with_z(base.goal.z);
        assert_eq!(at(&empty, behind, 2.0).0, Action::Scan, "{e}: not seen");
        // A 0.1 m post beside the segment (not hiding the goal), its centre `off` from the
        // segment's line.
        let beside = Vec3::new(-ahead.y, ahead.x, 0.0);
        let post_at = |off: f32| {
            let c = robot.position + 0.9 * ahead + off * beside;
            Scene {
                solids: vec![Solid {
                    class: Class::Box,
                    shape: Obb::from_bounds(
                        Vec3::new(c.x - 0.05, c.y - 0.05, 0.0),
                        Vec3::new(c.x + 0.05, c.y + 0.05, 2.0),
                    ),
                    material: 0,
                }],
                ..base.scene.clone()
            }
        };
        // Its surface 0.2 m from the line: the body would pass closer than radius + margin.
        assert_eq!(
            at(&post_at(0.25), goal, 2.0).0,
            Action::Scan,
            "{e}: a post beside"
        );
        // Its surface 0.3 m from the line: inside the default 0.1 m margin, outside 0.02 m.
        let near = post_at(0.35);
        assert_eq!(
            at(&near, goal, 2.0).0,
            Action::Scan,
            "{e}: inside the margin"
        );
        let mut small = options(&base);
        small.plan.score.safety_margin = 0.02;
        small.seen_space = None;
        assert_eq!(
            step_at_start(&base, &near, goal, small).0,
            Action::FinalApproach,
            "{e}: outside a 0.02 m margin"
        );
    }
}

/// Without a usable path the navigator scans: the command turns in place toward +45 degrees
/// off the goal's bearing, then -45; within the goal radius it stops; a new goal starts the
/// sweep over; no goal is an error that says what to do.
#[test]
fn the_scan_sweeps_around_the_goal_and_arrival_stops_the_robot() {
    let s = Scenario::new("R", SceneKind::Room, 1, "ugv").unwrap();
    let pose = Pose::from_camera_state([0.0, 0.0, 0.3, 0.0, 0.12, 0.0]).unwrap();
    let mut n = Navigator::new(options(&s)).unwrap();
    let e = n.step_unchecked(&pose, None).unwrap_err().to_string();
    assert!(e.contains("set_goal"), "{e}");
    n.set_goal(Vec3::new(4.0, 0.0, 0.0)).unwrap();
    let first = n.step_unchecked(&pose, None).unwrap();
    assert_eq!(first.action, Action::Scan);
    assert!((first.scan_heading.unwrap() - 45f32.to_radians()).abs() < 1e-5);
    let v = n.command(Vec2::ZERO, 0.0, 0.05);
    assert!(v.linear == Vec2::ZERO && v.angular > 0.0, "{v:?}");
    let second = n.step_unchecked(&pose, None).unwrap();
    assert!((second.scan_heading.unwrap() + 45f32.to_radians()).abs() < 1e-5);
    assert!(n.command(Vec2::ZERO, 0.0, 0.05).angular < 0.0);
    // A path to follow: forward motion along it.
    let path = vec![Vec3::new(0.0, 0.0, 0.3), Vec3::new(2.0, 0.0, 0.3)];
    assert_eq!(
        n.step_unchecked(&pose, Some(path)).unwrap().action,
        Action::Follow
    );
    assert!(n.command(Vec2::ZERO, 0.0, 0.05).linear.x > 0.0);
    assert_eq!(
        n.command(Vec2::new(3.7, 0.0), 0.0, 0.05),
        Default::default()
    );
    let near = Pose::from_camera_state([3.7, 0.0, 0.3, 0.0, 0.12, 0.0]).unwrap();
    assert_eq!(
        n.step_unchecked(&near, None).unwrap().action,
        Action::Arrived
    );
    // A new goal: the sweep starts over at +45 degrees.
    n.set_goal(Vec3::new(0.0, 4.0, 0.0)).unwrap();
    let again = n.step_unchecked(&pose, None).unwrap();
    assert!((again.scan_heading.unwrap() - 135f32.to_radians()).abs() < 1e-5);
    // Options are checked.
    let bad = NavigatorOptions {
        planning_period_s: 0.0,
        ..options(&s)
    };
    let e = Navigator::new(bad).unwrap_err().to_string();
    assert!(e.contains("planning_period_s"), "{e}");
}

/// `memory_range_m`: the obstacle memory keeps a frame's points near the camera only; far
/// ones (noisy under stereo depth) count for their own frame but are not remembered.
#[test]
fn the_memory_keeps_only_points_within_its_range() {
    let base = Scenario::new("G", SceneKind::Gate, 0, "ugv").unwrap();
    let goal = base.goal;
    let remembered = |range: Option<f32>| {
        let o = NavigatorOptions {
            memory_range_m: range,
            ..options(&base)
        };
        let (_, n) = navigator_after_start(&base, &base.scene, goal, o);
        let camera = base.start.position;
        n.memory()
            .near(camera, 100.0, &glam::Affine3A::IDENTITY)
            .iter()
            .map(|p| p.distance(camera))
            .fold(0.0f32, f32::max)
    };
    let all = remembered(None);
    let near = remembered(Some(3.0));
    assert!(all > 5.0, "the walls beyond the gate: {all}");
    // The barrier, about 2.5-3 m ahead, and nothing beyond.
    assert!(near <= 3.0 + 1e-4 && near > 2.0, "{near}");
}
