//! Progress of long commands (eval, train, dataset, soak): indicatif's bar on a terminal;
//! where stderr is not one (CI logs, `nohup`, a pipe) the bar draws nothing, so a line
//! `done / total, rate, ETA` goes to stderr at a fixed interval instead, from a thread of
//! its own so that it comes even while one item takes longer than the interval.

use std::io::IsTerminal;
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Seconds between progress lines in a log.
pub(crate) const LOG_INTERVAL: Duration = Duration::from_secs(30);

/// Where log lines go (stderr; a test's buffer).
type Sink = Box<dyn FnMut(String) + Send>;

#[derive(Debug)]
struct State {
    done: u64,
    message: String,
    finished: bool,
}

/// A progress bar on a terminal, progress lines in a log.
pub(crate) struct Progress {
    bar: indicatif::ProgressBar,
    shared: Arc<(Mutex<State>, Condvar)>,
    ticker: Option<JoinHandle<()>>,
}

impl Progress {
    /// `total` items of `unit` ("episodes", "steps"), the bar drawn by `template`.
    pub(crate) fn new(total: u64, unit: &'static str, template: &str) -> Progress {
        let log: Option<Sink> = (!std::io::stderr().is_terminal())
            .then(|| Box::new(|l: String| eprintln!("{l}")) as Sink);
        Self::with_log(total, unit, template, log, LOG_INTERVAL)
    }

    fn with_log(
        total: u64,
        unit: &'static str,
        template: &str,
        log: Option<Sink>,
        interval: Duration,
    ) -> Progress {
        let bar = indicatif::ProgressBar::new(total);
        bar.set_style(indicatif::ProgressStyle::with_template(template).expect("valid template"));
        let shared = Arc::new((
            Mutex::new(State {
                done: 0,
                message: String::new(),
                finished: false,
            }),
            Condvar::new(),
        ));
        let ticker = log.map(|mut sink| {
            let shared = Arc::clone(&shared);
            std::thread::spawn(move || {
                let started = Instant::now();
                let (lock, wake) = &*shared;
                let mut state = lock.lock().unwrap_or_else(|e| e.into_inner());
                loop {
                    let (next, _) = wake
                        .wait_timeout(state, interval)
                        .unwrap_or_else(|e| e.into_inner());
                    state = next;
                    if state.finished {
                        break;
                    }
                    sink(line(
                        state.done,
                        total,
                        unit,
                        started.elapsed(),
                        &state.message,
                    ));
                }
            })
        });
        Progress {
            bar,
            shared,
            ticker,
        }
    }

    pub(crate) fn set_position(&self, done: u64) {
        self.bar.set_position(done);
        self.state().done = done;
    }

    pub(crate) fn set_message(&self, message: String) {
        self.state().message.clone_from(&message);
        self.bar.set_message(message);
    }

    /// Clears the bar and stops the log lines.
    pub(crate) fn finish_and_clear(&self) {
        self.bar.finish_and_clear();
        self.state().finished = true;
        self.shared.1.notify_all();
    }

    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.shared.0.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.finish_and_clear();
        if let Some(t) = self.ticker.take() {
            let _ = t.join();
        }
    }
}

/// `done / total unit (percent), rate per minute, ETA, last message`.
fn line(done: u64, total: u64, unit: &str, elapsed: Duration, message: &str) -> String {
    let secs = elapsed.as_secs_f64();
    let rate = done as f64 / secs.max(1e-9);
    let eta = if done == 0 {
        "ETA unknown".to_string()
    } else {
        format!("ETA {:.0} s", total.saturating_sub(done) as f64 / rate)
    };
    let percent = 100.0 * done as f64 / total.max(1) as f64;
    let mut s = format!(
        "progress: {done}/{total} {unit} ({percent:.0}%) after {secs:.0} s, {:.1} per minute, {eta}",
        60.0 * rate
    );
    if !message.is_empty() {
        s.push_str("; last: ");
        s.push_str(message);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_line_says_how_far_how_fast_and_how_long_to_go() {
        let l = line(
            30,
            120,
            "episodes",
            Duration::from_secs(60),
            "ugv G seed 3: Success",
        );
        assert_eq!(
            l,
            "progress: 30/120 episodes (25%) after 60 s, 30.0 per minute, ETA 180 s; last: ugv G seed 3: Success"
        );
        assert!(line(0, 5, "steps", Duration::from_secs(3), "").ends_with("ETA unknown"));
    }

    /// The ticker writes on its own clock and stops when the work finishes.
    #[test]
    fn the_log_ticker_runs_between_items_and_stops_at_the_end() {
        let lines = Arc::new(Mutex::new(Vec::new()));
        let into = Arc::clone(&lines);
        let sink: Sink = Box::new(move |l| into.lock().unwrap().push(l));
        let p = Progress::with_log(4, "steps", "{pos}", Some(sink), Duration::from_millis(20));
        p.set_position(1);
        std::thread::sleep(Duration::from_millis(110));
        let t = Instant::now();
        drop(p);
        assert!(
            t.elapsed() < Duration::from_millis(50),
            "the ticker did not stop"
        );
        let lines = lines.lock().unwrap().clone();
        assert!(lines.len() >= 2, "{lines:?}");
        assert!(
            lines.iter().all(|l| l.starts_with("progress: 1/4 steps")),
            "{lines:?}"
        );
        let quiet = Progress::with_log(4, "steps", "{pos}", None, Duration::from_millis(1));
        assert!(quiet.ticker.is_none());
    }
}
