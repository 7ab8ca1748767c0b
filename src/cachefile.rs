//! Cache files (photon maps, point hierarchies): 8 raw header bytes, so that a foreign file is
//! refused before decoding, then a bincode body whose decoding is bounded by the file's size.

use crate::error::{Error, Result};
use bincode::Options;
use std::io::Write;
use std::path::Path;

fn options() -> impl Options {
    bincode::DefaultOptions::new()
        .with_fixint_encoding()
        .allow_trailing_bytes()
}

/// Writes `value` to `path` behind `header`; `what` names the cache in messages.
pub fn write<T: serde::Serialize>(
    path: &Path,
    header: &[u8; 8],
    value: &T,
    what: &str,
) -> Result<()> {
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut w = std::io::BufWriter::new(file);
    w.write_all(header).map_err(|e| Error::io(path, e))?;
    options()
        .serialize_into(&mut w, value)
        .map_err(|e| Error::Other(format!("{}: cannot write {what}: {e}", path.display())))?;
    w.flush().map_err(|e| Error::io(path, e))
}

/// `Ok(None)` when `path` does not exist; an error naming the file when it is not a `what` (wrong
/// header) or is damaged.
pub fn read<T: serde::de::DeserializeOwned>(
    path: &Path,
    header: &[u8; 8],
    what: &str,
) -> Result<Option<T>> {
    let file = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(Error::io(path, e)),
    };
    let bad = |m: String| Error::Other(format!("{}: {m}", path.display()));
    let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    let mut r = std::io::BufReader::new(file);
    let mut head = [0u8; 8];
    if std::io::Read::read_exact(&mut r, &mut head).is_err() || head != *header {
        return Err(bad(format!(
            "not a {what} of this version (wrong header); delete it or choose another file"
        )));
    }
    // The size limit keeps a damaged length field from asking for an absurd allocation.
    options()
        .with_limit(len)
        .deserialize_from(r)
        .map(Some)
        .map_err(|e| {
            bad(format!(
                "damaged {what} ({e}); delete it or choose another file"
            ))
        })
}
