//! Helpers for the criterion benchmarks: a plan that repeats one op on fixed random inputs.

use std::sync::Arc;

use embodied_diffusion::gpu::{GpuContext, GpuOptions, Graph, Plan, TensorId};
use embodied_diffusion::Result;

/// The adapter for benchmarks (`ED_ADAPTER` picks one by name); panics without one.
pub fn gpu() -> Arc<GpuContext> {
    let options = GpuOptions { adapter_name: std::env::var("ED_ADAPTER").ok(), backends: None };
    let ctx = GpuContext::new(&options).unwrap_or_else(|e| panic!("benchmarks need a GPU adapter: {e}"));
    eprintln!("benchmark adapter: {}", ctx.report);
    ctx
}

/// A plan running `op` `reps` times on the same inputs (only the last result is read back,
/// so the readback is amortised), with the inputs written once.
pub fn repeated_plan(
    ctx: &Arc<GpuContext>,
    inputs: &[(&str, Vec<usize>)],
    reps: usize,
    op: impl Fn(&mut Graph, &[TensorId]) -> Result<TensorId>,
) -> Plan {
    let mut g = Graph::new(ctx);
    let ids: Vec<TensorId> = inputs.iter().map(|(n, s)| g.input(n, s)).collect();
    let mut last = None;
    for _ in 0..reps {
        last = Some(op(&mut g, &ids).expect("recording the benchmark op"));
    }
    g.output(last.expect("reps > 0")).unwrap();
    let mut plan = g.build().expect("building the benchmark plan");
    for ((_, shape), id) in inputs.iter().zip(&ids) {
        let n: usize = shape.iter().product();
        let data: Vec<f32> = (0..n).map(|i| embodied_diffusion::rng::normal(1, 0, i as u32)).collect();
        plan.write(*id, &data).unwrap();
    }
    plan
}
