//! `embodied-diffusion dataset`: a small dataset end to end, and bad requests.

use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_embodied-diffusion"))
}

#[test]
fn dataset_writes_shards_manifest_and_preview() {
    let out = std::env::temp_dir().join(format!("ed-dataset-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let r = bin()
        .args([
            "dataset",
            "--embodiment",
            "both",
            "--count",
            "5",
            "--seed",
            "2",
            "--size",
            "64",
            "--shard-size",
            "2",
        ])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(
        String::from_utf8_lossy(&r.stdout).contains("5 samples (uav 2, ugv 3)"),
        "{}",
        String::from_utf8_lossy(&r.stdout)
    );
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["count"], 5);
    assert_eq!(m["shards"].as_array().unwrap().len(), 3);
    for f in [
        "shard-00000.safetensors",
        "shard-00002.safetensors",
        "preview.png",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
}

#[test]
fn dataset_rejects_bad_requests_with_a_message() {
    let run = |args: &[&str]| {
        let r = bin()
            .arg("dataset")
            .args(args)
            .args(["--out", "/tmp/ed-never"])
            .output()
            .unwrap();
        assert!(!r.status.success(), "{args:?} should fail");
        String::from_utf8_lossy(&r.stderr).to_string()
    };
    assert!(run(&["--embodiment", "tank", "--count", "3"]).contains("unknown embodiment `tank`"));
    assert!(run(&["--embodiment", "ugv", "--count", "0"]).contains("count is 0"));
    assert!(
        run(&["--embodiment", "ugv", "--count", "2", "--kinds", "castle"])
            .contains("unknown scene kind `castle`")
    );
}
