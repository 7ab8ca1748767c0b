//! Unidirectional path tracer with next-event estimation and multiple importance sampling (power
//! heuristic), Russian roulette, and Mitsuba's `max_depth` meaning (1: emitters seen directly,
//! 2: direct light, −1: unbounded). This is the project's ground truth.

use super::{Interaction, SceneContext, mis, passes_through};
use crate::accel::SurfaceHit;
use crate::math::{Ray, Rgb};
use crate::sampling::Pcg32;
use crate::scene::NO_LIGHT;

#[derive(Clone, Copy, Debug)]
pub struct PathSettings {
    pub max_depth: i32,
    pub rr_depth: i32,
    /// Camera rays see neither emitters nor the background (light still arrives from them).
    pub hide_emitters: bool,
}

impl Default for PathSettings {
    fn default() -> Self {
        PathSettings {
            max_depth: -1,
            rr_depth: 5,
            hide_emitters: false,
        }
    }
}

/// Next-event estimation from `it`: one light chosen by power, one opaque shadow ray, MIS against
/// the BSDF pdf. Returns the contribution (without the path throughput).
pub fn direct_light(sc: &SceneContext, it: &Interaction, rng: &mut Pcg32) -> Rgb {
    super::photon::nee(
        sc,
        it,
        rng,
        true,
        &super::photon::Shadows {
            transparent: false,
            depth: 0,
        },
    )
}

/// One path sample along the camera ray.
pub fn radiance(sc: &SceneContext, settings: &PathSettings, mut ray: Ray, rng: &mut Pcg32) -> Rgb {
    // Paths of no segment carry nothing, emitters seen directly included (Mitsuba's meaning).
    if settings.max_depth == 0 {
        return Rgb::ZERO;
    }
    let scene = sc.scene;
    let mut l = Rgb::ZERO;
    let mut beta = Rgb::ONE;
    let mut eta_scale = 1.0f32;
    let mut depth = 0i32;
    // Previous scattering vertex, for MIS of emitter hits.
    let mut prev_p = ray.o;
    let mut prev_pdf = 0.0f32;
    let mut prev_delta = true;
    let mut null_hops = 0;
    loop {
        let Some(h) = sc.accel.intersect(&ray) else {
            if depth == 0 && settings.hide_emitters {
                break;
            }
            if depth == 0
                && let Some(b) = &scene.backdrop
            {
                l += beta * b.background(ray.d);
            }
            l += beta * sc.escaped(prev_p, ray.d, prev_pdf, prev_delta);
            break;
        };
        let hit = SurfaceHit::new(scene, &ray, &h);
        if passes_through(scene, &hit, rng) {
            // A masked-out or null surface: a delta event that is not a bounce.
            null_hops += 1;
            if null_hops > 256 {
                break;
            }
            ray = Ray::spawn(hit.p, hit.ng, ray.d);
            prev_delta = true;
            continue;
        }
        let tri = &scene.triangles[hit.tri as usize];
        if tri.light != NO_LIGHT && !(depth == 0 && settings.hide_emitters) {
            let light = sc.light(tri.light);
            let le = light.area_emission(scene, ray.d);
            if le != Rgb::ZERO {
                let w = if prev_delta {
                    1.0
                } else {
                    mis(
                        prev_pdf,
                        light.pdf_li(scene, prev_p, ray.d, hit.p) * sc.light_pick_pdf(tri.light),
                    )
                };
                l += beta * le * w;
            }
        }
        depth += 1;
        if settings.max_depth >= 0 && depth >= settings.max_depth {
            break;
        }
        let it = Interaction::new(scene, &ray, hit);
        let mat = it.material(scene);
        l += beta * direct_light(sc, &it, rng);

        let u_lobe = rng.next_f32();
        let u = rng.next_2d();
        let Some(bs) = mat.sample(&it.ctx, it.wo, u_lobe, u) else {
            break;
        };
        let wi = it.frame.to_world(bs.wi);
        beta *= bs.weight;
        eta_scale *= bs.eta * bs.eta;
        prev_p = hit.p;
        prev_pdf = bs.pdf;
        prev_delta = bs.delta;
        ray = Ray::spawn(hit.p, hit.ng, wi);
        if beta == Rgb::ZERO {
            break;
        }
        if depth >= settings.rr_depth {
            let q = (beta.max_element() * eta_scale).min(0.95);
            if rng.next_f32() >= q {
                break;
            }
            beta /= q;
        }
    }
    l
}
