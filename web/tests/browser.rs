//! In headless Chromium on WebGPU (SwiftShader in CI), through wasm-bindgen-test: the
//! PyTorch reference vectors (conformance/reference/), and a whole tiny-preset inference against the native
//! CPU backend's result. Run by `tests/chromium.rs` (part of `cargo test --workspace`).
#![cfg(target_arch = "wasm32")]

use embodied_diffusion::gpu::{GpuContext, GpuOptions};
use embodied_diffusion::model::network::{Network, Preset};
use embodied_diffusion::{BackendChoice, Engine, EngineOptions, Prediction, Runtime};
use embodied_diffusion_conformance::{compare, vectors};
use embodied_diffusion_web::fixture;
use wasm_bindgen_test::*;

wasm_bindgen_test_configure!(run_in_browser);

async fn vector(bytes: &[u8], name: &str) {
    let ctx = GpuContext::new_async(&GpuOptions::default()).await.unwrap();
    let report = vectors::run_bytes(&Runtime::Gpu(ctx), bytes, name)
        .await
        .unwrap();
    for c in &report.checks {
        web_sys_log(&format!("{name} {}: rel L2 {:.2e}", c.name, c.rel_l2));
    }
    assert!(
        report.checks.iter().all(|c| c.passed()),
        "{name}: {report:?}"
    );
}

fn web_sys_log(s: &str) {
    wasm_bindgen_test::console_log!("{s}");
}

#[wasm_bindgen_test]
async fn dinov2_tiny_matches_transformers_on_webgpu() {
    vector(
        include_bytes!("../../conformance/reference/dinov2_tiny.safetensors"),
        "dinov2_tiny",
    )
    .await;
}

#[wasm_bindgen_test]
async fn unet2d_tiny_matches_diffusers_on_webgpu() {
    vector(
        include_bytes!("../../conformance/reference/unet2d_tiny.safetensors"),
        "unet2d_tiny",
    )
    .await;
}

#[wasm_bindgen_test]
async fn ddim_scheduler_matches_diffusers_on_webgpu() {
    vector(
        include_bytes!("../../conformance/reference/ddim_cosine_trailing20.safetensors"),
        "ddim_cosine_trailing20",
    )
    .await;
}

#[wasm_bindgen_test]
async fn ddpm_scheduler_matches_diffusers_on_webgpu() {
    vector(
        include_bytes!("../../conformance/reference/ddpm_cosine_trailing20.safetensors"),
        "ddpm_cosine_trailing20",
    )
    .await;
}

/// The fixture's case on `engine`, its timing logged under `what`.
async fn infer_logged(engine: &mut Engine, bytes: &[u8], what: &str) -> Prediction {
    let p = engine
        .infer_async(
            &fixture::frame(bytes),
            &fixture::state(),
            &fixture::options(),
        )
        .await
        .unwrap();
    web_sys_log(&format!(
        "{what}: {:.1} ms (plan build {:.1} ms)",
        p.timings.inference_ms, p.timings.plan_build_ms
    ));
    p
}

#[wasm_bindgen_test]
async fn tiny_inference_matches_the_native_backend() {
    let options = EngineOptions {
        backend: BackendChoice::Gpu,
        ..Default::default()
    };
    let network = Network::random(Preset::Tiny, fixture::WEIGHTS_SEED).unwrap();
    let mut engine = Engine::new_async(network, &options).await.unwrap();
    web_sys_log(&format!("engine: {}", engine.selection));
    if let Some(ctx) = engine.gpu_context() {
        web_sys_log(&format!("adapter limits: {}", ctx.report));
    }
    let bytes = fixture::frame_bytes();
    let p = infer_logged(&mut engine, &bytes, "tiny inference on WebGPU").await;
    let want = fixture::from_bytes(include_bytes!("fixtures/tiny_k2_s4.f32"));
    let cells = p.traversability.len();
    assert_eq!(want.len(), cells * (1 + p.heatmaps.len()), "fixture size");
    // The conformance tests' tolerances for a whole inference against another backend:
    // every network output to 1e-5; the heatmaps to 1e-3, since the first DDIM step at
    // t = 999 multiplies the UNet's ~1e-6 difference by up to 1e4 (conformance/tests/engine.rs).
    let t = compare(&p.traversability, &want[..cells]);
    web_sys_log(&format!("traversability against native: {t:?}"));
    assert!(
        t.rel_l2 < 1e-5,
        "traversability, WebGPU against native: {t:?}"
    );
    for (k, heat) in p.heatmaps.iter().enumerate() {
        let h = compare(heat, &want[cells * (1 + k)..cells * (2 + k)]);
        web_sys_log(&format!("heatmap {k} against native: {h:?}"));
        assert!(h.rel_l2 < 1e-3, "heatmap {k}, WebGPU against native: {h:?}");
    }
    // The plan is reused: the same case again gives the same bits, without a build.
    let again = infer_logged(&mut engine, &bytes, "tiny inference on WebGPU, plan reused").await;
    assert!(again.traversability == p.traversability && again.heatmaps == p.heatmaps);
    // A blocking call says what to use instead of hanging the page.
    let e = engine
        .infer(
            &fixture::frame(&bytes),
            &fixture::state(),
            &fixture::options(),
        )
        .unwrap_err();
    assert!(e.to_string().contains("infer_async"), "{e}");
}
