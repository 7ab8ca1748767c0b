//! The photon cache (`--photon-cache FILE`): the photon maps and the radiance map in a bincode
//! file, keyed by a hash of everything that shapes them (geometry, materials, textures, lights)
//! and by the photon parameters. The kd-trees are rebuilt on load (a fraction of a second; kiddo's
//! trees are not serialisable without an extra feature, and rebuilding keeps the file portable).
//!
//! A file whose key does not match is refused with a message that says what differs, not
//! silently overwritten: a cache is often shared across the frames of an animation, and
//! re-shooting would hide a scene change the user did not intend.

use super::map::{Photon, PhotonMap};
use super::radiance_map::{RadianceMap, RadiancePoint};
use super::{BuildStats, PhotonMaps, PhotonSettings};
use crate::error::{Error, Result};
use crate::hash::StableHasher;
use crate::scene::Scene;
use std::path::Path;

const MAGIC: &str = "microrender-photon-cache";
/// Bumped when the key changes meaning (2: the scene hash takes each texture by its own hash).
const VERSION: u32 = 2;
/// Raw bytes in front of the bincode body, so foreign files are refused before decoding.
/// (2: the body carries a checksum.)
const HEADER: &[u8; 8] = b"MRPHOTO2";

/// The photon parameters that change the maps (not the eye pass), plus the seed.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CacheKey {
    pub scene_hash: u64,
    pub seed: u64,
    pub params: Vec<(String, String)>,
}

impl CacheKey {
    pub fn new(scene: &Scene, s: &PhotonSettings, seed: u64) -> Self {
        let p = |n: &str, v: String| (n.to_string(), v);
        let rm = s.wants_radiance_map();
        CacheKey {
            scene_hash: scene_hash(scene),
            seed,
            params: vec![
                p("diffuse", s.diffuse.to_string()),
                p("diffuse_photons", s.diffuse_photons.to_string()),
                p("bounces", s.bounces.to_string()),
                p("caustics", s.caustics.to_string()),
                p("caustic_photons", s.caustic_photons.to_string()),
                p("caustic_depth", s.caustic_depth.to_string()),
                // The radii and counts enter the pre-gathered radiance map.
                p("diffuse_radius", format!("{:?}", s.diffuse_radius)),
                p("diffuse_search", s.diffuse_search.to_string()),
                p("caustic_radius", format!("{:?}", s.caustic_radius)),
                p("caustic_mix", s.caustic_mix.to_string()),
                p("radiance map (final_gather or show_map)", rm.to_string()),
            ],
        }
    }

    /// Human-readable differences from `other` (the current run's key).
    fn differences(&self, now: &CacheKey) -> Vec<String> {
        let mut d = vec![];
        if self.scene_hash != now.scene_hash {
            d.push(format!(
                "the scene differs (geometry/materials/textures/lights hash {:016x} in the cache, {:016x} now)",
                self.scene_hash, now.scene_hash
            ));
        }
        if self.seed != now.seed {
            d.push(format!("seed {} in the cache, {} now", self.seed, now.seed));
        }
        for (a, b) in self.params.iter().zip(&now.params) {
            if a != b {
                d.push(format!("{} = {} in the cache, {} now", a.0, a.1, b.1));
            }
        }
        if self.params.len() != now.params.len() {
            d.push("the cache lists other parameters".into());
        }
        d
    }
}

#[derive(serde::Serialize, serde::Deserialize)]
struct CacheFile {
    magic: String,
    version: u32,
    key: CacheKey,
    diffuse: Vec<Photon>,
    diffuse_paths: u64,
    caustic: Vec<Photon>,
    caustic_paths: u64,
    radiance: Vec<RadiancePoint>,
    candidates: usize,
}

/// Hash of what photon shooting sees: geometry, materials, textures and lights (not the camera
/// or film, so camera moves reuse the cache).
pub fn scene_hash(scene: &Scene) -> u64 {
    scene_hashes(scene).scene
}

/// [`scene_hash`], and beside it the hash of the same minus the lights.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SceneHashes {
    /// What the BVH and the micro hierarchy's points, tree and cover masks are made from:
    /// geometry, materials and textures (materials cut points where their opacity masks are
    /// open, and they decide which discs are two-sided).
    pub unlit: u64,
    /// The same and the lights: what photons and lit leaves depend on.
    pub scene: u64,
}

/// Both hashes of `scene` in one pass over its arenas.
pub fn scene_hashes(scene: &Scene) -> SceneHashes {
    let mut h = StableHasher::new();
    put(&mut h, &scene.positions);
    put(&mut h, &scene.normals);
    put(&mut h, &scene.uvs);
    // Normal maps turn photons in their tangent frames.
    put(&mut h, &scene.tangents);
    put(&mut h, &scene.triangles);
    put(&mut h, &scene.materials);
    // Each image by its content's hash, computed once per decoded image: an animation's frames
    // share them (`scene::load::reuse`), so its textures are hashed once, not on every frame.
    let digests: Vec<u64> = scene.images.iter().map(|im| im.digest()).collect();
    put(&mut h, &digests);
    let unlit = h.clone().finish();
    put(&mut h, &scene.lights);
    SceneHashes {
        unlit,
        scene: h.finish(),
    }
}

/// Feeds `v`'s serialised bytes to the hash.
fn put(h: &mut StableHasher, v: &impl serde::Serialize) {
    bincode::serialize_into(h, v).expect("hashing cannot fail");
}

/// Writes `maps` to `path` under `key`.
pub fn save(path: &Path, key: &CacheKey, maps: &PhotonMaps) -> Result<()> {
    let f = CacheFile {
        magic: MAGIC.into(),
        version: VERSION,
        key: key.clone(),
        diffuse: maps.diffuse.photons.clone(),
        diffuse_paths: maps.diffuse.paths,
        caustic: maps.caustic.photons.clone(),
        caustic_paths: maps.caustic.paths,
        radiance: maps.radiance.points.clone(),
        candidates: maps.stats.candidates,
    };
    crate::cachefile::write(path, HEADER, &f, "photon cache")
}

/// Loads `path` when it exists: `Ok(None)` when there is no such file, an error when the file is
/// not a photon cache or was made for another scene or other photon parameters.
pub fn load(path: &Path, key: &CacheKey, s: &PhotonSettings) -> Result<Option<PhotonMaps>> {
    let bad = |m: String| Error::Other(format!("{}: {m}", path.display()));
    let Some(f): Option<CacheFile> = crate::cachefile::read(path, HEADER, "photon cache")? else {
        return Ok(None);
    };
    if f.magic != MAGIC || f.version != VERSION {
        return Err(bad(format!(
            "not a photon cache of this version (found '{}' v{}, expected '{MAGIC}' v{VERSION}); delete it or choose another file",
            f.magic, f.version
        )));
    }
    let diff = f.key.differences(key);
    if !diff.is_empty() {
        return Err(bad(format!(
            "photon cache does not match this render: {}. Delete the file to re-shoot, or use another --photon-cache file",
            diff.join("; ")
        )));
    }
    let t = std::time::Instant::now();
    let (diffuse, caustic) = rayon::join(
        || PhotonMap::new(f.diffuse, f.diffuse_paths),
        || PhotonMap::new(f.caustic, f.caustic_paths),
    );
    let radiance = RadianceMap::from_points(f.radiance, 2.0 * s.diffuse_radius);
    Ok(Some(PhotonMaps {
        diffuse,
        caustic,
        radiance,
        diffuse_radius: s.diffuse_radius,
        diffuse_search: s.diffuse_search,
        caustic_radius: s.caustic_radius,
        caustic_mix: s.caustic_mix,
        stats: BuildStats {
            tree_s: t.elapsed().as_secs_f64(),
            diffuse_paths: f.diffuse_paths,
            caustic_paths: f.caustic_paths,
            candidates: f.candidates,
            from_cache: true,
            ..Default::default()
        },
    }))
}
