//! Surface points for the point hierarchy: area-proportional counts per triangle, uniform
//! barycentric candidates, and best-candidate selection against every point placed so far (across
//! triangle borders) through an incremental hash grid. Each point becomes a disc.

use crate::math::{Vec2, Vec3};
use crate::sampling::{Pcg32, hash_u64, square_to_triangle};
use crate::scene::Scene;

/// One surface sample: a disc of the scene's surface.
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
pub struct SurfacePoint {
    pub p: Vec3,
    /// Unit normal of the disc: the triangle's geometric normal, turned to the side its shading
    /// normal faces at `p` (that side is the disc's front). The disc lies in the triangle's
    /// plane: tilted by an interpolated shading normal, the discs of a flat wall stick out of it,
    /// and a gather point beside one sits behind it and sees its back fill the whole buffer.
    pub n: Vec3,
    /// Shading normal at `p` (on the side of `n`): what the photon maps are read with, as the
    /// ray-traced gather reads them at its hits. Their entries carry shading normals, and on
    /// smooth-shaded geometry (Sponza's columns and arches) the faceted `n` lies beyond their
    /// normal test often enough to make leaves 4 % darker than the ray-traced lookups beside them.
    pub ns: Vec3,
    pub radius: f32,
    /// Surface area this point stands for (`1 / density`).
    pub area: f32,
    pub tri: u32,
    pub uv: Vec2,
    /// The disc is cut off beyond its triangle's nearest feature edge (see [`feature_edges`]):
    /// the part `(q − p)·m > d` of the disc is not surface. `m` lies in the disc's plane, across
    /// the edge; `d` (< radius) is the point's distance to the edge.
    pub clip: Option<(Vec3, f32)>,
    /// The disc, cut by its clip, lies wholly in its own triangle: all it covers is surface, so
    /// the traversal's overhang rule ([`super::buffer::overhang`]) leaves it alone.
    pub inside: bool,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointParams {
    /// Target total number of points (ignored when `density` is set).
    pub points: usize,
    /// Points per unit area; overrides `points` when `Some`.
    pub density: Option<f32>,
    /// Candidates per point for best-candidate selection (1 = plain uniform sampling).
    pub candidates: u32,
    /// Disc radius = factor · sqrt(area per point / π): > 1 makes neighbouring discs overlap.
    pub radius_factor: f32,
    pub seed: u64,
    /// Curved inner nodes get cover masks ([`super::cover`], `micro_cover_masks`).
    pub cover_masks: bool,
}

impl Default for PointParams {
    fn default() -> Self {
        PointParams {
            points: 1_000_000,
            density: None,
            candidates: 8,
            radius_factor: 1.5,
            seed: 0,
            cover_masks: true,
        }
    }
}

/// Incremental uniform grid of placed points for nearest-distance queries: a dense array of
/// per-cell list heads with a `next` link per point (array indexing, no hashing).
struct Grid {
    lo: Vec3,
    cell: f32,
    dims: [i64; 3],
    head: Vec<u32>,
    next: Vec<u32>,
}

const EMPTY: u32 = u32::MAX;
/// Upper bound on grid cells (64 MiB of list heads): sparse scenes get coarser cells.
const MAX_CELLS: f64 = 16.0 * 1024.0 * 1024.0;

impl Grid {
    fn new(lo: Vec3, hi: Vec3, min_cell: f32) -> Self {
        let ext = (hi - lo).max(Vec3::splat(1e-6));
        let vol = ext.x as f64 * ext.y as f64 * ext.z as f64;
        let mut cell = min_cell.max(1e-9);
        let cells = |c: f32| {
            ((ext / c).ceil() + Vec3::ONE)
                .to_array()
                .iter()
                .map(|&v| v as f64)
                .product::<f64>()
        };
        if cells(cell) > MAX_CELLS {
            cell = cell.max((vol / MAX_CELLS).cbrt() as f32 * 1.01);
            while cells(cell) > MAX_CELLS {
                cell *= 1.1;
            }
        }
        let d = ((ext / cell).ceil() + Vec3::ONE)
            .to_array()
            .map(|v| v as i64);
        let n = (d[0] * d[1] * d[2]) as usize;
        Grid {
            lo,
            cell,
            dims: d,
            head: vec![EMPTY; n],
            next: vec![],
        }
    }
    fn coord(&self, p: Vec3) -> [i64; 3] {
        let q = ((p - self.lo) / self.cell).floor();
        [
            (q.x as i64).clamp(0, self.dims[0] - 1),
            (q.y as i64).clamp(0, self.dims[1] - 1),
            (q.z as i64).clamp(0, self.dims[2] - 1),
        ]
    }
    fn index(&self, c: [i64; 3]) -> usize {
        ((c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0]) as usize
    }
    fn insert(&mut self, p: Vec3, id: u32) {
        let k = self.index(self.coord(p));
        debug_assert_eq!(id as usize, self.next.len());
        self.next.push(self.head[k]);
        self.head[k] = id;
    }
    /// Squared distance from `p` to the nearest placed point, capped at `cap²` (points farther
    /// than the cap are all "far enough").
    fn nearest2(&self, p: Vec3, pts: &[SurfacePoint], cap: f32) -> f32 {
        let mut best = cap * cap;
        let lo = self.coord(p - Vec3::splat(cap));
        let hi = self.coord(p + Vec3::splat(cap));
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                for x in lo[0]..=hi[0] {
                    let mut i = self.head[self.index([x, y, z])];
                    while i != EMPTY {
                        best = best.min((pts[i as usize].p - p).length_squared());
                        i = self.next[i as usize];
                    }
                }
            }
        }
        best
    }
}

/// Whether triangle `t` gets points: not where rays pass straight through (a null BSDF).
pub fn holds_points(scene: &Scene, t: u32) -> bool {
    let m = scene
        .materials
        .get(scene.triangles[t as usize].material as usize);
    !m.is_some_and(|m| matches!(m.bsdf, crate::material::Bsdf::Null))
}

/// Total area of the triangles that [`holds_points`]: the surface a ray can meet.
pub fn surface_area(scene: &Scene) -> f64 {
    (0..scene.triangles.len() as u32)
        .filter(|&t| holds_points(scene, t))
        .map(|t| scene.tri_area(t) as f64)
        .sum()
}

/// The density (points per unit area) that `params` asks for on `scene`, spread over the
/// triangles that [`holds_points`].
pub fn density(scene: &Scene, params: &PointParams) -> f32 {
    match params.density {
        Some(d) => d,
        None => (params.points as f64 / surface_area(scene).max(1e-12)) as f32,
    }
}

/// Edges whose neighbourhood ends or folds by more than this (cosine between the faces'
/// normals) are feature edges that clip the discs reaching across them.
pub const CREASE_COS: f32 = 0.85;

/// Per triangle, whether each edge `v[k] → v[(k+1)%3]` is a feature edge: a boundary (no other
/// triangle shares it: the rim of an opening, a sheet's border), a crease (the neighbour's plane
/// turns by more than acos([`CREASE_COS`]): a convex edge, a groove) or non-manifold. A disc
/// reaching across such an edge covers space where the surface has none: past a window's rim it
/// hides the light coming through, past a convex edge it stands in front of the next face and
/// shows a neighbouring gather point its back. Vertices are welded by exact position, since
/// meshes split them for normals and texture seams; faces are compared by their planes, so that
/// a two-sided mesh's flipped triangles fold nowhere.
pub fn feature_edges(scene: &Scene) -> Vec<[bool; 3]> {
    use std::collections::HashMap;
    let mut weld: HashMap<[u32; 3], u32> = HashMap::new();
    let ids: Vec<u32> = scene
        .positions
        .iter()
        .map(|p| {
            let n = weld.len() as u32;
            // (+ 0.0 turns −0.0 into +0.0: equal positions, equal bits.)
            *weld
                .entry(p.to_array().map(|x| (x + 0.0).to_bits()))
                .or_insert(n)
        })
        .collect();
    let key = |t: &crate::scene::Triangle, k: usize| {
        let (a, b) = (ids[t.v[k] as usize], ids[t.v[(k + 1) % 3] as usize]);
        (a.min(b), a.max(b))
    };
    let mut edges: HashMap<(u32, u32), Vec<u32>> = HashMap::new();
    for (i, t) in scene.triangles.iter().enumerate() {
        for k in 0..3 {
            edges.entry(key(t, k)).or_default().push(i as u32);
        }
    }
    scene
        .triangles
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let n = scene.tri_normal(i as u32);
            std::array::from_fn(|k| match edges[&key(t, k)].as_slice() {
                [a, b] => {
                    let other = if *a == i as u32 { *b } else { *a };
                    scene.tri_normal(other).dot(n).abs() < CREASE_COS
                }
                _ => true,
            })
        })
        .collect()
}

/// For each edge of triangle `[a, b, c]` (unit normal `n`), the in-plane unit direction from
/// `p` across it and `p`'s distance to its line.
fn edge_lines([a, b, c]: [Vec3; 3], n: Vec3, p: Vec3) -> [(Vec3, f32); 3] {
    let v = [a, b, c];
    std::array::from_fn(|k| {
        let (e0, e1, opposite) = (v[k], v[(k + 1) % 3], v[(k + 2) % 3]);
        let mut m = (e1 - e0).cross(n).normalize_or_zero();
        if m.dot(opposite - e0) > 0.0 {
            m = -m;
        }
        (m, (e0 - p).dot(m).max(0.0))
    })
}

/// The clip of a disc at `p` with `radius` in triangle `tri` (unit normal `n`), and whether the
/// disc, once clipped, lies in its triangle. The clip is the nearest feature edge closer than the
/// radius, as an in-plane direction across the edge and the distance to it; the disc lies inside
/// when every other edge is at least a radius away.
pub fn disc_clip_and_inside(
    tri: [Vec3; 3],
    n: Vec3,
    features: [bool; 3],
    p: Vec3,
    radius: f32,
) -> (Option<(Vec3, f32)>, bool) {
    let lines = edge_lines(tri, n, p);
    let clip = (0..3)
        .filter(|&k| features[k] && lines[k].1 < radius)
        .min_by(|&i, &j| lines[i].1.total_cmp(&lines[j].1));
    let inside = (0..3).all(|k| lines[k].1 >= radius || clip == Some(k));
    (clip.map(|k| lines[k]), inside)
}

/// Generates the discs. Sequential by construction: best-candidate selection depends on the
/// order of placement, and a fixed order keeps the result identical whatever the thread count.
pub fn generate(scene: &Scene, params: &PointParams) -> Vec<SurfacePoint> {
    let dens = density(scene, params).max(1e-12);
    let area_per_point = 1.0 / dens;
    let spacing = area_per_point.sqrt();
    let radius = params.radius_factor * (area_per_point / std::f32::consts::PI).sqrt();
    let (lo, hi) = scene.bounds();
    let mut grid = Grid::new(lo, hi, 2.0 * spacing);
    let mut pts: Vec<SurfacePoint> = Vec::new();
    let features = feature_edges(scene);
    // Points where rays pass through (cut-out texels of an opacity mask) are placed, so that
    // their neighbours keep the spacing an opaque surface would give them, then dropped: the
    // kept ones have the density and radius of every other surface.
    let mut kept = Vec::new();
    for t in 0..scene.triangles.len() as u32 {
        if !holds_points(scene, t) {
            continue; // Nothing there to see or to occlude.
        }
        let material = scene
            .materials
            .get(scene.triangles[t as usize].material as usize);
        let area = scene.tri_area(t);
        let mut rng = Pcg32::new(
            hash_u64(params.seed ^ (t as u64).wrapping_mul(0x2545F4914F6CDD1D)),
            t as u64,
        );
        // Its own stream, so that meshes without a mask keep their points.
        let mut opacity_rng = Pcg32::new(hash_u64(params.seed ^ 0x0bac_1e5e ^ t as u64), t as u64);
        let expected = area * dens;
        // The fractional remainder is drawn, so small triangles still get their expected share.
        let n = expected.floor() as usize + usize::from(rng.next_f32() < expected.fract());
        let [a, b, c] = scene.tri_vertices(t);
        for _ in 0..n {
            let mut best = (f32::NEG_INFINITY, Vec2::ZERO);
            for _ in 0..params.candidates.max(1) {
                let bc = square_to_triangle(rng.next_2d());
                let p = a * (1.0 - bc.x - bc.y) + b * bc.x + c * bc.y;
                let d2 = if params.candidates > 1 {
                    grid.nearest2(p, &pts, spacing)
                } else {
                    0.0
                };
                if d2 > best.0 {
                    best = (d2, bc);
                }
            }
            let bc = best.1;
            let p = a * (1.0 - bc.x - bc.y) + b * bc.x + c * bc.y;
            let ns = scene.shading_normal(t, bc.x, bc.y);
            let ng = scene.tri_normal(t);
            let n = if ng.dot(ns) >= 0.0 { ng } else { -ng };
            let uv = scene.tri_uv(t, bc.x, bc.y);
            let (clip, inside) =
                disc_clip_and_inside([a, b, c], ng, features[t as usize], p, radius);
            let id = pts.len() as u32;
            // As the integrators' `passes_through` does, stochastically for partial opacity.
            kept.push(match material {
                Some(m) if m.opacity.is_some() => {
                    opacity_rng.next_f32() < m.opacity(&scene.images, uv)
                }
                _ => true,
            });
            pts.push(SurfacePoint {
                p,
                n,
                ns: if ns.dot(n) >= 0.0 { ns } else { -ns },
                radius,
                area: area_per_point,
                tri: t,
                uv,
                clip,
                inside,
            });
            grid.insert(p, id);
        }
    }
    if kept.iter().all(|&k| k) {
        return pts;
    }
    pts.into_iter()
        .zip(kept)
        .filter_map(|(p, k)| k.then_some(p))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opacity_masks_thin_the_points_and_null_surfaces_get_none() {
        use crate::math::Rgb;
        use crate::texture::Tex;
        let params = PointParams {
            points: 20_000,
            candidates: 4,
            radius_factor: 1.5,
            seed: 3,
            density: None,
            ..Default::default()
        };
        let base = crate::scene::cornell::cornell_box();
        let plain = generate(&base, &params);
        let on = |pts: &[SurfacePoint], s: &Scene, m: u32| {
            pts.iter()
                .filter(|p| s.triangles[p.tri as usize].material == m)
                .count()
        };
        let (clear, half) = (0u32, 1u32);
        let mut masked = base.clone();
        masked.materials[clear as usize].opacity = Some(Tex::Const(Rgb::splat(0.0)));
        masked.materials[half as usize].opacity = Some(Tex::Const(Rgb::splat(0.5)));
        let pts = generate(&masked, &params);
        assert!(on(&plain, &base, clear) > 500 && on(&plain, &base, half) > 500);
        assert_eq!(
            on(&pts, &masked, clear),
            0,
            "points on a fully transparent surface"
        );
        let kept = on(&pts, &masked, half) as f64 / on(&plain, &base, half) as f64;
        assert!(
            (kept - 0.5).abs() < 0.05,
            "kept {kept} of a half-opaque surface"
        );
        // Elsewhere the same points as without masks (the mask draws from its own stream).
        let others = |pts: &[SurfacePoint], s: &Scene| -> Vec<[f32; 3]> {
            pts.iter()
                .filter(|p| ![clear, half].contains(&s.triangles[p.tri as usize].material))
                .map(|p| p.p.to_array())
                .collect()
        };
        assert_eq!(others(&pts, &masked), others(&plain, &base));

        // A null surface gets no points, and the requested count goes to the others.
        let mut null = base.clone();
        null.materials[clear as usize].bsdf = crate::material::Bsdf::Null;
        let pts = generate(&null, &params);
        assert_eq!(on(&pts, &null, clear), 0);
        let n = pts.len() as f64;
        assert!((n / params.points as f64 - 1.0).abs() < 0.02, "{n} points");
    }

    #[test]
    fn discs_lie_in_their_triangles_plane_on_the_shading_side() {
        // The Cornell box with tilted smooth normals (as an OBJ with smoothing would give).
        let mut s = crate::scene::cornell::cornell_box();
        s.normals = (0..s.positions.len())
            .map(|i| {
                let t = i as f32 * 0.7;
                Vec3::new(t.sin(), t.cos(), (t * 1.3).sin()).normalize() * 0.3
            })
            .collect();
        for t in 0..s.triangles.len() {
            let ng = s.tri_normal(t as u32);
            let v = s.triangles[t].v;
            for k in v {
                // Keep each tilted normal on the front side of every face using the vertex.
                s.normals[k as usize] = (s.normals[k as usize] + ng).normalize();
            }
            s.triangles[t].flags |= crate::scene::TRI_SMOOTH;
        }
        let pts = generate(
            &s,
            &PointParams {
                points: 5000,
                candidates: 2,
                ..Default::default()
            },
        );
        let mut tilted = 0;
        for p in &pts {
            let ng = s.tri_normal(p.tri);
            assert!(p.n.dot(ng).abs() > 0.9999, "disc normal off its plane");
            let bc_ns = s.shading_normal(p.tri, 0.3, 0.3);
            tilted += (bc_ns.dot(ng) < 0.999) as usize;
            // Front = the side the shading normal faces.
            let ns = {
                let [a, b, c] = s.tri_vertices(p.tri);
                let (e1, e2, q) = (b - a, c - a, p.p - a);
                let d = e1.dot(e1) * e2.dot(e2) - e1.dot(e2).powi(2);
                let b1 = (e2.dot(e2) * q.dot(e1) - e1.dot(e2) * q.dot(e2)) / d;
                let b2 = (e1.dot(e1) * q.dot(e2) - e1.dot(e2) * q.dot(e1)) / d;
                s.shading_normal(p.tri, b1, b2)
            };
            assert!(p.n.dot(ns) >= 0.0);
        }
        assert!(tilted > pts.len() / 2, "the test normals must be tilted");
    }

    #[test]
    fn counts_follow_area_and_best_candidate_spreads_points() {
        let s = crate::scene::cornell::cornell_box();
        let total: f32 = (0..s.triangles.len() as u32).map(|t| s.tri_area(t)).sum();
        let uniform = generate(
            &s,
            &PointParams {
                points: 20_000,
                candidates: 1,
                ..Default::default()
            },
        );
        let blue = generate(
            &s,
            &PointParams {
                points: 20_000,
                candidates: 8,
                ..Default::default()
            },
        );
        assert!(
            (uniform.len() as f32 / 20_000.0 - 1.0).abs() < 0.03,
            "{}",
            uniform.len()
        );
        // Per-triangle counts are proportional to area (within Poisson-like noise of the remainder).
        let floor_area = s.tri_area(0) + s.tri_area(1);
        let on_floor = blue.iter().filter(|p| p.tri < 2).count() as f32;
        assert!((on_floor / blue.len() as f32 - floor_area / total).abs() < 0.01);
        // Best-candidate: the mean nearest-neighbour distance grows versus uniform sampling.
        let (lo, hi) = s.bounds();
        let mean_nn = |pts: &[SurfacePoint]| {
            let spacing = (total / 20_000.0).sqrt();
            let mut g = Grid::new(lo, hi, spacing);
            for (i, p) in pts.iter().enumerate() {
                g.insert(p.p, i as u32);
            }
            // Nearest other point: search with the point itself temporarily far away.
            let mut moved = pts.to_vec();
            pts.iter()
                .enumerate()
                .map(|(i, p)| {
                    moved[i].p = Vec3::splat(f32::INFINITY);
                    let d = g.nearest2(p.p, &moved, 5.0 * spacing).sqrt() as f64;
                    moved[i].p = p.p;
                    d
                })
                .sum::<f64>()
                / pts.len() as f64
        };
        let (mu, mb) = (mean_nn(&uniform), mean_nn(&blue));
        assert!(mb > 1.3 * mu, "best-candidate mean NN {mb} vs uniform {mu}");
    }

    #[test]
    fn feature_edges_are_rims_and_creases_and_discs_stop_at_them() {
        // A unit square floor (two triangles, one mesh) and a wall folded up along x = 1 as a
        // separate mesh with its own copies of the shared vertices.
        let mut s = Scene::empty("test");
        let v = |x: f32, y: f32, z: f32| Vec3::new(x, y, z);
        let floor = [v(0., 0., 0.), v(1., 0., 0.), v(1., 0., 1.), v(0., 0., 1.)];
        s.add_mesh(&floor, &[], &[], &[[0, 2, 1], [0, 3, 2]], 0, true);
        let wall = [v(1., 0., 0.), v(1., 0., 1.), v(1., 1., 1.), v(1., 1., 0.)];
        s.add_mesh(&wall, &[], &[], &[[0, 1, 2], [0, 2, 3]], 0, true);
        let f = feature_edges(&s);
        let is_feature = |t: usize, a: Vec3, b: Vec3| {
            let tv = s.tri_vertices(t as u32);
            (0..3)
                .find(|&k| {
                    let (p, q) = (tv[k], tv[(k + 1) % 3]);
                    (p == a && q == b) || (p == b && q == a)
                })
                .map(|k| f[t][k])
                .expect("edge of the triangle")
        };
        // The floor's diagonal joins coplanar faces: not a feature.
        assert!(!is_feature(0, floor[0], floor[2]) && !is_feature(1, floor[0], floor[2]));
        // The fold at x = 1 (welded across the two meshes) is a crease, the open sides are rims.
        assert!(is_feature(0, floor[1], floor[2]));
        assert!(is_feature(1, floor[3], floor[0]));
        assert!(is_feature(2, wall[1], wall[2]));
        // A disc 0.1 from the crease, radius 0.3: cut off beyond the crease, not before it.
        let n = s.tri_normal(0);
        let p = v(0.9, 0.0, 0.5);
        let (m, d) = disc_clip_and_inside(s.tri_vertices(0), n, f[0], p, 0.3)
            .0
            .expect("clipped");
        assert!((m - v(1., 0., 0.)).length() < 1e-5, "{m}");
        assert!((d - 0.1).abs() < 1e-5);
        assert!(
            disc_clip_and_inside(s.tri_vertices(0), n, f[0], v(0.5, 0.0, 0.5), 0.3)
                .0
                .is_none()
        );
        // Generated points carry their clips, and every clip line of a floor disc meets the floor.
        let pts = generate(
            &s,
            &PointParams {
                points: 400,
                candidates: 4,
                ..Default::default()
            },
        );
        assert!(pts.iter().any(|p| p.clip.is_some()));
        for p in pts.iter().filter(|p| p.tri < 2) {
            if let Some((m, d)) = p.clip {
                let edge_point = p.p + m * d;
                let inside =
                    |q: Vec3| (-1e-4..=1.0001).contains(&q.x) && (-1e-4..=1.0001).contains(&q.z);
                assert!(inside(edge_point), "clip line {edge_point} off the floor");
            }
        }
    }
}
