//! Per-adapter choice of the GEMM-shaped kernels' tiling (`matmul`, `conv2d`).
//!
//! The best tile shape depends on the adapter (warp width, register file, workgroup
//! memory, an emulator's SIMD width) and on the problem (a 64-channel conv on a 64x64 map
//! wants other tiles than a 257 x 1152 x 384 projection). With [`Tuning::Measure`] the
//! first recording of each distinct problem on a context times every candidate that fits
//! the adapter's limits on scratch buffers of the problem's real sizes, and keeps the
//! fastest; later recordings (other plans, other engines on the same context) reuse the
//! choice. [`GpuContext::tuning_report`](super::GpuContext::tuning_report) lists what was chosen and every candidate's time.
//! All tilings sum each output over k in the same order, so they share one CPU mirror and
//! give bit-identical results.

use std::collections::HashMap;

use super::pipeline_key::PipelineKey;

/// How the GEMM kernels' tiling is chosen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "snake_case")
)]
pub enum Tuning {
    /// [`GemmTiling::default_for`] the adapter's type and the problem's size: no
    /// measurement, the quickest plan build (problems in a loaded table use its choice).
    #[default]
    Default,
    /// Time every candidate on each distinct problem once per context, keep the fastest.
    Measure,
    /// One tiling everywhere (pinning a choice, comparing tilings); an error at plan build
    /// when the adapter cannot run it.
    Fixed(GemmTiling),
}

/// One tiling of the GEMM kernels: `threads_x` x `threads_y` threads per workgroup, each
/// owning `per_thread_m` (1 to 8) x `per_thread_n` (4 or 8) outputs; tiles `tile_k` deep.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct GemmTiling {
    pub threads_x: u32,
    pub threads_y: u32,
    pub per_thread_m: u32,
    pub per_thread_n: u32,
    pub tile_k: u32,
}

/// The register block's limits (`GemmBlock` in common.wgsl): up to 8 rows, 4 or 8 columns.
pub(crate) const MAX_PER_THREAD: u32 = 8;

const fn tiling(
    threads_x: u32,
    threads_y: u32,
    per_thread_m: u32,
    per_thread_n: u32,
    tile_k: u32,
) -> GemmTiling {
    GemmTiling {
        threads_x,
        threads_y,
        per_thread_m,
        per_thread_n,
        tile_k,
    }
}

impl GemmTiling {
    /// 64 x 64 x 16, 256 threads of 4 x 4: a safe middle on GPUs.
    pub const DEFAULT: GemmTiling = tiling(16, 16, 4, 4, 16);

    /// 32 x 64 x 16, 128 threads of 4 x 4: what measuring picks on CPU adapters (lavapipe)
    /// for most of the tiny network's problems (BENCHMARKS.md).
    pub const CPU_DEFAULT: GemmTiling = tiling(16, 8, 4, 4, 16);

    /// 1 x 256 x 8, 64 threads of 1 x 4: for single-row problems.
    pub const SINGLE_ROW: GemmTiling = tiling(64, 1, 1, 4, 8);

    /// 64 x 128 x 8, 128 threads of 8 x 8: large problems on CPU adapters.
    pub const CPU_LARGE: GemmTiling = tiling(16, 8, 8, 8, 8);

    /// The unmeasured choice for a problem of `rows` x `cols` outputs (per batch entry) on
    /// an adapter type. GPUs: [`GemmTiling::DEFAULT`] until GPU measurements say more. CPU
    /// adapters, from lavapipe's measurements: 1 x 256 tiles for single rows, 64 x 128 tiles
    /// of 8 x 8 blocks from 64 x 256 outputs up, else [`GemmTiling::CPU_DEFAULT`].
    pub fn default_for(device_type: wgpu::DeviceType, rows: u32, cols: u32) -> GemmTiling {
        match device_type {
            wgpu::DeviceType::Cpu if rows == 1 => GemmTiling::SINGLE_ROW,
            wgpu::DeviceType::Cpu if rows >= 64 && cols >= 256 => GemmTiling::CPU_LARGE,
            wgpu::DeviceType::Cpu => GemmTiling::CPU_DEFAULT,
            _ => GemmTiling::DEFAULT,
        }
    }

    /// What `Tuning::Measure` tries: small tiles for problems too small to fill the device,
    /// tall and wide 8 x 4 blocks, 8 x 8 blocks for large problems, 128-thread shapes, and
    /// one row of 256 columns for single-row problems (a 1-channel output conv, the state
    /// MLP), which waste most of any taller tile, and a 32-deep variant of the CPU default.
    pub const CANDIDATES: [GemmTiling; 9] = [
        GemmTiling::DEFAULT,
        tiling(8, 8, 4, 4, 16),
        GemmTiling::CPU_DEFAULT,
        tiling(16, 16, 8, 4, 8),
        tiling(16, 16, 4, 8, 8),
        tiling(16, 16, 8, 8, 8),
        GemmTiling::CPU_LARGE,
        GemmTiling::SINGLE_ROW,
        tiling(16, 8, 4, 4, 32),
    ];

    pub fn tile_m(&self) -> u32 {
        self.threads_y * self.per_thread_m
    }

    pub fn tile_n(&self) -> u32 {
        self.threads_x * self.per_thread_n
    }

    pub fn threads(&self) -> u32 {
        self.threads_x * self.threads_y
    }

    /// Workgroup memory the shaders declare for it (two padded tiles of f32).
    pub fn workgroup_bytes(&self) -> u32 {
        4 * self.tile_k * (self.tile_m() + 1 + self.tile_n() + 1)
    }

    /// Whether the shaders accept it and the adapter can run it.
    pub fn fits(
        &self,
        max_workgroup_bytes: u32,
        max_invocations: u32,
        max_size_x: u32,
        max_size_y: u32,
    ) -> bool {
        let sane = self.threads() > 0
            && self.tile_k > 0
            && (1..=MAX_PER_THREAD).contains(&self.per_thread_m)
            && (self.per_thread_n == 4 || self.per_thread_n == 8);
        sane && self.workgroup_bytes() <= max_workgroup_bytes
            && self.threads() <= max_invocations
            && self.threads_x <= max_size_x
            && self.threads_y <= max_size_y
    }

    /// The override constants that select it in the shaders.
    pub(crate) fn constants(&self) -> [(&'static str, f64); 5] {
        [
            ("WG_X", self.threads_x as f64),
            ("WG_Y", self.threads_y as f64),
            ("TM", self.per_thread_m as f64),
            ("TN", self.per_thread_n as f64),
            ("TILE_K", self.tile_k as f64),
        ]
    }
}

impl std::fmt::Display for GemmTiling {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}x{}x{} ({}x{} threads of {}x{})",
            self.tile_m(),
            self.tile_n(),
            self.tile_k,
            self.threads_x,
            self.threads_y,
            self.per_thread_m,
            self.per_thread_n
        )
    }
}

/// One decision, for reports.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct TuningChoice {
    /// Kernel family: "matmul" or "conv2d".
    pub kernel: String,
    /// The problem in words, e.g. "M 257, N 1152, K 384, batch 1, B transposed; bias, gelu".
    pub problem: String,
    pub chosen: GemmTiling,
    /// The unmeasured choice for this problem on this adapter ([`GemmTiling::default_for`]).
    pub baseline: GemmTiling,
    /// Dense FLOPs of one dispatch (2 per multiply-add), for throughput figures.
    pub flops: u64,
    /// Seconds per dispatch of each candidate measured, in `CANDIDATES` order (empty when
    /// the choice was not measured).
    pub candidates: Vec<(GemmTiling, f64)>,
    /// Time spent measuring, seconds (0 for a choice loaded from a table).
    pub measure_seconds: f64,
}

impl TuningChoice {
    /// Measured seconds per dispatch of one candidate, if it was measured.
    pub fn seconds_of(&self, t: GemmTiling) -> Option<f64> {
        self.candidates
            .iter()
            .find(|(c, _)| *c == t)
            .map(|(_, s)| *s)
    }

    /// Measured time of the baseline tiling over the chosen one (1 when not measured).
    pub fn speedup_over_baseline(&self) -> f64 {
        match (self.seconds_of(self.baseline), self.seconds_of(self.chosen)) {
            (Some(d), Some(c)) if c > 0.0 => d / c,
            _ => 1.0,
        }
    }
}

/// A problem to tile: the op's pipeline key without tiling constants, its uniform params,
/// the byte size of each bound buffer, and its description, which names every size that
/// matters for speed (offsets into per-step tables do not): key and description identify
/// the problem, so the 20 denoising steps' convolutions are tuned once.
pub(crate) struct GemmProblem<'a> {
    pub key: &'a PipelineKey,
    pub params: &'a [u8],
    /// (binding, bytes); `None` for an operand the op does not use.
    pub buffers: &'a [(u32, Option<u64>)],
    pub workgroups: &'a dyn Fn(GemmTiling) -> [u32; 3],
    /// GEMM rows and columns of one batch entry (the default tiling depends on them).
    pub rows: u32,
    pub cols: u32,
    pub flops: u64,
    pub describe: &'a dyn Fn() -> String,
}

/// The per-context table of choices, keyed by [`table_key`].
pub(crate) type TuningTable = HashMap<String, TuningChoice>;

/// Family, entry, the pipeline's other override constants and the problem's description.
pub(crate) fn table_key(key: &PipelineKey, description: &str) -> String {
    let constants: Vec<String> = key
        .constants
        .iter()
        .map(|(n, bits)| format!("{n}={}", f64::from_bits(*bits)))
        .collect();
    format!(
        "{}::{} [{}] {description}",
        key.family,
        key.entry,
        constants.join(" ")
    )
}

/// The key with the tiling's override constants added, sorted as `kernels::dispatch` sorts
/// them, so that the pipelines measured here are the ones plans then use.
pub(crate) fn tiled_key(key: &PipelineKey, t: GemmTiling) -> PipelineKey {
    let mut k = key.clone();
    k.constants
        .extend(t.constants().iter().map(|(n, v)| (*n, v.to_bits())));
    k.constants.sort();
    k
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_candidate_fits_webgpu_default_limits() {
        let l = wgpu::Limits::default();
        for t in GemmTiling::CANDIDATES {
            assert!(
                t.fits(
                    l.max_compute_workgroup_storage_size,
                    l.max_compute_invocations_per_workgroup,
                    l.max_compute_workgroup_size_x,
                    l.max_compute_workgroup_size_y
                ),
                "{t} needs {} bytes of workgroup memory and {} threads",
                t.workgroup_bytes(),
                t.threads()
            );
        }
        assert!(
            !tiling(16, 16, 16, 4, 8).fits(1 << 20, 1024, 1024, 1024),
            "a block past 8 rows must be refused"
        );
        assert!(
            !tiling(16, 16, 4, 2, 8).fits(1 << 20, 1024, 1024, 1024),
            "blocks are 4 or 8 columns wide"
        );
        assert!(
            !tiling(16, 16, 8, 8, 64).fits(16384, 1024, 1024, 1024),
            "a tile past the workgroup memory limit must be refused"
        );
    }

    #[test]
    fn unmeasured_defaults_are_candidates_and_follow_the_problem_size_on_cpus() {
        use wgpu::DeviceType::{Cpu, DiscreteGpu, IntegratedGpu};
        for (device, rows, cols) in [
            (Cpu, 1, 4096),
            (Cpu, 257, 1152),
            (Cpu, 16, 4096),
            (Cpu, 64, 256),
            (DiscreteGpu, 1, 64),
            (IntegratedGpu, 384, 4096),
        ] {
            let t = GemmTiling::default_for(device, rows, cols);
            assert!(
                GemmTiling::CANDIDATES.contains(&t),
                "{t} for {rows} x {cols} on {device:?} is not measured beside the others"
            );
        }
        assert_eq!(GemmTiling::default_for(Cpu, 1, 4096).tile_m(), 1);
        assert_eq!(GemmTiling::default_for(Cpu, 257, 1152).per_thread_m, 8);
        assert_eq!(GemmTiling::default_for(Cpu, 257, 384).per_thread_m, 8);
        assert_eq!(
            GemmTiling::default_for(Cpu, 16, 4096),
            GemmTiling::CPU_DEFAULT
        );
        assert_eq!(
            GemmTiling::default_for(DiscreteGpu, 1, 64),
            GemmTiling::DEFAULT
        );
    }

    #[test]
    fn tiled_keys_differ_per_tiling_and_stay_sorted() {
        let key = PipelineKey {
            family: "matmul",
            entry: "matmul",
            constants: vec![("ACT", 0f64.to_bits())],
        };
        let a = tiled_key(&key, GemmTiling::CANDIDATES[0]);
        let b = tiled_key(&key, GemmTiling::CANDIDATES[1]);
        assert_ne!(a, b);
        assert!(a.constants.windows(2).all(|w| w[0].0 < w[1].0));
        assert_eq!(a.constants.len(), 6);
    }
}
