//! How much of the floor hazards a learned map marks: ugv frames of `hazard_floor` seeds
//! 0-9 at x = 0, 0.6 and 1.2 m, the share of map cells over hazard pixels (the centre
//! pixel's class) that the map puts below 0.5, beside the same share of floor cells.
//! `cargo run --release -p embodied-diffusion-eval --example hazard_recall -- WEIGHTS`
use embodied_diffusion::geometry::map_to_pixel;
use embodied_diffusion::geometry::DepthImage;
use embodied_diffusion::navigator::{Navigator, NavigatorOptions, Pose, View};
use embodied_diffusion::{BackendChoice, Engine, EngineOptions, Frame};
use embodied_diffusion_eval::world::Scenario;
use embodied_diffusion_scenes::render::{intrinsics_for, render};
use embodied_diffusion_scenes::{Class, SceneKind};
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let weights = std::env::args()
        .nth(1)
        .ok_or("usage: hazard_recall WEIGHTS.safetensors")?;
    let mut engine = Engine::load(
        std::path::Path::new(&weights),
        &EngineOptions {
            backend: BackendChoice::Cpu,
            ..Default::default()
        },
    )?;
    let k = intrinsics_for(112, 112, 70.0);
    let (mut hz, mut hz_low, mut fl, mut fl_low) = (0usize, 0usize, 0usize, 0usize);
    for seed in 0..10u64 {
        for x in [0.0f32, 0.6, 1.2] {
            let mut s = Scenario::new("x", SceneKind::HazardFloor, seed, "ugv")?;
            s.start.position.x = x;
            let pose = s.start.camera_state(s.embodiment.pitch.0);
            let r = render(&s.scene, &pose, &k);
            let depth = DepthImage::from_metres(r.width, r.height, r.depth.clone())?;
            let mut nav = Navigator::new(NavigatorOptions::for_embodiment("ugv"))?;
            nav.set_goal(s.goal)?;
            let view = View {
                depth: &depth,
                intrinsics: k,
                pose: Pose::from_camera_state(pose)?,
            };
            let o = nav.infer_options(&view, 64)?;
            let p = engine.infer(&Frame::rgb8(112, 112, &r.rgb), &nav.robot_state(&view), &o)?;
            for c in 0..64 * 64 {
                let px = map_to_pixel(
                    glam::Vec2::new((c % 64) as f32, (c / 64) as f32),
                    64,
                    112,
                    112,
                )
                .round();
                let i = px.y as usize * 112 + px.x as usize;
                let low = p.traversability[c] < 0.5;
                match Class::from_id(r.class[i]) {
                    Class::Hazard => {
                        hz += 1;
                        hz_low += low as usize;
                    }
                    Class::Floor => {
                        fl += 1;
                        fl_low += low as usize;
                    }
                    _ => {}
                }
            }
        }
    }
    println!("{weights}: hazard cells marked {:.3} ({hz_low}/{hz}), floor cells marked {:.3} ({fl_low}/{fl})", hz_low as f64 / hz as f64, fl_low as f64 / fl as f64);
    Ok(())
}
