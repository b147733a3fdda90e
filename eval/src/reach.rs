//! The floor as a grid of body clearances and A* over it: which points a body can reach
//! (scenario generation) and the oracle's cell paths.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use glam::Vec2;

use embodied_diffusion_scenes::Scene;

use crate::clearance::keep_out_clearance;

/// The grid's cell side (metres), the oracle's default.
pub const GRID_CELL_M: f32 = 0.05;

pub(crate) struct Grid {
    origin: Vec2,
    cell: f32,
    nx: usize,
    ny: usize,
    /// Body clearance (metres) at each cell centre, row-major in y, floor hazards included
    /// for a body on the floor ([`keep_out_clearance`]).
    clearance: Vec<f32>,
}

impl Grid {
    pub(crate) fn new(scene: &Scene, band: (f32, f32), cell: f32) -> Grid {
        let r = &scene.room;
        let origin = Vec2::new(r.min.x, r.min.y);
        let nx = ((r.max.x - r.min.x) / cell).floor().max(1.0) as usize;
        let ny = ((r.max.y - r.min.y) / cell).floor().max(1.0) as usize;
        let mut c = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                c.push(keep_out_clearance(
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

    pub(crate) fn centre(&self, i: usize) -> Vec2 {
        self.origin + (Vec2::new((i % self.nx) as f32, (i / self.nx) as f32) + 0.5) * self.cell
    }

    pub(crate) fn index(&self, p: Vec2) -> usize {
        let q = ((p - self.origin) / self.cell).floor();
        let i = (q.x.max(0.0) as usize).min(self.nx - 1);
        let j = (q.y.max(0.0) as usize).min(self.ny - 1);
        j * self.nx + i
    }

    /// A* from `from` to `to` over cells with clearance >= `keep`; the start and goal cells
    /// are always allowed (the robot may already stand inside the margin).
    pub(crate) fn astar(&self, from: usize, to: usize, keep: f32) -> Option<Vec<usize>> {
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
