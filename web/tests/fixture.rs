//! The browser test's fixture is the native CPU backend's result for the shared case
//! (`embodied_diffusion_web::fixture`): this test recomputes it, so a change to the engine
//! or the case that moves the result shows up here first. `ED_WRITE_FIXTURE=1` rewrites it.
#![cfg(not(target_arch = "wasm32"))]

use embodied_diffusion::model::network::Preset;
use embodied_diffusion::{BackendChoice, Engine, EngineOptions};
use embodied_diffusion_web::fixture;

#[test]
fn browser_fixture_is_the_native_result() {
    let options = EngineOptions {
        backend: BackendChoice::Cpu,
        ..Default::default()
    };
    let mut engine = Engine::random(Preset::Tiny, fixture::WEIGHTS_SEED, &options).unwrap();
    let bytes = fixture::frame_bytes();
    let p = engine
        .infer(
            &fixture::frame(&bytes),
            &fixture::state(),
            &fixture::options(),
        )
        .unwrap();
    let got = fixture::floats(&p.traversability, &p.heatmaps);
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(fixture::FILE);
    if std::env::var_os("ED_WRITE_FIXTURE").is_some() {
        std::fs::write(&path, fixture::to_bytes(&got)).unwrap();
    }
    let want = fixture::from_bytes(
        &std::fs::read(&path)
            .unwrap_or_else(|e| panic!("{}: {e}; ED_WRITE_FIXTURE=1 writes it", path.display())),
    );
    assert_eq!(got.len(), want.len(), "fixture size");
    let worst = got
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    // The native backend gives the same bits on any thread count; across CPUs the GEMM
    // crate's kernels may round differently.
    assert!(
        worst <= 1e-5,
        "native result moved from the committed fixture by {worst}; if intended, rerun with ED_WRITE_FIXTURE=1"
    );
}
