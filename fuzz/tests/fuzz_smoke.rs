//! Every target replays its corpus and every recorded crash, then runs a fixed budget of
//! seeded mutations: no panic, no unbounded allocation (the capped allocator aborts), and
//! no input slower than a second.

use std::time::Duration;

use embodied_diffusion_fuzz::{
    fuzz, fuzz_dir, read_dir_inputs, CappedAllocator, QuietPanics, Target,
};

#[global_allocator]
static ALLOC: CappedAllocator = CappedAllocator;

fn check(target: Target, budget: usize) {
    let dir = fuzz_dir().join("corpus").join(target.name());
    let r = fuzz(
        target,
        &dir,
        0xED + target as u64,
        budget,
        Duration::from_secs(240),
        false,
    );
    let crashes: Vec<String> = r
        .crashes
        .iter()
        .map(|(input, msg)| {
            format!(
                "{msg} on {} bytes: {:?}",
                input.len(),
                &input[..input.len().min(64)]
            )
        })
        .collect();
    assert!(
        crashes.is_empty(),
        "{}: {} inputs panicked:\n{}",
        target.name(),
        crashes.len(),
        crashes.join("\n")
    );
    assert!(
        r.executions >= budget.min(1000),
        "{}: only {} executions",
        target.name(),
        r.executions
    );
    assert!(
        r.classes >= 3,
        "{}: the mutations reached only {} behaviours; the fuzzer is not exploring",
        target.name(),
        r.classes
    );
    assert!(
        r.slowest < Duration::from_secs(1),
        "{}: an input took {:?}",
        target.name(),
        r.slowest
    );
    eprintln!(
        "{}: {} executions, {} behaviours, slowest {:?}",
        target.name(),
        r.executions,
        r.classes,
        r.slowest
    );
}

#[test]
fn weights_loader_never_panics() {
    check(Target::Weights, 1500);
}

#[test]
fn vector_loader_never_panics() {
    check(Target::Vectors, 3000);
}

#[test]
fn frame_decoder_never_panics() {
    check(Target::Frame, 3000);
}

#[test]
fn depth_decoder_never_panics() {
    check(Target::Depth, 3000);
}

#[test]
fn argument_parsers_never_panic() {
    check(Target::Args, 5000);
}

/// The recorded crash inputs (`fuzz/crashes/<target>/`, see its README) stay errors. A
/// missing or empty folder fails: the regression set is part of the repository.
#[test]
fn recorded_crashes_are_errors_now() {
    let crashes = fuzz_dir().join("crashes");
    assert!(
        crashes.join("README.md").is_file(),
        "{} is missing: the crash regressions are part of the repository",
        crashes.display()
    );
    for t in Target::ALL {
        let inputs = read_dir_inputs(&crashes.join(t.name()));
        assert!(
            !inputs.is_empty(),
            "no crash regressions for {} in {}",
            t.name(),
            crashes.display()
        );
        let _quiet = QuietPanics::on_this_thread();
        for (path, input) in inputs {
            let r = std::panic::catch_unwind(|| t.run(&input));
            assert!(r.is_ok(), "{} panics again on {}", t.name(), path.display());
        }
    }
}
