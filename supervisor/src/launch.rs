//! Starting and watching a session's processes: the plant and one controller process per joint
//! (or one for all), as children that cannot outlive the supervisor, with their stderr kept in
//! the run directory.

use shared_types::config::Topology;
use shared_types::SessionConfig;
use std::fs::File;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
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

/// One child process of the session.
#[derive(Debug)]
pub struct Process {
    /// What it is, e.g. `plant` or `controller joint 2`.
    pub label: String,
    /// Its stderr log in the run directory.
    pub log: PathBuf,
    child: Child,
    status: Option<ExitStatus>,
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

    /// The last lines of its stderr, for an error message: read from the last
    /// [`LOG_TAIL_BYTES`] only and each line cut to [`LOG_LINE_CHARS`], as a process that wrote without end
    /// must not make the message (or the supervisor) as large.
    pub fn log_tail(&self, lines: usize) -> String {
        let text = read_tail(&self.log, LOG_TAIL_BYTES).unwrap_or_default();
        let all: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
        all[all.len().saturating_sub(lines)..]
            .iter()
            .map(|l| shared_types::input::elide_to(l, LOG_LINE_CHARS))
            .collect::<Vec<_>>()
            .join("\n")
    }
}

/// How much of a process's log an error message looks at (bytes).
pub const LOG_TAIL_BYTES: u64 = 64 << 10;
/// Characters of one log line an error message keeps: the processes' own messages are
/// one line of a few hundred at most.
pub const LOG_LINE_CHARS: usize = 500;

/// The last `max_bytes` of the file at `path`, as text (invalid UTF-8 replaced).
fn read_tail(path: &Path, max_bytes: u64) -> std::io::Result<String> {
    use std::io::{Read, Seek, SeekFrom};
    let mut file = std::fs::File::open(path)?;
    let len = file.metadata()?.len();
    file.seek(SeekFrom::Start(len.saturating_sub(max_bytes)))?;
    let mut bytes = Vec::new();
    file.take(max_bytes).read_to_end(&mut bytes)?;
    Ok(String::from_utf8_lossy(&bytes).into_owned())
}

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
    let stderr = File::create(log).map_err(err)?;
    let mut cmd = Command::new(exe);
    cmd.args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(stderr);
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
    let child = cmd.spawn().map_err(err)?;
    Ok(Process {
        label: label.to_string(),
        log: log.to_path_buf(),
        child,
        status: None,
    })
}

/// The controller processes a session needs: the joints each hosts, 1-based.
pub fn controller_groups(cfg: &SessionConfig) -> Vec<Vec<usize>> {
    match cfg.topology {
        Topology::PerJoint => (1..=shared_types::JOINTS).map(|j| vec![j]).collect(),
        Topology::Single => vec![(1..=shared_types::JOINTS).collect()],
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
    fn log_tail_reads_the_end_of_a_huge_log_only() {
        let dir = std::env::temp_dir().join(format!("supervisor-log-tail-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let log = dir.join("plant.log");
        // A process that wrote 8 MiB without a newline, then its last word.
        let mut text = "x".repeat(8 << 20);
        text.push_str("\nplant-proc: the last word\n");
        std::fs::write(&log, text).expect("write");
        let mut p =
            spawn("true", Path::new("/bin/true"), &[], &dir.join("true.log")).expect("spawn");
        p.log = log;
        let tail = p.log_tail(2);
        assert!(tail.len() < 1000, "a {}-byte tail", tail.len());
        assert!(tail.ends_with("plant-proc: the last word"), "{tail}");
        std::fs::remove_dir_all(&dir).expect("clean up");
    }
}
