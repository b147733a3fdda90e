//! Where the student's traversability map disagrees with the teacher: per embodiment and
//! scene kind, IoU(T > 0.5), false-positive and false-negative cells, and the share of
//! teacher cells near the threshold (0.3..0.7, area-resampled boundaries).
//! `cargo run --release -p embodied-diffusion-train --example iou_probe -- WEIGHTS HELD_OUT`
use std::collections::BTreeMap;

use candle_core::Tensor;
use embodied_diffusion_scenes::embodiment::EMBODIMENTS;
use embodied_diffusion_train::trainer::TrainData;
use embodied_diffusion_train::Model;

fn main() {
    std::env::set_var("RAYON_NUM_THREADS", "1");
    let a: Vec<String> = std::env::args().collect();
    let bytes = std::fs::read(&a[1]).expect("weights file");
    let config = embodied_diffusion::model::network::Network::from_bytes(&bytes, "weights")
        .expect("weights")
        .config
        .clone();
    let model = Model::new(config, 0).expect("model");
    model.load_tensors(&bytes, "").expect("tensors");
    let data = TrainData::load(std::path::Path::new(&a[2]), model.config.input_size)
        .expect("held-out data");
    let (h, w) = model.config.input_size;
    let map = data.map_size;
    // (embodiment, kind) -> (samples, inter, union, fp, fn, teacher positives, near threshold)
    let mut acc: BTreeMap<(String, String), [u64; 7]> = BTreeMap::new();
    for i in 0..data.len() {
        let name = EMBODIMENTS[data.embodiment[i] as usize];
        let Some(s) = model.config.embodiments.get(name) else {
            continue;
        };
        let st: Vec<f32> = (0..6)
            .map(|c| (data.states[i][c] - s.state_mean[c]) / s.state_std[c])
            .collect();
        let px = Tensor::from_vec(data.pixels[i].clone(), (1, 3, h, w), &model.device).unwrap();
        let st = Tensor::from_vec(st, (1, 6), &model.device).unwrap();
        let t = model
            .perceive(&px, &st)
            .unwrap()
            .student
            .traversability
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let kind = data.scenes[i]
            .as_ref()
            .map_or("real".to_string(), |s| format!("{:?}", s.kind));
        if let Ok(dir) = std::env::var("DUMP") {
            // Teacher | student, 64x64 each, for the first frames of each kind.
            let img = image::GrayImage::from_fn(2 * map as u32 + 2, map as u32, |x, y| {
                let (x, y) = (x as usize, y as usize);
                let v = if x < map {
                    data.teacher[i][y * map + x]
                } else if x < map + 2 {
                    0.5
                } else {
                    t[y * map + x - map - 2]
                };
                image::Luma([(v.clamp(0.0, 1.0) * 255.0) as u8])
            });
            img.save(format!("{dir}/{name}_{kind}_{i}.png")).unwrap();
        }
        let e = acc.entry((name.to_string(), kind)).or_default();
        e[0] += 1;
        for (p, q) in t.iter().zip(&data.teacher[i]) {
            let (pp, qq) = (*p > 0.5, *q > 0.5);
            e[1] += (pp && qq) as u64;
            e[2] += (pp || qq) as u64;
            e[3] += (pp && !qq) as u64;
            e[4] += (!pp && qq) as u64;
            e[5] += qq as u64;
            e[6] += (*q > 0.3 && *q < 0.7) as u64;
        }
    }
    let cells = (map * map) as f64;
    println!(
        "embodiment kind samples iou fp/cells fn/cells teacher_pos/cells near_threshold/cells"
    );
    for ((e, k), v) in &acc {
        let n = v[0] as f64 * cells;
        println!(
            "{e} {k} {} {:.3} {:.3} {:.3} {:.3} {:.3}",
            v[0],
            v[1] as f64 / v[2].max(1) as f64,
            v[3] as f64 / n,
            v[4] as f64 / n,
            v[5] as f64 / n,
            v[6] as f64 / n
        );
    }
}
