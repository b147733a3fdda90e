//! Pictures of a prediction: the traversability map and the candidate heatmaps over the frame.

use embodied_diffusion::Prediction;
use image::{Rgb, RgbImage};

/// Distinct colours for up to 8 candidates (then they repeat).
const PALETTE: [[u8; 3]; 8] = [[230, 25, 75], [60, 180, 75], [0, 130, 200], [245, 130, 48], [145, 30, 180], [70, 240, 240], [240, 50, 230], [210, 245, 60]];

/// A perceptual-ish colour map (dark blue -> teal -> yellow) for values in [0, 1].
fn colormap(v: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 5] = [[68.0, 1.0, 84.0], [59.0, 82.0, 139.0], [33.0, 145.0, 140.0], [94.0, 201.0, 98.0], [253.0, 231.0, 37.0]];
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
            let on = if cross { dx == dy || dx == -dy } else { (dx * dx + dy * dy - radius * radius).abs() <= radius };
            let (x, y) = (cx as i32 + dx, cy as i32 + dy);
            if on && x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
                img.put_pixel(x as u32, y as u32, Rgb(colour));
            }
        }
    }
}

/// The frame with each candidate's heatmap blended in its own colour, start (green circle)
/// and goal (red cross) marked.
pub fn trajectories(frame: &RgbImage, p: &Prediction) -> RgbImage {
    let (w, h) = frame.dimensions();
    let m = p.map_size as f32;
    let mut img = frame.clone();
    for (k, heat) in p.heatmaps.iter().enumerate() {
        let max = heat.iter().cloned().fold(1e-6f32, f32::max);
        let colour = PALETTE[k % PALETTE.len()];
        for y in 0..h {
            for x in 0..w {
                let cell = ((y as f32 / h as f32 * m) as usize).min(p.map_size - 1) * p.map_size + ((x as f32 / w as f32 * m) as usize).min(p.map_size - 1);
                let a = (heat[cell] / max).powi(2) * 0.8;
                let px = img.get_pixel_mut(x, y);
                for c in 0..3 {
                    px.0[c] = (px.0[c] as f32 * (1.0 - a) + colour[c] as f32 * a) as u8;
                }
            }
        }
    }
    let to_px = |c: [f32; 2]| ((c[0] + 0.5) / m * w as f32, (c[1] + 0.5) / m * h as f32);
    let r = (w.min(h) / 40).max(3) as i32;
    let (sx, sy) = to_px(p.start);
    mark(&mut img, sx, sy, r, [0, 255, 0], false);
    let (gx, gy) = to_px(p.goal);
    mark(&mut img, gx, gy, r, [255, 0, 0], true);
    img
}
