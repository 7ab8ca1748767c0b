//! Fresnel equations (unpolarised) for dielectric and conductor interfaces, and the local-frame
//! reflection / refraction helpers the BSDFs share. Conventions follow Mitsuba 3's `fresnel.h`.

use crate::math::{Rgb, Vec3};

/// Dielectric Fresnel reflectance for a direction with cosine `cos_i` to the normal (negative:
/// inside) at an interface of relative IOR `eta` (interior / exterior).
///
/// Returns `(F, cos_t, eta_it, eta_ti)`: `cos_t` is the signed cosine of the refracted direction
/// (opposite side to `cos_i`, 0 under total internal reflection), `eta_it` the IOR ratio along the
/// direction of travel and `eta_ti = 1 / eta_it`.
#[inline]
pub fn dielectric(cos_i: f32, eta: f32) -> (f32, f32, f32, f32) {
    let outside = cos_i >= 0.0;
    let (eta_it, eta_ti) = if outside {
        (eta, 1.0 / eta)
    } else {
        (1.0 / eta, eta)
    };
    let cos_t2 = 1.0 - (1.0 - cos_i * cos_i) * eta_ti * eta_ti;
    let ci = cos_i.abs();
    let ct = cos_t2.max(0.0).sqrt();
    let f = if eta == 1.0 {
        0.0
    } else if ci == 0.0 {
        1.0
    } else {
        let a_s = (ci - eta_it * ct) / (ci + eta_it * ct);
        let a_p = (ct - eta_it * ci) / (ct + eta_it * ci);
        0.5 * (a_s * a_s + a_p * a_p)
    };
    // Total internal reflection gives ct = 0 and F = 1 through the amplitudes above.
    let cos_t = if cos_i >= 0.0 { -ct } else { ct };
    (f.min(1.0), cos_t, eta_it, eta_ti)
}

/// Conductor Fresnel reflectance of one channel, complex IOR `eta + i k`, for `cos_i >= 0`.
#[inline]
pub fn conductor1(cos_i: f32, eta: f32, k: f32) -> f32 {
    let c2 = cos_i * cos_i;
    let s2 = 1.0 - c2;
    let s4 = s2 * s2;
    let t1 = eta * eta - k * k - s2;
    let a2pb2 = (t1 * t1 + 4.0 * k * k * eta * eta).max(0.0).sqrt();
    let a = (0.5 * (a2pb2 + t1)).max(0.0).sqrt();
    let term1 = a2pb2 + c2;
    let term2 = 2.0 * cos_i * a;
    let rs = (term1 - term2) / (term1 + term2);
    let term3 = a2pb2 * c2 + s4;
    let term4 = term2 * s2;
    let rp = rs * (term3 - term4) / (term3 + term4);
    0.5 * (rs + rp)
}

/// Schlick's weight `(1 − c)⁵` at `c = cos θ`: his Fresnel is `F0 + (1 − F0)·w`, and Burley's
/// diffuse takes it too.
#[inline]
pub fn schlick_weight(c: f32) -> f32 {
    let m = (1.0 - c).clamp(0.0, 1.0);
    let m2 = m * m;
    m2 * m2 * m
}

pub fn conductor(cos_i: f32, eta: Rgb, k: Rgb) -> Rgb {
    Rgb::new(
        conductor1(cos_i, eta.x, k.x),
        conductor1(cos_i, eta.y, k.y),
        conductor1(cos_i, eta.z, k.z),
    )
}

/// Hemispherical average of the dielectric Fresnel reflectance ("Fdr") for diffuse light hitting
/// an interface of relative IOR `eta`, using the same fits as Mitsuba (Egan–Hilgeman for eta < 1,
/// d'Eon–Irving otherwise).
pub fn diffuse_reflectance(eta: f32) -> f32 {
    if eta < 1.0 {
        -1.4399 * eta * eta + 0.7099 * eta + 0.6681 + 0.0636 / eta
    } else {
        let i = 1.0 / eta;
        let i2 = i * i;
        let i3 = i2 * i;
        let i4 = i3 * i;
        let i5 = i4 * i;
        0.919317 - 3.4793 * i + 6.75335 * i2 - 7.80989 * i3 + 4.98554 * i4 - 1.36881 * i5
    }
}

/// Mirror `w` about the unit normal `m`.
#[inline]
pub fn reflect(w: Vec3, m: Vec3) -> Vec3 {
    2.0 * w.dot(m) * m - w
}

/// Refract `w` through the microfacet `m`, given `cos_t` and `eta_ti` from [`dielectric`] evaluated
/// at `w·m`.
#[inline]
pub fn refract(w: Vec3, m: Vec3, cos_t: f32, eta_ti: f32) -> Vec3 {
    m * (w.dot(m) * eta_ti + cos_t) - w * eta_ti
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_incidence_matches_closed_form() {
        let eta = 1.5f32;
        let f0 = ((eta - 1.0) / (eta + 1.0)).powi(2);
        assert!((dielectric(1.0, eta).0 - f0).abs() < 1e-6);
        // Reciprocity of the interface at normal incidence: same from inside.
        assert!((dielectric(-1.0, eta).0 - f0).abs() < 1e-6);
        // A conductor with k = 0 is a dielectric.
        assert!((conductor1(1.0, eta, 0.0) - f0).abs() < 1e-6);
        let c = 0.4f32;
        assert!((conductor1(c, eta, 0.0) - dielectric(c, eta).0).abs() < 1e-5);
    }

    #[test]
    fn total_internal_reflection_and_snell() {
        let eta = 1.5f32;
        // Inside, beyond the critical angle (sin > 1/1.5).
        let (f, ct, _, _) = dielectric(-0.5, eta);
        assert_eq!(f, 1.0);
        assert_eq!(ct, 0.0);
        let ci = 0.8f32;
        let (_, ct, _, eta_ti) = dielectric(ci, eta);
        let si = (1.0 - ci * ci).sqrt();
        let st = (1.0 - ct * ct).sqrt();
        assert!((si - eta * st).abs() < 1e-5 && ct < 0.0);
        let w = Vec3::new(si, 0.0, ci);
        let t = refract(w, Vec3::Z, ct, eta_ti);
        assert!((t.length() - 1.0).abs() < 1e-5 && (t.z - ct).abs() < 1e-6 && t.x < 0.0);
    }

    #[test]
    fn material_none_reflects_everything() {
        for c in [0.05f32, 0.3, 0.7, 1.0] {
            assert!((conductor1(c, 0.0, 1.0) - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn fdr_matches_numerical_average() {
        // Fdr = 2 ∫ F(μ) μ dμ; the fits are accurate to < 1 % for the IORs in use.
        for eta in [1.33f32, 1.5, 1.0 / 1.5, 2.0] {
            let n = 20_000;
            let mut s = 0.0f64;
            for i in 0..n {
                let mu = (i as f64 + 0.5) / n as f64;
                s += dielectric(mu as f32, eta).0 as f64 * mu;
            }
            let num = 2.0 * s / n as f64;
            let fit = diffuse_reflectance(eta) as f64;
            assert!(
                (num - fit).abs() < 0.01 * num.max(0.05),
                "eta {eta}: {num} vs {fit}"
            );
        }
    }
}
