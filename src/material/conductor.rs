//! Conductors (Mitsuba 3 `conductor` / `roughconductor`): complex-IOR Fresnel, or Schlick's
//! from a normal-incidence reflectance F0 (the metallic–roughness metal of glTF and Mitsuba's
//! `principled`), times a `specular` scale. Smooth: a delta mirror reflection; rough: a
//! microfacet reflection lobe.

use super::fresnel;
use super::microfacet::Distribution;
use super::plastic::CoatingTables;
use crate::math::{Rgb, Vec3};

/// The conductor's Fresnel reflectance at `cos θ = c`: Schlick's `F0 + (1 − F0)(1 − c)⁵` where
/// `schlick_f0` is given, else the complex-IOR one of `eta + i k`.
#[inline]
pub fn fresnel(c: f32, eta: Rgb, k: Rgb, schlick_f0: Option<Rgb>) -> Rgb {
    match schlick_f0 {
        Some(f0) => f0 + (Rgb::ONE - f0) * fresnel::schlick_weight(c),
        None => fresnel::conductor(c, eta, k),
    }
}

/// Smooth conductor: throughput of the mirror reflection of `wo`.
pub fn smooth_weight(eta: Rgb, k: Rgb, schlick_f0: Option<Rgb>, specular: Rgb, wo: Vec3) -> Rgb {
    specular * fresnel(wo.z, eta, k, schlick_f0)
}

/// The multiple-scattering factor on the single-scattering lobe (Turquin's, as Cycles restores
/// it): `1 + F_ms (1 − E(μ)) / E(μ)` with `E` the white lobe's albedo and `F_ms = F̄ Ē /
/// (1 − F̄ (1 − Ē))`, `F̄ = F0 + (1 − F0)/21` Schlick's mean Fresnel, taken at θo as Cycles
/// takes it: a white metal then reflects all the light from every direction. It is not
/// reciprocal (photons see the factor of the side they came from); the reciprocal means of the
/// factors at θo and θi were tried and drift too far for broad lobes (white metal, geometric
/// mean: 1.06 at α 0.5, 85°; the lesser: 0.88 at α 0.8, normal incidence).
pub fn multiscatter_factor(t: &CoatingTables, f0: Rgb, wo_z: f32) -> Rgb {
    let mean = t.white_albedo_average;
    let f_avg = f0 + (Rgb::ONE - f0) / 21.0;
    let f_ms = f_avg * mean / (Rgb::ONE - f_avg * (1.0 - mean));
    let lost = |z: f32| {
        let e = t.white_albedo_at(z).max(1e-3);
        (1.0 - e) / e
    };
    Rgb::ONE + f_ms * lost(wo_z)
}

/// Rough conductor `f · cos θi = F(wo·h) D G / (4 cos θo) · specular` (front side only).
pub fn rough_eval(
    d: &Distribution,
    eta: Rgb,
    k: Rgb,
    schlick_f0: Option<Rgb>,
    specular: Rgb,
    wo: Vec3,
    wi: Vec3,
) -> Rgb {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return Rgb::ZERO;
    }
    let h = (wo + wi).normalize();
    let dg = d.d(h) * d.g(wo, wi, h) / (4.0 * wo.z);
    if dg <= 0.0 {
        return Rgb::ZERO;
    }
    specular * fresnel(wo.dot(h), eta, k, schlick_f0) * dg
}
