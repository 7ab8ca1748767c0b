//! Square ↔ disc ↔ hemisphere/sphere/triangle warps. Every warp the microrenderer inverts has an
//! `_inverse` twin and a round-trip test.

use crate::math::{INV_2PI, INV_PI, PI};
use glam::{Vec2, Vec3};

/// The concentric map's polar form of square point `u`: a signed radius (negative for the left and
/// bottom sectors) and the angle within its sector's half-plane, so the disc point is
/// `r·(cos φ, sin φ)`.
#[inline]
fn concentric_polar(u: Vec2) -> (f32, f32) {
    let a = 2.0 * u.x - 1.0;
    let b = 2.0 * u.y - 1.0;
    if a == 0.0 && b == 0.0 {
        (0.0, 0.0)
    } else if a * a > b * b {
        (a, (PI / 4.0) * (b / a))
    } else {
        (b, PI / 2.0 - (PI / 4.0) * (a / b))
    }
}

/// Shirley–Chiu concentric map: unit square → unit disc, area preserving, low distortion.
pub fn square_to_concentric_disc(u: Vec2) -> Vec2 {
    let (r, phi) = concentric_polar(u);
    Vec2::new(r * phi.cos(), r * phi.sin())
}

/// Inverse of [`square_to_concentric_disc`]. The disc's four sectors (|x| ≥ |y| right and left,
/// else top and bottom) give the square's coordinates from the arctangent of the sector's slope
/// in [−1, 1], so no `atan2` with its range reduction is needed: the CPU traversal inverts a
/// direction for every node it splats, and glibc's `atan2f` was a fifth of that cost.
pub fn concentric_disc_to_square(p: Vec2) -> Vec2 {
    let r = p.length();
    if r == 0.0 {
        return Vec2::splat(0.5);
    }
    let k = r * (4.0 / PI);
    let (a, b) = if p.x.abs() >= p.y.abs() {
        // Right (x > 0) and left sectors: the square's edge a = ±r, b along it.
        let t = atan_unit(p.y / p.x);
        if p.x > 0.0 { (r, k * t) } else { (-r, -k * t) }
    } else {
        let t = atan_unit(p.x / p.y);
        if p.y > 0.0 { (k * t, r) } else { (-k * t, -r) }
    };
    Vec2::new((a + 1.0) * 0.5, (b + 1.0) * 0.5)
}

/// Arctangent of `t` ∈ [−1, 1] to within a few ulps: folded onto |t| ≤ tan(π/8) by
/// atan t = π/4 + atan((t − 1)/(t + 1)), then Cephes' `atanf` polynomial.
#[inline]
pub fn atan_unit(t: f32) -> f32 {
    let (x, offset) = if t > 0.414_213_57 {
        ((t - 1.0) / (t + 1.0), PI / 4.0)
    } else if t < -0.414_213_57 {
        ((t + 1.0) / (1.0 - t), -PI / 4.0)
    } else {
        (t, 0.0)
    };
    let z = x * x;
    let y =
        (((8.053_744_5e-2 * z - 1.387_768_6e-1) * z + 1.997_771_1e-1) * z - 3.333_295e-1) * z * x
            + x;
    offset + y
}

/// Square → polar parameters of the concentric disc: `(u1 = ρ², u2 = φ/2π)`. This is how a
/// micro-buffer pixel becomes the (radial, angular) sample pair that a lobe's `sample` takes.
pub fn square_to_polar_params(u: Vec2) -> Vec2 {
    // The map's own radius and angle, without the disc point's cos/sin and the atan2 that would
    // take them back: every micro-buffer pixel comes through here.
    let (r, phi) = concentric_polar(u);
    let mut angle = (phi + if r < 0.0 { PI } else { 0.0 }) * INV_2PI;
    if angle < 0.0 {
        angle += 1.0;
    }
    Vec2::new((r * r).min(1.0), angle.min(1.0 - f32::EPSILON))
}

/// Inverse of [`square_to_polar_params`].
pub fn polar_params_to_square(p: Vec2) -> Vec2 {
    let rho = p.x.clamp(0.0, 1.0).sqrt();
    let phi = p.y * 2.0 * PI;
    concentric_disc_to_square(Vec2::new(rho * phi.cos(), rho * phi.sin()))
}

/// Cosine-weighted hemisphere from polar parameters (u1 = ρ², u2 = φ/2π): Nusselt projection.
pub fn polar_to_cosine_hemisphere(p: Vec2) -> Vec3 {
    let rho = p.x.clamp(0.0, 1.0).sqrt();
    let phi = 2.0 * PI * p.y;
    let z = (1.0 - p.x).max(0.0).sqrt();
    Vec3::new(rho * phi.cos(), rho * phi.sin(), z)
}

/// Inverse of [`polar_to_cosine_hemisphere`] (the direction's z sign is ignored).
pub fn cosine_hemisphere_to_polar(w: Vec3) -> Vec2 {
    let rho2 = (w.x * w.x + w.y * w.y).min(1.0);
    let mut phi = w.y.atan2(w.x) * INV_2PI;
    if phi < 0.0 {
        phi += 1.0;
    }
    Vec2::new(rho2, phi)
}

/// Cosine-weighted hemisphere from the unit square (via the concentric map).
pub fn square_to_cosine_hemisphere(u: Vec2) -> Vec3 {
    let d = square_to_concentric_disc(u);
    let z = (1.0 - d.length_squared()).max(0.0).sqrt();
    Vec3::new(d.x, d.y, z)
}

pub fn cosine_hemisphere_pdf(w: Vec3) -> f32 {
    w.z.max(0.0) * INV_PI
}

pub fn square_to_uniform_sphere(u: Vec2) -> Vec3 {
    let z = 1.0 - 2.0 * u.x;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = 2.0 * PI * u.y;
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

pub fn square_to_uniform_hemisphere(u: Vec2) -> Vec3 {
    let z = u.x;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = 2.0 * PI * u.y;
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// Uniform direction inside a cone of half-angle acos(cos_max) around +z.
pub fn square_to_uniform_cone(u: Vec2, cos_max: f32) -> Vec3 {
    let z = 1.0 - u.x * (1.0 - cos_max);
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = 2.0 * PI * u.y;
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// Uniform barycentric coordinates (b1, b2) on a triangle (the √u mapping).
pub fn square_to_triangle(u: Vec2) -> Vec2 {
    let su = u.x.sqrt();
    Vec2::new(1.0 - su, u.y * su)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::Pcg32;

    #[test]
    fn atan_unit_is_accurate() {
        let mut worst = 0.0f64;
        for k in -100_000..=100_000 {
            let t = k as f32 / 100_000.0;
            let e = (atan_unit(t) as f64 - (t as f64).atan()).abs();
            worst = worst.max(e);
        }
        // A few ulps of π/4.
        assert!(worst < 3e-7, "worst error {worst:e}");
    }

    #[test]
    fn concentric_inverse_matches_the_polar_form() {
        // Against the textbook inverse through atan2, sector by sector.
        let mut rng = crate::sampling::Pcg32::new(5, 1);
        for _ in 0..100_000 {
            let p = square_to_concentric_disc(rng.next_2d());
            let r = p.length();
            let mut phi = p.y.atan2(p.x);
            if phi < -PI / 4.0 {
                phi += 2.0 * PI;
            }
            let (a, b) = if phi < PI / 4.0 {
                (r, phi * r / (PI / 4.0))
            } else if phi < 3.0 * PI / 4.0 {
                (-(phi - PI / 2.0) * r / (PI / 4.0), r)
            } else if phi < 5.0 * PI / 4.0 {
                (-r, (phi - PI) * -r / (PI / 4.0))
            } else {
                (-(phi - 3.0 * PI / 2.0) * -r / (PI / 4.0), -r)
            };
            let want = Vec2::new((a + 1.0) * 0.5, (b + 1.0) * 0.5);
            let got = concentric_disc_to_square(p);
            assert!(
                (got - want).abs().max_element() < 1e-6,
                "{p}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn polar_params_are_the_concentric_disc_points_polar_form() {
        // Against the disc point's radius² and atan2 angle (the angle compared around the circle).
        let mut rng = crate::sampling::Pcg32::new(9, 1);
        let corners = [
            Vec2::ZERO,
            Vec2::ONE,
            Vec2::new(0.5, 0.5),
            Vec2::new(0.5, 0.0),
        ];
        for u in (0..100_000).map(|_| rng.next_2d()).chain(corners) {
            let d = square_to_concentric_disc(u);
            let mut phi = d.y.atan2(d.x) * INV_2PI;
            if phi < 0.0 {
                phi += 1.0;
            }
            let got = square_to_polar_params(u);
            let dphi = (got.y - phi).abs();
            assert!(
                (got.x - d.length_squared().min(1.0)).abs() < 1e-6 && dphi.min(1.0 - dphi) < 1e-6,
                "{u}: {got} vs ({}, {phi})",
                d.length_squared()
            );
        }
    }

    #[test]
    fn concentric_round_trip() {
        let mut r = Pcg32::new(7, 1);
        for _ in 0..10_000 {
            let u = r.next_2d();
            let back = concentric_disc_to_square(square_to_concentric_disc(u));
            assert!((back - u).abs().max_element() < 2e-4, "{u} -> {back}");
            let back2 = polar_params_to_square(square_to_polar_params(u));
            assert!((back2 - u).abs().max_element() < 2e-4, "{u} -> {back2}");
        }
    }

    #[test]
    fn cosine_round_trip() {
        let mut r = Pcg32::new(3, 1);
        for _ in 0..10_000 {
            let p = r.next_2d();
            let w = polar_to_cosine_hemisphere(p);
            assert!((w.length() - 1.0).abs() < 1e-4);
            let q = cosine_hemisphere_to_polar(w);
            assert!(
                (q - p).abs().max_element() < 1e-3 || p.x < 1e-6,
                "{p} -> {q}"
            );
        }
    }

    #[test]
    fn concentric_is_area_preserving() {
        // The fraction of square samples landing within radius 0.5 must be 1/4.
        let mut r = Pcg32::new(5, 9);
        let n = 200_000;
        let inside = (0..n)
            .filter(|_| square_to_concentric_disc(r.next_2d()).length() < 0.5)
            .count();
        assert!((inside as f64 / n as f64 - 0.25).abs() < 0.005);
    }
}
