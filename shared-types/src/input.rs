//! Reading what a user or another process hands over without trusting it: only regular
//! files (a FIFO or a device would block or never end), never more than a stated cap, and
//! values echoed in messages cut to a readable length.

use std::fs::{File, OpenOptions};
use std::io::Read;
use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
use std::path::Path;

/// Characters of an echoed value kept in a message; the rest is elided.
pub const ECHO_MAX_CHARS: usize = 80;

/// `text` as a message may echo it: at most [`ECHO_MAX_CHARS`] characters, then an ellipsis
/// and the original length, so a huge value still gives a one-line message.
pub fn elide(text: &str) -> String {
    elide_to(text, ECHO_MAX_CHARS)
}

/// `text` cut to `max_chars` characters, then an ellipsis and the original length.
pub fn elide_to(text: &str, max_chars: usize) -> String {
    let chars = text.chars().count();
    if chars <= max_chars {
        return text.to_string();
    }
    let kept: String = text.chars().take(max_chars).collect();
    format!("{kept}... ({chars} chars)")
}

/// What kind of file may be read and how large it may be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileCap {
    /// What the file is, for messages ("session file").
    pub what: &'static str,
    /// Most bytes it may hold.
    pub max_bytes: u64,
}

/// A session file: the embedded default is 2 KiB and each `[[fault]]` about 80 bytes, so
/// 1 MiB holds any session a person writes while bounding what a mistaken path can cost.
pub const SESSION_FILE: FileCap = FileCap {
    what: "session file",
    max_bytes: 1 << 20,
};

/// Why a file was not read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The operating system refused (missing, no permission, not UTF-8...).
    #[error("cannot read {what} {path}: {source}")]
    Io {
        /// What the file is.
        what: &'static str,
        /// The path, elided.
        path: String,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// A FIFO, device, directory or socket: reading it could block forever or never end.
    #[error("cannot read {what} {path}: it is {kind}, not a regular file")]
    NotRegular {
        /// What the file is.
        what: &'static str,
        /// The path, elided.
        path: String,
        /// What it is instead ("a named pipe (FIFO)").
        kind: &'static str,
    },
    /// Larger than its cap.
    #[error("cannot read {what} {path}: it holds more than {max_bytes} bytes, the most a {what} may hold")]
    TooLarge {
        /// What the file is.
        what: &'static str,
        /// The path, elided.
        path: String,
        /// The cap (bytes).
        max_bytes: u64,
    },
}

/// What a file that is not regular is, for messages.
fn kind_of(t: std::fs::FileType) -> Option<&'static str> {
    if t.is_file() {
        None
    } else if t.is_dir() {
        Some("a directory")
    } else if t.is_fifo() {
        Some("a named pipe (FIFO)")
    } else if t.is_char_device() {
        Some("a character device")
    } else if t.is_block_device() {
        Some("a block device")
    } else if t.is_socket() {
        Some("a socket")
    } else {
        Some("not a file")
    }
}

/// Opens `path` for reading if it is a regular file within `cap`; the reader stops one byte
/// past the cap, so [`read_to_end`] can tell a file that grew while it was read.
pub fn open_regular(path: &Path, cap: FileCap) -> Result<std::io::Take<File>, ReadError> {
    let shown = || elide(&path.display().to_string());
    let io = |source| ReadError::Io {
        what: cap.what,
        path: shown(),
        source,
    };
    let not_regular = |kind| ReadError::NotRegular {
        what: cap.what,
        path: shown(),
        kind,
    };
    // stat first, so a FIFO or device is never opened at all; then fstat what was opened
    // (non-blocking, so a FIFO swapped in meanwhile cannot block the open either).
    if let Some(kind) = kind_of(std::fs::metadata(path).map_err(io)?.file_type()) {
        return Err(not_regular(kind));
    }
    let file = OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)
        .map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    if let Some(kind) = kind_of(meta.file_type()) {
        return Err(not_regular(kind));
    }
    if meta.len() > cap.max_bytes {
        return Err(too_large(path, cap));
    }
    Ok(file.take(cap.max_bytes + 1))
}

fn too_large(path: &Path, cap: FileCap) -> ReadError {
    ReadError::TooLarge {
        what: cap.what,
        path: elide(&path.display().to_string()),
        max_bytes: cap.max_bytes,
    }
}

/// The bytes of the regular file `path`, at most `cap.max_bytes`.
pub fn read_bytes(path: &Path, cap: FileCap) -> Result<Vec<u8>, ReadError> {
    let mut bytes = Vec::new();
    open_regular(path, cap)?
        .read_to_end(&mut bytes)
        .map_err(|source| ReadError::Io {
            what: cap.what,
            path: elide(&path.display().to_string()),
            source,
        })?;
    if bytes.len() as u64 > cap.max_bytes {
        return Err(too_large(path, cap));
    }
    Ok(bytes)
}

/// The text of the regular file `path`, at most `cap.max_bytes`, as UTF-8.
pub fn read_text(path: &Path, cap: FileCap) -> Result<String, ReadError> {
    String::from_utf8(read_bytes(path, cap)?).map_err(|e| ReadError::Io {
        what: cap.what,
        path: elide(&path.display().to_string()),
        source: std::io::Error::new(std::io::ErrorKind::InvalidData, e.utf8_error()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: FileCap = FileCap {
        what: "test file",
        max_bytes: 16,
    };

    #[test]
    fn long_values_are_elided_with_their_length() {
        assert_eq!(elide("2.0"), "2.0");
        let long = "x".repeat(1000);
        let e = elide(&long);
        assert!(e.len() < 120 && e.ends_with("... (1000 chars)"), "{e}");
        // Counted in characters, never cut inside one.
        assert!(elide(&"é".repeat(100)).starts_with(&"é".repeat(80)));
    }

    #[test]
    fn only_regular_files_within_the_cap_are_read() {
        let scratch = tempfile::tempdir().expect("scratch dir");
        let dir = scratch.path();
        let ok = dir.join("ok");
        std::fs::write(&ok, "0123456789abcdef").expect("write");
        assert_eq!(
            read_text(&ok, SMALL).expect("16 bytes fit"),
            "0123456789abcdef"
        );
        let big = dir.join("big");
        std::fs::write(&big, "0123456789abcdefg").expect("write");
        let e = read_text(&big, SMALL).unwrap_err().to_string();
        assert!(
            e.contains("more than 16 bytes") && e.contains("test file"),
            "{e}"
        );
        let fifo = dir.join("fifo");
        let c = std::ffi::CString::new(fifo.display().to_string()).expect("path");
        // SAFETY: mkfifo on a path we own.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let e = read_text(&fifo, SMALL).unwrap_err().to_string();
        assert!(e.contains("named pipe"), "{e}");
        let e = read_text(Path::new("/dev/zero"), SMALL)
            .unwrap_err()
            .to_string();
        assert!(e.contains("character device"), "{e}");
        let e = read_text(dir, SMALL).unwrap_err().to_string();
        assert!(e.contains("a directory"), "{e}");
    }
}
