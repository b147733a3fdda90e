//! Training samples from a robot's own recordings: the frames it saw (colour, aligned depth,
//! intrinsics, camera pose) and the path it then drove.
//!
//! - Supervision is the driven path, not a drawn one: the base's later positions projected
//!   into the frame, from the map's bottom centre (the engine's start) to the last point the
//!   camera sees (the goal), through a natural spline as the synthetic traces are drawn.
//! - The teacher is an external map when the user has one; else a geometric teacher over
//!   the aligned depth: each pixel's height above a ground plane fitted to the depth,
//!   against the embodiment's body band. It sees what depth sees (obstacles, steps, drops)
//!   and nothing of appearance (water, mud, a painted keep-out zone): a weaker teacher than
//!   the semantic one of the generated scenes.

use embodied_diffusion::geometry::{Intrinsics, Mobility};
use glam::{Affine3A, Vec2, Vec3};

use crate::embodiment::Embodiment;
use crate::sample::Sample;
use crate::teacher::area_resample;
use crate::trajectory::{natural_spline, rasterise};
use crate::Error;

/// One frame of a recording, with the path the robot drove after it.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedFrame {
    /// RGB8, `width` x `height`, rows packed.
    pub rgb: Vec<u8>,
    pub width: usize,
    pub height: usize,
    /// Depth in metres aligned to the colour image (0 or not finite: none), same size.
    pub depth_m: Vec<f32>,
    /// Of the colour image at `width` x `height`.
    pub intrinsics: Intrinsics,
    /// The camera's optical frame (x right, y down, z forward) in the world.
    pub camera_to_world: Affine3A,
    /// [x, y, z, roll, pitch, yaw] of the camera, as the engine's `Pose::camera_state`.
    pub state: [f32; 6],
    /// The ground under the robot's base after this frame, in order (the driven path).
    pub future: Vec<Vec3>,
    /// An external teacher map (`map_size`^2, 1 = traversable), else the geometric one.
    pub teacher: Option<Vec<f32>>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordingOptions {
    /// Side of the dataset's frames (square, as every dataset's).
    pub size: usize,
    pub map_size: usize,
    /// A frame whose visible path is shorter than this (cells, start to goal) is skipped:
    /// the robot turned away or stopped, and the frame says nothing about where to go.
    pub min_path_cells: f32,
    /// Geometric teacher: points within this of the ground plane (metres) are floor.
    pub floor_tolerance: f32,
    /// Geometric teacher: a cell with at least this fraction of its pixels in the body band
    /// is not traversable.
    pub obstacle_fraction: f32,
}

impl Default for RecordingOptions {
    fn default() -> Self {
        RecordingOptions {
            size: 224,
            map_size: 64,
            min_path_cells: 16.0,
            floor_tolerance: 0.05,
            obstacle_fraction: 0.1,
        }
    }
}

/// The driven path in map cells: the map's bottom centre, then the projected ground points
/// up to the first that leaves the image or goes behind the camera. `None` when no future
/// point is in view.
pub fn projected_path(frame: &RecordedFrame, map_size: usize) -> Option<Vec<Vec2>> {
    let world_to_camera = frame.camera_to_world.inverse();
    let (w, h, m) = (frame.width as f32, frame.height as f32, map_size as f32);
    let mut cells = vec![Vec2::new((m - 1.0) * 0.5, m - 1.0)];
    for p in &frame.future {
        let c = world_to_camera.transform_point3(*p);
        // Points nearer than 5 cm in depth project wildly: the robot is on top of them.
        let Some(px) = (c.z > 0.05).then(|| frame.intrinsics.project(c)).flatten() else {
            if cells.len() > 1 {
                break;
            }
            continue;
        };
        if !(px.x >= -0.5 && px.x < w - 0.5 && px.y >= -0.5 && px.y < h - 0.5) {
            // Below the image (under the camera): not yet in view; above or beside: gone.
            if px.y >= h - 0.5 && cells.len() == 1 {
                continue;
            }
            break;
        }
        let cell = Vec2::new((px.x + 0.5) * m / w - 0.5, (px.y + 0.5) * m / h - 0.5);
        if cell.distance(*cells.last().expect("start")) >= 0.5 {
            cells.push(cell);
        }
    }
    (cells.len() > 1).then_some(cells)
}

/// A plane n . p = d (n unit, pointing up) fitted to the floor points of a cloud: seeded
/// with the lowest points near the camera, refined by least squares on the points within
/// `tolerance` of it, twice. `None` when too few points look like floor.
pub fn fit_ground_plane(points: &[Vec3], camera: Vec3, tolerance: f32) -> Option<(Vec3, f32)> {
    let near: Vec<Vec3> = points
        .iter()
        .copied()
        .filter(|p| (p.truncate() - camera.truncate()).length() < 4.0)
        .collect();
    if near.len() < 16 {
        return None;
    }
    let mut z: Vec<f32> = near.iter().map(|p| p.z).collect();
    z.sort_by(f32::total_cmp);
    let seed = z[z.len() / 20];
    let (mut n, mut d) = (Vec3::Z, seed);
    for round in 0..3 {
        // The seed plane is horizontal at the low points: a wide band the first time.
        let band = if round == 0 { 0.15 } else { tolerance };
        let inliers: Vec<Vec3> = near
            .iter()
            .copied()
            .filter(|p| (n.dot(*p) - d).abs() < band)
            .collect();
        if inliers.len() < 16 {
            return None;
        }
        // z = a x + b y + c by least squares (normal equations, centred).
        let mean = inliers.iter().copied().sum::<Vec3>() / inliers.len() as f32;
        let (mut sxx, mut sxy, mut syy, mut sxz, mut syz) = (0.0f64, 0.0, 0.0, 0.0, 0.0);
        for p in &inliers {
            let q = (*p - mean).as_dvec3();
            sxx += q.x * q.x;
            sxy += q.x * q.y;
            syy += q.y * q.y;
            sxz += q.x * q.z;
            syz += q.y * q.z;
        }
        let det = sxx * syy - sxy * sxy;
        let (a, b) = if det.abs() > 1e-9 {
            ((sxz * syy - syz * sxy) / det, (syz * sxx - sxz * sxy) / det)
        } else {
            (0.0, 0.0)
        };
        n = Vec3::new(-a as f32, -b as f32, 1.0).normalize();
        d = n.dot(mean);
    }
    Some((n, d))
}

/// The geometric teacher: per pixel, floor (within the floor tolerance of the fitted
/// ground, or for a drone anything below its body band) is traversable, a point in the body
/// band is an obstacle, anything else (above the band, no depth) is not a place to go; per
/// map cell, the floor share of its pixels, and 0 where obstacles fill `obstacle_fraction`.
pub fn geometric_teacher(
    frame: &RecordedFrame,
    e: &Embodiment,
    o: &RecordingOptions,
) -> Result<Vec<f32>, Error> {
    let (w, h) = (frame.width, frame.height);
    let k = &frame.intrinsics;
    let mut points = vec![None; w * h];
    for (i, point) in points.iter_mut().enumerate() {
        let z = frame.depth_m[i];
        if z.is_finite() && z > 0.0 {
            let px = Vec2::new((i % w) as f32, (i / w) as f32);
            *point = Some(
                frame
                    .camera_to_world
                    .transform_point3(k.back_project(px, z)),
            );
        }
    }
    let cloud: Vec<Vec3> = points.iter().flatten().copied().collect();
    let camera = frame.camera_to_world.translation.into();
    let (n, d) = fit_ground_plane(&cloud, camera, o.floor_tolerance).ok_or_else(|| {
        Error::Invalid(format!(
            "the depth shows too little floor to fit a ground plane ({} valid pixels of {}): \
             give this frame an external teacher map",
            cloud.len(),
            w * h
        ))
    })?;
    let camera_height = n.dot(camera) - d;
    let (z0, z1) = e.body_band(camera_height);
    let (mut floor, mut obstacle) = (vec![0.0f32; w * h], vec![0.0f32; w * h]);
    for (i, p) in points.iter().enumerate() {
        let Some(p) = p else { continue };
        let height = n.dot(*p) - d;
        let is_floor = match e.mobility {
            Mobility::Ground => height.abs() <= o.floor_tolerance,
            Mobility::Aerial => height < z0,
        };
        if is_floor {
            floor[i] = 1.0;
        } else if height >= z0.min(o.floor_tolerance) && height <= z1 {
            obstacle[i] = 1.0;
        }
    }
    let floor = area_resample(&floor, w, h, o.map_size);
    let obstacle = area_resample(&obstacle, w, h, o.map_size);
    Ok(floor
        .iter()
        .zip(&obstacle)
        .map(|(&f, &b)| if b >= o.obstacle_fraction { 0.0 } else { f })
        .collect())
}

/// The dataset sample of a recorded frame, `None` when its visible path is too short to
/// supervise (see [`RecordingOptions::min_path_cells`]).
pub fn recorded_sample(
    frame: &RecordedFrame,
    e: &Embodiment,
    o: &RecordingOptions,
) -> Result<Option<Sample>, Error> {
    let (w, h) = (frame.width, frame.height);
    if w == 0 || h == 0 || frame.rgb.len() != w * h * 3 || frame.depth_m.len() != w * h {
        return Err(Error::Invalid(format!(
            "a {w}x{h} frame needs {} RGB bytes and {} depth values, it has {} and {}",
            w * h * 3,
            w * h,
            frame.rgb.len(),
            frame.depth_m.len()
        )));
    }
    let Some(cells) = projected_path(frame, o.map_size) else {
        return Ok(None);
    };
    let (start, goal) = (cells[0], *cells.last().expect("two cells"));
    if start.distance(goal) < o.min_path_cells {
        return Ok(None);
    }
    let teacher = match &frame.teacher {
        Some(t) if t.len() == o.map_size * o.map_size => t.clone(),
        Some(t) => {
            return Err(Error::Invalid(format!(
                "the external teacher map has {} values, the dataset's maps {}x{}",
                t.len(),
                o.map_size,
                o.map_size
            )))
        }
        None => geometric_teacher(frame, e, o)?,
    };
    let size = o.size as u32;
    let rgb =
        image::RgbImage::from_raw(w as u32, h as u32, frame.rgb.clone()).expect("length checked");
    let rgb =
        image::imageops::resize(&rgb, size, size, image::imageops::FilterType::Triangle).into_raw();
    let depth_mm = (0..o.size * o.size)
        .map(|i| {
            // Nearest, as external depth PNGs are resized.
            let (x, y) = (i % o.size * w / o.size, i / o.size * h / o.size);
            let z = frame.depth_m[y * w + x];
            if z.is_finite() && z > 0.0 {
                (z * 1000.0).round().min(u16::MAX as f32) as u16
            } else {
                0
            }
        })
        .collect();
    Ok(Some(Sample {
        embodiment: e.index(),
        state: frame.state,
        rgb,
        depth_mm,
        teacher,
        start: vec![start.into()],
        goal: vec![goal.into()],
        trajectories: vec![rasterise(&natural_spline(&cells, 0.5), o.map_size)],
        scene: None,
        rejected_paths: 0,
        rejected_frames: 0,
    }))
}
