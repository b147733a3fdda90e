//! Branch-free transcendental functions for the native kernels' inner loops. `std`'s `exp`
//! is a libm call per element and keeps those loops scalar; these inline and vectorise.
//! Accuracy: `exp` within 2 ulp of the correctly rounded value on [-87, 88] (tested), so
//! the activations built on it stay within ~1e-7 relative of the mirrors'.

use crate::ops::Activation;

/// Defines a slice function for the baseline target, with AVX2 + FMA and with AVX-512
/// enabled, and picks the widest the CPU has at run time. All versions do the same
/// arithmetic in the same order (Rust never contracts `a * b + c` into an FMA, and
/// `mul_add` is an exact fused multiply-add everywhere: an instruction with FMA, libm's
/// `fmaf` on the baseline target), so results do not depend on the CPU; the wider
/// registers and the FMA instruction only make the loops faster.
macro_rules! multiversion {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$meta])* $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn portable($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
                unsafe fn avx512($($arg: $ty),*) $(-> $ret)? { portable($($arg),*) }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2($($arg: $ty),*) $(-> $ret)? { portable($($arg),*) }
                if std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("avx512vl") {
                    // SAFETY: the CPU has the features this version was compiled for.
                    return unsafe { avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                    // SAFETY: as above.
                    return unsafe { avx2($($arg),*) };
                }
            }
            portable($($arg),*)
        }
    };
}
pub(crate) use multiversion;

/// e^x for f32, Cephes' `expf` scheme: x = n ln2 + r with |r| <= ln2 / 2, a degree-6
/// polynomial for e^r (fused multiply-adds), and 2^n put into the exponent bits. Clamped to
/// the normal range. Rounding by adding and removing 1.5 * 2^23, not `round`, which is a
/// library call without SSE4.1 and would keep the loop scalar.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Adding and removing 1.5 * 2^23 rounds to the nearest integer in the FPU's mode.
    const ROUND: f32 = 12_582_912.0;
    // Below -87.3 e^x is subnormal, above 88.0 n would reach 128: clamp to keep 2^n normal.
    let x = x.clamp(-87.3, 88.0);
    let n = x.mul_add(LOG2E, ROUND) - ROUND;
    let r = (-n).mul_add(LN2_LO, (-n).mul_add(LN2_HI, x));
    let p = 1.987_569_1e-4f32;
    let p = p.mul_add(r, 1.398_2e-3);
    let p = p.mul_add(r, 8.333_452e-3);
    let p = p.mul_add(r, 4.166_579_6e-2);
    let p = p.mul_add(r, 1.666_666_5e-1);
    let p = p.mul_add(r, 0.5);
    let er = (p * r).mul_add(r, r) + 1.0;
    // SAFETY: n is an integer in [-126, 127] here (x was clamped), so the conversion is
    // exact; the checked `as` saturates with extra instructions that cost a tenth of a step.
    let ni = unsafe { n.to_int_unchecked::<i32>() };
    er * f32::from_bits(((ni + 127) as u32) << 23)
}

/// The mirrors' `erf_nr` (the same Chebyshev fit as the WGSL kernels) on this `exp`.
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -1.265_512_2
        + t * (1.000_023_7
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_204
                                + t * (1.488_515_9 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let erfc = t * exp(-z * z + poly);
    let e = 1.0 - erfc;
    if x >= 0.0 {
        e
    } else {
        -e
    }
}

#[inline(always)]
pub fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2))
}

#[inline(always)]
pub fn silu(x: f32) -> f32 {
    x / (1.0 + exp(-x))
}

#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

multiversion! {
    /// Applies `act` to every element (one loop per activation, so each vectorises).
    pub fn activate_slice(values: &mut [f32], act: Activation) {
        match act {
            Activation::None => {}
            Activation::Gelu => values.iter_mut().for_each(|v| *v = gelu(*v)),
            Activation::Silu => values.iter_mut().for_each(|v| *v = silu(*v)),
            Activation::Sigmoid => values.iter_mut().for_each(|v| *v = sigmoid(*v)),
        }
    }
}

multiversion! {
    /// `y = value * gelu(gate)` (GEGLU's row).
    pub fn geglu_row(y: &mut [f32], value: &[f32], gate: &[f32]) {
        y.iter_mut().zip(value.iter().zip(gate)).for_each(|(y, (v, g))| *y = v * gelu(*g));
    }
}

multiversion! {
    /// `y = x * mul + add`, then SiLU when `fuse_silu` (GroupNorm's per-channel apply).
    pub fn scale_shift(y: &mut [f32], x: &[f32], mul: f32, add: f32, fuse_silu: bool) {
        if fuse_silu {
            y.iter_mut().zip(x).for_each(|(o, &v)| *o = silu(v * mul + add));
        } else {
            y.iter_mut().zip(x).for_each(|(o, &v)| *o = v * mul + add);
        }
    }
}

multiversion! {
    /// The largest score of a row, over eight lanes so that the reduction vectorises.
    pub fn row_max(row: &[f32]) -> f32 {
        let mut lanes = [f32::NEG_INFINITY; 8];
        let chunks = row.chunks_exact(8);
        let max = chunks.remainder().iter().fold(f32::NEG_INFINITY, |m, &s| if s > m { s } else { m });
        for c in chunks {
            for (l, &s) in lanes.iter_mut().zip(c) { *l = if s > *l { s } else { *l }; }
        }
        lanes.iter().fold(max, |m, &s| if s > m { s } else { m })
    }
}

multiversion! {
    /// Replaces a row of scores by exp(score - max) and returns their sum (one pass, the
    /// sum over sixteen interleaved lanes, then the lanes and the tail in order).
    pub fn exp_sum(row: &mut [f32], max: f32) -> f32 {
        let mut lanes = [0.0f32; 16];
        let mut chunks = row.chunks_exact_mut(16);
        for c in &mut chunks {
            for (l, s) in lanes.iter_mut().zip(c) {
                *s = exp(*s - max);
                *l += *s;
            }
        }
        let mut rest = 0.0f32;
        for s in chunks.into_remainder() {
            *s = exp(*s - max);
            rest += *s;
        }
        lanes.iter().sum::<f32>() + rest
    }
}

/// Sum of `f(x)` over eight interleaved lanes, then the lanes and the tail in order.
#[inline(always)]
pub fn lane_sum(values: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut lanes = [0.0f32; 8];
    let chunks = values.chunks_exact(8);
    let rest: f32 = chunks.remainder().iter().map(|&x| f(x)).sum();
    for c in chunks {
        for (l, &x) in lanes.iter_mut().zip(c) {
            *l += f(x);
        }
    }
    lanes.iter().sum::<f32>() + rest
}

multiversion! {
    /// Mean and variance of `values` in two passes (vectorisable; for the sizes here within
    /// 1e-7 of an f64 sum).
    pub fn mean_var(values: &[f32]) -> (f32, f32) {
        let n = values.len() as f32;
        let mean = lane_sum(values, |x| x) / n;
        let var = lane_sum(values, |x| (x - mean) * (x - mean)) / n;
        (mean, var)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ulps(a: f32, b: f32) -> u32 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs() as u32
    }

    #[test]
    fn exp_is_within_two_ulp_of_f64() {
        let mut worst = 0;
        for i in 0..=200_000 {
            let x = -87.0 + 175.0 * i as f32 / 200_000.0;
            worst = worst.max(ulps(exp(x), (x as f64).exp() as f32));
        }
        assert!(worst <= 2, "worst error {worst} ulp");
        assert!((0.0..1e-37).contains(&exp(-1000.0)), "clamped below");
        assert!(exp(1000.0).is_finite() && exp(0.0) == 1.0);
    }

    #[test]
    fn activations_match_the_mirrors() {
        use crate::cpu::common::{gelu_erf, sigmoid as ref_sigmoid, silu as ref_silu};
        for i in 0..=20_000 {
            let x = -12.0 + 24.0 * i as f32 / 20_000.0;
            for (got, want) in [
                (gelu(x), gelu_erf(x)),
                (silu(x), ref_silu(x)),
                (sigmoid(x), ref_sigmoid(x)),
            ] {
                assert!(
                    (got - want).abs() <= 2e-7 * want.abs().max(1.0),
                    "x {x}: {got} vs {want}"
                );
            }
        }
    }
}
