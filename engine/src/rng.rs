//! Counter-based random numbers from the PCG hash: a value is a pure function of its key
//! (seed, stream, index), so the GPU (same hash in `shaders/common.wgsl`) and the CPU
//! draw identical numbers in any order.

use crate::cpu::common::pcg_hash;

/// Uniform in (0, 1) from a 32-bit key (24 bits of mantissa, never 0 or 1).
pub fn uniform(key: u32) -> f32 {
    ((pcg_hash(key) >> 8) as f32 + 0.5) / 16_777_216.0
}

/// The hashed key of (seed, stream, index).
pub fn key(seed: u32, stream: u32, index: u32) -> u32 {
    pcg_hash(seed ^ pcg_hash(stream.wrapping_mul(0x9e37_79b9) ^ pcg_hash(index)))
}

/// Standard normal by Box-Muller on two uniforms derived from the key.
pub fn normal(seed: u32, stream: u32, index: u32) -> f32 {
    let k = key(seed, stream, index);
    let u1 = uniform(k);
    let u2 = uniform(k ^ 0x5bd1_e995);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Consecutive normal draws `offset + scale * N(0, 1)` from one seed (random weights).
pub struct NormalStream {
    seed: u32,
    stream: u32,
}

impl NormalStream {
    pub fn new(seed: u32) -> Self {
        NormalStream { seed, stream: 0 }
    }

    /// `n` values from the next stream.
    pub fn take(&mut self, n: usize, scale: f32, offset: f32) -> Vec<f32> {
        let s = self.stream;
        self.stream += 1;
        (0..n)
            .map(|i| offset + scale * normal(self.seed, s, i as u32))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn normal_draws_have_unit_moments() {
        let v: Vec<f64> = (0..100_000)
            .map(|i| super::normal(7, 3, i) as f64)
            .collect();
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64;
        assert!(
            mean.abs() < 0.02 && (var - 1.0).abs() < 0.02,
            "mean {mean}, var {var}"
        );
    }
}
