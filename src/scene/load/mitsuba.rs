//! Mitsuba scene files (version 3 XML, and 0.6 / 2 files upgraded on the fly as Mitsuba 3 does)
//! into the IR.
//!
//! Supported: `<default>` + `$name` substitution (`-D` overrides win), `<include>`, `id` / `<ref>` /
//! `<alias>`, `<transform>` (`matrix`, `lookat`, `translate`, `rotate`, `scale`, composed in
//! document order), colours (`rgb`, `srgb`, `spectrum` constant / wavelength list / file, `float`).
//! Plugins: shapes `obj` `ply` `rectangle` `cube` `sphere` `disk` `cylinder` (with `face_normals`,
//! `flip_normals`, nested or referenced bsdf, nested `area` emitter); bsdfs `diffuse` `roughdiffuse`
//! `conductor` `roughconductor` `plastic` `roughplastic` `dielectric` `roughdielectric`
//! `thindielectric` `twosided` `mask` `blendbsdf` `null` `bumpmap` `normalmap` (`coating` over
//! a diffuse bsdf as `plastic`, else reduced to its inner bsdf with a warning); textures
//! `bitmap`; emitters `area` `point` `spot` `directional` `constant` `envmap`; sensors `perspective` `thinlens` `orthographic`; `hdrfilm`
//! with `box` / `tent` / `gaussian`; any sampler (its `sample_count`); any integrator (its type, and
//! its parameters as strings; `path` / `volpath` map to our path tracer).
//!
//! Files older than 2.0 get Mitsuba 3's upgrade: parameter names camelCase → snake_case (not those of
//! `<default>`), `lookAt` → `lookat`, `diffuse_reflectance` → `reflectance` inside `diffuse`.
//! Unknown plugins and malformed values are errors naming file and line; unknown parameters are
//! warnings (ignoring them is what a renderer without the feature can do safely).

use super::LoadOptions;
use super::obj::{MeshData, compute_vertex_normals, frame_camera};
use super::pbr::MetallicRoughness;
use crate::camera::{Camera, FovAxis, Projection};
use crate::error::{Error, Result};
use crate::light::{EnvMap, Light};
use crate::material::{Bsdf, Coating, Material, Microfacet, NormalDetail};
use crate::math::{Mat3, Mat4, PI, Rgb, Vec2, Vec3, avg, luminance};
use crate::scene::{Filter, Scene};
use crate::texture::{ColorSpace, Image, Tex};
use roxmltree::{Document, Node, NodeId};
use std::cell::Cell;
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

/// Tessellation of analytic shapes (the IR is triangles only): fine enough that the area and the
/// silhouette of a sphere are within ~0.1 % of the analytic one.
const SPHERE_PHI: usize = 128;
const SPHERE_THETA: usize = 64;
const DISK_SEGMENTS: usize = 128;

const MAX_INCLUDE_DEPTH: usize = 16;
/// Deepest nesting of BSDFs inside one another that a scene may use.
const MAX_BSDF_DEPTH: usize = 64;

pub fn load(path: &Path, opts: &LoadOptions) -> Result<Scene> {
    let mut st = State {
        scene: Scene::empty(path),
        params: opts.defines.clone(),
        used_params: HashSet::new(),
        named: HashMap::new(),
        resolving: vec![],
        images: HashMap::new(),
        default_material: None,
        sensor_seen: false,
        search_dirs: vec![],
        include_depth: 0,
        bsdf_depth: 0,
        degenerate: None,
    };
    st.load_file(path, None)?;
    st.finish(opts)
}

// ---------------------------------------------------------------------------------------------
// Loader state and per-document context

/// A parsed object that can be referenced by id.
#[derive(Clone, Debug)]
enum Named {
    Bsdf { desc: MatDesc, index: u32 },
    Texture(TexSrc),
}

/// A BSDF as the plugins nest it, before it becomes a [`Material`].
#[derive(Clone, Debug)]
struct MatDesc {
    name: String,
    bsdf: Bsdf,
    two_sided: bool,
    opacity: Option<Tex>,
    normal_detail: Option<NormalDetail>,
}

/// A texture before we know whether it is read as a colour or as a scalar (opacity, roughness).
#[derive(Clone, Debug)]
enum TexSrc {
    Const(Rgb),
    Bitmap { path: PathBuf, raw: bool },
}

#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
enum ImageUse {
    Color,
    /// Mitsuba reads a colour bitmap as a scalar through its luminance (`eval_1`).
    Luminance,
}

struct State {
    scene: Scene,
    /// `-D` definitions first, then `<default>`s not overridden (Mitsuba's order).
    params: Vec<(String, String)>,
    used_params: HashSet<String>,
    named: HashMap<String, Named>,
    /// Ids being resolved (for reference cycles).
    resolving: Vec<String>,
    images: HashMap<(PathBuf, bool, ImageUse), u32>,
    default_material: Option<u32>,
    sensor_seen: bool,
    /// `<path>` folders, searched after the file's own directory.
    search_dirs: Vec<PathBuf>,
    include_depth: usize,
    /// BSDFs being read inside one another (`twosided`, `blendbsdf`, `mask`, …).
    bsdf_depth: usize,
    /// Zero-area triangles dropped: (count, shapes, first shape's place), reported once.
    degenerate: Option<(usize, usize, String)>,
}

struct Doc<'a, 'i> {
    doc: &'a Document<'i>,
    file: PathBuf,
    dir: PathBuf,
    /// Version < 2: apply Mitsuba 3's upgrade rules.
    upgrade: bool,
    /// Every element with an id, for references (also forward ones).
    decls: HashMap<String, NodeId>,
}

impl<'a, 'i> Doc<'a, 'i> {
    fn line(&self, n: Node) -> u32 {
        self.doc.text_pos_at(n.range().start).row
    }
    fn err(&self, n: Node, msg: impl Into<String>) -> Error {
        Error::scene(&self.file, Some(self.line(n)), msg.into())
    }
    fn warn(&self, st: &mut State, n: Node, msg: impl AsRef<str>) {
        st.scene.warnings.push(format!(
            "{}:{}: {}",
            self.file.display(),
            self.line(n),
            msg.as_ref()
        ));
    }
}

/// Mitsuba 3's camelCase → snake_case rule for pre-2.0 files: an upper-case letter after a lower-case
/// one starts a new word, and the run of upper-case letters that follows is lowered.
fn snake_case(name: &str) -> String {
    let c: Vec<char> = name.chars().collect();
    let mut out = String::with_capacity(name.len() + 4);
    let mut i = 0;
    while i < c.len() {
        out.push(c[i]);
        if i + 1 < c.len() && c[i].is_ascii_lowercase() && c[i + 1].is_ascii_uppercase() {
            out.push('_');
            i += 1;
            while i < c.len() && c[i].is_ascii_uppercase() {
                out.push(c[i].to_ascii_lowercase());
                i += 1;
            }
            continue;
        }
        i += 1;
    }
    out
}

fn parse_version(v: &str) -> Option<(u32, u32, u32)> {
    let p: Vec<&str> = v.trim().split('.').collect();
    if p.len() != 3 {
        return None;
    }
    Some((p[0].parse().ok()?, p[1].parse().ok()?, p[2].parse().ok()?))
}

fn tokens(s: &str) -> Vec<&str> {
    s.split(|c: char| c == ',' || c.is_whitespace())
        .filter(|t| !t.is_empty())
        .collect()
}

impl State {
    /// Attribute `name` of `n` with `$param` substitution (longest names first, as Mitsuba).
    fn attr(&mut self, d: &Doc, n: Node, name: &str) -> Result<Option<String>> {
        let Some(v) = n.attribute(name) else {
            return Ok(None);
        };
        if !v.contains('$') {
            return Ok(Some(v.to_string()));
        }
        let mut keys: Vec<usize> = (0..self.params.len()).collect();
        keys.sort_by_key(|&i| std::cmp::Reverse(self.params[i].0.len()));
        let mut s = v.to_string();
        for i in keys {
            let (k, val) = &self.params[i];
            let pat = format!("${k}");
            if s.contains(&pat) {
                s = s.replace(&pat, val);
                self.used_params.insert(k.clone());
            }
        }
        if s.contains('$') {
            return Err(d.err(
                n,
                format!(
                    "<{}> attribute {name}=\"{v}\" uses an undefined parameter (no <default> or -D for it)",
                    n.tag_name().name()
                ),
            ));
        }
        Ok(Some(s))
    }

    fn req_attr(&mut self, d: &Doc, n: Node, name: &str) -> Result<String> {
        self.attr(d, n, name)?.ok_or_else(|| {
            d.err(
                n,
                format!("<{}> lacks the '{name}' attribute", n.tag_name().name()),
            )
        })
    }

    /// The parameter name of `n`, upgraded for old files.
    fn pname(&mut self, d: &Doc, n: Node) -> Result<String> {
        let name = self.attr(d, n, "name")?.unwrap_or_default();
        Ok(if d.upgrade && n.tag_name().name() != "default" {
            snake_case(&name)
        } else {
            name
        })
    }

    fn resolve_file(&self, d: &Doc, name: &str) -> PathBuf {
        let p = Path::new(name);
        if p.is_absolute() {
            return p.to_path_buf();
        }
        let local = d.dir.join(p);
        if local.exists() {
            return local;
        }
        for s in &self.search_dirs {
            let q = s.join(p);
            if q.exists() {
                return q;
            }
        }
        local
    }

    // -----------------------------------------------------------------------------------------
    // Files and the scene element

    fn load_file(&mut self, path: &Path, from: Option<(&Doc, Node)>) -> Result<()> {
        let text = std::fs::read_to_string(path).map_err(|e| match from {
            Some((d, n)) => d.err(
                n,
                format!("cannot read included file {}: {e}", path.display()),
            ),
            None => Error::io(path, e),
        })?;
        let doc = Document::parse(&text).map_err(|e| super::xml_error(path, &text, e))?;
        let root = doc.root_element();
        let mut d = Doc {
            doc: &doc,
            file: path.to_path_buf(),
            dir: path.parent().unwrap_or(Path::new(".")).to_path_buf(),
            upgrade: false,
            decls: HashMap::new(),
        };
        if root.tag_name().name() != "scene" {
            return Err(d.err(
                root,
                format!(
                    "root element is <{}>, expected <scene>",
                    root.tag_name().name()
                ),
            ));
        }
        match root.attribute("version") {
            Some(v) => match parse_version(v) {
                Some((major, _, _)) => d.upgrade = major < 2,
                None => return Err(d.err(root, format!("cannot parse version \"{v}\""))),
            },
            None if from.is_none() => {
                return Err(d.err(root, "<scene> lacks the version attribute"));
            }
            None => {}
        }
        // Defaults first, so that `$name` works anywhere in the file.
        for c in root.children().filter(|c| c.has_tag_name("default")) {
            let name = self.req_attr(&d, c, "name")?;
            let value = self.req_attr(&d, c, "value")?;
            if name.is_empty() {
                return Err(d.err(c, "<default> with an empty name"));
            }
            if !self.params.iter().any(|(k, _)| *k == name) {
                self.params.push((name, value));
            }
        }
        // Declarations are object elements with an id (`<ref>` / `<alias>` only use one).
        for n in doc
            .descendants()
            .filter(|n| n.is_element() && !n.has_tag_name("ref") && !n.has_tag_name("alias"))
        {
            if let Some(id) = self.attr(&d, n, "id")?
                && let Some(prev) = d.decls.insert(id.clone(), n.id())
            {
                let prev = doc.get_node(prev).unwrap();
                return Err(d.err(
                    n,
                    format!(
                        "duplicate id \"{id}\" (first defined at line {})",
                        d.line(prev)
                    ),
                ));
            }
        }
        for c in root.children().filter(|c| c.is_element()) {
            self.top_level(&d, c)?;
        }
        Ok(())
    }

    fn top_level(&mut self, d: &Doc, n: Node) -> Result<()> {
        match n.tag_name().name() {
            "default" => Ok(()),
            "include" => {
                let f = self.req_attr(d, n, "filename")?;
                let p = self.resolve_file(d, &f);
                if !p.is_file() {
                    return Err(d.err(
                        n,
                        format!("included file \"{}\" {}", p.display(), super::missing(&p)),
                    ));
                }
                if self.include_depth >= MAX_INCLUDE_DEPTH {
                    return Err(d.err(n, "<include> nested too deeply (a cycle?)"));
                }
                self.include_depth += 1;
                let r = self.load_file(&p, Some((d, n)));
                self.include_depth -= 1;
                r
            }
            "path" => {
                let v = self.req_attr(d, n, "value")?;
                let p = d.dir.join(v);
                if !p.is_dir() {
                    return Err(d.err(n, format!("<path>: folder \"{}\" not found", p.display())));
                }
                self.search_dirs.push(p);
                Ok(())
            }
            "alias" => {
                let id = self.req_attr(d, n, "id")?;
                let as_ = self.req_attr(d, n, "as")?;
                let target = self.resolve(d, n, &id)?;
                self.named.insert(as_, target);
                Ok(())
            }
            "integrator" => self.integrator(d, n),
            "sensor" => self.sensor(d, n),
            "shape" => self.shape(d, n),
            "emitter" => self.emitter(d, n, None).map(|_| ()),
            "bsdf" => {
                if n.attribute("id").is_none() {
                    d.warn(
                        self,
                        n,
                        "ignoring a top-level <bsdf> without an id (nothing can use it)",
                    );
                    return Ok(());
                }
                self.named_bsdf(d, n).map(|_| ())
            }
            "texture" | "spectrum" if n.attribute("type").is_some() => {
                if n.attribute("id").is_none() {
                    d.warn(self, n, "ignoring a top-level <texture> without an id");
                    return Ok(());
                }
                self.named_texture(d, n).map(|_| ())
            }
            "medium" | "phase" | "volume" => {
                d.warn(
                    self,
                    n,
                    format!(
                        "participating media are not supported; ignoring <{}>",
                        n.tag_name().name()
                    ),
                );
                Ok(())
            }
            "float" | "integer" | "boolean" | "string" | "rgb" | "spectrum" | "point"
            | "vector" | "transform" => {
                let name = self.pname(d, n)?;
                d.warn(self, n, format!("ignoring scene parameter '{name}'"));
                Ok(())
            }
            other => Err(d.err(n, format!("unknown element <{other}> in <scene>"))),
        }
    }

    /// A referenced object: already parsed, or parsed now from its declaration.
    fn resolve(&mut self, d: &Doc, at: Node, id: &str) -> Result<Named> {
        if let Some(x) = self.named.get(id) {
            return Ok(x.clone());
        }
        let Some(&nid) = d.decls.get(id) else {
            return Err(d.err(at, format!("reference to unknown id \"{id}\"")));
        };
        if self.resolving.iter().any(|r| r == id) {
            return Err(d.err(at, format!("reference cycle through id \"{id}\"")));
        }
        let node = d.doc.get_node(nid).unwrap();
        self.resolving.push(id.to_string());
        let r = match node.tag_name().name() {
            "bsdf" => self.named_bsdf(d, node),
            "texture" | "spectrum" => self.named_texture(d, node),
            other => Err(d.err(
                at,
                format!("id \"{id}\" names a <{other}>, which cannot be referenced here"),
            )),
        };
        self.resolving.pop();
        r
    }

    fn named_bsdf(&mut self, d: &Doc, n: Node) -> Result<Named> {
        let id = self.attr(d, n, "id")?.unwrap_or_default();
        if let Some(x) = self.named.get(&id) {
            return Ok(x.clone());
        }
        let desc = self.bsdf(d, n)?;
        let index = self.add_material(&desc);
        let named = Named::Bsdf { desc, index };
        if !id.is_empty() {
            self.named.insert(id, named.clone());
        }
        Ok(named)
    }

    fn named_texture(&mut self, d: &Doc, n: Node) -> Result<Named> {
        let id = self.attr(d, n, "id")?.unwrap_or_default();
        if let Some(x) = self.named.get(&id) {
            return Ok(x.clone());
        }
        let t = Named::Texture(self.texture(d, n)?);
        if !id.is_empty() {
            self.named.insert(id, t.clone());
        }
        Ok(t)
    }

    fn add_material(&mut self, m: &MatDesc) -> u32 {
        self.scene.materials.push(Material {
            name: m.name.clone(),
            bsdf: m.bsdf.clone(),
            two_sided: m.two_sided,
            opacity: m.opacity,
            normal_detail: m.normal_detail,
        });
        self.scene.materials.len() as u32 - 1
    }

    fn finish(mut self, opts: &LoadOptions) -> Result<Scene> {
        if !self.sensor_seen {
            self.scene.warnings.push(format!(
                "{}: no <sensor>; framing the scene's bounding box",
                self.scene.source.display()
            ));
            self.scene.camera = frame_camera(&self.scene, opts);
        }
        if let Some((count, shapes, at)) = &self.degenerate {
            self.scene.warnings.push(format!(
                "{at}: dropped {count} degenerate (zero-area) triangles in {shapes} shape(s)"
            ));
        }
        for (k, _) in &opts.defines {
            if !self.used_params.contains(k) {
                self.scene.warnings.push(format!(
                    "{}: -D {k}=… has no effect (the file never uses ${k})",
                    self.scene.source.display()
                ));
            }
        }
        Ok(self.scene)
    }
}

// ---------------------------------------------------------------------------------------------
// Properties of an object element

#[derive(Clone, Debug)]
enum PVal {
    Num(f64),
    Bool(bool),
    Str(String),
    Color(Rgb),
    Vec3(Vec3),
    Transform(Mat4),
    Ref(String),
    Object(NodeId),
}

#[derive(Debug)]
struct Prop {
    name: String,
    val: PVal,
    node: NodeId,
    used: Cell<bool>,
}

/// The children of a plugin element, parsed (values checked, `$` substituted, names upgraded).
struct Props {
    plugin: String,
    kind: String,
    list: Vec<Prop>,
}

impl Props {
    fn get(&self, name: &str) -> Option<&Prop> {
        let p = self.list.iter().rev().find(|p| p.name == name)?;
        p.used.set(true);
        Some(p)
    }
    fn has(&self, name: &str) -> bool {
        self.list.iter().any(|p| p.name == name)
    }
    /// Unnamed (or any-named) nested objects and references with the given tag.
    /// References are classified by their declaration in this document, or by what an id named
    /// in another (included) document resolved to.
    fn objects<'s>(&'s self, d: &Doc, named: &HashMap<String, Named>, tag: &str) -> Vec<&'s Prop> {
        self.list
            .iter()
            .filter(|p| match &p.val {
                PVal::Object(id) => d.doc.get_node(*id).unwrap().has_tag_name(tag),
                PVal::Ref(rid) => match d.decls.get(rid) {
                    Some(n) => d.doc.get_node(*n).unwrap().has_tag_name(tag),
                    None => match named.get(rid) {
                        Some(Named::Bsdf { .. }) => tag == "bsdf",
                        Some(Named::Texture(_)) => tag == "texture",
                        None => false,
                    },
                },
                _ => false,
            })
            .inspect(|p| p.used.set(true))
            .collect()
    }
    fn node<'a, 'i>(&self, d: &Doc<'a, 'i>, p: &Prop) -> Node<'a, 'i> {
        d.doc.get_node(p.node).unwrap()
    }
}

fn parse_f64(d: &Doc, n: Node, s: &str, what: &str) -> Result<f64> {
    match s.trim().parse::<f64>() {
        Ok(v) if !v.is_nan() => Ok(v),
        _ => Err(d.err(
            n,
            format!("cannot parse {what} \"{s}\" in <{}>", n.tag_name().name()),
        )),
    }
}

fn parse_finite(d: &Doc, n: Node, s: &str, what: &str) -> Result<f32> {
    let v = parse_f64(d, n, s, what)? as f32;
    if !v.is_finite() {
        return Err(d.err(n, format!("{what} \"{s}\" is not finite")));
    }
    Ok(v)
}

fn srgb_decode(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

impl State {
    fn props(&mut self, d: &Doc, n: Node) -> Result<Props> {
        let plugin = n.tag_name().name().to_string();
        let kind = self.attr(d, n, "type")?.unwrap_or_default();
        let within_emitter = plugin == "emitter";
        let mut list = vec![];
        for c in n.children().filter(|c| c.is_element()) {
            let tag = c.tag_name().name();
            let name = self.pname(d, c)?;
            let val = match tag {
                "float" | "integer" => {
                    let v = self.req_attr(d, c, "value")?;
                    let x = parse_f64(d, c, &v, tag)?;
                    if tag == "integer" && x.fract() != 0.0 {
                        return Err(d.err(
                            c,
                            format!("<integer name=\"{name}\"> value \"{v}\" is not an integer"),
                        ));
                    }
                    PVal::Num(x)
                }
                "boolean" => {
                    let v = self.req_attr(d, c, "value")?;
                    match v.trim().to_ascii_lowercase().as_str() {
                        "true" => PVal::Bool(true),
                        "false" => PVal::Bool(false),
                        _ => {
                            return Err(d.err(
                                c,
                                format!(
                                    "<boolean name=\"{name}\"> value \"{v}\" is not true/false"
                                ),
                            ));
                        }
                    }
                }
                "string" => PVal::Str(self.req_attr(d, c, "value")?),
                "rgb" | "color" => PVal::Color(self.rgb_value(d, c, false)?),
                "srgb" => PVal::Color(self.rgb_value(d, c, true)?),
                "spectrum" if c.attribute("type").is_none() => {
                    PVal::Color(self.spectrum_value(d, c, &name, within_emitter)?)
                }
                "point" | "vector" => PVal::Vec3(self.vec3_value(d, c, 0.0)?),
                "transform" => PVal::Transform(self.transform(d, c)?),
                "ref" => PVal::Ref(self.req_attr(d, c, "id")?),
                "bsdf" | "texture" | "spectrum" | "emitter" | "shape" | "sensor" | "film"
                | "sampler" | "rfilter" | "integrator" | "medium" | "phase" | "volume" => {
                    PVal::Object(c.id())
                }
                "default" => {
                    return Err(d.err(c, "<default> is only allowed directly inside <scene>"));
                }
                "blackbody" => {
                    return Err(d.err(c, "<blackbody> colours are not supported; use <rgb>"));
                }
                other => {
                    return Err(d.err(
                        c,
                        format!("unknown element <{other}> inside <{plugin} type=\"{kind}\">"),
                    ));
                }
            };
            list.push(Prop {
                name,
                val,
                node: c.id(),
                used: Cell::new(false),
            });
        }
        Ok(Props { plugin, kind, list })
    }

    fn warn_unused(&mut self, d: &Doc, p: &Props) {
        for x in &p.list {
            if !x.used.get() {
                let n = d.doc.get_node(x.node).unwrap();
                let what = if x.name.is_empty() {
                    format!("nested <{}>", n.tag_name().name())
                } else {
                    format!("parameter '{}'", x.name)
                };
                d.warn(
                    self,
                    n,
                    format!("ignoring {what} of <{} type=\"{}\">", p.plugin, p.kind),
                );
            }
        }
    }

    fn rgb_value(&mut self, d: &Doc, n: Node, srgb: bool) -> Result<Rgb> {
        let v = self.req_attr(d, n, "value")?;
        let c = if srgb && v.trim_start().starts_with('#') {
            let h = v.trim().trim_start_matches('#');
            let byte = |i: usize| {
                h.get(i..i + 2)
                    .and_then(|s| u8::from_str_radix(s, 16).ok())
                    .map(|b| b as f32 / 255.0)
            };
            match (h.len(), byte(0), byte(2), byte(4)) {
                (6, Some(r), Some(g), Some(b)) => Rgb::new(r, g, b),
                _ => return Err(d.err(n, format!("cannot parse colour \"{v}\""))),
            }
        } else {
            let t = tokens(&v);
            let f: Vec<f32> = t
                .iter()
                .map(|s| parse_finite(d, n, s, "colour component"))
                .collect::<Result<_>>()?;
            match f.len() {
                1 => Rgb::splat(f[0]),
                3 => Rgb::new(f[0], f[1], f[2]),
                _ => {
                    return Err(d.err(n, format!("colour \"{v}\" needs one or three values")));
                }
            }
        };
        Ok(if srgb { c.map(srgb_decode) } else { c })
    }

    /// `<spectrum>`: a constant (grey), `wavelength:value` pairs or a file of pairs, converted to
    /// RGB as Mitsuba's RGB variants do (CIE 1931 integration; reflectances clamped to [0, 1]).
    fn spectrum_value(&mut self, d: &Doc, n: Node, name: &str, emitter: bool) -> Result<Rgb> {
        let (mut wl, mut val) = (vec![], vec![]);
        if let Some(v) = self.attr(d, n, "value")? {
            let t = tokens(&v);
            if t.len() == 1 && !t[0].contains(':') {
                return Ok(Rgb::splat(parse_finite(d, n, t[0], "spectrum value")?));
            }
            if t.len() == 3 && t.iter().all(|s| !s.contains(':')) {
                // Mitsuba 0.6 RGB builds read three bare values as the colour's bins.
                d.warn(
                    self,
                    n,
                    "<spectrum> with three bare values read as RGB (Mitsuba 0.6 RGB mode)",
                );
                let f: Vec<f32> = t
                    .iter()
                    .map(|s| parse_finite(d, n, s, "spectrum value"))
                    .collect::<Result<_>>()?;
                return Ok(Rgb::new(f[0], f[1], f[2]));
            }
            for tok in t {
                let Some((a, b)) = tok.split_once(':') else {
                    return Err(d.err(
                        n,
                        format!("spectrum entry \"{tok}\" is not wavelength:value"),
                    ));
                };
                wl.push(parse_finite(d, n, a, "wavelength")?);
                val.push(parse_finite(d, n, b, "spectrum value")?);
            }
        } else if let Some(f) = self.attr(d, n, "filename")? {
            let p = self.resolve_file(d, &f);
            let text = std::fs::read_to_string(&p)
                .map_err(|e| d.err(n, format!("cannot read spectrum file {}: {e}", p.display())))?;
            for line in text.lines() {
                let line = line.trim();
                if line.is_empty() || line.starts_with('#') {
                    continue;
                }
                let t = tokens(line);
                if t.len() != 2 {
                    return Err(d.err(n, format!("{}: bad line \"{line}\"", p.display())));
                }
                wl.push(parse_finite(d, n, t[0], "wavelength")?);
                val.push(parse_finite(d, n, t[1], "spectrum value")?);
            }
        } else {
            return Err(d.err(n, "<spectrum> needs a value or filename attribute"));
        }
        if wl.len() < 2 || wl.windows(2).any(|w| w[1] <= w[0]) {
            return Err(d.err(
                n,
                "spectrum needs two or more wavelengths in increasing order",
            ));
        }
        // No reflectance, radiance or index is negative; the RGB conversion would clamp a
        // negative reflectance to a silent black.
        if let Some(v) = val.iter().find(|v| **v < 0.0) {
            return Err(d.err(n, format!("spectrum value {v} of '{name}' is negative")));
        }
        let unbounded = emitter || matches!(name, "eta" | "k" | "int_ior" | "ext_ior");
        Ok(spectrum_to_rgb(&wl, &val, !unbounded))
    }

    fn vec3_value(&mut self, d: &Doc, n: Node, default: f32) -> Result<Vec3> {
        if let Some(v) = self.attr(d, n, "value")? {
            if ["x", "y", "z"].iter().any(|a| n.attribute(*a).is_some()) {
                return Err(d.err(n, "cannot mix 'value' with x/y/z attributes"));
            }
            let t = tokens(&v);
            let f: Vec<f32> = t
                .iter()
                .map(|s| parse_finite(d, n, s, "number"))
                .collect::<Result<_>>()?;
            return match f.len() {
                1 => Ok(Vec3::splat(f[0])),
                3 => Ok(Vec3::new(f[0], f[1], f[2])),
                _ => Err(d.err(n, format!("\"{v}\" needs one or three values"))),
            };
        }
        let mut out = Vec3::splat(default);
        for (i, a) in ["x", "y", "z"].iter().enumerate() {
            if let Some(s) = self.attr(d, n, a)? {
                out[i] = parse_finite(d, n, &s, "number")?;
            }
        }
        Ok(out)
    }

    fn named_vec3(&mut self, d: &Doc, n: Node, attr: &str) -> Result<Vec3> {
        let v = self.req_attr(d, n, attr)?;
        let f: Vec<f32> = tokens(&v)
            .iter()
            .map(|s| parse_finite(d, n, s, "number"))
            .collect::<Result<_>>()?;
        if f.len() != 3 {
            return Err(d.err(n, format!("{attr}=\"{v}\" needs three values")));
        }
        Ok(Vec3::new(f[0], f[1], f[2]))
    }

    /// `<transform>`: its operations composed in document order (each applied after the previous).
    fn transform(&mut self, d: &Doc, n: Node) -> Result<Mat4> {
        let mut m = Mat4::IDENTITY;
        for c in n.children().filter(|c| c.is_element()) {
            let op = match c.tag_name().name() {
                "translate" => Mat4::from_translation(self.vec3_value(d, c, 0.0)?),
                "scale" => Mat4::from_scale(self.vec3_value(d, c, 1.0)?),
                "rotate" => {
                    let axis = self.vec3_value(d, c, 0.0)?;
                    let a = self.req_attr(d, c, "angle")?;
                    let angle = parse_finite(d, c, &a, "angle")?;
                    if !(axis.length() > 0.0) {
                        return Err(d.err(c, "<rotate> needs a non-zero axis"));
                    }
                    Mat4::from_axis_angle(axis.normalize(), angle.to_radians())
                }
                "matrix" => {
                    let v = self.req_attr(d, c, "value")?;
                    let t = tokens(&v);
                    let f: Vec<f32> = t
                        .iter()
                        .map(|s| parse_f64(d, c, s, "matrix entry").map(|x| x as f32))
                        .collect::<Result<_>>()?;
                    match f.len() {
                        // Row-major in the file; glam is column-major.
                        // Points and normals go through the affine part only: a projective
                        // bottom row would be dropped in silence.
                        16 if f[12..] != [0.0, 0.0, 0.0, 1.0] => {
                            return Err(d.err(
                                c,
                                format!(
                                    "<matrix> has the bottom row {:?}; only affine transforms \
                                     (0 0 0 1) are supported",
                                    &f[12..]
                                ),
                            ));
                        }
                        16 => Mat4::from_cols_slice(&f).transpose(),
                        9 => Mat4::from_mat3(Mat3::from_cols_slice(&f).transpose()),
                        k => {
                            return Err(
                                d.err(c, format!("<matrix> needs 16 (or 9) values, got {k}"))
                            );
                        }
                    }
                }
                "lookat" | "lookAt" => {
                    let o = self.named_vec3(d, c, "origin")?;
                    let t = self.named_vec3(d, c, "target")?;
                    let given_up = c.attribute("up").is_some();
                    let mut up = if given_up {
                        self.named_vec3(d, c, "up")?
                    } else {
                        Vec3::ZERO
                    };
                    if given_up && !(up.length_squared() > 0.0) {
                        // A zero `up` picked an arbitrary roll: the view turned silently.
                        return Err(d.err(c, "<lookat> up must not be zero"));
                    }
                    let dir = (t - o).normalize_or_zero();
                    if !(t - o).length().is_finite() {
                        // Finite points whose distance overflows (1e20 and more apart).
                        return Err(d.err(
                            c,
                            "<lookat> origin and target are too far apart for 32-bit floats",
                        ));
                    }
                    if dir == Vec3::ZERO {
                        return Err(d.err(c, "<lookat> origin and target coincide"));
                    }
                    if up.length_squared() == 0.0 {
                        up = crate::math::Frame::from_normal(dir).s;
                    }
                    let m = Camera::look_at(o, t, up);
                    if !m.is_finite() {
                        return Err(d.err(c, "<lookat> up is parallel to the view direction"));
                    }
                    m
                }
                other => {
                    return Err(d.err(c, format!("unknown transform operation <{other}>")));
                }
            };
            m = op * m;
            if !m.is_finite() {
                return Err(d.err(c, "transform is not finite (NaN or infinite entries)"));
            }
        }
        Ok(m)
    }

    // -----------------------------------------------------------------------------------------
    // Typed property getters

    fn get_f32(&mut self, d: &Doc, p: &Props, name: &str, default: f32) -> Result<f32> {
        match p.get(name) {
            None => Ok(default),
            Some(x) => match &x.val {
                PVal::Num(v) if v.is_finite() => Ok(*v as f32),
                PVal::Num(_) => Err(d.err(p.node(d, x), format!("'{name}' is not finite"))),
                PVal::Color(c) => Ok(luminance(*c)),
                PVal::Object(_) | PVal::Ref(_) => {
                    let t = self.tex_src(d, p, x)?;
                    d.warn(
                        self,
                        p.node(d, x),
                        format!("textured '{name}' is not supported; using its mean"),
                    );
                    Ok(luminance(self.tex_mean(d, p.node(d, x), &t)?))
                }
                _ => Err(d.err(p.node(d, x), format!("'{name}' must be a number"))),
            },
        }
    }

    fn get_int(&mut self, d: &Doc, p: &Props, name: &str, default: i64) -> Result<i64> {
        match p.get(name) {
            None => Ok(default),
            Some(x) => match &x.val {
                PVal::Num(v) if v.fract() == 0.0 && v.abs() < 1e15 => Ok(*v as i64),
                _ => Err(d.err(p.node(d, x), format!("'{name}' must be an integer"))),
            },
        }
    }

    fn get_bool(&mut self, d: &Doc, p: &Props, name: &str, default: bool) -> Result<bool> {
        match p.get(name) {
            None => Ok(default),
            Some(x) => match &x.val {
                PVal::Bool(b) => Ok(*b),
                _ => Err(d.err(p.node(d, x), format!("'{name}' must be a <boolean>"))),
            },
        }
    }

    fn get_str(&mut self, d: &Doc, p: &Props, name: &str) -> Result<Option<String>> {
        match p.get(name) {
            None => Ok(None),
            Some(x) => match &x.val {
                PVal::Str(s) => Ok(Some(s.clone())),
                _ => Err(d.err(p.node(d, x), format!("'{name}' must be a <string>"))),
            },
        }
    }

    fn get_transform(&mut self, d: &Doc, p: &Props, name: &str) -> Result<Mat4> {
        match p.get(name) {
            None => Ok(Mat4::IDENTITY),
            Some(x) => match &x.val {
                PVal::Transform(m) => Ok(*m),
                _ => Err(d.err(p.node(d, x), format!("'{name}' must be a <transform>"))),
            },
        }
    }

    fn get_vec3(&mut self, d: &Doc, p: &Props, name: &str) -> Result<Option<Vec3>> {
        match p.get(name) {
            None => Ok(None),
            Some(x) => match &x.val {
                PVal::Vec3(v) => Ok(Some(*v)),
                _ => Err(d.err(
                    p.node(d, x),
                    format!("'{name}' must be a <point> or <vector>"),
                )),
            },
        }
    }

    /// A colour-valued parameter that may be a texture.
    fn tex_src(&mut self, d: &Doc, p: &Props, x: &Prop) -> Result<TexSrc> {
        match &x.val {
            PVal::Num(v) => Ok(TexSrc::Const(Rgb::splat(*v as f32))),
            PVal::Color(c) => Ok(TexSrc::Const(*c)),
            PVal::Object(id) => {
                let n = d.doc.get_node(*id).unwrap();
                if !(n.has_tag_name("texture") || n.has_tag_name("spectrum")) {
                    return Err(d.err(
                        n,
                        format!(
                            "'{}' expects a colour or texture, got <{}>",
                            x.name,
                            n.tag_name().name()
                        ),
                    ));
                }
                match self.attr(d, n, "id")? {
                    Some(_) => match self.named_texture(d, n)? {
                        Named::Texture(t) => Ok(t),
                        _ => unreachable!(),
                    },
                    None => self.texture(d, n),
                }
            }
            PVal::Ref(id) => match self.resolve(d, p.node(d, x), id)? {
                Named::Texture(t) => Ok(t),
                _ => Err(d.err(
                    p.node(d, x),
                    format!("'{}' refers to \"{id}\", which is not a texture", x.name),
                )),
            },
            _ => Err(d.err(
                p.node(d, x),
                format!("'{}' must be a colour or texture", x.name),
            )),
        }
    }

    fn get_tex(&mut self, d: &Doc, p: &Props, name: &str, default: Rgb) -> Result<Tex> {
        match p.get(name) {
            None => Ok(Tex::Const(default)),
            Some(x) => {
                let s = self.tex_src(d, p, x)?;
                self.tex(d, p.node(d, x), &s, ImageUse::Color)
            }
        }
    }

    /// A colour parameter the IR stores as a constant: textures fall back to their mean.
    fn get_rgb(&mut self, d: &Doc, p: &Props, name: &str, default: Rgb) -> Result<Rgb> {
        match p.get(name) {
            None => Ok(default),
            Some(x) => {
                let s = self.tex_src(d, p, x)?;
                if let TexSrc::Const(c) = s {
                    return Ok(c);
                }
                let n = p.node(d, x);
                d.warn(
                    self,
                    n,
                    format!("textured '{name}' is not supported; using the texture's mean"),
                );
                self.tex_mean(d, n, &s)
            }
        }
    }

    fn tex_mean(&mut self, d: &Doc, n: Node, s: &TexSrc) -> Result<Rgb> {
        let t = self.tex(d, n, s, ImageUse::Color)?;
        Ok(t.mean(&self.scene.images))
    }

    fn tex(&mut self, d: &Doc, n: Node, s: &TexSrc, usage: ImageUse) -> Result<Tex> {
        match s {
            TexSrc::Const(c) => Ok(Tex::Const(match usage {
                ImageUse::Color => *c,
                ImageUse::Luminance => Rgb::splat(luminance(*c)),
            })),
            TexSrc::Bitmap { path, raw } => {
                let key = (path.clone(), *raw, usage);
                if let Some(&id) = self.images.get(&key) {
                    return Ok(Tex::Image {
                        id,
                        scale: Rgb::ONE,
                    });
                }
                let cs = if *raw {
                    ColorSpace::Linear
                } else {
                    ColorSpace::Srgb
                };
                let mut img =
                    Image::load(path, cs).map_err(|e| d.err(n, format!("bitmap texture: {e}")))?;
                if usage == ImageUse::Luminance {
                    // Mitsuba drops the alpha channel of a bitmap and reads scalars through the
                    // luminance of its (linearised) colour; grey texels make `avg` equal that.
                    for c in &mut img.rgb {
                        *c = Rgb::splat(luminance(*c));
                    }
                    img.alpha = None;
                }
                self.scene.images.push(img.into());
                let id = self.scene.images.len() as u32 - 1;
                self.images.insert(key, id);
                Ok(Tex::Image {
                    id,
                    scale: Rgb::ONE,
                })
            }
        }
    }

    // -----------------------------------------------------------------------------------------
    // Textures

    fn texture(&mut self, d: &Doc, n: Node) -> Result<TexSrc> {
        let p = self.props(d, n)?;
        let src = match p.kind.as_str() {
            "bitmap" => {
                let f = self
                    .get_str(d, &p, "filename")?
                    .ok_or_else(|| d.err(n, "bitmap texture lacks 'filename'"))?;
                let path = self.resolve_file(d, &f);
                if !path.is_file() {
                    return Err(d.err(
                        n,
                        format!(
                            "bitmap texture file \"{}\" {}",
                            path.display(),
                            super::missing(&path)
                        ),
                    ));
                }
                let raw = self.get_bool(d, &p, "raw", false)?;
                // Filtering is always bilinear here; the setting does not change the mean.
                let _ = p.get("filter_type");
                if let Some(w) = self.get_str(d, &p, "wrap_mode")?
                    && w != "repeat"
                {
                    d.warn(
                        self,
                        n,
                        format!("wrap_mode '{w}' is not supported; using repeat"),
                    );
                }
                TexSrc::Bitmap { path, raw }
            }
            other => {
                return Err(d.err(
                    n,
                    format!("unsupported texture plugin \"{other}\" (supported: bitmap)"),
                ));
            }
        };
        self.warn_unused(d, &p);
        Ok(src)
    }

    // -----------------------------------------------------------------------------------------
    // BSDFs

    fn ior(&mut self, d: &Doc, p: &Props, name: &str, default: f32) -> Result<f32> {
        let Some(x) = p.get(name) else {
            return Ok(default);
        };
        let n = p.node(d, x);
        match &x.val {
            PVal::Num(v) if *v > 0.0 && v.is_finite() => Ok(*v as f32),
            PVal::Str(s) => match ior_preset(s) {
                Some(v) => Ok(v),
                None => match s.trim().parse::<f32>() {
                    Ok(v) if v > 0.0 && v.is_finite() => Ok(v),
                    _ => Err(d.err(n, format!("unknown IOR name \"{s}\" for '{name}'"))),
                },
            },
            PVal::Color(c) => Ok(luminance(*c)),
            _ => Err(d.err(n, format!("'{name}' must be a positive number or IOR name"))),
        }
    }

    /// A `rough…` plugin's roughness and distribution; smooth ones get (0, Beckmann).
    /// Mitsuba 3's `principled` as the metallic–roughness model ([`super::pbr`]): base colour,
    /// roughness, metallic, `spec_trans` (the glass's share) and the IOR (`eta`, or `specular`
    /// as F0 = 0.08·specular): Mitsuba's own lobes ([`Coating::Disney`], a Schlick metal).
    /// Sheen, clearcoat, anisotropy, `spec_tint` and `flatness` are not modelled (a warning
    /// where set).
    fn principled(&mut self, d: &Doc, n: Node, p: &Props) -> Result<Bsdf> {
        let base = self.get_tex(d, p, "base_color", Rgb::splat(0.5))?;
        let base_mean = base.mean(&self.scene.images);
        let unit = |me: &mut Self, name: &str, default: f32| -> Result<f32> {
            let v = me.get_f32(d, p, name, default)?;
            if !(0.0..=1.0).contains(&v) {
                let at = p.get(name).map_or(n, |x| p.node(d, x));
                return Err(d.err(at, format!("principled '{name}' {v} must lie in [0, 1]")));
            }
            Ok(v)
        };
        let roughness = unit(self, "roughness", 0.5)?;
        let spec_trans = unit(self, "spec_trans", 0.0)?;
        // A textured metalness is the blend weight itself.
        let (metallic, metal_weight) = match p.get("metallic").map(|x| &x.val) {
            Some(PVal::Object(_) | PVal::Ref(_)) => {
                let t = self.get_tex(d, p, "metallic", Rgb::ZERO)?;
                (avg(t.mean(&self.scene.images)), Some(t))
            }
            _ => (unit(self, "metallic", 0.0)?, None),
        };
        // The metal's F0 and the glass's tint are constants.
        if matches!(base, Tex::Image { .. }) && (metallic > 0.0 || spec_trans > 0.0) {
            d.warn(
                self,
                n,
                "the metal's colour and the glass's tint use the base colour texture's mean",
            );
        }
        let eta = match (p.get("eta"), p.get("specular")) {
            (Some(x), Some(_)) => {
                return Err(d.err(
                    p.node(d, x),
                    "principled takes 'eta' or 'specular', not both",
                ));
            }
            (Some(x), None) => {
                let eta = self.get_f32(d, p, "eta", 1.5)?;
                if !(eta >= 1.0) {
                    return Err(d.err(
                        p.node(d, x),
                        format!(
                            "principled 'eta' {eta} must be at least 1 (interior over exterior)"
                        ),
                    ));
                }
                eta
            }
            (None, specular) => {
                let s = self.get_f32(d, p, "specular", 0.5)?;
                if !(0.0..12.5).contains(&s) {
                    let at = specular.map_or(n, |x| p.node(d, x));
                    return Err(d.err(
                        at,
                        format!(
                            "principled 'specular' {s} must lie in [0, 12.5) (F0 = 0.08·specular)"
                        ),
                    ));
                }
                2.0 / (1.0 - (0.08 * s).sqrt()) - 1.0
            }
        };
        for name in [
            "anisotropic",
            "spec_tint",
            "sheen",
            "sheen_tint",
            "flatness",
            "clearcoat",
            "clearcoat_gloss",
        ] {
            if p.has(name) && self.get_f32(d, p, name, 0.0)? != 0.0 {
                let at = p.get(name).map_or(n, |x| p.node(d, x));
                d.warn(
                    self,
                    at,
                    format!("principled '{name}' is not supported; ignored"),
                );
            }
        }
        for rate in [
            "main_specular_sampling_rate",
            "clearcoat_sampling_rate",
            "diffuse_reflectance_sampling_rate",
        ] {
            let _ = p.get(rate);
        }
        Ok(MetallicRoughness {
            base,
            base_mean,
            metallic,
            metal_weight,
            alpha: (roughness * roughness).max(1e-3),
            smooth_glass: roughness == 0.0,
            eta,
            specular: Rgb::splat(if eta == 1.0 { 0.0 } else { 1.0 }),
            coating: Coating::Disney { roughness },
            transmission: spec_trans,
            // Each of the glass's two faces tints by √base (Mitsuba's spec_trans lobe).
            transmit_tint: base_mean.map(f32::sqrt),
            multiscatter: false,
        }
        .bsdf())
    }

    fn roughness(
        &mut self,
        d: &Doc,
        n: Node,
        p: &Props,
        default: f32,
    ) -> Result<(f32, Microfacet)> {
        if !p.kind.starts_with("rough") {
            return Ok((0.0, Microfacet::Beckmann));
        }
        let dist = match self.get_str(d, p, "distribution")?.as_deref() {
            None | Some("beckmann") => Microfacet::Beckmann,
            Some("ggx") => Microfacet::Ggx,
            Some(other) => {
                d.warn(
                    self,
                    n,
                    format!("microfacet distribution '{other}' is not supported; using beckmann"),
                );
                Microfacet::Beckmann
            }
        };
        let alpha = if p.has("alpha_u") || p.has("alpha_v") {
            let au = self.get_f32(d, p, "alpha_u", default)?;
            let av = self.get_f32(d, p, "alpha_v", default)?;
            if (au - av).abs() > 1e-6 {
                d.warn(
                    self,
                    n,
                    format!("anisotropic roughness ({au}, {av}) is not supported; using the mean"),
                );
            }
            0.5 * (au + av)
        } else {
            self.get_f32(d, p, "alpha", default)?
        };
        if !(alpha >= 0.0) {
            return Err(d.err(n, format!("roughness alpha {alpha} must be ≥ 0")));
        }
        Ok((alpha.max(1e-4), dist))
    }

    /// Nested bsdfs (elements and references) of `p`.
    fn nested_bsdfs(&mut self, d: &Doc, p: &Props) -> Result<Vec<MatDesc>> {
        let mut out = vec![];
        for x in p.objects(d, &self.named, "bsdf") {
            out.push(match &x.val {
                PVal::Object(id) => {
                    let n = d.doc.get_node(*id).unwrap();
                    if n.attribute("id").is_some() {
                        match self.named_bsdf(d, n)? {
                            Named::Bsdf { desc, .. } => desc,
                            _ => unreachable!(),
                        }
                    } else {
                        self.bsdf(d, n)?
                    }
                }
                PVal::Ref(id) => match self.resolve(d, p.node(d, x), id)? {
                    Named::Bsdf { desc, .. } => desc,
                    _ => return Err(d.err(p.node(d, x), format!("\"{id}\" is not a bsdf"))),
                },
                _ => unreachable!(),
            });
        }
        Ok(out)
    }

    fn bsdf(&mut self, d: &Doc, n: Node) -> Result<MatDesc> {
        // Each level is a native stack frame: 10 000 nested `twosided` overflowed the stack.
        if self.bsdf_depth >= MAX_BSDF_DEPTH {
            return Err(d.err(n, format!("bsdfs nested more than {MAX_BSDF_DEPTH} deep")));
        }
        self.bsdf_depth += 1;
        let r = self.bsdf_inner(d, n);
        self.bsdf_depth -= 1;
        // Values no surface can have, at the bsdf's line (`Scene::validate` checks them again
        // for every format, without a place).
        let r = r?;
        if let Some(why) = r.bsdf.invalid_value() {
            return Err(d.err(n, format!("material '{}': {why}", r.name)));
        }
        Ok(r)
    }

    fn bsdf_inner(&mut self, d: &Doc, n: Node) -> Result<MatDesc> {
        let p = self.props(d, n)?;
        let name = self
            .attr(d, n, "id")?
            .unwrap_or_else(|| format!("{}@{}", p.kind, d.line(n)));
        let plain = |bsdf: Bsdf| MatDesc {
            name: name.clone(),
            bsdf,
            two_sided: false,
            opacity: None,
            normal_detail: None,
        };
        let desc = match p.kind.as_str() {
            "diffuse" => {
                // Old files could call it diffuse_reflectance; Mitsuba 3's upgrade renames it.
                let key = if d.upgrade && p.has("diffuse_reflectance") {
                    "diffuse_reflectance"
                } else {
                    "reflectance"
                };
                plain(Bsdf::Diffuse {
                    reflectance: self.get_tex(d, &p, key, Rgb::splat(0.5))?,
                })
            }
            "roughdiffuse" => {
                let reflectance = self.get_tex(d, &p, "reflectance", Rgb::splat(0.5))?;
                let sigma = self.get_f32(d, &p, "alpha", 0.2)?;
                let _ = p.get("use_fast_approx");
                plain(Bsdf::OrenNayar { reflectance, sigma })
            }
            "conductor" | "roughconductor" => {
                let rough = p.kind == "roughconductor";
                let (alpha, distribution) = self.roughness(d, n, &p, 0.1)?;
                let specular = self.get_rgb(d, &p, "specular_reflectance", Rgb::ONE)?;
                let (eta, k) = if p.has("eta") || p.has("k") {
                    let _ = p.get("material");
                    (
                        self.get_rgb(d, &p, "eta", Rgb::ZERO)?,
                        self.get_rgb(d, &p, "k", Rgb::ONE)?,
                    )
                } else {
                    let m = self.get_str(d, &p, "material")?.unwrap_or("none".into());
                    conductor_preset(&m)
                        .ok_or_else(|| d.err(n, format!("unknown conductor material \"{m}\"")))?
                };
                let ext = if p.has("ext_eta") {
                    self.ior(d, &p, "ext_eta", 1.0)?
                } else {
                    1.0
                };
                let none = eta == Rgb::ZERO && k == Rgb::ONE;
                if !rough && none {
                    plain(Bsdf::Mirror { color: specular })
                } else {
                    plain(Bsdf::Conductor {
                        eta: eta / ext,
                        k: k / ext,
                        specular,
                        alpha,
                        distribution,
                        schlick_f0: None,
                        multiscatter: false,
                    })
                }
            }
            "plastic" | "roughplastic" => {
                let (alpha, distribution) = self.roughness(d, n, &p, 0.1)?;
                let int = self.ior(d, &p, "int_ior", 1.49)?;
                let ext = self.ior(d, &p, "ext_ior", 1.000277)?;
                plain(Bsdf::Plastic {
                    diffuse: self.get_tex(d, &p, "diffuse_reflectance", Rgb::splat(0.5))?,
                    specular: self.get_rgb(d, &p, "specular_reflectance", Rgb::ONE)?,
                    eta: int / ext,
                    alpha,
                    nonlinear: self.get_bool(d, &p, "nonlinear", false)?,
                    distribution,
                    coating: Coating::Interface,
                })
            }
            "principled" => plain(self.principled(d, n, &p)?),
            "dielectric" | "roughdielectric" | "thindielectric" => {
                let int = self.ior(d, &p, "int_ior", 1.5046)?;
                let ext = self.ior(d, &p, "ext_ior", 1.000277)?;
                let reflect = self.get_rgb(d, &p, "specular_reflectance", Rgb::ONE)?;
                let transmit = self.get_rgb(d, &p, "specular_transmittance", Rgb::ONE)?;
                match p.kind.as_str() {
                    "thindielectric" => plain(Bsdf::ThinDielectric {
                        eta: int / ext,
                        reflect,
                        transmit,
                    }),
                    _ => {
                        let (alpha, distribution) = self.roughness(d, n, &p, 0.1)?;
                        plain(Bsdf::Dielectric {
                            eta: int / ext,
                            alpha,
                            reflect,
                            transmit,
                            distribution,
                        })
                    }
                }
            }
            "null" => plain(Bsdf::Null),
            "twosided" => {
                let inner = self.nested_bsdfs(d, &p)?;
                let Some(first) = inner.first() else {
                    return Err(d.err(n, "twosided needs a nested bsdf"));
                };
                if inner.len() > 1 {
                    d.warn(
                        self,
                        n,
                        "twosided with a different back-side bsdf is not supported; both sides use the first",
                    );
                }
                MatDesc {
                    name: name.clone(),
                    two_sided: true,
                    ..first.clone()
                }
            }
            "mask" => {
                let inner = self.nested_bsdfs(d, &p)?;
                let Some(first) = inner.first() else {
                    return Err(d.err(n, "mask needs a nested bsdf"));
                };
                let opacity = match p.get("opacity") {
                    None => Tex::Const(Rgb::splat(0.5)),
                    Some(x) => {
                        let s = self.tex_src(d, &p, x)?;
                        self.tex(d, p.node(d, x), &s, ImageUse::Luminance)?
                    }
                };
                if let Some(why) = crate::material::bad_tex("mask opacity", &opacity)
                    .or_else(|| crate::material::fraction_above_one("mask opacity", &opacity))
                {
                    return Err(d.err(n, format!("material '{name}': {why}")));
                }
                MatDesc {
                    name: name.clone(),
                    opacity: Some(opacity),
                    ..first.clone()
                }
            }
            "blendbsdf" => {
                let inner = self.nested_bsdfs(d, &p)?;
                if inner.len() != 2 {
                    return Err(d.err(n, "blendbsdf needs exactly two nested bsdfs"));
                }
                let weight = match p.get("weight") {
                    None => Tex::Const(Rgb::splat(0.5)),
                    Some(x) => {
                        let s = self.tex_src(d, &p, x)?;
                        self.tex(d, p.node(d, x), &s, ImageUse::Luminance)?
                    }
                };
                if inner[0].two_sided != inner[1].two_sided
                    || inner[0].opacity.is_some()
                    || inner[1].opacity.is_some()
                    || inner[0].normal_detail != inner[1].normal_detail
                {
                    d.warn(
                        self,
                        n,
                        "blendbsdf of bsdfs with different sidedness, masks or normal maps: using the first's",
                    );
                }
                MatDesc {
                    name: name.clone(),
                    bsdf: Bsdf::Blend {
                        a: Box::new(inner[0].bsdf.clone()),
                        b: Box::new(inner[1].bsdf.clone()),
                        weight,
                    },
                    two_sided: inner[0].two_sided,
                    opacity: inner[0].opacity,
                    normal_detail: inner[0].normal_detail,
                }
            }
            "bumpmap" | "normalmap" => {
                let inner = self.nested_bsdfs(d, &p)?;
                let Some(first) = inner.first() else {
                    return Err(d.err(n, format!("{} needs a nested bsdf", p.kind)));
                };
                let textures = p.objects(d, &self.named, "texture");
                let Some(x) = textures.first().copied() else {
                    return Err(d.err(n, format!("{} needs a nested texture", p.kind)));
                };
                let src = self.tex_src(d, &p, x)?;
                let usage = if p.kind == "bumpmap" {
                    ImageUse::Luminance
                } else {
                    ImageUse::Color
                };
                let image = match self.tex(d, p.node(d, x), &src, usage)? {
                    Tex::Image { id, .. } => Some(id),
                    // A constant height or normal: no detail at all.
                    _ => None,
                };
                let detail = match (p.kind.as_str(), image) {
                    (_, None) => None,
                    ("bumpmap", Some(image)) => Some(NormalDetail::Bump {
                        image,
                        scale: self.get_f32(d, &p, "scale", 1.0)?,
                        in_texels: false,
                    }),
                    (_, Some(image)) => Some(NormalDetail::NormalMap { image, scale: 1.0 }),
                };
                if first.normal_detail.is_some() {
                    d.warn(
                        self,
                        n,
                        format!("nested '{}': only the outer normal detail is kept", p.kind),
                    );
                }
                MatDesc {
                    name: name.clone(),
                    normal_detail: detail,
                    ..first.clone()
                }
            }
            "coating" | "roughcoating" => {
                let inner = self.nested_bsdfs(d, &p)?;
                let Some(first) = inner.first() else {
                    return Err(d.err(n, format!("{} needs a nested bsdf", p.kind)));
                };
                if let (true, Bsdf::Diffuse { reflectance }) =
                    (p.kind.ends_with("coating"), &first.bsdf)
                {
                    // A dielectric coat over a diffuse base is what `plastic` models (without
                    // the coat's absorption): far closer than the bare base.
                    let diffuse = *reflectance;
                    let base = first.clone();
                    let (alpha, distribution) = self.roughness(d, n, &p, 0.1)?;
                    let int = self.ior(d, &p, "int_ior", 1.5046)?;
                    let ext = self.ior(d, &p, "ext_ior", 1.000277)?;
                    let absorbs = self.get_rgb(d, &p, "sigma_a", Rgb::ZERO)? != Rgb::ZERO;
                    let specular = self.get_rgb(d, &p, "specular_reflectance", Rgb::ONE)?;
                    for x in &p.list {
                        x.used.set(true);
                    }
                    d.warn(
                        self,
                        n,
                        format!(
                            "'{}' over a diffuse bsdf is rendered as {}plastic{}",
                            p.kind,
                            if alpha > 0.0 { "rough" } else { "" },
                            if absorbs {
                                " (its sigma_a is not modelled)"
                            } else {
                                ""
                            }
                        ),
                    );
                    return Ok(MatDesc {
                        name: name.clone(),
                        bsdf: Bsdf::Plastic {
                            diffuse,
                            specular,
                            eta: int / ext,
                            alpha,
                            nonlinear: false,
                            distribution,
                            coating: Coating::Interface,
                        },
                        ..base
                    });
                }
                for x in &p.list {
                    x.used.set(true);
                }
                d.warn(
                    self,
                    n,
                    format!("'{}' is not supported; using its nested bsdf", p.kind),
                );
                MatDesc {
                    name: name.clone(),
                    ..first.clone()
                }
            }
            other => {
                return Err(d.err(n, format!("unknown bsdf plugin \"{other}\"")));
            }
        };
        self.warn_unused(d, &p);
        Ok(desc)
    }

    // -----------------------------------------------------------------------------------------
    // Shapes

    fn shape_material(&mut self, d: &Doc, p: &Props) -> Result<u32> {
        let mut found = None;
        for x in p.objects(d, &self.named, "bsdf") {
            let idx = match &x.val {
                PVal::Object(id) => {
                    let n = d.doc.get_node(*id).unwrap();
                    match self.named_bsdf(d, n)? {
                        Named::Bsdf { index, .. } => index,
                        _ => unreachable!(),
                    }
                }
                PVal::Ref(id) => match self.resolve(d, p.node(d, x), id)? {
                    Named::Bsdf { index, .. } => index,
                    _ => return Err(d.err(p.node(d, x), format!("\"{id}\" is not a bsdf"))),
                },
                _ => unreachable!(),
            };
            if found.is_some() {
                d.warn(
                    self,
                    p.node(d, x),
                    "shape has several bsdfs; using the first",
                );
            } else {
                found = Some(idx);
            }
        }
        // References to ids the shape cannot use (unknown ids are caught here too).
        for x in &p.list {
            if let PVal::Ref(id) = &x.val
                && !x.used.get()
            {
                self.resolve(d, p.node(d, x), id)?;
            }
        }
        Ok(match found {
            Some(i) => i,
            None => *self.default_material.get_or_insert_with(|| {
                self.scene
                    .materials
                    .push(Material::diffuse("default", Rgb::splat(0.5)));
                self.scene.materials.len() as u32 - 1
            }),
        })
    }

    fn shape(&mut self, d: &Doc, n: Node) -> Result<()> {
        let p = self.props(d, n)?;
        let to_world = self.get_transform(d, &p, "to_world")?;
        let face_normals = self.get_bool(d, &p, "face_normals", false)?;
        let flip = self.get_bool(d, &p, "flip_normals", false)?;
        let material = self.shape_material(d, &p)?;
        let mut emitters = vec![];
        for x in p.objects(d, &self.named, "emitter") {
            let en = p.node(d, x);
            if let Some(le) = self.emitter(d, en, Some(n))? {
                emitters.push(le);
            }
        }
        // (mesh in object space, flat-shaded analytic shape)
        let (mut mesh, flat, analytic) = match p.kind.as_str() {
            "obj" | "ply" => {
                let f = self
                    .get_str(d, &p, "filename")?
                    .ok_or_else(|| d.err(n, format!("{} shape lacks 'filename'", p.kind)))?;
                let path = self.resolve_file(d, &f);
                if !path.is_file() {
                    return Err(d.err(
                        n,
                        format!("mesh file \"{}\" {}", path.display(), super::missing(&path)),
                    ));
                }
                let m = if p.kind == "obj" {
                    let _ = p.get("flip_tex_coords");
                    super::obj::load_mesh(&path)?
                } else {
                    super::ply::load_mesh(&path)?
                };
                (m, false, false)
            }
            "rectangle" => (rectangle(), true, true),
            "cube" => (cube(), true, true),
            "disk" => (disk(), true, true),
            "sphere" => {
                let c = self.get_vec3(d, &p, "center")?.unwrap_or(Vec3::ZERO);
                let r = self.get_f32(d, &p, "radius", 1.0)?;
                if !(r > 0.0) {
                    return Err(d.err(n, format!("sphere radius {r} must be positive")));
                }
                let mut m = sphere();
                for v in &mut m.positions {
                    *v = c + *v * r;
                }
                (m, false, true)
            }
            "cylinder" => {
                let p0 = self.get_vec3(d, &p, "p0")?.unwrap_or(Vec3::ZERO);
                let p1 = self.get_vec3(d, &p, "p1")?.unwrap_or(Vec3::Z);
                let r = self.get_f32(d, &p, "radius", 1.0)?;
                let axis = p1 - p0;
                if !(r > 0.0) || !(axis.length() > 0.0) {
                    return Err(d.err(n, "cylinder needs a positive radius and p0 ≠ p1"));
                }
                let f = crate::math::Frame::from_normal(axis.normalize());
                let m0 = Mat4::from_cols(
                    (f.s * r).extend(0.0),
                    (f.t * r).extend(0.0),
                    axis.extend(0.0),
                    p0.extend(1.0),
                );
                let mut m = cylinder();
                transform_mesh(&mut m, &m0);
                (m, false, true)
            }
            other => {
                return Err(d.err(n, format!("unknown shape plugin \"{other}\"")));
            }
        };
        transform_mesh(&mut mesh, &to_world);
        if analytic {
            // The analytic normal decides the front, whatever the handedness of `to_world`.
            orient_by_normals(&mut mesh);
        }
        if flip {
            for v in &mut mesh.normals {
                *v = -*v;
            }
            for t in &mut mesh.indices {
                t.swap(1, 2);
            }
        }
        if flat || face_normals {
            mesh.normals.clear();
        } else if mesh.normals.is_empty() {
            mesh.normals = compute_vertex_normals(&mesh.positions, &mesh.indices);
        }
        let first = self.scene.triangles.len();
        let dropped = self.scene.add_mesh(
            &mesh.positions,
            &mesh.normals,
            &mesh.uvs,
            &mesh.indices,
            material,
            face_normals || flat,
        );
        let added = self.scene.triangles.len() - first;
        if dropped > 0 && added > 0 {
            let first_at = format!("{}:{}", d.file.display(), d.line(n));
            let e = self.degenerate.get_or_insert((0, 0, first_at));
            e.0 += dropped;
            e.1 += 1;
        }
        if added == 0 {
            if emitters.is_empty() {
                d.warn(
                    self,
                    n,
                    format!("the {} shape has no non-degenerate triangles", p.kind),
                );
            } else {
                // Warned of, as in the other formats: it emits nothing (a lamp scaled to 0).
                d.warn(
                    self,
                    n,
                    format!(
                        "the emitting {} shape has zero area (all {} triangles degenerate): it \
                         emits nothing",
                        p.kind,
                        mesh.indices.len()
                    ),
                );
                self.scene.dark_emitters += 1;
            }
        }
        if let Some(&le) = emitters.first() {
            if emitters.len() > 1 {
                d.warn(self, n, "shape has several area emitters; using the first");
            }
            self.scene.make_area_lights(first, le, false);
        }
        self.warn_unused(d, &p);
        Ok(())
    }

    // -----------------------------------------------------------------------------------------
    // Emitters: returns the radiance of an area emitter (for the enclosing shape to apply)

    fn emitter(&mut self, d: &Doc, n: Node, shape: Option<Node>) -> Result<Option<Rgb>> {
        let p = self.props(d, n)?;
        let kind = p.kind.clone();
        if kind == "area" && shape.is_none() {
            return Err(d.err(n, "an area emitter must be nested inside a <shape>"));
        }
        if kind != "area" && shape.is_some() {
            return Err(d.err(
                n,
                format!("a {kind} emitter cannot be nested inside a <shape> (only area)"),
            ));
        }
        let mut area = None;
        let nonneg = |d: &Doc, c: Rgb, what: &str| -> Result<Rgb> {
            if c.min_element() < 0.0 {
                Err(d.err(n, format!("{kind} emitter: {what} must be non-negative")))
            } else {
                Ok(c)
            }
        };
        match kind.as_str() {
            "area" => {
                if !p.has("radiance") {
                    return Err(d.err(n, "area emitter lacks 'radiance'"));
                }
                let le = self.get_rgb(d, &p, "radiance", Rgb::ONE)?;
                area = Some(nonneg(d, le, "radiance")?);
            }
            "point" => {
                let m = self.get_transform(d, &p, "to_world")?;
                let pos = match self.get_vec3(d, &p, "position")? {
                    Some(v) => v,
                    None => m.transform_point3(Vec3::ZERO),
                };
                let intensity = self.get_rgb(d, &p, "intensity", Rgb::ONE)?;
                self.scene.lights.push(Light::Point {
                    pos,
                    intensity: nonneg(d, intensity, "intensity")?,
                });
            }
            "spot" => {
                let m = self.get_transform(d, &p, "to_world")?;
                let intensity = self.get_rgb(d, &p, "intensity", Rgb::ONE)?;
                let cutoff = self.get_f32(d, &p, "cutoff_angle", 20.0)?;
                let beam = self.get_f32(d, &p, "beam_width", cutoff * 0.75)?;
                if !(cutoff > 0.0 && cutoff <= 180.0 && beam > 0.0) {
                    return Err(d.err(n, "spot emitter: angles must be in (0°, 180°]"));
                }
                let dir = m.transform_vector3(Vec3::Z).normalize_or_zero();
                if dir == Vec3::ZERO {
                    return Err(d.err(n, "spot emitter: to_world collapses the beam direction"));
                }
                self.scene.lights.push(Light::Spot {
                    pos: m.transform_point3(Vec3::ZERO),
                    dir,
                    intensity: nonneg(d, intensity, "intensity")?,
                    cos_cutoff: cutoff.to_radians().cos(),
                    cos_falloff: beam.min(cutoff).to_radians().cos(),
                });
            }
            "directional" => {
                let m = self.get_transform(d, &p, "to_world")?;
                let dir = match self.get_vec3(d, &p, "direction")? {
                    Some(v) => v,
                    None => m.transform_vector3(Vec3::Z),
                }
                .normalize_or_zero();
                if dir == Vec3::ZERO {
                    return Err(d.err(n, "directional emitter: zero direction"));
                }
                let irradiance = self.get_rgb(d, &p, "irradiance", Rgb::ONE)?;
                self.scene.lights.push(Light::Directional {
                    dir,
                    irradiance: nonneg(d, irradiance, "irradiance")?,
                });
            }
            "constant" => {
                let radiance = self.get_rgb(d, &p, "radiance", Rgb::ONE)?;
                self.scene.lights.push(Light::Constant {
                    radiance: nonneg(d, radiance, "radiance")?,
                });
            }
            "envmap" => {
                let f = self
                    .get_str(d, &p, "filename")?
                    .ok_or_else(|| d.err(n, "envmap lacks 'filename'"))?;
                let path = self.resolve_file(d, &f);
                if !path.is_file() {
                    return Err(d.err(
                        n,
                        format!(
                            "envmap file \"{}\" {}",
                            path.display(),
                            super::missing(&path)
                        ),
                    ));
                }
                let img = Image::load(&path, ColorSpace::Srgb)
                    .map_err(|e| d.err(n, format!("envmap: {e}")))?;
                let scale = self.get_f32(d, &p, "scale", 1.0)?;
                if scale < 0.0 {
                    return Err(d.err(n, format!("envmap emitter: scale {scale} is negative")));
                }
                let m = self.get_transform(d, &p, "to_world")?;
                let r = Mat3::from_mat4(m);
                let cols = [r.x_axis, r.y_axis, r.z_axis];
                let ortho = cols.iter().all(|c| (c.length() - 1.0).abs() < 1e-3)
                    && r.x_axis.dot(r.y_axis).abs() < 1e-3
                    && r.x_axis.dot(r.z_axis).abs() < 1e-3
                    && r.y_axis.dot(r.z_axis).abs() < 1e-3;
                if !ortho {
                    d.warn(
                        self,
                        n,
                        "envmap to_world is not a rotation; using its normalised axes",
                    );
                }
                let r = Mat3::from_cols(
                    r.x_axis.normalize_or_zero(),
                    r.y_axis.normalize_or_zero(),
                    r.z_axis.normalize_or_zero(),
                );
                let _ = p.get("filter_type");
                self.scene
                    .lights
                    .push(Light::Env(Box::new(EnvMap::new(img, scale, r))));
            }
            other => {
                return Err(d.err(n, format!("unknown emitter plugin \"{other}\"")));
            }
        }
        self.warn_unused(d, &p);
        Ok(area)
    }

    // -----------------------------------------------------------------------------------------
    // Sensor, film, sampler, integrator

    fn sensor(&mut self, d: &Doc, n: Node) -> Result<()> {
        if self.sensor_seen {
            d.warn(self, n, "several <sensor>s; using the first");
            return Ok(());
        }
        self.sensor_seen = true;
        let p = self.props(d, n)?;
        let to_world = self.get_transform(d, &p, "to_world")?;
        let near_clip = self.get_f32(d, &p, "near_clip", 1e-2)?;
        let far_clip = self.get_f32(d, &p, "far_clip", 1e4)?;
        if !(near_clip > 0.0 && far_clip > near_clip) {
            return Err(d.err(n, format!("bad clip range {near_clip}..{far_clip}")));
        }
        let fov_axis = match self.get_str(d, &p, "fov_axis")?.as_deref() {
            None | Some("x") => FovAxis::X,
            Some("y") => FovAxis::Y,
            Some("diagonal") => FovAxis::Diagonal,
            Some("smaller") => FovAxis::Smaller,
            Some("larger") => FovAxis::Larger,
            Some(o) => return Err(d.err(n, format!("unknown fov_axis \"{o}\""))),
        };
        let (fov, fov_axis) = if p.has("fov") {
            (self.get_f32(d, &p, "fov", 45.0)?, fov_axis)
        } else {
            // A 35 mm frame's diagonal, as Mitsuba does for `focal_length`.
            let fl = self
                .get_str(d, &p, "focal_length")?
                .unwrap_or("50mm".into());
            let f: f32 = fl
                .trim()
                .trim_end_matches("mm")
                .parse()
                .ok()
                .filter(|f: &f32| *f > 0.0)
                .ok_or_else(|| d.err(n, format!("cannot parse focal_length \"{fl}\"")))?;
            let diag = (36.0f32 * 36.0 + 24.0 * 24.0).sqrt();
            (
                2.0 * (diag / (2.0 * f)).atan().to_degrees(),
                FovAxis::Diagonal,
            )
        };
        if !(fov > 0.0 && fov < 180.0) {
            return Err(d.err(n, format!("fov {fov} must be in (0, 180) degrees")));
        }
        let mut cam = Camera {
            to_world,
            projection: Projection::Perspective { fov, fov_axis },
            near_clip,
            far_clip,
            aperture_radius: 0.0,
            focus_distance: 1.0,
        };
        match p.kind.as_str() {
            "perspective" => {
                let _ = p.get("focus_distance");
            }
            "thinlens" => {
                cam.aperture_radius = self.get_f32(d, &p, "aperture_radius", 1.0)?;
                cam.focus_distance = self.get_f32(d, &p, "focus_distance", 0.0)?;
                if !(cam.aperture_radius >= 0.0 && cam.focus_distance > 0.0) {
                    return Err(d.err(
                        n,
                        "thinlens needs aperture_radius ≥ 0 and focus_distance > 0",
                    ));
                }
            }
            "orthographic" => {
                cam.projection = Projection::Orthographic { half_height: 1.0 };
            }
            other => return Err(d.err(n, format!("unknown sensor plugin \"{other}\""))),
        }
        for x in p.objects(d, &self.named, "film") {
            let fnode = p.node(d, x);
            self.film(d, fnode)?;
        }
        for x in p.objects(d, &self.named, "sampler") {
            let snode = p.node(d, x);
            self.sampler(d, snode)?;
        }
        if let Projection::Orthographic { .. } = cam.projection {
            // Mitsuba's orthographic view spans x ∈ [-1, 1] of camera space (scaled by to_world).
            let aspect = self.scene.film.width as f32 / self.scene.film.height as f32;
            cam.projection = Projection::Orthographic {
                half_height: 1.0 / aspect,
            };
        }
        self.scene.camera = cam;
        self.warn_unused(d, &p);
        Ok(())
    }

    fn film(&mut self, d: &Doc, n: Node) -> Result<()> {
        let p = self.props(d, n)?;
        if !matches!(p.kind.as_str(), "hdrfilm" | "specfilm" | "ldrfilm") {
            return Err(d.err(n, format!("unknown film plugin \"{}\"", p.kind)));
        }
        let w = self.get_int(d, &p, "width", 768)?;
        let h = self.get_int(d, &p, "height", 576)?;
        if !(1..=32768).contains(&w) || !(1..=32768).contains(&h) {
            return Err(d.err(n, format!("film size {w}x{h} is out of range")));
        }
        self.scene.film.width = w as u32;
        self.scene.film.height = h as u32;
        self.scene.film.filter = Filter::Gaussian { stddev: 0.5 };
        for x in p.objects(d, &self.named, "rfilter") {
            let rn = p.node(d, x);
            let rp = self.props(d, rn)?;
            self.scene.film.filter = match rp.kind.as_str() {
                "box" => Filter::Box,
                "tent" => {
                    let r = self.get_f32(d, &rp, "radius", 1.0)?;
                    if (r - 1.0).abs() > 1e-6 {
                        d.warn(
                            self,
                            rn,
                            format!("tent radius {r} is not supported; using 1"),
                        );
                    }
                    Filter::Tent
                }
                "gaussian" => {
                    let s = self.get_f32(d, &rp, "stddev", 0.5)?;
                    if !(s > 0.0) {
                        return Err(d.err(rn, "gaussian stddev must be positive"));
                    }
                    Filter::Gaussian { stddev: s }
                }
                other => {
                    d.warn(
                        self,
                        rn,
                        format!("reconstruction filter '{other}' is not supported; using gaussian"),
                    );
                    Filter::Gaussian { stddev: 0.5 }
                }
            };
            self.warn_unused(d, &rp);
        }
        self.warn_unused(d, &p);
        Ok(())
    }

    fn sampler(&mut self, d: &Doc, n: Node) -> Result<()> {
        let p = self.props(d, n)?;
        let spp = self.get_int(d, &p, "sample_count", 4)?;
        if !(1..=1 << 24).contains(&spp) {
            return Err(d.err(n, format!("sample_count {spp} is out of range")));
        }
        self.scene.spp = spp as u32;
        if p.kind != "independent" {
            d.warn(
                self,
                n,
                format!("sampler '{}' is rendered with independent samples", p.kind),
            );
        }
        let _ = p.get("seed");
        self.warn_unused(d, &p);
        Ok(())
    }

    fn integrator(&mut self, d: &Doc, n: Node) -> Result<()> {
        let p = self.props(d, n)?;
        let kind = match p.kind.as_str() {
            "path" | "volpath" | "volpathmis" => Some("path".to_string()),
            other => {
                d.warn(
                    self,
                    n,
                    format!(
                        "integrator '{other}' is not available; the default is used and the parameters given for '{other}' are ignored, but for max_depth and rr_depth, which --integrator path takes (choose one with --integrator or -D)"
                    ),
                );
                None
            }
        };
        let max_depth = self.get_int(d, &p, "max_depth", -1)?;
        let rr_depth = self.get_int(d, &p, "rr_depth", 5)?;
        if max_depth < -1 || rr_depth < 0 {
            return Err(d.err(
                n,
                format!("bad max_depth {max_depth} / rr_depth {rr_depth}"),
            ));
        }
        let mut params = vec![];
        for x in &p.list {
            x.used.set(true);
            let v = match &x.val {
                PVal::Num(v) => format!("{v}"),
                PVal::Bool(b) => format!("{b}"),
                PVal::Str(s) => s.clone(),
                PVal::Color(c) => format!("{} {} {}", c.x, c.y, c.z),
                PVal::Vec3(c) => format!("{} {} {}", c.x, c.y, c.z),
                _ => continue,
            };
            params.push((x.name.clone(), v));
        }
        // Parameters belong to the integrator they were written for: the default one (photon)
        // would refuse a path tracer's `max_depth` and fail the whole scene.
        if kind.is_none() {
            params.clear();
        }
        self.scene.integrator.kind = kind;
        self.scene.integrator.max_depth = max_depth.min(i32::MAX as i64) as i32;
        self.scene.integrator.rr_depth = rr_depth.min(i32::MAX as i64) as i32;
        self.scene.integrator.params = params;
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// Geometry helpers

fn transform_mesh(m: &mut MeshData, to_world: &Mat4) {
    let nm = Mat3::from_mat4(*to_world).inverse().transpose();
    for p in &mut m.positions {
        *p = to_world.transform_point3(*p);
    }
    for n in &mut m.normals {
        *n = (nm * *n).normalize_or_zero();
    }
}

/// Makes each triangle's winding agree with its vertex normals.
fn orient_by_normals(m: &mut MeshData) {
    if m.normals.len() != m.positions.len() {
        return;
    }
    for t in &mut m.indices {
        let [a, b, c] = t.map(|i| m.positions[i as usize]);
        let ns: Vec3 = t.iter().map(|&i| m.normals[i as usize]).sum();
        if ns.dot((b - a).cross(c - a)) < 0.0 {
            t.swap(1, 2);
        }
    }
}

/// Mitsuba's `rectangle`: z = 0, [-1, 1]², normal +z. UVs as Mitsuba's, with v flipped into the
/// IR's bottom-up convention.
fn rectangle() -> MeshData {
    let c = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)];
    MeshData {
        positions: c.iter().map(|&(x, y)| Vec3::new(x, y, 0.0)).collect(),
        normals: vec![Vec3::Z; 4],
        uvs: c
            .iter()
            .map(|&(x, y)| Vec2::new(0.5 * (x + 1.0), 1.0 - 0.5 * (y + 1.0)))
            .collect(),
        indices: vec![[0, 1, 2], [0, 2, 3]],
    }
}

/// Mitsuba's `cube`: [-1, 1]³ with outward normals, each face mapped onto [0, 1]².
fn cube() -> MeshData {
    let mut m = MeshData::default();
    for axis in 0..3 {
        for s in [-1.0f32, 1.0] {
            let mut n = Vec3::ZERO;
            n[axis] = s;
            let mut u = Vec3::ZERO;
            u[(axis + 1) % 3] = 1.0;
            let mut v = Vec3::ZERO;
            v[(axis + 2) % 3] = 1.0;
            let base = m.positions.len() as u32;
            for (a, b) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                m.positions.push(n + u * a + v * b);
                m.normals.push(n);
                m.uvs.push(Vec2::new(0.5 * (a + 1.0), 0.5 * (b + 1.0)));
            }
            // u × v = +axis: counter-clockwise seen from outside when s > 0.
            if s > 0.0 {
                m.indices.push([base, base + 1, base + 2]);
                m.indices.push([base, base + 2, base + 3]);
            } else {
                m.indices.push([base, base + 2, base + 1]);
                m.indices.push([base, base + 3, base + 2]);
            }
        }
    }
    m
}

/// Unit disk in z = 0, normal +z, as a fan.
fn disk() -> MeshData {
    let mut m = MeshData::default();
    m.positions.push(Vec3::ZERO);
    m.normals.push(Vec3::Z);
    m.uvs.push(Vec2::new(0.0, 1.0));
    for i in 0..=DISK_SEGMENTS {
        let phi = 2.0 * PI * i as f32 / DISK_SEGMENTS as f32;
        m.positions.push(Vec3::new(phi.cos(), phi.sin(), 0.0));
        m.normals.push(Vec3::Z);
        m.uvs
            .push(Vec2::new(1.0, 1.0 - i as f32 / DISK_SEGMENTS as f32));
    }
    for i in 0..DISK_SEGMENTS as u32 {
        m.indices.push([0, i + 1, i + 2]);
    }
    m
}

/// Unit sphere, pole on +z (Mitsuba's parameterisation: u = φ / 2π, v = θ / π, v flipped into the
/// IR's convention), smooth normals.
fn sphere() -> MeshData {
    let mut m = MeshData::default();
    for j in 0..=SPHERE_THETA {
        let theta = PI * j as f32 / SPHERE_THETA as f32;
        for i in 0..=SPHERE_PHI {
            let phi = 2.0 * PI * i as f32 / SPHERE_PHI as f32;
            let p = Vec3::new(
                theta.sin() * phi.cos(),
                theta.sin() * phi.sin(),
                theta.cos(),
            );
            m.positions.push(p);
            m.normals.push(p);
            m.uvs.push(Vec2::new(
                i as f32 / SPHERE_PHI as f32,
                1.0 - j as f32 / SPHERE_THETA as f32,
            ));
        }
    }
    let row = SPHERE_PHI as u32 + 1;
    for j in 0..SPHERE_THETA as u32 {
        for i in 0..SPHERE_PHI as u32 {
            let (a, b, c, e) = (
                j * row + i,
                j * row + i + 1,
                (j + 1) * row + i + 1,
                (j + 1) * row + i,
            );
            if j > 0 {
                m.indices.push([a, e, b]);
            }
            if j + 1 < SPHERE_THETA as u32 {
                m.indices.push([b, e, c]);
            }
        }
    }
    orient_by_normals(&mut m);
    m
}

/// Open unit cylinder from z = 0 to z = 1, radius 1, outward smooth normals.
fn cylinder() -> MeshData {
    let mut m = MeshData::default();
    for i in 0..=DISK_SEGMENTS {
        let phi = 2.0 * PI * i as f32 / DISK_SEGMENTS as f32;
        let n = Vec3::new(phi.cos(), phi.sin(), 0.0);
        for z in [0.0, 1.0] {
            m.positions.push(n + Vec3::Z * z);
            m.normals.push(n);
            m.uvs
                .push(Vec2::new(i as f32 / DISK_SEGMENTS as f32, 1.0 - z));
        }
    }
    for i in 0..DISK_SEGMENTS as u32 {
        let (a, b, c, e) = (2 * i, 2 * i + 2, 2 * i + 3, 2 * i + 1);
        m.indices.push([a, b, c]);
        m.indices.push([a, c, e]);
    }
    orient_by_normals(&mut m);
    m
}

// ---------------------------------------------------------------------------------------------
// Material data

/// Refractive indices of Mitsuba's named dielectrics.
fn ior_preset(name: &str) -> Option<f32> {
    Some(match name.trim().to_ascii_lowercase().as_str() {
        "vacuum" => 1.0,
        "helium" => 1.00004,
        "hydrogen" => 1.00013,
        "air" => 1.000277,
        "carbon dioxide" => 1.00045,
        "water" => 1.333,
        "acetone" => 1.36,
        "ethanol" => 1.361,
        "carbon tetrachloride" => 1.461,
        "glycerol" => 1.4729,
        "benzene" => 1.501,
        "silicone oil" => 1.52045,
        "bromine" => 1.661,
        "water ice" => 1.31,
        "fused quartz" => 1.458,
        "pyrex" => 1.47,
        "acrylic glass" => 1.49,
        "polypropylene" => 1.49,
        "bk7" => 1.5046,
        "sodium chloride" => 1.544,
        "amber" => 1.55,
        "pet" => 1.575,
        "diamond" => 2.419,
        _ => return None,
    })
}

/// RGB complex IOR `(eta, k)` of named conductors (spectral data reduced to linear sRGB);
/// `none` is Mitsuba's ideal mirror (η = 0, k = 1: Fresnel reflectance 1 at every angle).
fn conductor_preset(name: &str) -> Option<(Rgb, Rgb)> {
    let v = |a: [f32; 3], b: [f32; 3]| Some((Rgb::from(a), Rgb::from(b)));
    match name {
        "none" => v([0.0; 3], [1.0; 3]),
        "a-C" => v([2.9441, 2.22715, 1.96817], [0.887433, 0.799322, 0.815286]),
        "Ag" => v([0.155265, 0.116723, 0.138381], [4.82834, 3.12225, 2.14695]),
        "Al" => v([1.65746, 0.880369, 0.521229], [9.22387, 6.26952, 4.837]),
        "AlAs" => v([3.6051, 3.23294, 2.21756], [0.000667, 0.0, 0.007426]),
        "AlSb" => v([0.0, 4.14275, 4.66977], [0.0, 0.093767, 1.30074]),
        "Au" => v([0.143119, 0.374957, 1.44248], [3.98316, 2.38572, 1.60322]),
        "Be" => v([4.18506, 3.18506, 2.78409], [3.83544, 3.01013, 2.86901]),
        "Cr" => v([4.36968, 2.9167, 1.6547], [5.20643, 4.23136, 3.75495]),
        "CsI" => v([2.1449, 1.70232, 1.66242], [0.0, 0.0, 0.0]),
        "Cu" => v([0.200438, 0.924033, 1.10221], [3.91295, 2.45285, 2.14219]),
        "Cu2O" => v([3.54928, 2.95206, 2.73692], [0.113218, 0.194666, 0.600168]),
        "CuO" => v([3.24538, 2.44963, 2.19741], [0.520274, 0.570737, 0.717225]),
        "d-C" => v([2.71125, 2.31858, 2.22886], [0.0, 0.0, 0.0]),
        "Hg" => v([2.39893, 1.44003, 0.909551], [6.32763, 4.37194, 3.42179]),
        "HgTe" => v([4.77953, 3.231, 2.66003], [1.63198, 1.58082, 1.72958]),
        "Ir" => v([3.08641, 2.08219, 1.61789], [5.59215, 4.06718, 3.26726]),
        "K" => v([0.064049, 0.04641, 0.038184], [2.10422, 1.34894, 0.913211]),
        "Li" => v([0.265787, 0.19561, 0.22092], [3.54017, 2.31113, 1.66859]),
        "MgO" => v([2.08959, 1.65072, 1.59488], [0.0, 0.0, 0.0]),
        "Mo" => v([4.4837, 3.52546, 2.77608], [4.11113, 3.42087, 3.1506]),
        "Na" => v([0.060267, 0.056141, 0.061991], [3.17929, 2.11248, 1.57909]),
        "Nb" => v([3.42014, 2.79019, 2.39559], [3.44138, 2.73764, 2.57991]),
        "Ni" => v([2.36728, 1.66336, 1.46706], [4.49883, 3.05016, 2.34543]),
        "Rh" => v([2.5858, 1.86019, 1.55443], [6.78229, 4.70295, 3.97609]),
        "Se" => v([4.05926, 2.84269, 2.82076], [0.754379, 0.638515, 0.521587]),
        "Se-e" => v([5.72427, 4.1654, 4.08161], [0.871375, 1.10528, 1.56478]),
        "SiC" => v([3.17235, 2.52597, 2.47936], [0.0, 0.0, 0.00001]),
        "SnTe" => v([4.52519, 1.98115, 1.28168], [0.0, 0.0, 0.0]),
        "Ta" => v([2.06258, 2.39309, 2.62807], [2.40805, 1.74137, 1.94704]),
        "Te" => v([7.39084, 4.4821, 2.63707], [3.25614, 3.52739, 3.29217]),
        "Te-e" => v([7.50904, 4.29646, 2.36987], [5.58421, 4.94762, 3.99751]),
        "ThF4" => v([1.83072, 1.44223, 1.38765], [0.0, 0.0, 0.0]),
        "TiC" => v([3.70047, 2.83744, 2.5823], [3.26569, 2.35156, 2.17279]),
        "TiN" => v([1.64847, 1.15045, 1.37978], [3.36846, 1.94349, 1.10201]),
        "TiO2" => v([3.45662, 2.80171, 2.90515], [0.000103, 0.0, 0.000636]),
        "TiO2-e" => v([3.10656, 2.51316, 2.58238], [0.000029, 0.0, 0.000178]),
        "VC" => v([3.65757, 2.75273, 2.53268], [3.06835, 2.19867, 1.96318]),
        "VN" => v([2.8656, 2.11918, 1.94008], [3.03233, 2.05611, 1.61629]),
        "V" => v([4.27751, 3.51315, 2.76113], [3.49118, 2.88936, 3.1117]),
        "W" => v([4.3707, 3.3003, 2.99827], [3.50068, 2.60487, 2.27319]),
        _ => None,
    }
}

/// CIE 1931 colour matching functions, multi-lobe Gaussian fit (Wyman, Sloan & Shirley 2013).
fn cie_xyz(l: f32) -> Vec3 {
    let g = |mu: f32, s1: f32, s2: f32| {
        let t = (l - mu) / if l < mu { s1 } else { s2 };
        (-0.5 * t * t).exp()
    };
    Vec3::new(
        1.056 * g(599.8, 37.9, 31.0) + 0.362 * g(442.0, 16.0, 26.7) - 0.065 * g(501.1, 20.4, 26.2),
        0.821 * g(568.8, 46.9, 40.5) + 0.286 * g(530.9, 16.3, 31.1),
        1.217 * g(437.0, 11.8, 36.0) + 0.681 * g(459.0, 26.0, 13.8),
    )
}

/// A piecewise-linear spectrum to linear sRGB as Mitsuba's RGB mode does it: integrate against the
/// CIE curves over 360–830 nm (zero outside the given range), divide by ∫ȳ, XYZ → sRGB; bounded
/// (reflectance) values are clamped to [0, 1], others to ≥ 0.
pub fn spectrum_to_rgb(wl: &[f32], val: &[f32], bounded: bool) -> Rgb {
    const STEPS: usize = 1000;
    let (lo, hi) = (360.0f32, 830.0f32);
    let mut xyz = Vec3::ZERO;
    let mut ynorm = 0.0;
    for i in 0..STEPS {
        let x = lo + (i as f32 / (STEPS - 1) as f32) * (hi - lo);
        let cmf = cie_xyz(x);
        ynorm += cmf.y;
        if x < wl[0] || x > *wl.last().unwrap() {
            continue;
        }
        let k = wl.partition_point(|&w| w <= x).clamp(1, wl.len() - 1) - 1;
        let t = (x - wl[k]) / (wl[k + 1] - wl[k]);
        let y = val[k] + (val[k + 1] - val[k]) * t;
        xyz += cmf * y;
    }
    xyz /= ynorm;
    let rgb = Rgb::new(
        3.240479 * xyz.x - 1.537_15 * xyz.y - 0.498535 * xyz.z,
        -0.969256 * xyz.x + 1.875991 * xyz.y + 0.041556 * xyz.z,
        0.055648 * xyz.x - 0.204043 * xyz.y + 1.057311 * xyz.z,
    );
    if bounded {
        rgb.clamp(Rgb::ZERO, Rgb::ONE)
    } else {
        rgb.max(Rgb::ZERO)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snake_case_matches_mitsuba_upgrade() {
        assert_eq!(snake_case("toWorld"), "to_world");
        assert_eq!(snake_case("intIOR"), "int_ior");
        assert_eq!(snake_case("maxDepth"), "max_depth");
        assert_eq!(snake_case("diffuseReflectance"), "diffuse_reflectance");
        assert_eq!(snake_case("faceNormals"), "face_normals");
        assert_eq!(snake_case("filterType"), "filter_type");
        assert_eq!(snake_case("width"), "width");
    }

    #[test]
    fn flat_spectrum_is_grey_and_cmf_fit_is_normalised() {
        // A flat spectrum over the visible range: equal X, Y, Z up to the fit, Y = value.
        let c = spectrum_to_rgb(&[360.0, 830.0], &[0.5, 0.5], true);
        let y = 0.212671 * c.x + 0.715160 * c.y + 0.072169 * c.z;
        assert!((y - 0.5).abs() < 0.01, "{c:?}");
        // Red-only spectrum is red.
        let r = spectrum_to_rgb(&[400.0, 590.0, 600.0, 700.0], &[0.0, 0.0, 1.0, 1.0], true);
        assert!(r.x > 0.5 && r.y < 0.3 && r.z < 0.05, "{r:?}");
    }

    #[test]
    fn analytic_shapes_have_the_right_area_and_orientation() {
        let area = |m: &MeshData| -> f32 {
            m.indices
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| m.positions[i as usize]);
                    0.5 * (b - a).cross(c - a).length()
                })
                .sum()
        };
        assert!((area(&rectangle()) - 4.0).abs() < 1e-5);
        assert!((area(&cube()) - 24.0).abs() < 1e-4);
        let s = sphere();
        assert!((area(&s) / (4.0 * PI) - 1.0).abs() < 2e-3);
        assert!((area(&disk()) / PI - 1.0).abs() < 1e-3);
        // Outward: every face normal points away from the centre.
        for m in [cube(), s] {
            for t in &m.indices {
                let [a, b, c] = t.map(|i| m.positions[i as usize]);
                assert!((b - a).cross(c - a).dot(a + b + c) > 0.0);
            }
        }
    }
}
