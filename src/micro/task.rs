//! Lobe tasks: one micro-buffer to render, i.e. one (gather point, lobe) pair, fully prepared on the
//! host (ray origin, shading frame, hemisphere, pixel pattern, albedo at the point). The CPU and
//! OpenCL gathers consume the very same tasks, so their results can be compared one to one.

use super::MicroQuery;
use crate::cl_layout;
use crate::material::BsdfCtx;
use crate::math::{Frame, Vec2, Vec3, ray_epsilon};
use crate::sampling::{Pcg32, hash_u64};
use crate::scene::Scene;

#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct LobeTask {
    /// Ray origin: the gather point nudged off its surface to the lobe's side.
    pub x: [f32; 3],
    pub material: u32,
    /// Shading frame (s, t, n) of the gather point.
    pub s: [f32; 3],
    pub lobe: u32,
    pub t: [f32; 3],
    /// Index of the gather point the result belongs to.
    pub query: u32,
    pub n: [f32; 3],
    pub pad0: u32,
    /// Direction to the viewer in the shading frame.
    pub wo: [f32; 3],
    pub pad1: u32,
    /// Normal of the hemisphere the lobe samples (world space).
    pub hemi: [f32; 3],
    pub pad2: u32,
    /// Diffuse reflectance at the point (textures are evaluated here, on the host).
    pub albedo: [f32; 3],
    /// Seed of the buffer's multi-jittered pixel pattern ([`crate::sampling::multi_jittered`]).
    pub pattern: u32,
    /// Offset inside each pixel's sub-cell, shared by all pixels of this buffer.
    pub jitter: [f32; 2],
    pub uv: [f32; 2],
    /// Geometric normal on the side the lobe's directions leave by ([`LobeQuery::ng`]).
    pub ng: [f32; 3],
    pub pad3: u32,
}

cl_layout!(LobeTask, "LobeTask", {
    x: "float[3]", material: "uint", s: "float[3]", lobe: "uint", t: "float[3]", query: "uint",
    n: "float[3]", pad0: "uint", wo: "float[3]", pad1: "uint", hemi: "float[3]", pad2: "uint",
    albedo: "float[3]", pattern: "uint", jitter: "float[2]", uv: "float[2]", ng: "float[3]",
    pad3: "uint",
});

impl LobeTask {
    pub fn frame(&self) -> Frame {
        Frame {
            s: Vec3::from_array(self.s),
            t: Vec3::from_array(self.t),
            n: Vec3::from_array(self.n),
        }
    }
}

/// The lobe tasks of a batch of gather points, in query order.
pub fn make_tasks(scene: &Scene, queries: &[MicroQuery]) -> Vec<LobeTask> {
    let mut out = Vec::with_capacity(queries.len());
    for (qi, q) in queries.iter().enumerate() {
        let material = &scene.materials[q.material as usize];
        let frame = Frame::from_normal(q.ns);
        let ctx = BsdfCtx {
            images: &scene.images,
            uv: q.uv,
        };
        let mut rng = Pcg32::new(hash_u64(q.seed), 0x5eed);
        let side = if q.wo.z >= 0.0 { 1.0 } else { -1.0 };
        for lobe in 0..material.lobe_count() {
            let hemi_sign = if material.lobe_transmits(lobe) {
                -side
            } else {
                side
            };
            let hemi = q.ns * hemi_sign;
            // The geometric side the lobe's directions leave by: the viewer's for reflection,
            // the other for transmission, as the ray-traced gather keeps them. Under a bent
            // shading normal that side and the hemisphere's can differ.
            let viewer_side = if q.ng.dot(frame.to_world(q.wo)) >= 0.0 {
                q.ng
            } else {
                -q.ng
            };
            let ng_side = if material.lobe_transmits(lobe) {
                -viewer_side
            } else {
                viewer_side
            };
            let j = rng.next_2d();
            let pattern = rng.next_u32();
            out.push(LobeTask {
                x: (q.p + ng_side * ray_epsilon(q.p)).to_array(),
                material: q.material,
                s: frame.s.to_array(),
                lobe: lobe as u32,
                t: frame.t.to_array(),
                query: qi as u32,
                n: frame.n.to_array(),
                wo: q.wo.to_array(),
                hemi: hemi.to_array(),
                albedo: material.lobe_albedo(&ctx, lobe).to_array(),
                pattern,
                jitter: j.to_array(),
                uv: q.uv.to_array(),
                ng: ng_side.to_array(),
                ..Default::default()
            });
        }
    }
    out
}

pub fn uv(t: &LobeTask) -> Vec2 {
    Vec2::from_array(t.uv)
}
