//! The point hierarchy: a balanced binary BSP tree over the discs in *implicit pre-order* (no child
//! pointers): a subtree of `n` leaves occupies `2n − 1` consecutive nodes, its left child (with
//! `n/2` leaves) follows at `i + 1` and its right child at `i + 2·(n/2)`. Bounding spheres by the
//! two-sphere rule, normal cones, and radiance per side (averaged over the leaves facing it).

use super::cover::{self, VIEW_LINES};
use super::points::SurfacePoint;
use crate::math::{Rgb, Vec3};
use rayon::prelude::*;

/// Node flag: some leaf below is two-sided (its normal's sign is arbitrary, so no back-face
/// culling, and children may be flipped to tighten the cone).
pub const NODE_TWO_SIDED: u32 = 1;

/// Node flag (leaves and flat nodes): the disc is cut off by a line across it, a feature edge of
/// the surface (see [`crate::micro::points::feature_edges`]); bits 2…31 hold it ([`pack_clip`]).
/// Inner nodes without it hold their box there instead ([`pack_box`]).
pub const NODE_CLIPPED: u32 = 2;

/// Steps per axis of an inner node's box ([`pack_box`]): six insets of 5 bits.
pub const BOX_STEPS: u32 = 31;

/// Packs the axis-aligned box `lo…hi` of an inner node's leaf discs into the flag bits above
/// [`NODE_CLIPPED`] (inner nodes without a clip): per axis, how many steps of `2·radius / 31` each
/// face lies inside the cube around the bounding sphere, rounded so that the box only grows. The
/// sphere's proxy, a disc facing the ray, knows nothing of where in the sphere the surface lies;
/// the box does, for architecture's axis-aligned clusters above all (a floor-and-wall corner fills
/// a flat box, not the sphere around it). All zeros is the whole cube: no box.
pub fn pack_box(lo: Vec3, hi: Vec3, center: Vec3, radius: f32) -> u32 {
    let step = 2.0 * radius / BOX_STEPS as f32;
    // (A NaN from a zero step casts to 0: no inset.)
    let inset = |gap: f32| ((gap / step - 1e-3).floor().clamp(0.0, BOX_STEPS as f32)) as u32;
    let mut bits = 0;
    for k in 0..3 {
        bits |= inset(lo[k] - (center[k] - radius)) << (2 + 5 * k);
        bits |= inset(center[k] + radius - hi[k]) << (17 + 5 * k);
    }
    bits
}

/// The box of a node whose flags hold one ([`pack_box`]), as `(lo, hi)`.
#[inline]
pub fn unpack_box(flags: u32, center: Vec3, radius: f32) -> (Vec3, Vec3) {
    let step = 2.0 * radius / BOX_STEPS as f32;
    let inset = |b: u32| ((flags >> b) & BOX_STEPS) as f32 * step;
    let lo = Vec3::new(inset(2), inset(7), inset(12)) + (center - radius);
    let hi = (center + radius) - Vec3::new(inset(17), inset(22), inset(27));
    (lo, hi)
}

/// Whether a node's flag bits above [`NODE_CLIPPED`] hold a box ([`pack_box`]).
#[inline]
pub fn has_box(flags: u32) -> bool {
    flags & NODE_CLIPPED == 0 && flags >> 2 != 0
}

/// The axis-aligned box of discs (centre `p`, normal `n`, radius `r`): each disc reaches
/// `r·√(1 − n_k²)` along axis k.
fn disc_box(points: &[SurfacePoint]) -> (Vec3, Vec3) {
    let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for p in points {
        let reach = (Vec3::ONE - p.n * p.n).max(Vec3::ZERO).map(f32::sqrt) * p.radius;
        lo = lo.min(p.p - reach);
        hi = hi.max(p.p + reach);
    }
    (lo, hi)
}

/// Packs a leaf's clip (unit in-plane direction `m` across the edge, distance `d` < `radius`)
/// into the flag bits above [`NODE_CLIPPED`]: `m` octahedrally in 2 × 10 bits (≈ 0.2°), `d` as a
/// fraction of the radius in 10 bits, rounded down so the kept part never grows.
pub fn pack_clip(m: Vec3, d: f32, radius: f32) -> u32 {
    let l1 = m.x.abs() + m.y.abs() + m.z.abs();
    let (mut u, mut v) = (m.x / l1, m.y / l1);
    if m.z < 0.0 {
        let (ou, ov) = (u, v);
        u = (1.0 - ov.abs()) * if ou >= 0.0 { 1.0 } else { -1.0 };
        v = (1.0 - ou.abs()) * if ov >= 0.0 { 1.0 } else { -1.0 };
    }
    let q = |x: f32| (((x * 0.5 + 0.5) * 1023.0).round() as u32).min(1023);
    let f = ((d / radius).clamp(0.0, 1.0) * 1023.0).floor() as u32;
    (q(u) << 2) | (q(v) << 12) | (f.min(1023) << 22)
}

/// Distance from the centre to the clip line of a node with [`NODE_CLIPPED`].
#[inline]
pub fn clip_distance(flags: u32, radius: f32) -> f32 {
    ((flags >> 22) & 1023) as f32 * (1.0 / 1023.0) * radius
}

/// Direction across the clip line of a node with [`NODE_CLIPPED`], not normalised.
#[inline]
pub fn clip_direction_unnormalised(flags: u32) -> Vec3 {
    let dq = |b: u32| ((flags >> b) & 1023) as f32 * (2.0 / 1023.0) - 1.0;
    let (u, v) = (dq(2), dq(12));
    let z = 1.0 - u.abs() - v.abs();
    let t = (-z).max(0.0);
    let x = u + if u >= 0.0 { -t } else { t };
    let y = v + if v >= 0.0 { -t } else { t };
    Vec3::new(x, y, z)
}

/// The clip of a node with [`NODE_CLIPPED`]: unit direction across the line, distance to it.
#[cfg(test)]
fn unpack_clip(flags: u32, radius: f32) -> (Vec3, f32) {
    (
        clip_direction_unnormalised(flags).normalize(),
        clip_distance(flags, radius),
    )
}

/// Nodes whose normal cone is narrower than this (cosine) count as flat when their slab is thin.
pub const FLAT_CONE_COS: f32 = 0.9999;

/// One node, shared bit for bit with the OpenCL kernels (its OpenCL typedef is generated from
/// the `cl_layout!` below; a layout test checks it on the device). 64 bytes, aligned to a cache line so that a visit
/// touches one line, not two.
#[repr(C, align(64))]
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    bytemuck::Pod,
    bytemuck::Zeroable,
    serde::Serialize,
    serde::Deserialize,
)]
pub struct Node {
    /// Bounding sphere (for a leaf: the disc's centre and radius).
    pub center: [f32; 3],
    pub radius: f32,
    /// Normal-cone axis (a leaf: the disc normal).
    pub axis: [f32; 3],
    /// Cosine of the cone's half-angle (1 for a leaf).
    pub cone_cos: f32,
    /// Outgoing radiance seen from the `+axis` side: for a leaf its front; for an inner node the
    /// mean over the leaves that face that side (flat nodes: of the layer on that side).
    pub front: [f32; 3],
    /// Flat nodes (`cone_cos ≥ FLAT_CONE_COS`): half-thickness of the leaf centres along `axis`
    /// (0 for a leaf; −0 for a leaf whose disc lies inside its triangle,
    /// [`Node::inside_its_triangle`]). Other nodes: the radius of a disc of the area the node
    /// shows (its surface area times [`cover_fraction`]), which splatting uses as its coverage.
    pub slab: f32,
    /// Outgoing radiance seen from the `−axis` side.
    pub back: [f32; 3],
    /// [`NODE_TWO_SIDED`], [`NODE_CLIPPED`] and, for a clipped leaf or flat node, its clip; for
    /// any other inner node, its box ([`pack_box`]).
    pub flags: u32,
}

crate::cl_layout!(Node, "Node", {
    center: "float[3]", radius: "float", axis: "float[3]", cone_cos: "float",
    front: "float[3]", slab: "float", back: "float[3]", flags: "uint",
});

impl Node {
    /// A leaf whose disc, cut by its clip, lies wholly in its own triangle
    /// ([`SurfacePoint::inside`]): it covers nothing but surface. Kept in the sign of the leaf's
    /// zero slab, where the OpenCL twin reads it with `signbit`: a leaf has no flag bit left.
    #[inline]
    pub fn inside_its_triangle(&self) -> bool {
        self.slab.is_sign_negative()
    }
    pub fn center(&self) -> Vec3 {
        Vec3::from_array(self.center)
    }
    pub fn axis(&self) -> Vec3 {
        Vec3::from_array(self.axis)
    }
    /// Radiance seen from point `x`: the side of the node's axis `x` is on.
    pub fn radiance_towards(&self, x: Vec3) -> Rgb {
        if (x - self.center()).dot(self.axis()) >= 0.0 {
            Rgb::from_array(self.front)
        } else {
            Rgb::from_array(self.back)
        }
    }
}

#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct Hierarchy {
    pub nodes: Vec<Node>,
    /// Host-side: total disc area under each node (radiance averaging weights).
    pub area: Vec<f32>,
    /// The surface points in leaf order (leaf k is `points[k]`).
    pub points: Vec<SurfacePoint>,
    pub leaves: u32,
    /// [`cover::VIEW_LINES`] cover masks per inner node, by its rank among the inner nodes in
    /// pre-order (node index minus its first leaf, [`inner_rank`]); all set for flat nodes, which
    /// do not use them.
    pub cover_masks: Vec<u64>,
}

/// Rank of inner node `i`, whose first leaf is `first`, among the inner nodes in pre-order: the
/// nodes before it are `first` leaves and this many inner nodes.
#[inline]
pub fn inner_rank(i: u32, first: u32) -> u32 {
    i - first
}

/// Fraction of a curved node's surface area that its coverage disc stands for. A convex cluster
/// (normals pointing away from its centre: a column) shows about its whole area's disc, its
/// silhouette; a concave one (normals towards the centre: a room's corner, a sofa's seat seen
/// from the room) shows half of it, a sheet's mean projected area A·E|cos θ| = A/2, and a disc of
/// the whole area stands in front of what the rays meet. At threshold 16 a third of the gathered
/// light came from such pixels (BENCHMARKS, 2026-12-17). Linear in the area-weighted mean cosine
/// between the leaves' normals and their directions from the centre, from 1/2 at −1 to 1 at +1.
pub fn cover_fraction(center: Vec3, leaves: &[SurfacePoint]) -> f32 {
    let (mut sum, mut weight) = (0.0f32, 0.0f32);
    for p in leaves {
        let d = p.p - center;
        let len = d.length();
        if len > 0.0 {
            sum += p.area * p.n.dot(d) / len;
            weight += p.area;
        }
    }
    let convexity = if weight > 0.0 { sum / weight } else { 1.0 };
    (0.75 + 0.25 * convexity).clamp(0.5, 1.0)
}

/// Number of leaves of the left child of a node with `n` leaves.
#[inline]
pub fn left_leaves(n: u32) -> u32 {
    n / 2
}

/// Index of the right child of node `i` with `n` leaves.
#[inline]
pub fn right_child(i: u32, n: u32) -> u32 {
    i + 2 * left_leaves(n)
}

/// Smallest sphere containing two spheres.
pub fn merge_spheres(c1: Vec3, r1: f32, c2: Vec3, r2: f32) -> (Vec3, f32) {
    let d = (c2 - c1).length();
    if d + r2 <= r1 {
        return (c1, r1);
    }
    if d + r1 <= r2 {
        return (c2, r2);
    }
    let r = (d + r1 + r2) * 0.5;
    let c = if d > 0.0 {
        c1 + (c2 - c1) * ((r - r1) / d)
    } else {
        c1
    };
    // A hair of slack keeps float rounding from letting a child poke out.
    (c, r * (1.0 + 1e-6))
}

/// Leaf radiance per side and two-sidedness, supplied by whoever lights the points.
#[derive(Clone, Copy, Debug, Default)]
pub struct LeafShade {
    pub front: Rgb,
    pub back: Rgb,
    pub two_sided: bool,
}

struct Built {
    node: Node,
    area: f32,
}

fn leaf(p: &SurfacePoint, s: &LeafShade) -> Node {
    Node {
        center: p.p.to_array(),
        radius: p.radius,
        axis: p.n.to_array(),
        cone_cos: 1.0,
        front: s.front.to_array(),
        // See `Node::inside_its_triangle`.
        slab: if p.inside { -0.0 } else { 0.0 },
        back: s.back.to_array(),
        flags: if s.two_sided { NODE_TWO_SIDED } else { 0 }
            | p.clip
                .map_or(0, |(m, d)| NODE_CLIPPED | pack_clip(m, d, p.radius)),
    }
}

fn merge(a: &Node, aa: f32, b: &Node, ba: f32) -> Node {
    let two = (a.flags | b.flags) & NODE_TWO_SIDED != 0;
    // Clips are not inherited: flat inner nodes get their own with their slabs.
    let (na, mut nb) = (a.axis(), b.axis());
    // Two-sided surfaces have no preferred normal sign: flip b to agree with a.
    if two && na.dot(nb) < 0.0 {
        nb = -nb;
    }
    let sum = na * aa + nb * ba;
    let axis = if sum.length_squared() > 1e-20 {
        sum.normalize()
    } else {
        na
    };
    let half =
        |n: Vec3, cos: f32| axis.dot(n).clamp(-1.0, 1.0).acos() + cos.clamp(-1.0, 1.0).acos();
    let angle = half(na, a.cone_cos)
        .max(half(nb, b.cone_cos))
        .min(std::f32::consts::PI);
    let (c, r) = merge_spheres(a.center(), a.radius, b.center(), b.radius);
    // Radiance comes later, from the leaves ([`Hierarchy::compute_slabs_and_radiance`]).
    Node {
        center: c.to_array(),
        radius: r,
        axis: axis.to_array(),
        cone_cos: angle.cos(),
        front: [0.0; 3],
        slab: 0.0,
        back: [0.0; 3],
        flags: if two { NODE_TWO_SIDED } else { 0 },
    }
}

/// Builds the subtree over `idx` into `out` (pre-order); returns its root's summary.
fn build_rec(
    out: &mut [Node],
    area: &mut [f32],
    idx: &mut [u32],
    pts: &[SurfacePoint],
    shade: &[LeafShade],
) -> Built {
    let n = idx.len();
    if n == 1 {
        let p = &pts[idx[0] as usize];
        out[0] = leaf(p, &shade[idx[0] as usize]);
        area[0] = p.area;
        return Built {
            node: out[0],
            area: p.area,
        };
    }
    // Axis of maximum extent, median split (select, not sort).
    let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for &i in idx.iter() {
        lo = lo.min(pts[i as usize].p);
        hi = hi.max(pts[i as usize].p);
    }
    let ext = hi - lo;
    let axis = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    let nl = left_leaves(n as u32) as usize;
    idx.select_nth_unstable_by(nl, |&a, &b| {
        pts[a as usize].p[axis].total_cmp(&pts[b as usize].p[axis])
    });
    let (il, ir) = idx.split_at_mut(nl);
    let (root, rest) = out.split_at_mut(1);
    let (ol, or) = rest.split_at_mut(2 * nl - 1);
    let (aroot, arest) = area.split_at_mut(1);
    let (al, ar) = arest.split_at_mut(2 * nl - 1);
    let (l, r) = if n > 8192 {
        rayon::join(
            || build_rec(ol, al, il, pts, shade),
            || build_rec(or, ar, ir, pts, shade),
        )
    } else {
        (
            build_rec(ol, al, il, pts, shade),
            build_rec(or, ar, ir, pts, shade),
        )
    };
    let node = merge(&l.node, l.area, &r.node, r.area);
    root[0] = node;
    aroot[0] = l.area + r.area;
    Built {
        node,
        area: l.area + r.area,
    }
}

impl Hierarchy {
    /// Builds the hierarchy over `points`, with `shade[i]` the radiance of point `i`, with cover
    /// masks.
    pub fn build(points: Vec<SurfacePoint>, shade: &[LeafShade]) -> Self {
        Self::build_with(points, shade, true)
    }

    /// [`build`](Self::build), with or without cover masks (without, curved nodes cover their
    /// coverage disc wherever it reaches).
    pub fn build_with(points: Vec<SurfacePoint>, shade: &[LeafShade], cover_masks: bool) -> Self {
        assert_eq!(points.len(), shade.len());
        let n = points.len();
        if n == 0 {
            return Hierarchy {
                nodes: vec![],
                area: vec![],
                points,
                leaves: 0,
                cover_masks: vec![],
            };
        }
        let mut nodes = vec![Node::default(); 2 * n - 1];
        let mut area = vec![0.0f32; 2 * n - 1];
        let mut idx: Vec<u32> = (0..n as u32).collect();
        build_rec(&mut nodes, &mut area, &mut idx, &points, shade);
        // Leaf order = the order the split left the indices in; keep the points that way.
        let ordered: Vec<SurfacePoint> = idx.iter().map(|&i| points[i as usize]).collect();
        let mut h = Hierarchy {
            nodes,
            area,
            points: ordered,
            leaves: n as u32,
            cover_masks: vec![],
        };
        h.compute_slabs_and_radiance();
        if cover_masks {
            h.compute_cover_masks();
        }
        h
    }

    /// Every curved inner node's cover masks ([`cover`]); geometry only, so relighting keeps them.
    /// [`visit`](Self::visit) goes in pre-order, so the inner nodes come in rank order and each
    /// writes straight into its own slot.
    fn compute_cover_masks(&mut self) {
        let mut spans = Vec::with_capacity(self.leaves as usize);
        self.visit(|i, n, first| {
            if n > 1 {
                debug_assert_eq!(inner_rank(i, first) as usize, spans.len());
                spans.push((i, n, first));
            }
        });
        let mut masks = vec![u64::MAX; spans.len() * VIEW_LINES];
        masks
            .par_chunks_mut(VIEW_LINES)
            .zip(spans.par_iter())
            .for_each(|(slot, &(i, n, first))| {
                let node = &self.nodes[i as usize];
                if node.cone_cos < FLAT_CONE_COS {
                    let leaves = &self.points[first as usize..(first + n) as usize];
                    slot.copy_from_slice(&cover::cover_masks(node, leaves));
                }
            });
        self.cover_masks = masks;
    }

    /// Every inner node's radiance per side, from its leaves; and its slab: for nearly-parallel
    /// nodes half the spread of their leaf planes along the axis, for the others the coverage
    /// radius (see [`Node::slab`]).
    fn compute_slabs_and_radiance(&mut self) {
        let mut spans = Vec::with_capacity(self.nodes.len());
        self.visit(|i, n, first| spans.push((i, n, first)));
        let leaf_node = self.leaf_nodes();
        // (node, slab, radiance per side (+axis, −axis), flag bits above NODE_TWO_SIDED: a flat
        // node's clip or a box)
        type Update = (u32, f32, Option<(Rgb, Rgb)>, u32);
        let updates: Vec<Update> = spans
            .par_iter()
            .map(|&(i, n, first)| {
                let node = &self.nodes[i as usize];
                if n == 1 {
                    // A leaf keeps its slab, whose sign says it lies inside its triangle.
                    return (i, node.slab, None, 0);
                }
                if node.cone_cos < FLAT_CONE_COS {
                    // Not flat: the slot holds the coverage radius instead: that of a disc of the
                    // area the node shows, never more than the sphere.
                    let range = first as usize..(first + n) as usize;
                    let f = cover_fraction(node.center(), &self.points[range.clone()]);
                    let coverage = (self.area[i as usize] * f / std::f32::consts::PI)
                        .sqrt()
                        .min(node.radius);
                    let (lo, hi) = disc_box(&self.points[range.clone()]);
                    let sides = facing_radiance(
                        node.axis(),
                        range.map(|k| (&self.points[k], &self.nodes[leaf_node[k] as usize])),
                    );
                    let bits = pack_box(lo, hi, node.center(), node.radius);
                    return (i, coverage, Some(sides), bits);
                }
                let a = node.axis();
                let range = first as usize..(first + n) as usize;
                let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
                for p in &self.points[range.clone()] {
                    let h = p.p.dot(a);
                    lo = lo.min(h);
                    hi = hi.max(h);
                }
                // Parallel layers (the two faces of a wall, a floor under a table top): a viewer
                // on the +axis side sees the top layer, one on the −axis side the bottom layer, so
                // each side's radiance comes from its own layer, not from a mix of both.
                // Within about two disc radii it is one surface: every leaf counts on both sides.
                let disc = self.points[first as usize].radius;
                let delta = if hi - lo < 2.0 * disc {
                    hi - lo
                } else {
                    0.25 * (hi - lo)
                };
                let (mut top, mut wt, mut bottom, mut wb) = (Rgb::ZERO, 0.0f32, Rgb::ZERO, 0.0f32);
                for k in range {
                    let p = &self.points[k];
                    let leaf = &self.nodes[leaf_node[k] as usize];
                    let (plus, minus) = if p.n.dot(a) >= 0.0 {
                        (leaf.front, leaf.back)
                    } else {
                        (leaf.back, leaf.front)
                    };
                    let h = p.p.dot(a);
                    if h >= hi - delta {
                        top += Rgb::from_array(plus) * p.area;
                        wt += p.area;
                    }
                    if h <= lo + delta {
                        bottom += Rgb::from_array(minus) * p.area;
                        wb += p.area;
                    }
                }
                let leaves = &self.points[first as usize..(first + n) as usize];
                let bits = match flat_node_clip(node, leaves) {
                    0 => {
                        let (box_lo, box_hi) = disc_box(leaves);
                        pack_box(box_lo, box_hi, node.center(), node.radius)
                    }
                    clip => clip,
                };
                (
                    i,
                    0.5 * (hi - lo),
                    Some((top / wt.max(1e-30), bottom / wb.max(1e-30))),
                    bits,
                )
            })
            .collect();
        for (i, s, layered, bits) in updates {
            let node = &mut self.nodes[i as usize];
            node.slab = s;
            if layered.is_some() {
                node.flags = (node.flags & NODE_TWO_SIDED) | bits;
            }
            if let Some((front, back)) = layered {
                node.front = front.to_array();
                node.back = back.to_array();
            }
        }
    }

    /// Rebuilds only the radiance of every node from new leaf shading (in leaf order), keeping the
    /// geometry: what animations with moving lights reuse.
    pub fn relight(&mut self, shade_in_leaf_order: &[LeafShade]) {
        for (i, s) in self.leaf_nodes().into_iter().zip(shade_in_leaf_order) {
            let node = &mut self.nodes[i as usize];
            node.front = s.front.to_array();
            node.back = s.back.to_array();
        }
        self.compute_slabs_and_radiance();
    }

    /// Node index of every leaf, in leaf order.
    pub fn leaf_nodes(&self) -> Vec<u32> {
        let mut v = vec![0u32; self.leaves as usize];
        self.visit(|i, n, first| {
            if n == 1 {
                v[first as usize] = i
            }
        });
        v
    }

    /// Calls `f(node_index, leaf_count, first_leaf)` for every node in pre-order.
    pub fn visit(&self, mut f: impl FnMut(u32, u32, u32)) {
        let mut stack = vec![(0u32, self.leaves, 0u32)];
        if self.leaves == 0 {
            return;
        }
        while let Some((i, n, first)) = stack.pop() {
            f(i, n, first);
            if n > 1 {
                let nl = left_leaves(n);
                stack.push((right_child(i, n), n - nl, first + nl));
                stack.push((i + 1, nl, first));
            }
        }
    }

    pub fn bytes(&self) -> usize {
        self.nodes.len() * std::mem::size_of::<Node>() + self.cover_masks.len() * 8
    }
}

/// The clip of a flat inner node whose leaves end at feature edges on one side (a wall patch at
/// a window's rim): the bounding disc that the node is splatted as would otherwise reach across
/// the rim. Direction: the mean of its leaves' clip directions in the node's plane; distance: the
/// farthest any leaf's kept disc reaches that way, so that no leaf's surface is cut. Returns the
/// flag bits ([`NODE_CLIPPED`] and the packed clip) or 0 when the clip would cut nothing.
fn flat_node_clip(node: &Node, leaves: &[SurfacePoint]) -> u32 {
    let a = node.axis();
    let mut m = Vec3::ZERO;
    for p in leaves {
        if let Some((lm, _)) = p.clip {
            m += lm * p.area;
        }
    }
    m -= a * m.dot(a);
    let Some(m) = m.try_normalize() else {
        return 0;
    };
    let c = node.center();
    let mut reach = f32::NEG_INFINITY;
    for p in leaves {
        let extent = match p.clip {
            Some((lm, d)) if lm.dot(m) > 0.9999 => d,
            _ => p.radius,
        };
        reach = reach.max((p.p - c).dot(m) + extent);
    }
    if reach > 0.0 && reach < 0.98 * node.radius {
        // (A step of the packing's rounding outwards: the packed distance is rounded down.)
        NODE_CLIPPED | pack_clip(m, reach + node.radius / 1023.0, node.radius)
    } else {
        0
    }
}

/// Radiance of a curved node seen from each side of its `axis`: the area-weighted mean over the
/// leaves that face that side. Closed one-sided geometry shows a viewer the faces turned towards
/// it and hides the others behind them (a column, both faces of a wall), so a plain area mean
/// that gave the −axis side every leaf's back would paint half of all such clusters black.
/// Two-sided leaves are treated alike: on closed meshes (Sponza's `twosided` walls and columns)
/// the back sides face inwards and stay hidden; open two-sided sheets are mostly flat, where the
/// layers of [`Hierarchy::compute_slabs_and_radiance`] see both sides. Only where no leaf faces a
/// side does that side show the leaves' backs.
fn facing_radiance<'a>(
    a: Vec3,
    leaves: impl Iterator<Item = (&'a SurfacePoint, &'a Node)>,
) -> (Rgb, Rgb) {
    // [plus facing, minus facing, plus backs, minus backs]: (Σ w·L, Σ w)
    let mut acc = [(Rgb::ZERO, 0.0f32); 4];
    let mut add = |slot: usize, l: [f32; 3], w: f32| {
        acc[slot].0 += Rgb::from_array(l) * w;
        acc[slot].1 += w;
    };
    for (p, leaf) in leaves {
        let c = p.n.dot(a);
        let w = p.area;
        if c >= 0.0 {
            add(0, leaf.front, w);
            add(3, leaf.back, w);
        } else {
            add(1, leaf.front, w);
            add(2, leaf.back, w);
        }
    }
    let side = |facing: (Rgb, f32), backs: (Rgb, f32)| {
        if facing.1 > 0.0 {
            facing.0 / facing.1
        } else {
            backs.0 / backs.1.max(1e-30)
        }
    };
    (side(acc[0], acc[2]), side(acc[1], acc[3]))
}

/// Parallel leaf shading helper: evaluates `f` for every point.
pub fn shade_points(
    points: &[SurfacePoint],
    f: impl Fn(&SurfacePoint) -> LeafShade + Sync,
) -> Vec<LeafShade> {
    points.par_iter().map(&f).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::micro::points::{PointParams, generate};

    /// A column's worth of outward normals keeps the whole area's disc, a corner seen from the
    /// room (normals towards the centre) half of it, a mixed cluster in between.
    #[test]
    fn cover_fraction_follows_convexity() {
        let point = |p: Vec3, n: Vec3| SurfacePoint {
            p,
            n,
            ns: n,
            radius: 0.01,
            area: 1.0,
            tri: 0,
            uv: crate::math::Vec2::ZERO,
            clip: None,
            inside: false,
        };
        let sphere: Vec<Vec3> = (0..200)
            .map(|k| {
                let z = 1.0 - 2.0 * (k as f32 + 0.5) / 200.0;
                let phi = k as f32 * 2.399_963;
                let r = (1.0 - z * z).sqrt();
                Vec3::new(r * phi.cos(), r * phi.sin(), z)
            })
            .collect();
        let out: Vec<_> = sphere.iter().map(|&d| point(d, d)).collect();
        let inward: Vec<_> = sphere.iter().map(|&d| point(d, -d)).collect();
        assert!((cover_fraction(Vec3::ZERO, &out) - 1.0).abs() < 1e-4);
        assert!((cover_fraction(Vec3::ZERO, &inward) - 0.5).abs() < 1e-4);
        // A room's corner: floor and wall facing the centre of their bounding sphere.
        let mut corner = vec![];
        for i in 0..10 {
            for j in 0..10 {
                let (a, b) = ((i as f32 + 0.5) / 10.0, (j as f32 + 0.5) / 10.0);
                corner.push(point(Vec3::new(a, b, 0.0), Vec3::Z));
                corner.push(point(Vec3::new(a, 0.0, b), Vec3::Y));
            }
        }
        let f = cover_fraction(Vec3::splat(0.5), &corner);
        assert!(f > 0.5 && f < 0.65, "{f}");
        let mixed: Vec<_> = out.iter().chain(&inward).copied().collect();
        assert!((cover_fraction(Vec3::ZERO, &mixed) - 0.75).abs() < 1e-4);
    }

    fn test_hierarchy(n: usize) -> Hierarchy {
        let s = crate::scene::cornell::cornell_box();
        let pts = generate(
            &s,
            &PointParams {
                points: n,
                candidates: 4,
                ..Default::default()
            },
        );
        let shade: Vec<LeafShade> = pts
            .iter()
            .enumerate()
            .map(|(i, p)| LeafShade {
                front: Rgb::new(p.p.x, p.p.y, (i % 7) as f32),
                back: Rgb::splat(0.1),
                two_sided: i % 3 == 0,
            })
            .collect();
        Hierarchy::build(pts, &shade)
    }

    /// A curved node's mask along a view line agrees with parallel rays cast at every leaf disc
    /// of the node (clips included): what a ray meets, the mask covers, and it claims a minority
    /// of what no ray meets. Cornell box, 5000 points (every leaf rasterised).
    #[test]
    fn cover_masks_agree_with_rays_cast_at_the_leaves() {
        let h = test_hierarchy(5000);
        let leaf_node = h.leaf_nodes();
        let (mut met, mut met_covered, mut empty, mut empty_covered) = (0u32, 0u32, 0u32, 0u32);
        let mut curved = 0;
        h.visit(|i, n, first| {
            let node = &h.nodes[i as usize];
            if !(2..=200).contains(&n) || node.cone_cos >= FLAT_CONE_COS {
                return;
            }
            curved += 1;
            let r = node.radius;
            for (line, f) in cover::view_frames().iter().enumerate() {
                let mask = h.cover_masks[inner_rank(i, first) as usize * VIEW_LINES + line];
                // One ray through the middle of each mask cell inside the sphere's disc.
                for j in 0..8 {
                    for k in 0..8 {
                        let (a, b) = ((k as f32 + 0.5) / 4.0 - 1.0, (j as f32 + 0.5) / 4.0 - 1.0);
                        if a * a + b * b > 1.0 {
                            continue;
                        }
                        let m = (f.s * a + f.t * b) * r;
                        let origin = node.center() + m - f.n * (3.0 * r);
                        let hit = (first..first + n).any(|l| {
                            let leaf = &h.nodes[leaf_node[l as usize] as usize];
                            crate::micro::buffer::ray_disc(leaf, origin, f.n).is_finite()
                        });
                        let covered = cover::mask_covers(mask, line, m, r);
                        if hit {
                            met += 1;
                            met_covered += u32::from(covered);
                        } else {
                            empty += 1;
                            empty_covered += u32::from(covered);
                        }
                    }
                }
            }
        });
        assert!(curved > 100, "{curved} curved nodes");
        let kept = met_covered as f64 / met as f64;
        let over = empty_covered as f64 / empty as f64;
        eprintln!("cover masks: {kept:.4} of met rays covered, {over:.4} of empty ones");
        assert!(kept > 0.99, "met rays covered: {kept}");
        // Discs are widened to how they look from up to 28° off the line: 23 % measured.
        assert!(over < 0.35, "empty rays covered: {over}");
    }

    #[test]
    fn implicit_children_visit_every_leaf_once_and_spheres_nest() {
        let h = test_hierarchy(5000);
        assert_eq!(h.nodes.len() as u32, 2 * h.leaves - 1);
        let mut seen = vec![0u32; h.leaves as usize];
        let mut visited = 0;
        h.visit(|i, n, first| {
            visited += 1;
            let node = h.nodes[i as usize];
            if n == 1 {
                seen[first as usize] += 1;
                let p = &h.points[first as usize];
                assert_eq!(
                    node.center,
                    p.p.to_array(),
                    "leaf {i} must be point {first}"
                );
            } else {
                for child in [i + 1, right_child(i, n)] {
                    let c = h.nodes[child as usize];
                    let d = (c.center() - node.center()).length();
                    assert!(
                        d + c.radius <= node.radius * (1.0 + 1e-4) + 1e-4,
                        "child {child} pokes out of {i}"
                    );
                }
            }
        });
        assert_eq!(visited, h.nodes.len());
        assert!(seen.iter().all(|&c| c == 1));
    }

    #[test]
    fn every_descendant_sphere_lies_inside_every_ancestor() {
        let h = test_hierarchy(600);
        fn check(h: &Hierarchy, i: u32, n: u32, ancestors: &mut Vec<u32>) {
            let node = h.nodes[i as usize];
            for &a in ancestors.iter() {
                let an = h.nodes[a as usize];
                let d = (node.center() - an.center()).length();
                assert!(
                    d + node.radius <= an.radius * (1.0 + 1e-3) + 1e-3,
                    "node {i} outside ancestor {a}"
                );
            }
            if n > 1 {
                ancestors.push(i);
                let nl = left_leaves(n);
                check(h, i + 1, nl, ancestors);
                check(h, right_child(i, n), n - nl, ancestors);
                ancestors.pop();
            }
        }
        check(&h, 0, h.leaves, &mut vec![]);
    }

    #[test]
    fn node_radiance_is_area_weighted_mean_of_the_leaves_facing_each_side() {
        let h = test_hierarchy(3000);
        let mut leaf_node = vec![0u32; h.leaves as usize];
        h.visit(|i, n, first| {
            if n == 1 {
                leaf_node[first as usize] = i
            }
        });
        let (mut uniform, mut mixed) = (0, 0);
        h.visit(|i, n, first| {
            let node = h.nodes[i as usize];
            // Flat nodes with separate layers average per layer; they have their own rule.
            let flat_layers = node.cone_cos >= FLAT_CONE_COS
                && 2.0 * node.slab >= 2.0 * h.points[first as usize].radius;
            if n < 2 || flat_layers {
                return;
            }
            let a = node.axis();
            let mut sums = [(Rgb::ZERO, 0.0f32); 4]; // facing +, facing −, all fronts, all backs
            for k in first..first + n {
                let p = &h.points[k as usize];
                let leaf = h.nodes[leaf_node[k as usize] as usize];
                let (f, b) = (Rgb::from_array(leaf.front), Rgb::from_array(leaf.back));
                let side = if p.n.dot(a) >= 0.0 { 0 } else { 1 };
                sums[side].0 += f * p.area;
                sums[side].1 += p.area;
                sums[2].0 += f * p.area;
                sums[3].0 += b * p.area;
                sums[2].1 += p.area;
            }
            let close = |x: Rgb, y: [f32; 3]| {
                (x - Rgb::from_array(y)).abs().max_element() < 1e-3 * (1.0 + x.abs().max_element())
            };
            if sums[1].1 == 0.0 {
                // Every leaf faces +axis: the front is the plain area-weighted mean of their
                // fronts, the back the mean of their backs.
                uniform += 1;
                assert!(close(sums[2].0 / sums[2].1, node.front), "node {i} front");
                assert!(close(sums[3].0 / sums[2].1, node.back), "node {i} back");
            } else {
                mixed += 1;
                assert!(close(sums[0].0 / sums[0].1, node.front), "node {i} front");
                assert!(close(sums[1].0 / sums[1].1, node.back), "node {i} back");
            }
            assert!((h.area[i as usize] - sums[2].1).abs() < 1e-3 * sums[2].1);
        });
        assert!(
            uniform > 100 && mixed > 10,
            "{uniform} uniform, {mixed} mixed nodes"
        );
    }

    #[test]
    fn relight_reproduces_a_fresh_build() {
        let mut h = test_hierarchy(2000);
        let fresh = test_hierarchy(2000);
        let shade: Vec<LeafShade> = (0..h.leaves).map(|_| LeafShade::default()).collect();
        h.relight(&shade);
        assert!(h.nodes.iter().all(|n| n.front == [0.0; 3]));
        let original: Vec<LeafShade> = fresh
            .leaf_nodes()
            .into_iter()
            .map(|i| {
                let l = fresh.nodes[i as usize];
                LeafShade {
                    front: Rgb::from_array(l.front),
                    back: Rgb::from_array(l.back),
                    two_sided: l.flags & NODE_TWO_SIDED != 0,
                }
            })
            .collect();
        h.relight(&original);
        assert_eq!(h.nodes, fresh.nodes);
    }

    #[test]
    fn packed_clips_round_trip_and_never_grow_the_disc() {
        let mut rng = crate::sampling::Pcg32::new(3, 5);
        for _ in 0..2000 {
            let m = crate::sampling::square_to_uniform_sphere(rng.next_2d());
            let r = 0.01 + rng.next_f32();
            let d = rng.next_f32() * r;
            let f = pack_clip(m, d, r);
            assert_eq!(f & (NODE_TWO_SIDED | NODE_CLIPPED), 0);
            let (m2, d2) = unpack_clip(f | NODE_CLIPPED | NODE_TWO_SIDED, r);
            assert!(m.dot(m2) > 0.9999, "{m} vs {m2}");
            assert!(d2 <= d && d - d2 <= r / 1000.0, "{d} → {d2}");
        }
    }

    #[test]
    fn packed_boxes_only_grow_by_less_than_a_step() {
        let mut rng = crate::sampling::Pcg32::new(7, 11);
        for _ in 0..2000 {
            let c = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 200.0 - 100.0;
            let r = 0.001 + rng.next_f32() * 10.0;
            // A box inside the cube around the sphere, thin along some axes.
            let a = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
            let b = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * a;
            let (lo, hi) = (c - r + b * 2.0 * r, c - r + a * 2.0 * r);
            let f = pack_box(lo, hi, c, r);
            assert_eq!(f & (NODE_TWO_SIDED | NODE_CLIPPED), 0);
            let (lo2, hi2) = unpack_box(f | NODE_TWO_SIDED, c, r);
            let step = 2.0 * r / BOX_STEPS as f32;
            assert!(
                lo2.cmple(lo).all() && hi2.cmpge(hi).all(),
                "{lo} {hi} → {lo2} {hi2}"
            );
            assert!((lo - lo2).max_element() < 1.01 * step, "{lo} → {lo2}");
            assert!((hi2 - hi).max_element() < 1.01 * step, "{hi} → {hi2}");
        }
    }

    #[test]
    fn inner_nodes_box_their_leaf_discs() {
        let h = test_hierarchy(5000);
        let (mut boxed, mut inner) = (0, 0);
        h.visit(|i, n, first| {
            let node = h.nodes[i as usize];
            if n == 1 {
                assert!(!has_box(node.flags), "leaf {i}");
                return;
            }
            inner += 1;
            if !has_box(node.flags) {
                // Only flat nodes clipped at a rim go without one.
                assert!(node.flags & NODE_CLIPPED != 0, "node {i}");
                return;
            }
            boxed += 1;
            let (lo, hi) = unpack_box(node.flags, node.center(), node.radius);
            let step = 2.0 * node.radius / BOX_STEPS as f32;
            let leaves = &h.points[first as usize..(first + n) as usize];
            let (tlo, thi) = disc_box(leaves);
            for p in leaves {
                // Every disc's rim: its centre ± the radius along two in-plane directions.
                let f = crate::math::Frame::from_normal(p.n);
                for k in 0..16 {
                    let a = k as f32 * std::f32::consts::TAU / 16.0;
                    let q = p.p + (f.s * a.cos() + f.t * a.sin()) * p.radius;
                    let tol = 1e-5 * (1.0 + q.abs().max_element());
                    assert!(
                        q.cmpge(lo - tol).all() && q.cmple(hi + tol).all(),
                        "{q} outside node {i}"
                    );
                }
            }
            assert!(
                (tlo - lo).max_element() < 1.01 * step && (hi - thi).max_element() < 1.01 * step
            );
        });
        // The rest are flat nodes at the Cornell box's wall edges (4301 of 5003 measured).
        assert!(boxed * 4 > inner * 3, "{boxed} of {inner}");
    }
}
