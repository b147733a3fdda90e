//! `embodied-diffusion infer` end to end on random tiny weights and the shipped example frame.

use std::path::PathBuf;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_embodied-diffusion"))
}

/// A 224x224 16-bit depth PNG (millimetres): a wall 3 m ahead above the middle row, floor
/// below it fading toward the camera, and a hole.
fn floor_and_wall_depth(dir: &std::path::Path) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join("depth.png");
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(224, 224, |x, y| {
        let mm = if y < 112 { 3000 } else { 300 * 224 / (y - 100) } as u16;
        image::Luma([if x < 8 && y < 8 { 0 } else { mm }])
    });
    img.save(&path).unwrap();
    path
}

#[test]
fn infer_writes_the_three_outputs() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = std::env::temp_dir().join(format!("ed-infer-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let status = bin()
        .args([
            "infer",
            "--init",
            "random",
            "--preset",
            "tiny",
            "--backend",
            "gpu",
            "--candidates",
            "2",
            "--steps",
            "2",
            "--seed",
            "7",
        ])
        .args([
            "--state",
            "0,0,0.3,0,0,-0.1",
            "--embodiment",
            "ugv",
            "--goal",
            "30,10",
        ])
        .arg("--image")
        .arg(root.join("examples/corridor.png"))
        .arg("--depth")
        .arg(floor_and_wall_depth(&out))
        .args(["--intrinsics", "200,200,111.5,111.5"])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    assert!(
        String::from_utf8_lossy(&status.stderr).contains("RANDOM"),
        "random weights must be labelled"
    );
    for f in ["traversability.png", "trajectories.png"] {
        let img = image::open(out.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(img.width() >= 64 && img.height() >= 64);
    }
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("prediction.json")).unwrap())
            .unwrap();
    assert_eq!(doc["map_size"], 64);
    assert_eq!(doc["heatmaps"].as_array().unwrap().len(), 2);
    assert_eq!(doc["traversability"].as_array().unwrap().len(), 64);
    assert_eq!(doc["goal"], serde_json::json!([30.0, 10.0]));
    assert_eq!(doc["goal_from_caller"], true);
    assert_eq!(doc["gpu_plan"]["submissions_total"], 1);
    assert_eq!(doc["waypoints_map"].as_array().unwrap().len(), 2);
    let plan = &doc["path_plan"];
    assert_eq!(plan["candidates"].as_array().unwrap().len(), 2, "{plan}");
    assert!(
        plan["obstacle_points"].as_u64().unwrap() > 0,
        "the wall is an obstacle: {plan}"
    );
    for c in plan["candidates"].as_array().unwrap() {
        let status = c["status"].as_str().unwrap();
        assert!(status == "scored" || status.starts_with("no "), "{status}");
        assert_eq!(status == "scored", c["score"].is_number(), "{c}");
    }
    assert!(plan["selected"].is_null() || plan["selected"].as_u64().unwrap() < 2);
    assert!(doc["weights"].as_str().unwrap().contains("random"));
}

#[test]
fn infer_rejects_bad_arguments_with_a_message() {
    let out = bin()
        .args([
            "infer", "--init", "random", "--image", "x.png", "--state", "1,2,3", "--out", "/tmp/x",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("6 comma-separated numbers"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = bin()
        .args([
            "infer",
            "--init",
            "random",
            "--image",
            "/nonexistent.png",
            "--state",
            "0,0,0,0,0,0",
            "--backend",
            "cpu",
            "--out",
            "/tmp/x",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent.png"));

    // Depth without intrinsics, an 8-bit depth PNG, a depth of the wrong size.
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let frame = root.join("examples/corridor.png");
    let base = |extra: &[&str]| {
        let mut c = bin();
        c.args([
            "infer",
            "--init",
            "random",
            "--backend",
            "cpu",
            "--state",
            "0,0,0.3,0,0,0",
            "--out",
            "/tmp/x",
        ])
        .arg("--image")
        .arg(&frame)
        .args(extra);
        c.output().unwrap()
    };
    let out = base(&["--depth", "d.png"]);
    assert!(
        !out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--intrinsics"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = base(&[
        "--depth",
        frame.to_str().unwrap(),
        "--intrinsics",
        "200,200,111.5,111.5",
    ]);
    assert!(
        !out.status.success() && String::from_utf8_lossy(&out.stderr).contains("16-bit"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let dir = std::env::temp_dir().join(format!("ed-depth-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let small = dir.join("small.png");
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(32, 32, image::Luma([1000]))
        .save(&small)
        .unwrap();
    let out = base(&[
        "--depth",
        small.to_str().unwrap(),
        "--intrinsics",
        "200,200,111.5,111.5",
    ]);
    assert!(
        !out.status.success()
            && String::from_utf8_lossy(&out.stderr).contains("32x32 but the frame is 224x224"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = base(&[
        "--depth",
        small.to_str().unwrap(),
        "--intrinsics",
        "nan,200,111.5,111.5",
    ]);
    assert!(
        !out.status.success() && String::from_utf8_lossy(&out.stderr).contains("finite"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// README's main job, verbatim apart from the output folder: the shipped weights draw every
/// candidate from the robot into the gate's low passage (the goal cell given), and one of
/// them is selected.
#[test]
fn the_main_job_on_the_default_weights_draws_paths_into_the_passage() {
    main_job("weights/default.safetensors", "gpu", 2, Some(5));
}

/// README's main job as written (the method's K = 4 x 20 steps), on the native CPU backend
/// that `auto` picks on a machine without a GPU.
#[test]
fn the_main_job_at_the_methods_defaults_on_the_native_cpu_backend() {
    main_job("weights/default.safetensors", "cpu", 4, Some(20));
}

/// README's fast setting: the distilled weights sample in their own 4 steps when --steps
/// is not given, and their paths still end in the passage.
#[test]
fn the_fast_setting_samples_in_the_distilled_weights_own_four_steps() {
    main_job("weights/fast.safetensors", "cpu", 4, None);
    // Another count works but says it is outside what the weights were made for.
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = std::env::temp_dir().join(format!("ed-fast-steps-{}", std::process::id()));
    let run = bin()
        .current_dir(&root)
        .args([
            "infer",
            "--weights",
            "weights/fast.safetensors",
            "--backend",
            "cpu",
        ])
        .args([
            "--image",
            "examples/gate_ugv.png",
            "--state",
            "0,0,0.3,0,0,0",
        ])
        .args(["--candidates", "1", "--steps", "2", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    assert!(
        stderr.contains("distilled to sample in 4 DDIM steps; 2 steps"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&out);
}

/// `steps`: None leaves --steps out (the weights' own count: 20, or a distilled file's).
fn main_job(weights: &str, backend: &str, candidates: usize, steps: Option<usize>) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = std::env::temp_dir().join(format!("ed-main-job-{backend}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let status = bin()
        .current_dir(&root)
        .args(["infer", "--weights", weights, "--backend", backend])
        .args([
            "--image",
            "examples/gate_ugv.png",
            "--depth",
            "examples/gate_ugv_depth.png",
        ])
        .args(["--intrinsics", "159.9526,159.9526,111.5,111.5"])
        .args([
            "--state",
            "0.0395,-0.0780,0.2718,0.0067,0.0749,-0.0501",
            "--embodiment",
            "ugv",
        ])
        .args(["--goal", "19,29", "--candidates", &candidates.to_string()])
        .args(
            steps
                .map(|n| ["--steps".to_string(), n.to_string()])
                .into_iter()
                .flatten(),
        )
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&status.stderr);
    assert!(status.status.success(), "{stderr}");
    assert!(
        !stderr.contains("RANDOM"),
        "trained weights are not labelled random: {stderr}"
    );
    assert!(
        stderr.contains("backend: ")
            && stderr.contains(if backend == "cpu" {
                "native CPU backend"
            } else {
                "GPU"
            }),
        "the backend and why: {stderr}"
    );
    assert!(
        !stderr.contains("distilled"),
        "no step-count warning: {stderr}"
    );
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("prediction.json")).unwrap())
            .unwrap();
    let own_steps = if weights.contains("fast") { 4 } else { 20 };
    assert_eq!(
        doc["options"]["steps"],
        steps.unwrap_or(own_steps),
        "{}",
        doc["options"]
    );
    let paths = doc["waypoints_map"].as_array().unwrap();
    assert_eq!(paths.len(), candidates);
    for (k, p) in paths.iter().enumerate() {
        let p = p
            .as_array()
            .unwrap_or_else(|| panic!("candidate {k} draws no path: {}", doc["waypoints_map"]));
        let first = (p[0][0].as_f64().unwrap(), p[0][1].as_f64().unwrap());
        let last = (
            p[p.len() - 1][0].as_f64().unwrap(),
            p[p.len() - 1][1].as_f64().unwrap(),
        );
        assert!(
            first.1 > 50.0,
            "candidate {k} starts at the robot (bottom of the map): {first:?}"
        );
        assert!(
            ((last.0 - 19.0).powi(2) + (last.1 - 29.0).powi(2)).sqrt() < 4.0,
            "candidate {k} ends at {last:?}, not in the passage (19, 29)"
        );
    }
    assert!(
        doc["path_plan"]["selected"].as_u64().is_some(),
        "{}",
        doc["path_plan"]
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn tune_writes_a_table_that_infer_uses_without_changing_the_output() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = std::env::temp_dir().join(format!("ed-tune-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let table = dir.join("tuning.json");
    let tuned = bin()
        .args([
            "tune",
            "--init",
            "random",
            "--preset",
            "tiny",
            "--candidates",
            "1",
            "--steps",
            "1",
        ])
        .arg("--out")
        .arg(&table)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&tuned.stdout);
    assert!(
        tuned.status.success(),
        "{}",
        String::from_utf8_lossy(&tuned.stderr)
    );
    assert!(
        stdout.contains("problems tuned") && stdout.contains("conv2d") && stdout.contains("matmul"),
        "{stdout}"
    );
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&table).unwrap()).unwrap();
    assert!(doc["choices"].as_array().unwrap().len() > 10, "{doc}");

    // The plan must run what the table says. Tilings give identical bits, so the output
    // cannot show it: the table is edited so that every problem gets a measured candidate
    // other than its default, and the plan's report of the tilings it recorded is checked.
    let mut edited = doc.clone();
    let mut want_with_table = std::collections::BTreeSet::new();
    let mut want_default = std::collections::BTreeSet::new();
    for entry in edited["choices"].as_array_mut().unwrap() {
        let c = &mut entry[1];
        let baseline = c["baseline"].clone();
        let other = c["candidates"]
            .as_array()
            .unwrap()
            .iter()
            .map(|pair| pair[0].clone())
            .find(|t| *t != baseline)
            .expect("every problem measured more than one candidate");
        let tiling = |t: &serde_json::Value| {
            let f = |k: &str| t[k].as_u64().unwrap();
            let (m, n) = (
                f("threads_y") * f("per_thread_m"),
                f("threads_x") * f("per_thread_n"),
            );
            format!(
                "{} {m}x{n}x{} ({}x{} threads of {}x{})",
                c["kernel"].as_str().unwrap(),
                f("tile_k"),
                f("threads_x"),
                f("threads_y"),
                f("per_thread_m"),
                f("per_thread_n")
            )
        };
        want_with_table.insert(tiling(&other));
        want_default.insert(tiling(&baseline));
        c["chosen"] = other;
    }
    assert_ne!(want_with_table, want_default);
    let edited_table = dir.join("edited.json");
    std::fs::write(&edited_table, serde_json::to_string(&edited).unwrap()).unwrap();

    // The same inference with and without the table: the same bits, other tilings.
    let infer = |extra: &[&std::ffi::OsStr], out: &std::path::Path| {
        let o = bin()
            .args(extra)
            .args([
                "infer",
                "--init",
                "random",
                "--preset",
                "tiny",
                "--backend",
                "gpu",
                "--candidates",
                "1",
                "--steps",
                "1",
                "--seed",
                "3",
            ])
            .args(["--state", "0,0,0.3,0,0,0", "--goal", "30,10"])
            .arg("--image")
            .arg(root.join("examples/corridor.png"))
            .arg("--out")
            .arg(out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let doc: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("prediction.json")).unwrap())
                .unwrap();
        let tilings: std::collections::BTreeSet<String> = doc["gpu_plan"]["gemm_tilings"]
            .as_object()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        (
            doc["heatmaps"].clone(),
            doc["traversability"].clone(),
            tilings,
        )
    };
    let with_table = infer(
        &["--tuning-table".as_ref(), edited_table.as_os_str()],
        &dir.join("a"),
    );
    let without = infer(&[], &dir.join("b"));
    assert_eq!((&with_table.0, &with_table.1), (&without.0, &without.1));
    assert_eq!(
        with_table.2, want_with_table,
        "the plan did not run the table's tilings"
    );
    assert_eq!(
        without.2, want_default,
        "without a table, the default tilings"
    );

    // Not a table: an error that names the file and says how to make one.
    let junk = dir.join("junk.json");
    std::fs::write(&junk, "[]").unwrap();
    let o = bin()
        .arg("--tuning-table")
        .arg(&junk)
        .arg("adapter")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("junk.json") && err.contains("tune --out"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
