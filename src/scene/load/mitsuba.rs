//! mitsuba loader (in progress).

use super::LoadOptions;
use crate::error::{Error, Result};
use crate::scene::Scene;
use std::path::Path;

pub fn load(path: &Path, _opts: &LoadOptions) -> Result<Scene> {
    Err(Error::scene(
        path,
        None,
        "mitsuba scenes are not supported yet",
    ))
}
