//! A thin post the camera sees only at the edge of its view: at the start it stands just
//! outside the 70 degree view, beside the way to a goal off to the left, and a path that
//! treats what the camera has not seen as free passes it within the body's radius (the
//! ugv grazed it at 2.3 s). With seen space on, the loop cuts such a path, turns to look
//! and goes round; the drone likewise.

use std::path::Path;

use embodied_diffusion::{BackendChoice, Engine, EngineOptions};
use embodied_diffusion_eval::policy::PolicySpec;
use embodied_diffusion_eval::suite::Settings;
use embodied_diffusion_eval::world::Scenario;
use embodied_diffusion_eval::{run_episode, Outcome};
use embodied_diffusion_scenes::scene::{Class, Obb, Solid};
use embodied_diffusion_scenes::{Scene, SceneKind};
use glam::Vec3;

/// An empty room (seed 1's walls) with a 4 cm post at `post`, start at the origin facing
/// +x, the goal at `goal`.
fn post_scenario(embodiment: &str, post: (f32, f32), goal: (f32, f32)) -> Scenario {
    let base = Scenario::new("post", SceneKind::Room, 1, embodiment).unwrap();
    let material = base.scene.solids[0].material;
    let mut scene = Scene {
        solids: vec![],
        ..base.scene.clone()
    };
    scene.solids.push(Solid {
        class: Class::Furniture,
        shape: Obb::new(
            Vec3::new(post.0, post.1, 1.0),
            Vec3::new(0.02, 0.02, 1.0),
            0.0,
        ),
        material,
    });
    let mut s = Scenario { scene, ..base };
    s.start.position.y = 0.0;
    s.start.yaw = 0.0;
    s.goal = Vec3::new(goal.0, goal.1, s.goal.z);
    s
}

#[test]
fn a_thin_post_at_the_edge_of_the_view_is_not_hit() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let mut engine = Engine::load(
        root.join("weights/default.safetensors"),
        &EngineOptions {
            backend: BackendChoice::Cpu,
            ..Default::default()
        },
    )
    .unwrap();
    let method = PolicySpec {
        name: "method".into(),
        group: "method".into(),
        kind: serde_json::from_str(r#"{"type":"diffusion"}"#).unwrap(),
    };
    let settings = Settings {
        seen_space: true,
        ..Settings::default()
    };
    for e in ["ugv", "uav"] {
        let s = post_scenario(e, (0.9, 0.7), (1.2, 2.5));
        // The post starts outside the view: 37.9 degrees off the axis, the view's edge 35.
        let bearing = (0.7f32).atan2(0.9).to_degrees();
        assert!(bearing - 1.5 > 35.0, "{bearing}");
        let r = run_episode(&s, &method, Some(&mut engine), &settings).unwrap();
        assert_eq!(
            r.outcome,
            Outcome::Success,
            "{e}: {:?} after {:.1} s, smallest clearance {:.3} m",
            r.outcome,
            r.time_s,
            r.min_clearance_m
        );
        assert!(
            r.min_clearance_m > s.embodiment.radius + 0.05,
            "{e}: {}",
            r.min_clearance_m
        );
    }
}
