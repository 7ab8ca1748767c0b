//! Cover masks: what a curved inner node's leaf discs cover of its bounding sphere, seen along
//! 13 view lines (the 3 axes, 6 face and 4 body diagonals), as 8×8 bits over the square around
//! the sphere's projected disc. A curved node claims a pixel only where its mask, along the view
//! line nearest the pixel's ray, is covered: a window frame's node no longer paints its radius's
//! disc over the sky behind its bars, and a room's corner node not over the doorway beside it.
//! Living room, R = 8, threshold 16 (BENCHMARKS, "Cover masks"): relMSE 0.0647 → 0.0453, mean
//! 1.098 → 1.056; Sponza 0.00792 → 0.00767. The masks are geometry only: relighting keeps them.
//!
//! Written as plain functions over plain data: `micro.cl` mirrors [`nearest_view`] and
//! [`mask_covers`], with the frames as constants generated from [`view_frames`].

use super::hierarchy::Node;
use super::points::SurfacePoint;
use crate::math::{Frame, Vec3};
use std::sync::LazyLock;

/// Number of view lines (each stands for both of its directions: a mask is a parallel
/// projection, the same seen from either end).
pub const VIEW_LINES: usize = 13;
/// Side of a mask in cells (a `u64` holds 8×8).
pub const MASK_SIDE: usize = 8;
/// Raster cells per mask cell side: a mask cell is covered when any of its 2×2 sample rays meets
/// a disc (as a splat claims every pixel a node reaches; features thinner than a raster cell may
/// still fall between the samples). Counting a cell only when
/// half its samples meet one left the living room at 0.0301 but took Sponza from 0.0079 to 0.0091
/// (mean 0.930): its coarse nodes read dark, and the over-cover had hidden that.
const SUBCELLS: usize = 2;
/// A mask serves every pixel ray whose nearest line it is, up to about 28° off the line (the
/// largest angle between a direction and its nearest view line is 27.6°): discs are rasterised
/// as wide as they look from anywhere within that cone.
const VIEW_SLACK_COS: f32 = 0.882_947_6; // cos 28°
const VIEW_SLACK_SIN: f32 = 0.469_471_57; // sin 28°
/// Leaves rasterised per node at most: larger nodes take every k-th leaf (in leaf order, which is
/// spatially coherent), its disc widened by √k to keep the area.
const MAX_RASTER_LEAVES: usize = 256;

const LINES: [[f32; 3]; VIEW_LINES] = [
    [1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
    [1.0, 1.0, 0.0],
    [1.0, -1.0, 0.0],
    [1.0, 0.0, 1.0],
    [1.0, 0.0, -1.0],
    [0.0, 1.0, 1.0],
    [0.0, 1.0, -1.0],
    [1.0, 1.0, 1.0],
    [1.0, 1.0, -1.0],
    [1.0, -1.0, 1.0],
    [1.0, -1.0, -1.0],
];

/// The view lines' frames: `n` the line, `s`, `t` the mask's axes.
pub fn view_frames() -> &'static [Frame; VIEW_LINES] {
    static FRAMES: LazyLock<[Frame; VIEW_LINES]> =
        LazyLock::new(|| LINES.map(|l| Frame::from_normal(Vec3::from_array(l).normalize())));
    &FRAMES
}

/// The view line nearest direction `d`: the largest |d·line| of the axes (|d|'s components), the
/// best face diagonal of each pair ((|a| + |b|)/√2, the one whose signs match d's) and the best body
/// diagonal ((|x| + |y| + |z|)/√3); the first of equals in the order of the table.
#[inline]
pub fn nearest_view(d: Vec3) -> usize {
    const INV_SQRT2: f32 = std::f32::consts::FRAC_1_SQRT_2;
    const INV_SQRT3: f32 = 0.577_350_26;
    let a = d.abs();
    let (px, py, pz) = (d.x >= 0.0, d.y >= 0.0, d.z >= 0.0);
    let candidates = [
        (a.x, 0),
        (a.y, 1),
        (a.z, 2),
        ((a.x + a.y) * INV_SQRT2, if px == py { 3 } else { 4 }),
        ((a.x + a.z) * INV_SQRT2, if px == pz { 5 } else { 6 }),
        ((a.y + a.z) * INV_SQRT2, if py == pz { 7 } else { 8 }),
        (
            (a.x + a.y + a.z) * INV_SQRT3,
            9 + 2 * usize::from(py != px) + usize::from(pz != px),
        ),
    ];
    let mut best = candidates[0];
    for c in &candidates[1..] {
        if c.0 > best.0 {
            best = *c;
        }
    }
    best.1
}

/// A cover mask ready for the pixels of one splat: its bits, its view line's frame and the scale
/// from lengths to mask cells.
#[derive(Clone, Copy, Debug)]
pub struct MaskView {
    pub mask: u64,
    pub frame: &'static Frame,
    pub scale: f32,
}

impl MaskView {
    /// `frames`: [`view_frames`], fetched once by the caller.
    #[inline]
    pub fn new(frames: &'static [Frame; VIEW_LINES], mask: u64, line: usize, radius: f32) -> Self {
        MaskView {
            mask,
            frame: &frames[line],
            scale: MASK_SIDE as f32 * 0.5 / radius,
        }
    }

    /// Whether the mask covers offset `m`: perpendicular to the pixel's ray, from the node's
    /// centre to the ray's closest approach.
    #[inline]
    pub fn covers(&self, m: Vec3) -> bool {
        let half = MASK_SIDE as f32 * 0.5;
        let x = m.dot(self.frame.s) * self.scale + half;
        let y = m.dot(self.frame.t) * self.scale + half;
        let side = MASK_SIDE as f32;
        // In range first: then truncation is the floor (no library call).
        if !(x >= 0.0 && x < side && y >= 0.0 && y < side) {
            return false;
        }
        (self.mask >> (y as u32 * MASK_SIDE as u32 + x as u32)) & 1 != 0
    }
}

/// Whether the mask of line `k` covers offset `m` of a node of radius `r` ([`MaskView::covers`]).
pub fn mask_covers(mask: u64, k: usize, m: Vec3, r: f32) -> bool {
    MaskView::new(view_frames(), mask, k, r).covers(m)
}

/// The masks of a node over `leaves`, one per view line.
pub fn cover_masks(node: &Node, leaves: &[SurfacePoint]) -> [u64; VIEW_LINES] {
    let step = leaves.len().div_ceil(MAX_RASTER_LEAVES).max(1);
    let widen = (step as f32).sqrt();
    let (c_node, r) = (node.center(), node.radius);
    let g = MASK_SIDE * SUBCELLS;
    let cell = 2.0 * r / g as f32;
    let mut masks = [0u64; VIEW_LINES];
    let mut hit = vec![false; g * g];
    for (line, f) in view_frames().iter().enumerate() {
        hit.fill(false);
        for p in leaves.iter().step_by(step) {
            let (nu, nv, nw) = (p.n.dot(f.s), p.n.dot(f.t), p.n.dot(f.n));
            // The disc as seen from anywhere within VIEW_SLACK of the line: its projection's
            // short axis is at least r·c, where c is the largest |cos| to its normal over that
            // cone. Seen exactly along the line, a floor is edge-on and would cover nothing, yet
            // a pixel ray 20° off the line that picked this mask sees a strip of it.
            let lateral = (1.0 - nw * nw).max(0.0).sqrt();
            let c = (nw.abs() * VIEW_SLACK_COS + lateral * VIEW_SLACK_SIN).min(1.0);
            let signed_c = if nw < 0.0 { -c } else { c };
            let rr = p.radius * widen;
            let d = p.p - c_node;
            // Disc centre in raster coordinates (origin at the square's corner).
            let (pu, pv) = (d.dot(f.s) + r, d.dot(f.t) + r);
            let lo = |x: f32| ((x - rr) / cell).floor().max(0.0) as usize;
            let hi = |x: f32| (((x + rr) / cell).ceil().max(0.0) as usize).min(g);
            for j in lo(pv)..hi(pv) {
                for i in lo(pu)..hi(pu) {
                    let k = j * g + i;
                    if hit[k] {
                        continue;
                    }
                    // The sample ray through the cell's centre meets the disc's plane, tilted to
                    // the cosine c, `h` along the line from the disc's centre (for c = |n·line|
                    // the disc's own plane).
                    let (cu, cv) = ((i as f32 + 0.5) * cell - pu, (j as f32 + 0.5) * cell - pv);
                    let h = -(nu * cu + nv * cv) / signed_c;
                    let along2 = if lateral > 1e-6 {
                        let a = (nu * cu + nv * cv) / lateral;
                        a * a
                    } else {
                        0.0
                    };
                    let perp2 = (cu * cu + cv * cv - along2).max(0.0);
                    if perp2 + along2 / (c * c) > rr * rr {
                        continue;
                    }
                    if let Some((m, dist)) = p.clip
                        && (f.s * cu + f.t * cv + f.n * h).dot(m) > dist
                    {
                        continue;
                    }
                    hit[k] = true;
                }
            }
        }
        let mut mask = 0u64;
        for j in 0..MASK_SIDE {
            for i in 0..MASK_SIDE {
                let any = (0..SUBCELLS).any(|dj| {
                    (0..SUBCELLS).any(|di| hit[(SUBCELLS * j + dj) * g + SUBCELLS * i + di])
                });
                if any {
                    mask |= 1u64 << (j * MASK_SIDE + i);
                }
            }
        }
        masks[line] = mask;
    }
    masks
}

/// The view frames as an OpenCL C constant table (`VIEW_FRAMES[k]`: n, s, t), printed so that
/// every float reads back bit for bit.
pub fn view_frames_cl() -> String {
    let mut s = format!("__constant float VIEW_FRAMES[{VIEW_LINES}][9] = {{\n");
    for f in view_frames() {
        let v: Vec<String> = [f.n, f.s, f.t]
            .iter()
            .flat_map(|v| v.to_array())
            .map(|x| format!("{x:?}f"))
            .collect();
        s += &format!("    {{{}}},\n", v.join(", "));
    }
    s + "};\n"
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_view_picks_the_closest_line_either_way() {
        for (k, f) in view_frames().iter().enumerate() {
            assert_eq!(nearest_view(f.n), k);
            assert_eq!(nearest_view(-f.n), k);
        }
        // Against every line's |cos|, away from near-ties.
        let mut rng = crate::sampling::Pcg32::new(3, 1);
        for _ in 0..100_000 {
            let u = rng.next_2d();
            let d = crate::sampling::square_to_uniform_sphere(u);
            let cos: Vec<f32> = view_frames().iter().map(|f| d.dot(f.n).abs()).collect();
            let k = nearest_view(d);
            let best = cos.iter().cloned().fold(0.0f32, f32::max);
            assert!(
                cos[k] >= best - 1e-5,
                "{d:?}: line {k} at {} of {best}",
                cos[k]
            );
        }
    }

    /// A disc seen face-on covers the mask cells its disc reaches, and none outside.
    #[test]
    fn a_face_on_disc_covers_its_own_cells() {
        let p = SurfacePoint {
            p: Vec3::new(0.5, 0.0, 0.0),
            n: Vec3::Z,
            ns: Vec3::Z,
            radius: 0.3,
            area: 0.28,
            tri: 0,
            uv: Default::default(),
            clip: None,
            inside: false,
        };
        let node = Node {
            center: [0.0; 3],
            radius: 1.0,
            ..Default::default()
        };
        let masks = cover_masks(&node, &[p]);
        let z = 2; // the z axis line
        let covered = |m: Vec3| mask_covers(masks[z], z, m, 1.0);
        assert!(covered(Vec3::new(0.5, 0.0, 0.0)));
        assert!(covered(Vec3::new(0.7, 0.1, 0.0)));
        assert!(!covered(Vec3::new(-0.5, 0.0, 0.0)));
        assert!(!covered(Vec3::new(0.5, 0.7, 0.0)));
        // Seen along x the disc is edge-on, but rays up to 28° off the line see a strip of it.
        let (strip, face) = (masks[0].count_ones(), masks[2].count_ones());
        assert!(
            strip > 0 && strip <= face,
            "edge-on {strip} cells, face-on {face}"
        );
    }
}
