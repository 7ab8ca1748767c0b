//! Isotropic GGX / Beckmann microfacet distributions (Walter et al. 2007), as Mitsuba 3 defines
//! them: `D`, Smith's separable `G` (Mitsuba's rational fit for Beckmann's `G1`), two sampling maps
//! and the albedo quadratures that the rough plastic coating precomputes.
//!
//! * *Lobe* sampling draws the half vector from `D(m) cos θm` — `θm` from `u1`, `φm = 2π u2` — so
//!   that it has an analytic inverse (`u1 = 0` is the normal, i.e. the specular direction).
//! * *Whole-BSDF* sampling uses the distribution of visible normals (Heitz & d'Eon 2014, in
//!   Mitsuba's slope-space form, with Jakob's numerical inversion for Beckmann), which has lower
//!   variance at grazing angles and makes the pdfs identical to Mitsuba's.

use super::Microfacet;
use super::fresnel;
use crate::math::{PI, Vec2, Vec3};

/// Below this `α` a rough model is evaluated with `α` clamped (Mitsuba clamps to 1e-4 as well).
pub const MIN_ALPHA: f32 = 1e-4;

#[derive(Clone, Copy, Debug)]
pub struct Distribution {
    pub kind: Microfacet,
    pub alpha: f32,
}

impl Distribution {
    pub fn new(kind: Microfacet, alpha: f32) -> Self {
        Distribution {
            kind,
            alpha: alpha.max(MIN_ALPHA),
        }
    }

    /// Normal distribution `D(m)` (per unit projected area: ∫ D cos θm dω = 1).
    pub fn d(&self, m: Vec3) -> f32 {
        let a2 = self.alpha * self.alpha;
        let c2 = m.z * m.z;
        let r = match self.kind {
            Microfacet::Beckmann => {
                (-(m.x * m.x + m.y * m.y) / (a2 * c2)).exp() / (PI * a2 * c2 * c2)
            }
            Microfacet::Ggx => {
                let t = (m.x * m.x + m.y * m.y) / a2 + c2;
                1.0 / (PI * a2 * t * t)
            }
        };
        // Mitsuba drops tiny values (and the lower hemisphere) to avoid numerical trouble later.
        if r * m.z > 1e-20 && r.is_finite() {
            r
        } else {
            0.0
        }
    }

    /// Smith's masking for direction `v` seen from microfacet `m`.
    pub fn g1(&self, v: Vec3, m: Vec3) -> f32 {
        if v.dot(m) * v.z <= 0.0 {
            return 0.0;
        }
        let xy = self.alpha * self.alpha * (v.x * v.x + v.y * v.y);
        if xy == 0.0 {
            return 1.0;
        }
        let t2 = xy / (v.z * v.z);
        match self.kind {
            Microfacet::Beckmann => {
                let a = 1.0 / t2.sqrt();
                if a >= 1.6 {
                    1.0
                } else {
                    (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a)
                }
            }
            Microfacet::Ggx => 2.0 / (1.0 + (1.0 + t2).sqrt()),
        }
    }

    pub fn g(&self, wo: Vec3, wi: Vec3, m: Vec3) -> f32 {
        self.g1(wo, m) * self.g1(wi, m)
    }

    /// `tan² θm` for the radial parameter `u1` of the `D cos` map.
    fn tan2_from_u1(&self, u1: f32) -> f32 {
        let a2 = self.alpha * self.alpha;
        let u1 = u1.clamp(0.0, 1.0 - 1e-7);
        match self.kind {
            Microfacet::Ggx => a2 * u1 / (1.0 - u1),
            Microfacet::Beckmann => -a2 * (-u1).ln_1p(),
        }
    }

    /// Half vector from `(u1 radial, u2 angular)` with density `D(m) cos θm`.
    pub fn sample_ndf(&self, u: Vec2) -> Vec3 {
        let t2 = self.tan2_from_u1(u.x);
        let cos = 1.0 / (1.0 + t2).sqrt();
        let sin = (1.0 - cos * cos).max(0.0).sqrt();
        let phi = 2.0 * PI * u.y;
        Vec3::new(sin * phi.cos(), sin * phi.sin(), cos)
    }

    /// Density of [`sample_ndf`](Self::sample_ndf) over the half-vector's solid angle.
    pub fn ndf_pdf(&self, m: Vec3) -> f32 {
        self.d(m) * m.z.max(0.0)
    }

    /// Inverse of [`sample_ndf`](Self::sample_ndf) (`m` in the upper hemisphere).
    pub fn ndf_inverse(&self, m: Vec3) -> Vec2 {
        let a2 = self.alpha * self.alpha;
        let t2 = (m.x * m.x + m.y * m.y) / (m.z * m.z).max(1e-30);
        let u1 = match self.kind {
            Microfacet::Ggx => t2 / (a2 + t2),
            Microfacet::Beckmann => -(-t2 / a2).exp_m1(),
        };
        let mut u2 = m.y.atan2(m.x) / (2.0 * PI);
        if u2 < 0.0 {
            u2 += 1.0;
        }
        Vec2::new(u1.clamp(0.0, 1.0), u2.min(1.0 - f32::EPSILON))
    }

    /// Half vector for whole-BSDF sampling from the visible normals seen from `v` (upper
    /// hemisphere), by Mitsuba's slope-space construction: stretch, sample the `α = 1` slope
    /// distribution, rotate and unstretch.
    pub fn sample_m(&self, v: Vec3, u: Vec2) -> Vec3 {
        let a = self.alpha;
        let vs = Vec3::new(a * v.x, a * v.y, v.z).normalize();
        let sin_t = (vs.x * vs.x + vs.y * vs.y).sqrt();
        let (sin_p, cos_p) = if sin_t > 0.0 {
            (vs.y / sin_t, vs.x / sin_t)
        } else {
            (0.0, 1.0)
        };
        let slope = match self.kind {
            Microfacet::Ggx => visible_slope_ggx(vs.z, u),
            Microfacet::Beckmann => visible_slope_beckmann(vs.z, u),
        };
        let sx = (cos_p * slope.x - sin_p * slope.y) * a;
        let sy = (sin_p * slope.x + cos_p * slope.y) * a;
        Vec3::new(-sx, -sy, 1.0).normalize()
    }

    /// Density of [`sample_m`](Self::sample_m) (half-vector solid angle): `D G1 (v·m) / cos θv`.
    ///
    /// The sampler draws the exact visible-normal distribution, whose normalisation is the exact
    /// Smith `G1`; for Beckmann that is not quite Mitsuba's rational fit (< 0.35 % apart, at
    /// grazing angles), so the exact one is used here to keep sample weights unbiased.
    pub fn pdf_m(&self, v: Vec3, m: Vec3) -> f32 {
        if v.z <= 0.0 || v.dot(m) <= 0.0 {
            return 0.0;
        }
        let g1 = match self.kind {
            Microfacet::Ggx => self.g1(v, m),
            Microfacet::Beckmann => self.g1_exact_beckmann(v),
        };
        self.d(m) * g1 * v.dot(m) / v.z
    }

    /// Exact Smith masking of the Beckmann distribution, `1 / (1 + Λ(a))`, `a = 1/(α tan θ)`.
    fn g1_exact_beckmann(&self, v: Vec3) -> f32 {
        let xy = (v.x * v.x + v.y * v.y) as f64;
        if xy == 0.0 {
            return 1.0;
        }
        let a = v.z as f64 / (self.alpha as f64 * xy.sqrt());
        let lambda =
            0.5 * (erf(a) - 1.0) + (-a * a).exp() / (2.0 * a * std::f64::consts::PI.sqrt());
        (1.0 / (1.0 + lambda)) as f32
    }
}

/// GGX visible slopes for `α = 1` (Heitz 2017's projected-disc construction).
fn visible_slope_ggx(cos_i: f32, u: Vec2) -> Vec2 {
    let p = crate::sampling::square_to_concentric_disc(u);
    let s = 0.5 * (1.0 + cos_i);
    let py = (1.0 - p.x * p.x).max(0.0).sqrt() * (1.0 - s) + p.y * s;
    let (x, y) = (p.x, py);
    let z = (1.0 - x * x - y * y).max(0.0).sqrt();
    let sin_i = (1.0 - cos_i * cos_i).max(0.0).sqrt();
    let norm = 1.0 / (sin_i * y + cos_i * z);
    Vec2::new(cos_i * y - sin_i * z, x) * norm
}

/// Beckmann visible slopes for `α = 1`: the CDF of the x slope inverted by Newton's method in
/// the erf domain (Jakob 2014), computed in double precision.
fn visible_slope_beckmann(cos_i: f32, u: Vec2) -> Vec2 {
    let cos_i = cos_i as f64;
    let tan_i = (1.0 - cos_i * cos_i).max(0.0).sqrt() / cos_i;
    let cot_i = 1.0 / tan_i;
    let maxval = erf(cot_i);
    let ux = (u.x as f64).clamp(1e-6, 1.0 - 1e-6);
    let uy = (u.y as f64).clamp(1e-6, 1.0 - 1e-6);
    let mut x = maxval - (maxval + 1.0) * erf((-ux.ln()).sqrt());
    let inv_sqrt_pi = 1.0 / std::f64::consts::PI.sqrt();
    let gauss = if tan_i > 0.0 {
        inv_sqrt_pi * tan_i * (-cot_i * cot_i).exp()
    } else {
        0.0
    };
    let target = ux * (1.0 + maxval + gauss);
    // Mitsuba stops after 3 steps, which is not converged at grazing stretched angles; iterate
    // to convergence so that samples follow the pdf exactly.
    for _ in 0..20 {
        let slope = erfinv(x);
        let value = 1.0 + x + inv_sqrt_pi * tan_i * (-slope * slope).exp() - target;
        let derivative = 1.0 - slope * tan_i;
        let step = value / derivative;
        x = (x - step).clamp(-1.0 + 1e-12, maxval);
        if step.abs() < 1e-12 {
            break;
        }
    }
    Vec2::new(erfinv(x) as f32, erfinv(2.0 * uy - 1.0) as f32)
}

/// Error function (series below 2.5, continued fraction for erfc above), ~1e-15 accurate.
pub fn erf(x: f64) -> f64 {
    if x.is_nan() {
        return x;
    }
    let a = x.abs();
    let r = if a < 2.5 {
        let (mut term, mut sum) = (a, a);
        let x2 = a * a;
        for n in 1..80 {
            term *= -x2 / n as f64;
            let t = term / (2 * n + 1) as f64;
            sum += t;
            if t.abs() < 1e-17 * sum.abs() {
                break;
            }
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    } else if a.is_infinite() {
        1.0
    } else {
        // erfc(a) = e^{-a²}/√π · 1/(a + (1/2)/(a + 1/(a + (3/2)/(a + ...)))).
        let mut f = a;
        for n in (1..60).rev() {
            f = a + (n as f64 * 0.5) / f;
        }
        1.0 - (-a * a).exp() / (std::f64::consts::PI.sqrt() * f)
    };
    r.copysign(x)
}

/// Inverse error function on (-1, 1): Giles' approximation refined by Newton steps on [`erf`].
pub fn erfinv(x: f64) -> f64 {
    if x <= -1.0 {
        return f64::NEG_INFINITY;
    }
    if x >= 1.0 {
        return f64::INFINITY;
    }
    let mut w = -((1.0 - x) * (1.0 + x)).ln();
    let mut p;
    if w < 5.0 {
        w -= 2.5;
        p = 2.81022636e-08;
        for c in [
            3.43273939e-07,
            -3.5233877e-06,
            -4.39150654e-06,
            0.00021858087,
            -0.00125372503,
            -0.00417768164,
            0.246640727,
            1.50140941,
        ] {
            p = c + p * w;
        }
    } else {
        w = w.sqrt() - 3.0;
        p = -0.000200214257;
        for c in [
            0.000100950558,
            0.00134934322,
            -0.00367342844,
            0.00573950773,
            -0.0076224613,
            0.00943887047,
            1.00167406,
            2.83297682,
        ] {
            p = c + p * w;
        }
    }
    let mut y = p * x;
    let k = 2.0 / std::f64::consts::PI.sqrt();
    for _ in 0..2 {
        let d = k * (-y * y).exp();
        if d == 0.0 {
            break;
        }
        y -= (erf(y) - x) / d;
    }
    y
}

/// Gauss–Legendre nodes and weights on [-1, 1] (Newton iteration on Legendre polynomials).
pub fn gauss_legendre(n: usize) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let mut x = (PI as f64 * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
        let mut dp = 1.0;
        for _ in 0..100 {
            let (mut p0, mut p1) = (1.0f64, x);
            for k in 2..=n {
                let p2 = ((2 * k - 1) as f64 * x * p1 - (k - 1) as f64 * p0) / k as f64;
                p0 = p1;
                p1 = p2;
            }
            let p = if n == 0 { 1.0 } else { p1 };
            dp = n as f64 * (x * p - p0) / (x * x - 1.0);
            let dx = p / dp;
            x -= dx;
            if dx.abs() < 1e-15 {
                break;
            }
        }
        out.push((x, 2.0 / ((1.0 - x * x) * dp * dp)));
    }
    out
}

/// Integrates `g(m)` against the visible-normal density seen from `wi` with a tensor Gauss–Legendre
/// rule on the sampling square (`n`² nodes), warped by [`Distribution::sample_m`] exactly as
/// Mitsuba's precomputation does (so that the quadrature error is the same as well).
fn integrate_visible(d: &Distribution, wi: Vec3, n: usize, g: impl Fn(Vec3) -> f64) -> f64 {
    let gl = gauss_legendre(n);
    let mut acc = 0.0f64;
    for &(x, wx) in &gl {
        for &(y, wy) in &gl {
            let u = Vec2::new((0.5 * x + 0.5) as f32, (0.5 * y + 0.5) as f32);
            acc += wx * wy * g(d.sample_m(wi, u));
        }
    }
    acc * 0.25
}

fn quad_res(eta: f32) -> usize {
    if eta > 1.0 { 32 } else { 128 }
}

/// Directional albedo of the rough dielectric interface's specular reflection for direction
/// `wi` (upper hemisphere) and relative IOR `eta`: `∫ F D G / (4 cos θi) dω`.
pub fn eval_reflectance(d: &Distribution, wi: Vec3, eta: f32) -> f32 {
    integrate_visible(d, wi, quad_res(eta), |m| {
        let wo = fresnel::reflect(wi, m);
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return 0.0;
        }
        let f = fresnel::dielectric(wi.dot(m), eta).0;
        (d.g1(wo, m) * f) as f64
    }) as f32
}

/// Albedo of the reflection lobe from `wi` with a Fresnel of 1 (a white metal): `∫ G1(wo) dD_wi`.
pub fn eval_white_albedo(d: &Distribution, wi: Vec3) -> f32 {
    integrate_visible(d, wi, quad_res(1.5), |m| {
        let wo = fresnel::reflect(wi, m);
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return 0.0;
        }
        d.g1(wo, m) as f64
    }) as f32
}

/// Fraction of light from `wi` refracted through the rough interface (without the radiance
/// compression factor): `∫ (1 − F) G1(wt) dD_wi`.
pub fn eval_transmittance(d: &Distribution, wi: Vec3, eta: f32) -> f32 {
    integrate_visible(d, wi, quad_res(eta), |m| {
        let (f, cos_t, _, eta_ti) = fresnel::dielectric(wi.dot(m), eta);
        let wt = fresnel::refract(wi, m, cos_t, eta_ti);
        if wt.z * wi.z >= 0.0 {
            return 0.0;
        }
        (d.g1(wt, m) * (1.0 - f)) as f64
    }) as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::Pcg32;

    #[test]
    fn gauss_legendre_is_exact_for_polynomials() {
        let gl = gauss_legendre(8);
        let s: f64 = gl.iter().map(|&(_, w)| w).sum();
        assert!((s - 2.0).abs() < 1e-12);
        // ∫ x^14 over [-1,1] = 2/15, exact for 8 nodes (degree ≤ 15).
        let s: f64 = gl.iter().map(|&(x, w)| w * x.powi(14)).sum();
        assert!((s - 2.0 / 15.0).abs() < 1e-12);
    }

    /// ∫ D(m) cos θm dω = 1 and the projected area of visible microfacets equals cos θv
    /// (the normalisation of G1), by Monte Carlo over the hemisphere.
    #[test]
    fn ndf_normalised_and_g1_consistent() {
        for kind in [Microfacet::Ggx, Microfacet::Beckmann] {
            for alpha in [0.1f32, 0.3, 0.8] {
                let d = Distribution::new(kind, alpha);
                let mut rng = Pcg32::new(11, 3);
                let n = 400_000;
                let v = Vec3::new(0.6, 0.0, 0.8);
                let (mut s1, mut s2) = (0.0f64, 0.0f64);
                for _ in 0..n {
                    // Sample m by the D cos map: E[1/pdf · D cos] = 1 trivially, so use
                    // uniform hemisphere sampling to actually test D.
                    let u = rng.next_2d();
                    let m = crate::sampling::square_to_uniform_hemisphere(u);
                    let dm = d.d(m) as f64;
                    s1 += dm * m.z as f64 * 2.0 * PI as f64;
                    s2 += dm * (d.g1(v, m) * v.dot(m).max(0.0)) as f64 * 2.0 * PI as f64;
                }
                let s1 = s1 / n as f64;
                let s2 = s2 / n as f64;
                let tol = if alpha < 0.2 { 0.08 } else { 0.02 };
                assert!((s1 - 1.0).abs() < tol, "{kind:?} {alpha}: ∫D cos = {s1}");
                assert!(
                    (s2 - 0.8).abs() < tol * 0.8 + 0.01,
                    "{kind:?} {alpha}: ∫ D G1 v·m = {s2}"
                );
            }
        }
    }

    #[test]
    fn erf_and_erfinv() {
        assert!((erf(0.5) - 0.520_499_877_813_046_5).abs() < 1e-13);
        assert!((erf(3.0) - 0.999_977_909_503_001_4).abs() < 1e-13);
        assert!((erf(-1.2) + 0.910_313_978_229_635_4).abs() < 1e-13);
        for x in [-0.999_999, -0.9, -0.3, 0.0, 0.2, 0.5, 0.95, 0.999_99] {
            assert!((erf(erfinv(x)) - x).abs() < 1e-12, "{x}");
        }
        assert!((erfinv(0.5) - 0.476_936_276_204_469_9).abs() < 1e-12);
    }

    /// The visible-normal sampler's histogram of cos θm matches its pdf `D G1 (v·m)/cos θv`.
    #[test]
    fn visible_normal_sampling_matches_pdf() {
        for kind in [Microfacet::Ggx, Microfacet::Beckmann] {
            let d = Distribution::new(kind, 0.4);
            let v = Vec3::new(0.8, 0.0, 0.6);
            let mut rng = Pcg32::new(2, 2);
            let n = 200_000;
            // Mean of m.x and m.z under sampling vs by quadrature of the pdf.
            let (mut sx, mut sz) = (0.0f64, 0.0f64);
            for _ in 0..n {
                let m = d.sample_m(v, rng.next_2d());
                sx += m.x as f64;
                sz += m.z as f64;
            }
            let (mut qx, mut qz, mut q1) = (0.0f64, 0.0f64, 0.0f64);
            let k = 400;
            for i in 0..k {
                for j in 0..2 * k {
                    let z = (i as f64 + 0.5) / k as f64;
                    let phi = (j as f64 + 0.5) / (2 * k) as f64 * 2.0 * PI as f64;
                    let r = (1.0 - z * z).sqrt();
                    let m = Vec3::new((r * phi.cos()) as f32, (r * phi.sin()) as f32, z as f32);
                    let p = d.pdf_m(v, m) as f64 / k as f64 * (PI as f64 / k as f64);
                    q1 += p;
                    qx += p * m.x as f64;
                    qz += p * m.z as f64;
                }
            }
            assert!((q1 - 1.0).abs() < 5e-3, "{kind:?}: ∫pdf = {q1}");
            assert!(
                (sx / n as f64 - qx).abs() < 4e-3,
                "{kind:?}: {} vs {qx}",
                sx / n as f64
            );
            assert!(
                (sz / n as f64 - qz).abs() < 4e-3,
                "{kind:?}: {} vs {qz}",
                sz / n as f64
            );
        }
    }

    #[test]
    fn ndf_map_round_trip() {
        let mut rng = Pcg32::new(5, 5);
        for kind in [Microfacet::Ggx, Microfacet::Beckmann] {
            let d = Distribution::new(kind, 0.3);
            for _ in 0..10_000 {
                let u = rng.next_2d();
                let m = d.sample_ndf(u);
                let b = d.ndf_inverse(m);
                assert!((b - u).abs().max_element() < 2e-3 || u.x < 1e-5, "{u} {b}");
            }
        }
    }

    #[test]
    fn reflectance_plus_transmittance_is_one_minus_masking_loss() {
        // With a matched index nothing reflects and all light is transmitted (up to masking of
        // the straight-through direction by its own microfacet, which is G1(-wi) ≈ 1 near normal).
        let d = Distribution::new(Microfacet::Ggx, 0.05);
        let wi = Vec3::Z;
        let t = eval_transmittance(&d, wi, 1.0001);
        assert!((t - 1.0).abs() < 2e-3, "{t}");
        let r = eval_reflectance(&d, wi, 1.5);
        assert!((r - 0.04).abs() < 2e-3, "{r}");
    }
}
