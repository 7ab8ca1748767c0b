//! YafaRay materials, textures and shader nodes onto our closed BSDF set.
//!
//! YafaRay's BSDF values carry a factor π relative to physical ones (a Lambert surface evaluates to
//! ρ, not ρ/π) and its lights compensate; so reflectances map across unchanged and the light module
//! converts the light units. Colour shader nodes (`texture_mapper`, `value`, `layer`, `mix`) are
//! folded at load time into an image (baked when a node changes it) times a constant, plus the
//! texture mapping, which `geometry` turns into per-vertex UVs.

use super::params::{Lookup, ParamMap};
use super::{Builder, MAX_DEPTH};
use crate::error::Result;
use crate::material::{Bsdf, Coating, Material, Microfacet};
use crate::math::{Rgb, Vec3};
use crate::texture::{ColorSpace, Image, Tex};

/// Texture coordinates a `texture_mapper` reads.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TexCo {
    Uv,
    /// Original (object-space) coordinates: `<p ox oy oz>`, else the untransformed positions.
    Orco,
    /// World-space positions.
    Global,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Projection {
    Plain,
    Cube,
    Tube,
    Sphere,
}

/// Everything that turns a surface point into image coordinates; baked into vertex UVs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mapper {
    pub texco: TexCo,
    pub projection: Projection,
    /// `proj_x/y/z`: 0 = none, 1..3 = source axis x..z.
    pub axes: [u8; 3],
    pub scale: Vec3,
    pub offset: Vec3,
    pub repeat: [f32; 2],
    /// cropmin_x, cropmin_y, cropmax_x, cropmax_y in YafaRay's image coordinates (y from the top).
    pub crop: [f32; 4],
    pub rot90: bool,
}

/// A colour as shader nodes produce it.
#[derive(Clone, Copy, Debug)]
enum Col {
    Const(Rgb),
    Img { id: u32, scale: Rgb, map: Mapper },
}

/// A converted material: the BSDF and what the geometry and lights need to know about it.
#[derive(Clone, Debug)]
pub struct MatParts {
    pub bsdf: Bsdf,
    pub two_sided: bool,
    /// Emitted radiance and whether both sides emit.
    pub emission: Option<(Rgb, bool)>,
    pub map: Option<Mapper>,
}

pub struct MatEntry {
    pub id: u32,
    pub emission: Option<(Rgb, bool)>,
    pub map: Option<Mapper>,
}

/// Largest image we bake a modified copy of (pixels); beyond it a node's change is dropped.
const MAX_BAKE_PIXELS: usize = 1 << 24;

fn blend_rgb(mode: i64, tex: Rgb, upper: Rgb, f: f32) -> Rgb {
    match mode {
        1 => upper + tex * f,
        2 => upper * (Rgb::splat(1.0 - f) + tex * f),
        3 => upper - tex * f,
        4 => Rgb::ONE - (Rgb::splat(1.0 - f) + (Rgb::ONE - tex) * f) * (Rgb::ONE - upper),
        5 => {
            let d = Rgb::new(
                if tex.x != 0.0 { upper.x / tex.x } else { 0.0 },
                if tex.y != 0.0 { upper.y / tex.y } else { 0.0 },
                if tex.z != 0.0 { upper.z / tex.z } else { 0.0 },
            );
            upper * (1.0 - f) + d * f
        }
        6 => upper * (1.0 - f) + (tex - upper).abs() * f,
        7 => (tex * f).min(upper),
        8 => (tex * f).max(upper),
        _ => tex * f + upper * (1.0 - f),
    }
}

/// GGX roughness from a Phong/Blinn exponent (matching the lobe widths: α² ≈ 2/(n+2)).
pub fn alpha_from_exponent(n: f32) -> f32 {
    (2.0 / (n.max(0.0) + 2.0)).sqrt().clamp(1e-3, 1.0)
}

impl Builder<'_> {
    /// The image texture `name`, loaded once. `None` (with a warning) for procedural textures.
    fn texture_image(&mut self, name: &str, line: u32) -> Result<Option<(u32, Mapper)>> {
        if let Some(hit) = self.tex_cache.get(name) {
            return Ok(*hit);
        }
        let Some(tex) = self.doc.textures.iter().find(|t| t.name == name) else {
            return Err(self.err(line, format!("unknown texture '{name}'")));
        };
        let tex = tex.clone();
        let l = tex.params.at(self.file);
        let ty = l.str("type", "image")?;
        if ty != "image" {
            self.warn(
                tex.params.line,
                format!("procedural texture '{name}' (type {ty}) is not supported; the node falls back to its constant colour"),
            );
            self.tex_cache.insert(name.to_string(), None);
            return Ok(None);
        }
        // v3: the file is on the texture; v4: on an <image> the texture names.
        let (file_l, file_what) = match l.str_opt("image_name")? {
            Some(img) => match self.doc.images.iter().find(|i| i.name == img) {
                Some(i) => (i.params.clone(), format!("<image name=\"{img}\">")),
                None => {
                    return Err(self.err(
                        l.line_of("image_name"),
                        format!("texture '{name}' refers to unknown image '{img}'"),
                    ));
                }
            },
            None => (tex.params.clone(), tex.params.what.clone()),
        };
        let fl = file_l.at(self.file);
        let fname = fl
            .str_opt("filename")?
            .ok_or_else(|| self.err(file_l.line, format!("{file_what} has no filename")))?;
        let cs = match fl.str("color_space", l.str("color_space", "sRGB")?)? {
            s if s.eq_ignore_ascii_case("linearrgb")
                || s.eq_ignore_ascii_case("linear")
                || s.eq_ignore_ascii_case("raw")
                || s.eq_ignore_ascii_case("raw_manual_gamma")
                || s.eq_ignore_ascii_case("xyz") =>
            {
                ColorSpace::Linear
            }
            _ => ColorSpace::Srgb,
        };
        let id = self.load_image(fname, cs, fl.line_of("filename"))?;
        let clip = l.str("clipping", "repeat")?;
        if clip != "repeat" {
            self.warn(
                l.line_of("clipping"),
                format!("texture '{name}': clipping '{clip}' is read as 'repeat'"),
            );
        }
        let map = Mapper {
            texco: TexCo::Uv,
            projection: Projection::Plain,
            axes: [1, 2, 3],
            scale: Vec3::ONE,
            offset: Vec3::ZERO,
            repeat: [
                l.int("xrepeat", 1)?.clamp(1, 1 << 16) as f32,
                l.int("yrepeat", 1)?.clamp(1, 1 << 16) as f32,
            ],
            crop: [
                l.float("cropmin_x", 0.0)?,
                l.float("cropmin_y", 0.0)?,
                l.float("cropmax_x", 1.0)?,
                l.float("cropmax_y", 1.0)?,
            ],
            rot90: l.bool("rot90", false)?,
        };
        self.tex_cache.insert(name.to_string(), Some((id, map)));
        Ok(Some((id, map)))
    }

    /// Loads an image file named relative to the scene file, once per (path, colour space).
    pub fn load_image(&mut self, fname: &str, cs: ColorSpace, line: u32) -> Result<u32> {
        let path = self.dir.join(fname);
        let key = (path.clone(), cs == ColorSpace::Srgb);
        if let Some(&id) = self.image_cache.get(&key) {
            return Ok(id);
        }
        if !path.is_file() {
            return Err(self.err(line, format!("image file '{}' not found", path.display())));
        }
        let img = Image::load(&path, cs).map_err(|e| self.err(line, e.to_string()))?;
        let id = self.scene.images.len() as u32;
        self.scene.images.push(img.into());
        self.image_cache.insert(key, id);
        Ok(id)
    }

    fn node<'n>(nodes: &'n [ParamMap], name: &str) -> Option<&'n ParamMap> {
        nodes.iter().find(|n| {
            n.get("name")
                .is_some_and(|p| matches!(&p.value, super::params::Value::Str(s) if s == name))
        })
    }

    /// Makes a new image from `col` through `f` per pixel (or applies `f` to a constant).
    fn map_col(&mut self, col: Col, f: impl Fn(Rgb) -> Rgb, line: u32) -> Col {
        self.map_col_alpha(col, |c, _| f(c), line)
    }

    /// As [`map_col`](Self::map_col), with the texel's alpha (1 for constants and opaque images).
    fn map_col_alpha(&mut self, col: Col, f: impl Fn(Rgb, f32) -> Rgb, line: u32) -> Col {
        match col {
            Col::Const(c) => Col::Const(f(c, 1.0)),
            Col::Img { id, scale, map } => {
                let src = &self.scene.images[id as usize];
                if src.rgb.len() > MAX_BAKE_PIXELS {
                    self.warn(
                        line,
                        "texture too large to bake a shader node into; node ignored",
                    );
                    return col;
                }
                let rgb = match &src.alpha {
                    Some(a) => src
                        .rgb
                        .iter()
                        .zip(a)
                        .map(|(&p, &a)| f(p * scale, a))
                        .collect(),
                    None => src.rgb.iter().map(|&p| f(p * scale, 1.0)).collect(),
                };
                let img = Image::new(src.width, src.height, rgb, src.alpha.clone());
                let nid = self.scene.images.len() as u32;
                self.scene.images.push(img.into());
                Col::Img {
                    id: nid,
                    scale: Rgb::ONE,
                    map,
                }
            }
        }
    }

    /// Evaluates colour node `name` of a material. `None`: the node gives no usable colour.
    fn eval_node(&mut self, nodes: &[ParamMap], name: &str, depth: u32) -> Result<Option<Col>> {
        let Some(n) = Self::node(nodes, name) else {
            return Ok(None);
        };
        let n = n.clone();
        if depth > MAX_DEPTH {
            return Err(self.err(
                n.line,
                format!("shader node '{name}' nests too deeply (a cycle?)"),
            ));
        }
        let l = n.at(self.file);
        let ty = l.str("type", "")?;
        Ok(match ty {
            "texture_mapper" => {
                let tex = l
                    .str_opt("texture")?
                    .ok_or_else(|| l.err("texture_mapper has no texture"))?;
                match self.texture_image(tex, l.line_of("texture"))? {
                    None => None,
                    Some((id, mut map)) => {
                        map.texco = match l.str("texco", "uv")? {
                            "orco" => TexCo::Orco,
                            "global" => TexCo::Global,
                            "uv" => TexCo::Uv,
                            other => {
                                self.warn(
                                    l.line_of("texco"),
                                    format!("texco '{other}' is not supported; using uv"),
                                );
                                TexCo::Uv
                            }
                        };
                        map.projection = match l.str("mapping", "plain")? {
                            "cube" => Projection::Cube,
                            "tube" => Projection::Tube,
                            "sphere" => Projection::Sphere,
                            _ => Projection::Plain,
                        };
                        for (i, a) in ["proj_x", "proj_y", "proj_z"].iter().enumerate() {
                            map.axes[i] = l.int(a, i as i64 + 1)?.clamp(0, 3) as u8;
                        }
                        map.scale = l.point("scale", Vec3::ONE)?;
                        map.offset = l.point("offset", Vec3::ZERO)?;
                        Some(Col::Img {
                            id,
                            scale: Rgb::ONE,
                            map,
                        })
                    }
                }
            }
            "value" => Some(Col::Const(l.color("color", Rgb::ONE)?)),
            "layer" => {
                let upper = match l.str_opt("upper_layer")? {
                    Some(u) if !u.is_empty() => self.eval_node(nodes, u, depth + 1)?,
                    _ => None,
                }
                .unwrap_or(Col::Const(l.color("upper_color", Rgb::ZERO)?));
                let input = match l.str_opt("input")? {
                    Some(i) => self.eval_node(nodes, i, depth + 1)?,
                    None => None,
                };
                let Some(mut tex) = input else {
                    return Ok(Some(upper));
                };
                let line = n.line;
                if l.bool("noRGB", false)? {
                    let dc = l.color("def_col", Rgb::ONE)?;
                    tex = self.map_col(tex, |c| dc * ((c.x + c.y + c.z) / 3.0), line);
                }
                if l.bool("negative", false)? {
                    tex = self.map_col(tex, |c| Rgb::ONE - c, line);
                }
                let f = l.float("colfac", 1.0)?;
                let mode = l.int("mode", 0)?;
                match (tex, upper) {
                    (Col::Const(t), Col::Const(u)) => Some(Col::Const(blend_rgb(mode, t, u, f))),
                    // The texture's alpha scales the blend factor (a stencil), so transparent
                    // texels show the upper colour; YafaRay's render of test01 shows this.
                    (t @ Col::Img { id, .. }, Col::Const(u)) => {
                        let opaque = self.scene.images[id as usize]
                            .alpha
                            .as_ref()
                            .is_none_or(|a| a.iter().all(|&x| x >= 1.0));
                        if mode == 0 && f == 1.0 && opaque {
                            Some(t)
                        } else {
                            Some(self.map_col_alpha(
                                t,
                                |c, a| blend_rgb(mode, c, u, f * a.clamp(0.0, 1.0)),
                                line,
                            ))
                        }
                    }
                    (Col::Const(t), u @ Col::Img { .. }) => {
                        Some(self.map_col(u, |c| blend_rgb(mode, t, c, f), line))
                    }
                    (t @ Col::Img { .. }, Col::Img { .. }) => {
                        self.warn(
                            line,
                            format!(
                                "layer node '{name}' blends two images; only its input is kept"
                            ),
                        );
                        Some(t)
                    }
                }
            }
            "mix" => {
                let side = |b: &mut Self, input: &str, color: &str| -> Result<Col> {
                    let from_node = match l.str_opt(input)? {
                        Some(i) => b.eval_node(nodes, i, depth + 1)?,
                        None => None,
                    };
                    Ok(from_node.unwrap_or(Col::Const(l.color(color, Rgb::ZERO)?)))
                };
                let c1 = side(self, "input1", "color1")?;
                let c2 = side(self, "input2", "color2")?;
                if l.has("factor") {
                    self.warn(
                        n.line,
                        format!("mix node '{name}': a node-driven factor is read as its 'value'"),
                    );
                }
                let f = l.float("value", 0.5)?;
                match (c1, c2) {
                    (Col::Const(a), Col::Const(b)) => Some(Col::Const(a * (1.0 - f) + b * f)),
                    (a @ Col::Img { .. }, Col::Const(b)) => {
                        Some(self.map_col(a, |c| c * (1.0 - f) + b * f, n.line))
                    }
                    (Col::Const(a), b @ Col::Img { .. }) => {
                        Some(self.map_col(b, |c| a * (1.0 - f) + c * f, n.line))
                    }
                    (a, Col::Img { .. }) => {
                        self.warn(
                            n.line,
                            format!("mix node '{name}' mixes two images; only input1 is kept"),
                        );
                        Some(a)
                    }
                }
            }
            other => {
                self.warn(
                    n.line,
                    format!("shader node type '{other}' is not supported; ignored"),
                );
                None
            }
        })
    }

    /// The colour of slot `shader_param` (a node name) or else constant `param`.
    fn color_slot(
        &mut self,
        l: &Lookup,
        nodes: &[ParamMap],
        shader_param: &str,
        param: &str,
        default: Rgb,
    ) -> Result<Col> {
        if let Some(node) = l.str_opt(shader_param)?
            && !node.is_empty()
        {
            if Self::node(nodes, node).is_none() {
                // A misspelt node would leave the slot's constant colour in silence.
                return Err(self.err(
                    l.line_of(shader_param),
                    format!(
                        "<{shader_param}> names '{node}', which is no shader node of this material"
                    ),
                ));
            }
            if let Some(c) = self.eval_node(nodes, node, 0)? {
                return Ok(c);
            }
        }
        Ok(Col::Const(l.color(param, default)?))
    }

    fn tex_of(col: Col, k: Rgb, map: &mut Option<Mapper>) -> Tex {
        match col {
            Col::Const(c) => Tex::Const(c * k),
            Col::Img { id, scale, map: m } => {
                if map.is_none() {
                    *map = Some(m);
                }
                Tex::Image {
                    id,
                    scale: scale * k,
                }
            }
        }
    }

    fn col_mean(&self, col: Col) -> Rgb {
        match col {
            Col::Const(c) => c,
            Col::Img { id, scale, .. } => self.scene.images[id as usize].mean() * scale,
        }
    }

    /// Converts material `name` (recursively for blends).
    pub fn material_parts(&mut self, name: &str, line: u32, depth: u32) -> Result<MatParts> {
        if depth > MAX_DEPTH {
            return Err(self.err(
                line,
                format!("material '{name}' nests too deeply (a cycle of blend materials?)"),
            ));
        }
        let Some(sec) = self.doc.materials.iter().find(|m| m.name == name) else {
            return Err(self.err(line, format!("unknown material '{name}'")));
        };
        let sec = sec.clone();
        let l = sec.params.at(self.file);
        let nodes = &sec.nodes;
        let ty = l.str("type", "shinydiffusemat")?;
        let mut map = None;
        let ggx = Microfacet::Ggx;
        let parts = match ty {
            "shinydiffusemat" => {
                let colour = self.color_slot(&l, nodes, "diffuse_shader", "color", Rgb::ONE)?;
                let dr = l.float_within("diffuse_reflect", 1.0, 0.0, 1.0)?;
                let mirror = l.float_within("specular_reflect", 0.0, 0.0, 1.0)?;
                let transp = l.float_within("transparency", 0.0, 0.0, 1.0)?;
                let transl = l.float_within("translucency", 0.0, 0.0, 1.0)?;
                for s in [
                    "mirror_shader",
                    "transparency_shader",
                    "translucency_shader",
                    "bump_shader",
                ] {
                    if l.str_opt(s)?.is_some_and(|s| !s.is_empty()) {
                        self.warn(l.line_of(s), format!("material '{name}': {s} is not supported; the constant value is used"));
                    }
                }
                if transl > 0.0 {
                    self.warn(l.line_of("translucency"), format!("material '{name}': translucency (diffuse transmission) is not supported; it is dropped"));
                }
                if l.bool("fresnel_effect", false)? && mirror > 0.0 {
                    self.warn(l.line_of("fresnel_effect"), format!("material '{name}': the mirror part's Fresnel effect is approximated by its constant strength"));
                }
                let reflectance = Self::tex_of(colour, Rgb::splat(dr * (1.0 - transl)), &mut map);
                let mut bsdf = match l.str("diffuse_brdf", "lambert")? {
                    s if s.to_ascii_lowercase().starts_with("oren") => Bsdf::OrenNayar {
                        reflectance,
                        sigma: l.float("sigma", 0.1)?.max(0.0),
                    },
                    _ => Bsdf::Diffuse { reflectance },
                };
                if transp > 0.0 {
                    let tf = l.float_within("transmit_filter", 1.0, 0.0, 1.0)?;
                    let filter = self.col_mean(colour) * tf + Rgb::splat(1.0 - tf);
                    // A straight pass-through, coloured by the filter: a thin sheet of IOR 1
                    // neither reflects nor bends, only filters.
                    let through = if (filter - Rgb::ONE).abs().max_element() < 1e-4 {
                        Bsdf::Null
                    } else {
                        Bsdf::ThinDielectric {
                            eta: 1.0,
                            reflect: Rgb::ZERO,
                            transmit: filter,
                        }
                    };
                    bsdf = Bsdf::Blend {
                        a: Box::new(bsdf),
                        b: Box::new(through),
                        weight: Tex::Const(Rgb::splat(transp)),
                    };
                }
                if mirror > 0.0 {
                    let mc = l.color("mirror_color", Rgb::ONE)?;
                    bsdf = Bsdf::Blend {
                        a: Box::new(bsdf),
                        b: Box::new(Bsdf::Mirror { color: mc }),
                        weight: Tex::Const(Rgb::splat(mirror)),
                    };
                }
                let emit = l.float_at_least("emit", 0.0, 0.0)?;
                let emission = (emit > 0.0).then(|| (self.col_mean(colour) * emit, true));
                MatParts {
                    bsdf,
                    two_sided: true,
                    emission,
                    map,
                }
            }
            "glossy" | "coated_glossy" => {
                let diffuse =
                    self.color_slot(&l, nodes, "diffuse_shader", "diffuse_color", Rgb::ONE)?;
                let glossy = self.color_slot(&l, nodes, "glossy_shader", "color", Rgb::ONE)?;
                let dr = l.float_within("diffuse_reflect", 0.0, 0.0, 1.0)?;
                let gr = l.float_within("glossy_reflect", 1.0, 0.0, 1.0)?;
                let mut exponent = l.float_at_least("exponent", 50.0, 0.0)?;
                if l.bool("anisotropic", false)? {
                    exponent = (l.float("exp_u", 50.0)? * l.float("exp_v", 50.0)?)
                        .max(0.0)
                        .sqrt();
                    self.warn(
                        l.line_of("anisotropic"),
                        format!(
                            "material '{name}': anisotropic exponents are averaged (isotropic lobe)"
                        ),
                    );
                }
                let eta = if ty == "coated_glossy" {
                    l.float_at_least("IOR", 1.4, 1.0)?
                } else {
                    1.5
                };
                if ty == "coated_glossy" && l.float("specular_reflect", 0.0)? > 0.0 {
                    self.warn(l.line_of("specular_reflect"), format!("material '{name}': the coat's extra mirror layer is folded into the glossy coat"));
                }
                let bsdf = Bsdf::Plastic {
                    diffuse: Self::tex_of(diffuse, Rgb::splat(dr), &mut map),
                    specular: self.col_mean(glossy) * gr,
                    eta: eta.max(1.0001),
                    alpha: alpha_from_exponent(exponent),
                    nonlinear: false,
                    distribution: ggx,
                    coating: Coating::Interface,
                };
                MatParts {
                    bsdf,
                    two_sided: true,
                    emission: None,
                    map,
                }
            }
            "mirror" => MatParts {
                bsdf: Bsdf::Mirror {
                    color: l.color("color", Rgb::ONE)? * l.float("reflect", 1.0)?,
                },
                two_sided: true,
                emission: None,
                map: None,
            },
            "glass" | "rough_glass" => {
                let filter =
                    self.color_slot(&l, nodes, "filter_color_shader", "filter_color", Rgb::ONE)?;
                let tf = l.float_within("transmit_filter", 0.0, 0.0, 1.0)?;
                let transmit = self.col_mean(filter) * tf + Rgb::splat(1.0 - tf);
                let reflect = {
                    let m = self.color_slot(
                        &l,
                        nodes,
                        "mirror_color_shader",
                        "mirror_color",
                        Rgb::ONE,
                    )?;
                    self.col_mean(m)
                };
                if l.has("absorption") && l.color("absorption", Rgb::ZERO)? != Rgb::ZERO {
                    self.warn(
                        l.line_of("absorption"),
                        format!("material '{name}': absorption is not supported"),
                    );
                }
                if l.float("dispersion_power", 0.0)? > 0.0 {
                    self.warn(
                        l.line_of("dispersion_power"),
                        format!("material '{name}': dispersion is not supported"),
                    );
                }
                if l.bool("fake_shadows", false)? {
                    self.warn(l.line_of("fake_shadows"), format!("material '{name}': fake_shadows is not supported (shadows are physical)"));
                }
                let alpha = if ty == "rough_glass" {
                    l.float_within("alpha", 0.5, 0.0, 1.0)?.max(1e-3)
                } else {
                    0.0
                };
                MatParts {
                    bsdf: Bsdf::Dielectric {
                        // Below 1 is a real case (a bubble in water); exactly 1 would
                        // make refraction degenerate.
                        eta: match l.float_above("IOR", 1.4, 0.0)? {
                            e if (e - 1.0).abs() < 1e-4 => 1.0001,
                            e => e,
                        },
                        alpha,
                        reflect,
                        transmit,
                        distribution: ggx,
                    },
                    two_sided: false,
                    emission: None,
                    map: None,
                }
            }
            "blend_mat" | "blend" | "mask_mat" => {
                let m1 = l
                    .str_opt("material1")?
                    .ok_or_else(|| l.err("has no material1"))?;
                let m2 = l
                    .str_opt("material2")?
                    .ok_or_else(|| l.err("has no material2"))?;
                let a = self.material_parts(m1, l.line_of("material1"), depth + 1)?;
                let b = self.material_parts(m2, l.line_of("material2"), depth + 1)?;
                let weight = if ty == "mask_mat" {
                    self.mask_weight(&l, nodes, name)?
                } else {
                    let mut w =
                        Tex::Const(Rgb::splat(l.float_within("blend_value", 0.5, 0.0, 1.0)?));
                    for s in ["mask", "blend_shader"] {
                        if let Some(node) = l.str_opt(s)?.filter(|s| !s.is_empty())
                            && let Some(c) = self.eval_node(nodes, node, 0)?
                        {
                            let mut m = None;
                            w = match Self::tex_of(c, Rgb::ONE, &mut m) {
                                // A node folded to a constant: YafaRay clamps the weight.
                                Tex::Const(k) => Tex::Const(k.clamp(Rgb::ZERO, Rgb::ONE)),
                                t => t,
                            };
                            map = m;
                        }
                    }
                    w
                };
                if a.emission.is_some() || b.emission.is_some() {
                    self.warn(
                        sec.params.line,
                        format!(
                            "material '{name}': emission of blended materials is not supported"
                        ),
                    );
                }
                MatParts {
                    bsdf: Bsdf::Blend {
                        a: Box::new(a.bsdf),
                        b: Box::new(b.bsdf),
                        weight,
                    },
                    two_sided: a.two_sided && b.two_sided,
                    emission: None,
                    map: map.or(a.map).or(b.map),
                }
            }
            "light_mat" => MatParts {
                bsdf: Bsdf::Diffuse {
                    reflectance: Tex::Const(Rgb::ZERO),
                },
                two_sided: true,
                emission: Some((
                    l.color("color", Rgb::ONE)? * l.float_at_least("power", 1.0, 0.0)?,
                    l.bool("double_sided", false)?,
                )),
                map: None,
            },
            "null" => MatParts {
                bsdf: Bsdf::Null,
                two_sided: true,
                emission: None,
                map: None,
            },
            "beer" | "sss" | "translucent" => {
                self.warn(
                    sec.params.line,
                    format!("material '{name}': type '{ty}' is not supported; rendered as diffuse"),
                );
                MatParts {
                    bsdf: Bsdf::Diffuse {
                        reflectance: Tex::Const(l.color("color", Rgb::splat(0.8))?),
                    },
                    two_sided: true,
                    emission: None,
                    map: None,
                }
            }
            other => {
                return Err(self.err(
                    l.line_of("type"),
                    format!("material '{name}' has unknown type '{other}' (known: shinydiffusemat, glossy, coated_glossy, mirror, glass, rough_glass, blend_mat, mask_mat, light_mat, null)"),
                ));
            }
        };
        Ok(parts)
    }

    /// `mask_mat`: material2 where the mask texture exceeds `threshold`, else material1; the
    /// threshold is baked into a black/white copy of the mask image.
    fn mask_weight(&mut self, l: &Lookup, nodes: &[ParamMap], name: &str) -> Result<Tex> {
        let thr = l.float("threshold", 0.5)?;
        let col = match l.str_opt("mask")? {
            Some(m) if !m.is_empty() => match Self::node(nodes, m) {
                Some(_) => self.eval_node(nodes, m, 0)?,
                None => self
                    .texture_image(m, l.line_of("mask"))?
                    .map(|(id, map)| Col::Img {
                        id,
                        scale: Rgb::ONE,
                        map,
                    }),
            },
            _ => None,
        };
        let Some(col) = col else {
            self.warn(
                l.map.line,
                format!("material '{name}': mask_mat without a usable mask; blending 50/50"),
            );
            return Ok(Tex::Const(Rgb::splat(0.5)));
        };
        let step = move |c: Rgb| {
            Rgb::splat(if (c.x + c.y + c.z) / 3.0 > thr {
                1.0
            } else {
                0.0
            })
        };
        let c = self.map_col(col, step, l.map.line);
        let mut m = None;
        Ok(Self::tex_of(c, Rgb::ONE, &mut m))
    }

    /// The scene material for `name`, converted once.
    pub fn material(&mut self, name: &str, line: u32) -> Result<&MatEntry> {
        if !self.mat_cache.contains_key(name) {
            let parts = self.material_parts(name, line, 0)?;
            let id = self.scene.materials.len() as u32;
            self.scene.materials.push(Material {
                name: name.to_string(),
                bsdf: parts.bsdf,
                two_sided: parts.two_sided,
                opacity: None,
                normal_detail: None,
            });
            self.mat_cache.insert(
                name.to_string(),
                MatEntry {
                    id,
                    emission: parts.emission,
                    map: parts.map,
                },
            );
        }
        Ok(&self.mat_cache[name])
    }

    /// The material for faces that name none: YafaRay's `defaultMat` when the file defines it,
    /// else a grey Lambert.
    pub fn default_material(&mut self) -> Result<u32> {
        if self.doc.materials.iter().any(|m| m.name == "defaultMat") {
            return Ok(self.material("defaultMat", 0)?.id);
        }
        if let Some(id) = self.grey {
            return Ok(id);
        }
        let id = self.scene.materials.len() as u32;
        self.scene
            .materials
            .push(Material::diffuse("default", Rgb::splat(0.8)));
        self.grey = Some(id);
        Ok(id)
    }
}
