//! Device faults and concurrent use of the public engine.

use std::sync::{mpsc, Arc, Mutex};
use std::time::Duration;

use embodied_diffusion::model::network::Preset;
use embodied_diffusion::{
    BackendChoice, Engine, EngineOptions, Error, Frame, InferOptions, Prediction, RobotState,
};

const STATE: RobotState<'static> = RobotState {
    pose: [0.0, 0.0, 0.3, 0.0, 0.03, -0.1],
    embodiment: "ugv",
};

fn rgb() -> Vec<u8> {
    (0..24 * 24 * 3).map(|i| (i * 53 % 253) as u8).collect()
}

fn gpu_engine(seed: u32) -> Engine {
    Engine::random(
        Preset::Tiny,
        seed,
        &EngineOptions {
            backend: BackendChoice::Gpu,
            ..Default::default()
        },
    )
    .unwrap_or_else(|e| panic!("robustness tests need a GPU adapter: {e}"))
}

fn infer(e: &mut Engine, seed: u32) -> Prediction {
    let rgb = rgb();
    e.infer(
        &Frame::rgb8(24, 24, &rgb),
        &STATE,
        &InferOptions {
            candidates: 2,
            steps: 1,
            seed,
            ..Default::default()
        },
    )
    .unwrap()
}

/// Runs `f` on its own thread; fails instead of hanging if it does not finish in time.
fn within<T: Send + 'static>(
    what: &str,
    limit: Duration,
    f: impl FnOnce() -> T + Send + 'static,
) -> T {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    rx.recv_timeout(limit)
        .unwrap_or_else(|_| panic!("{what} did not finish within {limit:?}: deadlock or hang"))
}

#[test]
fn a_lost_device_is_an_error_and_a_rebuilt_engine_serves_again() {
    within("device loss", Duration::from_secs(600), || {
        let mut e = gpu_engine(4);
        let before = infer(&mut e, 1);
        e.force_device_loss();
        let rgb = rgb();
        let frame = Frame::rgb8(24, 24, &rgb);
        let o = InferOptions {
            candidates: 2,
            steps: 1,
            seed: 1,
            ..Default::default()
        };
        for attempt in 0..2 {
            match e.infer(&frame, &STATE, &o) {
                Err(Error::DeviceLost(m)) => assert!(Error::DeviceLost(m)
                    .to_string()
                    .contains("rebuild the engine")),
                other => panic!(
                    "attempt {attempt} after the device loss: expected DeviceLost, got {:?}",
                    other.map(|p| p.heatmaps.len())
                ),
            }
        }
        // A new plan on the lost device fails the same way.
        let other_size = vec![0u8; 16 * 16 * 3];
        assert!(matches!(
            e.infer(&Frame::rgb8(16, 16, &other_size), &STATE, &o),
            Err(Error::DeviceLost(_))
        ));
        let mut rebuilt = gpu_engine(4);
        assert_eq!(
            infer(&mut rebuilt, 1).heatmaps,
            before.heatmaps,
            "the rebuilt engine must reproduce the result"
        );
    });
}

#[test]
fn engines_owned_by_threads_agree_with_one_engine() {
    let want: Vec<Vec<Vec<f32>>> = {
        let mut e = gpu_engine(8);
        (0..3).map(|s| infer(&mut e, s).heatmaps).collect()
    };
    let got = within("threads owning engines", Duration::from_secs(900), || {
        let handles: Vec<_> = (0..3u32)
            .map(|t| {
                std::thread::spawn(move || {
                    let mut e = gpu_engine(8);
                    // Each thread runs the seeds in its own order.
                    (0..3)
                        .map(|k| {
                            let s = (k + t) % 3;
                            (s, infer(&mut e, s).heatmaps)
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("worker panicked"))
            .collect::<Vec<_>>()
    });
    for (t, runs) in got.iter().enumerate() {
        for (s, h) in runs {
            assert_eq!(
                h, &want[*s as usize],
                "thread {t}, seed {s}: an engine of its own must give the same result"
            );
        }
    }
}

#[test]
fn one_engine_shared_behind_a_mutex_is_deterministic() {
    let shared = Arc::new(Mutex::new(gpu_engine(9)));
    let want: Vec<Vec<Vec<f32>>> = (0..2)
        .map(|s| infer(&mut shared.lock().unwrap(), s).heatmaps)
        .collect();
    let s2 = shared.clone();
    let got = within(
        "threads sharing an engine",
        Duration::from_secs(900),
        move || {
            let handles: Vec<_> = (0..4u32)
                .map(|t| {
                    let e = s2.clone();
                    std::thread::spawn(move || {
                        (0..2)
                            .map(|k| {
                                let s = (k + t) % 2;
                                (s, infer(&mut e.lock().unwrap(), s).heatmaps)
                            })
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("worker panicked"))
                .collect::<Vec<_>>()
        },
    );
    for runs in &got {
        for (s, h) in runs {
            assert_eq!(
                h, &want[*s as usize],
                "seed {s}: interleaving must not change results"
            );
        }
    }
    assert_eq!(
        shared.lock().unwrap().plan_count(),
        1,
        "one plan serves every thread"
    );
}
