//! The preview grid of a dataset: one row per sample: frame | teacher map | traces over the
//! frame (start green, goal red).

use image::{Rgb, RgbImage};

use crate::sample::Sample;

const TRACE_COLOURS: [[u8; 3]; 4] = [[255, 60, 60], [60, 160, 255], [255, 200, 0], [200, 80, 255]];

pub fn preview_grid(samples: &[Sample], size: usize, map: usize) -> RgbImage {
    let s = size as u32;
    let mut img = RgbImage::new(3 * s, s * samples.len().max(1) as u32);
    let cell = |x: u32, y: u32| {
        (
            (y as usize * map / size).min(map - 1),
            (x as usize * map / size).min(map - 1),
        )
    };
    for (row, sample) in samples.iter().enumerate() {
        let y0 = row as u32 * s;
        for y in 0..s {
            for x in 0..s {
                let i = (y * s + x) as usize * 3;
                let px = [sample.rgb[i], sample.rgb[i + 1], sample.rgb[i + 2]];
                img.put_pixel(x, y0 + y, Rgb(px));
                let (cy, cx) = cell(x, y);
                let t = (sample.teacher[cy * map + cx].clamp(0.0, 1.0) * 255.0) as u8;
                img.put_pixel(s + x, y0 + y, Rgb([t, t, t]));
                let mut over = px.map(|c| c / 2);
                for (k, trace) in sample.trajectories.iter().enumerate() {
                    if trace[cy * map + cx] == 1 {
                        over = TRACE_COLOURS[k % TRACE_COLOURS.len()];
                    }
                }
                for (k, (st, g)) in sample.start.iter().zip(&sample.goal).enumerate() {
                    let _ = k;
                    let near = |c: &[f32; 2]| {
                        (cx as f32 - c[0]).abs() <= 1.0 && (cy as f32 - c[1]).abs() <= 1.0
                    };
                    if near(st) {
                        over = [0, 255, 0];
                    }
                    if near(g) {
                        over = [255, 0, 0];
                    }
                }
                img.put_pixel(2 * s + x, y0 + y, Rgb(over));
            }
        }
    }
    img
}
