//! The oracle planner: A* on the scene's true geometry, for judging whether a suite is fair.
//! It sees what no policy sees (every solid, the exact collision rule of [`clearance`]) and
//! its path is tracked by the same controller as every other policy, so where it fails, the
//! scene, the collision model or the controller is to blame, not the planner.
//!
//! The floor is a grid of `cell`-sized squares; a cell is free when the body centred on it
//! keeps `radius + margin` from everything in its height band. A* (8-connected, octile
//! heuristic) finds the cell path, and a line-of-sight pass (string pulling, checking the
//! segment every half cell) shortens it into few straight legs that still keep the margin.
//! When no path keeps the margin, smaller margins are tried, down to none.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use glam::{Vec2, Vec3};

use embodied_diffusion_scenes::Scene;

use crate::world::{clearance, Scenario};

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
            cell: 0.05,
            margin: 0.12,
        }
    }
}

struct Grid {
    origin: Vec2,
    cell: f32,
    nx: usize,
    ny: usize,
    /// Body clearance (metres) at each cell centre, row-major in y.
    clearance: Vec<f32>,
}

impl Grid {
    fn new(scene: &Scene, band: (f32, f32), cell: f32) -> Grid {
        let r = &scene.room;
        let origin = Vec2::new(r.min.x, r.min.y);
        let nx = ((r.max.x - r.min.x) / cell).floor().max(1.0) as usize;
        let ny = ((r.max.y - r.min.y) / cell).floor().max(1.0) as usize;
        let mut c = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                c.push(clearance(
                    scene,
                    origin + (Vec2::new(i as f32, j as f32) + 0.5) * cell,
                    band,
                ));
            }
        }
        Grid {
            origin,
            cell,
            nx,
            ny,
            clearance: c,
        }
    }

    fn centre(&self, i: usize) -> Vec2 {
        self.origin + (Vec2::new((i % self.nx) as f32, (i / self.nx) as f32) + 0.5) * self.cell
    }

    fn index(&self, p: Vec2) -> usize {
        let q = ((p - self.origin) / self.cell).floor();
        let i = (q.x.max(0.0) as usize).min(self.nx - 1);
        let j = (q.y.max(0.0) as usize).min(self.ny - 1);
        j * self.nx + i
    }

    /// A* from `from` to `to` over cells with clearance >= `keep`; the start and goal cells
    /// are always allowed (the robot may already stand inside the margin).
    fn astar(&self, from: usize, to: usize, keep: f32) -> Option<Vec<usize>> {
        let n = self.nx * self.ny;
        let free = |i: usize| i == from || i == to || self.clearance[i] >= keep;
        let h = |i: usize| {
            let dx = (i % self.nx).abs_diff(to % self.nx) as f32;
            let dy = (i / self.nx).abs_diff(to / self.nx) as f32;
            dx.max(dy) + (std::f32::consts::SQRT_2 - 1.0) * dx.min(dy)
        };
        let mut g = vec![f32::INFINITY; n];
        let mut parent = vec![usize::MAX; n];
        // Costs in whole micro-cells so that the heap orders integers.
        let key = |f: f32| Reverse((f * 1e4) as u64);
        let mut open = BinaryHeap::new();
        g[from] = 0.0;
        open.push((key(h(from)), from));
        while let Some((_, i)) = open.pop() {
            if i == to {
                let mut path = vec![to];
                let mut at = to;
                while at != from {
                    at = parent[at];
                    path.push(at);
                }
                path.reverse();
                return Some(path);
            }
            let (x, y) = ((i % self.nx) as i64, (i / self.nx) as i64);
            for (dx, dy) in [
                (1, 0),
                (-1, 0),
                (0, 1),
                (0, -1),
                (1, 1),
                (1, -1),
                (-1, 1),
                (-1, -1),
            ] {
                let (ax, ay) = (x + dx, y + dy);
                if ax < 0 || ay < 0 || ax >= self.nx as i64 || ay >= self.ny as i64 {
                    continue;
                }
                let j = ay as usize * self.nx + ax as usize;
                // A diagonal move must not slip between two blocked cells.
                let corner_free = dx == 0
                    || dy == 0
                    || (free(y as usize * self.nx + ax as usize)
                        && free(ay as usize * self.nx + x as usize));
                if !free(j) || !corner_free {
                    continue;
                }
                let step = if dx != 0 && dy != 0 {
                    std::f32::consts::SQRT_2
                } else {
                    1.0
                };
                let cost = g[i] + step;
                if cost < g[j] {
                    g[j] = cost;
                    parent[j] = i;
                    open.push((key(cost + h(j)), j));
                }
            }
        }
        None
    }
}

/// Which floor points a body in a height band can reach in a scene: the oracle's grid,
/// built once and asked for many goals.
pub struct Reachability(Grid);

impl Reachability {
    pub fn new(scene: &Scene, band: (f32, f32), cell: f32) -> Self {
        Reachability(Grid::new(scene, band, cell))
    }

    /// True when a body of clearance `keep` (radius plus margin) can move from `from` to
    /// `to` (world x, y).
    pub fn reachable(&self, from: Vec2, to: Vec2, keep: f32) -> bool {
        let g = &self.0;
        g.astar(g.index(from), g.index(to), keep).is_some()
    }
}

/// True when every point of the segment (every half cell) keeps `keep` of body clearance.
fn segment_keeps(s: &Scenario, band: (f32, f32), a: Vec2, b: Vec2, keep: f32, cell: f32) -> bool {
    let n = ((b - a).length() / (0.5 * cell)).ceil().max(1.0) as usize;
    (1..=n).all(|k| clearance(&s.scene, a.lerp(b, k as f32 / n as f32), band) >= keep)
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
