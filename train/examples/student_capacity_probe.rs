//! Is the student's capacity what limits the traversability map? Distils the teacher into
//! freshly initialised students of several widths on the frozen backbone of a weights file
//! (tokens computed once), L1 only, and reports held-out IoU(T > 0.5) per embodiment.
//! `cargo run --release -p embodied-diffusion-train --example student_capacity_probe -- WEIGHTS TRAIN HELD_OUT STEPS`
use candle_core::{DType, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use embodied_diffusion::model::student::StudentConfig;
use embodied_diffusion_scenes::embodiment::EMBODIMENTS;
use embodied_diffusion_train::student::Student;
use embodied_diffusion_train::trainer::TrainData;
use embodied_diffusion_train::vit::Vit;
use embodied_diffusion_train::Model;
use rand::{Rng, SeedableRng};

fn features(model: &Model, data: &TrainData) -> (Vec<Tensor>, Vec<Tensor>) {
    let (h, w) = model.config.input_size;
    let (gh, gw) = model.config.grid();
    let mut f = vec![];
    let mut s = vec![];
    for i in 0..data.len() {
        let st = &model.config.embodiments[EMBODIMENTS[data.embodiment[i] as usize]];
        let px = Tensor::from_vec(data.pixels[i].clone(), (1, 3, h, w), &model.device).unwrap();
        f.push(Vit::patch_map(&model.vit.forward(&px).unwrap(), gh, gw).unwrap().detach());
        s.push(Tensor::from_vec((0..6).map(|c| (data.states[i][c] - st.state_mean[c]) / st.state_std[c]).collect::<Vec<f32>>(), (1, 6), &model.device).unwrap());
    }
    (f, s)
}

fn main() {
    std::env::set_var("RAYON_NUM_THREADS", "2");
    let a: Vec<String> = std::env::args().collect();
    let bytes = std::fs::read(&a[1]).unwrap();
    let config = embodied_diffusion::model::network::Network::from_bytes(&bytes, "weights").unwrap().config.clone();
    let model = Model::new(config, 0).unwrap();
    model.load_tensors(&bytes, "").unwrap();
    let train = TrainData::load(std::path::Path::new(&a[2]), model.config.input_size).unwrap();
    let held = TrainData::load(std::path::Path::new(&a[3]), model.config.input_size).unwrap();
    let steps: usize = a[4].parse().unwrap();
    let (tf, ts) = features(&model, &train);
    let (hf, hs) = features(&model, &held);
    let map = train.map_size;
    let tiny = StudentConfig::tiny();
    let variants = [
        ("tiny", tiny.clone()),
        ("adapter 2 blocks, C 64", StudentConfig { channels: 64, state_dim: 64, adapter_blocks: 2, ..tiny.clone() }),
        ("decoder 64/32/16", StudentConfig { decoder_channels: vec![64, 32, 16], ..tiny.clone() }),
    ];
    for (name, sc) in variants {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &model.device);
        let student = Student::new(&sc, model.config.backbone.hidden_size, model.config.grid(), vb).unwrap();
        let mut opt = AdamW::new(varmap.all_vars(), ParamsAdamW { lr: 2e-3, weight_decay: 1e-4, ..Default::default() }).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let t0 = std::time::Instant::now();
        for step in 0..steps {
            let idx: Vec<usize> = (0..8).map(|_| rng.random_range(0..train.len())).collect();
            let f = Tensor::cat(&idx.iter().map(|&i| &tf[i]).collect::<Vec<_>>(), 0).unwrap();
            let s = Tensor::cat(&idx.iter().map(|&i| &ts[i]).collect::<Vec<_>>(), 0).unwrap();
            let teacher = Tensor::from_vec(idx.iter().flat_map(|&i| train.teacher[i].iter().copied()).collect::<Vec<f32>>(), (8, 1, map, map), &model.device).unwrap();
            let lr = 2e-3 * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * step as f64 / steps as f64).cos()));
            opt.set_learning_rate(lr);
            let t = student.forward(&f, &s).unwrap().traversability;
            let loss = (t - &teacher).unwrap().abs().unwrap().mean_all().unwrap();
            opt.backward_step(&loss).unwrap();
        }
        let secs = t0.elapsed().as_secs_f64();
        let mut acc = [[0u64; 2]; 2];
        for i in 0..held.len() {
            let t = student.forward(&hf[i], &hs[i]).unwrap().traversability.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let e = held.embodiment[i] as usize;
            for (p, q) in t.iter().zip(&held.teacher[i]) {
                acc[e][0] += (*p > 0.5 && *q > 0.5) as u64;
                acc[e][1] += (*p > 0.5 || *q > 0.5) as u64;
            }
        }
        let iou: Vec<String> = (0..2).map(|e| format!("{} {:.3}", EMBODIMENTS[e], acc[e][0] as f64 / acc[e][1].max(1) as f64)).collect();
        println!("{name}: {steps} steps in {secs:.0} s, held-out IoU {}", iou.join(", "));
    }
}
