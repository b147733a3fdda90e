//! Pictures of a prediction: the traversability map and the candidate heatmaps over the frame.

use embodied_diffusion::geometry::Waypoints;
use embodied_diffusion::Prediction;
use image::{Rgb, RgbImage};

/// Distinct colours for up to 8 candidates (then they repeat).
const PALETTE: [[u8; 3]; 8] = [
    [230, 25, 75],
    [60, 180, 75],
    [0, 130, 200],
    [245, 130, 48],
    [145, 30, 180],
    [70, 240, 240],
    [240, 50, 230],
    [210, 245, 60],
];

/// A perceptual-ish colour map (dark blue -> teal -> yellow) for values in [0, 1].
fn colormap(v: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 5] = [
        [68.0, 1.0, 84.0],
        [59.0, 82.0, 139.0],
        [33.0, 145.0, 140.0],
        [94.0, 201.0, 98.0],
        [253.0, 231.0, 37.0],
    ];
    let t = v.clamp(0.0, 1.0) * 4.0;
    let i = (t.floor() as usize).min(3);
    let f = t - i as f32;
    std::array::from_fn(|c| (STOPS[i][c] * (1.0 - f) + STOPS[i + 1][c] * f) as u8)
}

/// The traversability map, `scale` pixels per cell.
pub fn traversability(p: &Prediction, scale: u32) -> RgbImage {
    let n = p.map_size as u32;
    RgbImage::from_fn(n * scale, n * scale, |x, y| {
        let cell = (y / scale) as usize * p.map_size + (x / scale) as usize;
        Rgb(colormap(p.traversability[cell]))
    })
}

fn mark(img: &mut RgbImage, cx: f32, cy: f32, radius: i32, colour: [u8; 3], cross: bool) {
    for dy in -radius..=radius {
        for dx in -radius..=radius {
            let on = if cross {
                dx == dy || dx == -dy
            } else {
                (dx * dx + dy * dy - radius * radius).abs() <= radius
            };
            let (x, y) = (cx as i32 + dx, cy as i32 + dy);
            if on && x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
                img.put_pixel(x as u32, y as u32, Rgb(colour));
            }
        }
    }
}

/// A line of `width` pixels from a to b.
fn line(img: &mut RgbImage, a: (f32, f32), b: (f32, f32), width: i32, colour: [u8; 3]) {
    let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
    for i in 0..=n {
        let t = i as f32 / n as f32;
        mark_disc(
            img,
            a.0 + (b.0 - a.0) * t,
            a.1 + (b.1 - a.1) * t,
            width / 2,
            colour,
        );
    }
}

fn mark_disc(img: &mut RgbImage, cx: f32, cy: f32, radius: i32, colour: [u8; 3]) {
    for dy in -radius..=radius {
        for dx in -radius..=radius {
            let (x, y) = (cx as i32 + dx, cy as i32 + dy);
            if dx * dx + dy * dy <= radius * radius
                && x >= 0
                && y >= 0
                && (x as u32) < img.width()
                && (y as u32) < img.height()
            {
                img.put_pixel(x as u32, y as u32, Rgb(colour));
            }
        }
    }
}

/// The frame with each candidate's heatmap blended in its own colour, its waypoints joined
/// from the start, the selected candidate drawn thick with a white outline, start (green
/// circle) and goal (red cross) marked.
pub fn trajectories(
    frame: &RgbImage,
    p: &Prediction,
    waypoints: &[Waypoints],
    selected: Option<usize>,
) -> RgbImage {
    let (w, h) = frame.dimensions();
    let m = p.map_size as f32;
    let mut img = frame.clone();
    for (k, heat) in p.heatmaps.iter().enumerate() {
        let max = heat.iter().cloned().fold(1e-6f32, f32::max);
        let colour = PALETTE[k % PALETTE.len()];
        for y in 0..h {
            for x in 0..w {
                let cell = ((y as f32 / h as f32 * m) as usize).min(p.map_size - 1) * p.map_size
                    + ((x as f32 / w as f32 * m) as usize).min(p.map_size - 1);
                let a = (heat[cell] / max).powi(2) * 0.8;
                let px = img.get_pixel_mut(x, y);
                for (v, &c) in px.0.iter_mut().zip(&colour) {
                    *v = (*v as f32 * (1.0 - a) + c as f32 * a) as u8;
                }
            }
        }
    }
    let to_px = |c: [f32; 2]| ((c[0] + 0.5) / m * w as f32, (c[1] + 0.5) / m * h as f32);
    let r = (w.min(h) / 40).max(3) as i32;
    for (k, wps) in waypoints.iter().enumerate() {
        let Some(points) = wps.path() else { continue };
        let chosen = selected == Some(k);
        let width = if chosen { r } else { (r / 3).max(1) };
        let mut polyline = vec![to_px(p.start)];
        polyline.extend(points.iter().map(|c| to_px([c.x, c.y])));
        for pair in polyline.windows(2) {
            if chosen {
                line(&mut img, pair[0], pair[1], width + 2, [255, 255, 255]);
            }
        }
        for pair in polyline.windows(2) {
            line(
                &mut img,
                pair[0],
                pair[1],
                width,
                PALETTE[k % PALETTE.len()],
            );
        }
    }
    let (sx, sy) = to_px(p.start);
    mark(&mut img, sx, sy, r, [0, 255, 0], false);
    let (gx, gy) = to_px(p.goal);
    mark(&mut img, gx, gy, r, [255, 0, 0], true);
    img
}
