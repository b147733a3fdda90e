//! Held-out metrics of the traversability head: L1 against the teacher and IoU of T > 0.5,
//! per embodiment, with the trainer's own forward pass (the engine reproduces it; see the
//! agreement test).

use std::collections::BTreeMap;

use candle_core::Tensor;
use embodied_diffusion::geometry::{heatmap_waypoints, WaypointOptions, Waypoints};
use embodied_diffusion_scenes::embodiment::EMBODIMENTS;
use embodied_diffusion_scenes::scene::PortalClass;
use serde::Serialize;

use crate::trainer::TrainData;
use crate::{Error, Model};

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct TraversabilityMetrics {
    pub samples: usize,
    /// Mean |T - T_teacher|.
    pub l1: f64,
    /// |T > 0.5 and teacher > 0.5| / |T > 0.5 or teacher > 0.5|, pooled over the samples.
    pub iou: f64,
}

pub fn traversability_metrics(
    model: &Model,
    data: &TrainData,
    batch: usize,
) -> Result<BTreeMap<String, TraversabilityMetrics>, Error> {
    let (h, w) = model.config.input_size;
    let map = data.map_size;
    let mut acc: BTreeMap<String, (usize, f64, u64, u64)> = BTreeMap::new();
    for start in (0..data.len()).step_by(batch.max(1)) {
        let idx: Vec<usize> = (start..(start + batch).min(data.len())).collect();
        let b = idx.len();
        let px: Vec<f32> = idx
            .iter()
            .flat_map(|&i| data.pixels[i].iter().copied())
            .collect();
        let st: Vec<f32> = idx
            .iter()
            .flat_map(|&i| {
                let s = &model.config.embodiments[EMBODIMENTS[data.embodiment[i] as usize]];
                (0..6).map(move |c| (data.states[i][c] - s.state_mean[c]) / s.state_std[c])
            })
            .collect();
        let pixels = Tensor::from_vec(px, (b, 3, h, w), &model.device)?;
        let state = Tensor::from_vec(st, (b, 6), &model.device)?;
        let t = model
            .perceive(&pixels, &state)?
            .student
            .traversability
            .flatten_all()?
            .to_vec1::<f32>()?;
        for (k, &i) in idx.iter().enumerate() {
            let e = acc
                .entry(EMBODIMENTS[data.embodiment[i] as usize].to_string())
                .or_default();
            let pred = &t[k * map * map..(k + 1) * map * map];
            e.0 += 1;
            e.1 += pred
                .iter()
                .zip(&data.teacher[i])
                .map(|(p, q)| (p - q).abs() as f64)
                .sum::<f64>()
                / (map * map) as f64;
            e.2 += pred
                .iter()
                .zip(&data.teacher[i])
                .filter(|(p, q)| **p > 0.5 && **q > 0.5)
                .count() as u64;
            e.3 += pred
                .iter()
                .zip(&data.teacher[i])
                .filter(|(p, q)| **p > 0.5 || **q > 0.5)
                .count() as u64;
        }
    }
    Ok(acc
        .into_iter()
        .map(|(k, (n, l1, inter, union))| {
            (
                k,
                TraversabilityMetrics {
                    samples: n,
                    l1: l1 / n as f64,
                    iou: if union == 0 {
                        1.0
                    } else {
                        inter as f64 / union as f64
                    },
                },
            )
        })
        .collect())
}

/// Heatmap metrics of sampled trajectories (the method's sampler, DDIM by default, through
/// the trainer's forward pass), against each sample's teacher map and supervision goal.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct PathMetrics {
    pub frames: usize,
    pub candidates: usize,
    /// Mean fraction of heat (h > 0) on teacher-traversable cells (teacher > 0.5).
    pub mass_on_traversable: f64,
    /// Fraction of candidates whose path ends within 4 cells of the goal: the engine's
    /// waypoints of the heatmap (`geometry::heatmap_waypoints`, default options) exist and
    /// the last one is that close (a flat or broken heatmap draws no path and fails).
    pub reaches_goal: f64,
    /// The same test on each frame's first supervision trace (the rasterised spline the
    /// denoiser learns from), as a ceiling: a trace that curves back along the axis leaves
    /// a bin empty and draws no path.
    pub supervision_reaches_goal: f64,
    /// Gate frames only: fraction of candidates whose heat concentrates in the gate opening
    /// (mean heat there at least twice the mean elsewhere; uav should, ugv should not);
    /// `None` without gate frames.
    pub through_gate_opening: Option<f64>,
    pub gate_candidates: usize,
    /// The same test on the low passage (ugv should, uav should not), over the candidates
    /// of frames that see it.
    pub through_passage: Option<f64>,
    pub passage_candidates: usize,
}

/// Samples `candidates` heatmaps per frame with `steps` denoising steps.
#[allow(clippy::too_many_arguments)]
pub fn sample_heatmaps(
    model: &Model,
    pixels: &[f32],
    state: &[f32; 6],
    start: [f32; 2],
    goal: [f32; 2],
    candidates: usize,
    steps: usize,
    seed: u64,
) -> Result<Vec<Vec<f32>>, Error> {
    use embodied_diffusion::model::unet::timestep_embedding;
    use embodied_diffusion::sampler::{step_coefficients, SamplerKind, SchedulerConfig};
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};
    let (h, w) = model.config.input_size;
    let map = model.config.student.map_size;
    let d = &model.device;
    let p = model.perceive(
        &Tensor::from_vec(pixels.to_vec(), (1, 3, h, w), d)?,
        &Tensor::from_vec(state.to_vec(), (1, 6), d)?,
    )?;
    let t_map = p.student.traversability.repeat((candidates, 1, 1, 1))?;
    let z = p.student.z_film.repeat((candidates, 1, 1))?;
    let sg = crate::trainer::start_goal_map(start, goal, map, 2.0);
    let cond = Tensor::from_vec(sg, (1, 1, map, map), d)?.repeat((candidates, 1, 1, 1))?;
    let cfg = SchedulerConfig {
        kind: SamplerKind::Ddim { eta: 0.0 },
        ..model.config.scheduler.clone()
    };
    let (timesteps, coefficients) =
        step_coefficients(&cfg, steps).map_err(|e| Error(e.to_string()))?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let noise: Vec<f32> = (0..candidates * map * map)
        .map(|_| StandardNormal.sample(&mut rng))
        .collect();
    let mut x = Tensor::from_vec(noise, (candidates, 1, map, map), d)?;
    let c0 = model.config.unet.block_out_channels[0];
    let n = candidates * map * map;
    for (step, &t) in timesteps.iter().enumerate() {
        let tf: Vec<f32> = (0..candidates)
            .flat_map(|_| {
                timestep_embedding(
                    &[t as f32],
                    c0,
                    model.config.unet.flip_sin_to_cos,
                    model.config.unet.freq_shift,
                )
            })
            .collect();
        let eps = model.unet.forward(
            &Tensor::cat(&[&x, &cond, &t_map], 1)?,
            &Tensor::from_vec(tf, (candidates, c0), d)?,
            &z,
        )?;
        // The engine's own scheduler step (CPU mirror of the GPU kernel), deterministic here.
        let params = embodied_diffusion::ops::SamplerParams {
            n: n as u32,
            step: step as u32,
            ..Default::default()
        };
        let mut next = vec![0.0f32; n];
        let (xv, ev) = (
            x.flatten_all()?.to_vec1::<f32>()?,
            eps.flatten_all()?.to_vec1::<f32>()?,
        );
        embodied_diffusion::cpu::sampler::scheduler_step(
            &params,
            &xv,
            &ev,
            embodied_diffusion::cpu::sampler::NoiseSource::None,
            &coefficients,
            &mut next,
        );
        x = Tensor::from_vec(next, (candidates, 1, map, map), d)?;
    }
    let flat = x.flatten_all()?.to_vec1::<f32>()?;
    Ok(flat
        .chunks(map * map)
        .map(|c| {
            c.iter()
                .map(|v| ((v + 1.0) / 2.0).clamp(0.0, 1.0))
                .collect()
        })
        .collect())
}

/// Map cells (64x64) that see a portal of class `portal` (the gate's window, the low
/// passage), from a re-render of the sample's scene.
pub fn portal_cells(
    scene: &embodied_diffusion_scenes::Scene,
    state: &[f32; 6],
    size: usize,
    map: usize,
    portal: PortalClass,
) -> Vec<bool> {
    let k = embodied_diffusion_scenes::render::intrinsics_for(size, size, 70.0);
    let r = embodied_diffusion_scenes::render::render(scene, state, &k);
    let mut cells = vec![false; map * map];
    for v in 0..size {
        for u in 0..size {
            if r.portals[v * size + u] & portal.bit() != 0 {
                cells[(v * map / size) * map + u * map / size] = true;
            }
        }
    }
    cells
}

/// What one sampled candidate did.
fn path_reaches_goal(
    heat: &[f32],
    map: usize,
    start: [f32; 2],
    goal: [f32; 2],
) -> Result<bool, Error> {
    let (s, g) = (glam::Vec2::from(start), glam::Vec2::from(goal));
    Ok(
        match heatmap_waypoints(heat, map, s, g, &WaypointOptions::default())
            .map_err(|e| Error(e.to_string()))?
        {
            Waypoints::Path(p) => p.last().is_some_and(|w| w.distance(g) <= 4.0),
            Waypoints::NoPath(_) => false,
        },
    )
}

/// A frame's candidates and whether its first supervision trace reaches the goal.
type FrameOutcomes = (Vec<CandidateOutcome>, bool);

struct CandidateOutcome {
    mass_on_traversable: f64,
    reaches_goal: bool,
    /// Some(crossed) on gate frames.
    through_gate_opening: Option<bool>,
    through_passage: Option<bool>,
}

/// The candidates' outcomes and whether the frame's first supervision trace reaches the goal.
fn frame_outcomes(
    model: &Model,
    data: &TrainData,
    i: usize,
    candidates: usize,
    steps: usize,
) -> Result<FrameOutcomes, Error> {
    let map = data.map_size;
    let name = EMBODIMENTS[data.embodiment[i] as usize];
    let s = &model.config.embodiments[name];
    let state: [f32; 6] =
        std::array::from_fn(|c| (data.states[i][c] - s.state_mean[c]) / s.state_std[c]);
    let (start, goal) = (data.starts[i][0], data.goals[i][0]);
    let heats = sample_heatmaps(
        model,
        &data.pixels[i],
        &state,
        start,
        goal,
        candidates,
        steps,
        i as u64,
    )?;
    let seen = |portal| {
        data.scenes[i]
            .as_ref()
            .map(|scene| portal_cells(scene, &data.states[i], data.frame_size, map, portal))
            .filter(|cells| cells.iter().any(|&c| c))
    };
    let (opening, passage) = (seen(PortalClass::GateOpening), seen(PortalClass::Passage));
    let mut out = Vec::with_capacity(heats.len());
    for heat in &heats {
        let total: f64 = heat.iter().map(|&v| v as f64).sum();
        let on: f64 = heat
            .iter()
            .zip(&data.teacher[i])
            .filter(|(_, t)| **t > 0.5)
            .map(|(&v, _)| v as f64)
            .sum();
        let reaches_goal = path_reaches_goal(heat, map, start, goal)?;
        // Through the opening: its cells hold at least twice the mean heat of the rest of
        // the map (a diffuse map, ratio ~1, does not count).
        let through = |cells: &Vec<bool>| {
            let (inside, n_in) = (0..map * map)
                .filter(|&c| cells[c])
                .fold((0.0f64, 0usize), |(s, n), c| (s + heat[c] as f64, n + 1));
            let outside = (total - inside) / (map * map - n_in).max(1) as f64;
            inside / n_in as f64 >= 2.0 * outside && inside > 0.0
        };
        out.push(CandidateOutcome {
            mass_on_traversable: if total > 0.0 { on / total } else { 0.0 },
            reaches_goal,
            through_gate_opening: opening.as_ref().map(through),
            through_passage: passage.as_ref().map(through),
        });
    }
    let trace: Vec<f32> = data.traces[i][0].iter().map(|&v| v as f32).collect();
    Ok((out, path_reaches_goal(&trace, map, start, goal)?))
}

/// Path metrics per embodiment over the first `frames` samples of each embodiment. Frames
/// are shared among `workers` threads (call with `RAYON_NUM_THREADS=1`, as training does,
/// so that candle does not split ops inside a worker).
pub fn path_metrics(
    model: &Model,
    data: &TrainData,
    frames: usize,
    candidates: usize,
    steps: usize,
    workers: usize,
) -> Result<BTreeMap<String, PathMetrics>, Error> {
    let mut counts: BTreeMap<usize, usize> = BTreeMap::new();
    let chosen: Vec<usize> = (0..data.len())
        .filter(|&i| {
            let n = counts.entry(data.embodiment[i] as usize).or_default();
            *n += 1;
            *n <= frames
        })
        .collect();
    let workers = workers.clamp(1, chosen.len().max(1));
    let results: Vec<Result<Vec<(usize, FrameOutcomes)>, Error>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|w| {
                let chosen = &chosen;
                scope.spawn(move || {
                    chosen
                        .iter()
                        .skip(w)
                        .step_by(workers)
                        .map(|&i| Ok((i, frame_outcomes(model, data, i, candidates, steps)?)))
                        .collect()
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(Error("an evaluation worker panicked".into())))
            })
            .collect()
    });
    let mut per_frame: Vec<(usize, FrameOutcomes)> = Vec::new();
    for r in results {
        per_frame.extend(r?);
    }
    per_frame.sort_by_key(|(i, _)| *i);
    let mut out: BTreeMap<String, PathMetrics> = BTreeMap::new();
    // (crossed, total) per embodiment: the window, the passage.
    let mut through: BTreeMap<String, [(usize, usize); 2]> = BTreeMap::new();
    for (i, (outcomes, trace_reaches)) in per_frame {
        let name = EMBODIMENTS[data.embodiment[i] as usize].to_string();
        let m = out.entry(name.clone()).or_default();
        m.frames += 1;
        m.supervision_reaches_goal += trace_reaches as u8 as f64;
        for c in outcomes {
            m.candidates += 1;
            m.mass_on_traversable += c.mass_on_traversable;
            m.reaches_goal += c.reaches_goal as u8 as f64;
            let t = through.entry(name.clone()).or_default();
            for (k, crossed) in [c.through_gate_opening, c.through_passage]
                .into_iter()
                .enumerate()
            {
                if let Some(crossed) = crossed {
                    t[k].0 += crossed as usize;
                    t[k].1 += 1;
                }
            }
        }
    }
    for (name, m) in out.iter_mut() {
        let n = m.candidates.max(1) as f64;
        m.mass_on_traversable /= n;
        m.reaches_goal /= n;
        m.supervision_reaches_goal /= m.frames.max(1) as f64;
        if let Some(&[(k, total), (kp, total_p)]) = through.get(name) {
            m.gate_candidates = total;
            m.through_gate_opening = (total > 0).then(|| k as f64 / total as f64);
            m.passage_candidates = total_p;
            m.through_passage = (total_p > 0).then(|| kp as f64 / total_p as f64);
        }
    }
    Ok(out)
}
