//! The point hierarchy: a balanced binary BSP tree over the discs in *implicit pre-order* (no child
//! pointers): a subtree of `n` leaves occupies `2n − 1` consecutive nodes, its left child (with
//! `n/2` leaves) follows at `i + 1` and its right child at `i + 2·(n/2)`. Bounding spheres by the
//! two-sphere rule, normal cones, and radiance per side (area-weighted over the leaves).

use super::points::SurfacePoint;
use crate::math::{Rgb, Vec3};
use rayon::prelude::*;

/// Node flag: some leaf below is two-sided (its normal's sign is arbitrary, so no back-face
/// culling, and children may be flipped to tighten the cone).
pub const NODE_TWO_SIDED: u32 = 1;

/// Nodes whose normal cone is narrower than this (cosine) count as flat when their slab is thin.
pub const FLAT_CONE_COS: f32 = 0.9999;

/// One node, shared bit for bit with the OpenCL kernels (`micro/micro.cl` declares the twin; a
/// layout test checks it on the device). 64 bytes.
#[repr(C)]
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
    /// Outgoing radiance seen from the `+axis` side (area-weighted mean over the leaves).
    pub front: [f32; 3],
    /// Flat nodes (`cone_cos ≥ FLAT_CONE_COS`): half-thickness of the leaf centres along `axis`
    /// (0 for a leaf). Other nodes: the radius of a disc of the node's surface area, which
    /// splatting uses as the node's coverage.
    pub slab: f32,
    /// Outgoing radiance seen from the `−axis` side.
    pub back: [f32; 3],
    pub flags: u32,
}

crate::cl_layout!(Node, "Node", {
    center: "float[3]", radius: "float", axis: "float[3]", cone_cos: "float",
    front: "float[3]", slab: "float", back: "float[3]", flags: "uint",
});

impl Node {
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
        slab: 0.0,
        back: s.back.to_array(),
        flags: if s.two_sided { NODE_TWO_SIDED } else { 0 },
    }
}

fn merge(a: &Node, aa: f32, b: &Node, ba: f32) -> Node {
    let two = (a.flags | b.flags) & NODE_TWO_SIDED != 0;
    let (na, mut nb) = (a.axis(), b.axis());
    let (mut bf, mut bb) = (Rgb::from_array(b.front), Rgb::from_array(b.back));
    // Two-sided surfaces have no preferred normal sign: flip b to agree with a.
    if two && na.dot(nb) < 0.0 {
        nb = -nb;
        std::mem::swap(&mut bf, &mut bb);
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
    let w = aa + ba;
    let (fa, ba_) = (Rgb::from_array(a.front), Rgb::from_array(a.back));
    Node {
        center: c.to_array(),
        radius: r,
        axis: axis.to_array(),
        cone_cos: angle.cos(),
        front: ((fa * aa + bf * ba) / w).to_array(),
        slab: 0.0,
        back: ((ba_ * aa + bb * ba) / w).to_array(),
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
    /// Builds the hierarchy over `points`, with `shade[i]` the radiance of point `i`.
    pub fn build(points: Vec<SurfacePoint>, shade: &[LeafShade]) -> Self {
        assert_eq!(points.len(), shade.len());
        let n = points.len();
        if n == 0 {
            return Hierarchy {
                nodes: vec![],
                area: vec![],
                points,
                leaves: 0,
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
        };
        h.compute_slabs();
        h
    }

    /// Flatness of nearly-parallel nodes: half the spread of their leaf planes along the axis;
    /// for the others, the coverage radius (see [`Node::slab`]).
    fn compute_slabs(&mut self) {
        let mut spans = Vec::with_capacity(self.nodes.len());
        self.visit(|i, n, first| spans.push((i, n, first)));
        let mut leaf_node = vec![0u32; self.leaves as usize];
        for &(i, n, first) in &spans {
            if n == 1 {
                leaf_node[first as usize] = i;
            }
        }
        // (node, slab, layered radiance of a flat node: +axis side, −axis side)
        type Update = (u32, f32, Option<(Rgb, Rgb)>);
        let updates: Vec<Update> = spans
            .par_iter()
            .map(|&(i, n, first)| {
                let node = &self.nodes[i as usize];
                if n == 1 {
                    return (i, 0.0, None);
                }
                if node.cone_cos < FLAT_CONE_COS {
                    // Not flat: the slot holds the coverage radius instead, that of a disc with
                    // the node's surface area (a curved or thin cluster covers far less of the
                    // view than its bounding sphere), never more than the sphere.
                    return (
                        i,
                        (self.area[i as usize] / std::f32::consts::PI)
                            .sqrt()
                            .min(node.radius),
                        None,
                    );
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
                (
                    i,
                    0.5 * (hi - lo),
                    Some((top / wt.max(1e-30), bottom / wb.max(1e-30))),
                )
            })
            .collect();
        for (i, s, layered) in updates {
            let node = &mut self.nodes[i as usize];
            node.slab = s;
            if let Some((front, back)) = layered {
                node.front = front.to_array();
                node.back = back.to_array();
            }
        }
    }

    /// Rebuilds only the radiance of every node from new leaf shading (in leaf order), keeping the
    /// geometry: what animations with moving lights reuse.
    pub fn relight(&mut self, shade_in_leaf_order: &[LeafShade]) {
        fn rec(h: &mut Hierarchy, i: u32, n: u32, first_leaf: u32, s: &[LeafShade]) {
            if n == 1 {
                let l = &s[first_leaf as usize];
                let node = &mut h.nodes[i as usize];
                node.front = l.front.to_array();
                node.back = l.back.to_array();
                return;
            }
            let nl = left_leaves(n);
            rec(h, i + 1, nl, first_leaf, s);
            rec(h, right_child(i, n), n - nl, first_leaf + nl, s);
            let (a, b) = (h.nodes[i as usize + 1], h.nodes[right_child(i, n) as usize]);
            let (aa, ba) = (h.area[i as usize + 1], h.area[right_child(i, n) as usize]);
            let flip = b.axis().dot(a.axis()) < 0.0 && (a.flags | b.flags) & NODE_TWO_SIDED != 0;
            let (bf, bb) = if flip {
                (b.back, b.front)
            } else {
                (b.front, b.back)
            };
            let w = aa + ba;
            let node = &mut h.nodes[i as usize];
            node.front =
                ((Rgb::from_array(a.front) * aa + Rgb::from_array(bf) * ba) / w).to_array();
            node.back = ((Rgb::from_array(a.back) * aa + Rgb::from_array(bb) * ba) / w).to_array();
        }
        if self.leaves > 0 {
            rec(self, 0, self.leaves, 0, shade_in_leaf_order);
            self.compute_slabs();
        }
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
        self.nodes.len() * std::mem::size_of::<Node>()
    }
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
    fn node_radiance_is_area_weighted_mean_of_its_leaves() {
        let h = test_hierarchy(3000);
        // Check on one-sided subtrees (no flipping): front = Σ a_k L_k / Σ a_k.
        h.visit(|i, n, first| {
            let node = h.nodes[i as usize];
            // One-sided subtrees (no flipping); flat ones only when they are a single layer.
            let flat_layers = node.cone_cos >= FLAT_CONE_COS
                && 2.0 * node.slab >= 2.0 * h.points[first as usize].radius;
            if n < 2 || node.flags & NODE_TWO_SIDED != 0 || flat_layers {
                return;
            }
            let (mut s, mut a) = (Rgb::ZERO, 0.0f32);
            for k in first..first + n {
                let leaf_i = h.points[k as usize];
                // Leaf radiance by construction: (x, y, i % 7) — recover it from the leaf node.
                let _ = leaf_i;
                a += h.points[k as usize].area;
            }
            let mut leaves = vec![];
            h.visit(|j, m, f| {
                if m == 1 && f >= first && f < first + n {
                    leaves.push(j);
                }
            });
            for j in leaves {
                s += Rgb::from_array(h.nodes[j as usize].front) * h.area[j as usize];
            }
            let mean = s / a;
            assert!(
                (mean - Rgb::from_array(node.front)).abs().max_element()
                    < 1e-2 * (1.0 + mean.abs().max_element())
            );
            assert!((h.area[i as usize] - a).abs() < 1e-3 * a);
        });
    }
}
