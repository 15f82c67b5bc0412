//! What the plant-proc integration tests share.

use std::ffi::OsStr;
use std::process::Command;

/// The stdout of `plant-proc ARGS`, which must succeed (else its stderr is the failure).
pub fn plant_proc_stdout<S: AsRef<OsStr>>(args: impl IntoIterator<Item = S>) -> Vec<u8> {
    let out = Command::new(env!("CARGO_BIN_EXE_plant-proc"))
        .args(args)
        .output()
        .expect("run plant-proc");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}
