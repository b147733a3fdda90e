//! The method's objectives (candle, differentiable), and the host-side tensors they need.
//!
//! - L_noise = mean (eps_hat - eps)^2 (DDPM epsilon MSE, cosine schedule);
//! - L_trav = 1 - E_p[T_teacher], p = softmax(x0_hat / tau) over the map, x0_hat recovered
//!   from eps_hat and clamped to [-1, 1];
//! - L_distil = mean |T_hat - T_teacher|;
//! - L_g = sum ||p_{i+1} - p_i|| + alpha sum ||p_{i+1} - 2 p_i + p_{i-1}||^2 over the
//!   waypoints of x0_hat, with the engine's waypoint definition
//!   (`embodied_diffusion::geometry::waypoints`): softmax weights of the heat (x0_hat + 1) / 2
//!   at temperature `waypoint_temperature`, centroids of bins along start -> goal; lengths in
//!   map widths.

use candle_core::{Device, Result, Tensor, D};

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
        LossWeights { trav: 0.1, distil: 1.0, path: 0.05, trav_temperature: 0.1, smoothness: 0.1, waypoints: 8, waypoint_temperature: 0.05 }
    }
}

pub struct Losses {
    pub total: Tensor,
    pub noise: f32,
    pub trav: f32,
    pub distil: f32,
    pub path: f32,
}

/// Bin membership [B, bins, M*M] of every cell along each sample's start -> goal axis, as
/// the engine's waypoint definition bins them (cells outside [0, 1] along the axis: none).
pub fn bin_masks(starts: &[[f32; 2]], goals: &[[f32; 2]], map: usize, bins: usize, device: &Device) -> Result<Tensor> {
    let mut m = vec![0.0f32; starts.len() * bins * map * map];
    for (b, (s, g)) in starts.iter().zip(goals).enumerate() {
        let (ax, ay) = (g[0] - s[0], g[1] - s[1]);
        let l2 = (ax * ax + ay * ay).max(1e-6);
        for y in 0..map {
            for x in 0..map {
                let t = ((x as f32 - s[0]) * ax + (y as f32 - s[1]) * ay) / l2;
                if (0.0..=1.0).contains(&t) {
                    let bin = ((t * bins as f32) as usize).min(bins - 1);
                    m[(b * bins + bin) * map * map + y * map + x] = 1.0;
                }
            }
        }
    }
    Tensor::from_vec(m, (starts.len(), bins, map * map), device)
}

/// Cell centre coordinates [M*M, 2] in map widths.
pub fn cell_coordinates(map: usize, device: &Device) -> Result<Tensor> {
    let v: Vec<f32> = (0..map * map).flat_map(|i| [(i % map) as f32 / map as f32, (i / map) as f32 / map as f32]).collect();
    Tensor::from_vec(v, (map * map, 2), device)
}

/// Differentiable waypoints [B, bins, 2] (map widths) of heat [B, M*M] in [0, 1].
pub fn soft_waypoints(heat: &Tensor, masks: &Tensor, coords: &Tensor, temperature: f64) -> Result<Tensor> {
    let peak = heat.max_keepdim(1)?;
    let w = ((heat.broadcast_sub(&peak)? / temperature)?.exp()?).unsqueeze(1)?; // [B, 1, MM]
    let mw = masks.broadcast_mul(&w)?; // [B, bins, MM]
    let num = mw.matmul(&coords.unsqueeze(0)?.broadcast_as((heat.dim(0)?, coords.dim(0)?, 2))?.contiguous()?)?;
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
    eps_hat: &Tensor,
    eps: &Tensor,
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
    let noise = (eps_hat - eps)?.sqr()?.mean_all()?;
    let distil = (t_hat - t_teacher)?.abs()?.mean_all()?;
    // x0_hat = (x_t - sqrt(1 - ab) eps_hat) / sqrt(ab), per sample.
    let x0 = x_t.broadcast_sub(&eps_hat.broadcast_mul(sqrt_1mab)?)?.broadcast_div(sqrt_ab)?.clamp(-1.0, 1.0)?;
    let flat = x0.reshape((b, ()))?;
    let p = candle_nn::ops::softmax_last_dim(&(&flat / w.trav_temperature)?)?;
    let expected_t = (p * t_teacher.reshape((b, ()))?)?.sum(1)?;
    let trav = expected_t.affine(-1.0, 1.0)?.mean_all()?;
    let heat = ((flat + 1.0)? * 0.5)?;
    let wp = soft_waypoints(&heat, masks, coords, w.waypoint_temperature)?;
    let path = path_loss(&wp, w.smoothness)?;
    let total = (&noise + (&trav * w.trav)? + (&distil * w.distil)? + (&path * w.path)?)?;
    Ok(Losses { noise: noise.to_scalar()?, trav: trav.to_scalar()?, distil: distil.to_scalar()?, path: path.to_scalar()?, total })
}
