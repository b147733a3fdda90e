//! Closed loop over ROS 2: the node (`embodied-diffusion-ros2`) and the simulator as two
//! processes on DDS (loopback, a domain of their own), with the node's real inference
//! latency (no lockstep). One corridor episode per embodiment must reach the goal.
//!
//! The test build infers about 4x slower than a release build (4.2 s against 1.0 s per
//! inference on the project's 2-core AVX-512 machine; AVX2-only machines are slower), so
//! the simulator runs at a fifth of real time: the latency in simulated seconds is then
//! about a release build's at real time, the regime `sim/suite.sh` measures
//! (eval/RESULTS.md).
//!
//! The node's binary is the ros2 package's; `cargo test --workspace` builds it beside this
//! package's (a lone `cargo test -p embodied-diffusion-sim` needs
//! `cargo build -p embodied-diffusion-ros2` first).

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Simulated seconds per wall second (see the module documentation).
const REAL_TIME_FACTOR: &str = if cfg!(debug_assertions) { "0.2" } else { "1" };

fn node_binary() -> PathBuf {
    let sim = PathBuf::from(env!("CARGO_BIN_EXE_embodied-diffusion-sim"));
    let node = sim.with_file_name(format!(
        "embodied-diffusion-ros2{}",
        std::env::consts::EXE_SUFFIX
    ));
    assert!(
        node.exists(),
        "{} is missing: build the node first (cargo build -p embodied-diffusion-ros2, or run \
         the workspace's tests)",
        node.display()
    );
    node
}

/// Runs one episode; the simulator's last line and the node's log.
fn episode(kind: &str, seed: u64, embodiment: &str, domain: u32) -> (bool, String, String) {
    let dir = std::env::temp_dir().join(format!("ed-sim-{embodiment}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let node_log = dir.join("node.log");
    let domain = domain.to_string();
    let mut node = Command::new(node_binary())
        .args([
            "--ros-args",
            "-p",
            &format!("embodiment:={embodiment}"),
            "-p",
            "backend:=cpu",
            "-p",
            "use_sim_time:=true",
            "-p",
            "log_steps:=true",
        ])
        .env("ROS_LOCALHOST_ONLY", "1")
        .env("ROS_DOMAIN_ID", &domain)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&node_log).unwrap())
        .spawn()
        .unwrap();
    let started = Instant::now();
    let sim = Command::new(env!("CARGO_BIN_EXE_embodied-diffusion-sim"))
        .args([
            "--kind",
            kind,
            "--seed",
            &seed.to_string(),
            "--embodiment",
            embodiment,
            "--start-timeout",
            "300",
            "--real-time-factor",
            REAL_TIME_FACTOR,
        ])
        .env("ROS_LOCALHOST_ONLY", "1")
        .env("ROS_DOMAIN_ID", &domain)
        .output()
        .unwrap();
    let _ = node.kill();
    let _ = node.wait();
    let log = std::fs::read_to_string(&node_log).unwrap_or_default();
    let out = String::from_utf8_lossy(&sim.stdout).to_string();
    let last = out.lines().last().unwrap_or("").to_string();
    eprintln!(
        "{embodiment} {kind} {seed}: {last} ({:.0} s wall)\n{}",
        started.elapsed().as_secs_f64(),
        String::from_utf8_lossy(&sim.stderr)
    );
    assert!(
        started.elapsed() < Duration::from_secs(900),
        "the episode took {:?}",
        started.elapsed()
    );
    let _ = std::fs::remove_dir_all(&dir);
    (sim.status.success(), last, log)
}

#[test]
fn node_and_simulator_reach_the_goal_over_dds_for_both_embodiments() {
    let base = 60 + std::process::id() % 50;
    // One after the other: each episode has both cores, as it would on a robot.
    for (i, embodiment) in ["ugv", "uav"].into_iter().enumerate() {
        // Real time and real latency make an episode depend on scheduling (one of three
        // local runs of this test failed; on 2026-12-24 one run of three failed both of two
        // tries, the uav grazing at 9.35 s); up to three tries, each on a fresh domain, tell
        // slow moments from a navigator that does not reach the goal. Failures are logged.
        let mut attempt = episode("corridor", 0, embodiment, base + i as u32);
        for retry in 1..3 {
            if attempt.0 && attempt.1.starts_with("success") {
                break;
            }
            eprintln!(
                "{embodiment}: try {retry} failed ({}), trying again",
                attempt.1
            );
            attempt = episode("corridor", 0, embodiment, base + 10 * retry + i as u32);
        }
        let (ok, last, log) = attempt;
        assert!(
            ok && last.starts_with("success"),
            "{embodiment}: {last}\nnode log:\n{log}"
        );
        // The node planned with the navigator and said so.
        assert!(log.contains("] step 1: "), "{embodiment} node log:\n{log}");
        let clearance: f32 = last
            .split_whitespace()
            .find_map(|f| f.strip_prefix("min_clearance_m="))
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no clearance in `{last}`"));
        assert!(clearance >= 0.25, "{embodiment}: {last}");
    }
}
