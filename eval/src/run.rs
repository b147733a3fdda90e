//! Running a suite: every embodiment, scenario, seed and policy, one episode each.

use embodied_diffusion::Engine;
use embodied_diffusion_scenes::SceneKind;

use crate::episode::{run_episode, EpisodeResult};
use crate::suite::Suite;
use crate::world::Scenario;
use crate::Error;

/// Runs every episode of a suite; `progress` hears about each as it finishes.
pub fn run_suite(
    suite: &Suite,
    mut engine: Option<&mut Engine>,
    progress: &mut dyn FnMut(usize, usize, &EpisodeResult),
) -> Result<Vec<EpisodeResult>, Error> {
    if suite.needs_engine() && engine.is_none() {
        return Err(Error(format!(
            "suite `{}` runs the diffusion planner: pass --weights FILE (or --random-weights)",
            suite.name
        )));
    }
    let total = suite.episode_count();
    let mut results = Vec::with_capacity(total);
    for e in &suite.embodiments {
        for spec in &suite.scenarios {
            let kind = SceneKind::parse(&spec.kind).expect("validated");
            for &seed in &spec.seeds {
                let scenario = Scenario::new(&spec.name, kind, seed, e)?;
                for p in &suite.policies {
                    let r = run_episode(&scenario, p, engine.as_deref_mut(), &suite.settings)
                        .map_err(|err| {
                            Error(format!(
                                "{e} {} seed {seed}, policy `{}`: {}",
                                spec.name, p.name, err.0
                            ))
                        })?;
                    progress(results.len() + 1, total, &r);
                    results.push(r);
                }
            }
        }
    }
    Ok(results)
}
