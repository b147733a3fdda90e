//! Soak: many inferences on one engine, watching what a robot running for hours needs to
//! stay flat (host memory, the plan's GPU memory, pipelines, bind groups) and that the
//! results stay deterministic. Used by the CI-sized test (`tests/soak.rs`) and by
//! `embodied-diffusion soak` for the long run.

use std::time::Instant;

use embodied_diffusion::{Engine, Frame, InferOptions, Resources, Result, RobotState};

#[derive(Debug, Clone)]
pub struct SoakReport {
    pub iterations: usize,
    pub warmup: usize,
    /// Latency of the inferences after warm-up, milliseconds.
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    /// Resident host memory after warm-up and at the end (Linux; None elsewhere).
    pub rss_after_warmup_bytes: Option<u64>,
    pub rss_end_bytes: Option<u64>,
    pub resources_after_warmup: Resources,
    pub resources_end: Resources,
    /// Inferences whose output differed from the first one with the same seed.
    pub mismatches: usize,
}

impl SoakReport {
    /// Host memory growth from the end of warm-up to the end, bytes; None where the
    /// platform does not report resident memory.
    pub fn rss_growth_bytes(&self) -> Option<i64> {
        Some(self.rss_end_bytes? as i64 - self.rss_after_warmup_bytes? as i64)
    }
}

impl std::fmt::Display for SoakReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mib = |b: Option<u64>| {
            b.map_or("n/a".to_string(), |b| {
                format!("{:.1} MiB", b as f64 / 1048576.0)
            })
        };
        write!(
            f,
            "{} inferences ({} warm-up): p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms; host RSS {} -> {}; plans {} -> {}, pipelines {} -> {}, bind groups {} -> {}, plan memory {:.2} -> {:.2} MiB; {} mismatches",
            self.iterations,
            self.warmup,
            self.p50_ms,
            self.p99_ms,
            self.max_ms,
            mib(self.rss_after_warmup_bytes),
            mib(self.rss_end_bytes),
            self.resources_after_warmup.plans,
            self.resources_end.plans,
            self.resources_after_warmup.pipelines,
            self.resources_end.pipelines,
            self.resources_after_warmup.bind_groups,
            self.resources_end.bind_groups,
            self.resources_after_warmup.plan_memory_bytes as f64 / 1048576.0,
            self.resources_end.plan_memory_bytes as f64 / 1048576.0,
            self.mismatches
        )
    }
}

/// Resident set size of this process: `memory-stats` reads it on Linux (with the real
/// page size), macOS and Windows.
pub fn resident_bytes() -> Option<u64> {
    memory_stats::memory_stats().map(|m| m.physical_mem as u64)
}

/// How long a soak runs.
#[derive(Debug, Clone, Copy)]
pub struct SoakOptions {
    /// Inferences in all.
    pub iterations: usize,
    /// The first inferences, not counted in the latencies nor in the growth.
    pub warmup: usize,
    /// Seeds cycle through this many values, each checked against its first output.
    pub seeds: u32,
}

/// Runs `soak.iterations` inferences; `progress(i)` after each.
pub fn soak(
    engine: &mut Engine,
    frame: &Frame<'_>,
    state: &RobotState<'_>,
    options: &InferOptions,
    soak: SoakOptions,
    progress: &mut dyn FnMut(usize),
) -> Result<SoakReport> {
    let SoakOptions {
        iterations,
        warmup,
        seeds,
    } = soak;
    let seeds = seeds.max(1);
    let mut first: Vec<Option<Vec<Vec<f32>>>> = vec![None; seeds as usize];
    let mut latencies = Vec::with_capacity(iterations);
    let (mut rss_warm, mut res_warm, mut mismatches) = (None, Resources::default(), 0);
    for i in 0..iterations {
        if i == warmup {
            rss_warm = resident_bytes();
            res_warm = engine.resources();
        }
        let seed = options.seed.wrapping_add(i as u32 % seeds);
        let t0 = Instant::now();
        let p = engine.infer(
            frame,
            state,
            &InferOptions {
                seed,
                ..options.clone()
            },
        )?;
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        if i >= warmup {
            latencies.push(ms);
        }
        let slot = &mut first[(i as u32 % seeds) as usize];
        match slot {
            None => *slot = Some(p.heatmaps),
            Some(h) => mismatches += (*h != p.heatmaps) as usize,
        }
        progress(i + 1);
    }
    if warmup >= iterations {
        rss_warm = resident_bytes();
        res_warm = engine.resources();
    }
    latencies.sort_by(|a, b| a.total_cmp(b));
    let pct = |q: f64| {
        if latencies.is_empty() {
            0.0
        } else {
            latencies[((latencies.len() - 1) as f64 * q).round() as usize]
        }
    };
    Ok(SoakReport {
        iterations,
        warmup,
        p50_ms: pct(0.5),
        p99_ms: pct(0.99),
        max_ms: latencies.last().copied().unwrap_or(0.0),
        rss_after_warmup_bytes: rss_warm,
        rss_end_bytes: resident_bytes(),
        resources_after_warmup: res_warm,
        resources_end: engine.resources(),
        mismatches,
    })
}
