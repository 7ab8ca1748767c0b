//! Micro-buffers: one tiny importance-warped render of the point hierarchy per gather point and
//! lobe. Pixel (i, j) → unit square → concentric disc → polar parameters (u1 = ρ², u2 = φ/2π) →
//! the lobe's own `sample`, so every pixel carries probability mass 1/N and covers a solid angle of
//! about `1 / (N · pdf)`. Traversal refines nodes that cover more than `threshold` pixels
//! (`Ω · N · pdf`), splats the others through the lobe's analytic inverse with a depth test, and
//! resolves leaves larger than a pixel by ray–disc tests afterwards. The result is the buffer's sum.
//!
//! Written as plain functions over plain data: `micro.cl` mirrors them one to one.

use super::hierarchy::{
    FLAT_CONE_COS, Hierarchy, NODE_CLIPPED, NODE_TWO_SIDED, Node, clip_direction_unnormalised,
    clip_distance, left_leaves, right_child,
};
use crate::material::{BsdfCtx, Material};
use crate::math::{Frame, PI, Rgb, Vec2, Vec3};
use crate::sampling::{polar_params_to_square, square_to_polar_params};

pub const NO_NODE: u32 = u32::MAX;
/// Largest post-traversal list per buffer (the OpenCL kernel uses the same fixed size).
pub const MAX_POST: usize = 32;
/// Deepest traversal stack: the tree is balanced, so 2·log2(leaves) + slack is plenty.
pub const MAX_STACK: usize = 96;
/// A splat replaces a pixel's node only when nearer by more than this relative margin.
pub const DEPTH_TIE: f32 = 1.0 - 1e-5;

#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct TraversalStats {
    pub buffers: u64,
    pub visits: u64,
    pub splats: u64,
    pub post_leaves: u64,
    pub empty_pixels: u64,
    pub pixels: u64,
}

impl TraversalStats {
    pub fn add(&mut self, o: &TraversalStats) {
        self.buffers += o.buffers;
        self.visits += o.visits;
        self.splats += o.splats;
        self.post_leaves += o.post_leaves;
        self.empty_pixels += o.empty_pixels;
        self.pixels += o.pixels;
    }
}

/// Scratch space of one micro-buffer, reused across gather points.
#[derive(Clone, Debug)]
pub struct MicroBuffer {
    pub res: u32,
    pub depth: Vec<f32>,
    pub index: Vec<u32>,
    /// World-space direction of each pixel's sample and its weight `f·cos/pdf`.
    pub dir: Vec<Vec3>,
    pub weight: Vec<Rgb>,
}

impl MicroBuffer {
    pub fn new(res: u32) -> Self {
        let n = (res * res) as usize;
        MicroBuffer {
            res,
            depth: vec![f32::INFINITY; n],
            index: vec![NO_NODE; n],
            dir: vec![Vec3::ZERO; n],
            weight: vec![Rgb::ZERO; n],
        }
    }
}

/// One lobe of one gather point, as the traversal sees it.
pub struct LobeQuery<'a> {
    /// Origin of the buffer's rays (the gather point, nudged off its surface to the lobe's side).
    pub x: Vec3,
    pub frame: Frame,
    pub wo: Vec3,
    pub material: &'a Material,
    pub ctx: BsdfCtx<'a>,
    pub lobe: usize,
    /// Unit normal of the hemisphere this lobe samples.
    pub hemi: Vec3,
}

/// Column and row of the buffer's pixel containing unit-square point `sq`.
#[inline]
pub fn square_to_pixel(sq: Vec2, res: u32) -> (i32, i32) {
    let i = ((sq.x * res as f32) as i32).clamp(0, res as i32 - 1);
    let j = ((sq.y * res as f32) as i32).clamp(0, res as i32 - 1);
    (i, j)
}

/// Solid angle of a sphere of radius `r` seen from distance `d` (> r).
#[inline]
pub fn sphere_solid_angle(r: f32, d: f32) -> f32 {
    let s = (r / d).min(1.0);
    // 2π(1 − cos β), written to stay accurate for small spheres.
    2.0 * PI * s * s / (1.0 + (1.0 - s * s).max(0.0).sqrt())
}

/// True when the node cannot be seen from `x` in hemisphere `hemi`: entirely below the horizon,
/// flat and seen exactly edge-on (the gather point's own plane), or back-facing (one-sided only).
#[inline]
pub fn culled(node: &Node, x: Vec3, hemi: Vec3, d: f32) -> bool {
    let c = node.center();
    let v = c - x;
    if v.dot(hemi) < -node.radius {
        return true;
    }
    let a = node.axis();
    if node.cone_cos >= FLAT_CONE_COS {
        // The gather point sits `ray_epsilon` off its surface; allow for that and for rounding.
        let eps = 1e-3 * node.radius + 2.0 * crate::math::ray_epsilon(x);
        if (x - c).dot(a).abs() <= node.slab + eps {
            return true;
        }
    }
    if node.flags & NODE_TWO_SIDED == 0 && d > node.radius {
        // Back-facing when the angle between the axis and the direction to x exceeds
        // 90° + α + β (α: cone half-angle, β: the sphere's angular radius), i.e. when
        // cos(angle) < −sin(α + β) while α + β < 90°. Written without inverse trigonometry.
        let cos_to_x = (x - c).dot(a) / d;
        let (ca, sb) = (node.cone_cos, (node.radius / d).min(1.0));
        let (sa, cb) = (
            (1.0 - ca * ca).max(0.0).sqrt(),
            (1.0 - sb * sb).max(0.0).sqrt(),
        );
        let cos_sum = ca * cb - sa * sb;
        let sin_sum = sa * cb + ca * sb;
        if cos_sum > 0.0 && cos_to_x < -sin_sum {
            return true;
        }
    }
    false
}

/// Leaves closer to the gather point than this many disc radii may be overhangs (see
/// [`overhang`]).
pub const OVERHANG_RADII: f32 = 3.0;

/// An overhang's normal turns at most this far from the gather point's hemisphere (cosine):
/// up to a little past perpendicular, the other face of a convex edge or groove.
pub const OVERHANG_FACING: f32 = -0.25;

/// True for a leaf disc that, at point-blank range, shows the gather point its back while facing
/// about the way the gather point's own surface does (from the same direction to a little past
/// perpendicular): the disc of a neighbouring facet of a curved surface or of the other face of a
/// convex edge, reaching past its triangle's edge into the space in front of the gather point.
/// The real surface has nothing there (ray tracing sees past it), and its back would blacken, or
/// light with the other side's radiance, much of the buffer. Measured on the living room's grooved
/// paneling and Sponza (2 cores, R = 8, dev machine): with 2 radii and facing > 0.5, neighbouring
/// paneling discs seen from behind owned hundreds of pixels; at 3 radii and −0.25 the living
/// room's gather went from relMSE 0.134 / mean 1.133 to 0.075 / 1.076 and Sponza's from 0.0153 /
/// 0.961 to 0.0122 / 0.991.
#[inline]
pub fn overhang(leaf: &Node, x: Vec3, hemi: Vec3, d: f32) -> bool {
    let a = leaf.axis();
    d < OVERHANG_RADII * leaf.radius
        && (x - leaf.center()).dot(a) < 0.0
        && hemi.dot(a) > OVERHANG_FACING
}

/// Largest lobe pdf at four points on the rim of the cone of half-angle asin(`sin_beta`) around
/// local direction `wl`.
pub fn rim_pdf_max(q: &LobeQuery, wl: Vec3, sin_beta: f32) -> f32 {
    let s = sin_beta.min(1.0);
    let c = (1.0 - s * s).max(0.0).sqrt();
    let f = Frame::from_normal(wl);
    let mut m = 0.0f32;
    for (a, b) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
        let w = wl * c + (f.s * a + f.t * b) * s;
        m = m.max(q.material.lobe_pdf(&q.ctx, q.lobe, q.wo, w));
    }
    m
}

/// Whether point `q` on a flat node's plane lies beyond the feature edge that clips its disc by
/// more than `slack`. Cheap first: a point nearer the centre than the clip line is kept without
/// decoding the line's direction; the direction is compared unnormalised (no square root).
#[inline]
pub fn clipped_away(node: &Node, q: Vec3, slack: f32) -> bool {
    if node.flags & NODE_CLIPPED == 0 {
        return false;
    }
    let h = q - node.center();
    let d = clip_distance(node.flags, node.radius) + slack;
    if h.length_squared() <= d * d {
        return false;
    }
    let m = clip_direction_unnormalised(node.flags);
    let s = h.dot(m);
    s > 0.0 && s * s > d * d * m.length_squared()
}

/// Ray–disc intersection distance (or infinity) for the leaf `node`.
#[inline]
pub fn ray_disc(node: &Node, x: Vec3, dir: Vec3) -> f32 {
    let n = node.axis();
    let denom = dir.dot(n);
    if denom.abs() < 1e-8 {
        return f32::INFINITY;
    }
    let t = (node.center() - x).dot(n) / denom;
    if t <= 0.0 {
        return f32::INFINITY;
    }
    let q = x + dir * t;
    if (q - node.center()).length_squared() <= node.radius * node.radius
        && !clipped_away(node, q, 0.0)
    {
        t
    } else {
        f32::INFINITY
    }
}

/// Where the ray `x + t·dir` meets the node, or infinity when it misses: a ray that passes
/// outside the node's bounding sphere misses (every leaf disc lies inside it, and most rays of a
/// splat's neighbourhood are rejected by this cheap test); otherwise a flat node is a disc of its
/// radius in its plane (plus its slab's slack), any other node a sphere of its coverage radius,
/// met at the ray's closest approach to the centre. Depths are distances along the pixel's ray, so
/// a large node whose centre lies off to the side still wins against a small one behind it.
#[inline]
pub fn coverage_depth(node: &Node, x: Vec3, dir: Vec3) -> f32 {
    let v = node.center() - x;
    let tc = v.dot(dir);
    let miss2 = v.length_squared() - tc * tc;
    if tc <= 0.0 || miss2 > node.radius * node.radius {
        return f32::INFINITY;
    }
    if node.cone_cos >= FLAT_CONE_COS {
        let denom = dir.dot(node.axis());
        if denom.abs() > 1e-6 {
            let t = v.dot(node.axis()) / denom;
            if t > 0.0 {
                let slack = node.slab * (1.0 - denom * denom).max(0.0).sqrt() / denom.abs();
                let r = node.radius + slack;
                let q = x + dir * t;
                return if (q - node.center()).length_squared() <= r * r
                    && !clipped_away(node, q, slack)
                {
                    t
                } else {
                    f32::INFINITY
                };
            }
        }
        return tc;
    }
    if miss2 <= node.slab * node.slab {
        tc
    } else {
        f32::INFINITY
    }
}

/// Splats node `i` into the 3×3 pixels around pixel `(pi, pj)` whose rays it actually covers
/// (with the depth at which each ray meets it), so that a node claims neither pixels beside a
/// silhouette nor only one of two pixels it straddles.
#[inline]
pub fn splat(node: &Node, i: u32, x: Vec3, (pi, pj): (i32, i32), buf: &mut MicroBuffer) {
    let res = buf.res as i32;
    for dj in -1..=1 {
        for di in -1..=1 {
            let (a, b) = (pi + di, pj + dj);
            if a < 0 || b < 0 || a >= res || b >= res {
                continue;
            }
            let k = (b * res + a) as usize;
            if buf.weight[k] == Rgb::ZERO {
                continue;
            }
            let t = coverage_depth(node, x, buf.dir[k]);
            // Coplanar nodes of one surface meet the ray at the same depth up to rounding: the
            // first keeps the pixel unless the newcomer is clearly nearer, so that rounding
            // (host vs device) cannot flip the choice.
            if t < buf.depth[k] * DEPTH_TIE {
                buf.depth[k] = t;
                buf.index[k] = i;
            }
        }
    }
}

/// Fills the pixel directions and weights of `buf` for a lobe; `jitter` ∈ [0,1)² offsets every
/// pixel's sample inside its pixel (one offset per gather point, so pixels stay disjoint).
pub fn setup_directions(q: &LobeQuery, jitter: Vec2, buf: &mut MicroBuffer) {
    let res = buf.res;
    for j in 0..res {
        for i in 0..res {
            let k = (j * res + i) as usize;
            let sq = Vec2::new(
                (i as f32 + jitter.x) / res as f32,
                (j as f32 + jitter.y) / res as f32,
            );
            let u = square_to_polar_params(sq);
            match q.material.lobe_sample(&q.ctx, q.lobe, q.wo, u) {
                Some((wi, w, _)) if w.is_finite() => {
                    buf.dir[k] = q.frame.to_world(wi);
                    buf.weight[k] = w;
                }
                _ => {
                    buf.dir[k] = Vec3::ZERO;
                    buf.weight[k] = Rgb::ZERO;
                }
            }
            buf.depth[k] = f32::INFINITY;
            buf.index[k] = NO_NODE;
        }
    }
}

/// Traverses the hierarchy into `buf` (depth + node index). Directions must be set up.
pub fn traverse(
    h: &Hierarchy,
    q: &LobeQuery,
    threshold: f32,
    buf: &mut MicroBuffer,
    stats: &mut TraversalStats,
) {
    if h.leaves == 0 {
        return;
    }
    let res = buf.res;
    let npix = (res * res) as f32;
    let mut stack = [(0u32, 0u32); MAX_STACK];
    let mut sp = 0usize;
    stack[sp] = (0, h.leaves);
    sp += 1;
    let mut post = [0u32; MAX_POST];
    let mut npost = 0usize;
    while sp > 0 {
        sp -= 1;
        let (i, n) = stack[sp];
        let node = &h.nodes[i as usize];
        stats.visits += 1;
        let v = node.center() - q.x;
        let d = v.length();
        if culled(node, q.x, q.hemi, d) || (n == 1 && overhang(node, q.x, q.hemi, d)) {
            continue;
        }
        let refine;
        let mut splat_px = None;
        if d <= node.radius {
            refine = true;
        } else {
            let w = v / d;
            let wl = q.frame.to_local(w);
            let omega = sphere_solid_angle(node.radius, d);
            let mut pdf = q.material.lobe_pdf(&q.ctx, q.lobe, q.wo, wl);
            if omega * npix * pdf <= threshold
                && omega * npix * pdf.max(crate::math::INV_PI) > threshold
            {
                // A wide node whose centre sits where the pdf is low (near the horizon, off a
                // glossy peak) may still reach where it is high: bound it by its rim too.
                pdf = pdf.max(rim_pdf_max(q, wl, node.radius / d));
            }
            let cover = omega * npix * pdf;
            if cover > threshold {
                refine = true;
            } else if let Some(u) = q.material.lobe_inverse(&q.ctx, q.lobe, q.wo, wl) {
                refine = false;
                splat_px = Some(square_to_pixel(polar_params_to_square(u), res));
            } else {
                // The centre falls outside the lobe's support: only a node straddling it (large
                // enough to reach into it) needs refining.
                refine = omega * npix > threshold;
            }
        }
        if refine {
            if n == 1 {
                if npost < MAX_POST {
                    post[npost] = i;
                    npost += 1;
                    continue;
                }
                // List full: fall back to a splat of the leaf's centre.
                let wl = q.frame.to_local(v / d.max(1e-20));
                splat_px = q
                    .material
                    .lobe_inverse(&q.ctx, q.lobe, q.wo, wl)
                    .map(|u| square_to_pixel(polar_params_to_square(u), res));
            } else if sp + 2 <= MAX_STACK {
                let nl = left_leaves(n);
                stack[sp] = (right_child(i, n), n - nl);
                stack[sp + 1] = (i + 1, nl);
                sp += 2;
                continue;
            }
        }
        if let Some(px) = splat_px {
            stats.splats += 1;
            splat(node, i, q.x, px, buf);
        }
    }
    // Post-traversal list: leaves larger than a pixel, resolved exactly per pixel.
    stats.post_leaves += npost as u64;
    for &leaf in &post[..npost] {
        let node = &h.nodes[leaf as usize];
        for k in 0..(res * res) as usize {
            if buf.weight[k] == Rgb::ZERO {
                continue;
            }
            let t = ray_disc(node, q.x, buf.dir[k]);
            if t < buf.depth[k] {
                buf.depth[k] = t;
                buf.index[k] = leaf;
            }
        }
    }
}

/// `(1/N) Σ_px L(node_px) · w_px`: the lobe's reflected radiance. Empty pixels add `background`.
pub fn sum(
    h: &Hierarchy,
    q: &LobeQuery,
    buf: &MicroBuffer,
    background: &dyn Fn(Vec3) -> Rgb,
    stats: &mut TraversalStats,
) -> Rgb {
    let n = (buf.res * buf.res) as usize;
    let mut acc = Rgb::ZERO;
    for k in 0..n {
        if buf.weight[k] == Rgb::ZERO {
            continue;
        }
        let l = if buf.index[k] == NO_NODE {
            stats.empty_pixels += 1;
            background(buf.dir[k])
        } else {
            h.nodes[buf.index[k] as usize].radiance_towards(q.x)
        };
        acc += l * buf.weight[k];
    }
    stats.pixels += n as u64;
    stats.buffers += 1;
    acc / n as f32
}
