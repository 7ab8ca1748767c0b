//! glTF loader: the built-in Cornell box written out as glTF (external .bin, embedded data URI,
//! .glb) must load to the same triangles, lights and camera and render like the built-in box;
//! material, light and camera conversions against hand-derived values; malformed files.

use microrender::accel::Accel;
use microrender::camera::{FovAxis, Projection};
use microrender::integrator::SceneContext;
use microrender::integrator::path::{PathSettings, radiance};
use microrender::light::Light;
use microrender::material::{Bsdf, Coating};
use microrender::math::{Rgb, Vec2, Vec3};
use microrender::scene::load::{LoadOptions, gltf as gl, load};
use microrender::scene::{Scene, cornell};
use microrender::texture::Tex;
use microrender::{Error, compare, render};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("microrender-gltf-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn b64(data: &[u8]) -> String {
    const A: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::new();
    for c in data.chunks(3) {
        let n = (c[0] as u32) << 16
            | (*c.get(1).unwrap_or(&0) as u32) << 8
            | *c.get(2).unwrap_or(&0) as u32;
        for i in 0..4 {
            if i <= c.len() {
                s.push(A[(n >> (18 - 6 * i) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

/// A glTF document (JSON) and its binary buffer for `scene`: one primitive per material, unshared
/// vertices, the camera as a node rotated 180° about y (glTF cameras look down −z).
fn to_gltf(scene: &Scene) -> (Value, Vec<u8>) {
    let mut bin: Vec<u8> = vec![];
    let mut views = vec![];
    let mut accessors = vec![];
    let mut prims = vec![];
    let mut add = |bin: &mut Vec<u8>, bytes: &[u8], acc: Value| -> usize {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        views.push(json!({"buffer": 0, "byteOffset": bin.len(), "byteLength": bytes.len()}));
        bin.extend_from_slice(bytes);
        let mut acc = acc;
        acc["bufferView"] = json!(views.len() - 1);
        accessors.push(acc);
        accessors.len() - 1
    };
    let mut materials = vec![];
    for (mi, m) in scene.materials.iter().enumerate() {
        let tris: Vec<usize> = (0..scene.triangles.len())
            .filter(|&t| scene.triangles[t].material == mi as u32)
            .collect();
        let c = match m.bsdf {
            Bsdf::Diffuse {
                reflectance: Tex::Const(c),
            } => c,
            _ => panic!("only constant Lambert materials are written"),
        };
        let mut mat = json!({
            "name": m.name,
            "pbrMetallicRoughness": {"baseColorFactor": [c.x, c.y, c.z, 1.0], "metallicFactor": 0.0, "roughnessFactor": 1.0},
            "extensions": {"KHR_materials_specular": {"specularFactor": 0.0}}
        });
        if let Some(&t) = tris.first()
            && let Light::Area {
                radiance,
                two_sided,
                ..
            } = scene
                .lights
                .get(scene.triangles[t].light as usize)
                .cloned()
                .unwrap_or(Light::Constant {
                    radiance: Rgb::ZERO,
                })
        {
            let s = radiance.max_element();
            mat["emissiveFactor"] = json!([radiance.x / s, radiance.y / s, radiance.z / s]);
            mat["extensions"]["KHR_materials_emissive_strength"] = json!({"emissiveStrength": s});
            mat["doubleSided"] = json!(two_sided);
        }
        materials.push(mat);
        if tris.is_empty() {
            continue;
        }
        let mut pos = vec![];
        let (mut lo, mut hi) = (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN));
        for &t in &tris {
            for p in scene.tri_vertices(t as u32) {
                lo = lo.min(p);
                hi = hi.max(p);
                pos.extend(p.to_array().iter().flat_map(|x| x.to_le_bytes()));
            }
        }
        let n = tris.len() * 3;
        let pa = add(
            &mut bin,
            &pos,
            json!({"componentType": 5126, "count": n, "type": "VEC3", "min": lo.to_array(), "max": hi.to_array()}),
        );
        let idx: Vec<u8> = (0..n as u32).flat_map(|i| i.to_le_bytes()).collect();
        let ia = add(
            &mut bin,
            &idx,
            json!({"componentType": 5125, "count": n, "type": "SCALAR"}),
        );
        prims.push(json!({"attributes": {"POSITION": pa}, "indices": ia, "material": mi}));
    }
    let cam = &scene.camera;
    let fov = match cam.projection {
        Projection::Perspective { fov, .. } => fov,
        _ => unreachable!(),
    };
    let o = cam.to_world.w_axis.truncate();
    let doc = json!({
        "asset": {"version": "2.0"},
        "extensionsUsed": ["KHR_materials_specular", "KHR_materials_emissive_strength"],
        "scene": 0,
        "scenes": [{"nodes": [0, 1]}],
        "nodes": [
            {"mesh": 0},
            {"camera": 0, "translation": o.to_array(), "rotation": [0.0, 1.0, 0.0, 0.0]}
        ],
        "cameras": [{"type": "perspective", "perspective": {"yfov": fov.to_radians(), "aspectRatio": 1.0, "znear": cam.near_clip, "zfar": cam.far_clip}}],
        "meshes": [{"primitives": prims}],
        "materials": materials,
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": bin.len()}]
    });
    (doc, bin)
}

fn glb(doc: &Value, bin: &[u8]) -> Vec<u8> {
    let mut j = serde_json::to_vec(doc).unwrap();
    while !j.len().is_multiple_of(4) {
        j.push(b' ');
    }
    let mut b = bin.to_vec();
    while !b.len().is_multiple_of(4) {
        b.push(0);
    }
    let total = 12 + 8 + j.len() + 8 + b.len();
    let mut out = vec![];
    out.extend(b"glTF");
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((j.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(&j);
    out.extend((b.len() as u32).to_le_bytes());
    out.extend(b"BIN\0");
    out.extend(&b);
    out
}

/// Writes the three variants of `scene` and returns their paths.
fn write_variants(scene: &Scene, dir: &Path) -> Vec<PathBuf> {
    let (doc, bin) = to_gltf(scene);
    let mut external = doc.clone();
    external["buffers"][0]["uri"] = json!("box data.bin");
    std::fs::write(dir.join("box data.bin"), &bin).unwrap();
    let p1 = dir.join("box.gltf");
    std::fs::write(&p1, serde_json::to_vec_pretty(&external).unwrap()).unwrap();
    let mut embedded = doc.clone();
    embedded["buffers"][0]["uri"] = json!(format!(
        "data:application/octet-stream;base64,{}",
        b64(&bin)
    ));
    let p2 = dir.join("embedded.gltf");
    std::fs::write(&p2, serde_json::to_vec(&embedded).unwrap()).unwrap();
    let p3 = dir.join("box.glb");
    std::fs::write(&p3, glb(&doc, &bin)).unwrap();
    // The external variant names its buffer with a space, percent-encoded as URIs are.
    let mut fixed = external;
    fixed["buffers"][0]["uri"] = json!("box%20data.bin");
    std::fs::write(&p1, serde_json::to_vec_pretty(&fixed).unwrap()).unwrap();
    vec![p1, p2, p3]
}

fn render_img(sc: &Scene, spp: u32, seed: u64) -> Vec<Rgb> {
    let accel = Accel::build(sc);
    let ctx = SceneContext::new(sc, &accel);
    let st = PathSettings {
        max_depth: -1,
        rr_depth: 5,
        ..Default::default()
    };
    let (w, h) = (sc.film.width, sc.film.height);
    render::render(w, h, sc.film.filter, spp, seed, true, |p, rng| {
        let ray = sc.camera.generate_ray(p, w, h, rng.next_2d());
        radiance(&ctx, &st, ray, rng)
    })
    .film
    .pixels()
}

#[test]
fn cornell_box_round_trips_through_gltf_glb_and_data_uri() {
    let reference = cornell::cornell_box();
    let dir = tmpdir("roundtrip");
    for p in write_variants(&reference, &dir) {
        let sc =
            load(&p, &LoadOptions::default()).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert_eq!(
            sc.triangles.len(),
            reference.triangles.len(),
            "{}",
            p.display()
        );
        assert_eq!(sc.lights.len(), 2, "{}", p.display());
        for l in &sc.lights {
            match l {
                Light::Area {
                    radiance,
                    two_sided,
                    ..
                } => {
                    assert!((*radiance - cornell::LIGHT_RADIANCE).length() < 1e-4);
                    assert!(!two_sided);
                }
                l => panic!("unexpected light {l:?}"),
            }
        }
        assert!(
            sc.materials
                .iter()
                .all(|m| matches!(m.bsdf, Bsdf::Diffuse { .. }))
        );
        match sc.camera.projection {
            Projection::Perspective { fov, fov_axis } => {
                assert_eq!(fov_axis, FovAxis::Y);
                assert!((fov - 39.3077).abs() < 1e-3);
            }
            p => panic!("{p:?}"),
        }
        // Same camera frame as the built-in box (x left, y up, z forward).
        let (a, b) = (sc.camera.to_world, reference.camera.to_world);
        assert!(a.abs_diff_eq(b, 1e-3), "{a:?} vs {b:?}");
        assert_eq!((sc.film.width, sc.film.height), (768, 768));
    }
}

#[test]
fn cornell_box_from_gltf_renders_like_the_builtin_box() {
    let mut reference = cornell::cornell_box();
    reference.film.width = 48;
    reference.film.height = 48;
    let dir = tmpdir("render");
    let p = &write_variants(&reference, &dir)[2];
    let mut sc = load(p, &LoadOptions::default()).unwrap();
    sc.film = reference.film.clone();
    let spp = 64;
    let a = render_img(&reference, spp, 1);
    let b = render_img(&reference, spp, 2);
    let g = render_img(&sc, spp, 3);
    let noise = compare::metrics(&a, &b).relmse;
    let rel = compare::metrics(&a, &g).relmse;
    eprintln!("glTF box vs built-in: relMSE {rel:.5} (built-in vs itself, other seed: {noise:.5})");
    assert!(rel < 1.5 * noise + 1e-4, "relMSE {rel} vs noise {noise}");
    // The bound is tight enough to see a 10% brighter light.
    let mut bright = sc.clone();
    for l in &mut bright.lights {
        if let Light::Area { radiance, .. } = l {
            *radiance *= 1.1;
        }
    }
    let off = compare::metrics(&a, &render_img(&bright, spp, 3)).relmse;
    assert!(
        off > 1.5 * noise + 1e-4,
        "a 10% brighter light went unnoticed: {off} vs {noise}"
    );
}

fn minimal(extra_nodes: Value, extra: impl FnOnce(&mut Value)) -> (Value, Vec<u8>) {
    // One triangle in the z = 0 plane with UVs, facing +z.
    let pos: Vec<f32> = vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    let uv: Vec<f32> = vec![0.0, 0.0, 1.0, 0.0, 0.0, 0.25];
    let idx: Vec<u16> = vec![0, 1, 2, 0];
    let mut bin: Vec<u8> = pos.iter().flat_map(|x| x.to_le_bytes()).collect();
    bin.extend(uv.iter().flat_map(|x| x.to_le_bytes()));
    bin.extend(idx.iter().flat_map(|x| x.to_le_bytes()));
    let mut nodes = vec![json!({"mesh": 0})];
    if let Value::Array(a) = extra_nodes {
        nodes.extend(a);
    }
    let n = nodes.len();
    let mut doc = json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": (0..n).collect::<Vec<_>>()}],
        "nodes": nodes,
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2, "material": 0}]}],
        "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.4, 0.2, 1.0], "metallicFactor": 0.25, "roughnessFactor": 0.5}}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]},
            {"bufferView": 1, "componentType": 5126, "count": 3, "type": "VEC2"},
            {"bufferView": 2, "componentType": 5123, "count": 3, "type": "SCALAR"}
        ],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 36},
            {"buffer": 0, "byteOffset": 36, "byteLength": 24},
            {"buffer": 0, "byteOffset": 60, "byteLength": 6}
        ],
        "buffers": [{"byteLength": bin.len(), "uri": format!("data:application/octet-stream;base64,{}", b64(&bin))}]
    });
    extra(&mut doc);
    (doc, bin)
}

fn load_doc(doc: &Value, name: &str) -> microrender::Result<Scene> {
    let p = tmpdir("min").join(format!("{name}.gltf"));
    std::fs::write(&p, serde_json::to_vec(doc).unwrap()).unwrap();
    load(&p, &LoadOptions::default())
}

#[track_caller]
fn err_msg(r: microrender::Result<Scene>) -> String {
    match r {
        Err(Error::Scene { msg, .. }) => msg,
        Err(e) => panic!("expected a scene error, got {e}"),
        Ok(_) => panic!("expected an error"),
    }
}

#[test]
fn metallic_roughness_uvs_and_punctual_lights_convert_as_documented() {
    let lights = json!([
        {"translation": [0, 0, 2], "extensions": {"KHR_lights_punctual": {"light": 0}}},
        // Rotated 90° about x: its −z points along +y.
        {"rotation": [std::f32::consts::FRAC_1_SQRT_2, 0.0, 0.0, std::f32::consts::FRAC_1_SQRT_2], "extensions": {"KHR_lights_punctual": {"light": 1}}},
        {"translation": [1, 2, 3], "extensions": {"KHR_lights_punctual": {"light": 2}}},
        {"translation": [0, 0, 5], "children": [5]},
        {"translation": [1, 0, 0], "camera": 0}
    ]);
    let (doc, _) = minimal(lights, |d| {
        d["extensionsUsed"] = json!(["KHR_lights_punctual"]);
        d["extensions"] = json!({"KHR_lights_punctual": {"lights": [
            {"type": "point", "color": [1.0, 0.5, 0.25], "intensity": 683.0},
            {"type": "directional", "intensity": 1366.0},
            {"type": "spot", "intensity": 68.3, "spot": {"innerConeAngle": 0.2, "outerConeAngle": 0.5}}
        ]}});
        d["cameras"] = json!([{"type": "perspective", "perspective": {"yfov": 0.8, "aspectRatio": 2.0, "znear": 0.1}}]);
        // Node 5 (the camera) is reached through its parent, node 4.
        d["scenes"][0]["nodes"] = json!([0, 1, 2, 3, 4]);
    });
    let sc = load_doc(&doc, "lights").unwrap();
    assert_eq!(sc.lights.len(), 3);
    assert!(
        matches!(sc.lights[0], Light::Point { pos, intensity } if (pos - Vec3::new(0.0, 0.0, 2.0)).length() < 1e-6 && (intensity - Rgb::new(1.0, 0.5, 0.25)).length() < 1e-6)
    );
    assert!(
        matches!(sc.lights[1], Light::Directional { dir, irradiance } if (dir - Vec3::Y).length() < 1e-5 && (irradiance - Rgb::splat(2.0)).length() < 1e-5)
    );
    assert!(
        matches!(sc.lights[2], Light::Spot { intensity, cos_cutoff, cos_falloff, .. } if (intensity - Rgb::splat(0.1)).length() < 1e-6 && (cos_cutoff - 0.5f32.cos()).abs() < 1e-6 && (cos_falloff - 0.2f32.cos()).abs() < 1e-6)
    );
    // Camera at (1, 0, 5) (child translation then parent's), looking down −z.
    let o = sc.camera.to_world.w_axis.truncate();
    assert!((o - Vec3::new(1.0, 0.0, 5.0)).length() < 1e-5, "{o}");
    assert!((sc.camera.to_world.z_axis.truncate() - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-5);
    assert!(
        matches!(sc.camera.projection, Projection::Perspective { fov, fov_axis: FovAxis::Y } if (fov - 0.8f32.to_degrees()).abs() < 1e-4)
    );
    assert_eq!((sc.film.width, sc.film.height), (768, 384));
    // UV v flipped: (0, 0.25) → (0, 0.75).
    assert!(sc.uvs.iter().any(|uv| (uv.y - 0.75).abs() < 1e-6));
    assert!(sc.uvs.iter().any(|uv| (uv.y - 1.0).abs() < 1e-6));
    // The albedo-scaled plastic (α = 0.5²) blended by metallic with a Schlick conductor whose
    // F0 is the base colour.
    match &sc.materials[0].bsdf {
        Bsdf::Blend { a, b, weight } => {
            assert_eq!(*weight, Tex::Const(Rgb::splat(0.25)));
            assert!(
                matches!(**a, Bsdf::Plastic { alpha, eta, coating: Coating::AlbedoScaled, .. } if (alpha - 0.25).abs() < 1e-6 && eta == 1.5)
            );
            match **b {
                Bsdf::Conductor {
                    alpha, schlick_f0, ..
                } => {
                    assert!((alpha - 0.25).abs() < 1e-6);
                    assert_eq!(schlick_f0, Some(Rgb::new(0.8, 0.4, 0.2)));
                }
                ref o => panic!("{o:?}"),
            }
        }
        o => panic!("{o:?}"),
    }
}

#[test]
fn transmission_and_ior_make_a_rough_dielectric() {
    let (doc, _) = minimal(json!([]), |d| {
        d["extensionsUsed"] = json!(["KHR_materials_transmission", "KHR_materials_ior"]);
        d["materials"][0] = json!({"pbrMetallicRoughness": {"metallicFactor": 0.0, "roughnessFactor": 0.3},
            "extensions": {"KHR_materials_transmission": {"transmissionFactor": 1.0}, "KHR_materials_ior": {"ior": 1.33}}});
    });
    let sc = load_doc(&doc, "glass").unwrap();
    assert!(
        matches!(sc.materials[0].bsdf, Bsdf::Dielectric { eta, alpha, .. } if (eta - 1.33).abs() < 1e-6 && (alpha - 0.09).abs() < 1e-6)
    );
    // No light in the file: a white background lights it, with a warning; no camera: framed.
    assert!(matches!(sc.lights[0], Light::Constant { .. }));
    assert!(sc.warnings.iter().any(|w| w.contains("no light")));
    assert!(sc.warnings.iter().any(|w| w.contains("no camera")));
}

#[test]
fn malformed_gltf_files_are_errors_naming_the_problem() {
    let (doc, bin) = minimal(json!([]), |_| {});
    // Truncated JSON.
    let p = tmpdir("bad").join("trunc.gltf");
    let text = serde_json::to_string(&doc).unwrap();
    std::fs::write(&p, &text[..text.len() / 2]).unwrap();
    assert!(err_msg(load(&p, &LoadOptions::default())).contains("not a valid glTF"));
    // Truncated GLB.
    let g = glb(&doc, &bin);
    let p = tmpdir("bad").join("trunc.glb");
    std::fs::write(&p, &g[..g.len() - 10]).unwrap();
    let _ = err_msg(load(&p, &LoadOptions::default()));
    // Index out of range.
    let mut d = doc.clone();
    let idx: Vec<u8> = [0u16, 1, 7, 0]
        .iter()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    let mut b2 = bin.clone();
    b2[60..68].copy_from_slice(&idx);
    d["buffers"][0]["uri"] = json!(format!("data:application/octet-stream;base64,{}", b64(&b2)));
    let m = err_msg(load_doc(&d, "index"));
    assert!(m.contains("index 7") && m.contains("out of range"), "{m}");
    // A declared count far beyond the buffer: an error, nothing allocated from the count.
    let mut d = doc.clone();
    d["accessors"][0]["count"] = json!(4_000_000_000u64);
    let m = err_msg(load_doc(&d, "count"));
    assert!(m.contains("do not fit") || m.contains("not a valid"), "{m}");
    // Buffer view beyond the buffer.
    let mut d = doc.clone();
    d["bufferViews"][2]["byteLength"] = json!(6000);
    let m = err_msg(load_doc(&d, "view"));
    assert!(
        m.contains("exceeds buffer") || m.contains("not a valid"),
        "{m}"
    );
    // Missing external buffer file.
    let mut d = doc.clone();
    d["buffers"][0]["uri"] = json!("missing.bin");
    let m = err_msg(load_doc(&d, "missing"));
    assert!(m.contains("missing.bin"), "{m}");
    // Missing image file.
    let mut d = doc.clone();
    d["images"] = json!([{"uri": "nope.png"}]);
    d["textures"] = json!([{"source": 0}]);
    d["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] = json!({"index": 0});
    let m = err_msg(load_doc(&d, "image"));
    assert!(m.contains("nope.png") && m.contains("not found"), "{m}");
    // Wrong types: a string where a number belongs.
    let mut d = doc.clone();
    d["accessors"][0]["count"] = json!("three");
    assert!(err_msg(load_doc(&d, "type")).contains("not a valid glTF"));
    // An extension we cannot do without.
    let mut d = doc.clone();
    d["extensionsRequired"] = json!(["KHR_draco_mesh_compression"]);
    d["extensionsUsed"] = json!(["KHR_draco_mesh_compression"]);
    let _ = err_msg(load_doc(&d, "draco"));
    // A node cycle.
    let mut d = doc.clone();
    d["nodes"] = json!([{"mesh": 0, "children": [1]}, {"children": [0]}]);
    let _ = err_msg(load_doc(&d, "cycle"));
    // An attribute naming an accessor that does not exist (found by cargo-fuzz: gltf-json's
    // validation indexed it unchecked).
    let mut d = doc.clone();
    d.as_object_mut().unwrap().remove("accessors");
    assert!(err_msg(load_doc(&d, "noacc")).contains("accessor"));
    // Wrong accessor type for POSITION.
    let mut d = doc.clone();
    d["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = json!(1);
    let _ = err_msg(load_doc(&d, "postype"));
    // Each of these loaded before as a silently different scene.
    let mut d = doc.clone();
    d["accessors"][0]["byteOffset"] = json!(3);
    d["bufferViews"][0]["byteLength"] = json!(40);
    let m = err_msg(load_doc(&d, "misaligned"));
    assert!(m.contains("not a multiple of the component size"), "{m}");
    // Leftover indices draw nothing, as in GL (glTF-Validator warns): a warning says so.
    let mut d = doc.clone();
    d["accessors"][2]["count"] = json!(4);
    d["bufferViews"][2]["byteLength"] = json!(8);
    let sc = load_doc(&d, "four_indices").unwrap();
    assert_eq!(sc.triangles.len(), 1);
    assert!(
        sc.warnings
            .iter()
            .any(|w| w.contains("not a multiple of 3")),
        "{:?}",
        sc.warnings
    );
    let mut d = doc.clone();
    d["nodes"] = json!([{"mesh": 0, "rotation": [0.0, 0.0, 0.0, 0.0]}]);
    let m = err_msg(load_doc(&d, "zero_quaternion"));
    assert!(m.contains("not a unit quaternion"), "{m}");
    let mut d = doc.clone();
    d["nodes"] = json!([{"mesh": 0, "matrix": [1.0, 0.0, 0.0, 0.5, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]}]);
    let m = err_msg(load_doc(&d, "projective"));
    assert!(m.contains("affine"), "{m}");
    let mut d = doc.clone();
    d["asset"]["version"] = json!("1.0");
    let m = err_msg(load_doc(&d, "gltf1"));
    assert!(m.contains("only glTF 2"), "{m}");
    // Morph targets and skins are not animated here: a warning says the rest shape is drawn.
    let mut d = doc.clone();
    d["meshes"][0]["primitives"][0]["targets"] = json!([{"POSITION": 0}]);
    d["nodes"] = json!([{"mesh": 0, "skin": 0}]);
    d["skins"] = json!([{"joints": [0]}]);
    let sc = load_doc(&d, "morph_skin").unwrap();
    for needle in ["morph targets are ignored", "skin is ignored"] {
        assert!(
            sc.warnings.iter().any(|w| w.contains(needle)),
            "{needle}: {:?}",
            sc.warnings
        );
    }
    let mut d = doc.clone();
    d["nodes"] = json!([{"mesh": 0}, {"camera": 0}]);
    d["scenes"] = json!([{"nodes": [0, 1]}]);
    d["cameras"] = json!([{"type": "orthographic", "orthographic": {"xmag": 0.0, "ymag": 0.0, "znear": 0.1, "zfar": 10.0}}]);
    let m = err_msg(load_doc(&d, "ortho_zero"));
    assert!(m.contains("must not be zero"), "{m}");
    let mut d = doc.clone();
    d["nodes"] = json!([{"mesh": 0}, {"extensions": {"KHR_lights_punctual": {"light": 0}}}]);
    d["scenes"] = json!([{"nodes": [0, 1]}]);
    d["extensionsUsed"] = json!(["KHR_lights_punctual"]);
    d["extensions"] =
        json!({"KHR_lights_punctual": {"lights": [{"type": "point", "intensity": -100.0}]}});
    let m = err_msg(load_doc(&d, "negative_light"));
    assert!(m.contains("must not be negative"), "{m}");
}

#[test]
fn gl_load_bytes_rejects_garbage_without_panicking() {
    // A GLB header whose declared length (5) is below the header size, found by cargo-fuzz: the
    // gltf crate's unchecked subtraction overflowed.
    let fuzz_crash: &[u8] =
        b"glTF\x02\x00\x60\x00\x05\x00\x00\x00\x00\x05\x00\x00JSON{\"asset\": {}}";
    for bytes in [
        &b""[..],
        b"glTF",
        b"glTF\x02\0\0\0\xff\xff\xff\xff",
        fuzz_crash,
        b"{\"asset\":{\"version\":\"2.0\"}}",
        b"\xff\xfe",
    ] {
        let r = gl::load_bytes(
            Path::new("/nonexistent/x.glb"),
            bytes,
            &LoadOptions::default(),
        );
        if let Ok(sc) = r {
            // An empty but valid document: no geometry, so validation refuses it.
            assert!(sc.validate().is_err() || sc.triangles.is_empty());
        }
    }
}

/// An RGB8 PNG file's bytes, texels row-major from the top.
fn png(w: u32, h: u32, rgb: Vec<u8>) -> Vec<u8> {
    let img = image::RgbImage::from_raw(w, h, rgb).unwrap();
    let mut out = std::io::Cursor::new(vec![]);
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

fn png_2x2() -> Vec<u8> {
    // Top row red, green; bottom row blue, white (8-bit sRGB).
    png(2, 2, vec![255, 0, 0, 0, 255, 0, 0, 0, 255, 255, 255, 255])
}

#[test]
fn base_colour_textures_from_data_uris_and_glb_views() {
    let png = png_2x2();
    // Data URI image.
    let (doc, bin) = minimal(json!([]), |d| {
        d["images"] = json!([{"uri": format!("data:image/png;base64,{}", b64(&png))}]);
        d["textures"] = json!([{"source": 0}]);
        d["materials"][0] = json!({"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "baseColorFactor": [1, 1, 1, 1], "metallicFactor": 0.0},
            "extensions": {"KHR_materials_specular": {"specularFactor": 0.0}}});
        d["extensionsUsed"] = json!(["KHR_materials_specular"]);
    });
    let check = |sc: &Scene| {
        let id = match sc.materials[0].bsdf {
            Bsdf::Diffuse {
                reflectance: Tex::Image { id, scale },
            } => {
                assert_eq!(scale, Rgb::ONE);
                id
            }
            ref o => panic!("{o:?}"),
        };
        let img = &sc.images[id as usize];
        assert_eq!((img.width, img.height), (2, 2));
        // Row 0 is the top: red then green; sRGB 255 decodes to linear 1.
        assert!((img.rgb[0] - Rgb::new(1.0, 0.0, 0.0)).length() < 1e-5);
        assert!((img.rgb[3] - Rgb::ONE).length() < 1e-5);
        // Our v = 0 is the bottom row: (0.25, 0.25) is blue, (0.25, 0.75) red.
        assert!(
            (img.eval(microrender::math::Vec2::new(0.25, 0.25)) - Rgb::new(0.0, 0.0, 1.0)).length()
                < 1e-5
        );
        assert!(
            (img.eval(microrender::math::Vec2::new(0.25, 0.75)) - Rgb::new(1.0, 0.0, 0.0)).length()
                < 1e-5
        );
    };
    check(&load_doc(&doc, "texuri").unwrap());
    // The same image in a buffer view of a GLB.
    let mut d = doc.clone();
    let mut b = bin.clone();
    while b.len() % 4 != 0 {
        b.push(0);
    }
    let off = b.len();
    b.extend(&png);
    d["bufferViews"]
        .as_array_mut()
        .unwrap()
        .push(json!({"buffer": 0, "byteOffset": off, "byteLength": png.len()}));
    d["images"] = json!([{"bufferView": 3, "mimeType": "image/png"}]);
    d["buffers"] = json!([{"byteLength": b.len()}]);
    let p = tmpdir("tex").join("tex.glb");
    std::fs::write(&p, glb(&d, &b)).unwrap();
    check(&load(&p, &LoadOptions::default()).unwrap());
    // A corrupt embedded image is an error naming the image.
    let mut bad = b.clone();
    for x in &mut bad[off + 8..off + 30] {
        *x = 0;
    }
    std::fs::write(&p, glb(&d, &bad)).unwrap();
    let m = err_msg(load(&p, &LoadOptions::default()));
    assert!(m.contains("image 0"), "{m}");
}

#[test]
fn overflowing_light_intensity_is_an_error() {
    let (doc, _) = minimal(
        json!([{"extensions": {"KHR_lights_punctual": {"light": 0}}}]),
        |d| {
            d["extensionsUsed"] = json!(["KHR_lights_punctual"]);
            d["extensions"] =
                json!({"KHR_lights_punctual": {"lights": [{"type": "point", "intensity": 1e300}]}});
        },
    );
    assert!(err_msg(load_doc(&doc, "inf")).contains("non-finite"));
}

/// Negative emission and an IOR below 1 are errors naming the material, not a lamp quietly gone.
#[test]
fn negative_emission_and_small_ior_are_errors() {
    let (doc, _) = minimal(json!([]), |d| {
        d["materials"][0]["emissiveFactor"] = json!([-1.0, -1.0, -1.0]);
    });
    assert!(err_msg(load_doc(&doc, "negemis")).contains("emissiveFactor"));
    let (doc, _) = minimal(json!([]), |d| {
        d["extensionsUsed"] = json!(["KHR_materials_emissive_strength"]);
        d["materials"][0]["emissiveFactor"] = json!([1.0, 1.0, 1.0]);
        d["materials"][0]["extensions"] =
            json!({"KHR_materials_emissive_strength": {"emissiveStrength": -10.0}});
    });
    assert!(err_msg(load_doc(&doc, "negstrength")).contains("emissiveStrength"));
    let (doc, _) = minimal(json!([]), |d| {
        d["extensionsUsed"] = json!(["KHR_materials_ior"]);
        d["materials"][0]["extensions"] = json!({"KHR_materials_ior": {"ior": 0.5}});
    });
    assert!(err_msg(load_doc(&doc, "smallior")).contains("ior"));
    // 0 is the extension's full-specular value: loaded, with a warning.
    let (doc, _) = minimal(json!([]), |d| {
        d["extensionsUsed"] = json!(["KHR_materials_ior"]);
        d["materials"][0]["extensions"] = json!({"KHR_materials_ior": {"ior": 0.0}});
    });
    let sc = load_doc(&doc, "zeroior").expect("ior 0 is valid glTF");
    assert!(
        sc.warnings.iter().any(|w| w.contains("ior 0")),
        "{:?}",
        sc.warnings
    );
}

/// A camera node scaled to zero would cast every ray along one line: an error, not a black image.
#[test]
fn zero_scaled_camera_is_an_error() {
    let (doc, _) = minimal(json!([{"scale": [0.0, 0.0, 0.0], "camera": 0}]), |d| {
        d["cameras"] = json!([{"type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.1}}]);
    });
    let m = err_msg(load_doc(&doc, "zerocam"));
    assert!(m.contains("camera transform is singular"), "{m}");
}

/// `normalTexture` tilts the shading normal in the tangent frame of the UVs (green along +v):
/// a constant map encoding (0.6, 0, 0.8) under a light straight above leaves 0.8 of the flat
/// plane's light; `scale` 0 flattens it again.
#[test]
fn normal_textures_tilt_the_shading_normal() {
    // 1×1 PNG of the normal (0.6, 0, 0.8), stored as (n + 1) / 2 without the sRGB curve.
    let enc = |x: f32| ((x + 1.0) * 0.5 * 255.0).round() as u8;
    let png = png(1, 1, vec![enc(0.6), enc(0.0), enc(0.8)]);
    let light = json!([{"translation": [0.2, 0.2, 3.0], "extensions": {"KHR_lights_punctual": {"light": 0}}}]);
    let scene_with = |scale: f32| {
        let (doc, _) = minimal(light.clone(), |d| {
            d["extensions"] = json!({"KHR_lights_punctual": {"lights": [{"type": "directional", "intensity": 683.0}]}});
            d["images"] = json!([{"uri": format!("data:image/png;base64,{}", b64(&png))}]);
            d["textures"] = json!([{"source": 0}]);
            // Diffuse alone: a glossy lobe's highlight would move with the normal.
            d["materials"][0] = json!({"pbrMetallicRoughness": {"metallicFactor": 0.0},
                "extensions": {"KHR_materials_specular": {"specularFactor": 0.0}},
                "normalTexture": {"index": 0, "scale": scale}});
            d["extensionsUsed"] = json!(["KHR_lights_punctual", "KHR_materials_specular"]);
        });
        load_doc(&doc, &format!("normalmap{scale}")).unwrap()
    };
    let tilted = scene_with(1.0);
    assert!(tilted.materials[0].normal_detail.is_some());
    let accel = Accel::build(&tilted);
    let ray = microrender::math::Ray::new(Vec3::new(0.2, 0.2, 1.0), -Vec3::Z);
    let hit = accel.intersect(&ray).expect("the ray meets the triangle");
    let sh = microrender::accel::SurfaceHit::new(&tilted, &ray, &hit);
    assert!(
        (sh.ns - Vec3::new(0.6, 0.0, 0.8)).length() < 0.01,
        "{}",
        sh.ns
    );
    // Photon maps keep the mesh's normal.
    assert!((sh.ns_mesh - Vec3::Z).length() < 1e-6, "{}", sh.ns_mesh);
    let flat = scene_with(0.0);
    let mean = |sc: &Scene| {
        let px = render_img(sc, 4, 1);
        px.iter().map(|c| c.y as f64).sum::<f64>() / px.len() as f64
    };
    let ratio = mean(&tilted) / mean(&flat);
    assert!((ratio - 0.8).abs() < 0.01, "{ratio}");
}

/// The metallic-roughness texture: its blue channel (times `metallicFactor`) weights the metal
/// lobe texel by texel, its green channel (times `roughnessFactor`) gives both lobes the mean α.
#[test]
fn metallic_roughness_textures_weight_the_metal_and_set_the_roughness() {
    // Texels (row-major from the top): G = 0, 1, 0, 1 and B = 1, 0, 0, 1.
    let png = png(2, 2, vec![0, 0, 255, 0, 255, 0, 0, 0, 0, 0, 255, 255]);
    let (doc, _) = minimal(json!([]), |d| {
        d["images"] = json!([{"uri": format!("data:image/png;base64,{}", b64(&png))}]);
        d["textures"] = json!([{"source": 0}]);
        d["materials"][0] =
            json!({"pbrMetallicRoughness": {"metallicRoughnessTexture": {"index": 0}}});
    });
    let sc = load_doc(&doc, "metalrough").unwrap();
    let Bsdf::Blend { a, b, weight } = &sc.materials[0].bsdf else {
        panic!("{:?}", sc.materials[0].bsdf)
    };
    let Tex::Image { id, .. } = weight else {
        panic!("{weight:?}")
    };
    let metal: Vec<f32> = sc.images[*id as usize].rgb.iter().map(|c| c.x).collect();
    assert_eq!(metal, vec![1.0, 0.0, 0.0, 1.0]);
    // Mean α of roughness 0, 1, 0, 1.
    assert!(
        matches!(**a, Bsdf::Plastic { alpha, .. } if (alpha - 0.5).abs() < 1e-6),
        "{a:?}"
    );
    assert!(
        matches!(**b, Bsdf::Conductor { alpha, .. } if (alpha - 0.5).abs() < 1e-6),
        "{b:?}"
    );
    assert!(
        sc.warnings.iter().any(|w| w.contains("roughness texture")),
        "{:?}",
        sc.warnings
    );
}

/// KHR_texture_transform (as Blender writes a mapping node's tiling) moves the mesh's UVs.
#[test]
fn texture_transforms_apply_to_the_uvs() {
    let png = png_2x2();
    let (doc, _) = minimal(json!([]), |d| {
        d["extensionsUsed"] = json!(["KHR_texture_transform"]);
        d["images"] = json!([{"uri": format!("data:image/png;base64,{}", b64(&png))}]);
        d["textures"] = json!([{"source": 0}]);
        d["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] = json!({"index": 0,
            "extensions": {"KHR_texture_transform": {"scale": [2.0, 2.0], "offset": [0.5, 0.0]}}});
    });
    let sc = load_doc(&doc, "uvxform").unwrap();
    // glTF UVs (0, 0), (1, 0), (0, 0.25) → scaled and offset (0.5, 0), (2.5, 0), (0.5, 0.5),
    // then v flipped to the scene's bottom-up convention.
    let want = [(0.5, 1.0), (2.5, 1.0), (0.5, 0.5)];
    for (k, &(u, v)) in want.iter().enumerate() {
        let uv = sc.uvs[sc.triangles[0].v[k] as usize];
        assert!(
            (uv.x - u).abs() < 1e-6 && (uv.y - v).abs() < 1e-6,
            "{k}: {uv}"
        );
    }
    assert!(
        !sc.warnings
            .iter()
            .any(|w| w.contains("KHR_texture_transform")),
        "{:?}",
        sc.warnings
    );
}

/// Unread optional extensions are named in a warning; unread required ones are an error.
#[test]
fn unread_extensions_are_named() {
    let (doc, _) = minimal(json!([]), |d| {
        d["extensionsUsed"] = json!(["KHR_materials_volume", "KHR_materials_ior"]);
    });
    let sc = load_doc(&doc, "volume").unwrap();
    assert!(
        sc.warnings.iter().any(|w| w.contains("not read")
            && w.contains("KHR_materials_volume")
            && !w.contains("ior")),
        "{:?}",
        sc.warnings
    );
    let (doc, _) = minimal(json!([]), |d| {
        d["extensionsUsed"] = json!(["KHR_draco_mesh_compression"]);
        d["extensionsRequired"] = json!(["KHR_draco_mesh_compression"]);
    });
    assert!(err_msg(load_doc(&doc, "draco")).contains("KHR_draco_mesh_compression"));
}

/// A unit quad facing +z with NORMALs, the given TEXCOORD_0 and optional TANGENTs, under a
/// constant normal map `n` (a 1×1 PNG).
fn normal_mapped_quad(uv: [[f32; 2]; 4], tangents: Option<[[f32; 4]; 4]>, n: Vec3) -> Scene {
    normal_mapped_quad_with(uv, tangents, n, |_| {})
}

fn normal_mapped_quad_with(
    uv: [[f32; 2]; 4],
    tangents: Option<[[f32; 4]; 4]>,
    n: Vec3,
    edit: impl FnOnce(&mut Value),
) -> Scene {
    let mut doc = normal_mapped_quad_doc(uv, tangents, n);
    edit(&mut doc);
    load_doc(&doc, &format!("tangents{}", tangents.is_some())).unwrap()
}

/// A unit quad in z = 0 with normals, UVs `uv`, optionally tangents, and a one-texel normal map
/// of normal `n`.
fn normal_mapped_quad_doc(uv: [[f32; 2]; 4], tangents: Option<[[f32; 4]; 4]>, n: Vec3) -> Value {
    let enc = |x: f32| ((x + 1.0) * 0.5 * 255.0).round() as u8;
    let image = png(1, 1, vec![enc(n.x), enc(n.y), enc(n.z)]);
    let pos: [f32; 12] = [0., 0., 0., 1., 0., 0., 1., 1., 0., 0., 1., 0.];
    let nrm: [f32; 12] = [0., 0., 1., 0., 0., 1., 0., 0., 1., 0., 0., 1.];
    let idx: [u16; 6] = [0, 1, 2, 0, 2, 3];
    let mut bin: Vec<u8> = pos.iter().flat_map(|x| x.to_le_bytes()).collect();
    bin.extend(nrm.iter().flat_map(|x| x.to_le_bytes()));
    bin.extend(uv.iter().flatten().flat_map(|x| x.to_le_bytes()));
    bin.extend(idx.iter().flat_map(|x| x.to_le_bytes()));
    let tangent_offset = bin.len();
    let mut attributes = json!({"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2});
    let mut accessors = vec![
        json!({"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]}),
        json!({"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC3"}),
        json!({"bufferView": 2, "componentType": 5126, "count": 4, "type": "VEC2"}),
        json!({"bufferView": 3, "componentType": 5123, "count": 6, "type": "SCALAR"}),
    ];
    let mut views = vec![
        json!({"buffer": 0, "byteOffset": 0, "byteLength": 48}),
        json!({"buffer": 0, "byteOffset": 48, "byteLength": 48}),
        json!({"buffer": 0, "byteOffset": 96, "byteLength": 32}),
        json!({"buffer": 0, "byteOffset": 128, "byteLength": 12}),
    ];
    if let Some(t) = tangents {
        bin.extend(t.iter().flatten().flat_map(|x| x.to_le_bytes()));
        attributes["TANGENT"] = json!(4);
        accessors.push(json!({"bufferView": 4, "componentType": 5126, "count": 4, "type": "VEC4"}));
        views.push(json!({"buffer": 0, "byteOffset": tangent_offset, "byteLength": 64}));
    }
    json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": attributes, "indices": 3, "material": 0}]}],
        "materials": [{"normalTexture": {"index": 0}}],
        "images": [{"uri": format!("data:image/png;base64,{}", b64(&image))}],
        "textures": [{"source": 0}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": bin.len(), "uri": format!("data:application/octet-stream;base64,{}", b64(&bin))}]
    })
}

/// The mapped shading normal where a ray straight down meets the quad at (x, y).
fn mapped_normal(scene: &Scene, x: f32, y: f32) -> Vec3 {
    let accel = Accel::build(scene);
    let ray = microrender::math::Ray::new(Vec3::new(x, y, 1.0), -Vec3::Z);
    let hit = accel.intersect(&ray).expect("the ray meets the quad");
    microrender::accel::SurfaceHit::new(scene, &ray, &hit).ns
}

/// Without TANGENT the frame is MikkTSpace's, per vertex: a quad whose UVs are not an affine map
/// of it has a different frame per triangle, which made the mapped normal jump at the diagonal;
/// the interpolated MikkTSpace frame is continuous there. An affine map keeps its tangent (+u).
#[test]
fn normal_maps_use_mikktspace_frames_without_tangents() {
    use microrender::material::normal_detail::uv_derivatives;
    let tilt = Vec3::new(0.6, 0.0, 0.8);
    let plain = normal_mapped_quad([[0., 1.], [1., 1.], [1., 0.], [0., 0.]], None, tilt);
    assert_eq!(plain.tangents.len(), plain.positions.len());
    assert!(
        plain
            .triangles
            .iter()
            .all(|t| t.flags & microrender::scene::TRI_TANGENT != 0)
    );
    let n = mapped_normal(&plain, 0.3, 0.6);
    assert!((n - tilt).length() < 0.01, "{n}");
    // A skewed map: the fourth corner's v moves, so the triangles' own frames disagree.
    let skewed = normal_mapped_quad([[0., 1.], [1., 1.], [1., 0.], [0., 0.3]], None, tilt);
    let frames: Vec<Vec3> = skewed
        .triangles
        .iter()
        .map(|t| {
            let p = t.v.map(|i| skewed.positions[i as usize]);
            let uv = t.v.map(|i| skewed.uvs[i as usize]);
            uv_derivatives(p, uv).unwrap().0.normalize()
        })
        .collect();
    assert!(
        frames[0].dot(frames[1]) < 0.99,
        "the test needs triangles whose UV frames differ: {frames:?}"
    );
    let (below, above) = (
        mapped_normal(&skewed, 0.51, 0.49),
        mapped_normal(&skewed, 0.49, 0.51),
    );
    assert!(
        (below - above).length() < 0.01,
        "the frame jumps at the diagonal: {below} / {above}"
    );
}

/// A TANGENT attribute is the frame: tangents along +y turn a red-channel tilt towards +y, and
/// w = −1 flips the bitangent (here w · (n × t) = +x, so a green tilt leans towards +x).
#[test]
fn tangent_attributes_set_the_normal_map_frame() {
    let uv = [[0., 1.], [1., 1.], [1., 0.], [0., 0.]];
    let along_y = [[0., 1., 0., 1.]; 4];
    let n = mapped_normal(
        &normal_mapped_quad(uv, Some(along_y), Vec3::new(0.6, 0.0, 0.8)),
        0.3,
        0.6,
    );
    assert!((n - Vec3::new(0.0, 0.6, 0.8)).length() < 0.01, "{n}");
    let flipped = [[0., 1., 0., -1.]; 4];
    let n = mapped_normal(
        &normal_mapped_quad(uv, Some(flipped), Vec3::new(0.0, 0.6, 0.8)),
        0.3,
        0.6,
    );
    assert!((n - Vec3::new(0.6, 0.0, 0.8)).length() < 0.01, "{n}");
    // An unreadable TANGENT (VEC3 here) is named in a warning and MikkTSpace takes over.
    let tilt = Vec3::new(0.6, 0.0, 0.8);
    let sc = normal_mapped_quad_with(uv, Some(along_y), tilt, |d| {
        d["accessors"][4]["type"] = json!("VEC3");
        d["accessors"][4]["count"] = json!(5);
    });
    assert!(
        sc.warnings
            .iter()
            .any(|w| w.contains("TANGENT") && w.contains("MikkTSpace")),
        "{:?}",
        sc.warnings
    );
    let n = mapped_normal(&sc, 0.3, 0.6);
    assert!((n - tilt).length() < 0.01, "{n}");
}

/// Alpha modes: BLEND keeps the base colour's alpha as coverage, MASK makes it 0 or 1 at
/// `alphaCutoff` (default 0.5), OPAQUE ignores it; a constant alpha under MASK is all or nothing.
#[test]
fn alpha_mask_cuts_off_and_blend_keeps_coverage() {
    // 2×1 RGBA: alpha 0.4 on the left texel, 0.8 on the right.
    let img =
        image::RgbaImage::from_raw(2, 1, vec![200, 200, 200, 102, 200, 200, 200, 204]).unwrap();
    let mut out = std::io::Cursor::new(vec![]);
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    let rgba = out.into_inner();
    let opacity_with = |material: Value, name: &str| {
        let (doc, _) = minimal(json!([]), |d| {
            d["images"] = json!([{"uri": format!("data:image/png;base64,{}", b64(&rgba))}]);
            d["textures"] = json!([{"source": 0}]);
            d["materials"][0] = material;
        });
        let sc = load_doc(&doc, name).unwrap();
        sc.materials[0]
            .opacity
            .map(|t| [0.25, 0.75].map(|u| t.eval(&sc.images, Vec2::new(u, 0.5)).x))
    };
    let textured = |mode: &str, cutoff: Option<f32>| {
        let mut m =
            json!({"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}, "alphaMode": mode});
        if let Some(c) = cutoff {
            m["alphaCutoff"] = json!(c);
        }
        m
    };
    let blend = opacity_with(textured("BLEND", None), "blend").unwrap();
    assert!(
        (blend[0] - 0.4).abs() < 0.01 && (blend[1] - 0.8).abs() < 0.01,
        "{blend:?}"
    );
    assert_eq!(
        opacity_with(textured("MASK", None), "mask"),
        Some([0.0, 1.0])
    );
    assert_eq!(
        opacity_with(textured("MASK", Some(0.3)), "mask03"),
        Some([1.0, 1.0])
    );
    assert_eq!(
        opacity_with(textured("MASK", Some(0.9)), "mask09"),
        Some([0.0, 0.0])
    );
    assert_eq!(opacity_with(textured("OPAQUE", None), "opaque"), None);
    let constant = |mode: &str| json!({"pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 0.6]}, "alphaMode": mode});
    assert_eq!(opacity_with(constant("MASK"), "mask_const"), None);
    let b = opacity_with(constant("BLEND"), "blend_const").unwrap();
    assert!((b[0] - 0.6).abs() < 1e-6);
}

/// `minimal`'s triangle and a camera, both animated: keys at 0 s and 2 s; the camera moves
/// linearly from (0, 0, 5) to (2, 0, 5) and turns a quarter about y at the second key (STEP),
/// the triangle rises by 3 (LINEAR). `times` replaces the key times; `edit` may change the rest.
fn animated_doc(times: [f32; 2], edit: impl FnOnce(&mut Value)) -> Value {
    let (mut doc, mut bin) = minimal(
        json!([{"camera": 0, "translation": [0.0, 0.0, 5.0]}]),
        |d| {
            d["cameras"] =
                json!([{"type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.1}}]);
        },
    );
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    let base = bin.len();
    let quarter = [
        0.0,
        std::f32::consts::FRAC_1_SQRT_2,
        0.0,
        std::f32::consts::FRAC_1_SQRT_2,
    ];
    let floats: Vec<f32> = [
        times.to_vec(),
        vec![0.0, 0.0, 5.0, 2.0, 0.0, 5.0],
        [vec![0.0, 0.0, 0.0, 1.0], quarter.to_vec()].concat(),
        vec![0.0, 0.0, 0.0, 0.0, 3.0, 0.0],
    ]
    .concat();
    bin.extend(floats.iter().flat_map(|x| x.to_le_bytes()));
    let views: Vec<Value> = [(0, 8), (8, 24), (32, 32), (64, 24)]
        .iter()
        .map(|&(o, l)| json!({"buffer": 0, "byteOffset": base + o, "byteLength": l}))
        .collect();
    let first_view = doc["bufferViews"].as_array().unwrap().len();
    let first_acc = doc["accessors"].as_array().unwrap().len();
    doc["bufferViews"].as_array_mut().unwrap().extend(views);
    doc["accessors"].as_array_mut().unwrap().extend([
        json!({"bufferView": first_view, "componentType": 5126, "count": 2, "type": "SCALAR", "min": [times[0].min(times[1])], "max": [times[0].max(times[1])]}),
        json!({"bufferView": first_view + 1, "componentType": 5126, "count": 2, "type": "VEC3"}),
        json!({"bufferView": first_view + 2, "componentType": 5126, "count": 2, "type": "VEC4"}),
        json!({"bufferView": first_view + 3, "componentType": 5126, "count": 2, "type": "VEC3"}),
    ]);
    doc["buffers"] = json!([{"byteLength": bin.len(), "uri": format!("data:application/octet-stream;base64,{}", b64(&bin))}]);
    doc["animations"] = json!([{
        "name": "fly",
        "samplers": [
            {"input": first_acc, "output": first_acc + 1, "interpolation": "LINEAR"},
            {"input": first_acc, "output": first_acc + 2, "interpolation": "STEP"},
            {"input": first_acc, "output": first_acc + 3}
        ],
        "channels": [
            {"sampler": 0, "target": {"node": 1, "path": "translation"}},
            {"sampler": 1, "target": {"node": 1, "path": "rotation"}},
            {"sampler": 2, "target": {"node": 0, "path": "translation"}}
        ]
    }]);
    edit(&mut doc);
    doc
}

/// `animated_doc` with a point light above the triangle (node 2), so that frames have an image.
fn lit(doc: &mut Value) {
    doc["extensionsUsed"] = json!(["KHR_lights_punctual"]);
    doc["extensions"] =
        json!({"KHR_lights_punctual": {"lights": [{"type": "point", "intensity": 3000.0}]}});
    let nodes = doc["nodes"].as_array_mut().unwrap();
    nodes.push(json!({"translation": [0.5, 1.5, 3.0], "extensions": {"KHR_lights_punctual": {"light": 0}}}));
    let index = nodes.len() - 1;
    doc["scenes"][0]["nodes"]
        .as_array_mut()
        .unwrap()
        .push(json!(index));
}

/// Runs the `microrender` binary; returns its exit code and standard error.
fn microrender_cli(args: &[&str]) -> (i32, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_microrender"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `--frames` renders an animation in one run. Frames where only the camera moves reuse the BVH,
/// photon maps and point hierarchy; a frame where only a light moved keeps the BVH and relights
/// the hierarchy; a frame where a mesh moved rebuilds them. Either way each frame is, bit for
/// bit, the image a run of its own with `--time` makes.
#[test]
fn frames_render_in_one_run_as_runs_of_their_own_would() {
    let dir = tmpdir("frames");
    let camera_only = animated_doc([0.0, 2.0], |d| {
        lit(d);
        d["animations"][0]["channels"].as_array_mut().unwrap().pop();
    });
    let moving = animated_doc([0.0, 2.0], lit);
    // The camera's translation keys move the light (node 2) instead: from (0, 0, 5) to (2, 0, 5).
    let light = animated_doc([0.0, 2.0], |d| {
        lit(d);
        d["animations"][0]["channels"] =
            json!([{"sampler": 0, "target": {"node": 2, "path": "translation"}}]);
    });
    // Textured (a file and an embedded metallic-roughness map of varying metal): the frames
    // after the first take the images the first decoded.
    std::fs::write(dir.join("base.png"), png_2x2()).unwrap();
    let textured = animated_doc([0.0, 2.0], |d| {
        lit(d);
        d["animations"][0]["channels"].as_array_mut().unwrap().pop();
        textured_material(d, "base.png");
    });
    let common = [
        "--fps",
        "1",
        "--width",
        "24",
        "--height",
        "16",
        "--spp",
        "2",
        "--gather",
        "micro",
        "--device",
        "cpu",
        "--param",
        "diffuse_photons=4000",
        "--param",
        "micro_points=3000",
        "--threads",
        "2",
        "-q",
    ];
    for (name, doc, rebuilds) in [
        ("camera", camera_only, false),
        ("mesh", moving, true),
        ("light", light, false),
        ("textured", textured, false),
    ] {
        let scene = dir.join(format!("{name}.gltf"));
        std::fs::write(&scene, serde_json::to_vec(&doc).unwrap()).unwrap();
        let scene = scene.to_str().unwrap();
        let template = dir.join(format!("{name}_##.exr"));
        let mut args = vec![
            "render",
            scene,
            "--frames",
            "0..1",
            "-o",
            template.to_str().unwrap(),
        ];
        args.extend(common);
        let (code, err) = microrender_cli(&args);
        assert_eq!(code, 0, "{err}");
        assert_eq!(
            err.contains("reused from the previous frame"),
            !rebuilds,
            "{err}"
        );
        assert_eq!(err.contains("changed: rebuilding"), rebuilds, "{err}");
        let relit = name == "light";
        assert_eq!(
            err.contains("(only the lights changed): BVH") && err.contains("point hierarchy relit"),
            relit,
            "{err}"
        );
        assert_eq!(
            err.contains("(only the camera moved)"),
            !rebuilds && !relit,
            "{err}"
        );
        assert_eq!(
            err.contains("(kept from earlier frames: 3 images)"),
            name == "textured",
            "{err}"
        );
        for frame in [0, 1] {
            let single = dir.join(format!("{name}_single_{frame}.exr"));
            let t = frame.to_string();
            let mut args = vec![
                "render",
                scene,
                "--time",
                &t,
                "-o",
                single.to_str().unwrap(),
            ];
            args.extend(common.iter().filter(|&&a| a != "--fps" && a != "1"));
            let (code, err) = microrender_cli(&args);
            assert_eq!(code, 0, "{err}");
            let framed = std::fs::read(dir.join(format!("{name}_0{frame}.exr"))).unwrap();
            assert!(
                framed == std::fs::read(&single).unwrap(),
                "{name}: frame {frame} differs from its own run"
            );
            let (_, _, px) = microrender::film::read_image(&single).unwrap();
            assert!(
                px.iter().any(|p| p.max_element() > 0.0),
                "{name}: frame {frame} is black"
            );
        }
    }
    // Usage errors (exit 2), before any work.
    let scene = dir.join("camera.gltf");
    for bad in [
        &["--frames", "3..1"][..],
        &["--frames", "1..x"],
        &["--frames", "0..2", "--time", "1"],
        &["--frames", "0..1", "--fps", "0"],
        &["--time", "1", "--fps", "12"],
        &["--frames", "0..1000", "--fps", "1e-40"],
    ] {
        let mut args = vec!["render", scene.to_str().unwrap(), "-o", "/tmp/x_#.png"];
        args.extend(bad);
        let (code, err) = microrender_cli(&args);
        assert_eq!(code, 2, "{bad:?}: {err}");
    }
    // A later frame's name taken by a folder: refused before the first frame, not when it comes.
    let taken = dir.join("taken");
    std::fs::create_dir_all(taken.join("f_2.png")).unwrap();
    let out = taken.join("f_#.png");
    let (code, err) = microrender_cli(&[
        "render",
        scene.to_str().unwrap(),
        "--frames",
        "0..2",
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("f_2.png"), "{err}");
    assert!(
        !taken.join("f_0.png").exists(),
        "a frame was rendered first"
    );
}

/// Gives the document's material a base colour texture from the file `base` (beside the
/// document) and an embedded metallic-roughness map whose metal (blue) varies.
fn textured_material(d: &mut Value, base: &str) {
    let mr = png(2, 1, vec![0, 255, 0, 0, 128, 255]);
    d["images"] = json!([
        {"uri": base},
        {"uri": format!("data:image/png;base64,{}", b64(&mr))}
    ]);
    d["textures"] = json!([{"source": 0}, {"source": 1}]);
    d["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] = json!({"index": 0});
    d["materials"][0]["pbrMetallicRoughness"]["metallicRoughnessTexture"] = json!({"index": 1});
}

/// Loads that share their options share a cache (`--frames`): a second load takes the
/// first one's decoded images, the metal weights derived from them included, and its scene hash
/// is the same; a texture file rewritten in between is read again.
#[test]
fn loads_with_shared_options_reuse_images_and_tangents() {
    let dir = tmpdir("imgcache");
    std::fs::write(dir.join("base.png"), png_2x2()).unwrap();
    let (doc, _) = minimal(json!([]), |d| textured_material(d, "base.png"));
    let p = dir.join("scene.gltf");
    std::fs::write(&p, serde_json::to_vec(&doc).unwrap()).unwrap();
    let opts = LoadOptions::default();
    let a = load(&p, &opts).unwrap();
    assert_eq!(
        a.images.len(),
        3,
        "base colour, metallic-roughness, metal weight"
    );
    assert_eq!(opts.cache.reused(), (0, 0));
    let b = load(&p, &opts.clone()).unwrap();
    assert_eq!(opts.cache.reused(), (3, 0));
    for (x, y) in a.images.iter().zip(&b.images) {
        assert!(std::sync::Arc::ptr_eq(x, y));
    }
    let hash = microrender::photon::cache::scene_hash;
    assert_eq!(hash(&a), hash(&b));
    // Without the shared cache: decoded anew, the same hash.
    let fresh = load(&p, &LoadOptions::default()).unwrap();
    assert!(!std::sync::Arc::ptr_eq(&a.images[0], &fresh.images[0]));
    assert_eq!(hash(&a), hash(&fresh));
    // The base colour rewritten (another size): read again, and the hash follows it.
    std::fs::write(dir.join("base.png"), png(1, 1, vec![10, 20, 30])).unwrap();
    let c = load(&p, &opts).unwrap();
    assert_eq!((c.images[0].width, c.images[0].height), (1, 1));
    assert_ne!(hash(&a), hash(&c));
    assert!(std::sync::Arc::ptr_eq(&a.images[1], &c.images[1]));
    // MikkTSpace tangents (a normal map without TANGENT) are kept too, and equal a fresh load's.
    let doc = normal_mapped_quad_doc(
        [[0., 1.], [1., 1.], [1., 0.], [0., 0.3]],
        None,
        Vec3::new(0.6, 0.0, 0.8),
    );
    std::fs::write(&p, serde_json::to_vec(&doc).unwrap()).unwrap();
    let opts = LoadOptions::default();
    let first = load(&p, &opts).unwrap();
    let again = load(&p, &opts).unwrap();
    assert_eq!(opts.cache.reused(), (1, 1));
    assert!(!first.tangents.is_empty());
    assert_eq!(first.tangents, again.tangents);
    assert_eq!(first.positions, again.positions);
    assert_eq!(hash(&first), hash(&again));
}

fn load_at(doc: &Value, name: &str, time: Option<f32>) -> microrender::Result<Scene> {
    let p = tmpdir("anim").join(format!("{name}.gltf"));
    std::fs::write(&p, serde_json::to_vec(doc).unwrap()).unwrap();
    load(
        &p,
        &LoadOptions {
            time,
            ..Default::default()
        },
    )
}

/// `--time` poses the camera and the meshes from the file's animations (a mesh keyed in place
/// stays bit for bit where it was); without it the file
/// loads as its nodes stand, with a warning that names the animations left out.
#[test]
fn animations_pose_the_camera_and_meshes_at_the_time_asked() {
    let doc = animated_doc([0.0, 2.0], |_| {});
    let still = load_at(&doc, "still", None).unwrap();
    assert!(
        still
            .warnings
            .iter()
            .any(|w| w.contains("1 animation(s) (keys from 0 s to 2 s) not played")),
        "{:?}",
        still.warnings
    );
    assert_eq!(
        still.camera.to_world.w_axis.truncate(),
        Vec3::new(0.0, 0.0, 5.0)
    );
    for (t, cam_x, lift, turned) in [
        (-1.0, 0.0, 0.0, false),
        (0.5, 0.5, 0.75, false),
        (1.0, 1.0, 1.5, false),
        (2.0, 2.0, 3.0, true),
        (7.0, 2.0, 3.0, true),
    ] {
        let sc = load_at(&doc, "posed", Some(t)).unwrap();
        let outside = sc
            .warnings
            .iter()
            .any(|w| w.contains("lies outside the animations"));
        assert_eq!(
            outside,
            !(0.0..=2.0).contains(&t),
            "t {t}: {:?}",
            sc.warnings
        );
        let o = sc.camera.to_world.w_axis.truncate();
        assert!(
            (o - Vec3::new(cam_x, 0.0, 5.0)).length() < 1e-5,
            "t {t}: camera at {o}"
        );
        // Our cameras look down +z of `to_world`, the glTF node's −z: −z before the turn, −x
        // after a quarter turn about y.
        let look = sc.camera.to_world.z_axis.truncate();
        let want = if turned {
            Vec3::new(-1.0, 0.0, 0.0)
        } else {
            Vec3::new(0.0, 0.0, -1.0)
        };
        assert!((look - want).length() < 1e-5, "t {t}: looks along {look}");
        let ys: Vec<f32> = sc.positions.iter().map(|p| p.y).collect();
        let lowest = ys.iter().fold(f32::INFINITY, |m, &y| m.min(y));
        assert!(
            (lowest - lift).abs() < 1e-5,
            "t {t}: triangle's lowest y {lowest}"
        );
    }
}

#[test]
fn malformed_animations_are_errors_naming_the_channel() {
    let backwards = animated_doc([1.0, 0.5], |_| {});
    let m = err_msg(load_at(&backwards, "backwards", Some(0.7)));
    assert!(
        m.contains("animation 0 ('fly') channel 0") && m.contains("must increase"),
        "{m}"
    );
    let matrix = animated_doc([0.0, 2.0], |d| {
        d["nodes"][1] = json!({"camera": 0, "matrix": [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,5,1]});
    });
    let m = err_msg(load_at(&matrix, "matrix", Some(1.0)));
    assert!(
        m.contains("node 1 is animated but given as a matrix"),
        "{m}"
    );
    // A part animated twice (two Blender actions on one object): the first plays, with a warning.
    let twice = animated_doc([0.0, 2.0], |d| {
        d["animations"][0]["channels"][2]["target"] = json!({"node": 1, "path": "translation"});
    });
    let sc = load_at(&twice, "twice", Some(1.0)).unwrap();
    assert!(
        sc.warnings.iter().any(|w| w.contains("animated again")),
        "{:?}",
        sc.warnings
    );
    assert!((sc.camera.to_world.w_axis.truncate() - Vec3::new(1.0, 0.0, 5.0)).length() < 1e-5);
    // The same files load without --time: nothing is sampled.
    assert!(load_at(&backwards, "backwards_still", None).is_ok());
    // A channel aimed at a node that does not exist, or at no property we know, is refused
    // with or without --time (the gltf crate unwrapped the node: a panic).
    for (target, expect) in [
        (
            json!({"node": 50, "path": "translation"}),
            "targets node 50 of",
        ),
        (
            json!({"node": 1, "path": "pointer"}),
            "targets a property other than",
        ),
    ] {
        let bad = animated_doc([0.0, 2.0], |d| {
            d["animations"][0]["channels"][0]["target"] = target;
        });
        for time in [None, Some(0.5)] {
            let m = err_msg(load_at(&bad, "bad_target", time));
            assert!(
                m.contains("animation 0 channel 0") && m.contains(expect),
                "{m}"
            );
        }
    }
}

/// Values glTF bounds, out of their bounds, are errors naming the material (and the JSON place)
/// or light: they were clamped without a word (a roughness of −1 rendered a mirror), or not
/// checked at all (a base colour of 2 reflected twice the light it received).
#[test]
fn out_of_range_factors_and_cone_angles_are_errors() {
    for (edit, expect) in [
        (
            json!({"pbrMetallicRoughness": {"roughnessFactor": -1.0}}),
            "materials[0].pbrMetallicRoughness.roughnessFactor -1 lies outside [0, 1]",
        ),
        (
            json!({"pbrMetallicRoughness": {"roughnessFactor": 5.0}}),
            "roughnessFactor 5 lies outside",
        ),
        (
            json!({"pbrMetallicRoughness": {"metallicFactor": 1.5}}),
            "metallicFactor 1.5 lies outside",
        ),
        (
            json!({"pbrMetallicRoughness": {"baseColorFactor": [2.0, 0.8, 0.8, 1.0]}}),
            "materials[0].pbrMetallicRoughness.baseColorFactor[0] 2 lies outside [0, 1]",
        ),
        (
            json!({"pbrMetallicRoughness": {"baseColorFactor": [0.5, 0.5, 0.5, -0.5]}}),
            "materials[0].pbrMetallicRoughness.baseColorFactor[3] -0.5 lies outside",
        ),
        (
            json!({"emissiveFactor": [1.0, 3.0, 1.0]}),
            "materials[0].emissiveFactor[1] 3 lies outside",
        ),
        (
            json!({"occlusionTexture": {"index": 0, "strength": 1.5}}),
            "materials[0].occlusionTexture.strength 1.5 lies outside",
        ),
        (
            json!({"extensions": {"KHR_materials_specular": {"specularFactor": 1.5}}}),
            "materials[0].extensions.KHR_materials_specular.specularFactor 1.5 lies outside",
        ),
    ] {
        let (doc, _) = minimal(json!([]), |d| {
            d["materials"][0] = edit.clone();
            // Named, never read: occlusion is not rendered.
            d["textures"] = json!([{"source": 0}]);
            d["images"] = json!([{"uri": "occlusion.png"}]);
        });
        let m = err_msg(load_doc(&doc, "unit_factor"));
        assert!(
            m.contains("material 'material 0'") && m.contains(expect),
            "{m}"
        );
    }
    let (doc, _) = minimal(json!([]), |d| {
        d["extensionsUsed"] = json!(["KHR_materials_transmission"]);
        d["materials"][0]["extensions"] =
            json!({"KHR_materials_transmission": {"transmissionFactor": 2.0}});
    });
    let m = err_msg(load_doc(&doc, "transmission"));
    assert!(m.contains("transmissionFactor 2 lies outside"), "{m}");
    let (doc, _) = minimal(json!([]), |d| {
        d["materials"][0]["alphaMode"] = json!("MASK");
        d["materials"][0]["alphaCutoff"] = json!(-1.0);
    });
    let m = err_msg(load_doc(&doc, "cutoff"));
    assert!(m.contains("alphaCutoff -1 is negative"), "{m}");
    let (doc, _) = minimal(
        json!([{"extensions": {"KHR_lights_punctual": {"light": 0}}}]),
        |d| {
            d["extensionsUsed"] = json!(["KHR_lights_punctual"]);
            d["extensions"] = json!({"KHR_lights_punctual": {"lights": [{"type": "spot",
                "spot": {"innerConeAngle": 0.7, "outerConeAngle": 0.5}}]}});
        },
    );
    let m = err_msg(load_doc(&doc, "cone"));
    assert!(
        m.contains("spot cone angles inner 0.7 and outer 0.5"),
        "{m}"
    );
}

/// An emitting primitive whose triangles are all degenerate emits nothing, which is warned of;
/// the white-sky fallback no longer lights such a scene in its place. A byte-order mark before the JSON is
/// skipped, and a buffer is read no further than its byteLength (`/dev/zero` never ends).
#[test]
fn degenerate_emitters_byte_order_marks_and_endless_buffers() {
    let (doc, _) = minimal(json!([]), |d| {
        d["materials"][0]["emissiveFactor"] = json!([1.0, 1.0, 1.0]);
        // All three corners on one line.
        let flat: Vec<f32> = vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 0.0, 0.0];
        let mut bin: Vec<u8> = flat.iter().flat_map(|x| x.to_le_bytes()).collect();
        bin.extend([0u8; 24]);
        bin.extend([0u16, 1, 2, 0].iter().flat_map(|x| x.to_le_bytes()));
        // A second, whole triangle of another material: the scene keeps some geometry.
        let whole: Vec<f32> = vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        bin.extend(whole.iter().flat_map(|x| x.to_le_bytes()));
        d["buffers"][0]["uri"] = json!(format!(
            "data:application/octet-stream;base64,{}",
            b64(&bin)
        ));
        d["buffers"][0]["byteLength"] = json!(bin.len());
        d["accessors"][0]["max"] = json!([2, 0, 0]);
        d["bufferViews"]
            .as_array_mut()
            .unwrap()
            .push(json!({"buffer": 0, "byteOffset": 68, "byteLength": 36}));
        d["accessors"].as_array_mut().unwrap().push(json!({"bufferView": 3,
            "componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]}));
        d["meshes"][0]["primitives"]
            .as_array_mut()
            .unwrap()
            .push(json!({"attributes": {"POSITION": 3}, "indices": 2, "material": 1}));
        d["materials"].as_array_mut().unwrap().push(json!({}));
    });
    // No white sky stands in for it: the scene has no light then, and the error says why.
    let m = err_msg(load_doc(&doc, "degenerate_emitter"));
    assert!(m.contains("its 1 emitters emit nothing"), "{m}");
    // Beside another light it is warned of (an animation scales a lamp to 0 to switch it off).
    let mut doc = doc;
    lit(&mut doc);
    let sc = load_doc(&doc, "degenerate_emitter_lit").unwrap();
    assert!(
        sc.warnings.iter().any(|w| w.contains("mesh 0 primitive 0")
            && w.contains("degenerate: it emits nothing")),
        "{:?}",
        sc.warnings
    );
    assert_eq!(sc.lights.len(), 1);
    let (doc, _) = minimal(json!([]), |_| {});
    let p = tmpdir("bom").join("bom.gltf");
    let mut bytes = b"\xEF\xBB\xBF".to_vec();
    bytes.extend(serde_json::to_vec(&doc).unwrap());
    std::fs::write(&p, bytes).unwrap();
    assert_eq!(
        load(&p, &LoadOptions::default()).unwrap().triangles.len(),
        1
    );
    if Path::new("/dev/zero").exists() {
        let (mut doc, _) = minimal(json!([]), |_| {});
        doc["buffers"][0]["uri"] = json!("/dev/zero");
        // Zeros: every vertex at the origin, so nothing is left; but the load ends.
        let sc = load_doc(&doc, "devzero").unwrap();
        assert!(sc.triangles.is_empty());
        assert_eq!(sc.degenerate, 1);
    }
}

/// `minimal`'s triangle and, 1 above it, a lamp: the same triangle (node 1, mesh 1) with an
/// emissive material, scaled by a LINEAR animation from 1 at 0 s to 0 at 1 s.
fn fading_lamp_doc() -> Value {
    let (mut doc, _) = minimal(json!([{"mesh": 1, "translation": [0.0, 0.0, 1.0]}]), |d| {
        d["meshes"].as_array_mut().unwrap().push(
            json!({"primitives": [{"attributes": {"POSITION": 0}, "indices": 2, "material": 1}]}),
        );
        d["materials"]
            .as_array_mut()
            .unwrap()
            .push(json!({"emissiveFactor": [1.0, 1.0, 1.0]}));
    });
    let keys: Vec<f32> = vec![0.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0];
    let bin: Vec<u8> = keys.iter().flat_map(|x| x.to_le_bytes()).collect();
    doc["buffers"]
        .as_array_mut()
        .unwrap()
        .push(json!({"byteLength": bin.len(),
        "uri": format!("data:application/octet-stream;base64,{}", b64(&bin))}));
    doc["bufferViews"].as_array_mut().unwrap().extend([
        json!({"buffer": 1, "byteOffset": 0, "byteLength": 8}),
        json!({"buffer": 1, "byteOffset": 8, "byteLength": 24}),
    ]);
    doc["accessors"].as_array_mut().unwrap().extend([
        json!({"bufferView": 3, "componentType": 5126, "count": 2, "type": "SCALAR", "min": [0], "max": [1]}),
        json!({"bufferView": 4, "componentType": 5126, "count": 2, "type": "VEC3"}),
    ]);
    doc["animations"] = json!([{"samplers": [{"input": 3, "output": 4}],
        "channels": [{"sampler": 0, "target": {"node": 1, "path": "scale"}}]}]);
    doc
}

/// A lamp whose node's transform is singular (scaled to 0, in the file or by an animation at
/// the time asked) is skipped and emits nothing, as a degenerate one: warned of, and the
/// white-sky fallback does not light the scene in its place (it lit it brightly): without another
/// light, the load is an error that says why, at `--time` and in a `--frames` run. The same for a
/// spot light such a node leaves without a direction; a point light keeps shining (the node's
/// scale leaves a light's intensity alone).
#[test]
fn lamps_scaled_to_zero_keep_the_white_sky_away() {
    let no_sky = |sc: &Scene| {
        !sc.lights
            .iter()
            .any(|l| matches!(l, Light::Constant { .. }))
    };
    let doc = fading_lamp_doc();
    for t in [0.0, 0.5] {
        let sc = load_at(&doc, "lamp_on", Some(t)).unwrap();
        assert!(!sc.lights.is_empty() && no_sky(&sc), "t {t}");
    }
    let m = err_msg(load_at(&doc, "lamp_off", Some(1.0)));
    assert!(m.contains("its 1 emitters emit nothing"), "{m}");
    let mut static_off = doc.clone();
    static_off["nodes"][1]["scale"] = json!([0.0, 0.0, 0.0]);
    let m = err_msg(load_doc(&static_off, "lamp_off_static"));
    assert!(m.contains("its 1 emitters emit nothing"), "{m}");
    // Beside another light, it is warned of and the other light alone lights the scene.
    let mut lit_doc = doc.clone();
    lit(&mut lit_doc);
    let sc = load_at(&lit_doc, "lamp_off_lit", Some(1.0)).unwrap();
    assert!(
        sc.warnings.iter().any(|w| w.contains("mesh 1 primitive 0")
            && w.contains("node 1's transform is singular")
            && w.contains("emits nothing")),
        "{:?}",
        sc.warnings
    );
    assert!(matches!(sc.lights[..], [Light::Point { .. }]));
    // A frame of an animation is the load at its time: frame 1 at 1 fps is an error.
    let dir = tmpdir("lamp_frames");
    let p = dir.join("lamp.gltf");
    std::fs::write(&p, serde_json::to_vec(&doc).unwrap()).unwrap();
    let out = dir.join("f_#.png");
    let (code, err) = microrender_cli(&[
        "render",
        p.to_str().unwrap(),
        "--frames",
        "0..1",
        "--fps",
        "1",
        "--integrator",
        "path",
        "--spp",
        "1",
        "--width",
        "8",
        "--height",
        "8",
        "-q",
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("emitters emit nothing") && !err.contains("white background"),
        "{err}"
    );
    assert!(!dir.join("f_1.png").exists());
    // Punctual lights on a node scaled to 0.
    let punctual = |kind: Value| {
        minimal(
            json!([{"scale": [0.0, 0.0, 0.0], "extensions": {"KHR_lights_punctual": {"light": 0}}}]),
            |d| {
                d["extensionsUsed"] = json!(["KHR_lights_punctual"]);
                d["extensions"] = json!({"KHR_lights_punctual": {"lights": [kind]}});
            },
        )
        .0
    };
    let spot =
        punctual(json!({"type": "spot", "intensity": 100.0, "spot": {"outerConeAngle": 0.5}}));
    let m = err_msg(load_doc(&spot, "spot_off"));
    assert!(m.contains("its 1 emitters emit nothing"), "{m}");
    let point = punctual(json!({"type": "point", "intensity": 100.0}));
    let sc = load_doc(&point, "point_scaled").unwrap();
    assert!(matches!(sc.lights[..], [Light::Point { .. }]));
}

/// An emissiveFactor is bounded to [0, 1] (see `out_of_range_factors_and_cone_angles_are_errors`):
/// emission beyond 1 is KHR_materials_emissive_strength's, and loads; so does an occlusion
/// texture of strength 1 (not rendered, its strength checked).
#[test]
fn emissive_strength_scales_the_emissive_factor() {
    let (doc, _) = minimal(json!([]), |d| {
        d["extensionsUsed"] = json!(["KHR_materials_emissive_strength"]);
        d["materials"][0]["emissiveFactor"] = json!([1.0, 0.5, 1.0]);
        d["materials"][0]["occlusionTexture"] = json!({"index": 0, "strength": 1.0});
        d["materials"][0]["extensions"] =
            json!({"KHR_materials_emissive_strength": {"emissiveStrength": 4.0}});
        d["textures"] = json!([{"source": 0}]);
        d["images"] = json!([{"uri": "occlusion.png"}]);
    });
    let sc = load_doc(&doc, "strength").unwrap();
    assert!(
        matches!(sc.lights[0], Light::Area { radiance, .. } if (radiance - Rgb::new(4.0, 2.0, 4.0)).length() < 1e-6),
        "{:?}",
        sc.lights
    );
}

/// The spec fixes the accessor types of vertex attributes; another (an UNSIGNED_INT POSITION
/// read as integers rendered black in silence) is an error naming the mesh, the primitive, the
/// attribute and the accessor. TEXCOORD_n may also be normalized unsigned bytes or shorts. A
/// TANGENT of another type is named in a warning, and MikkTSpace takes over (as for any TANGENT
/// that cannot be read).
#[test]
fn vertex_attributes_of_the_wrong_type_are_errors_naming_the_accessor() {
    for (edit, expect) in [
        (
            json!({"accessor": 0, "componentType": 5125}),
            "mesh 0 primitive 0: POSITION (accessor 0) is UNSIGNED_INT VEC3",
        ),
        (
            json!({"accessor": 0, "normalized": true}),
            "POSITION (accessor 0) is normalized FLOAT VEC3",
        ),
        (
            json!({"accessor": 1, "componentType": 5121}),
            "mesh 0 primitive 0: TEXCOORD_0 (accessor 1) is UNSIGNED_BYTE VEC2",
        ),
        (
            json!({"accessor": 1, "componentType": 5122, "normalized": true}),
            "TEXCOORD_0 (accessor 1) is normalized SHORT VEC2",
        ),
        (
            json!({"attribute": "NORMAL", "accessor": 1}),
            "mesh 0 primitive 0: NORMAL (accessor 1) is FLOAT VEC2 (componentType 5126); glTF \
             requires FLOAT VEC3",
        ),
    ] {
        let (doc, _) = minimal(json!([]), |d| {
            let acc = edit["accessor"].as_u64().unwrap() as usize;
            if let Some(attribute) = edit["attribute"].as_str() {
                d["meshes"][0]["primitives"][0]["attributes"][attribute] = json!(acc);
            }
            for key in ["componentType", "normalized"] {
                if !edit[key].is_null() {
                    d["accessors"][acc][key] = edit[key].clone();
                }
            }
        });
        let m = err_msg(load_doc(&doc, "attribute_type"));
        assert!(m.contains(expect), "{m}");
    }
    for component_type in [5121, 5123] {
        let (doc, _) = minimal(json!([]), |d| {
            d["accessors"][1]["componentType"] = json!(component_type);
            d["accessors"][1]["normalized"] = json!(true);
        });
        let sc = load_doc(&doc, "normalized_uv").unwrap();
        assert_eq!(sc.triangles.len(), 1, "componentType {component_type}");
    }
    let uv = [[0., 1.], [1., 1.], [1., 0.], [0., 0.]];
    let tilt = Vec3::new(0.6, 0.0, 0.8);
    let sc = normal_mapped_quad_with(uv, Some([[0., 1., 0., 1.]; 4]), tilt, |d| {
        d["accessors"][4]["componentType"] = json!(5125);
    });
    assert!(
        sc.warnings.iter().any(|w| w.contains(
            "TANGENT (accessor 4) is UNSIGNED_INT VEC4 (componentType 5125); glTF requires FLOAT VEC4"
        ) && w.contains("MikkTSpace")),
        "{:?}",
        sc.warnings
    );
    assert!((mapped_normal(&sc, 0.3, 0.6) - tilt).length() < 0.01);
}

/// Blender's own glTF export of Principled BSDF spheres (dielectric and metal, roughness 0.3–0.8)
/// on a plane, path-traced, against Cycles' render of the same Blender scene
/// (`tests/data/blender/make.py`: Blender 5.0.1, 2048 spp, white world of radiance 1, which is the
/// light our loader gives a file without one). Measured at 128 spp: relMSE 0.0027, mean ratio
/// 1.0017; two Cycles renders differ by 0.00017. The Mitsuba plastic that glTF dielectrics were
/// before read relMSE 0.095, mean 0.82 (the rough white sphere 0.56 of Cycles', the floor 0.61).
#[test]
fn blender_principled_spheres_match_cycles() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/blender");
    let mut sc = load(&dir.join("spheres.glb"), &LoadOptions::default()).unwrap();
    sc.film.width = 160;
    sc.film.height = 64;
    let img = render_img(&sc, 128, 1);
    let (rw, rh, reference) = microrender::film::read_image(&dir.join("cycles.exr")).unwrap();
    assert_eq!((rw, rh), (160, 64));
    let m = compare::metrics(&reference, &img);
    eprintln!(
        "glTF spheres against Cycles: relMSE {:.5}, mean ratio {:.4}",
        m.relmse, m.mean_ratio
    );
    assert!(m.relmse < 0.006, "relMSE {}", m.relmse);
    assert!(
        (m.mean_ratio - 1.0).abs() < 0.01,
        "mean ratio {}",
        m.mean_ratio
    );
}

/// Blender's Principled coat, exported as KHR_materials_clearcoat (`make.py … coat`: a dark red
/// dielectric under a full coat of roughness 0.05, a white one under half a coat, a coated gold
/// metal and a coated blue dielectric), against Cycles' 2048-spp render. Cycles dims the base
/// by the coat's albedo towards the viewer only; ours is the reciprocal form (`material::coat`).
/// Sphere by sphere, the same scene with its coats stripped is far off.
#[test]
fn blender_coated_spheres_match_cycles() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/blender");
    let mut sc = load(&dir.join("coated.glb"), &LoadOptions::default()).unwrap();
    sc.film.width = 160;
    sc.film.height = 64;
    let coats: Vec<(f32, f32)> = sc
        .materials
        .iter()
        .filter_map(|m| match m.bsdf {
            Bsdf::Coated { weight, alpha, .. } => Some((weight, alpha)),
            _ => None,
        })
        .collect();
    assert_eq!(coats.len(), 4, "{:?}", sc.materials);
    assert!(coats.contains(&(0.5, 0.25 * 0.25)), "{coats:?}");
    let (rw, rh, reference) = microrender::film::read_image(&dir.join("coated.exr")).unwrap();
    assert_eq!((rw, rh), (160, 64));
    // Each sphere's mean inside a disc of 9 pixels about its centre (the spheres stand 26.7
    // pixels apart on the middle row, 12 pixels in radius).
    let sphere_means = |img: &[Rgb]| -> Vec<f32> {
        (0..4)
            .map(|k| {
                let (cx, cy) = (40.0 + 26.67 * k as f32, 32.0);
                let px: Vec<f32> = (0..64 * 160)
                    .filter(|i| {
                        let (x, y) = ((i % 160) as f32 + 0.5, (i / 160) as f32 + 0.5);
                        (x - cx).powi(2) + (y - cy).powi(2) < 81.0
                    })
                    .map(|i| img[i].x + img[i].y + img[i].z)
                    .collect();
                px.iter().sum::<f32>() / px.len() as f32
            })
            .collect()
    };
    let ours = render_img(&sc, 128, 1);
    let m = compare::metrics(&reference, &ours);
    for mat in &mut sc.materials {
        if let Bsdf::Coated { base, .. } = &mat.bsdf {
            mat.bsdf = (**base).clone();
        }
    }
    let stripped = render_img(&sc, 128, 1);
    let bare = compare::metrics(&reference, &stripped);
    let ratios = |img: &[Rgb]| -> Vec<f32> {
        let (a, b) = (sphere_means(img), sphere_means(&reference));
        a.iter().zip(&b).map(|(a, b)| a / b).collect()
    };
    let (coated_ratio, bare_ratio) = (ratios(&ours), ratios(&stripped));
    eprintln!(
        "coated glTF spheres against Cycles: relMSE {:.5}, mean ratio {:.4}, spheres {coated_ratio:.3?}; coats stripped: {:.5}, {:.4}, spheres {bare_ratio:.3?}",
        m.relmse, m.mean_ratio, bare.relmse, bare.mean_ratio
    );
    assert!(m.relmse < 0.006, "relMSE {}", m.relmse);
    assert!(
        (m.mean_ratio - 1.0).abs() < 0.01,
        "mean ratio {}",
        m.mean_ratio
    );
    // Every sphere within 3 % (the coated metal, roughness 0.5, was 8 % dark before its lobe
    // got multiple scattering; the coat's min rule still takes ~1.5 % of it).
    for k in 0..4 {
        assert!(
            (coated_ratio[k] - 1.0).abs() < 0.03,
            "sphere {k}: {coated_ratio:?}"
        );
    }
    assert!(coated_ratio[2] > bare_ratio[2], "{coated_ratio:?}");
    // Without their coats the fully coated dielectrics are 10 % dark or more.
    assert!(
        bare_ratio[0] < 0.92 && bare_ratio[3] < 0.92,
        "{bare_ratio:?}"
    );
}

/// Blender's OBJ exporter with its PBR extensions (`Pr`, `Pm`, `Pc` = 4 × Coat Weight, `Pcr`,
/// Specular IOR Level as `Ks`) writes the coated spheres' materials into `coated.mtl`: each
/// loads as the same BSDF as the glb's material of that name, up to the MTL's six decimals.
#[test]
fn blender_mtl_pbr_extensions_match_its_gltf() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/blender");
    let gltf = load(&dir.join("coated.glb"), &LoadOptions::default()).unwrap();
    let tmp = std::env::temp_dir().join(format!("mr_mtl_pbr_{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    std::fs::copy(dir.join("coated.mtl"), tmp.join("coated.mtl")).unwrap();
    let mut obj = String::from("mtllib coated.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\n");
    for name in ["s0", "s1", "s2", "s3", "floor"] {
        obj.push_str(&format!("usemtl {name}\nf 1 2 3\n"));
    }
    std::fs::write(tmp.join("coated.obj"), obj).unwrap();
    let sc = load(&tmp.join("coated.obj"), &LoadOptions::default()).unwrap();
    std::fs::remove_dir_all(&tmp).ok();
    let close = |a: &Bsdf, b: &Bsdf| {
        // Equal up to the text's rounding: compare the debug forms' numbers.
        let nums = |b: &Bsdf| -> Vec<f64> {
            format!("{b:?}")
                .split(|c: char| !(c.is_ascii_digit() || c == '.' || c == '-' || c == 'e'))
                .filter_map(|w| w.parse::<f64>().ok())
                .collect()
        };
        let (x, y) = (nums(a), nums(b));
        let shape = |b: &Bsdf| {
            format!("{b:?}")
                .chars()
                .filter(|c| c.is_alphabetic())
                .collect::<String>()
        };
        shape(a) == shape(b)
            && x.len() == y.len()
            && x.iter()
                .zip(&y)
                .all(|(p, q)| (p - q).abs() <= 1e-5 * (1.0 + p.abs()))
    };
    for name in ["s0", "s1", "s2", "s3", "floor"] {
        let find = |s: &Scene| {
            s.materials
                .iter()
                .find(|m| m.name == name)
                .unwrap()
                .bsdf
                .clone()
        };
        let (a, b) = (find(&gltf), find(&sc));
        assert!(close(&a, &b), "{name}:\n glTF {a:?}\n MTL  {b:?}");
    }
    assert!(matches!(
        sc.materials.iter().find(|m| m.name == "s2").unwrap().bsdf,
        Bsdf::Coated { .. }
    ));
}

/// KHR_materials_clearcoat: factor and roughness make the coat (roughness² its α); factor 0 or
/// no extension leaves none; a factor outside [0, 1] or a texture index that names nothing is an
/// error naming the field; the coat's normal texture is warned of.
#[test]
fn clearcoat_extension_makes_a_coat() {
    let with = |ext: serde_json::Value| {
        let (doc, _) = minimal(json!([]), |d| {
            d["extensionsUsed"] = json!(["KHR_materials_clearcoat"]);
            d["materials"][0]["extensions"] = json!({ "KHR_materials_clearcoat": ext });
        });
        load_doc(&doc, "clearcoat")
    };
    let sc = with(
        json!({"clearcoatFactor": 0.8, "clearcoatRoughnessFactor": 0.2,
        "clearcoatNormalTexture": {"index": 0}}),
    )
    .unwrap();
    match &sc.materials[0].bsdf {
        Bsdf::Coated {
            weight, eta, alpha, ..
        } => {
            assert_eq!((*weight, *eta), (0.8, 1.5));
            assert!((alpha - 0.04).abs() < 1e-6, "{alpha}");
        }
        other => panic!("no coat: {other:?}"),
    }
    assert!(
        sc.warnings
            .iter()
            .any(|w| w.contains("clearcoat normal texture is ignored")),
        "{:?}",
        sc.warnings
    );
    assert!(
        !sc.warnings
            .iter()
            .any(|w| w.contains("extensions not read"))
    );
    let sc = with(json!({"clearcoatRoughnessFactor": 0.2})).unwrap();
    assert!(!matches!(sc.materials[0].bsdf, Bsdf::Coated { .. }));
    let m = err_msg(with(json!({"clearcoatFactor": 1.5})));
    assert!(
        m.contains("materials[0].extensions.KHR_materials_clearcoat.clearcoatFactor")
            && m.contains("[0, 1]"),
        "{m}"
    );
    let m = err_msg(with(
        json!({"clearcoatFactor": 1.0, "clearcoatTexture": {"index": 7}}),
    ));
    assert!(
        m.contains("clearcoatTexture.index") && m.contains("names no texture"),
        "{m}"
    );
}

/// KHR_materials_specular: the factor and the colour weigh the coat per channel (the colour at
/// every angle, with a warning, since glTF tints F0 only); a negative colour is an error.
#[test]
fn specular_colour_weighs_the_coat() {
    let (doc, _) = minimal(json!([]), |d| {
        d["extensionsUsed"] = json!(["KHR_materials_specular"]);
        d["materials"][0]["extensions"] = json!({"KHR_materials_specular":
            {"specularFactor": 0.5, "specularColorFactor": [1.0, 0.5, 2.0]}});
        d["materials"][0]["pbrMetallicRoughness"]["metallicFactor"] = json!(0.0);
    });
    let sc = load_doc(&doc, "specular_colour").unwrap();
    assert!(
        matches!(sc.materials[0].bsdf, Bsdf::Plastic { specular, .. } if specular == Rgb::new(0.5, 0.25, 0.5)),
        "{:?}",
        sc.materials[0].bsdf
    );
    assert!(
        sc.warnings
            .iter()
            .any(|w| w.contains("tints the whole coat") && w.contains("clamped"))
    );
    let (doc, _) = minimal(json!([]), |d| {
        d["extensionsUsed"] = json!(["KHR_materials_specular"]);
        d["materials"][0]["extensions"] =
            json!({"KHR_materials_specular": {"specularColorFactor": [1.0, -0.5, 1.0]}});
    });
    let m = err_msg(load_doc(&doc, "specular_colour_negative"));
    assert!(
        m.contains("specularColorFactor") && m.contains("negative"),
        "{m}"
    );
}
