//! The microrendering final gather strategies: the point hierarchy lit from the photon maps, then
//! one micro-buffer per gather point and lobe, rendered by the pure-Rust traversal (rayon) or by
//! the OpenCL kernels (GPU, or an OpenCL CPU device such as PoCL).

use super::raytrace::RayTracedGather;
use super::{GatherContext, GatherPoint};
use crate::cl::micro::{Mapping, MicroGatherCl};
use crate::cl::{ClError, DeviceChoice};
use crate::error::{Error, Result};
use crate::material::BsdfCtx;
use crate::math::{Rgb, Vec3};
use crate::micro::buffer::TraversalStats;
use crate::micro::hierarchy::{Hierarchy, LeafShade};
use crate::micro::points::{PointParams, SurfacePoint};
use crate::micro::task::make_tasks;
use crate::micro::{MicroParams, MicroQuery, accumulate, gather_tasks};
use crate::params::Params;
use crate::sampling::{Pcg32, hash_u64};
use crate::scene::Scene;
use std::sync::Mutex;

/// The microrendering parameters of the photon integrator (`micro_*`, `device`, `cl_*`).
#[derive(Clone, Debug, PartialEq)]
pub struct MicroSettings {
    pub params: MicroParams,
    pub device: DeviceChoice,
    pub cl_device: Option<usize>,
    pub mapping: Mapping,
}

impl Default for MicroSettings {
    fn default() -> Self {
        MicroSettings {
            params: MicroParams::default(),
            device: DeviceChoice::Auto,
            cl_device: None,
            mapping: Mapping::WorkItem,
        }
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
        };
        let cl = p.get_i64("cl_device");
        Ok(MicroSettings {
            params: MicroParams {
                points,
                resolution: p.get_i64("micro_resolution") as u32,
                threshold: p.get_f32("micro_threshold"),
            },
            device: p.get_str("device").parse().map_err(Error::Param)?,
            cl_device: (cl >= 0).then_some(cl as usize),
            mapping: p.get_str("cl_mapping").parse().map_err(Error::Param)?,
        })
    }
}

/// Leaf shading: outgoing radiance on each side a disc shows (the back of a one-sided surface is
/// black). Diffuse surfaces give `ρ/π · E` from the photon maps, read as the ray-traced gather
/// reads it at its hits ([`PhotonMaps::gathered_radiance`]: the radiance map, else the density
/// estimate), along the point's shading normal as the ray-traced gather's lookups go. Density
/// estimates at the discs were 4–5 % darker in Sponza than the radiance map at the same places,
/// and lookups along the faceted geometric normal failed the map's normal test on smooth-shaded
/// geometry: each made the two gathers disagree (Sponza's micro gather read 0.974 / 0.963 of the
/// ray-traced one at R = 8 / 16 before the second fix, 0.997 / 0.987 after, dev machine, 3·10⁵
/// points). Surfaces without a diffuse part (metal, mirror, glass) take the light that
/// ray-traced gather paths carry on from them, averaged over viewers
/// ([`RayTracedGather::mean_leaving_radiance`](super::raytrace::RayTracedGather::mean_leaving_radiance),
/// [`LEAF_VIEWS`] paths).
pub fn shade_from_photons(ctx: &GatherContext, p: &SurfacePoint) -> LeafShade {
    let scene = ctx.sc.scene;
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
        if rho.max_element() > 0.0 {
            let n = if back { -p.ns } else { p.ns };
            return ctx.maps.gathered_radiance(p.p, n, rho);
        }
        let bits = p.p.to_array().map(|x| x.to_bits() as u64);
        let seed = hash_u64(bits[0] ^ hash_u64(bits[1] ^ hash_u64(bits[2] ^ p.tri as u64)));
        let mut rng = Pcg32::new(seed, back as u64);
        let gather = RayTracedGather::new(ctx.settings);
        gather.mean_leaving_radiance(ctx, p.p, p.n, p.ns, m, &bctx, back, LEAF_VIEWS, &mut rng)
    };
    LeafShade {
        front: side(false),
        back: side(true),
        two_sided: m.two_sided,
    }
}

/// Gather paths per side of a leaf without a diffuse part (see [`shade_from_photons`]).
pub const LEAF_VIEWS: u32 = 16;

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
        let t0 = std::time::Instant::now();
        let hierarchy = match hierarchy {
            Some(h) => h,
            None => crate::micro::build_hierarchy(scene, &settings.params.points, |p| {
                shade_from_photons(ctx, p)
            }),
        };
        let build_seconds = t0.elapsed().as_secs_f64();
        let backend = match settings.device {
            DeviceChoice::Cpu => Backend::Cpu,
            choice => match Self::open_cl(scene, &hierarchy, settings, choice) {
                Ok(g) => Backend::OpenCl(Mutex::new(g)),
                Err(e) if choice == DeviceChoice::Auto && settings.cl_device.is_none() => {
                    warnings.push(format!(
                        "OpenCL micro gather unavailable ({e}); using the CPU micro gather"
                    ));
                    Backend::Cpu
                }
                Err(e) => {
                    return Err(Error::Other(format!(
                        "OpenCL micro gather ({:?}): {e}",
                        choice
                    )));
                }
            },
        };
        Ok(MicroGather {
            hierarchy,
            settings: settings.clone(),
            backend,
            build_seconds,
            stats: Mutex::new(TraversalStats::default()),
        })
    }

    fn open_cl(
        scene: &Scene,
        h: &Hierarchy,
        s: &MicroSettings,
        choice: DeviceChoice,
    ) -> std::result::Result<MicroGatherCl, ClError> {
        let devices = crate::cl::select(choice, s.cl_device)?;
        MicroGatherCl::new(devices, &scene.materials, h, &s.params, s.mapping, None)
    }

    pub fn name(&self) -> String {
        match &self.backend {
            Backend::Cpu => "micro (CPU)".into(),
            Backend::OpenCl(g) => format!(
                "micro (OpenCL: {})",
                g.lock()
                    .map(|g| g.device_names().join(", "))
                    .unwrap_or_default()
            ),
        }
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

    pub fn gather(&self, ctx: &GatherContext, points: &[GatherPoint]) -> Vec<Rgb> {
        let scene = ctx.sc.scene;
        let queries = Self::queries(scene, points);
        let tasks = make_tasks(scene, &queries);
        // Light that escapes is sampled by next-event estimation at the gather point already, so
        // empty pixels add nothing (they would count the background twice).
        let background = |_: Vec3| Rgb::ZERO;
        let sums = match &self.backend {
            Backend::Cpu => {
                let (sums, st) = gather_tasks(
                    &self.hierarchy,
                    scene,
                    &tasks,
                    &self.settings.params,
                    &background,
                );
                if let Ok(mut s) = self.stats.lock() {
                    s.add(&st);
                }
                sums
            }
            Backend::OpenCl(g) => {
                let mut g = g.lock().unwrap_or_else(|e| e.into_inner());
                match g.gather_tasks(&tasks) {
                    Ok(s) => s,
                    Err(e) => {
                        // A device failure mid-render must not lose the frame: finish on the CPU.
                        eprintln!(
                            "warning: OpenCL gather failed ({e}); this batch runs on the CPU"
                        );
                        gather_tasks(
                            &self.hierarchy,
                            scene,
                            &tasks,
                            &self.settings.params,
                            &background,
                        )
                        .0
                    }
                }
            }
        };
        accumulate(points.len(), &tasks, &sums)
    }
}
