//! Runs PyTorch conformance vectors on a backend and compares.

use std::path::PathBuf;

use embodied_diffusion::Runtime;
use embodied_diffusion::{BackendChoice, EngineOptions};
use embodied_diffusion_conformance::vectors;

use crate::error::{CliError, Result};
use crate::options::with_backend;

pub(crate) fn run(files: &[PathBuf], backend: BackendChoice, base: &EngineOptions) -> Result<()> {
    let (target, selection) = Runtime::open(&with_backend(base, backend))?;
    eprintln!("backend: {selection}");
    let (mut passed, mut failed) = (0usize, 0usize);
    for f in files {
        match vectors::run_file(&target, f) {
            Ok(report) => {
                for c in &report.checks {
                    let ok = c.passed();
                    if ok {
                        passed += 1
                    } else {
                        failed += 1
                    }
                    println!(
                        "{} {} [{}] {}: rel L2 {:.3e}, max abs {:.3e} (tolerance {:e}){}",
                        if ok { "PASS" } else { "FAIL" },
                        f.display(),
                        report.module,
                        c.name,
                        c.rel_l2,
                        c.max_abs,
                        c.tolerance,
                        if c.non_finite > 0 {
                            format!(", {} non-finite", c.non_finite)
                        } else {
                            String::new()
                        }
                    );
                }
            }
            Err(e) => {
                failed += 1;
                println!("FAIL {}: {e}", f.display());
            }
        }
    }
    println!("{passed} passed, {failed} failed");
    if failed > 0 {
        return Err(CliError::Check(format!(
            "{failed} of {} conformance checks failed",
            passed + failed
        )));
    }
    Ok(())
}
