//! Loss curves as a PNG: one line per loss term, log-scale y, smoothed over a window.

use image::{Rgb, RgbImage};

use crate::trainer::StepReport;

pub fn loss_curves(history: &[StepReport], width: u32, height: u32) -> RgbImage {
    let mut img = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    if history.len() < 2 {
        return img;
    }
    type Series = (fn(&StepReport) -> f32, [u8; 3]);
    let series: [Series; 5] = [
        (|r| r.total, [0, 0, 0]),
        (|r| r.noise, [220, 40, 40]),
        (|r| r.trav, [40, 150, 40]),
        (|r| r.distil, [40, 80, 220]),
        (|r| r.path, [200, 130, 0]),
    ];
    let window = (history.len() / 100).max(1);
    let smooth = |f: fn(&StepReport) -> f32| -> Vec<f32> {
        (0..history.len())
            .map(|i| {
                let lo = i.saturating_sub(window);
                history[lo..=i].iter().map(f).sum::<f32>() / (i - lo + 1) as f32
            })
            .collect()
    };
    let all: Vec<Vec<f32>> = series.iter().map(|(f, _)| smooth(*f)).collect();
    let (lo, hi) = all
        .iter()
        .flatten()
        .filter(|v| **v > 0.0)
        .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    let (llo, lhi) = (lo.max(1e-6).log10(), hi.max(1e-6).log10() + 1e-6);
    let (m, pw, ph) = (20u32, width - 40, height - 40);
    for (k, values) in all.iter().enumerate() {
        let colour = series[k].1;
        for (i, &v) in values.iter().enumerate() {
            if v <= 0.0 {
                continue;
            }
            let x = m + (i as f32 / (values.len() - 1) as f32 * pw as f32) as u32;
            let y =
                m + ph - ((v.log10() - llo) / (lhi - llo) * ph as f32).clamp(0.0, ph as f32) as u32;
            for d in 0..2 {
                if y + d < height && x < width {
                    img.put_pixel(x, y + d, Rgb(colour));
                }
            }
        }
    }
    img
}
