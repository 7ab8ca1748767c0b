//! Plastic: a diffuse base under a dielectric coating (Mitsuba 3 `plastic` / `roughplastic`).
//!
//! Smooth: a delta specular reflection `F(θo)·specular` plus the diffuse lobe
//! `ρ / (1 − Fdr_int [·ρ if nonlinear]) · (1 − F(θo)) (1 − F(θi)) / η² · cos θi / π`.
//! Rough: a microfacet coating lobe `F D G / (4 cos θo) · specular` plus the same diffuse lobe
//! with the Fresnel factors replaced by the rough interface's transmittance `t(θ)` and `Fdr` by
//! its internal reflectance — both precomputed per (distribution, α, η) exactly as Mitsuba
//! does (64-entry table over cos θ, Gauss–Legendre over the visible normals).
//!
//! [`Coating::AlbedoScaled`](super::Coating) is the metallic–roughness model's dielectric
//! (glTF, MTL) instead: the same rough coat, and the base scaled at both
//! directions by one minus what the coat reflects (Kelemen and Szirmay-Kalos's albedo scaling,
//! as Blender's Principled BSDF layers its dielectric). No internal reflection dims the base: a
//! white one reflects all the light, where a white Mitsuba plastic at η = 1.5, α = 0.25 reflects
//! 74 % of it. glTF's own sample BRDF (`fresnel_mix` at the half vector) reflects more than
//! comes in at grazing angles (1.03 at 85°, α = 0.05), so it is not used.
//! [`Coating::Disney`](super::Coating) is Mitsuba's `principled` exactly: Burley's diffuse
//! beside the same coat, added, not layered.

use super::Microfacet;
use super::fresnel;
use super::microfacet::{self, Distribution};
use crate::math::{INV_PI, Rgb, Vec3};
use std::cell::RefCell;
use std::sync::{Mutex, OnceLock};

pub const TABLE_RES: usize = 64;

#[derive(Debug)]
pub struct CoatingTables {
    /// `t(μ)`: transmittance through the rough coating from outside at `cos θ = μ`.
    pub ext_transmittance: [f32; TABLE_RES],
    /// Hemispherical-average internal reflectance of the coating (the rough `Fdr_int`).
    pub int_reflectance: f32,
    /// `E(μ)`: the coat's directional albedo from outside at `cos θ = μ` (what it reflects).
    pub coat_albedo: [f32; TABLE_RES],
    /// `2 ∫ E(μ) μ dμ` of the interpolated table: the coat's albedo under diffuse light.
    pub coat_albedo_average: f32,
    /// The same lobe's albedo with a Fresnel of 1 (a white metal's), and its mean: what
    /// single scattering keeps, for the conductor's multiple-scattering term (eta plays no part).
    pub white_albedo: [f32; TABLE_RES],
    pub white_albedo_average: f32,
}

impl CoatingTables {
    fn compute(kind: Microfacet, alpha: f32, eta: f32) -> Self {
        let d = Distribution::new(kind, alpha);
        let mut ext = [0.0f32; TABLE_RES];
        let mut coat = [0.0f32; TABLE_RES];
        let mut white = [0.0f32; TABLE_RES];
        let mut int_sum = 0.0f64;
        for i in 0..TABLE_RES {
            let mu = (i as f32 / (TABLE_RES - 1) as f32).max(1e-6);
            let wi = Vec3::new((1.0 - mu * mu).sqrt(), 0.0, mu);
            ext[i] = microfacet::eval_transmittance(&d, wi, eta);
            coat[i] = microfacet::eval_reflectance(&d, wi, eta);
            white[i] = microfacet::eval_white_albedo(&d, wi);
            int_sum += (microfacet::eval_reflectance(&d, wi, 1.0 / eta) * mu) as f64;
        }
        // Exact for the piecewise-linear table: ∫ over [x0, x1] of the line through (x0, t0)
        // and (x1, t1) times μ is Δ·(t0·(2x0 + x1) + t1·(x0 + 2x1)) / 6.
        let dx = 1.0 / (TABLE_RES - 1) as f64;
        let average = |t: &[f32; TABLE_RES]| {
            2.0 * (0..TABLE_RES - 1)
                .map(|i| {
                    let (x0, x1) = (i as f64 * dx, (i + 1) as f64 * dx);
                    let (e0, e1) = (t[i] as f64, t[i + 1] as f64);
                    dx * (e0 * (2.0 * x0 + x1) + e1 * (x0 + 2.0 * x1)) / 6.0
                })
                .sum::<f64>() as f32
        };
        CoatingTables {
            ext_transmittance: ext,
            int_reflectance: (2.0 * int_sum / TABLE_RES as f64) as f32,
            coat_albedo_average: average(&coat),
            coat_albedo: coat,
            white_albedo_average: average(&white),
            white_albedo: white,
        }
    }

    /// Linear interpolation in the table at `cos θ = x` (Mitsuba's `lerp_gather`).
    pub fn transmittance(&self, x: f32) -> f32 {
        lerp_table(&self.ext_transmittance, x)
    }

    /// The coat's directional albedo `E` at `cos θ = x`, interpolated the same way.
    pub fn coat_albedo_at(&self, x: f32) -> f32 {
        lerp_table(&self.coat_albedo, x)
    }

    /// The white lobe's albedo at `cos θ = x`, interpolated the same way.
    pub fn white_albedo_at(&self, x: f32) -> f32 {
        lerp_table(&self.white_albedo, x)
    }
}

fn lerp_table(table: &[f32; TABLE_RES], x: f32) -> f32 {
    let x = x.clamp(0.0, 1.0) * (TABLE_RES - 1) as f32;
    let i = (x as usize).min(TABLE_RES - 2);
    let w1 = x - i as f32;
    (1.0 - w1) * table[i] + w1 * table[i + 1]
}

type Key = (u8, u32, u32);

/// Tables for one coating, computed once per process and kept for its lifetime (a scene has a
/// handful of plastics; leaking them avoids reference counting on the hot path). Each thread
/// keeps a small lock-free list of the ones it has used.
pub fn tables(kind: Microfacet, alpha: f32, eta: f32) -> &'static CoatingTables {
    let key: Key = (kind as u8, alpha.to_bits(), eta.to_bits());
    thread_local! {
        static LOCAL: RefCell<Vec<(Key, &'static CoatingTables)>> = const { RefCell::new(Vec::new()) };
    }
    if let Some(t) = LOCAL.with(|l| l.borrow().iter().find(|(k, _)| *k == key).map(|e| e.1)) {
        return t;
    }
    static GLOBAL: OnceLock<Mutex<Vec<(Key, &'static CoatingTables)>>> = OnceLock::new();
    let g = GLOBAL.get_or_init(|| Mutex::new(Vec::new()));
    let t = {
        let mut g = g.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, t)) = g.iter().find(|(k, _)| *k == key) {
            *t
        } else {
            let t: &'static CoatingTables =
                Box::leak(Box::new(CoatingTables::compute(kind, alpha, eta)));
            g.push((key, t));
            t
        }
    };
    LOCAL.with(|l| l.borrow_mut().push((key, t)));
    t
}

/// The diffuse base's albedo after internal scattering: `ρ / (1 − R_int)` (or `1 − ρ R_int`).
#[inline]
fn base(rho: Rgb, r_int: f32, nonlinear: bool) -> Rgb {
    if nonlinear {
        rho / (Rgb::ONE - rho * r_int)
    } else {
        rho / (1.0 - r_int)
    }
}

/// Smooth plastic's diffuse lobe: `f · cos θi`.
pub fn smooth_diffuse_eval(rho: Rgb, eta: f32, nonlinear: bool, wo: Vec3, wi: Vec3) -> Rgb {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return Rgb::ZERO;
    }
    let fi = fresnel::dielectric(wo.z, eta).0;
    let fo = fresnel::dielectric(wi.z, eta).0;
    let fdr = fresnel::diffuse_reflectance(1.0 / eta);
    base(rho, fdr, nonlinear) * ((1.0 - fi) * (1.0 - fo) * INV_PI * wi.z / (eta * eta))
}

/// Rough plastic's diffuse lobe: `f · cos θi`.
pub fn rough_diffuse_eval(
    t: &CoatingTables,
    rho: Rgb,
    eta: f32,
    nonlinear: bool,
    wo: Vec3,
    wi: Vec3,
) -> Rgb {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return Rgb::ZERO;
    }
    let ti = t.transmittance(wo.z);
    let to = t.transmittance(wi.z);
    base(rho, t.int_reflectance, nonlinear) * (INV_PI * wi.z * ti * to / (eta * eta))
}

/// Rough coating's specular lobe `F D G / (4 cos θo)` (times `specular` by the caller).
pub fn coating_eval(d: &Distribution, eta: f32, wo: Vec3, wi: Vec3) -> f32 {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return 0.0;
    }
    let h = (wo + wi).normalize();
    let f = fresnel::dielectric(wo.dot(h), eta).0;
    f * d.d(h) * d.g(wo, wi, h) / (4.0 * wo.z)
}

/// Probability that Mitsuba's sampler picks the specular part, from the specular sampling weight
/// `ssw = mean(specular) / (mean(diffuse) + mean(specular))` and the coating's reflectance
/// `r` seen from `wo` (F for smooth, 1 − t for rough).
pub fn prob_specular(ssw: f32, r: f32) -> f32 {
    let ps = r * ssw;
    let pd = (1.0 - r) * (1.0 - ssw);
    if ps + pd > 0.0 { ps / (ps + pd) } else { 0.5 }
}

/// The albedo-scaled base lobe `ρ/π · a(θo) a(θi) / ā · cos θi`, where `a(θ) = 1 − s·E(θ)` is
/// one minus what the coat (weight `s`) reflects from direction θ and `ā` its cosine-weighted
/// hemispherical mean: the base's albedo seen from θo is then `ρ·a(θo)`, the coat takes the rest.
pub fn albedo_scaled_base_eval(
    t: &CoatingTables,
    rho: Rgb,
    specular: Rgb,
    wo: Vec3,
    wi: Vec3,
) -> Rgb {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return Rgb::ZERO;
    }
    let a = |e: f32| Rgb::ONE - specular * e;
    rho * a(t.coat_albedo_at(wo.z)) * a(t.coat_albedo_at(wi.z)) / a(t.coat_albedo_average)
        * (INV_PI * wi.z)
}

/// Burley's diffuse lobe as Mitsuba's `principled` has it: `ρ/π · ((1 − F_i/2)(1 − F_o/2) +
/// R_r (F_o + F_i + F_o F_i (R_r − 1))) · cos θi`, with `F = (1 − cos θ)⁵` and the
/// retro-reflection `R_r = 2 · roughness · (wo·h)²`. Not energy-conserving, as there: a white
/// base reflects up to 1.56 (roughness 1, 85°).
pub fn disney_base_eval(rho: Rgb, roughness: f32, wo: Vec3, wi: Vec3) -> Rgb {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return Rgb::ZERO;
    }
    let (fo, fi) = (fresnel::schlick_weight(wo.z), fresnel::schlick_weight(wi.z));
    let cos_d = wo.dot((wo + wi).normalize());
    let rr = 2.0 * roughness * cos_d * cos_d;
    let f = (1.0 - 0.5 * fi) * (1.0 - 0.5 * fo) + rr * (fo + fi + fo * fi * (rr - 1.0));
    rho * (f * INV_PI * wi.z)
}
