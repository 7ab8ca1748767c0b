//! Perfect mirror of constant colour (YafaRay `mirror`): a single delta reflection.

use super::{BsdfSample, LobeKind};
use crate::math::{Rgb, Vec3, reflect_local};

/// A delta reflection sample of throughput `weight` chosen with discrete probability `pdf`.
pub fn delta_reflection(wo: Vec3, weight: Rgb, pdf: f32) -> BsdfSample {
    BsdfSample {
        wi: reflect_local(wo),
        weight,
        pdf,
        kind: LobeKind::Specular,
        delta: true,
        eta: 1.0,
    }
}

pub fn sample(color: Rgb, wo: Vec3) -> Option<BsdfSample> {
    (wo.z > 0.0).then(|| delta_reflection(wo, color, 1.0))
}
