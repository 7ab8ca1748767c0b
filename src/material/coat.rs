//! A clear coat over any BSDF (glTF's KHR_materials_clearcoat, Blender's Principled coat): a
//! rough GGX dielectric reflection of weight `w` on top, and the base beneath it dimmed by what
//! the coat reflects, `a(θ) = 1 − w·E(θ)` with `E` the coat's directional albedo (the table the
//! albedo-scaled plastic reads). The factor on the base is reciprocal, as photon tracing needs:
//! - a cosine lobe: `a(θo) a(θi) / ā` (`ā` its cosine-weighted mean), so that the lobe's albedo
//!   seen from θo is `a(θo)` times the base's, exactly (as the albedo-scaled plastic's base);
//! - a glossy lobe or a delta reflection: `min(a(θo), a(θi))`, exactly `a(θo)` for a mirror
//!   (θi = θo) and nearly so for a narrow lobe; a broad lobe loses a little where it leaves
//!   more grazing than it came, and gains nowhere (`√(a(θo) a(θi))` gained 5 % at 75°);
//! - a transmission (one direction below the surface): `a` of the direction above; nothing
//!   when both are below (the coat is on the front).
//!
//! Blender and glTF's sample viewer dim the base by `a(θo)` alone, which is not reciprocal;
//! their coat IOR's darkening of the base by refraction is not modelled here.

use super::plastic::CoatingTables;
use crate::math::Vec3;

/// How a base lobe meets the coat.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BaseLobe {
    Cosine,
    /// Glossy lobes and delta parts.
    Narrow,
}

/// What the coat of weight `weight` lets through to (and from) the base at `cos θ`.
#[inline]
pub fn transmittance(t: &CoatingTables, weight: f32, cos: f32) -> f32 {
    (1.0 - weight * t.coat_albedo_at(cos)).max(0.0)
}

/// The factor on a base lobe's `f · cos` (see the module's rules).
pub fn base_factor(t: &CoatingTables, weight: f32, kind: BaseLobe, wo: Vec3, wi: Vec3) -> f32 {
    match (wo.z > 0.0, wi.z > 0.0) {
        (true, true) => {
            let (ao, ai) = (
                transmittance(t, weight, wo.z),
                transmittance(t, weight, wi.z),
            );
            match kind {
                BaseLobe::Cosine => {
                    let mean = (1.0 - weight * t.coat_albedo_average).max(1e-6);
                    ao * ai / mean
                }
                BaseLobe::Narrow => ao.min(ai),
            }
        }
        (true, false) => transmittance(t, weight, wo.z),
        (false, true) => transmittance(t, weight, wi.z),
        (false, false) => 1.0,
    }
}

/// Probability of sampling the coat rather than the base from `wo`: the coat's reflectance
/// against what the base returns of the rest (`base_albedo`, a sampling hint).
pub fn pick_probability(t: &CoatingTables, weight: f32, base_albedo: f32, wo: Vec3) -> f32 {
    if wo.z <= 0.0 {
        return 0.0;
    }
    let r = (weight * t.coat_albedo_at(wo.z)).clamp(0.0, 1.0);
    let b = (1.0 - r) * base_albedo.clamp(0.05, 1.0);
    if r + b > 0.0 { r / (r + b) } else { 0.0 }
}
