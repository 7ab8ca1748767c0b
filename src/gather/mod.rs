//! Final-gather strategies. The photon integrator's eye pass records *gather points* (first hits
//! on surfaces with a diffuse component, and the later ones reached through specular parts), then
//! asks a strategy for the indirect light at a whole batch of them at once, so that a strategy can
//! spread the batch over threads or devices.
//!
//! Contract of [`FinalGather::gather`]: for each point, the radiance reflected towards `wo` by the
//! material's non-delta lobes from *indirect* light, `∫ f(wo, wi) · L_ind(wi) · |cos θi| dwi`
//! (the BSDF already applied). Indirect means: light sources seen straight from the point are left
//! out (the eye pass's light-sampling estimate covers them, without MIS weighting), and so is light
//! that reaches the point from a light through specular or glossy bounces only when the caustic
//! map is on (the eye pass adds the caustic estimate). Results are deterministic functions of the
//! points (seeded by [`GatherPoint::seed`]), whatever the thread count.

pub mod micro;
pub mod raytrace;

use crate::error::Result;
use crate::integrator::SceneContext;
use crate::math::{Rgb, Vec2, Vec3};
use crate::photon::{GatherMethod, PhotonMaps, PhotonSettings};
pub use raytrace::RayTracedGather;
use std::sync::atomic::{AtomicU64, Ordering};

/// A point whose indirect light a strategy computes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GatherPoint {
    pub p: Vec3,
    /// Geometric normal (by winding, not flipped towards the viewer).
    pub ng: Vec3,
    /// Shading normal, on the side of `ng`; the local frame is `Frame::from_normal(ns)`.
    pub ns: Vec3,
    /// Direction towards the viewer in that local frame.
    pub wo_local: Vec3,
    pub tri: u32,
    pub uv: Vec2,
    /// Film pixel (`y · width + x`) and sample index within it: for debugging views.
    pub pixel: u32,
    pub sample: u32,
    /// Seed of the point's random numbers (from render seed, pixel, sample and path vertex).
    pub seed: u64,
}

/// Counters the strategies update (summed over batches).
#[derive(Debug, Default)]
pub struct GatherStats {
    pub points: AtomicU64,
    /// Rays traced by the ray-traced strategy.
    pub rays: AtomicU64,
    /// Radiance-map lookups.
    pub lookups: AtomicU64,
}

impl GatherStats {
    pub fn get(c: &AtomicU64) -> u64 {
        c.load(Ordering::Relaxed)
    }
}

/// What a strategy reads.
pub struct GatherContext<'a> {
    pub sc: &'a SceneContext<'a>,
    pub maps: &'a PhotonMaps,
    pub settings: &'a PhotonSettings,
    pub stats: &'a GatherStats,
}

/// The closed set of strategies.
pub enum FinalGather {
    RayTraced(RayTracedGather),
    /// Microrendering, on the CPU or in OpenCL (see [`micro::Backend`]).
    Micro(Box<micro::MicroGather>),
}

impl FinalGather {
    /// The strategy `settings.final_gather_method` names, built for `scene` lit by `maps`
    /// (microrendering builds its point hierarchy here). Fallback notes go to `warnings`.
    pub fn new(
        s: &PhotonSettings,
        sc: &SceneContext,
        maps: &PhotonMaps,
        warnings: &mut Vec<String>,
    ) -> Result<Self> {
        match s.final_gather_method {
            GatherMethod::RayTrace => Ok(FinalGather::RayTraced(RayTracedGather::new(s))),
            // Nothing gathers: the hierarchy (a minute or more at 10⁶ points) is not built.
            GatherMethod::Micro if !s.final_gather => {
                warnings.push(
                    "final_gather=false: the micro gather's point hierarchy is not built".into(),
                );
                Ok(FinalGather::RayTraced(RayTracedGather::new(s)))
            }
            GatherMethod::Micro => {
                let stats = GatherStats::default();
                let ctx = GatherContext {
                    sc,
                    maps,
                    settings: s,
                    stats: &stats,
                };
                Ok(FinalGather::Micro(Box::new(micro::MicroGather::new(
                    &ctx, None, warnings,
                )?)))
            }
        }
    }

    pub fn name(&self) -> String {
        match self {
            FinalGather::RayTraced(_) => "raytrace".into(),
            FinalGather::Micro(m) => m.name(),
        }
    }

    /// Whether the gather runs on GPUs only, leaving the host's cores free meanwhile (an OpenCL
    /// CPU device such as PoCL shares them).
    pub fn runs_on_gpus(&self) -> bool {
        match self {
            FinalGather::Micro(m) => match &m.backend {
                micro::Backend::OpenCl(g) => g.lock().is_ok_and(|g| g.all_gpus()),
                micro::Backend::Cpu => false,
            },
            FinalGather::RayTraced(_) => false,
        }
    }

    /// Whether a device gather failed mid-render and the CPU gathers the rest of the run.
    pub fn device_failed(&self) -> bool {
        match self {
            FinalGather::Micro(m) => m.device_failed(),
            FinalGather::RayTraced(_) => false,
        }
    }

    /// Indirect radiance towards `wo` for every point (see the module comment), in order; `None`
    /// when a Ctrl-C stopped the gather part-way (the points' tiles are lost).
    pub fn gather(&self, ctx: &GatherContext, points: &[GatherPoint]) -> Option<Vec<Rgb>> {
        let out = match self {
            FinalGather::RayTraced(g) => g.gather(ctx, points),
            FinalGather::Micro(g) => g.gather(ctx, points),
        }?;
        ctx.stats
            .points
            .fetch_add(points.len() as u64, Ordering::Relaxed);
        Some(out)
    }
}
