//! A photon map: stored photons in a kd-tree (kiddo), queried by the k nearest photons within a
//! radius, with a normal-compatibility test and an Epanechnikov kernel.
//!
//! Kernel: `w(d) = 2 (1 − d²/r²) / (π r²)`, with `r` the distance of the farthest photon gathered
//! (when k were found) or the search radius (when fewer were). For photons that are locally a
//! Poisson process this estimator is unbiased: given `r`, the other photons are uniform in the
//! disc, where `E[2(1 − d²/r²)] = 1`, and `E[(k−1)/(π r_k²)] = density` for the k-th neighbour
//! distance; the k-th photon itself sits on the rim with weight 0. Quasi-random photons are more
//! regular than Poisson, which leaves a bias of about `−1/(2k)` (1% at k = 50).
//!
//! Normal test: a photon counts only when its face-forward normal and the query's agree within
//! [`NORMAL_COS`] (25.8°). That rejects light arriving on the other side of a thin wall and on
//! surfaces meeting at a crease (the floor/wall corners of a room), while accepting photons across
//! a tessellated curved surface whose normal turns by less than 25° over the search radius.

use crate::math::{INV_PI, Rgb, Vec3};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use std::num::NonZeroUsize;

pub type Tree = ImmutableKdTree<f32, 3>;

/// cos 25.8°: see the module comment.
pub const NORMAL_COS: f32 = 0.9;

/// Flag: the photon's first hit after leaving the light (direct illumination).
pub const PHOTON_DIRECT: u32 = 1;

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Photon {
    pub p: Vec3,
    /// Unit direction back towards where the photon came from.
    pub wi: Vec3,
    /// Flux carried, already divided by the number of emitted photon paths.
    pub flux: Rgb,
    /// Shading normal turned to the side the photon arrived on.
    pub n: Vec3,
    pub flags: u32,
}

pub struct PhotonMap {
    pub photons: Vec<Photon>,
    /// Photon paths emitted to build this map (the flux normalisation).
    pub paths: u64,
    tree: Option<Tree>,
}

/// A kd-tree over points (`None` when there are none: kiddo refuses empty trees).
pub fn build_tree(points: &[[f32; 3]]) -> Option<Tree> {
    if points.is_empty() {
        return None;
    }
    Tree::new_from_slice(points).ok()
}

/// The `k` nearest items within `radius` of `p`, sorted by (distance², index) so that sums over
/// them do not depend on how the tree was built or searched.
pub fn k_nearest(tree: &Tree, p: Vec3, k: usize, radius: f32) -> Vec<(f32, u32)> {
    let q = p.to_array();
    let r2 = radius * radius;
    let mut v: Vec<(f32, u32)> = tree
        .query(&q)
        .nearest_n::<SquaredEuclidean<f32>>(NonZeroUsize::new(k.max(1)).unwrap())
        .within(r2)
        .execute()
        .into_iter()
        .map(|r| (r.distance, r.item))
        .collect();
    v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    v
}

impl PhotonMap {
    pub fn empty() -> Self {
        PhotonMap {
            photons: vec![],
            paths: 0,
            tree: None,
        }
    }

    pub fn new(photons: Vec<Photon>, paths: u64) -> Self {
        let pts: Vec<[f32; 3]> = photons.iter().map(|ph| ph.p.to_array()).collect();
        PhotonMap {
            tree: build_tree(&pts),
            photons,
            paths,
        }
    }

    pub fn len(&self) -> usize {
        self.photons.len()
    }
    pub fn is_empty(&self) -> bool {
        self.photons.is_empty()
    }

    /// Total flux stored (summed in f64: 10⁵ equal f32 terms would lose 0.1%).
    pub fn total_flux(&self) -> Rgb {
        let s = self
            .photons
            .iter()
            .fold(glam::DVec3::ZERO, |a, p| a + p.flux.as_dvec3());
        s.as_vec3()
    }

    /// Irradiance at `p` on a surface with face-forward normal `n`, from the `k` nearest photons
    /// within `radius`; `skip_direct` leaves out first-hit photons (direct light computed apart).
    pub fn irradiance(&self, p: Vec3, n: Vec3, k: usize, radius: f32, skip_direct: bool) -> Rgb {
        let Some(tree) = &self.tree else {
            return Rgb::ZERO;
        };
        let found = k_nearest(tree, p, k, radius);
        if found.is_empty() {
            return Rgb::ZERO;
        }
        let r2 = if found.len() >= k {
            found[found.len() - 1].0
        } else {
            radius * radius
        };
        if r2 <= 0.0 {
            return Rgb::ZERO;
        }
        let inv = 1.0 / r2;
        let mut e = Rgb::ZERO;
        for &(d2, i) in &found {
            let ph = &self.photons[i as usize];
            if (skip_direct && ph.flags & PHOTON_DIRECT != 0) || ph.n.dot(n) < NORMAL_COS {
                continue;
            }
            e += ph.flux * (2.0 * (1.0 - d2 * inv)).max(0.0);
        }
        e * (INV_PI * inv)
    }
}
