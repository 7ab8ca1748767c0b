//! OBJ/MTL loading via tobj (in progress).

use super::LoadOptions;
use crate::error::{Error, Result};
use crate::scene::Scene;
use std::path::Path;

pub fn load_standalone(path: &Path, _opts: &LoadOptions) -> Result<Scene> {
    Err(Error::scene(
        path,
        None,
        "standalone OBJ scenes are not supported yet",
    ))
}
