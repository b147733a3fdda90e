//! The options read from a tool's config file (feature `serde`): missing fields take the
//! defaults, the sampler reads as the suites write it, unknown fields are refused, and what
//! is written reads back equal.
#![cfg(feature = "serde")]

use embodied_diffusion::{BackendChoice, EngineOptions, InferOptions, PlanOptions, SamplerKind};

#[test]
fn options_read_from_json_with_defaults_and_round_trip() {
    let o: InferOptions =
        serde_json::from_str(r#"{"candidates": 2, "sampler": "ddpm", "goal": [10.0, 5.0]}"#)
            .unwrap();
    assert_eq!(
        o,
        InferOptions {
            candidates: 2,
            sampler: SamplerKind::Ddpm,
            goal: Some([10.0, 5.0]),
            ..Default::default()
        }
    );
    for (text, kind) in [
        (r#""ddim""#, SamplerKind::Ddim { eta: 0.0 }),
        (r#"{"ddim": {"eta": 0.5}}"#, SamplerKind::Ddim { eta: 0.5 }),
    ] {
        let k: SamplerKind = serde_json::from_str(text).unwrap();
        assert_eq!(k, kind, "{text}");
        let back: SamplerKind = serde_json::from_str(&serde_json::to_string(&k).unwrap()).unwrap();
        assert_eq!(back, k);
    }
    assert!(serde_json::from_str::<SamplerKind>(r#""euler""#).is_err());
    let e = serde_json::from_str::<InferOptions>(r#"{"candidate": 2}"#).unwrap_err();
    assert!(e.to_string().contains("candidate"), "{e}");

    let e: EngineOptions =
        serde_json::from_str(r#"{"backend": "cpu", "cpu": {"threads": 2}}"#).unwrap();
    assert_eq!((e.backend, e.cpu.threads), (BackendChoice::Cpu, 2));
    let p = PlanOptions::aerial();
    let back: PlanOptions = serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap();
    assert_eq!(back, p);
}
