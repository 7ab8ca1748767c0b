//! Shared by the file-based targets: writes the input to a per-process temporary file with the
//! given extension and loads it through `microrender::scene::load::load` (format detection
//! included).
use microrender::scene::load::{LoadOptions, load};
use std::path::PathBuf;

pub fn load_as(ext: &str, data: &[u8]) {
    let dir = std::env::temp_dir().join(format!("microrender-fuzz-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let path: PathBuf = dir.join(format!("input.{ext}"));
    if std::fs::write(&path, data).is_ok() {
        let _ = load(&path, &LoadOptions::default());
    }
}
