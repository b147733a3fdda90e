use crate::ops::PeakParams;

/// A vec4 of `x` (WGSL `x[i]` on `array<vec4<f32>>`).
fn vec4(x: &[f32], i: usize) -> [f32; 4] {
    [x[4 * i], x[4 * i + 1], x[4 * i + 2], x[4 * i + 3]]
}

/// CPU mirror of `shaders/peak.wgsl::fma_peak`, lane by lane.
pub fn fma_peak(p: &PeakParams, x: &[f32], y: &mut [f32]) {
    let (a, b) = (vec4(x, 0), vec4(x, 1));
    for i in 0..p.n as usize {
        let s = vec4(x, 2 + i % (p.x_len as usize - 2));
        for l in 0..4 {
            let mut v = [
                s[l],
                s[l] + 1.0,
                s[l] + 2.0,
                s[l] + 3.0,
                s[l] - 1.0,
                s[l] - 2.0,
                s[l] - 3.0,
                s[l] * 0.5,
            ];
            for _ in 0..p.iterations {
                for c in &mut v {
                    *c = c.mul_add(a[l], b[l]);
                }
            }
            y[4 * i + l] = ((v[0] + v[1]) + (v[2] + v[3])) + ((v[4] + v[5]) + (v[6] + v[7]));
        }
    }
}

/// CPU mirror of `shaders/peak.wgsl::copy_peak`.
pub fn copy_peak(p: &PeakParams, x: &[f32], y: &mut [f32]) {
    for i in 0..p.n as usize {
        y[4 * i..4 * i + 4].copy_from_slice(&x[4 * i..4 * i + 4]);
    }
}
