use super::common::workgroup_tree_sum;
use crate::kernels::reduce::WG;
use crate::ops::ReduceParams;

fn tree_max(lanes: &mut [f32]) -> f32 {
    let mut s = lanes.len() / 2;
    while s > 0 {
        for i in 0..s {
            lanes[i] = lanes[i].max(lanes[i + s]);
        }
        s /= 2;
    }
    lanes[0]
}

/// CPU mirror of `shaders/reduce.wgsl::softmax_centroid` (lane-wise partials, tree reduce).
pub fn softmax_centroid(p: &ReduceParams, x: &[f32], probs: &mut [f32], centroid: &mut [f32]) {
    let wg = WG as usize;
    let n = (p.height * p.width) as usize;
    let width = p.width as usize;
    let strided = |lane: usize| (lane..n).step_by(wg);
    for m in 0..p.maps as usize {
        let base = m * n;
        let mut lanes: Vec<f32> = (0..wg)
            .map(|l| strided(l).fold(-3.0e38f32, |a, i| a.max(x[base + i] * p.inv_temperature)))
            .collect();
        let global_max = tree_max(&mut lanes);
        let e = |i: usize| (x[base + i] * p.inv_temperature - global_max).exp();
        let mut lanes: Vec<f32> = (0..wg)
            .map(|l| strided(l).fold(0.0, |a, i| a + e(i)))
            .collect();
        let inv_sum = 1.0 / workgroup_tree_sum(&mut lanes);
        let mut cx = vec![0.0f32; wg];
        let mut cy = vec![0.0f32; wg];
        for lane in 0..wg {
            for i in strided(lane) {
                let w = e(i) * inv_sum;
                probs[base + i] = w;
                cx[lane] += w * (i % width) as f32;
                cy[lane] += w * (i / width) as f32;
            }
        }
        centroid[2 * m] = workgroup_tree_sum(&mut cx);
        centroid[2 * m + 1] = workgroup_tree_sum(&mut cy);
    }
}
