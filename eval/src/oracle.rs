//! The oracle planner: A* on the scene's true geometry, for judging whether a suite is fair.
//! It sees what no policy sees (every solid, every floor hazard, the exact collision rule of
//! [`keep_out_clearance`](crate::clearance::keep_out_clearance)) and
//! its path is tracked by the same controller as every other policy, so where it fails, the
//! scene, the collision model or the controller is to blame, not the planner.
//!
//! The floor is a grid of `cell`-sized squares; a cell is free when the body centred on it
//! keeps `radius + margin` from everything in its height band. A* (8-connected, octile
//! heuristic) finds the cell path, and a line-of-sight pass (string pulling, checking the
//! segment every half cell) shortens it into few straight legs that still keep the margin.
//! When no path keeps the margin, smaller margins are tried, down to none.

use glam::{Vec2, Vec3};

use crate::clearance::keep_out_clearance;
use crate::reach::{Grid, GRID_CELL_M};
use crate::world::Scenario;

/// Grid and inflation of the oracle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OracleOptions {
    /// Grid cell side (metres).
    pub cell: f32,
    /// Distance kept from obstacles beyond the body radius (metres).
    pub margin: f32,
}

impl Default for OracleOptions {
    fn default() -> Self {
        OracleOptions {
            cell: GRID_CELL_M,
            margin: 0.12,
        }
    }
}

/// True when every point of the segment (every half cell) keeps `keep` of body clearance.
fn segment_keeps(s: &Scenario, band: (f32, f32), a: Vec2, b: Vec2, keep: f32, cell: f32) -> bool {
    let n = ((b - a).length() / (0.5 * cell)).ceil().max(1.0) as usize;
    (1..=n).all(|k| keep_out_clearance(&s.scene, a.lerp(b, k as f32 / n as f32), band) >= keep)
}

/// The oracle's path from `from` (world x, y) to the scenario's goal, as world points at the
/// robot's height `z`, `from` first; `None` when not even a margin-free path exists.
pub fn oracle_path(s: &Scenario, from: Vec2, z: f32, o: &OracleOptions) -> Option<Vec<Vec3>> {
    let band = s.embodiment.body_band(z);
    let grid = Grid::new(&s.scene, band, o.cell);
    let goal = s.goal.truncate();
    let (start, end) = (grid.index(from), grid.index(goal));
    let radius = s.embodiment.radius;
    for fraction in [1.0, 0.5, 0.0] {
        let keep = radius + o.margin * fraction;
        let Some(cells) = grid.astar(start, end, keep) else {
            continue;
        };
        // Cell centres, with the exact endpoints in place of their cells' centres.
        let mut points: Vec<Vec2> = cells.iter().map(|&i| grid.centre(i)).collect();
        points[0] = from;
        *points.last_mut().expect("A* paths hold the start") = goal;
        // String pulling: from each kept point, jump to the farthest point in sight.
        let mut pulled = vec![points[0]];
        let mut at = 0;
        while at + 1 < points.len() {
            let mut next = at + 1;
            for j in (at + 2..points.len()).rev() {
                if segment_keeps(s, band, points[at], points[j], keep, o.cell) {
                    next = j;
                    break;
                }
            }
            pulled.push(points[next]);
            at = next;
        }
        return Some(pulled.into_iter().map(|p| p.extend(z)).collect());
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clearance::clearance;
    use embodied_diffusion_scenes::SceneKind;

    /// Through a gate the oracle's legs keep the margin and pass the embodiment's own
    /// opening: the straight line collides there (see the episode tests), the oracle's path
    /// never comes closer than radius + margin except at its two ends.
    #[test]
    fn the_oracle_path_keeps_its_margin_through_a_gate() {
        for e in ["ugv", "uav"] {
            for seed in 0..3 {
                let s = Scenario::new("G", SceneKind::Gate, seed, e).unwrap();
                let o = OracleOptions::default();
                let z = s.start.position.z;
                let band = s.embodiment.body_band(z);
                let path = oracle_path(&s, s.start.position.truncate(), z, &o).unwrap();
                assert_eq!(path[0].truncate(), s.start.position.truncate());
                assert_eq!(path.last().unwrap().truncate(), s.goal.truncate());
                let keep = s.embodiment.radius + o.margin;
                let mut min = f32::INFINITY;
                for w in path.windows(2) {
                    for k in 0..=100 {
                        let p = w[0].truncate().lerp(w[1].truncate(), k as f32 / 100.0);
                        let near_end = p.distance(s.start.position.truncate()) < 0.3
                            || p.distance(s.goal.truncate()) < 0.3;
                        if !near_end {
                            min = min.min(clearance(&s.scene, p, band));
                        }
                    }
                }
                assert!(
                    min >= keep - 0.01,
                    "{e} seed {seed}: clearance {min} below {keep}"
                );
            }
        }
    }
}
