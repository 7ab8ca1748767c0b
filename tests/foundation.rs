//! Analytic and determinism tests of the foundation: white furnace, thread-count independence.

use microrender::accel::Accel;
use microrender::camera::Camera;
use microrender::integrator::SceneContext;
use microrender::integrator::path::{PathSettings, radiance};
use microrender::material::Material;
use microrender::math::{Ray, Rgb, Vec2, Vec3};
use microrender::render;
use microrender::scene::{Filter, Scene};

/// A closed box seen from inside, every wall diffuse with albedo `rho` and emitting `le`.
fn furnace_box(rho: f32, le: f32) -> Scene {
    let mut s = Scene::empty("<furnace>");
    s.materials.push(Material::diffuse("wall", Rgb::splat(rho)));
    // Unit cube corners; faces wound so that normals point inwards.
    let p: Vec<Vec3> = (0..8)
        .map(|i| {
            Vec3::new((i & 1) as f32, ((i >> 1) & 1) as f32, ((i >> 2) & 1) as f32) * 2.0 - 1.0
        })
        .collect();
    let quads = [
        [0, 1, 3, 2],
        [4, 6, 7, 5],
        [0, 4, 5, 1],
        [2, 3, 7, 6],
        [0, 2, 6, 4],
        [1, 5, 7, 3],
    ];
    let mut idx = vec![];
    for q in quads {
        // Orient each quad so its normal points to the centre.
        let (a, b, c) = (p[q[0]], p[q[1]], p[q[2]]);
        let n = (b - a).cross(c - a);
        let centre = (a + c) * 0.5;
        let q = if n.dot(-centre) > 0.0 {
            q
        } else {
            [q[0], q[3], q[2], q[1]]
        };
        idx.push([q[0] as u32, q[1] as u32, q[2] as u32]);
        idx.push([q[0] as u32, q[2] as u32, q[3] as u32]);
    }
    s.add_mesh(&p, &[], &[], &idx, 0, true);
    s.make_area_lights(0, Rgb::splat(le), false);
    s.camera.to_world = Camera::look_at(
        Vec3::new(0.1, -0.2, -0.5),
        Vec3::new(0.3, 0.2, 1.0),
        Vec3::Y,
    );
    s.film.width = 16;
    s.film.height = 16;
    s.film.filter = Filter::Box;
    s.integrator.max_depth = -1;
    s
}

fn render_path(s: &Scene, spp: u32, seed: u64) -> Vec<Rgb> {
    render_path_hiding(s, spp, seed, false)
}

fn render_path_hiding(s: &Scene, spp: u32, seed: u64, hide_emitters: bool) -> Vec<Rgb> {
    let accel = Accel::build(s);
    let ctx = SceneContext::new(s, &accel);
    let settings = PathSettings {
        max_depth: s.integrator.max_depth,
        rr_depth: s.integrator.rr_depth,
        hide_emitters,
    };
    let (w, h) = (s.film.width, s.film.height);
    render::render(w, h, s.film.filter, spp, seed, true, |p: Vec2, rng| {
        radiance(
            &ctx,
            &settings,
            s.camera.generate_ray(p, w, h, rng.next_2d()),
            rng,
        )
    })
    .film
    .pixels()
}

/// `max_depth` counts path segments as Mitsuba does: inside an emitting furnace of albedo ρ, paths
/// of at most k segments gather 1 + ρ + … + ρ^(k−1); none (k = 0) gather nothing at all.
/// The image's mean over pixels and channels.
fn grey_mean(img: &[Rgb]) -> f64 {
    img.iter()
        .map(|c| (c.x + c.y + c.z) as f64 / 3.0)
        .sum::<f64>()
        / img.len() as f64
}

#[test]
fn max_depth_truncates_the_furnace_series() {
    let rho = 0.5f32;
    for depth in 0..4 {
        let mut s = furnace_box(rho, 1.0);
        s.integrator.max_depth = depth;
        let img = render_path(&s, 16, 1);
        let mean = grey_mean(&img);
        let expected: f64 = (0..depth).map(|i| (rho as f64).powi(i)).sum();
        assert!(
            (mean - expected).abs() < 0.01 * expected.max(1.0),
            "max_depth {depth}: mean {mean}, expected {expected}"
        );
    }
}

#[test]
fn white_furnace_diffuse_box() {
    for rho in [0.3f32, 0.5, 0.8] {
        let s = furnace_box(rho, 1.0);
        let img = render_path(&s, 64, 1);
        let mean = grey_mean(&img);
        let expected = 1.0 / (1.0 - rho as f64);
        assert!(
            (mean / expected - 1.0).abs() < 0.01,
            "rho {rho}: mean {mean}, expected {expected}"
        );
    }
}

#[test]
fn same_seed_same_image_whatever_the_thread_count() {
    let s = microrender::scene::cornell::cornell_box();
    let mut s = s;
    s.film.width = 48;
    s.film.height = 48;
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| render_path(&s, 4, 7));
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap()
        .install(|| render_path(&s, 4, 7));
    let bytes = |v: &[Rgb]| {
        v.iter()
            .flat_map(|c| c.to_array())
            .map(f32::to_bits)
            .collect::<Vec<_>>()
    };
    assert_eq!(bytes(&one), bytes(&two));
    let other_seed = render_path(&s, 4, 8);
    assert_ne!(
        bytes(&one),
        bytes(&other_seed),
        "a different seed must give a different image"
    );
}

/// The built-in Cornell box at 32×32.
fn cornell_32() -> Scene {
    let mut s = microrender::scene::cornell::cornell_box();
    s.film.width = 32;
    s.film.height = 32;
    s
}

#[test]
fn builtin_cornell_box_is_lit_and_coloured() {
    let s = cornell_32();
    let img = render_path(&s, 16, 0);
    // The left wall is red, the right wall green (Cornell camera looks down +z, red wall at x = 556).
    let left = img[16 * 32 + 1];
    let right = img[16 * 32 + 30];
    assert!(left.x > 2.0 * left.y, "left wall should be red: {left}");
    assert!(
        right.y > 1.5 * right.x,
        "right wall should be green: {right}"
    );
}

/// A ray whose direction has −0.0 components (`-Vec3::Y`, an axis negated or rotated) meets
/// what the same ray with +0.0 meets: closest hit, occlusion and the any-hit walk alike.
#[test]
fn negative_zero_directions_hit_like_positive_zero() {
    let mut s = Scene::empty("<test floor>");
    s.materials.push(Material::diffuse("grey", Rgb::splat(0.5)));
    let p = [
        Vec3::new(-5.0, 0.0, -5.0),
        Vec3::new(5.0, 0.0, -5.0),
        Vec3::new(5.0, 0.0, 5.0),
        Vec3::new(-5.0, 0.0, 5.0),
    ];
    s.add_mesh(&p, &[], &[], &[[0, 1, 2], [0, 2, 3]], 0, true);
    let accel = Accel::build(&s);
    for o in [Vec3::new(0.01, 0.5, 0.02), Vec3::new(-1.0, 2.0, 3.0)] {
        for d in [
            Vec3::new(0.0, -1.0, 0.0),
            -Vec3::Y,
            Vec3::new(-0.0, -1.0, 0.0),
            Vec3::new(0.0, -1.0, -0.0),
        ] {
            let ray = Ray::new(o, d);
            let t = accel.intersect(&ray).map(|h| h.t);
            assert_eq!(t, Some(o.y), "from {o} along {d:?}");
            assert!(accel.occluded(&ray), "from {o} along {d:?}");
            let mut hits = 0;
            accel.for_each_hit(&ray, |_| hits += 1);
            assert_eq!(hits, 1, "from {o} along {d:?}");
        }
    }
}

/// `hide_emitters` (Mitsuba's): the camera no longer sees the Cornell box's light, and nothing
/// else changes (the same random decisions, the light still lights the box).
#[test]
fn hide_emitters_hides_only_what_the_camera_sees_directly() {
    let s = cornell_32();
    let shown = render_path(&s, 4, 3);
    let hidden = render_path_hiding(&s, 4, 3, true);
    let brightest = |v: &[Rgb]| v.iter().map(|c| c.max_element()).fold(0.0f32, f32::max);
    assert!(brightest(&shown) > 10.0, "the light is in view");
    assert!(
        brightest(&hidden) < 2.0,
        "hidden light still shows: {}",
        brightest(&hidden)
    );
    let mut same = 0;
    for (a, b) in shown.iter().zip(&hidden) {
        assert!(b.x <= a.x && b.y <= a.y && b.z <= a.z, "{b} > {a}");
        same += (a == b) as usize;
    }
    assert!(
        same > shown.len() * 9 / 10,
        "{same} of {} pixels unchanged",
        shown.len()
    );
}

/// A scene whose every light emits nothing loads, with a warning that its image will be black.
#[test]
fn lights_of_zero_power_warn() {
    let mut sc = microrender::scene::cornell::cornell_box();
    assert_eq!(sc.unlit_warning(), None);
    for l in &mut sc.lights {
        if let microrender::light::Light::Area { radiance, .. } = l {
            *radiance = microrender::math::Rgb::ZERO;
        }
    }
    let w = sc.unlit_warning().expect("a warning");
    assert!(w.contains("zero power"), "{w}");
}

/// A scene far under a unit across (here the Cornell box shrunk to 55 µm) is hit where its
/// full-size twin is, at the scaled distance: the BVH library skipped everything nearer than
/// 10⁻⁴ units along a ray, and such a scene rendered empty.
#[test]
fn tiny_scenes_are_hit_like_their_full_size_twins() {
    let big = microrender::scene::cornell::cornell_box();
    let (lo, hi) = big.bounds();
    let centre = (lo + hi) * 0.5;
    let mut tiny = big.clone();
    let k = 1e-7;
    for p in &mut tiny.positions {
        *p *= k;
    }
    let (a, b) = (Accel::build(&big), Accel::build(&tiny));
    let mut rng = microrender::sampling::Pcg32::new(3, 4);
    for _ in 0..200 {
        let d = microrender::sampling::square_to_uniform_sphere(rng.next_2d());
        let hb = a.intersect(&Ray {
            o: centre,
            d,
            tmax: f32::INFINITY,
        });
        let ht = b.intersect(&Ray {
            o: centre * k,
            d,
            tmax: f32::INFINITY,
        });
        match (hb, ht) {
            (Some(x), Some(y)) => {
                assert_eq!(x.tri, y.tri);
                assert!((y.t / k - x.t).abs() <= 1e-4 * x.t, "{} {}", x.t, y.t / k);
            }
            (None, None) => {}
            (x, y) => panic!("full size {x:?}, tiny {y:?}"),
        }
    }
}
