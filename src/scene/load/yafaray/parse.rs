//! Reads both YafaRay XML generations into one document model: v3 (`<scene>` root, meshes and
//! settings side by side) and v4 (`<yafaray_container>`: `<scene>`, `<surface_integrator>`, `<film>`).
//! Nothing here interprets parameters; `build` does. Declared counts (`vertices=`, `num_faces`) are
//! never trusted for allocation: arrays grow with what the file actually contains.

use super::params::{ParamMap, line_of, parse_f32, parse_index, parse_param};
use crate::error::{Error, Result};
use crate::math::{Mat4, Vec2, Vec3};
use roxmltree::{Document, Node};
use std::collections::HashMap;
use std::path::Path;

/// A named section: its parameters and its shader nodes (`<list_element>` in v3, `<shader_node>` in v4).
#[derive(Clone, Debug)]
pub struct Section {
    pub name: String,
    pub params: ParamMap,
    pub nodes: Vec<ParamMap>,
}

#[derive(Clone, Copy, Debug)]
pub struct FaceDef {
    /// Vertex indices; `n` of them are used (3, or 4 for v4 quads).
    pub v: [u32; 4],
    pub uv: Option<[u32; 4]>,
    pub n: u8,
    /// Index into [`Doc::material_names`], or `u32::MAX` before any material was set.
    pub material: u32,
    pub line: u32,
}

#[derive(Clone, Debug, Default)]
pub struct MeshDef {
    /// v3: the `id` attribute (or its position); v4: the object's name.
    pub name: String,
    pub line: u32,
    pub positions: Vec<Vec3>,
    /// Original coordinates (`ox oy oz`), parallel to `positions` when present.
    pub orco: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub uvs: Vec<Vec2>,
    pub faces: Vec<FaceDef>,
    /// Auto-smoothing angle in degrees (`<smooth>`).
    pub smooth: Option<f32>,
    /// False for base objects of instances and invisible meshes.
    pub visible: bool,
    /// v4 `light_name`: the light whose shape this object is.
    pub light_name: Option<String>,
}

#[derive(Clone, Debug)]
pub struct InstanceDef {
    pub line: u32,
    /// (mesh name, line).
    pub objects: Vec<(String, u32)>,
    /// (instance index, line): v4 instances of instances.
    pub instances: Vec<(u32, u32)>,
    pub matrix: Mat4,
}

#[derive(Debug, Default)]
pub struct Doc {
    pub version: u8,
    pub images: Vec<Section>,
    pub textures: Vec<Section>,
    pub materials: Vec<Section>,
    pub lights: Vec<Section>,
    pub backgrounds: Vec<Section>,
    pub cameras: Vec<Section>,
    pub integrators: Vec<Section>,
    /// v3 parametric `<object>`s (spheres).
    pub objects: Vec<Section>,
    /// v3 `<render>` or v4 `<film><parameters>`.
    pub render: Option<Section>,
    pub outputs: Vec<Section>,
    pub meshes: Vec<MeshDef>,
    pub instances: Vec<InstanceDef>,
    pub material_names: Vec<(String, u32)>,
    pub warnings: Vec<String>,
}

struct Ctx<'a, 'd> {
    file: &'a Path,
    doc: &'a Document<'d>,
    out: Doc,
    mat_index: HashMap<String, u32>,
}

fn elements<'a, 'd>(n: Node<'a, 'd>) -> impl Iterator<Item = Node<'a, 'd>> {
    n.children().filter(|c| c.is_element())
}

impl<'a, 'd> Ctx<'a, 'd> {
    fn line(&self, n: Node) -> u32 {
        line_of(self.doc, n)
    }

    fn err(&self, n: Node, msg: impl Into<String>) -> Error {
        Error::scene(self.file, Some(self.line(n)), msg.into())
    }

    fn warn(&mut self, n: Node, msg: impl AsRef<str>) {
        let l = self.line(n);
        self.out.warnings.push(format!("{l}: {}", msg.as_ref()));
    }

    /// A `<material name=…>`-style section. `node_tag` is the child that holds a shader node.
    fn section(&self, n: Node, name: Option<&str>, node_tag: &str) -> Result<Section> {
        let tag = n.tag_name().name();
        let name = match name.or(n.attribute("name")) {
            Some(s) => s.to_string(),
            None => return Err(self.err(n, format!("<{tag}> has no name attribute"))),
        };
        let what = format!("<{tag} name=\"{name}\">");
        let mut params = ParamMap::new(what.clone(), self.line(n));
        let mut nodes = vec![];
        for c in elements(n) {
            if c.tag_name().name() == node_tag {
                let mut m =
                    ParamMap::new(format!("shader node <{node_tag}> of {what}"), self.line(c));
                for p in elements(c) {
                    if let Some(p) = parse_param(self.file, self.doc, p)? {
                        m.params.push(p);
                    }
                }
                nodes.push(m);
            } else if let Some(p) = parse_param(self.file, self.doc, c)? {
                params.params.push(p);
            }
        }
        Ok(Section {
            name,
            params,
            nodes,
        })
    }

    /// A v4 element whose settings sit in a `<parameters name=…>` child.
    fn parameters_child(&self, n: Node, default_name: &str) -> Result<Section> {
        match elements(n).find(|c| c.has_tag_name("parameters")) {
            Some(p) => {
                let name = p.attribute("name").unwrap_or(default_name).to_string();
                self.section(p, Some(&name), "\u{0}")
            }
            None => Ok(Section {
                name: default_name.into(),
                params: ParamMap::new(format!("<{}>", n.tag_name().name()), self.line(n)),
                nodes: vec![],
            }),
        }
    }

    fn attr_f32(&self, n: Node, a: &str) -> Result<Option<f32>> {
        n.attribute(a)
            .map(|s| parse_f32(self.file, self.line(n), n.tag_name().name(), a, s))
            .transpose()
    }

    fn attr_index(&self, n: Node, a: &str) -> Result<Option<u32>> {
        n.attribute(a)
            .map(|s| parse_index(self.file, self.line(n), n.tag_name().name(), a, s))
            .transpose()
    }

    /// The vector in attributes `names`, `None` when none is given. A coordinate missing reads
    /// as 0, as in YafaRay, with a warning: the file is likely broken.
    fn vec3(&mut self, n: Node, names: [&str; 3]) -> Result<Option<Vec3>> {
        let mut v = Vec3::ZERO;
        let mut missing = vec![];
        for (i, a) in names.iter().enumerate() {
            match self.attr_f32(n, a)? {
                Some(x) => v[i] = x,
                None => missing.push(*a),
            }
        }
        match missing.len() {
            0 => Ok(Some(v)),
            3 => Ok(None),
            _ => {
                let given: Vec<&str> = names
                    .iter()
                    .filter(|a| !missing.contains(a))
                    .copied()
                    .collect();
                let msg = format!(
                    "<{}> lacks attribute {} ({} given); read as 0, as YafaRay does",
                    n.tag_name().name(),
                    missing.join(" and "),
                    given.join(", ")
                );
                self.warn(n, msg);
                Ok(Some(v))
            }
        }
    }

    fn material_ref(&mut self, n: Node) -> Result<u32> {
        let name = n
            .attribute("sval")
            .or(n.attribute("name"))
            .ok_or_else(|| {
                self.err(
                    n,
                    format!("<{}> names no material (sval)", n.tag_name().name()),
                )
            })?
            .to_string();
        let line = self.line(n);
        let next = self.out.material_names.len() as u32;
        let id = *self.mat_index.entry(name.clone()).or_insert(next);
        if id == next {
            self.out.material_names.push((name, line));
        }
        Ok(id)
    }

    /// One child of `<mesh>` (v3) or `<object>` (v4).
    fn geometry_child(&mut self, m: &mut MeshDef, c: Node, current_mat: &mut u32) -> Result<()> {
        let tag = c.tag_name().name();
        match tag {
            "p" => {
                let p = self
                    .vec3(c, ["x", "y", "z"])?
                    .ok_or_else(|| self.err(c, "<p> has no x, y, z attributes"))?;
                m.positions.push(p);
                if let Some(o) = self.vec3(c, ["ox", "oy", "oz"])? {
                    // Keep orco parallel to positions even if only some vertices carry it.
                    m.orco.resize(m.positions.len() - 1, Vec3::ZERO);
                    m.orco.push(o);
                }
            }
            "n" => {
                let v = self
                    .vec3(c, ["x", "y", "z"])?
                    .ok_or_else(|| self.err(c, "<n> has no x, y, z attributes"))?;
                m.normals.push(v);
            }
            "uv" => {
                let u = self.attr_f32(c, "u")?.unwrap_or(0.0);
                let v = self.attr_f32(c, "v")?.unwrap_or(0.0);
                m.uvs.push(Vec2::new(u, v));
            }
            "f" => {
                let mut f = FaceDef {
                    v: [0; 4],
                    uv: None,
                    n: 3,
                    material: *current_mat,
                    line: self.line(c),
                };
                for (i, a) in ["a", "b", "c"].iter().enumerate() {
                    f.v[i] = self.attr_index(c, a)?.ok_or_else(|| {
                        self.err(c, format!("<f> is missing vertex attribute '{a}'"))
                    })?;
                }
                if let Some(d) = self.attr_index(c, "d")? {
                    f.v[3] = d;
                    f.n = 4;
                }
                if c.attribute("uv_a").is_some() {
                    let mut uv = [0u32; 4];
                    for (i, a) in ["uv_a", "uv_b", "uv_c", "uv_d"]
                        .iter()
                        .enumerate()
                        .take(f.n as usize)
                    {
                        uv[i] = self
                            .attr_index(c, a)?
                            .ok_or_else(|| self.err(c, format!("<f> has uv_a but no '{a}'")))?;
                    }
                    f.uv = Some(uv);
                }
                m.faces.push(f);
            }
            "set_material" | "material_ref" => *current_mat = self.material_ref(c)?,
            "smooth" => m.smooth = Some(self.attr_f32(c, "angle")?.unwrap_or(181.0)),
            "parameters" => {}
            _ => {
                return Err(self.err(
                    c,
                    format!("unknown element <{tag}> in a mesh (expected p, n, uv, f, set_material/material_ref, smooth)"),
                ));
            }
        }
        Ok(())
    }

    fn matrix(&self, n: Node) -> Result<Mat4> {
        let mut m = [0f32; 16];
        for r in 0..4 {
            for c in 0..4 {
                let a = format!("m{r}{c}");
                m[r * 4 + c] = self.attr_f32(n, &a)?.ok_or_else(|| {
                    self.err(n, format!("<{}> is missing {a}", n.tag_name().name()))
                })?;
            }
        }
        // Row-major in the file (m03 is the x translation); glam is column-major.
        let mat = Mat4::from_cols_array(&m).transpose();
        if mat.determinant() == 0.0 {
            return Err(self.err(n, "transform matrix is singular"));
        }
        Ok(mat)
    }

    fn v3_mesh(&mut self, n: Node) -> Result<()> {
        let index = self.out.meshes.len() + 1;
        let name = n
            .attribute("id")
            .or(n.attribute("ID"))
            .map(|s| s.trim().to_string())
            .unwrap_or_else(|| index.to_string());
        let ty = n
            .attribute("type")
            .map(|s| super::params::parse_i64(self.file, self.line(n), "mesh", "type", s))
            .transpose()?
            .unwrap_or(0);
        let mut m = MeshDef {
            name,
            line: self.line(n),
            // 0x100: invisible, 0x200: base mesh of instances; both only render through instances.
            visible: ty & 0x300 == 0,
            ..Default::default()
        };
        let mut mat = u32::MAX;
        for c in elements(n) {
            self.geometry_child(&mut m, c, &mut mat)?;
        }
        self.out.meshes.push(m);
        Ok(())
    }

    fn v4_object(&mut self, n: Node) -> Result<()> {
        let s = self.parameters_child(n, "")?;
        let l = s.params.at(self.file);
        let ty = l.str("type", "mesh")?;
        if ty != "mesh" {
            self.warn(n, format!("object type '{ty}' is not supported; skipped"));
            return Ok(());
        }
        if s.name.is_empty() {
            return Err(self.err(n, "<object> has no <parameters name=…>"));
        }
        let mut m = MeshDef {
            name: s.name.clone(),
            line: self.line(n),
            visible: !l.bool("is_base_object", false)?,
            light_name: l
                .str_opt("light_name")?
                .filter(|s| !s.is_empty())
                .map(String::from),
            ..Default::default()
        };
        let mut mat = u32::MAX;
        for c in elements(n) {
            self.geometry_child(&mut m, c, &mut mat)?;
        }
        self.out.meshes.push(m);
        Ok(())
    }

    fn instance(&mut self, n: Node) -> Result<()> {
        let mut inst = InstanceDef {
            line: self.line(n),
            objects: vec![],
            instances: vec![],
            matrix: Mat4::IDENTITY,
        };
        let mut have_matrix = false;
        if let Some(id) = n.attribute("base_object_id") {
            inst.objects.push((id.trim().to_string(), self.line(n)));
        }
        for c in elements(n) {
            match c.tag_name().name() {
                "transform" | "matrix" => {
                    // Motion blur: several matrices with times; we keep the first.
                    if !have_matrix {
                        inst.matrix = self.matrix(c)?;
                        have_matrix = true;
                    }
                }
                "object_ref" => {
                    let name = c
                        .attribute("name")
                        .or(c.attribute("sval"))
                        .ok_or_else(|| self.err(c, "<object_ref> has no name"))?;
                    inst.objects.push((name.to_string(), self.line(c)));
                }
                "instance_ref" => {
                    let id = self
                        .attr_index(c, "id")?
                        .or(self.attr_index(c, "ival")?)
                        .ok_or_else(|| self.err(c, "<instance_ref> has no id"))?;
                    inst.instances.push((id, self.line(c)));
                }
                other => {
                    return Err(self.err(
                        c,
                        format!("unknown element <{other}> in <instance> (expected transform/matrix, object_ref, instance_ref)"),
                    ));
                }
            }
        }
        if inst.objects.is_empty() && inst.instances.is_empty() {
            return Err(self.err(n, "<instance> refers to no object"));
        }
        if !have_matrix {
            self.warn(
                n,
                "<instance> has no matrix: placed where its object is (identity)",
            );
        }
        self.out.instances.push(inst);
        Ok(())
    }

    fn v3(&mut self, root: Node) -> Result<()> {
        for c in elements(root) {
            let tag = c.tag_name().name();
            match tag {
                "texture" => {
                    let s = self.section(c, None, "list_element")?;
                    self.out.textures.push(s)
                }
                "material" => {
                    let s = self.section(c, None, "list_element")?;
                    self.out.materials.push(s)
                }
                "light" => {
                    let s = self.section(c, None, "list_element")?;
                    self.out.lights.push(s)
                }
                "camera" => {
                    let s = self.section(c, None, "list_element")?;
                    self.out.cameras.push(s)
                }
                "background" => {
                    let s = self.section(c, None, "list_element")?;
                    self.out.backgrounds.push(s)
                }
                "integrator" => {
                    let s = self.section(c, None, "list_element")?;
                    self.out.integrators.push(s)
                }
                "object" => {
                    let s = self.section(c, None, "list_element")?;
                    self.out.objects.push(s)
                }
                "render" => {
                    let s = self.section(c, Some("render"), "list_element")?;
                    self.out.render = Some(s)
                }
                "mesh" => self.v3_mesh(c)?,
                "smooth" => {
                    let id = c
                        .attribute("ID")
                        .or(c.attribute("id"))
                        .ok_or_else(|| self.err(c, "<smooth> has no ID attribute"))?
                        .trim()
                        .to_string();
                    let angle = self.attr_f32(c, "angle")?.unwrap_or(181.0);
                    match self.out.meshes.iter_mut().rev().find(|m| m.name == id) {
                        Some(m) => m.smooth = Some(angle),
                        None => {
                            return Err(
                                self.err(c, format!("<smooth> refers to unknown mesh ID {id}"))
                            );
                        }
                    }
                }
                "instance" => self.instance(c)?,
                // Output-only settings we have no use for.
                "render_passes" | "logging_badge" => {}
                "curve" | "volumeregion" => {
                    self.warn(c, format!("<{tag}> is not supported; skipped"));
                }
                _ => {
                    return Err(self.err(c, format!("unknown element <{tag}> in <scene>")));
                }
            }
        }
        Ok(())
    }

    fn v4(&mut self, root: Node) -> Result<()> {
        if let Some(v) = root.attribute("format_version")
            && !v.trim().starts_with('4')
        {
            self.warn(root, format!("format_version {v}: reading it as 4.0.0"));
        }
        let mut scenes = 0;
        for c in elements(root) {
            let tag = c.tag_name().name();
            match tag {
                "scene" => {
                    scenes += 1;
                    if scenes > 1 {
                        self.warn(c, "several <scene>s: only the first is used");
                        continue;
                    }
                    self.v4_scene(c)?
                }
                "surface_integrator" => {
                    let s = self.parameters_child(c, "surface_integrator")?;
                    self.out.integrators.push(s)
                }
                "film" => {
                    if self.out.render.is_some() {
                        self.warn(c, "several <film>s: only the first is used");
                        continue;
                    }
                    self.out.render = Some(self.parameters_child(c, "film")?);
                    for f in elements(c) {
                        match f.tag_name().name() {
                            "camera" => {
                                let s = self.section(
                                    f,
                                    Some(f.attribute("name").unwrap_or("camera")),
                                    "\u{0}",
                                )?;
                                self.out.cameras.push(s)
                            }
                            "output" => {
                                let s = self.section(
                                    f,
                                    Some(f.attribute("name").unwrap_or("output")),
                                    "\u{0}",
                                )?;
                                self.out.outputs.push(s)
                            }
                            "parameters" | "layer" => {}
                            other => {
                                return Err(
                                    self.err(f, format!("unknown element <{other}> in <film>"))
                                );
                            }
                        }
                    }
                }
                _ => {
                    return Err(self.err(
                        c,
                        format!("unknown element <{tag}> in <yafaray_container> (expected scene, surface_integrator, film)"),
                    ));
                }
            }
        }
        if scenes == 0 {
            return Err(self.err(root, "<yafaray_container> has no <scene>"));
        }
        Ok(())
    }

    fn v4_scene(&mut self, n: Node) -> Result<()> {
        for c in elements(n) {
            let tag = c.tag_name().name();
            match tag {
                "parameters" | "accelerator" => {}
                "image" => {
                    let s = self.section(c, None, "\u{0}")?;
                    self.out.images.push(s)
                }
                "texture" => {
                    let s = self.section(c, None, "\u{0}")?;
                    self.out.textures.push(s)
                }
                "material" => {
                    let s = self.section(c, None, "shader_node")?;
                    self.out.materials.push(s)
                }
                "light" => {
                    let s = self.section(c, None, "\u{0}")?;
                    self.out.lights.push(s)
                }
                "background" => {
                    let s = self.section(
                        c,
                        Some(c.attribute("name").unwrap_or("background")),
                        "\u{0}",
                    )?;
                    self.out.backgrounds.push(s)
                }
                "object" => self.v4_object(c)?,
                "instance" => self.instance(c)?,
                "volume_region" => self.warn(c, "<volume_region> is not supported; skipped"),
                _ => {
                    return Err(self.err(c, format!("unknown element <{tag}> in <scene>")));
                }
            }
        }
        Ok(())
    }
}

/// Parses the text of a YafaRay file.
pub fn parse(file: &Path, text: &str) -> Result<Doc> {
    let opts = roxmltree::ParsingOptions {
        allow_dtd: true,
        ..Default::default()
    };
    let doc = Document::parse_with_options(text, opts)
        .map_err(|e| crate::scene::load::xml_error(file, text, e))?;
    let root = doc.root_element();
    let mut ctx = Ctx {
        file,
        doc: &doc,
        out: Doc::default(),
        mat_index: HashMap::new(),
    };
    match root.tag_name().name() {
        "scene" => {
            ctx.out.version = 3;
            ctx.v3(root)?
        }
        "yafaray_container" => {
            ctx.out.version = 4;
            ctx.v4(root)?
        }
        other => {
            return Err(Error::scene(
                file,
                Some(line_of(&doc, root)),
                format!(
                    "root element <{other}> is not a YafaRay scene (<scene> or <yafaray_container>)"
                ),
            ));
        }
    }
    let mut out = ctx.out;
    // A name stands for one section, the first (as in YafaRay, which refuses to create a second
    // one): later ones are dropped, with a warning. Lookups took the first already, but every
    // light was built, and a mesh light named twice took the last.
    let mut twice = vec![];
    for list in [
        &mut out.images,
        &mut out.textures,
        &mut out.materials,
        &mut out.lights,
        &mut out.cameras,
    ] {
        let mut first: HashMap<String, u32> = HashMap::new();
        list.retain(|sec| {
            let line = sec.params.line;
            match first.get(&sec.name) {
                Some(&at) => {
                    twice.push(format!(
                        "{line}: {} repeats a name first defined at line {at}; it is ignored",
                        sec.params.what
                    ));
                    false
                }
                None => {
                    first.insert(sec.name.clone(), line);
                    true
                }
            }
        });
    }
    out.warnings.extend(twice);
    Ok(out)
}
