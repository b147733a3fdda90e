//! UNet2DConditionModel vectors made by diffusers itself on configurations unlike the
//! shipped ones (`conformance/vectors/`, made by `make_unet_vectors.py`: asymmetric block
//! types, uneven heads, linear and conv projections, 1 to 3 layers per block, no mid block,
//! non-square samples, contexts up to 1370 tokens, several transformer
//! blocks per level), through the GPU plan, the native CPU
//! plan and the CPU reference.

use std::path::PathBuf;

use embodied_diffusion::Runtime;
use embodied_diffusion_conformance::{gpu, native_pool, vectors};

fn vectors_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("vectors")
}

fn run(name: &str) {
    let path = vectors_dir().join(format!("unet2d_{name}.safetensors"));
    for target in [
        Runtime::Gpu(gpu()),
        Runtime::Native(native_pool(0)),
        Runtime::Reference,
    ] {
        let on = target.name();
        let report = vectors::run_file(&target, &path)
            .unwrap_or_else(|e| panic!("{} on {on}: {e}", path.display()));
        assert!(!report.checks.is_empty());
        for c in &report.checks {
            eprintln!(
                "{name} on {on}, {}: rel L2 {:.3e}, max abs {:.3e}",
                c.name, c.rel_l2, c.max_abs
            );
            assert!(
                c.passed(),
                "{name} on {on}, {}: rel L2 {:.3e} (tolerance {:e}), max abs {:.3e}, {} non-finite",
                c.name,
                c.rel_l2,
                c.tolerance,
                c.max_abs,
                c.non_finite
            );
        }
    }
}

#[test]
fn asymmetric_blocks_uneven_heads_linear_projection() {
    run("asymmetric_linear");
}

#[test]
fn three_layers_conv_projection_no_mid_block_long_context() {
    run("three_layers_conv_proj");
}

#[test]
fn per_block_layers_single_head_uneven_mid_block() {
    run("per_block_layers_mid");
}

#[test]
fn several_transformer_blocks_per_level() {
    run("transformer_layers");
}

/// Every vector in the folder has a test above.
#[test]
fn every_vector_file_is_run() {
    let src = include_str!("diffusers_vectors.rs");
    for entry in std::fs::read_dir(vectors_dir()).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        if let Some(stem) = name.strip_suffix(".safetensors") {
            let unet = stem
                .strip_prefix("unet2d_")
                .is_some_and(|s| src.contains(&format!("run(\"{s}\")")));
            let scheduler = src.contains(&format!("run_scheduler(\"{stem}\")"));
            assert!(unet || scheduler, "conformance/vectors/{name} has no test");
        }
    }
}

fn run_scheduler(name: &str) {
    let path = vectors_dir().join(format!("{name}.safetensors"));
    for target in [
        Runtime::Gpu(gpu()),
        Runtime::Native(native_pool(0)),
        Runtime::Reference,
    ] {
        let on = target.name();
        let report = vectors::run_file(&target, &path)
            .unwrap_or_else(|e| panic!("{} on {on}: {e}", path.display()));
        assert!(!report.checks.is_empty());
        for c in &report.checks {
            assert!(
                c.passed(),
                "{name} on {on}, {}: rel L2 {:.3e} (tolerance {:e}), max abs {:.3e}",
                c.name,
                c.rel_l2,
                c.tolerance,
                c.max_abs
            );
        }
    }
}

#[test]
fn ddim_v_prediction_matches_diffusers() {
    run_scheduler("ddim_v_prediction_trailing20");
    run_scheduler("ddim_v_prediction_leading7");
}

#[test]
fn ddpm_v_prediction_matches_diffusers() {
    run_scheduler("ddpm_v_prediction_trailing20");
}
