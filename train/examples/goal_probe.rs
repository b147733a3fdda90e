//! Where sampled paths end relative to the goal: for held-out frames, per candidate, the
//! last engine waypoint's distance to the goal, the nearest hot cell (heat > 0.5) to the
//! goal, and how far along start -> goal the hot trail reaches.
//! `cargo run --release -p embodied-diffusion-train --example goal_probe -- WEIGHTS HELD_OUT FRAMES`
use embodied_diffusion::geometry::{heatmap_waypoints, WaypointOptions, Waypoints};
use embodied_diffusion_scenes::embodiment::EMBODIMENTS;
use embodied_diffusion_train::evaluate::sample_heatmaps;
use embodied_diffusion_train::trainer::TrainData;
use embodied_diffusion_train::Model;
use glam::Vec2;

fn main() {
    std::env::set_var("RAYON_NUM_THREADS", "1");
    let a: Vec<String> = std::env::args().collect();
    let bytes = std::fs::read(&a[1]).unwrap();
    let config = embodied_diffusion::model::network::Network::from_bytes(&bytes, "weights")
        .unwrap()
        .config
        .clone();
    let model = Model::new(config, 0).unwrap();
    model.load_tensors(&bytes, "").unwrap();
    let data = TrainData::load(std::path::Path::new(&a[2]), model.config.input_size).unwrap();
    let frames: usize = a[3].parse().unwrap();
    let map = data.map_size;
    for i in 0..frames.min(data.len()) {
        let name = EMBODIMENTS[data.embodiment[i] as usize];
        let s = &model.config.embodiments[name];
        let state: [f32; 6] =
            std::array::from_fn(|c| (data.states[i][c] - s.state_mean[c]) / s.state_std[c]);
        let (start, goal) = (data.starts[i][0], data.goals[i][0]);
        let heats = sample_heatmaps(
            &model,
            &data.pixels[i],
            &state,
            start,
            goal,
            4,
            20,
            i as u64,
        )
        .unwrap();
        let (sv, gv) = (Vec2::from(start), Vec2::from(goal));
        let axis = gv - sv;
        for (k, h) in heats.iter().enumerate() {
            let last = match heatmap_waypoints(h, map, sv, gv, &WaypointOptions::default()).unwrap()
            {
                Waypoints::Path(p) => format!("{:.1}", p.last().unwrap().distance(gv)),
                Waypoints::NoPath(why) => format!("none ({why:?})"),
            };
            let hot: Vec<Vec2> = (0..map * map)
                .filter(|&c| h[c] > 0.5)
                .map(|c| Vec2::new((c % map) as f32, (c / map) as f32))
                .collect();
            let nearest = hot
                .iter()
                .map(|c| c.distance(gv))
                .fold(f32::INFINITY, f32::min);
            let reach = hot
                .iter()
                .map(|c| (*c - sv).dot(axis) / axis.length_squared())
                .fold(f32::NEG_INFINITY, f32::max);
            if std::env::var("ASCII").is_ok() && k == 0 {
                for y in (0..map).step_by(2) {
                    let row: String = (0..map)
                        .map(|x| {
                            let c = Vec2::new(x as f32, y as f32);
                            if c.distance(sv) < 1.5 {
                                'S'
                            } else if c.distance(gv) < 1.5 {
                                'G'
                            } else {
                                b" .:-=+*#%@"[((h[y * map + x] * 9.99) as usize).min(9)] as char
                            }
                        })
                        .collect();
                    println!("{row}");
                }
            }
            println!("frame {i} {name} cand {k}: axis length {:.1}, last waypoint to goal {last}, nearest hot cell to goal {nearest:.1}, hot trail reaches s = {reach:.2}, hot cells {}", axis.length(), hot.len());
        }
    }
}
