//! Photon mapping with final gathering (YafaRay `photonmapping` parity), the baseline that
//! microrendering accelerates.
//!
//! Eye pass, per camera sample (deterministic: the pixel's random stream, as the path tracer):
//! - Emitters seen by the camera or through specular/glossy recursion, MIS-weighted as in the
//!   path tracer where the previous vertex sampled the lights with MIS.
//! - At a surface with a diffuse component (a *gather point*): direct light from one light sample
//!   and one BSDF sample of its own, MIS-weighted against each other ([`direct_light`]; the
//!   gather strategies never add the emitters their rays meet), the caustic-map estimate, and
//!   the indirect light of the non-delta lobes, left to the batch's [`FinalGather`] strategy
//!   (or, with `final_gather=false`, the diffuse-map estimate without its direct photons). Delta
//!   parts (a smooth coat, a glass layer) continue the eye path.
//! - Surfaces without a diffuse part: specular and glossy recursion up to `raydepth`, with NEE+MIS
//!   at glossy ones.
//!
//! The eye pass records the gather points of a batch of tiles, calls the strategy once for the
//! batch, then completes the samples and splats them; tiles merge in tile order, so the image
//! does not depend on the thread count.

use super::{Interaction, SceneContext, mis, passes_through};
use crate::accel::{Hit, SurfaceHit};
use crate::film::{Film, FilmTile};
use crate::gather::{FinalGather, GatherContext, GatherPoint, GatherStats};
use crate::material::Bsdf;
use crate::math::{Ray, Rgb, Vec2, Vec3};
use crate::photon::{PhotonMaps, PhotonSettings};
use crate::render::{Progress, RenderOutput, TILE, TileRect, cancelled, pixel_rng, tiles};
use crate::sampling::{Pcg32, hash_u64};
use crate::scene::{Filter, NO_LIGHT, Scene};
use rayon::prelude::*;
use std::time::Instant;

/// Shadow-ray policy (`transparent_shadows`, `shadow_depth`).
#[derive(Clone, Copy, Debug)]
pub struct Shadows {
    pub transparent: bool,
    pub depth: u32,
}

impl Shadows {
    pub fn from_settings(s: &PhotonSettings) -> Self {
        Shadows {
            transparent: s.transparent_shadows,
            depth: s.shadow_depth,
        }
    }
}

/// `ns` turned to the side of the geometric surface that `w` points to.
#[inline]
pub fn face_forward(ng: Vec3, ns: Vec3, w: Vec3) -> Vec3 {
    if ng.dot(w) >= 0.0 { ns } else { -ns }
}

/// What a shadow ray keeps of the light when it passes a surface (transparent shadows): null
/// surfaces and masked-out parts let it through, glass filters it by its transmittance (YafaRay's
/// "fake shadows"), anything else blocks it.
fn shadow_filter(scene: &Scene, hit: &Hit) -> Rgb {
    let m = &scene.materials[scene.triangles[hit.tri as usize].material as usize];
    let base = match &m.bsdf {
        Bsdf::Null => Rgb::ONE,
        Bsdf::Dielectric { transmit, .. } | Bsdf::ThinDielectric { transmit, .. } => *transmit,
        _ => Rgb::ZERO,
    };
    if m.opacity.is_some() {
        let a = m.opacity(&scene.images, scene.tri_uv(hit.tri, hit.b1, hit.b2));
        base * a + Rgb::splat(1.0 - a)
    } else {
        base
    }
}

/// Transmittance along a shadow ray: 0 or 1 with opaque shadows; with transparent ones the product
/// of the filters of the surfaces crossed, 0 beyond `depth` of them.
pub fn shadow_transmittance(sc: &SceneContext, ray: &Ray, shadows: &Shadows) -> Rgb {
    if !shadows.transparent {
        return if sc.accel.occluded(ray) {
            Rgb::ZERO
        } else {
            Rgb::ONE
        };
    }
    let mut hits = vec![];
    sc.accel.for_each_hit(ray, |h| hits.push(h));
    if hits.len() > shadows.depth as usize {
        return Rgb::ZERO;
    }
    let mut t = Rgb::ONE;
    for h in &hits {
        t *= shadow_filter(sc.scene, h);
        if t == Rgb::ZERO {
            break;
        }
    }
    t
}

/// Next-event estimation at `it`: one light picked by power, one shadow ray. With `mis`, the
/// result is weighted against BSDF sampling (the caller adds emitters its BSDF samples hit, with
/// the complementary weight); without, light sampling stands alone. The path tracer's
/// [`super::path::direct_light`] is this with MIS and opaque shadows.
pub fn nee(
    sc: &SceneContext,
    it: &Interaction,
    rng: &mut Pcg32,
    mis_w: bool,
    shadows: &Shadows,
) -> Rgb {
    let scene = sc.scene;
    let mat = it.material(scene);
    if mat.is_delta() || scene.lights.is_empty() {
        return Rgb::ZERO;
    }
    let (li, pick, _) = sc.light_dist.sample_discrete(rng.next_f32());
    let u = rng.next_2d();
    if pick <= 0.0 {
        return Rgb::ZERO;
    }
    let light = sc.light(li as u32);
    let Some(ls) = light.sample_li(scene, it.hit.p, u) else {
        return Rgb::ZERO;
    };
    if ls.le == Rgb::ZERO {
        return Rgb::ZERO;
    }
    let wi = it.frame.to_local(ls.wi);
    let f = mat.eval(&it.ctx, it.wo, wi);
    if f == Rgb::ZERO {
        return Rgb::ZERO;
    }
    let shadow = if ls.dist.is_finite() {
        Ray::spawn_to(it.hit.p, it.hit.ng, it.hit.p + ls.wi * ls.dist)
    } else {
        Ray::spawn(it.hit.p, it.hit.ng, ls.wi)
    };
    let tr = shadow_transmittance(sc, &shadow, shadows);
    if tr == Rgb::ZERO {
        return Rgb::ZERO;
    }
    let light_pdf = ls.pdf * pick;
    let w = if ls.delta || !mis_w {
        1.0
    } else {
        mis(light_pdf, mat.pdf(&it.ctx, it.wo, wi))
    };
    f * ls.le * tr * (w / light_pdf)
}

/// Direct light at a surface with a non-delta part: one light sample and one BSDF sample,
/// weighted against each other by multiple importance sampling (YafaRay's
/// `estimateOneDirectLight` for lights a ray can hit). The BSDF sample traces a ray of its own
/// to the emitter it meets: an emissive triangle, or the infinite lights where it escapes. Light
/// sampling alone is complete but leaves fireflies where little of a light's power reaches the
/// point (a sky seen through windows) and where a glossy lobe's peak meets a light: the living
/// room lit by its sky read relMSE 13 at 2 spp against Mitsuba (dev machine, 256×144), mostly
/// pixels a hundred times too bright.
pub fn direct_light(
    sc: &SceneContext,
    it: &Interaction,
    rng: &mut Pcg32,
    shadows: &Shadows,
) -> Rgb {
    nee(sc, it, rng, true, shadows) + bsdf_sampled_emission(sc, it, rng, shadows)
}

/// The BSDF-sampled half of [`direct_light`]: what a sampled direction sees of the lights, seen
/// through what the shadow policy lets a light-sample ray pass, MIS-weighted against light
/// sampling. Delta directions add nothing here: the eye path follows those itself.
fn bsdf_sampled_emission(
    sc: &SceneContext,
    it: &Interaction,
    rng: &mut Pcg32,
    shadows: &Shadows,
) -> Rgb {
    let scene = sc.scene;
    if scene.lights.is_empty() {
        return Rgb::ZERO;
    }
    let mat = it.material(scene);
    let u_lobe = rng.next_f32();
    let u = rng.next_2d();
    let Some(bs) = mat.sample(&it.ctx, it.wo, u_lobe, u) else {
        return Rgb::ZERO;
    };
    if bs.delta || bs.pdf.is_nan() || bs.pdf <= 0.0 {
        return Rgb::ZERO;
    }
    // No test of the geometric side here: the light sample has none, and MIS needs both
    // strategies to cover the same directions.
    let wi = it.frame.to_world(bs.wi);
    let mut ray = Ray::spawn(it.hit.p, it.hit.ng, wi);
    let mut tr = bs.weight;
    let mut crossed = 0u32;
    let mut l = Rgb::ZERO;
    loop {
        let Some(h) = sc.accel.intersect(&ray) else {
            return l + tr * sc.escaped(it.hit.p, wi, bs.pdf, false);
        };
        let hit = SurfaceHit::new(scene, &ray, &h);
        let tri = &scene.triangles[hit.tri as usize];
        if tri.light != NO_LIGHT {
            let light = sc.light(tri.light);
            let le = light.area_emission(scene, wi);
            let light_pdf = light.pdf_li(scene, it.hit.p, wi, hit.p) * sc.light_pick_pdf(tri.light);
            l += tr * le * mis(bs.pdf, light_pdf);
        }
        // Opaque shadows stop at any surface, transparent ones pass `depth` filters at most (an
        // emitter on a null, masked or glass surface too: the lights behind it show through).
        crossed += 1;
        if !shadows.transparent || crossed > shadows.depth {
            return l;
        }
        tr *= shadow_filter(scene, &h);
        if tr == Rgb::ZERO {
            return l;
        }
        ray = Ray::spawn(hit.p, hit.ng, wi);
    }
}

/// Reflection must stay on the incoming side of the geometric surface and transmission cross it
/// (shading normals can disagree); `d` is the incoming ray's direction.
fn keeps_side(it: &Interaction, wi_local: Vec3, wi: Vec3, d: Vec3) -> bool {
    let transmit = wi_local.z * it.wo.z < 0.0;
    ((wi.dot(it.hit.ng) * (-d).dot(it.hit.ng)) < 0.0) == transmit
}

/// Timings and counts of an eye pass.
#[derive(Clone, Debug, Default)]
pub struct EyeStats {
    pub seconds: f64,
    /// Wall time spent inside the gather strategy.
    pub gather_s: f64,
    pub camera_samples: u64,
    pub gather_points: u64,
    pub gather_rays: u64,
    pub lookups: u64,
    /// Tiles of each gathered slice, in order (their count is the slices').
    pub slice_tiles: Vec<usize>,
}

/// A slice's gather points, tile after tile.
fn gather_points_of(work: &[TileWork]) -> Vec<GatherPoint> {
    work.iter().flat_map(|w| w.points.iter().copied()).collect()
}

/// The photon integrator's eye pass over prebuilt maps.
pub struct PhotonIntegrator<'a> {
    pub sc: &'a SceneContext<'a>,
    pub maps: &'a PhotonMaps,
    pub settings: &'a PhotonSettings,
    pub gather: &'a FinalGather,
}

/// Camera samples per gather batch (bounds the memory of the recorded points: ~80 bytes each;
/// twice that while a GPU gathers one batch and the eye pass traces the next).
pub const BATCH_SAMPLES: usize = 1 << 18;

/// What one slice of tiles (eye pass and gather) should take: how long a Ctrl-C waits at most,
/// give or take one slice's misjudged cost.
pub const SLICE_SECONDS: f64 = 0.5;

/// How [`PhotonIntegrator::render_slices`] cuts a frame into slices of tiles.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Slicing {
    /// Each slice's gather runs beside the next slice's eye pass (a gather that leaves the
    /// host's cores idle), not after it.
    pub overlap: bool,
    /// Camera samples a slice holds at least (up to [`BATCH_SAMPLES`]), whatever it takes.
    pub min_samples: usize,
}

impl Slicing {
    /// A gather on the host's cores: slices in turn, paced by time from a tile per thread.
    pub const CPU: Slicing = Slicing {
        overlap: false,
        min_samples: 0,
    };
    /// A gather on GPUs: overlapped, and always whole batches. A GPU is filled only by launches
    /// of a hundred thousand work-items or more (an H100 holds 132 × 2048 threads), and slices
    /// paced to half a second hand it far fewer where points are costly: at the default
    /// threshold 1 and R = 16, a render of Sponza gathered 13 k points/s on an H200, where the
    /// bench's launches of 10⁶ points run at 128 k/s on an H100 (BENCHMARKS). A Ctrl-C then
    /// waits for the batch the device is gathering (at 13 k points/s, about 20 s).
    pub const GPU: Slicing = Slicing {
        overlap: true,
        min_samples: BATCH_SAMPLES,
    };
}

/// The next slice's tile count after `tiles` took `seconds`: sized to [`SLICE_SECONDS`] by that
/// rate, at most doubled (cheap tiles, e.g. sky, would otherwise announce a huge slice of
/// expensive ones) and never below `floor` (a tile per thread: fewer tiles than threads leave
/// cores idle, the rate measured then is too low, and the slices would stay that small).
pub fn next_slice(current: usize, tiles: usize, seconds: f64, floor: usize) -> usize {
    let by_rate = (tiles as f64 * SLICE_SECONDS / seconds.max(1e-6)) as usize;
    let floor = floor.max(1);
    by_rate.clamp(floor, (current.max(tiles) * 2).max(floor))
}

struct SampleRec {
    film: Vec2,
    l: Rgb,
    gp_start: u32,
    gp_count: u32,
}

struct TileWork {
    rect: TileRect,
    samples: Vec<SampleRec>,
    points: Vec<GatherPoint>,
    betas: Vec<Rgb>,
}

impl<'a> PhotonIntegrator<'a> {
    /// One camera path: returns the radiance it gathered directly and appends its gather points
    /// (with their throughputs) to `points`/`betas`.
    #[allow(clippy::too_many_arguments)]
    pub fn trace_eye(
        &self,
        mut ray: Ray,
        rng: &mut Pcg32,
        pixel: u32,
        sample: u32,
        seed: u64,
        points: &mut Vec<GatherPoint>,
        betas: &mut Vec<Rgb>,
    ) -> Rgb {
        let sc = self.sc;
        let scene = sc.scene;
        let s = self.settings;
        let maps = self.maps;
        let shadows = Shadows::from_settings(s);
        let mut l = Rgb::ZERO;
        let mut beta = Rgb::ONE;
        let mut depth = 0u32;
        let mut prev_p = ray.o;
        let mut prev_pdf = 0.0f32;
        let mut prev_delta = true;
        let mut hops = 0;
        let mut vertex = 0u64;
        loop {
            let Some(h) = sc.accel.intersect(&ray) else {
                l += beta * sc.escaped(prev_p, ray.d, prev_pdf, prev_delta);
                break;
            };
            let hit = SurfaceHit::new(scene, &ray, &h);
            if passes_through(scene, &hit, rng) {
                hops += 1;
                if hops > 256 {
                    break;
                }
                ray = Ray::spawn(hit.p, hit.ng, ray.d);
                // Opaque shadow rays do not see the lights behind a masked surface, so emitters
                // found past it are not covered by the previous vertex's NEE.
                if !s.transparent_shadows {
                    prev_delta = true;
                }
                continue;
            }
            let tri = &scene.triangles[hit.tri as usize];
            if tri.light != NO_LIGHT {
                let light = sc.light(tri.light);
                let le = light.area_emission(scene, ray.d);
                if le != Rgb::ZERO {
                    let w = if prev_delta {
                        1.0
                    } else {
                        mis(
                            prev_pdf,
                            light.pdf_li(scene, prev_p, ray.d, hit.p)
                                * sc.light_pick_pdf(tri.light),
                        )
                    };
                    l += beta * le * w;
                }
            }
            let it = Interaction::new(scene, &ray, hit);
            let mat = it.material(scene);
            let rho = mat.diffuse_reflectance(&it.ctx);
            let diffuse = rho.max_element() > 0.0 && (mat.two_sided || it.wo.z > 0.0);
            if diffuse {
                let n = face_forward(hit.ng, hit.ns_mesh, -ray.d);
                if s.show_map {
                    l += beta * maps.radiance_lookup(hit.p, n).unwrap_or(Rgb::ZERO);
                    break;
                }
                l += beta * direct_light(sc, &it, rng, &shadows);
                if s.caustics {
                    l += beta * maps.caustic_radiance(hit.p, n, rho);
                }
                if s.diffuse {
                    if s.final_gather {
                        points.push(GatherPoint {
                            p: hit.p,
                            ng: hit.ng,
                            ns: hit.ns,
                            wo_local: it.wo,
                            tri: hit.tri,
                            uv: hit.uv,
                            pixel,
                            sample,
                            seed: hash_u64(seed ^ hash_u64(vertex)),
                        });
                        betas.push(beta);
                    } else {
                        l += beta * maps.indirect_radiance(hit.p, n, rho);
                    }
                }
                vertex += 1;
                depth += 1;
                if depth >= s.raydepth {
                    break;
                }
                // Only the delta part goes on: the BSDF's own choice between its parts makes this
                // an unbiased estimate of it (non-delta choices end here; gathering covers them).
                let u_lobe = rng.next_f32();
                let u = rng.next_2d();
                let Some(bs) = mat.sample(&it.ctx, it.wo, u_lobe, u) else {
                    break;
                };
                if !bs.delta {
                    break;
                }
                let wi = it.frame.to_world(bs.wi);
                if !keeps_side(&it, bs.wi, wi, ray.d) {
                    break;
                }
                beta *= bs.weight;
                prev_delta = true;
                ray = Ray::spawn(hit.p, hit.ng, wi);
                if beta == Rgb::ZERO {
                    break;
                }
                continue;
            }
            // No diffuse part: glossy or specular recursion.
            if mat.lobe_count() > 0 {
                l += beta * nee(sc, &it, rng, true, &shadows);
            }
            vertex += 1;
            depth += 1;
            if depth >= s.raydepth {
                break;
            }
            let u_lobe = rng.next_f32();
            let u = rng.next_2d();
            let Some(bs) = mat.sample(&it.ctx, it.wo, u_lobe, u) else {
                break;
            };
            let wi = it.frame.to_world(bs.wi);
            if !keeps_side(&it, bs.wi, wi, ray.d) {
                break;
            }
            beta *= bs.weight;
            prev_p = hit.p;
            prev_pdf = bs.pdf;
            prev_delta = bs.delta;
            ray = Ray::spawn(hit.p, hit.ng, wi);
            if beta == Rgb::ZERO {
                break;
            }
        }
        l
    }

    fn trace_tile(&self, r: &TileRect, width: u32, height: u32, spp: u32, seed: u64) -> TileWork {
        let cam = &self.sc.scene.camera;
        let mut w = TileWork {
            rect: *r,
            samples: Vec::with_capacity((r.w * r.h * spp) as usize),
            points: vec![],
            betas: vec![],
        };
        for y in r.y0..r.y0 + r.h {
            for x in r.x0..r.x0 + r.w {
                let mut rng = pixel_rng(seed, width, x, y);
                let pixel = y * width + x;
                for s in 0..spp {
                    let film = Vec2::new(x as f32, y as f32) + rng.next_2d();
                    let ray = cam.generate_ray(film, width, height, rng.next_2d());
                    let start = w.points.len() as u32;
                    let sseed = hash_u64(seed ^ hash_u64(((pixel as u64) << 24) ^ s as u64));
                    let l =
                        self.trace_eye(ray, &mut rng, pixel, s, sseed, &mut w.points, &mut w.betas);
                    w.samples.push(SampleRec {
                        film,
                        l,
                        gp_start: start,
                        gp_count: w.points.len() as u32 - start,
                    });
                }
            }
        }
        w
    }

    /// The gather of one slice's points (none: nothing to do).
    /// `None`: a Ctrl-C stopped the gather part-way.
    fn gather_points(&self, gctx: &GatherContext, all: &[GatherPoint]) -> Option<Vec<Rgb>> {
        if all.is_empty() {
            Some(vec![])
        } else {
            self.gather.gather(gctx, all)
        }
    }

    /// The film tiles of a slice's tiles, their samples completed by `ind`: the gathered
    /// radiance of the slice's points in [`gather_points_of`]'s order.
    fn film_tiles(
        &self,
        work: &[TileWork],
        ind: &[Rgb],
        filter: &Filter,
        progress: &Progress,
    ) -> Vec<FilmTile> {
        let mut offsets = Vec::with_capacity(work.len());
        let mut o = 0usize;
        for w in work {
            offsets.push(o);
            o += w.points.len();
        }
        work.par_iter()
            .zip(offsets)
            .map(|(w, off)| {
                let r = &w.rect;
                let mut tile =
                    FilmTile::new(r.x0 as i32, r.y0 as i32, r.w as i32, r.h as i32, filter);
                for s in &w.samples {
                    let mut l = s.l;
                    for k in s.gp_start..s.gp_start + s.gp_count {
                        l += w.betas[k as usize] * ind[off + k as usize];
                    }
                    tile.add(s.film, l, filter);
                }
                progress.inc(1);
                tile
            })
            .collect()
    }

    /// Renders the frame: batches of tiles → gather points → strategy → film. A gather on GPUs
    /// leaves the cores idle while it waits: there, a slice's gather runs while the next
    /// slice's eye pass does ([`Self::render_slices`]). On the CPU (PoCL included) both would
    /// share the same cores, so the slices stay in turn.
    pub fn render(
        &self,
        width: u32,
        height: u32,
        filter: Filter,
        spp: u32,
        seed: u64,
        quiet: bool,
    ) -> (RenderOutput, EyeStats) {
        let slicing = if self.gather.runs_on_gpus() {
            Slicing::GPU
        } else {
            Slicing::CPU
        };
        self.render_slices(width, height, filter, spp, seed, quiet, slicing)
    }

    /// [`Self::render`], with each slice's gather run beside the next slice's eye pass
    /// (`slicing.overlap`; `rayon::join` in the current pool, so `--threads` holds, the gather's
    /// thread waiting on the device among them) or after it. The image is the same either way:
    /// gather results depend on each point alone, and slices merge in tile order.
    #[allow(clippy::too_many_arguments)]
    pub fn render_slices(
        &self,
        width: u32,
        height: u32,
        filter: Filter,
        spp: u32,
        seed: u64,
        quiet: bool,
        slicing: Slicing,
    ) -> (RenderOutput, EyeStats) {
        let mut overlap = slicing.overlap;
        let start = Instant::now();
        let rects = tiles(width, height);
        let per_tile = (TILE * TILE * spp.max(1)) as usize;
        let tiles_per_batch = (BATCH_SAMPLES / per_tile).max(1);
        let progress = Progress::new("render", rects.len() as u64, quiet);
        let stats = GatherStats::default();
        let gctx = GatherContext {
            sc: self.sc,
            maps: self.maps,
            settings: self.settings,
            stats: &stats,
        };
        let mut eye = EyeStats::default();
        // Merged batch by batch, in tile order: a large film is not held twice over as tiles.
        let mut film = Film::new(width, height, filter);
        let mut tiles_done = 0usize;
        // Tiles go through the eye pass and the gather in slices paced to about
        // SLICE_SECONDS each, so that a Ctrl-C is honoured within a slice: a whole batch can
        // take minutes on an OpenCL CPU device. GPUs get whole batches ([`Slicing::GPU`]).
        // Gather results depend on each point alone, so the slicing does not change the image.
        let threads = rayon::current_num_threads();
        let mut floor = threads
            .max(slicing.min_samples.div_ceil(per_tile))
            .min(tiles_per_batch);
        let mut slice = floor;
        let mut failed_over = false;
        let mut next = 0usize;
        // Overlapped, the slice time below is the longer of this eye pass and the previous
        // slice's gather, and a Ctrl-C waits for both.
        let mut pending: Option<Vec<TileWork>> = None;
        loop {
            let stop = cancelled();
            if stop {
                // The slice traced but not yet gathered is dropped (its tiles are missing from
                // the partial image): on a GPU its gather is a whole batch, and a Ctrl-C would
                // wait for it after the one in flight.
                pending = None;
            }
            if !failed_over && self.gather.device_failed() {
                // The GPU failed and the CPU gathers from now on: slices paced for it again, in
                // turn, from a tile per thread. The slice traced for the GPU is gathered first,
                // whole (a Ctrl-C stops the CPU gather part-way).
                failed_over = true;
                overlap = false;
                floor = threads.min(tiles_per_batch);
                slice = floor;
            }
            // Slices in turn, and one traced for the overlap still waits: gather it alone.
            let flush = !overlap && pending.is_some();
            let batch = if stop || flush || next >= rects.len() {
                &rects[..0]
            } else {
                let b = &rects[next..(next + slice).min(rects.len())];
                next += b.len();
                b
            };
            if batch.is_empty() && pending.is_none() {
                break;
            }
            let t_slice = Instant::now();
            let eye_pass = || -> Vec<TileWork> {
                batch
                    .par_iter()
                    .map(|r| self.trace_tile(r, width, height, spp, seed))
                    .collect()
            };
            let gather_pending = |p: Option<Vec<TileWork>>| {
                p.map(|work| {
                    let tg = Instant::now();
                    let ind = self.gather_points(&gctx, &gather_points_of(&work));
                    (work, ind, tg.elapsed().as_secs_f64())
                })
            };
            let (work, gathered) = if overlap {
                let p = pending.take();
                let (g, w) = rayon::join(|| gather_pending(p), eye_pass);
                (w, g)
            } else if flush {
                (vec![], gather_pending(pending.take()))
            } else {
                (vec![], gather_pending(Some(eye_pass())))
            };
            // A gather a Ctrl-C stopped part-way gives nothing: its slice is dropped, as one not
            // yet gathered is.
            if let Some((done, Some(ind), secs)) = gathered {
                eye.gather_s += secs;
                eye.slice_tiles.push(done.len());
                eye.camera_samples += done.iter().map(|w| w.samples.len() as u64).sum::<u64>();
                for t in &self.film_tiles(&done, &ind, &filter, &progress) {
                    film.merge(t);
                }
                tiles_done += done.len();
            }
            if !work.is_empty() {
                pending = Some(work);
            }
            if !batch.is_empty() {
                slice = next_slice(slice, batch.len(), t_slice.elapsed().as_secs_f64(), floor)
                    .min(tiles_per_batch);
            }
        }
        progress.finish();
        eye.seconds = start.elapsed().as_secs_f64();
        eye.gather_points = GatherStats::get(&stats.points);
        eye.gather_rays = GatherStats::get(&stats.rays);
        eye.lookups = GatherStats::get(&stats.lookups);
        let out = RenderOutput {
            film,
            tiles_done,
            tiles_total: rects.len(),
            seconds: eye.seconds,
            samples: eye.camera_samples,
        };
        (out, eye)
    }
}
