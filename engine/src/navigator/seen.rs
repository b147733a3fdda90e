//! Seen space: the floor cells (world frame, 10 cm) over which some camera ray crossed the
//! body's height band. The obstacle memory holds what the camera saw; a box corner it never
//! saw is in neither, and a path that passes it grazes it (the evaluation's collisions).
//! Space no frame has seen is unknown, not free: a path is cut where the body would first
//! reach into it, and a robot whose cut path goes nowhere turns to look along it.

use std::collections::HashSet;

use glam::{Affine3A, Vec2, Vec3};

use crate::geometry::{DepthImage, Intrinsics, Mobility};

/// Edge of a seen cell (metres).
pub const SEEN_CELL_M: f32 = 0.1;

/// Where a ray must pass over a cell for the cell to count as seen, in the base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SeenBand {
    /// Between these heights above the base (a ground robot: its body's band).
    Heights(f32, f32),
    /// Within this distance above or below the camera (a drone in altitude hold).
    AroundCamera(f32),
}

/// The seen-space rule's options (`NavigatorOptions::seen_space`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeenOptions {
    /// The body's height band.
    pub band: SeenBand,
    /// Every `stride`-th pixel in x and y casts a ray.
    pub stride: usize,
}

impl SeenOptions {
    /// A body's band: a ground robot's from 5 cm (below: the floor) to its height, a
    /// drone's half its height above and below the camera; every second pixel casts a ray.
    pub fn for_body(mobility: Mobility, body_height: f32) -> Self {
        SeenOptions {
            band: match mobility {
                Mobility::Ground => SeenBand::Heights(0.05, body_height),
                Mobility::Aerial => SeenBand::AroundCamera(0.5 * body_height),
            },
            stride: 2,
        }
    }
}

/// The floor cells seen so far (world frame).
#[derive(Debug, Clone, Default)]
pub struct SeenSpace {
    cells: HashSet<[i32; 2]>,
}

fn cell(p: Vec2) -> [i32; 2] {
    (p / SEEN_CELL_M).floor().as_ivec2().to_array()
}

impl SeenSpace {
    /// Forgets everything seen.
    pub fn clear(&mut self) {
        self.cells.clear();
    }

    /// How many cells are seen.
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// Whether nothing is seen.
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// Whether the cell of a floor point is seen.
    pub fn contains(&self, p: Vec2) -> bool {
        self.cells.contains(&cell(p))
    }

    /// Adds what one frame saw: along each ray from the camera to its depth, the cells over
    /// which it ran inside the band, and the cell it ended in (a floor point, or an
    /// obstacle's face). Pixels without depth see nothing.
    pub fn add_view(
        &mut self,
        depth: &DepthImage,
        k: &Intrinsics,
        camera_to_base: &Affine3A,
        base_to_world: &Affine3A,
        o: &SeenOptions,
    ) {
        let camera = Vec3::from(camera_to_base.translation);
        let (lo, hi) = match o.band {
            SeenBand::Heights(lo, hi) => (lo, hi),
            SeenBand::AroundCamera(h) => (camera.z - h, camera.z + h),
        };
        let step = 0.5 * SEEN_CELL_M;
        let stride = o.stride.max(1);
        for v in (0..depth.height).step_by(stride) {
            for u in (0..depth.width).step_by(stride) {
                let z = depth.metres[v * depth.width + u];
                if !(z.is_finite() && z > 0.0) {
                    continue;
                }
                let hit = camera_to_base
                    .transform_point3(k.back_project(Vec2::new(u as f32, v as f32), z));
                let ray = hit - camera;
                let n = (ray.length() / step).ceil().max(1.0) as usize;
                let mut last = None;
                for i in 0..=n {
                    let p = camera + ray * (i as f32 / n as f32);
                    if (p.z >= lo && p.z <= hi) || i == n {
                        let c = cell(base_to_world.transform_point3(p).truncate());
                        if last != Some(c) {
                            self.cells.insert(c);
                            last = Some(c);
                        }
                    }
                }
            }
        }
    }

    /// Marks the cells a body of `radius` at `centre` (world) reaches into as seen: the
    /// robot stands there.
    pub fn add_body(&mut self, centre: Vec2, radius: f32) {
        let r = (radius / SEEN_CELL_M).ceil() as i32 + 1;
        let reach = radius + std::f32::consts::FRAC_1_SQRT_2 * SEEN_CELL_M;
        let c = cell(centre);
        for dx in -r..=r {
            for dy in -r..=r {
                let at =
                    Vec2::new((c[0] + dx) as f32 + 0.5, (c[1] + dy) as f32 + 0.5) * SEEN_CELL_M;
                if at.distance(centre) <= reach {
                    self.cells.insert([c[0] + dx, c[1] + dy]);
                }
            }
        }
    }

    /// Whether a body of `radius` at `centre` stands in seen space: its centre and 16
    /// points on each of its rim and half-rim.
    pub fn covers(&self, centre: Vec2, radius: f32) -> bool {
        self.contains(centre)
            && (0..16).all(|i| {
                let d = Vec2::from_angle(i as f32 * std::f32::consts::TAU / 16.0);
                self.contains(centre + d * radius) && self.contains(centre + d * 0.5 * radius)
            })
    }

    /// Where a body of `radius` moving along `path` (world) first reaches unseen space
    /// within `horizon` metres of the path's start: the distance along the path and the
    /// point there, or `None` when it stays in seen space that far.
    pub fn first_unseen(&self, path: &[Vec3], radius: f32, horizon: f32) -> Option<(f32, Vec3)> {
        let spacing = 0.05;
        let mut along = 0.0;
        for w in path.windows(2) {
            let seg = w[1] - w[0];
            let len = seg.length();
            let n = (len / spacing).ceil().max(1.0) as usize;
            for i in 0..n {
                let t = i as f32 / n as f32;
                let d = along + t * len;
                if d > horizon {
                    return None;
                }
                let p = w[0] + seg * t;
                if !self.covers(p.truncate(), radius) {
                    return Some((d, p));
                }
            }
            along += len;
        }
        let end = *path.last()?;
        (along <= horizon && !self.covers(end.truncate(), radius)).then_some((along, end))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::camera_to_base_from_state;
    use crate::navigator::rules::base_to_world_from_state;

    /// A level camera 0.3 m up looking along +x at a floor 0.3 m below: the floor ahead in
    /// its 90 degree view is seen, the side and the back are not, and a path turning
    /// sideways reaches unseen space where its body leaves the view.
    #[test]
    fn the_view_is_seen_and_a_path_into_the_side_reaches_unseen_space() {
        let k = Intrinsics {
            fx: 32.0,
            fy: 32.0,
            cx: 31.5,
            cy: 31.5,
            width: 64,
            height: 64,
        };
        let state = [0.0, 0.0, 0.3, 0.0, 0.3, 0.0];
        let camera_to_base = camera_to_base_from_state(&state).unwrap();
        let base_to_world = base_to_world_from_state(&state);
        // Depth of the floor plane (z = 0 in the base frame) per pixel, 4 m at most.
        let camera = Vec3::from(camera_to_base.translation);
        let metres = (0..64 * 64)
            .map(|i| {
                let dir = camera_to_base.transform_vector3(
                    k.back_project(Vec2::new((i % 64) as f32, (i / 64) as f32), 1.0),
                );
                let t = -camera.z / dir.z;
                if dir.z < 0.0 && t * dir.length() < 4.0 {
                    t
                } else {
                    0.0
                }
            })
            .collect();
        let depth = DepthImage::from_metres(64, 64, metres).unwrap();
        let mut seen = SeenSpace::default();
        let o = SeenOptions {
            band: SeenBand::Heights(0.05, 0.4),
            stride: 1,
        };
        seen.add_view(&depth, &k, &camera_to_base, &base_to_world, &o);
        seen.add_body(Vec2::ZERO, 0.25);
        assert!(seen.contains(Vec2::new(1.5, 0.0)) && seen.contains(Vec2::new(1.5, 0.8)));
        assert!(!seen.contains(Vec2::new(0.3, 1.0)), "beside the robot");
        assert!(!seen.contains(Vec2::new(-1.0, 0.0)), "behind it");
        assert!(seen.covers(Vec2::ZERO, 0.25), "its own body");
        let ahead = [Vec3::ZERO, Vec3::new(2.0, 0.0, 0.0)];
        assert_eq!(seen.first_unseen(&ahead, 0.25, 1.5), None);
        let left = [Vec3::ZERO, Vec3::new(0.0, 2.0, 0.0)];
        let (d, at) = seen.first_unseen(&left, 0.25, 1.5).unwrap();
        assert!(d < 0.3 && at.x == 0.0, "{d} {at}");
        // Within the horizon only: an unseen end 3 m out does not count.
        let far = [
            Vec3::ZERO,
            Vec3::new(2.0, 0.0, 0.0),
            Vec3::new(2.0, 3.0, 0.0),
        ];
        assert_eq!(seen.first_unseen(&far, 0.25, 1.5), None);
        assert!(seen.first_unseen(&far, 0.25, 6.0).is_some());
    }
}
