use embodied_diffusion::native::math::exp_sum;
use embodied_diffusion::native::small_heads::{block_scores, block_values, QUERY_BLOCK, MAX_HEAD_DIM};
use std::time::Instant;
fn main() {
    calib();
    let (dh, kv, rows) = (8usize, 1024usize, 1024usize);
    let kt: Vec<f32> = (0..dh * kv).map(|i| ((i * 37 % 101) as f32) / 101.0 - 0.5).collect();
    let vt = kt.clone();
    let qs: Vec<f32> = (0..QUERY_BLOCK * dh).map(|i| i as f32 / 32.0).collect();
    let mut scores = vec![0.0f32; QUERY_BLOCK * kv];
    let mut out = [[0.0f32; MAX_HEAD_DIM]; QUERY_BLOCK];
    let big = vec![0.001f32; 256 * kv];
    let mut o = vec![0.0f32; 256 * dh];
    for _ in 0..5 {
        let t = Instant::now();
        let mut m = [0.0; QUERY_BLOCK];
        for _ in 0..rows / QUERY_BLOCK { m = block_scores(&qs, &kt, dh, kv, 0.3, &mut scores); }
        let a = t.elapsed();
        let keep = scores.clone();
        let t = Instant::now();
        for _ in 0..rows / QUERY_BLOCK { scores.copy_from_slice(&keep); for (r, m) in scores.chunks_exact_mut(kv).zip(m) { std::hint::black_box(exp_sum(r, m)); } }
        let b = t.elapsed();
        let t = Instant::now();
        for _ in 0..rows / QUERY_BLOCK { block_values(&scores, &vt, dh, kv, &mut out); }
        let c = t.elapsed();
        let t = Instant::now();
        for _ in 0..4 * rows / QUERY_BLOCK { block_values(&scores[..QUERY_BLOCK * 256], &vt[..dh * 256], dh, 256, &mut out); }
        let d = t.elapsed();
        let t = Instant::now();
        for _ in 0..rows / 256 {
            unsafe {
                embodied_diffusion::native::gemm::sgemm_small(dh, 256, kv, 1.0,
                    embodied_diffusion::native::gemm::MatRef { ptr: vt.as_ptr(), rs: kv as isize, cs: 1 },
                    embodied_diffusion::native::gemm::MatRef { ptr: big.as_ptr(), rs: 1, cs: kv as isize },
                    embodied_diffusion::native::gemm::MatMut { ptr: o.as_mut_ptr(), rs: 256, cs: 1 });
            }
        }
        let e = t.elapsed();
        println!("values kv=256 x4 {:?}, gemm crate {:?}", d, e);
        println!("one head 1024x1024 dh8: scores {:?} softmax(+copy) {:?} values {:?}  {}", a, b, c, out[0][0]);
    }
}
#[allow(dead_code)]
fn calib() {
    use embodied_diffusion::native::gemm::{sgemm, MatMut, MatRef};
    let n = 512;
    let a = vec![0.5f32; n * n];
    let mut c = vec![0.0f32; n * n];
    for _ in 0..3 {
        let t = Instant::now();
        unsafe {
            sgemm(n, n, n, 1.0, MatRef { ptr: a.as_ptr(), rs: n as isize, cs: 1 }, MatRef { ptr: a.as_ptr(), rs: n as isize, cs: 1 }, MatMut { ptr: c.as_mut_ptr(), rs: n as isize, cs: 1 });
        }
        let e = t.elapsed().as_secs_f64();
        println!("512^3 gemm {:.1} GFLOP/s", 2.0 * (n * n * n) as f64 / e / 1e9);
    }
}
