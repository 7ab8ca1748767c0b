//! Integrators: the path tracer (ground truth) and, in later modules, photon mapping.

pub mod path;
pub mod photon;

use crate::accel::{Accel, SurfaceHit};
use crate::light::Light;
use crate::material::BsdfCtx;
use crate::math::{Frame, Ray, Vec3};
use crate::sampling::{Distribution1D, Pcg32};
use crate::scene::Scene;

/// Everything an integrator reads: the scene, its BVH and the light-selection distribution.
pub struct SceneContext<'a> {
    pub scene: &'a Scene,
    pub accel: &'a Accel,
    /// Lights chosen for next-event estimation in proportion to power.
    pub light_dist: Distribution1D,
    /// Indices of the lights seen by escaping rays.
    pub infinite: Vec<u32>,
}

impl<'a> SceneContext<'a> {
    pub fn new(scene: &'a Scene, accel: &'a Accel) -> Self {
        let radius = scene.bounding_sphere().1;
        let powers: Vec<f32> = scene
            .lights
            .iter()
            .map(|l| l.power_in(scene, radius).max(0.0))
            .collect();
        let light_dist = Distribution1D::new(&powers);
        let infinite = scene
            .lights
            .iter()
            .enumerate()
            .filter(|(_, l)| l.is_infinite())
            .map(|(i, _)| i as u32)
            .collect();
        SceneContext {
            scene,
            accel,
            light_dist,
            infinite,
        }
    }

    pub fn light(&self, i: u32) -> &Light {
        &self.scene.lights[i as usize]
    }

    /// Probability that next-event estimation picks light `i`.
    pub fn light_pick_pdf(&self, i: u32) -> f32 {
        self.light_dist.discrete_pdf(i as usize)
    }

    /// Radiance of the infinite lights along a ray leaving `prev_p` in direction `d` that escapes,
    /// MIS-weighted against light sampling unless the previous bounce was a delta event.
    pub fn escaped(&self, prev_p: Vec3, d: Vec3, prev_pdf: f32, prev_delta: bool) -> crate::Rgb {
        let mut l = crate::Rgb::ZERO;
        for &i in &self.infinite {
            let le = self.light(i).background(d);
            if le == crate::Rgb::ZERO {
                continue;
            }
            let w = if prev_delta {
                1.0
            } else {
                mis(
                    prev_pdf,
                    self.light(i).pdf_li(self.scene, prev_p, d, prev_p) * self.light_pick_pdf(i),
                )
            };
            l += le * w;
        }
        l
    }

    /// Radiance from infinite lights along an escaping direction.
    pub fn background(&self, d: Vec3) -> crate::Rgb {
        self.infinite
            .iter()
            .map(|&i| self.light(i).background(d))
            .sum()
    }
}

/// A surface interaction: the hit with its shading frame and BSDF context.
pub struct Interaction<'a> {
    pub hit: SurfaceHit,
    pub frame: Frame,
    pub ctx: BsdfCtx<'a>,
    /// Local direction towards the viewer.
    pub wo: Vec3,
    /// A material standing in for the triangle's (a leaf's diffuse part, lit as white Lambert).
    pub stand_in: Option<&'a crate::material::Material>,
}

impl<'a> Interaction<'a> {
    pub fn new(scene: &'a Scene, ray: &Ray, hit: SurfaceHit) -> Self {
        let frame = Frame::from_normal(hit.ns);
        let wo = frame.to_local(-ray.d);
        Interaction {
            hit,
            frame,
            ctx: BsdfCtx {
                images: &scene.images,
                uv: hit.uv,
            },
            wo,
            stand_in: None,
        }
    }
    pub fn material<'s>(&'s self, scene: &'s Scene) -> &'s crate::material::Material {
        self.stand_in.unwrap_or_else(|| {
            &scene.materials[scene.triangles[self.hit.tri as usize].material as usize]
        })
    }
}

/// Power heuristic (β = 2) for MIS.
#[inline]
pub fn mis(a: f32, b: f32) -> f32 {
    let (a2, b2) = (a * a, b * b);
    if a2 + b2 > 0.0 { a2 / (a2 + b2) } else { 0.0 }
}

/// Stochastic alpha test: `true` when a ray passes through the hit (masked-out surface).
pub fn passes_through(scene: &Scene, hit: &SurfaceHit, rng: &mut Pcg32) -> bool {
    let m = &scene.materials[scene.triangles[hit.tri as usize].material as usize];
    if matches!(m.bsdf, crate::material::Bsdf::Null) {
        return true;
    }
    if m.opacity.is_none() {
        return false;
    }
    rng.next_f32() >= m.opacity(&scene.images, hit.uv)
}
