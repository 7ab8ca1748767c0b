//! `--micro-cache FILE`: the point hierarchy (points, tree, radiance) saved and reloaded when the
//! scene, the photon maps that lit it and the point parameters are the same (checked by a key);
//! a mismatch is refused with what differs, like the photon cache.

use super::hierarchy::Hierarchy;
use super::points::PointParams;
use crate::error::{Error, Result};
use crate::photon::PhotonSettings;
use crate::photon::cache::CacheKey;
use std::path::Path;

/// Bumped when what the file holds changes meaning (2: inner nodes average facing leaves, leaves
/// read the radiance map; 3: discs in their triangles' planes; 5: discs clipped at feature
/// edges; 6: leaves lit along their shading normals; 7: points thinned by opacity masks, none on
/// null surfaces; 8: leaves without a diffuse part lit by gather paths, and the body checksummed;
/// 9: curved nodes cover by their convexity; 10: inner nodes without a clip carry their box;
/// 11: diffuse leaves lit by a gather of their own; 12: curved nodes carry cover masks; 13: the
/// scene hash takes each texture by its own hash; 14: leaves say whether they lie inside their
/// triangles), so an older cache is refused rather than
/// silently reused.
const HEADER: &[u8; 8] = b"MRMICR14";

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MicroKey {
    /// Scene, photon parameters and seed: what lit the leaves.
    pub photons: CacheKey,
    pub points: usize,
    pub density: Option<f32>,
    pub candidates: u32,
    pub radius_factor: f32,
    pub cover_masks: bool,
    /// How the leaves were lit besides the photon maps: gather paths of `fg_bounces` bounces
    /// (leaves without a diffuse part; with `micro_leaf_rays` > 0 every leaf), continued below
    /// `fg_min_pathlen`, direct light through `transparent_shadows`/`shadow_depth`.
    pub leaf_lighting: LeafLighting,
}

/// The parameters a leaf's light depends on beyond the photon maps (see [`MicroKey`]).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LeafLighting {
    pub fg_bounces: u32,
    pub fg_min_pathlen: f32,
    pub leaf_rays: u32,
    pub transparent_shadows: bool,
    pub shadow_depth: u32,
}

impl LeafLighting {
    pub fn new(s: &PhotonSettings) -> Self {
        LeafLighting {
            fg_bounces: s.fg_bounces,
            fg_min_pathlen: s.fg_min_pathlen,
            leaf_rays: s.micro.leaf_rays,
            transparent_shadows: s.transparent_shadows,
            shadow_depth: s.shadow_depth,
        }
    }
}

impl MicroKey {
    pub fn new(photons: CacheKey, p: &PointParams, s: &PhotonSettings) -> Self {
        MicroKey {
            photons,
            leaf_lighting: LeafLighting::new(s),
            points: p.points,
            density: p.density,
            candidates: p.candidates,
            radius_factor: p.radius_factor,
            cover_masks: p.cover_masks,
        }
    }
}

pub fn save(path: &Path, key: &MicroKey, h: &Hierarchy) -> Result<()> {
    crate::cachefile::write(path, HEADER, &(key, h), "micro cache")
}

/// `Ok(None)` when the file does not exist; an error when it is not a micro cache or was made
/// for another scene, other photons or other point parameters.
pub fn load(path: &Path, key: &MicroKey) -> Result<Option<Hierarchy>> {
    let Some((k, h)): Option<(MicroKey, Hierarchy)> =
        crate::cachefile::read(path, HEADER, "micro cache")?
    else {
        return Ok(None);
    };
    let bad = |m: String| Error::Other(format!("{}: {m}", path.display()));
    if k != *key {
        let mut what = vec![];
        if k.photons != key.photons {
            what.push("the scene or its photon maps differ".to_string());
        }
        if (k.points, k.density, k.candidates) != (key.points, key.density, key.candidates)
            || k.radius_factor != key.radius_factor
        {
            what.push(format!(
                "point parameters differ (cache: {} points, density {:?}, {} candidates, radius factor {}; now: {} points, density {:?}, {} candidates, radius factor {})",
                k.points, k.density, k.candidates, k.radius_factor, key.points, key.density, key.candidates, key.radius_factor
            ));
        }
        if k.cover_masks != key.cover_masks {
            what.push(format!(
                "micro_cover_masks differs (cache: {}; now: {})",
                k.cover_masks, key.cover_masks
            ));
        }
        if k.leaf_lighting != key.leaf_lighting {
            let show = |l: &LeafLighting| {
                format!(
                    "fg_bounces {}, fg_min_pathlen {}, micro_leaf_rays {}, transparent_shadows {}, shadow_depth {}",
                    l.fg_bounces,
                    l.fg_min_pathlen,
                    l.leaf_rays,
                    l.transparent_shadows,
                    l.shadow_depth
                )
            };
            what.push(format!(
                "the leaves' lighting differs (cache: {}; now: {})",
                show(&k.leaf_lighting),
                show(&key.leaf_lighting)
            ));
        }
        return Err(bad(format!(
            "micro cache does not match this render: {}. Delete the file to rebuild, or use another --micro-cache file",
            what.join("; ")
        )));
    }
    let masks = (h.leaves as usize).saturating_sub(1) * super::cover::VIEW_LINES;
    if h.nodes.len() != (2 * h.leaves as usize).saturating_sub(1)
        || h.points.len() != h.leaves as usize
        || (h.cover_masks.len() != masks && !h.cover_masks.is_empty())
        || h.cover_masks.is_empty() == key.cover_masks && h.leaves > 1
    {
        return Err(bad(
            "damaged micro cache (inconsistent hierarchy); delete it".into(),
        ));
    }
    Ok(Some(h))
}
