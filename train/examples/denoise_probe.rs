//! Diagnoses a trained denoiser: for held-out samples, noises the true trajectory to
//! several timesteps, predicts eps, and prints the eps MSE and the recovered x0 on the
//! path and on the background (x0 = -1 there). `cargo run --release -p
//! embodied-diffusion-train --example denoise_probe -- WEIGHTS DATASET`
use candle_core::Tensor;
use embodied_diffusion::model::unet::timestep_embedding;
use embodied_diffusion::sampler::cosine_alphas_cumprod;
use embodied_diffusion_scenes::embodiment::EMBODIMENTS;
use embodied_diffusion_train::trainer::{start_goal_map, TrainData};
use embodied_diffusion_train::Model;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let bytes = std::fs::read(&args[1]).unwrap();
    let net = embodied_diffusion::model::network::Network::from_bytes(&bytes, "weights").unwrap();
    let model = Model::new(net.config.clone(), 0).unwrap();
    model.load_tensors(&bytes, "").unwrap();
    let data = TrainData::load(std::path::Path::new(&args[2]), model.config.input_size).unwrap();
    let ab = cosine_alphas_cumprod(1000);
    let map = data.map_size;
    let d = &model.device;
    let c0 = model.config.unet.block_out_channels[0];
    for i in 0..4 {
        let e = EMBODIMENTS[data.embodiment[i] as usize];
        let s = &model.config.embodiments[e];
        let state: Vec<f32> = (0..6)
            .map(|c| (data.states[i][c] - s.state_mean[c]) / s.state_std[c])
            .collect();
        let (h, w) = model.config.input_size;
        let p = model
            .perceive(
                &Tensor::from_vec(data.pixels[i].clone(), (1, 3, h, w), d).unwrap(),
                &Tensor::from_vec(state, (1, 6), d).unwrap(),
            )
            .unwrap();
        let x0: Vec<f32> = data.traces[i][0]
            .iter()
            .map(|&v| 2.0 * v as f32 - 1.0)
            .collect();
        let cond = start_goal_map(data.starts[i][0], data.goals[i][0], map, 2.0);
        // The sampling trajectory: DDIM (eta 0) from pure noise with the engine's step, x0_hat per step.
        {
            use embodied_diffusion::sampler::{step_coefficients, SamplerKind, SchedulerConfig};
            let mut cfg = SchedulerConfig {
                kind: SamplerKind::Ddim { eta: 0.0 },
                ..model.config.scheduler.clone()
            };
            if std::env::var("LEADING").is_ok() {
                (cfg.spacing, cfg.steps_offset) =
                    (embodied_diffusion::sampler::TimestepSpacing::Leading, 1);
            }
            let (ts, coefficients) = step_coefficients(&cfg, 20).unwrap();
            let mut x: Vec<f32> = (0..map * map)
                .map(|k| embodied_diffusion::rng::normal(9, i as u32, k as u32))
                .collect();
            for (j, &t) in ts.iter().enumerate() {
                let t = t as usize;
                let input = Tensor::cat(
                    &[
                        Tensor::from_vec(x.clone(), (1, 1, map, map), d).unwrap(),
                        Tensor::from_vec(cond.clone(), (1, 1, map, map), d).unwrap(),
                        p.student.traversability.clone(),
                    ],
                    1,
                )
                .unwrap();
                let tf = Tensor::from_vec(
                    timestep_embedding(
                        &[t as f32],
                        c0,
                        model.config.unet.flip_sin_to_cos,
                        model.config.unet.freq_shift,
                    ),
                    (1, c0),
                    d,
                )
                .unwrap();
                let eps = model
                    .unet
                    .forward(&input, &tf, &p.student.z_film)
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap();
                let (a, b) = (ab[t].sqrt() as f32, (1.0 - ab[t]).sqrt() as f32);
                let x0h: Vec<f32> = x
                    .iter()
                    .zip(&eps)
                    .map(|(x, e)| ((x - b * e) / a).clamp(-1.0, 1.0))
                    .collect();
                // The engine's own scheduler step (CPU mirror of the GPU kernel).
                let params = embodied_diffusion::ops::SamplerParams {
                    n: x.len() as u32,
                    step: j as u32,
                    ..Default::default()
                };
                let mut next = vec![0.0f32; x.len()];
                embodied_diffusion::cpu::sampler::scheduler_step(
                    &params,
                    &x,
                    &eps,
                    embodied_diffusion::cpu::sampler::NoiseSource::None,
                    &coefficients,
                    &mut next,
                );
                x = next;
                let mean_bg: f32 = x0h
                    .iter()
                    .zip(&x0)
                    .filter(|(_, t)| **t < 0.0)
                    .map(|(v, _)| *v)
                    .sum::<f32>()
                    / x0.iter().filter(|t| **t < 0.0).count() as f32;
                let std_x: f32 = (x.iter().map(|v| v * v).sum::<f32>() / x.len() as f32).sqrt();
                println!("sample {i} step {j:2} t {t:3}: x0_hat background mean {mean_bg:.3}, x rms {std_x:.3}, eps rms {:.3}", (eps.iter().map(|v| v * v).sum::<f32>() / eps.len() as f32).sqrt());
            }
        }
        for t in [0usize, 10, 50, 150, 300, 500, 700, 900, 999] {
            let noise: Vec<f32> = (0..map * map)
                .map(|k| embodied_diffusion::rng::normal(7, i as u32, k as u32))
                .collect();
            let (a, b) = (ab[t].sqrt() as f32, (1.0 - ab[t]).sqrt() as f32);
            let xt: Vec<f32> = x0.iter().zip(&noise).map(|(x, n)| a * x + b * n).collect();
            let input = Tensor::cat(
                &[
                    Tensor::from_vec(xt.clone(), (1, 1, map, map), d).unwrap(),
                    Tensor::from_vec(cond.clone(), (1, 1, map, map), d).unwrap(),
                    p.student.traversability.clone(),
                ],
                1,
            )
            .unwrap();
            let tf = Tensor::from_vec(
                timestep_embedding(
                    &[t as f32],
                    c0,
                    model.config.unet.flip_sin_to_cos,
                    model.config.unet.freq_shift,
                ),
                (1, c0),
                d,
            )
            .unwrap();
            let eps = model
                .unet
                .forward(&input, &tf, &p.student.z_film)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let mse: f32 = eps
                .iter()
                .zip(&noise)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f32>()
                / (map * map) as f32;
            let x0h: Vec<f32> = xt
                .iter()
                .zip(&eps)
                .map(|(x, e)| ((x - b * e) / a).clamp(-1.0, 1.0))
                .collect();
            let (mut on, mut non, mut off, mut noff) = (0.0, 0, 0.0, 0);
            for k in 0..map * map {
                if x0[k] > 0.0 {
                    on += x0h[k];
                    non += 1
                } else {
                    off += x0h[k];
                    noff += 1
                }
            }
            println!("sample {i} ({e}) t {t:3}: eps mse {mse:.4}, x0_hat on path {:.3} ({non} cells), background {:.3}", on / non.max(1) as f32, off / noff as f32);
        }
    }
}
