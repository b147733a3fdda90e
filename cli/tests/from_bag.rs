//! `embodied-diffusion dataset --from-bag`: a drive through a generated corridor, rendered
//! here, recorded as a ROS 2 robot records it by an independent writer (Python `rosbags`:
//! its own MCAP writer and CDR serialiser, train/torch's venv), converted, read back and
//! checked against what was rendered: the frames taken every 0.5 m, the camera states, the
//! driven path projected into each frame, the geometric teacher against the scene's own;
//! then the candle trainer trains on it.
//!
//! Python with rosbags: `ED_TORCH_PYTHON`, else `target/torch-venv/bin/python` (test.sh).

use std::path::{Path, PathBuf};
use std::process::Command;

use embodied_diffusion::geometry::camera_to_world;
use embodied_diffusion_scenes::render::intrinsics_for;
use embodied_diffusion_scenes::teacher::{teacher_map, TeacherTables};
use embodied_diffusion_scenes::{generate, render, Dataset, Embodiment, SceneKind};
use glam::Vec2;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_embodied-diffusion"))
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn python() -> PathBuf {
    let python = std::env::var_os("ED_TORCH_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace().join("target/torch-venv/bin/python"));
    assert!(
        python.exists(),
        "the bag test writes its bag with Python rosbags at {} (or ED_TORCH_PYTHON): \
         python3 -m venv target/torch-venv && target/torch-venv/bin/pip install rosbags numpy",
        python.display()
    );
    python
}

const SIZE: usize = 112;
const PITCH: f32 = 0.12;
const SPEED: f32 = 0.5; // m/s
const DRIVE_M: f32 = 3.6;

#[test]
fn a_recorded_drive_becomes_a_dataset_the_trainer_reads() {
    let dir = std::env::temp_dir().join(format!("ed-from-bag-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("raw")).unwrap();
    let ugv = Embodiment::named("ugv").unwrap();
    // A corridor whose straight way ahead is free for the body.
    let (scene, y0) = (0..40)
        .map(|seed| generate(SceneKind::Corridor, seed))
        .find_map(|s| {
            let y0 = 0.0;
            let free = (0..=40).all(|i| {
                s.body_fits(
                    Vec2::new(i as f32 * (DRIVE_M + 1.0) / 40.0, y0),
                    ugv.radius,
                    0.05,
                    0.4,
                )
            });
            free.then_some((s, y0))
        })
        .expect("a corridor free ahead");
    let k = intrinsics_for(SIZE, SIZE, 70.0);
    let state_at = |x: f32| [x, y0, 0.3, 0.0, PITCH, 0.0];
    // Colour and depth at 10 Hz, odometry at 20 Hz, the base on the floor under the camera.
    let (mut frames, mut odometry, mut rendered) = (vec![], vec![], vec![]);
    let seconds = DRIVE_M / SPEED;
    for i in 0..=(seconds * 20.0) as usize {
        let t = i as f32 / 20.0;
        let ns = 1_000_000_000 + (t as f64 * 1e9) as i64;
        odometry.push(serde_json::json!([
            ns,
            t * SPEED,
            y0,
            0.0,
            0.0,
            0.0,
            0.0,
            1.0
        ]));
        if i % 2 == 0 {
            let state = state_at(t * SPEED);
            let r = render(&scene, &state, &k);
            let depth: Vec<u8> = embodied_diffusion_scenes::render::depth_millimetres(&r.depth)
                .iter()
                .flat_map(|d| d.to_le_bytes())
                .collect();
            std::fs::write(dir.join(format!("raw/{i}.rgb")), &r.rgb).unwrap();
            std::fs::write(dir.join(format!("raw/{i}.depth")), depth).unwrap();
            frames.push(serde_json::json!({"stamp_ns": ns, "rgb": format!("raw/{i}.rgb"), "depth": format!("raw/{i}.depth")}));
            rendered.push((
                state,
                teacher_map(
                    &r,
                    &scene,
                    &ugv,
                    0.3,
                    TeacherTables::builtin().get("ugv").unwrap(),
                    64,
                ),
            ));
        }
    }
    // The mount: the camera's optical frame in the base frame (0.3 m up, pitched down).
    let mount = camera_to_world(&[0.0, 0.0, 0.3, 0.0, PITCH, 0.0]);
    let (_, q, t) = mount.to_scale_rotation_translation();
    let drive = serde_json::json!({
        "width": SIZE, "height": SIZE,
        "k": [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        "frame_id": "camera_color_optical_frame", "base_frame": "base_link",
        "mount": {"translation": [t.x, t.y, t.z], "rotation": [q.x, q.y, q.z, q.w]},
        "odometry": odometry, "frames": frames,
    });
    std::fs::write(dir.join("drive.json"), drive.to_string()).unwrap();
    let out = Command::new(python())
        .arg(workspace().join("cli/tests/write_bag.py"))
        .arg(dir.join("drive.json"))
        .arg(dir.join("bag"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "rosbags: {}",
        String::from_utf8_lossy(&out.stderr)
    );

    let out = bin()
        .args(["dataset", "--embodiment", "ugv", "--size", "112"])
        .arg("--from-bag")
        .arg(dir.join("bag"))
        .arg("--out")
        .arg(dir.join("data"))
        .output()
        .unwrap();
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{said}");
    assert!(said.contains("mount from /tf_static"), "{said}");

    let mut ds = Dataset::open(dir.join("data")).unwrap();
    // Every 0.5 m, while at least 1 m of path follows: 0, 0.5, ..., 2.5.
    assert_eq!(ds.len(), 6, "{said}");
    let mut ious = vec![];
    for i in 0..ds.len() {
        let s = ds.get(i).unwrap();
        let x = 0.5 * i as f32;
        let want = state_at(x);
        for c in 0..6 {
            assert!(
                (s.state[c] - want[c]).abs() < 2e-3,
                "sample {i}: state {:?}, rendered {want:?}",
                s.state
            );
        }
        // The driven path, straight ahead: from the bottom centre up the middle column.
        assert_eq!(s.start[0], [31.5, 63.0]);
        let goal = s.goal[0];
        assert!(
            (goal[0] - 31.5).abs() < 1.5 && goal[1] < 40.0,
            "sample {i}: goal {goal:?}"
        );
        let trace = &s.trajectories[0];
        let on: Vec<usize> = (0..64 * 64).filter(|&c| trace[c] == 1).collect();
        assert!(
            on.len() > 20 && on.iter().all(|c| (c % 64).abs_diff(31) <= 1),
            "sample {i}: trace off the middle"
        );
        // The geometric teacher: the path's cells traversable, the map near the scene's.
        let on_floor = on.iter().filter(|&&c| s.teacher[c] >= 0.5).count() as f32 / on.len() as f32;
        assert!(
            on_floor > 0.8,
            "sample {i}: {on_floor} of the path on traversable cells"
        );
        let truth = &rendered
            .iter()
            .find(|(st, _)| (st[0] - x).abs() < 1e-4)
            .unwrap()
            .1;
        let (mut both, mut either) = (0, 0);
        for (ours, theirs) in s.teacher.iter().zip(truth) {
            let (a, b) = (*ours >= 0.5, *theirs >= 0.5);
            both += (a && b) as usize;
            either += (a || b) as usize;
        }
        ious.push(both as f32 / either.max(1) as f32);
    }
    let mean_iou = ious.iter().sum::<f32>() / ious.len() as f32;
    eprintln!("geometric teacher vs the scene's: IoU {ious:?}, mean {mean_iou:.3}");
    assert!(mean_iou > 0.6, "IoU {ious:?}");

    // The trainer reads it.
    let out = bin()
        .args(["train", "--preset", "tiny", "--steps", "2", "--batch", "2"])
        .arg("--data")
        .arg(dir.join("data"))
        .arg("--out")
        .arg(dir.join("run"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(dir.join("run/weights.safetensors").exists());

    // A topic of another type is an error naming it.
    let out = bin()
        .args([
            "dataset",
            "--embodiment",
            "ugv",
            "--param",
            "image_topic:=/chatter",
        ])
        .arg("--from-bag")
        .arg(dir.join("bag"))
        .arg("--out")
        .arg(dir.join("bad"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("/chatter") && err.contains("std_msgs/msg/String"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
