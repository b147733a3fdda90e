//! The weights format: a random network written to a file loads back identically (config
//! and tensors); damaged files give errors naming what is wrong; DINOv2 checkpoints with
//! facebookresearch/timm and transformers 4.x names load to the same backbone.

use embodied_diffusion::cpu::{CpuBackend, CpuTensor};
use embodied_diffusion::model::dinov2::{Dinov2, Dinov2Config};
use embodied_diffusion::model::network::{Network, Preset};
use embodied_diffusion::weights::{HostTensor, TensorStore};
use embodied_diffusion::Error;

fn forward_t(net: &Network) -> Vec<f32> {
    let mut cpu = CpuBackend;
    let (h, w) = net.config.input_size;
    let pixels = CpuTensor::new(
        embodied_diffusion_conformance::randn(3, 0, 3 * h * w, 1.0),
        &[1, 3, h, w],
    )
    .unwrap();
    let state = CpuTensor::new(
        net.normalize_state("ugv", &[0.0, 0.0, 0.3, 0.0, 0.0, 0.0])
            .unwrap()
            .to_vec(),
        &[1, 6],
    )
    .unwrap();
    net.perceive(&mut cpu, &pixels, &state)
        .unwrap()
        .student
        .traversability
        .data
        .to_vec()
}

#[test]
fn a_written_network_loads_back_identically() {
    // In memory, and through the file (tensors serialised, config through the JSON metadata).
    let direct = Network::random(Preset::Tiny, 11).unwrap();
    let loaded = Network::from_bytes(
        &Network::random_file(Preset::Tiny, 11).unwrap(),
        "roundtrip",
    )
    .unwrap();
    assert_eq!(loaded.config, direct.config);
    assert_eq!(forward_t(&loaded), forward_t(&direct));
    assert_ne!(
        forward_t(&Network::random(Preset::Tiny, 12).unwrap()),
        forward_t(&direct),
        "the seed must matter"
    );
}

#[test]
fn damaged_weight_files_are_named_errors() {
    let bytes = Network::random_file(Preset::Tiny, 1).unwrap();
    // Truncated.
    let e = Network::from_bytes(&bytes[..bytes.len() / 2], "cut.safetensors").unwrap_err();
    assert!(
        matches!(e, Error::Format { .. }) && e.to_string().contains("cut.safetensors"),
        "{e}"
    );
    // A missing tensor, and an unexpected one.
    let mut store = TensorStore::from_bytes(&bytes, "w").unwrap();
    let meta = store.metadata.clone();
    store.remove("unet.conv_out.bias");
    store.insert(
        "unet.extra",
        HostTensor {
            shape: vec![1],
            data: vec![0.0],
        },
    );
    let e = Network::from_bytes(&store.to_safetensors("", Some(meta.clone())).unwrap(), "w")
        .unwrap_err();
    assert!(
        e.to_string().contains("unet.extra") || e.to_string().contains("conv_out.bias"),
        "{e}"
    );
    // No metadata at all.
    let e = Network::from_bytes(
        &store.to_safetensors("", None).unwrap(),
        "plain.safetensors",
    )
    .unwrap_err();
    assert!(e.to_string().contains("embodied_diffusion"), "{e}");
    // An unsupported option.
    let mut cfg: serde_json::Value = serde_json::from_str(&meta["embodied_diffusion"]).unwrap();
    cfg["unet"]["resnet_time_scale_shift"] = "scale_shift".into();
    let meta2 =
        std::collections::HashMap::from([("embodied_diffusion".to_string(), cfg.to_string())]);
    let e = Network::from_bytes(
        &TensorStore::from_bytes(&bytes, "w")
            .unwrap()
            .to_safetensors("", Some(meta2))
            .unwrap(),
        "w",
    )
    .unwrap_err();
    assert!(
        matches!(&e, Error::Unsupported { option, .. } if option == "resnet_time_scale_shift"),
        "{e}"
    );
}

/// Renames a canonical (HF 5.x) DINOv2 store to facebookresearch/timm or HF 4.x names.
fn renamed(canonical: &TensorStore, layers: usize, timm: bool) -> TensorStore {
    let bytes = canonical.to_safetensors("", None).unwrap();
    let mut s = TensorStore::from_bytes(&bytes, "renamed").unwrap();
    let mv = |s: &mut TensorStore, a: &str, b: &str| s.rename(a, b);
    if timm {
        for (a, b) in [
            ("embeddings.cls_token", "cls_token"),
            ("embeddings.mask_token", "mask_token"),
            ("embeddings.position_embeddings", "pos_embed"),
            (
                "embeddings.patch_embeddings.projection.weight",
                "patch_embed.proj.weight",
            ),
            (
                "embeddings.patch_embeddings.projection.bias",
                "patch_embed.proj.bias",
            ),
            ("layernorm.weight", "norm.weight"),
            ("layernorm.bias", "norm.bias"),
        ] {
            mv(&mut s, a, b);
        }
    }
    for i in 0..layers {
        let hf = format!("encoder.layer.{i}.");
        for p in ["weight", "bias"] {
            if timm {
                let parts: Vec<HostTensor> = ["q_proj", "k_proj", "v_proj"]
                    .iter()
                    .map(|n| s.remove(&format!("{hf}attention.{n}.{p}")).unwrap())
                    .collect();
                let mut shape = parts[0].shape.clone();
                shape[0] *= 3;
                s.insert(
                    &format!("blocks.{i}.attn.qkv.{p}"),
                    HostTensor {
                        shape,
                        data: parts.iter().flat_map(|t| t.data.clone()).collect(),
                    },
                );
                mv(
                    &mut s,
                    &format!("{hf}attention.o_proj.{p}"),
                    &format!("blocks.{i}.attn.proj.{p}"),
                );
                for n in ["norm1", "norm2", "mlp.fc1", "mlp.fc2"] {
                    mv(
                        &mut s,
                        &format!("{hf}{n}.{p}"),
                        &format!("blocks.{i}.{n}.{p}"),
                    );
                }
            } else {
                for (new, old) in [("q_proj", "query"), ("k_proj", "key"), ("v_proj", "value")] {
                    mv(
                        &mut s,
                        &format!("{hf}attention.{new}.{p}"),
                        &format!("{hf}attention.attention.{old}.{p}"),
                    );
                }
                mv(
                    &mut s,
                    &format!("{hf}attention.o_proj.{p}"),
                    &format!("{hf}attention.output.dense.{p}"),
                );
            }
        }
        if timm {
            mv(
                &mut s,
                &format!("{hf}layer_scale1.lambda1"),
                &format!("blocks.{i}.ls1.gamma"),
            );
            mv(
                &mut s,
                &format!("{hf}layer_scale2.lambda1"),
                &format!("blocks.{i}.ls2.gamma"),
            );
        }
    }
    s
}

#[test]
fn dinov2_timm_and_transformers4_names_load_to_the_same_backbone() {
    let config = Dinov2Config {
        hidden_size: 32,
        num_hidden_layers: 2,
        num_attention_heads: 2,
        mlp_ratio: 4,
        patch_size: 14,
        image_size: 70,
        num_channels: 3,
        layer_norm_eps: 1e-6,
        qkv_bias: true,
    };
    let mut canonical = TensorStore::random("dinov2", 5);
    let reference = Dinov2::from_store(config.clone(), &mut canonical).unwrap();
    let pixels = CpuTensor::new(
        embodied_diffusion_conformance::randn(9, 0, 3 * 98 * 84, 1.0),
        &[1, 3, 98, 84],
    )
    .unwrap();
    let want = reference
        .forward(&mut CpuBackend, &pixels)
        .unwrap()
        .last_hidden_state;
    for timm in [true, false] {
        let mut s = renamed(&canonical, 2, timm);
        assert!(s.contains(if timm {
            "blocks.0.attn.qkv.weight"
        } else {
            "encoder.layer.0.attention.attention.query.weight"
        }));
        let model = Dinov2::from_store(config.clone(), &mut s)
            .unwrap_or_else(|e| panic!("timm {timm}: {e}"));
        let got = model
            .forward(&mut CpuBackend, &pixels)
            .unwrap()
            .last_hidden_state;
        assert_eq!(got.data, want.data, "timm names {timm}");
    }
}
