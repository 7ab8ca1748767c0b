//! Cache files (photon maps, point hierarchies): 8 raw header bytes, so that a foreign file is
//! refused before decoding, a CRC-32 of the body, so that a damaged one is refused rather than
//! rendered from, then the bincode body, whose decoding is bounded by the file's size.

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
    let body = options()
        .serialize(value)
        .map_err(|e| Error::Other(format!("{}: cannot write {what}: {e}", path.display())))?;
    // Written beside the target and renamed into place: a full disk or a kill mid-write must not
    // leave a truncated cache for the next run to trip over.
    let mut partial = path.as_os_str().to_owned();
    partial.push(".partial");
    let partial = std::path::PathBuf::from(partial);
    let written = (|| {
        let file = std::fs::File::create(&partial)?;
        let mut w = std::io::BufWriter::new(file);
        w.write_all(header)?;
        w.write_all(&crc32fast::hash(&body).to_le_bytes())?;
        w.write_all(&body)?;
        w.flush()?;
        std::fs::rename(&partial, path)
    })();
    written.map_err(|e| {
        let _ = std::fs::remove_file(&partial);
        Error::io(path, e)
    })
}

/// `Ok(None)` when `path` does not exist; an error naming the file when it is not a `what` (wrong
/// header) or is damaged (checksum, decoding).
pub fn read<T: serde::de::DeserializeOwned>(
    path: &Path,
    header: &[u8; 8],
    what: &str,
) -> Result<Option<T>> {
    let bad = |m: String| Error::Other(format!("{}: {m}", path.display()));
    // A FIFO or device would block the read (and a signal with it), a folder cannot be one.
    if let Ok(m) = std::fs::metadata(path)
        && !m.is_file()
    {
        return Err(bad(format!(
            "is not a regular file, so it cannot hold a {what}; choose another file"
        )));
    }
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(Error::io(path, e)),
    };
    if bytes.len() < 12 || bytes[..8] != header[..] {
        return Err(bad(format!(
            "not a {what} of this version (wrong header); delete it or choose another file"
        )));
    }
    let crc = u32::from_le_bytes(bytes[8..12].try_into().expect("four bytes"));
    let body = &bytes[12..];
    if crc32fast::hash(body) != crc {
        return Err(bad(format!(
            "damaged {what} (checksum mismatch); delete it or choose another file"
        )));
    }
    // The size limit keeps a damaged length field from asking for an absurd allocation.
    options()
        .with_limit(body.len() as u64)
        .deserialize(body)
        .map(Some)
        .map_err(|e| {
            bad(format!(
                "damaged {what} ({e}); delete it or choose another file"
            ))
        })
}
