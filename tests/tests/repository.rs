//! The repository stands alone: a plain clone builds and tests with nothing beside it, so no
//! file of it may reach a path outside it (the reference data is under `tests/fixtures/`).

use std::path::{Path, PathBuf};

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// Every file of the work tree but build output, VCS data and Python caches.
fn files(dir: &Path, out: &mut Vec<PathBuf>) {
    let entries = std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    for e in entries.flatten() {
        let path = e.path();
        let name = e.file_name().to_string_lossy().to_string();
        if path.is_dir() {
            let generated = name == "target"
                || name == ".git"
                || name == "__pycache__"
                || name.ends_with(".egg-info");
            if !generated {
                files(&path, out);
            }
        } else {
            out.push(path);
        }
    }
}

/// Paths that climb out of the repository: a `shared` folder beside it, or two levels up from
/// a crate, where a clone has nothing. Spelled in pieces so this file does not match itself.
const OUTSIDE: [&str; 2] = [concat!("..", "/shared", "/"), concat!("\"/..", "/../")];

#[test]
fn no_file_reaches_outside_the_repository() {
    let root = workspace();
    let mut all = Vec::new();
    files(&root, &mut all);
    assert!(
        all.iter()
            .any(|p| p.ends_with("tests/fixtures/closed_loop.json")),
        "the reference data is in tests/fixtures/"
    );
    let mut found = Vec::new();
    for path in &all {
        // Binary files (none is expected) cannot hold a path the build or a reader follows.
        let Ok(text) = std::fs::read_to_string(path) else {
            continue;
        };
        for (n, line) in text.lines().enumerate() {
            if OUTSIDE.iter().any(|p| line.contains(p)) {
                let rel = path.strip_prefix(&root).unwrap_or(path);
                found.push(format!("{}:{}: {}", rel.display(), n + 1, line.trim()));
            }
        }
    }
    assert!(
        found.is_empty(),
        "outside the repository:\n{}",
        found.join("\n")
    );
}
