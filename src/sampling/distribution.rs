/// Piecewise-constant 1D distribution (for light selection by power and env-map rows/columns).
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct Distribution1D {
    pub func: Vec<f32>,
    pub cdf: Vec<f32>,
    pub integral: f32,
}

impl Distribution1D {
    /// `func` must be non-negative; an all-zero function degrades to uniform.
    pub fn new(func: &[f32]) -> Self {
        let n = func.len().max(1);
        let mut cdf = vec![0.0f32; n + 1];
        let mut acc = 0.0f64;
        for i in 0..func.len() {
            acc += func[i].max(0.0) as f64 / n as f64;
            cdf[i + 1] = acc as f32;
        }
        let integral = acc as f32;
        if integral > 0.0 {
            for c in cdf.iter_mut().skip(1) {
                *c /= integral;
            }
        } else {
            for (i, c) in cdf.iter_mut().enumerate() {
                *c = i as f32 / n as f32;
            }
        }
        cdf[n] = 1.0;
        let func = if func.is_empty() {
            vec![0.0]
        } else {
            func.iter().map(|f| f.max(0.0)).collect()
        };
        Distribution1D {
            func,
            cdf,
            integral,
        }
    }
    pub fn len(&self) -> usize {
        self.func.len()
    }
    pub fn is_empty(&self) -> bool {
        self.func.is_empty()
    }
    /// Discrete sample: (index, probability of that index, u remapped to [0,1) within the bin).
    pub fn sample_discrete(&self, u: f32) -> (usize, f32, f32) {
        let i = self.find(u);
        let p = self.cdf[i + 1] - self.cdf[i];
        let ur = if p > 0.0 {
            ((u - self.cdf[i]) / p).clamp(0.0, 1.0 - f32::EPSILON)
        } else {
            0.5
        };
        (i, p, ur)
    }
    pub fn discrete_pdf(&self, i: usize) -> f32 {
        self.cdf[i + 1] - self.cdf[i]
    }
    /// Continuous sample in [0,1): (x, density at x, bin).
    pub fn sample_continuous(&self, u: f32) -> (f32, f32, usize) {
        let i = self.find(u);
        let n = self.func.len() as f32;
        let width = self.cdf[i + 1] - self.cdf[i];
        let du = if width > 0.0 {
            (u - self.cdf[i]) / width
        } else {
            0.5
        };
        let pdf = if self.integral > 0.0 {
            self.func[i] / self.integral
        } else {
            1.0
        };
        (((i as f32 + du) / n).min(1.0 - f32::EPSILON), pdf, i)
    }
    pub fn pdf_continuous(&self, x: f32) -> f32 {
        let n = self.func.len();
        let i = ((x * n as f32) as usize).min(n - 1);
        if self.integral > 0.0 {
            self.func[i] / self.integral
        } else {
            1.0
        }
    }
    fn find(&self, u: f32) -> usize {
        // Largest i with cdf[i] <= u, skipping empty bins.
        let n = self.func.len();
        let mut i = self
            .cdf
            .partition_point(|&c| c <= u)
            .saturating_sub(1)
            .min(n - 1);
        while i + 1 < n && self.cdf[i + 1] <= self.cdf[i] && self.cdf[i] <= u {
            i += 1;
        }
        i
    }
}

/// Piecewise-constant 2D distribution over [0,1)²: marginal over rows (v), conditional over columns (u).
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct Distribution2D {
    pub conditional: Vec<Distribution1D>,
    pub marginal: Distribution1D,
}

impl Distribution2D {
    /// `func` is row-major, `nu` columns by `nv` rows.
    pub fn new(func: &[f32], nu: usize, nv: usize) -> Self {
        let conditional: Vec<_> = (0..nv)
            .map(|v| Distribution1D::new(&func[v * nu..(v + 1) * nu]))
            .collect();
        let marg: Vec<f32> = conditional.iter().map(|c| c.integral).collect();
        Distribution2D {
            conditional,
            marginal: Distribution1D::new(&marg),
        }
    }
    /// Returns (point in [0,1)², pdf with respect to area in [0,1)²).
    pub fn sample(&self, u: glam::Vec2) -> (glam::Vec2, f32) {
        let (v, pdf_v, iv) = self.marginal.sample_continuous(u.y);
        let (x, pdf_u, _) = self.conditional[iv].sample_continuous(u.x);
        (glam::Vec2::new(x, v), pdf_u * pdf_v)
    }
    pub fn pdf(&self, p: glam::Vec2) -> f32 {
        let nv = self.conditional.len();
        let iv = ((p.y * nv as f32) as usize).min(nv - 1);
        if self.marginal.integral <= 0.0 {
            return 1.0;
        }
        self.conditional[iv].pdf_continuous(p.x) * self.marginal.pdf_continuous(p.y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn discrete_matches_weights() {
        let d = Distribution1D::new(&[1.0, 0.0, 3.0]);
        assert!((d.discrete_pdf(0) - 0.25).abs() < 1e-6);
        assert_eq!(d.discrete_pdf(1), 0.0);
        assert_eq!(d.sample_discrete(0.1).0, 0);
        assert_eq!(d.sample_discrete(0.3).0, 2);
        assert_eq!(d.sample_discrete(0.999).0, 2);
    }
    #[test]
    fn continuous_pdf_integrates_to_one() {
        let d = Distribution2D::new(&[1.0, 2.0, 0.5, 4.0, 0.0, 1.0], 3, 2);
        let n = 60;
        let mut s = 0.0;
        for i in 0..n {
            for j in 0..n {
                s += d.pdf(glam::Vec2::new(
                    (i as f32 + 0.5) / n as f32,
                    (j as f32 + 0.5) / n as f32,
                ));
            }
        }
        assert!((s / (n * n) as f32 - 1.0).abs() < 1e-3);
        let (p, pdf) = d.sample(glam::Vec2::new(0.3, 0.7));
        assert!((pdf - d.pdf(p)).abs() < 1e-4);
    }
}
