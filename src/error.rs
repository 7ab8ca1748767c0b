//! Library error type. Scene errors carry the file and, where known, the line and element.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A scene file problem: names the file, the place (line or element) and what is wrong.
    #[error("{file}{line}: {msg}", file = .file.display(), line = .line.map(|l| format!(":{l}")).unwrap_or_default())]
    Scene {
        file: PathBuf,
        line: Option<u32>,
        msg: String,
    },
    /// The I/O error shows in the message itself, not as a chained source as well (the CLI
    /// prints chains, which said "scene file not found: scene file not found").
    #[error("{path}: {err}", path = .path.display())]
    Io { path: PathBuf, err: std::io::Error },
    #[error("{path}: cannot read image: {msg}", path = .path.display())]
    Image { path: PathBuf, msg: String },
    #[error("{path}: cannot write image: {msg}", path = .path.display())]
    ImageWrite { path: PathBuf, msg: String },
    #[error("invalid parameter: {0}")]
    Param(String),
    #[error("{0}")]
    Other(String),
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub fn scene(file: impl Into<PathBuf>, line: Option<u32>, msg: impl Into<String>) -> Self {
        Error::Scene {
            file: file.into(),
            line,
            msg: msg.into(),
        }
    }
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            err: source,
        }
    }
}
