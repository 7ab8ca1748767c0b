//! glTF 2.0 scenes (`.gltf` with external or embedded buffers, `.glb`) through the `gltf` crate.
//!
//! Conventions and unit conversions, stated once:
//! - glTF is y-up, right-handed, metres; positions are used as they are.
//! - glTF UV v = 0 is the image's *top* row; our v = 0 is the bottom, so v' = 1 − v.
//! - Cameras look down their node's −z with +y up and +x right; ours look down +z with +x left, so
//!   our camera-to-world is the node's world matrix times diag(−1, 1, −1).
//! - KHR_lights_punctual is photometric. We divide by 683 lm/W (the luminous efficacy that defines
//!   the candela at 555 nm): point/spot intensity in cd (lm/sr) → W/sr, directional illuminance in
//!   lux (lm/m²) → W/m². Spot cones: full intensity inside `innerConeAngle`, zero outside
//!   `outerConeAngle`.
//! - Emission: `emissiveFactor × KHR_materials_emissive_strength` (× the mean of the emissive
//!   texture, when there is one) is the radiance of area lights, as written (no photometric unit).
//! - Metallic–roughness: [`super::pbr`] (IOR from KHR_materials_ior, default 1.5; α =
//!   roughness²; the coat's weight from KHR_materials_specular's `specularFactor`, 0 leaving
//!   pure Lambert; KHR_materials_transmission's factor as the glass's share, tinted by the base
//!   colour); KHR_materials_clearcoat as a clear coat of IOR 1.5 over all of it
//!   ([`Bsdf::Coated`](crate::material::Bsdf)), its textures reduced to their means.
//! - Opaque materials are two-sided whatever `doubleSided` says (a path tracer has no back-face
//!   culling to emulate; back faces of single-sided meshes would otherwise render black).
//! - Missing normals are replaced by flat face normals, as the specification requires.
//! - A file without any light gets a uniform white background of radiance 1, with a warning; one
//!   whose emitters all emit nothing (degenerate, or on a node scaled to 0) is an error instead.

use super::LoadOptions;
use super::animation::{Interpolation, Pose, Track};
use super::pbr::MetallicRoughness;
use super::reuse::LoadCache;
use crate::camera::{Camera, FovAxis, Projection};
use crate::error::{Error, Result};
use crate::light::Light;
use crate::material::{Coating, Material, NormalDetail};
use crate::math::{Mat4, Rgb, Vec2, Vec3};
use crate::scene::Scene;
use crate::scene::tangents::TangentMesh;
use crate::texture::{ColorSpace, Image, Tex, alpha_coverage};
use glam::{Affine2, Quat, Vec4};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Luminous efficacy used to turn lumens into watts.
pub const LM_PER_W: f32 = 683.0;

/// Node nesting limit (the hierarchy must be a forest; this also stops cycles).
const MAX_NODE_DEPTH: u32 = 256;
/// Upper bound on triangles after instancing of meshes by many nodes: 1 M plus 100 per byte of
/// input (JSON and buffers), at most 50 M, so that a small file cannot exhaust memory.
fn max_triangles(input_bytes: usize) -> usize {
    input_bytes
        .saturating_mul(100)
        .saturating_add(1 << 20)
        .min(50_000_000)
}

/// A scene material id and its emission (radiance, two-sided) when it emits.
type MaterialEntry = (u32, Option<(Rgb, bool)>);

struct Ctx<'a> {
    file: &'a Path,
    dir: PathBuf,
    doc: &'a gltf::Document,
    buffers: Vec<Vec<u8>>,
    scene: Scene,
    /// glTF material index (or `None`: the default material) → (scene material id, emission).
    materials: HashMap<Option<usize>, MaterialEntry>,
    /// glTF material index → its KHR_texture_transform, applied to the UVs of the primitives
    /// that use the material (the scene's textures have no transform of their own).
    uv_transforms: HashMap<Option<usize>, Affine2>,
    /// glTF image index, colour space → scene image id.
    images: HashMap<(usize, bool), u32>,
    camera: Option<Camera>,
    aspect: Option<f32>,
    max_triangles: usize,
    /// What loads of one run share (`LoadOptions::cache`).
    cache: LoadCache,
    /// glTF node index → its animated parts at `--time` (empty without it).
    poses: HashMap<usize, Pose>,
}

fn err(file: &Path, msg: impl Into<String>) -> Error {
    Error::scene(file, None, msg)
}

impl Ctx<'_> {
    fn err(&self, msg: impl Into<String>) -> Error {
        err(self.file, msg)
    }

    /// Only TEXCOORD_0 is read: say so for a texture that asks for another set.
    fn warn_tex_coord(&mut self, material: &str, texture: &str, set: u32) {
        if set != 0 {
            self.warn(format!(
                "material '{material}': the {texture} texture uses TEXCOORD_{set}; TEXCOORD_0 is read"
            ));
        }
    }

    fn warn(&mut self, msg: impl AsRef<str>) {
        let w = format!("{}: {}", self.file.display(), msg.as_ref());
        if !self.scene.warnings.contains(&w) {
            self.scene.warnings.push(w);
        }
    }

    /// The bytes of a buffer view, bounds-checked against the loaded buffer.
    fn view_bytes(&self, view: &gltf::buffer::View, what: &str) -> Result<&[u8]> {
        let b = view.buffer().index();
        let data = self
            .buffers
            .get(b)
            .ok_or_else(|| self.err(format!("{what}: buffer {b} is missing")))?;
        let (off, len) = (view.offset(), view.length());
        match off.checked_add(len) {
            Some(end) if end <= data.len() => Ok(&data[off..end]),
            _ => Err(self.err(format!(
                "{what}: bufferView {} (offset {off}, length {len}) exceeds buffer {b} of {} bytes",
                view.index(),
                data.len()
            ))),
        }
    }

    /// Reads an accessor as `n` floats per element (normalized integers mapped to [0, 1] / [−1, 1]).
    fn read_f32(&self, acc: &gltf::Accessor, n: usize, what: &str) -> Result<Vec<f32>> {
        use gltf::accessor::{DataType, Dimensions};
        let what = format!("{what} (accessor {})", acc.index());
        let dims = match acc.dimensions() {
            Dimensions::Scalar => 1,
            Dimensions::Vec2 => 2,
            Dimensions::Vec3 => 3,
            Dimensions::Vec4 => 4,
            _ => 0,
        };
        if dims != n {
            return Err(self.err(format!(
                "{what}: expected {n} components, found {:?}",
                acc.dimensions()
            )));
        }
        if acc.sparse().is_some() {
            return Err(self.err(format!("{what}: sparse accessors are not supported")));
        }
        let view = acc
            .view()
            .ok_or_else(|| self.err(format!("{what}: accessor has no bufferView")))?;
        let bytes = self.view_bytes(&view, &what)?;
        let csize = match acc.data_type() {
            DataType::I8 | DataType::U8 => 1,
            DataType::I16 | DataType::U16 => 2,
            DataType::U32 | DataType::F32 => 4,
        };
        if !(acc.offset() + view.offset()).is_multiple_of(csize)
            || view.stride().unwrap_or(0) % csize != 0
        {
            // The spec's alignment rule: a misaligned float accessor read shifted bytes, and
            // the mesh vanished as degenerate.
            return Err(self.err(format!(
                "{what}: byteOffset {} (bufferView {} at {}, stride {:?}) is not a multiple of \
                 the component size {csize}",
                acc.offset(),
                view.index(),
                view.offset(),
                view.stride()
            )));
        }
        let elem = csize * n;
        let stride = view.stride().unwrap_or(elem);
        let count = acc.count();
        if stride < elem {
            return Err(self.err(format!(
                "{what}: byteStride {stride} is smaller than an element ({elem} bytes)"
            )));
        }
        let need = if count == 0 {
            Some(0)
        } else {
            (count - 1)
                .checked_mul(stride)
                .and_then(|x| x.checked_add(elem))
                .and_then(|x| x.checked_add(acc.offset()))
        };
        match need {
            Some(end) if end <= bytes.len() => {}
            _ => {
                return Err(self.err(format!(
                    "{what}: {count} elements do not fit in bufferView {} of {} bytes",
                    view.index(),
                    bytes.len()
                )));
            }
        }
        let norm = acc.normalized();
        let mut out = Vec::with_capacity(count * n);
        for i in 0..count {
            let base = acc.offset() + i * stride;
            for c in 0..n {
                let p = &bytes[base + c * csize..base + (c + 1) * csize];
                let v = match acc.data_type() {
                    DataType::F32 => f32::from_le_bytes([p[0], p[1], p[2], p[3]]),
                    DataType::U8 => p[0] as f32 / if norm { 255.0 } else { 1.0 },
                    DataType::I8 => {
                        let x = p[0] as i8 as f32;
                        if norm { (x / 127.0).max(-1.0) } else { x }
                    }
                    DataType::U16 => {
                        u16::from_le_bytes([p[0], p[1]]) as f32 / if norm { 65535.0 } else { 1.0 }
                    }
                    DataType::I16 => {
                        let x = i16::from_le_bytes([p[0], p[1]]) as f32;
                        if norm { (x / 32767.0).max(-1.0) } else { x }
                    }
                    DataType::U32 => u32::from_le_bytes([p[0], p[1], p[2], p[3]]) as f32,
                };
                if !v.is_finite() {
                    return Err(self.err(format!("{what}: element {i} is not finite")));
                }
                out.push(v);
            }
        }
        Ok(out)
    }

    fn read_indices(&self, acc: &gltf::Accessor, nverts: usize, what: &str) -> Result<Vec<u32>> {
        use gltf::accessor::{DataType, Dimensions};
        let what = format!("{what} (accessor {})", acc.index());
        if acc.dimensions() != Dimensions::Scalar || acc.sparse().is_some() {
            return Err(self.err(format!("{what}: indices must be a dense scalar accessor")));
        }
        let csize = match acc.data_type() {
            DataType::U8 => 1,
            DataType::U16 => 2,
            DataType::U32 => 4,
            t => return Err(self.err(format!("{what}: index type {t:?} is not unsigned"))),
        };
        let view = acc
            .view()
            .ok_or_else(|| self.err(format!("{what}: accessor has no bufferView")))?;
        let bytes = self.view_bytes(&view, &what)?;
        let stride = view.stride().unwrap_or(csize).max(csize);
        let count = acc.count();
        let need = if count == 0 {
            Some(0)
        } else {
            (count - 1)
                .checked_mul(stride)
                .and_then(|x| x.checked_add(csize + acc.offset()))
        };
        if need.is_none_or(|e| e > bytes.len()) {
            return Err(self.err(format!(
                "{what}: {count} indices do not fit in bufferView {}",
                view.index()
            )));
        }
        let mut out = Vec::with_capacity(count);
        for i in 0..count {
            let p = &bytes[acc.offset() + i * stride..];
            let v = match csize {
                1 => p[0] as u32,
                2 => u16::from_le_bytes([p[0], p[1]]) as u32,
                _ => u32::from_le_bytes([p[0], p[1], p[2], p[3]]),
            };
            if v as usize >= nverts {
                return Err(self.err(format!(
                    "{what}: index {v} at position {i} is out of range ({nverts} vertices)"
                )));
            }
            out.push(v);
        }
        Ok(out)
    }

    /// Loads glTF image `img` once per colour space.
    fn image(&mut self, img: gltf::Image, cs: ColorSpace) -> Result<u32> {
        let key = (img.index(), cs == ColorSpace::Srgb);
        if let Some(&id) = self.images.get(&key) {
            return Ok(id);
        }
        let what = format!("image {}", img.index());
        let cache = &self.cache;
        let decoded = match img.source() {
            gltf::image::Source::View { view, mime_type } => {
                let bytes = self.view_bytes(&view, &what)?;
                let ext = match mime_type {
                    "image/jpeg" => "jpg",
                    "image/png" => "png",
                    _ => "bin",
                };
                let name = self.file.with_extension(format!("{}.{ext}", img.index()));
                cache.image_bytes(bytes, &name, cs)
            }
            gltf::image::Source::Uri { uri, .. } => {
                if uri.starts_with("data:") {
                    let data =
                        gltf::buffer::Data::from_source(gltf::buffer::Source::Uri(uri), None)
                            .map_err(|e| self.err(format!("{what}: bad data URI: {e}")))?;
                    cache.image_bytes(&data.0, &self.file.with_extension("embedded"), cs)
                } else {
                    let path = self.dir.join(percent_decode(uri));
                    if !path.is_file() {
                        let why = super::missing(&path);
                        return Err(self.err(format!("{what}: file '{}' {why}", path.display())));
                    }
                    cache.image_file(&path, cs)
                }
            }
        }
        .map_err(|e| self.err(format!("{what}: {e}")))?;
        let id = self.scene.images.len() as u32;
        self.scene.images.push(decoded);
        self.images.insert(key, id);
        Ok(id)
    }

    /// KHR_materials_clearcoat: the coat's weight and GGX α (`None` without a coat). A coat
    /// keeps one weight and one roughness, so textures are reduced to their means (the weight's
    /// red channel; the roughness's green one, averaged as α, as the base's roughness is); the
    /// coat's own normal map is not read (it follows the base's shading normal).
    fn clearcoat(&mut self, m: &gltf::Material, name: &str) -> Result<Option<(f32, f32)>> {
        let Some(ext) = m
            .extensions()
            .and_then(|e| e.get("KHR_materials_clearcoat"))
        else {
            return Ok(None);
        };
        let place = |field: &str| {
            let f = format!("extensions.KHR_materials_clearcoat.{field}");
            m.index()
                .map_or(f.clone(), |i| format!("materials[{i}].{f}"))
        };
        let factor = |field: &str| -> std::result::Result<f32, String> {
            match ext.get(field) {
                None => Ok(0.0),
                Some(v) => match v.as_f64() {
                    Some(x) if (0.0..=1.0).contains(&x) => Ok(x as f32),
                    _ => Err(format!(
                        "material '{name}': {} {v} must be a number in [0, 1]",
                        place(field)
                    )),
                },
            }
        };
        let mut weight = factor("clearcoatFactor").map_err(|e| self.err(e))?;
        let rough = factor("clearcoatRoughnessFactor").map_err(|e| self.err(e))?;
        let mut alpha = (rough * rough).max(1e-3);
        // A texture's texels (linear), found by its `index`.
        let mut texels = |field: &str| -> Result<Option<Vec<Rgb>>> {
            let Some(info) = ext.get(field) else {
                return Ok(None);
            };
            let index = info.get("index").and_then(|i| i.as_u64());
            let Some(texture) = index.and_then(|i| self.doc.textures().nth(i as usize)) else {
                return Err(self.err(format!(
                    "material '{name}': {} names no texture of the file's {}",
                    place(&format!("{field}.index")),
                    self.doc.textures().len()
                )));
            };
            let id = self.image(texture.source(), ColorSpace::Linear)?;
            Ok(Some(self.scene.images[id as usize].rgb.clone()))
        };
        let (weight_texels, rough_texels) = (
            texels("clearcoatTexture")?,
            texels("clearcoatRoughnessTexture")?,
        );
        if let Some(t) = weight_texels {
            weight *= t.iter().map(|c| c.x).sum::<f32>() / t.len().max(1) as f32;
            self.warn(format!(
                "material '{name}': the clearcoat texture is reduced to its mean (weight {weight:.3})"
            ));
        }
        if let Some(t) = rough_texels {
            alpha = (t.iter().map(|c| (c.y * rough).powi(2)).sum::<f32>() / t.len().max(1) as f32)
                .max(1e-3);
            self.warn(format!(
                "material '{name}': the clearcoat roughness texture is reduced to its mean (roughness {:.3})",
                alpha.sqrt()
            ));
        }
        if ext.get("clearcoatNormalTexture").is_some() {
            self.warn(format!(
                "material '{name}': the clearcoat normal texture is ignored (the coat follows the base's normal)"
            ));
        }
        Ok((weight > 0.0).then_some((weight, alpha)))
    }

    fn material(&mut self, m: gltf::Material) -> Result<MaterialEntry> {
        let key = m.index();
        if let Some(&v) = self.materials.get(&key) {
            return Ok(v);
        }
        let name = m
            .name()
            .map(String::from)
            .unwrap_or_else(|| key.map_or("default".into(), |i| format!("material {i}")));
        // The JSON place of a material's property, for messages (the default material has
        // none, and its factors are in range).
        let place =
            |field: &str| key.map_or(field.to_string(), |i| format!("materials[{i}].{field}"));
        // glTF bounds its factors to [0, 1]; one outside is a broken file: clamped in silence, a
        // roughness of −1 became a mirror, and a base colour of 2 reflected more light than came.
        let unit = |field: &str, v: f32| -> Result<f32> {
            if (0.0..=1.0).contains(&v) {
                Ok(v)
            } else {
                Err(err(
                    self.file,
                    format!(
                        "material '{name}': {} {v} lies outside [0, 1]",
                        place(field)
                    ),
                ))
            }
        };
        let pbr = m.pbr_metallic_roughness();
        for (c, v) in pbr.base_color_factor().into_iter().enumerate() {
            unit(&format!("pbrMetallicRoughness.baseColorFactor[{c}]"), v)?;
        }
        // Not rendered, but a strength outside [0, 1] is as broken as any other factor.
        if let Some(occlusion) = m.occlusion_texture() {
            unit("occlusionTexture.strength", occlusion.strength())?;
        }
        let [r, g, b, a] = pbr.base_color_factor();
        let base_rgb = Rgb::new(r, g, b);
        let mut base_mean = base_rgb;
        let mut base_alpha_tex = None;
        let base = match pbr.base_color_texture() {
            Some(info) => {
                self.warn_tex_coord(&name, "base colour", info.tex_coord());
                let id = self.image(info.texture().source(), ColorSpace::Srgb)?;
                base_mean = self.scene.images[id as usize].mean() * base_rgb;
                if self.scene.images[id as usize].alpha.is_some() {
                    base_alpha_tex = Some(id);
                }
                Tex::Image {
                    id,
                    scale: base_rgb,
                }
            }
            None => Tex::Const(base_rgb),
        };
        let mut metallic = unit("pbrMetallicRoughness.metallicFactor", pbr.metallic_factor())?;
        let mut rough = unit(
            "pbrMetallicRoughness.roughnessFactor",
            pbr.roughness_factor(),
        )?;
        let mut alpha = (rough * rough).max(1e-3);
        // Metalness textured (blue channel, the weight of the metal lobe); roughness (green) as the
        // mean α over the texture, since lobes keep one roughness.
        let mut metal_weight = None;
        if let Some(info) = pbr.metallic_roughness_texture() {
            self.warn_tex_coord(&name, "metallic-roughness", info.tex_coord());
            let id = self.image(info.texture().source(), ColorSpace::Linear)?;
            let im = self.scene.images[id as usize].clone();
            let metallic_factor = metallic;
            let texels = im.rgb.len().max(1) as f32;
            let metal: Vec<Rgb> = im
                .rgb
                .iter()
                .map(|c| Rgb::splat((c.z * metallic).clamp(0.0, 1.0)))
                .collect();
            alpha = (im
                .rgb
                .iter()
                .map(|c| (c.y * rough).clamp(0.0, 1.0).powi(2))
                .sum::<f32>()
                / texels)
                .max(1e-3);
            rough = alpha.sqrt();
            metallic = metal.iter().map(|c| c.x).sum::<f32>() / texels;
            let uniform = metal.iter().all(|c| c.x == metal[0].x);
            let varies = im.rgb.iter().any(|c| (c.y - im.rgb[0].y).abs() > 1e-3);
            if !uniform {
                // Kept with the decoded images, under the source's content: a frame shares the
                // last frame's copy, hashed once.
                let key = format!(
                    "metal weight ×{:08x} of {:016x} {}×{}",
                    metallic_factor.to_bits(),
                    im.digest(),
                    im.width,
                    im.height
                );
                let (width, height) = (im.width, im.height);
                let weight = self
                    .cache
                    .image(key, || Ok(Image::new(width, height, metal, None)))?;
                self.scene.images.push(weight);
                metal_weight = Some(Tex::Image {
                    id: self.scene.images.len() as u32 - 1,
                    scale: Rgb::ONE,
                });
            }
            if varies {
                self.warn(format!(
                    "material '{name}': the roughness texture is reduced to its mean (roughness {rough:.3})"
                ));
            }
        }
        let mut ior = m.ior().unwrap_or(1.5);
        // The extension allows 0 (F0 = 1, a full mirror) besides values of at least 1.
        if ior == 0.0 {
            self.warn(format!(
                "material '{name}': KHR_materials_ior ior 0 (full specular reflection) is approximated by ior 1.5"
            ));
            ior = 1.5;
        }
        if !(ior.is_finite() && ior >= 1.0) {
            return Err(self.err(format!(
                "material '{name}': {} {ior} must be 0 or at least 1",
                place("extensions.KHR_materials_ior.ior")
            )));
        }
        let mut coat = Rgb::splat(unit(
            "extensions.KHR_materials_specular.specularFactor",
            m.specular().map_or(1.0, |s| s.specular_factor()),
        )?);
        if let Some(s) = m.specular() {
            // The colour tints F0 only in glTF; here it scales the coat at every angle, so a
            // tint above 1 (which the extension allows) would reflect more than comes in.
            let [r, g, b] = s.specular_color_factor();
            let tint = Rgb::new(r, g, b);
            if !(tint.is_finite() && tint.min_element() >= 0.0) {
                return Err(self.err(format!(
                    "material '{name}': {} {tint} must not be negative",
                    place("extensions.KHR_materials_specular.specularColorFactor")
                )));
            }
            if tint != Rgb::ONE {
                self.warn(format!(
                    "material '{name}': specularColorFactor {tint} tints the whole coat (glTF: its F0 only){}",
                    if tint.max_element() > 1.0 { ", clamped to 1" } else { "" }
                ));
            }
            coat *= tint.min(Rgb::ONE);
            if s.specular_texture().is_some() || s.specular_color_texture().is_some() {
                self.warn(format!(
                    "material '{name}': KHR_materials_specular textures are ignored"
                ));
            }
        }
        if pbr.base_color_texture().is_some() && metallic > 0.0 {
            self.warn(format!(
                "material '{name}': a textured metal uses the texture's mean colour"
            ));
        }
        let mut transmission = 0.0;
        if let Some(t) = m.transmission() {
            transmission = unit(
                "extensions.KHR_materials_transmission.transmissionFactor",
                t.transmission_factor(),
            )?;
            if t.transmission_texture().is_some() {
                self.warn(format!(
                    "material '{name}': the transmission texture is ignored"
                ));
            }
        }
        // Transmission replaces the dielectric part only: metals stay opaque.
        let transmissive = transmission > 0.0 && (metallic < 1.0 || metal_weight.is_some());
        let bsdf = MetallicRoughness {
            base,
            base_mean,
            metallic,
            metal_weight,
            alpha,
            smooth_glass: rough == 0.0,
            eta: ior,
            specular: coat,
            coating: Coating::AlbedoScaled,
            transmission,
            transmit_tint: base_mean,
            multiscatter: true,
        }
        .bsdf();
        let bsdf = bsdf.with_clear_coat(self.clearcoat(&m, &name)?);
        // BLEND: alpha is coverage, rendered as stochastic opacity. MASK: opaque where alpha
        // reaches `alphaCutoff` (default 0.5), absent elsewhere, as foliage cards expect.
        let opacity = match m.alpha_mode() {
            gltf::material::AlphaMode::Opaque => None,
            mode => {
                let cutoff = (mode == gltf::material::AlphaMode::Mask)
                    .then(|| m.alpha_cutoff().unwrap_or(0.5));
                if let Some(c) = cutoff
                    && !(c >= 0.0)
                {
                    return Err(self.err(format!("material '{name}': alphaCutoff {c} is negative")));
                }
                match base_alpha_tex {
                    Some(id) => Some(Tex::Alpha { id, cutoff }),
                    None => {
                        let a = alpha_coverage(a.clamp(0.0, 1.0), cutoff);
                        (a < 1.0).then_some(Tex::Const(Rgb::splat(a)))
                    }
                }
            }
        };
        let strength = m.emissive_strength().unwrap_or(1.0);
        if !(strength.is_finite() && strength >= 0.0) {
            return Err(self.err(format!(
                "material '{name}': {} {strength} must be finite and not negative",
                place("extensions.KHR_materials_emissive_strength.emissiveStrength")
            )));
        }
        // Brighter emission is KHR_materials_emissive_strength's to give, not the factor's.
        for (c, v) in m.emissive_factor().into_iter().enumerate() {
            unit(&format!("emissiveFactor[{c}]"), v)?;
        }
        let factor = Rgb::from_array(m.emissive_factor());
        let mut emission = factor * strength;
        if let Some(info) = m.emissive_texture() {
            let id = self.image(info.texture().source(), ColorSpace::Srgb)?;
            emission *= self.scene.images[id as usize].mean();
            self.warn(format!(
                "material '{name}': an emissive texture is reduced to its mean colour"
            ));
        }
        // One UV transform for the whole material, as Blender writes it (a mapping node feeding
        // every texture); glTF's normalTexture cannot carry one in this crate's reading.
        let transforms: Vec<Affine2> = [pbr.base_color_texture(), pbr.metallic_roughness_texture()]
            .into_iter()
            .flatten()
            .filter_map(|info| info.texture_transform())
            .map(|t| uv_transform(t.offset(), t.rotation(), t.scale()))
            .collect();
        if let Some(&t) = transforms.first() {
            if transforms.iter().any(|u| !u.abs_diff_eq(t, 1e-6)) {
                self.warn(format!(
                    "material '{name}': its textures' KHR_texture_transforms differ; the base colour's is used for all"
                ));
            }
            self.uv_transforms.insert(key, t);
        }
        let normal_detail = match m.normal_texture() {
            Some(info) => {
                self.warn_tex_coord(&name, "normal", info.tex_coord());
                let image = self.image(info.texture().source(), ColorSpace::Linear)?;
                Some(NormalDetail::NormalMap {
                    image,
                    scale: info.scale(),
                })
            }
            None => None,
        };
        let id = self.scene.materials.len() as u32;
        self.scene.materials.push(Material {
            name,
            bsdf,
            two_sided: !transmissive,
            opacity,
            normal_detail,
        });
        // Single-sided materials emit from the front only (back faces are culled in glTF).
        let e = (emission.max_element() > 0.0 && emission.is_finite())
            .then_some((emission, m.double_sided()));
        self.materials.insert(key, (id, e));
        Ok((id, e))
    }

    /// The spec fixes the accessor type of the vertex attributes read here: POSITION and
    /// NORMAL are FLOAT VEC3, TANGENT FLOAT VEC4, TEXCOORD_n VEC2 of FLOAT or normalized
    /// UNSIGNED_BYTE / UNSIGNED_SHORT. Read as floats anyway, an UNSIGNED_INT POSITION gave a mesh
    /// of huge integers and a black image.
    fn check_attribute_type(
        &self,
        semantic: &gltf::mesh::Semantic,
        acc: &gltf::Accessor,
        what: &str,
    ) -> Result<()> {
        use gltf::accessor::{DataType, Dimensions};
        use gltf::mesh::Semantic;
        let (dims, texcoord) = match semantic {
            Semantic::Positions | Semantic::Normals => (Dimensions::Vec3, false),
            Semantic::Tangents => (Dimensions::Vec4, false),
            Semantic::TexCoords(_) => (Dimensions::Vec2, true),
            // Not read (colours, skins, extension attributes).
            _ => return Ok(()),
        };
        let ty = acc.data_type();
        let allowed = match ty {
            DataType::F32 => !acc.normalized(),
            DataType::U8 | DataType::U16 => texcoord && acc.normalized(),
            _ => false,
        };
        if allowed && acc.dimensions() == dims {
            return Ok(());
        }
        let components = if texcoord {
            "FLOAT, or normalized UNSIGNED_BYTE or UNSIGNED_SHORT,"
        } else {
            "FLOAT"
        };
        Err(self.err(format!(
            "{what}: {} (accessor {}) is {}{} {} (componentType {}); glTF requires {components} {}",
            semantic.to_string(),
            acc.index(),
            if acc.normalized() { "normalized " } else { "" },
            component_type_name(ty),
            type_name(acc.dimensions()),
            ty.as_gl_enum(),
            type_name(dims),
        )))
    }

    fn primitive(&mut self, prim: gltf::Primitive, world: Mat4, mesh: usize) -> Result<()> {
        use gltf::mesh::{Mode, Semantic};
        let what = format!("mesh {mesh} primitive {}", prim.index());
        let mode = prim.mode();
        if !has_surface(mode) {
            self.warn(format!("{what}: mode {mode:?} has no surface; skipped"));
            return Ok(());
        }
        // TANGENT is checked where it is read: one of the wrong type costs its frame, not the
        // scene.
        for (semantic, acc) in prim.attributes().filter(|(s, _)| *s != Semantic::Tangents) {
            self.check_attribute_type(&semantic, &acc, &what)?;
        }
        if prim.morph_targets().len() > 0 {
            self.warn(format!(
                "{what}: its {} morph targets are ignored (the base shape is rendered)",
                prim.morph_targets().len()
            ));
        }
        let pos_acc = prim
            .get(&Semantic::Positions)
            .ok_or_else(|| self.err(format!("{what}: no POSITION attribute")))?;
        let pos = self.read_f32(&pos_acc, 3, &format!("{what} POSITION"))?;
        let nv = pos.len() / 3;
        let positions: Vec<Vec3> = pos
            .chunks_exact(3)
            .map(|c| world.transform_point3(Vec3::new(c[0], c[1], c[2])))
            .collect();
        let nxf = world.inverse().transpose();
        let normals: Vec<Vec3> = match prim.get(&Semantic::Normals) {
            Some(acc) => {
                let n = self.read_f32(&acc, 3, &format!("{what} NORMAL"))?;
                if n.len() != pos.len() {
                    return Err(self.err(format!(
                        "{what}: NORMAL has {} elements, POSITION {nv}",
                        n.len() / 3
                    )));
                }
                n.chunks_exact(3)
                    .map(|c| {
                        nxf.transform_vector3(Vec3::new(c[0], c[1], c[2]))
                            .normalize_or_zero()
                    })
                    .collect()
            }
            None => vec![],
        };
        let (mat, emission) = self.material(prim.material())?;
        let uvs: Vec<Vec2> = match prim.get(&Semantic::TexCoords(0)) {
            Some(acc) => {
                let t = self.read_f32(&acc, 2, &format!("{what} TEXCOORD_0"))?;
                if t.len() / 2 != nv {
                    return Err(self.err(format!(
                        "{what}: TEXCOORD_0 has {} elements, POSITION {nv}",
                        t.len() / 2
                    )));
                }
                let transform = self
                    .uv_transforms
                    .get(&prim.material().index())
                    .copied()
                    .unwrap_or(Affine2::IDENTITY);
                t.chunks_exact(2)
                    .map(|c| {
                        let uv = transform.transform_point2(Vec2::new(c[0], c[1]));
                        Vec2::new(uv.x, 1.0 - uv.y)
                    })
                    .collect()
            }
            None => vec![],
        };
        let flat: Vec<u32> = match prim.indices() {
            Some(acc) => self.read_indices(&acc, nv, &format!("{what} indices"))?,
            None => (0..nv as u32).collect(),
        };
        let mut tris: Vec<[u32; 3]> = match mode {
            Mode::Triangles => {
                if !flat.len().is_multiple_of(3) {
                    // glTF-Validator warns of it; the leftover indices draw nothing, as in GL.
                    self.warn(format!(
                        "{what}: {} indices for triangles, not a multiple of 3; the last {} are ignored",
                        flat.len(),
                        flat.len() % 3
                    ));
                }
                flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
            }
            Mode::TriangleStrip => (2..flat.len())
                .map(|i| {
                    if i % 2 == 0 {
                        [flat[i - 2], flat[i - 1], flat[i]]
                    } else {
                        [flat[i - 1], flat[i - 2], flat[i]]
                    }
                })
                .collect(),
            _ => (2..flat.len())
                .map(|i| [flat[0], flat[i - 1], flat[i]])
                .collect(),
        };
        if world.determinant() < 0.0 {
            for t in &mut tris {
                t.swap(1, 2);
            }
        }
        let ntris = tris.len();
        if self.scene.triangles.len() + ntris > self.max_triangles {
            return Err(self.err(format!(
                "the scene expands to more than {} triangles (meshes instanced by many nodes); the limit is 1 M + 100 per byte of input",
                self.max_triangles
            )));
        }
        let normal_mapped = matches!(
            self.scene.materials[mat as usize].normal_detail,
            Some(NormalDetail::NormalMap { .. })
        );
        let first = self.scene.triangles.len();
        if normal_mapped && !normals.is_empty() && !uvs.is_empty() {
            // A TANGENT attribute that cannot be read costs its frame, not the scene.
            let file_tangents = match prim.get(&Semantic::Tangents) {
                Some(acc) => match self
                    .check_attribute_type(&Semantic::Tangents, &acc, &what)
                    .and_then(|()| self.read_f32(&acc, 4, &format!("{what} TANGENT")))
                {
                    Ok(t) if t.len() / 4 == nv => Some(t),
                    Ok(t) => {
                        self.warn(format!(
                            "{what}: TANGENT has {} elements, POSITION {nv}; MikkTSpace tangents are used",
                            t.len() / 4
                        ));
                        None
                    }
                    Err(e) => {
                        self.warn(format!("{e}; MikkTSpace tangents are used"));
                        None
                    }
                },
                None => None,
            };
            let (computed, computed_shared);
            let mesh = match file_tangents {
                Some(t) => {
                    // Tangents are directions on the surface: they move with the mesh. A
                    // mirroring transform flips the handedness of the frame.
                    let mirror = if world.determinant() < 0.0 { -1.0 } else { 1.0 };
                    let tangents = t
                        .chunks_exact(4)
                        .map(|c| {
                            let xyz = world.transform_vector3(Vec3::new(c[0], c[1], c[2]));
                            let w = if c[3] < 0.0 { -mirror } else { mirror };
                            xyz.normalize_or_zero().extend(w)
                        })
                        .collect();
                    computed = TangentMesh {
                        positions,
                        normals,
                        uvs,
                        tangents,
                        tris,
                    };
                    &computed
                }
                // glTF: without TANGENT, the frame is MikkTSpace's (the faces wind
                // counter-clockwise in world space here, after the mirror swap above). Kept
                // across an animation's frames: the same inputs give the same tangents.
                None => {
                    computed_shared = self.cache.tangents(&positions, &normals, &uvs, &tris);
                    &*computed_shared
                }
            };
            self.scene.add_tangent_mesh(mesh, mat);
        } else {
            self.scene
                .add_mesh(&positions, &normals, &uvs, &tris, mat, normals.is_empty());
        }
        if let Some((e, two)) = emission
            && self.scene.make_area_lights(first, e, two) == 0
            && ntris > 0
        {
            self.warn(format!(
                "{what}: its material emits but all its {ntris} triangles are degenerate: it \
                 emits nothing"
            ));
            self.scene.dark_emitters += 1;
        }
        Ok(())
    }

    /// A mesh skipped for its node's singular transform emits nothing from its emitting
    /// primitives, as a degenerate emitter does (an animation scales a lamp to 0 to switch it
    /// off): each is warned of and counted, so that the white-sky fallback does not light the
    /// scene in its place.
    fn skipped_emitters(&mut self, mesh: &gltf::Mesh, node: usize) -> Result<()> {
        for p in mesh.primitives().filter(|p| has_surface(p.mode())) {
            // The material is registered as if the mesh were drawn, so that the scene's
            // material ids do not shift between frames that scale the lamp and frames that don't.
            if self.material(p.material())?.1.is_some() {
                self.warn(format!(
                    "mesh {} primitive {}: its material emits but node {node}'s transform is \
                     singular (scaled to 0?): it emits nothing",
                    mesh.index(),
                    p.index()
                ));
                self.scene.dark_emitters += 1;
            }
        }
        Ok(())
    }

    fn node(
        &mut self,
        node: gltf::Node,
        parent: Mat4,
        depth: u32,
        seen: &mut Vec<bool>,
    ) -> Result<()> {
        if depth > MAX_NODE_DEPTH {
            return Err(self.err(format!("node {} nests too deeply", node.index())));
        }
        // Each node has at most one parent: a second visit is a cycle or a shared child.
        if std::mem::replace(&mut seen[node.index()], true) {
            return Err(self.err(format!(
                "node {} is reached twice: the node hierarchy must be a forest (a cycle or a shared child)",
                node.index()
            )));
        }
        if let gltf::scene::Transform::Decomposed { rotation, .. } = node.transform() {
            // The spec asks for a unit quaternion; a zero one made a degenerate matrix that
            // turned the view silently.
            let len = Vec4::from_array(rotation).length();
            if !(len > 1e-3) {
                return Err(self.err(format!(
                    "node {}: rotation {rotation:?} is not a unit quaternion",
                    node.index()
                )));
            }
        }
        let local = match (self.poses.get(&node.index()), node.transform()) {
            (None, t) => Mat4::from_cols_array_2d(&t.matrix()),
            (Some(_), gltf::scene::Transform::Matrix { .. }) => {
                return Err(self.err(format!(
                    "node {} is animated but given as a matrix (glTF animates translation, rotation and scale)",
                    node.index()
                )));
            }
            (
                Some(p),
                gltf::scene::Transform::Decomposed {
                    translation,
                    rotation,
                    scale,
                },
            ) => Mat4::from_scale_rotation_translation(
                p.scale.unwrap_or(Vec3::from_array(scale)),
                p.rotation.unwrap_or(Quat::from_array(rotation).normalize()),
                p.translation.unwrap_or(Vec3::from_array(translation)),
            ),
        };
        if !local.is_finite() {
            return Err(self.err(format!("node {}: transform is not finite", node.index())));
        }
        // The spec allows affine node matrices only (its last row 0 0 0 1); a projective one
        // would lose that row in silence.
        let row = local.row(3);
        if (row - Vec4::W).abs().max_element() > 1e-6 {
            return Err(self.err(format!(
                "node {}: matrix's last row is {:?}, glTF node matrices must be affine (0 0 0 1)",
                node.index(),
                row.to_array()
            )));
        }
        let world = parent * local;
        if node.skin().is_some() && node.mesh().is_some() {
            self.warn(format!(
                "node {}: its skin is ignored (the mesh is rendered in its bind pose)",
                node.index()
            ));
        }
        if let Some(mesh) = node.mesh() {
            if world.determinant() == 0.0 {
                self.warn(format!(
                    "node {}: singular transform; its mesh is skipped",
                    node.index()
                ));
                self.skipped_emitters(&mesh, node.index())?;
            } else {
                for p in mesh.primitives() {
                    self.primitive(p, world, mesh.index())?;
                }
            }
        }
        if let Some(cam) = node.camera()
            && self.camera.is_none()
        {
            self.set_camera(&cam, world)?;
        }
        if let Some(light) = node.light() {
            self.light(&light, world, node.index())?;
        }
        for c in node.children() {
            self.node(c, world, depth + 1, seen)?;
        }
        Ok(())
    }

    /// The first and last key time over all the file's animation channels (unreadable ones left
    /// out), for telling the user the range `--time` spans.
    fn key_span(&self) -> Option<(f32, f32)> {
        let mut span: Option<(f32, f32)> = None;
        for anim in self.doc.animations() {
            for ch in anim.channels() {
                let Ok(times) = self.read_f32(&ch.sampler().input(), 1, "key times") else {
                    continue;
                };
                for t in times.into_iter().filter(|t| t.is_finite()) {
                    span = Some(span.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
                }
            }
        }
        span
    }

    /// Every animated node's parts at time `t`, from all the file's animations (a part that
    /// several animate takes the first, with a warning in `warnings`).
    fn poses_at(&self, t: f32, warnings: &mut Vec<String>) -> Result<HashMap<usize, Pose>> {
        use gltf::animation::{Interpolation as I, Property};
        let mut poses: HashMap<usize, Pose> = HashMap::new();
        for anim in self.doc.animations() {
            for ch in anim.channels() {
                let what = format!(
                    "animation {} ('{}') channel {}",
                    anim.index(),
                    anim.name().unwrap_or(""),
                    ch.index()
                );
                let (node, property) = (ch.target().node().index(), ch.target().property());
                let rotation = match property {
                    Property::Translation | Property::Scale => false,
                    Property::Rotation => true,
                    // Morph targets are not rendered (their loader warns).
                    Property::MorphTargetWeights => continue,
                };
                let sampler = ch.sampler();
                let times = self.read_f32(&sampler.input(), 1, &format!("{what}: key times"))?;
                let n = if rotation { 4 } else { 3 };
                let raw = self.read_f32(&sampler.output(), n, &format!("{what}: key values"))?;
                let values = raw
                    .chunks_exact(n)
                    .map(|c| {
                        if rotation {
                            Vec4::new(c[0], c[1], c[2], c[3])
                        } else {
                            Vec4::new(c[0], c[1], c[2], 0.0)
                        }
                    })
                    .collect();
                let track = Track {
                    times,
                    values,
                    interpolation: match sampler.interpolation() {
                        I::Step => Interpolation::Step,
                        I::Linear => Interpolation::Linear,
                        I::CubicSpline => Interpolation::CubicSpline,
                    },
                    rotation,
                };
                if let Some(p) = track.problem() {
                    return Err(self.err(format!("{what}: {p}")));
                }
                let v = track.sample(t);
                if !v.is_finite() {
                    return Err(self.err(format!(
                        "{what}: its value at {t} s is not finite (a rotation interpolated between q and −q?)"
                    )));
                }
                let pose = poses.entry(node).or_default();
                let (slot, first) = match property {
                    Property::Translation => (pose.translation.is_none(), "translation"),
                    Property::Scale => (pose.scale.is_none(), "scale"),
                    _ => (pose.rotation.is_none(), "rotation"),
                };
                if !slot {
                    // Blender writes one animation per action: two actions on one object both
                    // reach here. The first in the file plays, as a viewer's default would.
                    warnings.push(format!(
                        "{what}: node {node}'s {first} is animated again; the file's first animation of it plays"
                    ));
                    continue;
                }
                match property {
                    Property::Translation => pose.translation = Some(v.truncate()),
                    Property::Scale => pose.scale = Some(v.truncate()),
                    _ => pose.rotation = Some(Quat::from_vec4(v)),
                }
            }
        }
        Ok(poses)
    }

    fn set_camera(&mut self, cam: &gltf::Camera, world: Mat4) -> Result<()> {
        let to_world = world * Mat4::from_scale(Vec3::new(-1.0, 1.0, -1.0));
        let (projection, near, far) = match cam.projection() {
            gltf::camera::Projection::Perspective(p) => {
                self.aspect = p.aspect_ratio().filter(|a| *a > 0.0 && a.is_finite());
                let fov = p.yfov().to_degrees();
                if !(fov > 0.0 && fov < 180.0) {
                    return Err(self.err(format!(
                        "camera {}: yfov {} is out of (0, π)",
                        cam.index(),
                        p.yfov()
                    )));
                }
                (
                    Projection::Perspective {
                        fov,
                        fov_axis: FovAxis::Y,
                    },
                    p.znear(),
                    p.zfar().unwrap_or(1e30),
                )
            }
            gltf::camera::Projection::Orthographic(o) => {
                if !(o.xmag().abs() > 0.0 && o.ymag().abs() > 0.0) {
                    // The spec forbids zero magnifications: they gave a flat one-colour image.
                    return Err(self.err(format!(
                        "camera '{}': orthographic xmag {} / ymag {} must not be zero",
                        cam.name().unwrap_or(""),
                        o.xmag(),
                        o.ymag()
                    )));
                }
                if o.ymag() > 0.0 && o.xmag() > 0.0 {
                    self.aspect = Some(o.xmag() / o.ymag());
                }
                (
                    Projection::Orthographic {
                        half_height: o.ymag().abs().max(1e-6),
                    },
                    o.znear(),
                    o.zfar(),
                )
            }
        };
        self.camera = Some(Camera {
            to_world,
            projection,
            near_clip: near.max(1e-5),
            far_clip: if far > near { far } else { 1e30 },
            aperture_radius: 0.0,
            focus_distance: 1.0,
        });
        Ok(())
    }

    fn light(
        &mut self,
        l: &gltf::khr_lights_punctual::Light,
        world: Mat4,
        node: usize,
    ) -> Result<()> {
        use gltf::khr_lights_punctual::Kind;
        if !(l.intensity() >= 0.0) || l.color().iter().any(|c| !(*c >= 0.0)) {
            // Read as 0, a negative light went dark without a word; Mitsuba and MTL refuse it.
            return Err(self.err(format!(
                "light {} '{}': intensity {} and color {:?} must not be negative",
                l.index(),
                l.name().unwrap_or(""),
                l.intensity(),
                l.color()
            )));
        }
        let c = Rgb::from_array(l.color()) * (l.intensity().max(0.0) / LM_PER_W);
        let pos = world.transform_point3(Vec3::ZERO);
        // The node's scale leaves a light's intensity alone (the extension says so), and a
        // point light needs no direction: it shines whatever the scale. A spot or directional
        // light whose node collapses −z has no direction, and emits nothing, as a lamp mesh
        // scaled to 0 does.
        let dir = match world.transform_vector3(-Vec3::Z).try_normalize() {
            Some(dir) => dir,
            None if matches!(l.kind(), Kind::Point) => -Vec3::Z,
            None => {
                self.warn(format!(
                    "light {} '{}': node {node}'s transform is singular and leaves the light no \
                     direction: it emits nothing",
                    l.index(),
                    l.name().unwrap_or("")
                ));
                self.scene.dark_emitters += 1;
                return Ok(());
            }
        };
        self.scene.lights.push(match l.kind() {
            Kind::Point => Light::Point { pos, intensity: c },
            Kind::Directional => Light::Directional { dir, irradiance: c },
            Kind::Spot {
                inner_cone_angle,
                outer_cone_angle,
            } => {
                // π/2 as tools write it rounded (1.5708) lies above f32's π/2: allowed.
                let half_pi = std::f32::consts::FRAC_PI_2;
                if !(0.0 <= inner_cone_angle
                    && inner_cone_angle <= outer_cone_angle
                    && outer_cone_angle <= half_pi + 1e-3)
                {
                    return Err(self.err(format!(
                        "light {} '{}': spot cone angles inner {inner_cone_angle} and outer \
                         {outer_cone_angle} must satisfy 0 ≤ inner ≤ outer ≤ π/2",
                        l.index(),
                        l.name().unwrap_or("")
                    )));
                }
                let outer = outer_cone_angle.clamp(1e-4, half_pi);
                let inner = inner_cone_angle.min(outer);
                Light::Spot {
                    pos,
                    dir,
                    intensity: c,
                    cos_cutoff: outer.cos(),
                    cos_falloff: inner.cos(),
                }
            }
        });
        Ok(())
    }
}

/// Whether primitives of `mode` have triangles (points and lines are not rendered).
fn has_surface(mode: gltf::mesh::Mode) -> bool {
    use gltf::mesh::Mode;
    matches!(
        mode,
        Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
    )
}

/// An accessor's componentType as the spec names it.
fn component_type_name(ty: gltf::accessor::DataType) -> &'static str {
    use gltf::accessor::DataType;
    match ty {
        DataType::I8 => "BYTE",
        DataType::U8 => "UNSIGNED_BYTE",
        DataType::I16 => "SHORT",
        DataType::U16 => "UNSIGNED_SHORT",
        DataType::U32 => "UNSIGNED_INT",
        DataType::F32 => "FLOAT",
    }
}

/// An accessor's type as the spec names it.
fn type_name(dims: gltf::accessor::Dimensions) -> &'static str {
    use gltf::accessor::Dimensions;
    match dims {
        Dimensions::Scalar => "SCALAR",
        Dimensions::Vec2 => "VEC2",
        Dimensions::Vec3 => "VEC3",
        Dimensions::Vec4 => "VEC4",
        Dimensions::Mat2 => "MAT2",
        Dimensions::Mat3 => "MAT3",
        Dimensions::Mat4 => "MAT4",
    }
}

/// The extensions this loader reads (each as far as its warnings say).
const READ_EXTENSIONS: [&str; 7] = [
    "KHR_lights_punctual",
    "KHR_materials_clearcoat",
    "KHR_materials_emissive_strength",
    "KHR_materials_ior",
    "KHR_materials_specular",
    "KHR_materials_transmission",
    "KHR_texture_transform",
];

/// KHR_texture_transform in glTF's UV space (origin top left): scale, then rotation, then
/// offset. The rotation's sign is the one the extension's example (and three.js) gives: offset
/// (0, 1), rotation π/2, scale ½ maps the unit square onto the lower left quadrant.
fn uv_transform(offset: [f32; 2], rotation: f32, scale: [f32; 2]) -> Affine2 {
    let (sin, cos) = rotation.sin_cos();
    Affine2::from_cols(
        Vec2::new(cos, -sin) * scale[0],
        Vec2::new(sin, cos) * scale[1],
        Vec2::from(offset),
    )
}

/// URIs are percent-encoded (`my%20texture.png`).
fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let hex = |c: u8| (c as char).to_digit(16).map(|d| d as u8);
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%'
            && i + 2 < b.len()
            && let (Some(h), Some(l)) = (hex(b[i + 1]), hex(b[i + 2]))
        {
            out.push(h * 16 + l);
            i += 3;
            continue;
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// Loads a glTF scene from bytes (`file` names it in messages and anchors relative URIs).
pub fn load_bytes(file: &Path, bytes: &[u8], opts: &LoadOptions) -> Result<Scene> {
    opts.cache.begin_load();
    // glTF forbids a byte-order mark but lets readers ignore one; serde_json refuses it.
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    // The gltf crate subtracts the header size from the GLB's declared length unchecked (found by
    // fuzzing); refuse such headers first.
    if bytes.len() >= 12 && &bytes[..4] == b"glTF" {
        let declared = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
        if declared < 12 {
            return Err(err(
                file,
                format!(
                    "GLB header declares a length of {declared} bytes, less than the 12-byte header"
                ),
            ));
        }
    }
    let g = gltf::Gltf::from_slice_without_validation(bytes).map_err(|e| {
        // JSON errors know their line; validation errors name the JSON path.
        let line = match &e {
            gltf::Error::Deserialize(j) if j.line() > 0 => Some(j.line() as u32),
            _ => None,
        };
        Error::scene(file, line, format!("not a valid glTF file: {e}"))
    })?;
    // gltf-json's validation indexes the POSITION accessor unchecked (found by fuzzing): check
    // attribute indices before validating.
    let root = g.document.as_json();
    // glTF 1.0 is another format (techniques, no PBR materials) that parses partly as 2.0.
    if !root.asset.version.starts_with("2.") {
        return Err(err(
            file,
            format!(
                "asset.version is \"{}\": only glTF 2.x is supported",
                root.asset.version
            ),
        ));
    }
    for (mi, m) in root.meshes.iter().enumerate() {
        for (pi, p) in m.primitives.iter().enumerate() {
            for a in p.attributes.values() {
                if a.value() >= root.accessors.len() {
                    return Err(err(
                        file,
                        format!(
                            "not a valid glTF file: mesh {mi} primitive {pi} refers to accessor {} of {}",
                            a.value(),
                            root.accessors.len()
                        ),
                    ));
                }
            }
        }
    }
    // Nor does it check what animation channels target (the crate then unwraps them).
    for (ai, anim) in root.animations.iter().enumerate() {
        for (ci, ch) in anim.channels.iter().enumerate() {
            let node = ch.target.node.value();
            let problem = if node >= root.nodes.len() {
                format!("targets node {node} of {}", root.nodes.len())
            } else if !matches!(ch.target.path, gltf::json::validation::Checked::Valid(_)) {
                "targets a property other than translation, rotation, scale or weights".into()
            } else {
                continue;
            };
            return Err(err(
                file,
                format!("not a valid glTF file: animation {ai} channel {ci} {problem}"),
            ));
        }
    }
    let gltf::Gltf { document, blob } = g;
    let document = gltf::Document::from_json(document.into_json())
        .map_err(|e| err(file, format!("not a valid glTF file: {e}")))?;
    let g = gltf::Gltf { document, blob };
    let dir = file.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut blob = g.blob.clone();
    let mut buffers = vec![];
    for b in g.document.buffers() {
        let data = match b.source() {
            gltf::buffer::Source::Bin => blob.take().ok_or_else(|| {
                err(
                    file,
                    format!(
                        "buffer {} refers to the GLB binary chunk, which is missing",
                        b.index()
                    ),
                )
            })?,
            gltf::buffer::Source::Uri(uri) if uri.starts_with("data:") => {
                gltf::buffer::Data::from_source(gltf::buffer::Source::Uri(uri), None)
                    .map_err(|e| err(file, format!("buffer {}: bad data URI: {e}", b.index())))?
                    .0
            }
            gltf::buffer::Source::Uri(uri) => {
                let p = dir.join(percent_decode(uri));
                // Only the bytes the buffer declares: a URI naming a device or a pipe
                // (`/dev/zero`) would read without end.
                let mut data = vec![];
                std::fs::File::open(&p)
                    .and_then(|f| {
                        use std::io::Read;
                        f.take(b.length() as u64).read_to_end(&mut data)
                    })
                    .map_err(|e| {
                        err(
                            file,
                            format!("buffer {}: cannot read '{}': {e}", b.index(), p.display()),
                        )
                    })?;
                data
            }
        };
        if data.len() < b.length() {
            return Err(err(
                file,
                format!(
                    "buffer {}: {} bytes, but byteLength says {}",
                    b.index(),
                    data.len(),
                    b.length()
                ),
            ));
        }
        buffers.push(data);
    }
    let input_bytes = bytes.len() + buffers.iter().map(Vec::len).sum::<usize>();
    let mut ctx = Ctx {
        max_triangles: max_triangles(input_bytes),
        file,
        dir,
        doc: &g.document,
        buffers,
        scene: Scene::empty(file),
        materials: HashMap::new(),
        uv_transforms: HashMap::new(),
        images: HashMap::new(),
        cache: opts.cache.clone(),
        camera: None,
        aspect: None,
        poses: HashMap::new(),
    };
    let animations = ctx.doc.animations().len();
    let span = ctx.key_span();
    let keys = span.map_or(String::new(), |(a, b)| {
        format!(" (keys from {a} s to {b} s)")
    });
    match opts.time {
        Some(t) if !t.is_finite() => return Err(err(file, format!("time {t} is not finite"))),
        Some(t) if animations > 0 => {
            let mut warnings = vec![];
            ctx.poses = ctx.poses_at(t, &mut warnings)?;
            for w in warnings {
                ctx.warn(w);
            }
            if span.is_some_and(|(a, b)| t < a || t > b) {
                ctx.warn(format!(
                    "time {t} s lies outside the animations{keys}: the nearest keys hold"
                ));
            }
        }
        Some(_) => ctx.warn("the file has no animations: --time and --frames pose nothing"),
        None if animations > 0 => ctx.warn(format!(
            "{animations} animation(s){keys} not played: the nodes are rendered as they stand (--time SECONDS poses them)"
        )),
        None => {}
    }
    let roots: Vec<gltf::Node> = match ctx.doc.default_scene().or_else(|| ctx.doc.scenes().next()) {
        Some(s) => s.nodes().collect(),
        None => {
            // No scene: every node that is nobody's child is a root.
            let mut child = vec![false; ctx.doc.nodes().len()];
            for n in ctx.doc.nodes() {
                for c in n.children() {
                    child[c.index()] = true;
                }
            }
            ctx.doc.nodes().filter(|n| !child[n.index()]).collect()
        }
    };
    // Required extensions we lack are refused by the gltf crate; used ones are optional by
    // definition, but the image will differ from the author's, so say which.
    let unread: Vec<&str> = ctx
        .doc
        .extensions_used()
        .filter(|e| !READ_EXTENSIONS.contains(e))
        .collect();
    if !unread.is_empty() {
        ctx.warn(format!(
            "extensions not read (rendered without them): {}",
            unread.join(", ")
        ));
    }
    let mut seen = vec![false; ctx.doc.nodes().len()];
    for n in roots {
        ctx.node(n, Mat4::IDENTITY, 0, &mut seen)?;
    }
    let mut scene = std::mem::replace(&mut ctx.scene, Scene::empty(file));
    scene.warnings.append(&mut ctx.scene.warnings);
    let (w, h) = match ctx.aspect {
        Some(a) if a >= 1.0 => (768, ((768.0 / a).round() as u32).max(1)),
        Some(a) => (((768.0 * a).round() as u32).max(1), 768),
        None => (768, 576),
    };
    scene.film.width = w;
    scene.film.height = h;
    match ctx.camera.take() {
        Some(c) => scene.camera = c,
        None => {
            let (lo, hi) = scene.bounds();
            let c = (lo + hi) * 0.5;
            let r = ((hi - lo).length() * 0.5).max(1e-3);
            let fov = opts.fov.unwrap_or(45.0);
            let from = opts
                .camera_from
                .unwrap_or(c + Vec3::new(0.0, 0.0, r / (fov.to_radians() * 0.5).tan() * 1.1));
            let to = opts.camera_to.unwrap_or(c);
            scene.camera = Camera {
                to_world: Camera::look_at(from, to, Vec3::Y),
                projection: Projection::Perspective {
                    fov,
                    fov_axis: FovAxis::X,
                },
                near_clip: r * 1e-4,
                far_clip: r * 1e4,
                aperture_radius: 0.0,
                focus_distance: (to - from).length(),
            };
            scene.warnings.push(format!(
                "{}: no camera in the file; framing the bounding box",
                file.display()
            ));
        }
    }
    if let Some(i) = super::first_non_finite_light(&scene) {
        return Err(err(
            file,
            format!("light {i} has a non-finite position, direction or intensity"),
        ));
    }
    if scene.lights.is_empty() && scene.dark_emitters == 0 {
        scene.warnings.push(format!(
            "{}: no light in the file; a uniform white background of radiance 1 lights it",
            file.display()
        ));
        scene.lights.push(Light::Constant { radiance: Rgb::ONE });
    }
    scene.spp = 64;
    scene.integrator.kind = None;
    Ok(scene)
}

pub fn load(path: &Path, opts: &LoadOptions) -> Result<Scene> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    // The gltf crate is third-party code; a panic inside it becomes an error, not a crash.
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        load_bytes(path, &bytes, opts)
    })) {
        Ok(r) => r,
        Err(_) => Err(err(
            path,
            "internal error while reading the glTF file (malformed input)",
        )),
    }
}

#[cfg(test)]
mod uv_transform_tests {
    use super::*;

    #[test]
    fn the_extensions_example_selects_the_lower_left_quadrant() {
        let t = uv_transform([0.0, 1.0], std::f32::consts::FRAC_PI_2, [0.5, 0.5]);
        for (uv, want) in [
            ((0.0, 0.0), (0.0, 1.0)),
            ((1.0, 0.0), (0.0, 0.5)),
            ((0.0, 1.0), (0.5, 1.0)),
            ((1.0, 1.0), (0.5, 0.5)),
        ] {
            let got = t.transform_point2(Vec2::new(uv.0, uv.1));
            assert!(
                (got - Vec2::new(want.0, want.1)).length() < 1e-6,
                "{uv:?} → {got}"
            );
        }
    }
}
