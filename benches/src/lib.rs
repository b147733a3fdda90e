//! Helpers for the criterion benchmarks: a plan that repeats one op on fixed random inputs.

use std::sync::Arc;

use embodied_diffusion::gpu::{GpuContext, GpuOptions, GpuPlan, Graph, TensorId, Tuning};
use embodied_diffusion::Result;

/// Options for benchmarks: `ED_ADAPTER` picks an adapter by name, `ED_TUNING=measure`
/// tunes the GEMM tilings at plan build (default: the adapter's default tiling), and
/// `ED_TUNING_TABLE` loads a table saved by `bench-report --save-tuning` or `tune`.
pub fn gpu_options() -> GpuOptions {
    let tuning = match std::env::var("ED_TUNING").as_deref() {
        Ok("measure") => Tuning::Measure,
        _ => Tuning::Default,
    };
    GpuOptions {
        adapter_name: std::env::var("ED_ADAPTER").ok(),
        backends: None,
        tuning,
        tuning_table: std::env::var_os("ED_TUNING_TABLE").map(Into::into),
        ..Default::default()
    }
}

/// The adapter for benchmarks (see [`gpu_options`]); panics without one.
pub fn gpu() -> Arc<GpuContext> {
    let options = gpu_options();
    let ctx =
        GpuContext::new(&options).unwrap_or_else(|e| panic!("benchmarks need a GPU adapter: {e}"));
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
) -> GpuPlan {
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
        let data: Vec<f32> = (0..n)
            .map(|i| embodied_diffusion::rng::normal(1, 0, i as u32))
            .collect();
        plan.write(*id, &data).unwrap();
    }
    plan
}

/// What the adapter reaches on FMAs and on a plain copy (`shaders/peak.wgsl`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceLimits {
    /// FLOP/s of `fma_peak` (8 independent vec4 FMA chains per thread).
    pub fma_flops: f64,
    /// Bytes read plus written per second by `copy_peak`.
    pub copy_bytes_per_second: f64,
    /// Wall time of the timed runs the figures come from (submission and readback
    /// included, so the figures are lower bounds of the limits).
    pub fma_ms: f64,
    pub copy_ms: f64,
}

/// Runs `plan` until one run takes at least `target_ms`, doubling the work through
/// `reps`; returns (reps, best wall ms over 3 runs).
fn time_adaptive(
    mut make: impl FnMut(usize) -> Result<GpuPlan>,
    target_ms: f64,
) -> Result<(usize, f64)> {
    let mut reps = 1;
    loop {
        let mut plan = make(reps)?;
        plan.run()?;
        let best = (0..3)
            .map(|_| {
                let t0 = std::time::Instant::now();
                plan.run().map(|_| t0.elapsed().as_secs_f64() * 1e3)
            })
            .collect::<Result<Vec<f64>>>()?
            .into_iter()
            .fold(f64::INFINITY, f64::min);
        if best >= target_ms || reps >= 1 << 12 {
            return Ok((reps, best));
        }
        reps *= 2;
    }
}

/// Measures [`DeviceLimits`]: repeated dispatches in one submission until a run takes at
/// least 100 ms, so that submission and readback are a small share.
pub fn measure_limits(ctx: &Arc<GpuContext>) -> Result<DeviceLimits> {
    use embodied_diffusion::kernels::peak::{copy_peak, fma_peak};
    let (threads, iterations) = (1usize << 18, 256u32);
    let coefficients: Vec<f32> = [0.999f32, 0.999, 0.999, 0.999, 1e-4, 1e-4, 1e-4, 1e-4]
        .into_iter()
        .chain((0..56).map(|i| i as f32 * 0.01))
        .collect();
    let fma_plan = |reps: usize| -> Result<GpuPlan> {
        let mut g = Graph::new(ctx);
        let x = g.input("coefficients", &[coefficients.len()]);
        let mut last = None;
        for _ in 0..reps {
            last = Some(fma_peak(&mut g, &x, threads, iterations)?);
        }
        g.output(last.expect("reps > 0"))?;
        let mut plan = g.build()?;
        plan.write(x, &coefficients)?;
        Ok(plan)
    };
    let (fma_reps, fma_ms) = time_adaptive(fma_plan, 100.0)?;
    let fma_flops = embodied_diffusion::ops::fma_peak_flops(
        &embodied_diffusion::ops::fma_peak_params(threads, iterations, coefficients.len())?,
    ) as f64
        * fma_reps as f64
        / (fma_ms / 1e3);
    // 16 MiB per copy: past the last-level caches of current GPUs. Each rep copies the
    // previous copy; the last copy is read back, so its readback is in the timed run too
    // (amortised over the reps).
    let len = 1usize << 22;
    let copy_plan = |reps: usize| -> Result<GpuPlan> {
        let mut g = Graph::new(ctx);
        let x = g.input("x", &[len]);
        let mut cur = x;
        for _ in 0..reps {
            cur = copy_peak(&mut g, &cur)?;
        }
        g.output(cur)?;
        let mut plan = g.build()?;
        plan.write(x, &vec![1.0; len])?;
        Ok(plan)
    };
    let (copy_reps, copy_ms) = time_adaptive(copy_plan, 100.0)?;
    let copy_bytes_per_second = (8 * len) as f64 * copy_reps as f64 / (copy_ms / 1e3);
    Ok(DeviceLimits {
        fma_flops,
        copy_bytes_per_second,
        fma_ms,
        copy_ms,
    })
}

/// The CPU's practical GEMM peak as the native backend reaches it: a square product
/// (`size`^3) through the GEMM crate in one call on one thread, and through the native
/// backend's tiled matmul on all the pool's threads. GFLOP/s, best of `trials`.
pub fn cpu_gemm_peak(
    pool: &Arc<rayon::ThreadPool>,
    size: usize,
    trials: usize,
) -> Result<(f64, f64)> {
    use embodied_diffusion::native::NativeGraph;
    use embodied_diffusion::ops::{Backend, MatmulDesc};
    let flops = 2.0 * (size * size * size) as f64;
    let a: Vec<f32> = (0..size * size).map(|i| (i % 13) as f32 * 0.01).collect();
    let mut c = vec![0.0f32; size * size];
    let best = |mut f: Box<dyn FnMut() + '_>| {
        (0..trials.max(1))
            .map(|_| {
                let t = std::time::Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .fold(f64::MAX, f64::min)
    };
    let single = best(Box::new(|| unsafe {
        let s = size as isize;
        use embodied_diffusion::native::gemm::{sgemm, MatMut, MatRef};
        let view = |ptr: *const f32| MatRef { ptr, rs: s, cs: 1 };
        sgemm(
            size,
            size,
            size,
            1.0,
            view(a.as_ptr()),
            view(a.as_ptr()),
            MatMut {
                ptr: c.as_mut_ptr(),
                rs: s,
                cs: 1,
            },
        );
    }));
    let mut g = NativeGraph::new(pool);
    let x = g.input("a", &[size, size]);
    let y = g.matmul(&x, &x, MatmulDesc::default())?;
    g.output(&y)?;
    let mut plan = g.build()?;
    plan.write(&x, &a)?;
    let threaded = best(Box::new(|| plan.run()));
    Ok((flops / single / 1e9, flops / threaded / 1e9))
}
