//! The CI smoke suite end to end on the GPU (lavapipe in CI) with the shipped default
//! weights: every policy runs, the report, CSV and plots are written, and the policies
//! differ where they must (the input ablation changes the candidates, the first-candidate
//! baseline sees the same candidates as the method).

use std::path::Path;

use embodied_diffusion::{BackendChoice, Engine, EngineOptions};
use embodied_diffusion_eval::episode::Action;
use embodied_diffusion_eval::{report, run_suite, Outcome, Suite};

#[test]
fn smoke_suite_runs_end_to_end_on_the_default_weights() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let suite = Suite::load(&root.join("eval/suites/smoke.json")).unwrap();
    let weights = root.join("weights/default.safetensors");
    let mut engine = Engine::load(&weights, &EngineOptions { backend: BackendChoice::Gpu, ..Default::default() })
        .unwrap_or_else(|e| panic!("the smoke suite needs a GPU adapter (lavapipe: apt-get install mesa-vulkan-drivers) and {}: {e}", weights.display()));
    let t0 = std::time::Instant::now();
    let results = run_suite(&suite, Some(&mut engine), &mut |done, total, r| {
        eprintln!(
            "{done}/{total} {} {} {}: {:?} in {:.1} s",
            r.embodiment, r.scenario, r.policy, r.outcome, r.time_s
        )
    })
    .unwrap();
    eprintln!(
        "smoke suite: {} episodes in {:.0} s",
        results.len(),
        t0.elapsed().as_secs_f64()
    );
    assert_eq!(results.len(), suite.episode_count());

    let limit = suite.settings.time_limit_s.unwrap();
    for r in &results {
        assert!(
            r.time_s <= limit + 1e-3 && r.time_s > 0.0,
            "{} {}: time {}",
            r.embodiment,
            r.policy,
            r.time_s
        );
        assert!(
            r.min_clearance_m.is_finite()
                && (0.0..=1.0).contains(&r.safe_fraction)
                && r.path_length_m.is_finite()
        );
        // A plan every period, or sooner when the robot is done with its step, but never
        // sooner than `replan_when_idle_s` after the last frame.
        let gap = suite
            .settings
            .replan_when_idle_s
            .unwrap_or(suite.settings.planning_period_s);
        assert!(
            r.replans >= 1 && r.replans <= (limit / gap).ceil() as usize,
            "{}: {} replans",
            r.policy,
            r.replans
        );
        assert_eq!(
            r.mean_inference_ms.is_some(),
            r.group != "baseline" || r.policy == "first candidate",
            "{}",
            r.policy
        );
        if r.outcome == Outcome::Collision {
            assert!(r.min_clearance_m < 0.25);
        }
        // The replan log: one entry per replan, the scans are the replans without a usable
        // path, and every diffusion candidate (K = 2) is accounted for.
        assert_eq!(r.replan_log.len(), r.replans, "{}", r.policy);
        let scans = r
            .replan_log
            .iter()
            .filter(|p| p.action == Action::Scan)
            .count();
        assert_eq!(scans, r.no_path, "{}", r.policy);
        // The geometric baseline's K = 2 arcs go through the same lifting, without inference.
        let k = if r.mean_inference_ms.is_some() || r.policy == "geometric" {
            2
        } else {
            0
        };
        assert!(r.replan_log.iter().all(|p| p.candidates.len() == k));
    }
    for e in ["ugv", "uav"] {
        let get = |p: &str| {
            results
                .iter()
                .find(|r| r.embodiment == e && r.policy == p)
                .unwrap()
        };
        let (method, first, ablated) =
            (get("diffusion"), get("first candidate"), get("no T input"));
        // Same seed and options at the first planning step: the same candidates.
        assert_eq!(
            method.snapshots[0].candidates, first.snapshots[0].candidates,
            "{e}: first candidate saw other candidates"
        );
        assert!(
            !method.snapshots[0].candidates.is_empty(),
            "{e}: the method lifted no candidate to 3D"
        );
        // Zeroing the traversability input changes what the UNet draws.
        assert_ne!(
            method.snapshots[0].candidates, ablated.snapshots[0].candidates,
            "{e}: the T ablation changed nothing"
        );
    }

    let out = std::env::temp_dir().join(format!("ed-eval-smoke-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    report::write_all(&out, &suite, &results, "smoke test").unwrap();
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for p in &suite.policies {
        assert!(
            md.contains(&format!("| {} |", p.name)),
            "report.md lacks policy {}",
            p.name
        );
    }
    assert!(md.contains("## ugv") && md.contains("## uav") && md.contains("Safe_min"));
    let csv = std::fs::read_to_string(out.join("episodes.csv")).unwrap();
    assert_eq!(csv.lines().count(), results.len() + 1);
    let replans = std::fs::read_to_string(out.join("replans.csv")).unwrap();
    let rows: Vec<&str> = replans.lines().skip(1).collect();
    assert_eq!(rows.len(), results.iter().map(|r| r.replans).sum::<usize>());
    for (row, p) in rows.iter().zip(results.iter().flat_map(|r| &r.replan_log)) {
        let counts: usize = row
            .split(',')
            .skip(10)
            .take(4)
            .map(|c| c.parse::<usize>().unwrap())
            .sum();
        assert_eq!(counts, p.candidates.len(), "{row}");
        let columns: Vec<&str> = row.split(',').collect();
        assert_eq!(columns[16], p.action.name(), "{row}");
        // A followed path moves the body at least min_path_m; a scan follows none.
        match columns[17] {
            "" => assert_eq!(p.action, Action::Scan, "{row}"),
            m => {
                assert_ne!(p.action, Action::Scan, "{row}");
                let m: f32 = m.parse().unwrap();
                assert!(m >= suite.settings.min_path_m - 5e-4, "{row}");
            }
        }
    }
    for r in &results {
        let png = out.join("plots").join(format!(
            "{}_{}_{}_{}.png",
            r.embodiment,
            report::slug(&r.scenario),
            r.seed,
            report::slug(&r.policy)
        ));
        let img = image::open(&png)
            .unwrap_or_else(|e| panic!("{}: {e}", png.display()))
            .to_rgb8();
        // The trajectory is drawn in red (where the robot moved: in two planning steps a
        // robot that first turns to look at unseen space may not).
        assert!(
            r.path_length_m < 0.05 || img.pixels().any(|p| p.0 == [220, 30, 30]),
            "{}: no trajectory drawn",
            png.display()
        );
    }
    let _ = std::fs::remove_dir_all(&out);
}
