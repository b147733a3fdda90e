//! UNet2DConditionModel vectors made by diffusers itself on configurations unlike the
//! shipped ones (`conformance/vectors/`, made by `make_unet_vectors.py`: asymmetric block
//! types, uneven heads, linear and conv projections, 1 to 3 layers per block, no mid block,
//! non-square samples, contexts up to 1370 tokens, several transformer blocks per level;
//! DDIM / DDPM v-prediction by `make_scheduler_vectors.py`), through the GPU plan, the
//! native CPU plan and the CPU reference.

use std::path::PathBuf;

use embodied_diffusion_conformance::check_vector_file;

fn vectors_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("vectors")
}

fn run(name: &str) {
    check_vector_file(&vectors_dir().join(format!("unet2d_{name}.safetensors")));
}

fn run_scheduler(name: &str) {
    check_vector_file(&vectors_dir().join(format!("{name}.safetensors")));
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

#[test]
fn ddim_v_prediction_matches_diffusers() {
    run_scheduler("ddim_v_prediction_trailing20");
    run_scheduler("ddim_v_prediction_leading7");
}

#[test]
fn ddpm_v_prediction_matches_diffusers() {
    run_scheduler("ddpm_v_prediction_trailing20");
}
