//! What the loads of one run share. `--frames` reads its glTF again for every frame; what a load
//! derives from the file's bytes alone (decoded images, MikkTSpace tangent frames) is kept here
//! and handed to the next load made from the same bytes, so that a camera fly-through decodes
//! its textures and computes its tangents once. Every entry is keyed by what it was made from,
//! so a reused entry is bit for bit what a fresh load computes.
//!
//! Entries that a load did not use are dropped at the start of the load after it: a mesh moving
//! every frame makes new tangents every frame, and keeping them all would grow without bound.

use crate::error::{Error, Result};
use crate::hash::slices_hash;
use crate::math::{Vec2, Vec3};
use crate::scene::tangents::{TangentMesh, mikktspace};
use crate::texture::{ColorSpace, Image};
use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

/// The shared store of one run; cloning shares it (the load options carry it from frame to
/// frame). Loaders that do not use it lose nothing.
#[derive(Clone, Default)]
pub struct LoadCache {
    inner: Arc<Mutex<Inner>>,
    reused_images: Arc<AtomicUsize>,
    reused_tangents: Arc<AtomicUsize>,
}

/// What it holds, not its texels: the options that carry it are printed in messages.
impl std::fmt::Debug for LoadCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (images, tangents) = self.held();
        write!(
            f,
            "LoadCache {{ {images} images, {tangents} tangent meshes }}"
        )
    }
}

/// Key → an entry and the last load that used it.
type Kept<K, V> = HashMap<K, (Arc<V>, u64)>;

#[derive(Default)]
struct Inner {
    /// Counts loads ([`LoadCache::begin_load`]).
    load: u64,
    images: Kept<String, Image>,
    tangents: Kept<u64, TangentMesh>,
}

impl LoadCache {
    /// Starts a load: entries that neither the previous load nor this one used go.
    pub fn begin_load(&self) {
        let mut g = self.lock();
        g.load += 1;
        let keep = g.load - 1;
        g.images.retain(|_, (_, used)| *used >= keep);
        g.tangents.retain(|_, (_, used)| *used >= keep);
    }

    /// The image under `key`, or the one `make` returns, which is then kept. `make` runs without
    /// the lock held. Errors are not kept: a file fixed during the run is read again.
    pub fn image(&self, key: String, make: impl FnOnce() -> Result<Image>) -> Result<Arc<Image>> {
        self.kept(|g| &mut g.images, &self.reused_images, key, make)
    }

    /// The entry under `key` in the map `map` picks, marked as used by this load (and counted in
    /// `reused`), or the one `make` returns, which is then kept.
    fn kept<K: std::hash::Hash + Eq, V>(
        &self,
        map: fn(&mut Inner) -> &mut Kept<K, V>,
        reused: &AtomicUsize,
        key: K,
        make: impl FnOnce() -> Result<V>,
    ) -> Result<Arc<V>> {
        {
            let mut g = self.lock();
            let load = g.load;
            if let Some((v, used)) = map(&mut g).get_mut(&key) {
                *used = load;
                reused.fetch_add(1, Ordering::Relaxed);
                return Ok(v.clone());
            }
        }
        let v = Arc::new(make()?);
        let mut g = self.lock();
        let load = g.load;
        map(&mut g).insert(key, (v.clone(), load));
        Ok(v)
    }

    /// The image file `path` ([`Image::load`]), kept under its path, size, modification time
    /// and (on Unix) inode and change time: a texture rewritten or replaced during the run is
    /// read again, even within a coarse clock's tick when the rewrite renames a new file in.
    pub fn image_file(&self, path: &Path, cs: ColorSpace) -> Result<Arc<Image>> {
        let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
        let stamp = meta.modified().ok();
        #[cfg(unix)]
        let node = {
            use std::os::unix::fs::MetadataExt;
            (meta.dev(), meta.ino(), meta.ctime(), meta.ctime_nsec())
        };
        #[cfg(not(unix))]
        let node = ();
        let key = format!(
            "file {cs:?} {} {stamp:?} {node:?} {}",
            meta.len(),
            path.display()
        );
        self.image(key, || Image::load(path, cs))
    }

    /// Encoded image bytes ([`Image::decode`]; `name` names them in errors), kept under a hash
    /// of the bytes.
    pub fn image_bytes(&self, bytes: &[u8], name: &Path, cs: ColorSpace) -> Result<Arc<Image>> {
        let key = format!(
            "bytes {cs:?} {} {:016x} {}",
            bytes.len(),
            slices_hash(&[bytes]),
            name.display()
        );
        self.image(key, || Image::decode(bytes, name, cs))
    }

    /// [`mikktspace`] of a mesh, kept under a hash of its inputs (each with its length).
    pub fn tangents(
        &self,
        positions: &[Vec3],
        normals: &[Vec3],
        uvs: &[Vec2],
        tris: &[[u32; 3]],
    ) -> Arc<TangentMesh> {
        let key = slices_hash(&[
            bytemuck::cast_slice(positions),
            bytemuck::cast_slice(normals),
            bytemuck::cast_slice(uvs),
            bytemuck::cast_slice(tris),
        ]);
        let made = self.kept(
            |g| &mut g.tangents,
            &self.reused_tangents,
            key,
            || Ok(mikktspace(positions, normals, uvs, tris)),
        );
        made.expect("MikkTSpace cannot fail")
    }

    /// How many images, and how many meshes' tangents, loads have taken from the cache.
    pub fn reused(&self) -> (usize, usize) {
        (
            self.reused_images.load(Ordering::Relaxed),
            self.reused_tangents.load(Ordering::Relaxed),
        )
    }

    /// How many images and tangent meshes the cache holds.
    pub fn held(&self) -> (usize, usize) {
        let g = self.lock();
        (g.images.len(), g.tangents.len())
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // Entries go in whole, so a loader that panicked leaves a consistent map behind.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Rgb;

    #[test]
    fn entries_a_load_does_not_use_are_dropped_after_the_next() {
        let c = LoadCache::default();
        let make = |v: f32| move || Ok(Image::constant(Rgb::splat(v)));
        c.begin_load();
        let a = c.image("a".into(), make(1.0)).unwrap();
        c.image("b".into(), make(2.0)).unwrap();
        c.begin_load();
        // Served from the cache, whatever `make` would make now.
        assert!(Arc::ptr_eq(&a, &c.image("a".into(), make(9.0)).unwrap()));
        assert_eq!(c.held(), (2, 0));
        c.begin_load();
        // "b" was not used by the previous load: gone; "a" stays.
        assert_eq!(c.held(), (1, 0));
        assert_eq!(c.reused(), (1, 0));
        let failed = c.image("c".into(), || Err(Error::Other("no".into())));
        assert!(failed.is_err());
        assert_eq!(c.held(), (1, 0));
    }

    #[test]
    fn tangents_are_kept_by_their_inputs() {
        let c = LoadCache::default();
        let p = [Vec3::ZERO, Vec3::X, Vec3::Y];
        let n = [Vec3::Z; 3];
        let uv = [Vec2::ZERO, Vec2::X, Vec2::Y];
        let t = c.tangents(&p, &n, &uv, &[[0, 1, 2]]);
        assert_eq!(*t, mikktspace(&p, &n, &uv, &[[0, 1, 2]]));
        assert!(Arc::ptr_eq(&t, &c.tangents(&p, &n, &uv, &[[0, 1, 2]])));
        // Other UVs: computed anew.
        let flipped = [Vec2::ZERO, Vec2::Y, Vec2::X];
        assert!(!Arc::ptr_eq(
            &t,
            &c.tangents(&p, &n, &flipped, &[[0, 1, 2]])
        ));
        assert_eq!(c.reused(), (0, 1));
    }
}
