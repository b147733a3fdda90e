//! Record once, then run: after the first inference of a plan, `infer_into` on the native
//! CPU backend reuses the caller's vectors, gives `infer`'s result, and allocates nothing:
//! activations and scratch belong to the plan, GEMM packing space to each worker thread
//! (native/gemm.rs). A counting allocator (its own test binary) checks it, on one thread
//! and on a pool of two.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use embodied_diffusion::model::network::Preset;
use embodied_diffusion::{
    BackendChoice, Engine, EngineOptions, Frame, InferOptions, Prediction, RobotState,
};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// Allocations in each of five inferences after the first two, on `threads` threads; the
/// caller's vectors must stay the ones it passed and the result `infer`'s.
fn allocations_per_inference(threads: usize) -> Vec<usize> {
    let mut e = Engine::random(
        Preset::Tiny,
        2,
        &EngineOptions {
            backend: BackendChoice::Cpu,
            cpu: embodied_diffusion::native::NativeOptions { threads },
            ..Default::default()
        },
    )
    .unwrap();
    let rgb: Vec<u8> = (0..64 * 48 * 3).map(|i| (i * 31 % 251) as u8).collect();
    let frame = Frame::rgb8(64, 48, &rgb);
    let state = RobotState {
        pose: [0.0, 0.0, 0.3, 0.0, 0.05, 0.0],
        embodiment: "ugv",
    };
    let o = InferOptions {
        candidates: 3,
        steps: 2,
        ..Default::default()
    };
    let mut p = Prediction::default();
    e.infer_into(&frame, &state, &o, &mut p).unwrap();
    e.infer_into(&frame, &state, &o, &mut p).unwrap();
    let pointers: Vec<*const f32> = std::iter::once(p.traversability.as_ptr())
        .chain(p.heatmaps.iter().map(|h| h.as_ptr()))
        .collect();
    let seeds: Vec<InferOptions> = (0..5)
        .map(|seed| InferOptions { seed, ..o.clone() })
        .collect();
    let mut per_call = Vec::with_capacity(seeds.len());
    for o in &seeds {
        let before = ALLOCATIONS.load(Ordering::SeqCst);
        e.infer_into(&frame, &state, o, &mut p).unwrap();
        per_call.push(ALLOCATIONS.load(Ordering::SeqCst) - before);
    }
    let after: Vec<*const f32> = std::iter::once(p.traversability.as_ptr())
        .chain(p.heatmaps.iter().map(|h| h.as_ptr()))
        .collect();
    assert_eq!(pointers, after, "the caller's vectors were replaced");
    let fresh = e.infer(&frame, &state, &seeds[4]).unwrap();
    assert!(fresh.heatmaps == p.heatmaps && fresh.traversability == p.traversability);
    per_call
}

// One test: the counter is global, and tests in one binary run in parallel.
#[test]
fn inferences_after_the_first_allocate_nothing() {
    for threads in [1, 2] {
        let per_call = allocations_per_inference(threads);
        eprintln!("{threads} thread(s): allocations per inference after the first: {per_call:?}");
        assert!(
            per_call.iter().all(|&n| n == 0),
            "{threads} thread(s): inferences after the first allocated: {per_call:?}"
        );
    }
}
