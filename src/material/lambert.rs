//! Lambertian reflection, sampled by the cosine (Nusselt) warp of the concentric polar parameters.

use crate::math::{INV_PI, Rgb, Vec2, Vec3};
use crate::sampling::{cosine_hemisphere_to_polar, polar_to_cosine_hemisphere};

pub fn eval(rho: Rgb, wo: Vec3, wi: Vec3) -> Rgb {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        Rgb::ZERO
    } else {
        rho * (INV_PI * wi.z)
    }
}

pub fn pdf(wo: Vec3, wi: Vec3) -> f32 {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        0.0
    } else {
        wi.z * INV_PI
    }
}

/// `u = (ρ², φ/2π)`: returns (wi, f·cos/pdf = ρ, pdf).
pub fn sample(rho: Rgb, wo: Vec3, u: Vec2) -> Option<(Vec3, Rgb, f32)> {
    if wo.z <= 0.0 {
        return None;
    }
    let wi = polar_to_cosine_hemisphere(u);
    let p = wi.z * INV_PI;
    (p > 0.0).then_some((wi, rho, p))
}

pub fn inverse(wo: Vec3, wi: Vec3) -> Option<Vec2> {
    (wo.z > 0.0 && wi.z > 0.0).then(|| cosine_hemisphere_to_polar(wi))
}

/// [`inverse`] on the unit square directly: Nusselt's projection of `wi` is the disc point.
pub fn inverse_square(wo: Vec3, wi: Vec3) -> Option<Vec2> {
    (wo.z > 0.0 && wi.z > 0.0)
        .then(|| crate::sampling::concentric_disc_to_square(Vec2::new(wi.x, wi.y)))
}
