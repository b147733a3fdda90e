//! Fuzzing silences panics on its own thread only: a test panicking on another thread while
//! a fuzz run is under way still reaches the process's panic hook (its message is printed,
//! not lost). Its own binary, so that the recording hook below is the one fuzzing wraps.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use embodied_diffusion_fuzz::{fuzz, fuzz_dir, Target};

#[test]
fn other_threads_panics_reach_the_hook_while_fuzzing() {
    let seen = Arc::new(AtomicUsize::new(0));
    let recorder = seen.clone();
    std::panic::set_hook(Box::new(move |info| {
        if info.to_string().contains("a neighbouring test failed") {
            recorder.fetch_add(1, Ordering::SeqCst);
        }
    }));
    let fuzzing = std::thread::spawn(|| {
        let dir = fuzz_dir().join("corpus").join("args");
        fuzz(
            Target::Args,
            &dir,
            1,
            usize::MAX,
            Duration::from_secs(2),
            false,
        )
    });
    std::thread::sleep(Duration::from_millis(500));
    let neighbour = std::thread::spawn(|| panic!("a neighbouring test failed"));
    assert!(neighbour.join().is_err());
    let report = fuzzing.join().unwrap();
    assert!(report.executions > 0);
    assert_eq!(
        seen.load(Ordering::SeqCst),
        1,
        "the neighbour's panic never reached the hook while the fuzzer ran"
    );
}
