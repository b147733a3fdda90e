//! `embodied-diffusion train`: a few steps end to end (weights the engine loads, curves,
//! metrics, resume), and bad requests.

use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_embodied-diffusion"))
}

#[test]
fn train_exports_weights_the_engine_loads_and_resumes() {
    let dir = std::env::temp_dir().join(format!("ed-train-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("data");
    let r = bin()
        .args([
            "dataset",
            "--embodiment",
            "both",
            "--count",
            "4",
            "--size",
            "112",
            "--seed",
            "3",
        ])
        .arg("--out")
        .arg(&data)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let run = dir.join("run");
    let train = |steps: &str, resume: bool| {
        let mut c = bin();
        c.args([
            "train",
            "--steps",
            steps,
            "--batch",
            "2",
            "--checkpoint-every",
            "1",
        ])
        .arg("--data")
        .arg(&data)
        .arg("--eval-data")
        .arg(&data)
        .args(["--eval-paths", "1"])
        .arg("--out")
        .arg(&run);
        if resume {
            c.arg("--resume");
        }
        c.output().unwrap()
    };
    let r = train("2", false);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(
        stdout.contains("held-out ugv: traversability L1") && stdout.contains("held-out uav"),
        "{stdout}"
    );
    assert!(
        stdout.contains("held-out ugv paths: heat on traversable"),
        "{stdout}"
    );
    for f in [
        "weights.safetensors",
        "checkpoint.safetensors",
        "checkpoint.json",
        "losses.csv",
        "losses.png",
        "metrics.json",
    ] {
        assert!(run.join(f).exists(), "{f}");
    }
    let net =
        embodied_diffusion::model::network::Network::load(run.join("weights.safetensors")).unwrap();
    assert_eq!(net.config.preset.as_deref(), Some("tiny"));
    assert!(
        net.config.embodiments.contains_key("ugv") && net.config.embodiments.contains_key("uav")
    );
    // Resume continues at step 2 and appends to the curve.
    let r = train("3", true);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let csv = std::fs::read_to_string(run.join("losses.csv")).unwrap();
    let steps: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(steps, ["0", "1", "2"], "{csv}");

    // --steps 0 without --init: the preset's initialised network, the data's statistics
    // (where another trainer, train/torch, starts); the same seed gives the same file.
    let fresh = |out: &str| {
        let r = bin()
            .args(["train", "--steps", "0", "--seed", "4"])
            .arg("--data")
            .arg(&data)
            .arg("--out")
            .arg(dir.join(out))
            .output()
            .unwrap();
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        std::fs::read(dir.join(out).join("weights.safetensors")).unwrap()
    };
    let (a, b) = (fresh("fresh-a"), fresh("fresh-b"));
    assert_eq!(a, b, "the same seed, the same initialisation");
    let net = embodied_diffusion::model::network::Network::from_bytes(&a, "fresh").unwrap();
    assert!(net.config.embodiments.contains_key("ugv"));
    assert_ne!(
        a,
        std::fs::read(run.join("weights.safetensors")).unwrap(),
        "untrained is not trained"
    );
}

#[test]
fn train_rejects_bad_requests_with_a_message() {
    let r = bin()
        .args(["train", "--data", "/nonexistent", "--out", "/tmp/ed-never"])
        .output()
        .unwrap();
    assert!(!r.status.success());
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("/nonexistent"),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
    let r = bin()
        .args([
            "train",
            "--data",
            "/tmp",
            "--mode",
            "adapt",
            "--out",
            "/tmp/ed-never",
        ])
        .output()
        .unwrap();
    assert!(!r.status.success());
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("--init"),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
}
