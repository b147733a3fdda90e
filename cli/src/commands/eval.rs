//! `eval`: closed-loop navigation suites.

use std::path::PathBuf;

use embodied_diffusion::{BackendChoice, Engine, EngineOptions};

use crate::error::{CliError, Result};
use crate::options::{announce, with_backend};

#[derive(clap::Args)]
pub(crate) struct EvalArgs {
    /// Suite file (JSON; eval/suites/smoke.json, eval/suites/full.json or your own).
    #[arg(long)]
    suite: PathBuf,
    /// Weights for the diffusion policies (default: weights/default.safetensors).
    #[arg(long)]
    weights: Option<PathBuf>,
    #[arg(long, value_parser = BackendChoice::parse, default_value = "auto")]
    backend: BackendChoice,
    /// Output folder: report.md, episodes.csv, replans.csv, plots/*.png.
    #[arg(long)]
    out: PathBuf,
}

pub(crate) fn run(a: &EvalArgs, base: &EngineOptions) -> Result<()> {
    use embodied_diffusion_eval::{report, run_suite, Suite};
    let suite = Suite::load(&a.suite)?;
    let mut engine = if suite.needs_engine() {
        let path = a
            .weights
            .clone()
            .unwrap_or_else(|| PathBuf::from("weights/default.safetensors"));
        let e = Engine::load(&path, &with_backend(base, a.backend))
            .map_err(|e| CliError::file(path.display(), e))?;
        announce(&e);
        for p in &suite.policies {
            if let embodied_diffusion_eval::policy::PolicyKind::Diffusion { steps, .. } = p.kind {
                if let Some(w) = e.network().config.steps_warning(steps) {
                    eprintln!("warning: policy `{}`: {w}", p.name);
                }
            }
        }
        eprintln!(
            "suite `{}`: {} episodes, weights {} on {}",
            suite.name,
            suite.episode_count(),
            path.display(),
            e.backend_name()
        );
        Some((e, path))
    } else {
        eprintln!(
            "suite `{}`: {} episodes (no diffusion policy)",
            suite.name,
            suite.episode_count()
        );
        None
    };
    let bar = crate::progress::Progress::new(
        suite.episode_count() as u64,
        "episodes",
        "{bar:30} {pos}/{len} episodes {msg} [{elapsed_precise}, ETA {eta}]",
    );
    let started = std::time::Instant::now();
    let results = run_suite(
        &suite,
        engine.as_mut().map(|(e, _)| e),
        &mut |done, _, r| {
            bar.set_position(done as u64);
            bar.set_message(format!(
                "{} {} seed {} {}: {:?}",
                r.embodiment, r.scenario, r.seed, r.policy, r.outcome
            ));
        },
    )?;
    bar.finish_and_clear();
    let header = match &engine {
        Some((e, path)) => format!(
            "Weights `{}` on {}; {} episodes in {:.0} s wall time.",
            path.display(),
            e.backend_name(),
            results.len(),
            started.elapsed().as_secs_f64()
        ),
        None => format!(
            "{} episodes in {:.0} s wall time.",
            results.len(),
            started.elapsed().as_secs_f64()
        ),
    };
    report::write_all(&a.out, &suite, &results, &header)?;
    println!(
        "{} episodes -> {}",
        results.len(),
        a.out.join("report.md").display()
    );
    Ok(())
}
