//! YafaRay parameter maps: a section's child elements, each one named parameter whose value sits in
//! one attribute (`ival`, `fval`, `bval`, `sval`) or in several (`x y z` point, `r g b [a]` colour).

use crate::error::{Error, Result};
use crate::math::{Rgb, Vec3};
use roxmltree::Node;
use std::path::Path;

#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    Int(i64),
    Float(f64),
    Bool(bool),
    Str(String),
    Point(Vec3),
    Color(Rgb, f32),
}

impl Value {
    fn kind(&self) -> &'static str {
        match self {
            Value::Int(_) => "an integer (ival)",
            Value::Float(_) => "a number (fval)",
            Value::Bool(_) => "a boolean (bval)",
            Value::Str(_) => "a string (sval)",
            Value::Point(_) => "a point (x y z)",
            Value::Color(..) => "a colour (r g b a)",
        }
    }
}

#[derive(Clone, Debug)]
pub struct Param {
    pub name: String,
    pub value: Value,
    /// The attribute text as written (`"0.5"`, `"1 0.2 0.3 1"`), passed on unchanged where the
    /// consumer parses the values itself (photon-mapping parameters).
    pub raw: String,
    pub line: u32,
}

/// The parameters of one section (material, light, camera, …), with where it was written.
#[derive(Clone, Debug)]
pub struct ParamMap {
    /// What the section is, for messages: `<material name="Glass">`.
    pub what: String,
    pub line: u32,
    pub params: Vec<Param>,
}

/// Source line of a node (1-based).
pub fn line_of(doc: &roxmltree::Document, n: Node) -> u32 {
    doc.text_pos_at(n.range().start).row
}

/// Parses a finite number for attribute `attr` of element `el`.
pub fn parse_f32(file: &Path, line: u32, el: &str, attr: &str, s: &str) -> Result<f32> {
    match s.trim().parse::<f32>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(Error::scene(
            file,
            Some(line),
            format!("<{el}> attribute {attr}=\"{s}\" is not a finite number"),
        )),
        Err(_) => Err(Error::scene(
            file,
            Some(line),
            format!("<{el}> attribute {attr}=\"{s}\" is not a number"),
        )),
    }
}

pub fn parse_i64(file: &Path, line: u32, el: &str, attr: &str, s: &str) -> Result<i64> {
    s.trim().parse::<i64>().map_err(|_| {
        Error::scene(
            file,
            Some(line),
            format!("<{el}> attribute {attr}=\"{s}\" is not an integer"),
        )
    })
}

/// Parses a vertex/face index.
pub fn parse_index(file: &Path, line: u32, el: &str, attr: &str, s: &str) -> Result<u32> {
    s.trim().parse::<u32>().map_err(|_| {
        Error::scene(
            file,
            Some(line),
            format!("<{el}> attribute {attr}=\"{s}\" is not a non-negative index"),
        )
    })
}

/// Reads one parameter element. Returns `None` for an element that carries no value (YafaRay
/// ignores those too, e.g. an empty `<parameters>` placeholder).
pub fn parse_param(file: &Path, doc: &roxmltree::Document, n: Node) -> Result<Option<Param>> {
    let line = line_of(doc, n);
    let name = n.tag_name().name().to_string();
    let attr = |a: &str| n.attribute(a);
    let value = if let Some(s) = attr("ival") {
        Value::Int(parse_i64(file, line, &name, "ival", s)?)
    } else if let Some(s) = attr("fval") {
        Value::Float(parse_f32(file, line, &name, "fval", s)? as f64)
    } else if let Some(s) = attr("bval") {
        match s.trim() {
            "true" | "1" => Value::Bool(true),
            "false" | "0" => Value::Bool(false),
            _ => {
                return Err(Error::scene(
                    file,
                    Some(line),
                    format!("<{name}> attribute bval=\"{s}\" is not 'true' or 'false'"),
                ));
            }
        }
    } else if let Some(s) = attr("sval") {
        Value::Str(s.to_string())
    } else if ["x", "y", "z"].iter().any(|a| attr(a).is_some()) {
        let mut p = Vec3::ZERO;
        for (i, a) in ["x", "y", "z"].iter().enumerate() {
            if let Some(s) = attr(a) {
                p[i] = parse_f32(file, line, &name, a, s)?;
            }
        }
        Value::Point(p)
    } else if ["r", "g", "b"].iter().any(|a| attr(a).is_some()) {
        let mut c = Rgb::ZERO;
        for (i, a) in ["r", "g", "b"].iter().enumerate() {
            // A component left out would read as 0 in silence: a red for a grey.
            let s = attr(a).ok_or_else(|| {
                Error::scene(
                    file,
                    Some(line),
                    format!("<{name}> colour has no '{a}' attribute (r, g and b are all needed)"),
                )
            })?;
            c[i] = parse_f32(file, line, &name, a, s)?;
            // No surface, light or background has a negative colour.
            if c[i] < 0.0 {
                return Err(Error::scene(
                    file,
                    Some(line),
                    format!("<{name}> attribute {a}=\"{s}\" is negative"),
                ));
            }
        }
        let alpha = match attr("a") {
            Some(s) => parse_f32(file, line, &name, "a", s)?,
            None => 1.0,
        };
        Value::Color(c, alpha)
    } else {
        return Ok(None);
    };
    let raw = match &value {
        Value::Point(p) => format!("{} {} {}", p.x, p.y, p.z),
        Value::Color(c, a) => format!("{} {} {} {}", c.x, c.y, c.z, a),
        _ => ["ival", "fval", "bval", "sval"]
            .iter()
            .find_map(|a| attr(a))
            .unwrap_or("")
            .to_string(),
    };
    Ok(Some(Param {
        name,
        value,
        raw,
        line,
    }))
}

/// Typed lookups with defaults. A parameter of the wrong type is an error naming it and its line;
/// integers are accepted where numbers are expected, as YafaRay's own maps do.
pub struct Lookup<'a> {
    pub file: &'a Path,
    pub map: &'a ParamMap,
}

impl ParamMap {
    pub fn new(what: String, line: u32) -> Self {
        ParamMap {
            what,
            line,
            params: vec![],
        }
    }

    pub fn get(&self, name: &str) -> Option<&Param> {
        self.params.iter().find(|p| p.name == name)
    }

    pub fn has(&self, name: &str) -> bool {
        self.get(name).is_some()
    }

    pub fn at<'a>(&'a self, file: &'a Path) -> Lookup<'a> {
        Lookup { file, map: self }
    }
}

impl<'a> Lookup<'a> {
    fn wrong(&self, p: &Param, want: &str) -> Error {
        Error::scene(
            self.file,
            Some(p.line),
            format!(
                "parameter <{}> of {} must be {want}, found {}",
                p.name,
                self.map.what,
                p.value.kind()
            ),
        )
    }

    pub fn err(&self, msg: impl Into<String>) -> Error {
        Error::scene(
            self.file,
            Some(self.map.line),
            format!("{}: {}", self.map.what, msg.into()),
        )
    }

    pub fn float_opt(&self, name: &str) -> Result<Option<f32>> {
        match self.map.get(name) {
            None => Ok(None),
            Some(p) => match p.value {
                Value::Float(v) => Ok(Some(v as f32)),
                Value::Int(v) => Ok(Some(v as f32)),
                _ => Err(self.wrong(p, "a number (fval)")),
            },
        }
    }

    pub fn float(&self, name: &str, default: f32) -> Result<f32> {
        Ok(self.float_opt(name)?.unwrap_or(default))
    }

    /// [`float`](Self::float) that must be at least `min` (an IOR, an exponent): an error at
    /// the parameter's line, not a value clamped in silence.
    pub fn float_at_least(&self, name: &str, default: f32, min: f32) -> Result<f32> {
        self.float_bounded(name, default, min, true)
    }

    /// [`float`](Self::float) that must be greater than `min`.
    pub fn float_above(&self, name: &str, default: f32, min: f32) -> Result<f32> {
        self.float_bounded(name, default, min, false)
    }

    /// [`float`](Self::float) that must lie in `lo…hi` (a fraction, an angle): an error at the
    /// parameter's line where YafaRay would clamp or misbehave in silence.
    pub fn float_within(&self, name: &str, default: f32, lo: f32, hi: f32) -> Result<f32> {
        let v = self.float(name, default)?;
        // A hair of slack for values that exporters round (1.0000001).
        let slack = 1e-5 * (hi - lo).abs().max(1.0);
        if !(v >= lo - slack && v <= hi + slack) {
            let line = self.map.get(name).map(|p| p.line);
            return Err(Error::scene(
                self.file,
                line,
                format!(
                    "parameter <{name}> of {} is {v}, must lie in {lo}…{hi}",
                    self.map.what
                ),
            ));
        }
        Ok(v.clamp(lo, hi))
    }

    fn float_bounded(&self, name: &str, default: f32, min: f32, inclusive: bool) -> Result<f32> {
        let v = self.float(name, default)?;
        if !(v > min || (inclusive && v == min)) {
            let line = self.map.get(name).map(|p| p.line);
            let bound = if inclusive {
                "at least"
            } else {
                "greater than"
            };
            return Err(Error::scene(
                self.file,
                line,
                format!(
                    "parameter <{name}> of {} is {v}, must be {bound} {min}",
                    self.map.what
                ),
            ));
        }
        Ok(v)
    }

    pub fn int(&self, name: &str, default: i64) -> Result<i64> {
        match self.map.get(name) {
            None => Ok(default),
            Some(p) => match p.value {
                Value::Int(v) => Ok(v),
                Value::Float(v) if v.fract() == 0.0 && v.abs() < 1e15 => Ok(v as i64),
                _ => Err(self.wrong(p, "an integer (ival)")),
            },
        }
    }

    pub fn bool(&self, name: &str, default: bool) -> Result<bool> {
        match self.map.get(name) {
            None => Ok(default),
            Some(p) => match p.value {
                Value::Bool(v) => Ok(v),
                Value::Int(v) => Ok(v != 0),
                _ => Err(self.wrong(p, "a boolean (bval)")),
            },
        }
    }

    pub fn str_opt(&self, name: &str) -> Result<Option<&'a str>> {
        match self.map.get(name) {
            None => Ok(None),
            Some(p) => match &p.value {
                Value::Str(s) => Ok(Some(s.as_str())),
                _ => Err(self.wrong(p, "a string (sval)")),
            },
        }
    }

    pub fn str(&self, name: &str, default: &'a str) -> Result<&'a str> {
        Ok(self.str_opt(name)?.unwrap_or(default))
    }

    pub fn point_opt(&self, name: &str) -> Result<Option<Vec3>> {
        match self.map.get(name) {
            None => Ok(None),
            Some(p) => match p.value {
                Value::Point(v) => Ok(Some(v)),
                _ => Err(self.wrong(p, "a point (x y z)")),
            },
        }
    }

    pub fn point(&self, name: &str, default: Vec3) -> Result<Vec3> {
        Ok(self.point_opt(name)?.unwrap_or(default))
    }

    /// A colour; a single number is accepted as grey (exporters write `color` either way).
    pub fn color_opt(&self, name: &str) -> Result<Option<Rgb>> {
        match self.map.get(name) {
            None => Ok(None),
            Some(p) => match p.value {
                Value::Color(c, _) => Ok(Some(c)),
                Value::Float(v) => Ok(Some(Rgb::splat(v as f32))),
                Value::Int(v) => Ok(Some(Rgb::splat(v as f32))),
                _ => Err(self.wrong(p, "a colour (r g b a)")),
            },
        }
    }

    pub fn color(&self, name: &str, default: Rgb) -> Result<Rgb> {
        Ok(self.color_opt(name)?.unwrap_or(default))
    }

    pub fn has(&self, name: &str) -> bool {
        self.map.has(name)
    }

    pub fn line_of(&self, name: &str) -> u32 {
        self.map.get(name).map(|p| p.line).unwrap_or(self.map.line)
    }
}
