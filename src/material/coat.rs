//! A clear coat over any BSDF (glTF's KHR_materials_clearcoat, Blender's Principled coat): a
//! rough GGX dielectric reflection of weight `w` on top, and the base beneath it dimmed by what
//! the coat reflects, `a(θ) = 1 − w·E(θ)` with `E` the coat's directional albedo (the table the
//! albedo-scaled plastic reads). The factor on the base is reciprocal, as photon tracing needs:
//! - a cosine lobe: `a(θo) a(θi) / K`, `K` the lobe's own mean of `a(θi)`: `ā` (the
//!   cosine-weighted mean) for Lambert, `⟨a·a_b⟩ / ⟨a_b⟩` for the albedo-scaled base, whose
//!   lobe goes as `a_b(θi) = 1 − s E_b(θi)` ([`albedo_scaled_norm`]). The lobe's albedo seen from
//!   θo is then `a(θo)` times the base's, exactly; for lobes whose shape also depends on θo
//!   (Oren–Nayar, Burley's) `ā` is used, nearly so;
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
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BaseLobe {
    /// A cosine lobe, with its normaliser `K` (see the module's rules).
    Cosine { norm: f32 },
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
                BaseLobe::Cosine { norm } => ao * ai / norm.max(1e-6),
                BaseLobe::Narrow => ao.min(ai),
            }
        }
        (true, false) => transmittance(t, weight, wo.z),
        (false, true) => transmittance(t, weight, wi.z),
        (false, false) => 1.0,
    }
}

/// `K` for a Lambert base: the coat's `ā = 1 − w Ē`.
pub fn lambert_norm(t: &CoatingTables, weight: f32) -> f32 {
    1.0 - weight * t.coat_albedo_average
}

/// `K` for the albedo-scaled base of coat weight `s` and table `base`: `⟨a·a_b⟩ / ⟨a_b⟩` with
/// `⟨x⟩ = 2∫ x μ dμ`, i.e. `(1 − sĒ_b − wĒ + s w ⟨E_b E⟩) / (1 − sĒ_b)`.
pub fn albedo_scaled_norm(
    t: &'static CoatingTables,
    weight: f32,
    base: &'static CoatingTables,
    s: f32,
) -> f32 {
    let (e, eb) = (t.coat_albedo_average, base.coat_albedo_average);
    let m = cross_moment(t, base);
    (1.0 - s * eb - weight * e + s * weight * m) / (1.0 - s * eb).max(1e-6)
}

/// `⟨E_a E_b⟩ = 2∫ E_a(μ) E_b(μ) μ dμ` of two coats' albedo tables, by the midpoint rule on
/// 1024 steps of the interpolated tables; kept per pair (the tables live as long as the process).
pub fn cross_moment(a: &'static CoatingTables, b: &'static CoatingTables) -> f32 {
    type Pair = (usize, usize);
    thread_local! {
        static KEPT: std::cell::RefCell<Vec<(Pair, f32)>> = const { std::cell::RefCell::new(Vec::new()) };
    }
    let key = (a as *const _ as usize, b as *const _ as usize);
    if let Some(m) = KEPT.with(|k| k.borrow().iter().find(|(p, _)| *p == key).map(|e| e.1)) {
        return m;
    }
    const STEPS: usize = 1024;
    let m = (0..STEPS)
        .map(|i| {
            let mu = (i as f32 + 0.5) / STEPS as f32;
            (a.coat_albedo_at(mu) * b.coat_albedo_at(mu) * mu) as f64
        })
        .sum::<f64>()
        * 2.0
        / STEPS as f64;
    KEPT.with(|k| k.borrow_mut().push((key, m as f32)));
    m as f32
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
