//! CPU twins of `shaders/common.wgsl`.

use crate::ops::Activation;

/// Same Chebyshev fit as the WGSL `erf_nr`, so GPU and CPU agree to rounding.
// The constants are the shader's, digit for digit.
#[allow(clippy::excessive_precision)]
pub fn erf_nr(x: f32) -> f32 {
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
    let erfc = t * (-z * z + poly).exp();
    if x >= 0.0 {
        1.0 - erfc
    } else {
        erfc - 1.0
    }
}

pub fn gelu_erf(x: f32) -> f32 {
    0.5 * x * (1.0 + erf_nr(x * std::f32::consts::FRAC_1_SQRT_2))
}

pub fn silu(x: f32) -> f32 {
    x / (1.0 + (-x).exp())
}

pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

pub fn activate(x: f32, act: Activation) -> f32 {
    match act {
        Activation::None => x,
        Activation::Gelu => gelu_erf(x),
        Activation::Silu => silu(x),
        Activation::Sigmoid => sigmoid(x),
    }
}

/// PCG hash, identical to the WGSL `pcg_hash`.
pub fn pcg_hash(v: u32) -> u32 {
    let state = v.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277_803_737);
    (word >> 22) ^ word
}

/// Sum of per-lane partial sums reduced as a workgroup tree, the order the kernels use.
pub fn workgroup_tree_sum(lanes: &mut [f32]) -> f32 {
    let mut s = lanes.len() / 2;
    while s > 0 {
        for i in 0..s {
            lanes[i] += lanes[i + s];
        }
        s /= 2;
    }
    lanes[0]
}

#[cfg(test)]
mod tests {
    #[test]
    fn erf_matches_known_values() {
        // Reference values of erf to 1e-9 (Abramowitz & Stegun table 7.1).
        for (x, want) in [
            (0.0f32, 0.0f64),
            (0.5, 0.520_499_878),
            (1.0, 0.842_700_793),
            (2.0, 0.995_322_265),
            (-1.5, -0.966_105_146),
        ] {
            let got = super::erf_nr(x) as f64;
            assert!((got - want).abs() < 3e-7, "erf({x}) = {got}, want {want}");
        }
    }

    #[test]
    fn pcg_hash_spreads_bits() {
        let a = super::pcg_hash(0);
        let b = super::pcg_hash(1);
        assert_ne!(a, b);
        assert!(
            (a ^ b).count_ones() > 8,
            "neighbouring keys give near-equal hashes"
        );
    }
}
