//! The method's objectives (candle, differentiable), and the host-side tensors they need.
//!
//! - L_noise = mean (eps_hat - eps)^2 (DDPM epsilon MSE, cosine schedule) with epsilon
//!   prediction, the method's; with sample prediction (`prediction_type: sample`, see
//!   weights/README.md for why the shipped weights use it) the denoising term is the x0 MSE
//!   mean (x0_hat - x0)^2;
//! - L_trav = 1 - E_p[T_teacher], p = softmax(x0_hat / tau) over the map, x0_hat recovered
//!   from eps_hat (or the UNet's output itself with sample prediction), clamped to [-1, 1];
//! - L_distil = mean |T_hat - T_teacher|;
//! - L_g = sum ||p_{i+1} - p_i|| + alpha sum ||p_{i+1} - 2 p_i + p_{i-1}||^2 over the
//!   waypoints of x0_hat, with the engine's waypoint definition
//!   (`embodied_diffusion::geometry::waypoints`): softmax weights of the heat (x0_hat + 1) / 2
//!   at temperature `waypoint_temperature`, centroids of bins along start -> goal; lengths in
//!   map widths.

use candle_core::{Device, Result, Tensor, D};
use embodied_diffusion::sampler::PredictionType;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossWeights {
    pub trav: f64,
    pub distil: f64,
    pub path: f64,
    /// tau of L_trav, on x0 in [-1, 1].
    pub trav_temperature: f64,
    /// alpha of L_g.
    pub smoothness: f64,
    pub waypoints: usize,
    pub waypoint_temperature: f64,
}

impl Default for LossWeights {
    fn default() -> Self {
        LossWeights {
            trav: 0.1,
            distil: 1.0,
            path: 0.05,
            trav_temperature: 0.1,
            smoothness: 0.1,
            waypoints: 8,
            waypoint_temperature: 0.05,
        }
    }
}

pub struct Losses {
    pub total: Tensor,
    /// The denoising term: eps MSE or x0 MSE, per the prediction type.
    pub noise: f32,
    pub trav: f32,
    pub distil: f32,
    pub path: f32,
}

/// Bin membership [B, bins, M*M] of every cell along each sample's start -> goal axis, as
/// the engine's waypoint definition bins them (slabs centred on s = 1/bins, ..., 1; cells
/// outside them: none).
pub fn bin_masks(
    starts: &[[f32; 2]],
    goals: &[[f32; 2]],
    map: usize,
    bins: usize,
    device: &Device,
) -> Result<Tensor> {
    let mut m = vec![0.0f32; starts.len() * bins * map * map];
    for (b, (s, g)) in starts.iter().zip(goals).enumerate() {
        let (ax, ay) = (g[0] - s[0], g[1] - s[1]);
        let l2 = (ax * ax + ay * ay).max(1e-6);
        for y in 0..map {
            for x in 0..map {
                let u = ((x as f32 - s[0]) * ax + (y as f32 - s[1]) * ay) / l2 * bins as f32 - 0.5;
                if (0.0..bins as f32).contains(&u) {
                    let bin = (u as usize).min(bins - 1);
                    m[(b * bins + bin) * map * map + y * map + x] = 1.0;
                }
            }
        }
    }
    Tensor::from_vec(m, (starts.len(), bins, map * map), device)
}

/// Cell centre coordinates [M*M, 2] in map widths.
pub fn cell_coordinates(map: usize, device: &Device) -> Result<Tensor> {
    let v: Vec<f32> = (0..map * map)
        .flat_map(|i| [(i % map) as f32 / map as f32, (i / map) as f32 / map as f32])
        .collect();
    Tensor::from_vec(v, (map * map, 2), device)
}

/// Differentiable waypoints [B, bins, 2] (map widths) of heat [B, M*M] in [0, 1].
pub fn soft_waypoints(
    heat: &Tensor,
    masks: &Tensor,
    coords: &Tensor,
    temperature: f64,
) -> Result<Tensor> {
    let peak = heat.max_keepdim(1)?;
    let w = ((heat.broadcast_sub(&peak)? / temperature)?.exp()?).unsqueeze(1)?; // [B, 1, MM]
    let mw = masks.broadcast_mul(&w)?; // [B, bins, MM]
    let num = mw.matmul(
        &coords
            .unsqueeze(0)?
            .broadcast_as((heat.dim(0)?, coords.dim(0)?, 2))?
            .contiguous()?,
    )?;
    let den = (mw.sum_keepdim(D::Minus1)? + 1e-12)?;
    num.broadcast_div(&den)
}

/// L_g of waypoints [B, n, 2].
pub fn path_loss(p: &Tensor, alpha: f64) -> Result<Tensor> {
    let n = p.dim(1)?;
    let d1 = (p.narrow(1, 1, n - 1)? - p.narrow(1, 0, n - 1)?)?;
    let length = (d1.sqr()?.sum(D::Minus1)? + 1e-12)?.sqrt()?.sum(1)?;
    let d2 = (p.narrow(1, 2, n - 2)? - (p.narrow(1, 1, n - 2)? * 2.0)? + p.narrow(1, 0, n - 2)?)?;
    let smooth = d2.sqr()?.sum(D::Minus1)?.sum(1)?;
    (length + (smooth * alpha)?)?.mean_all()
}

#[allow(clippy::too_many_arguments)]
pub fn losses(
    prediction: PredictionType,
    model_output: &Tensor,
    eps: &Tensor,
    x0_true: &Tensor,
    x_t: &Tensor,
    sqrt_ab: &Tensor,
    sqrt_1mab: &Tensor,
    t_hat: &Tensor,
    t_teacher: &Tensor,
    masks: &Tensor,
    coords: &Tensor,
    w: &LossWeights,
) -> Result<Losses> {
    let b = eps.dim(0)?;
    let distil = (t_hat - t_teacher)?.abs()?.mean_all()?;
    let (noise, x0) = match prediction {
        PredictionType::Epsilon => {
            // x0_hat = (x_t - sqrt(1 - ab) eps_hat) / sqrt(ab), per sample.
            let x0 = x_t
                .broadcast_sub(&model_output.broadcast_mul(sqrt_1mab)?)?
                .broadcast_div(sqrt_ab)?;
            ((model_output - eps)?.sqr()?.mean_all()?, x0)
        }
        PredictionType::Sample => (
            (model_output - x0_true)?.sqr()?.mean_all()?,
            model_output.clone(),
        ),
        PredictionType::V => {
            // v = sqrt(ab) eps - sqrt(1 - ab) x0; x0_hat = sqrt(ab) x_t - sqrt(1 - ab) v_hat.
            let v = (eps.broadcast_mul(sqrt_ab)? - x0_true.broadcast_mul(sqrt_1mab)?)?;
            let x0 = (x_t.broadcast_mul(sqrt_ab)? - model_output.broadcast_mul(sqrt_1mab)?)?;
            ((model_output - v)?.sqr()?.mean_all()?, x0)
        }
    };
    let x0 = x0.clamp(-1.0, 1.0)?;
    let flat = x0.reshape((b, ()))?;
    // Composed: candle-nn's `softmax_last_dim` has no backward pass (L_trav would not train).
    let p = candle_nn::ops::softmax(&(&flat / w.trav_temperature)?, D::Minus1)?;
    let expected_t = (p * t_teacher.reshape((b, ()))?)?.sum(1)?;
    let trav = expected_t.affine(-1.0, 1.0)?.mean_all()?;
    let heat = ((flat + 1.0)? * 0.5)?;
    let wp = soft_waypoints(&heat, masks, coords, w.waypoint_temperature)?;
    let path = path_loss(&wp, w.smoothness)?;
    let total = (&noise + (&trav * w.trav)? + (&distil * w.distil)? + (&path * w.path)?)?;
    Ok(Losses {
        noise: noise.to_scalar()?,
        trav: trav.to_scalar()?,
        distil: distil.to_scalar()?,
        path: path.to_scalar()?,
        total,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// L_g's differentiable waypoints are the engine's (`geometry::heatmap_waypoints`) on
    /// the same heat: one definition of the path a heatmap draws.
    #[test]
    fn soft_waypoints_match_the_engines_waypoints() {
        use embodied_diffusion::geometry::{heatmap_waypoints, WaypointOptions, Waypoints};
        let d = Device::Cpu;
        let m = 64;
        let (start, goal) = ([31.5f32, 63.0], [50.0f32, 9.0]);
        // A noisy band along the axis, so every bin has heat.
        let heat: Vec<f32> = (0..m * m)
            .map(|i| {
                let (x, y) = ((i % m) as f32, (i / m) as f32);
                let t = ((x - start[0]) * (goal[0] - start[0])
                    + (y - start[1]) * (goal[1] - start[1]))
                    / ((goal[0] - start[0]).powi(2) + (goal[1] - start[1]).powi(2));
                let off = ((x - start[0] - t * (goal[0] - start[0])).powi(2)
                    + (y - start[1] - t * (goal[1] - start[1])).powi(2))
                .sqrt();
                (0.9 - 0.15 * off).max(0.0) + 0.05 * ((i * 7919 % 13) as f32 / 13.0)
            })
            .collect();
        let o = WaypointOptions::default();
        let Waypoints::Path(engine) =
            heatmap_waypoints(&heat, m, start.into(), goal.into(), &o).unwrap()
        else {
            panic!("no path")
        };
        let masks = bin_masks(&[start], &[goal], m, o.count, &d).unwrap();
        let soft = soft_waypoints(
            &Tensor::from_vec(heat, (1, m * m), &d).unwrap(),
            &masks,
            &cell_coordinates(m, &d).unwrap(),
            o.temperature as f64,
        )
        .unwrap();
        let soft = soft.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for (b, w) in engine.iter().enumerate() {
            let (x, y) = (soft[2 * b] * m as f32, soft[2 * b + 1] * m as f32);
            assert!(
                (x - w.x).abs() < 1e-3 && (y - w.y).abs() < 1e-3,
                "waypoint {b}: trainer ({x}, {y}) vs engine {w}"
            );
        }
    }

    /// A perfect model under either parameterisation gives a zero denoising term and the
    /// same x0_hat, hence the same L_trav and L_g; a wrong output does not.
    #[test]
    fn epsilon_and_sample_prediction_agree_on_a_perfect_model() {
        let d = Device::Cpu;
        let (b, m) = (2, 8);
        let x0: Vec<f32> = (0..b * m * m)
            .map(|i| if i % 7 == 0 { 1.0 } else { -1.0 })
            .collect();
        let eps: Vec<f32> = (0..b * m * m)
            .map(|i| ((i * 37 % 11) as f32 - 5.0) / 3.0)
            .collect();
        let (sab, s1mab) = ([0.8f32, 0.3], [0.6f32, (1.0f32 - 0.09).sqrt()]);
        let x_t: Vec<f32> = (0..b * m * m)
            .map(|i| sab[i / (m * m)] * x0[i] + s1mab[i / (m * m)] * eps[i])
            .collect();
        let t = |v: Vec<f32>, s: &[usize]| Tensor::from_vec(v, s, &d).unwrap();
        let (x0, eps, x_t) = (
            t(x0, &[b, 1, m, m]),
            t(eps, &[b, 1, m, m]),
            t(x_t, &[b, 1, m, m]),
        );
        let (sab, s1mab) = (
            t(sab.to_vec(), &[b, 1, 1, 1]),
            t(s1mab.to_vec(), &[b, 1, 1, 1]),
        );
        let teacher = t(
            (0..b * m * m).map(|i| (i % 3) as f32 / 2.0).collect(),
            &[b, 1, m, m],
        );
        let masks = bin_masks(
            &[[1.0, 7.0], [0.0, 6.0]],
            &[[6.0, 1.0], [7.0, 0.0]],
            m,
            4,
            &d,
        )
        .unwrap();
        let coords = cell_coordinates(m, &d).unwrap();
        let w = LossWeights {
            waypoints: 4,
            ..Default::default()
        };
        let run = |p: PredictionType, out: &Tensor| {
            losses(
                p, out, &eps, &x0, &x_t, &sab, &s1mab, &teacher, &teacher, &masks, &coords, &w,
            )
            .unwrap()
        };
        let e = run(PredictionType::Epsilon, &eps);
        let s = run(PredictionType::Sample, &x0);
        let v_true =
            (eps.broadcast_mul(&sab).unwrap() - x0.broadcast_mul(&s1mab).unwrap()).unwrap();
        let v = run(PredictionType::V, &v_true);
        assert!(
            e.noise < 1e-12 && s.noise < 1e-12 && v.noise < 1e-12,
            "noise terms {} {} {}",
            e.noise,
            s.noise,
            v.noise
        );
        for (name, l) in [("epsilon", &e), ("v", &v)] {
            assert!(
                (l.trav - s.trav).abs() < 1e-5 && (l.path - s.path).abs() < 1e-5,
                "{name}: trav {} vs {}, path {} vs {}",
                l.trav,
                s.trav,
                l.path,
                s.path
            );
        }
        let wrong = run(PredictionType::Sample, &eps);
        let expected = (eps.clone() - &x0)
            .unwrap()
            .sqr()
            .unwrap()
            .mean_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(
            (wrong.noise - expected).abs() < 1e-6 && wrong.noise > 0.1,
            "x0 MSE {} vs {expected}",
            wrong.noise
        );
    }
}
