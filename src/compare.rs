//! Image comparison metrics used by tests, benchmarks and `microrender compare`.

use crate::math::Rgb;

#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Metrics {
    /// mean over pixels and channels of (t − r)² / (r² + 1e-2)
    pub relmse: f64,
    pub rmse: f64,
    pub mae: f64,
    /// mean(test) / mean(reference), per channel averaged
    pub mean_ratio: f64,
    pub non_finite: usize,
}

pub fn metrics(reference: &[Rgb], test: &[Rgb]) -> Metrics {
    assert_eq!(reference.len(), test.len());
    let (mut rel, mut se, mut ae, mut sr, mut st) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let mut bad = 0;
    for (r, t) in reference.iter().zip(test) {
        for c in 0..3 {
            let rv = r[c] as f64;
            let mut tv = t[c] as f64;
            if !tv.is_finite() {
                bad += 1;
                tv = 0.0;
            }
            let d = tv - rv;
            rel += d * d / (rv * rv + 1e-2);
            se += d * d;
            ae += d.abs();
            sr += rv;
            st += tv;
        }
    }
    let n = (reference.len() * 3).max(1) as f64;
    Metrics {
        relmse: rel / n,
        rmse: (se / n).sqrt(),
        mae: ae / n,
        mean_ratio: if sr > 0.0 { st / sr } else { 0.0 },
        non_finite: bad,
    }
}

/// Relative MSE restricted to pixels where `mask` is true.
pub fn relmse_masked(reference: &[Rgb], test: &[Rgb], mask: &[bool]) -> f64 {
    let mut rel = 0.0f64;
    let mut n = 0usize;
    for ((r, t), &m) in reference.iter().zip(test).zip(mask) {
        if !m {
            continue;
        }
        for c in 0..3 {
            let d = (t[c] - r[c]) as f64;
            rel += d * d / ((r[c] as f64).powi(2) + 1e-2);
            n += 1;
        }
    }
    rel / n.max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn identical_images_have_zero_error() {
        let a = vec![Rgb::new(0.5, 1.0, 2.0); 10];
        let m = metrics(&a, &a);
        assert_eq!(m.relmse, 0.0);
        assert!((m.mean_ratio - 1.0).abs() < 1e-12);
        let b = vec![Rgb::new(0.6, 1.0, 2.0); 10];
        assert!(metrics(&a, &b).relmse > 0.0);
    }
}
