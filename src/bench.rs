//! `microrender bench`: a matrix of scenes × gather strategy × device × buffer resolution × point
//! count on one batch of gather points per scene, with stage times, throughput, node visits per
//! gather, CPU-vs-OpenCL agreement, and the error of every strategy against a converged ray-traced
//! gather of the same points. Writes JSON and a Markdown table.

use crate::accel::{Accel, SurfaceHit};
use crate::cl::DeviceChoice;
use crate::cl::micro::{Mapping, MicroGatherCl};
use crate::error::{Error, Result};
use crate::gather::micro::shade_leaf;
use crate::gather::{GatherContext, GatherPoint, GatherStats, RayTracedGather};
use crate::integrator::{SceneContext, passes_through};
use crate::math::{Frame, Rgb, Vec2};
use crate::micro::hierarchy::Hierarchy;
use crate::micro::points::PointParams;
use crate::micro::task::make_tasks;
use crate::micro::{MicroParams, MicroQuery, accumulate, build_hierarchy, gather_tasks};
use crate::photon::{PhotonMaps, PhotonSettings};
use crate::sampling::{Pcg32, hash_u64};
use crate::scene::Scene;
use crate::scene::load::{LoadOptions, load};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Clone, Debug)]
pub struct BenchConfig {
    /// Scene files; `None` is the built-in Cornell box.
    pub scenes: Vec<Option<PathBuf>>,
    pub defines: Vec<(String, String)>,
    /// Photon-integrator parameters applied to every scene (after the file's).
    pub params: Vec<(String, String)>,
    /// Gather points: one camera ray per pixel of a `width`×`height` grid.
    pub width: u32,
    pub height: u32,
    pub points: Vec<usize>,
    pub resolutions: Vec<u32>,
    /// Ray-traced gathers to run, by their ray counts.
    pub fg_samples: Vec<u32>,
    pub cpu_micro: bool,
    pub device: DeviceChoice,
    pub cl_device: Option<usize>,
    pub mappings: Vec<Mapping>,
    /// Points of the batch used for agreement and error checks (a deterministic subset).
    pub check_points: usize,
    /// Rays per point of the converged reference gather.
    pub reference_samples: u32,
    /// CPU micro runs only on this many points (it is the slow one); throughput is per point.
    pub cpu_points: usize,
    pub seed: u64,
    /// Write every checked point's values into the report (`checked`, `Row::values`), to find
    /// which points make a figure.
    pub per_point: bool,
}

#[derive(Clone, Debug, Serialize)]
pub struct StageTimes {
    pub scene: String,
    pub triangles: usize,
    pub load_s: f64,
    pub bvh_s: f64,
    pub photons_s: f64,
    pub eye_s: f64,
    pub gather_points: usize,
}

#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub scene: String,
    pub strategy: String,
    pub device: String,
    pub resolution: u32,
    pub points: usize,
    pub hierarchy_s: f64,
    pub hierarchy_mib: f64,
    /// Gather points timed (the batch, or a subset for the slow CPU strategies).
    pub timed_points: usize,
    pub gather_s: f64,
    /// Kernel time from profiling events (OpenCL only).
    pub kernel_s: f64,
    pub points_per_s: f64,
    pub visits_per_gather: f64,
    /// relMSE of the gathered radiance against the converged ray-traced gather (check subset).
    pub relmse: f64,
    /// Mean gathered radiance over the reference's (check subset): 1 = unbiased on average.
    pub mean_ratio: f64,
    /// Max relative difference to the CPU micro gather on the check subset (OpenCL only).
    pub cpu_agreement: Option<f64>,
    /// Share of the batch each OpenCL device took (split by measured speed).
    pub shares: Vec<(String, f64)>,
    /// Each checked point's gathered radiance, in the order of the scene's `checked` points
    /// (with `--per-point` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub values: Option<Vec<[f32; 3]>>,
}

/// A checked point of a scene's batch and its reference radiance (`--per-point`).
#[derive(Clone, Debug, Serialize)]
pub struct CheckedPoint {
    /// Film pixel `y · width + x` of the gather batch.
    pub pixel: u32,
    pub p: [f32; 3],
    pub reference: [f32; 3],
}

/// The checked points of one scene (`--per-point`).
#[derive(Clone, Debug, Serialize)]
pub struct CheckedPoints {
    pub scene: String,
    pub points: Vec<CheckedPoint>,
}

#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    pub date: String,
    pub machine: String,
    pub stages: Vec<StageTimes>,
    pub rows: Vec<Row>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub checked: Vec<CheckedPoints>,
}

/// Gather points: the first non-delta hit of one camera ray through each pixel centre.
pub fn camera_gather_points(sc: &SceneContext, w: u32, h: u32, seed: u64) -> Vec<GatherPoint> {
    use rayon::prelude::*;
    let scene = sc.scene;
    (0..h)
        .into_par_iter()
        .flat_map_iter(|y| {
            let mut out = vec![];
            for x in 0..w {
                let pixel = y * w + x;
                let mut rng = Pcg32::new(seed ^ pixel as u64, 11);
                let mut ray = scene.camera.generate_ray(
                    Vec2::new(x as f32 + 0.5, y as f32 + 0.5),
                    w,
                    h,
                    Vec2::splat(0.5),
                );
                for _ in 0..16 {
                    let Some(hh) = sc.accel.intersect(&ray) else {
                        break;
                    };
                    let hit = SurfaceHit::new(scene, &ray, &hh);
                    if passes_through(scene, &hit, &mut rng) {
                        ray = crate::math::Ray::spawn(hit.p, hit.ng, ray.d);
                        continue;
                    }
                    let m = &scene.materials[scene.triangles[hit.tri as usize].material as usize];
                    if m.lobe_count() > 0 {
                        let wo = Frame::from_normal(hit.ns).to_local(-ray.d);
                        out.push(GatherPoint {
                            p: hit.p,
                            ng: hit.ng,
                            ns: hit.ns,
                            wo_local: wo,
                            tri: hit.tri,
                            uv: hit.uv,
                            pixel,
                            sample: 0,
                            seed: pixel as u64,
                        });
                    }
                    break;
                }
            }
            out
        })
        .collect()
}

fn relmse(reference: &[Rgb], test: &[Rgb]) -> f64 {
    crate::compare::metrics(reference, test).relmse
}

fn mean_ratio(reference: &[Rgb], test: &[Rgb]) -> f64 {
    crate::compare::metrics(reference, test).mean_ratio
}

/// Per point, the largest channel's difference relative to `a`'s largest channel (floored at
/// 1e-3).
fn rel_differences(a: &[Rgb], b: &[Rgb]) -> Vec<f64> {
    a.iter()
        .zip(b)
        .map(|(x, y)| ((*x - *y).abs().max_element() / x.max_element().max(1e-3)) as f64)
        .collect()
}

/// The largest of [`rel_differences`]; infinite where one is NaN.
fn max_rel(a: &[Rgb], b: &[Rgb]) -> f64 {
    rel_differences(a, b).into_iter().fold(
        0.0,
        |m, d| if d.is_nan() { f64::INFINITY } else { m.max(d) },
    )
}

/// The point one ulp away along every coordinate of its position (towards +∞).
fn nudged_by_one_ulp(gp: &GatherPoint) -> GatherPoint {
    let p = gp.p;
    GatherPoint {
        p: crate::math::Vec3::new(p.x.next_up(), p.y.next_up(), p.z.next_up()),
        ..*gp
    }
}

/// `n` of the points, one from each of `n` equal runs of the list, at a hashed place in its run.
/// The points come row by row, so a plain stride equal to the row width took one image column:
/// every figure of the 1024² Sponza batch came from the image's left edge until 2026-12-24.
fn subset(points: &[GatherPoint], n: usize) -> Vec<GatherPoint> {
    if points.len() <= n {
        return points.to_vec();
    }
    let step = points.len() as f64 / n as f64;
    (0..n)
        .map(|i| {
            let jitter = (hash_u64(i as u64) >> 11) as f64 / (1u64 << 53) as f64;
            points[((i as f64 + jitter) * step) as usize]
        })
        .collect()
}

/// The points with other seeds: the reference gather must not share random numbers with the
/// ray-traced gathers it judges. With the same seed it used the same sample rotation and path
/// choices, so their errors against it came out low (Sponza, 128 rays: 0.00289 against a
/// correlated 256-ray reference, 0.00333 against an independent one).
fn reseeded_for_reference(points: &[GatherPoint]) -> Vec<GatherPoint> {
    points
        .iter()
        .map(|gp| GatherPoint {
            seed: gp.seed ^ 0x5245_4645_5245_4e43,
            ..*gp
        })
        .collect()
}

pub fn run(cfg: &BenchConfig, log: &dyn Fn(&str)) -> Result<BenchReport> {
    let mut stages = vec![];
    let mut rows = vec![];
    let mut checked = vec![];
    for scene_path in &cfg.scenes {
        let t0 = Instant::now();
        let scene: Scene = match scene_path {
            Some(p) => load(
                p,
                &LoadOptions {
                    defines: cfg.defines.clone(),
                    ..Default::default()
                },
            )?,
            None => crate::scene::cornell::cornell_box(),
        };
        let name = scene_path
            .as_ref()
            .map(|p| {
                p.file_stem()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned()
            })
            .unwrap_or_else(|| "cornell (built-in)".into());
        let load_s = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let accel = Accel::build(&scene);
        let bvh_s = t1.elapsed().as_secs_f64();
        let sc = SceneContext::new(&scene, &accel);
        let file_params = if scene.integrator.kind.as_deref().unwrap_or("photon") == "photon" {
            scene.integrator.params.clone()
        } else {
            vec![]
        };
        let (settings, _) =
            PhotonSettings::resolve_for(&scene, &file_params, "scene", &cfg.params)?;
        crate::photon::check_photon_budget(&settings, crate::film::available_memory())?;
        let t2 = Instant::now();
        let maps = PhotonMaps::build(&sc, &settings, cfg.seed, true);
        if crate::render::cancelled() {
            return Err(Error::Other(
                "interrupted while shooting photons: no figures written".into(),
            ));
        }
        let photons_s = t2.elapsed().as_secs_f64();
        let t3 = Instant::now();
        let points = camera_gather_points(&sc, cfg.width, cfg.height, cfg.seed);
        let eye_s = t3.elapsed().as_secs_f64();
        log(&format!(
            "{name}: {} triangles, {} gather points; load {load_s:.2}s bvh {bvh_s:.2}s photons {photons_s:.2}s eye {eye_s:.2}s",
            scene.triangles.len(),
            points.len()
        ));
        stages.push(StageTimes {
            scene: name.clone(),
            triangles: scene.triangles.len(),
            load_s,
            bvh_s,
            photons_s,
            eye_s,
            gather_points: points.len(),
        });
        if points.is_empty() {
            continue;
        }
        let stats = GatherStats::default();
        let gctx = GatherContext {
            sc: &sc,
            maps: &maps,
            settings: &settings,
            stats: &stats,
        };
        let check = subset(&points, cfg.check_points);
        let interrupted =
            |during: &str| Error::Other(format!("interrupted during {during}: no figures written"));
        let reference = RayTracedGather {
            samples: cfg.reference_samples,
            ..RayTracedGather::new(&settings)
        }
        .gather(&gctx, &reseeded_for_reference(&check))
        .ok_or_else(|| interrupted("the reference gather"))?;
        if cfg.per_point {
            checked.push(CheckedPoints {
                scene: name.clone(),
                points: check
                    .iter()
                    .zip(&reference)
                    .map(|(g, r)| CheckedPoint {
                        pixel: g.pixel,
                        p: g.p.to_array(),
                        reference: r.to_array(),
                    })
                    .collect(),
            });
        }
        let values = |v: &[Rgb]| {
            cfg.per_point
                .then(|| v.iter().map(|c| c.to_array()).collect())
        };
        for &fg in &cfg.fg_samples {
            let g = RayTracedGather {
                samples: fg,
                ..RayTracedGather::new(&settings)
            };
            let timed = subset(&points, cfg.cpu_points);
            let t = Instant::now();
            g.gather(&gctx, &timed)
                .ok_or_else(|| interrupted("the ray-traced gathers"))?;
            let secs = t.elapsed().as_secs_f64();
            let got = g
                .gather(&gctx, &check)
                .ok_or_else(|| interrupted("the ray-traced gathers"))?;
            let (err, ratio) = (relmse(&reference, &got), mean_ratio(&reference, &got));
            log(&format!(
                "  raytrace fg_samples={fg}: {:.0} points/s, relMSE {err:.5} mean ratio {ratio:.3}",
                timed.len() as f64 / secs
            ));
            rows.push(Row {
                scene: name.clone(),
                strategy: format!("raytrace ({fg} rays)"),
                device: format!("CPU ({} threads)", rayon::current_num_threads()),
                resolution: 0,
                points: 0,
                hierarchy_s: 0.0,
                hierarchy_mib: 0.0,
                timed_points: timed.len(),
                gather_s: secs,
                kernel_s: 0.0,
                points_per_s: timed.len() as f64 / secs,
                visits_per_gather: 0.0,
                relmse: err,
                mean_ratio: ratio,
                cpu_agreement: None,
                shares: vec![],
                values: values(&got),
            });
        }
        for &npoints in &cfg.points {
            let pp = PointParams {
                points: npoints,
                ..settings.micro.params.points
            };
            crate::micro::check_point_budget(&scene, &pp)?;
            let th = Instant::now();
            let h: Hierarchy = build_hierarchy(&scene, &pp, |p| {
                shade_leaf(&gctx, p, settings.micro.leaf_rays)
            });
            let hierarchy_s = th.elapsed().as_secs_f64();
            if crate::render::cancelled() {
                // Its leaves were left unlit (`shade_leaf`): no figure may come of it.
                return Err(interrupted("the point hierarchy's build"));
            }
            let mib = h.bytes() as f64 / 1048576.0;
            log(&format!(
                "  hierarchy {npoints} points: {hierarchy_s:.2}s, {mib:.1} MiB"
            ));
            for &res in &cfg.resolutions {
                let params = MicroParams {
                    points: pp,
                    resolution: res,
                    threshold: settings.micro.params.threshold,
                };
                let bg = |_: crate::math::Vec3| Rgb::ZERO;
                let q_check: Vec<MicroQuery> =
                    crate::gather::micro::MicroGather::queries(&scene, &check);
                let t_check = make_tasks(&scene, &q_check);
                let (cpu_sums, _) = gather_tasks(&h, &scene, &t_check, &params, &bg);
                let cpu_check = accumulate(check.len(), &t_check, &cpu_sums);
                // The CPU gather's own rounding sensitivity: the check points moved by one ulp.
                // Where OpenCL differs from the CPU, this says whether the point is one whose
                // buffer any rounding would move (a fragile pixel decision), or a real difference.
                let nudged: Vec<GatherPoint> = check.iter().map(nudged_by_one_ulp).collect();
                let q_nudged = crate::gather::micro::MicroGather::queries(&scene, &nudged);
                let t_nudged = make_tasks(&scene, &q_nudged);
                let (nudged_sums, _) = gather_tasks(&h, &scene, &t_nudged, &params, &bg);
                let ulp_differences = rel_differences(
                    &cpu_check,
                    &accumulate(check.len(), &t_nudged, &nudged_sums),
                );
                let fragile = |d: f64| !(d <= 1e-3);
                log(&format!(
                    "  micro CPU R={res}: moved by one ulp, {} of {} points change by more than 1e-3 (worst {:.1e})",
                    ulp_differences.iter().filter(|&&d| fragile(d)).count(),
                    ulp_differences.len(),
                    ulp_differences.iter().cloned().fold(0.0, f64::max)
                ));
                if cfg.cpu_micro {
                    let timed = subset(&points, cfg.cpu_points);
                    let q = crate::gather::micro::MicroGather::queries(&scene, &timed);
                    let tasks = make_tasks(&scene, &q);
                    let t = Instant::now();
                    let (_, st) = gather_tasks(&h, &scene, &tasks, &params, &bg);
                    let secs = t.elapsed().as_secs_f64();
                    let (err, ratio) = (
                        relmse(&reference, &cpu_check),
                        mean_ratio(&reference, &cpu_check),
                    );
                    log(&format!(
                        "  micro CPU R={res}: {:.0} points/s, {:.0} visits/gather ({:.0} splats, {:.1} post leaves, {:.0} occlusion culls, {:.1} % of pixels empty), relMSE {err:.5} mean ratio {ratio:.3}",
                        timed.len() as f64 / secs,
                        st.visits as f64 / timed.len() as f64,
                        st.splats as f64 / timed.len() as f64,
                        st.post_leaves as f64 / timed.len() as f64,
                        st.occluded as f64 / timed.len() as f64,
                        100.0 * st.empty_pixels as f64 / st.pixels.max(1) as f64
                    ));
                    rows.push(Row {
                        scene: name.clone(),
                        strategy: "micro".into(),
                        device: format!("CPU ({} threads)", rayon::current_num_threads()),
                        resolution: res,
                        points: h.leaves as usize,
                        hierarchy_s,
                        hierarchy_mib: mib,
                        timed_points: timed.len(),
                        gather_s: secs,
                        kernel_s: 0.0,
                        points_per_s: timed.len() as f64 / secs,
                        visits_per_gather: st.visits as f64 / timed.len() as f64,
                        relmse: err,
                        mean_ratio: ratio,
                        cpu_agreement: None,
                        shares: vec![],
                        values: values(&cpu_check),
                    });
                }
                if cfg.device == DeviceChoice::Cpu {
                    continue;
                }
                let devices = match crate::cl::select(cfg.device, cfg.cl_device) {
                    Ok(d) => d,
                    Err(e) => {
                        log(&format!("  OpenCL: {e}"));
                        continue;
                    }
                };
                for &mapping in &cfg.mappings {
                    let mut cl = match MicroGatherCl::new(
                        devices.clone(),
                        &scene.materials,
                        &h,
                        &params,
                        mapping,
                        None,
                    ) {
                        Ok(c) => c,
                        Err(e) => {
                            log(&format!("  micro OpenCL {mapping:?} R={res}: {e}"));
                            continue;
                        }
                    };
                    let gpu_check = accumulate(
                        check.len(),
                        &t_check,
                        &cl.gather_tasks(&t_check)
                            .map_err(|e| Error::Other(e.to_string()))?,
                    );
                    let q = crate::gather::micro::MicroGather::queries(&scene, &points);
                    let tasks = make_tasks(&scene, &q);
                    // Warm-up (program build happened in `new`; this pays first-launch costs).
                    cl.gather_tasks(&tasks[..tasks.len().min(4096)])
                        .map_err(|e| Error::Other(e.to_string()))?;
                    cl.stats = Default::default();
                    let t = Instant::now();
                    cl.gather_tasks(&tasks)
                        .map_err(|e| Error::Other(e.to_string()))?;
                    let secs = t.elapsed().as_secs_f64();
                    let st = cl.stats.clone();
                    if st.shares.len() > 1 {
                        let sh: Vec<String> = st
                            .shares
                            .iter()
                            .map(|(n, f)| format!("{n} {:.1}%", 100.0 * f))
                            .collect();
                        log(&format!(
                            "  device shares of the last gather: {}",
                            sh.join(", ")
                        ));
                    }
                    let agreement = max_rel(&cpu_check, &gpu_check);
                    let differences = rel_differences(&cpu_check, &gpu_check);
                    // A NaN difference counts as disagreeing.
                    let above = |x: f64| differences.iter().filter(|&&d| !(d <= x)).count();
                    let above_fragile = differences
                        .iter()
                        .zip(&ulp_differences)
                        .filter(|&(&d, &u)| !(d <= 1e-2) && fragile(u))
                        .count();
                    let (err, ratio) = (
                        relmse(&reference, &gpu_check),
                        mean_ratio(&reference, &gpu_check),
                    );
                    let dev = cl.device_names().join(" + ");
                    log(&format!(
                        "  micro OpenCL {mapping:?} R={res} on {dev}: {:.0} points/s (kernel {:.3}s), {:.0} visits/gather, relMSE {err:.5} mean ratio {ratio:.3}, CPU agreement {agreement:.1e} ({} of {} points above 1e-3, {} above 1e-2, of which {} move on the CPU by one ulp)",
                        points.len() as f64 / secs,
                        st.kernel_seconds,
                        st.visits as f64 / points.len() as f64,
                        above(1e-3),
                        differences.len(),
                        above(1e-2),
                        above_fragile
                    ));
                    rows.push(Row {
                        scene: name.clone(),
                        strategy: format!(
                            "micro OpenCL ({})",
                            if mapping == Mapping::WorkItem {
                                "work-item"
                            } else {
                                "local mem"
                            }
                        ),
                        device: dev,
                        resolution: res,
                        points: h.leaves as usize,
                        hierarchy_s,
                        hierarchy_mib: mib,
                        timed_points: points.len(),
                        gather_s: secs,
                        kernel_s: st.kernel_seconds,
                        points_per_s: points.len() as f64 / secs,
                        visits_per_gather: st.visits as f64 / points.len() as f64,
                        relmse: err,
                        mean_ratio: ratio,
                        cpu_agreement: Some(agreement),
                        shares: st.shares.clone(),
                        values: values(&gpu_check),
                    });
                }
            }
        }
    }
    let date = std::process::Command::new("date")
        .arg("-u")
        .arg("+%Y-%m-%d %H:%M UTC")
        .output()
        .ok()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default();
    let machine = format!("{} CPU threads", rayon::current_num_threads());
    Ok(BenchReport {
        date,
        machine,
        stages,
        rows,
        checked,
    })
}

impl BenchReport {
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "Benchmark {} ({})\n\n| scene | triangles | gather points | load s | BVH s | photons s | eye s |\n|---|---|---|---|---|---|---|\n",
            self.date, self.machine
        );
        for st in &self.stages {
            s += &format!(
                "| {} | {} | {} | {:.2} | {:.2} | {:.2} | {:.2} |\n",
                st.scene,
                st.triangles,
                st.gather_points,
                st.load_s,
                st.bvh_s,
                st.photons_s,
                st.eye_s
            );
        }
        s += "\n| scene | strategy | device | R | points | hierarchy s | MiB | timed points | gather s | kernel s | gather points/s | visits/gather | relMSE vs ref | mean ratio | CPU agreement |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";
        for r in &self.rows {
            s += &format!(
                "| {} | {} | {} | {} | {} | {:.2} | {:.1} | {} | {:.3} | {:.3} | {:.0} | {:.0} | {:.5} | {:.3} | {} |\n",
                r.scene,
                r.strategy,
                r.device,
                if r.resolution > 0 {
                    r.resolution.to_string()
                } else {
                    "-".into()
                },
                if r.points > 0 {
                    r.points.to_string()
                } else {
                    "-".into()
                },
                r.hierarchy_s,
                r.hierarchy_mib,
                r.timed_points,
                r.gather_s,
                r.kernel_s,
                r.points_per_s,
                r.visits_per_gather,
                r.relmse,
                r.mean_ratio,
                r.cpu_agreement
                    .map(|a| format!("{a:.1e}"))
                    .unwrap_or_else(|| "-".into())
            );
        }
        s
    }
}

/// BVH figures of a scene: build time and closest-hit rays per second over camera rays and
/// cosine-distributed secondary rays from their hits (the gather's mix), on all threads.
#[derive(Clone, Debug, Serialize)]
pub struct BvhFigures {
    pub triangles: usize,
    pub build_s: f64,
    pub rays: u64,
    pub rays_per_s: f64,
}

pub fn bvh_figures(scene: &Scene, width: u32, height: u32) -> BvhFigures {
    use rayon::prelude::*;
    let t = Instant::now();
    let accel = Accel::build(scene);
    let build_s = t.elapsed().as_secs_f64();
    let primary: Vec<crate::math::Ray> = (0..width * height)
        .map(|i| {
            scene.camera.generate_ray(
                Vec2::new((i % width) as f32 + 0.5, (i / width) as f32 + 0.5),
                width,
                height,
                Vec2::splat(0.5),
            )
        })
        .collect();
    let t = Instant::now();
    let rays: u64 = primary
        .par_iter()
        .enumerate()
        .map(|(i, r)| {
            let mut n = 1u64;
            if let Some(h) = accel.intersect(r) {
                let hit = SurfaceHit::new(scene, r, &h);
                let f = Frame::from_normal(if hit.ng.dot(r.d) < 0.0 {
                    hit.ng
                } else {
                    -hit.ng
                });
                let mut rng = Pcg32::new(i as u64, 5);
                for _ in 0..8 {
                    let d = f.to_world(crate::sampling::square_to_cosine_hemisphere(rng.next_2d()));
                    let _ = accel.intersect(&crate::math::Ray::spawn(hit.p, hit.ng, d));
                    n += 1;
                }
            }
            n
        })
        .sum();
    let secs = t.elapsed().as_secs_f64();
    BvhFigures {
        triangles: scene.triangles.len(),
        build_s,
        rays,
        rays_per_s: rays as f64 / secs,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::{Vec2, Vec3};

    /// Checked points spread over the whole image of a row-major batch, one per run of the list,
    /// not down one column as a stride of the row width gave.
    #[test]
    fn checked_points_cover_the_image_not_one_column() {
        let (w, h) = (1024u32, 1024u32);
        let points: Vec<GatherPoint> = (0..w * h)
            .map(|pixel| GatherPoint {
                p: Vec3::ZERO,
                ng: Vec3::Z,
                ns: Vec3::Z,
                wo_local: Vec3::Z,
                tri: 0,
                uv: Vec2::ZERO,
                pixel,
                sample: 0,
                seed: pixel as u64,
            })
            .collect();
        let picked = subset(&points, 1024);
        assert_eq!(picked.len(), 1024);
        let step = points.len() / 1024;
        for (i, p) in picked.iter().enumerate() {
            assert_eq!(p.pixel as usize / step, i, "one point from each run");
        }
        let mut columns: Vec<u32> = picked.iter().map(|p| p.pixel % w).collect();
        columns.sort_unstable();
        columns.dedup();
        assert!(columns.len() > 500, "{} distinct columns", columns.len());
        let left = picked.iter().filter(|p| p.pixel % w < w / 2).count();
        assert!(
            (400..=624).contains(&left),
            "{left} of 1024 in the left half"
        );
        assert_eq!(subset(&points[..10], 1024).len(), 10);
    }
}
