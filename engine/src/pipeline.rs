//! One inference, written once against [`Backend`]: perception -> goal selection ->
//! start-goal map -> K candidates x N denoising steps. The GPU engine records it into a
//! single plan (one submission, one readback); the CPU reference runs the same code.

use crate::error::{Error, Result};
use crate::model::network::Network;
use crate::ops::{
    coefficient_table, Backend, GoalParams, GoalRequest, Noise, STEP_COEFFICIENT_FLOATS,
};
use crate::sampler::{step_coefficients, SamplerKind, SchedulerConfig};
use crate::weights::HostTensor;

/// Options of one inference.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct InferOptions {
    /// Number of candidate trajectories K.
    pub candidates: usize,
    /// Denoising steps N.
    pub steps: usize,
    pub sampler: SamplerKind,
    pub seed: u32,
    /// Goal cell (x, y) on the map; `None`: chosen on the GPU from the traversability map.
    pub goal: Option<[f32; 2]>,
    /// Where the caller wants to go (a cell, for example a world goal projected into the
    /// frame), used when `goal` is `None`: the goal is this cell where the map finds it
    /// traversable (smoothed T >= 0.5), else the deepest traversable region in its
    /// direction (`shaders/planning.wgsl`). A goal behind a wall becomes the floor seen
    /// through the opening that leads toward it.
    pub goal_hint: Option<[f32; 2]>,
    /// Start cell (x, y); `None`: bottom centre.
    pub start: Option<[f32; 2]>,
    /// Sigma of the start and goal blobs, in cells.
    pub blob_sigma: f32,
    /// Which conditioning inputs the UNet sees (both, as trained, by default).
    pub conditioning: Conditioning,
}

/// The UNet's conditioning channels beside x_t. Turning one off feeds zeros in its place:
/// an inference-time input ablation of weights trained with both (closed-loop evaluation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct Conditioning {
    /// The start-goal map S_g.
    pub start_goal: bool,
    /// The traversability map T.
    pub traversability: bool,
}

impl Default for Conditioning {
    fn default() -> Self {
        Conditioning {
            start_goal: true,
            traversability: true,
        }
    }
}

impl Default for InferOptions {
    fn default() -> Self {
        InferOptions {
            candidates: 4,
            steps: 20,
            sampler: SamplerKind::Ddim { eta: 0.0 },
            seed: 0,
            goal: None,
            goal_hint: None,
            start: None,
            blob_sigma: 2.0,
            conditioning: Conditioning::default(),
        }
    }
}

/// What depends only on the options and the weights: built once per plan, on the host.
pub struct StepPlan {
    pub timesteps: Vec<i64>,
    pub coefficients: HostTensor,
    pub time_tables: Vec<HostTensor>,
    pub goal: GoalParams,
    pub stochastic: bool,
}

impl StepPlan {
    pub fn new(net: &Network, o: &InferOptions) -> Result<Self> {
        if o.candidates == 0 {
            return Err(Error::InvalidValue {
                what: "candidates".into(),
                detail: "0 (need at least 1)".into(),
            });
        }
        if let SamplerKind::Ddim { eta } = o.sampler {
            if !(eta.is_finite() && eta >= 0.0) {
                return Err(Error::InvalidValue {
                    what: "DDIM eta".into(),
                    detail: format!("{eta}"),
                });
            }
        }
        let cfg = SchedulerConfig {
            kind: o.sampler,
            ..net.config.scheduler.clone()
        };
        let (timesteps, coeffs) = step_coefficients(&cfg, o.steps)?;
        let map = net.config.student.map_size;
        // The run inputs are checked here too: a plan is never built for options that
        // cannot run.
        goal_request(o, map)?;
        let stochastic = coeffs.iter().any(|c| c.sigma != 0.0);
        let data = coefficient_table(&coeffs);
        let time_tables = net
            .unet
            .time_tables(&timesteps.iter().map(|&t| t as f32).collect::<Vec<_>>())?;
        Ok(StepPlan {
            coefficients: HostTensor {
                shape: vec![timesteps.len(), STEP_COEFFICIENT_FLOATS],
                data,
            },
            timesteps,
            time_tables,
            goal: goal_params(map),
            stochastic,
        })
    }
}

/// The goal selection's parameters for a map: 5x5 smoothing, a quarter map excluded ahead
/// of the start, forward distance weight 0.5, a hint Gaussian of a third of the map; a
/// chosen goal on the floor (T >= 0.5) connected to the start's sixteenth of the map.
pub fn goal_params(map: usize) -> GoalParams {
    GoalParams {
        width: map as u32,
        height: map as u32,
        smooth_radius: 2,
        exclude_radius: map as f32 / 4.0,
        distance_weight: 0.5,
        hint_sigma: map as f32 / 3.0,
        floor_threshold: 0.5,
        floor_seed_radius: (map as u32 / 16).max(1),
    }
}

/// The start cell when the options give none: the bottom centre of the map.
pub fn default_start(map: usize) -> [f32; 2] {
    [(map as f32 - 1.0) / 2.0, map as f32 - 1.0]
}

/// The per-inference inputs of the planning kernels for these options, checked.
pub fn goal_request(o: &InferOptions, map: usize) -> Result<GoalRequest> {
    let request = GoalRequest {
        goal: o.goal,
        hint: o.goal_hint,
        start: o.start.unwrap_or_else(|| default_start(map)),
        blob_sigma: o.blob_sigma,
        start_goal_gain: o.conditioning.start_goal as u8 as f32,
        traversability_gain: o.conditioning.traversability as u8 as f32,
    };
    request.check(map)?;
    Ok(request)
}

/// The inference's outputs as backend tensors.
pub struct InferenceTensors<T> {
    /// [1, 1, map, map] in [0, 1].
    pub traversability: T,
    /// [4] = (x, y, score, source).
    pub goal: T,
    /// Final samples [K, 1, map, map] in [-1, 1].
    pub samples: T,
}

/// The tensors one inference reads, already on the backend.
pub struct InferenceInputs<'a, T> {
    /// Normalised pixels [1, 3, H, W].
    pub pixels: &'a T,
    /// Normalised state [1, 6].
    pub state: &'a T,
    /// Goal request [`crate::ops::GOAL_REQUEST_FLOATS`] ([`GoalRequest::to_floats`]).
    pub request: &'a T,
    /// Seed word [1].
    pub seed: &'a T,
}

/// Records (GPU) or evaluates (CPU) one inference of `candidates` heatmaps.
pub fn run_inference<B: Backend>(
    be: &mut B,
    net: &Network,
    plan: &StepPlan,
    candidates: usize,
    inputs: InferenceInputs<'_, B::Tensor>,
) -> Result<InferenceTensors<B::Tensor>> {
    let InferenceInputs {
        pixels,
        state,
        request,
        seed,
    } = inputs;
    let p = net.perceive(be, pixels, state)?;
    let t = p.student.traversability;
    let goal = be.select_goal(&t, request, &plan.goal)?;
    let cond = be.start_goal_map(&t, request, &goal, &plan.goal)?;
    let mut prepared =
        net.unet
            .prepare_denoising(be, &cond, &p.student.z_film, &plan.time_tables)?;
    let coefficients = be.constant(
        "step coefficients",
        &plan.coefficients.data,
        &plan.coefficients.shape,
    )?;
    let map = net.config.student.map_size;
    // Noise key: (seed, stream = step (0 for x_T), element = candidate * map^2 + cell).
    let mut x = be.sample_noise(&[candidates, 1, map, map], seed, 0)?;
    for step in 0..plan.timesteps.len() {
        let eps = net.unet.denoise(be, &x, &mut prepared, step)?;
        let noise = if plan.stochastic {
            Noise::Seeded {
                seed,
                stream: 1 + step as u32,
            }
        } else {
            Noise::None
        };
        x = be.scheduler_step(&x, &eps, 0, noise, &coefficients, step)?;
    }
    Ok(InferenceTensors {
        traversability: t,
        goal,
        samples: x,
    })
}
