//! Microrendering against ray tracing on the same inputs: holes in the buffers and agreement of
//! the gathered radiance, with an analytic radiance field painted on the surfaces.

use microrender::accel::{Accel, SurfaceHit};
use microrender::material::{Bsdf, BsdfCtx, Microfacet};
use microrender::math::{Frame, Ray, Rgb, Vec2, Vec3, ray_epsilon};
use microrender::micro::buffer::{self, LobeQuery, MicroBuffer, NO_NODE, TraversalStats};
use microrender::micro::hierarchy::LeafShade;
use microrender::micro::points::PointParams;
use microrender::micro::{MicroParams, MicroQuery, build_hierarchy, gather_batch};
use microrender::sampling::Pcg32;
use microrender::scene::Scene;

/// A smooth radiance field over the scene's bounding box; the back side of a surface shows half.
#[derive(Clone, Copy)]
struct Field {
    lo: Vec3,
    ext: Vec3,
}

impl Field {
    fn new(scene: &Scene) -> Self {
        let (lo, hi) = scene.bounds();
        Field {
            lo,
            ext: (hi - lo).max(Vec3::splat(1e-6)),
        }
    }
    fn at(&self, p: Vec3, front: bool) -> Rgb {
        let q = (p - self.lo) / self.ext;
        let c = Rgb::new(0.2 + q.x, 0.2 + q.y, 0.2 + q.z * q.x);
        if front { c } else { c * 0.5 }
    }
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

fn traced(
    scene: &Scene,
    accel: &Accel,
    f: &Field,
    x: Vec3,
    ng: Vec3,
    d: Vec3,
) -> Option<(f32, Rgb)> {
    let ray = Ray::spawn(x, ng, d);
    let h = accel.intersect(&ray)?;
    let hit = SurfaceHit::new(scene, &ray, &h);
    let front = hit.ns.dot(-d) > 0.0;
    // One-sided materials: seen from behind they are black, as the discs' back sides are.
    let two = microrender::micro::two_sided(scene, hit.tri);
    Some((
        h.t,
        if front || two {
            f.at(hit.p, front)
        } else {
            Rgb::ZERO
        },
    ))
}

fn shade(scene: &Scene, f: &Field, p: &microrender::micro::points::SurfacePoint) -> LeafShade {
    let two = microrender::micro::two_sided(scene, p.tri);
    LeafShade {
        front: f.at(p.p, true),
        back: if two { f.at(p.p, false) } else { Rgb::ZERO },
        two_sided: two,
    }
}

struct Agreement {
    hole_fraction: f64,
    /// Light added by nodes covering rays that leave the scene, as a fraction of the total.
    escaped: f64,
    mean_bias: f64,
    median: f64,
    p90: f64,
}

fn hit_normal_cos(scene: &Scene, accel: &Accel, x: Vec3, ng: Vec3, d: Vec3) -> f32 {
    let ray = Ray::spawn(x, ng, d);
    accel
        .intersect(&ray)
        .map(|h| SurfaceHit::new(scene, &ray, &h).ng.dot(d).abs())
        .unwrap_or(1.0)
}

/// Micro-buffers against ray tracing of the same pixel directions, with the analytic field.
/// The first lobe of a gather point, placed off its surface on the side the hemisphere faces (as
/// `make_tasks` places it), with that side's geometric normal.
fn lobe_query<'a>(scene: &'a Scene, q: &MicroQuery) -> (LobeQuery<'a>, Vec3) {
    let ng = if q.ng.dot(q.ns) >= 0.0 { q.ng } else { -q.ng };
    let lq = LobeQuery {
        x: q.p + ng * ray_epsilon(q.p),
        frame: Frame::from_normal(q.ns),
        wo: q.wo,
        material: &scene.materials[q.material as usize],
        ctx: BsdfCtx {
            images: &scene.images,
            uv: q.uv,
        },
        lobe: 0,
        hemi: q.ns,
        ng,
    };
    (lq, ng)
}

fn agreement(scene: &Scene, points: usize, nqueries: usize, res: u32) -> Agreement {
    let accel = Accel::build(scene);
    let f = Field::new(scene);
    let pp = PointParams {
        points,
        candidates: 8,
        radius_factor: 1.5,
        seed: 1,
        cover_masks: true,
        density: None,
    };
    let h = build_hierarchy(scene, &pp, |p| shade(scene, &f, p));
    let queries = gather_points(scene, &accel, nqueries, 11);
    let mut buf = MicroBuffer::new(res);
    let mut stats = TraversalStats::default();
    let (mut disagree, mut total_px) = (0usize, 0usize);
    let (mut sum_micro, mut sum_rt) = (0.0f64, 0.0f64);
    let mut worst_rel = 0.0f64;
    let mut rels = vec![];
    let mut kinds = [0usize; 3];
    let (mut err_ok, mut err_bad, mut err_escaped) = (0.0f64, 0.0f64, 0.0f64);
    let (mut side_half, mut side_double, mut other_off) = (0usize, 0usize, 0usize);
    for q in &queries {
        let (lq, ng) = lobe_query(scene, q);
        let (m, ctx, x) = (lq.material, lq.ctx, lq.x);
        buffer::setup_directions(&lq, 0, Vec2::splat(0.5), &mut buf);
        buffer::traverse(&h, &lq, 1.0, &mut buf, &mut stats);
        let micro = buffer::sum(&h, &lq, &buf, &|_| Rgb::ZERO, &mut stats);
        // The same pixel directions, ray traced.
        let mut rt = Rgb::ZERO;
        for k in 0..(res * res) as usize {
            if buf.weight[k] == Rgb::ZERO {
                continue;
            }
            total_px += 1;
            let hit = traced(scene, &accel, &f, q.p, ng, buf.dir[k]);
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
                    let cos_in = hit_normal_cos(scene, &accel, q.p, ng, buf.dir[k]).max(0.2);
                    let true_hit = x + buf.dir[k] * t;
                    (node.center() - true_hit).length()
                        <= 2.0 * node.radius + 2.0 * t * pixel_radius / cos_in
                };
                let mv = if buf.index[k] == NO_NODE {
                    Rgb::ZERO
                } else {
                    h.nodes[buf.index[k] as usize].radiance_towards(x)
                };
                let dv = ((mv - l) * buf.weight[k]).element_sum() as f64;
                if ok {
                    err_ok += dv
                } else {
                    err_bad += dv
                }
                if ok && l.element_sum() > 0.0 {
                    let r = mv.element_sum() / l.element_sum();
                    if (r - 0.5).abs() < 0.1 {
                        side_half += 1
                    } else if (r - 2.0).abs() < 0.3 {
                        side_double += 1
                    } else if (r - 1.0).abs() > 0.1 {
                        other_off += 1
                    }
                }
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
            } else if buf.index[k] != NO_NODE {
                // The ray leaves the scene, yet a node covers it: light that is not there.
                let mv = h.nodes[buf.index[k] as usize].radiance_towards(x);
                err_escaped += (mv * buf.weight[k]).element_sum() as f64;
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
    let npx = (res * res) as f64;
    eprintln!(
        "well-placed pixels at half {side_half}, double {side_double}, otherwise off {other_off}"
    );
    eprintln!(
        "bias split: well-placed pixels {:+.4}, misplaced pixels {:+.4}, escaping rays covered {:+.4} (of the traced total)",
        err_ok / npx / sum_rt,
        err_bad / npx / sum_rt,
        err_escaped / npx / sum_rt
    );
    let a = Agreement {
        hole_fraction: disagree as f64 / total_px as f64,
        escaped: err_escaped / npx / sum_rt,
        mean_bias: sum_micro / sum_rt - 1.0,
        median: rels[rels.len() / 2],
        p90: rels[rels.len() * 9 / 10],
    };
    eprintln!(
        "{}: holes/disagreement {:.4} (empty {} nearer {} farther {}), mean bias {:+.4}, per-point rel. error median {:.4} p90 {:.4} worst {:.4}, visits/buffer {:.0}, post leaves/buffer {:.2}",
        scene.source.display(),
        a.hole_fraction,
        kinds[0],
        kinds[1],
        kinds[2],
        a.mean_bias,
        a.median,
        a.p90,
        worst_rel,
        stats.visits as f64 / stats.buffers as f64,
        stats.post_leaves as f64 / stats.buffers as f64
    );
    a
}

#[test]
fn micro_buffers_agree_with_ray_traced_directions() {
    let a = agreement(
        &microrender::scene::cornell::cornell_box(),
        200_000,
        300,
        16,
    );
    // Measured on this setup (200k points, R = 16, multi-jittered pixel pattern, nodes cut to
    // their boxes): holes 0.010, bias −0.007, median 0.0085, p90 0.023 (without the boxes 0.009,
    // −0.0105, 0.012, 0.025). Before discs were clipped at feature edges the bias read −0.004: nodes at the
    // rim of the box's open front covered +0.015 of light from rays that leave the box (now
    // +0.003), hiding the −0.02 of the rest. The bounds leave room for seed changes, not for a
    // regression.
    assert!(
        a.hole_fraction < 0.02,
        "hole/disagreement fraction {}",
        a.hole_fraction
    );
    assert!(a.mean_bias.abs() < 0.02, "mean bias {}", a.mean_bias);
    assert!(a.escaped < 0.006, "escaping rays covered: {}", a.escaped);
    assert!(
        a.median < 0.02 && a.p90 < 0.05,
        "per-point errors median {} p90 {}",
        a.median,
        a.p90
    );
}

fn shared_scene(rel: &str) -> Option<Scene> {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/scenes")
        .join(rel);
    if !p.exists() {
        assert!(
            std::env::var("MICRORENDER_REQUIRE_SHARED").is_err(),
            "{} missing",
            p.display()
        );
        eprintln!("skipping: {} not found", p.display());
        return None;
    }
    Some(microrender::scene::load::load(&p, &Default::default()).expect("scene loads"))
}

#[test]
fn micro_buffers_agree_on_sponza() {
    let Some(scene) = shared_scene("sponza-dabrovic/sponza.xml") else {
        return;
    };
    // Measured (300k points, multi-jittered pixel pattern, nodes cut to their boxes): R = 16
    // disagreement 0.049, bias −0.015, median per-point error 0.0175; R = 8 0.041, −0.013, 0.015
    // (without the boxes 0.050, −0.016, 0.018 and 0.042, −0.014, 0.016). Four fixes brought it there from −0.076 / −0.13:
    // inner nodes average the leaves facing each side (Sponza's closed `twosided` meshes hid
    // their inner faces in the mean), discs lie in their triangle's plane (not tilted by the
    // shading normal), point-blank discs of neighbouring facets seen from behind are skipped
    // as overhangs, and so are those of convex edges' other faces (within 3 radii, normals up to
    // a little past perpendicular). The bounds hold that level, not a regression.
    for (res, holes, bias, median) in [(16, 0.08, 0.025, 0.02), (8, 0.08, 0.025, 0.02)] {
        let a = agreement(&scene, 300_000, 200, res);
        assert!(
            a.hole_fraction < holes,
            "R={res}: disagreement {}",
            a.hole_fraction
        );
        assert!(
            a.mean_bias.abs() < bias,
            "R={res}: mean bias {}",
            a.mean_bias
        );
        assert!(
            a.median < median,
            "R={res}: per-point median error {}",
            a.median
        );
    }
}

#[test]
fn occlusion_culling_changes_no_pixel() {
    // Glossy lobes too: at grazing angles most of their pixels hold no sample, and tiles of a
    // single sample occur (one whose cone read as empty left its pixel out of the test).
    let mut glossy = microrender::scene::cornell::cornell_box();
    for (m, (alpha, distribution)) in glossy.materials.iter_mut().zip([
        (0.3, Microfacet::Ggx),
        (0.2, Microfacet::Beckmann),
        (0.15, Microfacet::Ggx),
    ]) {
        m.bsdf = Bsdf::Dielectric {
            eta: 1.5,
            alpha,
            reflect: Rgb::splat(0.95),
            transmit: Rgb::splat(0.9),
            distribution,
        };
    }
    let mut scenes = vec![microrender::scene::cornell::cornell_box(), glossy];
    scenes.extend(shared_scene("sponza-dabrovic/sponza.xml"));
    for scene in &scenes {
        let accel = Accel::build(scene);
        let f = Field::new(scene);
        let pp = PointParams {
            points: 100_000,
            ..Default::default()
        };
        let h = build_hierarchy(scene, &pp, |p| shade(scene, &f, p));
        let queries = gather_points(scene, &accel, 120, 7);
        let mut rng = Pcg32::new(3, 9);
        for (res, threshold) in [(8, 1.0), (8, 4.0), (16, 1.0), (16, 16.0)] {
            let mut bufs = [0; 2].map(|_| MicroBuffer::new(res));
            let mut stats = [TraversalStats::default(); 2];
            let (mut exact, mut flushed) = (0, 0);
            for q in &queries {
                let (lq, _) = lobe_query(scene, q);
                let (pattern, jitter) = (rng.next_u32(), rng.next_2d());
                let post_before = stats[0].post_leaves;
                for (v, occlusion) in [false, true].into_iter().enumerate() {
                    buffer::setup_directions(&lq, pattern, jitter, &mut bufs[v]);
                    buffer::traverse_with(
                        &h,
                        &lq,
                        threshold,
                        occlusion,
                        &mut bufs[v],
                        &mut stats[v],
                    );
                }
                // Culling is exact: the same pixels, node for node, also where the post list
                // filled up and was resolved at a moment culling shifts (ties between
                // overlapping discs go to the nearest centre, whatever the order).
                assert_eq!(bufs[0].index, bufs[1].index, "R={res} t={threshold}");
                assert_eq!(bufs[0].depth, bufs[1].depth);
                if stats[0].post_leaves - post_before <= buffer::MAX_POST as u64 {
                    exact += 1;
                } else {
                    flushed += 1;
                }
            }
            let visits = stats.map(|s| s.visits as f64 / queries.len() as f64);
            eprintln!(
                "{}: R={res} threshold {threshold}: visits/buffer {:.0} → {:.0} culled ({} subtrees); {exact} buffers with a short post list, {flushed} with a full one",
                scene.source.display(),
                visits[0],
                visits[1],
                stats[1].occluded
            );
            assert_eq!(stats[0].occluded, 0);
            // Both kinds must occur (measured, of 120 buffers with a short list: 16 in Sponza at
            // R = 16 threshold 1, 54 at R = 8, 96–120 elsewhere).
            assert!(
                exact >= 10,
                "{exact} with a short list, {flushed} with a full one"
            );
            // Measured: culling leaves 0.85–0.88 of the visits in the Cornell box (0.83–0.88 in
            // rough glass), 0.58–0.67 in Sponza (100k points, R = 8 and 16).
            assert!(
                visits[1] < 0.9 * visits[0],
                "occlusion culling must prune: {visits:?}"
            );
        }
    }
}

#[test]
fn gather_batch_is_deterministic_and_matches_single_points() {
    let scene = microrender::scene::cornell::cornell_box();
    let accel = Accel::build(&scene);
    let points = PointParams {
        points: 30_000,
        ..Default::default()
    };
    let f = Field::new(&scene);
    let h = build_hierarchy(&scene, &points, |p| shade(&scene, &f, p));
    let q = gather_points(&scene, &accel, 600, 5);
    let bg = |_: Vec3| Rgb::ZERO;
    for threshold in [1.0, 16.0] {
        let params = MicroParams {
            points,
            resolution: 8,
            threshold,
        };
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
        // Each point alone (a fresh buffer, no point before it) gathers what it gathers in the
        // batch: a render's slices group the points as its timing goes.
        let alone: Vec<Rgb> = q
            .iter()
            .map(|p| gather_batch(&h, &scene, std::slice::from_ref(p), &params, &bg).0[0])
            .collect();
        let differ = one.iter().zip(&alone).filter(|(a, b)| a != b).count();
        assert_eq!(
            differ,
            0,
            "threshold {threshold}: {differ} of {} points differ alone",
            q.len()
        );
    }
}

#[test]
fn micro_cache_round_trips_and_refuses_other_parameters() {
    use microrender::micro::cache::{MicroKey, load, save};
    use microrender::photon::PhotonSettings;
    use microrender::photon::cache::CacheKey;
    let scene = microrender::scene::cornell::cornell_box();
    let f = Field::new(&scene);
    let pp = PointParams {
        points: 5_000,
        ..Default::default()
    };
    let h = build_hierarchy(&scene, &pp, |p| shade(&scene, &f, p));
    let dir = std::env::temp_dir().join(format!("mr-micro-cache-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("h.bin");
    let s = PhotonSettings::default();
    let key = MicroKey::new(CacheKey::new(&scene, &s, 0), &pp, &s);
    assert!(load(&file, &key).unwrap().is_none(), "no file yet");
    save(&file, &key, &h).unwrap();
    let back = load(&file, &key).unwrap().expect("cache hit");
    assert_eq!(back.nodes, h.nodes);
    let other = MicroKey::new(
        CacheKey::new(&scene, &s, 0),
        &PointParams {
            points: 6_000,
            ..pp
        },
        &s,
    );
    let e = load(&file, &other).unwrap_err().to_string();
    assert!(e.contains("point parameters differ"), "{e}");
    // Leaves depend on the gather paths that light them: their bounces, the close-hit length,
    // the rays per leaf.
    for changed in [
        PhotonSettings {
            fg_bounces: s.fg_bounces + 1,
            ..s.clone()
        },
        PhotonSettings {
            fg_min_pathlen: s.fg_min_pathlen * 2.0,
            ..s.clone()
        },
        PhotonSettings {
            micro: microrender::gather::micro::MicroSettings {
                leaf_rays: s.micro.leaf_rays + 1,
                ..s.micro.clone()
            },
            ..s.clone()
        },
    ] {
        let other = MicroKey::new(CacheKey::new(&scene, &s, 0), &pp, &changed);
        let e = load(&file, &other).unwrap_err().to_string();
        assert!(e.contains("the leaves' lighting differs"), "{e}");
    }
    let reseeded = MicroKey::new(CacheKey::new(&scene, &s, 1), &pp, &s);
    assert!(
        load(&file, &reseeded)
            .unwrap_err()
            .to_string()
            .contains("photon maps differ")
    );
    std::fs::write(&file, b"not a cache at all").unwrap();
    assert!(
        load(&file, &key)
            .unwrap_err()
            .to_string()
            .contains("not a micro cache")
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// 20 000 best-candidate points on `s`, each leaf white on both sides.
fn white_two_sided_points(
    s: &Scene,
    seed: u64,
) -> (
    Vec<microrender::micro::points::SurfacePoint>,
    Vec<LeafShade>,
) {
    let pts = microrender::micro::points::generate(
        s,
        &PointParams {
            points: 20_000,
            candidates: 8,
            radius_factor: 1.5,
            seed,
            cover_masks: true,
            density: None,
        },
    );
    let shade = vec![
        LeafShade {
            front: Rgb::ONE,
            back: Rgb::ONE,
            two_sided: true,
        };
        pts.len()
    ];
    (pts, shade)
}

/// A scene of one two-sided diffuse mesh (`pos`, `tris`) and the hierarchy of its white points.
fn white_mesh(
    name: &str,
    pos: &[Vec3],
    tris: &[[u32; 3]],
    seed: u64,
) -> (Scene, microrender::micro::hierarchy::Hierarchy, f64) {
    let mut s = Scene::empty(name);
    s.materials.push(microrender::material::Material::diffuse(
        name,
        Rgb::splat(0.5),
    ));
    s.add_mesh(pos, &[], &[], tris, 0, true);
    let (pts, shade) = white_two_sided_points(&s, seed);
    let inside = pts.iter().filter(|p| p.inside).count() as f64 / pts.len() as f64;
    let h = microrender::micro::hierarchy::Hierarchy::build(pts, &shade);
    (s, h, inside)
}

/// Of 50 gather points `at(rng)` (diffuse, facing `normal`; R = 8, threshold 16), the pixel rays
/// that `aimed(x, d)` selects, and the share of them that show no node.
fn rays_and_holes(
    s: &Scene,
    h: &microrender::micro::hierarchy::Hierarchy,
    mut rng: Pcg32,
    at: impl Fn(&mut Pcg32) -> Vec3,
    normal: Vec3,
    aimed: impl Fn(Vec3, Vec3) -> bool,
) -> (usize, f64) {
    let mut buf = MicroBuffer::new(8);
    let mut stats = TraversalStats::default();
    let (mut rays, mut holes) = (0usize, 0usize);
    for _ in 0..50 {
        let x = at(&mut rng);
        let lq = facing_query(s, x, normal);
        buffer::setup_directions(&lq, rng.next_u32(), rng.next_2d(), &mut buf);
        buffer::traverse(h, &lq, 16.0, &mut buf, &mut stats);
        for k in 0..64 {
            if buf.weight[k] != Rgb::ZERO && aimed(x, buf.dir[k]) {
                rays += 1;
                holes += (buf.index[k] == NO_NODE) as usize;
            }
        }
    }
    (rays, holes as f64 / rays.max(1) as f64)
}

/// The diffuse lobe of `s`'s first material at `x`, its normal along `normal`.
fn facing_query(s: &Scene, x: Vec3, normal: Vec3) -> LobeQuery<'_> {
    LobeQuery {
        x,
        frame: Frame::from_normal(normal),
        wo: Vec3::Z,
        material: &s.materials[0],
        ctx: BsdfCtx {
            images: &s.images,
            uv: Vec2::ZERO,
        },
        lobe: 0,
        hemi: normal,
        ng: normal,
    }
}

/// A wall at z = 1 with a square window |x|, |y| < 0.5, seen from gather points below it: discs
/// near the window's rim must not reach across it (the light through a window is the scene's
/// brightest), and clipping them must not open holes in the wall. Measured (20k points, R = 16):
/// window pixels covered 0.069 → 0.005 at threshold 0.25 and 0.156 → 0.032 at threshold 1 (the
/// rest: flat nodes one clip line cannot cut, such as those at the window's corners), wall holes
/// 0.002 → 0.002 and 0 → 0.
#[test]
fn discs_stop_at_a_window_rim() {
    use microrender::micro::hierarchy::Hierarchy;
    let mut s = Scene::empty("window");
    s.materials.push(microrender::material::Material::diffuse(
        "wall",
        Rgb::splat(0.5),
    ));
    let v = |x: f32, y: f32| Vec3::new(x, y, 1.0);
    let (o, i) = (2.0, 0.5);
    let pos = [
        v(-o, -o),
        v(o, -o),
        v(o, o),
        v(-o, o),
        v(-i, -i),
        v(i, -i),
        v(i, i),
        v(-i, i),
    ];
    let tris: Vec<[u32; 3]> = (0..4u32)
        .flat_map(|k| {
            let (a, b) = (k, (k + 1) % 4);
            [[a, b, b + 4], [a, b + 4, a + 4]]
        })
        .collect();
    s.add_mesh(&pos, &[], &[], &tris, 0, true);
    let (pts, shade) = white_two_sided_points(&s, 2);
    let unclipped: Vec<_> = pts
        .iter()
        .map(|p| microrender::micro::points::SurfacePoint { clip: None, ..*p })
        .collect();
    let measure = |h: &Hierarchy, threshold: f32| {
        let mut rng = Pcg32::new(5, 1);
        let mut buf = MicroBuffer::new(16);
        let mut stats = TraversalStats::default();
        let (mut window, mut leaked, mut wall, mut holes) = (0usize, 0usize, 0usize, 0usize);
        for _ in 0..200 {
            let u = rng.next_2d();
            let x = Vec3::new(2.0 * u.x - 1.0, 2.0 * u.y - 1.0, 0.0);
            let lq = facing_query(&s, x, Vec3::Z);
            buffer::setup_directions(&lq, rng.next_u32(), rng.next_2d(), &mut buf);
            buffer::traverse(h, &lq, threshold, &mut buf, &mut stats);
            for k in 0..256 {
                let d = buf.dir[k];
                if buf.weight[k] == Rgb::ZERO || d.z <= 0.0 {
                    continue;
                }
                let q = x + d * ((1.0 - x.z) / d.z);
                let filled = buf.index[k] != NO_NODE;
                if q.x.abs() < i && q.y.abs() < i {
                    window += 1;
                    leaked += filled as usize;
                } else if q.x.abs() < o && q.y.abs() < o {
                    wall += 1;
                    holes += !filled as usize;
                }
            }
        }
        (leaked as f64 / window as f64, holes as f64 / wall as f64)
    };
    let (plain, clipped) = (
        Hierarchy::build(unclipped, &shade),
        Hierarchy::build(pts, &shade),
    );
    for threshold in [0.25, 1.0] {
        let (leak0, holes0) = measure(&plain, threshold);
        let (leak1, holes1) = measure(&clipped, threshold);
        eprintln!(
            "threshold {threshold}: window leak {leak0:.4} → {leak1:.4}, wall holes {holes0:.4} → {holes1:.4}"
        );
        assert!(
            leak0 > 0.02,
            "the unclipped discs must reach across the rim ({leak0})"
        );
        assert!(
            leak1 < 0.3 * leak0,
            "clipped discs still cover {leak1} of the window"
        );
        assert!(
            holes1 < 0.01 && holes1 <= holes0 * 1.5 + 0.002,
            "holes {holes0} → {holes1}"
        );
    }
}

/// A curved node's sphere proxy stands where its surface is not: a segment of a thin square bar
/// (a rail, a frame, a moulding: 4 long, 0.04 thick) is a convex cluster whose coverage disc of
/// its whole area is twice as wide as the bar. Seen from a little way off at a coarse threshold,
/// the boxes the flags carry must keep coarse nodes from claiming rays that pass beside the bar,
/// and must not open holes where rays meet it.
#[test]
fn node_boxes_keep_coarse_nodes_off_rays_that_pass_beside_them() {
    use microrender::micro::hierarchy::{Hierarchy, NODE_TWO_SIDED, has_box};
    let mut s = Scene::empty("bar");
    s.materials.push(microrender::material::Material::diffuse(
        "bar",
        Rgb::splat(0.5),
    ));
    let (l, w) = (2.0f32, 0.04f32);
    // Four long faces around the x axis, corners (y, z) ∈ {0, w}².
    let corners = [(0.0, 0.0), (w, 0.0), (w, w), (0.0, w)];
    let mut pos = vec![];
    for &(y, z) in &corners {
        pos.push(Vec3::new(-l, y, z));
        pos.push(Vec3::new(l, y, z));
    }
    let tris: Vec<[u32; 3]> = (0..4u32)
        .flat_map(|k| {
            let (a, b) = (2 * k, 2 * ((k + 1) % 4));
            [[a, a + 1, b + 1], [a, b + 1, b]]
        })
        .collect();
    s.add_mesh(&pos, &[], &[], &tris, 0, true);
    let (pts, shade) = white_two_sided_points(&s, 4);
    let boxed = Hierarchy::build(pts, &shade);
    let mut unboxed = boxed.clone();
    let mut with_box = 0;
    for n in &mut unboxed.nodes {
        if has_box(n.flags) {
            n.flags &= NODE_TWO_SIDED;
            with_box += 1;
        }
    }
    assert!(with_box > 1000, "{with_box} nodes with a box");
    // Whether the ray meets the bar widened by `pad` on every side.
    let meets = |x: Vec3, d: Vec3, pad: f32| {
        let (lo, hi) = (Vec3::new(-l, 0.0, 0.0) - pad, Vec3::new(l, w, w) + pad);
        let (t0, t1) = buffer::box_span(lo, hi, x, d);
        t0 <= t1
    };
    let measure = |h: &Hierarchy| {
        let mut rng = Pcg32::new(9, 2);
        let mut buf = MicroBuffer::new(16);
        let mut stats = TraversalStats::default();
        let (mut beside, mut claimed, mut on_bar, mut holes) = (0usize, 0usize, 0usize, 0usize);
        for _ in 0..200 {
            let u = rng.next_2d();
            let x = Vec3::new(
                2.0 * u.x - 1.0,
                0.15 + 0.3 * u.y,
                0.15 + 0.3 * rng.next_f32(),
            );
            let facing = (Vec3::new(x.x, 0.5 * w, 0.5 * w) - x).normalize();
            let lq = facing_query(&s, x, facing);
            buffer::setup_directions(&lq, rng.next_u32(), rng.next_2d(), &mut buf);
            buffer::traverse(h, &lq, 4.0, &mut buf, &mut stats);
            for k in 0..256 {
                if buf.weight[k] == Rgb::ZERO {
                    continue;
                }
                let (d, filled) = (buf.dir[k], buf.index[k] != NO_NODE);
                if meets(x, d, 0.0) {
                    on_bar += 1;
                    holes += !filled as usize;
                } else if meets(x, d, w) && !meets(x, d, 0.25 * w) {
                    // Passing beside the bar, farther than a leaf disc reaches.
                    beside += 1;
                    claimed += filled as usize;
                }
            }
        }
        (claimed as f64 / beside as f64, holes as f64 / on_bar as f64)
    };
    // Cover masks do the same job along their view lines: without them, the boxes alone. A mask
    // is a parallel view along the nearest of 13 lines, up to 28° off the pixel's ray: across a
    // long node that parallax leaves holes on the bar's edges. Measured: 0.0097 of the rays that
    // meet the bar find no node without masks; 0.045 with masks rasterised exactly along their
    // lines; 0.026 with discs widened to how they look from 28° off (kept); dilating the exact
    // masks by a cell left 0.039 and let nodes claim six times as many rays beside the bar.
    let masked_only = unboxed.clone();
    unboxed.cover_masks.clear();
    let mut boxed_only = boxed.clone();
    boxed_only.cover_masks.clear();
    let (claimed0, holes0) = measure(&unboxed);
    let (claimed1, holes1) = measure(&boxed_only);
    let (claimed2, holes2) = measure(&masked_only);
    let (claimed3, holes3) = measure(&boxed);
    eprintln!(
        "rays beside the bar claimed {claimed0:.4} → {claimed1:.4} (boxes) / {claimed2:.4} (masks) / {claimed3:.4} (both), holes on it {holes0:.4} → {holes1:.4} / {holes2:.4} / {holes3:.4}"
    );
    for (what, claimed, holes) in [
        ("masked", claimed2, holes2),
        ("boxed and masked", claimed3, holes3),
    ] {
        assert!(
            claimed < 0.2 * claimed0,
            "{what} nodes still claim {claimed} of the rays beside the bar"
        );
        assert!(holes <= holes0 + 0.03, "{what}: holes {holes0} → {holes}");
    }
    assert!(
        claimed0 > 0.02,
        "without boxes coarse nodes must reach beside the bar ({claimed0})"
    );
    assert!(
        claimed1 < 0.2 * claimed0,
        "boxed nodes still claim {claimed1} of the rays beside the bar"
    );
    assert!(holes1 <= holes0 + 0.01, "holes {holes0} → {holes1}");
}

/// A floor meeting a wall, and a gather point on the floor 0.9 mm from the wall: the wall fills
/// half its hemisphere from a millimetre away. Its flat nodes once counted as seen edge-on (the
/// tolerance meant for the gather point's own plane, a thousandth of their radius plus twice
/// `ray_epsilon`, exceeds 0.9 mm here), so parts of the wall vanished and rays went through it:
/// in the living room, a ceiling moulding against its wall read 0.71 where ray tracing reads
/// 0.035.
#[test]
fn a_wall_a_millimetre_from_the_gather_point_is_seen() {
    // Floor z = 0 over [0, 8]², wall y = 0 over x ∈ [0, 8], z ∈ [0, 3]: a room's size, so that
    // the old tolerance (ray_epsilon at x ≈ 5 and a thousandth of metre-sized nodes) exceeds
    // the 0.9 mm.
    let pos = [
        Vec3::new(0.0, 0.0, 0.0),
        Vec3::new(8.0, 0.0, 0.0),
        Vec3::new(8.0, 8.0, 0.0),
        Vec3::new(0.0, 8.0, 0.0),
        Vec3::new(0.0, 0.0, 3.0),
        Vec3::new(8.0, 0.0, 3.0),
    ];
    // The wall's normal faces the gather point: seen from behind, its leaves at point-blank
    // range would be skipped as overhangs, which is another rule.
    let tris = [[0, 1, 2], [0, 2, 3], [0, 5, 1], [0, 4, 5]];
    let (s, h, _) = white_mesh("corner", &pos, &tris, 8);
    let (toward_wall, holes) = rays_and_holes(
        &s,
        &h,
        Pcg32::new(2, 8),
        |rng| {
            Vec3::new(
                1.0 + 2.0 * rng.next_f32(),
                0.0009,
                ray_epsilon(Vec3::splat(4.0)),
            )
        },
        Vec3::Z,
        // Rays meeting the wall's plane well inside the wall.
        |x, d| {
            let p = x + d * (-x.y / d.y);
            d.y < -0.05 && p.x > 0.1 && p.x < 7.9 && p.z < 2.9
        },
    );
    eprintln!("corner: {toward_wall} rays toward the wall, {holes:.4} holes");
    assert!(toward_wall > 500, "{toward_wall} rays");
    // Measured: 0.496 with the old tolerance, 0.397 at 77d8fbc, 0.398 with cover masks. Most of
    // the rest meet the wall within millimetres of the corner line, where its leaves stand
    // clipped at the feature edge: a known limit of clipped discs at a crease seen from on it.
    // The bound keeps those as they are (the points and rays are seeded, so the figure is
    // fixed up to rounding).
    assert!(holes < 0.42, "the wall is missing from {holes} of its rays");
}

/// Photon settings from `cli` (over the defaults) and the photon maps they build on `sc`.
fn photon_maps(
    sc: &microrender::integrator::SceneContext,
    cli: &[(&str, &str)],
) -> (
    microrender::photon::PhotonSettings,
    microrender::photon::PhotonMaps,
) {
    let cli: Vec<(String, String)> = cli
        .iter()
        .map(|(a, b)| (a.to_string(), b.to_string()))
        .collect();
    let (settings, _) = microrender::photon::PhotonSettings::resolve(&[], "test", &cli).unwrap();
    let maps = microrender::photon::PhotonMaps::build(sc, &settings, 1, true);
    (settings, maps)
}

fn gather_context<'a>(
    sc: &'a microrender::integrator::SceneContext,
    maps: &'a microrender::photon::PhotonMaps,
    settings: &'a microrender::photon::PhotonSettings,
    stats: &'a microrender::gather::GatherStats,
) -> microrender::gather::GatherContext<'a> {
    microrender::gather::GatherContext {
        sc,
        maps,
        settings,
        stats,
    }
}

/// Leaves that read the photon maps (`micro_leaf_rays=0`) must read them as the ray-traced gather reads them at its hits: along the
/// shading normal. The Cornell box with shading normals tilted by 35° (beyond the maps' 25.8°
/// normal test): read along the faceted geometric normal, leaves miss most radiance-map entries
/// and fall back to density estimates whose photons fail the same test. Compared pixel by pixel
/// where a micro-buffer pixel's leaf sits at the ray-traced hit: the leaf's radiance against the
/// lookup at the hit. Measured: 1.005 along the shading normal, 0 along the geometric one.
#[test]
fn leaves_read_the_photon_maps_along_the_shading_normal() {
    use microrender::gather::micro::shade_leaf;
    use microrender::integrator::SceneContext;
    use microrender::integrator::photon::face_forward;
    let mut s = microrender::scene::cornell::cornell_box();
    // Every face's shading normal tilted 35° off its plane, the same way across the face (its
    // vertices are its own), as a coarse smooth-shaded mesh has it near its facets' edges.
    s.normals = vec![Vec3::ZERO; s.positions.len()];
    for t in 0..s.triangles.len() {
        let ng = s.tri_normal(t as u32);
        let side = ng.cross(Vec3::new(0.3, 0.5, 0.8).normalize()).normalize();
        for k in s.triangles[t].v {
            s.normals[k as usize] = (ng * 0.82 + side * 0.57).normalize();
        }
        s.triangles[t].flags |= microrender::scene::TRI_SMOOTH;
    }
    let accel = Accel::build(&s);
    let sc = SceneContext::new(&s, &accel);
    let (settings, maps) = photon_maps(
        &sc,
        &[
            ("diffuse_photons", "200000"),
            ("diffuse_radius", "25"),
            ("bounces", "8"),
        ],
    );
    let queries = gather_points(&s, &accel, 200, 5);
    let pp = PointParams {
        points: 100_000,
        ..Default::default()
    };
    let ratio = |h: &microrender::micro::hierarchy::Hierarchy| {
        let leaf_of: std::collections::HashMap<u32, usize> = h
            .leaf_nodes()
            .into_iter()
            .enumerate()
            .map(|(k, n)| (n, k))
            .collect();
        let mut buf = MicroBuffer::new(16);
        let mut stats = TraversalStats::default();
        let (mut sum_leaf, mut sum_hit) = (0.0f64, 0.0f64);
        for q in &queries {
            let m = &s.materials[q.material as usize];
            let ng = if q.ng.dot(q.ns) >= 0.0 { q.ng } else { -q.ng };
            let lq = LobeQuery {
                x: q.p + ng * ray_epsilon(q.p),
                frame: Frame::from_normal(q.ns),
                wo: q.wo,
                material: m,
                ctx: BsdfCtx {
                    images: &s.images,
                    uv: q.uv,
                },
                lobe: 0,
                hemi: q.ns,
                ng,
            };
            buffer::setup_directions(&lq, 0, Vec2::splat(0.5), &mut buf);
            buffer::traverse(h, &lq, 1.0, &mut buf, &mut stats);
            for k in 0..256 {
                let Some(&leaf) = leaf_of.get(&buf.index[k]) else {
                    continue;
                };
                let d = buf.dir[k];
                let ray = Ray::spawn(q.p, ng, d);
                let Some(hh) = accel.intersect(&ray) else {
                    continue;
                };
                let hit = SurfaceHit::new(&s, &ray, &hh);
                let p = &h.points[leaf];
                if (p.p - hit.p).length() > 2.0 * p.radius {
                    continue;
                }
                let hm = &s.materials[s.triangles[hit.tri as usize].material as usize];
                let rho = hm.diffuse_reflectance(&BsdfCtx {
                    images: &s.images,
                    uv: hit.uv,
                });
                let at_hit = maps.gathered_radiance(hit.p, face_forward(hit.ng, hit.ns, -d), rho);
                sum_hit += at_hit.element_sum() as f64;
                sum_leaf += h.nodes[buf.index[k] as usize]
                    .radiance_towards(lq.x)
                    .element_sum() as f64;
            }
        }
        sum_leaf / sum_hit
    };
    let stats = microrender::gather::GatherStats::default();
    let gctx = gather_context(&sc, &maps, &settings, &stats);
    let along_shading = ratio(&build_hierarchy(&s, &pp, |p| shade_leaf(&gctx, p, 0)));
    let along_geometric = ratio(&build_hierarchy(&s, &pp, |p| {
        let faceted = microrender::micro::points::SurfacePoint { ns: p.n, ..*p };
        shade_leaf(&gctx, &faceted, 0)
    }));
    eprintln!(
        "leaf radiance / ray-traced lookup at the same place: shading normals {along_shading:.4}, geometric {along_geometric:.4}"
    );
    assert!(
        (along_shading - 1.0).abs() < 0.03,
        "leaves at {along_shading} of the ray-traced lookups"
    );
    assert!(
        (along_geometric - 1.0).abs() > 2.0 * (along_shading - 1.0).abs(),
        "the test must tell the normals apart ({along_geometric})"
    );
}

/// The cosine lobe's shortcut in `rim_pdf_max` returns exactly what the four rim points give
/// through the generic pdf (one- and two-sided diffuse from both sides, plastic's diffuse lobe,
/// a blend's), and a glossy lobe still takes the generic path.
#[test]
fn rim_pdf_shortcut_matches_the_four_rim_points() {
    use microrender::material::{Bsdf, Coating, Material, Microfacet};
    use microrender::texture::Tex;
    let mut two = Material::diffuse("two", Rgb::splat(0.5));
    two.two_sided = true;
    let plastic = Bsdf::Plastic {
        diffuse: Tex::Const(Rgb::splat(0.4)),
        specular: Rgb::ONE,
        eta: 1.5,
        alpha: 0.2,
        nonlinear: false,
        distribution: Microfacet::Ggx,
        coating: Coating::Interface,
    };
    let mut plastic_m = Material::diffuse("plastic", Rgb::ZERO);
    plastic_m.bsdf = plastic.clone();
    let mut blend = Material::diffuse("blend", Rgb::ZERO);
    blend.bsdf = Bsdf::Blend {
        a: Box::new(plastic),
        b: Box::new(Bsdf::Diffuse {
            reflectance: Tex::Const(Rgb::splat(0.7)),
        }),
        weight: Tex::Const(Rgb::splat(0.3)),
    };
    let cases = [
        (Material::diffuse("one", Rgb::splat(0.5)), 0, true),
        (two, 0, true),
        (plastic_m.clone(), 1, true),
        (plastic_m, 0, false),
        (blend.clone(), 2, true),
        (blend, 1, true),
    ];
    let images = vec![];
    let mut rng = Pcg32::new(17, 3);
    for (m, lobe, cosine) in &cases {
        assert_eq!(m.lobe_is_cosine(*lobe), *cosine, "{}", m.name);
        for _ in 0..20_000 {
            let sphere = |u: Vec2| {
                let z = 1.0 - 2.0 * u.x;
                let r = (1.0 - z * z).max(0.0).sqrt();
                let phi = 2.0 * std::f32::consts::PI * u.y;
                Vec3::new(r * phi.cos(), r * phi.sin(), z)
            };
            let (wl, wo) = (sphere(rng.next_2d()), sphere(rng.next_2d()));
            let sin_beta = rng.next_f32() * 1.2;
            let q = LobeQuery {
                x: Vec3::ZERO,
                frame: Frame::from_normal(Vec3::Z),
                wo,
                material: m,
                ctx: BsdfCtx {
                    images: &images,
                    uv: Vec2::ZERO,
                },
                lobe: *lobe,
                hemi: Vec3::Z,
                ng: Vec3::Z,
            };
            let s = sin_beta.min(1.0);
            let c = (1.0 - s * s).max(0.0).sqrt();
            let f = Frame::from_normal(wl);
            let mut want = 0.0f32;
            for (a, b) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
                let w = wl * c + (f.s * a + f.t * b) * s;
                want = want.max(m.lobe_pdf(&q.ctx, *lobe, wo, w));
            }
            let got = buffer::rim_pdf_max(&q, *cosine, wl, sin_beta);
            assert_eq!(got.to_bits(), want.to_bits(), "{} wl {wl} wo {wo}", m.name);
        }
    }
}

#[test]
fn microbuffer_debug_table_matches_its_image_and_the_traced_hits() {
    use microrender::micro::debug::{self, Traced};
    let scene = microrender::scene::cornell::cornell_box();
    let accel = Accel::build(&scene);
    let f = Field::new(&scene);
    let pp = PointParams {
        points: 50_000,
        candidates: 8,
        radius_factor: 1.5,
        seed: 1,
        cover_masks: true,
        density: None,
    };
    let h = build_hierarchy(&scene, &pp, |p| shade(&scene, &f, p));
    // A point on the floor: it sees the box's ceiling and walls, not the open front.
    let q = gather_points(&scene, &accel, 20, 5)
        .into_iter()
        .max_by(|a, b| a.ns.y.total_cmp(&b.ns.y))
        .unwrap();
    let ng = if q.ng.dot(q.ns) >= 0.0 { q.ng } else { -q.ng };
    let params = MicroParams {
        points: pp,
        resolution: 8,
        threshold: 1.0,
    };
    let reference = |_: Vec3, d: Vec3| match traced(&scene, &accel, &f, q.p, ng, d) {
        Some((distance, radiance)) => Traced {
            radiance,
            distance,
            material: 0,
        },
        None => Traced::MISS,
    };
    let zoom = 2;
    let dbg = debug::microbuffer_image(&h, &scene, &q, &params, &reference, zoom);
    let mut lines = dbg.table.lines();
    assert_eq!(Some(debug::TABLE_HEADER.trim_end()), lines.next());
    let (mut rows, mut near) = (0usize, 0usize);
    for line in lines {
        let cols: Vec<&str> = line.split('\t').collect();
        assert_eq!(cols.len(), 16, "{line}");
        let c: Vec<f64> = cols[..12].iter().map(|v| v.parse().unwrap()).collect();
        // The owning node's kind and leaf count agree with each other.
        let leaves: u32 = cols[15].parse().unwrap();
        match cols[14] {
            "leaf" | "leaf-clipped" => assert_eq!(leaves, 1, "{line}"),
            "flat" | "flat-boxed" | "flat-clipped" | "curved" | "curved-boxed" => {
                assert!(leaves > 1, "{line}")
            }
            "-" => assert_eq!(c[4], -1.0, "{line}"),
            other => panic!("unknown node kind {other}"),
        }
        let (lobe, i, j) = (c[0] as u32, c[1] as u32, c[2] as u32);
        // The image's left panel shows the table's radiance column.
        let (x, y) = (i * zoom, lobe * (8 * zoom + zoom) + j * zoom);
        let shown = microrender::math::luminance(dbg.pixels[(y * dbg.width + x) as usize]);
        assert!(
            (shown as f64 - c[6]).abs() < 1e-3,
            "{line}: image shows {shown}"
        );
        // In the closed part of the box the exact leaf disc sits where the ray-traced hit is.
        if c[10].is_finite() {
            rows += 1;
            near += ((c[8] - c[10]).abs() <= 0.05 * c[10]) as usize;
        }
    }
    assert!(rows > 32, "only {rows} pixels hit the box");
    assert!(
        near as f64 >= 0.9 * rows as f64,
        "{near} of {rows} exact leaf hits lie near the traced hit"
    );
}

/// Diffuse leaves lit by a gather of their own (`micro_leaf_rays`) carry exactly the light a
/// close hit of the ray-traced gather gets: a floor (ρ = 0.5) under a directional light at 60°
/// from the zenith, half of it in the shadow of a black wall, and nothing else. Gather rays meet
/// only the black wall or escape, and the light is a delta, so every lit leaf must read
/// ρ/π · E · cos θ and every shadowed one 0, to float precision; the floor's back (one-sided)
/// reads 0. Leaves that read the radiance map blur the shadow's edge over the photon radius
/// instead (measured below: their mean relative error).
#[test]
fn gathered_leaves_match_the_analytic_light_of_a_shadowed_floor() {
    use microrender::gather::micro::shade_leaf;
    use microrender::integrator::SceneContext;
    use microrender::light::Light;
    let mut s = Scene::empty("shadowed floor");
    let rho = 0.5;
    s.materials.push(microrender::material::Material::diffuse(
        "floor",
        Rgb::splat(rho),
    ));
    s.materials
        .push(microrender::material::Material::diffuse("wall", Rgb::ZERO));
    let floor = [
        Vec3::new(-1.0, 0.0, -1.0),
        Vec3::new(1.0, 0.0, -1.0),
        Vec3::new(1.0, 0.0, 1.0),
        Vec3::new(-1.0, 0.0, 1.0),
    ];
    s.add_mesh(&floor, &[], &[], &[[0, 2, 1], [0, 3, 2]], 0, true);
    // A wall along z at x = 0, 0.5 high, beside the floor's middle: its shadow falls on x > 0.
    let wall = [
        Vec3::new(0.0, 0.0, -2.0),
        Vec3::new(0.0, 0.0, 2.0),
        Vec3::new(0.0, 0.5, 2.0),
        Vec3::new(0.0, 0.5, -2.0),
    ];
    s.add_mesh(&wall, &[], &[], &[[0, 1, 2], [0, 2, 3]], 1, true);
    let theta = 60f32.to_radians();
    let dir = Vec3::new(theta.sin(), -theta.cos(), 0.0);
    let e = 2.0;
    s.lights.push(Light::Directional {
        dir,
        irradiance: Rgb::splat(e),
    });
    let accel = Accel::build(&s);
    let sc = SceneContext::new(&s, &accel);
    let (settings, maps) = photon_maps(
        &sc,
        &[("diffuse_photons", "100000"), ("diffuse_radius", "0.1")],
    );
    let stats = microrender::gather::GatherStats::default();
    let gctx = gather_context(&sc, &maps, &settings, &stats);
    let pts = microrender::micro::points::generate(
        &s,
        &PointParams {
            points: 2_000,
            ..Default::default()
        },
    );
    let lit = rho / std::f32::consts::PI * e * theta.cos();
    let (mut checked, mut map_error) = (0usize, 0.0f64);
    for p in pts
        .iter()
        .filter(|p| s.triangles[p.tri as usize].material == 0)
    {
        let shadowed = accel.occluded(&Ray::spawn(p.p, p.n, -dir));
        let expected = if shadowed { 0.0 } else { lit };
        let gathered = shade_leaf(&gctx, p, 4);
        for c in gathered.front.to_array() {
            assert!(
                (c - expected).abs() < 1e-4 * lit,
                "leaf at {} ({}): {c}, expected {expected}",
                p.p,
                if shadowed { "shadowed" } else { "lit" }
            );
        }
        assert_eq!(gathered.back, Rgb::ZERO, "one-sided floor's back");
        let from_map = shade_leaf(&gctx, p, 0).front.x;
        map_error += ((from_map - expected).abs() / lit) as f64;
        checked += 1;
    }
    assert!(checked > 500, "{checked} floor leaves");
    eprintln!(
        "{checked} floor leaves: gathered exact; radiance-map leaves off by {:.4} of the lit value on average",
        map_error / checked as f64
    );
}

/// A hierarchy too large for its 32-bit ids or for the memory left is refused before any work,
/// naming the parameter (a `micro_density` in the wrong units ran for hours); the default fits.
#[test]
fn oversized_hierarchies_are_refused_up_front() {
    let scene = microrender::scene::cornell::cornell_box();
    let check = |p: PointParams| microrender::micro::check_point_budget(&scene, &p);
    let dense = PointParams {
        density: Some(1e9),
        ..PointParams::default()
    };
    let e = check(dense).unwrap_err().to_string();
    assert!(e.contains("micro_density") && e.contains("ids"), "{e}");
    let many = PointParams {
        points: 2_000_000_000,
        ..PointParams::default()
    };
    if let Some(avail) = microrender::film::available_memory()
        && avail < 2_000_000_000 * microrender::micro::BUILD_BYTES_PER_POINT
    {
        let e = check(many).unwrap_err().to_string();
        assert!(e.contains("micro_points") && e.contains("GiB"), "{e}");
    }
    assert!(check(PointParams::default()).is_ok());
}

/// A leaf disc facing +z at height `z`, of radius `r` around `(cx, cy)`.
fn flat_leaf(cx: f32, cy: f32, z: f32, r: f32) -> microrender::micro::hierarchy::Node {
    microrender::micro::hierarchy::Node {
        center: [cx, cy, z],
        radius: r,
        axis: [0.0, 0.0, 1.0],
        cone_cos: 1.0,
        front: [1.0; 3],
        slab: 0.0,
        back: [0.0; 3],
        flags: 0,
    }
}

#[test]
fn overlapping_coplanar_discs_show_the_one_nearest_each_hit_in_any_order() {
    // Three overlapping discs of one plane, seen from above through a fan of pixel rays: every
    // pixel whose ray meets several must show the disc whose centre lies nearest its hit,
    // whichever disc is resolved (or splatted) first. Offsets along the normal of a few 1e-6
    // (a tenth to a third of the tie margin at this depth) stand for rounding: the depths are
    // near-equal, not equal. Two discs 1e-4 apart are no tie: the nearer one wins.
    let (above, below) = (2e-6, -3e-6);
    let nodes = [
        flat_leaf(0.0, 0.0, 0.0, 0.3),
        flat_leaf(0.25, 0.0, above, 0.3),
        flat_leaf(0.1, 0.2, below, 0.3),
        flat_leaf(-0.2, -0.2, 1e-4, 0.12),
    ];
    let x = Vec3::new(0.08, 0.05, 1.0);
    let res = 8u32;
    let fill = |buf: &mut MicroBuffer| {
        for j in 0..res {
            for i in 0..res {
                let k = (j * res + i) as usize;
                let target = Vec3::new(
                    -0.3 + 0.85 * (i as f32 + 0.5) / res as f32,
                    -0.3 + 0.8 * (j as f32 + 0.5) / res as f32,
                    0.0,
                );
                buf.dir[k] = (target - x).normalize();
                buf.weight[k] = Rgb::ONE;
                buf.live[k] = true;
                buf.depth[k] = f32::INFINITY;
                buf.index[k] = NO_NODE;
            }
        }
        buf.setup_tiles();
    };
    let orders = [[0u32, 1, 2, 3], [3, 2, 1, 0], [1, 0, 3, 2], [1, 2, 0, 3]];
    let mut shown = vec![];
    let mut contested = 0;
    for order in orders {
        for splatted in [false, true] {
            let mut buf = MicroBuffer::new(res);
            fill(&mut buf);
            for &i in &order {
                if splatted {
                    // Splat into every pixel (3×3 blocks centred on a grid covering the buffer).
                    for pj in (1..res as i32).step_by(3) {
                        for pi in (1..res as i32).step_by(3) {
                            buffer::splat_where(&nodes, i, x, (pi, pj), |_| true, &mut buf);
                        }
                    }
                } else {
                    buffer::resolve_leaf(&nodes, i, x, &mut buf);
                }
            }
            for k in 0..buf.index.len() {
                let hit = x + buf.dir[k] * (-x.z / buf.dir[k].z);
                let covers = |n: usize| (hit - nodes[n].center()).length() < nodes[n].radius;
                let nearest = if covers(3) {
                    Some(3)
                } else {
                    (0..3u32).filter(|&n| covers(n as usize)).min_by(|&a, &b| {
                        let d = |n: u32| (hit - nodes[n as usize].center()).length_squared();
                        d(a).total_cmp(&d(b))
                    })
                };
                if order == orders[0] && !splatted {
                    contested += (0..3)
                        .filter(|&n: &usize| (hit - nodes[n].center()).length() < nodes[n].radius)
                        .count()
                        .saturating_sub(1)
                        .min(1);
                }
                assert_eq!(
                    buf.index[k],
                    nearest.unwrap_or(NO_NODE),
                    "pixel {k}, order {order:?}, splatted {splatted}"
                );
            }
            shown.push(buf.index.clone());
        }
    }
    assert!(
        contested >= 16,
        "only {contested} pixels see overlapping discs"
    );
    assert!(shown.windows(2).all(|w| w[0] == w[1]));
}

#[test]
fn a_gather_point_moved_by_one_ulp_keeps_its_buffers() {
    // Leaves of strongly varying radiance (a hash of their position), as noisy neighbouring leaf
    // estimates are: a tie between overlapping coplanar discs decided by rounding would change a
    // pixel by a large share when the gather point moves by one ulp. Measured before ties went to
    // the nearest centre (living room, real leaves): single buffers changed by up to 7.6 %.
    let scene = microrender::scene::cornell::cornell_box();
    let accel = Accel::build(&scene);
    let pp = PointParams {
        points: 20_000,
        ..Default::default()
    };
    let h = build_hierarchy(&scene, &pp, |p| {
        let bits =
            p.p.x.to_bits() ^ p.p.y.to_bits().rotate_left(11) ^ p.p.z.to_bits().rotate_left(22);
        let v = (bits.wrapping_mul(0x9E37_79B9) >> 8) as f32 / (1u32 << 24) as f32;
        LeafShade {
            front: Rgb::splat(0.05 + v),
            back: Rgb::ZERO,
            two_sided: false,
        }
    });
    let queries = gather_points(&scene, &accel, 1000, 5);
    for (res, threshold) in [(8, 1.0), (8, 16.0)] {
        let mut changed = 0;
        let mut worst = 0.0f32;
        for q in &queries {
            let (lq, _) = lobe_query(&scene, q);
            let moved = LobeQuery {
                x: Vec3::from_array(lq.x.to_array().map(|c| f32::from_bits(c.to_bits() + 1))),
                ..lq
            };
            let mut sums = [Rgb::ZERO; 2];
            for (v, query) in [&lq, &moved].into_iter().enumerate() {
                let mut buf = MicroBuffer::new(res);
                let mut st = TraversalStats::default();
                buffer::setup_directions(query, 7, Vec2::splat(0.5), &mut buf);
                buffer::traverse(&h, query, threshold, &mut buf, &mut st);
                sums[v] = buffer::sum(&h, query, &buf, &|_| Rgb::ZERO, &mut st);
            }
            let rel = (sums[0] - sums[1]).abs().max_element() / sums[0].max_element().max(1e-3);
            worst = worst.max(rel);
            changed += usize::from(rel > 1e-3);
        }
        eprintln!(
            "R={res} threshold {threshold}: {changed} of {} buffers changed by more than 1e-3, worst {worst:.1e}",
            queries.len()
        );
        // Measured (of 1000): 1 buffer by 2.3e-3 at threshold 1, none at 16; with ties left to
        // the first disc drawn (splats) and to rounding (post list), 14 by up to 5.7e-2.
        assert!(
            changed <= 2 && worst < 1e-2,
            "R={res} threshold {threshold}: {changed} buffers changed, worst {worst:.1e}"
        );
    }
}

/// The OpenCL device and program come before the hierarchy: a device that cannot be had (here a
/// device index no machine has) fails the micro gather at once, not after the build, which takes
/// a minute for 10⁶ points on 2 cores. The points asked for here would not even fit in memory,
/// so a build first would have failed on that instead.
#[test]
fn an_unusable_opencl_device_fails_before_the_hierarchy_is_built() {
    use microrender::integrator::SceneContext;
    let scene = microrender::scene::cornell::cornell_box();
    let accel = microrender::accel::Accel::build(&scene);
    let sc = SceneContext::new(&scene, &accel);
    let (settings, maps) = photon_maps(
        &sc,
        &[
            ("final_gather_method", "micro"),
            ("device", "opencl-cpu"),
            ("cl_device", "999"),
            ("micro_points", "2000000000"),
            ("diffuse_photons", "1000"),
        ],
    );
    let stats = microrender::gather::GatherStats::default();
    let gctx = gather_context(&sc, &maps, &settings, &stats);
    let mut warnings = vec![];
    let e = match microrender::gather::micro::MicroGather::new(&gctx, None, &mut warnings) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("an OpenCL device index 999 was found"),
    };
    assert!(e.contains("OpenCL micro gather"), "{e}");
    assert!(!e.contains("micro_points"), "the build came first: {e}");
}

/// Under a shading normal bent 60° off the geometric one, a buffer keeps no pixel whose direction
/// leaves through the geometric surface (such a ray starts inside it, and the ray-traced gather
/// counts nothing there), and drops no other: the dropped share is the cosine lobe's share below
/// the surface. Sponza's smoothed mouldings have such normals; their pixels saw the wall's inside
/// (1024² gather, R = 16, threshold 1: relMSE 0.00452 → 0.00318 with the test).
#[test]
fn a_bent_shading_normal_keeps_buffers_out_of_the_surface() {
    use microrender::material::Material;
    let m = Material::diffuse("grey", Rgb::splat(0.5));
    let images = vec![];
    let tilt = 60f32.to_radians();
    let ns = Vec3::new(tilt.sin(), 0.0, tilt.cos());
    let frame = Frame::from_normal(ns);
    let query = |ng: Vec3| LobeQuery {
        x: Vec3::ZERO,
        frame,
        wo: frame.to_local(Vec3::Z),
        material: &m,
        ctx: BsdfCtx {
            images: &images,
            uv: Vec2::ZERO,
        },
        lobe: 0,
        hemi: ns,
        ng,
    };
    let res = 24;
    let mut buf = MicroBuffer::new(res);
    let dead =
        |buf: &MicroBuffer| buf.live.iter().filter(|&&l| !l).count() as f32 / (res * res) as f32;
    buffer::setup_directions(&query(ns), 7, Vec2::splat(0.5), &mut buf);
    assert_eq!(
        dead(&buf),
        0.0,
        "a cosine lobe about its own normal drops nothing"
    );
    buffer::setup_directions(&query(Vec3::Z), 7, Vec2::splat(0.5), &mut buf);
    for k in 0..buf.dir.len() {
        if buf.live[k] {
            assert!(
                buf.dir[k].z > 0.0,
                "pixel {k} leaves through the surface: {}",
                buf.dir[k]
            );
        } else {
            assert_eq!(buf.weight[k], Rgb::ZERO);
        }
    }
    let mut rng = Pcg32::new(3, 5);
    let n = 200_000;
    let below = (0..n)
        .filter(|_| {
            let w = microrender::sampling::square_to_cosine_hemisphere(rng.next_2d());
            frame.to_world(w).z <= 0.0
        })
        .count() as f32
        / n as f32;
    let got = dead(&buf);
    assert!(
        below > 0.1,
        "the lobe must reach below the surface ({below})"
    );
    assert!(
        (got - below).abs() < 0.03,
        "dropped {got} of the pixels, the lobe has {below} below"
    );
}

/// A lip over the gather point: a wall x = 0 facing +x under a shelf z = 1 that reaches out over
/// it, its normal up, away from the gather point 2 mm below it. Rays going up meet the shelf's
/// underside within millimetres, at point-blank range from its back: the overhang rule took its
/// discs for ones poking past their triangle and skipped them, and the rays went through to what
/// lies beyond (the living room's worst point, under a moulding's lip, read 1.10 against 0.23).
/// Discs that lie inside their triangle are surface and stay. Measured (seeded): 0.994 of the
/// rays toward the shelf found nothing before, 0.041 after, the rest near the shelf's diagonal
/// and its edges, whose discs reach past their triangles and stay under the rule.
#[test]
fn a_lip_over_the_gather_point_is_seen_from_below() {
    let pos = [
        // Shelf z = 1 over x ∈ [0, 2], y ∈ [−4, 4], wound to face +z.
        Vec3::new(0.0, -4.0, 1.0),
        Vec3::new(2.0, -4.0, 1.0),
        Vec3::new(2.0, 4.0, 1.0),
        Vec3::new(0.0, 4.0, 1.0),
        // Wall x = 0 below it, z ∈ [0, 1], facing +x.
        Vec3::new(0.0, -4.0, 0.0),
        Vec3::new(0.0, 4.0, 0.0),
    ];
    let tris = [[0, 1, 2], [0, 2, 3], [4, 5, 3], [4, 3, 0]];
    let (s, h, inside) = white_mesh("lip", &pos, &tris, 4);
    let (toward_shelf, holes) = rays_and_holes(
        &s,
        &h,
        Pcg32::new(5, 1),
        |rng| {
            Vec3::new(
                ray_epsilon(Vec3::ONE),
                -1.0 + 2.0 * rng.next_f32(),
                1.0 - 0.002,
            )
        },
        Vec3::X,
        |x, d| {
            let p = x + d * ((1.0 - x.z) / d.z);
            d.z >= 0.05 && p.x < 1.9 && p.y.abs() < 3.9
        },
    );
    eprintln!(
        "lip: {inside:.3} of the discs inside their triangles; {toward_shelf} rays toward the shelf, {holes:.4} holes"
    );
    assert!(inside > 0.8, "{inside} of the discs inside their triangles");
    assert!(toward_shelf > 500, "{toward_shelf} rays");
    assert!(
        holes < 0.05,
        "the shelf is missing from {holes} of its rays"
    );
}
