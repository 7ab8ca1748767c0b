//! The microrendering final gather strategies: the point hierarchy lit from the photon maps, then
//! one micro-buffer per gather point and lobe, rendered by the pure-Rust traversal (rayon) or by
//! the OpenCL kernels (GPU, or an OpenCL CPU device such as PoCL).

use super::raytrace::RayTracedGather;
use super::{GatherContext, GatherPoint};
use crate::accel::{Hit, SurfaceHit};
use crate::cl::micro::{CompiledMicroCl, Mapping, MicroGatherCl};
use crate::cl::{ClError, DeviceChoice};
use crate::error::{Error, Result};
use crate::integrator::Interaction;
use crate::material::{BsdfCtx, Material};
use crate::math::{Ray, Rgb, Vec3};
use crate::micro::buffer::TraversalStats;
use crate::micro::hierarchy::{Hierarchy, LeafShade};
use crate::micro::points::{PointParams, SurfacePoint};
use crate::micro::task::make_tasks;
use crate::micro::{MicroParams, MicroQuery, accumulate, gather_tasks_until};
use crate::params::Params;
use crate::sampling::{Pcg32, hash_u64};
use crate::scene::Scene;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

/// The microrendering parameters of the photon integrator (`micro_*`, `device`, `cl_*`).
#[derive(Clone, Debug, PartialEq)]
pub struct MicroSettings {
    pub params: MicroParams,
    /// Light samples and gather rays per diffuse leaf side; 0: leaves read the photon maps.
    pub leaf_rays: u32,
    pub device: DeviceChoice,
    pub cl_device: Option<usize>,
    pub mapping: Mapping,
}

impl Default for MicroSettings {
    /// The parameter table's defaults (one source of truth with `--param`).
    fn default() -> Self {
        crate::photon::PhotonSettings::default().micro
    }
}

impl MicroSettings {
    pub fn from_params(p: &Params) -> Result<Self> {
        let density = p.get_f32("micro_density");
        let points = PointParams {
            points: p.get_i64("micro_points") as usize,
            density: (density > 0.0).then_some(density),
            candidates: p.get_i64("micro_candidates") as u32,
            radius_factor: p.get_f32("micro_radius_factor"),
            seed: 0,
            cover_masks: p.get_bool("micro_cover_masks"),
        };
        let cl = p.get_i64("cl_device");
        let device: DeviceChoice = p.get_str("device").parse().map_err(Error::Param)?;
        if device == DeviceChoice::Cpu && cl >= 0 {
            // The Rust gather uses no OpenCL device: the two settings contradict.
            return Err(Error::Param(format!(
                "cl_device {cl} names an OpenCL device, but device=cpu runs the Rust gather"
            )));
        }
        Ok(MicroSettings {
            params: MicroParams {
                points,
                resolution: p.get_i64("micro_resolution") as u32,
                threshold: p.get_f32("micro_threshold"),
            },
            leaf_rays: p.get_i64("micro_leaf_rays") as u32,
            device,
            cl_device: (cl >= 0).then_some(cl as usize),
            mapping: p.get_str("cl_mapping").parse().map_err(Error::Param)?,
        })
    }
}

/// Leaf shading: outgoing radiance on each side a disc shows (the back of a one-sided surface is
/// black). Diffuse surfaces give `ρ/π · E`. With `leaf_rays` > 0 (`micro_leaf_rays`, default
/// 8), E is gathered at the leaf as the ray-traced gather lights a close hit
/// ([`RayTracedGather::diffuse_leaving_radiance`](super::raytrace::RayTracedGather::diffuse_leaving_radiance)):
/// the radiance map read at every leaf put its corner blotches and its blur of bright patches
/// into every gather point, where the ray-traced gather follows hits closer than
/// `fg_min_pathlen` on (the living room's micro gather read 1.25 of it, BENCHMARKS 2026-12-17).
/// With 0, E comes from the photon maps, read as the ray-traced gather
/// reads it at its far hits ([`PhotonMaps::gathered_radiance`]: the radiance map, else the density
/// estimate), along the point's shading normal as the ray-traced gather's lookups go. Density
/// estimates at the discs were 4–5 % darker in Sponza than the radiance map at the same places,
/// and lookups along the faceted geometric normal failed the map's normal test on smooth-shaded
/// geometry: each made the two gathers disagree (Sponza's micro gather read 0.974 / 0.963 of the
/// ray-traced one at R = 8 / 16 before the second fix, 0.997 / 0.987 after, dev machine, 3·10⁵
/// points). Surfaces without a diffuse part (metal, mirror, glass) take the light that
/// ray-traced gather paths carry on from them, averaged over viewers
/// ([`RayTracedGather::mean_leaving_radiance`](super::raytrace::RayTracedGather::mean_leaving_radiance),
/// [`LEAF_VIEWS`] paths).
pub fn shade_leaf(ctx: &GatherContext, p: &SurfacePoint, leaf_rays: u32) -> LeafShade {
    let scene = ctx.sc.scene;
    if crate::render::cancelled() {
        // Ctrl-C: the rest of the build is skipped (its image is not rendered, its cache not
        // written), so that the partial image comes at once, not after the build.
        return LeafShade {
            front: Rgb::ZERO,
            back: Rgb::ZERO,
            two_sided: false,
        };
    }
    let m = &scene.materials[scene.triangles[p.tri as usize].material as usize];
    let bctx = BsdfCtx {
        images: &scene.images,
        uv: p.uv,
    };
    let rho = m.diffuse_reflectance(&bctx);
    let side = |back: bool| {
        if back && !m.two_sided {
            return Rgb::ZERO;
        }
        let bits = p.p.to_array().map(|x| x.to_bits() as u64);
        let seed = hash_u64(bits[0] ^ hash_u64(bits[1] ^ hash_u64(bits[2] ^ p.tri as u64)));
        let mut rng = Pcg32::new(seed, back as u64);
        let gather = RayTracedGather::new(ctx.settings);
        if rho.max_element() > 0.0 {
            if leaf_rays == 0 {
                let n = if back { -p.ns } else { p.ns };
                return ctx.maps.gathered_radiance(p.p, n, rho);
            }
            let white = Material::diffuse("leaf", Rgb::ONE);
            let it = leaf_interaction(scene, p, back, &white);
            return gather.diffuse_leaving_radiance(ctx, &it, rho, leaf_rays, &mut rng);
        }
        gather.mean_leaving_radiance(ctx, p.p, p.n, p.ns, m, &bctx, back, LEAF_VIEWS, &mut rng)
    };
    LeafShade {
        front: side(false),
        back: side(true),
        two_sided: m.two_sided,
    }
}

/// The surface at leaf `p` seen from its front (or, `back`, its back) along the normal, with
/// `stand_in` as its material.
fn leaf_interaction<'a>(
    scene: &'a Scene,
    p: &SurfacePoint,
    back: bool,
    stand_in: &'a Material,
) -> Interaction<'a> {
    let [a, b, c] = scene.tri_vertices(p.tri);
    // Barycentrics of p in its triangle, for the interpolated normal and UV.
    let (e1, e2, d) = (b - a, c - a, p.p - a);
    let (d11, d12, d22) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
    let (d1, d2) = (d.dot(e1), d.dot(e2));
    let det = (d11 * d22 - d12 * d12).max(1e-30);
    let (b1, b2) = ((d22 * d1 - d12 * d2) / det, (d11 * d2 - d12 * d1) / det);
    let side = if back { -p.n } else { p.n };
    let ray = Ray::new(p.p + side, -side);
    let mut hit = SurfaceHit::new(
        scene,
        &ray,
        &Hit {
            t: 1.0,
            tri: p.tri,
            b1,
            b2,
        },
    );
    hit.p = p.p;
    if hit.ng.dot(side) < 0.0 {
        hit.ng = -hit.ng;
        hit.ns = -hit.ns;
        hit.ns_mesh = -hit.ns_mesh;
    }
    let mut it = Interaction::new(scene, &ray, hit);
    it.stand_in = Some(stand_in);
    it
}

/// Gather paths per side of a leaf without a diffuse part (see [`shade_leaf`]).
pub const LEAF_VIEWS: u32 = 16;

/// An OpenCL failure before the gather starts: with `device=auto` (no device named) a warning,
/// and the CPU gather goes on; with an explicit device, the error.
fn cl_unavailable(settings: &MicroSettings, e: ClError, warnings: &mut Vec<String>) -> Result<()> {
    if settings.device == DeviceChoice::Auto && settings.cl_device.is_none() {
        warnings.push(format!(
            "OpenCL micro gather unavailable ({e}); using the CPU micro gather"
        ));
        Ok(())
    } else {
        Err(Error::Other(format!(
            "OpenCL micro gather (--device {}): {e}",
            settings.device
        )))
    }
}

pub enum Backend {
    Cpu,
    OpenCl(Mutex<MicroGatherCl>),
}

pub struct MicroGather {
    pub hierarchy: Hierarchy,
    pub settings: MicroSettings,
    pub backend: Backend,
    pub build_seconds: f64,
    pub stats: Mutex<TraversalStats>,
    /// The OpenCL gather failed mid-render: the CPU gathers from then on (see [`Self::gather`]).
    device_failed: AtomicBool,
}

impl MicroGather {
    /// Builds the hierarchy and opens the device the settings ask for. With `device = auto`, an
    /// OpenCL failure (no runtime, no device, a material without snippet, a failed build, too
    /// little memory) falls back to the CPU strategy with a warning; an explicit device errors.
    pub fn new(
        ctx: &GatherContext,
        hierarchy: Option<Hierarchy>,
        warnings: &mut Vec<String>,
    ) -> Result<Self> {
        let (scene, settings) = (ctx.sc.scene, &ctx.settings.micro);
        let choice = settings.device;
        let mut unavailable = |e: ClError| cl_unavailable(settings, e, warnings);
        // Devices and program first: a kernel that does not build must not cost the hierarchy
        // build before it (a minute for 10⁶ points on 2 cores), nor, with an explicit device,
        // be found only after it.
        let compiled = match choice {
            DeviceChoice::Cpu => None,
            _ => match Self::compile_cl(scene, settings, choice) {
                Ok(c) => Some(c),
                Err(e) => {
                    unavailable(e)?;
                    None
                }
            },
        };
        let t0 = std::time::Instant::now();
        let hierarchy = match hierarchy {
            Some(h) => h,
            None => {
                crate::micro::check_point_budget(scene, &settings.params.points)?;
                crate::micro::build_hierarchy(scene, &settings.params.points, |p| {
                    shade_leaf(ctx, p, settings.leaf_rays)
                })
            }
        };
        let build_seconds = t0.elapsed().as_secs_f64();
        let backend = match compiled.map(|c| c.upload(&hierarchy)) {
            None => Backend::Cpu,
            Some(Ok(g)) => Backend::OpenCl(Mutex::new(g)),
            Some(Err(e)) => {
                unavailable(e)?;
                Backend::Cpu
            }
        };
        Ok(MicroGather {
            hierarchy,
            settings: settings.clone(),
            backend,
            build_seconds,
            stats: Mutex::new(TraversalStats::default()),
            device_failed: AtomicBool::new(false),
        })
    }

    /// Whether [`relight`](Self::relight) serves `settings` (the micro settings of a frame
    /// whose lights alone changed): the points, the tree and the device are theirs.
    pub fn can_relight(&self, settings: &MicroSettings) -> bool {
        self.settings == *settings
    }

    /// Lights the hierarchy anew from `ctx`, whose maps were shot for new lights on the same
    /// geometry and materials: the leaves are shaded again and the inner nodes averaged again,
    /// while the points, the tree and the cover masks stay. Those are most of a build whose
    /// leaves read the photon maps (`micro_leaf_rays=0`: Sponza's 3·10⁵ points, 3.1–3.7 s → 0.9–1.3 s
    /// on 2 cores) and little of one with 8 leaf rays, whose gathers are the rest (18 s → 16–18 s).
    /// OpenCL devices get the new nodes; where that fails, `device=auto` goes on on the CPU with
    /// a warning. Node for node what [`MicroGather::new`] would build for that frame: each leaf's
    /// rays are seeded by its position, not by its place in the order.
    pub fn relight(&mut self, ctx: &GatherContext, warnings: &mut Vec<String>) -> Result<()> {
        let t0 = std::time::Instant::now();
        let leaf_rays = self.settings.leaf_rays;
        let shade = crate::micro::hierarchy::shade_points(&self.hierarchy.points, |p| {
            shade_leaf(ctx, p, leaf_rays)
        });
        self.hierarchy.relight(&shade);
        self.build_seconds = t0.elapsed().as_secs_f64();
        // A device that failed is not used again: nothing to upload to it.
        let Backend::OpenCl(g) = &self.backend else {
            return Ok(());
        };
        if self.device_failed() {
            return Ok(());
        }
        let replaced = match g.lock() {
            Ok(mut g) => g.replace_nodes(&self.hierarchy),
            Err(_) => Err(ClError::Memory(
                "the OpenCL gather's lock is poisoned".into(),
            )),
        };
        if let Err(e) = replaced {
            cl_unavailable(&self.settings, e, warnings)?;
            self.backend = Backend::Cpu;
        }
        Ok(())
    }

    fn compile_cl(
        scene: &Scene,
        s: &MicroSettings,
        choice: DeviceChoice,
    ) -> std::result::Result<CompiledMicroCl, ClError> {
        let devices = crate::cl::select(choice, s.cl_device)?;
        MicroGatherCl::compile(devices, &scene.materials, &s.params, s.mapping, None)
    }

    pub fn name(&self) -> String {
        match &self.backend {
            Backend::Cpu => "micro (CPU)".into(),
            Backend::OpenCl(g) => {
                let (all, working) = g
                    .lock()
                    .map(|g| (g.device_names(), g.working_device_names()))
                    .unwrap_or_default();
                if self.device_failed() {
                    format!("micro (CPU, after OpenCL on {} failed)", all.join(", "))
                } else if working.len() < all.len() {
                    format!(
                        "micro (OpenCL: {}, after others failed)",
                        working.join(", ")
                    )
                } else {
                    format!("micro (OpenCL: {})", all.join(", "))
                }
            }
        }
    }

    /// Whether the OpenCL gather failed during a gather, so that the CPU gathers the rest of the
    /// run: the render then paces its slices for the CPU again.
    pub fn device_failed(&self) -> bool {
        self.device_failed.load(Ordering::Relaxed)
    }

    pub fn queries(scene: &Scene, points: &[GatherPoint]) -> Vec<MicroQuery> {
        points
            .iter()
            .map(|g| MicroQuery {
                p: g.p,
                ng: g.ng,
                ns: g.ns,
                wo: g.wo_local,
                material: scene.triangles[g.tri as usize].material,
                uv: g.uv,
                seed: g.seed,
            })
            .collect()
    }

    /// The gathered light of `points`, in order; `None` when a Ctrl-C stopped the CPU gather
    /// part-way.
    pub fn gather(&self, ctx: &GatherContext, points: &[GatherPoint]) -> Option<Vec<Rgb>> {
        let scene = ctx.sc.scene;
        let queries = Self::queries(scene, points);
        let tasks = make_tasks(scene, &queries);
        // Light that escapes is sampled by next-event estimation at the gather point already, so
        // empty pixels add nothing (they would count the background twice).
        let background = |_: Vec3| Rgb::ZERO;
        let on_cpu = || -> Option<Vec<Rgb>> {
            // A Ctrl-C is looked at between chunks of 128 tasks (a few milliseconds to a tenth
            // of a second each on a core): at a tile per thread and 64 spp, one slice's gather
            // took seconds on 2 cores.
            let (sums, stats) = gather_tasks_until(
                &self.hierarchy,
                scene,
                &tasks,
                &self.settings.params,
                &background,
                &crate::render::cancelled,
            )?;
            if let Ok(mut s) = self.stats.lock() {
                s.add(&stats);
            }
            Some(sums)
        };
        let sums = match &self.backend {
            Backend::OpenCl(g) if !self.device_failed() => {
                let mut g = g.lock().unwrap_or_else(|e| e.into_inner());
                match g.gather_tasks(&tasks) {
                    Ok(s) => Some(s),
                    Err(e) => {
                        // A device failure mid-render must not lose the frame: the CPU gathers
                        // this batch and every later one of this gather (the frames that reuse
                        // it included; a new hierarchy opens the device anew). A device that
                        // failed once is not tried again, batch after batch: on the CPU each
                        // whole GPU-sized batch can take a minute.
                        if !self.device_failed.swap(true, Ordering::Relaxed) {
                            eprintln!(
                                "warning: OpenCL gather failed ({e}); the CPU gathers the rest of this hierarchy's batches"
                            );
                        }
                        drop(g);
                        on_cpu()
                    }
                }
            }
            _ => on_cpu(),
        };
        sums.map(|sums| accumulate(points.len(), &tasks, &sums))
    }
}
