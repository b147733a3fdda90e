//! How well the shipped engine's traversability map matches the teacher's on a dataset,
//! per embodiment and per distance band: IoU of T > 0.5 against teacher > 0.5, pooled over
//! the samples, each map cell in the band of the depth at its centre pixel (0-1, 1-2, 2-3,
//! 3-5, over 5 m; cells without depth count in "all" only). The engine runs as users run
//! it (native CPU backend, K = 1, 1 step: the map does not depend on the sampler).
//! `cargo run --release -p embodied-diffusion-eval --example map_iou -- WEIGHTS DATASET...`
//! (e.g. `dataset --embodiment both --count 256 --seed 9000` and the same with
//! `--appearance unseen`: the same frames in a look no training scene has).
use std::collections::BTreeMap;

use embodied_diffusion::geometry::map_to_pixel;
use embodied_diffusion::{BackendChoice, Engine, EngineOptions, Frame, InferOptions, RobotState};
use embodied_diffusion_scenes::Dataset;

/// Upper edges of the distance bands, metres (the last band is open).
const BANDS: [f32; 4] = [1.0, 2.0, 3.0, 5.0];
const BAND_NAMES: [&str; 5] = ["0-1 m", "1-2 m", "2-3 m", "3-5 m", "> 5 m"];

/// Intersection and union cell counts: all cells, then one per band.
#[derive(Default, Clone, Copy)]
struct Counts {
    inter: u64,
    union: u64,
}

impl Counts {
    fn add(&mut self, pred: bool, teacher: bool) {
        self.inter += (pred && teacher) as u64;
        self.union += (pred || teacher) as u64;
    }

    fn iou(&self) -> String {
        if self.union == 0 {
            "-".into()
        } else {
            format!("{:.3}", self.inter as f64 / self.union as f64)
        }
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (weights, datasets) = args
        .split_first()
        .ok_or("usage: map_iou WEIGHTS.safetensors DATASET...")?;
    if datasets.is_empty() {
        return Err(
            "usage: map_iou WEIGHTS.safetensors DATASET... (at least one dataset folder)".into(),
        );
    }
    let mut engine = Engine::load(
        std::path::Path::new(weights),
        &EngineOptions {
            backend: BackendChoice::Cpu,
            ..Default::default()
        },
    )?;
    let options = InferOptions {
        candidates: 1,
        steps: 1,
        ..Default::default()
    };
    println!("{weights}");
    println!(
        "| dataset | embodiment | samples | all | {} |",
        BAND_NAMES.join(" | ")
    );
    println!(
        "| --- | --- | --- | --- |{}",
        " --- |".repeat(BAND_NAMES.len())
    );
    for dir in datasets {
        let mut data = Dataset::open(dir)?;
        let m = data.manifest.clone();
        let map = m.map_size;
        // (samples, all cells, per band) per embodiment.
        let mut acc: BTreeMap<String, (usize, Counts, [Counts; 5])> = BTreeMap::new();
        for i in 0..data.len() {
            let s = data.get(i)?;
            let embodiment = m
                .embodiments
                .get(s.embodiment as usize)
                .ok_or_else(|| format!("{dir}: sample {i} has embodiment {}", s.embodiment))?;
            let p = engine.infer(
                &Frame::rgb8(m.width, m.height, &s.rgb),
                &RobotState {
                    pose: s.state,
                    embodiment,
                },
                &options,
            )?;
            let e = acc.entry(embodiment.clone()).or_default();
            e.0 += 1;
            for c in 0..map * map {
                let px = map_to_pixel(
                    glam::Vec2::new((c % map) as f32, (c / map) as f32),
                    map,
                    m.width,
                    m.height,
                )
                .round();
                let depth_m = s.depth_mm[px.y as usize * m.width + px.x as usize] as f32 / 1000.0;
                let (pred, teacher) = (p.traversability[c] > 0.5, s.teacher[c] > 0.5);
                e.1.add(pred, teacher);
                if depth_m > 0.0 {
                    let band = BANDS
                        .iter()
                        .position(|&b| depth_m < b)
                        .unwrap_or(BANDS.len());
                    e.2[band].add(pred, teacher);
                }
            }
        }
        let look = &m.appearance;
        for (embodiment, (n, all, bands)) in acc {
            let cells: Vec<String> = bands.iter().map(Counts::iou).collect();
            println!(
                "| {dir} ({look}) | {embodiment} | {n} | {} | {} |",
                all.iou(),
                cells.join(" | ")
            );
        }
    }
    Ok(())
}
