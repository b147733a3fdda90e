//! The browser test's case (`embodied_diffusion_web::fixture`: random tiny weights, a 96x72
//! RGBA frame, K = 2, 4 DDIM steps) on the native backends, for BENCHMARKS.md's comparison
//! with Chromium on WebGPU: `cargo run --release -p embodied-diffusion-web --example fixture_timing`.
//! Prints the first inference (plan build included) and the median of the next five.

use embodied_diffusion::model::network::Preset;
use embodied_diffusion::{BackendChoice, Engine, EngineOptions};
use embodied_diffusion_web::fixture;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let bytes = fixture::frame_bytes();
    for backend in [BackendChoice::Gpu, BackendChoice::Cpu] {
        let options = EngineOptions {
            backend,
            ..Default::default()
        };
        let mut engine = Engine::random(Preset::Tiny, fixture::WEIGHTS_SEED, &options)?;
        let mut run = || -> Result<f64, embodied_diffusion::Error> {
            let t = std::time::Instant::now();
            engine.infer(
                &fixture::frame(&bytes),
                &fixture::state(),
                &fixture::options(),
            )?;
            Ok(t.elapsed().as_secs_f64() * 1e3)
        };
        let first = run()?;
        let mut next: Vec<f64> = (0..5).map(|_| run()).collect::<Result<_, _>>()?;
        next.sort_by(f64::total_cmp);
        println!(
            "{}: first {first:.1} ms, then median {:.1} ms",
            engine.backend_name(),
            next[2]
        );
    }
    Ok(())
}
