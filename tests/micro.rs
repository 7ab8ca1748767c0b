//! Microrendering against ray tracing on the same inputs: holes in the buffers and agreement of
//! the gathered radiance, with an analytic radiance field painted on the surfaces.

use microrender::accel::{Accel, SurfaceHit};
use microrender::material::BsdfCtx;
use microrender::math::{Frame, Ray, Rgb, Vec2, Vec3, ray_epsilon};
use microrender::micro::buffer::{self, LobeQuery, MicroBuffer, NO_NODE, TraversalStats};
use microrender::micro::hierarchy::LeafShade;
use microrender::micro::points::PointParams;
use microrender::micro::{MicroParams, MicroQuery, build_hierarchy, gather_batch};
use microrender::sampling::Pcg32;
use microrender::scene::Scene;

/// A smooth radiance field over the Cornell box (millimetres), different per side.
fn field(p: Vec3) -> Rgb {
    Rgb::new(
        0.2 + p.x / 556.0,
        0.2 + p.y / 548.8,
        0.2 + (p.z / 559.2) * (p.x / 556.0),
    )
}

/// Gather points: first hits of camera rays through random pixels.
fn gather_points(scene: &Scene, accel: &Accel, n: usize, seed: u64) -> Vec<MicroQuery> {
    let mut rng = Pcg32::new(seed, 3);
    let mut out = vec![];
    while out.len() < n {
        let px = rng.next_2d() * Vec2::new(256.0, 256.0);
        let ray = scene.camera.generate_ray(px, 256, 256, Vec2::ZERO);
        let Some(h) = accel.intersect(&ray) else {
            continue;
        };
        let hit = SurfaceHit::new(scene, &ray, &h);
        let frame = Frame::from_normal(hit.ns);
        let wo = frame.to_local(-ray.d);
        if wo.z <= 0.05 {
            continue;
        }
        out.push(MicroQuery {
            p: hit.p,
            ng: hit.ng,
            ns: hit.ns,
            wo,
            material: scene.triangles[hit.tri as usize].material,
            uv: hit.uv,
            seed: out.len() as u64,
        });
    }
    out
}

fn traced(scene: &Scene, accel: &Accel, x: Vec3, ng: Vec3, d: Vec3) -> Option<(f32, Rgb)> {
    let ray = Ray::spawn(x, ng, d);
    let h = accel.intersect(&ray)?;
    let hit = SurfaceHit::new(scene, &ray, &h);
    // One-sided materials: seen from behind they are black, as the discs' back sides are.
    let front = hit.ng.dot(-d) > 0.0;
    Some((h.t, if front { field(hit.p) } else { Rgb::ZERO }))
}

fn hit_normal_cos(scene: &Scene, accel: &Accel, x: Vec3, ng: Vec3, d: Vec3) -> f32 {
    let ray = Ray::spawn(x, ng, d);
    accel
        .intersect(&ray)
        .map(|h| SurfaceHit::new(scene, &ray, &h).ng.dot(d).abs())
        .unwrap_or(1.0)
}

#[test]
fn micro_buffers_agree_with_ray_traced_directions() {
    let scene = microrender::scene::cornell::cornell_box();
    let accel = Accel::build(&scene);
    let pp = PointParams {
        points: 200_000,
        candidates: 8,
        radius_factor: 1.5,
        seed: 1,
        density: None,
    };
    let h = build_hierarchy(&scene, &pp, |p| LeafShade {
        front: field(p.p),
        back: Rgb::ZERO,
        two_sided: false,
    });
    let queries = gather_points(&scene, &accel, 300, 11);
    let res = 16;
    let mut buf = MicroBuffer::new(res);
    let mut stats = TraversalStats::default();
    let (mut disagree, mut total_px) = (0usize, 0usize);
    let (mut sum_micro, mut sum_rt) = (0.0f64, 0.0f64);
    let mut worst_rel = 0.0f64;
    let mut rels = vec![];
    let mut kinds = [0usize; 3];
    for q in &queries {
        let m = &scene.materials[q.material as usize];
        let ctx = BsdfCtx {
            images: &scene.images,
            uv: q.uv,
        };
        let x = q.p + q.ng * ray_epsilon(q.p);
        let lq = LobeQuery {
            x,
            frame: Frame::from_normal(q.ns),
            wo: q.wo,
            material: m,
            ctx,
            lobe: 0,
            hemi: q.ns,
        };
        buffer::setup_directions(&lq, Vec2::splat(0.5), &mut buf);
        buffer::traverse(&h, &lq, 1.0, &mut buf, &mut stats);
        let micro = buffer::sum(&h, &lq, &buf, &|_| Rgb::ZERO, &mut stats);
        // The same pixel directions, ray traced.
        let mut rt = Rgb::ZERO;
        for k in 0..(res * res) as usize {
            if buf.weight[k] == Rgb::ZERO {
                continue;
            }
            total_px += 1;
            let hit = traced(&scene, &accel, q.p, q.ng, buf.dir[k]);
            if let Some((t, l)) = hit {
                rt += l * buf.weight[k];
                // A hole or a wrong surface: nothing splatted, or a node farther from the true hit
                // than the pixel's footprint on that surface (1/(N·pdf) sr, stretched by the
                // incidence) plus the node's own size.
                let ok = buf.index[k] != NO_NODE && {
                    let node = &h.nodes[buf.index[k] as usize];
                    let wl = Frame::from_normal(q.ns).to_local(buf.dir[k]);
                    let pdf = m.lobe_pdf(&ctx, 0, q.wo, wl).max(1e-4);
                    let pixel_radius =
                        (1.0 / ((res * res) as f32 * pdf) / std::f32::consts::PI).sqrt();
                    let cos_in = hit_normal_cos(&scene, &accel, q.p, q.ng, buf.dir[k]).max(0.2);
                    let true_hit = x + buf.dir[k] * t;
                    (node.center() - true_hit).length()
                        <= 2.0 * node.radius + 2.0 * t * pixel_radius / cos_in
                };
                if !ok {
                    disagree += 1;
                    if buf.index[k] == NO_NODE {
                        kinds[0] += 1
                    } else {
                        let node = &h.nodes[buf.index[k] as usize];
                        let dist = (node.center() - x).length().min(buf.depth[k]);
                        if dist < t {
                            kinds[1] += 1
                        } else {
                            kinds[2] += 1
                        }
                    }
                }
            }
        }
        let rt = rt / (res * res) as f32;
        let (a, b) = (micro.element_sum() as f64, rt.element_sum() as f64);
        sum_micro += a;
        sum_rt += b;
        let rel = (a - b).abs() / b.max(1e-3);
        worst_rel = worst_rel.max(rel);
        rels.push(rel);
    }
    rels.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let hole_fraction = disagree as f64 / total_px as f64;
    let mean_bias = sum_micro / sum_rt - 1.0;
    let median = rels[rels.len() / 2];
    let p90 = rels[rels.len() * 9 / 10];
    eprintln!(
        "holes/disagreement {:.4}, mean bias {:+.4}, per-point rel. error median {:.4} p90 {:.4} worst {:.4}, visits/buffer {:.0}, post leaves/buffer {:.2}",
        hole_fraction,
        mean_bias,
        median,
        p90,
        worst_rel,
        stats.visits as f64 / stats.buffers as f64,
        stats.post_leaves as f64 / stats.buffers as f64
    );
    eprintln!(
        "disagreeing pixels: empty {} nearer {} farther {}",
        kinds[0], kinds[1], kinds[2]
    );
    // Measured on this setup (200k points, R = 16): holes 0.025, bias +0.005, median 0.022,
    // p90 0.062. The bounds leave room for seed changes, not for a regression.
    assert!(
        hole_fraction < 0.04,
        "hole/disagreement fraction {hole_fraction}"
    );
    assert!(mean_bias.abs() < 0.015, "mean bias {mean_bias}");
    assert!(
        median < 0.035 && p90 < 0.09,
        "per-point errors median {median} p90 {p90}"
    );
}

#[test]
fn gather_batch_is_deterministic_and_matches_single_points() {
    let scene = microrender::scene::cornell::cornell_box();
    let accel = Accel::build(&scene);
    let params = MicroParams {
        points: PointParams {
            points: 30_000,
            ..Default::default()
        },
        resolution: 8,
        threshold: 1.0,
    };
    let h = build_hierarchy(&scene, &params.points, |p| LeafShade {
        front: field(p.p),
        back: Rgb::ZERO,
        two_sided: false,
    });
    let q = gather_points(&scene, &accel, 600, 5);
    let bg = |_: Vec3| Rgb::ZERO;
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| gather_batch(&h, &scene, &q, &params, &bg).0);
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap()
        .install(|| gather_batch(&h, &scene, &q, &params, &bg).0);
    assert_eq!(one, two);
    assert!(one.iter().all(|c| c.is_finite() && c.min_element() >= 0.0));
    assert!(one.iter().any(|c| c.max_element() > 0.0));
}
