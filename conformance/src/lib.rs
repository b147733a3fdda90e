//! Test harness shared by the conformance tests: the GPU context, seeded random inputs,
//! output poisoning and error reporting (relative L2, max abs error, worst index, NaN).

use std::sync::{Arc, OnceLock};
use std::time::{SystemTime, UNIX_EPOCH};

use embodied_diffusion::cpu::common::pcg_hash;
use embodied_diffusion::cpu::{CpuBackend, CpuTensor};
use embodied_diffusion::gpu::{GpuContext, GpuOptions, Graph, TensorId};
use embodied_diffusion::native::{NativeGraph, NativeOptions, NativeTensor};
use embodied_diffusion::Result;

pub use compare::{compare, Comparison};

/// The GPU context for tests. There is no silent skip: without an adapter every GPU test
/// fails with the message that says what to install.
pub fn gpu() -> Arc<GpuContext> {
    static CTX: OnceLock<std::result::Result<Arc<GpuContext>, String>> = OnceLock::new();
    let ctx = CTX.get_or_init(|| {
        let ctx = GpuContext::new(&GpuOptions::default()).map_err(|e| e.to_string())?;
        eprintln!("conformance adapter: {}", ctx.report);
        Ok(ctx)
    });
    match ctx {
        Ok(c) => c.clone(),
        Err(e) => panic!("GPU conformance tests need a GPU adapter: {e}"),
    }
}

/// A fresh seed per run (or `ED_TEST_SEED` to replay a failure), mixed with the test name.
pub fn seed_for(test: &str) -> u32 {
    let base = std::env::var("ED_TEST_SEED")
        .ok()
        .and_then(|s| s.parse::<u32>().ok())
        .unwrap_or_else(|| {
            SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map(|d| d.subsec_nanos() ^ d.as_secs() as u32)
                .unwrap_or(1)
        });
    test.bytes().fold(base, |h, c| pcg_hash(h ^ c as u32))
}

/// Counter-based random numbers: normal(0, scale) values keyed by (seed, stream, index).
pub fn randn(seed: u32, stream: u32, n: usize, scale: f32) -> Vec<f32> {
    (0..n)
        .map(|i| scale * embodied_diffusion::rng::normal(seed, stream, i as u32))
        .collect()
}

/// Panics with the full report (and the seed) unless `got` matches `want` within `tol`.
pub fn assert_close(what: &str, seed: u32, got: &[f32], want: &[f32], tol: f64) -> Comparison {
    let c = compare(got, want);
    let line = format!(
        "{what}: rel L2 {:.3e}, max abs {:.3e} at index {} (got {}, want {}), {} non-finite, {} elements",
        c.rel_l2, c.max_abs, c.worst_index, got[c.worst_index], want[c.worst_index], c.non_finite, got.len()
    );
    eprintln!("{line}");
    assert!(
        c.non_finite == 0 && c.rel_l2 < tol,
        "{line} exceeds rel L2 {tol:e} (replay with ED_TEST_SEED for seed {seed})"
    );
    c
}

/// One random input of an op test.
#[derive(Debug, Clone)]
pub struct Input {
    pub name: &'static str,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

impl Input {
    pub fn randn(name: &'static str, shape: &[usize], seed: u32, stream: u32, scale: f32) -> Self {
        let n = shape.iter().product();
        Input {
            name,
            shape: shape.to_vec(),
            data: randn(seed, stream, n, scale),
        }
    }
}

/// Runs an op case on the GPU (inputs written to a built plan, outputs poisoned with NaN
/// first) and on the CPU mirror, and compares every output.
pub fn check_gpu_against_cpu(
    what: &str,
    seed: u32,
    inputs: &[Input],
    gpu_case: impl Fn(&mut Graph, &[TensorId]) -> Result<Vec<TensorId>>,
    cpu_case: impl Fn(&mut CpuBackend, &[CpuTensor]) -> Result<Vec<CpuTensor>>,
    tol: f64,
) -> Vec<Comparison> {
    check_gpu_against_cpu_on(&gpu(), what, seed, inputs, gpu_case, cpu_case, tol)
}

/// [`check_gpu_against_cpu`] on a given context (e.g. one pinned to a GEMM tiling).
pub fn check_gpu_against_cpu_on(
    ctx: &Arc<GpuContext>,
    what: &str,
    seed: u32,
    inputs: &[Input],
    gpu_case: impl Fn(&mut Graph, &[TensorId]) -> Result<Vec<TensorId>>,
    cpu_case: impl Fn(&mut CpuBackend, &[CpuTensor]) -> Result<Vec<CpuTensor>>,
    tol: f64,
) -> Vec<Comparison> {
    let got = run_gpu(ctx, what, inputs, gpu_case);
    let want = run_cpu(what, inputs, cpu_case);
    compare_outputs(what, seed, &got, &want, tol)
}

/// Every output of a case against the reference's, within `tol` (rel L2).
fn compare_outputs(
    what: &str,
    seed: u32,
    got: &[Vec<f32>],
    want: &[Vec<f32>],
    tol: f64,
) -> Vec<Comparison> {
    assert_eq!(got.len(), want.len());
    got.iter()
        .zip(want)
        .enumerate()
        .map(|(k, (g, w))| assert_close(&format!("{what} output {k}"), seed, g, w, tol))
        .collect()
}

/// The GPU's outputs of a case (inputs written to a built plan, outputs poisoned with NaN
/// first).
pub fn run_gpu(
    ctx: &Arc<GpuContext>,
    what: &str,
    inputs: &[Input],
    case: impl Fn(&mut Graph, &[TensorId]) -> Result<Vec<TensorId>>,
) -> Vec<Vec<f32>> {
    let mut g = Graph::new(ctx);
    let ids: Vec<TensorId> = inputs.iter().map(|i| g.input(i.name, &i.shape)).collect();
    let outs = case(&mut g, &ids).unwrap_or_else(|e| panic!("{what}: recording failed: {e}"));
    for o in &outs {
        g.output(*o).unwrap();
    }
    let mut plan = g
        .build()
        .unwrap_or_else(|e| panic!("{what}: plan build failed: {e}"));
    for (id, i) in ids.iter().zip(inputs) {
        plan.write(*id, &i.data).unwrap();
    }
    plan.poison();
    plan.run()
        .unwrap_or_else(|e| panic!("{what}: GPU run failed: {e}"))
}

/// A native-backend worker pool of `threads` threads (0: rayon's default).
pub fn native_pool(threads: usize) -> Arc<rayon::ThreadPool> {
    embodied_diffusion::native::thread_pool(&NativeOptions { threads }).expect("a thread pool")
}

/// The native backend's outputs of a case (activations poisoned with NaN first).
pub fn run_native(
    pool: &Arc<rayon::ThreadPool>,
    what: &str,
    inputs: &[Input],
    case: impl Fn(&mut NativeGraph, &[NativeTensor]) -> Result<Vec<NativeTensor>>,
) -> Vec<Vec<f32>> {
    let mut g = NativeGraph::new(pool);
    let ids: Vec<NativeTensor> = inputs.iter().map(|i| g.input(i.name, &i.shape)).collect();
    let outs =
        case(&mut g, &ids).unwrap_or_else(|e| panic!("{what}: native recording failed: {e}"));
    for o in &outs {
        g.output(o).unwrap();
    }
    let mut plan = g
        .build()
        .unwrap_or_else(|e| panic!("{what}: native plan build failed: {e}"));
    for (id, i) in ids.iter().zip(inputs) {
        plan.write(id, &i.data).unwrap();
    }
    plan.poison();
    plan.run();
    plan.outputs()
}

/// The CPU mirror's outputs of a case.
pub fn run_cpu(
    what: &str,
    inputs: &[Input],
    case: impl Fn(&mut CpuBackend, &[CpuTensor]) -> Result<Vec<CpuTensor>>,
) -> Vec<Vec<f32>> {
    let x: Vec<CpuTensor> = inputs
        .iter()
        .map(|i| CpuTensor::new(i.data.clone(), &i.shape).unwrap())
        .collect();
    let out =
        case(&mut CpuBackend, &x).unwrap_or_else(|e| panic!("{what}: CPU reference failed: {e}"));
    out.into_iter().map(|t| t.data.to_vec()).collect()
}

/// Runs a case on the native backend and on the CPU mirror and compares every output.
pub fn check_native_against_cpu(
    what: &str,
    seed: u32,
    inputs: &[Input],
    native_case: impl Fn(&mut NativeGraph, &[NativeTensor]) -> Result<Vec<NativeTensor>>,
    cpu_case: impl Fn(&mut CpuBackend, &[CpuTensor]) -> Result<Vec<CpuTensor>>,
    tol: f64,
) -> Vec<Comparison> {
    let got = run_native(&native_pool(0), what, inputs, native_case);
    let want = run_cpu(what, inputs, cpu_case);
    compare_outputs(what, seed, &got, &want, tol)
}

/// The image `rgb` (tightly packed RGB8) re-encoded in `format` with `pad` bytes after
/// each row.
pub fn encode_frame(
    rgb: &[u8],
    w: usize,
    h: usize,
    format: embodied_diffusion::PixelFormat,
    pad: usize,
) -> Vec<u8> {
    let bpp = format.bytes_per_pixel();
    let mut out = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let px = &rgb[(y * w + x) * 3..(y * w + x) * 3 + 3];
            let ordered = if format.blue_first() {
                [px[2], px[1], px[0]]
            } else {
                [px[0], px[1], px[2]]
            };
            out.extend_from_slice(&ordered);
            if bpp == 4 {
                out.push(0xA5);
            }
        }
        out.extend(std::iter::repeat_n(0x5A, pad));
    }
    out
}

pub mod cases;
pub mod compare;
pub mod soak;
pub mod vectors;

/// Runs a vector file (conformance/reference/README.md format) through the GPU plan, the native CPU plan
/// and the CPU reference, printing each check, and fails on any check that does not pass.
pub fn check_vector_file(path: &std::path::Path) {
    let name = path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    for target in [
        embodied_diffusion::Runtime::Gpu(gpu()),
        embodied_diffusion::Runtime::Native(native_pool(0)),
        embodied_diffusion::Runtime::Reference,
    ] {
        let on = target.name();
        let report = vectors::run_file(&target, path)
            .unwrap_or_else(|e| panic!("{} on {on}: {e}", path.display()));
        assert!(!report.checks.is_empty(), "{name}: no checks");
        for c in &report.checks {
            eprintln!(
                "{name} on {on}, {}: rel L2 {:.3e}, max abs {:.3e}",
                c.name, c.rel_l2, c.max_abs
            );
            assert!(
                c.passed(),
                "{name} on {on}, {}: rel L2 {:.3e} (tolerance {:e}), max abs {:.3e}, {} non-finite",
                c.name,
                c.rel_l2,
                c.tolerance,
                c.max_abs,
                c.non_finite
            );
        }
    }
}
