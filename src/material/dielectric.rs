//! Dielectric interfaces (Mitsuba 3 `dielectric` / `roughdielectric`), both sides.
//!
//! `eta` is interior / exterior; a direction with `z < 0` is inside. Transmitted radiance is
//! scaled by `1/η_it²` (solid-angle compression, radiance transport), and samples report
//! `eta = η_it` so that Russian roulette can undo it.
//!
//! Rough: Walter et al. 2007 with Smith `G`. As lobes: a reflection lobe `F D G / (4|cos θo|)`
//! and a transmission lobe, each sampled from the `D cos` half-vector map.

use super::fresnel;
use super::microfacet::Distribution;
use super::{BsdfSample, LobeKind};
use crate::math::{Rgb, Vec2, Vec3};

/// Smooth interface: reflect with probability F, else refract.
pub fn smooth_sample(
    eta: f32,
    reflect: Rgb,
    transmit: Rgb,
    wo: Vec3,
    u_lobe: f32,
) -> Option<BsdfSample> {
    if wo.z == 0.0 {
        return None;
    }
    let (f, cos_t, eta_it, eta_ti) = fresnel::dielectric(wo.z, eta);
    let s = if u_lobe <= f {
        BsdfSample {
            wi: Vec3::new(-wo.x, -wo.y, wo.z),
            weight: reflect,
            pdf: f,
            kind: LobeKind::Specular,
            delta: true,
            eta: 1.0,
        }
    } else {
        BsdfSample {
            wi: Vec3::new(-eta_ti * wo.x, -eta_ti * wo.y, cos_t),
            weight: transmit * (eta_ti * eta_ti),
            pdf: 1.0 - f,
            kind: LobeKind::Specular,
            delta: true,
            eta: eta_it,
        }
    };
    Some(s)
}

/// Relative IOR seen from the side of `wo`.
#[inline]
fn eta_from(eta: f32, wo: Vec3) -> f32 {
    if wo.z > 0.0 { eta } else { 1.0 / eta }
}

/// Reflection half vector (upper hemisphere) and whether both directions agree with it.
#[inline]
fn half_reflect(wo: Vec3, wi: Vec3) -> Option<Vec3> {
    if wo.z * wi.z <= 0.0 {
        return None;
    }
    let h = (wo + wi).normalize();
    let h = if h.z < 0.0 { -h } else { h };
    (wo.dot(h) * wo.z > 0.0 && wi.dot(h) * wi.z > 0.0 && h.is_finite()).then_some(h)
}

/// Refraction half vector `∝ wo + η wi` (upper hemisphere), with side checks.
#[inline]
fn half_refract(eta: f32, wo: Vec3, wi: Vec3) -> Option<Vec3> {
    if wo.z * wi.z >= 0.0 {
        return None;
    }
    let e = eta_from(eta, wo);
    let h = (wo + wi * e).normalize();
    let h = if h.z < 0.0 { -h } else { h };
    (wo.dot(h) * wo.z > 0.0 && wi.dot(h) * wi.z > 0.0 && h.is_finite()).then_some(h)
}

/// Jacobian |dωh/dωi| of the refraction half-vector map.
#[inline]
fn refract_jacobian(e: f32, wo: Vec3, wi: Vec3, h: Vec3) -> f32 {
    let den = wo.dot(h) + e * wi.dot(h);
    (e * e * wi.dot(h)).abs() / (den * den)
}

/// Reflection part `F D G / (4 |cos θo|)` (either side).
pub fn rough_eval_r(d: &Distribution, eta: f32, wo: Vec3, wi: Vec3) -> f32 {
    if wo.z == 0.0 {
        return 0.0;
    }
    let Some(h) = half_reflect(wo, wi) else {
        return 0.0;
    };
    let f = fresnel::dielectric(wo.dot(h), eta).0;
    f * d.d(h) * d.g(wo, wi, h) / (4.0 * wo.z.abs())
}

/// Transmission part, including the radiance scaling `1/η_it²`.
pub fn rough_eval_t(d: &Distribution, eta: f32, wo: Vec3, wi: Vec3) -> f32 {
    if wo.z == 0.0 {
        return 0.0;
    }
    let Some(h) = half_refract(eta, wo, wi) else {
        return 0.0;
    };
    let e = eta_from(eta, wo);
    let f = fresnel::dielectric(wo.dot(h), eta).0;
    let (a, b) = (wo.dot(h), wi.dot(h));
    let den = a + e * b;
    // (1/η²)·η² cancel: Walter's BTDF with the radiance compression factor.
    ((1.0 - f) * d.d(h) * d.g(wo, wi, h) * a * b / (wo.z * den * den)).abs()
}

/// Density of [`rough_sample`] (visible-normal half vector, then R/T chosen by F).
pub fn rough_pdf(d: &Distribution, eta: f32, wo: Vec3, wi: Vec3) -> f32 {
    if wo.z == 0.0 {
        return 0.0;
    }
    let v = if wo.z < 0.0 { -wo } else { wo };
    if let Some(h) = half_reflect(wo, wi) {
        let f = fresnel::dielectric(wo.dot(h), eta).0;
        d.pdf_m(v, h) * f / (4.0 * wi.dot(h).abs())
    } else if let Some(h) = half_refract(eta, wo, wi) {
        let f = fresnel::dielectric(wo.dot(h), eta).0;
        d.pdf_m(v, h) * (1.0 - f) * refract_jacobian(eta_from(eta, wo), wo, wi, h)
    } else {
        0.0
    }
}

/// Whole-BSDF direction sample: `(wi, transmitted)`.
pub fn rough_sample(
    d: &Distribution,
    eta: f32,
    wo: Vec3,
    u_lobe: f32,
    u: Vec2,
) -> Option<(Vec3, bool)> {
    if wo.z == 0.0 {
        return None;
    }
    let v = if wo.z < 0.0 { -wo } else { wo };
    let h = d.sample_m(v, u);
    // A microfacet facing away from wo (possible with the `D cos` map) scatters nothing; letting
    // it through would produce directions whose recomputed half vector is a different one.
    if wo.dot(h) * wo.z <= 0.0 {
        return None;
    }
    let (f, cos_t, _, eta_ti) = fresnel::dielectric(wo.dot(h), eta);
    let (wi, t) = if u_lobe <= f {
        (fresnel::reflect(wo, h), false)
    } else {
        (fresnel::refract(wo, h, cos_t, eta_ti), true)
    };
    let side_ok = (wi.z * wo.z < 0.0) == t && wi.dot(h) * wi.z > 0.0;
    side_ok.then_some((wi, t))
}

// ---- lobes: `D cos` half-vector map, analytic inverse ----

/// Reflection lobe sample (shared by all microfacet reflection lobes): `(wi, pdf)`.
pub fn reflect_lobe_sample(d: &Distribution, wo: Vec3, u: Vec2) -> Option<(Vec3, f32)> {
    let h = d.sample_ndf(u);
    if wo.dot(h) * wo.z <= 0.0 {
        return None;
    }
    let wi = fresnel::reflect(wo, h);
    if wi.z * wo.z <= 0.0 {
        return None;
    }
    let p = d.ndf_pdf(h) / (4.0 * wo.dot(h).abs());
    (p > 0.0 && p.is_finite()).then_some((wi, p))
}

pub fn reflect_lobe_pdf(d: &Distribution, wo: Vec3, wi: Vec3) -> f32 {
    half_reflect(wo, wi)
        .map(|h| d.ndf_pdf(h) / (4.0 * wi.dot(h).abs()))
        .unwrap_or(0.0)
}

pub fn reflect_lobe_inverse(d: &Distribution, wo: Vec3, wi: Vec3) -> Option<Vec2> {
    half_reflect(wo, wi).map(|h| d.ndf_inverse(h))
}

/// Transmission lobe sample: `(wi, pdf)`; none under total internal reflection.
pub fn transmit_lobe_sample(d: &Distribution, eta: f32, wo: Vec3, u: Vec2) -> Option<(Vec3, f32)> {
    let h = d.sample_ndf(u);
    if wo.dot(h) * wo.z <= 0.0 {
        return None;
    }
    let (_, cos_t, eta_it, eta_ti) = fresnel::dielectric(wo.dot(h), eta);
    if cos_t == 0.0 {
        return None;
    }
    let wi = fresnel::refract(wo, h, cos_t, eta_ti);
    if wi.z * wo.z >= 0.0 || wi.dot(h) * wi.z <= 0.0 {
        return None;
    }
    let p = d.ndf_pdf(h) * refract_jacobian(eta_it, wo, wi, h);
    (p > 0.0 && p.is_finite()).then_some((wi, p))
}

pub fn transmit_lobe_pdf(d: &Distribution, eta: f32, wo: Vec3, wi: Vec3) -> f32 {
    half_refract(eta, wo, wi)
        .map(|h| d.ndf_pdf(h) * refract_jacobian(eta_from(eta, wo), wo, wi, h))
        .unwrap_or(0.0)
}

pub fn transmit_lobe_inverse(d: &Distribution, eta: f32, wo: Vec3, wi: Vec3) -> Option<Vec2> {
    half_refract(eta, wo, wi).map(|h| d.ndf_inverse(h))
}
