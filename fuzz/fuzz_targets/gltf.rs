//! glTF / GLB from arbitrary bytes. `load_bytes` is called directly, not `load`, so that a panic
//! inside the gltf crate (which `load` turns into an error) is still reported as a crash.
#![no_main]
use libfuzzer_sys::fuzz_target;
use microrender::scene::load::{LoadOptions, gltf};
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if let Ok(scene) = gltf::load_bytes(Path::new("/nonexistent/fuzz.glb"), data, &LoadOptions::default()) {
        let _ = scene.validate();
    }
});
