//! Synthetic trajectory supervision, as the method prescribes: start near the image bottom,
//! goal in a distant high-traversability region of the teacher map, K intermediate
//! waypoints along start -> goal with perpendicular N(0, sigma^2) offsets, a natural cubic
//! spline through them, rasterised as a thin trace on the map grid.
//!
//! Rejection: a path whose trace has more than `max_off_fraction` of its cells on teacher
//! values below 0.5 (leaving the traversable region) is redrawn, up to `attempts` times;
//! every redraw counts as a rejection.

use glam::Vec2;
use rand::Rng;
use rand_distr::{Distribution, Normal};

use crate::Error;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisionOptions {
    /// Intermediate waypoints K.
    pub waypoints: usize,
    /// Perpendicular offset standard deviation, as a fraction of |goal - start|.
    pub sigma_fraction: f32,
    /// Start: bottom centre (31.5, 63) on a 64 map, jittered by this sd (cells) sideways.
    pub start_jitter: f32,
    /// Goal candidates: 5x5-smoothed teacher value at least this...
    pub goal_min_traversability: f32,
    /// ...and a goal score at least this fraction of the best (score = smoothed value times
    /// 0.5 + 0.5 distance / max distance, as the engine's goal selection).
    pub goal_score_fraction: f32,
    /// Goals closer than this to the start (cells) are not considered.
    pub goal_min_distance: f32,
    /// Tolerated fraction of trace cells with teacher value below 0.5.
    pub max_off_fraction: f32,
    pub attempts: usize,
}

impl Default for SupervisionOptions {
    fn default() -> Self {
        SupervisionOptions {
            waypoints: 5,
            sigma_fraction: 0.08,
            start_jitter: 1.5,
            goal_min_traversability: 0.6,
            goal_score_fraction: 0.95,
            goal_min_distance: 16.0,
            max_off_fraction: 0.1,
            attempts: 20,
        }
    }
}

/// One supervised path.
#[derive(Debug, Clone, PartialEq)]
pub struct PathSample {
    pub start: Vec2,
    pub goal: Vec2,
    /// Start, the K perturbed waypoints, goal.
    pub control: Vec<Vec2>,
    /// The rasterised trace, 1 on the path, 0 elsewhere, map_size^2.
    pub trace: Vec<u8>,
}

/// Paths for one frame and how many draws were rejected.
#[derive(Debug, Clone, PartialEq)]
pub struct Supervision {
    pub paths: Vec<PathSample>,
    pub rejected: usize,
}

/// Goal cells: distant and highly traversable, per [`SupervisionOptions`].
pub fn goal_candidates(
    teacher: &[f32],
    size: usize,
    start: Vec2,
    o: &SupervisionOptions,
) -> Vec<Vec2> {
    use embodied_diffusion::cpu::planning::{goal_score, smoothed};
    let p = goal_params(size, o.goal_min_distance);
    let scored: Vec<(Vec2, f32)> = (0..size * size)
        .filter(|&i| {
            smoothed(&p, teacher, (i % size) as i32, (i / size) as i32) >= o.goal_min_traversability
        })
        .filter_map(|i| {
            goal_score(&p, teacher, i, start.y)
                .map(|s| (Vec2::new((i % size) as f32, (i / size) as f32), s))
        })
        .collect();
    let best = scored.iter().map(|s| s.1).fold(0.0f32, f32::max);
    scored
        .into_iter()
        .filter(|s| s.1 >= o.goal_score_fraction * best)
        .map(|s| s.0)
        .collect()
}

/// The engine's goal parameters (5x5 smoothing, distance weight 0.5), with the
/// supervision's own exclusion radius.
fn goal_params(size: usize, exclude_radius: f32) -> embodied_diffusion::ops::GoalParams {
    embodied_diffusion::ops::GoalParams {
        exclude_radius,
        ..embodied_diffusion::pipeline::goal_params(size)
    }
}

/// Natural cubic spline through `points`, parametrised by cumulative chord length, sampled
/// every `step` (in the points' units) along the parameter.
pub fn natural_spline(points: &[Vec2], step: f32) -> Vec<Vec2> {
    let n = points.len();
    if n < 3 {
        return points.to_vec();
    }
    let mut t = vec![0.0f32; n];
    for i in 1..n {
        t[i] = t[i - 1] + points[i].distance(points[i - 1]).max(1e-4);
    }
    // Second derivatives M_i with M_0 = M_{n-1} = 0 (natural), by the Thomas algorithm,
    // for x and y together.
    let h: Vec<f32> = (0..n - 1).map(|i| t[i + 1] - t[i]).collect();
    let mut m = vec![Vec2::ZERO; n];
    let (mut c_prime, mut d_prime) = (vec![0.0f32; n], vec![Vec2::ZERO; n]);
    for i in 1..n - 1 {
        let a = h[i - 1];
        let b = 2.0 * (h[i - 1] + h[i]);
        let c = h[i];
        let d = 6.0 * ((points[i + 1] - points[i]) / h[i] - (points[i] - points[i - 1]) / h[i - 1]);
        let denom = b - a * c_prime[i - 1];
        c_prime[i] = c / denom;
        d_prime[i] = (d - d_prime[i - 1] * a) / denom;
    }
    for i in (1..n - 1).rev() {
        m[i] = d_prime[i] - m[i + 1] * c_prime[i];
    }
    let mut out = Vec::new();
    for i in 0..n - 1 {
        let steps = (h[i] / step).ceil().max(1.0) as usize;
        for s in 0..steps {
            let u = s as f32 / steps as f32 * h[i];
            let (a, b) = (h[i] - u, u);
            let p = m[i] * (a * a * a) / (6.0 * h[i])
                + m[i + 1] * (b * b * b) / (6.0 * h[i])
                + (points[i] / h[i] - m[i] * h[i] / 6.0) * a
                + (points[i + 1] / h[i] - m[i + 1] * h[i] / 6.0) * b;
            out.push(p);
        }
    }
    out.push(points[n - 1]);
    out
}

/// Cells (centred at integers) the curve passes through, as a 0/1 trace.
pub fn rasterise(curve: &[Vec2], size: usize) -> Vec<u8> {
    let mut trace = vec![0u8; size * size];
    for p in curve {
        let (x, y) = (p.x.round(), p.y.round());
        if x >= 0.0 && y >= 0.0 && (x as usize) < size && (y as usize) < size {
            trace[y as usize * size + x as usize] = 1;
        }
    }
    trace
}

/// `count` supervised paths on a `size` x `size` teacher map. A map with no distant
/// traversable region gives no paths (the caller redraws the frame).
pub fn supervise(
    teacher: &[f32],
    size: usize,
    count: usize,
    rng: &mut impl Rng,
    o: &SupervisionOptions,
) -> Result<Supervision, Error> {
    if teacher.len() != size * size {
        return Err(Error::Invalid(format!(
            "teacher map has {} values, expected {size}x{size}",
            teacher.len()
        )));
    }
    if o.waypoints == 0 || o.attempts == 0 || o.sigma_fraction.is_nan() || o.sigma_fraction < 0.0 {
        return Err(Error::Invalid(format!(
            "supervision options {o:?}: need waypoints >= 1, attempts >= 1, sigma >= 0"
        )));
    }
    let jitter = Normal::new(0.0f32, o.start_jitter.max(1e-6)).expect("sd > 0");
    let edge = size as f32 - 1.0;
    let mut paths = Vec::with_capacity(count);
    let mut rejected = 0;
    for _ in 0..count {
        let start = Vec2::new(
            (edge * 0.5 + jitter.sample(rng)).clamp(0.0, edge),
            edge - jitter.sample(rng).abs().min(2.0),
        );
        let goals = goal_candidates(teacher, size, start, o);
        if goals.is_empty() {
            return Ok(Supervision { paths, rejected });
        }
        let goal = goals[rng.random_range(0..goals.len())];
        let axis = goal - start;
        let perp = axis.perp().normalize();
        let offset =
            Normal::new(0.0f32, (o.sigma_fraction * axis.length()).max(1e-6)).expect("sd > 0");
        for attempt in 0..o.attempts {
            // The last attempt is the straight line (sigma 0): if even it leaves the
            // traversable region, the goal is not reachable on the map and no path is kept.
            let sigma_scale = if attempt + 1 == o.attempts { 0.0 } else { 1.0 };
            let mut control = vec![start];
            for k in 1..=o.waypoints {
                let f = k as f32 / (o.waypoints + 1) as f32;
                control.push(start + axis * f + perp * offset.sample(rng) * sigma_scale);
            }
            control.push(goal);
            let trace = rasterise(&natural_spline(&control, 0.25), size);
            let (on, off) = trace.iter().zip(teacher).filter(|(c, _)| **c == 1).fold(
                (0usize, 0usize),
                |(on, off), (_, &t)| {
                    if t < 0.5 {
                        (on, off + 1)
                    } else {
                        (on + 1, off)
                    }
                },
            );
            if (off as f32) <= o.max_off_fraction * (on + off) as f32 {
                paths.push(PathSample {
                    start,
                    goal,
                    control,
                    trace,
                });
                break;
            }
            rejected += 1;
        }
    }
    Ok(Supervision { paths, rejected })
}
