//! CI-sized soak (its own test binary, so that the host memory it watches is its own):
//! a hundred inferences on one GPU engine with host memory, plan memory, pipelines and
//! bind groups flat after warm-up and every result reproducible. The long run is
//! `embodied-diffusion soak` (docs/robustness.md).

use embodied_diffusion::model::network::Preset;
use embodied_diffusion::{BackendChoice, Engine, EngineOptions, Frame, InferOptions, RobotState};
use embodied_diffusion_conformance::soak::{soak, SoakOptions};

#[test]
fn many_inferences_keep_memory_and_resources_flat_and_results_deterministic() {
    let mut e = Engine::random(
        Preset::Tiny,
        11,
        &EngineOptions {
            backend: BackendChoice::Gpu,
            ..Default::default()
        },
    )
    .unwrap_or_else(|e| panic!("the soak test needs a GPU adapter: {e}"));
    let rgb: Vec<u8> = (0..32 * 32 * 3).map(|i| (i * 37 % 251) as u8).collect();
    let frame = Frame::rgb8(32, 32, &rgb);
    let state = RobotState {
        pose: [0.0, 0.0, 0.3, 0.0, 0.05, 0.0],
        embodiment: "ugv",
    };
    let o = InferOptions {
        candidates: 1,
        steps: 1,
        seed: 5,
        ..Default::default()
    };
    let run = SoakOptions {
        iterations: 120,
        warmup: 20,
        seeds: 3,
    };
    let r = soak(&mut e, &frame, &state, &o, run, &mut |_| {}).unwrap();
    eprintln!("soak: {r}");
    assert_eq!(r.mismatches, 0, "same seed, same output: {r}");
    assert_eq!(
        r.resources_end, r.resources_after_warmup,
        "GPU resources grew: {r}"
    );
    assert_eq!(r.resources_end.plans, 1);
    assert!(
        r.resources_end.bind_groups > 0 && r.resources_end.pipelines > 0,
        "{r}"
    );
    // Host memory: a leak of one readback (~16 KiB) per inference would add ~1.6 MiB here.
    let growth = r
        .rss_growth_bytes()
        .expect("resident memory is measurable on the platforms CI runs on");
    assert!(
        growth < 1 << 20,
        "host memory grew by {growth} bytes after warm-up: {r}"
    );
    assert!(r.p99_ms >= r.p50_ms && r.p50_ms > 0.0);
}
