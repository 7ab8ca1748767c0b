//! Visual checks of the microrenderer (the proposal asks for them): the leaf discs rendered from
//! the camera by exact ray casting of the hierarchy, and one gather point's micro-buffers beside
//! the same directions ray-traced.

use super::buffer::{self, LobeQuery, MicroBuffer, NO_NODE, TraversalStats};
use super::hierarchy::{Hierarchy, left_leaves, right_child};
use super::task::make_tasks;
use super::{MicroParams, MicroQuery};
use crate::math::{Rgb, Vec3, luminance};
use crate::scene::Scene;

/// Nearest leaf disc along a ray (exact: bounding-sphere culling, ray–disc at the leaves).
pub fn raycast(h: &Hierarchy, o: Vec3, d: Vec3) -> Option<(f32, u32)> {
    if h.leaves == 0 {
        return None;
    }
    let mut best = (f32::INFINITY, NO_NODE);
    let mut stack = vec![(0u32, h.leaves)];
    while let Some((i, n)) = stack.pop() {
        let node = &h.nodes[i as usize];
        let v = node.center() - o;
        let tc = v.dot(d);
        let dist2 = v.length_squared() - tc * tc;
        let r2 = node.radius * node.radius;
        // Sphere missed, or entirely behind the ray or beyond the best hit so far.
        if dist2 > r2 || tc + node.radius < 0.0 || tc - node.radius > best.0 {
            continue;
        }
        if n == 1 {
            let t = buffer::ray_disc(node, o, d);
            if t < best.0 {
                best = (t, i);
            }
        } else {
            let nl = left_leaves(n);
            stack.push((right_child(i, n), n - nl));
            stack.push((i + 1, nl));
        }
    }
    (best.1 != NO_NODE).then_some(best)
}

/// The radiance a viewer at `o` sees on the disc hit along `d` (black where no disc is hit).
pub fn view_points(h: &Hierarchy, o: Vec3, d: Vec3) -> Rgb {
    raycast(h, o, d)
        .map(|(_, i)| h.nodes[i as usize].radiance_towards(o))
        .unwrap_or(Rgb::ZERO)
}

/// What a ray traced from the gather point meets: the radiance the ray-traced gather reads there
/// and the hit distance (infinity for a miss).
#[derive(Clone, Copy, Debug)]
pub struct Traced {
    pub radiance: Rgb,
    pub distance: f32,
    /// Material of the surface hit (`u32::MAX` for a miss).
    pub material: u32,
}

impl Traced {
    /// A ray that leaves the scene (or a pixel without a sample).
    pub const MISS: Traced = Traced {
        radiance: Rgb::ZERO,
        distance: f32::INFINITY,
        material: u32::MAX,
    };
}

/// One gather point's micro-buffers, as [`microbuffer_image`] returns them.
pub struct MicrobufferDebug {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<Rgb>,
    /// One tab-separated row per live pixel: what the buffer shows there (node, depth, radiance),
    /// the nearest leaf disc by exact ray casting and the ray-traced hit, to tell a traversal
    /// that dropped a surface (buffer ≠ exact) from a point set that misses it (exact ≠ traced).
    /// The exact cast sees every disc, also the overhangs at point-blank range that the traversal
    /// skips on purpose ([`buffer::overhang`]): an exact hit a few millimetres away is usually one.
    pub table: String,
}

/// Header of [`MicrobufferDebug::table`]; radiances are luminances. `node_kind` is the owning
/// node's proxy (leaf, flat or curved; clipped at a rim or cut to its box), `node_leaves` its
/// number of leaves.
pub const TABLE_HEADER: &str = "lobe\ti\tj\tweight\tnode\tdepth\tradiance\texact_leaf\texact_depth\texact_radiance\ttraced_depth\ttraced_radiance\texact_material\ttraced_material\tnode_kind\tnode_leaves\n";

/// One gather point's micro-buffers as an image: per lobe a row of two R×R panels, the buffer's
/// node radiance (left) and `reference(origin, direction)` for the same pixel directions (right),
/// each pixel magnified `zoom` times; and the same pixels as a table.
pub fn microbuffer_image(
    h: &Hierarchy,
    scene: &Scene,
    q: &MicroQuery,
    params: &MicroParams,
    reference: &dyn Fn(Vec3, Vec3) -> Traced,
    zoom: u32,
) -> MicrobufferDebug {
    use std::fmt::Write;
    let tasks = make_tasks(scene, std::slice::from_ref(q));
    let res = params.resolution;
    let (pw, gap) = (res * zoom, zoom);
    let (w, hgt) = (2 * pw + gap, (pw + gap) * tasks.len().max(1) as u32);
    let mut img = vec![Rgb::splat(0.2); (w * hgt) as usize];
    let mut table = String::from(TABLE_HEADER);
    let mut buf = MicroBuffer::new(res);
    let mut stats = TraversalStats::default();
    // Leaf node → its point, for the material of the surface a leaf disc stands for.
    let mut point_of = std::collections::HashMap::new();
    for (k, node) in h.leaf_nodes().into_iter().enumerate() {
        point_of.insert(node, k);
    }
    // Node → its leaf count, and what kind of proxy it is splatted as.
    let mut leaves_of = std::collections::HashMap::new();
    h.visit(|i, n, _| {
        leaves_of.insert(i, n);
    });
    let kind = |node: u32| {
        let Some(n) = h.nodes.get(node as usize) else {
            return "-";
        };
        let flat = n.cone_cos >= super::hierarchy::FLAT_CONE_COS;
        let boxed = super::hierarchy::has_box(n.flags);
        match (
            leaves_of.get(&node) == Some(&1),
            flat,
            n.flags & super::hierarchy::NODE_CLIPPED != 0,
        ) {
            (true, _, false) => "leaf",
            (true, _, true) => "leaf-clipped",
            (false, true, true) => "flat-clipped",
            (false, true, false) if boxed => "flat-boxed",
            (false, true, false) => "flat",
            (false, false, _) if boxed => "curved-boxed",
            (false, false, _) => "curved",
        }
    };
    let material_name = |m: u32| {
        scene
            .materials
            .get(m as usize)
            .map_or("-", |m| m.name.as_str())
    };
    for (row, t) in tasks.iter().enumerate() {
        let material = &scene.materials[t.material as usize];
        let lq = LobeQuery {
            x: Vec3::from_array(t.x),
            frame: t.frame(),
            wo: Vec3::from_array(t.wo),
            material,
            ctx: crate::material::BsdfCtx {
                images: &scene.images,
                uv: super::task::uv(t),
            },
            lobe: t.lobe as usize,
            hemi: Vec3::from_array(t.hemi),
            ng: Vec3::from_array(t.ng),
        };
        buffer::setup_directions(
            &lq,
            t.pattern,
            crate::math::Vec2::from_array(t.jitter),
            &mut buf,
        );
        buffer::traverse(h, &lq, params.threshold, &mut buf, &mut stats);
        let shown = |node: u32| {
            if node == NO_NODE {
                Rgb::ZERO
            } else {
                h.nodes[node as usize].radiance_towards(lq.x)
            }
        };
        for k in 0..(res * res) as usize {
            let (i, j) = (k as u32 % res, k as u32 / res);
            let valid = buf.weight[k] != Rgb::ZERO;
            let micro = if valid {
                shown(buf.index[k])
            } else {
                Rgb::ZERO
            };
            let traced = if valid {
                reference(lq.x, buf.dir[k])
            } else {
                Traced::MISS
            };
            if valid {
                let (exact_depth, exact) =
                    raycast(h, lq.x, buf.dir[k]).unwrap_or((f32::INFINITY, NO_NODE));
                let id = |n: u32| if n == NO_NODE { -1 } else { n as i64 };
                let exact_material = point_of.get(&exact).map_or(u32::MAX, |&k| {
                    scene.triangles[h.points[k].tri as usize].material
                });
                let _ = writeln!(
                    table,
                    "{row}\t{i}\t{j}\t{:.4}\t{}\t{:.4}\t{:.4}\t{}\t{exact_depth:.4}\t{:.4}\t{:.4}\t{:.4}\t{}\t{}\t{}\t{}",
                    luminance(buf.weight[k]),
                    id(buf.index[k]),
                    buf.depth[k],
                    luminance(micro),
                    id(exact),
                    luminance(shown(exact)),
                    traced.distance,
                    luminance(traced.radiance),
                    material_name(exact_material),
                    material_name(traced.material),
                    kind(buf.index[k]),
                    leaves_of.get(&buf.index[k]).copied().unwrap_or(0),
                );
            }
            for (panel, c) in [(0u32, micro), (1, traced.radiance)] {
                for dy in 0..zoom {
                    for dx in 0..zoom {
                        let x = panel * (pw + gap) + i * zoom + dx;
                        let y = row as u32 * (pw + gap) + j * zoom + dy;
                        img[(y * w + x) as usize] = c;
                    }
                }
            }
        }
    }
    MicrobufferDebug {
        width: w,
        height: hgt,
        pixels: img,
        table,
    }
}
