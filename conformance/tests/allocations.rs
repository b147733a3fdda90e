//! Record once, then run: after the first inference of a plan, `infer_into` on the native
//! CPU backend reuses the caller's vectors, gives `infer`'s result, and allocates the same
//! amount on every call (a steady state: nothing accumulates). A counting allocator (its
//! own test binary) checks it. Not yet zero: the GEMM crate (matrixmultiply) allocates its
//! packing buffers on every call, about 14k times per tiny-preset inference.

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

#[test]
fn infer_into_reuses_the_callers_vectors_in_a_steady_state() {
    let mut e = Engine::random(
        Preset::Tiny,
        2,
        &EngineOptions {
            backend: BackendChoice::Cpu,
            cpu: embodied_diffusion::native::NativeOptions { threads: 1 },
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
    let mut per_call = Vec::new();
    for seed in 0..5 {
        let before = ALLOCATIONS.load(Ordering::SeqCst);
        e.infer_into(&frame, &state, &InferOptions { seed, ..o.clone() }, &mut p)
            .unwrap();
        per_call.push(ALLOCATIONS.load(Ordering::SeqCst) - before);
    }
    eprintln!("allocations per inference after the first: {per_call:?}");
    let after: Vec<*const f32> = std::iter::once(p.traversability.as_ptr())
        .chain(p.heatmaps.iter().map(|h| h.as_ptr()))
        .collect();
    assert_eq!(pointers, after, "the caller's vectors were replaced");
    assert!(
        per_call.iter().all(|&n| n == per_call[0]),
        "allocations per inference changed from call to call: {per_call:?}"
    );
    let fresh = e
        .infer(
            &frame,
            &state,
            &InferOptions {
                seed: 4,
                ..o.clone()
            },
        )
        .unwrap();
    assert!(fresh.heatmaps == p.heatmaps && fresh.traversability == p.traversability);
}
