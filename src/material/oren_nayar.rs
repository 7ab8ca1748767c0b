//! Oren–Nayar rough diffuse reflection: the full model (single scattering with the C1..C3 terms
//! plus the two-bounce interreflection term C4), as Mitsuba's `roughdiffuse` evaluates it by
//! default, clamped at zero. Sampled by the cosine lobe, like Lambert.

use crate::math::{INV_PI, Rgb, Vec3};

/// Mitsuba's `roughdiffuse` takes a Beckmann-style RMS slope `alpha`; the Oren–Nayar `σ` is
/// `alpha / √2` (the conversion Mitsuba applies internally). Scene loaders use this.
pub fn sigma_from_mitsuba_alpha(alpha: f32) -> f32 {
    alpha * std::f32::consts::FRAC_1_SQRT_2
}

/// `f · cos θi` for reflectance `rho` and facet slope deviation `sigma` (radians).
pub fn eval(rho: Rgb, sigma: f32, wo: Vec3, wi: Vec3) -> Rgb {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return Rgb::ZERO;
    }
    let s2 = sigma * sigma;
    let sin_o = (1.0 - wo.z * wo.z).max(0.0).sqrt();
    let sin_i = (1.0 - wi.z * wi.z).max(0.0).sqrt();
    let cos_dphi = if sin_o > 1e-4 && sin_i > 1e-4 {
        ((wo.x * wi.x + wo.y * wi.y) / (sin_o * sin_i)).clamp(-1.0, 1.0)
    } else {
        0.0
    };
    let th_o = wo.z.min(1.0).acos();
    let th_i = wi.z.min(1.0).acos();
    let alpha = th_o.max(th_i);
    let beta = th_o.min(th_i);
    // α is the larger polar angle: its sine; β the smaller: its sine and tangent.
    let (sin_a, sin_b, tan_b) = if wo.z > wi.z {
        (sin_i, sin_o, sin_o / wo.z)
    } else {
        (sin_o, sin_i, sin_i / wi.z)
    };
    let tmp = s2 / (s2 + 0.09);
    let tmp2 = 4.0 * INV_PI * INV_PI * alpha * beta;
    let tmp3 = 2.0 * beta * INV_PI;
    let c1 = 1.0 - 0.5 * s2 / (s2 + 0.33);
    let mut c2 = 0.45 * tmp;
    let c3 = 0.125 * tmp * tmp2 * tmp2;
    let c4 = 0.17 * s2 / (s2 + 0.13);
    if cos_dphi > 0.0 {
        c2 *= sin_a;
    } else {
        c2 *= sin_a - tmp3 * tmp3 * tmp3;
    }
    let tan_half = (sin_a + sin_b)
        / ((1.0 - sin_a * sin_a).max(0.0).sqrt() + (1.0 - sin_b * sin_b).max(0.0).sqrt());
    let single = rho * (c1 + cos_dphi * c2 * tan_b + (1.0 - cos_dphi.abs()) * c3 * tan_half);
    let double = rho * rho * (c4 * (1.0 - cos_dphi * tmp3 * tmp3));
    // The model's C2 term overshoots where both directions graze on opposite sides (σ ≳ 0.7 at
    // low ρ; f·cos down to −2.5e−3 at σ 3, ρ 0.3): a reflectance cannot be negative, nor a
    // photon's flux.
    // Mitsuba does not clamp; only where it would subtract light do the two differ.
    ((single + double) * (INV_PI * wi.z)).max(Rgb::ZERO)
}
