//! Writing to the standard streams without panicking. `println!` and `eprintln!` panic when
//! their stream is closed or full (Rust ignores SIGPIPE, so a reader that went away is an
//! EPIPE error), and the panic loses the message and skips what the process still had to do,
//! such as dropping its iceoryx2 node.

use std::io::{ErrorKind, Write};
use std::process::ExitCode;

/// Writes one line to stderr: `errln!("plant-proc: {e}")`. A closed or full stderr is
/// ignored, since there is nowhere left to say so.
#[macro_export]
macro_rules! errln {
    ($($arg:tt)*) => {
        $crate::console::write_stderr(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// Writes to stderr without a newline (a progress line); errors are ignored as by [`errln!`].
#[macro_export]
macro_rules! err {
    ($($arg:tt)*) => {
        $crate::console::write_stderr(format_args!($($arg)*))
    };
}

/// What [`errln!`] and [`err!`] call: writes and flushes, ignoring any error.
pub fn write_stderr(args: std::fmt::Arguments) {
    let mut e = std::io::stderr().lock();
    let _ = e.write_fmt(args);
    let _ = e.flush();
}

/// Writes `text` to stdout and flushes it, then gives the exit code: `code` when it was
/// written or when the reader had closed the pipe (it wanted no more, as `head` does), or 1
/// after saying on stderr why it could not be written (a full disk, `>/dev/full`).
pub fn print_then(program: &str, text: &str, code: ExitCode) -> ExitCode {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Ok(()) => code,
        Err(e) if e.kind() == ErrorKind::BrokenPipe => code,
        Err(e) => {
            errln!("{program}: cannot write to stdout: {e}");
            ExitCode::FAILURE
        }
    }
}
