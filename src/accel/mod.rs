//! Triangle BVH for closest-hit and occlusion queries: obvhs' compressed wide BVH (CWBVH, 8-wide)
//! built with PLOC, traversed on the CPU with its SIMD node tests.

use crate::material::normal_detail::uv_derivatives;
use crate::math::{Ray, Vec3};
use crate::scene::Scene;
use glam::Vec3A;
use obvhs::cwbvh::CwBvh;
use obvhs::rt_triangle::RtTriangle;
use obvhs::triangle::Triangle as BvhTriangle;
use std::time::Duration;

pub struct Accel {
    bvh: CwBvh,
    /// Triangles in BVH leaf order (no indirection at traversal time), with their scene ids.
    tris: Vec<RtTriangle>,
    ids: Vec<u32>,
    /// A power of two the BVH's geometry is scaled by (rays alike): obvhs skips boxes nearer than
    /// 10⁻⁴ along a ray, in its own units, so a scene under a unit across lost what lay near each
    /// ray's origin (a 20 µm scene rendered empty). Powers of two scale floats exactly: hits and
    /// the tree are those of the unscaled scene, less that cut-off. 1 for scenes a unit or more
    /// across.
    scale: f32,
}

/// Scenes whose bounding box diagonal is below this are scaled up to it (see [`Accel::scale`]).
const SMALLEST_DIAGONAL: f32 = 1.0;

#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f32,
    pub tri: u32,
    /// Barycentric weights of vertex 1 and vertex 2.
    pub b1: f32,
    pub b2: f32,
}

impl Accel {
    pub fn build(scene: &Scene) -> Self {
        let scale = if scene.triangles.is_empty() {
            1.0
        } else {
            let (lo, hi) = scene.bounds();
            let diagonal = (hi - lo).length();
            if diagonal > 0.0 && diagonal < SMALLEST_DIAGONAL {
                // At most 2¹⁰⁰: a scene under 10⁻³⁰ units would overflow the scaled floats.
                2f32.powi(((SMALLEST_DIAGONAL / diagonal).log2().ceil() as i32).min(100))
            } else {
                1.0
            }
        };
        let tris: Vec<BvhTriangle> = scene
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] =
                    t.v.map(|i| Vec3A::from(scene.positions[i as usize]) * scale);
                BvhTriangle {
                    v0: a,
                    v1: b,
                    v2: c,
                }
            })
            .collect();
        if tris.is_empty() {
            return Accel {
                bvh: CwBvh::default(),
                tris: vec![],
                ids: vec![],
                scale,
            };
        }
        let bvh = obvhs::cwbvh::builder::build_cwbvh_from_tris(
            &tris,
            obvhs::BvhBuildParams::medium_build(),
            &mut Duration::default(),
        );
        let ids: Vec<u32> = bvh.primitive_indices.clone();
        let rt: Vec<RtTriangle> = ids
            .iter()
            .map(|&i| RtTriangle::from(&tris[i as usize]))
            .collect();
        Accel {
            bvh,
            tris: rt,
            ids,
            scale,
        }
    }

    fn to_obvhs(&self, ray: &Ray) -> obvhs::ray::Ray {
        // obvhs picks the ray's octant by `d < 0` but inverts a zero component by its sign bit,
        // so a −0.0 component (from negating or rotating an axis) traversed the BVH with the
        // near and far planes swapped and missed everything; `+ 0.0` turns −0.0 into +0.0.
        let d = Vec3A::from(ray.d) + Vec3A::ZERO;
        obvhs::ray::Ray::new(
            Vec3A::from(ray.o) * self.scale,
            d,
            0.0,
            ray.tmax * self.scale,
        )
    }

    /// Closest hit along `ray` within `(0, ray.tmax)`.
    pub fn intersect(&self, ray: &Ray) -> Option<Hit> {
        if self.tris.is_empty() || !ray.o.is_finite() || !ray.d.is_finite() {
            return None;
        }
        let r = self.to_obvhs(ray);
        let mut hit = obvhs::ray::RayHit::none();
        if self
            .bvh
            .ray_traverse(r, &mut hit, |r, id| self.tris[id].intersect(r))
        {
            let i = hit.primitive_id as usize;
            let bc = self.tris[i].compute_barycentric(&r);
            Some(Hit {
                t: hit.t / self.scale,
                tri: self.ids[i],
                b1: bc.x,
                b2: bc.y,
            })
        } else {
            None
        }
    }

    /// True when anything blocks `ray` before `ray.tmax`.
    pub fn occluded(&self, ray: &Ray) -> bool {
        if self.tris.is_empty() {
            return false;
        }
        let r = self.to_obvhs(ray);
        !self
            .bvh
            .ray_traverse_miss(r, |r, id| self.tris[id].intersect(r))
    }

    /// Every hit along `ray` up to `tmax`, unordered (for masks and transparent shadows).
    pub fn for_each_hit(&self, ray: &Ray, mut f: impl FnMut(Hit)) {
        if self.tris.is_empty() {
            return;
        }
        let r = self.to_obvhs(ray);
        self.bvh.ray_traverse_anyhit(r, |r, id| {
            let t = self.tris[id].intersect(r);
            if t < r.tmax && t > 0.0 {
                let bc = self.tris[id].compute_barycentric(r);
                f(Hit {
                    t: t / self.scale,
                    tri: self.ids[id],
                    b1: bc.x,
                    b2: bc.y,
                });
            }
        });
    }

    pub fn len(&self) -> usize {
        self.tris.len()
    }
    pub fn is_empty(&self) -> bool {
        self.tris.is_empty()
    }
}

/// Where a ray hit, with everything shading needs.
#[derive(Clone, Copy, Debug)]
pub struct SurfaceHit {
    pub p: Vec3,
    /// Geometric normal (winding order), not flipped towards the ray.
    pub ng: Vec3,
    /// Shading frame normal (interpolated, then moved by the material's normal or bump map), on
    /// the same side as `ng`.
    pub ns: Vec3,
    /// The interpolated normal without the map's detail, on the same side as `ng`: photon maps
    /// store and compare this one, since a map's texel-to-texel swings would make neighbouring
    /// photons disagree.
    pub ns_mesh: Vec3,
    pub uv: glam::Vec2,
    pub tri: u32,
    pub t: f32,
}

impl SurfaceHit {
    pub fn new(scene: &Scene, ray: &Ray, h: &Hit) -> Self {
        let [a, b, c] = scene.tri_vertices(h.tri);
        let p = a * (1.0 - h.b1 - h.b2) + b * h.b1 + c * h.b2;
        let ng = (b - a).cross(c - a).normalize();
        let mut ns = scene.shading_normal(h.tri, h.b1, h.b2);
        if ns.dot(ng) < 0.0 {
            ns = -ns;
        }
        let ns_mesh = ns;
        let uv = scene.tri_uv(h.tri, h.b1, h.b2);
        let tri = &scene.triangles[h.tri as usize];
        if let Some(detail) = &scene.materials[tri.material as usize].normal_detail
            && tri.flags & crate::scene::TRI_UV != 0
        {
            let uvs = tri.v.map(|i| scene.uvs[i as usize]);
            let frame = scene
                .tangent_frame(h.tri, h.b1, h.b2)
                .or_else(|| uv_derivatives([a, b, c], uvs));
            if let Some((dpdu, dpdv)) = frame {
                let m = detail.apply(&scene.images, ns, dpdu, dpdv, uv);
                // A detail normal past the surface's plane, or one that turns the side the
                // viewer is on away from it, would make the surface black there: keep the
                // interpolated one.
                let wo = -ray.d;
                if m.dot(ng) > 0.0 && (m.dot(wo) > 0.0) == (ng.dot(wo) > 0.0) {
                    ns = m;
                }
            }
        }
        SurfaceHit {
            p,
            ng,
            ns,
            ns_mesh,
            uv,
            tri: h.tri,
            t: h.t,
        }
    }
}
