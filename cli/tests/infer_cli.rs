//! `embodied-diffusion infer` end to end on random tiny weights and the shipped example frame.

use std::path::PathBuf;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_embodied-diffusion"))
}

#[test]
fn infer_writes_the_three_outputs() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = std::env::temp_dir().join(format!("ed-infer-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let status = bin()
        .args(["infer", "--init", "random", "--preset", "tiny", "--backend", "gpu", "--candidates", "2", "--steps", "2", "--seed", "7"])
        .args(["--state", "0,0,0.3,0,0,-0.1", "--embodiment", "ugv", "--goal", "30,10"])
        .arg("--image").arg(root.join("examples/corridor.png"))
        .arg("--out").arg(&out)
        .output()
        .unwrap();
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    assert!(String::from_utf8_lossy(&status.stderr).contains("RANDOM"), "random weights must be labelled");
    for f in ["traversability.png", "trajectories.png"] {
        let img = image::open(out.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(img.width() >= 64 && img.height() >= 64);
    }
    let doc: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("prediction.json")).unwrap()).unwrap();
    assert_eq!(doc["map_size"], 64);
    assert_eq!(doc["heatmaps"].as_array().unwrap().len(), 2);
    assert_eq!(doc["traversability"].as_array().unwrap().len(), 64);
    assert_eq!(doc["goal"], serde_json::json!([30.0, 10.0]));
    assert_eq!(doc["goal_from_caller"], true);
    assert_eq!(doc["plan"]["submissions_total"], 1);
    assert!(doc["weights"].as_str().unwrap().contains("random"));
}

#[test]
fn infer_rejects_bad_arguments_with_a_message() {
    let out = bin().args(["infer", "--init", "random", "--image", "x.png", "--state", "1,2,3", "--out", "/tmp/x"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("6 comma-separated numbers"), "{}", String::from_utf8_lossy(&out.stderr));
    let out = bin().args(["infer", "--init", "random", "--image", "/nonexistent.png", "--state", "0,0,0,0,0,0", "--backend", "cpu", "--out", "/tmp/x"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent.png"));
}
