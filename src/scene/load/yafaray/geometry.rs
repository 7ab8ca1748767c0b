//! Meshes and instances into world-space triangles: quads split, normals from the file or from
//! YafaRay's angle-limited smoothing, texture mappings (`orco`/`global`/`uv` with plain, cube, tube
//! and sphere projections) baked into per-vertex UVs, emissive materials and mesh lights made area
//! lights.

use super::material::{Mapper, Projection, TexCo};
use super::parse::MeshDef;
use super::{Builder, MAX_DEPTH};
use crate::error::Result;
use crate::math::{Mat4, PI, Rgb, Vec2, Vec3};
use std::collections::HashMap;

/// Upper bound on triangles after instancing, so that nested instances (which can double the
/// geometry with every level) cannot exhaust memory: 1 M plus 100 per byte of input, at most 50 M.
pub fn max_triangles(input_bytes: usize) -> usize {
    input_bytes
        .saturating_mul(100)
        .saturating_add(1 << 20)
        .min(50_000_000)
}

/// One triangle of a mesh, after quad splitting: corner vertex and UV indices.
#[derive(Clone, Copy)]
struct Tri {
    v: [u32; 3],
    uv: Option<[u32; 3]>,
    material: u32,
}

/// A mesh checked once: triangles with valid indices, and smoothing normals if asked for.
pub struct Prepared {
    tris: Vec<Tri>,
    /// Per-corner object-space normals (3 per triangle) from `<smooth>`, or empty.
    corner_normals: Vec<Vec3>,
    /// Explicit per-vertex normals are usable.
    vertex_normals: bool,
    has_orco: bool,
}

fn cubemap(p: Vec3, n: Vec3) -> Vec3 {
    let a = n.abs();
    if a.x > a.y && a.x > a.z {
        Vec3::new(p.y, p.z, p.x)
    } else if a.y > a.z {
        Vec3::new(p.x, p.z, p.y)
    } else {
        p
    }
}

fn tubemap(p: Vec3) -> Vec3 {
    let d = p.x * p.x + p.y * p.y;
    if d > 0.0 {
        Vec3::new(-p.x.atan2(p.y) / PI, p.z, 1.0 / d.sqrt())
    } else {
        Vec3::new(0.0, p.z, 0.0)
    }
}

fn spheremap(p: Vec3) -> Vec3 {
    let d = p.length();
    if d > 0.0 {
        let x = if p.x != 0.0 && p.y != 0.0 {
            -p.x.atan2(p.y) / PI
        } else {
            0.0
        };
        Vec3::new(x, 1.0 - 2.0 * ((p.z / d).clamp(-1.0, 1.0).acos() / PI), d)
    } else {
        Vec3::ZERO
    }
}

/// YafaRay's texture-mapper chain for one point, ending in our UV convention (v = 0 at the bottom).
/// `p` is in the mapper's coordinates (already `2·uv − 1` for UV texco), `n` the face normal there.
pub fn map_point(m: &Mapper, p: Vec3, n: Vec3) -> Vec2 {
    let src = [0.0, p.x, p.y, p.z];
    let mut t = Vec3::new(
        src[m.axes[0] as usize],
        src[m.axes[1] as usize],
        src[m.axes[2] as usize],
    );
    t = match m.projection {
        Projection::Plain => t,
        Projection::Cube => cubemap(t, n),
        Projection::Tube => tubemap(t),
        Projection::Sphere => spheremap(t),
    };
    t = t * m.scale + m.offset;
    // The image texture flips y and maps [-1, 1] onto [0, 1] with y from the image's top.
    let mut u = 0.5 * t.x + 0.5;
    let mut v_top = 0.5 - 0.5 * t.y;
    u *= m.repeat[0];
    v_top *= m.repeat[1];
    u = m.crop[0] + u * (m.crop[2] - m.crop[0]);
    v_top = m.crop[1] + v_top * (m.crop[3] - m.crop[1]);
    if m.rot90 {
        std::mem::swap(&mut u, &mut v_top);
    }
    Vec2::new(u, 1.0 - v_top)
}

/// Per-corner normals for YafaRay's `<smooth angle>`: a corner averages the (area-weighted)
/// normals of the faces around its vertex that lie within `angle` of its own face.
fn smooth_normals(pos: &[Vec3], tris: &[Tri], angle_deg: f32) -> Vec<Vec3> {
    let fnorm: Vec<Vec3> = tris
        .iter()
        .map(|t| {
            let [a, b, c] = t.v.map(|i| pos[i as usize]);
            (b - a).cross(c - a)
        })
        .collect();
    // Vertex → faces adjacency in compressed rows.
    let mut start = vec![0u32; pos.len() + 1];
    for t in tris {
        for &v in &t.v {
            start[v as usize + 1] += 1;
        }
    }
    for i in 0..pos.len() {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut adj = vec![0u32; tris.len() * 3];
    for (f, t) in tris.iter().enumerate() {
        for &v in &t.v {
            adj[fill[v as usize] as usize] = f as u32;
            fill[v as usize] += 1;
        }
    }
    let all = angle_deg >= 180.0;
    let cos_lim = angle_deg.to_radians().cos();
    let mut out = Vec::with_capacity(tris.len() * 3);
    for (f, t) in tris.iter().enumerate() {
        let nf = fnorm[f].normalize_or_zero();
        for &v in &t.v {
            let mut s = Vec3::ZERO;
            for &g in &adj[start[v as usize] as usize..start[v as usize + 1] as usize] {
                let ng = fnorm[g as usize];
                if all || ng.normalize_or_zero().dot(nf) >= cos_lim {
                    s += ng;
                }
            }
            out.push(s.normalize_or_zero());
        }
    }
    out
}

/// A UV sphere around `c`, wound outwards.
pub fn sphere_mesh(
    c: Vec3,
    r: f32,
    rings: u32,
    segments: u32,
) -> (Vec<Vec3>, Vec<Vec3>, Vec<[u32; 3]>) {
    let mut p = vec![];
    let mut n = vec![];
    for i in 0..=rings {
        let th = PI * i as f32 / rings as f32;
        for j in 0..=segments {
            let ph = 2.0 * PI * j as f32 / segments as f32;
            let d = Vec3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos());
            p.push(c + d * r);
            n.push(d);
        }
    }
    let mut idx = vec![];
    let w = segments + 1;
    for i in 0..rings {
        for j in 0..segments {
            let (a, b, cc, d) = (
                i * w + j,
                i * w + j + 1,
                (i + 1) * w + j + 1,
                (i + 1) * w + j,
            );
            // Poles give degenerate triangles, which add_mesh drops.
            idx.push([a, d, cc]);
            idx.push([a, cc, b]);
        }
    }
    (p, n, idx)
}

impl Builder<'_> {
    fn prepare(&mut self, mi: usize) -> Result<()> {
        if self.prepared[mi].is_some() {
            return Ok(());
        }
        let m = &self.doc.meshes[mi];
        let nv = m.positions.len() as u32;
        let nuv = m.uvs.len() as u32;
        let mut tris = Vec::with_capacity(m.faces.len().min(1 << 20));
        for f in &m.faces {
            for k in 0..f.n as usize {
                if f.v[k] >= nv {
                    return Err(self.err(
                        f.line,
                        format!(
                            "face vertex index {} is out of range: mesh '{}' has {nv} vertices",
                            f.v[k], m.name
                        ),
                    ));
                }
                if let Some(uv) = f.uv
                    && uv[k] >= nuv
                {
                    return Err(self.err(
                        f.line,
                        format!(
                            "face uv index {} is out of range: mesh '{}' has {nuv} uvs",
                            uv[k], m.name
                        ),
                    ));
                }
            }
            let splits: &[[usize; 3]] = if f.n == 4 {
                &[[0, 1, 2], [0, 2, 3]]
            } else {
                &[[0, 1, 2]]
            };
            for s in splits {
                tris.push(Tri {
                    v: s.map(|k| f.v[k]),
                    uv: f.uv.map(|uv| s.map(|k| uv[k])),
                    material: f.material,
                });
            }
        }
        let vertex_normals = !m.normals.is_empty() && m.normals.len() == m.positions.len();
        if !m.normals.is_empty() && !vertex_normals {
            let msg = format!(
                "mesh '{}' has {} normals for {} vertices; normals ignored",
                m.name,
                m.normals.len(),
                m.positions.len()
            );
            self.warn(m.line, msg);
        }
        let corner_normals = match m.smooth {
            Some(a) if !vertex_normals => smooth_normals(&m.positions, &tris, a),
            _ => vec![],
        };
        let has_orco = m.orco.len() == m.positions.len();
        self.prepared[mi] = Some(Prepared {
            tris,
            corner_normals,
            vertex_normals,
            has_orco,
        });
        Ok(())
    }

    /// Emits mesh `mi` transformed by `xf`. `light` overrides the material emission (mesh lights).
    pub fn emit_mesh(&mut self, mi: usize, xf: Mat4, light: Option<(Rgb, bool)>) -> Result<()> {
        self.prepare(mi)?;
        let prep = self.prepared[mi].take().expect("prepared");
        let r = self.emit_prepared(mi, &prep, xf, light);
        self.prepared[mi] = Some(prep);
        r
    }

    fn emit_prepared(
        &mut self,
        mi: usize,
        prep: &Prepared,
        xf: Mat4,
        light: Option<(Rgb, bool)>,
    ) -> Result<()> {
        if self.scene.triangles.len() + prep.tris.len() > self.max_triangles {
            let m = &self.doc.meshes[mi];
            return Err(self.err(
                m.line,
                format!(
                    "the scene expands to more than {} triangles (instancing of mesh '{}'); the limit is 1 M + 100 per byte of the file",
                    self.max_triangles, m.name
                ),
            ));
        }
        let nxf = xf.inverse().transpose();
        let flip = xf.determinant() < 0.0;
        // Faces grouped by material, in order of first use.
        let mut groups: Vec<(u32, Vec<usize>)> = vec![];
        for (i, t) in prep.tris.iter().enumerate() {
            match groups.iter_mut().find(|g| g.0 == t.material) {
                Some(g) => g.1.push(i),
                None => groups.push((t.material, vec![i])),
            }
        }
        for (mat, faces) in groups {
            let (mat_id, emission, map) = if mat == u32::MAX {
                (self.default_material()?, None, None)
            } else {
                let (name, line) = self.doc.material_names[mat as usize].clone();
                let e = self.material(&name, line)?;
                (e.id, e.emission, e.map)
            };
            let emission = light.or(emission);
            let m: &MeshDef = &self.doc.meshes[mi];
            let mut pos = vec![];
            let mut nrm = vec![];
            let mut uvs = vec![];
            let mut idx = Vec::with_capacity(faces.len());
            let smooth = prep.vertex_normals || !prep.corner_normals.is_empty();
            let generated_uv =
                map.is_some_and(|mp| mp.texco != TexCo::Uv || mp.projection != Projection::Plain);
            let mut dedup: HashMap<(u32, u32, [u32; 3]), u32> = HashMap::new();
            for &fi in &faces {
                let t = prep.tris[fi];
                // Texture-space points and the face normal there, for generated UVs.
                let tex_uv: Option<[Vec2; 3]> = match map {
                    Some(mp) if generated_uv || t.uv.is_some() => {
                        let q: [Vec3; 3] = std::array::from_fn(|k| {
                            let v = t.v[k] as usize;
                            match mp.texco {
                                TexCo::Uv => match t.uv {
                                    Some(uv) => {
                                        let w = m.uvs[uv[k] as usize];
                                        Vec3::new(2.0 * w.x - 1.0, 2.0 * w.y - 1.0, 0.0)
                                    }
                                    None => Vec3::new(-1.0, -1.0, 0.0),
                                },
                                TexCo::Orco if prep.has_orco => m.orco[v],
                                TexCo::Orco => m.positions[v],
                                TexCo::Global => xf.transform_point3(m.positions[v]),
                            }
                        });
                        let n = (q[1] - q[0]).cross(q[2] - q[0]);
                        let mut uv = q.map(|p| map_point(&mp, p, n));
                        if matches!(mp.projection, Projection::Tube | Projection::Sphere) {
                            let hi = uv.iter().map(|w| w.x).fold(f32::MIN, f32::max);
                            for w in &mut uv {
                                if w.x < hi - 0.5 {
                                    w.x += 1.0;
                                }
                            }
                        }
                        Some(uv)
                    }
                    _ => None,
                };
                let mut tri = [0u32; 3];
                for k in 0..3 {
                    let v = t.v[k];
                    let n_obj = if prep.vertex_normals {
                        m.normals[v as usize]
                    } else if smooth {
                        prep.corner_normals[fi * 3 + k]
                    } else {
                        Vec3::ZERO
                    };
                    let uv = match (tex_uv, t.uv) {
                        (Some(g), _) => Some(g[k]),
                        (None, Some(uv)) => Some(m.uvs[uv[k] as usize]),
                        (None, None) => None,
                    };
                    let key = (
                        v,
                        if generated_uv {
                            (fi * 3 + k) as u32
                        } else {
                            t.uv.map_or(u32::MAX, |u| u[k])
                        },
                        n_obj.to_array().map(f32::to_bits),
                    );
                    let next = pos.len() as u32;
                    let id = *dedup.entry(key).or_insert(next);
                    if id == next {
                        pos.push(xf.transform_point3(m.positions[v as usize]));
                        if smooth {
                            nrm.push(nxf.transform_vector3(n_obj).normalize_or_zero());
                        }
                        uvs.push(uv.unwrap_or(Vec2::ZERO));
                    }
                    tri[k] = id;
                }
                if flip {
                    tri.swap(1, 2);
                }
                idx.push(tri);
            }
            let any_uv = faces.iter().any(|&f| prep.tris[f].uv.is_some()) || generated_uv;
            if !any_uv {
                uvs.clear();
            }
            let first = self.scene.triangles.len();
            let dropped = self.scene.add_mesh(&pos, &nrm, &uvs, &idx, mat_id, !smooth);
            self.dropped += dropped;
            if let Some((radiance, two_sided)) = emission
                && radiance.max_element() > 0.0
                && self.scene.make_area_lights(first, radiance, two_sided) == 0
                && !idx.is_empty()
            {
                let m = &self.doc.meshes[mi];
                let w = format!(
                    "mesh '{}' emits, but all its {} triangles are degenerate: it emits nothing",
                    m.name,
                    idx.len()
                );
                self.warn(m.line, w);
                self.scene.dark_emitters += 1;
            }
        }
        Ok(())
    }

    /// All geometry: visible meshes, then instances (with instances of instances).
    pub fn build_geometry(&mut self, mesh_lights: &HashMap<String, (Rgb, bool)>) -> Result<()> {
        self.prepared = (0..self.doc.meshes.len()).map(|_| None).collect();
        let mut by_name: HashMap<&str, usize> = HashMap::new();
        for (i, m) in self.doc.meshes.iter().enumerate() {
            by_name.insert(m.name.as_str(), i);
        }
        let by_name: HashMap<String, usize> = by_name
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect();
        for i in 0..self.doc.meshes.len() {
            if self.doc.meshes[i].visible {
                let light = mesh_lights.get(&self.doc.meshes[i].name).copied();
                self.emit_mesh(i, Mat4::IDENTITY, light)?;
            }
        }
        for i in 0..self.doc.instances.len() {
            self.emit_instance(i, Mat4::IDENTITY, &by_name, mesh_lights, 0)?;
        }
        if self.dropped > 0 {
            let d = self.dropped;
            self.warn(0, format!("{d} degenerate triangles dropped"));
        }
        Ok(())
    }

    fn emit_instance(
        &mut self,
        i: usize,
        parent: Mat4,
        by_name: &HashMap<String, usize>,
        mesh_lights: &HashMap<String, (Rgb, bool)>,
        depth: u32,
    ) -> Result<()> {
        let inst = self.doc.instances[i].clone();
        if depth > MAX_DEPTH {
            return Err(self.err(inst.line, "instances nest too deeply (an instance cycle?)"));
        }
        let xf = parent * inst.matrix;
        for (name, line) in &inst.objects {
            let Some(&mi) = by_name.get(name) else {
                return Err(self.err(*line, format!("instance refers to unknown object '{name}'")));
            };
            self.emit_mesh(mi, xf, mesh_lights.get(name).copied())?;
        }
        for &(id, line) in &inst.instances {
            if id as usize >= self.doc.instances.len() {
                return Err(self.err(
                    line,
                    format!(
                        "instance_ref {id} is out of range ({} instances)",
                        self.doc.instances.len()
                    ),
                ));
            }
            self.emit_instance(id as usize, xf, by_name, mesh_lights, depth + 1)?;
        }
        Ok(())
    }
}
