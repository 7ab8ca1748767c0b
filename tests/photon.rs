//! Photon mapping: density estimation against analytic irradiance, flux bookkeeping, convergence
//! to the path tracer on the Cornell box, caustics, the photon cache, and thread-count
//! independence. Run with `cargo test --release --test photon`.

use microrender::accel::{Accel, SurfaceHit};
use microrender::compare;
use microrender::gather::FinalGather;
use microrender::integrator::path::{PathSettings, radiance};
use microrender::integrator::photon::{
    EyeStats, PhotonIntegrator, Shadows, Slicing, direct_light, nee,
};
use microrender::integrator::{Interaction, SceneContext};
use microrender::light::Light;
use microrender::material::{Bsdf, Material};
use microrender::math::{PI, Ray, Rgb, Vec3};
use microrender::photon::{PhotonMaps, PhotonSettings, cache};
use microrender::render;
use microrender::sampling::Pcg32;
use microrender::scene::{Scene, cornell::cornell_box};

fn kv(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
    pairs
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

/// Scene params, then `over`.
fn settings(scene: &Scene, over: &[(&str, &str)]) -> PhotonSettings {
    PhotonSettings::resolve(&scene.integrator.params, "scene", &kv(over))
        .expect("valid parameters")
        .0
}

/// Adds a quad (corners in order) whose front faces `towards`.
fn quad(s: &mut Scene, c: [Vec3; 4], material: u32, towards: Vec3) -> usize {
    let mut p = c.to_vec();
    let centre = (c[0] + c[1] + c[2] + c[3]) * 0.25;
    if (p[1] - p[0]).cross(p[2] - p[0]).dot(towards - centre) < 0.0 {
        p.reverse();
    }
    let first = s.triangles.len();
    s.add_mesh(&p, &[], &[], &[[0, 1, 2], [0, 2, 3]], material, true);
    first
}

/// A horizontal square `[-h, h]²` at height `y`, facing `towards`.
fn square(s: &mut Scene, h: f32, y: f32, material: u32, towards: Vec3) -> usize {
    quad(
        s,
        [
            Vec3::new(-h, y, -h),
            Vec3::new(h, y, -h),
            Vec3::new(h, y, h),
            Vec3::new(-h, y, h),
        ],
        material,
        towards,
    )
}

fn build_maps(scene: &Scene, s: &PhotonSettings, seed: u64) -> PhotonMaps {
    let accel = Accel::build(scene);
    let sc = SceneContext::new(scene, &accel);
    PhotonMaps::build(&sc, s, seed, true)
}

/// `f` of the photon integrator for `scene` with settings `s` over `maps` (its gather built).
fn with_integrator<R>(
    scene: &Scene,
    s: &PhotonSettings,
    maps: &PhotonMaps,
    f: impl FnOnce(&PhotonIntegrator) -> R,
) -> R {
    let accel = Accel::build(scene);
    let sc = SceneContext::new(scene, &accel);
    let gather = FinalGather::new(s, &sc, maps, &mut vec![]).unwrap();
    f(&PhotonIntegrator {
        sc: &sc,
        maps,
        settings: s,
        gather: &gather,
    })
}

fn render_photon(
    scene: &Scene,
    s: &PhotonSettings,
    maps: &PhotonMaps,
    seed: u64,
) -> (Vec<Rgb>, EyeStats) {
    with_integrator(scene, s, maps, |pi| {
        let (out, eye) = pi.render(
            scene.film.width,
            scene.film.height,
            scene.film.filter,
            scene.spp,
            seed,
            true,
        );
        (out.film.pixels(), eye)
    })
}

fn render_path(scene: &Scene, spp: u32, seed: u64) -> Vec<Rgb> {
    let accel = Accel::build(scene);
    let sc = SceneContext::new(scene, &accel);
    let settings = PathSettings {
        max_depth: -1,
        rr_depth: 5,
        ..Default::default()
    };
    let (w, h) = (scene.film.width, scene.film.height);
    let cam = &scene.camera;
    render::render(w, h, scene.film.filter, spp, seed, true, |p, rng| {
        let ray = cam.generate_ray(p, w, h, rng.next_2d());
        radiance(&sc, &settings, ray, rng)
    })
    .film
    .pixels()
}

/// Pixels away from the light source (whose edge coverage at a few samples per pixel would
/// dominate the image means): neither the pixel nor a neighbour exceeds 1 in the reference (only
/// the light does in the Cornell box). `reference` is square.
fn off_light(reference: &[Rgb]) -> Vec<bool> {
    let w = (reference.len() as f64).sqrt() as i32;
    let bright = |x: i32, y: i32| {
        x >= 0 && y >= 0 && x < w && y < w && reference[(y * w + x) as usize].max_element() > 1.0
    };
    (0..w * w)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            !(-1..=1).any(|dy| (-1..=1).any(|dx| bright(x + dx, y + dy)))
        })
        .collect()
}

/// (relMSE, mean ratio) over the pixels of `mask`.
fn masked(reference: &[Rgb], img: &[Rgb], mask: &[bool]) -> (f64, f64) {
    let rel = compare::relmse_masked(reference, img, mask);
    let (mut a, mut b) = (0.0f64, 0.0f64);
    for ((r, t), &m) in reference.iter().zip(img).zip(mask) {
        if m {
            a += (t.x + t.y + t.z) as f64;
            b += (r.x + r.y + r.z) as f64;
        }
    }
    (rel, a / b)
}

/// A 10×10 diffuse plane at y = 0 (albedo 0.5), nothing else.
fn plane_scene() -> Scene {
    let mut s = Scene::empty("<test plane>");
    s.materials.push(Material::diffuse("grey", Rgb::splat(0.5)));
    square(&mut s, 5.0, 0.0, 0, Vec3::Y * 10.0);
    s
}

/// Density estimation under a directional light (uniform irradiance `E·cos θ`): the mean over the
/// interior matches within 2%; the per-point scatter is bounded too.
#[test]
fn density_estimate_matches_uniform_irradiance() {
    for (dir, expect) in [
        (Vec3::new(0.0, -1.0, 0.0), 1.0f32),
        (Vec3::new(0.8660254, -0.5, 0.0), 0.5),
    ] {
        let mut scene = plane_scene();
        scene.lights.push(Light::Directional {
            dir,
            irradiance: Rgb::splat(1.0),
        });
        let s = settings(
            &scene,
            &[
                ("diffuse_photons", "200000"),
                ("bounces", "0"),
                ("diffuse_radius", "0.5"),
                ("final_gather", "false"),
            ],
        );
        let maps = build_maps(&scene, &s, 1);
        let mut sum = 0.0f64;
        let mut n = 0;
        let mut worst = 0.0f32;
        let mut sq = 0.0f64;
        for i in 0..20 {
            for j in 0..20 {
                let p = Vec3::new(
                    -3.5 + 7.0 * i as f32 / 19.0,
                    0.0,
                    -3.5 + 7.0 * j as f32 / 19.0,
                );
                let e = maps.diffuse_irradiance(p, Vec3::Y);
                worst = worst.max((e.x / expect - 1.0).abs());
                sq += ((e.x / expect - 1.0) as f64).powi(2);
                assert!((e.x - e.y).abs() < 1e-5);
                sum += e.x as f64;
                n += 1;
            }
        }
        let mean = sum / n as f64;
        let rms = (sq / n as f64).sqrt();
        eprintln!("light along {dir}: mean {mean:.4}, rms deviation {rms:.4}, worst {worst:.4}");
        // Per point, the k = 50 estimate is noisy (Poisson photons would give ~14%; these are
        // quasi-random); the mean is what the 2% bound is about.
        assert!(rms < 0.08 && worst < 0.25, "rms {rms}, worst {worst}");
        assert!(
            (mean / expect as f64 - 1.0).abs() < 0.02,
            "mean irradiance {mean}, expected {expect} (light along {dir})"
        );
        // The back of the plane receives nothing (normal test).
        assert_eq!(maps.diffuse_irradiance(Vec3::ZERO, -Vec3::Y), Rgb::ZERO);
    }
}

/// Form factor from a point to a `2a × 2a` square centred `c` above it in a parallel plane
/// (four rectangles with a corner over the point).
fn square_form_factor(a: f32, c: f32) -> f32 {
    let x = a / c;
    let s = (1.0 + x * x).sqrt();
    4.0 * 2.0 * (x / s) * (x / s).atan() / (2.0 * PI)
}

/// Direct light on the floor of a closed room below a small opening in its roof: from a constant
/// sky seen through the opening, from an emissive square above it, or (transparent shadows) from
/// the sky and an emitter on a null surface in the opening's view, which the sky shows through
/// (the BSDF sample must pass it, not stop at the first emitter it meets). Both estimators
/// match the form factors (`L_o = ρ·Σ L·F`); one light sample and one BSDF sample under MIS
/// ([`direct_light`]) has well under half the variance of the light sample alone, which finds
/// the sky through the opening only rarely, and brightly.
#[test]
fn direct_light_through_an_opening_matches_the_form_factor() {
    let (a, h, rho) = (0.25f32, 5.0f32, 0.5f32);
    for (sky, null_emitter) in [(true, false), (false, false), (true, true)] {
        let mut scene = Scene::empty("<test opening>");
        scene
            .materials
            .push(Material::diffuse("grey", Rgb::splat(rho)));
        scene.materials.push(Material::diffuse("black", Rgb::ZERO));
        scene.materials.push(Material {
            name: "null".into(),
            bsdf: Bsdf::Null,
            two_sided: false,
            opacity: None,
            normal_detail: None,
        });
        let down = Vec3::new(0.0, -10.0, 0.0);
        square(&mut scene, h, 0.0, 0, Vec3::Y * 10.0);
        let roof = |x0: f32, x1: f32, z0: f32, z1: f32| {
            [
                Vec3::new(x0, 1.0, z0),
                Vec3::new(x1, 1.0, z0),
                Vec3::new(x1, 1.0, z1),
                Vec3::new(x0, 1.0, z1),
            ]
        };
        for q in [
            roof(-h, -a, -h, h),
            roof(a, h, -h, h),
            roof(-a, a, -h, -a),
            roof(-a, a, a, h),
        ] {
            quad(&mut scene, q, 1, down);
        }
        for (x0, z0, x1, z1) in [
            (-h, -h, h, -h),
            (h, -h, h, h),
            (h, h, -h, h),
            (-h, h, -h, -h),
        ] {
            let q = [
                Vec3::new(x0, 0.0, z0),
                Vec3::new(x1, 0.0, z1),
                Vec3::new(x1, 1.0, z1),
                Vec3::new(x0, 1.0, z0),
            ];
            quad(&mut scene, q, 1, Vec3::new(0.0, 0.5, 0.0));
        }
        let mut expected = if sky {
            scene.lights.push(Light::Constant { radiance: Rgb::ONE });
            rho * square_form_factor(a, 1.0)
        } else {
            // The emitter at 1.5 is seen whole through the opening at 1 (0.25/1.5 < 0.25/1).
            let first = scene.triangles.len();
            square(&mut scene, a, 1.5, 1, Vec3::ZERO);
            scene.make_area_lights(first, Rgb::ONE, false);
            rho * square_form_factor(a, 1.5)
        };
        if null_emitter {
            let first = scene.triangles.len();
            square(&mut scene, a, 1.25, 2, Vec3::ZERO);
            scene.make_area_lights(first, Rgb::splat(0.5), false);
            expected += rho * 0.5 * square_form_factor(a, 1.25);
        }
        let accel = Accel::build(&scene);
        let sc = SceneContext::new(&scene, &accel);
        let ray = Ray::new(Vec3::new(0.01, 0.5, 0.02), -Vec3::Y);
        let hit = accel.intersect(&ray).expect("the floor");
        let it = Interaction::new(&scene, &ray, SurfaceHit::new(&scene, &ray, &hit));
        let shadows = Shadows {
            transparent: null_emitter,
            depth: 4,
        };
        let n = 40_000u64;
        let stats = |f: &dyn Fn(&mut Pcg32) -> Rgb| {
            let (mut m, mut m2) = (0.0f64, 0.0f64);
            for i in 0..n {
                let v = f(&mut Pcg32::new(i, 7)).x as f64;
                m += v;
                m2 += v * v;
            }
            let mean = m / n as f64;
            (mean, m2 / n as f64 - mean * mean)
        };
        let (m_light, v_light) = stats(&|rng| nee(&sc, &it, rng, false, &shadows));
        let (m_mis, v_mis) = stats(&|rng| direct_light(&sc, &it, rng, &shadows));
        let e = expected as f64;
        eprintln!(
            "sky {sky}, null emitter {null_emitter}: expected {e:.5}; light sampling {m_light:.5} (variance {v_light:.2e}), MIS {m_mis:.5} ({v_mis:.2e})"
        );
        for (m, v) in [(m_light, v_light), (m_mis, v_mis)] {
            let se = (v / n as f64).sqrt();
            assert!(
                (m - e).abs() < 4.0 * se + 0.005 * e,
                "mean {m}, expected {e} (se {se})"
            );
        }
        if sky && !null_emitter {
            assert!(
                v_mis < 0.5 * v_light,
                "MIS variance {v_mis} vs light sampling {v_light}"
            );
        }
    }
}

/// A point light at height h: `E(r) = I·h / (h² + r²)^{3/2}`, matched within 3% along a radius
/// (the kernel's footprint, ~0.1, is small against the profile's scale, h = 2).
#[test]
fn density_estimate_matches_point_light_profile() {
    let mut scene = plane_scene();
    let h = 2.0f32;
    let i0 = 10.0f32;
    scene.lights.push(Light::Point {
        pos: Vec3::new(0.0, h, 0.0),
        intensity: Rgb::splat(i0),
    });
    let s = settings(
        &scene,
        &[
            ("diffuse_photons", "400000"),
            ("bounces", "0"),
            ("diffuse_radius", "0.5"),
            ("diffuse_search", "100"),
            ("final_gather", "false"),
        ],
    );
    let maps = build_maps(&scene, &s, 2);
    for k in 0..8 {
        let r = 0.5 * k as f32;
        let mut e = 0.0;
        // Average four points on the circle of radius r.
        for a in 0..4 {
            let phi = a as f32 * PI / 2.0 + 0.3;
            let p = Vec3::new(r * phi.cos(), 0.0, r * phi.sin());
            e += maps.diffuse_irradiance(p, Vec3::Y).x / 4.0;
        }
        let expect = i0 * h / (h * h + r * r).powf(1.5);
        assert!(
            (e / expect - 1.0).abs() < 0.03,
            "r = {r}: E = {e}, expected {expect}"
        );
    }
}

/// A spot light at height h over the plane, pointing down, cut off at 30° with its fall-off from
/// 20° (linear in angle, Mitsuba's): `E(r) = I·f(θ)·h / (h² + r²)^{3/2}` with `tan θ = r/h`.
/// Next-event estimation (deterministic for a delta light) matches it to 1e-4 along a radius
/// across the fall-off band, and is 0 beyond the cut-off; the photon map's density estimate
/// matches it within 2% (0.9% measured; 16 points on each circle; the k = 100 footprint, ~0.02,
/// is small against the band, 0.43 wide); every photon lands, and together they carry
/// `∫ I·f dω = 2πI·[1 − (sin θc − sin θf)/(θc − θf)]` within 1e-3 (5e-6 measured).
#[test]
fn spot_light_profile_matches_next_event_and_photon_density() {
    let mut scene = plane_scene();
    let (h, i0, rho) = (2.0f32, 10.0f32, 0.5f32);
    let (cut, fall) = (30f32.to_radians(), 20f32.to_radians());
    scene.lights.push(Light::Spot {
        pos: Vec3::new(0.0, h, 0.0),
        dir: -Vec3::Y,
        intensity: Rgb::splat(i0),
        cos_cutoff: cut.cos(),
        cos_falloff: fall.cos(),
    });
    let profile = |r: f32| {
        let theta = (r / h).atan();
        let f = ((cut - theta) / (cut - fall)).clamp(0.0, 1.0);
        i0 * f * h / (h * h + r * r).powf(1.5)
    };
    let n = 400_000;
    let s = settings(
        &scene,
        &[
            ("diffuse_photons", &n.to_string()),
            ("bounces", "0"),
            ("diffuse_radius", "0.5"),
            ("diffuse_search", "100"),
            ("final_gather", "false"),
        ],
    );
    let maps = build_maps(&scene, &s, 5);
    assert_eq!(maps.diffuse.len(), n, "every photon must land");
    let total = maps.diffuse.total_flux().x as f64;
    let (c, f) = (cut as f64, fall as f64);
    let power = 2.0 * std::f64::consts::PI * i0 as f64 * (1.0 - (c.sin() - f.sin()) / (c - f));
    eprintln!("spot: stored flux {total:.5}, ∫ I·f dω {power:.5}");
    assert!(
        (total / power - 1.0).abs() < 1e-3,
        "stored {total}, emitted {power}"
    );
    // The power that picks lights for photons is the same integral (it was 2.4 % high).
    let picked = scene.lights[0].power(&scene) as f64;
    assert!(
        (picked / power - 1.0).abs() < 1e-4,
        "Light::power {picked}, emitted {power}"
    );
    let accel = Accel::build(&scene);
    let sc = SceneContext::new(&scene, &accel);
    let shadows = Shadows {
        transparent: false,
        depth: 4,
    };
    // r = 0.728 is the fall-off's start (20°), 1.155 the cut-off (30°).
    for r in [0.0f32, 0.4, 0.65, 0.8, 0.9, 1.0, 1.1, 1.3] {
        let expect = profile(r);
        let (mut e, mut worst_nee) = (0.0, 0.0f32);
        for a in 0..16 {
            let phi = a as f32 * PI / 8.0 + 0.3;
            let p = Vec3::new(r * phi.cos(), 0.0, r * phi.sin());
            e += maps.diffuse_irradiance(p, Vec3::Y).x / 16.0;
            let ray = Ray::new(p + Vec3::Y * 0.5, -Vec3::Y);
            let hit = accel.intersect(&ray).expect("the plane");
            let it = Interaction::new(&scene, &ray, SurfaceHit::new(&scene, &ray, &hit));
            // Lambert: L = ρ/π · E.
            let l = nee(&sc, &it, &mut Pcg32::new(a, 1), false, &shadows).x * PI / rho;
            worst_nee = worst_nee.max((l - expect).abs());
        }
        eprintln!(
            "spot at r = {r}: density {e:.5}, analytic {expect:.5}, NEE off by {worst_nee:.2e}"
        );
        assert!(
            worst_nee <= 1e-4 * expect,
            "r = {r}: NEE off by {worst_nee}, expected {expect}"
        );
        if r < 1.155 {
            assert!(
                (e / expect - 1.0).abs() < 0.02,
                "r = {r}: E = {e}, expected {expect}"
            );
        }
    }
    // Farther than the search radius (0.5) outside the cut-off (r 1.155), no photon.
    assert_eq!(
        maps.diffuse_irradiance(Vec3::new(2.0, 0.0, 0.0), Vec3::Y),
        Rgb::ZERO
    );
}

/// A closed box (inward-facing, albedo ρ) with a point light inside: every photon hits, so the
/// first-hit flux is the light's power exactly; with `B` bounces and Russian roulette on the
/// albedo, the total stored is `Φ·Σ_{k≤B} ρ^k` (statistically, within 1%).
#[test]
fn photon_flux_bookkeeping_in_closed_box() {
    let rho = 0.6f32;
    let mut scene = Scene::empty("<test box>");
    scene
        .materials
        .push(Material::diffuse("grey", Rgb::splat(rho)));
    let c = Vec3::new(0.2, 0.1, -0.1);
    let v = |x: f32, y: f32, z: f32| Vec3::new(x, y, z);
    let faces = [
        [
            v(-1., -1., -1.),
            v(1., -1., -1.),
            v(1., -1., 1.),
            v(-1., -1., 1.),
        ],
        [
            v(-1., 1., -1.),
            v(1., 1., -1.),
            v(1., 1., 1.),
            v(-1., 1., 1.),
        ],
        [
            v(-1., -1., -1.),
            v(-1., 1., -1.),
            v(-1., 1., 1.),
            v(-1., -1., 1.),
        ],
        [
            v(1., -1., -1.),
            v(1., 1., -1.),
            v(1., 1., 1.),
            v(1., -1., 1.),
        ],
        [
            v(-1., -1., -1.),
            v(1., -1., -1.),
            v(1., 1., -1.),
            v(-1., 1., -1.),
        ],
        [
            v(-1., -1., 1.),
            v(1., -1., 1.),
            v(1., 1., 1.),
            v(-1., 1., 1.),
        ],
    ];
    for f in faces {
        quad(&mut scene, f, 0, Vec3::ZERO);
    }
    let intensity = Rgb::new(1.0, 2.0, 3.0);
    scene.lights.push(Light::Point { pos: c, intensity });
    let power = intensity * (4.0 * PI);
    // Direct only: exact.
    let s = settings(
        &scene,
        &[
            ("diffuse_photons", "50000"),
            ("bounces", "0"),
            ("final_gather", "false"),
        ],
    );
    let maps = build_maps(&scene, &s, 3);
    assert_eq!(maps.diffuse.len(), 50000, "every photon must land");
    let total = maps.diffuse.total_flux();
    assert!(
        ((total - power) / power).abs().max_element() < 1e-3,
        "stored {total}, emitted {power}"
    );
    // With bounces: Σ ρ^k.
    let b = 4;
    let s = settings(
        &scene,
        &[
            ("diffuse_photons", "200000"),
            ("bounces", "4"),
            ("final_gather", "false"),
        ],
    );
    let maps = build_maps(&scene, &s, 4);
    let series: f32 = (0..=b).map(|k| rho.powi(k)).sum();
    let expect = power * series;
    let total = maps.diffuse.total_flux();
    let rel = ((total - expect) / expect).abs().max_element();
    assert!(rel < 0.01, "stored {total}, expected {expect} (rel {rel})");
    // The direct photons alone are still the emitted power.
    let direct = maps
        .diffuse
        .photons
        .iter()
        .filter(|p| p.flags & microrender::photon::map::PHOTON_DIRECT != 0)
        .fold(glam::DVec3::ZERO, |a, p| a + p.flux.as_dvec3())
        .as_vec3();
    assert!(((direct - power) / power).abs().max_element() < 1e-3);
}

fn small_cornell(size: u32, spp: u32) -> Scene {
    let mut s = cornell_box();
    s.film.width = size;
    s.film.height = size;
    s.spp = spp;
    s
}

/// Photon mapping converges to the path tracer on the Cornell box: relMSE falls as photons and
/// gather rays grow, the mean brightness matches within 2%, and at generous settings the relMSE is
/// within a stated bound (see the tolerance note in the body). Pixels that see the light are left
/// out: their edge coverage at a few samples per pixel is noise of the camera, not of the method.
#[test]
fn cornell_converges_to_path_tracer() {
    let size = 48;
    let reference = render_path(&small_cornell(size, 1), 1024, 99);
    let mask = off_light(&reference);
    // A second, independent path-traced image measures the reference's own noise.
    let reference2 = render_path(&small_cornell(size, 1), 1024, 100);
    let (noise, _) = masked(&reference, &reference2, &mask);
    let mut last = f64::INFINITY;
    let mut best = (0.0, 0.0);
    for (photons, fg, spp) in [("5000", "4", 2u32), ("40000", "16", 4), ("300000", "64", 8)] {
        let scene = small_cornell(size, spp);
        let s = settings(
            &scene,
            &[
                ("diffuse_photons", photons),
                ("fg_samples", fg),
                ("bounces", "16"),
            ],
        );
        let maps = build_maps(&scene, &s, 5);
        let (img, _) = render_photon(&scene, &s, &maps, 6);
        assert!(img.iter().all(|c| c.is_finite()));
        let (rel, ratio) = masked(&reference, &img, &mask);
        eprintln!(
            "photons {photons:>6} fg {fg:>2} spp {spp}: relMSE {rel:.5} mean ratio {ratio:.4} (reference noise {noise:.5})"
        );
        assert!(rel < last, "relMSE must fall: {last} then {rel}");
        last = rel;
        best = (rel, ratio);
    }
    // Energy: no light path counted twice or lost (a doubled direct term would be +50%, a missing
    // indirect bounce −10%).
    assert!((best.1 - 1.0).abs() < 0.02, "mean ratio {}", best.1);
    // Tolerance: the relMSE holds the reference's own noise (`noise` is that of a pair of
    // references, about twice one reference's), the photon image's noise and the density
    // estimate's bias (indirect light blurred over ~12 mm, corners darkened). Measured at these
    // settings: about 0.001 (the cheapest setting: about 0.01). 0.003 + noise leaves a factor 3
    // for other seeds and machines while still failing on any systematic error of a few percent
    // in the indirect light.
    assert!(best.0 < 0.003 + noise, "relMSE {} (noise {noise})", best.0);
}

/// A mirror under a small light throws a caustic onto a ceiling: the caustic map matches the
/// analytic irradiance of the light's mirror image, and the rendered caustic matches the path
/// tracer.
#[test]
fn mirror_caustic_matches_analytic_and_path_tracer() {
    let mirror = Material {
        name: "mirror".into(),
        bsdf: Bsdf::Mirror {
            color: Rgb::splat(0.9),
        },
        two_sided: false,
        opacity: None,
        normal_detail: None,
    };
    // Point light at y = 1 above a mirror [-0.5,0.5]² at y = 0; ceiling at y = 2. The mirror image
    // of the light sits at y = −1, so the ceiling point above the centre receives R·I/3² from it.
    let mut scene = Scene::empty("<test caustic>");
    scene
        .materials
        .push(Material::diffuse("ceiling", Rgb::splat(0.8)));
    scene.materials.push(mirror);
    square(&mut scene, 4.0, 2.0, 0, Vec3::ZERO);
    square(&mut scene, 0.5, 0.0, 1, Vec3::Y * 5.0);
    let i0 = 5.0;
    scene.lights.push(Light::Point {
        pos: Vec3::Y,
        intensity: Rgb::splat(i0),
    });
    let s = settings(
        &scene,
        &[
            ("caustics", "true"),
            ("caustic_photons", "1000000"),
            ("caustic_radius", "0.3"),
            ("caustic_mix", "200"),
            ("diffuse_photons", "1000"),
            ("final_gather", "false"),
        ],
    );
    let maps = build_maps(&scene, &s, 7);
    assert!(!maps.caustic.is_empty());
    for x in [0.0f32, 0.4, 0.8] {
        let p = Vec3::new(x, 2.0, 0.0);
        let d = p - Vec3::new(0.0, -1.0, 0.0);
        let expect = 0.9 * i0 * (d.y / d.length()) / d.length_squared();
        // Averaged over a small ring (radius 0.05: E changes by < 0.1% across it) to tame the
        // per-estimate noise (~2% at k = 200).
        let e = (0..8)
            .map(|a| {
                let phi = a as f32 * PI / 4.0;
                let q = p + Vec3::new(phi.cos(), 0.0, phi.sin()) * 0.05;
                maps.caustic_irradiance(q, -Vec3::Y).x
            })
            .sum::<f32>()
            / 8.0;
        eprintln!("caustic map at x = {x}: E = {e:.5}, analytic {expect:.5}");
        assert!(
            (e / expect - 1.0).abs() < 0.04,
            "x = {x}: E = {e}, expected {expect}"
        );
    }
    // Outside the reflected footprint (|x| > 1.5) there is no caustic.
    assert_eq!(
        maps.caustic_irradiance(Vec3::new(3.0, 2.0, 0.0), -Vec3::Y),
        Rgb::ZERO
    );

    // Rendered with a small area light (the path tracer cannot reach a point light via a mirror):
    // camera under the ceiling looking up at the caustic.
    let mut scene = Scene::empty("<test caustic render>");
    scene
        .materials
        .push(Material::diffuse("ceiling", Rgb::splat(0.8)));
    scene.materials.push(scene_mirror());
    scene.materials.push(Material::diffuse("lamp", Rgb::ZERO));
    square(&mut scene, 4.0, 2.0, 0, Vec3::ZERO);
    square(&mut scene, 0.5, 0.0, 1, Vec3::Y * 5.0);
    let first = square(&mut scene, 0.1, 1.0, 2, Vec3::ZERO - Vec3::Y * 5.0);
    scene.make_area_lights(first, Rgb::splat(50.0), false);
    scene.camera.to_world = microrender::camera::Camera::look_at(
        Vec3::new(0.0, 1.5, 0.0),
        Vec3::new(0.0, 2.0, 0.0),
        Vec3::Z,
    );
    scene.camera.near_clip = 1e-3;
    scene.film.width = 16;
    scene.film.height = 16;
    scene.spp = 16;
    let s = settings(
        &scene,
        &[
            ("caustics", "true"),
            ("caustic_photons", "1000000"),
            ("caustic_radius", "0.3"),
            ("caustic_mix", "200"),
            ("diffuse_photons", "20000"),
            ("diffuse_radius", "0.5"),
        ],
    );
    let maps = build_maps(&scene, &s, 8);
    let (pm, _) = render_photon(&scene, &s, &maps, 9);
    let pt = render_path(&scene, 8192, 10);
    let mean = |v: &[Rgb]| v.iter().map(|c| c.x as f64).sum::<f64>() / v.len() as f64;
    let (a, b) = (mean(&pm), mean(&pt));
    eprintln!("rendered caustic: photon mapping {a:.5}, path tracer {b:.5}");
    assert!(b > 0.0);
    // 5%: the path tracer's own noise here is ~1.5% (a BSDF sample reaches the lamp through the
    // mirror with probability ~0.3%), and a k-nearest estimate leaks light into the lamp's shadow
    // on the ceiling (+2% measured).
    assert!(
        (a / b - 1.0).abs() < 0.05,
        "photon caustic {a}, path tracer {b}"
    );
}

fn scene_mirror() -> Material {
    Material {
        name: "mirror".into(),
        bsdf: Bsdf::Mirror {
            color: Rgb::splat(0.9),
        },
        two_sided: false,
        opacity: None,
        normal_detail: None,
    }
}

/// Saving and reloading the maps gives a bit-identical image; a changed photon parameter or scene
/// is refused with a message naming the difference.
#[test]
fn photon_cache_round_trip_and_invalidation() {
    let scene = small_cornell(24, 2);
    let s = settings(&scene, &[("diffuse_photons", "20000"), ("fg_samples", "8")]);
    let maps = build_maps(&scene, &s, 11);
    let dir = std::env::temp_dir().join(format!("microrender-cache-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("maps.bin");
    let _ = std::fs::remove_file(&file);
    let key = cache::CacheKey::new(&scene, &s, 11);
    assert!(
        cache::load(&file, &key, &s).unwrap().is_none(),
        "no file yet"
    );
    cache::save(&file, &key, &maps).unwrap();
    let loaded = cache::load(&file, &key, &s).unwrap().expect("cache hit");
    assert_eq!(loaded.diffuse.photons, maps.diffuse.photons);
    assert_eq!(loaded.radiance.points, maps.radiance.points);
    let (a, _) = render_photon(&scene, &s, &maps, 12);
    let (b, _) = render_photon(&scene, &s, &loaded, 12);
    assert!(
        a.iter()
            .zip(&b)
            .all(|(x, y)| x.to_array().map(f32::to_bits) == y.to_array().map(f32::to_bits)),
        "cached maps must render the identical image"
    );
    // A damaged body (one photon's flux changed) is refused, not rendered from.
    let good = std::fs::read(&file).unwrap();
    let mut damaged = good.clone();
    let mid = damaged.len() / 2;
    damaged[mid] ^= 0x40;
    std::fs::write(&file, &damaged).unwrap();
    let err = cache::load(&file, &key, &s)
        .err()
        .expect("damage refused")
        .to_string();
    assert!(err.contains("damaged"), "{err}");
    std::fs::write(&file, &good).unwrap();
    // A folder, or a FIFO (whose read blocked the run, and a Ctrl-C with it), is refused at once.
    let fifo = dir.join("fifo");
    let _ = std::fs::remove_file(&fifo);
    #[cfg(unix)]
    {
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: a NUL-terminated path; mkfifo only creates the node.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    }
    for odd in [&dir, &fifo] {
        if odd.exists() {
            let err = cache::load(odd, &key, &s)
                .err()
                .expect("refused")
                .to_string();
            assert!(err.contains("not a regular file"), "{err}");
        }
    }
    // A changed parameter.
    let s2 = settings(&scene, &[("diffuse_photons", "20001"), ("fg_samples", "8")]);
    let key2 = cache::CacheKey::new(&scene, &s2, 11);
    let err = cache::load(&file, &key2, &s2)
        .err()
        .expect("mismatch refused")
        .to_string();
    assert!(
        err.contains("diffuse_photons") && err.contains("20000"),
        "{err}"
    );
    // An eye-pass parameter does not invalidate it.
    let s3 = settings(
        &scene,
        &[("diffuse_photons", "20000"), ("fg_samples", "64")],
    );
    assert!(
        cache::load(&file, &cache::CacheKey::new(&scene, &s3, 11), &s3)
            .unwrap()
            .is_some()
    );
    // A changed scene.
    let mut scene2 = scene.clone();
    scene2.materials[0] = Material::diffuse("white", Rgb::splat(0.5));
    let key4 = cache::CacheKey::new(&scene2, &s, 11);
    let err = cache::load(&file, &key4, &s)
        .err()
        .expect("scene change refused")
        .to_string();
    assert!(err.contains("scene differs"), "{err}");
    // A file that is not a cache.
    std::fs::write(&file, b"not a cache").unwrap();
    assert!(cache::load(&file, &key, &s).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Photon maps and the image's bits, all built and rendered inside an `n`-thread pool.
fn maps_and_image_bits(scene: &Scene, s: &PhotonSettings, n: usize) -> (PhotonMaps, Vec<[u32; 3]>) {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
        .install(|| {
            let maps = build_maps(scene, s, 13);
            let (img, _) = render_photon(scene, s, &maps, 14);
            let bits = img.iter().map(|c| c.to_array().map(f32::to_bits)).collect();
            (maps, bits)
        })
}

/// Maps (caustic map included) and image are bit-identical with 1 and 2 threads.
#[test]
fn deterministic_across_thread_counts() {
    let mut scene = small_cornell(24, 2);
    // The tall block (the only triangles with a corner at 330 mm) in mirror: without a specular
    // surface the caustic pass stores nothing, and its order would go untested.
    let mirror = scene.materials.len() as u32;
    scene.materials.push(scene_mirror());
    for t in 0..scene.triangles.len() as u32 {
        if scene.tri_vertices(t).iter().any(|v| v.y == 330.0) {
            scene.triangles[t as usize].material = mirror;
        }
    }
    let s = settings(
        &scene,
        &[
            ("diffuse_photons", "20000"),
            ("fg_samples", "8"),
            ("caustics", "true"),
            ("caustic_photons", "5000"),
        ],
    );
    let (m1, i1) = maps_and_image_bits(&scene, &s, 1);
    let (m2, i2) = maps_and_image_bits(&scene, &s, 2);
    assert!(!m1.caustic.is_empty(), "no caustic photons");
    assert_eq!(m1.caustic.photons, m2.caustic.photons);
    assert_eq!(m1.diffuse.photons, m2.diffuse.photons);
    assert_eq!(m1.radiance.points, m2.radiance.points);
    assert_eq!(i1, i2);
}

/// A small CPU micro gather: the determinism tests' settings.
const SMALL_CPU_MICRO: [(&str, &str); 5] = [
    ("diffuse_photons", "20000"),
    ("final_gather_method", "micro"),
    ("device", "cpu"),
    ("micro_points", "20000"),
    ("micro_resolution", "8"),
];

/// The micro gather's image (points, hierarchy build, leaf lighting and gather, all inside each
/// pool) is bit-identical with 1, 2 and 7 threads. 20000 points: the build splits in parallel
/// above 8192.
#[test]
fn micro_gather_deterministic_across_thread_counts() {
    let scene = small_cornell(16, 1);
    let s = settings(&scene, &SMALL_CPU_MICRO);
    let (_, one) = maps_and_image_bits(&scene, &s, 1);
    assert!(
        one.iter()
            .any(|c| c.iter().any(|&b| f32::from_bits(b) > 0.0))
    );
    for n in [2, 7] {
        assert_eq!(one, maps_and_image_bits(&scene, &s, n).1, "{n} threads");
    }
}

/// `final_gather=false` (diffuse-map estimate) and `show_map` render finite images of the right
/// brightness class.
#[test]
fn no_final_gather_and_show_map_modes() {
    let size = 24;
    let reference = render_path(&small_cornell(size, 1), 512, 20);
    let scene = small_cornell(size, 4);
    // Measured: 0.9946 and 1.0114.
    for (mode, tol) in [("final_gather", 0.03), ("show_map", 0.03)] {
        let s = settings(
            &scene,
            &[
                ("diffuse_photons", "100000"),
                ("bounces", "16"),
                (mode, if mode == "show_map" { "true" } else { "false" }),
            ],
        );
        let maps = build_maps(&scene, &s, 21);
        let (img, eye) = render_photon(&scene, &s, &maps, 22);
        assert_eq!(eye.gather_points, 0);
        assert!(img.iter().all(|c| c.is_finite()));
        let (rel, ratio) = masked(&reference, &img, &off_light(&reference));
        eprintln!("{mode}: relMSE {rel:.4} mean ratio {ratio:.4}");
        assert!((ratio - 1.0).abs() < tol, "{mode}: mean ratio {ratio}");
    }
}

/// `scene` rendered with the ray-traced and then the micro gather (CPU, R = 8, `points` points)
/// from the same photon maps, both with the parameters `common`.
fn ray_traced_and_micro(
    scene: &Scene,
    common: &[(&str, &str)],
    points: &str,
) -> (Vec<Rgb>, Vec<Rgb>, EyeStats) {
    let s_rt = settings(scene, common);
    let maps = build_maps(scene, &s_rt, 5);
    let (rt, _) = render_photon(scene, &s_rt, &maps, 6);
    let mut micro = common.to_vec();
    micro.extend([
        ("final_gather_method", "micro"),
        ("device", "cpu"),
        ("micro_points", points),
        ("micro_resolution", "8"),
    ]);
    let s_mi = settings(scene, &micro);
    let (mi, eye) = render_photon(scene, &s_mi, &maps, 6);
    (rt, mi, eye)
}

/// The micro final gather (CPU) renders the Cornell box within a stated relMSE of the path
/// tracer, and close to the ray-traced gather with the same photon maps.
#[test]
fn micro_gather_image_matches_path_tracer() {
    let size = 40;
    let reference = render_path(&small_cornell(size, 1), 1024, 99);
    let mask = off_light(&reference);
    let scene = small_cornell(size, 4);
    let common = [
        ("diffuse_photons", "100000"),
        ("bounces", "16"),
        ("fg_samples", "64"),
    ];
    let (rt, mi, eye) = ray_traced_and_micro(&scene, &common, "100000");
    assert!(eye.gather_points > 0 && mi.iter().all(|c| c.is_finite()));
    let (rel_rt, ratio_rt) = masked(&reference, &rt, &mask);
    let (rel_mi, ratio_mi) = masked(&reference, &mi, &mask);
    eprintln!(
        "ray-traced gather: relMSE {rel_rt:.5} mean {ratio_rt:.4}; micro: relMSE {rel_mi:.5} mean {ratio_mi:.4}"
    );
    // Measured: micro relMSE 0.0023, mean ratio 0.992 (leaves lit by 8 rays; radiance-map
    // leaves: 0.0024, 1.008); the ray-traced gather 0.0023, 1.000 (at 4 spp both are dominated by
    // direct-light noise). A lost or doubled light path moves the mean
    // by ≥ 10%; the relMSE bound leaves a factor 3 for seeds and machines.
    assert!((ratio_mi - 1.0).abs() < 0.03, "micro mean ratio {ratio_mi}");
    assert!(rel_mi < 0.008, "micro relMSE {rel_mi}");
}

/// Slices of the photon integrator's eye pass follow the measured rate towards
/// `SLICE_SECONDS`, but grow at most twofold and never fall below a tile per thread.
#[test]
fn render_slices_are_paced_by_time() {
    use microrender::integrator::photon::{SLICE_SECONDS, next_slice};
    // Cheap tiles: doubling, not a jump to the rate's thousands.
    assert_eq!(next_slice(4, 4, 1e-4, 1), 8);
    // On pace: stays.
    assert_eq!(next_slice(8, 8, SLICE_SECONDS, 1), 8);
    // Slow: shrinks to the rate, down to the floor (a tile per thread).
    assert_eq!(next_slice(8, 8, 4.0 * SLICE_SECONDS, 1), 2);
    assert_eq!(next_slice(8, 8, 100.0, 1), 1);
    assert_eq!(next_slice(8, 8, 100.0, 4), 4);
    assert_eq!(next_slice(2, 2, 100.0, 16), 16);
    // A short last slice still grows from the current size.
    assert_eq!(next_slice(16, 3, 1e-4, 1), 32);
}

/// Lengths the file leaves to the defaults follow the scene's size unless the format defines
/// its units (YafaRay), and explicit values win.
#[test]
fn length_defaults_follow_the_scene_scale() {
    let mut scene = cornell_box();
    scene.integrator.params.clear();
    let lengths = |scene: &Scene, cli: &[(&str, &str)]| {
        let (s, _) =
            PhotonSettings::resolve_for(scene, &scene.integrator.params, "scene", &kv(cli))
                .unwrap();
        (s.diffuse_radius, s.caustic_radius, s.fg_min_pathlen)
    };
    let (r, c, m) = lengths(&scene, &[]);
    // √(50 · A / (π · 10⁵)) for the box's ≈ 1.9 · 10⁶ mm² of surface.
    assert!(r > 10.0 && r < 30.0, "{r}");
    assert!((c / r - 2.5).abs() < 1e-2 && (m / r - 2.0).abs() < 1e-2);
    // Four times the photons: half the radius.
    let (r4, _, _) = lengths(&scene, &[("diffuse_photons", "400000")]);
    assert!((r4 / r - 0.5).abs() < 1e-2, "{r4} {r}");
    // Explicit values stay, and the others follow an explicit diffuse radius.
    assert_eq!(lengths(&scene, &[("diffuse_radius", "3")]), (3.0, 7.5, 6.0));
    let (_, ce, me) = lengths(&scene, &[("fg_min_pathlen", "1")]);
    assert_eq!(me, 1.0);
    assert!((ce - c).abs() < 1e-2 * c);
    // The same box in metres: a thousandth of the radius.
    let mut metres = scene.clone();
    for p in &mut metres.positions {
        *p *= 1e-3;
    }
    let (rm, _, _) = lengths(&metres, &[]);
    assert!((rm / r - 1e-3).abs() < 1e-5, "{rm} {r}");
    // A YafaRay file keeps YafaRay's absolute defaults.
    scene.integrator.absolute_lengths = true;
    assert_eq!(lengths(&scene, &[]), (0.1, 0.25, 0.2));
}

/// Mitsuba's Cornell box (556 units wide) with the photon integrator's defaults matches the path
/// tracer: with YafaRay's absolute 0.1 radius it came out 18 % bright and blotchy.
#[test]
fn mitsuba_cornell_box_with_default_photon_parameters_matches_the_path_tracer() {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/scenes/cornell-box-mitsuba/cbox.xml");
    if !p.exists() {
        assert_ne!(
            std::env::var("MICRORENDER_REQUIRE_SHARED").as_deref(),
            Ok("1"),
            "shared data {} is missing",
            p.display()
        );
        eprintln!("note: {} not found; test skipped", p.display());
        return;
    }
    let mut scene =
        microrender::scene::load::load(&p, &microrender::scene::load::LoadOptions::default())
            .unwrap();
    (scene.film.width, scene.film.height, scene.spp) = (48, 48, 4);
    let reference = render_path(&scene, 256, 5);
    let (s, _) =
        PhotonSettings::resolve_for(&scene, &[], "scene", &kv(&[("bounces", "16")])).unwrap();
    let maps = build_maps(&scene, &s, 6);
    let (img, _) = render_photon(&scene, &s, &maps, 7);
    let mask = off_light(&reference);
    let (rel, ratio) = masked(&reference, &img, &mask);
    eprintln!(
        "cbox defaults: radius {} relMSE {rel:.4} ratio {ratio:.4}",
        s.diffuse_radius
    );
    assert!((ratio - 1.0).abs() < 0.04, "mean ratio {ratio}");
    // Measured 0.0018 (mostly the 4-spp eye pass's noise); blotches raise it.
    assert!(rel < 0.006, "relMSE {rel}");
}

/// Light that reaches a gather point by way of a surface without a diffuse part: the Cornell
/// box with a rough aluminium floor (and, second, a mirror floor). The ray-traced gather carries
/// its paths on through the floor; the micro gather's floor leaves used to be black and lost
/// that light (its image read 0.92 of the ray-traced one with the rough floor). The light by way
/// of the floor alone, on the walls (less a black floor's image), measured 1.006 (aluminium) and
/// 0.998 (mirror) of the ray-traced gather's; metal leaves at 0.75 of their light read 0.86.
#[test]
fn micro_gather_keeps_light_by_way_of_metal() {
    use microrender::material::Microfacet;
    for (name, bsdf) in [
        (
            "rough aluminium",
            Bsdf::Conductor {
                eta: Rgb::new(1.66, 0.88, 0.52),
                k: Rgb::new(9.22, 6.27, 4.84),
                specular: Rgb::ONE,
                alpha: 0.3,
                distribution: Microfacet::Ggx,
                schlick_f0: None,
                multiscatter: false,
            },
        ),
        (
            "mirror",
            Bsdf::Mirror {
                color: Rgb::splat(0.9),
            },
        ),
    ] {
        let with_floor = |bsdf: Bsdf| {
            let mut scene = small_cornell(32, 4);
            let mut metal = Material::diffuse("metal", Rgb::ZERO);
            metal.bsdf = bsdf;
            scene.materials.push(metal);
            let id = scene.materials.len() as u32 - 1;
            for t in 0..scene.triangles.len() {
                let v = scene.triangles[t].v.map(|k| scene.positions[k as usize]);
                if v.iter().all(|p| p.y.abs() < 1e-3) {
                    scene.triangles[t].material = id;
                }
            }
            scene
        };
        let common = [
            ("diffuse_photons", "100000"),
            ("bounces", "8"),
            ("fg_samples", "64"),
        ];
        let (rt, mi, _) = ray_traced_and_micro(&with_floor(bsdf), &common, "60000");
        let mask = off_light(&rt);
        let (rel, ratio) = masked(&rt, &mi, &mask);
        eprintln!("{name} floor: micro against ray-traced gather relMSE {rel:.4} mean {ratio:.4}");
        assert!((ratio - 1.0).abs() < 0.04, "{name}: mean ratio {ratio}");
        // The light carried by way of the floor alone: each gather less the same gather over a
        // black floor. The whole image's mean hides a loss of a quarter of it.
        let black = Bsdf::Diffuse {
            reflectance: microrender::texture::Tex::Const(Rgb::ZERO),
        };
        let (rt0, mi0, _) = ray_traced_and_micro(&with_floor(black), &common, "60000");
        // Only where the camera sees the walls and blocks (the black floor reads 0): there the
        // floor's light comes by the gathers alone, not by the eye path's reflection.
        let walls: Vec<bool> = mask
            .iter()
            .zip(&rt0)
            .map(|(&m, c)| m && c.max_element() > 1e-3)
            .collect();
        let carried = |a: &[Rgb], b: &[Rgb]| -> f64 {
            a.iter()
                .zip(b)
                .zip(&walls)
                .filter(|&(_, &m)| m)
                .map(|((x, y), _)| (x.x + x.y + x.z - y.x - y.y - y.z) as f64)
                .sum()
        };
        let (by_rt, by_mi) = (carried(&rt, &rt0), carried(&mi, &mi0));
        eprintln!(
            "{name} floor: light by way of it, micro / ray-traced {:.4} (of the image: {:.3})",
            by_mi / by_rt,
            by_rt
                / rt.iter()
                    .zip(&mask)
                    .filter(|&(_, &m)| m)
                    .map(|(x, _)| (x.x + x.y + x.z) as f64)
                    .sum::<f64>()
        );
        assert!(
            (by_mi / by_rt - 1.0).abs() < 0.05,
            "{name}: the micro gather carries {} of the ray-traced gather's light by way of the floor",
            by_mi / by_rt
        );
    }
}

#[test]
fn a_zero_search_radius_is_an_error_while_its_map_is_on() {
    // It found no photon: the map's light vanished without a word.
    let scene = microrender::scene::cornell::cornell_box();
    let params = &scene.integrator.params;
    let e = PhotonSettings::resolve(params, "scene", &kv(&[("diffuse_radius", "0")]))
        .expect_err("a zero diffuse radius was accepted");
    assert!(
        e.to_string().contains("diffuse_radius must be above 0"),
        "{e}"
    );
    let off = kv(&[("diffuse_radius", "0"), ("diffuse", "false")]);
    assert!(PhotonSettings::resolve(params, "scene", &off).is_ok());
}

#[test]
fn a_map_left_on_without_photons_warns() {
    let scene = microrender::scene::cornell::cornell_box();
    let params = &scene.integrator.params;
    let warned = |over: &[(&str, &str)]| {
        let (_, p) = PhotonSettings::resolve(params, "scene", &kv(over)).unwrap();
        p.warnings.join("\n")
    };
    assert!(!warned(&[]).contains("photons=0"), "{}", warned(&[]));
    let w = warned(&[("diffuse_photons", "0")]);
    assert!(w.contains("diffuse_photons=0"), "{w}");
    let w = warned(&[("caustics", "true"), ("caustic_photons", "0")]);
    assert!(w.contains("caustic_photons=0"), "{w}");
    let off = warned(&[("diffuse_photons", "0"), ("diffuse", "false")]);
    assert!(!off.contains("photons=0"), "{off}");
}

/// Sponza against Mitsuba's 4096-spp path-traced reference (256×144): the path tracer matches
/// it; the photon integrator, with either final gather, stays within its known bias. Measured
/// (dev machine): path tracer at 64 spp relMSE 0.0375, mean 0.994 (Mitsuba itself at 256 spp:
/// 0.0100); photon mapping at 4 spp with the micro gather (10⁵ points, R = 8, threshold 16)
/// 0.0365, 0.922, with the ray-traced gather 0.0421, 0.893. The photon integrator reads dark
/// here: its radiance map's density estimates (BENCHMARKS, "Diffuse leaves lit by a gather of
/// their own"). The bounds fail on a lost light path or a bias a few percent worse.
#[test]
fn sponza_matches_the_mitsuba_reference() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared");
    let (file, reference) = (
        root.join("scenes/sponza-dabrovic/sponza.xml"),
        root.join("references/sponza.exr"),
    );
    if !file.exists() || !reference.exists() {
        assert_ne!(
            std::env::var("MICRORENDER_REQUIRE_SHARED").as_deref(),
            Ok("1"),
            "shared data {} or {} is missing",
            file.display(),
            reference.display()
        );
        eprintln!("note: Sponza or its reference not found; test skipped");
        return;
    }
    let (w, h, reference) = microrender::film::read_image(&reference).unwrap();
    let mut scene =
        microrender::scene::load::load(&file, &microrender::scene::load::LoadOptions::default())
            .unwrap();
    (scene.film.width, scene.film.height, scene.spp) = (w, h, 4);
    let all = vec![true; reference.len()];
    let path = render_path(&scene, 64, 3);
    let (rel, ratio) = masked(&reference, &path, &all);
    eprintln!("Sponza path tracer: relMSE {rel:.4} mean {ratio:.4}");
    assert!(
        rel < 0.06 && (ratio - 1.0).abs() < 0.02,
        "path: {rel} {ratio}"
    );
    // Means measured 0.922 and 0.893–0.896: the floors allow 1.5 % more darkening, no more.
    for (gather, max_rel, low) in [("micro", 0.055, 0.905), ("raytrace", 0.065, 0.88)] {
        let (s, _) = PhotonSettings::resolve_for(
            &scene,
            &[],
            "scene",
            &kv(&[
                ("final_gather_method", gather),
                ("device", "cpu"),
                ("micro_points", "100000"),
                ("micro_resolution", "8"),
                ("micro_threshold", "16"),
            ]),
        )
        .unwrap();
        let maps = build_maps(&scene, &s, 4);
        let (img, _) = render_photon(&scene, &s, &maps, 5);
        let (rel, ratio) = masked(&reference, &img, &all);
        eprintln!("Sponza photon mapping, {gather} gather: relMSE {rel:.4} mean {ratio:.4}");
        assert!(rel < max_rel, "{gather}: relMSE {rel}");
        assert!(ratio > low && ratio < 1.02, "{gather}: mean ratio {ratio}");
    }
}

/// With `final_gather=false` nothing gathers, so the micro gather's hierarchy is not built (a
/// minute or more at 10⁶ points): a warning says so.
#[test]
fn no_hierarchy_is_built_when_nothing_gathers() {
    let scene = small_cornell(8, 1);
    let s = settings(
        &scene,
        &[
            ("final_gather", "false"),
            ("final_gather_method", "micro"),
            ("device", "cpu"),
            ("diffuse_photons", "1000"),
        ],
    );
    let maps = build_maps(&scene, &s, 1);
    let accel = Accel::build(&scene);
    let sc = SceneContext::new(&scene, &accel);
    let mut warnings = vec![];
    let g = FinalGather::new(&s, &sc, &maps, &mut warnings).unwrap();
    assert!(matches!(g, FinalGather::RayTraced(_)));
    assert!(
        warnings.iter().any(|w| w.contains("not built")),
        "{warnings:?}"
    );
}

/// A slice's gather run beside the next slice's eye pass (as on GPUs) gives the image of slices
/// in turn, bit for bit: every tile there once and in its place, at 1 and 2 threads.
#[test]
fn gathers_overlapped_with_the_eye_pass_give_the_same_image() {
    // 80×80 in 16×16 tiles: 25 tiles, in slices that start at a tile per thread.
    let scene = small_cornell(80, 1);
    let s = settings(&scene, &SMALL_CPU_MICRO);
    let maps = build_maps(&scene, &s, 3);
    with_integrator(&scene, &s, &maps, |pi| {
        assert!(!pi.gather.runs_on_gpus());
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let [(a, ea), (b, eb)] = [false, true].map(|overlap| {
                // Paced slices from a tile per thread, so that several overlap.
                let slicing = Slicing {
                    overlap,
                    min_samples: 0,
                };
                pool.install(|| {
                    let (out, eye) =
                        pi.render_slices(80, 80, scene.film.filter, 1, 4, true, slicing);
                    (out.film.pixels(), eye)
                })
            });
            eprintln!("{threads} threads: {} slices", eb.slice_tiles.len());
            assert!(
                eb.slice_tiles.len() >= 3,
                "{} slices: nothing overlapped",
                eb.slice_tiles.len()
            );
            assert_eq!(
                (ea.gather_points, ea.camera_samples),
                (eb.gather_points, eb.camera_samples)
            );
            let bits = |img: &[Rgb]| -> Vec<[u32; 3]> {
                img.iter().map(|c| c.to_array().map(f32::to_bits)).collect()
            };
            assert!(a.iter().any(|c| c.max_element() > 0.0));
            assert_eq!(bits(&a), bits(&b), "{threads} threads");
            // Slices of at least ten tiles' samples (as GPU gathers get whole batches): at most
            // three slices of the 25 tiles, and the same image.
            let (c, ec) = pool.install(|| {
                let slicing = Slicing {
                    overlap: true,
                    min_samples: 10 * 16 * 16,
                };
                let (out, eye) = pi.render_slices(80, 80, scene.film.filter, 1, 4, true, slicing);
                (out.film.pixels(), eye)
            });
            assert!(
                ec.slice_tiles.len() <= 3,
                "{} slices of at least 10 tiles",
                ec.slice_tiles.len()
            );
            assert_eq!(bits(&a), bits(&c), "{threads} threads, large slices");
        }
    });
}

/// Photon counts whose maps cannot fit the memory left are refused before a photon is shot (at
/// 10⁹ paths the pass ran until an allocation failed and the process aborted); the passes that
/// are off count nothing, and no limit known means no refusal.
#[test]
fn photon_counts_beyond_the_memory_left_are_refused() {
    use microrender::photon::check_photon_budget;
    let scene = small_cornell(8, 1);
    let s = settings(
        &scene,
        &[
            ("diffuse_photons", "100000000"),
            ("caustic_photons", "1000"),
        ],
    );
    let gib = 1u64 << 30;
    let err = check_photon_budget(&s, Some(gib)).unwrap_err().to_string();
    assert!(err.contains("diffuse_photons 100000000"), "{err}");
    assert!(check_photon_budget(&s, Some(16 * gib)).is_ok());
    assert!(check_photon_budget(&s, None).is_ok());
    let off = settings(
        &scene,
        &[("diffuse_photons", "100000000"), ("diffuse", "false")],
    );
    assert!(check_photon_budget(&off, Some(gib)).is_ok());
}
