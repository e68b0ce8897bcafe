//! The subcommands of the `recede` command: their flags and what each runs (the binary
//! only dispatches). Not a stable API: the library's interface is the rest of this crate.

/// `writeln!` to stdout as a `Result`: a closed pipe or a full disk ends the command with an
/// error instead of the panic of `println!`.
#[doc(hidden)]
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout().lock(), $($arg)*).map_err($crate::cli::StdoutError)
    }};
}

/// `writeln!` to stderr, ignoring a failure: stderr is where a failure would be reported, and a
/// note that cannot be shown is no reason to stop (`eprintln!` panics instead).
#[doc(hidden)]
#[macro_export]
macro_rules! errln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr().lock(), $($arg)*);
    }};
}

pub mod args;
pub mod bench;
pub mod lesson;
pub mod linearize;
pub mod replay;
pub mod robot_args;
pub mod robots;
pub mod scenario_file;
pub mod sweep;
pub mod track;

/// Writing to stdout failed.
#[derive(Debug, thiserror::Error)]
#[error("writing to stdout failed: {}", describe_stdout_error(.0))]
pub struct StdoutError(pub std::io::Error);

fn describe_stdout_error(error: &std::io::Error) -> String {
    match error.kind() {
        std::io::ErrorKind::BrokenPipe => "the reader closed the pipe".into(),
        std::io::ErrorKind::StorageFull => {
            "no space left on the device (redirect to another file or free space)".into()
        }
        _ => error.to_string(),
    }
}

/// Flushes stdout: the last lines of a command may still sit in its buffer.
pub fn flush_stdout() -> Result<(), StdoutError> {
    use std::io::Write as _;
    std::io::stdout().lock().flush().map_err(StdoutError)
}
