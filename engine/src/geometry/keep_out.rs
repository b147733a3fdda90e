//! Keep-out points: floor that the traversability map marks as not traversable where depth
//! shows nothing to avoid. Water, mud or a painted keep-out zone lie level with the floor;
//! the depth cloud drops them with the floor, so a loop that scores, bends and remembers on
//! depth alone drives a ground robot straight in. Lifted through depth like the
//! candidates, such cells become obstacle points beside the depth cloud's: the candidates'
//! scores and refinement, the final approach and the obstacle memory then keep the body
//! out of them, as they keep it off a box.
//!
//! Only what depth does not already explain is kept: the map also marks the floor around
//! every obstacle (the teacher labels floor where the body does not fit as not
//! traversable), and those cells, near a depth obstacle point, would double the clearance
//! the body keeps from walls and boxes. Near is measured twice: in metres from the depth
//! cloud (the body's radius) and in map cells from the cells that see something standing
//! (the map's own blur: a cell of a 64-cell map 2 m ahead of a camera 0.3 m high spans
//! about a quarter metre of floor, and the learned map's edge at a barrier's foot spreads
//! over a few such cells).

use glam::{Affine3A, Vec2, Vec3};

use super::camera::{map_to_pixel, validate_depth, DepthImage, DepthRange, Intrinsics};
use crate::error::{Error, Result};

/// Which map cells become keep-out points.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct KeepOutOptions {
    /// A cell is not traversable where the map is below this (the training's IoU
    /// threshold) at it and at `min_low_neighbours` or more of its 8 neighbours: a lone
    /// low cell is noise, while the edge and corner cells of a region stay (a mean over
    /// the neighbourhood would shave a cell off every edge, and the body clipped corners).
    pub threshold: f32,
    /// See `threshold`.
    pub min_low_neighbours: usize,
    /// Only floor: points below this height in the base frame (metres). What stands higher
    /// is the depth cloud's.
    pub max_height: f32,
    /// Only points within this horizontal distance of the base (metres): far away a map cell
    /// spans a long stretch of floor, and the robot sees it again, better, when nearer.
    pub range: f32,
    /// A point within body radius plus this distance (metres, horizontally) of a depth
    /// obstacle point is explained by that obstacle and dropped.
    pub explained_within: f32,
    /// A cell within this many cells (in x and y) of a cell whose depth point is not floor
    /// (at or above `max_height`: a wall, a box, a barrier's foot) is explained and dropped.
    pub explained_cells: usize,
    /// The keep-out points of this many frames before the current one count too (registered
    /// by odometry): a hazard beside the body, out of view after a turn. Not the whole
    /// episode's, as the obstacle memory keeps depth: a map is wrong more often than depth,
    /// and one wrong frame remembered for good closes a passage for the rest of the way.
    pub remember_frames: usize,
    /// Depths used.
    pub depth_range: DepthRange,
}

impl Default for KeepOutOptions {
    fn default() -> Self {
        KeepOutOptions {
            threshold: 0.5,
            min_low_neighbours: 2,
            max_height: 0.05,
            range: 1.5,
            explained_within: 0.15,
            explained_cells: 2,
            remember_frames: 2,
            depth_range: DepthRange::default(),
        }
    }
}

impl KeepOutOptions {
    /// Checks the threshold and distances.
    pub fn validate(&self) -> Result<()> {
        let distances = [self.max_height, self.range, self.explained_within];
        if !(0.0..=1.0).contains(&self.threshold)
            || self.min_low_neighbours > 8
            || distances.iter().any(|d| !d.is_finite())
            || self.range <= 0.0
            || self.explained_within < 0.0
        {
            return Err(Error::InvalidValue {
                what: "keep-out options".into(),
                detail: format!(
                    "{self:?}: threshold must be in [0, 1], min_low_neighbours at most 8, distances finite, range positive, explained_within >= 0"
                ),
            });
        }
        self.depth_range.validate()
    }
}

/// The keep-out points (base frame) of a `map_size` x `map_size` traversability map over the
/// frame of `depth`: cells below the threshold lifted through depth, on the floor, within
/// range, and not within `body_radius + explained_within` of any of `obstacles` (the
/// frame's depth cloud, base frame) nor within `explained_cells` of a standing cell.
#[allow(clippy::too_many_arguments)]
pub fn keep_out_points(
    traversability: &[f32],
    map_size: usize,
    depth: &DepthImage,
    intrinsics: &Intrinsics,
    camera_to_base: &Affine3A,
    obstacles: &[Vec3],
    body_radius: f32,
    o: &KeepOutOptions,
) -> Result<Vec<Vec3>> {
    if map_size == 0 || traversability.len() != map_size * map_size {
        return Err(Error::InvalidValue {
            what: "traversability map".into(),
            detail: format!(
                "{} values for a {map_size}x{map_size} map; pass the prediction's map and its size",
                traversability.len()
            ),
        });
    }
    validate_depth(depth, intrinsics, &o.depth_range)?;
    let n = map_size as i64;
    let inside = |x: i64, y: i64| (0..n).contains(&x) && (0..n).contains(&y);
    // NaN (a broken map) is not below the threshold: no point.
    let low = |x: i64, y: i64| inside(x, y) && traversability[(y * n + x) as usize] < o.threshold;
    let explained = (body_radius + o.explained_within).powi(2);
    // Every cell's point through the depth at its centre pixel (`None`: no valid depth).
    let lifted: Vec<Option<Vec3>> = (0..n * n)
        .map(|i| {
            let cell = Vec2::new((i % n) as f32, (i / n) as f32);
            let pixel = map_to_pixel(cell, map_size, intrinsics.width, intrinsics.height);
            let (u, v) = (pixel.x.round(), pixel.y.round());
            if u < 0.0 || v < 0.0 || u >= depth.width as f32 || v >= depth.height as f32 {
                return None;
            }
            let z = depth.metres[v as usize * depth.width + u as usize];
            o.depth_range.contains(z).then(|| {
                camera_to_base.transform_point3(intrinsics.back_project(Vec2::new(u, v), z))
            })
        })
        .collect();
    let standing = |x: i64, y: i64| {
        inside(x, y) && lifted[(y * n + x) as usize].is_some_and(|p| p.z >= o.max_height)
    };
    let reach = o.explained_cells as i64;
    let mut points = Vec::new();
    for y in 0..n {
        for x in 0..n {
            if !low(x, y) {
                continue;
            }
            let neighbours = (-1..=1)
                .flat_map(|dy| (-1..=1).map(move |dx| (dx, dy)))
                .filter(|&(dx, dy)| (dx, dy) != (0, 0) && low(x + dx, y + dy))
                .count();
            if neighbours < o.min_low_neighbours {
                continue;
            }
            let Some(p) = lifted[(y * n + x) as usize] else {
                continue;
            };
            if p.z >= o.max_height || p.truncate().length() > o.range {
                continue;
            }
            let near_standing = (y - reach..=y + reach)
                .any(|cy| (x - reach..=x + reach).any(|cx| standing(cx, cy)));
            if near_standing {
                continue;
            }
            let xy = p.truncate();
            if obstacles
                .iter()
                .any(|q| q.truncate().distance_squared(xy) < explained)
            {
                continue;
            }
            points.push(p);
        }
    }
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::camera::optical_to_body;

    /// A camera 0.3 m above a flat floor looking ahead and 0.2 rad down, depth of the floor
    /// plane everywhere below the horizon.
    fn floor_view(size: usize) -> (DepthImage, Intrinsics, Affine3A) {
        let f = size as f32 / 2.0 / (35f32.to_radians()).tan();
        let k = Intrinsics {
            fx: f,
            fy: f,
            cx: (size as f32 - 1.0) / 2.0,
            cy: (size as f32 - 1.0) / 2.0,
            width: size,
            height: size,
        };
        let pitch = 0.2f32;
        let rotation = glam::Mat3::from_rotation_y(pitch) * optical_to_body();
        let camera_to_base = Affine3A::from_mat3_translation(rotation, Vec3::new(0.0, 0.0, 0.3));
        let mut metres = vec![0.0; size * size];
        for v in 0..size {
            for u in 0..size {
                let ray = camera_to_base
                    .transform_vector3(k.back_project(Vec2::new(u as f32, v as f32), 1.0));
                if ray.z < -1e-3 {
                    metres[v * size + u] = 0.3 / -ray.z;
                }
            }
        }
        (
            DepthImage::from_metres(size, size, metres).unwrap(),
            k,
            camera_to_base,
        )
    }

    #[test]
    fn a_low_patch_on_the_floor_becomes_points_on_it_and_an_obstacle_explains_its_surroundings() {
        let (depth, k, camera_to_base) = floor_view(128);
        let map = 64;
        // Not traversable: the floor between 0.8 and 1.3 m ahead, |y| < 0.5 m.
        let mut t = vec![1.0f32; map * map];
        for y in 0..map {
            for x in 0..map {
                let pixel = map_to_pixel(Vec2::new(x as f32, y as f32), map, 128, 128);
                let z = depth.metres[pixel.y.round() as usize * 128 + pixel.x.round() as usize];
                if z > 0.0 {
                    let p = camera_to_base.transform_point3(k.back_project(pixel.round(), z));
                    if (0.8..1.3).contains(&p.x) && p.y.abs() < 0.5 {
                        t[y * map + x] = 0.0;
                    }
                }
            }
        }
        let o = KeepOutOptions::default();
        let points = keep_out_points(&t, map, &depth, &k, &camera_to_base, &[], 0.25, &o).unwrap();
        assert!(points.len() > 20, "{} points", points.len());
        for p in &points {
            assert!(p.z.abs() < 0.02, "on the floor: {p}");
            assert!(
                (0.7..1.4).contains(&p.x) && p.y.abs() < 0.6,
                "on the patch: {p}"
            );
        }
        // An obstacle point at the patch's centre explains the points around it.
        let box_point = [Vec3::new(1.05, 0.0, 0.2)];
        let fewer =
            keep_out_points(&t, map, &depth, &k, &camera_to_base, &box_point, 0.25, &o).unwrap();
        assert!(
            fewer.len() < points.len(),
            "{} of {}",
            fewer.len(),
            points.len()
        );
        assert!(fewer
            .iter()
            .all(|p| p.truncate().distance(Vec2::new(1.05, 0.0)) >= 0.4));
        // Something standing right behind the patch in the image (a wall at 1.3 m, seen
        // above the patch's far edge) explains the patch's cells next to it.
        let mut walled = depth.clone();
        for v in 0..128 {
            for u in 0..128 {
                let ray = camera_to_base
                    .transform_vector3(k.back_project(Vec2::new(u as f32, v as f32), 1.0));
                let to_wall = 1.3 / ray.x.max(1e-6);
                if ray.x > 0.0
                    && (walled.metres[v * 128 + u] == 0.0
                        || walled.metres[v * 128 + u] * ray.x > 1.3)
                {
                    walled.metres[v * 128 + u] = to_wall;
                }
            }
        }
        // (The wall's first 5 cm are floor-level points: 4 cells reach past them.)
        let reach = KeepOutOptions {
            explained_cells: 4,
            ..o
        };
        let by_wall =
            keep_out_points(&t, map, &walled, &k, &camera_to_base, &[], 0.25, &reach).unwrap();
        let unexplained = KeepOutOptions {
            explained_cells: 0,
            ..o
        };
        let ignoring_it = keep_out_points(
            &t,
            map,
            &walled,
            &k,
            &camera_to_base,
            &[],
            0.25,
            &unexplained,
        )
        .unwrap();
        let far_edge = |ps: &[Vec3]| ps.iter().filter(|p| p.x > 1.15).count();
        assert!(far_edge(&ignoring_it) > 0 && far_edge(&by_wall) < far_edge(&ignoring_it));
        assert!(
            by_wall.iter().filter(|p| p.x < 1.0).count() > 0,
            "the near part stays"
        );
        // A traversable map gives none, and neither does a patch out of range.
        let none = keep_out_points(
            &vec![1.0; map * map],
            map,
            &depth,
            &k,
            &camera_to_base,
            &[],
            0.25,
            &o,
        )
        .unwrap();
        assert!(none.is_empty());
        let near = KeepOutOptions { range: 0.6, ..o };
        assert!(
            keep_out_points(&t, map, &depth, &k, &camera_to_base, &[], 0.25, &near)
                .unwrap()
                .is_empty()
        );
        // A map of the wrong size is an error that names it.
        let e = keep_out_points(&t[1..], map, &depth, &k, &camera_to_base, &[], 0.25, &o)
            .unwrap_err()
            .to_string();
        assert!(e.contains("traversability map"), "{e}");
    }
}
