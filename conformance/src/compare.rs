//! Error statistics of an output against its expected values, for every conformance check.

/// Error statistics of `got` against `want`.
#[derive(Debug, Clone, Copy)]
pub struct Comparison {
    pub rel_l2: f64,
    pub max_abs: f64,
    pub worst_index: usize,
    pub non_finite: usize,
}

pub fn compare(got: &[f32], want: &[f32]) -> Comparison {
    assert_eq!(got.len(), want.len(), "output lengths differ");
    let (mut num, mut den, mut max_abs, mut worst, mut non_finite) =
        (0.0f64, 0.0f64, 0.0f64, 0usize, 0usize);
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        if !g.is_finite() || !w.is_finite() {
            non_finite += 1;
            worst = i;
            max_abs = f64::INFINITY;
            continue;
        }
        let d = (g as f64 - w as f64).abs();
        num += d * d;
        den += (w as f64) * (w as f64);
        if d > max_abs && max_abs.is_finite() {
            max_abs = d;
            worst = i;
        }
    }
    let rel_l2 = if non_finite > 0 {
        f64::INFINITY
    } else if den > 0.0 {
        (num / den).sqrt()
    } else {
        num.sqrt()
    };
    Comparison {
        rel_l2,
        max_abs,
        worst_index: worst,
        non_finite,
    }
}
