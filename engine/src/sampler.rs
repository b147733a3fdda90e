//! Diffusion schedules and sampler steps with diffusers' semantics: the cosine schedule
//! (`squaredcos_cap_v2`), timestep spacings, DDPM (`variance_type="fixed_small"`) and DDIM
//! steps, epsilon or sample prediction, x0 clipping. The host reduces every step to the
//! affine coefficients of `shaders/sampler.wgsl` ([`StepCoefficients`]), once per plan.

use serde_json::{json, Value};

use crate::error::{Error, Result};
use crate::model::config::Json;
use crate::ops::StepCoefficients;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimestepSpacing {
    Trailing,
    Leading,
    Linspace,
}

/// Serialised as `"ddim"` (eta 0), `"ddpm"`, or `{"ddim": {"eta": 0.5}}`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(from = "serde_repr::Sampler", into = "serde_repr::Sampler")
)]
pub enum SamplerKind {
    Ddpm,
    /// DDIM with stochasticity `eta` (0: deterministic).
    Ddim {
        eta: f32,
    },
}

impl SamplerKind {
    /// `ddim` (deterministic, eta 0), `ddim:<eta>` or `ddpm`.
    pub fn parse(s: &str) -> Result<Self> {
        match s.split_once(':') {
            None if s == "ddim" => Ok(SamplerKind::Ddim { eta: 0.0 }),
            None if s == "ddpm" => Ok(SamplerKind::Ddpm),
            Some(("ddim", eta)) => match eta.parse::<f32>() {
                Ok(eta) if eta.is_finite() && eta >= 0.0 => Ok(SamplerKind::Ddim { eta }),
                _ => Err(Error::InvalidValue {
                    what: "DDIM eta".into(),
                    detail: format!("`{eta}` (need a finite number >= 0)"),
                }),
            },
            _ => Err(Error::InvalidValue {
                what: "sampler".into(),
                detail: format!("`{s}` (expected ddim, ddim:<eta> or ddpm)"),
            }),
        }
    }
}

impl Default for SamplerKind {
    /// Deterministic DDIM, the method's sampler.
    fn default() -> Self {
        SamplerKind::Ddim { eta: 0.0 }
    }
}

#[cfg(feature = "serde")]
mod serde_repr {
    #[derive(serde::Serialize, serde::Deserialize)]
    #[serde(rename_all = "snake_case")]
    pub enum Name {
        Ddim,
        Ddpm,
    }

    #[derive(serde::Serialize, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Ddim {
        pub eta: f32,
    }

    #[derive(serde::Serialize, serde::Deserialize)]
    #[serde(untagged)]
    pub enum Sampler {
        Name(Name),
        Ddim { ddim: Ddim },
    }

    impl From<Sampler> for super::SamplerKind {
        fn from(s: Sampler) -> Self {
            match s {
                Sampler::Name(Name::Ddim) => super::SamplerKind::Ddim { eta: 0.0 },
                Sampler::Name(Name::Ddpm) => super::SamplerKind::Ddpm,
                Sampler::Ddim { ddim } => super::SamplerKind::Ddim { eta: ddim.eta },
            }
        }
    }

    impl From<super::SamplerKind> for Sampler {
        fn from(k: super::SamplerKind) -> Self {
            match k {
                super::SamplerKind::Ddpm => Sampler::Name(Name::Ddpm),
                super::SamplerKind::Ddim { eta: 0.0 } => Sampler::Name(Name::Ddim),
                super::SamplerKind::Ddim { eta } => Sampler::Ddim {
                    ddim: Ddim { eta },
                },
            }
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PredictionType {
    /// The noise (diffusers' `epsilon`, the method's choice).
    Epsilon,
    /// x0 itself (`sample`).
    Sample,
    /// v = sqrt(ab) eps - sqrt(1 - ab) x0 (`v_prediction`, Salimans & Ho 2022): well
    /// conditioned at both ends of the schedule, where epsilon's x0 estimate divides by
    /// sqrt(ab) ~ 0 near t = 999.
    V,
}

impl PredictionType {
    /// diffusers' `prediction_type` string.
    pub fn diffusers_name(self) -> &'static str {
        match self {
            PredictionType::Epsilon => "epsilon",
            PredictionType::Sample => "sample",
            PredictionType::V => "v_prediction",
        }
    }
}

/// A scheduler's configuration (the diffusers fields the engine implements).
#[derive(Debug, Clone, PartialEq)]
pub struct SchedulerConfig {
    pub kind: SamplerKind,
    pub num_train_timesteps: usize,
    pub spacing: TimestepSpacing,
    pub steps_offset: usize,
    pub prediction: PredictionType,
    /// x0 is clamped to +-this when set (`clip_sample` with `clip_sample_range`).
    pub clip_sample_range: Option<f32>,
    /// DDIM's `set_alpha_to_one`: alpha_prod of the step past t = 0 is 1 (else alphas_cumprod[0]).
    pub set_alpha_to_one: bool,
}

impl Default for SchedulerConfig {
    fn default() -> Self {
        SchedulerConfig {
            kind: SamplerKind::Ddim { eta: 0.0 },
            num_train_timesteps: 1000,
            spacing: TimestepSpacing::Trailing,
            steps_offset: 0,
            prediction: PredictionType::Epsilon,
            clip_sample_range: Some(1.0),
            set_alpha_to_one: true,
        }
    }
}

impl SchedulerConfig {
    /// Reads a diffusers `DDPMScheduler` / `DDIMScheduler` config.
    pub fn from_json(v: &Value, kind: SamplerKind) -> Result<Self> {
        let j = Json::new("scheduler config", v)?;
        j.require("beta_schedule", &[json!("squaredcos_cap_v2")])?;
        j.require("thresholding", &[json!(false)])?;
        j.require("rescale_betas_zero_snr", &[json!(false)])?;
        j.require("trained_betas", &[Value::Null])?;
        if kind == SamplerKind::Ddpm {
            j.require("variance_type", &[json!("fixed_small")])?;
        }
        let spacing = match v["timestep_spacing"].as_str().unwrap_or("leading") {
            "trailing" => TimestepSpacing::Trailing,
            "leading" => TimestepSpacing::Leading,
            "linspace" => TimestepSpacing::Linspace,
            other => {
                return Err(Error::Unsupported {
                    option: "timestep_spacing".into(),
                    value: other.into(),
                })
            }
        };
        let prediction = match v["prediction_type"].as_str().unwrap_or("epsilon") {
            "epsilon" => PredictionType::Epsilon,
            "sample" => PredictionType::Sample,
            "v_prediction" => PredictionType::V,
            other => {
                return Err(Error::Unsupported {
                    option: "prediction_type".into(),
                    value: other.into(),
                })
            }
        };
        let clip = j.bool_or("clip_sample", true)?;
        Ok(SchedulerConfig {
            kind,
            num_train_timesteps: j.usize_or("num_train_timesteps", 1000)?,
            spacing,
            steps_offset: j.usize_or("steps_offset", 0)?,
            prediction,
            clip_sample_range: if clip {
                Some(j.f32_or("clip_sample_range", 1.0)?)
            } else {
                None
            },
            set_alpha_to_one: j.bool_or("set_alpha_to_one", true)?,
        })
    }
}

/// `betas_for_alpha_bar` with the cosine alpha bar (max beta 0.999) as float32 betas, and
/// their cumulative product of (1 - beta) as torch computes it on the CPU (f32 values,
/// double accumulator).
pub fn cosine_alphas_cumprod(num_train_timesteps: usize) -> Vec<f64> {
    let alpha_bar = |t: f64| {
        ((t + 0.008) / 1.008 * std::f64::consts::PI / 2.0)
            .cos()
            .powi(2)
    };
    let t = num_train_timesteps as f64;
    let mut acc = 1.0f64;
    (0..num_train_timesteps)
        .map(|i| {
            let beta =
                (1.0 - alpha_bar((i + 1) as f64 / t) / alpha_bar(i as f64 / t)).min(0.999) as f32;
            let alpha = 1.0f32 - beta;
            acc *= alpha as f64;
            acc as f32 as f64
        })
        .collect()
}

/// The inference timesteps, from noisiest to cleanest, as diffusers' `set_timesteps`.
pub fn timesteps(c: &SchedulerConfig, steps: usize) -> Result<Vec<i64>> {
    let t = c.num_train_timesteps;
    if steps == 0 || steps > t {
        return Err(Error::InvalidValue {
            what: "number of inference steps".into(),
            detail: format!("{steps} (must be 1..={t})"),
        });
    }
    let ts: Vec<i64> = match c.spacing {
        TimestepSpacing::Linspace => (0..steps)
            .rev()
            .map(|i| {
                let v = if steps == 1 {
                    0.0
                } else {
                    i as f64 * (t - 1) as f64 / (steps - 1) as f64
                };
                v.round_ties_even() as i64
            })
            .collect(),
        TimestepSpacing::Leading => {
            let ratio = t / steps;
            (0..steps)
                .rev()
                .map(|i| (i * ratio) as i64 + c.steps_offset as i64)
                .collect()
        }
        TimestepSpacing::Trailing => {
            let ratio = t as f64 / steps as f64;
            // np.round(np.arange(T, 0, -ratio)) - 1
            (0..steps)
                .map(|i| (t as f64 - i as f64 * ratio).round_ties_even() as i64 - 1)
                .collect()
        }
    };
    Ok(ts)
}

/// Per-step affine coefficients of the sampler kernel, one per inference step.
pub fn step_coefficients(
    c: &SchedulerConfig,
    steps: usize,
) -> Result<(Vec<i64>, Vec<StepCoefficients>)> {
    let ts = timesteps(c, steps)?;
    let ac = cosine_alphas_cumprod(c.num_train_timesteps);
    let clip = c.clip_sample_range.unwrap_or(0.0);
    let mut out = Vec::with_capacity(ts.len());
    for (i, &t) in ts.iter().enumerate() {
        let a = ac[t as usize];
        let b = 1.0 - a;
        let (x0_from_x, x0_from_model) = match c.prediction {
            PredictionType::Epsilon => (1.0 / a.sqrt(), -b.sqrt() / a.sqrt()),
            PredictionType::Sample => (0.0, 1.0),
            PredictionType::V => (a.sqrt(), -b.sqrt()),
        };
        let k = match c.kind {
            SamplerKind::Ddpm => {
                let prev = ts.get(i + 1).copied().unwrap_or(-1);
                let a_prev = if prev >= 0 { ac[prev as usize] } else { 1.0 };
                let alpha_t = a / a_prev;
                let beta_t = 1.0 - alpha_t;
                let variance = ((1.0 - a_prev) / (1.0 - a) * beta_t).max(1e-20);
                StepCoefficients {
                    x0_from_x: x0_from_x as f32,
                    x0_from_model: x0_from_model as f32,
                    clip,
                    c_x0: (a_prev.sqrt() * beta_t / b) as f32,
                    c_x: (alpha_t.sqrt() * (1.0 - a_prev) / b) as f32,
                    c_model: 0.0,
                    sigma: if t > 0 { variance.sqrt() as f32 } else { 0.0 },
                    _pad: 0.0,
                }
            }
            SamplerKind::Ddim { eta } => {
                let prev = t - (c.num_train_timesteps / steps) as i64;
                let a_prev = if prev >= 0 {
                    ac[prev as usize]
                } else if c.set_alpha_to_one {
                    1.0
                } else {
                    ac[0]
                };
                let b_prev = 1.0 - a_prev;
                let variance = (b_prev / b) * (1.0 - a / a_prev);
                let std = eta as f64 * variance.sqrt();
                let dir = (1.0 - a_prev - std * std).max(0.0).sqrt();
                // pred_epsilon is the model output (epsilon), (x - sqrt(a) x0) / sqrt(b)
                // (sample) or sqrt(a) v + sqrt(b) x (v), from the unclipped output.
                let (c_x, c_model) = match c.prediction {
                    PredictionType::Epsilon => (0.0, dir),
                    PredictionType::Sample => (dir / b.sqrt(), -dir * a.sqrt() / b.sqrt()),
                    PredictionType::V => (dir * b.sqrt(), dir * a.sqrt()),
                };
                StepCoefficients {
                    x0_from_x: x0_from_x as f32,
                    x0_from_model: x0_from_model as f32,
                    clip,
                    c_x0: a_prev.sqrt() as f32,
                    c_x: c_x as f32,
                    c_model: c_model as f32,
                    sigma: std as f32,
                    _pad: 0.0,
                }
            }
        };
        out.push(k);
    }
    Ok((ts, out))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sampler_names_parse_and_bad_ones_say_what_is_expected() {
        assert_eq!(
            SamplerKind::parse("ddim").unwrap(),
            SamplerKind::Ddim { eta: 0.0 }
        );
        assert_eq!(
            SamplerKind::parse("ddim:0.5").unwrap(),
            SamplerKind::Ddim { eta: 0.5 }
        );
        assert_eq!(SamplerKind::parse("ddpm").unwrap(), SamplerKind::Ddpm);
        for bad in ["euler", "ddim:-1", "ddim:nan", "ddpm:1", ""] {
            assert!(SamplerKind::parse(bad).is_err(), "{bad}");
        }
        let e = SamplerKind::parse("euler").unwrap_err().to_string();
        assert!(e.contains("ddim, ddim:<eta> or ddpm"), "{e}");
    }

    #[test]
    fn spacings_match_diffusers() {
        let c = |spacing| SchedulerConfig {
            spacing,
            ..Default::default()
        };
        assert_eq!(
            timesteps(&c(TimestepSpacing::Trailing), 4).unwrap(),
            vec![999, 749, 499, 249]
        );
        assert_eq!(
            timesteps(&c(TimestepSpacing::Leading), 4).unwrap(),
            vec![750, 500, 250, 0]
        );
        assert_eq!(
            timesteps(&c(TimestepSpacing::Linspace), 4).unwrap(),
            vec![999, 666, 333, 0]
        );
        assert_eq!(
            timesteps(&c(TimestepSpacing::Trailing), 3).unwrap(),
            vec![999, 666, 332]
        );
        assert!(timesteps(&c(TimestepSpacing::Trailing), 0).is_err());
    }

    #[test]
    fn cosine_schedule_is_monotone_and_ends_near_zero() {
        let ac = cosine_alphas_cumprod(1000);
        assert!(ac.windows(2).all(|w| w[1] < w[0]));
        assert!(ac[0] > 0.9999 && ac[999] < 1e-4, "{} {}", ac[0], ac[999]);
    }
}
