//! The node against an independent DDS implementation: Python `cyclonedds` (Cyclone DDS),
//! bound to the loopback interface, publishes ROS 2 `Image`, `CameraInfo`, `Odometry` and a
//! goal `PoseStamped` (with a malformed image and a NaN pose among them) and must receive a
//! `nav_msgs/Path` stamped with one of its images, that frame's traversability image, the
//! node's diagnostics, velocity commands on `/cmd_vel` and the navigator's status. The node runs with `ROS_LOCALHOST_ONLY=1` on a domain
//! of its own. The peer waits for discovery matches, not fixed sleeps; the test is bounded.
//!
//! The peer's Python: `ED_DDS_PYTHON`, else `target/dds-peer/bin/python` (`.ci/run` makes it:
//! `python3 -m venv target/dds-peer && target/dds-peer/bin/pip install cyclonedds==11.0.1`).

use std::io::Read;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn peer_python() -> PathBuf {
    let python = std::env::var_os("ED_DDS_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace().join("target/dds-peer/bin/python"));
    let ok = Command::new(&python)
        .args(["-c", "import cyclonedds.domain"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "the interop test needs Python with cyclonedds at {} (or ED_DDS_PYTHON): \
         python3 -m venv target/dds-peer && target/dds-peer/bin/pip install cyclonedds==11.0.1",
        python.display()
    );
    python
}

#[test]
fn a_cyclone_dds_peer_gets_a_path_for_its_images() {
    let python = peer_python();
    let dir = std::env::temp_dir().join(format!("ed-ros2-interop-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let examples = workspace().join("examples");
    let rgb = image::open(examples.join("gate_ugv.png"))
        .unwrap()
        .to_rgb8();
    let (w, h) = rgb.dimensions();
    let depth = match image::open(examples.join("gate_ugv_depth.png")).unwrap() {
        image::DynamicImage::ImageLuma16(d) => d,
        other => panic!("depth PNG is {:?}", other.color()),
    };
    let depth_bytes: Vec<u8> = depth
        .as_raw()
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    std::fs::write(dir.join("rgb.raw"), rgb.as_raw()).unwrap();
    std::fs::write(dir.join("depth.raw"), &depth_bytes).unwrap();

    // A domain of its own, so that concurrent runs on one host do not meet.
    let domain = (100 + std::process::id() % 100).to_string();
    let node_log = std::fs::File::create(dir.join("node.log")).unwrap();
    let mut node = Command::new(env!("CARGO_BIN_EXE_embodied-diffusion-ros2"))
        .args([
            "--ros-args",
            "-p",
            "candidates:=2",
            "-p",
            "steps:=4",
            "-p",
            "backend:=cpu",
            // The camera's mount on the base: the frame was rendered from 0.2718 m up, rolled
            // 0.0067 and pitched 0.0749 rad.
            "-p",
            "camera_to_base:=[0, 0, 0.2718, 0.0067, 0.0749, 0]",
        ])
        .env("ROS_LOCALHOST_ONLY", "1")
        .env("ROS_DOMAIN_ID", &domain)
        .stdout(Stdio::null())
        .stderr(node_log)
        .spawn()
        .unwrap();

    let started = Instant::now();
    let mut peer = Command::new(&python)
        .arg(workspace().join("ros2/tests/peer.py"))
        .args([
            dir.join("rgb.raw").to_str().unwrap(),
            dir.join("depth.raw").to_str().unwrap(),
            &w.to_string(),
            &h.to_string(),
            "159.9526",
            "111.5",
            "111.5",
            "[0.0395, -0.0780, 0.2718, 0.0067, 0.0749, -0.0501]",
            "120",
        ])
        .env("ROS_DOMAIN_ID", &domain)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut out = String::new();
    peer.stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    let status = peer.wait().unwrap();
    let _ = node.kill();
    let _ = node.wait();
    let log = std::fs::read_to_string(dir.join("node.log")).unwrap_or_default();
    assert!(
        started.elapsed() < Duration::from_secs(180),
        "the exchange took {:?}",
        started.elapsed()
    );
    let result: serde_json::Value = serde_json::from_str(out.trim().lines().last().unwrap_or(""))
        .unwrap_or_else(|e| panic!("peer output {out:?}: {e}\nnode log:\n{log}"));
    assert!(
        status.success() && result["ok"] == true,
        "peer: {result}\nnode log:\n{log}"
    );
    assert_eq!(result["frame_id"], "base_link");
    // The navigator follows a path ahead of the robot (base x forward), or scans for one:
    // either way it commands the robot to move; it never only stands still.
    let poses = result["poses"].as_array().unwrap();
    let action = result["status"]["action"]
        .as_str()
        .unwrap_or("")
        .to_string();
    if poses.is_empty() {
        assert!(
            ["scan", "back_off"].contains(&action.as_str()),
            "an empty path while `{action}`: {result}"
        );
    } else {
        let last = poses.last().unwrap();
        assert!(last[0].as_f64().unwrap() > 0.3, "path end {last}");
    }
    let command = result["largest_command"]
        .as_array()
        .unwrap_or_else(|| panic!("no velocity command on /cmd_vel: {result}\nnode log:\n{log}"));
    let moving: f64 = command.iter().map(|v| v.as_f64().unwrap().abs()).sum();
    assert!(moving > 0.05, "the robot was told to stand still: {result}");
    // A ground robot does not slide sideways; the status names the goal 3 m ahead.
    assert_eq!(command[1].as_f64().unwrap(), 0.0, "{result}");
    let distance: f64 = result["status"]["goal_distance_m"]
        .as_str()
        .unwrap_or("")
        .parse()
        .unwrap_or_else(|_| panic!("status {}", result["status"]));
    assert!((distance - 3.0).abs() < 0.2, "status {}", result["status"]);
    assert_eq!(result["status"]["goal_reached"], "false");
    // The traversability map of the same frame: 64x64 32FC1 in [0, 1].
    let t = &result["traversability"];
    assert!(
        t["width"] == 64 && t["height"] == 64 && t["encoding"] == "32FC1" && t["step"] == 256,
        "traversability {t}"
    );
    assert_eq!(t["in_unit_range"], true, "traversability {t}");
    // Diagnostics: the backend, and the bad messages counted.
    let d = &result["diagnostics"];
    assert!(
        d["backend"]
            .as_str()
            .is_some_and(|b| b.starts_with("cpu: native")),
        "diagnostics {d}"
    );
    let malformed: u64 = d["malformed_messages"]
        .as_str()
        .unwrap_or("0")
        .parse()
        .unwrap();
    assert!(malformed >= 2, "diagnostics {d}");
    // The malformed image and the NaN pose were logged and skipped; the node kept serving.
    assert!(
        log.contains("skipped a camera message") && log.contains("skipped a odometry message"),
        "node log:\n{log}"
    );
    eprintln!("{result}");
    let _ = std::fs::remove_dir_all(&dir);
}
