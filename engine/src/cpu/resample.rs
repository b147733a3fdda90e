use crate::ops::ResampleParams;

/// CPU mirror of `shaders/resample.wgsl::resize_nearest`.
pub fn resize_nearest(p: &ResampleParams, x: &[f32], y: &mut [f32]) {
    let u = |v: u32| v as usize;
    let per_plane = u(p.out_h) * u(p.out_w);
    for i in 0..u(p.planes) * per_plane {
        let plane = i / per_plane;
        let oy = (i % per_plane) / u(p.out_w);
        let ox = i % u(p.out_w);
        let sy =
            ((oy as f32 * (p.in_h as f32 / p.out_h as f32)).floor() as usize).min(u(p.in_h) - 1);
        let sx =
            ((ox as f32 * (p.in_w as f32 / p.out_w as f32)).floor() as usize).min(u(p.in_w) - 1);
        y[i] = x[(plane * u(p.in_h) + sy) * u(p.in_w) + sx];
    }
}

const CUBIC_A: f32 = -0.75;

fn cubic_inner(t: f32) -> f32 {
    ((CUBIC_A + 2.0) * t - (CUBIC_A + 3.0)) * t * t + 1.0
}

fn cubic_outer(t: f32) -> f32 {
    ((CUBIC_A * t - 5.0 * CUBIC_A) * t + 8.0 * CUBIC_A) * t - 4.0 * CUBIC_A
}

fn cubic_weights(t: f32) -> [f32; 4] {
    [
        cubic_outer(t + 1.0),
        cubic_inner(t),
        cubic_inner(1.0 - t),
        cubic_outer(2.0 - t),
    ]
}

/// CPU mirror of `shaders/resample.wgsl::resize_bicubic` (PyTorch bicubic, A = -0.75).
pub fn resize_bicubic(p: &ResampleParams, x: &[f32], y: &mut [f32]) {
    let u = |v: u32| v as usize;
    let per_plane = u(p.out_h) * u(p.out_w);
    for i in 0..u(p.planes) * per_plane {
        let plane = i / per_plane;
        let oy = (i % per_plane) / u(p.out_w);
        let ox = i % u(p.out_w);
        let real_y = (p.in_h as f32 / p.out_h as f32) * (oy as f32 + 0.5) - 0.5;
        let real_x = (p.in_w as f32 / p.out_w as f32) * (ox as f32 + 0.5) - 0.5;
        let iy = real_y.floor() as i32;
        let ix = real_x.floor() as i32;
        let wy = cubic_weights(real_y - iy as f32);
        let wx = cubic_weights(real_x - ix as f32);
        let tap = |yy: i32, xx: i32| {
            let cy = yy.clamp(0, p.in_h as i32 - 1) as usize;
            let cx = xx.clamp(0, p.in_w as i32 - 1) as usize;
            x[(plane * u(p.in_h) + cy) * u(p.in_w) + cx]
        };
        let mut rows = [0.0f32; 4];
        for (r, row) in rows.iter_mut().enumerate() {
            let yy = iy - 1 + r as i32;
            *row = tap(yy, ix - 1) * wx[0]
                + tap(yy, ix) * wx[1]
                + tap(yy, ix + 1) * wx[2]
                + tap(yy, ix + 2) * wx[3];
        }
        y[i] = rows[0] * wy[0] + rows[1] * wy[1] + rows[2] * wy[2] + rows[3] * wy[3];
    }
}

fn linear_source(dst: usize, in_size: u32, out_size: u32) -> f32 {
    ((in_size as f32 / out_size as f32) * (dst as f32 + 0.5) - 0.5).max(0.0)
}

/// CPU mirror of `shaders/resample.wgsl::pixel_byte`.
fn pixel_byte(p: &ResampleParams, frame: &[u8], x: usize, y: usize, c: usize) -> f32 {
    let channel = if p.blue_first == 1 { 2 - c } else { c };
    frame[y * p.row_stride as usize + x * p.pixel_bytes as usize + channel] as f32
}

/// CPU mirror of `shaders/resample.wgsl::preprocess_frame`, reading the frame as bytes.
pub fn preprocess_frame(p: &ResampleParams, frame: &[u8], y: &mut [f32]) {
    let u = |v: u32| v as usize;
    let per_plane = u(p.out_h) * u(p.out_w);
    let byte = |x: usize, y: usize, c: usize| pixel_byte(p, frame, x, y, c);
    for i in 0..3 * per_plane {
        let c = i / per_plane;
        let oy = (i % per_plane) / u(p.out_w);
        let ox = i % u(p.out_w);
        let sy = linear_source(oy, p.in_h, p.out_h);
        let sx = linear_source(ox, p.in_w, p.out_w);
        let y0 = (sy as usize).min(u(p.in_h) - 1);
        let x0 = (sx as usize).min(u(p.in_w) - 1);
        let y1 = (y0 + 1).min(u(p.in_h) - 1);
        let x1 = (x0 + 1).min(u(p.in_w) - 1);
        let ly = sy - y0 as f32;
        let lx = sx - x0 as f32;
        let v00 = byte(x0, y0, c);
        let v01 = byte(x1, y0, c);
        let v10 = byte(x0, y1, c);
        let v11 = byte(x1, y1, c);
        let v = (1.0 - ly) * ((1.0 - lx) * v00 + lx * v01) + ly * ((1.0 - lx) * v10 + lx * v11);
        y[i] = (v / 255.0 - p.mean[c]) * p.inv_std[c];
    }
}
