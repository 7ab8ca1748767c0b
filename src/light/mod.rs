//! Lights: a closed enum. Area lights are emissive triangles of the scene; the others are
//! analytic. Every light can be sampled from a reference point (next-event estimation) and can emit
//! photons ([`Light::sample_emission`]).

use crate::math::{Frame, INV_4PI, INV_PI, Mat3, PI, Rgb, Vec2, Vec3, avg};
use crate::sampling::{
    Distribution2D, square_to_cosine_hemisphere, square_to_triangle, square_to_uniform_cone,
    square_to_uniform_sphere,
};
use crate::scene::Scene;
use crate::texture::Image;

#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct EnvMap {
    /// Lat-long image: row 0 is straight up (+y of the map's frame), u wraps around the up axis.
    pub image: Image,
    pub scale: f32,
    /// Map frame → world (rotation part of Mitsuba's `to_world`).
    pub to_world: Mat3,
    pub dist: Distribution2D,
}

impl EnvMap {
    pub fn new(image: Image, scale: f32, to_world: Mat3) -> Self {
        // Importance ∝ luminance · sin θ (solid angle of a row), so the pdf over the sphere is
        // smooth. The distribution is block-averaged down to at most 512×256 cells: its CDF rows
        // then stay in cache (a 2048-wide map's binary searches were memory-latency bound), and
        // sampling and pdf both use the same cells, so the estimator is unchanged.
        let (w, h) = (image.width, image.height);
        let (bx, by) = (w.div_ceil(512).max(1), h.div_ceil(256).max(1));
        let (dw, dh) = (w.div_ceil(bx), h.div_ceil(by));
        let mut f = vec![0.0f32; dw * dh];
        for y in 0..h {
            let s = (PI * (y as f32 + 0.5) / h as f32).sin();
            for x in 0..w {
                f[(y / by) * dw + x / bx] += crate::math::luminance(image.pixel(x, y)).max(0.0) * s;
            }
        }
        let dist = Distribution2D::new(&f, dw, dh);
        EnvMap {
            image,
            scale,
            to_world,
            dist,
        }
    }

    fn dir_to_uv(&self, d_world: Vec3) -> Vec2 {
        let d = self.to_world.transpose() * d_world;
        let mut u = d.x.atan2(-d.z) * crate::math::INV_2PI;
        if u < 0.0 {
            u += 1.0;
        }
        Vec2::new(u, d.y.clamp(-1.0, 1.0).acos() * INV_PI)
    }

    fn uv_to_dir(&self, uv: Vec2) -> (Vec3, f32) {
        let phi = uv.x * 2.0 * PI;
        let theta = uv.y * PI;
        let st = theta.sin();
        let d = Vec3::new(phi.sin() * st, theta.cos(), -phi.cos() * st);
        (self.to_world * d, st)
    }

    pub fn eval(&self, d: Vec3) -> Rgb {
        let uv = self.dir_to_uv(d);
        // Bilinear lookup; the image's own convention has v = 0 at the bottom, lat-long rows go down.
        self.image.eval_latlong(Vec2::new(uv.x, 1.0 - uv.y)) * self.scale
    }

    pub fn pdf(&self, d: Vec3) -> f32 {
        let uv = self.dir_to_uv(d);
        let st = (uv.y * PI).sin();
        if st <= 0.0 {
            0.0
        } else {
            self.dist.pdf(uv) / (2.0 * PI * PI * st)
        }
    }

    /// (direction, solid-angle pdf)
    pub fn sample(&self, u: Vec2) -> Option<(Vec3, f32)> {
        let (uv, pdf_uv) = self.dist.sample(u);
        let (d, st) = self.uv_to_dir(uv);
        if st <= 0.0 || pdf_uv <= 0.0 {
            return None;
        }
        Some((d, pdf_uv / (2.0 * PI * PI * st)))
    }
}

#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub enum Light {
    /// An emissive triangle of the scene. One-sided lights emit on the side of the geometric normal.
    Area {
        tri: u32,
        radiance: Rgb,
        two_sided: bool,
    },
    Point {
        pos: Vec3,
        intensity: Rgb,
    },
    /// Mitsuba `spot`: full intensity inside `cos_falloff`, smooth fall-off to zero at `cos_cutoff`.
    Spot {
        pos: Vec3,
        dir: Vec3,
        intensity: Rgb,
        cos_cutoff: f32,
        cos_falloff: f32,
    },
    /// Light travelling along `dir` with `irradiance` on a surface facing it.
    Directional {
        dir: Vec3,
        irradiance: Rgb,
    },
    /// Uniform background radiance from every direction.
    Constant {
        radiance: Rgb,
    },
    Env(Box<EnvMap>),
}

/// A light sample seen from a reference point.
#[derive(Clone, Copy, Debug)]
pub struct LightSample {
    /// Unit direction from the reference point to the light.
    pub wi: Vec3,
    /// Distance to the sampled point (infinite for distant lights).
    pub dist: f32,
    /// Emitted radiance towards the reference point (for delta lights: intensity / distance² etc.).
    pub le: Rgb,
    /// Solid-angle pdf (1 for delta lights).
    pub pdf: f32,
    pub delta: bool,
}

/// A photon leaving a light.
#[derive(Clone, Copy, Debug)]
pub struct EmissionSample {
    pub origin: Vec3,
    pub dir: Vec3,
    /// Flux carried: `Le · cos / (pdf_pos · pdf_dir)`.
    pub flux: Rgb,
    /// Surface normal at the origin (zero for points and distant lights).
    pub normal: Vec3,
}

impl Light {
    /// Why the light's emission is not one a light can have (NaN, infinite, negative), if so.
    pub fn invalid_value(&self) -> Option<String> {
        let (what, c) = match self {
            Light::Area { radiance, .. } | Light::Constant { radiance } => ("radiance", *radiance),
            Light::Point { intensity, .. } | Light::Spot { intensity, .. } => {
                ("intensity", *intensity)
            }
            Light::Directional { irradiance, .. } => ("irradiance", *irradiance),
            Light::Env(_) => return None,
        };
        crate::material::bad_colour(what, c)
    }

    pub fn is_infinite(&self) -> bool {
        matches!(
            self,
            Light::Directional { .. } | Light::Constant { .. } | Light::Env(_)
        )
    }

    pub fn is_delta(&self) -> bool {
        matches!(
            self,
            Light::Point { .. } | Light::Spot { .. } | Light::Directional { .. }
        )
    }

    /// Radiance seen along a ray that escapes the scene in direction `d`.
    pub fn background(&self, d: Vec3) -> Rgb {
        match self {
            Light::Constant { radiance } => *radiance,
            Light::Env(e) => e.eval(d),
            _ => Rgb::ZERO,
        }
    }

    /// Radiance an area light emits from its triangle towards `-d` (`d` = ray direction hitting it).
    pub fn area_emission(&self, scene: &Scene, d: Vec3) -> Rgb {
        match *self {
            Light::Area {
                tri,
                radiance,
                two_sided,
            } => {
                let n = scene.tri_normal(tri);
                if two_sided || n.dot(d) < 0.0 {
                    radiance
                } else {
                    Rgb::ZERO
                }
            }
            _ => Rgb::ZERO,
        }
    }

    fn spot_falloff(cos: f32, cos_cutoff: f32, cos_falloff: f32) -> f32 {
        // Mitsuba 3: linear in angle between the beam width and the cutoff.
        if cos >= cos_falloff {
            1.0
        } else if cos <= cos_cutoff {
            0.0
        } else {
            let a = cos.clamp(-1.0, 1.0).acos();
            let a_cut = cos_cutoff.acos();
            let a_fall = cos_falloff.acos();
            ((a_cut - a) / (a_cut - a_fall)).clamp(0.0, 1.0)
        }
    }

    /// Next-event sample towards the light from `p`.
    pub fn sample_li(&self, scene: &Scene, p: Vec3, u: Vec2) -> Option<LightSample> {
        match self {
            Light::Area {
                tri,
                radiance,
                two_sided,
            } => {
                let [a, b, c] = scene.tri_vertices(*tri);
                let bc = square_to_triangle(u);
                let q = a * (1.0 - bc.x - bc.y) + b * bc.x + c * bc.y;
                let cr = (b - a).cross(c - a);
                let area = 0.5 * cr.length();
                let n = cr.normalize();
                let d = q - p;
                let dist2 = d.length_squared();
                let dist = dist2.sqrt();
                if !(dist > 0.0) {
                    return None;
                }
                let wi = d / dist;
                let cos_l = -n.dot(wi);
                if !two_sided && cos_l <= 0.0 {
                    return None;
                }
                let cos_l = cos_l.abs();
                if cos_l <= 1e-7 {
                    return None;
                }
                Some(LightSample {
                    wi,
                    dist,
                    le: *radiance,
                    pdf: dist2 / (cos_l * area),
                    delta: false,
                })
            }
            Light::Point { pos, intensity } => {
                let d = *pos - p;
                let dist2 = d.length_squared();
                let dist = dist2.sqrt();
                (dist > 0.0).then(|| LightSample {
                    wi: d / dist,
                    dist,
                    le: *intensity / dist2,
                    pdf: 1.0,
                    delta: true,
                })
            }
            Light::Spot {
                pos,
                dir,
                intensity,
                cos_cutoff,
                cos_falloff,
            } => {
                let d = *pos - p;
                let dist2 = d.length_squared();
                let dist = dist2.sqrt();
                if !(dist > 0.0) {
                    return None;
                }
                let wi = d / dist;
                let f = Self::spot_falloff(dir.dot(-wi), *cos_cutoff, *cos_falloff);
                (f > 0.0).then(|| LightSample {
                    wi,
                    dist,
                    le: *intensity * f / dist2,
                    pdf: 1.0,
                    delta: true,
                })
            }
            Light::Directional { dir, irradiance } => Some(LightSample {
                wi: -*dir,
                dist: f32::INFINITY,
                le: *irradiance,
                pdf: 1.0,
                delta: true,
            }),
            Light::Constant { radiance } => {
                let wi = square_to_uniform_sphere(u);
                Some(LightSample {
                    wi,
                    dist: f32::INFINITY,
                    le: *radiance,
                    pdf: INV_4PI,
                    delta: false,
                })
            }
            Light::Env(e) => {
                let (wi, pdf) = e.sample(u)?;
                Some(LightSample {
                    wi,
                    dist: f32::INFINITY,
                    le: e.eval(wi),
                    pdf,
                    delta: false,
                })
            }
        }
    }

    /// Solid-angle pdf that [`sample_li`](Self::sample_li) would pick direction `wi` from `p`, for a
    /// ray that hit this (area) light at `q` or escaped (infinite lights).
    pub fn pdf_li(&self, scene: &Scene, p: Vec3, wi: Vec3, q: Vec3) -> f32 {
        match self {
            Light::Area { tri, .. } => {
                let area = scene.tri_area(*tri);
                let n = scene.tri_normal(*tri);
                let cos_l = n.dot(wi).abs();
                if cos_l <= 1e-7 {
                    return 0.0;
                }
                (q - p).length_squared() / (cos_l * area)
            }
            Light::Constant { .. } => INV_4PI,
            Light::Env(e) => e.pdf(wi),
            _ => 0.0,
        }
    }

    /// Total emitted power (for choosing lights in proportion to it when shooting photons).
    pub fn power(&self, scene: &Scene) -> f32 {
        self.power_in(scene, scene.bounding_sphere().1)
    }

    /// [`power`](Self::power) with the scene's bounding radius computed once by the caller (a
    /// scene with thousands of emissive triangles would otherwise walk its vertices per light).
    pub fn power_in(&self, scene: &Scene, r: f32) -> f32 {
        match self {
            Light::Area {
                tri,
                radiance,
                two_sided,
            } => avg(*radiance) * scene.tri_area(*tri) * PI * if *two_sided { 2.0 } else { 1.0 },
            Light::Point { intensity, .. } => avg(*intensity) * 4.0 * PI,
            Light::Spot {
                intensity,
                cos_cutoff,
                cos_falloff,
                ..
            } => {
                // ∫ falloff dω for the linear-in-angle band: 2π(1 − (sin θc − sin θf)/(θc − θf)),
                // 2π(1 − cos θc) without a band.
                let (a_cut, a_fall) =
                    (cos_cutoff.acos(), cos_falloff.acos().min(cos_cutoff.acos()));
                let band = a_cut - a_fall;
                let solid = if band > 1e-4 {
                    1.0 - (a_cut.sin() - a_fall.sin()) / band
                } else {
                    1.0 - cos_cutoff
                };
                avg(*intensity) * 2.0 * PI * solid
            }
            Light::Directional { irradiance, .. } => avg(*irradiance) * PI * r * r,
            Light::Constant { radiance } => avg(*radiance) * 4.0 * PI * PI * r * r,
            Light::Env(e) => avg(e.image.mean()) * e.scale * 4.0 * PI * PI * r * r,
        }
    }

    /// Samples a photon leaving the light; `u_pos` picks the origin, `u_dir` the direction.
    pub fn sample_emission(
        &self,
        scene: &Scene,
        u_pos: Vec2,
        u_dir: Vec2,
        u_side: f32,
    ) -> Option<EmissionSample> {
        self.sample_emission_in(scene, scene.bounding_sphere(), u_pos, u_dir, u_side)
    }

    /// [`sample_emission`](Self::sample_emission) with the scene's bounding sphere computed once
    /// by the caller (it walks every vertex; photon shooting calls this per photon).
    pub fn sample_emission_in(
        &self,
        scene: &Scene,
        sphere: (Vec3, f32),
        u_pos: Vec2,
        u_dir: Vec2,
        u_side: f32,
    ) -> Option<EmissionSample> {
        let (centre, radius) = sphere;
        match self {
            Light::Area {
                tri,
                radiance,
                two_sided,
            } => {
                let [a, b, c] = scene.tri_vertices(*tri);
                let bc = square_to_triangle(u_pos);
                let q = a * (1.0 - bc.x - bc.y) + b * bc.x + c * bc.y;
                let cr = (b - a).cross(c - a);
                let area = 0.5 * cr.length();
                let mut n = cr.normalize();
                let mut sides = 1.0;
                if *two_sided {
                    sides = 2.0;
                    if u_side < 0.5 {
                        n = -n;
                    }
                }
                let local = square_to_cosine_hemisphere(u_dir);
                let dir = Frame::from_normal(n).to_world(local);
                // Le cos / (1/area · cos/π · 1/sides)
                Some(EmissionSample {
                    origin: q,
                    dir,
                    flux: *radiance * (PI * area * sides),
                    normal: n,
                })
            }
            Light::Point { pos, intensity } => {
                let dir = square_to_uniform_sphere(u_dir);
                Some(EmissionSample {
                    origin: *pos,
                    dir,
                    flux: *intensity * (4.0 * PI),
                    normal: Vec3::ZERO,
                })
            }
            Light::Spot {
                pos,
                dir,
                intensity,
                cos_cutoff,
                cos_falloff,
            } => {
                let local = square_to_uniform_cone(u_dir, *cos_cutoff);
                let d = Frame::from_normal(*dir).to_world(local);
                let f = Self::spot_falloff(local.z, *cos_cutoff, *cos_falloff);
                let solid = 2.0 * PI * (1.0 - cos_cutoff);
                Some(EmissionSample {
                    origin: *pos,
                    dir: d,
                    flux: *intensity * f * solid,
                    normal: Vec3::ZERO,
                })
            }
            Light::Directional { dir, irradiance } => {
                let (o, area) = disc_origin(centre, radius, *dir, u_pos);
                Some(EmissionSample {
                    origin: o,
                    dir: *dir,
                    flux: *irradiance * area,
                    normal: Vec3::ZERO,
                })
            }
            Light::Constant { radiance } => {
                let d = -square_to_uniform_sphere(u_dir);
                let (o, area) = disc_origin(centre, radius, d, u_pos);
                Some(EmissionSample {
                    origin: o,
                    dir: d,
                    flux: *radiance * (area * 4.0 * PI),
                    normal: Vec3::ZERO,
                })
            }
            Light::Env(e) => {
                let (wi, pdf) = e.sample(u_dir)?;
                let d = -wi;
                let (o, area) = disc_origin(centre, radius, d, u_pos);
                Some(EmissionSample {
                    origin: o,
                    dir: d,
                    flux: e.eval(wi) * (area / pdf),
                    normal: Vec3::ZERO,
                })
            }
        }
    }
}

/// A point on the disc that covers the scene's bounding sphere, perpendicular to `d`, pushed back
/// outside the sphere; returns it with the disc's area.
fn disc_origin(centre: Vec3, radius: f32, d: Vec3, u: Vec2) -> (Vec3, f32) {
    let f = Frame::from_normal(d);
    let disc = crate::sampling::square_to_concentric_disc(u) * radius;
    let o = centre + f.s * disc.x + f.t * disc.y - d * (radius * 1.01);
    (o, PI * radius * radius)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::{Pcg32, square_to_uniform_sphere};

    /// A map whose size does not divide into the importance cells evenly, with a small hot spot.
    fn test_map() -> EnvMap {
        let (w, h) = (1100, 530);
        let mut rgb = vec![Rgb::splat(0.2); w * h];
        for y in 0..h {
            for x in 0..w {
                rgb[y * w + x] *= 1.0 + x as f32 / w as f32;
            }
        }
        for y in 120..126 {
            for x in 700..709 {
                rgb[y * w + x] = Rgb::splat(500.0);
            }
        }
        EnvMap::new(Image::new(w, h, rgb, None), 1.0, Mat3::IDENTITY)
    }

    #[test]
    fn env_map_sampling_matches_pdf_and_integrates_to_one() {
        let env = test_map();
        let mut rng = Pcg32::new(7, 0);
        // The sampled pdf equals the pdf looked up for the sampled direction.
        for _ in 0..2000 {
            let u = Vec2::new(rng.next_f32(), rng.next_f32());
            if let Some((d, pdf)) = env.sample(u) {
                let p = env.pdf(d);
                assert!((p - pdf).abs() <= 2e-3 * pdf.max(1e-3), "{p} vs {pdf}");
            }
        }
        // ∫ pdf dω = 1 by uniform sphere sampling.
        let n = 400_000;
        let mut sum = 0.0f64;
        for _ in 0..n {
            let d = square_to_uniform_sphere(Vec2::new(rng.next_f32(), rng.next_f32()));
            sum += (env.pdf(d) * 4.0 * PI) as f64;
        }
        let integral = sum / n as f64;
        assert!((integral - 1.0).abs() < 0.02, "∫pdf = {integral}");
        // Importance-sampled and uniform estimates of ∫ L dω agree.
        let (mut is, mut uni) = (0.0f64, 0.0f64);
        for _ in 0..n {
            let u = Vec2::new(rng.next_f32(), rng.next_f32());
            if let Some((d, pdf)) = env.sample(u) {
                is += (env.eval(d).y / pdf) as f64;
            }
            let d = square_to_uniform_sphere(Vec2::new(rng.next_f32(), rng.next_f32()));
            uni += (env.eval(d).y * 4.0 * PI) as f64;
        }
        let (is, uni) = (is / n as f64, uni / n as f64);
        assert!(
            (is - uni).abs() < 0.03 * uni,
            "importance {is} vs uniform {uni}"
        );
    }
}
