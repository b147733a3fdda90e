//! A pretrained DINOv2 as the trainer's backbone: the checkpoint loads by its HF names (the
//! transformers conformance vector `dinov2_tiny.safetensors` stands in for a published
//! checkpoint: HF state dict, HF config, trained at another grid than the trainer's input),
//! the trainer's forward pass reproduces transformers' `last_hidden_state`, the backbone stays
//! frozen while the rest trains, and the exported file runs in the engine to the same result.

use std::path::PathBuf;

use candle_core::Tensor;
use embodied_diffusion::model::dinov2::Dinov2;
use embodied_diffusion::model::network::{Network, NetworkConfig, Preset};
use embodied_diffusion::weights::TensorStore;
use embodied_diffusion_conformance::compare;
use embodied_diffusion_scenes::dataset::{write_dataset, DatasetOptions};
use embodied_diffusion_train::trainer::{train, Mode, TrainData, TrainOptions};
use embodied_diffusion_train::Model;

fn vector() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../conformance/reference/dinov2_tiny.safetensors")
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

fn assert_close(name: &str, got: &[f32], want: &[f32]) {
    let c = compare(got, want);
    println!(
        "{name}: rel L2 {:.2e}, max abs {:.2e} at {}",
        c.rel_l2, c.max_abs, c.worst_index
    );
    assert!(
        c.non_finite == 0 && c.rel_l2 < 1e-4,
        "{name}: rel L2 {:.3e} (max abs {:.3e} at {})",
        c.rel_l2,
        c.max_abs,
        c.worst_index
    );
}

#[test]
fn a_pretrained_dinov2_loads_by_hf_names_reproduces_transformers_and_stays_frozen() {
    let path = vector();
    assert!(
        path.exists(),
        "{} is missing: conformance/reference/ is part of the repository: is the checkout whole?",
        path.display()
    );
    let backbone = Dinov2::load_checkpoint(&path).unwrap();
    assert_eq!(
        backbone.config.trained_grid(),
        5,
        "the vector's DINOv2 is trained at 70x70 (5x5 patches)"
    );

    // What transformers computed on these pixels (112x112: its bicubic interpolation to 8x8).
    let mut store = TensorStore::load(&path).unwrap();
    let pixels = store.take_any("inputs.pixel_values").unwrap();
    let want = store.take_any("outputs.last_hidden_state").unwrap();
    assert_eq!(pixels.shape[2..], [112, 112]);

    let config = NetworkConfig::preset(Preset::Tiny);
    assert_eq!(config.input_size, (112, 112));
    let model = Model::with_pretrained_backbone(config, &backbone, 3).unwrap();
    assert_eq!(
        model.config.backbone.image_size, 112,
        "re-gridded to the input"
    );
    let px = Tensor::from_vec(pixels.data.clone(), pixels.shape.as_slice(), &model.device).unwrap();
    assert_close(
        "trainer backbone vs transformers",
        &values(&model.vit.forward(&px).unwrap()),
        &want.data,
    );

    // Train the rest for a few steps with the backbone frozen.
    let dir = std::env::temp_dir().join(format!("ed-train-pretrained-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut o = DatasetOptions::new(DatasetOptions::parse_embodiments("both").unwrap(), 4, 11);
    o.size = 112;
    write_dataset(&dir.join("data"), &o, &|_| {}).unwrap();
    let data = TrainData::load(&dir.join("data"), model.config.input_size).unwrap();
    let before: Vec<(String, Vec<f32>)> = model
        .named_tensors()
        .into_iter()
        .map(|(n, t)| (n, values(&t)))
        .collect();
    let opts = TrainOptions {
        steps: 2,
        batch: 2,
        learning_rate: 1e-3,
        mode: Mode::FrozenBackbone,
        checkpoint_every: 100,
        ..Default::default()
    };
    train(&model, &data, &opts, 0, &dir.join("run"), &mut |_| {}).unwrap();
    let after: Vec<(String, Vec<f32>)> = model
        .named_tensors()
        .into_iter()
        .map(|(n, t)| (n, values(&t)))
        .collect();
    let mut changed = 0;
    for ((name, b), (_, a)) in before.iter().zip(&after) {
        if name.starts_with("backbone.") {
            assert_eq!(a, b, "frozen backbone tensor `{name}` changed");
        } else if a != b {
            changed += 1;
        }
    }
    assert!(changed > 10, "only {changed} non-backbone tensors trained");

    // The exported file carries the backbone at the input grid; the engine computes the same.
    let net = Network::from_bytes(&model.to_weights_bytes().unwrap(), "exported").unwrap();
    let mut cpu = embodied_diffusion::cpu::CpuBackend;
    let x = embodied_diffusion::cpu::CpuTensor::new(pixels.data.clone(), &pixels.shape).unwrap();
    let out = net.backbone.forward(&mut cpu, &x).unwrap();
    assert_close(
        "engine (exported) backbone vs transformers",
        &out.last_hidden_state.data,
        &want.data,
    );
    let _ = std::fs::remove_dir_all(&dir);
}
