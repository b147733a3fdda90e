//! Train a few steps at the tiny preset, export, and check that the engine (GPU and the CPU
//! reference) reproduces the trainer's own forward pass on the same inputs: traversability,
//! Z_film and one denoising step, within 1e-4 relative L2.

use embodied_diffusion::model::network::{Network, NetworkConfig, Preset};
use embodied_diffusion::ops::Backend;
use embodied_diffusion_conformance::{check_gpu_against_cpu, compare, Input};
use embodied_diffusion_scenes::dataset::{write_dataset, DatasetOptions};
use embodied_diffusion_train::trainer::{
    batch_losses, make_batch, train, Mode, TrainData, TrainOptions,
};
use embodied_diffusion_train::Model;

fn engine_case<B: Backend>(
    be: &mut B,
    x: &[B::Tensor],
    net: &Network,
) -> embodied_diffusion::Result<Vec<B::Tensor>> {
    let p = net.perceive(be, &x[0], &x[1])?;
    let input = be.concat_channels(&x[2], &p.student.traversability)?;
    let eps = net.unet.forward(be, &input, &x[3], &p.student.z_film)?;
    Ok(vec![p.student.traversability, p.student.z_film, eps])
}

fn values(t: &candle_core::Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

#[test]
fn engine_reproduces_the_trainer_after_a_few_steps() {
    trainer_and_engine_agree(Preset::Tiny);
}

/// The 16x16 token grid (patch 7): the trainer's patch embedding and two-stage decoder as
/// the engine runs them.
#[test]
fn engine_reproduces_the_trainer_on_the_fine_grid() {
    trainer_and_engine_agree(Preset::TinyFine);
}

fn trainer_and_engine_agree(preset: Preset) {
    let dir = std::env::temp_dir().join(format!(
        "ed-train-agree-{}-{}",
        preset.name(),
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    let mut o = DatasetOptions::new(DatasetOptions::parse_embodiments("both").unwrap(), 6, 5);
    o.size = 112;
    write_dataset(&dir.join("data"), &o, &|_| {}).unwrap();

    let mut config = NetworkConfig::preset(preset);
    let data = TrainData::load(&dir.join("data"), config.input_size).unwrap();
    config.embodiments = data.state_stats();
    // The shipped weights' parameterisation (x0 prediction; the UNet pass is the same).
    config.scheduler.prediction = embodied_diffusion::sampler::PredictionType::Sample;
    let model = Model::new(config, 1).unwrap();
    let opts = TrainOptions {
        steps: 3,
        batch: 2,
        learning_rate: 1e-3,
        mode: Mode::Full,
        checkpoint_every: 100,
        ..Default::default()
    };
    let history = train(&model, &data, &opts, 0, &dir.join("run"), &mut |_| {}).unwrap();
    assert_eq!(history.len(), 3);
    assert!(history
        .iter()
        .all(|r| r.total.is_finite() && r.noise > 0.0 && r.distil > 0.0));

    let net = Network::from_bytes(&model.to_weights_bytes().unwrap(), "exported").unwrap();
    assert_eq!(
        net.config, model.config,
        "the exported config reads back as written"
    );

    // Inputs of one batch, run through the trainer's forward pass...
    let alphas = embodied_diffusion::sampler::cosine_alphas_cumprod(1000);
    let batch = make_batch(
        &data,
        &model.config,
        &TrainOptions {
            batch: 2,
            ..opts.clone()
        },
        99,
        &alphas,
        &model.device,
    )
    .unwrap();
    let p = model.perceive(&batch.pixels, &batch.state).unwrap();
    let x_t = (batch.x0.broadcast_mul(&batch.sqrt_ab).unwrap()
        + batch.eps.broadcast_mul(&batch.sqrt_1mab).unwrap())
    .unwrap();
    let xc = candle_core::Tensor::cat(&[&x_t, &batch.cond], 1).unwrap();
    let input = candle_core::Tensor::cat(&[&xc, &p.student.traversability], 1).unwrap();
    let eps = model
        .unet
        .forward(&input, &batch.timestep_features, &p.student.z_film)
        .unwrap();
    let trainer = [
        values(&p.student.traversability),
        values(&p.student.z_film),
        values(&eps),
    ];

    // ...and through the engine: GPU against the CPU reference, the CPU reference against the trainer.
    let (h, w) = net.config.input_size;
    let map = net.config.student.map_size;
    let inputs = vec![
        Input {
            name: "pixels",
            shape: vec![2, 3, h, w],
            data: values(&batch.pixels),
        },
        Input {
            name: "state",
            shape: vec![2, 6],
            data: values(&batch.state),
        },
        Input {
            name: "x_t and S_g",
            shape: vec![2, 2, map, map],
            data: values(&xc),
        },
        Input {
            name: "timestep_features",
            shape: vec![2, net.config.unet.block_out_channels[0]],
            data: values(&batch.timestep_features),
        },
    ];
    check_gpu_against_cpu(
        "exported network",
        0,
        &inputs,
        |g, x| engine_case(g, x, &net),
        |c, x| engine_case(c, x, &net),
        1e-5,
    );
    let mut cpu = embodied_diffusion::cpu::CpuBackend;
    let cpu_inputs: Vec<_> = inputs
        .iter()
        .map(|i| embodied_diffusion::cpu::CpuTensor::new(i.data.clone(), &i.shape).unwrap())
        .collect();
    let engine = engine_case(&mut cpu, &cpu_inputs, &net).unwrap();
    for (name, (e, t)) in ["traversability", "Z_film", "eps (one denoising step)"]
        .iter()
        .zip(engine.iter().zip(&trainer))
    {
        let c = compare(&e.data, t);
        println!(
            "{name}: rel L2 {:.2e}, max abs {:.2e} at {}",
            c.rel_l2, c.max_abs, c.worst_index
        );
        assert!(
            c.non_finite == 0 && c.rel_l2 < 1e-4,
            "{name}: engine vs trainer rel L2 {:.3e} (max abs {:.3e} at {})",
            c.rel_l2,
            c.max_abs,
            c.worst_index
        );
    }

    // The trainer's losses on that batch are finite and the path term is positive.
    let l = batch_losses(&model, &batch, &opts.losses).unwrap();
    assert!(
        l.path > 0.0 && l.trav >= 0.0 && l.trav <= 1.0,
        "trav {} path {}",
        l.trav,
        l.path
    );
}
