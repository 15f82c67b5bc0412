//! Writing result files so that a failure names the file and what the OS said (a full disk
//! says `No space left on device (os error 28)`), never a bare `io::Error`.

use std::path::{Path, PathBuf};

/// A file that could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {}: {source}", path.display())]
pub struct WriteError {
    /// The file.
    pub path: PathBuf,
    /// What the OS said.
    #[source]
    pub source: std::io::Error,
}

impl WriteError {
    /// The error of writing `path`, as a `map_err` closure.
    pub fn at(path: &Path) -> impl Fn(std::io::Error) -> WriteError + '_ {
        move |source| WriteError {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// `std::fs::write` whose error names the file.
pub fn write(path: &Path, contents: impl AsRef<[u8]>) -> Result<(), WriteError> {
    std::fs::write(path, contents).map_err(WriteError::at(path))
}

/// Writes `value` as pretty JSON to `path`, the form of every result in the run directory.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<(), WriteError> {
    let json = serde_json::to_string_pretty(value)
        .map_err(|e| WriteError::at(path)(std::io::Error::other(e)))?;
    write(path, json)
}
