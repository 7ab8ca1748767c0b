//! Thin dielectric sheet (Mitsuba 3 `thindielectric`): light either reflects specularly or passes
//! straight through; the reflectance accounts for the infinite series of internal bounces,
//! `R' = R + T² R / (1 − R²)`. Works from both sides.

use super::fresnel;
use super::{BsdfSample, LobeKind};
use crate::math::{Rgb, Vec3};

/// Total reflectance of the sheet for a direction with cosine `cos` (either side).
pub fn reflectance(eta: f32, cos: f32) -> f32 {
    let r = fresnel::dielectric(cos.abs(), eta).0;
    if r < 1.0 {
        let t = 1.0 - r;
        r + t * t * r / (1.0 - r * r)
    } else {
        r
    }
}

pub fn sample(eta: f32, reflect: Rgb, transmit: Rgb, wo: Vec3, u_lobe: f32) -> Option<BsdfSample> {
    if wo.z == 0.0 {
        return None;
    }
    let r = reflectance(eta, wo.z);
    let (wi, weight, pdf) = if u_lobe < r {
        (Vec3::new(-wo.x, -wo.y, wo.z), reflect, r)
    } else {
        (-wo, transmit, 1.0 - r)
    };
    Some(BsdfSample {
        wi,
        weight,
        pdf,
        kind: LobeKind::Specular,
        delta: true,
        eta: 1.0,
    })
}
