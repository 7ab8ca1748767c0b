//! Isotropic GGX / Beckmann microfacet distributions (Walter et al. 2007), as Mitsuba 3 defines
//! them: `D`, Smith's separable `G` (Mitsuba's rational fit for Beckmann's `G1`), two sampling maps
//! and the albedo quadratures that the rough plastic coating precomputes.
//!
//! * *Lobe* sampling draws the half vector from `D(m) cos θm` — `θm` from `u1`, `φm = 2π u2` — so
//!   that it has an analytic inverse (`u1 = 0` is the normal, i.e. the specular direction).
//! * *Whole-BSDF* sampling uses the distribution of visible normals for GGX (Heitz 2018), which
//!   has lower variance at grazing angles; Beckmann falls back to the lobe map there.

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

    /// Half vector for whole-BSDF sampling, seen from `v` (upper hemisphere): GGX samples the
    /// visible normals, Beckmann the `D cos` map.
    pub fn sample_m(&self, v: Vec3, u: Vec2) -> Vec3 {
        match self.kind {
            Microfacet::Ggx => self.sample_vndf_ggx(v, u),
            Microfacet::Beckmann => self.sample_ndf(u),
        }
    }

    /// Density of [`sample_m`](Self::sample_m) (half-vector solid angle).
    pub fn pdf_m(&self, v: Vec3, m: Vec3) -> f32 {
        match self.kind {
            Microfacet::Ggx => {
                if v.z <= 0.0 {
                    return 0.0;
                }
                self.d(m) * self.g1(v, m) * v.dot(m).max(0.0) / v.z
            }
            Microfacet::Beckmann => self.ndf_pdf(m),
        }
    }

    /// Heitz 2018, "Sampling the GGX distribution of visible normals".
    fn sample_vndf_ggx(&self, v: Vec3, u: Vec2) -> Vec3 {
        let a = self.alpha;
        let vh = Vec3::new(a * v.x, a * v.y, v.z).normalize();
        let len2 = vh.x * vh.x + vh.y * vh.y;
        let t1 = if len2 > 0.0 {
            Vec3::new(-vh.y, vh.x, 0.0) / len2.sqrt()
        } else {
            Vec3::X
        };
        let t2 = vh.cross(t1);
        let r = u.x.sqrt();
        let phi = 2.0 * PI * u.y;
        let p1 = r * phi.cos();
        let s = 0.5 * (1.0 + vh.z);
        let p2 = (1.0 - s) * (1.0 - p1 * p1).max(0.0).sqrt() + s * r * phi.sin();
        let nh = p1 * t1 + p2 * t2 + (1.0 - p1 * p1 - p2 * p2).max(0.0).sqrt() * vh;
        Vec3::new(a * nh.x, a * nh.y, nh.z.max(1e-7)).normalize()
    }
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
/// rule on the sampling square (`n`² nodes). GGX warps the square exactly as Mitsuba's
/// precomputation does; Beckmann warps by the `D cos` map and carries the visible-normal weight.
fn integrate_visible(d: &Distribution, wi: Vec3, n: usize, g: impl Fn(Vec3) -> f64) -> f64 {
    let gl = gauss_legendre(n);
    let mut acc = 0.0f64;
    for &(x, wx) in &gl {
        for &(y, wy) in &gl {
            let u = Vec2::new((0.5 * x + 0.5) as f32, (0.5 * y + 0.5) as f32);
            let (m, w) = match d.kind {
                Microfacet::Ggx => (d.sample_vndf_ggx(wi, u), 1.0f64),
                Microfacet::Beckmann => {
                    let m = d.sample_ndf(u);
                    let w =
                        d.g1(wi, m) as f64 * wi.dot(m).max(0.0) as f64 / (wi.z as f64 * m.z as f64);
                    (m, w)
                }
            };
            if w > 0.0 {
                acc += wx * wy * w * g(m);
            }
        }
    }
    acc * 0.25
}

fn quad_res(d: &Distribution, eta: f32) -> usize {
    let base = if eta > 1.0 { 32 } else { 128 };
    // The Beckmann integrand (D cos map) has a kink where microfacets turn away from wi.
    if d.kind == Microfacet::Beckmann {
        base * 2
    } else {
        base
    }
}

/// Directional albedo of the rough dielectric interface's specular reflection for direction
/// `wi` (upper hemisphere) and relative IOR `eta`: `∫ F D G / (4 cos θi) dω`.
pub fn eval_reflectance(d: &Distribution, wi: Vec3, eta: f32) -> f32 {
    integrate_visible(d, wi, quad_res(d, eta), |m| {
        let wo = fresnel::reflect(wi, m);
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return 0.0;
        }
        let f = fresnel::dielectric(wi.dot(m), eta).0;
        (d.g1(wo, m) * f) as f64
    }) as f32
}

/// Fraction of light from `wi` refracted through the rough interface (without the radiance
/// compression factor): `∫ (1 − F) G1(wt) dD_wi`.
pub fn eval_transmittance(d: &Distribution, wi: Vec3, eta: f32) -> f32 {
    integrate_visible(d, wi, quad_res(d, eta), |m| {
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
