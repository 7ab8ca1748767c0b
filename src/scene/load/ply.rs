//! Stanford PLY meshes (ASCII and binary) via ply-rs-bw, for Mitsuba's `ply` shape: `vertex`
//! elements with x/y/z, optional nx/ny/nz and u/v (or s/t, texture_u/texture_v), and `face`
//! elements with a `vertex_indices` (or `vertex_index`) list; polygons are fanned into triangles.

use super::obj::MeshData;
use crate::error::{Error, Result};
use crate::math::{Vec2, Vec3};
use ply_rs_bw::parser::Parser;
use ply_rs_bw::ply::{DefaultElement, Property};
use std::path::Path;

fn scalar(p: &Property) -> Option<f32> {
    p.to_f32_lossy()
}

fn list(p: &Property) -> Option<Vec<i64>> {
    Some(match p {
        Property::ListChar(v) => v.iter().map(|&x| x as i64).collect(),
        Property::ListUChar(v) => v.iter().map(|&x| x as i64).collect(),
        Property::ListShort(v) => v.iter().map(|&x| x as i64).collect(),
        Property::ListUShort(v) => v.iter().map(|&x| x as i64).collect(),
        Property::ListInt(v) => v.iter().map(|&x| x as i64).collect(),
        Property::ListUInt(v) => v.iter().map(|&x| x as i64).collect(),
        _ => return None,
    })
}

fn get(e: &DefaultElement, names: &[&str]) -> Option<f32> {
    names.iter().find_map(|n| e.get(*n).and_then(scalar))
}

/// The PLY parser's error as a line number and one line of text: its "Line N: " prefix becomes
/// the error's line, and of its nested explanation only the first sentence and the offending
/// text (its first `String: '…'`) are kept.
fn parser_message(text: &str) -> (Option<u32>, String) {
    let (line, rest) = match text.strip_prefix("Line ").and_then(|t| t.split_once(": ")) {
        Some((n, rest)) => match n.parse::<u32>() {
            Ok(n) => (Some(n), rest),
            Err(_) => (None, text),
        },
        None => (None, text),
    };
    let first = rest
        .lines()
        .map(str::trim)
        .find(|l| !l.is_empty())
        .unwrap_or("")
        .trim_end_matches('.');
    // The quoted line ends where a quote ends its line: the text may hold quotes of its own.
    let quoted = rest.split_once("String: '").and_then(|(_, q)| {
        q.split_once("'\n")
            .or_else(|| q.rsplit_once('\''))
            .map(|(q, _)| q.trim())
    });
    let msg = match quoted {
        Some(q) if !q.is_empty() => format!("{first}: '{q}'"),
        _ => first.to_string(),
    };
    (line, msg)
}

pub fn load_mesh(path: &Path) -> Result<MeshData> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut reader = std::io::BufReader::new(file);
    let ply = Parser::<DefaultElement>::new()
        .read_ply(&mut reader)
        .map_err(|e| {
            let (line, msg) = parser_message(&e.to_string());
            Error::scene(path, line, format!("malformed PLY: {msg}"))
        })?;
    let verts = ply
        .payload
        .get("vertex")
        .ok_or_else(|| Error::scene(path, None, "PLY file has no 'vertex' element"))?;
    let mut mesh = MeshData::default();
    let has_n = verts.first().is_some_and(|v| v.contains_key("nx"));
    let has_uv = verts.first().is_some_and(|v| {
        ["u", "s", "texture_u", "texture_s"]
            .iter()
            .any(|k| v.contains_key(*k))
    });
    for (i, v) in verts.iter().enumerate() {
        let p = match (get(v, &["x"]), get(v, &["y"]), get(v, &["z"])) {
            (Some(x), Some(y), Some(z)) => Vec3::new(x, y, z),
            _ => {
                return Err(Error::scene(
                    path,
                    None,
                    format!("PLY vertex {i} lacks x/y/z"),
                ));
            }
        };
        if !p.is_finite() {
            return Err(Error::scene(
                path,
                None,
                format!("PLY vertex {i} has a non-finite position"),
            ));
        }
        mesh.positions.push(p);
        if has_n {
            mesh.normals.push(Vec3::new(
                get(v, &["nx"]).unwrap_or(0.0),
                get(v, &["ny"]).unwrap_or(0.0),
                get(v, &["nz"]).unwrap_or(0.0),
            ));
        }
        if has_uv {
            // PLY texture coordinates follow the OBJ convention (v = 0 at the bottom) as the IR.
            mesh.uvs.push(Vec2::new(
                get(v, &["u", "s", "texture_u", "texture_s"]).unwrap_or(0.0),
                get(v, &["v", "t", "texture_v", "texture_t"]).unwrap_or(0.0),
            ));
        }
    }
    let nv = mesh.positions.len() as i64;
    if let Some(faces) = ply.payload.get("face") {
        for (fi, f) in faces.iter().enumerate() {
            let idx = f
                .get("vertex_indices")
                .or_else(|| f.get("vertex_index"))
                .and_then(list)
                .ok_or_else(|| {
                    Error::scene(
                        path,
                        None,
                        format!("PLY face {fi} has no vertex_indices list"),
                    )
                })?;
            if let Some(&bad) = idx.iter().find(|&&i| i < 0 || i >= nv) {
                return Err(Error::scene(
                    path,
                    None,
                    format!("PLY face {fi} refers to vertex {bad}, but there are {nv}"),
                ));
            }
            for k in 2..idx.len() {
                mesh.indices
                    .push([idx[0] as u32, idx[k - 1] as u32, idx[k] as u32]);
            }
        }
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parser_errors_become_a_line_and_one_line_of_text() {
        let nested = "Line 12: Couldn't read element line.\n\tString: 'foo 1 0\n'\n\tError: Couldn't parse element line.\n\tString: 'foo 1 0\n'\n\tError: error at 1:1: expected one of";
        assert_eq!(
            parser_message(nested),
            (
                Some(12),
                "Couldn't read element line: 'foo 1 0'".to_string()
            )
        );
        let short =
            "Line 10: Unexpected end of file while reading element 'vertex' (expected 3, got 2).";
        assert_eq!(
            parser_message(short),
            (
                Some(10),
                "Unexpected end of file while reading element 'vertex' (expected 3, got 2)"
                    .to_string()
            )
        );
        assert_eq!(
            parser_message("Invalid header"),
            (None, "Invalid header".to_string())
        );
        assert_eq!(
            parser_message("Line 3: \nBad line.\n\tString: 'a 'b' c\n'\n\tError: x"),
            (Some(3), "Bad line: 'a 'b' c'".to_string())
        );
        // A written-out file with a bad vertex line reports that line.
        let dir = std::env::temp_dir().join(format!("microrender-ply-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("bad.ply");
        std::fs::write(
            &file,
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 0 0\nfoo 1 0\n",
        )
        .unwrap();
        let err = load_mesh(&file).expect_err("refused").to_string();
        let _ = std::fs::remove_dir_all(&dir);
        assert!(
            err.contains("bad.ply:10") && err.contains("'foo 1 0'"),
            "{err}"
        );
        assert!(!err.contains('\n'), "{err}");
    }
}
