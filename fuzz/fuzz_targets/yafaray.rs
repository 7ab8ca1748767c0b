//! YafaRay XML (v3 and v4) from arbitrary text: the loader must return Ok or a scene error.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        // Relative image paths resolve under a directory that does not exist.
        if let Ok(scene) = microrender::scene::load::yafaray::load_str(Path::new("/nonexistent/fuzz.xml"), text) {
            let _ = scene.validate();
        }
    }
});
