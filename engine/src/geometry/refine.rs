//! Candidate refinement: an elastic band on a lifted path. The network draws a path a few
//! centimetres off where the body fits (through a 1 m window a body of radius 0.25 m with a
//! 0.1 m margin has a corridor of 0.3 m for its centre line); pushing each point of the path
//! horizontally away from the obstacle points it is too close to, with a little smoothing
//! and a bound on how far it may move, keeps what the candidate means (this opening, that
//! side of the box) and makes it safe where a nearby path is.

use glam::Vec3;

use super::scoring::{nearest_obstacle, sample_polyline, ScoreOptions};
use crate::error::{Error, Result};

/// How far and how a candidate may be bent.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct RefineOptions {
    /// Spacing of the band's points (metres).
    pub spacing: f32,
    /// Relaxation sweeps over the band.
    pub iterations: usize,
    /// Largest push of one point in one sweep (metres).
    pub step: f32,
    /// Clearance the push aims for beyond body radius + safety margin (metres), so that
    /// the refined path is safe with a little to spare.
    pub buffer: f32,
    /// Largest horizontal distance a point may move from the path as drawn (metres).
    pub max_shift: f32,
    /// Pull of each interior point toward the midpoint of its neighbours per sweep (0-1).
    pub smoothing: f32,
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            spacing: 0.1,
            iterations: 40,
            step: 0.03,
            buffer: 0.03,
            max_shift: 0.35,
            smoothing: 0.25,
        }
    }
}

impl RefineOptions {
    /// Checks the distances and the smoothing.
    pub fn validate(&self) -> Result<()> {
        let positive = [self.spacing, self.step, self.max_shift];
        if positive.iter().any(|v| !(v.is_finite() && *v > 0.0))
            || !(self.buffer.is_finite() && self.buffer >= 0.0)
            || !(0.0..=1.0).contains(&self.smoothing)
        {
            return Err(Error::InvalidValue {
                what: "refine options".into(),
                detail: format!("{self:?}: spacing, step and max_shift must be positive, buffer non-negative, smoothing within 0-1"),
            });
        }
        Ok(())
    }
}

/// The path (base frame, starting at the robot, which stays where it is) bent away from
/// `obstacles`: resampled every `spacing` metres, then `iterations` sweeps in which each
/// later point moves horizontally (a drone holds its altitude, a ground robot stays on
/// the floor) and across the path away from its nearest obstacle point while nearer than
/// body radius + safety margin + buffer (distances in the floor plane where
/// `score.planar`; an obstacle nearly dead ahead pushes nothing), and interior points
/// toward their neighbours' midpoint; no point moves more than `max_shift` from where the
/// resampled path put it. Without obstacles the resampled path.
pub fn refine_path(
    path: &[Vec3],
    obstacles: &[Vec3],
    score: &ScoreOptions,
    o: &RefineOptions,
) -> Result<Vec<Vec3>> {
    o.validate()?;
    if path.len() < 2 || path.iter().any(|p| !p.is_finite()) {
        return Err(Error::InvalidValue {
            what: "path".into(),
            detail: format!("need at least 2 finite points, got {} points", path.len()),
        });
    }
    let drawn = sample_polyline(path, o.spacing);
    let mut band = drawn.clone();
    if obstacles.is_empty() {
        return Ok(band);
    }
    let want = score.body_radius + score.safety_margin + o.buffer;
    for _ in 0..o.iterations {
        for i in 1..band.len() {
            let p = band[i];
            let mut moved = p.truncate();
            let near = nearest_obstacle(p, obstacles, score.planar).filter(|&(_, d)| d < want);
            if let Some((q, d)) = near {
                // Push across the path only: along it a push would fold the band back onto
                // the robot (a path into a wall is not a path around it).
                let ahead = band[(i + 1).min(band.len() - 1)].truncate() - band[i - 1].truncate();
                let away = (p.truncate() - q.truncate()).normalize_or_zero();
                let across = match ahead.try_normalize() {
                    Some(t) => away - away.dot(t) * t,
                    None => away,
                };
                if across.length() > 0.1 {
                    moved += across.normalize() * (want - d).min(o.step);
                }
            }
            if i + 1 < band.len() {
                let mid = (band[i - 1].truncate() + band[i + 1].truncate()) * 0.5;
                moved += (mid - moved) * o.smoothing;
            }
            let shift = moved - drawn[i].truncate();
            if shift.length() > o.max_shift {
                moved = drawn[i].truncate() + shift.normalize() * o.max_shift;
            }
            band[i] = moved.extend(p.z);
        }
    }
    Ok(band)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::score_path;

    /// A wall across x = 1.5 (points every 2 cm, 0.1-0.5 m high), open where |y - centre|
    /// < half_gap (no opening when half_gap is 0).
    fn wall(centre: f32, half_gap: f32) -> Vec<Vec3> {
        (0..=200)
            .map(|i| -2.0 + 0.02 * i as f32)
            .filter(|y| (y - centre).abs() >= half_gap || half_gap == 0.0)
            .flat_map(|y| [0.1f32, 0.3, 0.5].map(|z| Vec3::new(1.5, y, z)))
            .collect()
    }

    fn planar() -> ScoreOptions {
        ScoreOptions {
            planar: true,
            safety_horizon: f32::INFINITY,
            ..Default::default()
        }
    }

    /// A straight path through a 1 m opening, drawn 0.22 m off its centre line (0.28 m from
    /// one edge: unsafe for a 0.25 m body with a 0.1 m margin), becomes safe, still through
    /// the opening, with the start in place and no point moved beyond max_shift.
    #[test]
    fn a_path_off_the_centre_of_an_opening_is_bent_through_it() {
        let obstacles = wall(0.0, 0.5);
        let path = [Vec3::new(0.0, 0.22, 0.0), Vec3::new(3.0, 0.22, 0.0)];
        let o = planar();
        let goal = path[1];
        assert!(!score_path(&path, goal, &obstacles, &o).unwrap().safe);
        let r = RefineOptions::default();
        let bent = refine_path(&path, &obstacles, &o, &r).unwrap();
        assert_eq!(bent[0], path[0]);
        let s = score_path(&bent, goal, &obstacles, &o).unwrap();
        assert!(s.safe, "min clearance {}", s.min_clearance);
        let at_wall = bent
            .iter()
            .min_by(|a, b| (a.x - 1.5).abs().total_cmp(&(b.x - 1.5).abs()))
            .unwrap();
        assert!(
            at_wall.y.abs() < 0.15,
            "crosses the wall at y = {}",
            at_wall.y
        );
        let drawn = sample_polyline(&path, r.spacing);
        assert_eq!(bent.len(), drawn.len());
        for (b, d) in bent.iter().zip(&drawn) {
            assert!((b.truncate() - d.truncate()).length() <= r.max_shift + 1e-5);
            assert_eq!(b.z, d.z, "points move horizontally only");
        }
    }

    /// A closed wall stays closed: the band cannot carry a path through it, so the bent
    /// path is no safer than drawn; without obstacles the path is only resampled; a path
    /// whose opening lies beyond max_shift stays unsafe.
    #[test]
    fn refinement_finds_no_way_where_there_is_none() {
        let o = planar();
        let path = [Vec3::new(0.0, 0.0, 0.0), Vec3::new(3.0, 0.0, 0.0)];
        let r = RefineOptions::default();
        for obstacles in [wall(0.0, 0.0), wall(1.2, 0.5)] {
            let bent = refine_path(&path, &obstacles, &o, &r).unwrap();
            assert!(!score_path(&bent, path[1], &obstacles, &o).unwrap().safe);
        }
        // Square into a closed wall the band is not folded back onto the robot: it still
        // reaches the wall's side of the room, and nothing pushes across the path, so it
        // stays as drawn.
        let into = refine_path(&path, &wall(0.0, 0.0), &o, &r).unwrap();
        assert!(
            into.last().unwrap().x > 1.0,
            "folded back to {:?}",
            into.last()
        );
        let drawn = sample_polyline(&path, r.spacing);
        assert!(
            into.iter().zip(&drawn).all(|(a, b)| a.distance(*b) < 1e-3),
            "bent along the path: {into:?}"
        );
        let free = refine_path(&path, &[], &o, &r).unwrap();
        assert_eq!(free, sample_polyline(&path, r.spacing));
        let bad = RefineOptions {
            smoothing: 1.5,
            ..r
        };
        assert!(refine_path(&path, &[], &o, &bad).is_err());
        assert!(refine_path(&path[..1], &[], &o, &r).is_err());
    }
}
