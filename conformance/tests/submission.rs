//! Non-blocking and async inference: `submit` returns at once, `try_collect` never blocks,
//! `collect` honours its deadline, `infer_async` never blocks its executor, and every path
//! gives `infer`'s result. The native backend's pool is held shut by a gate so that "not
//! ready yet" is certain, not a race.

use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use embodied_diffusion::model::network::{Network, Preset};
use embodied_diffusion::{
    BackendChoice, Engine, EngineOptions, Error, Frame, InferOptions, Prediction, RobotState,
    Runtime,
};

const STATE: RobotState<'static> = RobotState {
    pose: [0.0, 0.0, 0.3, 0.0, 0.02, 0.1],
    embodiment: "ugv",
};

fn options() -> InferOptions {
    InferOptions {
        candidates: 2,
        steps: 3,
        seed: 4,
        ..Default::default()
    }
}

fn rgb() -> Vec<u8> {
    (0..48 * 36 * 3).map(|i| (i * 37 % 251) as u8).collect()
}

fn engine(backend: BackendChoice) -> Engine {
    Engine::random(
        Preset::Tiny,
        3,
        &EngineOptions {
            backend,
            ..Default::default()
        },
    )
    .unwrap_or_else(|e| panic!("{e}"))
}

fn expected() -> Prediction {
    let rgb = rgb();
    engine(BackendChoice::Reference)
        .infer(&Frame::rgb8(48, 36, &rgb), &STATE, &options())
        .unwrap()
}

fn assert_same(got: &Prediction, want: &Prediction, what: &str) {
    assert_eq!(got.goal, want.goal, "{what}: goal");
    let diff = got
        .heatmaps
        .iter()
        .flatten()
        .zip(want.heatmaps.iter().flatten())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(
        got.heatmaps.len() == want.heatmaps.len() && diff < 1e-3,
        "{what}: heatmaps differ by {diff}"
    );
}

/// Holds every thread of a pool until opened (by the test, or by a watchdog after 60 s, so
/// that a call that blocks where it must not fails the test instead of hanging it).
#[derive(Default)]
struct Gate {
    open: Mutex<bool>,
    opened: Condvar,
}

impl Gate {
    fn hold(self: &Arc<Self>, pool: &rayon::ThreadPool) {
        *self.open.lock().unwrap() = false;
        let watchdog = self.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_secs(60));
            watchdog.open();
        });
        for _ in 0..pool.current_num_threads() {
            let gate = self.clone();
            pool.spawn(move || {
                let mut open = gate.open.lock().unwrap();
                while !*open {
                    open = gate.opened.wait(open).unwrap();
                }
            });
        }
    }

    fn open(&self) {
        *self.open.lock().unwrap() = true;
        self.opened.notify_all();
    }
}

/// A native engine on its own two-thread pool, and the pool.
fn gated_native() -> (Engine, Arc<rayon::ThreadPool>) {
    let pool = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap(),
    );
    let network = Network::random(Preset::Tiny, 3).unwrap();
    let engine = Engine::on_runtime(network, Runtime::Native(pool.clone()), "test pool");
    (engine, pool)
}

#[test]
fn native_submit_returns_at_once_and_collect_honours_its_deadline() {
    let want = expected();
    let rgb = rgb();
    let frame = Frame::rgb8(48, 36, &rgb);
    let (mut e, pool) = gated_native();
    // Build the plan first, so that the gated run below is the inference alone.
    e.infer(&frame, &STATE, &options()).unwrap();
    let gate = Arc::new(Gate::default());
    gate.hold(&pool);
    let pending = e.submit(&frame, &STATE, &options()).unwrap();
    let mut out = Prediction::default();
    assert!(
        !e.try_collect(&pending, &mut out).unwrap(),
        "ready while the pool is held"
    );
    let t0 = Instant::now();
    match e.collect(&pending, Duration::from_millis(30), &mut out) {
        Err(Error::Timeout { .. }) => {}
        other => panic!("expected a timeout, got {other:?}"),
    }
    assert!(t0.elapsed() >= Duration::from_millis(30));
    assert!(e.in_flight(), "a timed-out inference stays in flight");
    let busy = e.submit(&frame, &STATE, &options()).unwrap_err();
    assert!(busy.to_string().contains("in flight"), "{busy}");
    gate.open();
    e.collect(&pending, Duration::from_secs(60), &mut out)
        .unwrap();
    assert_same(&out, &want, "native submit/collect");
    assert!(!e.in_flight());
    let again = e.try_collect(&pending, &mut out).unwrap_err();
    assert!(again.to_string().contains("already collected"), "{again}");
}

#[test]
fn submit_and_collect_give_infer_s_result_on_every_backend() {
    let want = expected();
    let rgb = rgb();
    let frame = Frame::rgb8(48, 36, &rgb);
    for backend in [
        BackendChoice::Gpu,
        BackendChoice::Cpu,
        BackendChoice::Reference,
    ] {
        let mut e = engine(backend);
        let mut out = Prediction::default();
        for round in 0..2 {
            let pending = e.submit(&frame, &STATE, &options()).unwrap();
            let t0 = Instant::now();
            while !e.try_collect(&pending, &mut out).unwrap() {
                assert!(
                    t0.elapsed() < Duration::from_secs(120),
                    "{backend:?}: never ready"
                );
                std::thread::sleep(Duration::from_millis(1));
            }
            assert_same(
                &out,
                &want,
                &format!("{backend:?} try_collect round {round}"),
            );
            let pending = e.submit(&frame, &STATE, &options()).unwrap();
            // A tiny deadline may pass first; the inference then stays collectable.
            match e.collect(&pending, Duration::from_nanos(1), &mut out) {
                Ok(()) | Err(Error::Timeout { .. }) => {}
                Err(other) => panic!("{backend:?}: {other}"),
            }
            if e.in_flight() {
                e.collect(&pending, Duration::from_secs(120), &mut out)
                    .unwrap();
            }
            assert_same(&out, &want, &format!("{backend:?} collect round {round}"));
        }
        assert_eq!(
            e.plan_count(),
            usize::from(backend != BackendChoice::Reference)
        );
    }
}

#[test]
fn bad_collects_are_clear_errors() {
    let rgb = rgb();
    let frame = Frame::rgb8(48, 36, &rgb);
    let mut a = engine(BackendChoice::Cpu);
    let mut b = engine(BackendChoice::Cpu);
    let mut out = Prediction::default();
    let pending = a.submit(&frame, &STATE, &options()).unwrap();
    let zero = a
        .collect(&pending, Duration::ZERO, &mut out)
        .unwrap_err()
        .to_string();
    assert!(
        zero.contains("zero") && zero.contains("try_collect"),
        "{zero}"
    );
    let other = b.try_collect(&pending, &mut out).unwrap_err().to_string();
    assert!(other.contains("another engine"), "{other}");
    a.collect(&pending, Duration::from_secs(60), &mut out)
        .unwrap();
    // A bad frame is refused at submission and leaves nothing in flight.
    let short = &rgb[..100];
    assert!(a
        .submit(&Frame::rgb8(48, 36, short), &STATE, &options())
        .is_err());
    assert!(!a.in_flight());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn infer_async_gives_infer_s_result_under_tokio() {
    let want = expected();
    let rgb = rgb();
    for backend in [BackendChoice::Gpu, BackendChoice::Cpu] {
        let mut e = engine(backend);
        let rgb = rgb.clone();
        // On a tokio worker thread of its own (the future is Send).
        let got = tokio::spawn(async move {
            let frame = Frame::rgb8(48, 36, &rgb);
            let first = e.infer_async(&frame, &STATE, &options()).await.unwrap();
            let second = e.infer_async(&frame, &STATE, &options()).await.unwrap();
            assert_eq!(first.heatmaps, second.heatmaps);
            second
        })
        .await
        .unwrap();
        assert_same(&got, &want, &format!("{backend:?} infer_async"));
    }
}

/// On a single-threaded executor, a ticking task keeps running while the inference waits
/// on the (held) pool, and it is the ticker that opens the pool: were `infer_async` to
/// block its thread, only the gate's watchdog would open it, 60 s later, and the test fails.
#[tokio::test(flavor = "current_thread")]
async fn infer_async_never_blocks_its_executor() {
    let want = expected();
    let rgb = rgb();
    let (mut e, pool) = gated_native();
    let frame = Frame::rgb8(48, 36, &rgb);
    e.infer(&frame, &STATE, &options()).unwrap();
    let gate = Arc::new(Gate::default());
    gate.hold(&pool);
    let ticker = {
        let gate = gate.clone();
        tokio::spawn(async move {
            for _ in 0..5 {
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            gate.open();
            Instant::now()
        })
    };
    let started = Instant::now();
    let got = e.infer_async(&frame, &STATE, &options()).await.unwrap();
    let opened_at = ticker.await.unwrap();
    assert!(
        opened_at.duration_since(started) < Duration::from_secs(30),
        "the ticker was starved: infer_async blocked the executor"
    );
    assert_same(&got, &want, "infer_async on a current-thread executor");

    // A future dropped before it completes leaves its inference to be discarded by the
    // next submission, which then runs normally.
    gate.hold(&pool);
    let dropped = tokio::time::timeout(
        Duration::from_millis(20),
        e.infer_async(&frame, &STATE, &options()),
    )
    .await;
    assert!(dropped.is_err(), "completed while the pool is held");
    assert!(e.in_flight());
    gate.open();
    let after = e.infer(&frame, &STATE, &options()).unwrap();
    assert_same(&after, &want, "after a dropped future");
}
