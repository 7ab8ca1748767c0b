//! Microrendering final gather (CPU): surface points → discs → implicit BSP hierarchy with
//! bounding spheres, normal cones and per-side radiance → one importance-warped micro-buffer per
//! gather point and lobe → the buffer's sum is the reflected indirect radiance.

pub mod buffer;
pub mod cache;
pub mod cover;
pub mod debug;
pub mod hierarchy;
pub mod points;
pub mod task;

use crate::material::BsdfCtx;
use crate::math::{Rgb, Vec2, Vec3};
use crate::scene::Scene;
use buffer::{LobeQuery, MicroBuffer, TraversalStats};
use hierarchy::{Hierarchy, LeafShade};
use points::{PointParams, SurfacePoint};
use rayon::prelude::*;
use task::LobeTask;

#[derive(Clone, Copy, Debug, PartialEq)]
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

/// Peak memory of a hierarchy build per surface point: points, their shading, nodes and cover
/// masks side by side (measured: 1.0·10⁶ points of the Cornell box peaked at 453 MiB).
pub const BUILD_BYTES_PER_POINT: u64 = 480;

/// Points above this cannot be indexed by the 32-bit node ids (a hierarchy of n leaves has
/// 2n − 1 nodes).
pub const MAX_POINTS: f64 = (1u64 << 31) as f64 - 1.0;

/// Refuses, before any work, a hierarchy that `params` would make too large: more points than
/// ids can index, or a build that needs more memory than is available (a `micro_density` in the
/// wrong units otherwise runs for hours and is killed).
pub fn check_point_budget(scene: &Scene, params: &PointParams) -> crate::Result<()> {
    let n = match params.density {
        Some(d) => d as f64 * points::surface_area(scene),
        None => params.points as f64,
    };
    let asked = match params.density {
        Some(d) => format!(
            "micro_density {d} on {:.4} units² of surface gives about {n:.3e} points",
            points::surface_area(scene)
        ),
        None => format!("micro_points {n}"),
    };
    if !(n <= MAX_POINTS) {
        return Err(crate::Error::Other(format!(
            "{asked}: at most {MAX_POINTS} fit the hierarchy's ids; lower micro_points or micro_density"
        )));
    }
    let need = n as u64 * BUILD_BYTES_PER_POINT;
    if let Some(avail) = crate::film::available_memory()
        && need > avail
    {
        return Err(crate::Error::Other(format!(
            "{asked}, whose hierarchy needs about {:.1} GiB to build, and {:.1} GiB of memory \
                 is available; lower micro_points or micro_density",
            need as f64 / (1u64 << 30) as f64,
            avail as f64 / (1u64 << 30) as f64
        )));
    }
    Ok(())
}

/// Builds the hierarchy for `scene`, shading each surface point with `shade`.
pub fn build_hierarchy(
    scene: &Scene,
    params: &PointParams,
    shade: impl Fn(&SurfacePoint) -> LeafShade + Sync,
) -> Hierarchy {
    let pts = points::generate(scene, params);
    let s = hierarchy::shade_points(&pts, shade);
    Hierarchy::build_with(pts, &s, params.cover_masks)
}

/// Whether the material at a surface point shows the same face on both sides.
pub fn two_sided(scene: &Scene, tri: u32) -> bool {
    scene.materials[scene.triangles[tri as usize].material as usize].two_sided
}

/// Renders one lobe task's micro-buffer and returns its sum.
pub fn gather_task(
    h: &Hierarchy,
    scene: &Scene,
    task: &LobeTask,
    params: &MicroParams,
    buf: &mut MicroBuffer,
    background: &dyn Fn(Vec3) -> Rgb,
    stats: &mut TraversalStats,
) -> Rgb {
    let material = &scene.materials[task.material as usize];
    let lq = LobeQuery {
        x: Vec3::from_array(task.x),
        frame: task.frame(),
        wo: Vec3::from_array(task.wo),
        material,
        ctx: BsdfCtx {
            images: &scene.images,
            uv: task::uv(task),
        },
        lobe: task.lobe as usize,
        hemi: Vec3::from_array(task.hemi),
        ng: Vec3::from_array(task.ng),
    };
    buffer::setup_directions(&lq, task.pattern, Vec2::from_array(task.jitter), buf);
    buffer::traverse(h, &lq, params.threshold, buf, stats);
    buffer::sum(h, &lq, buf, background, stats)
}

/// Gathers a batch in parallel; deterministic (each point's jitter comes from its own seed).
pub fn gather_batch(
    h: &Hierarchy,
    scene: &Scene,
    queries: &[MicroQuery],
    params: &MicroParams,
    background: &(dyn Fn(Vec3) -> Rgb + Sync),
) -> (Vec<Rgb>, TraversalStats) {
    let tasks = task::make_tasks(scene, queries);
    let (sums, stats) = gather_tasks(h, scene, &tasks, params, background);
    (accumulate(queries.len(), &tasks, &sums), stats)
}

/// Renders every task's buffer (rayon over chunks of tasks); returns the per-task sums.
pub fn gather_tasks(
    h: &Hierarchy,
    scene: &Scene,
    tasks: &[LobeTask],
    params: &MicroParams,
    background: &(dyn Fn(Vec3) -> Rgb + Sync),
) -> (Vec<Rgb>, TraversalStats) {
    gather_tasks_until(h, scene, tasks, params, background, &|| false)
        .expect("a gather that never stops")
}

/// [`gather_tasks`], asking `stop` before each chunk of 128 tasks: `None` once it says so (a
/// Ctrl-C), the chunks in flight finished and the rest skipped.
pub fn gather_tasks_until(
    h: &Hierarchy,
    scene: &Scene,
    tasks: &[LobeTask],
    params: &MicroParams,
    background: &(dyn Fn(Vec3) -> Rgb + Sync),
    stop: &(dyn Fn() -> bool + Sync),
) -> Option<(Vec<Rgb>, TraversalStats)> {
    let res = params.resolution.clamp(1, 64);
    let parts: Option<Vec<(Vec<Rgb>, TraversalStats)>> = tasks
        .par_chunks(128)
        .map(|chunk| {
            if stop() {
                return None;
            }
            let mut buf = MicroBuffer::new(res);
            let mut st = TraversalStats::default();
            let out = chunk
                .iter()
                .map(|t| gather_task(h, scene, t, params, &mut buf, background, &mut st))
                .collect();
            Some((out, st))
        })
        .collect();
    let mut stats = TraversalStats::default();
    let mut out = Vec::with_capacity(tasks.len());
    for (v, s) in parts? {
        out.extend(v);
        stats.add(&s);
    }
    Some((out, stats))
}

/// Sums per-task results into per-query radiance (lobes of one point add up).
pub fn accumulate(nqueries: usize, tasks: &[LobeTask], sums: &[Rgb]) -> Vec<Rgb> {
    let mut out = vec![Rgb::ZERO; nqueries];
    for (t, s) in tasks.iter().zip(sums) {
        out[t.query as usize] += *s;
    }
    out
}
