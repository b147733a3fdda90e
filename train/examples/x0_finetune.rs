//! Experiment for the heatmap failure of run 2 (weights/README.md): fine-tunes a trained
//! model's denoiser with x0 prediction (`prediction_type: sample`, which the engine's
//! sampler implements) instead of eps, then samples held-out heatmaps with the engine's
//! scheduler step. `cargo run --release -p embodied-diffusion-train --example x0_finetune
//! -- WEIGHTS TRAIN_DATA HELD_OUT STEPS OUT.safetensors`
//!
//! Measured (2026-12-12) from `weights/tiny-run2.safetensors`, 250 steps x 8 (frozen
//! backbone, single thread, 10 min), 6 held-out frames x 4 candidates per embodiment: heat
//! on teacher-traversable cells ugv 0.937 / uav 0.847 (eps model: 0.52 / 0.29), uav
//! candidates through the gate opening 8 of 12, ugv 0 of 12; path ends within 4 cells of the
//! goal ugv 0.29 / uav 0.21.
use candle_core::Tensor;
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use embodied_diffusion::sampler::{cosine_alphas_cumprod, Prediction};
use embodied_diffusion_train::trainer::{make_batch, trainable, Mode, TrainData, TrainOptions};
use embodied_diffusion_train::Model;

fn main() {
    std::env::set_var("RAYON_NUM_THREADS", "1");
    let a: Vec<String> = std::env::args().collect();
    let bytes = std::fs::read(&a[1]).unwrap();
    let mut config = embodied_diffusion::model::network::Network::from_bytes(&bytes, "weights").unwrap().config.clone();
    config.scheduler.prediction = Prediction::Sample;
    let model = Model::new(config, 0).unwrap();
    model.load_tensors(&bytes, "").unwrap();
    let data = TrainData::load(std::path::Path::new(&a[2]), model.config.input_size).unwrap();
    let held = TrainData::load(std::path::Path::new(&a[3]), model.config.input_size).unwrap();
    let steps: usize = a[4].parse().unwrap();
    let o = TrainOptions { steps, batch: 8, seed: 5, mode: Mode::FrozenBackbone, ..Default::default() };
    let alphas = cosine_alphas_cumprod(1000);
    let vars: Vec<_> = trainable(&model, Mode::FrozenBackbone).into_iter().collect();
    let mut opt = AdamW::new(vars, ParamsAdamW { lr: 1e-3, weight_decay: 1e-4, ..Default::default() }).unwrap();
    let t0 = std::time::Instant::now();
    for step in 0..steps {
        let b = make_batch(&data, &model.config, &o, step, &alphas, &model.device).unwrap();
        let p = model.perceive(&b.pixels, &b.state).unwrap();
        let x_t = (b.x0.broadcast_mul(&b.sqrt_ab).unwrap() + b.eps.broadcast_mul(&b.sqrt_1mab).unwrap()).unwrap();
        let input = Tensor::cat(&[&x_t, &b.cond, &p.student.traversability.detach()], 1).unwrap();
        let x0_hat = model.unet.forward(&input, &b.timestep_features, &p.student.z_film).unwrap();
        let l_x0 = (x0_hat - &b.x0).unwrap().sqr().unwrap().mean_all().unwrap();
        let l_distil = (&p.student.traversability - &b.teacher).unwrap().abs().unwrap().mean_all().unwrap();
        let loss = (l_x0.clone() + l_distil).unwrap();
        opt.backward_step(&loss).unwrap();
        if step % 50 == 0 {
            eprintln!("step {step}: x0 mse {:.4} ({:.0} s)", l_x0.to_scalar::<f32>().unwrap(), t0.elapsed().as_secs_f64());
        }
    }
    std::fs::write(&a[5], model.to_weights_bytes().unwrap()).unwrap();
    let m = embodied_diffusion_train::evaluate::path_metrics(&model, &held, 6, 4, 20).unwrap();
    for (e, v) in m {
        println!("{e}: heat on traversable {:.3}, reaches goal {:.3}, gate {:?} of {}", v.mass_on_traversable, v.reaches_goal, v.through_gate_opening, v.gate_candidates);
    }
}
