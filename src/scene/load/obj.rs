//! Wavefront OBJ via tobj: the mesh reader behind Mitsuba's `obj` shape ([`load_mesh`]: the whole
//! file is one mesh, `usemtl` ignored, as Mitsuba does) and the standalone OBJ/MTL scene loader
//! ([`load_standalone`]: materials from the MTL, a camera from the options or framed on the bounds).
//!
//! UVs are kept as the file gives them: the IR's convention is OBJ's (v = 0 at the image bottom).

use super::LoadOptions;
use super::pbr::MetallicRoughness;
use crate::camera::{Camera, FovAxis, Projection};
use crate::error::{Error, Result};
use crate::light::Light;
use crate::material::{Bsdf, Coating, Material, Microfacet, NormalDetail};
use crate::math::{Rgb, Vec2, Vec3, avg};
use crate::scene::Scene;
use crate::scene::tangents::mikktspace;
use crate::texture::{ColorSpace, Image, Tex};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// An indexed triangle mesh in its own space; `normals` / `uvs` are empty or parallel to `positions`.
#[derive(Clone, Debug, Default)]
pub struct MeshData {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub uvs: Vec<Vec2>,
    pub indices: Vec<[u32; 3]>,
}

impl MeshData {
    /// Appends `other`, re-basing its indices. Normals / UVs survive only if both have them.
    pub fn append(&mut self, other: MeshData) {
        let base = self.positions.len() as u32;
        let keep_n = (self.positions.is_empty() || !self.normals.is_empty())
            && other.normals.len() == other.positions.len()
            && !other.positions.is_empty();
        let keep_uv = (self.positions.is_empty() || !self.uvs.is_empty())
            && other.uvs.len() == other.positions.len()
            && !other.positions.is_empty();
        if !keep_n {
            self.normals.clear();
        }
        if !keep_uv {
            self.uvs.clear();
        }
        self.positions.extend_from_slice(&other.positions);
        if keep_n {
            self.normals.extend_from_slice(&other.normals);
        }
        if keep_uv {
            self.uvs.extend_from_slice(&other.uvs);
        }
        self.indices
            .extend(other.indices.iter().map(|t| t.map(|i| i + base)));
    }
}

/// Angle-weighted vertex normals (what Mitsuba computes for meshes without normals unless
/// `face_normals` is set): each face adds its normal times the corner angle.
pub fn compute_vertex_normals(positions: &[Vec3], indices: &[[u32; 3]]) -> Vec<Vec3> {
    let mut n = vec![Vec3::ZERO; positions.len()];
    for t in indices {
        let p = t.map(|i| positions[i as usize]);
        let fn_ = (p[1] - p[0]).cross(p[2] - p[0]);
        if !(fn_.length_squared() > 0.0) || !fn_.is_finite() {
            continue;
        }
        let fn_ = fn_.normalize();
        for k in 0..3 {
            let d0 = (p[(k + 1) % 3] - p[k]).normalize_or_zero();
            let d1 = (p[(k + 2) % 3] - p[k]).normalize_or_zero();
            let angle = d0.dot(d1).clamp(-1.0, 1.0).acos();
            n[t[k] as usize] += fn_ * angle;
        }
    }
    n.iter().map(|v| v.normalize_or_zero()).collect()
}

fn tobj_options() -> tobj::LoadOptions {
    tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ignore_points: true,
        ignore_lines: true,
    }
}

/// The lines of a text file, streamed, with their 0-based numbers: the scans below look for the
/// place of a fault that tobj reports without one. `None` when the file cannot be opened.
fn numbered_lines(path: &Path) -> Option<impl Iterator<Item = (usize, String)>> {
    use std::io::BufRead;
    let reader = LossyLines::new(std::fs::File::open(path).ok()?);
    Some(reader.lines().map_while(|l| l.ok()).enumerate())
}

/// The UTF-8 byte-order mark.
const UTF8_BOM: &[u8] = b"\xEF\xBB\xBF";

/// A reader that passes a file on line by line as UTF-8, bytes that are not (a Latin-1 `ü` in
/// an exporter's comment) replaced by U+FFFD: tobj refused the whole file for one such byte.
/// A UTF-8 byte-order mark (Windows editors write one) is dropped: tobj read it as part of the
/// first keyword and lost the line, an `mtllib` or a vertex.
struct LossyLines<R> {
    inner: std::io::BufReader<R>,
    line: Vec<u8>,
    pos: usize,
    first: bool,
}

impl<R: std::io::Read> LossyLines<R> {
    fn new(r: R) -> Self {
        LossyLines {
            inner: std::io::BufReader::new(r),
            line: Vec::new(),
            pos: 0,
            first: true,
        }
    }
}

impl<R: std::io::Read> std::io::Read for LossyLines<R> {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        use std::io::BufRead;
        let n = {
            let avail = self.fill_buf()?;
            let n = avail.len().min(out.len());
            out[..n].copy_from_slice(&avail[..n]);
            n
        };
        self.consume(n);
        Ok(n)
    }
}

impl<R: std::io::Read> std::io::BufRead for LossyLines<R> {
    fn fill_buf(&mut self) -> std::io::Result<&[u8]> {
        if self.pos >= self.line.len() {
            let mut raw = Vec::new();
            self.inner.read_until(b'\n', &mut raw)?;
            if std::mem::take(&mut self.first) && raw.starts_with(UTF8_BOM) {
                raw.drain(..UTF8_BOM.len());
            }
            self.line = match String::from_utf8(raw) {
                Ok(s) => s.into_bytes(),
                Err(e) => String::from_utf8_lossy(e.as_bytes())
                    .into_owned()
                    .into_bytes(),
            };
            self.pos = 0;
        }
        Ok(&self.line[self.pos..])
    }

    fn consume(&mut self, n: usize) {
        self.pos = (self.pos + n).min(self.line.len());
    }
}

/// What is wrong with face line `line` (`f …`) when it has fewer than three vertices.
fn short_face(line: &str) -> Option<String> {
    let corners = line.split_whitespace().count().saturating_sub(1);
    (corners < 3).then(|| format!("a face needs at least 3 vertices, this one has {corners}"))
}

/// What face corners index, as messages name them: `v/vt/vn`.
const CORNER_PARTS: [&str; 3] = ["vertex", "texture coordinate", "normal"];

/// A positive index past the elements defined up to its line: (line, kind, index, how many of
/// its kind were defined by then).
type ForwardRef = (u32, usize, i64, i64);

/// Finds the first fault of the file's face lines, with its line (tobj names no line, and passes
/// some faults in silence): a corner that is not `v`, `v/vt`, `v//vn` or `v/vt/vn` of integers
/// (tobj: "face parse error"); a face of fewer than 3 vertices (tobj drops it); an index 0 (tobj
/// reads it as absent; OBJ counts from 1); a negative (relative) index reaching before the first
/// element; a positive one past the elements the file defines (tobj drops references to texture
/// coordinates and normals in silence where the file has none). With `forward_refs`, an index
/// past the elements defined up to its line is one too: tobj refuses those that reach past their
/// group's end, so this finds the line of a fault tobj reported; after a load tobj accepted, they
/// are valid.
fn find_bad_face(path: &Path, forward_refs: bool) -> Option<(u32, String)> {
    let mut counts = [0i64; 3];
    let mut fault: Option<(u32, String)> = None;
    // The forward references that exceed every earlier one of their kind: a reference past the
    // file's count exceeds every earlier one that is not, so the first of those is kept; files
    // that define before they refer, as exporters write them, keep none.
    let mut ahead: Vec<ForwardRef> = vec![];
    let mut furthest = [0i64; 3];
    for (i, line) in numbered_lines(path)? {
        let mut words = line.split_whitespace();
        match words.next() {
            Some("v") => counts[0] += 1,
            Some("vt") => counts[1] += 1,
            Some("vn") => counts[2] += 1,
            Some(key @ ("f" | "l")) if fault.is_none() => {
                let line_no = i as u32 + 1;
                let found = (key == "f")
                    .then(|| short_face(&line))
                    .flatten()
                    .or_else(|| {
                        words.find_map(|corner| {
                            corner_fault(corner, key, &counts, line_no, &mut ahead, &mut furthest)
                        })
                    });
                fault = found.map(|msg| (line_no, msg));
            }
            _ => {}
        }
    }
    let past_the_end = ahead
        .iter()
        .find(|&&(_, kind, index, by_then)| {
            index > counts[kind] || (forward_refs && index > by_then)
        })
        .map(|&(line, kind, index, by_then)| {
            let what = CORNER_PARTS[kind];
            let msg = match counts[kind] {
                total if index <= total => {
                    format!("face refers to {what} {index} before it is defined ({by_then} so far)")
                }
                0 => format!("face refers to {what} {index}, but the file defines none"),
                total => format!("face refers to {what} {index}, but the file defines {total}"),
            };
            (line, msg)
        });
    match (fault, past_the_end) {
        (Some(f), Some(p)) => Some(if p.0 < f.0 { p } else { f }),
        (f, p) => f.or(p),
    }
}

/// What is wrong with one corner of face line `line_no` (`key` is `f`, or `l` for a polyline,
/// whose indices tobj does not check), given the elements defined before it; a positive index
/// past them is noted in `ahead` if it exceeds `furthest` of its kind, for [`find_bad_face`].
fn corner_fault(
    corner: &str,
    key: &str,
    counts: &[i64; 3],
    line_no: u32,
    ahead: &mut Vec<ForwardRef>,
    furthest: &mut [i64; 3],
) -> Option<String> {
    // tobj reads a trailing slash (`1/2/3/`) as nothing more.
    let parts: Vec<&str> = corner
        .strip_suffix('/')
        .unwrap_or(corner)
        .split('/')
        .collect();
    let indices: Option<Vec<Option<i64>>> = parts
        .iter()
        .map(|p| {
            if p.is_empty() {
                Some(None)
            } else {
                p.parse::<i64>().ok().map(Some)
            }
        })
        .collect();
    let indices = match indices {
        Some(v) if v.len() <= 3 && v[0].is_some() => v,
        _ => {
            return Some(format!(
                "`{key}` corner `{corner}` is not v, v/vt, v//vn or v/vt/vn (integer indices)"
            ));
        }
    };
    if key != "f" {
        return None;
    }
    for (kind, index) in indices.into_iter().enumerate() {
        let what = CORNER_PARTS[kind];
        match index {
            Some(0) => return Some(format!("face refers to {what} 0 (OBJ counts from 1)")),
            Some(x) if x < 0 && -x > counts[kind] => {
                return Some(format!(
                    "face refers to {what} {x}, but only {} are defined before it",
                    counts[kind]
                ));
            }
            Some(x) if x > counts[kind] && x > furthest[kind] => {
                furthest[kind] = x;
                ahead.push((line_no, kind, x, counts[kind]));
            }
            _ => {}
        }
    }
    None
}

/// Refuses faces tobj loaded but should not have (see [`find_bad_face`]), naming the line.
fn reject_bad_faces(path: &Path) -> Result<()> {
    match find_bad_face(path, false) {
        Some((line, msg)) => Err(Error::scene(
            path,
            Some(line),
            format!("malformed OBJ: {msg}"),
        )),
        None => Ok(()),
    }
}

enum MtlFailure {
    /// The MTL cannot be read: the scene falls back to grey diffuse, with a warning.
    Open,
    /// A line tobj would refuse or panic on: an error naming the MTL and the line.
    Malformed(Error),
}

/// Reads an MTL file line by line before tobj parses it: a colour with one number (the MTL
/// spec's grey) is widened to three, and lines tobj would refuse or panic on (a colour with two
/// numbers or none, a spectral or CIE XYZ colour, a scalar or map without its value, `newmtl`
/// without a name) are errors naming the line.
fn load_mtl_checked(path: &Path) -> std::result::Result<tobj::MTLLoadResult, MtlFailure> {
    let text = std::fs::read(path).map_err(|_| MtlFailure::Open)?;
    let text = String::from_utf8_lossy(text.strip_prefix(UTF8_BOM).unwrap_or(&text));
    let bad = |line: usize, msg: String| {
        MtlFailure::Malformed(Error::scene(
            path,
            Some(line as u32 + 1),
            format!("malformed MTL: {msg}"),
        ))
    };
    let mut out = String::with_capacity(text.len() + 64);
    for (i, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        let key = words.next().unwrap_or("");
        let rest: Vec<&str> = words.collect();
        match key {
            "Ka" | "Kd" | "Ks" | "Ke" => {
                // Words after three numbers (a trailing comment) are ignored, as tobj does; one
                // number may be followed only by a comment.
                let nums = rest.iter().map_while(|w| w.parse::<f32>().ok()).count();
                let grey = nums == 1 && rest.get(1).is_none_or(|w| w.starts_with('#'));
                if grey {
                    out.push_str(&format!("{key} {0} {0} {0}\n", rest[0]));
                    continue;
                }
                if nums < 3 {
                    return Err(bad(
                        i,
                        format!(
                            "`{key}` needs one number (grey) or three (r g b); \
                             spectral and xyz colours are not supported, got `{}`",
                            rest.join(" ")
                        ),
                    ));
                }
            }
            "d" if rest.first() == Some(&"-halo") && rest.len() > 1 => {
                // The spec's `d -halo factor` (dissolve by facing), read as a plain `d factor`.
                out.push_str(&format!("d {}\n", rest[1]));
                continue;
            }
            "illum" if rest.first().and_then(|w| w.parse::<u8>().ok()).is_none() => {
                return Err(bad(
                    i,
                    format!(
                        "`illum` needs a model number 0…10, got `{}`",
                        rest.join(" ")
                    ),
                ));
            }
            "Ns" | "Ni" | "d" | "Tr"
                if rest.first().and_then(|w| w.parse::<f32>().ok()).is_none() =>
            {
                return Err(bad(
                    i,
                    format!("`{key}` needs a number, got `{}`", rest.join(" ")),
                ));
            }
            "newmtl" if rest.is_empty() => return Err(bad(i, "`newmtl` without a name".into())),
            k if (k.starts_with("map_") || k == "bump") && rest.is_empty() => {
                return Err(bad(i, format!("`{key}` without a file name")));
            }
            _ => {}
        }
        out.push_str(line);
        out.push('\n');
    }
    Ok(tobj::load_mtl_buf(&mut out.as_bytes()))
}

/// Finds the first vertex-data line (`v`, `vt`, `vn`) with too few numbers or a word that is not
/// a number, the first `v` or `vt` with a value that is not finite, and the first `usemtl`
/// without a name: tobj names neither the line nor, for NaN and infinity, the fault. (A normal
/// that is not finite is a fault only where a face with an area uses it: see
/// [`non_finite_normal_line`].)
fn find_bad_vertex_line(path: &Path) -> Option<(u32, String)> {
    // The first `v` line's number, and whether it carries a colour (tobj wants all or none).
    let mut coloured: Option<(usize, bool)> = None;
    for (i, line) in numbered_lines(path)? {
        let mut w = line.split_whitespace();
        let key = w.next().unwrap_or("");
        let need = match key {
            "v" => 3,
            // tobj reads two texture coordinates (OBJ lets `v` default to 0).
            "vt" => 2,
            "vn" => 3,
            "usemtl" if w.clone().next().is_none() => {
                return Some((i as u32 + 1, "`usemtl` without a material name".into()));
            }
            _ => continue,
        };
        let words: Vec<&str> = w.collect();
        let values: Vec<Option<f32>> = words.iter().map(|x| x.parse().ok()).collect();
        let colour = key == "v" && values.len() == 6;
        let fault = if values.len() < need {
            Some(format!("`{key}` needs {need} numbers"))
        } else if key == "v" && (values.len() == 5 || values.len() > 6) {
            Some(format!(
                "`v` has {} numbers; it takes 3 (x y z), 4 (x y z w) or 6 (x y z r g b)",
                values.len()
            ))
        } else if key == "v"
            && let (at, c) = *coloured.get_or_insert((i + 1, colour))
            && c != colour
        {
            Some(format!(
                "`v` lines with and without a colour are mixed (line {at} {})",
                if c {
                    "has a colour, this one none"
                } else {
                    "has no colour, this one has"
                }
            ))
        } else if values.iter().take(need).any(|v| v.is_none()) {
            Some(format!("`{key}` has a word that is not a number"))
        } else if key != "vn" && values.iter().flatten().any(|v| !v.is_finite()) {
            Some(format!("`{key}` has a value that is not finite"))
        } else {
            None
        };
        if let Some(f) = fault {
            return Some((i as u32 + 1, format!("{f}: `{}`", line.trim())));
        }
    }
    None
}

/// The line of `newmtl name` in an MTL file, so that a material's errors can name their place.
fn newmtl_line(mtl_file: &Path, name: &str) -> Option<u32> {
    numbered_lines(mtl_file)?
        .find(|(_, l)| keyed_value(l, "newmtl") == Some(name))
        .map(|(i, _)| i as u32 + 1)
}

/// The line of statement `key` in material `name` of the MTL (its last, as the last wins), or
/// else the material's `newmtl` line.
fn mtl_key_line(mtl_file: &Path, name: &str, key: &str) -> Option<u32> {
    let mut inside = false;
    let mut found = None;
    for (i, l) in numbered_lines(mtl_file)? {
        if let Some(n) = keyed_value(&l, "newmtl") {
            inside = n == name;
        } else if inside && keyed_value(&l, key).is_some() {
            found = Some(i as u32 + 1);
        }
    }
    found.or_else(|| newmtl_line(mtl_file, name))
}

/// The first `usemtl` naming a material the MTL does not define (tobj leaves such faces without
/// a material), with its line.
fn unknown_usemtl(path: &Path, materials: &[tobj::Material]) -> Option<(u32, String)> {
    numbered_lines(path)?.find_map(|(i, line)| {
        let name = keyed_value(&line, "usemtl")?;
        (!name.is_empty() && !materials.iter().any(|m| m.name == name))
            .then(|| (i as u32 + 1, name.to_string()))
    })
}

/// The rest of `line` after the keyword `key` (a whole word), trimmed, as tobj reads names.
fn keyed_value<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    let rest = line.trim().strip_prefix(key)?;
    (rest.is_empty() || rest.starts_with(char::is_whitespace)).then(|| rest.trim())
}

/// Refuses loaded vertex data that is not finite (tobj parses `nan` and `inf` as numbers: a NaN
/// texture coordinate blackened a whole textured floor), naming the line. Normals only count
/// where a face with an area uses them: C's printf writes `vn nan nan nan` for the normal of a
/// degenerate face, and such a face is dropped later, with a warning.
fn reject_non_finite(path: &Path, models: &[tobj::Model]) -> Result<()> {
    let finite = models.iter().all(|m| {
        let mesh = &m.mesh;
        [&mesh.positions, &mesh.texcoords]
            .iter()
            .all(|v| v.iter().all(|x| x.is_finite()))
    });
    if !finite {
        let (line, msg) = find_bad_vertex_line(path)
            .map(|(l, m)| (Some(l), m))
            .unwrap_or((None, "vertex data that is not finite".into()));
        return Err(Error::scene(path, line, format!("malformed OBJ: {msg}")));
    }
    if let Some(normal) = models
        .iter()
        .find_map(|m| non_finite_normal_of_a_face(&m.mesh))
    {
        let (line, text) = non_finite_normal_line(path, normal).unzip();
        let text = text.map_or(String::new(), |t| format!(": `{t}`"));
        return Err(Error::scene(
            path,
            line,
            format!("malformed OBJ: a face with an area has a normal that is not finite{text}"),
        ));
    }
    Ok(())
}

/// The first normal that is not finite at a corner of a face with an area (as
/// [`Scene::add_mesh`] keeps faces).
fn non_finite_normal_of_a_face(mesh: &tobj::Mesh) -> Option<[f32; 3]> {
    let at = |v: &[f32], i: u32| -> Option<Vec3> {
        let i = i as usize * 3;
        Some(Vec3::new(*v.get(i)?, *v.get(i + 1)?, *v.get(i + 2)?))
    };
    mesh.indices.chunks_exact(3).find_map(|face| {
        let [a, b, c] = [face[0], face[1], face[2]].map(|i| at(&mesh.positions, i));
        let area2 = (b? - a?).cross(c? - a?).length();
        if !(area2 > 0.0 && area2.is_finite()) {
            return None;
        }
        face.iter()
            .filter_map(|&i| at(&mesh.normals, i))
            .find(|n| !n.is_finite())
            .map(|n| n.to_array())
    })
}

/// The line and text of the first `vn` with `normal`'s values (NaN matching NaN), or else of
/// the first `vn` that is not finite: tobj keeps no line of the normals it read.
fn non_finite_normal_line(path: &Path, normal: [f32; 3]) -> Option<(u32, String)> {
    let same = |a: f32, b: f32| a == b || (a.is_nan() && b.is_nan());
    let mut first_non_finite = None;
    for (i, line) in numbered_lines(path)? {
        let mut words = line.split_whitespace();
        if words.next() != Some("vn") {
            continue;
        }
        let values: Vec<f32> = words.take(3).filter_map(|w| w.parse().ok()).collect();
        if values.iter().all(|v| v.is_finite()) {
            continue;
        }
        let found = (i as u32 + 1, line.trim().to_string());
        if values.len() == 3 && values.iter().zip(normal).all(|(&a, b)| same(a, b)) {
            return Some(found);
        }
        first_non_finite.get_or_insert(found);
    }
    first_non_finite
}

fn tobj_error(path: &Path, e: tobj::LoadError) -> Error {
    if e == tobj::LoadError::OpenFileFailed {
        return Error::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "cannot open OBJ file"),
        );
    }
    // Forward references are faults only where tobj says an index is out of bounds: within a
    // group, it reads them.
    use tobj::LoadError::{FaceNormalOutOfBounds, FaceTexCoordOutOfBounds, FaceVertexOutOfBounds};
    let forward_refs = matches!(
        e,
        FaceVertexOutOfBounds | FaceTexCoordOutOfBounds | FaceNormalOutOfBounds
    );
    // The earlier of the two faults is the one tobj stopped at.
    let first = match (
        find_bad_face(path, forward_refs),
        find_bad_vertex_line(path),
    ) {
        (Some(f), Some(v)) => Some(if v.0 < f.0 { v } else { f }),
        (f, v) => f.or(v),
    };
    if let Some((line, msg)) = first {
        return Error::scene(path, Some(line), format!("malformed OBJ: {msg}"));
    }
    Error::scene(path, None, format!("malformed OBJ: {e}"))
}

/// Converts one tobj model into a [`MeshData`]; corners with out-of-range indices drop their face.
fn model_mesh(m: &tobj::Mesh) -> (MeshData, usize) {
    let nv = m.positions.len() / 3;
    let positions: Vec<Vec3> = m
        .positions
        .chunks_exact(3)
        .map(|c| Vec3::new(c[0], c[1], c[2]))
        .collect();
    let normals: Vec<Vec3> = if m.normals.len() == nv * 3 {
        m.normals
            .chunks_exact(3)
            .map(|c| Vec3::new(c[0], c[1], c[2]))
            .collect()
    } else {
        vec![]
    };
    let uvs: Vec<Vec2> = if m.texcoords.len() == nv * 2 {
        m.texcoords
            .chunks_exact(2)
            .map(|c| Vec2::new(c[0], c[1]))
            .collect()
    } else {
        vec![]
    };
    let mut dropped = 0;
    let indices = m
        .indices
        .chunks_exact(3)
        .filter_map(|c| {
            if c.iter().all(|&i| (i as usize) < nv) {
                Some([c[0], c[1], c[2]])
            } else {
                dropped += 1;
                None
            }
        })
        .collect();
    (
        MeshData {
            positions,
            normals,
            uvs,
            indices,
        },
        dropped,
    )
}

/// Reads an OBJ file as one mesh (all groups and objects together), as Mitsuba's `obj` shape does.
pub fn load_mesh(path: &Path) -> Result<MeshData> {
    if !path.is_file() {
        return Err(Error::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "mesh file not found"),
        ));
    }
    // The MTL is not wanted here: load from a reader with a material loader that finds nothing.
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut reader = LossyLines::new(file);
    let (models, _) = tobj::load_obj_buf(&mut reader, &tobj_options(), |_| {
        Err(tobj::LoadError::OpenFileFailed)
    })
    .map_err(|e| tobj_error(path, e))?;
    reject_bad_faces(path)?;
    reject_non_finite(path, &models)?;
    let mut mesh = MeshData::default();
    let mut dropped = 0;
    for m in &models {
        let (md, d) = model_mesh(&m.mesh);
        dropped += d;
        mesh.append(md);
    }
    if dropped > 0 {
        return Err(Error::scene(
            path,
            find_bad_face(path, true).map(|(l, _)| l),
            format!("malformed OBJ: {dropped} faces refer to missing vertices"),
        ));
    }
    Ok(mesh)
}

/// Mitsuba-ish IOR from MTL `Ni` (1 means "not set" for most exporters).
fn mtl_ior(ni: Option<f32>) -> f32 {
    match ni {
        Some(n) if n > 1.0 && n.is_finite() => n,
        _ => 1.5,
    }
}

/// Phong exponent → microfacet roughness (Beckmann's relation α = √(2 / (n + 2))).
pub fn alpha_from_ns(ns: f32) -> f32 {
    (2.0 / (ns.max(0.0) + 2.0)).sqrt().clamp(1e-3, 1.0)
}

struct MtlOut {
    material: Material,
    emission: Option<Rgb>,
    warnings: Vec<String>,
}

/// An MTL colour (`Kd`, `Ks`, `Ke`): NaN, infinite or negative values are an error naming the
/// file, the material and the key, not a colour quietly dropped (a dropped `Ke` turned a lamp into
/// a white background).
fn mtl_colour(
    value: Option<[f32; 3]>,
    key: &str,
    m: &tobj::Material,
    mtl_file: &Path,
) -> Result<Option<Rgb>> {
    let Some(c) = value.map(Rgb::from_array) else {
        return Ok(None);
    };
    if !c.is_finite() || c.min_element() < 0.0 {
        return Err(Error::scene(
            mtl_file,
            mtl_key_line(mtl_file, &m.name, key),
            format!(
                "material '{}': {key} {} {} {} must be finite and not negative",
                m.name, c.x, c.y, c.z
            ),
        ));
    }
    Ok(Some(c))
}

/// The PBR extension of MTL as Blender writes it (`Pr` roughness, `Pm` metallic, `Pc`/`Pcr`
/// its coat, `Ps` sheen, `aniso`), where the material has `Pr` or `Pm`.
struct MtlPbr {
    roughness: f32,
    metallic: f32,
    /// The clear coat's weight and GGX α.
    coat: Option<(f32, f32)>,
}

/// Reads the PBR keys: `Pr`, `Pm` and `Pcr` lie in 0…1, `Pc` in 0…4, since Blender writes four
/// times its Coat Weight there (and reads it back so); sheen and anisotropy are warned of.
fn mtl_pbr(
    m: &tobj::Material,
    mtl_file: &Path,
    warnings: &mut Vec<String>,
    at: &dyn Fn() -> String,
) -> Result<Option<MtlPbr>> {
    let number = |key: &str, max: f32| -> Result<Option<f32>> {
        let Some(v) = m.unknown_param.get(key) else {
            return Ok(None);
        };
        match v.split_whitespace().next().map(str::parse::<f32>) {
            Some(Ok(x)) if (0.0..=max).contains(&x) => Ok(Some(x)),
            _ => Err(Error::scene(
                mtl_file,
                mtl_key_line(mtl_file, &m.name, key),
                format!(
                    "material '{}': {key} {v} must be a number in 0…{max}",
                    m.name
                ),
            )),
        }
    };
    let (pr, pm) = (number("Pr", 1.0)?, number("Pm", 1.0)?);
    let mapped = ["map_Pr", "map_Pm"]
        .iter()
        .any(|k| m.unknown_param.contains_key(*k));
    if pr.is_none() && pm.is_none() && !mapped {
        return Ok(None);
    }
    let coat = number("Pc", 4.0)?
        .filter(|&c| c > 0.0)
        .map(|c| (c / 4.0, number("Pcr", 1.0)));
    let coat = match coat {
        Some((weight, rough)) => Some((weight, (rough?.unwrap_or(0.0).powi(2)).max(1e-3))),
        None => None,
    };
    for key in ["Ps", "aniso", "map_Pc", "map_Pcr", "map_Ps"] {
        let set = match key {
            "Ps" | "aniso" => number(key, f32::MAX)?.is_some_and(|x| x > 0.0),
            _ => m.unknown_param.contains_key(key),
        };
        if set {
            warnings.push(format!(
                "{}: material '{}': {key} is not rendered",
                at(),
                m.name
            ));
        }
    }
    Ok(Some(MtlPbr {
        roughness: pr.unwrap_or(0.5),
        metallic: pm.unwrap_or(0.0),
        coat,
    }))
}

/// A tangent-space normal map is bluish with red and green about ½ on average; a height map
/// is grey.
fn looks_like_normal_map(im: &Image) -> bool {
    let m = im.mean();
    m.z > 0.6 && (m.x - 0.5).abs() < 0.15 && (m.y - 0.5).abs() < 0.15 && m.z - m.x.max(m.y) > 0.2
}

/// A texture statement's file name and its `-bm` multiplier (1 when absent); the other options
/// (`-clamp on`, `-o u v w`, …) are skipped with their arguments.
fn map_options(spec: &str) -> (String, f32) {
    let words: Vec<&str> = spec.split_whitespace().collect();
    let mut bm = 1.0;
    let mut i = 0;
    while i + 1 < words.len() && words[i].starts_with('-') {
        let option = words[i];
        i += 1;
        // `-o`, `-s` and `-t` take one to three numbers, `-mm` two, every other option one.
        let (min, max) = match option {
            "-o" | "-s" | "-t" => (1, 3),
            "-mm" => (2, 2),
            _ => (1, 1),
        };
        if option == "-bm" {
            bm = words[i].parse().unwrap_or(1.0);
        }
        let mut taken = 0;
        while taken < max && i + 1 < words.len() && (taken < min || words[i].parse::<f32>().is_ok())
        {
            i += 1;
            taken += 1;
        }
    }
    (words[i.min(words.len())..].join(" "), bm)
}

fn convert_mtl(
    m: &tobj::Material,
    dir: &Path,
    images: &mut Vec<std::sync::Arc<Image>>,
    image_ids: &mut HashMap<(PathBuf, bool), u32>,
    mtl_file: &Path,
) -> Result<MtlOut> {
    let kd = mtl_colour(m.diffuse, "Kd", m, mtl_file)?.unwrap_or(Rgb::splat(0.8));
    let ks = mtl_colour(m.specular, "Ks", m, mtl_file)?.unwrap_or(Rgb::ZERO);
    let ke = mtl_colour(m.emissive, "Ke", m, mtl_file)?.unwrap_or(Rgb::ZERO);
    let illum = m.illumination_model.unwrap_or(2);
    let mut warnings = vec![];
    let at = || {
        format!(
            "{}:{}",
            mtl_file.display(),
            newmtl_line(mtl_file, &m.name).unwrap_or(0)
        )
    };
    let tr_given = m
        .unknown_param
        .get("Tr")
        .and_then(|v| v.split_whitespace().next()?.parse::<f32>().ok());
    for (key, value, fraction) in [
        ("Ni", m.optical_density, false),
        ("Ns", m.shininess, false),
        ("d", m.dissolve, true),
        ("Tr", tr_given, true),
    ] {
        // `Ni` 0…1 means "not set" to most exporters (see `mtl_ior`); below 0 it means nothing.
        let bad = match value {
            Some(v) if !v.is_finite() || v < 0.0 => Some("must be finite and not negative"),
            Some(v) if fraction && v > 1.0 => Some("must lie in 0…1"),
            _ => None,
        };
        if let Some(why) = bad {
            return Err(Error::scene(
                mtl_file,
                mtl_key_line(mtl_file, &m.name, key),
                format!(
                    "material '{}': {key} {} {why}",
                    m.name,
                    value.unwrap_or_default(),
                ),
            ));
        }
    }
    // `Tr` is transparency, 1 − d, by the spec; `d` wins where both are given. MeshLab and
    // 3ds Max write it as opacity: `Tr 1` alone there means opaque, and read by the spec it would
    // cut the whole material away.
    let tr = if m.dissolve.is_none() && tr_given.is_some_and(|t| t >= 0.999) {
        warnings.push(format!(
            "{}: material '{}': `Tr 1` without `d` read as opacity (MeshLab, 3ds Max), not as \
             the spec's transparency",
            at(),
            m.name
        ));
        Some(0.0)
    } else {
        tr_given
    };
    let d = m.dissolve.or(tr.map(|t| 1.0 - t)).unwrap_or(1.0);
    // The image store passed in at each call, so that `images` can be read between loads.
    let mut image = |images: &mut Vec<std::sync::Arc<Image>>,
                     key: &str,
                     name: &str,
                     cs: ColorSpace|
     -> Result<u32> {
        let p = dir.join(name.replace('\\', "/"));
        let k = (p, cs == ColorSpace::Srgb);
        if let Some(&id) = image_ids.get(&k) {
            return Ok(id);
        }
        let img = Image::load(&k.0, cs).map_err(|e| {
            Error::scene(
                mtl_file,
                mtl_key_line(mtl_file, &m.name, key),
                format!("material '{}': {key}: {e}", m.name),
            )
        })?;
        images.push(img.into());
        let id = images.len() as u32 - 1;
        image_ids.insert(k, id);
        Ok(id)
    };
    let diffuse = match &m.diffuse_texture {
        Some(spec) => {
            let (name, _) = map_options(spec);
            let id = image(images, "map_Kd", &name, ColorSpace::Srgb)?;
            // MTL multiplies map_Kd by Kd only in some exporters; most (Blender, assimp) write Kd
            // as a preview colour, so the map alone is the albedo.
            Tex::Image {
                id,
                scale: Rgb::ONE,
            }
        }
        None => Tex::Const(kd),
    };
    // A dissolved material with an IOR is glass; only an explicit `d` says so (`Tr` is read
    // both ways by exporters).
    let glass = matches!(illum, 4 | 6 | 7)
        || (m.dissolve.is_some_and(|d| d < 1.0) && m.optical_density.unwrap_or(1.0) > 1.0);
    // `map_d`: a cut-out mask, its alpha channel where it has one, else its values (raw: a
    // mask is data, not colour), times `d`.
    let dissolve_map = match &m.dissolve_texture {
        Some(spec) if !glass => {
            let (name, _) = map_options(spec);
            Some((image(images, "map_d", &name, ColorSpace::Linear)?, name))
        }
        _ => None,
    };
    let mut opacity = None;
    let bsdf = if glass {
        Bsdf::Dielectric {
            eta: mtl_ior(m.optical_density),
            alpha: 0.0,
            reflect: Rgb::ONE,
            transmit: Rgb::ONE,
            distribution: Microfacet::Ggx,
        }
    } else {
        if d < 1.0 {
            opacity = Some(Tex::Const(Rgb::splat(d.clamp(0.0, 1.0))));
        }
        if let Some(pbr) = mtl_pbr(m, mtl_file, &mut warnings, &at)? {
            // A map replaces its factor (Blender writes the socket's unlinked value beside it),
            // reduced to the mean of `power` of its texels (roughness: α = r², as glTF's).
            let mut mean_of = |images: &mut Vec<std::sync::Arc<Image>>,
                               key: &str,
                               power: i32|
             -> Result<Option<f32>> {
                let Some(spec) = m.unknown_param.get(key) else {
                    return Ok(None);
                };
                let (name, _) = map_options(spec);
                let id = image(images, key, &name, ColorSpace::Linear)?;
                warnings.push(format!(
                    "{}: material '{}': {key} is reduced to its mean",
                    at(),
                    m.name
                ));
                let texels = &images[id as usize].rgb;
                let sum: f32 = texels.iter().map(|c| c.x.clamp(0.0, 1.0).powi(power)).sum();
                Ok(Some(sum / texels.len().max(1) as f32))
            };
            let alpha = mean_of(images, "map_Pr", 2)?.unwrap_or(pbr.roughness * pbr.roughness);
            let metallic = mean_of(images, "map_Pm", 1)?.unwrap_or(pbr.metallic);
            let base_mean = match &diffuse {
                Tex::Image { id, .. } => images[*id as usize].mean(),
                _ => kd,
            };
            // Blender writes its Specular IOR Level as Ks: ½ leaves F0 to the IOR (glTF's 1).
            let level = if m.specular.is_some() {
                2.0 * avg(ks)
            } else {
                1.0
            };
            if level > 1.0 {
                warnings.push(format!(
                    "{}: material '{}': Ks {ks} (specular level) above 0.5 is taken as 0.5",
                    at(),
                    m.name
                ));
            }
            let surface = MetallicRoughness {
                base: diffuse,
                base_mean,
                metallic: metallic.clamp(0.0, 1.0),
                metal_weight: None,
                alpha: alpha.max(1e-3),
                smooth_glass: false,
                eta: mtl_ior(m.optical_density),
                specular: Rgb::splat(level.min(1.0)),
                coating: Coating::AlbedoScaled,
                transmission: 0.0,
                transmit_tint: Rgb::ONE,
                multiscatter: true,
            }
            .bsdf();
            surface.with_clear_coat(pbr.coat)
        } else if ks.max_element() > 0.0 && illum >= 2 {
            // The coat dims the base by what it reflects: a weight above 1 would take more.
            if ks.max_element() > 1.0 {
                warnings.push(format!(
                    "{}: material '{}': Ks {ks} above 1 is clamped to 1",
                    at(),
                    m.name
                ));
            }
            Bsdf::Plastic {
                diffuse,
                specular: ks.min(Rgb::ONE),
                eta: 1.5,
                alpha: alpha_from_ns(m.shininess.unwrap_or(0.0)),
                nonlinear: false,
                distribution: Microfacet::Beckmann,
                coating: Coating::AlbedoScaled,
            }
        } else {
            Bsdf::Diffuse {
                reflectance: diffuse,
            }
        }
    };
    // `norm` is a tangent-space normal map; `bump` / `map_Bump` a height map scaled by `-bm`.
    let normal_detail = match (m.unknown_param.get("norm"), &m.normal_texture) {
        (Some(spec), _) => {
            let (file, _) = map_options(spec);
            Some(NormalDetail::NormalMap {
                image: image(images, "norm", &file, ColorSpace::Linear)?,
                scale: 1.0,
            })
        }
        (None, Some(spec)) => {
            let (file, bm) = map_options(spec);
            let id = image(images, "bump", &file, ColorSpace::Linear)?;
            // Blender writes its normal maps as `map_Bump` (and reads them back so); older
            // exporters wrote grey height maps there.
            Some(if looks_like_normal_map(&images[id as usize]) {
                NormalDetail::NormalMap {
                    image: id,
                    scale: bm,
                }
            } else {
                NormalDetail::Bump {
                    image: id,
                    scale: bm,
                    in_texels: true,
                }
            })
        }
        (None, None) => None,
    };
    if let Some((id, name)) = dissolve_map {
        let same_as_colour = m
            .diffuse_texture
            .as_ref()
            .is_some_and(|t| map_options(t).0 == name);
        if images[id as usize].alpha.is_some() {
            // The alpha channel is the mask (exporters point `map_d` at the colour texture's
            // RGBA file); a `d` below 1 on top of it is not kept.
            if d < 1.0 {
                warnings.push(format!(
                    "{}: material '{}': d {d} is ignored where map_d's alpha channel masks it",
                    at(),
                    m.name
                ));
            }
            opacity = Some(Tex::Alpha { id, cutoff: None });
        } else if same_as_colour {
            warnings.push(format!(
                "{}: material '{}': map_d names the colour texture {name}, which has no alpha \
                 channel; it is not used as a mask",
                at(),
                m.name
            ));
        } else {
            opacity = Some(Tex::Image {
                id,
                scale: Rgb::splat(d),
            });
        }
    }
    Ok(MtlOut {
        material: Material {
            name: m.name.clone(),
            // OBJ has no notion of sides, and its exporters do not orient faces consistently
            // (MNRT's closed rooms face outwards): opaque surfaces look the same from both sides,
            // as in Blender. Glass keeps its inside for refraction.
            two_sided: !glass,
            bsdf,
            opacity,
            normal_detail,
        },
        emission: (ke.max_element() > 0.0).then_some(ke),
        warnings,
    })
}

/// The material library an OBJ file names (`mtllib`), for messages: tobj does not say which file
/// it failed to open.
fn mtllib(path: &Path) -> Option<String> {
    numbered_lines(path)?.find_map(|(_, l)| {
        l.trim()
            .strip_prefix("mtllib ")
            .map(|n| n.trim().to_string())
    })
}

/// Loads a standalone OBJ (+MTL) scene: MTL materials, emissive (`Ke`) materials become area
/// lights, camera from `opts` or framed on the bounds, and a white background when nothing emits.
pub fn load_standalone(path: &Path, opts: &LoadOptions) -> Result<Scene> {
    let dir = path.parent().unwrap_or(Path::new(".")).to_path_buf();
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut reader = LossyLines::new(file);
    // tobj panics on a colour line without three numbers: our loader checks the MTL first and
    // keeps the error, with its line, for after the load.
    let mtl_error = std::cell::RefCell::new(None);
    let loaded = tobj::load_obj_buf(&mut reader, &tobj_options(), |name| match load_mtl_checked(
        &dir.join(name),
    ) {
        Ok(loaded) => loaded,
        Err(MtlFailure::Open) => Err(tobj::LoadError::OpenFileFailed),
        Err(MtlFailure::Malformed(err)) => {
            mtl_error.borrow_mut().get_or_insert(err);
            Err(tobj::LoadError::MaterialParseError)
        }
    });
    if let Some(err) = mtl_error.into_inner() {
        return Err(err);
    }
    let (models, mtl) = loaded.map_err(|e| tobj_error(path, e))?;
    reject_bad_faces(path)?;
    reject_non_finite(path, &models)?;
    let mut scene = Scene::empty(path);
    // Only looked up when an MTL was read or failed: without one, the scan would read the whole
    // OBJ again for nothing.
    let mtl_file = match &mtl {
        Ok(m) if m.is_empty() => None,
        _ => mtllib(path).map(|name| dir.join(name)),
    }
    .unwrap_or_else(|| path.with_extension("mtl"));
    let materials = match mtl {
        Ok(m) => m,
        Err(e) => {
            scene.warnings.push(format!(
                "{}: no usable MTL ({}: {e}); all surfaces are grey diffuse",
                path.display(),
                mtl_file.display()
            ));
            vec![]
        }
    };
    let mut image_ids = HashMap::new();
    let mut converted: Vec<Option<(u32, Option<Rgb>)>> = vec![None; materials.len()];
    let mut default_mat: Option<u32> = None;
    let mut dropped = 0;
    for model in &models {
        let mat = match model.mesh.material_id.filter(|&i| i < materials.len()) {
            Some(i) => match converted[i] {
                Some(c) => c,
                None => {
                    let out = convert_mtl(
                        &materials[i],
                        &dir,
                        &mut scene.images,
                        &mut image_ids,
                        &mtl_file,
                    )?;
                    scene.materials.push(out.material);
                    scene.warnings.extend(out.warnings);
                    let c = (scene.materials.len() as u32 - 1, out.emission);
                    converted[i] = Some(c);
                    c
                }
            },
            None => {
                let id = *default_mat.get_or_insert_with(|| {
                    // Only against an MTL that was read: a missing one has its own warning.
                    let named = (!materials.is_empty())
                        .then(|| unknown_usemtl(path, &materials))
                        .flatten();
                    if let Some((line, name)) = named {
                        scene.warnings.push(format!(
                            "{}:{line}: `usemtl {name}` names no material of {}; such \
                             surfaces are grey diffuse",
                            path.display(),
                            mtl_file.display()
                        ));
                    }
                    // Two-sided like the MTL's opaque materials (see `convert_mtl`): OBJ has
                    // no notion of sides.
                    let mut grey = Material::diffuse("default", Rgb::splat(0.8));
                    grey.two_sided = true;
                    scene.materials.push(grey);
                    scene.materials.len() as u32 - 1
                });
                (id, None)
            }
        };
        let (mut mesh, d) = model_mesh(&model.mesh);
        dropped += d;
        if mesh.normals.is_empty() {
            mesh.normals = compute_vertex_normals(&mesh.positions, &mesh.indices);
        }
        let first = scene.triangles.len();
        let normal_mapped = matches!(
            scene.materials[mat.0 as usize].normal_detail,
            Some(NormalDetail::NormalMap { .. })
        );
        // Degenerate triangles are counted in `scene.degenerate`.
        if normal_mapped && mesh.uvs.len() == mesh.positions.len() {
            // Blender bakes normal maps in MikkTSpace, and its OBJ export names them in `norm`
            // or `map_Bump`.
            let t = mikktspace(&mesh.positions, &mesh.normals, &mesh.uvs, &mesh.indices);
            scene.add_tangent_mesh(&t, mat.0);
        } else {
            scene.add_mesh(
                &mesh.positions,
                &mesh.normals,
                &mesh.uvs,
                &mesh.indices,
                mat.0,
                false,
            );
        }
        if let Some(le) = mat.1
            && scene.make_area_lights(first, le, false) == 0
            && !mesh.indices.is_empty()
        {
            let name = &scene.materials[mat.0 as usize].name;
            let w = format!(
                "{}: object '{}' emits (material '{name}' has Ke) but all its {} triangles are \
                 degenerate: it emits nothing",
                path.display(),
                model.name,
                mesh.indices.len()
            );
            scene.warnings.push(w);
            scene.dark_emitters += 1;
        }
    }
    if dropped > 0 {
        return Err(Error::scene(
            path,
            find_bad_face(path, true).map(|(l, _)| l),
            format!("malformed OBJ: {dropped} faces refer to missing vertices"),
        ));
    }
    if scene.degenerate > 0 {
        scene.warnings.push(format!(
            "{}: dropped {} degenerate triangles",
            path.display(),
            scene.degenerate
        ));
    }
    if scene.triangles.is_empty() {
        return Err(Error::scene(path, None, "OBJ file has no faces"));
    }
    if scene.lights.is_empty() && scene.dark_emitters == 0 {
        scene.warnings.push(format!(
            "{}: no emissive material (Ke); lighting with a constant white background",
            path.display()
        ));
        scene.lights.push(Light::Constant { radiance: Rgb::ONE });
    }
    scene.camera = frame_camera(&scene, opts);
    Ok(scene)
}

/// The camera for formats without one: from `camera_from` / `camera_to` / `fov` where given, else
/// looking at the bounding box centre from the front-right-above so the bounding sphere fits.
pub fn frame_camera(scene: &Scene, opts: &LoadOptions) -> Camera {
    // The command line's range (0…180°, exclusive), so that the framing and `--fov` agree.
    let fov = opts.fov.unwrap_or(45.0);
    let (c, r) = scene.bounding_sphere();
    let target = opts.camera_to.unwrap_or(c);
    let from = opts.camera_from.unwrap_or_else(|| {
        let dir = Vec3::new(0.35, 0.3, 1.0).normalize();
        target + dir * (r / (0.5 * fov.to_radians()).sin())
    });
    let up = if (target - from).normalize_or_zero().cross(Vec3::Y).length() < 1e-3 {
        Vec3::Z
    } else {
        Vec3::Y
    };
    let dist = (target - from).length().max(1e-4);
    Camera {
        to_world: Camera::look_at(from, target, up),
        projection: Projection::Perspective {
            fov,
            fov_axis: FovAxis::Smaller,
        },
        near_clip: (dist * 1e-4).max(1e-5),
        far_clip: (dist + 4.0 * r) * 2.0,
        aperture_radius: 0.0,
        focus_distance: dist,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn map_options_find_the_file_and_the_bump_multiplier() {
        use super::map_options;
        assert_eq!(map_options("wall.jpg"), ("wall.jpg".into(), 1.0));
        assert_eq!(
            map_options("-bm 0.25 wall bump.png"),
            ("wall bump.png".into(), 0.25)
        );
        assert_eq!(
            map_options("-clamp on -o 0.5 0.5 -bm 2 -imfchan l h.tga"),
            ("h.tga".into(), 2.0)
        );
        assert_eq!(map_options("-s 2 2 1 -mm 0 1 n.png"), ("n.png".into(), 1.0));
    }
}
