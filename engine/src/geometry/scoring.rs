//! Candidate scoring: goal progress plus an artificial potential field (Khatib's repulsive
//! potential on the nearest obstacle point), evaluated only along each candidate path, for
//! a body of a given radius: the repulsion acts on the distance from the body's surface,
//! and a path that brings the body within the safety margin of an obstacle is unsafe.

use glam::Vec3;

use crate::error::{Error, Result};

/// Options of the potential-field score of a path: goal progress, obstacle repulsion, the
/// body.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct ScoreOptions {
    /// Repulsion acts within this distance of an obstacle (metres).
    pub influence: f32,
    /// Weight of goal progress in the score.
    pub goal_weight: f32,
    /// Gain eta of the repulsive potential 0.5 eta (1/d - 1/influence)^2.
    pub repulsion_weight: f32,
    /// Clearance above which a path point counts as safe (metres).
    pub safe_clearance: f32,
    /// Spacing of the points evaluated along each path (metres).
    pub sample_spacing: f32,
    /// Radius of the robot's body (metres): clearances are measured from the path's centre
    /// line, the body's surface is this much closer.
    pub body_radius: f32,
    /// A path is safe when its body surface keeps this distance from every obstacle point
    /// (or at least no less than at the path's start, where the robot already is) over its
    /// first `safety_horizon` metres.
    pub safety_margin: f32,
    /// How much of a path must be safe (metres along it): what the robot drives before it
    /// plans again, with room to stop. A receding-horizon planner follows only the safe
    /// prefix of its path ([`CandidateScore::safe_length`]); infinite: the whole path.
    pub safety_horizon: f32,
    /// Measure distances in the floor plane (x, y), for a body that is a vertical cylinder
    /// over its path (ground robots, whose path lies on the floor while its obstacle points
    /// stand up to the body's height); false: in 3D (drones).
    pub planar: bool,
}

impl Default for ScoreOptions {
    fn default() -> Self {
        ScoreOptions {
            influence: 1.0,
            goal_weight: 1.0,
            repulsion_weight: 0.1,
            safe_clearance: 0.2,
            sample_spacing: 0.05,
            body_radius: 0.25,
            safety_margin: 0.1,
            safety_horizon: 1.5,
            planar: false,
        }
    }
}

impl ScoreOptions {
    /// Checks the weights, radius and margins.
    pub fn validate(&self) -> Result<()> {
        let all = [
            self.influence,
            self.goal_weight,
            self.repulsion_weight,
            self.safe_clearance,
            self.sample_spacing,
            self.body_radius,
            self.safety_margin,
        ];
        if all.iter().any(|v| !v.is_finite() || *v < 0.0)
            || self.safety_horizon.is_nan()
            || self.safety_horizon <= 0.0
            || self.influence == 0.0
            || self.sample_spacing == 0.0
        {
            return Err(Error::InvalidValue { what: "score options".into(), detail: format!("{self:?}: all must be finite and non-negative, influence and sample_spacing positive") });
        }
        Ok(())
    }
}

/// How one candidate path fares.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CandidateScore {
    /// goal_weight * progress - repulsion_weight-scaled mean repulsive potential; higher is better.
    pub score: f32,
    /// The body keeps the safety margin over the safety horizon, or along the whole path
    /// where it is shorter (see [`ScoreOptions`]).
    pub safe: bool,
    /// Length of the path's prefix that keeps the safety margin (metres; the whole length
    /// when it all does).
    pub safe_length: f32,
    /// (|goal - first| - |goal - last|) / |goal - first|: 1 ends at the goal, 0 no closer.
    pub progress: f32,
    /// Mean repulsive potential 0.5 (1/d - 1/influence)^2 along the path (before the gain),
    /// d the distance from the body's surface.
    pub repulsion: f32,
    /// Smallest and mean distance from the path's centre line to an obstacle point (the
    /// body's surface is `body_radius` closer); infinite without obstacles.
    pub min_clearance: f32,
    /// Mean clearance along the path, metres.
    pub mean_clearance: f32,
    /// Fraction of path points with clearance above `safe_clearance`.
    pub safe_fraction: f32,
    /// Number of points evaluated along the path.
    pub samples: usize,
}

/// Points every `spacing` metres along a polyline, both ends included.
pub fn sample_polyline(path: &[Vec3], spacing: f32) -> Vec<Vec3> {
    let mut out = Vec::new();
    if let Some(&first) = path.first() {
        out.push(first);
    }
    for pair in path.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        let n = ((b - a).length() / spacing).ceil().max(1.0) as usize;
        out.extend((1..=n).map(|i| a.lerp(b, i as f32 / n as f32)));
    }
    out
}

/// The obstacle point nearest `p` and its distance, measured in the floor plane where
/// `planar`; `None` without obstacles.
pub fn nearest_obstacle(p: Vec3, obstacles: &[Vec3], planar: bool) -> Option<(Vec3, f32)> {
    obstacles
        .iter()
        .map(|&q| {
            let d2 = if planar {
                q.truncate().distance_squared(p.truncate())
            } else {
                q.distance_squared(p)
            };
            (q, d2)
        })
        .reduce(|best, c| if c.1 < best.1 { c } else { best })
        .map(|(q, d2)| (q, d2.sqrt()))
}

/// Distance from `p` to the nearest obstacle point (infinite when there are none).
pub fn clearance(p: Vec3, obstacles: &[Vec3]) -> f32 {
    nearest_obstacle(p, obstacles, false).map_or(f32::INFINITY, |(_, d)| d)
}

/// Distance in the floor plane from `p` to the nearest obstacle point.
pub fn planar_clearance(p: Vec3, obstacles: &[Vec3]) -> f32 {
    nearest_obstacle(p, obstacles, true).map_or(f32::INFINITY, |(_, d)| d)
}

/// Scores a path (base frame, starting at the robot) against the goal and the obstacles.
/// Brute-force nearest neighbour: a few thousand obstacle points times a few hundred path
/// points per frame is well under a millisecond per candidate.
pub fn score_path(
    path: &[Vec3],
    goal: Vec3,
    obstacles: &[Vec3],
    o: &ScoreOptions,
) -> Result<CandidateScore> {
    o.validate()?;
    if path.len() < 2 || path.iter().any(|p| !p.is_finite()) || !goal.is_finite() {
        return Err(Error::InvalidValue {
            what: "path".into(),
            detail: format!(
                "need at least 2 finite points and a finite goal, got {} points",
                path.len()
            ),
        });
    }
    let samples = sample_polyline(path, o.sample_spacing);
    let distance = |p| {
        if o.planar {
            planar_clearance(p, obstacles)
        } else {
            clearance(p, obstacles)
        }
    };
    // Safe: never closer than radius + margin, or than the robot already stands.
    let keep = (o.body_radius + o.safety_margin).min(distance(path[0]));
    let (mut min_c, mut sum_c, mut safe, mut repulsion) = (f32::INFINITY, 0.0f64, 0usize, 0.0f64);
    let (mut along, mut safe_length, mut unsafe_seen) = (0.0f32, 0.0f32, false);
    for (i, &p) in samples.iter().enumerate() {
        if i > 0 {
            along += p.distance(samples[i - 1]);
        }
        let d = distance(p);
        if d < keep {
            unsafe_seen = true;
        }
        if !unsafe_seen {
            safe_length = along;
        }
        min_c = min_c.min(d);
        sum_c += d as f64;
        if d > o.safe_clearance {
            safe += 1;
        }
        let surface = d - o.body_radius;
        if surface < o.influence {
            let surface = surface.max(1e-2);
            repulsion += 0.5 * ((1.0 / surface - 1.0 / o.influence) as f64).powi(2);
        }
    }
    let n = samples.len();
    let repulsion = (repulsion / n as f64) as f32;
    let first = path[0];
    let last = path[path.len() - 1];
    let start_distance = goal.distance(first).max(1e-3);
    let progress = (start_distance - goal.distance(last)) / start_distance;
    Ok(CandidateScore {
        score: o.goal_weight * progress - o.repulsion_weight * repulsion,
        safe: safe_length >= o.safety_horizon.min(along) - 1e-4,
        safe_length,
        progress,
        repulsion,
        min_clearance: min_c,
        mean_clearance: (sum_c / n as f64) as f32,
        safe_fraction: safe as f32 / n as f32,
        samples: n,
    })
}
