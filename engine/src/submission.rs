//! Inference in flight: the handle [`crate::Engine::submit`] returns and the completion of a
//! native-backend run on its thread pool (the async calls: `infer_async.rs`).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::task::Waker;
use std::time::Duration;

use web_time::Instant;

/// An inference submitted with [`crate::Engine::submit`]: pass it to
/// [`crate::Engine::try_collect`] or [`crate::Engine::collect`] of the same engine. An engine has at most one in flight.
#[derive(Debug, PartialEq, Eq)]
#[must_use = "an inference in flight must be collected before the engine accepts the next"]
pub struct Pending {
    pub(crate) engine: u64,
    pub(crate) id: u64,
}

/// A process-wide engine number, so that a handle from another engine is recognised.
pub(crate) fn next_engine_id() -> u64 {
    static NEXT: AtomicU64 = AtomicU64::new(1);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

/// The end of a run on another thread: a flag with a condition variable (blocking
/// collects) and a waker (async collects). Made once per engine and reused.
#[derive(Default)]
pub(crate) struct Completion {
    state: Mutex<CompletionState>,
    done: Condvar,
}

#[derive(Default)]
struct CompletionState {
    /// Set when the run ends: `Err` holds a panic's message.
    outcome: Option<std::result::Result<(), String>>,
    waker: Option<Waker>,
}

impl Completion {
    fn state(&self) -> MutexGuard<'_, CompletionState> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Marks a new run as started.
    pub(crate) fn start(&self) {
        let mut s = self.state();
        s.outcome = None;
        s.waker = None;
    }

    /// Records the run's end and wakes whoever waits.
    pub(crate) fn finish(&self, outcome: std::result::Result<(), String>) {
        let waker = {
            let mut s = self.state();
            s.outcome = Some(outcome);
            s.waker.take()
        };
        self.done.notify_all();
        if let Some(w) = waker {
            w.wake();
        }
    }

    /// Whether the run has ended; registers `waker` to be woken when it does.
    pub(crate) fn poll(&self, waker: Option<&Waker>) -> bool {
        let mut s = self.state();
        if s.outcome.is_some() {
            return true;
        }
        if let Some(w) = waker {
            s.waker = Some(w.clone());
        }
        false
    }

    /// Blocks until the run ends or `timeout` passes (`None`: no limit); whether it ended.
    pub(crate) fn wait(&self, timeout: Option<Duration>) -> bool {
        let mut s = self.state();
        let deadline = timeout.map(|t| Instant::now() + t);
        while s.outcome.is_none() {
            s = match deadline {
                None => self.done.wait(s).unwrap_or_else(|p| p.into_inner()),
                Some(d) => {
                    let left = d.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        return false;
                    }
                    self.done
                        .wait_timeout(s, left)
                        .unwrap_or_else(|p| p.into_inner())
                        .0
                }
            };
        }
        true
    }

    /// The ended run's outcome (`None` while it runs).
    pub(crate) fn outcome(&self) -> Option<std::result::Result<(), String>> {
        self.state().outcome.clone()
    }
}
