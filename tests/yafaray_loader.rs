//! YafaRay loader: the real v3 and v4 test scenes, unit conversions checked against hand-derived
//! values, and one test per class of malformed input.

use microrender::accel::Accel;
use microrender::camera::{FovAxis, Projection};
use microrender::integrator::SceneContext;
use microrender::integrator::path::{PathSettings, radiance};
use microrender::light::Light;
use microrender::material::Bsdf;
use microrender::math::{PI, Rgb, Vec3};
use microrender::params::Params;
use microrender::scene::Scene;
use microrender::scene::load::{LoadOptions, load, yafaray};
use microrender::{Error, compare, film, render};
use std::path::{Path, PathBuf};

fn shared(rel: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared")
        .join(rel);
    if p.exists() {
        Some(p)
    } else if std::env::var("MICRORENDER_REQUIRE_SHARED").as_deref() == Ok("1") {
        panic!("shared data {} is missing", p.display());
    } else {
        eprintln!("note: {} not found; test skipped", p.display());
        None
    }
}

fn load_str(text: &str) -> microrender::Result<Scene> {
    let s = yafaray::load_str(Path::new("/nonexistent/inline.xml"), text)?;
    s.validate()?;
    Ok(s)
}

/// Message and line of a scene error (panics on other errors).
fn scene_err(r: microrender::Result<Scene>) -> (String, Option<u32>) {
    match r {
        Err(Error::Scene { msg, line, .. }) => (msg, line),
        Err(e) => panic!("expected a scene error, got {e}"),
        Ok(_) => panic!("expected an error, the scene loaded"),
    }
}

fn render_path(sc: &Scene, spp: u32, max_depth: i32) -> Vec<Rgb> {
    let accel = Accel::build(sc);
    let ctx = SceneContext::new(sc, &accel);
    let settings = PathSettings {
        max_depth,
        rr_depth: 5,
        ..Default::default()
    };
    let (w, h) = (sc.film.width, sc.film.height);
    let r = render::render(w, h, sc.film.filter, spp, 7, true, |p, rng| {
        let ray = sc.camera.generate_ray(p, w, h, rng.next_2d());
        radiance(&ctx, &settings, ray, rng)
    });
    r.film.pixels()
}

const V3_HEAD: &str = r#"<scene type="triangle">
<material name="m"><type sval="shinydiffusemat"/><color r="0.5" g="0.5" b="0.5"/></material>
<camera name="cam"><type sval="perspective"/><from x="0" y="-5" z="1"/><to x="0" y="0" z="0"/>
  <up x="0" y="-5" z="2"/><focal fval="1"/><resx ival="32"/><resy ival="24"/></camera>
"#;
const V3_QUAD: &str = r#"<mesh id="1" vertices="4" faces="2" has_orco="false" has_uv="false" type="0">
<p x="-1" y="-1" z="0"/><p x="1" y="-1" z="0"/><p x="1" y="1" z="0"/><p x="-1" y="1" z="0"/>
<set_material sval="m"/><f a="0" b="1" c="2"/><f a="0" b="2" c="3"/></mesh>
"#;
const V3_LIGHT: &str = r#"<light name="l"><type sval="pointlight"/><from x="0" y="0" z="3"/>
  <color r="1" g="1" b="1"/><power fval="2"/></light>
"#;

fn v3(body: &str) -> String {
    format!("{V3_HEAD}{body}</scene>")
}

#[test]
fn test01_v3_loads_with_its_camera_textures_and_light() {
    let Some(p) = shared("scenes/yafaray-test01-v3/test01.xml") else {
        return;
    };
    let sc = load(&p, &LoadOptions::default()).unwrap();
    // 6 cubes of 12 triangles and a plane of 2.
    assert_eq!(sc.triangles.len(), 6 * 12 + 2);
    assert_eq!(sc.lights.len(), 1);
    match sc.lights[0] {
        Light::Point { pos, intensity } => {
            assert!((pos - Vec3::new(5.27648, -4.88993, 8.89514)).length() < 1e-4);
            // π · colour · power
            assert!((intensity - Rgb::splat(PI * 72.0)).length() < 1e-3);
        }
        ref l => panic!("expected a point light, got {l:?}"),
    }
    assert_eq!((sc.film.width, sc.film.height), (480, 270));
    match sc.camera.projection {
        Projection::Perspective { fov, fov_axis } => {
            assert_eq!(fov_axis, FovAxis::X);
            let expect = 2.0 * (0.5f32 / 1.09375).atan().to_degrees();
            assert!((fov - expect).abs() < 1e-3, "fov {fov}");
        }
        p => panic!("unexpected projection {p:?}"),
    }
    let o = sc.camera.to_world.w_axis.truncate();
    assert!((o - Vec3::new(8.64791, -7.22615, 8.1295)).length() < 1e-4);
    // Six image textures, one per file format; re-baked by their layer node: the three with an
    // alpha channel (PNG, TGA, TIFF: alpha is the layer's stencil) and the two with colfac 0.95.
    assert_eq!(sc.images.len(), 6 + 5);
    let textured = sc
        .materials
        .iter()
        .filter(|m| {
            matches!(
                m.bsdf,
                Bsdf::Diffuse {
                    reflectance: microrender::texture::Tex::Image { .. }
                }
            )
        })
        .count();
    assert_eq!(textured, 6);
    // Constant background without ibl: seen, not lighting.
    assert!(matches!(sc.backdrop, Some(Light::Constant { .. })));
    assert_eq!(sc.integrator.kind.as_deref(), Some("path"));
    assert_eq!(sc.integrator.max_depth, 2);
    assert_eq!(sc.spp, 1);
    // `directlighting`'s YafaRay parameters (AO_color, …) are translated, not handed to the path
    // tracer, which would refuse them.
    let mut p = Params::defaults("path").unwrap();
    p.set_all(&sc.integrator.params, "scene")
        .expect("the path tracer takes the scene's integrator parameters");
}

#[test]
fn test02_v4_loads_instances_and_photon_settings() {
    let Some(p) = shared("scenes/yafaray-test02-v4/test02.xml") else {
        return;
    };
    let sc = load(&p, &LoadOptions::default()).unwrap();
    // Sphere light mesh 2208 triangles, plane 2; the sphere (448 quads + 64 triangles = 960
    // triangles) is drawn itself and by 405 instances, the base-object cube (12) by 405 instances.
    let expect = 2208 + 2 + 960 * 406 + 12 * 405;
    assert_eq!(sc.triangles.len(), expect);
    // The sphere light's mesh is the emitter; the darksky background lights too.
    let area = sc
        .lights
        .iter()
        .filter(|l| matches!(l, Light::Area { .. }))
        .count();
    assert!(area > 2000 && area <= 2208, "{area} area lights");
    assert!(sc.lights.iter().any(|l| matches!(l, Light::Env(_))));
    assert_eq!((sc.film.width, sc.film.height), (250, 250));
    assert_eq!(sc.integrator.kind.as_deref(), Some("photon"));
    let mut pp = Params::defaults("photon").unwrap();
    pp.set_all(&sc.integrator.params, "scene")
        .expect("the photon integrator takes the scene's YafaRay parameters");
    let param = |n: &str| {
        sc.integrator
            .params
            .iter()
            .find(|(k, _)| k == n)
            .map(|(_, v)| v.as_str())
    };
    assert_eq!(param("caustic_radius"), Some("1"));
    assert_eq!(param("diffuse"), Some("false"));
    assert_eq!(param("fg_samples"), Some("16"));
    // `type` chose the integrator; it is not one of its parameters (no "not implemented").
    assert_eq!(param("type"), None);
    assert!(
        !pp.warnings.iter().any(|w| w.contains("'type'")),
        "{:?}",
        pp.warnings
    );
    // A v4 file keeps v4's defaults: no caustic map unless asked for.
    assert_eq!(param("caustics"), None);
    assert!(!pp.get_bool("caustics"));
    assert!(
        sc.materials
            .iter()
            .any(|m| matches!(m.bsdf, Bsdf::Dielectric { .. }))
    );
    assert!(
        sc.materials
            .iter()
            .any(|m| matches!(m.bsdf, Bsdf::Plastic { .. }))
    );
}

#[test]
fn test01_render_resembles_yafaray() {
    let Some(p) = shared("scenes/yafaray-test01-v3/test01.xml") else {
        return;
    };
    let reference = p.with_file_name("test01 - expected render result.png");
    let mut sc = load(&p, &LoadOptions::default()).unwrap();
    let (w, h) = (sc.film.width, sc.film.height);
    let (rw, rh, rpx) = film::read_image(&reference).unwrap();
    assert_eq!(rw, w);
    // YafaRay's image carries a 70-pixel banner above the render.
    let top = (rh - h) as usize;
    let rpx = &rpx[top * w as usize..];
    sc.spp = 16;
    let px = render_path(&sc, sc.spp, sc.integrator.max_depth);
    let m = compare::metrics(rpx, &px);
    eprintln!(
        "test01 vs YafaRay: relMSE {:.4}, mean ratio {:.3}",
        m.relmse, m.mean_ratio
    );
    // Measured (seeded, 16 spp): relMSE 0.0097, mean ratio 1.011. The bounds leave room for the
    // 16-spp noise of another sampler or seed (relMSE), and catch a few % of lost or added light.
    assert!(m.relmse < 0.03, "relMSE {}", m.relmse);
    assert!(
        (m.mean_ratio - 1.0).abs() < 0.04,
        "mean ratio {}",
        m.mean_ratio
    );
}

/// Irradiance check of the unit conversion: a point light of colour·power P at height 3 above a
/// Lambert quad of albedo 0.5 gives radiance ρ/π · πP/9 = ρP/9 straight below it, as YafaRay's
/// estimator `ρ · P / d²` does.
#[test]
fn pointlight_radiance_matches_yafaray_estimator() {
    let text = v3(&format!(
        "{V3_QUAD}{V3_LIGHT}<camera name=\"top\"><type sval=\"orthographic\"/><from x=\"0\" y=\"0\" z=\"2\"/>\
         <to x=\"0\" y=\"0\" z=\"0\"/><up x=\"0\" y=\"1\" z=\"2\"/><scale fval=\"0.02\"/><resx ival=\"4\"/><resy ival=\"4\"/></camera>\
         <render><camera_name sval=\"top\"/><width ival=\"4\"/><height ival=\"4\"/></render>"
    ));
    let sc = load_str(&text).unwrap();
    let px = render_path(&sc, 64, 2);
    let mean = px.iter().copied().sum::<Rgb>() / px.len() as f32;
    let expect = 0.5 * 2.0 / 9.0;
    assert!(
        (mean.x - expect).abs() < 0.01 * expect,
        "{} vs {expect}",
        mean.x
    );
}

#[test]
fn arealight_is_a_one_sided_quad_of_pi_color_power() {
    let text = v3(&format!(
        "{V3_QUAD}<light name=\"a\"><type sval=\"arealight\"/><corner x=\"0\" y=\"0\" z=\"2\"/>\
         <point1 x=\"0\" y=\"1\" z=\"2\"/><point2 x=\"1\" y=\"0\" z=\"2\"/><color r=\"1\" g=\"0.5\" b=\"0.25\"/>\
         <power fval=\"3\"/></light>"
    ));
    let sc = load_str(&text).unwrap();
    let areas: Vec<_> = sc
        .lights
        .iter()
        .filter_map(|l| match l {
            Light::Area {
                tri,
                radiance,
                two_sided,
            } => Some((*tri, *radiance, *two_sided)),
            _ => None,
        })
        .collect();
    assert_eq!(areas.len(), 2);
    for (t, rad, two) in areas {
        assert!(!two);
        assert!((rad - Rgb::new(1.0, 0.5, 0.25) * 3.0 * PI).length() < 1e-4);
        // (point1 − corner) × (point2 − corner) = (0,1,0) × (1,0,0) = −z: it shines down.
        assert!((sc.tri_normal(t) - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-5);
    }
}

#[test]
fn v4_quads_instances_and_film_camera() {
    let text = r#"<yafaray_container format_version="4.0.0"><scene>
      <material name="m"><type sval="shinydiffusemat"/></material>
      <material name="lamp"><type sval="light_mat"/><power fval="5"/><double_sided bval="true"/></material>
      <object><parameters name="Q"><type sval="mesh"/><is_base_object bval="true"/></parameters>
        <p x="0" y="0" z="0"/><p x="1" y="0" z="0"/><p x="1" y="1" z="0"/><p x="0" y="1" z="0"/>
        <material_ref sval="m"/><f a="0" b="1" c="2" d="3"/></object>
      <object><parameters name="L"><type sval="mesh"/></parameters>
        <p x="0" y="0" z="3"/><p x="1" y="0" z="3"/><p x="0" y="1" z="3"/>
        <material_ref sval="lamp"/><f a="0" b="1" c="2"/></object>
      <instance><object_ref name="Q"/><matrix m00="1" m01="0" m02="0" m03="5" m10="0" m11="1" m12="0" m13="0" m20="0" m21="0" m22="1" m23="0" m30="0" m31="0" m32="0" m33="1"/></instance>
      <instance><instance_ref id="0"/><matrix m00="2" m01="0" m02="0" m03="0" m10="0" m11="2" m12="0" m13="0" m20="0" m21="0" m22="2" m23="0" m30="0" m31="0" m32="0" m33="1"/></instance>
    </scene>
    <surface_integrator><parameters name="si"><type sval="pathtracing"/><bounces ival="4"/></parameters></surface_integrator>
    <film><parameters name="f"><width ival="40"/><height ival="20"/><AA_minsamples ival="4"/><AA_passes ival="3"/><AA_inc_samples ival="2"/><filter_type sval="box"/></parameters>
      <camera><type sval="orthographic"/><from x="0" y="0" z="10"/><to x="0" y="0" z="0"/><up x="0" y="1" z="10"/><scale fval="8"/></camera>
      <output name="o"><image_path sval="x.tga"/></output></film>
    </yafaray_container>"#;
    let sc = load_str(text).unwrap();
    // Base object hidden; two instances of its quad (one direct, one via instance_ref) + light.
    assert_eq!(sc.triangles.len(), 2 + 2 + 1);
    let xs: Vec<f32> = sc.positions.iter().map(|p| p.x).collect();
    assert!(xs.iter().any(|&x| (x - 6.0).abs() < 1e-5)); // 1 + 5
    assert!(xs.iter().any(|&x| (x - 12.0).abs() < 1e-5)); // 2 · (1 + 5)
    assert_eq!(sc.lights.len(), 1);
    assert!(
        matches!(sc.lights[0], Light::Area { two_sided: true, radiance, .. } if (radiance - Rgb::splat(5.0)).length() < 1e-5)
    );
    assert_eq!((sc.film.width, sc.film.height), (40, 20));
    assert_eq!(sc.spp, 4 + 2 * 2);
    assert_eq!(sc.film.filter, microrender::scene::Filter::Box);
    assert_eq!(sc.integrator.max_depth, 6);
    assert!(
        matches!(sc.camera.projection, Projection::Orthographic { half_height } if (half_height - 2.0).abs() < 1e-5)
    );
}

#[test]
fn smoothing_and_materials_map_as_documented() {
    let text = v3(&format!(
        "{V3_LIGHT}<material name=\"g\"><type sval=\"glossy\"/><exponent fval=\"98\"/><diffuse_reflect fval=\"0.5\"/>\
           <diffuse_color r=\"1\" g=\"0\" b=\"0\"/></material>\
         <material name=\"glass\"><type sval=\"rough_glass\"/><IOR fval=\"1.5\"/><alpha fval=\"0.2\"/></material>\
         <material name=\"b\"><type sval=\"blend_mat\"/><material1 sval=\"g\"/><material2 sval=\"glass\"/><blend_value fval=\"0.25\"/></material>\
         <mesh id=\"7\"><p x=\"0\" y=\"0\" z=\"0\"/><p x=\"1\" y=\"0\" z=\"0\"/><p x=\"0\" y=\"1\" z=\"0\"/><p x=\"0\" y=\"0\" z=\"1\"/>\
           <set_material sval=\"b\"/><f a=\"0\" b=\"2\" c=\"1\"/><f a=\"0\" b=\"1\" c=\"3\"/><f a=\"0\" b=\"3\" c=\"2\"/><f a=\"1\" b=\"2\" c=\"3\"/></mesh>\
         <smooth ID=\"7\" angle=\"30\"/>"
    ));
    let sc = load_str(&text).unwrap();
    let m = &sc.materials[0];
    match &m.bsdf {
        Bsdf::Blend { a, b, weight } => {
            assert_eq!(*weight, microrender::texture::Tex::Const(Rgb::splat(0.25)));
            match **a {
                Bsdf::Plastic {
                    alpha, ref diffuse, ..
                } => {
                    // sqrt(2 / (98 + 2))
                    assert!((alpha - 0.02f32.sqrt()).abs() < 1e-5, "alpha {alpha}");
                    assert_eq!(
                        *diffuse,
                        microrender::texture::Tex::Const(Rgb::new(0.5, 0.0, 0.0))
                    );
                }
                ref o => panic!("glossy mapped to {o:?}"),
            }
            assert!(
                matches!(**b, Bsdf::Dielectric { eta, alpha, .. } if eta == 1.5 && alpha == 0.2)
            );
        }
        o => panic!("blend mapped to {o:?}"),
    }
    // Angle 30° < every dihedral angle of the tetrahedron: corners keep their face's normal, so
    // all 12 corners are distinct vertices, all smooth.
    assert_eq!(sc.triangles.len(), 4);
    assert_eq!(sc.positions.len(), 12);
    for t in &sc.triangles {
        assert!(t.flags & microrender::scene::TRI_SMOOTH != 0);
        let n = sc.tri_normal(sc.triangles.iter().position(|x| x.v == t.v).unwrap() as u32);
        for &v in &t.v {
            assert!((sc.normals[v as usize] - n).length() < 1e-4);
        }
    }
}

// ---- malformed input: each class gives a scene error naming the problem and its line ----

#[test]
fn truncated_file_is_an_error_with_line() {
    let text = v3(V3_QUAD);
    let cut = &text[..text.len() / 2];
    let (msg, line) = scene_err(load_str(cut));
    assert!(msg.contains("malformed XML"), "{msg}");
    assert!(line.is_some());
}

/// Values no light or surface can have are errors at their line, not clamped or dropped in
/// silence: a negative power blackened the image, a negative `emit` vanished, a negative cone
/// angle gave a black spot, a negative roughness rendered 7× too bright; a shader slot naming
/// no node kept the constant colour, a colour without g and b read them as 0, an integrator
/// parameter out of range was named without its line.
#[test]
fn impossible_light_and_material_values_are_errors_at_their_line() {
    let mat = |inner: &str| {
        format!("<material name=\"bad\">\n{inner}\n</material>{V3_QUAD}{V3_LIGHT}")
            .replace("<set_material sval=\"m\"/>", "<set_material sval=\"bad\"/>")
    };
    let spot = |inner: &str| {
        format!(
            "{V3_QUAD}<light name=\"s\"><type sval=\"spotlight\"/><from x=\"0\" y=\"0\" \
             z=\"3\"/><to x=\"0\" y=\"0\" z=\"0\"/>\n{inner}\n</light>"
        )
    };
    for (body, what) in [
        (
            mat(r#"<type sval="light_mat"/><power fval="-1"/>"#),
            "<power>",
        ),
        (
            mat(r#"<type sval="shinydiffusemat"/><emit fval="-3"/>"#),
            "<emit>",
        ),
        (
            mat(r#"<type sval="shinydiffusemat"/><transparency fval="2"/>"#),
            "<transparency>",
        ),
        (
            mat(r#"<type sval="rough_glass"/><IOR fval="1.5"/><alpha fval="-1"/>"#),
            "<alpha>",
        ),
        (
            mat(r#"<type sval="shinydiffusemat"/><diffuse_shader sval="nosuchnode"/>"#),
            "nosuchnode",
        ),
        (
            spot(r#"<cone_angle fval="-10"/><power fval="10"/>"#),
            "<cone_angle>",
        ),
        (
            spot(r#"<cone_angle fval="500"/><power fval="10"/>"#),
            "<cone_angle>",
        ),
        (spot(r#"<power fval="-10"/>"#), "<power>"),
        (
            mat(r#"<type sval="shinydiffusemat"/><color r="-0.9" g="0.5" b="0.5"/>"#),
            "negative",
        ),
        (
            mat(r#"<type sval="shinydiffusemat"/><color r="0.5" a="1"/>"#),
            "no 'g'",
        ),
        (
            format!(
                "{V3_QUAD}{V3_LIGHT}<integrator name=\"bad\">\n<type sval=\"photonmapping\"/><photons ival=\"-5\"/>\n</integrator>"
            ),
            "diffuse_photons",
        ),
    ] {
        let text = v3(&body);
        let (msg, line) = scene_err(load_str(&text));
        assert!(msg.contains(what), "{what}: {msg}");
        // The offending parameter sits on the line after the section's opening tag.
        let expect = text
            .lines()
            .position(|l| {
                [
                    "<material name=\"bad\">",
                    "<light name=\"s\">",
                    "<integrator name=\"bad\">",
                ]
                .iter()
                .any(|tag| l.contains(tag))
            })
            .unwrap() as u32
            + 2;
        assert_eq!(line, Some(expect), "{what}: {msg}");
    }
}

/// A negative aperture is an error at its line (it read as no lens), a vertex with a coordinate
/// missing is warned of (read as 0, as YafaRay does); so are a light mesh whose triangles are
/// all degenerate, and a second section of a name, which is ignored (two lights of one name
/// both lit the scene).
#[test]
fn half_given_vertices_negative_apertures_and_repeated_names() {
    // The 1-based line of `text` that starts with `start`.
    let line_of =
        |text: &str, start: &str| text.lines().position(|l| l.starts_with(start)).unwrap() + 1;
    let warned = |sc: &Scene, needle: &str| {
        assert!(
            sc.warnings.iter().any(|w| w.contains(needle)),
            "{needle}: {:?}",
            sc.warnings
        )
    };
    let text = v3(&format!(
        "{V3_LIGHT}{}",
        V3_QUAD.replace("<p x=\"1\" y=\"1\" z=\"0\"/>", "\n<p x=\"1\" z=\"0\"/>")
    ));
    let sc = load_str(&text).unwrap();
    let at = line_of(&text, "<p x=\"1\" z");
    warned(&sc, &format!(":{at}: <p> lacks attribute y (x, z given)"));
    assert!(sc.positions.iter().any(|p| *p == Vec3::new(1.0, 0.0, 0.0)));
    let text = v3(&format!("{V3_QUAD}{V3_LIGHT}")).replace(
        "<focal fval=\"1\"/>",
        "<focal fval=\"1\"/>\n<aperture fval=\"-1\"/>",
    );
    let (msg, line) = scene_err(load_str(&text));
    assert!(msg.contains("aperture"), "{msg}");
    let expect = text.lines().position(|l| l.contains("<aperture")).unwrap() as u32 + 1;
    assert_eq!(line, Some(expect));
    let lamp = r#"<material name="lm"><type sval="light_mat"/><power fval="10"/></material>
<mesh id="2" vertices="3" faces="1" has_orco="false" has_uv="false" type="0">
<p x="0" y="0" z="1"/><p x="0" y="0" z="1"/><p x="1" y="1" z="1"/>
<set_material sval="lm"/><f a="0" b="1" c="2"/></mesh>
"#;
    // With a light of its own the scene loads, warned of the lamp; without, no light is left.
    let text = v3(&format!("{V3_QUAD}{lamp}{V3_LIGHT}"));
    let sc = load_str(&text).unwrap();
    let at = line_of(&text, "<mesh id=\"2\"");
    warned(
        &sc,
        &format!(":{at}: mesh '2' emits, but all its 1 triangles are degenerate: it emits nothing"),
    );
    let (msg, _) = scene_err(load_str(&v3(&format!("{V3_QUAD}{lamp}"))));
    assert!(msg.contains("its 1 emitters emit nothing"), "{msg}");
    let again = r#"<material name="m"><type sval="shinydiffusemat"/><color r="0" g="0" b="1"/></material>
"#;
    let sc = load_str(&v3(&format!("{again}{V3_QUAD}{V3_LIGHT}"))).unwrap();
    warned(
        &sc,
        "<material name=\"m\"> repeats a name first defined at line 2; it is ignored",
    );
}

#[test]
fn wrong_parameter_type_names_parameter_and_line() {
    let text = v3(&format!(
        "{V3_QUAD}<light name=\"l\"><type sval=\"pointlight\"/>\n<power sval=\"bright\"/></light>"
    ));
    let (msg, line) = scene_err(load_str(&text));
    assert!(msg.contains("<power>") && msg.contains("number"), "{msg}");
    let expect = text.lines().position(|l| l.contains("bright")).unwrap() as u32 + 1;
    assert_eq!(line, Some(expect));
    let bad_num = v3(&format!(
        "{V3_LIGHT}<mesh id=\"1\"><p x=\"1e\" y=\"0\" z=\"0\"/></mesh>"
    ));
    let (msg, _) = scene_err(load_str(&bad_num));
    assert!(msg.contains("not a number"), "{msg}");
    let nan = v3(&format!(
        "{V3_LIGHT}<mesh id=\"1\"><p x=\"NaN\" y=\"0\" z=\"0\"/></mesh>"
    ));
    let (msg, _) = scene_err(load_str(&nan));
    assert!(msg.contains("finite"), "{msg}");
}

#[test]
fn index_out_of_range_names_face_line() {
    let text = v3(&format!(
        "{V3_LIGHT}<mesh id=\"1\"><p x=\"0\" y=\"0\" z=\"0\"/><p x=\"1\" y=\"0\" z=\"0\"/><p x=\"0\" y=\"1\" z=\"0\"/>\n\
         <set_material sval=\"m\"/><f a=\"0\" b=\"1\" c=\"3\"/></mesh>"
    ));
    let (msg, line) = scene_err(load_str(&text));
    assert!(msg.contains("out of range") && msg.contains("3"), "{msg}");
    let expect = text.lines().position(|l| l.contains("c=\"3\"")).unwrap() as u32 + 1;
    assert_eq!(line, Some(expect));
    let neg = v3(&format!(
        "{V3_LIGHT}<mesh id=\"1\"><f a=\"-1\" b=\"1\" c=\"2\"/></mesh>"
    ));
    assert!(scene_err(load_str(&neg)).0.contains("non-negative index"));
}

#[test]
fn missing_texture_file_is_named() {
    let text = v3(&format!(
        "{V3_QUAD}{V3_LIGHT}<texture name=\"t\"><type sval=\"image\"/><filename sval=\"nope.png\"/></texture>\
         <material name=\"tm\"><type sval=\"shinydiffusemat\"/><diffuse_shader sval=\"n\"/>\
         <list_element><element sval=\"shader_node\"/><name sval=\"n\"/><type sval=\"texture_mapper\"/><texture sval=\"t\"/></list_element></material>\
         <mesh id=\"2\"><p x=\"0\" y=\"0\" z=\"1\"/><p x=\"1\" y=\"0\" z=\"1\"/><p x=\"0\" y=\"1\" z=\"1\"/><set_material sval=\"tm\"/><f a=\"0\" b=\"1\" c=\"2\"/></mesh>"
    ));
    let (msg, line) = scene_err(load_str(&text));
    assert!(
        msg.contains("nope.png") && msg.contains("not found"),
        "{msg}"
    );
    assert!(line.is_some());
}

#[test]
fn unknown_element_and_unknown_type_are_errors() {
    let (msg, line) = scene_err(load_str(&v3("<teapot/>")));
    assert!(msg.contains("unknown element <teapot>"), "{msg}");
    assert_eq!(line, Some(5));
    let (msg, _) = scene_err(load_str(&v3(&format!(
        "{V3_QUAD}{V3_LIGHT}<mesh id=\"3\"><q x=\"1\"/></mesh>"
    ))));
    assert!(msg.contains("unknown element <q>"), "{msg}");
    let (msg, _) = scene_err(load_str(&v3(&format!(
        "{V3_QUAD}<light name=\"x\"><type sval=\"laser\"/></light>"
    ))));
    assert!(msg.contains("unknown type 'laser'"), "{msg}");
    let (msg, _) = scene_err(load_str(&v3(&format!(
        "{V3_QUAD}{V3_LIGHT}<mesh id=\"3\"><p x=\"0\" y=\"0\" z=\"0\"/><set_material sval=\"missing\"/><f a=\"0\" b=\"0\" c=\"0\"/></mesh>"
    ))));
    assert!(msg.contains("unknown material 'missing'"), "{msg}");
}

#[test]
fn huge_declared_counts_allocate_nothing() {
    // The declared counts are far beyond memory; only what is written is read.
    let text = v3(&format!(
        "{V3_LIGHT}<mesh id=\"1\" vertices=\"4000000000\" faces=\"4000000000\"><p x=\"0\" y=\"0\" z=\"0\"/>\
         <p x=\"1\" y=\"0\" z=\"0\"/><p x=\"0\" y=\"1\" z=\"0\"/><set_material sval=\"m\"/><f a=\"0\" b=\"1\" c=\"2\"/></mesh>"
    ));
    let sc = load_str(&text).unwrap();
    assert_eq!(sc.triangles.len(), 1);
    let v4 = r#"<yafaray_container format_version="4.0.0"><scene>
      <object><parameters name="o"><num_vertices ival="99999999999"/><num_faces ival="99999999999"/><type sval="mesh"/></parameters>
      <p x="0" y="0" z="0"/></object></scene></yafaray_container>"#;
    // No camera: an error, but no allocation from the counts.
    let (msg, _) = scene_err(load_str(v4));
    assert!(msg.contains("camera"), "{msg}");
}

#[test]
fn instance_cycles_and_dangling_refs_are_errors() {
    let base = r#"<yafaray_container format_version="4.0.0"><scene>
      <object><parameters name="o"><type sval="mesh"/></parameters><p x="0" y="0" z="0"/><p x="1" y="0" z="0"/><p x="0" y="1" z="0"/><f a="0" b="1" c="2"/></object>
      <instance><instance_ref id="1"/><matrix m00="1" m01="0" m02="0" m03="0" m10="0" m11="1" m12="0" m13="0" m20="0" m21="0" m22="1" m23="0" m30="0" m31="0" m32="0" m33="1"/></instance>
      <instance><instance_ref id="0"/><matrix m00="1" m01="0" m02="0" m03="0" m10="0" m11="1" m12="0" m13="0" m20="0" m21="0" m22="1" m23="0" m30="0" m31="0" m32="0" m33="1"/></instance>
      </scene><film><camera><from x="0" y="0" z="5"/><to x="0" y="0" z="0"/><up x="0" y="1" z="5"/></camera></film></yafaray_container>"#;
    let (msg, _) = scene_err(load_str(base));
    assert!(msg.contains("nest too deeply"), "{msg}");
    let dangling = base.replace("<instance_ref id=\"0\"/>", "<object_ref name=\"ghost\"/>");
    let (msg, _) = scene_err(load_str(&dangling));
    assert!(
        msg.contains("unknown object 'ghost'") || msg.contains("nest too deeply"),
        "{msg}"
    );
    let singular = base
        .replace("m00=\"1\"", "m00=\"0\"")
        .replace("m11=\"1\"", "m11=\"0\"");
    assert!(scene_err(load_str(&singular)).0.contains("singular"));
}

fn env_of(sc: &Scene) -> &microrender::light::EnvMap {
    sc.lights
        .iter()
        .find_map(|l| match l {
            Light::Env(e) => Some(&**e),
            _ => None,
        })
        .expect("an environment light")
}

#[test]
fn gradient_background_is_baked_z_up() {
    let text = v3(&format!(
        "{V3_QUAD}<background name=\"bg\"><type sval=\"gradientback\"/><ibl bval=\"true\"/><power fval=\"2\"/>\
         <zenith_color r=\"0\" g=\"0\" b=\"1\"/><horizon_color r=\"1\" g=\"0\" b=\"0\"/>\
         <horizon_ground_color r=\"0\" g=\"1\" b=\"0\"/><zenith_ground_color r=\"1\" g=\"1\" b=\"1\"/></background>"
    ));
    let sc = load_str(&text).unwrap();
    assert!(sc.backdrop.is_none());
    let e = env_of(&sc);
    let close = |a: Rgb, b: Rgb| (a - b).abs().max_element() < 0.05;
    // YafaRay's gradient: lerp(horizon, zenith, z) above, lerp(horizon_ground, zenith_ground, −z)
    // below, times power; checked away from the poles, where the map's rows wrap.
    for d in [
        Vec3::new(0.1, 0.0, 1.0),
        Vec3::new(1.0, 0.3, 0.5),
        Vec3::new(0.0, 1.0, 0.02),
        Vec3::new(-0.5, 0.2, -0.3),
        Vec3::new(0.2, 0.1, -1.0),
    ] {
        let d = d.normalize();
        let expect = if d.z >= 0.0 {
            (Rgb::new(0.0, 0.0, 1.0) * d.z + Rgb::new(1.0, 0.0, 0.0) * (1.0 - d.z)) * 2.0
        } else {
            (Rgb::ONE * -d.z + Rgb::new(0.0, 1.0, 0.0) * (1.0 + d.z)) * 2.0
        };
        assert!(close(e.eval(d), expect), "{d}: {} vs {expect}", e.eval(d));
    }
}

#[test]
fn textureback_spherical_mapping_follows_yafaray() {
    // A ramp image: red = u (column), green = v from the top, at texel centres.
    let dir = std::env::temp_dir().join(format!("microrender-yaf-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (w, h) = (64u32, 32u32);
    let img = image::Rgb32FImage::from_fn(w, h, |x, y| {
        image::Rgb([
            (x as f32 + 0.5) / w as f32,
            (y as f32 + 0.5) / h as f32,
            0.0,
        ])
    });
    img.save(dir.join("ramp.exr")).unwrap();
    let text = format!(
        "<scene type=\"triangle\">{}{V3_QUAD}<texture name=\"t\"><type sval=\"image\"/><filename sval=\"ramp.exr\"/></texture>\
         <background name=\"bg\"><type sval=\"textureback\"/><texture sval=\"t\"/><ibl bval=\"true\"/><power fval=\"1\"/></background></scene>",
        &V3_HEAD["<scene type=\"triangle\">".len()..]
    );
    let p = dir.join("bg.xml");
    std::fs::write(&p, text).unwrap();
    let sc = load(&p, &LoadOptions::default()).unwrap();
    let e = env_of(&sc);
    // Azimuth φ from +x towards +y gives u = 1 − φ/2π; polar angle θ from +z gives v = θ/π.
    for (u, v) in [(0.3f32, 0.4f32), (0.7, 0.55), (0.15, 0.2)] {
        let phi = 2.0 * PI * (1.0 - u);
        let th = PI * v;
        let d = Vec3::new(th.sin() * phi.cos(), th.sin() * phi.sin(), th.cos());
        let c = e.eval(d);
        assert!(
            (c.x - u).abs() < 0.03 && (c.y - v).abs() < 0.03,
            "({u}, {v}) gave {c}"
        );
    }
}

#[test]
fn sunsky_is_brighter_towards_the_sun_and_fades_below_the_horizon() {
    let text = v3(&format!(
        "{V3_QUAD}<background name=\"bg\"><type sval=\"sunsky\"/><from x=\"1\" y=\"0\" z=\"0.5\"/><turbidity fval=\"3\"/><ibl bval=\"true\"/></background>"
    ));
    let sc = load_str(&text).unwrap();
    let e = env_of(&sc);
    let lum = |d: Vec3| microrender::math::luminance(e.eval(d.normalize()));
    let towards = lum(Vec3::new(1.0, 0.0, 0.6));
    let away = lum(Vec3::new(-1.0, 0.0, 0.6));
    assert!(towards > 1.5 * away, "{towards} vs {away}");
    assert!(away > 0.0);
    // Nearly straight down the horizon colour has faded to about 1%.
    assert!(lum(Vec3::new(-0.1, 0.0, -1.0)) < 0.05 * away);
}

#[test]
fn spot_sun_and_directional_lights_convert() {
    let text = v3(&format!(
        "{V3_QUAD}<light name=\"s\"><type sval=\"spotlight\"/><from x=\"0\" y=\"0\" z=\"4\"/><to x=\"0\" y=\"0\" z=\"0\"/>\
           <cone_angle fval=\"30\"/><blend fval=\"0.5\"/><power fval=\"2\"/></light>\
         <light name=\"u\"><type sval=\"sunlight\"/><direction x=\"0\" y=\"0\" z=\"2\"/><power fval=\"0.5\"/></light>\
         <light name=\"off\"><type sval=\"pointlight\"/><light_enabled bval=\"false\"/></light>"
    ));
    let sc = load_str(&text).unwrap();
    assert_eq!(sc.lights.len(), 2);
    match sc.lights[0] {
        Light::Spot {
            dir,
            intensity,
            cos_cutoff,
            cos_falloff,
            ..
        } => {
            assert!((dir + Vec3::Z).length() < 1e-6);
            assert!((intensity - Rgb::splat(2.0 * PI)).length() < 1e-4);
            assert!((cos_cutoff - 30f32.to_radians().cos()).abs() < 1e-6);
            assert!((cos_falloff - 15f32.to_radians().cos()).abs() < 1e-6);
        }
        ref l => panic!("{l:?}"),
    }
    // YafaRay's direction points at the sun; ours is the way the light travels.
    assert!(
        matches!(sc.lights[1], Light::Directional { dir, irradiance } if (dir + Vec3::Z).length() < 1e-6 && (irradiance - Rgb::splat(0.5 * PI)).length() < 1e-4)
    );
}

#[test]
fn overflowing_light_power_is_an_error_not_nan() {
    let text = v3(&format!(
        "{V3_QUAD}<light name=\"l\"><type sval=\"pointlight\"/><color r=\"1e30\" g=\"1\" b=\"1\"/><power fval=\"1e30\"/></light>"
    ));
    let (msg, _) = scene_err(load_str(&text));
    assert!(msg.contains("non-finite"), "{msg}");
}

/// A v3 file that leaves photon-mapping parameters out gets v3's defaults (caustics on, causticRadius
/// 0.01, 5 bounces, fg_min_pathlen = its diffuseRadius, caustic_mix = its search), and what the
/// file sets wins over them.
#[test]
fn v3_photonmapping_takes_v3_defaults() {
    let integ = |params: &str| {
        v3(&format!(
            "{V3_QUAD}{V3_LIGHT}<integrator name=\"default\"><type sval=\"photonmapping\"/>{params}</integrator>\n\
             <render><integrator_name sval=\"default\"/><camera_name sval=\"cam\"/></render>"
        ))
    };
    let params_of = |text: &str| {
        let sc = load_str(text).unwrap();
        let mut pp = Params::defaults("photon").unwrap();
        pp.set_all(&sc.integrator.params, "scene").unwrap();
        pp
    };
    let pp = params_of(&integ(r#"<diffuseRadius fval="0.5"/><search ival="80"/>"#));
    assert!(pp.get_bool("caustics"));
    assert_eq!(pp.get_f32("caustic_radius"), 0.01);
    assert_eq!(pp.get_i64("bounces"), 5);
    assert_eq!(pp.get_i64("caustic_depth"), 5);
    assert_eq!(pp.get_f32("fg_min_pathlen"), 0.5);
    assert_eq!(pp.get_i64("caustic_mix"), 80);
    let pp = params_of(&integ(
        r#"<caustics bval="false"/><bounces ival="7"/><fg_min_pathlen fval="2"/>"#,
    ));
    assert!(!pp.get_bool("caustics"));
    assert_eq!(pp.get_i64("bounces"), 7);
    assert_eq!(pp.get_i64("caustic_depth"), 7);
    assert_eq!(pp.get_f32("fg_min_pathlen"), 2.0);
    assert_eq!(pp.get_f32("diffuse_radius"), 0.1);
}
