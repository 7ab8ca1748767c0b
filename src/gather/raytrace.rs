//! The ray-traced final gather (YafaRay's `finalGathering`): `fg_samples` rays per point, sampled
//! from the point's non-delta lobes; at each ray's hit the radiance map's nearest point gives the
//! light leaving there. A gather path continues, for up to `fg_bounces` more bounces, where a
//! lookup would be wrong or crude: through surfaces without a diffuse part (specular, glossy —
//! the radiance map only knows diffuse light) and at diffuse hits closer than `fg_min_pathlen`
//! along the path (the map's blotches would show up in corners), where it adds direct light
//! (one light and one BSDF sample, MIS-weighted) and the caustic estimate and samples the full
//! BSDF onwards.
//!
//! Light sources met along a gather path are added only when nothing else accounts for them: not
//! after a non-delta bounce at a vertex that sampled the lights itself, and, after specular or
//! glossy bounces, only when there is no caustic map (which holds exactly that light).

use super::{GatherContext, GatherPoint};
use crate::accel::SurfaceHit;
use crate::integrator::photon::{Shadows, direct_light, face_forward};
use crate::integrator::{Interaction, passes_through};
use crate::material::{BsdfCtx, Material};
use crate::math::{Frame, Ray, Rgb, Vec2, Vec3};
use crate::photon::PhotonSettings;
use crate::sampling::{Pcg32, radical_inverse, square_to_cosine_hemisphere};
use crate::scene::NO_LIGHT;
use rayon::prelude::*;
use std::sync::atomic::Ordering;

/// Sample `i` of `n` of a Hammersley set shifted by `rot` (toroidally), inside [0, 1)².
fn rotated_hammersley(i: u32, n: u32, rot: Vec2) -> Vec2 {
    let u = Vec2::new(
        (i as f32 + 0.5) / n as f32 + rot.x,
        radical_inverse(0, i as u64) + rot.y,
    );
    (u - u.floor()).min(Vec2::splat(1.0 - f32::EPSILON))
}

#[derive(Clone, Debug)]
pub struct RayTracedGather {
    pub samples: u32,
    pub bounces: u32,
    pub min_pathlen: f32,
}

/// Whether light sources hit by the next segment count.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Emit {
    /// The vertex the segment left sampled the lights (next-event estimation covers them).
    Skip,
    /// Nothing else accounts for them.
    Add,
    /// Reached through specular/glossy bounces: the caustic map holds this light when it exists.
    UnlessCaustics,
}

const MAX_PASS_THROUGH: u32 = 64;

impl RayTracedGather {
    pub fn new(s: &PhotonSettings) -> Self {
        RayTracedGather {
            samples: s.fg_samples.max(1),
            bounces: s.fg_bounces,
            min_pathlen: s.fg_min_pathlen,
        }
    }

    /// The gathered light of `points`, in order; `None` when a Ctrl-C stopped it part-way (it is
    /// looked at before each point: a bench's reference of 10⁶ rays a point takes a second a
    /// point).
    pub fn gather(&self, ctx: &GatherContext, points: &[GatherPoint]) -> Option<Vec<Rgb>> {
        let chunks: Option<Vec<Vec<Rgb>>> = points
            .par_chunks(64)
            .map(|chunk| {
                let mut rays = 0u64;
                let mut lookups = 0u64;
                let v: Option<Vec<Rgb>> = chunk
                    .iter()
                    .map(|gp| {
                        (!crate::render::cancelled())
                            .then(|| self.gather_one(ctx, gp, &mut rays, &mut lookups))
                    })
                    .collect();
                ctx.stats.rays.fetch_add(rays, Ordering::Relaxed);
                ctx.stats.lookups.fetch_add(lookups, Ordering::Relaxed);
                v
            })
            .collect();
        chunks.map(|c| c.concat())
    }

    /// One gather point: stratified (rotated Hammersley) samples over its non-delta lobes, each
    /// lobe picked with probability 1/L and weighted by the one-sample mixture pdf.
    pub fn gather_one(
        &self,
        ctx: &GatherContext,
        gp: &GatherPoint,
        rays: &mut u64,
        lookups: &mut u64,
    ) -> Rgb {
        let scene = ctx.sc.scene;
        let mat = &scene.materials[scene.triangles[gp.tri as usize].material as usize];
        let nl = mat.lobe_count();
        if nl == 0 {
            return Rgb::ZERO;
        }
        let bctx = BsdfCtx {
            images: &scene.images,
            uv: gp.uv,
        };
        let frame = Frame::from_normal(gp.ns);
        let wo = gp.wo_local;
        let wo_world = frame.to_world(wo);
        let mut rng = Pcg32::new(gp.seed, 0x6761_7468);
        let rot = rng.next_2d();
        let n = self.samples;
        let mut sum = Rgb::ZERO;
        for i in 0..n {
            let u = rotated_hammersley(i, n, rot);
            let lobe = if nl == 1 {
                0
            } else {
                ((rng.next_f32() * nl as f32) as usize).min(nl - 1)
            };
            let Some((wi, _, _)) = mat.lobe_sample(&bctx, lobe, wo, u) else {
                continue;
            };
            let pdf: f32 = (0..nl).map(|k| mat.lobe_pdf(&bctx, k, wo, wi)).sum::<f32>() / nl as f32;
            if pdf.is_nan() || pdf <= 0.0 {
                continue;
            }
            let f = mat.eval(&bctx, wo, wi);
            if f == Rgb::ZERO {
                continue;
            }
            let wi_w = frame.to_world(wi);
            let transmit = wi.z * wo.z < 0.0;
            if ((wi_w.dot(gp.ng) * wo_world.dot(gp.ng)) < 0.0) != transmit {
                continue;
            }
            let ray = Ray::spawn(gp.p, gp.ng, wi_w);
            let l = self.trace(
                ctx,
                ray,
                &mut rng,
                (rays, lookups),
                Emit::Skip,
                self.bounces,
                0.0,
            );
            sum += f / pdf * l;
        }
        sum / n as f32
    }

    /// Light leaving a diffuse point as the ray-traced gather lights a hit too close for the
    /// radiance map: `ρ/π · E + caustics`. The irradiance E is direct light (`rays` light samples,
    /// each MIS-weighted with a cosine sample) plus `rays` stratified cosine-weighted gather
    /// paths. They read the radiance map past `fg_min_pathlen` and light closer hits the same way.
    /// `it` must carry a white Lambertian stand-in (its frame on the side being lit), so that a
    /// coating or blend over the diffuse part adds nothing. This is what micro-gather leaves store
    /// by default (`micro_leaf_rays`): the radiance map's blotches in corners and beside bright
    /// patches would otherwise reach every gather point that sees them, where the ray-traced
    /// gather follows close hits on.
    pub fn diffuse_leaving_radiance(
        &self,
        ctx: &GatherContext,
        it: &Interaction,
        rho: Rgb,
        rays: u32,
        rng: &mut Pcg32,
    ) -> Rgb {
        let shadows = Shadows::from_settings(ctx.settings);
        let rot = rng.next_2d();
        let (mut direct, mut gathered) = (Rgb::ZERO, Rgb::ZERO);
        let (mut traced, mut lookups) = (0u64, 0u64);
        for i in 0..rays {
            direct += direct_light(ctx.sc, it, rng, &shadows);
            let wi = it
                .frame
                .to_world(square_to_cosine_hemisphere(rotated_hammersley(
                    i, rays, rot,
                )));
            if wi.dot(it.hit.ng) <= 0.0 {
                continue;
            }
            // Cosine-weighted: f·cos/pdf = 1 for the white stand-in.
            gathered += self.trace(
                ctx,
                Ray::spawn(it.hit.p, it.hit.ng, wi),
                rng,
                (&mut traced, &mut lookups),
                Emit::Skip,
                self.bounces,
                0.0,
            );
        }
        let mut l = rho * (direct + gathered) / rays.max(1) as f32;
        if !ctx.maps.caustic.is_empty() {
            l += ctx.maps.caustic_radiance(it.hit.p, it.hit.ns_mesh, rho);
        }
        l
    }

    /// Light leaving a point of a surface without a diffuse part (metal, mirror, glass: the
    /// radiance map holds nothing there), on the side its shading normal `ns` faces (`back`: the
    /// other side), averaged over viewers spread cosine-weighted over that side. A point
    /// hierarchy's leaf can only store a value that does not depend on the viewer, and a black
    /// one lost the light that the ray-traced gather carries on through such surfaces (half of
    /// it in rooms lit through a metal floor). Each of `views` views takes one BSDF sample and
    /// traces it on as a gather path continuing there: `fg_bounces` − 1 bounces left, lights met
    /// counted unless a caustic map holds them, the radiance map read at the next diffuse hit.
    #[allow(clippy::too_many_arguments)]
    pub fn mean_leaving_radiance(
        &self,
        ctx: &GatherContext,
        p: Vec3,
        ng: Vec3,
        ns: Vec3,
        material: &Material,
        bctx: &BsdfCtx,
        back: bool,
        views: u32,
        rng: &mut Pcg32,
    ) -> Rgb {
        if self.bounces == 0 || views == 0 {
            return Rgb::ZERO;
        }
        let frame = Frame::from_normal(ns);
        let mut sum = Rgb::ZERO;
        let (mut rays, mut lookups) = (0u64, 0u64);
        for _ in 0..views {
            let mut wo = square_to_cosine_hemisphere(rng.next_2d());
            if back {
                wo.z = -wo.z;
            }
            let u_lobe = rng.next_f32();
            let Some(bs) = material.sample(bctx, wo, u_lobe, rng.next_2d()) else {
                continue;
            };
            let (wo_w, wi_w) = (frame.to_world(wo), frame.to_world(bs.wi));
            let transmit = bs.wi.z * wo.z < 0.0;
            if ((wi_w.dot(ng) * wo_w.dot(ng)) < 0.0) != transmit {
                continue;
            }
            let ray = Ray::spawn(p, ng, wi_w);
            let l = self.trace(
                ctx,
                ray,
                rng,
                (&mut rays, &mut lookups),
                Emit::UnlessCaustics,
                self.bounces - 1,
                self.min_pathlen,
            );
            sum += bs.weight * l;
        }
        sum / views as f32
    }

    /// Radiance arriving along `ray`, by the rules of the module comment: `emit` says whether
    /// the first light met counts, `left` how many bounces the path may still take, `path_len`
    /// how long it is already.
    #[allow(clippy::too_many_arguments)]
    fn trace(
        &self,
        ctx: &GatherContext,
        mut ray: Ray,
        rng: &mut Pcg32,
        (rays, lookups): (&mut u64, &mut u64),
        mut emit: Emit,
        mut left: u32,
        mut path_len: f32,
    ) -> Rgb {
        let sc = ctx.sc;
        let scene = sc.scene;
        let s = ctx.settings;
        let maps = ctx.maps;
        let shadows = Shadows::from_settings(s);
        let caustics = !maps.caustic.is_empty();
        let counts = |e: Emit| match e {
            Emit::Skip => false,
            Emit::Add => true,
            Emit::UnlessCaustics => !caustics,
        };
        let mut beta = Rgb::ONE;
        let mut l = Rgb::ZERO;
        let mut hops = 0;
        loop {
            *rays += 1;
            let Some(h) = sc.accel.intersect(&ray) else {
                if counts(emit) {
                    l += beta * sc.background(ray.d);
                }
                return l;
            };
            let hit = SurfaceHit::new(scene, &ray, &h);
            path_len += h.t;
            if passes_through(scene, &hit, rng) {
                hops += 1;
                if hops > MAX_PASS_THROUGH {
                    return l;
                }
                // Opaque shadow rays stop at masked surfaces, so the lights behind them were not
                // sampled by the vertex before.
                if emit == Emit::Skip && !shadows.transparent {
                    emit = Emit::Add;
                }
                ray = Ray::spawn(hit.p, hit.ng, ray.d);
                continue;
            }
            let tri = &scene.triangles[hit.tri as usize];
            if tri.light != NO_LIGHT && counts(emit) {
                l += beta * sc.light(tri.light).area_emission(scene, ray.d);
            }
            let it = Interaction::new(scene, &ray, hit);
            let mat = it.material(scene);
            let rho = mat.diffuse_reflectance(&it.ctx);
            let diffuse = rho.max_element() > 0.0 && (mat.two_sided || it.wo.z > 0.0);
            if diffuse && (path_len >= self.min_pathlen || left == 0) {
                let n = face_forward(hit.ng, hit.ns_mesh, -ray.d);
                *lookups += 1;
                let lo = maps.gathered_radiance(hit.p, n, rho);
                return l + beta * lo;
            }
            if left == 0 {
                return l;
            }
            left -= 1;
            if diffuse {
                // Close hit: light it here, then continue.
                l += beta * direct_light(sc, &it, rng, &shadows);
                if caustics {
                    let n = face_forward(hit.ng, hit.ns_mesh, -ray.d);
                    l += beta * maps.caustic_radiance(hit.p, n, rho);
                }
            }
            let u_lobe = rng.next_f32();
            let u = rng.next_2d();
            let Some(bs) = mat.sample(&it.ctx, it.wo, u_lobe, u) else {
                return l;
            };
            let wi = it.frame.to_world(bs.wi);
            let transmit = bs.wi.z * it.wo.z < 0.0;
            if ((wi.dot(hit.ng) * (-ray.d).dot(hit.ng)) < 0.0) != transmit {
                return l;
            }
            beta *= bs.weight;
            if beta == Rgb::ZERO {
                return l;
            }
            emit = if diffuse && !bs.delta {
                Emit::Skip
            } else {
                Emit::UnlessCaustics
            };
            ray = Ray::spawn(hit.p, hit.ng, wi);
        }
    }
}
