//! The PyTorch reference vectors in `conformance/reference/` through every backend: the GPU
//! plan, the native CPU plan and the CPU reference.

use std::path::PathBuf;

use embodied_diffusion_conformance::check_vector_file;

fn reference_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("reference")
}

fn run(name: &str) {
    let path = reference_dir().join(name);
    assert!(
        path.exists(),
        "missing reference vector {}: conformance/reference/ is part of the repository: is the checkout whole?",
        path.display()
    );
    check_vector_file(&path);
}

#[test]
fn dinov2_tiny_matches_transformers() {
    run("dinov2_tiny.safetensors");
}

#[test]
fn unet2d_tiny_matches_diffusers() {
    run("unet2d_tiny.safetensors");
}

#[test]
fn ddpm_cosine_trailing20_matches_diffusers() {
    run("ddpm_cosine_trailing20.safetensors");
}

#[test]
fn ddim_cosine_trailing20_matches_diffusers() {
    run("ddim_cosine_trailing20.safetensors");
}
