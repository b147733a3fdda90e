//! The context's side of GEMM tiling: choosing a problem's tiling (pinned, from the table,
//! the adapter's default or measured), measuring candidates, and saving and loading tables.

use std::num::NonZeroU64;
use web_time::Instant;

use super::context::GpuContext;
use super::tuning::{
    table_key, tiled_key, GemmProblem, GemmTiling, Tuning, TuningChoice, TuningTable, MAX_PER_THREAD,
};
use crate::error::{Error, Result};

/// A table as saved to disk: the adapter it was measured on, then its choices.
#[derive(serde::Serialize, serde::Deserialize)]
struct SavedTable {
    adapter: String,
    driver: String,
    /// (table key, choice).
    choices: Vec<(String, TuningChoice)>,
}

impl GpuContext {
    /// The tiling a problem of `rows` x `cols` outputs gets on this adapter without
    /// measuring or a table.
    pub fn default_tiling(&self, rows: u32, cols: u32) -> GemmTiling {
        GemmTiling::default_for(self.device_type, rows, cols)
    }

    fn fits(&self, t: GemmTiling) -> bool {
        let l = self.device.limits();
        t.fits(
            l.max_compute_workgroup_storage_size,
            l.max_compute_invocations_per_workgroup,
            l.max_compute_workgroup_size_x,
            l.max_compute_workgroup_size_y,
        )
    }

    /// The tiling for one problem: pinned, from the table, the adapter's default, or (when
    /// measuring) the fastest candidate.
    pub(crate) fn gemm_tiling(&self, problem: &GemmProblem<'_>) -> Result<GemmTiling> {
        if let Tuning::Fixed(t) = self.tuning {
            if !self.fits(t) {
                let l = self.device.limits();
                return Err(Error::InvalidValue {
                    what: format!("GEMM tiling {t}"),
                    detail: format!(
                        "needs {} bytes of workgroup memory and {} threads (blocks of at most {MAX_PER_THREAD} x {MAX_PER_THREAD}); this adapter allows {} bytes and {} threads: pick one of GemmTiling::CANDIDATES that fits, or Tuning::Measure",
                        t.workgroup_bytes(), t.threads(), l.max_compute_workgroup_storage_size, l.max_compute_invocations_per_workgroup
                    ),
                });
            }
            return Ok(t);
        }
        if self.tuning == Tuning::Default && self.tuning_table().is_empty() {
            return Ok(self.default_tiling(problem.rows, problem.cols)); // nothing to look up: skip describing
        }
        let description = (problem.describe)();
        let key = table_key(problem.key, &description);
        if let Some(c) = self.tuning_table().get(&key) {
            return Ok(c.chosen);
        }
        let baseline = self.default_tiling(problem.rows, problem.cols);
        if self.tuning == Tuning::Default {
            return Ok(baseline);
        }
        let started = Instant::now();
        let candidates = self.measure_candidates(problem)?;
        let chosen = candidates
            .iter()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(t, _)| *t)
            .unwrap_or(baseline);
        let choice = TuningChoice {
            kernel: problem.key.family.to_string(),
            problem: description,
            chosen,
            baseline,
            flops: problem.flops,
            candidates,
            measure_seconds: started.elapsed().as_secs_f64(),
        };
        self.tuning_table().insert(key, choice);
        Ok(chosen)
    }

    /// Every decision so far (measured or loaded), sorted by kernel and problem.
    pub fn tuning_report(&self) -> Vec<TuningChoice> {
        let mut all: Vec<TuningChoice> = self.tuning_table().values().cloned().collect();
        all.sort_by(|a, b| (&a.kernel, &a.problem).cmp(&(&b.kernel, &b.problem)));
        all
    }

    /// Total time spent measuring tilings on this context, seconds.
    pub fn tuning_seconds(&self) -> f64 {
        self.tuning_table()
            .values()
            .map(|c| c.measure_seconds)
            .sum()
    }

    /// Writes the table (JSON) so that a later run on the same adapter and driver can load
    /// it instead of measuring again.
    pub fn save_tuning(&self, path: &std::path::Path) -> Result<()> {
        let mut choices: Vec<(String, TuningChoice)> = self
            .tuning_table()
            .iter()
            .map(|(k, c)| (k.clone(), c.clone()))
            .collect();
        choices.sort_by(|a, b| a.0.cmp(&b.0));
        let saved = SavedTable {
            adapter: self.report.name.clone(),
            driver: self.report.driver.clone(),
            choices,
        };
        let text = serde_json::to_string_pretty(&saved).map_err(|e| Error::InvalidValue {
            what: "tuning table".into(),
            detail: e.to_string(),
        })?;
        std::fs::write(path, text).map_err(|e| Error::Io {
            path: path.display().to_string(),
            detail: format!("writing the tuning table: {e}"),
        })
    }

    /// Loads a table saved by [`GpuContext::save_tuning`] on this adapter and driver; its
    /// choices then take precedence over the default and over measuring. Returns how many
    /// choices it held. Choices the adapter cannot run, or a table from another adapter or
    /// driver, are errors.
    pub fn load_tuning(&self, path: &std::path::Path) -> Result<usize> {
        let what = format!("tuning table {}", path.display());
        let text = std::fs::read_to_string(path).map_err(|e| Error::Io {
            path: path.display().to_string(),
            detail: format!("reading the tuning table: {e}"),
        })?;
        let saved: SavedTable = serde_json::from_str(&text).map_err(|e| Error::InvalidValue {
            what: what.clone(),
            detail: format!(
                "not a tuning table ({e}); write one with `embodied-diffusion tune --out FILE`"
            ),
        })?;
        if saved.adapter != self.report.name || saved.driver != self.report.driver {
            return Err(Error::InvalidValue {
                what,
                detail: format!(
                    "was measured on {} (driver {}), this adapter is {} (driver {}): tune again on this one",
                    saved.adapter, saved.driver, self.report.name, self.report.driver
                ),
            });
        }
        if let Some((key, c)) = saved.choices.iter().find(|(_, c)| !self.fits(c.chosen)) {
            return Err(Error::InvalidValue {
                what,
                detail: format!(
                    "choice {} for `{key}` does not fit this adapter's limits",
                    c.chosen
                ),
            });
        }
        let n = saved.choices.len();
        let mut table = self.tuning_table();
        for (key, mut c) in saved.choices {
            c.measure_seconds = 0.0;
            table.insert(key, c);
        }
        Ok(n)
    }

    fn tuning_table(&self) -> std::sync::MutexGuard<'_, TuningTable> {
        self.tuning_table.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Seconds per dispatch of each candidate that fits, on zero-filled scratch buffers.
    fn measure_candidates(&self, problem: &GemmProblem<'_>) -> Result<Vec<(GemmTiling, f64)>> {
        let storage = wgpu::BufferUsages::STORAGE;
        let mut scratch = Vec::new();
        for (binding, bytes) in problem.buffers {
            scratch.push((
                *binding,
                self.create_buffer("tuning scratch", bytes.unwrap_or(16), storage)?,
            ));
        }
        let uniforms = self.create_buffer(
            "tuning params",
            problem.params.len() as u64,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        )?;
        self.queue.write_buffer(&uniforms, 0, problem.params);
        let mut measured = Vec::new();
        for t in GemmTiling::CANDIDATES {
            if !self.fits(t) {
                continue;
            }
            let pipeline = self.pipeline(&tiled_key(problem.key, t))?;
            let mut entries = vec![wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &uniforms,
                    offset: 0,
                    size: NonZeroU64::new(problem.params.len() as u64),
                }),
            }];
            entries.extend(scratch.iter().map(|(binding, b)| wgpu::BindGroupEntry {
                binding: *binding,
                resource: b.as_entire_binding(),
            }));
            let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
            let bind_group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("tuning"),
                layout: &pipeline.get_bind_group_layout(0),
                entries: &entries,
            });
            let family = problem.key.family;
            self.end_scope(scope, move |e| Error::Gpu(format!("tuning {family}: {e}")))?;
            let groups = (problem.workgroups)(t);
            let run = |reps: u32| -> Result<f64> {
                let mut encoder =
                    self.device
                        .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                            label: Some("tuning"),
                        });
                {
                    let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                        label: Some("tuning"),
                        timestamp_writes: None,
                    });
                    pass.set_pipeline(&pipeline);
                    pass.set_bind_group(0, &bind_group, &[]);
                    for _ in 0..reps {
                        pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
                    }
                }
                let start = Instant::now();
                self.queue.submit([encoder.finish()]);
                self.wait_idle()?;
                Ok(start.elapsed().as_secs_f64() / reps as f64)
            };
            // Warm up (first use compiles lazily on some drivers), then enough repetitions
            // that a trial lasts about 2 ms; the best of three trials.
            let first = run(1)?;
            let reps = ((2e-3 / first.max(1e-7)).ceil() as u32).clamp(1, 256);
            let mut best = if reps == 1 { first } else { f64::INFINITY };
            for _ in 0..3 {
                best = best.min(run(reps)?);
            }
            measured.push((t, best));
        }
        Ok(measured)
    }
}
