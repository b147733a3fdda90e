//! The PyTorch reference vectors in `../shared/reference/` through every backend: the GPU
//! plan, the native CPU plan and the CPU reference.

use std::path::PathBuf;

use embodied_diffusion::Runtime;
use embodied_diffusion_conformance::{gpu, native_pool, vectors};

fn reference_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/reference")
}

fn run(name: &str) {
    let path = reference_dir().join(name);
    assert!(
        path.exists(),
        "missing reference vector {}: the shared/ folder must sit beside the checkout",
        path.display()
    );
    for target in [
        Runtime::Gpu(gpu()),
        Runtime::Native(native_pool(0)),
        Runtime::Reference,
    ] {
        let on = target.name();
        let report =
            vectors::run_file(&target, &path).unwrap_or_else(|e| panic!("{name} on {on}: {e}"));
        for c in &report.checks {
            eprintln!(
                "{name} on {on}, {}: rel L2 {:.3e}, max abs {:.3e}",
                c.name, c.rel_l2, c.max_abs
            );
        }
        assert!(!report.checks.is_empty());
        for c in &report.checks {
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
