//! Starting and watching a session's processes: the plant and one controller process per joint
//! (or one for all), as children that cannot outlive the supervisor, with their stderr kept in
//! the run directory.

use shared_types::config::Topology;
use shared_types::SessionConfig;
use std::fs::File;
use std::io::{Read, Write};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStderr, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Why a process could not be started.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// The executable is not where the supervisor looks for it.
    #[error("cannot find {name} next to the supervisor ({path}); build the workspace with `cargo build --release`")]
    Missing {
        /// Executable name.
        name: String,
        /// Where it was looked for.
        path: String,
    },
    /// The OS refused to start it.
    #[error("cannot start {name}: {source}")]
    Spawn {
        /// Executable name.
        name: String,
        /// What the OS said.
        source: std::io::Error,
    },
}

/// Bytes of a child's stderr kept in memory besides its log, for the error message when the
/// log cannot be written (a full disk) or read.
pub const STDERR_TAIL_BYTES: usize = 4096;

/// One child process of the session.
#[derive(Debug)]
pub struct Process {
    /// What it is, e.g. `plant` or `controller joint 2`.
    pub label: String,
    /// Its stderr log in the run directory.
    pub log: PathBuf,
    child: Child,
    status: Option<ExitStatus>,
    /// The end of its stderr, filled by `copier`.
    tail: Arc<Mutex<Vec<u8>>>,
    copier: Option<JoinHandle<()>>,
}

impl Process {
    /// The OS process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The exit status, once it has exited (reaping it).
    pub fn poll(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            if let Ok(Some(s)) = self.child.try_wait() {
                self.status = Some(s);
            }
        }
        self.status
    }

    /// Asks it to stop (SIGTERM); it writes what it has and exits.
    pub fn terminate(&mut self) {
        if self.poll().is_none() {
            // SAFETY: kill on our own child's pid, which is not reaped yet, so not reused.
            unsafe { libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM) };
        }
    }

    /// Kills it (SIGKILL) and reaps it.
    pub fn kill(&mut self) {
        if self.poll().is_none() {
            let _ = self.child.kill();
            if let Ok(s) = self.child.wait() {
                self.status = Some(s);
            }
        }
    }

    /// Waits up to `timeout` for it to exit, then kills it; returns its status.
    pub fn wait_or_kill(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            if let Some(s) = self.poll() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        self.kill();
        self.status
    }

    /// The last lines of its stderr, for an error message: from memory, so that they survive
    /// a log that could not be written. It is asked once the process has ended, so this first
    /// waits (up to 0.5 s) for the process's last words to come through the pipe.
    pub fn log_tail(&self, lines: usize) -> String {
        let until = Instant::now() + Duration::from_millis(500);
        while self.copier.as_ref().is_some_and(|c| !c.is_finished()) && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(5));
        }
        let bytes = self.tail.lock().map(|t| t.clone()).unwrap_or_default();
        let text = String::from_utf8_lossy(&bytes);
        let all: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
        all[all.len().saturating_sub(lines)..]
            .iter()
            .map(|l| shared_types::input::elide_to(l, LOG_LINE_CHARS))
            .collect::<Vec<_>>()
            .join("\n")
    }
}

/// Characters of one log line an error message keeps: the processes' own messages are
/// one line of a few hundred at most.
pub const LOG_LINE_CHARS: usize = 500;

/// Says how a process ended, in words.
pub fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(c), _) if c == i32::from(shared_types::STOPPED_BEFORE_END) => {
            format!("exit code {c} (stopped by a signal before the session ended)")
        }
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(s)) => format!("killed by signal {s}"),
        _ => "ended".to_string(),
    }
}

/// Where the stack's executables are: next to the running supervisor.
pub fn executable(name: &str) -> Result<PathBuf, LaunchError> {
    let dir = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."));
    let path = dir.join(name);
    if path.is_file() {
        Ok(path)
    } else {
        Err(LaunchError::Missing {
            name: name.to_string(),
            path: path.display().to_string(),
        })
    }
}

/// Starts `exe` with `args`; it dies with the supervisor and inherits none of its descriptors.
pub fn spawn(label: &str, exe: &Path, args: &[String], log: &Path) -> Result<Process, LaunchError> {
    let err = |source| LaunchError::Spawn {
        name: label.to_string(),
        source,
    };
    let log_file = File::create(log).map_err(err)?;
    let mut cmd = Command::new(exe);
    cmd.args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            // Dies when the supervisor dies, however it dies.
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            if libc::getppid() == 1 {
                libc::_exit(1);
            }
            // iceoryx2 sets no close-on-exec: keep the supervisor's shared-memory and socket
            // descriptors out of the child.
            libc::syscall(libc::SYS_close_range, 3u32, u32::MAX, 0u32);
            Ok(())
        });
    }
    let mut child = cmd.spawn().map_err(err)?;
    let tail = Arc::new(Mutex::new(Vec::new()));
    let copier = match child.stderr.take() {
        Some(pipe) => {
            let tail = Arc::clone(&tail);
            let copy = std::thread::Builder::new()
                .name("stderr-copy".into())
                .spawn(move || copy_stderr(pipe, log_file, &tail));
            match copy {
                Ok(handle) => Some(handle),
                // A process limit: a child nobody reads would block on its full pipe.
                Err(e) => {
                    let _ = child.kill();
                    let _ = child.wait();
                    return Err(err(e));
                }
            }
        }
        None => None,
    };
    Ok(Process {
        label: label.to_string(),
        log: log.to_path_buf(),
        child,
        status: None,
        tail,
        copier,
    })
}

/// Copies a child's stderr into its log until the child closes it, keeping the last
/// [`STDERR_TAIL_BYTES`] in `tail`. A log that cannot be written any more (a full disk) is
/// given up; the copy to memory goes on, so that the child never blocks on a full pipe.
fn copy_stderr(mut pipe: ChildStderr, log: File, tail: &Mutex<Vec<u8>>) {
    let mut log = Some(log);
    let mut buf = [0u8; 4096];
    loop {
        let n = match pipe.read(&mut buf) {
            Ok(0) => return,
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(_) => return,
        };
        if log
            .as_mut()
            .is_some_and(|f| f.write_all(&buf[..n]).is_err())
        {
            log = None;
        }
        if let Ok(mut t) = tail.lock() {
            t.extend_from_slice(&buf[..n]);
            let excess = t.len().saturating_sub(STDERR_TAIL_BYTES);
            t.drain(..excess);
        }
    }
}

/// The controller processes a session needs on this host: the joints each hosts, 1-based
/// (remote joints' controllers run on another host, `link.remote_joints`).
pub fn controller_groups(cfg: &SessionConfig) -> Vec<Vec<usize>> {
    let local = (1..=shared_types::JOINTS).filter(|j| !cfg.link.remote_joints.contains(j));
    match cfg.topology {
        Topology::PerJoint => local.map(|j| vec![j]).collect(),
        Topology::Single => vec![local.collect()],
    }
}

/// Arguments of a controller process hosting `joints`.
pub fn controller_args(session: &str, config: &Path, out: &Path, joints: &[usize]) -> Vec<String> {
    let joints = joints
        .iter()
        .map(|j| j.to_string())
        .collect::<Vec<_>>()
        .join(",");
    vec![
        "--session".into(),
        session.into(),
        "--config".into(),
        config.display().to_string(),
        "--joint".into(),
        joints,
        "--out".into(),
        out.display().to_string(),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_tail_of_a_huge_stderr_is_its_last_lines_cut_short() {
        let dir = tempfile::tempdir().expect("dir");
        // A process that writes 8 MiB without a newline, then its last word.
        let script = "head -c 8388608 /dev/zero | tr '\\0' x >&2; echo >&2; echo 'plant-proc: the last word' >&2";
        let args = ["-c".to_string(), script.to_string()];
        let mut p = spawn(
            "sh",
            Path::new("/bin/sh"),
            &args,
            &dir.path().join("sh.log"),
        )
        .expect("spawn");
        p.wait_or_kill(Duration::from_secs(30));
        let tail = p.log_tail(2);
        assert!(tail.len() < 1000, "a {}-byte tail", tail.len());
        assert!(tail.ends_with("plant-proc: the last word"), "{tail}");
    }
}
