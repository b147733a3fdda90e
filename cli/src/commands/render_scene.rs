//! `render`: one procedural scene to images and JSON.

use std::path::PathBuf;

use serde_json::json;

use crate::error::{CliError, Result};

#[derive(clap::Args)]
pub(crate) struct RenderArgs {
    /// Scene kind: room, corridor, gate, two_gates, gate_obstacle, narrow_gap, overhang.
    #[arg(long, default_value = "gate")]
    kind: String,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value = "ugv")]
    embodiment: String,
    #[arg(long, default_value_t = 224)]
    size: usize,
    #[arg(long)]
    out: PathBuf,
}

pub(crate) fn run(a: &RenderArgs) -> Result<()> {
    use embodied_diffusion_scenes::render::{intrinsics_for, render};
    use embodied_diffusion_scenes::teacher::{teacher_map, TeacherTables};
    use embodied_diffusion_scenes::{generate, Embodiment, SceneKind};
    use rand::SeedableRng;
    let kind = SceneKind::parse(&a.kind).ok_or_else(|| {
        CliError::Input(format!(
            "unknown scene kind `{}`; known: {}",
            a.kind,
            SceneKind::ALL.map(|k| k.name()).join(", ")
        ))
    })?;
    let e = Embodiment::named(&a.embodiment)?;
    if !(8..=4096).contains(&a.size) {
        return Err(CliError::Input(format!("--size {} must be 8-4096", a.size)));
    }
    let scene = generate(kind, a.seed);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(a.seed);
    let state = e.sample_pose(&scene, &mut rng);
    let k = intrinsics_for(a.size, a.size, 70.0);
    let r = render(&scene, &state, &k);
    let tables = TeacherTables::builtin();
    let t = teacher_map(&r, &scene, &e, state[2], tables.get(e.name)?, 64);
    std::fs::create_dir_all(&a.out).map_err(|e| CliError::file(a.out.display(), e))?;
    let n = a.size as u32;
    image::RgbImage::from_raw(n, n, r.rgb)
        .expect("size matches")
        .save(a.out.join("frame.png"))
        .map_err(|e| CliError::file("frame.png", e))?;
    let mm = embodied_diffusion_scenes::render::depth_millimetres(&r.depth);
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(n, n, mm)
        .expect("size matches")
        .save(a.out.join("depth.png"))
        .map_err(|e| CliError::file("depth.png", e))?;
    image::GrayImage::from_fn(64, 64, |x, y| {
        image::Luma([(t[(y * 64 + x) as usize] * 255.0).round() as u8])
    })
    .save(a.out.join("teacher.png"))
    .map_err(|e| CliError::file("teacher.png", e))?;
    std::fs::write(
        a.out.join("scene.json"),
        serde_json::to_string_pretty(
            &json!({ "scene": scene, "state": state, "embodiment": e.name }),
        )
        .expect("serialises"),
    )
    .map_err(|e| CliError::file("scene.json", e))?;
    println!("state {}", state.map(|v| format!("{v:.4}")).join(","));
    println!("intrinsics {:.4},{:.4},{:.4},{:.4}", k.fx, k.fy, k.cx, k.cy);
    Ok(())
}
