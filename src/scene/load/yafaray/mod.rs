//! YafaRay XML scenes, v3 (`<scene>` root) and v4 (`<yafaray_container format_version="4.0.0">`).
//!
//! `parse` reads either generation into one document model; this module turns it into the scene IR:
//! render/film settings, camera and integrator here, materials in `material`, geometry in
//! `geometry`, lights and backgrounds in `lights`. Element and parameter names follow
//! `../shared/design/YAFARAY.md`. Mapping decisions, stated once:
//! - `photonmapping` → integrator `photon`, every parameter passed on by its YafaRay name;
//!   `pathtracing` → `path` with `max_depth = bounces + 2` (Mitsuba counts the camera segment and
//!   the direct-light segment); `directlighting` → `path` with `max_depth = 2` (direct light only,
//!   as YafaRay) unless the scene has specular (delta) materials, which YafaRay follows up to
//!   `raydepth`: then `max_depth = raydepth + 1`, which also lets diffuse interreflection in.
//! - AA: `spp = AA_minsamples + (AA_passes − 1) · AA_inc_samples` (YafaRay's later passes resample
//!   only noisy pixels; we sample all of them).
//! - Filter: YafaRay's `gauss` is exp(−6 r²/w²) over a width w = `AA_pixelwidth`, i.e. σ = w/√12.
//! - Camera: `from`, `to`, `up` are points; `focal` is the image-plane distance for a film of width
//!   1 (Blender's exporter writes lens / sensor width), so fov_x = 2·atan(1/(2·focal)); checked
//!   against YafaRay's own render of test01, where a width of 2 frames visibly wider. `architect` is rendered as `perspective`; `angular` as a
//!   perspective of the same half-angle (capped at 80°), with a warning.

mod geometry;
mod lights;
mod material;
mod params;
mod parse;

use super::LoadOptions;
use crate::camera::{Camera, FovAxis, Projection};
use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::scene::{Filter, Scene};
use material::{Mapper, MatEntry};
use parse::{Doc, Section};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Nesting limit for shader nodes, blend materials and instances (cycles in the file).
const MAX_DEPTH: u32 = 32;

/// State while turning a parsed document into a scene.
pub(crate) struct Builder<'a> {
    file: &'a Path,
    dir: PathBuf,
    doc: &'a Doc,
    scene: Scene,
    tex_cache: HashMap<String, Option<(u32, Mapper)>>,
    image_cache: HashMap<(PathBuf, bool), u32>,
    mat_cache: HashMap<String, MatEntry>,
    grey: Option<u32>,
    emitter_mat: Option<u32>,
    prepared: Vec<Option<geometry::Prepared>>,
    dropped: usize,
    /// `directlighting`'s raydepth, until the materials are known.
    direct_raydepth: Option<i32>,
    max_triangles: usize,
}

impl Builder<'_> {
    fn err(&self, line: u32, msg: impl Into<String>) -> Error {
        Error::scene(self.file, (line > 0).then_some(line), msg)
    }

    fn warn(&mut self, line: u32, msg: impl AsRef<str>) {
        let f = self.file.display();
        self.scene.warnings.push(if line > 0 {
            format!("{f}:{line}: {}", msg.as_ref())
        } else {
            format!("{f}: {}", msg.as_ref())
        });
    }

    fn render_line(&self, name: &str) -> u32 {
        self.doc
            .render
            .as_ref()
            .map(|r| r.params.at(self.file).line_of(name))
            .unwrap_or(0)
    }

    fn render(&self) -> Option<&Section> {
        self.doc.render.as_ref()
    }

    fn camera(&mut self) -> Result<()> {
        let doc = self.doc;
        let name = match self.render() {
            Some(r) => r.params.at(self.file).str_opt("camera_name")?,
            None => None,
        };
        let sec = match name {
            Some(n) => doc.cameras.iter().find(|c| c.name == n).ok_or_else(|| {
                self.err(
                    self.render_line("camera_name"),
                    format!("camera_name '{n}' names no <camera>"),
                )
            })?,
            None => match doc.cameras.first() {
                Some(c) => c,
                None => {
                    return Err(self.err(0, "the scene has no <camera>"));
                }
            },
        };
        let l = sec.params.at(self.file);
        let from = l.point("from", Vec3::ZERO)?;
        let to = l.point("to", Vec3::new(0.0, 1.0, 0.0))?;
        let up = l.point("up", from + Vec3::Z)? - from;
        let dir = to - from;
        if dir.length_squared() == 0.0
            || dir.cross(up).length_squared() <= 1e-12 * dir.length_squared() * up.length_squared()
        {
            return Err(l.err(
                "camera 'from', 'to' and 'up' do not define a view (coincident or parallel)",
            ));
        }
        let resx = l.int("resx", 320)?;
        let resy = l.int("resy", 200)?;
        if l.float("aspect_ratio", 1.0)? != 1.0 {
            self.warn(
                l.line_of("aspect_ratio"),
                "camera aspect_ratio ≠ 1 is ignored (pixels are square)",
            );
        }
        let ty = l.str("type", "perspective")?;
        let projection = match ty {
            "perspective" | "architect" => {
                let focal = l.float("focal", 1.0)?;
                if focal <= 0.0 {
                    return Err(self.err(l.line_of("focal"), "camera focal must be positive"));
                }
                Projection::Perspective {
                    fov: 2.0 * (0.5 / focal).atan().to_degrees(),
                    fov_axis: FovAxis::X,
                }
            }
            "orthographic" => {
                let scale = l.float("scale", 1.0)?;
                if scale <= 0.0 {
                    return Err(self.err(l.line_of("scale"), "camera scale must be positive"));
                }
                // Full width = scale; the height follows the film's aspect (set below).
                Projection::Orthographic {
                    half_height: 0.5 * scale,
                }
            }
            "angular" => {
                let a = l.float("angle", 90.0)?.clamp(1.0, 80.0);
                self.warn(
                    l.line_of("type"),
                    format!(
                        "angular camera approximated by a perspective camera of half-angle {a}°"
                    ),
                );
                Projection::Perspective {
                    fov: 2.0 * a,
                    fov_axis: FovAxis::X,
                }
            }
            "equirectangular" => {
                self.warn(
                    l.line_of("type"),
                    "equirectangular camera approximated by a 160° perspective camera",
                );
                Projection::Perspective {
                    fov: 160.0,
                    fov_axis: FovAxis::X,
                }
            }
            other => {
                return Err(self.err(
                    l.line_of("type"),
                    format!("camera '{}' has unknown type '{other}' (known: perspective, architect, orthographic, angular)", sec.name),
                ));
            }
        };
        let aperture = l.float_at_least("aperture", 0.0, 0.0)?;
        let dof = l.float("dof_distance", 0.0)?;
        self.scene.camera = Camera {
            to_world: Camera::look_at(from, to, up),
            projection,
            near_clip: l.float("nearClip", 0.0)?.max(0.0).max(1e-4),
            far_clip: match l.float("farClip", -1.0)? {
                f if f > 0.0 => f,
                _ => 1e30,
            },
            aperture_radius: if matches!(projection, Projection::Perspective { .. }) {
                aperture
            } else {
                0.0
            },
            focus_distance: if dof > 0.0 { dof } else { dir.length() },
        };
        // The render's size, else the camera's.
        let (w, h) = match self.render() {
            Some(r) => {
                let rl = r.params.at(self.file);
                (rl.int("width", resx)?, rl.int("height", resy)?)
            }
            None => (resx, resy),
        };
        if !(1..=32768).contains(&w) || !(1..=32768).contains(&h) {
            return Err(self.err(
                self.render_line("width"),
                format!("image size {w}x{h} is out of range (1..=32768)"),
            ));
        }
        self.scene.film.width = w as u32;
        self.scene.film.height = h as u32;
        if let Projection::Orthographic { half_height } = &mut self.scene.camera.projection {
            *half_height *= h as f32 / w as f32;
        }
        Ok(())
    }

    fn film(&mut self) -> Result<()> {
        let Some(r) = self.doc.render.as_ref() else {
            self.scene.spp = 1;
            return Ok(());
        };
        let l = r.params.at(self.file);
        let passes = l.int("AA_passes", 1)?.clamp(1, 1 << 16);
        let min = l.int("AA_minsamples", 1)?.clamp(1, 1 << 16);
        let inc = l.int("AA_inc_samples", 1)?.clamp(0, 1 << 16);
        self.scene.spp = (min + (passes - 1) * inc).clamp(1, 1 << 20) as u32;
        let pw = l.float("AA_pixelwidth", 1.5)?.clamp(0.5, 8.0);
        let gauss = Filter::Gaussian {
            stddev: pw / 12f32.sqrt(),
        };
        self.scene.film.filter = match l.str("filter_type", "gauss")?.to_ascii_lowercase().as_str()
        {
            "box" => Filter::Box,
            "gauss" | "gaussian" => gauss,
            other => {
                self.warn(
                    l.line_of("filter_type"),
                    format!("filter '{other}' is rendered with a Gaussian filter"),
                );
                gauss
            }
        };
        Ok(())
    }

    fn integrator(&mut self) -> Result<()> {
        let doc = self.doc;
        let name = match self.render() {
            Some(r) => r.params.at(self.file).str_opt("integrator_name")?,
            None => None,
        };
        let volume = [
            "none",
            "EmissionIntegrator",
            "SingleScatterIntegrator",
            "SkyIntegrator",
        ];
        let sec = match name {
            Some(n) => Some(
                doc.integrators
                    .iter()
                    .find(|i| i.name == n)
                    .ok_or_else(|| {
                        self.err(
                            self.render_line("integrator_name"),
                            format!("integrator_name '{n}' names no <integrator>"),
                        )
                    })?,
            ),
            None => doc.integrators.iter().find(|i| {
                !i.params
                    .at(self.file)
                    .str("type", "")
                    .is_ok_and(|t| volume.contains(&t))
            }),
        };
        let Some(sec) = sec else {
            return Ok(());
        };
        let l = sec.params.at(self.file);
        let ty = l.str("type", "")?;
        let it = &mut self.scene.integrator;
        match ty {
            // Only the photon integrator takes YafaRay's names; for the path tracer they are
            // translated here (`max_depth`), and handing on the rest (`AO_color`, …) would fail
            // the render.
            "photonmapping" => {
                it.kind = Some("photon".into());
                // `type` chose the integrator (and `name` is the section's); neither is a
                // parameter of it.
                let own: Vec<_> = sec
                    .params
                    .params
                    .iter()
                    .filter(|p| p.name != "type" && p.name != "name")
                    .collect();
                // Checked here, where each value still has its line (a render resolves them
                // later, as a list without places).
                let mut check = crate::params::Params::defaults("photon")?;
                for p in &own {
                    if let Err(e) = check.set(&p.name, &p.raw, "<integrator>") {
                        return Err(Error::scene(self.file, Some(p.line), e.to_string()));
                    }
                }
                let given: Vec<(String, String)> = own
                    .iter()
                    .map(|p| (p.name.clone(), p.raw.clone()))
                    .collect();
                it.params = if doc.version == 3 {
                    v3_photon_defaults(&given)
                } else {
                    vec![]
                };
                it.params.extend(given);
            }
            "pathtracing" => {
                it.kind = Some("path".into());
                it.max_depth = (l.int("bounces", 3)?.clamp(0, 1 << 16) + 2) as i32;
            }
            "directlighting" => {
                it.kind = Some("path".into());
                // Decided once the materials are known; see `finish_integrator`.
                self.direct_raydepth = Some(l.int("raydepth", 5)?.clamp(1, 1 << 16) as i32);
            }
            "bidirectional" | "SPPM" | "DebugIntegrator" => {
                self.warn(
                    l.line_of("type"),
                    format!("integrator '{ty}' is rendered by the path tracer"),
                );
                self.scene.integrator.kind = Some("path".into());
            }
            other => {
                return Err(self.err(
                    l.line_of("type"),
                    format!("integrator '{}' has unknown type '{other}' (known: photonmapping, pathtracing, directlighting)", sec.name),
                ));
            }
        }
        Ok(())
    }

    /// `directlighting`: direct light only, unless specular materials need YafaRay's raydepth.
    fn finish_integrator(&mut self) {
        if let Some(raydepth) = self.direct_raydepth {
            let specular = self.scene.materials.iter().any(|m| has_delta(&m.bsdf));
            self.scene.integrator.max_depth = if specular { raydepth + 1 } else { 2 };
        }
    }

    /// v3 parametric objects (spheres).
    fn objects(&mut self) -> Result<()> {
        let doc = self.doc;
        for o in &doc.objects {
            let l = o.params.at(self.file);
            match l.str("type", "")? {
                "sphere" => {
                    let r = l.float("radius", 1.0)?;
                    if r <= 0.0 {
                        return Err(l.err("sphere radius must be positive"));
                    }
                    let mat = match l.str_opt("material")? {
                        Some(m) => {
                            let e = self.material(m, l.line_of("material"))?;
                            (e.id, e.emission)
                        }
                        None => (self.default_material()?, None),
                    };
                    let (p, n, idx) =
                        geometry::sphere_mesh(l.point("center", Vec3::ZERO)?, r, 32, 64);
                    let first = self.scene.triangles.len();
                    self.scene.add_mesh(&p, &n, &[], &idx, mat.0, false);
                    if let Some((rad, two)) = mat.1 {
                        self.scene.make_area_lights(first, rad, two);
                    }
                }
                other => self.warn(
                    o.params.line,
                    format!(
                        "object '{}' of type '{other}' is not supported; skipped",
                        o.name
                    ),
                ),
            }
        }
        Ok(())
    }
}

fn has_delta(b: &crate::material::Bsdf) -> bool {
    use crate::material::Bsdf;
    match b {
        Bsdf::Mirror { .. } | Bsdf::Null | Bsdf::ThinDielectric { .. } => true,
        Bsdf::Dielectric { alpha, .. } | Bsdf::Conductor { alpha, .. } => *alpha == 0.0,
        Bsdf::Blend { a, b, .. } => has_delta(a) || has_delta(b),
        _ => false,
    }
}

/// Builds the scene IR from a parsed document.
fn build(file: &Path, doc: &Doc, input_bytes: usize) -> Result<Scene> {
    let mut b = Builder {
        file,
        dir: file.parent().map(Path::to_path_buf).unwrap_or_default(),
        doc,
        scene: {
            // YafaRay's photon-mapping defaults are in YafaRay's units, whichever integrator
            // the file names (`--integrator photon` may override it).
            let mut s = Scene::empty(file);
            s.integrator.absolute_lengths = true;
            s
        },
        tex_cache: HashMap::new(),
        image_cache: HashMap::new(),
        mat_cache: HashMap::new(),
        grey: None,
        emitter_mat: None,
        prepared: vec![],
        dropped: 0,
        direct_raydepth: None,
        max_triangles: geometry::max_triangles(input_bytes),
    };
    for w in &doc.warnings {
        b.scene.warnings.push(format!("{}:{w}", file.display()));
    }
    b.camera()?;
    b.film()?;
    b.integrator()?;
    let mesh_lights = b.mesh_lights()?;
    b.build_geometry(&mesh_lights)?;
    b.objects()?;
    b.build_lights(&mesh_lights)?;
    let bg = match doc.render.as_ref() {
        Some(r) => r.params.at(file).str_opt("background_name")?,
        None => None,
    };
    b.build_background(bg)?;
    b.finish_integrator();
    if let Some(i) = super::first_non_finite_light(&b.scene) {
        return Err(b.err(0, format!("light {i} has a non-finite position, direction or power (overflow of colour × power?)")));
    }
    Ok(b.scene)
}

/// Loads a YafaRay scene from text (`file` names it in messages and anchors relative paths).
pub fn load_str(file: &Path, text: &str) -> Result<Scene> {
    let doc = parse::parse(file, text)?;
    build(file, &doc, text.len())
}

pub fn load(path: &Path, _opts: &LoadOptions) -> Result<Scene> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let text = String::from_utf8(bytes).map_err(|e| {
        Error::scene(
            path,
            None,
            format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
        )
    })?;
    load_str(path, &text)
}

/// YafaRay v3's photon-mapping defaults where they differ from v4's (which are ours), for the
/// parameters a v3 file leaves out (`../shared/design/YAFARAY.md`): caustics on, a shadow depth of
/// 5, a 0.01 caustic
/// radius, 5 bounces (the caustic depth too), and the caustic mix and minimum gather path length following the file's
/// search count and diffuse radius. They go first, so that the file's own values override them.
fn v3_photon_defaults(given: &[(String, String)]) -> Vec<(String, String)> {
    use crate::params::{PHOTON, find};
    let value_of = |name: &str| {
        let i = find(PHOTON, name)?;
        given
            .iter()
            .rev()
            .find(|(n, _)| find(PHOTON, n) == Some(i))
            .map(|(_, v)| v.clone())
    };
    let mut out = vec![];
    let mut default = |name: &str, v3: Option<String>| {
        if let Some(v) = v3
            && value_of(name).is_none()
        {
            out.push((name.to_string(), v));
        }
    };
    default("caustics", Some("true".into()));
    default("shadow_depth", Some("5".into()));
    default("caustic_radius", Some("0.01".into()));
    default("bounces", Some("5".into()));
    default("caustic_depth", value_of("bounces").or(Some("5".into())));
    default(
        "caustic_mix",
        value_of("diffuse_search").or(Some("50".into())),
    );
    default(
        "fg_min_pathlen",
        value_of("diffuse_radius").or(Some("0.1".into())),
    );
    out
}
