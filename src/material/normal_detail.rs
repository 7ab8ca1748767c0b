//! Normal and bump maps: shading normals moved by an image, in the tangent frame that the
//! surface's UV parameterisation gives.

use crate::math::{Rgb, Vec2, Vec3, avg};
use crate::texture::Image;

/// Shading-normal detail from an image (by id in `Scene::images`, decoded without the sRGB
/// curve).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum NormalDetail {
    /// Tangent-space normal map, OpenGL convention (red along +u, green along +v, blue out); the
    /// x and y components are scaled by `scale` (glTF `normalTexture.scale`).
    NormalMap { image: u32, scale: f32 },
    /// Height map: the surface moves `scale · h` along its normal, `h` the mean of the image's
    /// channels, and the normal follows the moved surface. Heights are in scene units (Mitsuba
    /// `bumpmap`), or with `in_texels` in units of the texture's texel size on the surface: MTL
    /// leaves `bump`'s unit open, and scene units make a texture that tiles every few metres
    /// a field of spikes.
    Bump {
        image: u32,
        scale: f32,
        in_texels: bool,
    },
}

/// ∂p/∂u and ∂p/∂v of a triangle from its corners and UVs; `None` where the UVs are degenerate.
pub fn uv_derivatives(p: [Vec3; 3], uv: [Vec2; 3]) -> Option<(Vec3, Vec3)> {
    let (e1, e2) = (p[1] - p[0], p[2] - p[0]);
    let (d1, d2) = (uv[1] - uv[0], uv[2] - uv[0]);
    let det = d1.x * d2.y - d1.y * d2.x;
    if det == 0.0 {
        return None;
    }
    let dpdu = (e1 * d2.y - e2 * d1.y) / det;
    let dpdv = (e2 * d1.x - e1 * d2.x) / det;
    (dpdu.is_finite() && dpdv.is_finite()).then_some((dpdu, dpdv))
}

impl NormalDetail {
    /// The unit shading normal `n` moved by the detail at `uv`, given the surface's ∂p/∂u and
    /// ∂p/∂v there. Returns `n` itself where the tangent frame degenerates or the map points
    /// below the surface.
    pub fn apply(
        &self,
        images: &[std::sync::Arc<Image>],
        n: Vec3,
        dpdu: Vec3,
        dpdv: Vec3,
        uv: Vec2,
    ) -> Vec3 {
        // Both tangents in the plane of `n`, so that a flat map returns `n` exactly.
        let su = dpdu - n * n.dot(dpdu);
        let sv = dpdv - n * n.dot(dpdv);
        let m = match *self {
            NormalDetail::NormalMap { image, scale } => {
                let t = su.normalize_or_zero();
                if t == Vec3::ZERO {
                    return n;
                }
                // The bitangent follows +v, so mirrored UVs keep their green channel's meaning.
                let b = n.cross(t);
                let b = if b.dot(sv) < 0.0 { -b } else { b };
                let c = images[image as usize].eval(uv) * 2.0 - Rgb::ONE;
                t * (c.x * scale) + b * (c.y * scale) + n * c.z
            }
            NormalDetail::Bump {
                image,
                scale,
                in_texels,
            } => {
                let im = &images[image as usize];
                let scale = if in_texels {
                    scale * (su.length() * sv.length() / (im.width * im.height) as f32).sqrt()
                } else {
                    scale
                };
                let h = |uv: Vec2| avg(im.eval(uv));
                // Central differences one texel wide: the bilinear lookup's own slope.
                let (du, dv) = (0.5 / im.width as f32, 0.5 / im.height as f32);
                let dhdu =
                    scale * (h(uv + Vec2::new(du, 0.0)) - h(uv - Vec2::new(du, 0.0))) / (2.0 * du);
                let dhdv =
                    scale * (h(uv + Vec2::new(0.0, dv)) - h(uv - Vec2::new(0.0, dv))) / (2.0 * dv);
                let m = (su + n * dhdu).cross(sv + n * dhdv);
                if su.cross(sv).dot(n) < 0.0 { -m } else { m }
            }
        };
        let m = m.normalize_or_zero();
        if m.dot(n) > 1e-3 && m.is_finite() {
            m
        } else {
            n
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> (Vec3, Vec3, Vec3) {
        // A surface in the xy plane with u along x and v along y, scaled 2×.
        (Vec3::Z, Vec3::X * 2.0, Vec3::Y * 2.0)
    }

    #[test]
    fn flat_maps_keep_the_normal() {
        let images = vec![
            Image::constant(Rgb::new(0.5, 0.5, 1.0)).into(),
            Image::constant(Rgb::splat(0.3)).into(),
        ];
        let (n, du, dv) = frame();
        for d in [
            NormalDetail::NormalMap {
                image: 0,
                scale: 1.0,
            },
            NormalDetail::Bump {
                image: 1,
                scale: 1.0,
                in_texels: false,
            },
        ] {
            let m = d.apply(&images, n, du, dv, Vec2::splat(0.4));
            assert!((m - n).length() < 1e-6, "{d:?}: {m}");
        }
    }

    #[test]
    fn a_tilted_normal_map_tilts_towards_u_and_v() {
        // (x, y, z) = (0.6, 0, 0.8) in the tangent frame: towards +u (= +x here).
        let images = vec![Image::constant(Rgb::new(0.8, 0.5, 0.9)).into()];
        let (n, du, dv) = frame();
        let m = NormalDetail::NormalMap {
            image: 0,
            scale: 1.0,
        }
        .apply(&images, n, du, dv, Vec2::ZERO);
        assert!((m - Vec3::new(0.6, 0.0, 0.8)).length() < 1e-5, "{m}");
        // Mirrored v: green keeps pointing along +v.
        let images = vec![Image::constant(Rgb::new(0.5, 0.8, 0.9)).into()];
        let m = NormalDetail::NormalMap {
            image: 0,
            scale: 1.0,
        }
        .apply(&images, n, du, -dv, Vec2::ZERO);
        assert!((m - Vec3::new(0.0, -0.6, 0.8)).length() < 1e-5, "{m}");
    }

    #[test]
    fn a_height_ramp_tilts_the_normal_by_its_slope() {
        // h = u across a 64-texel ramp; the surface moves by scale·u along z while x = 2u, so
        // its slope dz/dx is scale / 2 and the normal is (−slope, 0, 1) normalised.
        let w = 64;
        let ramp = Image::new(
            w,
            1,
            (0..w)
                .map(|i| Rgb::splat((i as f32 + 0.5) / w as f32))
                .collect(),
            None,
        );
        let (n, du, dv) = frame();
        let images = [ramp.into()];
        let bump = |scale, in_texels| NormalDetail::Bump {
            image: 0,
            scale,
            in_texels,
        };
        let m = bump(1.0, false).apply(&images, n, du, dv, Vec2::new(0.5, 0.5));
        let want = Vec3::new(-0.5, 0.0, 1.0).normalize();
        assert!((m - want).length() < 1e-3, "{m}");
        // In texels: a texel is √(2·2 / 64) = 0.25 units, so the slope is 0.25·scale / 2.
        let m = bump(4.0, true).apply(&images, n, du, dv, Vec2::new(0.5, 0.5));
        assert!((m - want).length() < 1e-3, "{m}");
    }

    #[test]
    fn uv_derivatives_recover_the_parameterisation() {
        let p = [
            Vec3::ZERO,
            Vec3::new(2.0, 0.0, 0.0),
            Vec3::new(0.0, 3.0, 0.0),
        ];
        let uv = [Vec2::ZERO, Vec2::new(1.0, 0.0), Vec2::new(0.0, 1.0)];
        let (du, dv) = uv_derivatives(p, uv).unwrap();
        assert!((du - Vec3::new(2.0, 0.0, 0.0)).length() < 1e-6);
        assert!((dv - Vec3::new(0.0, 3.0, 0.0)).length() < 1e-6);
        assert!(uv_derivatives(p, [Vec2::ZERO; 3]).is_none());
    }
}
