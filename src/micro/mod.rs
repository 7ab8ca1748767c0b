//! Microrendering final gather (CPU): surface points → discs → implicit BSP hierarchy with
//! bounding spheres, normal cones and per-side radiance → one importance-warped micro-buffer per
//! gather point and lobe → the buffer's sum is the reflected indirect radiance.

pub mod buffer;
pub mod hierarchy;
pub mod points;

use crate::material::BsdfCtx;
use crate::math::{Frame, Rgb, Vec2, Vec3, ray_epsilon};
use crate::sampling::{Pcg32, hash_u64};
use crate::scene::Scene;
use buffer::{LobeQuery, MicroBuffer, TraversalStats};
use hierarchy::{Hierarchy, LeafShade};
use points::{PointParams, SurfacePoint};
use rayon::prelude::*;

#[derive(Clone, Copy, Debug)]
pub struct MicroParams {
    pub points: PointParams,
    /// Micro-buffer resolution R (R×R pixels per lobe), 8…24.
    pub resolution: u32,
    /// Refine nodes covering more than this many pixels (`Ω · N · pdf`).
    pub threshold: f32,
}

impl Default for MicroParams {
    fn default() -> Self {
        MicroParams {
            points: PointParams::default(),
            resolution: 16,
            threshold: 1.0,
        }
    }
}

/// A point where the final gather is evaluated.
#[derive(Clone, Copy, Debug)]
pub struct MicroQuery {
    pub p: Vec3,
    pub ng: Vec3,
    pub ns: Vec3,
    /// Direction towards the viewer in the shading frame of `ns`.
    pub wo: Vec3,
    pub material: u32,
    pub uv: Vec2,
    /// Seeds the per-point pixel jitter.
    pub seed: u64,
}

/// Builds the hierarchy for `scene`, shading each surface point with `shade`.
pub fn build_hierarchy(
    scene: &Scene,
    params: &PointParams,
    shade: impl Fn(&SurfacePoint) -> LeafShade + Sync,
) -> Hierarchy {
    let pts = points::generate(scene, params);
    let s = hierarchy::shade_points(&pts, shade);
    Hierarchy::build(pts, &s)
}

/// Whether the material at a surface point shows the same face on both sides.
pub fn two_sided(scene: &Scene, tri: u32) -> bool {
    scene.materials[scene.triangles[tri as usize].material as usize].two_sided
}

/// The micro gather of one point: the sum over the material's lobes of their buffers' sums.
pub fn gather_point(
    h: &Hierarchy,
    scene: &Scene,
    q: &MicroQuery,
    params: &MicroParams,
    buf: &mut MicroBuffer,
    background: &dyn Fn(Vec3) -> Rgb,
    stats: &mut TraversalStats,
) -> Rgb {
    let material = &scene.materials[q.material as usize];
    let ctx = BsdfCtx {
        images: &scene.images,
        uv: q.uv,
    };
    let frame = Frame::from_normal(q.ns);
    let mut rng = Pcg32::new(hash_u64(q.seed), 0x5eed);
    let mut total = Rgb::ZERO;
    let side = if q.wo.z >= 0.0 { 1.0 } else { -1.0 };
    for lobe in 0..material.lobe_count() {
        let transmit = material.lobe_transmits(lobe);
        let hemi_sign = if transmit { -side } else { side };
        let hemi = q.ns * hemi_sign;
        let ng_side = if q.ng.dot(hemi) >= 0.0 { q.ng } else { -q.ng };
        let lq = LobeQuery {
            x: q.p + ng_side * ray_epsilon(q.p),
            frame,
            wo: q.wo,
            material,
            ctx,
            lobe,
            hemi,
        };
        buffer::setup_directions(&lq, rng.next_2d(), buf);
        buffer::traverse(h, &lq, params.threshold, buf, stats);
        total += buffer::sum(h, &lq, buf, background, stats);
    }
    total
}

/// Gathers a batch in parallel; deterministic (each point's jitter comes from its own seed).
pub fn gather_batch(
    h: &Hierarchy,
    scene: &Scene,
    queries: &[MicroQuery],
    params: &MicroParams,
    background: &(dyn Fn(Vec3) -> Rgb + Sync),
) -> (Vec<Rgb>, TraversalStats) {
    let res = params.resolution.clamp(1, 64);
    let parts: Vec<(Vec<Rgb>, TraversalStats)> = queries
        .par_chunks(256)
        .map(|chunk| {
            let mut buf = MicroBuffer::new(res);
            let mut st = TraversalStats::default();
            let out = chunk
                .iter()
                .map(|q| gather_point(h, scene, q, params, &mut buf, background, &mut st))
                .collect();
            (out, st)
        })
        .collect();
    let mut stats = TraversalStats::default();
    let mut out = Vec::with_capacity(queries.len());
    for (v, s) in parts {
        out.extend(v);
        stats.add(&s);
    }
    (out, stats)
}
