//! How often the supervision goes through a gate's openings: ugv frames through the low
//! passage, uav frames through the elevated window, among gate frames that see the opening.
//! A path the data never shows, the student never draws.
//! `cargo run --release -p embodied-diffusion-scenes --example teacher_passages -- [COUNT]`
//! (`TABLES=FILE`: teacher tables other than the built-in ones.)

use embodied_diffusion_scenes::dataset::generate_sample;
use embodied_diffusion_scenes::render::{intrinsics_for, render};
use embodied_diffusion_scenes::scene::PortalClass;
use embodied_diffusion_scenes::{DatasetOptions, SceneKind};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let count: usize = a.first().map_or(Ok(400), |s| s.parse())?;
    println!("| embodiment | gate frames | seeing the opening | trace through it | teacher-traversable cells in it |");
    println!("| --- | --- | --- | --- | --- |");
    for (name, portal) in [
        ("ugv", PortalClass::Passage),
        ("uav", PortalClass::GateOpening),
    ] {
        let mut o = DatasetOptions::new(DatasetOptions::parse_embodiments(name)?, count, 1000);
        o.size = 112;
        o.kinds = vec![
            SceneKind::Gate,
            SceneKind::TwoGates,
            SceneKind::GateObstacle,
        ];
        if let Ok(path) = std::env::var("TABLES") {
            o.tables = embodied_diffusion_scenes::teacher::TeacherTables::from_json(
                &std::fs::read_to_string(path)?,
            )?;
        }
        let (mut seeing, mut through, mut open_cells, mut cells) = (0, 0, 0usize, 0usize);
        let map = o.map_size;
        for i in 0..count {
            let s = generate_sample(i, &o)?;
            let scene = s
                .scene
                .as_ref()
                .ok_or("generated samples carry their scene")?;
            let r = render(
                scene,
                &s.state,
                &intrinsics_for(o.size, o.size, o.hfov_degrees),
            );
            let mut opening = vec![false; map * map];
            for v in 0..o.size {
                for u in 0..o.size {
                    if r.portals[v * o.size + u] & portal.bit() != 0 {
                        opening[(v * map / o.size) * map + u * map / o.size] = true;
                    }
                }
            }
            if opening.iter().filter(|&&c| c).count() < 4 {
                continue;
            }
            seeing += 1;
            cells += opening.iter().filter(|&&c| c).count();
            open_cells += (0..map * map)
                .filter(|&c| opening[c] && s.teacher[c] >= 0.5)
                .count();
            if s.trajectories[0]
                .iter()
                .zip(&opening)
                .filter(|(&t, &c)| t > 0 && c)
                .count()
                >= 2
            {
                through += 1;
            }
        }
        println!(
            "| {name} | {count} | {seeing} | {through} ({:.0}%) | {:.0}% |",
            100.0 * through as f64 / seeing.max(1) as f64,
            100.0 * open_cells as f64 / cells.max(1) as f64
        );
    }
    Ok(())
}
