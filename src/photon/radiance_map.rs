//! The radiance map (YafaRay's `radianceMap`): outgoing diffuse radiance pre-gathered at a thinned
//! subset of the diffuse photon hits, so that a final-gather ray costs one nearest-point lookup
//! instead of a k-nearest density estimate.
//!
//! - Candidates: about 1/8 of the diffuse-map photons, picked by a hash of the photon's index and
//!   bounce (deterministic, independent of threads).
//! - Thinning: each kept candidate, in photon order, removes the later candidates within
//!   `THIN_FRACTION · diffuse_radius` whose normal agrees (YafaRay: 0.1 of the search radius). A
//!   pre-gathered value averages the photons of a disc of up to `diffuse_radius`; two points a
//!   tenth of that apart share more than 87% of their disc, so the dropped one carries almost no
//!   information, while the radiance map's spacing stays far below the density estimate's own
//!   footprint (no visible blockiness in the nearest-point lookup). It matters where photons pile
//!   up (bright spots, caustics), which is also where pre-gathering is most redundant.
//! - Pre-gather (parallel, chunks of 32): `L = ρ/π · (E_diffuse + E_caustic)` with the material's
//!   diffuse reflectance at the candidate. The caustic irradiance is included because final
//!   gathering reads this map for *all* light leaving the surface it hits.
//! - Lookup: the nearest point within `2 · diffuse_radius` with a compatible normal.

use super::map::{NORMAL_COS, Tree, build_tree, k_nearest};
use crate::math::{Rgb, Vec3};
use crate::render::Progress;
use rayon::prelude::*;

/// Fraction of the diffuse radius within which candidates are thinned (see the module comment).
pub const THIN_FRACTION: f32 = 0.1;
/// Fraction of diffuse-map photons that become candidates (YafaRay: 0.125).
pub const CANDIDATE_FRACTION: f32 = 0.125;
/// Nearest radiance points examined for a compatible normal.
const LOOKUP_K: usize = 16;

/// A radiance-map candidate, recorded while shooting.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Candidate {
    pub p: Vec3,
    /// Face-forward shading normal (towards the side the photon arrived on).
    pub n: Vec3,
    /// Diffuse reflectance of the material at the hit.
    pub rho: Rgb,
}

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RadiancePoint {
    pub p: Vec3,
    pub n: Vec3,
    /// Outgoing diffuse radiance.
    pub radiance: Rgb,
}

pub struct RadianceMap {
    pub points: Vec<RadiancePoint>,
    /// Lookup radius (2 · diffuse_radius).
    pub lookup_radius: f32,
    tree: Option<Tree>,
}

/// Greedy thinning in candidate order: deterministic, O(n · neighbours).
pub fn thin(cands: &[Candidate], radius: f32) -> Vec<Candidate> {
    if radius <= 0.0 || cands.len() < 2 {
        return cands.to_vec();
    }
    let pts: Vec<[f32; 3]> = cands.iter().map(|c| c.p.to_array()).collect();
    let Some(tree) = build_tree(&pts) else {
        return vec![];
    };
    let mut removed = vec![false; cands.len()];
    let r2 = radius * radius;
    for i in 0..cands.len() {
        if removed[i] {
            continue;
        }
        let c = &cands[i];
        for r in tree
            .query(&pts[i])
            .within::<kiddo::SquaredEuclidean<f32>>(r2)
            .execute()
        {
            let j = r.item as usize;
            if j > i && cands[j].n.dot(c.n) >= NORMAL_COS {
                removed[j] = true;
            }
        }
    }
    cands
        .iter()
        .zip(&removed)
        .filter(|(_, r)| !**r)
        .map(|(c, _)| *c)
        .collect()
}

impl RadianceMap {
    pub fn empty(lookup_radius: f32) -> Self {
        RadianceMap {
            points: vec![],
            lookup_radius,
            tree: None,
        }
    }

    pub fn from_points(points: Vec<RadiancePoint>, lookup_radius: f32) -> Self {
        let pts: Vec<[f32; 3]> = points.iter().map(|r| r.p.to_array()).collect();
        RadianceMap {
            tree: build_tree(&pts),
            points,
            lookup_radius,
        }
    }

    /// Pre-gathers `cands` with `radiance(p, n, rho)` in parallel (chunks of 32, in order).
    pub fn pregather<F>(
        cands: &[Candidate],
        lookup_radius: f32,
        progress: &Progress,
        radiance: F,
    ) -> Self
    where
        F: Fn(Vec3, Vec3, Rgb) -> Rgb + Sync,
    {
        let points: Vec<RadiancePoint> = cands
            .par_chunks(32)
            .flat_map_iter(|chunk| {
                let v: Vec<RadiancePoint> = chunk
                    .iter()
                    .map(|c| RadiancePoint {
                        p: c.p,
                        n: c.n,
                        radiance: radiance(c.p, c.n, c.rho),
                    })
                    .collect();
                progress.inc(chunk.len() as u64);
                v
            })
            .collect();
        Self::from_points(points, lookup_radius)
    }

    /// Radiance of the nearest point to `p` within the lookup radius whose normal agrees with `n`
    /// (face-forward towards the viewer); `None` when there is none.
    pub fn nearest(&self, p: Vec3, n: Vec3) -> Option<Rgb> {
        let tree = self.tree.as_ref()?;
        // Fast path: the nearest point usually has a compatible normal.
        let q = p.to_array();
        let near = tree
            .query(&q)
            .nearest_one::<kiddo::SquaredEuclidean<f32>>()
            .execute();
        if near.distance > self.lookup_radius * self.lookup_radius {
            return None;
        }
        let r = &self.points[near.item as usize];
        if r.n.dot(n) >= NORMAL_COS {
            return Some(r.radiance);
        }
        k_nearest(tree, p, LOOKUP_K, self.lookup_radius)
            .into_iter()
            .map(|(_, i)| &self.points[i as usize])
            .find(|r| r.n.dot(n) >= NORMAL_COS)
            .map(|r| r.radiance)
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}
