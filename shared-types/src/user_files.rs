//! The files the stack keeps outside a run directory (the core claims, the live session
//! files) live in one folder per user: `$XDG_RUNTIME_DIR/nafc_stack` where that is set, else
//! `/tmp/nafc_stack-<uid>`. A shared `/tmp/nafc_stack` let another user plant a symbolic link
//! where root would create a lock file (`/etc/nologin`), or replace root's live session file.
//! Every level is created 0700, or checked before use: a directory, not a link, owned by this
//! user, closed to everyone else; files in it are created 0600 and opened without following a
//! link.

use std::fs::{DirBuilder, File, OpenOptions};
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

/// The core claims' folder in the user's folder (one `cpu<N>.lock` per core).
pub const CORES: &str = "cores";

/// The live session files' folder in the user's folder (one folder per domain).
pub const SESSIONS: &str = "sessions";

/// Why the user's folder (or a folder in it) cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum UserDirError {
    /// The operating system refused.
    #[error("cannot use the stack's folder {}: {source}", path.display())]
    Io {
        /// The folder.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// Its path is too long for the Unix sockets that go in it.
    #[error("cannot use the stack's folder {}: with the names of iceoryx2's sockets in it, its paths take {bytes} bytes, more than the {max} a Unix socket may have; set XDG_RUNTIME_DIR to a shorter folder, or use a shorter --domain", path.display())]
    TooLong {
        /// The folder.
        path: PathBuf,
        /// Bytes of its longest socket path.
        bytes: usize,
        /// Most a socket path may hold.
        max: usize,
    },
    /// It exists but is not safe to use: someone else could change what the stack writes.
    #[error("refusing the stack's folder {}: it {why}; remove it (or set XDG_RUNTIME_DIR to a folder of yours)", path.display())]
    Unsafe {
        /// The folder.
        path: PathBuf,
        /// What is wrong with it.
        why: String,
    },
}

/// This user's folder (not created): `$XDG_RUNTIME_DIR/nafc_stack` when XDG_RUNTIME_DIR is
/// an absolute path, else `/tmp/nafc_stack-<uid>`.
pub fn user_root() -> PathBuf {
    match std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from) {
        Some(x) if x.is_absolute() => x.join("nafc_stack"),
        _ => PathBuf::from(format!("/tmp/nafc_stack-{}", euid())),
    }
}

fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// `user_root()/sub`, every level from the user's folder down created 0700 or checked
/// (`sub` is relative, of plain names).
pub fn private_dir(sub: &Path) -> Result<PathBuf, UserDirError> {
    let mut dir = user_root();
    ensure_private(&dir)?;
    for part in sub.components() {
        dir.push(part);
        ensure_private(&dir)?;
    }
    Ok(dir)
}

/// Creates `dir` 0700 if it is missing, then checks it is a directory of this user's that
/// nobody else may enter.
fn ensure_private(dir: &Path) -> Result<(), UserDirError> {
    let io = |source| UserDirError::Io {
        path: dir.to_path_buf(),
        source,
    };
    match DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(io(e)),
    }
    // lstat: a link is judged as a link, not by what it points to.
    let meta = std::fs::symlink_metadata(dir).map_err(io)?;
    let unsafe_because = |why: String| UserDirError::Unsafe {
        path: dir.to_path_buf(),
        why,
    };
    if meta.file_type().is_symlink() {
        return Err(unsafe_because("is a symbolic link".into()));
    }
    if !meta.is_dir() {
        return Err(unsafe_because("is not a directory".into()));
    }
    if meta.uid() != euid() {
        return Err(unsafe_because(format!(
            "belongs to uid {}, not to this user (uid {})",
            meta.uid(),
            euid()
        )));
    }
    let mode = meta.mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(unsafe_because(format!(
            "is open to other users (mode {mode:03o}, must be 700)"
        )));
    }
    Ok(())
}

/// Opens `path` in a [`private_dir`] for writing, created 0600, never through a symbolic
/// link; `new` refuses a file that exists.
pub fn open_private(path: &Path, new: bool) -> std::io::Result<File> {
    let mut o = OpenOptions::new();
    o.write(true)
        .mode(0o600)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC);
    if new {
        o.create_new(true);
    } else {
        o.create(true).truncate(false);
    }
    o.open(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn a_link_an_open_folder_and_a_link_as_file_are_refused() {
        let scratch = tempfile::tempdir().expect("tempdir");
        let root = scratch.path().join("nafc_stack");
        ensure_private(&root).expect("a new folder is made 0700");
        let mode = std::fs::metadata(&root).expect("stat").permissions().mode() & 0o777;
        assert_eq!(mode, 0o700);
        ensure_private(&root).expect("and accepted again");

        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o755)).expect("chmod");
        let e = ensure_private(&root).expect_err("0755 is open to others");
        assert!(e.to_string().contains("mode 755"), "{e}");

        let link = scratch.path().join("link");
        std::os::unix::fs::symlink(&root, &link).expect("symlink");
        let e = ensure_private(&link).expect_err("a link");
        assert!(e.to_string().contains("symbolic link"), "{e}");

        let victim = scratch.path().join("victim");
        let planted = scratch.path().join("cpu0.lock");
        std::os::unix::fs::symlink(&victim, &planted).expect("symlink");
        assert!(
            open_private(&planted, false).is_err(),
            "opened through a link"
        );
        assert!(!victim.exists(), "the link's target was created");
    }
}
