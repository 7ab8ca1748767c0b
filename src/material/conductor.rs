//! Conductors (Mitsuba 3 `conductor` / `roughconductor`): complex-IOR Fresnel, times a
//! `specular` scale. Smooth: a delta mirror reflection; rough: a microfacet reflection lobe.

use super::fresnel;
use super::microfacet::Distribution;
use crate::math::{Rgb, Vec3};

/// Smooth conductor: throughput of the mirror reflection of `wo`.
pub fn smooth_weight(eta: Rgb, k: Rgb, specular: Rgb, wo: Vec3) -> Rgb {
    specular * fresnel::conductor(wo.z, eta, k)
}

/// Rough conductor `f · cos θi = F(wo·h) D G / (4 cos θo) · specular` (front side only).
pub fn rough_eval(d: &Distribution, eta: Rgb, k: Rgb, specular: Rgb, wo: Vec3, wi: Vec3) -> Rgb {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return Rgb::ZERO;
    }
    let h = (wo + wi).normalize();
    let dg = d.d(h) * d.g(wo, wi, h) / (4.0 * wo.z);
    if dg <= 0.0 {
        return Rgb::ZERO;
    }
    specular * fresnel::conductor(wo.dot(h), eta, k) * dg
}
