//! Mitsuba XML and standalone OBJ loading: the shared real scenes load with the expected geometry,
//! lights and camera; every class of malformed input gives an error naming file and line; and the
//! Cornell box path-traced from its Mitsuba file matches Mitsuba's reference image.

use microrender::accel::Accel;
use microrender::camera::{FovAxis, Projection};
use microrender::integrator::SceneContext;
use microrender::integrator::path::{PathSettings, radiance};
use microrender::light::Light;
use microrender::material::Bsdf;
use microrender::math::{Rgb, Vec2, Vec3};
use microrender::scene::load::{LoadOptions, load};
use microrender::scene::{Filter, Scene};
use microrender::texture::Tex;
use std::path::{Path, PathBuf};

fn shared() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared");
    if p.join("scenes").is_dir() {
        Some(p)
    } else if std::env::var("MICRORENDER_REQUIRE_SHARED").as_deref() == Ok("1") {
        panic!("../shared/scenes is missing and MICRORENDER_REQUIRE_SHARED=1");
    } else {
        eprintln!("note: ../shared/scenes not found; skipping");
        None
    }
}

fn defines(d: &[(&str, &str)]) -> LoadOptions {
    LoadOptions {
        defines: d
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect(),
        ..Default::default()
    }
}

/// A fresh folder for one test's files.
fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mr-mitsuba-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// A valid scene around `body` (sensor + light), so that each malformed case differs in one place.
/// The body starts on line 3.
fn scene_xml(body: &str) -> String {
    format!(
        "<scene version=\"3.0.0\">\n\
         <sensor type=\"perspective\"><float name=\"fov\" value=\"40\"/></sensor>\n\
         {body}\n\
         <emitter type=\"constant\"/>\n\
         </scene>\n"
    )
}

/// Loads `xml` from a temp file and returns the error text (panics if it loads).
fn load_err(name: &str, xml: &str, files: &[(&str, &str)]) -> (String, PathBuf) {
    let dir = tmpdir(name);
    for (f, t) in files {
        write(&dir, f, t);
    }
    let p = write(&dir, "scene.xml", xml);
    match load(&p, &LoadOptions::default()) {
        Ok(_) => panic!("{name}: malformed scene loaded"),
        Err(e) => (e.to_string(), p),
    }
}

fn assert_err_at(msg: &str, file: &Path, line: u32, needle: &str) {
    let at = format!("{}:{line}:", file.display());
    assert!(msg.contains(&at), "error should name {at}: {msg}");
    assert!(
        msg.to_lowercase().contains(&needle.to_lowercase()),
        "error should mention '{needle}': {msg}"
    );
}

fn load_ok(name: &str, xml: &str, files: &[(&str, &str)]) -> Scene {
    let dir = tmpdir(name);
    for (f, t) in files {
        write(&dir, f, t);
    }
    let p = write(&dir, "scene.xml", xml);
    load(&p, &LoadOptions::default()).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn cam_ray(sc: &Scene, x: f32, y: f32) -> microrender::math::Ray {
    let (w, h) = (sc.film.width, sc.film.height);
    sc.camera.generate_ray(
        Vec2::new(x * w as f32, y * h as f32),
        w,
        h,
        Vec2::splat(0.5),
    )
}

fn area_lights(sc: &Scene) -> Vec<(u32, Rgb)> {
    sc.lights
        .iter()
        .filter_map(|l| match l {
            Light::Area { tri, radiance, .. } => Some((*tri, *radiance)),
            _ => None,
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Real scenes

#[test]
fn cornell_bitterli_loads() {
    let Some(sh) = shared() else { return };
    let f = sh.join("scenes/cornell-box-bitterli/scene.xml");
    let sc = load(&f, &LoadOptions::default()).unwrap();
    // 6 rectangles × 2 + 2 cubes × 12.
    assert_eq!(sc.triangles.len(), 36);
    let al = area_lights(&sc);
    assert_eq!(al.len(), 2);
    assert_eq!(sc.lights.len(), 2);
    for (t, le) in &al {
        assert_eq!(*le, Rgb::new(17.0, 12.0, 4.0));
        // The light faces down into the box.
        assert!(sc.tri_normal(*t).y < -0.999);
    }
    // Custom integrator: unknown, with a warning; -D fixes it. Its parameters (`max_depth`) are
    // not handed to the default integrator, which would refuse them.
    assert_eq!(sc.integrator.kind, None);
    assert!(sc.integrator.params.is_empty());
    assert!(
        sc.warnings
            .iter()
            .any(|w| w.contains("path_guiding_integrator"))
    );
    assert_eq!(sc.integrator.max_depth, 30);
    assert_eq!((sc.film.width, sc.film.height, sc.spp), (1024, 1024, 64));
    assert_eq!(sc.film.filter, Filter::Tent);
    assert_eq!(
        sc.camera.projection,
        Projection::Perspective {
            fov: 19.5,
            fov_axis: FovAxis::X
        }
    );
    let r = cam_ray(&sc, 0.5, 0.5);
    assert!(
        (r.d - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-4,
        "{:?}",
        r.d
    );
    assert!(
        (r.o - Vec3::new(0.0, 1.0, 6.8)).length() < 0.05,
        "{:?}",
        r.o
    );
    // Red wall (reflectance 0.63, …) is at x = -1, seen on the image's left.
    let left = cam_ray(&sc, 0.02, 0.5);
    assert!(left.d.x < 0.0);
    let red = sc
        .materials
        .iter()
        .find(|m| m.name == "LeftWallBSDF")
        .unwrap();
    assert!(red.two_sided);
    assert_eq!(
        red.bsdf,
        Bsdf::Diffuse {
            reflectance: Tex::Const(Rgb::new(0.63, 0.065, 0.05))
        }
    );
    let red_id = sc
        .materials
        .iter()
        .position(|m| m.name == "LeftWallBSDF")
        .unwrap() as u32;
    let red_tris: Vec<u32> = (0..sc.triangles.len() as u32)
        .filter(|&t| sc.triangles[t as usize].material == red_id)
        .collect();
    assert_eq!(red_tris.len(), 2);
    for t in red_tris {
        let [a, b, c] = sc.tri_vertices(t);
        assert!(((a.x + b.x + c.x) / 3.0 + 1.0).abs() < 1e-4);
    }

    let sc = load(&f, &defines(&[("integrator", "path"), ("spp", "7")])).unwrap();
    assert_eq!(sc.integrator.kind.as_deref(), Some("path"));
    assert_eq!(sc.spp, 7, "-D must win over <default>");
}

#[test]
fn sponza_loads() {
    let Some(sh) = shared() else { return };
    let sc = load(
        &sh.join("scenes/sponza-dabrovic/sponza.xml"),
        &LoadOptions::default(),
    )
    .unwrap();
    // 66454 faces in the OBJ, one of them degenerate (collinear, the one whose normal was zero),
    // which the IR drops with a warning; plus the light rectangle.
    assert_eq!(sc.triangles.len(), 66453 + 2);
    assert!(
        sc.warnings
            .iter()
            .any(|w| w.contains("dropped 1 degenerate"))
    );
    let al = area_lights(&sc);
    assert_eq!((al.len(), sc.lights.len()), (2, 2));
    let area: f32 = al.iter().map(|(t, _)| sc.tri_area(*t)).sum();
    assert!((area - 120.0).abs() < 1e-3, "light is 20 × 6, got {area}");
    for (t, le) in &al {
        assert!(sc.tri_normal(*t).y < -0.999, "light must face down");
        assert_eq!(*le, Rgb::new(7.0, 7.5, 7.0));
    }
    assert_eq!((sc.film.width, sc.film.height), (640, 360));
    assert_eq!(sc.film.filter, Filter::Box);
    assert_eq!(sc.integrator.kind.as_deref(), Some("path"));
    assert_eq!(sc.integrator.max_depth, 65);
    let (lo, hi) = sc.bounds();
    assert!(
        (lo.x + 17.40).abs() < 0.02 && (hi.y - 15.65).abs() < 0.02,
        "{lo} {hi}"
    );
    let r = cam_ray(&sc, 0.5, 0.5);
    let want = (Vec3::new(-2.146986, 1.661487, 7.461062)
        - Vec3::new(7.164896, 3.388182, -2.231596))
    .normalize();
    assert!((r.d - want).length() < 1e-4);
    // One grey two-sided material for the mesh, one black for the light.
    let grey = &sc.materials[sc.triangles[0].material as usize];
    assert!(grey.two_sided);
}

#[test]
fn living_room_loads() {
    let Some(sh) = shared() else { return };
    let dir = sh.join("scenes/living-room-grey-white");
    let sc = load(&dir.join("scene-path.xml"), &LoadOptions::default()).unwrap();
    // 143,163 triangles in the 65 OBJs, of which 190 have exactly zero area (counted
    // independently in double precision); the IR drops those with a warning per shape.
    let n = sc.triangles.len();
    assert_eq!(n, 143_163 - 190);
    assert!(sc.warnings.iter().any(|w| w.contains("degenerate")));
    assert_eq!(sc.lights.len(), 1);
    assert!(matches!(sc.lights[0], Light::Env(_)));
    // 0.6 names upgraded: toWorld, maxDepth, sampleCount ("$sampleCount" default 100).
    assert_eq!(sc.integrator.kind.as_deref(), Some("path"));
    assert_eq!(sc.integrator.max_depth, 65);
    assert_eq!(sc.spp, 100);
    assert_eq!((sc.film.width, sc.film.height), (1280, 720));
    assert_eq!(
        sc.camera.projection,
        Projection::Perspective {
            fov: 90.0,
            fov_axis: FovAxis::X
        }
    );
    let r = cam_ray(&sc, 0.5, 0.5);
    assert!((r.d - Vec3::new(-0.961792, 0.074407, 0.263476)).length() < 1e-3);
    // Mask with the leaf texture: opacity is a texture; floor is rough plastic from intIOR 1.5.
    let leaves = sc.materials.iter().find(|m| m.name == "Leaves").unwrap();
    assert!(matches!(leaves.opacity, Some(Tex::Image { .. })));
    assert!(leaves.two_sided);
    let floor = sc.materials.iter().find(|m| m.name == "Floor").unwrap();
    match &floor.bsdf {
        Bsdf::Plastic {
            eta,
            alpha,
            nonlinear,
            diffuse: Tex::Image { .. },
            ..
        } => {
            assert!((eta - 1.5).abs() < 1e-5 && (alpha - 0.15).abs() < 1e-6 && *nonlinear);
        }
        b => panic!("floor: {b:?}"),
    }
    let mirror = sc.materials.iter().find(|m| m.name == "Mirror").unwrap();
    assert!(matches!(mirror.bsdf, Bsdf::Mirror { .. }));
    let glass = sc.materials.iter().find(|m| m.name == "Glass").unwrap();
    assert!(matches!(glass.bsdf, Bsdf::Dielectric { eta, .. } if (eta - 1.5).abs() < 1e-5));

    // The sppm original: integrator unknown (warned), everything else the same.
    let sc2 = load(&dir.join("scene.xml"), &LoadOptions::default()).unwrap();
    assert_eq!(sc2.integrator.kind, None);
    assert_eq!(sc2.triangles.len(), n);
    // The randomised variants (coating, named conductors and IORs, lookat cameras) load too.
    for i in 0..5 {
        let f = dir.join(format!("living-room_rand_scene{i}.xml"));
        let s = load(&f, &LoadOptions::default()).unwrap_or_else(|e| panic!("{e}"));
        assert!(s.triangles.len() > 100_000);
    }
}

#[test]
fn mitsuba_cbox_loads_with_spectra() {
    let Some(sh) = shared() else { return };
    let dir = sh.join("scenes/cornell-box-mitsuba");
    for f in ["cbox.xml", "cbox-rgb.xml"] {
        let sc = load(&dir.join(f), &LoadOptions::default()).unwrap();
        assert_eq!(sc.triangles.len(), 38, "{f}");
        let al = area_lights(&sc);
        assert_eq!(al.len(), 2);
        for (t, _) in &al {
            assert!(sc.tri_normal(*t).y < -0.99);
            // translate y by -0.5 applied to the luminaire at y = 548.8.
            assert!((sc.tri_vertices(*t)[0].y - 548.3).abs() < 1e-3);
        }
        assert_eq!((sc.film.width, sc.film.height), (256, 256));
        assert_eq!(
            sc.camera.projection,
            Projection::Perspective {
                fov: 39.3077,
                fov_axis: FovAxis::Smaller
            }
        );
    }
    // The measured spectra (cbox.xml), reduced to RGB as Mitsuba's RGB mode does, must give what
    // Mitsuba's own RGB version of the scene (cbox-rgb.xml) lists for them.
    let spec = load(&dir.join("cbox.xml"), &LoadOptions::default()).unwrap();
    let rgb = load(&dir.join("cbox-rgb.xml"), &LoadOptions::default()).unwrap();
    let refl = |sc: &Scene, name: &str| -> Rgb {
        match sc.materials.iter().find(|m| m.name == name).unwrap().bsdf {
            Bsdf::Diffuse {
                reflectance: Tex::Const(c),
            } => c,
            ref b => panic!("{name}: {b:?}"),
        }
    };
    for name in ["white", "red", "green"] {
        let (a, b) = (refl(&spec, name), refl(&rgb, name));
        assert!((a - b).abs().max_element() < 0.01, "{name}: {a} vs {b}");
    }
    // The emitter: green and blue agree within 3 %; red comes out 12 % above the RGB file's
    // 18.387 (that file's emitter colour was evidently not derived by Mitsuba 3's rule, which
    // these reflectances do follow), so only its ordering is checked.
    let (a, b) = (area_lights(&spec)[0].1, area_lights(&rgb)[0].1);
    assert!(
        ((a.y - b.y) / b.y).abs() < 0.03 && ((a.z - b.z) / b.z).abs() < 0.03,
        "{a} vs {b}"
    );
    assert!(a.x > a.y, "{a}");
}

// ---------------------------------------------------------------------------------------------
// Semantics on small files

#[test]
fn defaults_substitution_and_define_precedence() {
    let xml = "<scene version=\"3.0.0\">\n\
        <default name=\"res\" value=\"32\"/>\n\
        <default name=\"resx\" value=\"48\"/>\n\
        <sensor type=\"perspective\"><float name=\"fov\" value=\"30\"/>\n\
        <film type=\"hdrfilm\"><integer name=\"width\" value=\"$resx\"/><integer name=\"height\" value=\"$res\"/>\n\
        <rfilter type=\"gaussian\"><float name=\"stddev\" value=\"0.25\"/></rfilter></film></sensor>\n\
        <emitter type=\"constant\"/>\n\
        </scene>\n";
    let dir = tmpdir("defaults");
    let p = write(&dir, "scene.xml", xml);
    let sc = load(&p, &LoadOptions::default()).unwrap();
    // "$resx" must not be read as "$res" + "x".
    assert_eq!((sc.film.width, sc.film.height), (48, 32));
    assert_eq!(sc.film.filter, Filter::Gaussian { stddev: 0.25 });
    let sc = load(&p, &defines(&[("res", "16")])).unwrap();
    assert_eq!((sc.film.width, sc.film.height), (48, 16));
}

#[test]
fn transforms_compose_in_document_order() {
    // Unit rectangle: scale x by 2, then rotate 90° about z, then translate: the corner (1, 1, 0)
    // goes to (2, 1) → (-1, 2) → (-1 + 10, 2, 0).
    let sc = load_ok(
        "transforms",
        &scene_xml(
            "<shape type=\"rectangle\"><transform name=\"to_world\">\
             <scale x=\"2\"/><rotate z=\"1\" angle=\"90\"/><translate value=\"10 0 0\"/>\
             </transform></shape>",
        ),
        &[],
    );
    let want = Vec3::new(9.0, 2.0, 0.0);
    assert!(
        sc.positions.iter().any(|p| (*p - want).length() < 1e-4),
        "{:?}",
        sc.positions
    );
    // The normal stays +z (rotation about z), and the area is 8.
    let area: f32 = (0..sc.triangles.len() as u32).map(|t| sc.tri_area(t)).sum();
    assert!((area - 8.0).abs() < 1e-4);
    assert!(sc.tri_normal(0).z > 0.999);
    // A mirroring matrix keeps Mitsuba's analytic normal (inverse transpose of +z), here -z.
    let sc = load_ok(
        "mirror",
        &scene_xml(
            "<shape type=\"rectangle\"><transform name=\"to_world\">\
             <matrix value=\"1 0 0 0 0 1 0 0 0 0 -1 0 0 0 0 1\"/></transform>\
             <emitter type=\"area\"><rgb name=\"radiance\" value=\"1\"/></emitter></shape>",
        ),
        &[],
    );
    assert!(sc.tri_normal(0).z < -0.999);
    // flip_normals turns it back.
    let sc = load_ok(
        "flip",
        &scene_xml(
            "<shape type=\"rectangle\"><boolean name=\"flip_normals\" value=\"true\"/></shape>",
        ),
        &[],
    );
    assert!(sc.tri_normal(0).z < -0.999);
}

#[test]
fn refs_twosided_mask_and_shapes() {
    let sc = load_ok(
        "refs",
        &scene_xml(
            "<shape type=\"cube\"><ref id=\"later\"/></shape>\n\
             <bsdf type=\"twosided\" id=\"later\"><bsdf type=\"roughconductor\">\
               <string name=\"material\" value=\"Au\"/><string name=\"distribution\" value=\"ggx\"/>\
               <float name=\"alpha_u\" value=\"0.2\"/><float name=\"alpha_v\" value=\"0.4\"/></bsdf></bsdf>\n\
             <shape type=\"sphere\"><point name=\"center\" x=\"0\" y=\"5\" z=\"0\"/><float name=\"radius\" value=\"2\"/>\
               <bsdf type=\"mask\"><float name=\"opacity\" value=\"0.25\"/><ref name=\"bsdf\" id=\"later\"/></bsdf>\
               <emitter type=\"area\"><rgb name=\"radiance\" value=\"1, 2, 3\"/></emitter></shape>\n\
             <shape type=\"disk\"><bsdf type=\"plastic\"><string name=\"int_ior\" value=\"water\"/></bsdf></shape>",
        ),
        &[],
    );
    let cube_mat = &sc.materials[sc.triangles[0].material as usize];
    assert!(cube_mat.two_sided);
    match cube_mat.bsdf {
        Bsdf::Conductor { alpha, eta, k, .. } => {
            assert!((alpha - 0.3).abs() < 1e-6, "alpha_u/v averaged");
            assert!(eta.z > 1.0 && k.x > 3.0, "gold: {eta} {k}");
        }
        ref b => panic!("{b:?}"),
    }
    assert!(sc.warnings.iter().any(|w| w.contains("anisotropic")));
    let al = area_lights(&sc);
    assert!(
        al.len() >= 64 * 32,
        "sphere tessellated finely: {}",
        al.len()
    );
    let area: f32 = al.iter().map(|(t, _)| sc.tri_area(*t)).sum();
    assert!(
        (area / (16.0 * std::f32::consts::PI) - 1.0).abs() < 3e-3,
        "{area}"
    );
    let sphere_mat = &sc.materials[sc.triangles[al[0].0 as usize].material as usize];
    assert_eq!(sphere_mat.opacity, Some(Tex::Const(Rgb::splat(0.25))));
    assert!(sphere_mat.two_sided);
    // Outward: the normal at a light triangle points away from the centre (0, 5, 0).
    for (t, _) in al.iter().step_by(97) {
        let [a, b, c] = sc.tri_vertices(*t);
        assert!(
            sc.tri_normal(*t)
                .dot((a + b + c) / 3.0 - Vec3::new(0.0, 5.0, 0.0))
                > 0.0
        );
    }
    let disk_mat = sc.materials.last().unwrap();
    assert!(
        matches!(disk_mat.bsdf, Bsdf::Plastic { eta, .. } if (eta - 1.333 / 1.000277).abs() < 1e-4)
    );
}

#[test]
fn include_and_bsdf_zoo() {
    let inc = "<scene version=\"3.0.0\">\n<bsdf type=\"roughdiffuse\" id=\"inc\">\
               <float name=\"alpha\" value=\"0.3\"/></bsdf>\n</scene>\n";
    let sc = load_ok(
        "zoo",
        &scene_xml(
            "<include filename=\"mats.xml\"/>\n\
             <shape type=\"cube\"><ref id=\"inc\"/></shape>\n\
             <shape type=\"cube\"><bsdf type=\"thindielectric\"/></shape>\n\
             <shape type=\"cube\"><bsdf type=\"conductor\"/></shape>\n\
             <shape type=\"cube\"><bsdf type=\"roughdielectric\"><float name=\"alpha\" value=\"0.2\"/>\
               <string name=\"distribution\" value=\"ggx\"/></bsdf></shape>\n\
             <shape type=\"cube\"><bsdf type=\"null\"/></shape>\n\
             <shape type=\"cube\"/>",
        ),
        &[("mats.xml", inc)],
    );
    let mat = |i: usize| &sc.materials[sc.triangles[12 * i].material as usize];
    assert!(matches!(mat(0).bsdf, Bsdf::OrenNayar { sigma, .. } if (sigma - 0.3).abs() < 1e-6));
    assert!(
        matches!(mat(1).bsdf, Bsdf::ThinDielectric { eta, .. } if (eta - 1.5046 / 1.000277).abs() < 1e-4)
    );
    // Mitsuba 3's conductor defaults to material "none": a perfect mirror.
    assert!(matches!(mat(2).bsdf, Bsdf::Mirror { color } if color == Rgb::ONE));
    assert!(
        matches!(mat(3).bsdf, Bsdf::Dielectric { alpha, distribution: microrender::material::Microfacet::Ggx, .. } if (alpha - 0.2).abs() < 1e-6)
    );
    assert!(matches!(mat(4).bsdf, Bsdf::Null));
    // No bsdf: Mitsuba's default, diffuse 0.5.
    assert_eq!(
        mat(5).bsdf,
        Bsdf::Diffuse {
            reflectance: Tex::Const(Rgb::splat(0.5))
        }
    );
}

#[test]
fn mitsuba_06_names_are_upgraded() {
    let sc = load_ok(
        "v06",
        "<scene version=\"0.6.0\">\n\
         <default name=\"sampleCount\" value=\"9\"/>\n\
         <integrator type=\"path\"><integer name=\"maxDepth\" value=\"3\"/></integrator>\n\
         <sensor type=\"perspective\"><float name=\"fov\" value=\"50\"/>\
           <transform name=\"toWorld\"><lookAt origin=\"0 0 5\" target=\"0 0 0\" up=\"0 1 0\"/></transform>\
           <sampler type=\"independent\"><integer name=\"sampleCount\" value=\"$sampleCount\"/></sampler></sensor>\n\
         <shape type=\"rectangle\"><bsdf type=\"diffuse\"><srgb name=\"diffuseReflectance\" value=\"#808080\"/></bsdf>\
           <boolean name=\"faceNormals\" value=\"true\"/></shape>\n\
         <shape type=\"rectangle\"><bsdf type=\"dielectric\"><float name=\"intIOR\" value=\"1.6\"/>\
           <float name=\"extIOR\" value=\"1.0\"/></bsdf></shape>\n\
         <emitter type=\"point\"><point name=\"position\" value=\"0 0 1\"/><spectrum name=\"intensity\" value=\"3\"/></emitter>\n\
         </scene>\n",
        &[],
    );
    assert_eq!(sc.spp, 9);
    assert_eq!(sc.integrator.max_depth, 3);
    assert!((cam_ray(&sc, 0.5, 0.5).d - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-5);
    let Bsdf::Diffuse {
        reflectance: Tex::Const(c),
    } = sc.materials[0].bsdf
    else {
        panic!("{:?}", sc.materials[0])
    };
    // sRGB 128/255 decoded to linear.
    assert!((c.x - 0.2158605).abs() < 1e-4, "{c}");
    assert!(
        matches!(sc.materials[1].bsdf, Bsdf::Dielectric { eta, .. } if (eta - 1.6).abs() < 1e-6)
    );
    assert!(
        matches!(sc.lights[0], Light::Point { intensity, pos } if intensity == Rgb::splat(3.0) && pos == Vec3::Z)
    );
}

#[test]
fn other_emitters_and_bitmaps() {
    // 2×2 RGBA PNG: opacity (mask) is read through the luminance of the colour, not the alpha,
    // as Mitsuba does; reflectance is sRGB-decoded.
    let dir = tmpdir("bitmaps");
    let mut img = image::RgbaImage::new(2, 2);
    for p in img.pixels_mut() {
        *p = image::Rgba([255, 255, 255, 0]);
    }
    img.save(dir.join("leaf.png")).unwrap();
    let xml = scene_xml(
        "<bsdf type=\"mask\" id=\"m\"><texture name=\"opacity\" type=\"bitmap\"><string name=\"filename\" value=\"leaf.png\"/></texture>\
         <bsdf type=\"diffuse\"><texture name=\"reflectance\" type=\"bitmap\"><string name=\"filename\" value=\"leaf.png\"/>\
         <string name=\"filter_type\" value=\"bilinear\"/></texture></bsdf></bsdf>\n\
         <shape type=\"rectangle\"><ref id=\"m\"/></shape>\n\
         <emitter type=\"spot\"><transform name=\"to_world\"><lookat origin=\"0 0 5\" target=\"0 0 0\"/></transform>\
           <float name=\"cutoff_angle\" value=\"40\"/><rgb name=\"intensity\" value=\"5\"/></emitter>\n\
         <emitter type=\"directional\"><vector name=\"direction\" value=\"0 -1 0\"/></emitter>",
    );
    let p = write(&dir, "scene.xml", &xml);
    let sc = load(&p, &LoadOptions::default()).unwrap();
    let m = &sc.materials[0];
    let op = m.opacity.unwrap();
    assert!((op.eval(&sc.images, Vec2::splat(0.5)).x - 1.0).abs() < 1e-5);
    assert!(matches!(
        m.bsdf,
        Bsdf::Diffuse {
            reflectance: Tex::Image { .. }
        }
    ));
    let spot = sc
        .lights
        .iter()
        .find_map(|l| match l {
            Light::Spot {
                pos,
                dir,
                cos_cutoff,
                cos_falloff,
                ..
            } => Some((*pos, *dir, *cos_cutoff, *cos_falloff)),
            _ => None,
        })
        .unwrap();
    assert!((spot.0 - Vec3::new(0.0, 0.0, 5.0)).length() < 1e-5);
    assert!((spot.1 - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-5);
    assert!((spot.2 - 40f32.to_radians().cos()).abs() < 1e-6);
    assert!(
        (spot.3 - 30f32.to_radians().cos()).abs() < 1e-6,
        "beam width = 3/4 cutoff"
    );
    assert!(
        sc.lights
            .iter()
            .any(|l| matches!(l, Light::Directional { dir, .. } if *dir == -Vec3::Y))
    );
}

#[test]
fn obj_shapes_meshes_and_ply() {
    // A quad OBJ without normals (smooth normals computed) plus a PLY triangle.
    let obj =
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 4/4\n";
    let ply = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
               element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n0 1 0\n0 0 1\n3 0 1 2\n";
    let sc = load_ok(
        "objply",
        &scene_xml(
            "<shape type=\"obj\"><string name=\"filename\" value=\"q.obj\"/>\
             <transform name=\"to_world\"><translate y=\"2\"/></transform></shape>\n\
             <shape type=\"ply\"><string name=\"filename\" value=\"t.ply\"/></shape>",
        ),
        &[("q.obj", obj), ("t.ply", ply)],
    );
    assert_eq!(sc.triangles.len(), 3);
    // UVs kept as in the file (v = 0 at the bottom of the image, the IR's convention).
    let t0 = &sc.triangles[0];
    let uv = sc.tri_uv(0, 0.0, 0.0);
    assert_eq!(sc.positions[t0.v[0] as usize], Vec3::new(0.0, 2.0, 0.0));
    assert_eq!(uv, Vec2::new(0.0, 0.0));
    assert!(sc.shading_normal(0, 0.3, 0.3).z > 0.999);
    assert!(sc.tri_normal(2).x.abs() > 0.999);
}

// ---------------------------------------------------------------------------------------------
// Malformed inputs: each names file and line

#[test]
fn missing_scene_file() {
    let dir = tmpdir("missing");
    let e = load(&dir.join("nope.xml"), &LoadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("nope.xml"), "{e}");
}

#[test]
fn bad_xml_names_line() {
    let (e, p) = load_err(
        "badxml",
        "<scene version=\"3.0.0\">\n<shape type=\"cube\">\n</shapes>\n</scene>\n",
        &[],
    );
    assert_err_at(&e, &p, 3, "malformed XML");
}

#[test]
fn unknown_plugin_names_line_and_plugin() {
    let (e, p) = load_err(
        "plugin",
        &scene_xml("<shape type=\"cube\"><bsdf type=\"velvetish\"/></shape>"),
        &[],
    );
    assert_err_at(&e, &p, 3, "velvetish");
    let (e, p) = load_err("shape", &scene_xml("<shape type=\"teapot\"/>"), &[]);
    assert_err_at(&e, &p, 3, "teapot");
    let (e, p) = load_err("element", &scene_xml("\n<shap type=\"cube\"/>"), &[]);
    assert_err_at(&e, &p, 4, "<shap>");
}

#[test]
fn bad_number_names_line() {
    let (e, p) = load_err(
        "number",
        &scene_xml("<shape type=\"sphere\">\n<float name=\"radius\" value=\"1.0.5\"/></shape>"),
        &[],
    );
    assert_err_at(&e, &p, 4, "1.0.5");
    let (e, p) = load_err(
        "integer",
        "<scene version=\"3.0.0\">\n<sensor type=\"perspective\"><film type=\"hdrfilm\">\n\
         <integer name=\"width\" value=\"12.5\"/></film></sensor></scene>",
        &[],
    );
    assert_err_at(&e, &p, 3, "12.5");
}

/// Negative spectra (a reflectance the RGB conversion would clamp to black, a radiance) and a
/// negative envmap scale are errors naming the line, as negative RGB colours are.
#[test]
fn negative_spectra_and_envmap_scales_name_the_line() {
    for (name, body) in [
        (
            "spectrum",
            "<shape type=\"sphere\"><bsdf type=\"diffuse\">\n\
             <spectrum name=\"reflectance\" value=\"400:-1, 700:-1\"/></bsdf></shape>",
        ),
        (
            "spectrum_emitter",
            "<shape type=\"sphere\"><emitter type=\"area\">\n\
             <spectrum name=\"radiance\" value=\"400:1, 700:-2\"/></emitter></shape>",
        ),
    ] {
        let (e, p) = load_err(name, &scene_xml(body), &[]);
        assert_err_at(&e, &p, 4, "negative");
    }
    let (e, p) = load_err(
        "envmap_scale",
        &scene_xml(
            "<emitter type=\"envmap\"><string name=\"filename\" value=\"sky.hdr\"/>\n\
             <float name=\"scale\" value=\"-2\"/></emitter>",
        ),
        &[(
            "sky.hdr",
            "#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 1 +X 1\n\u{80}\u{80}\u{80}\u{81}",
        )],
    );
    assert_err_at(&e, &p, 3, "scale");
}

#[test]
fn missing_mesh_file_names_line() {
    let (e, p) = load_err(
        "mesh",
        &scene_xml("<shape type=\"obj\"><string name=\"filename\" value=\"gone.obj\"/></shape>"),
        &[],
    );
    assert_err_at(&e, &p, 3, "gone.obj");
}

/// A standalone OBJ with its MTL in a fresh folder; returns the OBJ's path.
fn obj_with_mtl(name: &str, obj_tail: &str, mtl: &str) -> PathBuf {
    let dir = tmpdir(name);
    write(&dir, "m.mtl", mtl);
    write(
        &dir,
        "s.obj",
        &format!("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\n{obj_tail}usemtl A\nf 1 2 3\n"),
    )
}

/// A reflectance above 1 (a typo, or 0–255 colours) loads, with a warning naming the material;
/// one of at most 1 gives none. Mitsuba files go through the same check.
#[test]
fn reflectances_above_one_are_warned_of() {
    let gain = |sc: &Scene| sc.warnings.iter().any(|w| w.contains("exceeds 1"));
    let hot = obj_with_mtl("kd2", "", "newmtl A\nKd 2 0.5 0.5\nKe 1 1 1\n");
    let sc = load(&hot, &LoadOptions::default()).unwrap();
    assert!(
        sc.warnings
            .iter()
            .any(|w| w.contains("'A'") && w.contains("exceeds 1")),
        "{:?}",
        sc.warnings
    );
    let fine = obj_with_mtl("kd05", "", "newmtl A\nKd 0.5 0.5 0.5\nKe 1 1 1\n");
    assert!(!gain(&load(&fine, &LoadOptions::default()).unwrap()));
    // A coat weight above 1 would make the albedo-scaled base negative: clamped, with a warning.
    let shiny = obj_with_mtl(
        "ks2",
        "",
        "newmtl A\nKd 0.5 0.5 0.5\nKs 2 0.5 0.5\nKe 1 1 1\n",
    );
    let sc = load(&shiny, &LoadOptions::default()).unwrap();
    assert!(
        sc.warnings
            .iter()
            .any(|w| w.contains("Ks") && w.contains("clamped"))
    );
    assert!(sc.materials.iter().any(
        |m| matches!(m.bsdf, Bsdf::Plastic { specular, .. } if specular == Rgb::new(1.0, 0.5, 0.5))
    ));
    let xml = scene_xml(
        "<shape type=\"sphere\"><bsdf type=\"diffuse\"><rgb name=\"reflectance\" value=\"1.5\"/></bsdf></shape>",
    );
    assert!(gain(&load_ok("rho15", &xml, &[])));
}

#[test]
fn malformed_mtl_and_obj_lines_are_errors_naming_the_line() {
    // One number is the MTL spec's grey (tobj panicked on it); two or none are errors.
    let ok = obj_with_mtl(
        "kd1",
        "",
        "newmtl A\nKd 0.5\nKa 0.1 0.1 0.1 # trailing comment\nd -halo 1.0\n",
    );
    let sc = load(&ok, &LoadOptions::default()).unwrap();
    let m = &sc.materials[sc.triangles[0].material as usize];
    let bctx = microrender::material::BsdfCtx {
        images: &sc.images,
        uv: microrender::math::Vec2::ZERO,
    };
    assert_eq!(m.diffuse_reflectance(&bctx), Rgb::splat(0.5));
    for (case, mtl, line, needle) in [
        ("kd2", "newmtl A\nKd 0.5 0.5\n", 2, "`Kd` needs one number"),
        (
            "ke0",
            "newmtl A\nKd 1 1 1\nKe\n",
            3,
            "`Ke` needs one number",
        ),
        ("ns", "newmtl A\nNs\n", 2, "`Ns` needs a number"),
        ("map", "newmtl A\nmap_Kd\n", 2, "without a file name"),
    ] {
        let obj = obj_with_mtl(case, "", mtl);
        let e = load(&obj, &LoadOptions::default()).unwrap_err().to_string();
        assert_err_at(&e, &obj.with_file_name("m.mtl"), line, needle);
    }
    // What exporters write stays valid: `Ni 0` (not set) and C's NaN normal of a degenerate face.
    let obj = obj_with_mtl("ni0", "vn nan nan nan\n", "newmtl A\nNi 0.000000\n");
    load(&obj, &LoadOptions::default()).unwrap();
    let obj = obj_with_mtl("illum", "", "newmtl A\nillum 2.0\n");
    let e = load(&obj, &LoadOptions::default()).unwrap_err().to_string();
    assert_err_at(
        &e,
        &obj.with_file_name("m.mtl"),
        2,
        "`illum` needs a model number",
    );
    let obj = obj_with_mtl("ni", "", "newmtl A\nillum 7\nNi -1.5\n");
    let e = load(&obj, &LoadOptions::default()).unwrap_err().to_string();
    assert!(e.contains("'A'") && e.contains("Ni -1.5"), "{e}");
    // NaN texture coordinates blackened a textured floor; short vertex lines had no line.
    let obj = obj_with_mtl(
        "vtnan",
        "vt nan inf\nf 1/2 2/2 3/2\n",
        "newmtl A\nKd 1 1 1\n",
    );
    let e = load(&obj, &LoadOptions::default()).unwrap_err().to_string();
    assert_err_at(&e, &obj, 6, "not finite");
    let obj = obj_with_mtl("v2", "v 1 2\n", "newmtl A\nKd 1 1 1\n");
    let e = load(&obj, &LoadOptions::default()).unwrap_err().to_string();
    assert_err_at(&e, &obj, 6, "`v` needs 3 numbers");
    // Seven numbers, and colours on some vertices only (tobj named no line); a bad MTL value
    // at its own line, not at its material's `newmtl`.
    for (case, obj_tail, mtl, in_mtl, line, needle) in [
        (
            "v7",
            "v 1 2 3 4 5 6 7\n",
            "newmtl A\n",
            false,
            6,
            "`v` has 7 numbers",
        ),
        (
            "vrgb",
            "v 1 2 3 1 0 0\n",
            "newmtl A\n",
            false,
            6,
            "colour are mixed (line 2",
        ),
        (
            "ns",
            "",
            "newmtl A\nKd 1 1 1\nillum 2\nNs -5\n",
            true,
            4,
            "Ns -5",
        ),
        (
            "kd",
            "",
            "newmtl A\nillum 2\nKd -1 0 0\n",
            true,
            3,
            "Kd -1 0 0",
        ),
    ] {
        let obj = obj_with_mtl(case, obj_tail, mtl);
        let e = load(&obj, &LoadOptions::default()).unwrap_err().to_string();
        let file = if in_mtl {
            obj.with_file_name("m.mtl")
        } else {
            obj
        };
        assert_err_at(&e, &file, line, needle);
    }
    // A `usemtl` the MTL does not define falls back with a warning naming it.
    let obj = obj_with_mtl("unknown", "", "newmtl B\nKd 1 1 1\n");
    let sc = load(&obj, &LoadOptions::default()).unwrap();
    assert!(
        sc.warnings
            .iter()
            .any(|w| w.contains("usemtl A") && w.contains(":6:")),
        "{:?}",
        sc.warnings
    );
}

/// Windows editors start files with a byte-order mark: tobj read it into the first keyword and
/// lost the line (the `mtllib`, so every material; or the MTL's first `newmtl`).
#[test]
fn byte_order_marks_in_obj_and_mtl_files_are_skipped() {
    let obj = obj_with_mtl("bom", "", "\u{feff}newmtl A\nKd 0.25 0.5 0.75\n");
    let text = std::fs::read_to_string(&obj).unwrap();
    std::fs::write(&obj, format!("\u{feff}{text}")).unwrap();
    let sc = load(&obj, &LoadOptions::default()).unwrap();
    assert!(sc.warnings.is_empty() || !sc.warnings.iter().any(|w| w.contains("usemtl")));
    let m = &sc.materials[sc.triangles[0].material as usize];
    let bctx = microrender::material::BsdfCtx {
        images: &sc.images,
        uv: microrender::math::Vec2::ZERO,
    };
    assert_eq!(m.diffuse_reflectance(&bctx), Rgb::new(0.25, 0.5, 0.75));
}

/// An emitting object whose triangles are all degenerate emits nothing, which is warned of; the
/// white-sky fallback no longer lights the scene in its place (it did, saying there was no
/// emissive material), so validation names the missing light.
#[test]
fn a_degenerate_emitter_in_an_obj_is_warned_of() {
    let dir = tmpdir("objdegenerate");
    write(
        &dir,
        "m.mtl",
        "newmtl L\nKe 5 5 5\nnewmtl W\nKd 0.5 0.5 0.5\n",
    );
    let obj = |wall: &str| {
        write(
            &dir,
            "s.obj",
            &format!(
                "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\no lamp\nusemtl L\nf 1 2 3\n\
                 o wall\nusemtl {wall}\nf 1 2 4\n"
            ),
        )
    };
    let e = load(&obj("W"), &LoadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("its 1 emitters emit nothing"), "{e}");
    // Beside a lamp that has an area, the flat one is warned of.
    let sc = load(&obj("L"), &LoadOptions::default()).unwrap();
    assert!(
        sc.warnings.iter().any(|w| w.contains("object 'lamp'")
            && w.contains("material 'L' has Ke")
            && w.contains("it emits nothing")),
        "{:?}",
        sc.warnings
    );
    assert_eq!(sc.lights.len(), 1);
}

#[test]
fn a_truncated_file_is_an_error_at_its_last_line() {
    let xml = scene_xml("<shape type=\"rectangle\"/>");
    // Cut inside a tag, and before the root closes.
    for (case, cut) in [
        ("in_tag", xml.find("type=\"constant").unwrap()),
        ("no_close", xml.len() - 12),
    ] {
        let cut = &xml[..cut];
        let (e, p) = load_err(case, cut, &[]);
        assert_err_at(&e, &p, cut.lines().count() as u32, "malformed XML");
    }
}

#[test]
fn deeply_nested_bsdfs_and_a_zero_up_vector_are_errors() {
    let open: String = "<bsdf type=\"twosided\">".repeat(10_000);
    let close: String = "</bsdf>".repeat(10_000);
    let body = format!("<shape type=\"rectangle\">{open}<bsdf type=\"diffuse\"/>{close}</shape>");
    let (e, _) = load_err("nested", &scene_xml(&body), &[]);
    assert!(e.contains("nested more than 64 deep"), "{e}");
    let xml = "<scene version=\"3.0.0\">\n<sensor type=\"perspective\"><transform name=\"to_world\">\n\
               <lookat origin=\"0,0,5\" target=\"0,0,0\" up=\"0,0,0\"/></transform></sensor>\n\
               <shape type=\"rectangle\"/><emitter type=\"constant\"/></scene>\n";
    let (e, p) = load_err("upzero", xml, &[]);
    assert_err_at(&e, &p, 3, "up must not be zero");
    // Points whose distance overflows f32 were reported as coinciding.
    let far = xml
        .replace("origin=\"0,0,5\"", "origin=\"0,0,1e20\"")
        .replace(" up=\"0,0,0\"", "");
    let (e, p) = load_err("lookat-far", &far, &[]);
    assert_err_at(&e, &p, 3, "too far apart");
}

#[test]
fn bad_obj_index_names_obj_line() {
    let dir = tmpdir("objidx");
    let obj = write(
        &dir,
        "bad.obj",
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 9\n",
    );
    let p = write(
        &dir,
        "scene.xml",
        &scene_xml("<shape type=\"obj\"><string name=\"filename\" value=\"bad.obj\"/></shape>"),
    );
    let e = load(&p, &LoadOptions::default()).unwrap_err().to_string();
    assert_err_at(&e, &obj, 5, "vertex 9");
}

/// A lamp of zero area emits nothing: warned of at its line, and a scene with no other light
/// says why it has none.
#[test]
fn zero_area_light_is_warned_of() {
    let lamp = "<shape type=\"rectangle\"><transform name=\"to_world\"><scale value=\"0\"/></transform>\
                <emitter type=\"area\"><rgb name=\"radiance\" value=\"1\"/></emitter></shape>";
    let unlit = scene_xml(&format!("{lamp}<shape type=\"rectangle\"/>"))
        .replace("<emitter type=\"constant\"/>\n", "");
    let (e, _) = load_err("zeroarea", &unlit, &[]);
    assert!(e.contains("its 1 emitters emit nothing"), "{e}");
    let sc = load_ok("zeroarea_lit", &scene_xml(lamp), &[]);
    assert!(
        sc.warnings
            .iter()
            .any(|w| w.contains(":3:") && w.contains("zero area") && w.contains("emits nothing")),
        "{:?}",
        sc.warnings
    );
}

/// A NaN or a projective matrix (bottom row not 0 0 0 1: points and normals are transformed
/// as affine, and the row was dropped in silence) is an error at its line.
#[test]
fn nan_in_transform_names_line() {
    for (value, needle) in [
        ("1 0 0 0 0 nan 0 0 0 0 1 0 0 0 0 1", "nan"),
        ("1 0 0 0 0 1 0 0 0 0 1 0 0 0 1 0", "affine"),
    ] {
        let (e, p) = load_err(
            "nan",
            &scene_xml(&format!(
                "<shape type=\"cube\"><transform name=\"to_world\">\n\
                 <matrix value=\"{value}\"/></transform></shape>"
            )),
            &[],
        );
        assert_err_at(&e, &p, 4, needle);
    }
    let (e, p) = load_err(
        "nan2",
        &scene_xml(
            "<shape type=\"cube\"><transform name=\"to_world\"><translate x=\"NaN\"/></transform></shape>",
        ),
        &[],
    );
    assert_err_at(&e, &p, 3, "NaN");
}

#[test]
fn unknown_ref_names_line() {
    let (e, p) = load_err(
        "ref",
        &scene_xml("<shape type=\"cube\">\n\n<ref id=\"nowhere\"/></shape>"),
        &[],
    );
    assert_err_at(&e, &p, 5, "nowhere");
}

#[test]
fn missing_texture_names_line() {
    let (e, p) = load_err(
        "tex",
        &scene_xml(
            "<shape type=\"cube\"><bsdf type=\"diffuse\">\n<texture name=\"reflectance\" type=\"bitmap\">\
             <string name=\"filename\" value=\"absent.png\"/></texture></bsdf></shape>",
        ),
        &[],
    );
    assert_err_at(&e, &p, 4, "absent.png");
}

#[test]
fn undefined_parameter_names_line() {
    let (e, p) = load_err(
        "param",
        &scene_xml("<shape type=\"sphere\"><float name=\"radius\" value=\"$r\"/></shape>"),
        &[],
    );
    assert_err_at(&e, &p, 3, "$r");
}

// ---------------------------------------------------------------------------------------------
// Standalone OBJ/MTL

#[test]
fn standalone_obj_scenes() {
    let Some(sh) = shared() else { return };
    let dir = sh.join("scenes/mnrt-test-scenes");
    for (f, tris) in [
        ("MNSimple.obj", 28),
        ("MNRoom.obj", 452),
        ("MNCardioid.obj", 130),
        ("MNRing.obj", 6146),
    ] {
        let sc = load(&dir.join(f), &LoadOptions::default()).unwrap();
        assert_eq!(sc.triangles.len(), tris, "{f}");
        // No Ke anywhere: a white background with a warning.
        assert!(matches!(sc.lights[..], [Light::Constant { .. }]), "{f}");
        assert!(sc.warnings.iter().any(|w| w.contains("background")));
    }
    let sc = load(&dir.join("MNRoom.obj"), &LoadOptions::default()).unwrap();
    let sphere = sc.materials.iter().find(|m| m.name == "Sphere").unwrap();
    assert!(matches!(sphere.bsdf, Bsdf::Dielectric { eta, .. } if (eta - 1.5).abs() < 1e-6));
    let floor = sc
        .materials
        .iter()
        .find(|m| m.name == "Floor_Checkerboard.jpg")
        .unwrap();
    assert!(matches!(
        floor.bsdf,
        Bsdf::Diffuse {
            reflectance: Tex::Image { .. }
        }
    ));
    let sc = load(&dir.join("MNCardioid.obj"), &LoadOptions::default()).unwrap();
    let refl = sc
        .materials
        .iter()
        .find(|m| m.name == "Reflective")
        .unwrap();
    match refl.bsdf {
        Bsdf::Plastic {
            alpha, specular, ..
        } => {
            assert!((alpha - (2.0f32 / 98.078_43).sqrt()).abs() < 1e-4);
            assert_eq!(specular, Rgb::new(0.7, 0.7, 0.28));
        }
        ref b => panic!("{b:?}"),
    }
    // Camera from the options.
    let opts = LoadOptions {
        camera_from: Some(Vec3::new(-6.6, 6.9, 8.6)),
        camera_to: Some(Vec3::ZERO),
        fov: Some(60.0),
        ..Default::default()
    };
    let sc = load(&dir.join("MNRoom.obj"), &opts).unwrap();
    let r = cam_ray(&sc, 0.5, 0.5);
    assert!((r.d - (-Vec3::new(-6.6, 6.9, 8.6)).normalize()).length() < 1e-4);
    // Auto-framed camera sees the scene centre.
    let sc = load(
        &sh.join("scenes/sponza-dabrovic/sponza.obj"),
        &LoadOptions::default(),
    )
    .unwrap();
    assert_eq!(sc.triangles.len(), 66453);
    let (c, _) = sc.bounding_sphere();
    let r = cam_ray(&sc, 0.5, 0.5);
    let to_c = (c - r.o).normalize();
    assert!(r.d.dot(to_c) > 0.9999);
    assert!(sc.images.len() >= 10, "textures from map_Kd");
}

/// OBJ counts from 1: a 0 index (which tobj reads as "absent") is malformed in a standalone OBJ
/// and in one that a Mitsuba file refers to.
#[test]
fn zero_obj_indices_name_the_line() {
    for (i, face) in ["f 1/0 2/1 3/1", "f 1//0 2//1 3//1", "f 0 1 2"]
        .iter()
        .enumerate()
    {
        let dir = tmpdir(&format!("objzero{i}"));
        let obj = write(
            &dir,
            "z.obj",
            &format!("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n{face}\n"),
        );
        let e = load(&obj, &LoadOptions::default())
            .err()
            .unwrap_or_else(|| panic!("{face}: loaded"))
            .to_string();
        assert_err_at(&e, &obj, 6, "malformed OBJ");
        let p = write(
            &dir,
            "scene.xml",
            &scene_xml("<shape type=\"obj\"><string name=\"filename\" value=\"z.obj\"/></shape>"),
        );
        let e = load(&p, &LoadOptions::default()).unwrap_err().to_string();
        assert_err_at(&e, &obj, 6, "malformed OBJ");
    }
}

#[test]
fn standalone_obj_emissive_mtl() {
    let dir = tmpdir("ke");
    write(
        &dir,
        "s.mtl",
        "newmtl lamp\nKd 0 0 0\nKe 5 5 5\nnewmtl glass\nNi 1.33\nillum 7\nnewmtl grey\nKd 0.5 0.5 0.5\n",
    );
    let p = write(
        &dir,
        "s.obj",
        "mtllib s.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nusemtl lamp\nf 1 2 3\nusemtl glass\nf 1 3 4\nusemtl grey\nf 1 2 5\n",
    );
    let sc = load(&p, &LoadOptions::default()).unwrap();
    assert_eq!(sc.triangles.len(), 3);
    let al = area_lights(&sc);
    assert_eq!(al.len(), 1);
    assert_eq!(al[0].1, Rgb::splat(5.0));
    assert!(
        !sc.lights
            .iter()
            .any(|l| matches!(l, Light::Constant { .. }))
    );
    assert!(
        sc.materials
            .iter()
            .any(|m| matches!(m.bsdf, Bsdf::Dielectric { eta, .. } if (eta - 1.33).abs() < 1e-6))
    );
    // OBJ has no sides: opaque materials are two-sided, glass keeps its inside.
    for m in &sc.materials {
        let glass = matches!(m.bsdf, Bsdf::Dielectric { .. });
        assert_eq!(m.two_sided, !glass, "{}", m.name);
    }
}

/// A face of fewer than three vertices is an error at its line (tobj dropped it in silence);
/// a byte that is not UTF-8 in a comment (a Latin-1 exporter's `ü`) does not refuse the file.
#[test]
fn short_obj_faces_and_latin1_comments() {
    let dir = tmpdir("short-face");
    for (face, n) in [("f 1 2", 2), ("f 3", 1)] {
        let p = write(
            &dir,
            "s.obj",
            &format!("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n{face}\n"),
        );
        let e = load(&p, &LoadOptions::default()).unwrap_err().to_string();
        assert_err_at(&e, &p, 5, &format!("has {n}"));
    }
    let p = dir.join("latin1.obj");
    std::fs::write(
        &p,
        b"# Erstellt f\xfcr uns\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
    )
    .unwrap();
    assert_eq!(
        load(&p, &LoadOptions::default()).unwrap().triangles.len(),
        1
    );
}

/// A vertex-data or face line that tobj cannot parse is an error at its line (tobj said only
/// "normal parse error"), as is a file cut off in the middle of a line.
#[test]
fn unparsable_obj_lines_name_the_line() {
    let dir = tmpdir("obj-parse");
    for (tail, needle) in [
        ("vn 1 0\n", "`vn` needs 3 numbers: `vn 1 0`"),
        ("vn 1 x 0\n", "`vn` has a word that is not a number"),
        (
            "f 1/x 2 3\n",
            "corner `1/x` is not v, v/vt, v//vn or v/vt/vn",
        ),
        ("f 1/1/1/1 2 3\n", "corner `1/1/1/1` is not"),
        ("f /1 2 3\n", "corner `/1` is not"),
    ] {
        let p = write(
            &dir,
            "s.obj",
            &format!("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1 2 3\n{tail}"),
        );
        let e = load(&p, &LoadOptions::default()).unwrap_err().to_string();
        assert_err_at(&e, &p, 6, needle);
    }
    // Cut off where a number was being written, as a truncated download is.
    let p = write(
        &dir,
        "cut.obj",
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nvn 0.99216",
    );
    let e = load(&p, &LoadOptions::default()).unwrap_err().to_string();
    assert_err_at(&e, &p, 5, "`vn` needs 3 numbers: `vn 0.99216`");
}

/// Face corners that refer to texture coordinates or normals the file does not define are errors
/// at their line, in a standalone OBJ and in one that a Mitsuba file refers to (tobj dropped them
/// in silence where the file has none); a normal that is not finite is one where a face with an
/// area uses it, at its `vn` line. What exporters write stays valid: a face that refers to vertices
/// defined after it, and C's `vn nan nan nan` for the normal of a degenerate face.
#[test]
fn obj_references_past_the_file_and_nan_normals_name_the_line() {
    let dir = tmpdir("obj-refs");
    let head = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";
    for (name, body, line, needle) in [
        (
            "vt",
            "f 1/5 2/6 3/7\n",
            4,
            "face refers to texture coordinate 5, but the file defines none",
        ),
        (
            "vn",
            "f 1//5 2//6 3//7\n",
            4,
            "face refers to normal 5, but the file defines none",
        ),
        (
            "vn_past",
            "vn 0 0 1\nf 1//1 2//1 3//1\nf 1//1 2//2 3//1\n",
            6,
            "face refers to normal 2, but the file defines 1",
        ),
        (
            "vt_relative",
            "f 1/-1 2/-1 3/-1\n",
            4,
            "face refers to texture coordinate -1, but only 0 are defined before it",
        ),
        (
            "vn_nan",
            "vn nan 0 0\nf 1//1 2//1 3//1\n",
            4,
            "normal that is not finite: `vn nan 0 0`",
        ),
        // The NaN normal of a degenerate face (line 5) is not the one at fault.
        (
            "vn_inf",
            "v 2 0 0\nvn nan nan nan\nvn 0 inf 0\nf 1//1 2//1 4//1\nf 1//2 2//2 3//2\n",
            6,
            "`vn 0 inf 0`",
        ),
    ] {
        let obj = write(&dir, &format!("{name}.obj"), &format!("{head}{body}"));
        let e = load(&obj, &LoadOptions::default())
            .err()
            .unwrap_or_else(|| panic!("{name}: loaded"))
            .to_string();
        assert_err_at(&e, &obj, line, needle);
        let xml = write(
            &dir,
            &format!("{name}.xml"),
            &scene_xml(&format!(
                "<shape type=\"obj\"><string name=\"filename\" value=\"{name}.obj\"/></shape>"
            )),
        );
        let e = load(&xml, &LoadOptions::default())
            .err()
            .unwrap_or_else(|| panic!("{name} through Mitsuba: loaded"))
            .to_string();
        assert_err_at(&e, &obj, line, needle);
    }
    let forward = write(&dir, "forward.obj", &format!("f 1 2 3\n{head}"));
    assert_eq!(
        load(&forward, &LoadOptions::default())
            .unwrap()
            .triangles
            .len(),
        1
    );
    let degenerate = write(
        &dir,
        "degenerate.obj",
        &format!("{head}v 2 0 0\nvn nan nan nan\nvn 0 0 1\nf 1//1 2//1 4//1\nf 1//2 2//2 3//2\n"),
    );
    let sc = load(&degenerate, &LoadOptions::default()).unwrap();
    assert_eq!((sc.triangles.len(), sc.degenerate), (1, 1));
}

/// `map_d` (a mask image: its values, or its alpha where it has one) and `Tr` (1 − d) cut out
/// surfaces; a missing `map_d` file is an error naming it; the grey fallback of an OBJ without
/// MTL is two-sided like the MTL's opaque materials.
#[test]
fn obj_dissolve_maps_transparency_and_the_fallback_material() {
    let dir = tmpdir("map-d");
    image::GrayImage::from_pixel(2, 2, image::Luma([64u8]))
        .save(dir.join("mask.png"))
        .unwrap();
    image::RgbaImage::from_pixel(2, 2, image::Rgba([255, 255, 255, 0]))
        .save(dir.join("cut.png"))
        .unwrap();
    write(
        &dir,
        "m.mtl",
        "newmtl grey\nKd 0.5 0.5 0.5\nmap_d mask.png\nnewmtl cut\nKd 1 1 1\nmap_d cut.png\n\
         newmtl tr\nKd 1 1 1\nTr 0.75\n",
    );
    let p = write(
        &dir,
        "s.obj",
        "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0.5 0.5\nusemtl grey\nf 1/1 2/1 3/1\n\
         usemtl cut\nf 1/1 3/1 2/1\nusemtl tr\nf 2/1 1/1 3/1\n",
    );
    let sc = load(&p, &LoadOptions::default()).unwrap();
    let opacity = |name: &str| {
        let m = sc.materials.iter().find(|m| m.name == name).unwrap();
        m.opacity(&sc.images, Vec2::new(0.5, 0.5))
    };
    assert!(
        (opacity("grey") - 64.0 / 255.0).abs() < 1e-3,
        "{}",
        opacity("grey")
    );
    assert_eq!(opacity("cut"), 0.0);
    assert!((opacity("tr") - 0.25).abs() < 1e-6);
    // MeshLab's `Tr 1` (opacity) alone keeps the surface, with a warning; an RGBA mask keeps
    // its alpha under a `d` below 1; a map_d that is the colour texture without alpha is no mask.
    image::RgbImage::from_pixel(2, 2, image::Rgb([10, 20, 30]))
        .save(dir.join("colour.png"))
        .unwrap();
    write(
        &dir,
        "m.mtl",
        "newmtl grey\nKd 1 1 1\nTr 1.000000\nNi 1.5\nnewmtl cut\nd 0.5\nmap_d cut.png\n\
         newmtl tr\nmap_Kd colour.png\nmap_d colour.png\n",
    );
    let sc = load(&p, &LoadOptions::default()).unwrap();
    let opacity = |name: &str| {
        let m = sc.materials.iter().find(|m| m.name == name).unwrap();
        assert!(
            !matches!(m.bsdf, Bsdf::Dielectric { .. }),
            "{name} became glass"
        );
        m.opacity(&sc.images, Vec2::new(0.5, 0.5))
    };
    assert_eq!(opacity("grey"), 1.0);
    assert_eq!(opacity("cut"), 0.0);
    assert_eq!(opacity("tr"), 1.0);
    for needle in [
        "`Tr 1` without `d`",
        "d 0.5 is ignored",
        "names the colour texture",
    ] {
        assert!(
            sc.warnings.iter().any(|w| w.contains(needle)),
            "{needle}: {:?}",
            sc.warnings
        );
    }
    write(
        &dir,
        "m.mtl",
        "newmtl grey\nKd 0.5 0.5 0.5\nmap_d gone.png\n",
    );
    let e = load(&p, &LoadOptions::default()).unwrap_err().to_string();
    assert!(
        e.contains("map_d") && e.contains("gone.png") && e.contains("m.mtl"),
        "{e}"
    );
    let bare = write(&dir, "bare.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n");
    let sc = load(&bare, &LoadOptions::default()).unwrap();
    assert!(sc.materials.iter().all(|m| m.two_sided));
}

/// NaN, infinite or negative MTL colours are errors naming the MTL file, the material and the key:
/// a `Ke nan` used to be dropped and the lamp replaced by a white background.
#[test]
fn invalid_mtl_colours_are_errors() {
    for (line, key) in [
        ("Ke nan 10 10", "Ke"),
        ("Ke -1 -1 -1", "Ke"),
        ("Kd -5 -5 -5", "Kd"),
    ] {
        let dir = tmpdir(&format!("badmtl-{key}-{}", line.len()));
        let mtl = write(&dir, "s.mtl", &format!("newmtl lamp\n{line}\n"));
        let p = write(
            &dir,
            "s.obj",
            "mtllib s.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nusemtl lamp\nf 1 2 3\n",
        );
        let e = load(&p, &LoadOptions::default())
            .err()
            .unwrap_or_else(|| panic!("{line}: loaded"))
            .to_string();
        assert!(
            e.contains(&mtl.display().to_string()) && e.contains("'lamp'") && e.contains(key),
            "{line}: {e}"
        );
    }
}

/// Values no surface or light can have are errors naming the material and the bsdf's line;
/// fractions above 1 (a blend weight, a mask's opacity) too, which were clamped in silence.
#[test]
fn negative_reflectance_fails_validation() {
    for (bsdf, what) in [
        (
            r#"<bsdf type="diffuse" id="paint"><rgb name="reflectance" value="-5"/></bsdf>"#,
            "reflectance",
        ),
        (
            r#"<bsdf type="blendbsdf" id="paint"><float name="weight" value="2"/><bsdf type="diffuse"/><bsdf type="conductor"/></bsdf>"#,
            "blend weight",
        ),
        (
            r#"<bsdf type="mask" id="paint"><float name="opacity" value="5"/><bsdf type="diffuse"/></bsdf>"#,
            "mask opacity",
        ),
        (
            r#"<bsdf type="mask" id="paint"><float name="opacity" value="-1"/><bsdf type="diffuse"/></bsdf>"#,
            "mask opacity",
        ),
    ] {
        let (e, p) = load_err(
            "negrefl",
            &scene_xml(&format!(r#"<shape type="rectangle">{bsdf}</shape>"#)),
            &[],
        );
        assert!(e.contains("'paint'"), "{e}");
        assert_err_at(&e, &p, 3, what);
    }
}

// ---------------------------------------------------------------------------------------------
// Against Mitsuba's reference

/// Cornell box (Bitterli), path-traced at 128×128 with 256 spp, against Mitsuba 3's 16384-spp
/// reference. Mitsuba itself at 256 spp scores relMSE 0.00035 against it (references/README.md);
/// ours measured 0.000352–0.000366 over seeds 1–4 (mean ratio 0.9999–1.0007), i.e. the same noise.
/// The bound 0.0006 (1.7× Mitsuba's own figure) leaves room for seed spread while a uniform 2 %
/// brightness bias (≈ +0.0003 on this mostly lit image) or any geometric / camera / filter error
/// (≫ 0.001) fails; the mean ratio bounds bias directly at 1 %.
#[test]
fn cornell_bitterli_matches_mitsuba_reference() {
    let Some(m) = path_traced_against_reference(
        "cornell-box-bitterli/scene.xml",
        "cornell-box-bitterli",
        (128, 128),
        256,
    ) else {
        return;
    };
    assert!(
        (m.mean_ratio - 1.0).abs() < 0.01,
        "mean ratio {}",
        m.mean_ratio
    );
    assert!(m.relmse < 0.0006, "relMSE {}", m.relmse);
}

/// The living room (Bitterli's grey-white, `scene-path.xml`), path-traced at 256×144 with 64 spp
/// against Mitsuba 3's 4096-spp reference. Mitsuba itself scores 0.0381 at 256 spp, so about
/// 0.15 at 64; ours measured 0.137 and 0.141 (seeds 1 and 7), mean ratio 0.9994 and 0.9988. Noise
/// dominates the relMSE at this sample count, so the mean carries the check: 1.5 %.
#[test]
fn living_room_matches_mitsuba_reference() {
    let Some(m) = path_traced_against_reference(
        "living-room-grey-white/scene-path.xml",
        "living-room",
        (256, 144),
        64,
    ) else {
        return;
    };
    assert!(
        (m.mean_ratio - 1.0).abs() < 0.015,
        "mean ratio {}",
        m.mean_ratio
    );
    assert!(m.relmse < 0.2, "relMSE {}", m.relmse);
}

/// Path-traces `scene` (under ../shared/scenes) at the reference's size with `spp` samples
/// (`MR_TEST_SPP`, `MR_TEST_SEED` override; `MR_TEST_WRITE` keeps the image) and compares it
/// with `references/{reference}.exr`; `None` where the shared data is missing.
fn path_traced_against_reference(
    scene: &str,
    reference: &str,
    (w, h): (u32, u32),
    spp: u32,
) -> Option<microrender::compare::Metrics> {
    let sh = shared()?;
    let reference = sh.join(format!("references/{reference}.exr"));
    if !reference.is_file() {
        // The scenes are there but this reference is not: as missing as ../shared itself.
        if std::env::var("MICRORENDER_REQUIRE_SHARED").as_deref() == Ok("1") {
            panic!(
                "{} is missing and MICRORENDER_REQUIRE_SHARED=1",
                reference.display()
            );
        }
        eprintln!("note: no reference image; skipping");
        return None;
    }
    let mut sc = load(
        &sh.join("scenes").join(scene),
        &defines(&[("integrator", "path")]),
    )
    .unwrap();
    sc.film.width = w;
    sc.film.height = h;
    // The references' depth (references/README.md).
    sc.integrator.max_depth = 65;
    let spp: u32 = std::env::var("MR_TEST_SPP")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(spp);
    let accel = Accel::build(&sc);
    let ctx = SceneContext::new(&sc, &accel);
    let settings = PathSettings {
        max_depth: sc.integrator.max_depth,
        rr_depth: sc.integrator.rr_depth,
        ..Default::default()
    };
    let cam = &sc.camera;
    let seed: u64 = std::env::var("MR_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let out = microrender::render::render(w, h, sc.film.filter, spp, seed, true, |p, rng| {
        let ray = cam.generate_ray(p, w, h, rng.next_2d());
        radiance(&ctx, &settings, ray, rng)
    });
    let img = out.film.pixels();
    let (rw, rh, r) = microrender::film::read_image(&reference).unwrap();
    assert_eq!((rw, rh), (w, h));
    let m = microrender::compare::metrics(&r, &img);
    eprintln!(
        "{scene} {spp} spp: relMSE {:.6}  mean ratio {:.4}",
        m.relmse, m.mean_ratio
    );
    if let Ok(p) = std::env::var("MR_TEST_WRITE") {
        microrender::film::write_image(Path::new(&p), w, h, &img).unwrap();
    }
    assert_eq!(m.non_finite, 0);
    Some(m)
}

/// A path integrator's parameters reach the path tracer, Mitsuba's `hide_emitters` included.
#[test]
fn path_integrator_parameters_are_taken() {
    let xml = scene_xml(
        "<integrator type=\"path\"><integer name=\"max_depth\" value=\"4\"/>\
         <boolean name=\"hide_emitters\" value=\"true\"/></integrator>\
         <shape type=\"sphere\"/>",
    );
    let sc = load_ok("path-params", &xml, &[]);
    assert_eq!(sc.integrator.kind.as_deref(), Some("path"));
    assert_eq!(sc.integrator.max_depth, 4);
    let mut p = microrender::params::Params::defaults("path").unwrap();
    p.set_all(&sc.integrator.params, "scene")
        .expect("the path tracer takes every parameter of Mitsuba's path integrator");
    assert!(p.get_bool("hide_emitters"));
}

/// A coating over a diffuse base becomes plastic with the coat's IOR and roughness; over any
/// other base it falls back to the base, with a warning either way.
#[test]
fn coatings_over_diffuse_become_plastic() {
    let xml = scene_xml(
        "<bsdf type=\"coating\" id=\"smooth\"><float name=\"int_ior\" value=\"1.6\"/>\
           <bsdf type=\"diffuse\"><rgb name=\"reflectance\" value=\"0.2, 0.4, 0.6\"/></bsdf></bsdf>\
         <bsdf type=\"roughcoating\" id=\"rough\"><float name=\"alpha\" value=\"0.2\"/>\
           <bsdf type=\"diffuse\"/></bsdf>\
         <bsdf type=\"coating\" id=\"metal\"><bsdf type=\"conductor\"/></bsdf>\
         <shape type=\"sphere\"><ref id=\"smooth\"/></shape>\
         <shape type=\"sphere\"><ref id=\"rough\"/><point name=\"center\" x=\"3\" y=\"0\" z=\"0\"/></shape>\
         <shape type=\"sphere\"><ref id=\"metal\"/><point name=\"center\" x=\"6\" y=\"0\" z=\"0\"/></shape>",
    );
    let sc = load_ok("coatings", &xml, &[]);
    let by_name = |n: &str| &sc.materials.iter().find(|m| m.name == n).unwrap().bsdf;
    match by_name("smooth") {
        Bsdf::Plastic {
            diffuse: Tex::Const(c),
            eta,
            alpha,
            ..
        } => {
            assert_eq!(*c, Rgb::new(0.2, 0.4, 0.6));
            assert!((eta - 1.6 / 1.000277).abs() < 1e-5 && *alpha == 0.0);
        }
        b => panic!("smooth coating: {b:?}"),
    }
    assert!(matches!(by_name("rough"), Bsdf::Plastic { alpha, .. } if (alpha - 0.2).abs() < 1e-6));
    assert!(!matches!(by_name("metal"), Bsdf::Plastic { .. }));
    assert!(
        sc.warnings
            .iter()
            .any(|w| w.contains("rendered as plastic"))
    );
    assert!(
        sc.warnings
            .iter()
            .any(|w| w.contains("using its nested bsdf"))
    );
}

fn write_png(dir: &Path, name: &str, rgb: [u8; 3]) {
    let img = image::RgbImage::from_raw(2, 2, rgb.repeat(4)).unwrap();
    img.save(dir.join(name)).unwrap();
}

/// Mitsuba's `normalmap` and `bumpmap` and MTL's `norm`, `bump` and `map_Bump` become the
/// material's normal detail: heights in scene units for Mitsuba, in texels for MTL, whose unit is
/// open; a bluish `map_Bump` (as Blender writes normal maps) is read as a normal map.
#[test]
fn normal_and_bump_maps_load_from_mitsuba_and_mtl() {
    use microrender::material::NormalDetail;
    let dir = tmpdir("normalmaps");
    write_png(&dir, "n.png", [204, 128, 230]);
    write_png(&dir, "h.png", [100, 100, 100]);
    write_png(&dir, "n2.png", [140, 120, 240]);
    let quad = "<shape type=\"rectangle\">";
    let p = write(
        &dir,
        "scene.xml",
        &scene_xml(&format!(
            "{quad}<bsdf type=\"normalmap\"><texture name=\"normalmap\" type=\"bitmap\">\
             <boolean name=\"raw\" value=\"true\"/><string name=\"filename\" value=\"n.png\"/></texture>\
             <bsdf type=\"diffuse\"/></bsdf></shape>\
             {quad}<bsdf type=\"bumpmap\"><texture type=\"bitmap\"><string name=\"filename\" value=\"h.png\"/>\
             <boolean name=\"raw\" value=\"true\"/></texture><float name=\"scale\" value=\"0.5\"/>\
             <bsdf type=\"diffuse\"/></bsdf></shape>"
        )),
    );
    let sc = load(&p, &LoadOptions::default()).unwrap();
    let details: Vec<_> = sc
        .materials
        .iter()
        .filter_map(|m| m.normal_detail)
        .collect();
    assert!(
        matches!(
            details[..],
            [
                NormalDetail::NormalMap { scale: 1.0, .. },
                NormalDetail::Bump {
                    scale: 0.5,
                    in_texels: false,
                    ..
                }
            ]
        ),
        "{details:?}"
    );
    let NormalDetail::NormalMap { image, .. } = details[0] else {
        unreachable!()
    };
    // raw: no sRGB curve.
    assert!((sc.images[image as usize].rgb[0].x - 0.8).abs() < 1e-6);
    write(
        &dir,
        "s.mtl",
        "newmtl a\nnorm n.png\nnewmtl b\nbump -bm 0.5 h.png\nnewmtl c\nmap_Bump -bm 2 n2.png\n\
         newmtl d\nnorm n.png\n",
    );
    let obj = write(
        &dir,
        "s.obj",
        "mtllib s.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 1 1\n\
         usemtl a\nf 1/1 2/2 3/3\nusemtl b\nf 1/1 3/3 2/2\nusemtl c\nf 2/2 1/1 3/3\n\
         usemtl d\nf 3 2 1\n",
    );
    let sc = load(&obj, &LoadOptions::default()).unwrap();
    let details: Vec<_> = sc.materials.iter().map(|m| m.normal_detail).collect();
    assert!(
        matches!(
            details[..],
            [
                Some(NormalDetail::NormalMap { scale: 1.0, .. }),
                Some(NormalDetail::Bump {
                    scale: 0.5,
                    in_texels: true,
                    ..
                }),
                Some(NormalDetail::NormalMap { scale: 2.0, .. }),
                Some(NormalDetail::NormalMap { .. })
            ]
        ),
        "{details:?}"
    );
    // Normal maps with UVs get MikkTSpace frames; heights and UV-less faces do not.
    let with_tangents: Vec<bool> = (0..4)
        .map(|m| {
            sc.triangles
                .iter()
                .filter(|t| t.material == m)
                .all(|t| t.flags & microrender::scene::TRI_TANGENT != 0)
        })
        .collect();
    assert_eq!(with_tangents, [true, false, true, false]);
    // Material d's face has no UVs: its map cannot apply.
    let no_uv: Vec<_> = sc
        .warnings
        .iter()
        .filter(|w| w.contains("no UVs"))
        .collect();
    assert!(
        no_uv.len() == 1 && no_uv[0].contains("'d'"),
        "{:?}",
        sc.warnings
    );
}

/// `principled` maps onto the metallic–roughness BSDFs (its values are checked against
/// Mitsuba's own in tests/materials.rs); bad parameters are errors at their line, unsupported
/// lobes warnings.
#[test]
fn principled_parameters() {
    let shape = |params: &str| {
        scene_xml(&format!(
            "<shape type=\"rectangle\"><bsdf type=\"principled\">\n{params}\n</bsdf></shape>"
        ))
    };
    let sc = load_ok(
        "principled-ok",
        &shape(
            r#"<rgb name="base_color" value="0.8,0.5,0.2"/><float name="metallic" value="0.25"/>
               <float name="specular" value="0.5"/><float name="sheen" value="0.3"/>
               <float name="clearcoat" value="0"/>"#,
        ),
        &[],
    );
    let Bsdf::Blend { a, weight, .. } = &sc.materials[sc.triangles[0].material as usize].bsdf
    else {
        panic!("metallic 0.25 blends a metal in")
    };
    assert_eq!(*weight, Tex::Const(Rgb::splat(0.25)));
    // specular 0.5 is F0 = 0.04: IOR 1.5.
    assert!(matches!(**a, Bsdf::Plastic { eta, alpha, .. }
        if (eta - 1.5).abs() < 1e-5 && (alpha - 0.25).abs() < 1e-6));
    assert!(
        sc.warnings
            .iter()
            .any(|w| w.contains("'sheen' is not supported"))
    );
    assert!(!sc.warnings.iter().any(|w| w.contains("clearcoat")));
    for (name, params, needle) in [
        (
            "both-iors",
            r#"<float name="eta" value="1.4"/><float name="specular" value="0.5"/>"#,
            "not both",
        ),
        (
            "spec-trans",
            r#"<float name="spec_trans" value="1.5"/>"#,
            "spec_trans",
        ),
        (
            "roughness",
            r#"<float name="roughness" value="-0.1"/>"#,
            "roughness",
        ),
        (
            "eta",
            r#"<float name="eta" value="0.8"/>"#,
            "'eta' 0.8 must be at least 1",
        ),
    ] {
        let (msg, file) = load_err(name, &shape(params), &[]);
        assert_err_at(&msg, &file, 4, needle);
    }
}

/// MTL's PBR extension: `Pr`/`Pm` make the metallic–roughness surface (a metal here), `Pc` four
/// times the coat's weight as Blender writes it, `Ps` warned of; a `Pr` outside 0…1 or a `Pc`
/// above 4 is an error naming its line.
#[test]
fn mtl_pbr_extension_makes_metals_and_coats() {
    let p = obj_with_mtl(
        "pbr",
        "",
        "newmtl A\nKd 0.9 0.6 0.3\nKs 0.5 0.5 0.5\nPr 0.4\nPm 1\nPc 2\nPcr 0.2\nPs 0.3\nKe 1 1 1\n",
    );
    let sc = load(&p, &LoadOptions::default()).unwrap();
    match &sc.materials[0].bsdf {
        Bsdf::Coated {
            base,
            weight,
            alpha,
            ..
        } => {
            assert_eq!(*weight, 0.5);
            assert!((alpha - 0.04).abs() < 1e-6);
            assert!(
                matches!(**base, Bsdf::Conductor { alpha, schlick_f0: Some(f0), multiscatter: true, .. }
                    if (alpha - 0.16).abs() < 1e-6 && f0 == Rgb::new(0.9, 0.6, 0.3)),
                "{base:?}"
            );
        }
        other => panic!("{other:?}"),
    }
    assert!(
        sc.warnings.iter().any(|w| w.contains("Ps is not rendered")),
        "{:?}",
        sc.warnings
    );
    // A roughness map replaces `Pr` (Blender writes the unlinked value beside it) and is
    // averaged as α = r²: texels 0 and 1 give α ½, not (½·Pr)². A metalness map alone makes
    // the surface PBR.
    let p = obj_with_mtl(
        "pbr_maps",
        "",
        "newmtl A\nKd 0.5 0.5 0.5\nPr 0.5\nmap_Pr rough.png\nKe 1 1 1\n",
    );
    let mut rough = image::GrayImage::new(2, 1);
    rough.put_pixel(1, 0, image::Luma([255u8]));
    rough.save(p.with_file_name("rough.png")).unwrap();
    image::GrayImage::from_pixel(1, 1, image::Luma([255u8]))
        .save(p.with_file_name("metal.png"))
        .unwrap();
    let sc = load(&p, &LoadOptions::default()).unwrap();
    assert!(
        matches!(sc.materials[0].bsdf, Bsdf::Plastic { alpha, .. } if (alpha - 0.5).abs() < 1e-6),
        "{:?}",
        sc.materials[0].bsdf
    );
    std::fs::write(
        p.with_file_name("m.mtl"),
        "newmtl A\nKd 0.5 0.5 0.5\nmap_Pm metal.png\nKe 1 1 1\n",
    )
    .unwrap();
    let sc = load(&p, &LoadOptions::default()).unwrap();
    assert!(
        matches!(sc.materials[0].bsdf, Bsdf::Conductor { .. }),
        "{:?}",
        sc.materials[0].bsdf
    );
    for (case, mtl, line, needle) in [
        (
            "pr",
            "newmtl A\nKd 1 1 1\nPr 1.5\n",
            3,
            "Pr 1.5 must be a number in 0…1",
        ),
        (
            "pc",
            "newmtl A\nKd 1 1 1\nPm 0\nPc 5\n",
            4,
            "Pc 5 must be a number in 0…4",
        ),
    ] {
        let p = obj_with_mtl(case, "", mtl);
        let e = load(&p, &LoadOptions::default()).unwrap_err().to_string();
        assert_err_at(&e, &p.with_file_name("m.mtl"), line, needle);
    }
}
