//! Per-vertex tangent frames for normal maps. Normal maps baked by Blender, Substance and most
//! other tools are expressed in the MikkTSpace frame, which glTF also prescribes where a mesh
//! brings no `TANGENT` attribute. A frame per triangle (from its UV derivatives) agrees with it
//! on flat, evenly mapped surfaces only: across the edges of a curved low-poly mesh it jumps, and
//! a baked map then shows the facets it was baked to hide.

use crate::math::{Vec2, Vec3, Vec4};
use bevy_mikktspace::{Geometry, TangentSpace, generate_tangents};
use std::collections::HashMap;

/// An indexed triangle mesh with a tangent per vertex: xyz along +u, w = ±1 such that
/// `w · (n × t)` runs along +v (our v, which points up the image).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TangentMesh {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub uvs: Vec<Vec2>,
    pub tangents: Vec<Vec4>,
    pub tris: Vec<[u32; 3]>,
}

struct Input<'a> {
    positions: &'a [Vec3],
    normals: &'a [Vec3],
    uvs: &'a [Vec2],
    tris: &'a [[u32; 3]],
    /// Per face and corner; zero where MikkTSpace gives none (a degenerate face alone).
    out: Vec<[Vec4; 3]>,
}

impl Geometry for Input<'_> {
    fn num_faces(&self) -> usize {
        self.tris.len()
    }
    fn num_vertices_of_face(&self, _face: usize) -> usize {
        3
    }
    fn position(&self, face: usize, vert: usize) -> [f32; 3] {
        self.positions[self.tris[face][vert] as usize].to_array()
    }
    fn normal(&self, face: usize, vert: usize) -> [f32; 3] {
        self.normals[self.tris[face][vert] as usize].to_array()
    }
    fn tex_coord(&self, face: usize, vert: usize) -> [f32; 2] {
        self.uvs[self.tris[face][vert] as usize].to_array()
    }
    fn set_tangent(&mut self, t: Option<TangentSpace>, face: usize, vert: usize) {
        self.out[face][vert] = t.map_or(Vec4::ZERO, |t| Vec4::from_array(t.tangent_encoded()));
    }
}

/// MikkTSpace tangents of a mesh whose faces wind counter-clockwise seen from their normals,
/// with UVs in our convention (v up the image, as Blender bakes). MikkTSpace may give one vertex
/// different tangents in different faces (at UV seams, mirrored halves, hard tangent edges): such
/// vertices are split, one copy per tangent. Indices must be in range.
pub fn mikktspace(
    positions: &[Vec3],
    normals: &[Vec3],
    uvs: &[Vec2],
    tris: &[[u32; 3]],
) -> TangentMesh {
    let mut input = Input {
        positions,
        normals,
        uvs,
        tris,
        out: vec![[Vec4::ZERO; 3]; tris.len()],
    };
    // The error type has no variants: generation cannot fail.
    let _ = generate_tangents(&mut input);
    let mut mesh = TangentMesh::default();
    let mut index: HashMap<(u32, [u32; 4]), u32> = HashMap::new();
    for (tri, corners) in tris.iter().zip(&input.out) {
        let mut out = [0u32; 3];
        for k in 0..3 {
            let (v, t) = (tri[k], corners[k]);
            let key = (v, t.to_array().map(f32::to_bits));
            out[k] = *index.entry(key).or_insert_with(|| {
                mesh.positions.push(positions[v as usize]);
                mesh.normals.push(normals[v as usize]);
                mesh.uvs.push(uvs[v as usize]);
                mesh.tangents.push(t);
                (mesh.positions.len() - 1) as u32
            });
        }
        mesh.tris.push(out);
    }
    mesh
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A quad in the xy plane facing +z, u along +x and v along +y: tangent +x, w = +1.
    #[test]
    fn a_plain_quad_gets_u_as_tangent_and_a_positive_sign() {
        let p = [(0., 0.), (1., 0.), (1., 1.), (0., 1.)].map(|(x, y)| Vec3::new(x, y, 0.0));
        let uv = [(0., 0.), (1., 0.), (1., 1.), (0., 1.)].map(|(u, v)| Vec2::new(u, v));
        let m = mikktspace(&p, &[Vec3::Z; 4], &uv, &[[0, 1, 2], [0, 2, 3]]);
        assert_eq!(m.positions.len(), 4, "nothing to split");
        for t in &m.tangents {
            assert!((t.truncate() - Vec3::X).length() < 1e-5, "{t}");
            assert_eq!(t.w, 1.0);
        }
        // Mirrored in u: the tangent follows +u (now −x) and the sign flips.
        let mirrored = uv.map(|t| Vec2::new(1.0 - t.x, t.y));
        let m = mikktspace(&p, &[Vec3::Z; 4], &mirrored, &[[0, 1, 2], [0, 2, 3]]);
        for t in &m.tangents {
            assert!((t.truncate() + Vec3::X).length() < 1e-5, "{t}");
            assert_eq!(t.w, -1.0);
        }
    }

    /// Where two halves of a mesh mirror their UVs, the shared vertices are split.
    #[test]
    fn a_mirror_seam_splits_its_vertices() {
        let p = [(-1., 0.), (0., 0.), (1., 0.), (-1., 1.), (0., 1.), (1., 1.)]
            .map(|(x, y)| Vec3::new(x, y, 0.0));
        let uv = [(1., 0.), (0., 0.), (1., 0.), (1., 1.), (0., 1.), (1., 1.)]
            .map(|(u, v)| Vec2::new(u, v));
        let tris = [[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]];
        let m = mikktspace(&p, &[Vec3::Z; 6], &uv, &tris);
        assert_eq!(m.positions.len(), 8, "the two seam vertices split");
        assert_eq!(m.tris.len(), 4);
        for (tri, orig) in m.tris.iter().zip(&tris) {
            for k in 0..3 {
                assert_eq!(m.positions[tri[k] as usize], p[orig[k] as usize]);
            }
        }
    }
}
