//! Scene loaders. The format is chosen by extension and, for `.xml`, by the root element.

pub mod animation;
pub mod gltf;
pub mod mitsuba;
pub mod obj;
pub mod pbr;
pub mod ply;
pub mod reuse;
pub mod yafaray;

use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::scene::Scene;
use std::path::Path;

/// What the command line may pass to loaders.
#[derive(Clone, Debug, Default)]
pub struct LoadOptions {
    /// Mitsuba `-D name=value` substitutions of `<default>` parameters.
    pub defines: Vec<(String, String)>,
    /// Camera placement for formats without a camera (standalone OBJ).
    pub camera_from: Option<Vec3>,
    pub camera_to: Option<Vec3>,
    pub fov: Option<f32>,
    /// Time in seconds at which a glTF scene's animations pose its nodes (`--time`); `None`:
    /// the nodes as they stand.
    pub time: Option<f32>,
    /// What the loads that clone these options share ([`reuse`]; `--frames`: every frame reads
    /// its glTF again, but decodes no texture and computes no mesh's tangents twice). Only the
    /// glTF loader uses it.
    pub cache: reuse::LoadCache,
}

/// Why a file that a scene names is not a file to read: "not found", or "is a directory".
pub(crate) fn missing(p: &Path) -> &'static str {
    if p.is_dir() {
        "is a directory"
    } else {
        "not found"
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Mitsuba,
    YafaRay,
    Gltf,
    Obj,
}

/// Detects the format of `path`: by extension, and for `.xml` by its root element.
pub fn detect(path: &Path) -> Result<Format> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    match ext.as_str() {
        "gltf" | "glb" => Ok(Format::Gltf),
        "obj" => Ok(Format::Obj),
        "xml" => {
            let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
            let doc = roxmltree::Document::parse(&text).map_err(|e| xml_error(path, &text, e))?;
            let root = doc.root_element();
            match root.tag_name().name() {
                "yafaray_container" => Ok(Format::YafaRay),
                // YafaRay v3 files have <scene type="triangle|universal"> and parameters as elements
                // with ival/fval/sval attributes; Mitsuba scenes carry a version attribute.
                "scene"
                    if root.attribute("version").is_none() && root.attribute("type").is_some() =>
                {
                    Ok(Format::YafaRay)
                }
                "scene"
                    if root.attribute("version").is_none()
                        && root.children().any(|c| c.has_tag_name("render")) =>
                {
                    Ok(Format::YafaRay)
                }
                "scene" => Ok(Format::Mitsuba),
                other => Err(Error::scene(
                    path,
                    Some(1),
                    format!(
                        "unknown root element <{other}> (expected <scene> or <yafaray_container>)"
                    ),
                )),
            }
        }
        _ => Err(Error::scene(
            path,
            None,
            format!("unknown scene format '.{ext}' (expected .xml, .gltf, .glb or .obj)"),
        )),
    }
}

/// Loads any supported scene file into the IR and validates it.
pub fn load(path: &Path, opts: &LoadOptions) -> Result<Scene> {
    if !path.exists() {
        return Err(Error::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "scene file not found"),
        ));
    }
    let format = detect(path)?;
    let mut scene = match format {
        Format::Mitsuba => mitsuba::load(path, opts)?,
        Format::YafaRay => yafaray::load(path, opts)?,
        Format::Gltf => gltf::load(path, opts)?,
        Format::Obj => obj::load_standalone(path, opts)?,
    };
    if format != Format::Mitsuba && !opts.defines.is_empty() {
        scene.warnings.push(format!(
            "-D substitutes Mitsuba <default> parameters; {} is not a Mitsuba file, so it is ignored",
            path.display()
        ));
    }
    warn_details_without_uvs(&mut scene);
    warn_energy_gain(&mut scene);
    scene.validate()?;
    Ok(scene)
}

/// Materials in use whose constant reflectance exceeds 1 ([`Bsdf::energy_gain`]).
///
/// [`Bsdf::energy_gain`]: crate::material::Bsdf::energy_gain
fn warn_energy_gain(scene: &mut Scene) {
    let mut used = vec![false; scene.materials.len()];
    for t in &scene.triangles {
        if let Some(u) = used.get_mut(t.material as usize) {
            *u = true;
        }
    }
    for (m, _) in scene.materials.iter().zip(used).filter(|(_, u)| *u) {
        if let Some(why) = m.bsdf.energy_gain() {
            scene.warnings.push(format!(
                "{}: material '{}': {why}",
                scene.source.display(),
                m.name
            ));
        }
    }
}

/// Normal and bump maps live in UV space: on a mesh without UVs they do nothing, which the user
/// should hear about.
fn warn_details_without_uvs(scene: &mut Scene) {
    let mut without = vec![false; scene.materials.len()];
    for t in &scene.triangles {
        if t.flags & crate::scene::TRI_UV == 0
            && let Some(w) = without.get_mut(t.material as usize)
        {
            *w = true;
        }
    }
    for (m, _) in scene
        .materials
        .iter()
        .zip(&without)
        .filter(|(m, w)| **w && m.normal_detail.is_some())
    {
        scene.warnings.push(format!(
            "material '{}': its normal or bump map is not applied where the mesh has no UVs",
            m.name
        ));
    }
}

/// Index of the first light with a non-finite parameter (an overflow such as colour × power in a
/// file), which loaders report as an error rather than render NaNs.
pub(crate) fn first_non_finite_light(scene: &Scene) -> Option<usize> {
    use crate::light::Light;
    scene.lights.iter().position(|l| match l {
        Light::Area { radiance, .. } => !radiance.is_finite(),
        Light::Point { pos, intensity } => !(pos.is_finite() && intensity.is_finite()),
        Light::Spot {
            pos,
            dir,
            intensity,
            cos_cutoff,
            cos_falloff,
        } => {
            !(pos.is_finite()
                && dir.is_finite()
                && intensity.is_finite()
                && cos_cutoff.is_finite()
                && cos_falloff.is_finite())
        }
        Light::Directional { dir, irradiance } => !(dir.is_finite() && irradiance.is_finite()),
        Light::Constant { radiance } => !radiance.is_finite(),
        Light::Env(e) => !e.scale.is_finite(),
    })
}

/// A roxmltree error as a scene error at its line. A file that ends too early (in a tag, or
/// before its root closes) is reported at its last line: roxmltree gives those errors no
/// position (it said line 1).
pub fn xml_error(path: &Path, text: &str, e: roxmltree::Error) -> Error {
    let row = match e {
        roxmltree::Error::UnexpectedEndOfStream | roxmltree::Error::UnclosedRootNode => {
            text.lines().count().max(1) as u32
        }
        _ => e.pos().row,
    };
    Error::scene(path, Some(row), format!("malformed XML: {e}"))
}
