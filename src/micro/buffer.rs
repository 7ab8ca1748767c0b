//! Micro-buffers: one tiny importance-warped render of the point hierarchy per gather point and
//! lobe. Pixel (i, j) → unit square → concentric disc → polar parameters (u1 = ρ², u2 = φ/2π) →
//! the lobe's own `sample`, so every pixel carries probability mass 1/N and covers a solid angle of
//! about `1 / (N · pdf)`; inside its pixel each sample sits where a multi-jittered pattern puts
//! it. Traversal refines nodes that cover more than `threshold` pixels (`Ω · N · pdf`), splats the others through the lobe's analytic inverse with a depth test, and
//! resolves leaves larger than a pixel by ray–disc tests afterwards. On the CPU, subtrees wholly
//! behind what the buffer already shows are skipped (an exact test against 4×4-pixel tiles). The
//! result is the buffer's sum.
//!
//! Written as plain functions over plain data: `micro.cl` mirrors them one to one.

use super::cover::{MaskView, VIEW_LINES, nearest_view, view_frames};
use super::hierarchy::{
    FLAT_CONE_COS, Hierarchy, NODE_CLIPPED, NODE_TWO_SIDED, Node, clip_direction_unnormalised,
    clip_distance, has_box, inner_rank, left_leaves, right_child, unpack_box,
};
use crate::material::{BsdfCtx, Material};
use crate::math::{Frame, PI, Rgb, Vec2, Vec3};
use crate::sampling::{multi_jittered, square_to_polar_params};

pub const NO_NODE: u32 = u32::MAX;
/// Largest post-traversal list per buffer (the OpenCL kernel uses the same fixed size).
pub const MAX_POST: usize = 32;
/// Deepest traversal stack: the tree is balanced, so 2·log2(leaves) + slack is plenty.
pub const MAX_STACK: usize = 96;
/// Relative depth margin of a tie ([`claimed_depth`]): coplanar nodes of one surface, overlapping
/// discs above all, meet a ray at the same depth up to rounding.
pub const DEPTH_TIE: f32 = 1.0 - 1e-5;

#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct TraversalStats {
    pub buffers: u64,
    pub visits: u64,
    pub splats: u64,
    pub post_leaves: u64,
    pub occluded: u64,
    pub empty_pixels: u64,
    pub pixels: u64,
}

impl TraversalStats {
    pub fn add(&mut self, o: &TraversalStats) {
        self.buffers += o.buffers;
        self.visits += o.visits;
        self.splats += o.splats;
        self.post_leaves += o.post_leaves;
        self.occluded += o.occluded;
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
    /// Occlusion tiles of `TILE`×`TILE` pixels: the cone around their sample directions and the
    /// farthest depth they show (refreshed lazily, `tile_dirty`).
    pub tiles: Vec<Tile>,
    pub tile_dirty: Vec<bool>,
    /// Tile of each pixel (no divisions on the splat's path).
    pub tile_index: Vec<u16>,
    /// Each tile's first pixel, width and height (no divisions on the occlusion test's path).
    pub tile_span: Vec<(u32, u8, u8)>,
    /// Whether the pixel holds a sample (its weight is not zero).
    pub live: Vec<bool>,
}

/// Side of an occlusion tile in pixels.
pub const TILE: u32 = 4;

/// A block of pixels as the occlusion test sees it.
#[derive(Clone, Copy, Debug)]
pub struct Tile {
    /// Axis and half-angle (cosine, sine) of a cone holding every sample direction of the tile;
    /// `cos = 2` marks a tile without samples.
    pub axis: Vec3,
    pub cos: f32,
    pub sin: f32,
    /// Largest depth of the tile's pixels with a sample.
    pub max_depth: f32,
}

impl MicroBuffer {
    pub fn new(res: u32) -> Self {
        let n = (res * res) as usize;
        let ntiles = (res.div_ceil(TILE) * res.div_ceil(TILE)) as usize;
        MicroBuffer {
            res,
            depth: vec![f32::INFINITY; n],
            index: vec![NO_NODE; n],
            dir: vec![Vec3::ZERO; n],
            weight: vec![Rgb::ZERO; n],
            tiles: vec![
                Tile {
                    axis: Vec3::Z,
                    cos: 2.0,
                    sin: 0.0,
                    max_depth: f32::INFINITY,
                };
                ntiles
            ],
            tile_dirty: vec![false; ntiles],
            tile_index: (0..n)
                .map(|k| {
                    let (i, j) = (k as u32 % res, k as u32 / res);
                    ((j / TILE) * res.div_ceil(TILE) + i / TILE) as u16
                })
                .collect(),
            tile_span: (0..ntiles)
                .map(|t| {
                    let tw = res.div_ceil(TILE) as usize;
                    let (i0, j0) = ((t % tw) as u32 * TILE, (t / tw) as u32 * TILE);
                    let (w, h) = ((i0 + TILE).min(res) - i0, (j0 + TILE).min(res) - j0);
                    (j0 * res + i0, w as u8, h as u8)
                })
                .collect(),
            live: vec![false; n],
        }
    }

    /// Tile of pixel `k`.
    #[inline]
    pub fn tile_of(&self, k: usize) -> usize {
        self.tile_index[k] as usize
    }

    /// Pixel indices of tile `t`.
    pub fn tile_pixels(&self, t: usize) -> impl Iterator<Item = usize> + use<> {
        self.tile_rows(t).flatten()
    }

    /// Pixel index ranges of tile `t`'s rows (slices of the per-pixel arrays).
    #[inline]
    pub fn tile_rows(&self, t: usize) -> impl Iterator<Item = std::ops::Range<usize>> + use<> {
        let (first, width, rows) = self.tile_span[t];
        let (first, width, res) = (first as usize, width as usize, self.res as usize);
        (0..rows as usize).map(move |r| first + r * res..first + r * res + width)
    }

    /// Writes pixel `k`'s owner and depth.
    #[inline]
    pub fn set(&mut self, k: usize, depth: f32, node: u32) {
        self.depth[k] = depth;
        self.index[k] = node;
        let t = self.tile_of(k);
        self.tile_dirty[t] = true;
    }

    /// Bounding cones of every tile's sample directions (after the directions are set up).
    pub fn setup_tiles(&mut self) {
        for t in 0..self.tiles.len() {
            let mut sum = Vec3::ZERO;
            for k in self.tile_pixels(t) {
                sum += self.dir[k];
            }
            let axis = sum.normalize_or_zero();
            // The dots are at most 1 up to rounding: a tile of one sample (or of parallel ones)
            // can make 1.0000001, which must not read as the "no samples" mark (cos > 1) and
            // leave its pixel out of the occlusion test (a rough dielectric's buffer lost a
            // pixel's node that way, the one task of 652 where CPU and OpenCL differed).
            let mut cos = 1.0f32;
            let mut any = false;
            for k in self.tile_pixels(t) {
                if self.live[k] {
                    cos = cos.min(axis.dot(self.dir[k]));
                    any = true;
                }
            }
            if axis == Vec3::ZERO {
                cos = -1.0;
            }
            // Rounding of the axis and dots: widen a little.
            let cos = if any { (cos - 1e-4).max(-1.0) } else { 2.0 };
            self.tiles[t] = Tile {
                axis,
                cos,
                sin: (1.0 - cos * cos).max(0.0).sqrt(),
                max_depth: f32::INFINITY,
            };
            self.tile_dirty[t] = false;
        }
    }

    /// Tile `t`'s farthest depth, refreshed if pixels changed since.
    #[inline]
    pub fn tile_max_depth(&mut self, t: usize) -> f32 {
        if self.tile_dirty[t] {
            let mut m = 0.0f32;
            for row in self.tile_rows(t) {
                for (&depth, &live) in self.depth[row.clone()].iter().zip(&self.live[row]) {
                    m = m.max(if live { depth } else { 0.0 });
                }
            }
            self.tiles[t].max_depth = m;
            self.tile_dirty[t] = false;
        }
        self.tiles[t].max_depth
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
    /// The geometric normal on the side the lobe's directions leave by. A pixel whose direction
    /// lies on its other side gets no sample: under a shading normal bent far from the
    /// geometric one (Sponza's smoothed mouldings), such rays would start inside the surface,
    /// and the ray-traced gather counts nothing for them.
    pub ng: Vec3,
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

/// A flat node whose axis makes at least this cosine with the gather point's hemisphere lies in
/// the gather point's own plane for [`culled`]'s edge-on test.
pub const EDGE_ON_OWN_PLANE: f32 = 0.9;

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
        // The gather point sits `ray_epsilon` off its own surface; allow for that and for
        // rounding there. Any other plane counts only when the point lies in it to rounding: a
        // wall met at a corner a millimetre away fills half the buffer, and culling it let the
        // rooms behind shine through (living room, a ceiling moulding 0.9 mm from its wall).
        let eps = if a.dot(hemi).abs() >= EDGE_ON_OWN_PLANE {
            1e-3 * node.radius + 2.0 * crate::math::ray_epsilon(x)
        } else {
            1e-5 * node.radius
        };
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
/// 0.961 to 0.0122 / 0.991. A disc that lies inside its own triangle ([`Node::inside_its_triangle`])
/// reaches nowhere the surface does not: it is a real lip over the gather point, and stays (the
/// living room's worst point read 1.10 against 0.23 with its lip culled).
#[inline]
pub fn overhang(leaf: &Node, x: Vec3, hemi: Vec3, d: f32) -> bool {
    let a = leaf.axis();
    !leaf.inside_its_triangle()
        && d < OVERHANG_RADII * leaf.radius
        && (x - leaf.center()).dot(a) < 0.0
        && hemi.dot(a) > OVERHANG_FACING
}

/// The lobe's pdf at local direction `wl`; `cosine`: the lobe is a cosine lobe (no dispatch).
#[inline]
fn lobe_pdf_at(q: &LobeQuery, cosine: bool, wl: Vec3) -> f32 {
    if cosine {
        q.material.cosine_lobe_pdf(q.wo, wl)
    } else {
        q.material.lobe_pdf(&q.ctx, q.lobe, q.wo, wl)
    }
}

/// The unit-square point of local direction `wl` ([`lobe_pdf_at`]'s twin for the inverse).
#[inline]
fn lobe_inverse_square_at(q: &LobeQuery, cosine: bool, wl: Vec3) -> Option<Vec2> {
    if cosine {
        q.material.cosine_lobe_inverse_square(q.wo, wl)
    } else {
        q.material.lobe_inverse_square(&q.ctx, q.lobe, q.wo, wl)
    }
}

/// Largest lobe pdf at four points on the rim of the cone of half-angle asin(`sin_beta`) around
/// local direction `wl`; `cosine`: the lobe is a cosine lobe ([`Material::lobe_is_cosine`]).
pub fn rim_pdf_max(q: &LobeQuery, cosine: bool, wl: Vec3, sin_beta: f32) -> f32 {
    let s = sin_beta.min(1.0);
    let c = (1.0 - s * s).max(0.0).sqrt();
    if cosine {
        // The four points' heights are wl.z·c ± wl.x·s and wl.z·c ± wl.y·s (the frame's tangents
        // have z = ∓wl.x and −wl.y): a pdf of the height alone peaks at the highest or, seen from
        // a two-sided surface's back, the lowest. The same values as below, a third of the cost.
        let m = wl.x.abs().max(wl.y.abs());
        let (hi, lo) = (wl.z * c + m * s, wl.z * c + (-m) * s);
        let pdf = |z: f32| q.material.cosine_lobe_pdf(q.wo, Vec3::new(0.0, 0.0, z));
        return pdf(hi).max(pdf(lo));
    }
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
/// met at the ray's closest approach to the centre. Both are cut to the node's box of its leaf
/// discs where the flags hold one ([`has_box`]). Depths are distances along the pixel's ray, so
/// a large node whose centre lies off to the side still wins against a small one behind it.
#[inline]
pub fn coverage_depth(node: &Node, x: Vec3, dir: Vec3) -> f32 {
    let v = node.center() - x;
    coverage_depth_from(node, v, v.length_squared(), x, dir)
}

/// [`coverage_depth`] given `v` = centre − `x` and `vv` = |v|² (a splat's pixels share them).
#[inline]
pub fn coverage_depth_from(node: &Node, v: Vec3, vv: f32, x: Vec3, dir: Vec3) -> f32 {
    let tc = v.dot(dir);
    let miss2 = vv - tc * tc;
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
                    && !boxed_away(node, q, slack + node.slab)
                {
                    // The slab's slack may put the plane's hit outside the sphere; the node's
                    // surface lies inside it, so no nearer than where the ray enters it.
                    t.max(tc - (node.radius * node.radius - miss2).max(0.0).sqrt())
                } else {
                    f32::INFINITY
                };
            }
        }
        return tc;
    }
    if miss2 > node.slab * node.slab {
        return f32::INFINITY;
    }
    if !has_box(node.flags) {
        return tc;
    }
    let (lo, hi) = unpack_box(node.flags, node.center(), node.radius);
    let (t0, t1) = box_span(lo, hi, x, dir);
    // Met inside the box: at the centre's depth, unless the box lies wholly before or after it.
    if t0 <= t1 {
        tc.clamp(t0, t1)
    } else {
        f32::INFINITY
    }
}

/// The part `[t0, t1]` of the ray `x + t·dir`, t ≥ 0, inside the box `lo…hi`; empty when t0 > t1.
#[inline]
pub fn box_span(lo: Vec3, hi: Vec3, x: Vec3, dir: Vec3) -> (f32, f32) {
    let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
    for k in 0..3 {
        // A ray along a face: a huge finite inverse keeps 0·∞ from making a NaN.
        let dk = if dir[k].abs() < 1e-30 { 1e-30 } else { dir[k] };
        let (a, b) = ((lo[k] - x[k]) / dk, (hi[k] - x[k]) / dk);
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    (t0, t1)
}

/// True when point `q` (on a flat node's plane) lies outside the node's box widened by `pad`.
#[inline]
pub fn boxed_away(node: &Node, q: Vec3, pad: f32) -> bool {
    if !has_box(node.flags) {
        return false;
    }
    let (lo, hi) = unpack_box(node.flags, node.center(), node.radius);
    q.cmplt(lo - pad).any() || q.cmpgt(hi + pad).any()
}

/// The depth a pixel keeps when node `i`, met at depth `t` by the ray `x + t·dir`, takes it from
/// node `shown` (met at `depth`); `None` when it does not. It takes the pixel when nearer by more
/// than the tie margin, or within it when its centre lies nearer the ray's hit than `shown`'s
/// does. A winner within the margin keeps the nearer of the two depths, so that the margin
/// cannot drift farther. So a pixel on overlapping coplanar discs
/// (their depths equal to rounding, far inside the margin) shows the disc nearest its hit, the
/// point whose area share holds it, in any drawing order. Before, the first disc drawn kept
/// the pixel, and the post-traversal list's exact depths left the pick to rounding: moving a
/// gather point by one ulp changed single living-room buffers by up to 7.6 %, as much as the CPU
/// and OpenCL gathers differed (BENCHMARKS, "Ties between overlapping discs").
#[inline]
pub fn claimed_depth(
    nodes: &[Node],
    i: u32,
    t: f32,
    x: Vec3,
    dir: Vec3,
    depth: f32,
    shown: u32,
) -> Option<f32> {
    if t < depth * DEPTH_TIE {
        return Some(t);
    }
    if t * DEPTH_TIE >= depth || shown == NO_NODE {
        return None;
    }
    let hit = x + dir * t;
    ((hit - nodes[i as usize].center()).length_squared()
        < (hit - nodes[shown as usize].center()).length_squared())
    .then_some(t.min(depth))
}

/// Splats node `i` into the 3×3 pixels around pixel `(pi, pj)` whose rays it actually covers
/// (with the depth at which each ray meets it) and also pass `covers(offset)`, the offset from
/// the node's centre to the ray's closest approach ([`super::cover::MaskView::covers`]): a node
/// claims neither pixels beside a silhouette nor only one of two pixels it straddles.
#[inline]
pub fn splat_where(
    nodes: &[Node],
    i: u32,
    x: Vec3,
    (pi, pj): (i32, i32),
    covers: impl Fn(Vec3) -> bool,
    buf: &mut MicroBuffer,
) {
    let node = &nodes[i as usize];
    let res = buf.res as i32;
    let v = node.center() - x;
    let vv = v.length_squared();
    // Half-open ranges: `..=` iterates with an extra exhaustion check per step.
    let (a0, a1) = ((pi - 1).max(0) as usize, (pi + 2).min(res) as usize);
    for b in (pj - 1).max(0) as usize..(pj + 2).min(res) as usize {
        let row = b * res as usize;
        for k in row + a0..row + a1 {
            if !buf.live[k] {
                continue;
            }
            let dir = buf.dir[k];
            let t = coverage_depth_from(node, v, vv, x, dir);
            // The common miss first, before the mask: no nearer, not even within the tie margin.
            if t * DEPTH_TIE >= buf.depth[k] || !covers(dir * v.dot(dir) - v) {
                continue;
            }
            if let Some(d) = claimed_depth(nodes, i, t, x, dir, buf.depth[k], buf.index[k]) {
                buf.set(k, d, i);
            }
        }
    }
}

/// Fills the pixel directions and weights of `buf` for a lobe. Each pixel's sample lies inside
/// the pixel, where the multi-jittered pattern `pattern` (seed) with offset `jitter` ∈ [0,1)² puts
/// it: pixels stay disjoint, and the buffer's samples are stratified on the fine scale too.
pub fn setup_directions(q: &LobeQuery, pattern: u32, jitter: Vec2, buf: &mut MicroBuffer) {
    let res = buf.res;
    for j in 0..res {
        for i in 0..res {
            let k = (j * res + i) as usize;
            let sq = multi_jittered(i, j, res, pattern, jitter);
            let u = square_to_polar_params(sq);
            let sample = q.material.lobe_sample(&q.ctx, q.lobe, q.wo, u);
            match sample.map(|(wi, w, _)| (q.frame.to_world(wi), w)) {
                Some((dir, w)) if w.is_finite() && dir.dot(q.ng) > 0.0 => {
                    buf.dir[k] = dir;
                    buf.weight[k] = w;
                }
                _ => {
                    buf.dir[k] = Vec3::ZERO;
                    buf.weight[k] = Rgb::ZERO;
                }
            }
            buf.live[k] = buf.weight[k] != Rgb::ZERO;
            buf.depth[k] = f32::INFINITY;
            buf.index[k] = NO_NODE;
        }
    }
    buf.setup_tiles();
}

/// True when no pixel ray through the node's bounding sphere can meet its surface before what the
/// pixel already shows: every descendant lies inside the sphere, so its depth along a ray is at
/// least where the ray enters the sphere. Exact, so culling changes no pixel. Tiles whose cone
/// misses the sphere's are skipped, tiles wholly nearer than the sphere pass at once; the rest are
/// tested pixel by pixel. Needs `d` (distance to the centre) > radius.
pub fn occluded(node: &Node, x: Vec3, d: f32, buf: &mut MicroBuffer) -> bool {
    let v = node.center() - x;
    let w = v / d;
    // Children's spheres lie inside up to rounding: widen a little.
    let r = node.radius * (1.0 + 1e-4);
    let sb = (r / d).min(1.0);
    let cb = (1.0 - sb * sb).max(0.0).sqrt();
    let near = d - r;
    let (d2, r2) = (d * d, r * r);
    for t in 0..buf.tiles.len() {
        let tile = buf.tiles[t];
        if tile.cos > 1.0 {
            continue;
        }
        // The cones are disjoint when the angle between the axes exceeds β + γ (both < 90° there).
        if tile.cos >= 0.0 && w.dot(tile.axis) < cb * tile.cos - sb * tile.sin {
            continue;
        }
        // A node within the tie margin behind a pixel's depth may still take it (claimed_depth).
        if buf.tile_max_depth(t) <= near * DEPTH_TIE {
            continue;
        }
        for row in buf.tile_rows(t) {
            if row_shows_farther(v, d2, r2, &buf.dir[row.clone()], &buf.depth[row]) {
                return false;
            }
        }
    }
    true
}

/// Whether some ray of a row of pixels (their directions and the depths they show) meets the
/// sphere of squared radius `r2` around `x + v` (`d2` = |v|²) before its depth: the sphere could
/// show there. Branch-free, and unrolled for full tile rows (the common case).
#[inline]
fn row_shows_farther(v: Vec3, d2: f32, r2: f32, dirs: &[Vec3], depth: &[f32]) -> bool {
    let pixel = |k: usize| {
        let tc = v.dot(dirs[k]);
        let m2 = d2 - tc * tc;
        let enter = tc - (r2 - m2).max(0.0).sqrt();
        (tc > 0.0) & (m2 <= r2) & (depth[k] > enter * DEPTH_TIE)
    };
    const FULL: usize = TILE as usize;
    const _: () = assert!(FULL == 4, "the full-row branch below tests four pixels");
    if dirs.len() == FULL && depth.len() == FULL {
        (pixel(0) | pixel(1)) | (pixel(2) | pixel(3))
    } else {
        (0..dirs.len().min(depth.len())).fold(false, |seen, k| seen | pixel(k))
    }
}

/// The occlusion test runs on nodes that cover more than this many times the threshold (their
/// subtrees are large) and on nodes straddling the lobe's support (mostly below the horizon,
/// hidden behind what lies near it). On smaller nodes it costs about what it saves (Sponza, R = 8,
/// dev machine: testing every refined node cut visits by a further 4 % and ran slower). Callgrind
/// (`tools/callgrind-gather.sh`, 100 k points), 2 / 4 / 8 / 16 here: R = 16 threshold 1 took
/// 3.26 / 3.08 / 3.06 / 3.11 G instructions (ff7777f); at 463d98a, R = 8 threshold 16 took
/// 725 / 686 / 677 / 677 M and R = 16 threshold 16 — / 2834 / 2733 / — M. At the default
/// threshold (1) 8 leaves 9 % more visits for about the same instructions, so 4 stays.
pub const OCCLUSION_COVER: f32 = 4.0;

/// What the traversal does with a node it pops, decided from the node and the lobe alone.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Visit {
    /// Culled (below the horizon, edge-on, back-facing) or an overhang leaf.
    Skip,
    /// Splat into the 3×3 pixels around this one.
    Splat((i32, i32)),
    /// Refine: descend (inner node) or put on the post-traversal list (leaf). `d` is the distance
    /// to the node's centre; `test_occlusion`: whether an occlusion test is worth its cost.
    Refine { d: f32, test_occlusion: bool },
}

/// The traversal's decision for node `node` with `n` leaves, from the node and the lobe alone:
/// what [`traverse_with`] then does with it depends on its stack and the buffer.
#[inline(always)]
pub fn visit(node: &Node, n: u32, q: &LobeQuery, cosine: bool, res: u32, threshold: f32) -> Visit {
    let npix = (res * res) as f32;
    let v = node.center() - q.x;
    let d = v.length();
    if culled(node, q.x, q.hemi, d) || (n == 1 && overhang(node, q.x, q.hemi, d)) {
        return Visit::Skip;
    }
    if d <= node.radius {
        // Never an occlusion test inside the sphere.
        return Visit::Refine {
            d,
            test_occlusion: false,
        };
    }
    let w = v / d;
    let wl = q.frame.to_local(w);
    let omega = sphere_solid_angle(node.radius, d);
    let mut pdf = lobe_pdf_at(q, cosine, wl);
    if omega * npix * pdf <= threshold && omega * npix * pdf.max(crate::math::INV_PI) > threshold {
        // A wide node whose centre sits where the pdf is low (near the horizon, off a glossy
        // peak) may still reach where it is high: bound it by its rim too.
        pdf = pdf.max(rim_pdf_max(q, cosine, wl, node.radius / d));
    }
    let cover = omega * npix * pdf;
    if cover > threshold {
        Visit::Refine {
            d,
            test_occlusion: cover > OCCLUSION_COVER * threshold,
        }
    } else if let Some(sq) = lobe_inverse_square_at(q, cosine, wl) {
        Visit::Splat(square_to_pixel(sq, res))
    } else if omega * npix > threshold {
        // The centre falls outside the lobe's support: only a node straddling it (large enough
        // to reach into it) needs refining.
        Visit::Refine {
            d,
            test_occlusion: true,
        }
    } else {
        Visit::Skip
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
    traverse_with(h, q, threshold, true, buf, stats)
}

/// [`traverse`], with or without the occlusion test ([`occluded`]; the OpenCL kernel has none).
/// The test is exact: the same pixels, node for node (where the post-traversal list fills up,
/// culling moves the time it is resolved, but coplanar ties go to the nearest centre in any
/// order).
pub fn traverse_with(
    h: &Hierarchy,
    q: &LobeQuery,
    threshold: f32,
    occlusion: bool,
    buf: &mut MicroBuffer,
    stats: &mut TraversalStats,
) {
    if h.leaves == 0 {
        return;
    }
    let res = buf.res;
    let cosine = q.material.lobe_is_cosine(q.lobe);
    let frames = view_frames();
    // (node, leaves, first leaf): the first leaf gives an inner node's cover-mask rank.
    let mut stack = [(0u32, 0u32, 0u32); MAX_STACK];
    let mut sp = 0usize;
    stack[sp] = (0, h.leaves, 0);
    sp += 1;
    let mut post = [0u32; MAX_POST];
    let mut npost = 0usize;
    while sp > 0 {
        sp -= 1;
        let (i, n, first) = stack[sp];
        let node = &h.nodes[i as usize];
        stats.visits += 1;
        match visit(node, n, q, cosine, res, threshold) {
            Visit::Skip => {}
            Visit::Splat(px) => {
                stats.splats += 1;
                let mask = (n > 1 && node.cone_cos < FLAT_CONE_COS && !h.cover_masks.is_empty())
                    .then(|| {
                        let line = nearest_view(node.center() - q.x);
                        let bits = h.cover_masks[inner_rank(i, first) as usize * VIEW_LINES + line];
                        MaskView::new(frames, bits, line, node.radius)
                    });
                splat_where(
                    &h.nodes,
                    i,
                    q.x,
                    px,
                    |m| mask.is_none_or(|k| k.covers(m)),
                    buf,
                );
            }
            Visit::Refine { .. } if n == 1 => {
                if npost == MAX_POST {
                    // List full: resolve it now, as the OpenCL kernel does.
                    for &leaf in &post {
                        resolve_leaf(&h.nodes, leaf, q.x, buf);
                    }
                    stats.post_leaves += npost as u64;
                    npost = 0;
                }
                post[npost] = i;
                npost += 1;
            }
            Visit::Refine { d, test_occlusion } => {
                if sp + 2 > MAX_STACK {
                    continue;
                }
                if occlusion && test_occlusion && occluded(node, q.x, d, buf) {
                    stats.occluded += 1;
                    continue;
                }
                let nl = left_leaves(n);
                stack[sp] = (right_child(i, n), n - nl, first + nl);
                stack[sp + 1] = (i + 1, nl, first);
                sp += 2;
            }
        }
    }
    // Post-traversal list: leaves larger than a pixel, resolved exactly per pixel.
    stats.post_leaves += npost as u64;
    for &leaf in &post[..npost] {
        resolve_leaf(&h.nodes, leaf, q.x, buf);
    }
}

/// Ray–disc tests of leaf `i` against every pixel of the buffer.
pub fn resolve_leaf(nodes: &[Node], i: u32, x: Vec3, buf: &mut MicroBuffer) {
    let node = &nodes[i as usize];
    for k in 0..buf.dir.len() {
        if !buf.live[k] {
            continue;
        }
        let t = ray_disc(node, x, buf.dir[k]);
        if let Some(d) = claimed_depth(nodes, i, t, x, buf.dir[k], buf.depth[k], buf.index[k]) {
            buf.set(k, d, i);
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A tile whose one sample's dot with its own axis rounds to just above 1 still holds a sample:
    /// the occlusion test must see its pixel (it read as an empty tile, and a rough dielectric's
    /// buffer lost the node that pixel shows on the OpenCL side).
    #[test]
    fn a_tile_of_one_sample_is_not_empty() {
        let dir = Vec3::new(0.060078785, -0.023027837, 0.997928);
        let axis = dir.normalize_or_zero();
        assert!(
            axis.dot(dir) > 1.0,
            "the case needs a dot that rounds above 1"
        );
        let mut buf = MicroBuffer::new(16);
        let k = 12 * 16 + 3; // pixel (3, 12)
        buf.dir[k] = dir;
        buf.live[k] = true;
        buf.weight[k] = Rgb::splat(1.0);
        buf.setup_tiles();
        let t = buf.tile_of(k);
        assert!(buf.tiles[t].cos <= 1.0, "cone cos {}", buf.tiles[t].cos);
        // A sphere the pixel's ray passes through, in front of an empty buffer: not occluded.
        let node = Node {
            center: (dir * 300.0).to_array(),
            radius: 10.0,
            axis: [0.0, 0.0, 1.0],
            cone_cos: 0.5,
            front: [1.0; 3],
            slab: 1.0,
            back: [0.0; 3],
            flags: 0,
        };
        assert!(!occluded(&node, Vec3::ZERO, 300.0, &mut buf));
        // Every other tile is empty.
        assert!((0..buf.tiles.len()).all(|u| u == t || buf.tiles[u].cos > 1.0));
    }
}
