//! The scene IR: flat arenas addressed by `u32` ids. Every loader produces a [`Scene`]; everything
//! downstream (BVH, lights, photon maps, point hierarchy) reads only this.

pub mod cornell;
pub mod load;
pub mod tangents;

use crate::camera::Camera;
use crate::light::Light;
use crate::material::Material;
use crate::math::{Mat4, Rgb, Vec2, Vec3, Vec4};
use crate::texture::Image;
use std::path::PathBuf;

pub const NO_LIGHT: u32 = u32::MAX;

/// Triangle flags.
pub const TRI_SMOOTH: u32 = 1; // interpolate the vertex normals (otherwise: face normal)
pub const TRI_UV: u32 = 2; // has texture coordinates
pub const TRI_TANGENT: u32 = 4; // has vertex tangents (`Scene::tangents`)

#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
pub struct Triangle {
    /// Indices into `Scene::positions` (and `normals`, `uvs`, which are parallel arrays).
    pub v: [u32; 3],
    pub material: u32,
    /// Index into `Scene::lights` of the area light this triangle is, or [`NO_LIGHT`].
    pub light: u32,
    pub flags: u32,
}

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Filter {
    Box,
    /// Radius 1 pixel (Mitsuba's `tent` default).
    Tent,
    /// Mitsuba's default: stddev 0.5 px, truncated at 4 stddev.
    Gaussian {
        stddev: f32,
    },
}

impl Filter {
    pub fn radius(&self) -> f32 {
        match *self {
            Filter::Box => 0.5,
            Filter::Tent => 1.0,
            Filter::Gaussian { stddev } => 4.0 * stddev,
        }
    }
    pub fn eval(&self, x: f32) -> f32 {
        match *self {
            Filter::Box => {
                if x.abs() <= 0.5 {
                    1.0
                } else {
                    0.0
                }
            }
            Filter::Tent => (1.0 - x.abs()).max(0.0),
            Filter::Gaussian { stddev } => {
                let r = 4.0 * stddev;
                let g = |x: f32| (-x * x / (2.0 * stddev * stddev)).exp();
                (g(x) - g(r)).max(0.0) * if x.abs() <= r { 1.0 } else { 0.0 }
            }
        }
    }
}

#[derive(Clone, Debug)]
pub struct FilmSettings {
    pub width: u32,
    pub height: u32,
    pub filter: Filter,
}

/// Which integrator a scene file asks for, and its parameters by name (YafaRay names for photon
/// mapping; the integrator parses and validates them).
#[derive(Clone, Debug, Default)]
pub struct IntegratorSettings {
    /// "path", "photon", … as named by the file; `None` when the file names none we know.
    pub kind: Option<String>,
    /// Mitsuba meaning: longest path in segments; -1 = unbounded.
    pub max_depth: i32,
    /// Mitsuba `rr_depth`: depth at which Russian roulette starts.
    pub rr_depth: i32,
    pub params: Vec<(String, String)>,
    /// The file's format defines the photon integrator's defaults in its own units (YafaRay), so
    /// lengths it leaves out keep them; other formats get them scaled to the scene
    /// (`PhotonSettings::resolve_for`).
    pub absolute_lengths: bool,
}

#[derive(Clone, Debug)]
pub struct Scene {
    /// The file this scene came from ("<built-in>" for the Cornell box): for messages and cache keys.
    pub source: PathBuf,
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub uvs: Vec<Vec2>,
    /// Vertex tangents of meshes that bring their own normal-map frame (glTF `TANGENT`, or
    /// MikkTSpace): xyz along +u, w = ±1 with `w · (n × t)` along +v. Indexed like `positions`
    /// for the vertices of [`TRI_TANGENT`] triangles; shorter (empty) where no mesh has them.
    pub tangents: Vec<Vec4>,
    pub triangles: Vec<Triangle>,
    pub materials: Vec<Material>,
    /// Shared: an animation's frames hold the same decoded images ([`crate::scene::load::reuse`]).
    pub images: Vec<std::sync::Arc<Image>>,
    pub lights: Vec<Light>,
    pub camera: Camera,
    pub film: FilmSettings,
    pub spp: u32,
    pub integrator: IntegratorSettings,
    pub warnings: Vec<String>,
    /// A background that camera rays (and specular chains from the camera) see where they escape,
    /// but that lights nothing: YafaRay backgrounds without `ibl`. A `Constant` or `Env` light
    /// evaluated with [`Light::background`]; `None`: black.
    pub backdrop: Option<Light>,
    /// Triangles the meshes brought that were dropped as degenerate (zero area or non-finite):
    /// [`Scene::validate`] says so when nothing else is left.
    pub degenerate: usize,
    /// Emitters that emit nothing: meshes whose triangles were all degenerate or that a
    /// singular transform collapsed (an animation scales a lamp to 0 to switch it off), and
    /// glTF spot or directional lights such a transform left without a direction. Loaders warn
    /// of each, and do not light a scene without lights by their fallback when it has one.
    pub dark_emitters: usize,
}

impl Scene {
    pub fn empty(source: impl Into<PathBuf>) -> Self {
        Scene {
            source: source.into(),
            positions: vec![],
            normals: vec![],
            uvs: vec![],
            tangents: vec![],
            triangles: vec![],
            materials: vec![],
            images: vec![],
            lights: vec![],
            camera: Camera::default(),
            film: FilmSettings {
                width: 768,
                height: 576,
                filter: Filter::Gaussian { stddev: 0.5 },
            },
            spp: 16,
            integrator: IntegratorSettings {
                kind: None,
                max_depth: -1,
                rr_depth: 5,
                params: vec![],
                absolute_lengths: false,
            },
            warnings: vec![],
            backdrop: None,
            degenerate: 0,
            dark_emitters: 0,
        }
    }

    /// Appends a mesh already in world space. `normals`/`uvs` may be empty or parallel to `positions`.
    /// Degenerate triangles (zero area or non-finite) are dropped and counted in the return value.
    pub fn add_mesh(
        &mut self,
        positions: &[Vec3],
        normals: &[Vec3],
        uvs: &[Vec2],
        indices: &[[u32; 3]],
        material: u32,
        face_normals: bool,
    ) -> usize {
        self.add_mesh_with_tangents(
            positions,
            normals,
            uvs,
            &[],
            indices,
            material,
            face_normals,
        )
    }

    /// [`Scene::add_mesh`] with vertex tangents (see [`Scene::tangents`]), kept where the mesh
    /// is smooth and has UVs.
    #[allow(clippy::too_many_arguments)]
    pub fn add_mesh_with_tangents(
        &mut self,
        positions: &[Vec3],
        normals: &[Vec3],
        uvs: &[Vec2],
        tangents: &[Vec4],
        indices: &[[u32; 3]],
        material: u32,
        face_normals: bool,
    ) -> usize {
        let base = self.positions.len() as u32;
        let smooth = !face_normals && normals.len() == positions.len() && !normals.is_empty();
        let has_uv = uvs.len() == positions.len() && !uvs.is_empty();
        let has_tangents = smooth && has_uv && tangents.len() == positions.len();
        if has_tangents {
            self.tangents.resize(base as usize, Vec4::ZERO);
            self.tangents.extend_from_slice(tangents);
        }
        self.positions.extend_from_slice(positions);
        if smooth {
            self.normals
                .extend(normals.iter().map(|n| n.normalize_or_zero()));
        } else {
            self.normals
                .extend(std::iter::repeat_n(Vec3::ZERO, positions.len()));
        }
        if has_uv {
            self.uvs.extend_from_slice(uvs);
        } else {
            self.uvs
                .extend(std::iter::repeat_n(Vec2::ZERO, positions.len()));
        }
        let flags = (if smooth { TRI_SMOOTH } else { 0 })
            | (if has_uv { TRI_UV } else { 0 })
            | (if has_tangents { TRI_TANGENT } else { 0 });
        let mut dropped = 0;
        for idx in indices {
            let [a, b, c] = idx.map(|i| positions[i as usize]);
            let area2 = (b - a).cross(c - a).length();
            if !(area2 > 0.0 && area2.is_finite()) {
                dropped += 1;
                continue;
            }
            let mut v = idx.map(|i| i + base);
            // Orient the winding by the vertex normals, so that the geometric normal and the
            // shading normal agree (as Mitsuba flips its geometric normal to the shading one).
            if smooth {
                let ns: Vec3 = idx.iter().map(|&i| normals[i as usize]).sum();
                if ns.dot((b - a).cross(c - a)) < 0.0 {
                    v.swap(1, 2);
                }
            }
            self.triangles.push(Triangle {
                v,
                material,
                light: NO_LIGHT,
                flags,
            });
        }
        self.degenerate += dropped;
        dropped
    }

    pub fn tri_vertices(&self, t: u32) -> [Vec3; 3] {
        self.triangles[t as usize]
            .v
            .map(|i| self.positions[i as usize])
    }

    pub fn tri_area(&self, t: u32) -> f32 {
        let [a, b, c] = self.tri_vertices(t);
        0.5 * (b - a).cross(c - a).length()
    }

    /// Geometric normal (by winding: counter-clockwise is the front).
    pub fn tri_normal(&self, t: u32) -> Vec3 {
        let [a, b, c] = self.tri_vertices(t);
        (b - a).cross(c - a).normalize()
    }

    /// Shading normal at barycentrics (b1, b2) (weights of v1 and v2).
    pub fn shading_normal(&self, t: u32, b1: f32, b2: f32) -> Vec3 {
        let tri = &self.triangles[t as usize];
        if tri.flags & TRI_SMOOTH != 0 {
            let [n0, n1, n2] = tri.v.map(|i| self.normals[i as usize]);
            let n = n0 * (1.0 - b1 - b2) + n1 * b1 + n2 * b2;
            let n = n.normalize_or_zero();
            if n != Vec3::ZERO {
                return n;
            }
        }
        self.tri_normal(t)
    }

    /// Adds a mesh with its tangents ([`tangents::mikktspace`]'s result, or a file's).
    pub fn add_tangent_mesh(&mut self, m: &tangents::TangentMesh, material: u32) -> usize {
        self.add_mesh_with_tangents(
            &m.positions,
            &m.normals,
            &m.uvs,
            &m.tangents,
            &m.tris,
            material,
            false,
        )
    }

    /// The normal-map frame at barycentrics (b1, b2) of a [`TRI_TANGENT`] triangle: the
    /// interpolated tangent (along +u) and `w · (n × t)` (along +v), `n` the interpolated vertex
    /// normal, as MikkTSpace's bakers expect them per pixel. `None` without tangents or where
    /// they cancel.
    pub fn tangent_frame(&self, t: u32, b1: f32, b2: f32) -> Option<(Vec3, Vec3)> {
        let tri = &self.triangles[t as usize];
        if tri.flags & TRI_TANGENT == 0 {
            return None;
        }
        let [t0, t1, t2] = tri.v.map(|i| self.tangents[i as usize]);
        let [n0, n1, n2] = tri.v.map(|i| self.normals[i as usize]);
        let b0 = 1.0 - b1 - b2;
        let tangent = t0.truncate() * b0 + t1.truncate() * b1 + t2.truncate() * b2;
        let n = n0 * b0 + n1 * b1 + n2 * b2;
        // The sign is the face's: MikkTSpace never mixes signs within one face.
        let sign = if t0.w < 0.0 { -1.0 } else { 1.0 };
        let bitangent = n.cross(tangent) * sign;
        (tangent.length_squared() > 1e-12 && bitangent.length_squared() > 1e-12)
            .then_some((tangent, bitangent))
    }

    pub fn tri_uv(&self, t: u32, b1: f32, b2: f32) -> Vec2 {
        let tri = &self.triangles[t as usize];
        if tri.flags & TRI_UV != 0 {
            let [u0, u1, u2] = tri.v.map(|i| self.uvs[i as usize]);
            u0 * (1.0 - b1 - b2) + u1 * b1 + u2 * b2
        } else {
            Vec2::new(b1, b2)
        }
    }

    /// Axis-aligned bounds of all geometry (min, max).
    pub fn bounds(&self) -> (Vec3, Vec3) {
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        for t in &self.triangles {
            for &i in &t.v {
                lo = lo.min(self.positions[i as usize]);
                hi = hi.max(self.positions[i as usize]);
            }
        }
        if lo.x > hi.x {
            (Vec3::ZERO, Vec3::ZERO)
        } else {
            (lo, hi)
        }
    }

    /// Bounding sphere (centre, radius) used by distant lights.
    pub fn bounding_sphere(&self) -> (Vec3, f32) {
        let (lo, hi) = self.bounds();
        let c = (lo + hi) * 0.5;
        (c, ((hi - lo).length() * 0.5).max(1e-3))
    }

    /// Makes the triangles with material-emission `radiance` area lights. Returns the number made.
    pub fn make_area_lights(&mut self, first_tri: usize, radiance: Rgb, two_sided: bool) -> usize {
        let mut n = 0;
        for t in first_tri..self.triangles.len() {
            let id = self.lights.len() as u32;
            self.lights.push(Light::Area {
                tri: t as u32,
                radiance,
                two_sided,
            });
            self.triangles[t].light = id;
            n += 1;
        }
        n
    }

    /// A warning when every light emits nothing (a zero power, intensity or radiance): the
    /// scene is valid, but its image will be black.
    pub fn unlit_warning(&self) -> Option<String> {
        let r = self.bounding_sphere().1;
        let lit = self.lights.iter().any(|l| l.power_in(self, r) > 0.0);
        (!self.lights.is_empty() && !lit).then(|| {
            format!(
                "{}: every light source has zero power: the image will be black",
                self.source.display()
            )
        })
    }

    /// A warning for a scene so small that [`crate::math::ray_epsilon`]'s offset of at least
    /// 10⁻⁴ units is a visible share of it: shadows and contacts blur. (The BVH itself scales
    /// small scenes up, so camera rays see them.)
    pub fn scale_warning(&self) -> Option<String> {
        if self.triangles.is_empty() {
            return None;
        }
        let (lo, hi) = self.bounds();
        let diagonal = (hi - lo).length();
        (diagonal < 0.1).then(|| {
            format!(
                "{}: the scene is {diagonal:.2e} units across; secondary rays start at least 1e-4 \
                 units off each surface, which blurs its shadows and contacts at this scale: \
                 scale it up",
                self.source.display()
            )
        })
    }

    /// Checks the invariants every consumer relies on; loaders call it last.
    pub fn validate(&self) -> crate::Result<()> {
        let err = |m: String| crate::Error::scene(&self.source, None, m);
        if self.triangles.is_empty() && !self.lights.iter().any(|l| l.is_infinite()) {
            return Err(err(if self.degenerate > 0 {
                format!(
                    "scene has no geometry: all its {} triangles are degenerate (zero area, an area \
                     too large for f32, or non-finite vertices)",
                    self.degenerate
                )
            } else {
                "scene has no geometry".into()
            }));
        }
        if self.lights.is_empty() && self.dark_emitters > 0 {
            return Err(err(format!(
                "scene has no light source: its {} emitters emit nothing (emitting meshes with \
                 no area, degenerate or scaled to 0, or lights a singular transform leaves no \
                 direction)",
                self.dark_emitters
            )));
        }
        if self.lights.is_empty() {
            return Err(err(
                "scene has no light source (no emitter, no emissive material, no background light)"
                    .into(),
            ));
        }
        for (i, t) in self.triangles.iter().enumerate() {
            if t.material as usize >= self.materials.len() {
                return Err(err(format!(
                    "triangle {i} refers to missing material {}",
                    t.material
                )));
            }
        }
        if self.film.width == 0
            || self.film.height == 0
            || self.film.width > 32768
            || self.film.height > 32768
        {
            return Err(err(format!(
                "film size {}x{} is out of range (1..=32768)",
                self.film.width, self.film.height
            )));
        }
        if !self.camera.to_world.is_finite() {
            return Err(err("camera transform is not finite".into()));
        }
        // A zero scale collapses every camera ray onto a line or a point: nothing to render.
        let basis = crate::math::Mat3::from_mat4(self.camera.to_world);
        let longest = basis
            .x_axis
            .length()
            .max(basis.y_axis.length())
            .max(basis.z_axis.length());
        if !(basis.determinant().abs() > 1e-9 * longest.powi(3)) {
            return Err(err(
                "camera transform is singular (a zero scale?): its rays have no direction".into(),
            ));
        }
        for m in &self.materials {
            let opacity = m.opacity.as_ref().and_then(|o| {
                crate::material::bad_tex("opacity", o)
                    .or_else(|| crate::material::fraction_above_one("opacity", o))
            });
            if let Some(why) = m.bsdf.invalid_value().or(opacity) {
                return Err(err(format!("material '{}': {why}", m.name)));
            }
        }
        for (i, l) in self.lights.iter().enumerate() {
            let name = match l {
                Light::Area { tri, .. } => format!(
                    "emitter of material '{}'",
                    self.materials[self.triangles[*tri as usize].material as usize].name
                ),
                _ => format!("light {i}"),
            };
            if let Some(why) = l.invalid_value() {
                return Err(err(format!("{name}: {why}")));
            }
            // Finite but absurd: the photons' power overflows and every photon is lost.
            if let Light::Area { tri, radiance, .. } = l {
                let power = radiance.max_element() as f64
                    * self.tri_area(*tri) as f64
                    * std::f64::consts::PI
                    * self.triangles.len() as f64;
                if power > f32::MAX as f64 * 1e-3 {
                    return Err(err(format!(
                        "{name}: radiance {} is too large to compute with",
                        radiance.max_element()
                    )));
                }
            }
        }
        Ok(())
    }
}

/// Transforms a normal by the inverse transpose of `m`.
pub fn transform_normal(m: &Mat4, n: Vec3) -> Vec3 {
    let it = m.inverse().transpose();
    it.transform_vector3(n).normalize_or_zero()
}
