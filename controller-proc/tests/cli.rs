//! controller-proc refuses bad arguments with exit code 2 before opening any service.

use std::process::Command;

#[test]
fn bad_arguments_exit_2() {
    let scratch = tempfile::tempdir().expect("scratch dir");
    let dir = scratch.path();
    let cfg = dir.join("session.toml");
    std::fs::write(&cfg, "duration_s = 1.0\n").expect("write");
    let bad_cfg = dir.join("bad.toml");
    std::fs::write(&bad_cfg, "rate_hz = -1.0\n").expect("write");
    let cfg = cfg.display().to_string();
    let bad_cfg = bad_cfg.display().to_string();
    let out_dir = dir.display().to_string();
    // (config file, joint, what the error must name)
    for (config, joint, needle) in [
        (cfg.as_str(), "4", "--joint"),
        (cfg.as_str(), "0", "--joint"),
        (bad_cfg.as_str(), "1", "rate_hz"),
        ("/nonexistent.toml", "1", "/nonexistent.toml"),
    ] {
        let args = [
            "--session",
            "x",
            "--config",
            config,
            "--joint",
            joint,
            "--out",
            out_dir.as_str(),
        ];
        let out = Command::new(env!("CARGO_BIN_EXE_controller-proc"))
            .args(args)
            .output()
            .expect("run");
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}
