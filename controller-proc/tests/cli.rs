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
    for (args, needle) in [
        (
            vec![
                "--session",
                "x",
                "--config",
                cfg.as_str(),
                "--joint",
                "4",
                "--out",
                out_dir.as_str(),
            ],
            "--joint",
        ),
        (
            vec![
                "--session",
                "x",
                "--config",
                cfg.as_str(),
                "--joint",
                "0",
                "--out",
                out_dir.as_str(),
            ],
            "--joint",
        ),
        (
            vec![
                "--session",
                "x",
                "--config",
                bad_cfg.as_str(),
                "--joint",
                "1",
                "--out",
                out_dir.as_str(),
            ],
            "rate_hz",
        ),
        (
            vec![
                "--session",
                "x",
                "--config",
                "/nonexistent.toml",
                "--joint",
                "1",
                "--out",
                out_dir.as_str(),
            ],
            "/nonexistent.toml",
        ),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_controller-proc"))
            .args(&args)
            .output()
            .expect("run");
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}
