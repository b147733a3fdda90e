//! The suites are fair: an oracle that plans on the true geometry, tracked by the same
//! controller as every policy, reaches the goal in every episode of the full suite's scene
//! families over seeds 0-9, both embodiments. When this fails, a scene, the collision model
//! or the controller is wrong, and no policy's success rate on those scenes means anything.

use std::path::Path;

use embodied_diffusion_eval::{run_suite, Outcome, Suite};

#[test]
fn the_oracle_reaches_every_goal_of_the_full_suites_scenes() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let suite = Suite::load(&root.join("suites/oracle.json")).unwrap();
    let full = Suite::load(&root.join("suites/full.json")).unwrap();
    // The oracle suite covers the full suite's families and seeds (and more seeds).
    for s in &full.scenarios {
        let o = suite.scenarios.iter().find(|o| o.kind == s.kind).unwrap();
        assert!(
            s.seeds.iter().all(|seed| o.seeds.contains(seed)),
            "{}",
            s.name
        );
    }
    assert_eq!(
        suite.settings, full.settings,
        "same loop settings as the full suite"
    );
    let results = run_suite(&suite, None, &mut |_, _, _| {}).unwrap();
    let oracle: Vec<_> = results
        .iter()
        .filter(|r| r.policy.starts_with("oracle"))
        .collect();
    assert_eq!(oracle.len(), 100);
    let failed: Vec<String> = oracle
        .iter()
        .filter(|r| r.outcome != Outcome::Success)
        .map(|r| {
            format!(
                "{} {} seed {}: {:?} (clearance {:.3} m)",
                r.embodiment, r.scenario, r.seed, r.outcome, r.min_clearance_m
            )
        })
        .collect();
    assert!(
        failed.is_empty(),
        "the oracle failed in {} episodes: {failed:#?}",
        failed.len()
    );
    // Not a trivial suite: the straight line fails in most gate scenes.
    let straight = results
        .iter()
        .filter(|r| r.policy == "straight line" && r.kind.contains("gate"))
        .filter(|r| r.outcome == Outcome::Success)
        .count();
    assert!(
        straight <= 10,
        "the straight line passed {straight} of 60 gate episodes"
    );
}
