//! `embodied-diffusion-fuzz [TARGET...] --seconds N`: fuzzes each target (default: all) for
//! a time budget, adds new behaviours to `fuzz/corpus/<target>/`, writes panicking inputs
//! to `fuzz/crashes/<target>/` and exits non-zero if there were any.

use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use embodied_diffusion_fuzz::{fuzz, fuzz_dir, hash, CappedAllocator, Target};

#[global_allocator]
static ALLOC: CappedAllocator = CappedAllocator;

#[derive(Parser)]
#[command(about = "Mutation fuzzing of the loaders and input glue (stable Rust)")]
struct Args {
    /// Targets: weights, vectors, frame, depth, args (default: all).
    targets: Vec<String>,
    /// Time budget per target.
    #[arg(long, default_value_t = 60)]
    seconds: u64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Do not add new behaviours to the corpus.
    #[arg(long)]
    no_save: bool,
}

fn main() -> ExitCode {
    let a = Args::parse();
    let targets: Vec<Target> = if a.targets.is_empty() {
        Target::ALL.to_vec()
    } else {
        match a
            .targets
            .iter()
            .map(|t| {
                Target::parse(t).ok_or_else(|| {
                    format!("unknown target `{t}`; known: weights, vectors, frame, depth, args")
                })
            })
            .collect::<Result<_, _>>()
        {
            Ok(t) => t,
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(2);
            }
        }
    };
    let mut failed = false;
    for t in targets {
        let dir = fuzz_dir().join("corpus").join(t.name());
        let r = fuzz(
            t,
            &dir,
            a.seed,
            usize::MAX,
            Duration::from_secs(a.seconds),
            !a.no_save,
        );
        println!(
            "{}: {} executions in {} s, {} behaviours, {} new corpus entries, slowest input {:.1} ms, {} crashes",
            t.name(), r.executions, a.seconds, r.classes, r.new_corpus, r.slowest.as_secs_f64() * 1e3, r.crashes.len()
        );
        for (input, msg) in &r.crashes {
            let dir = fuzz_dir().join("crashes").join(t.name());
            let _ = std::fs::create_dir_all(&dir);
            let path = dir.join(format!("{:016x}", hash(input)));
            let _ = std::fs::write(&path, input);
            println!("  panic: {msg} -> {}", path.display());
            failed = true;
        }
    }
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
