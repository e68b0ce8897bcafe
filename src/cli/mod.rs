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

/// The error and its causes joined by `: `, leaving out a cause whose text is already part
/// of the line: a message that quotes its source (`cannot read X: {source}`) would otherwise
/// show the OS error twice.
pub fn describe(error: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in error.chain() {
        let text = cause.to_string();
        if text.is_empty() || line.contains(&text) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&text);
    }
    line
}

#[cfg(test)]
mod describe_tests {
    use super::describe;

    #[derive(Debug, thiserror::Error)]
    #[error("cannot read {path}: {source}")]
    struct Read {
        path: &'static str,
        source: std::io::Error,
    }

    #[test]
    fn a_cause_the_message_quotes_is_shown_once() {
        let io = std::io::Error::from(std::io::ErrorKind::NotFound);
        let io_text = io.to_string();
        let error = anyhow::Error::new(Read {
            path: "a.urdf",
            source: io,
        })
        .context("loading");
        let line = describe(&error);
        assert_eq!(line, format!("loading: cannot read a.urdf: {io_text}"));
        assert_eq!(line.matches(&io_text).count(), 1);
    }

    #[test]
    fn causes_the_message_does_not_quote_are_kept() {
        let error = anyhow::anyhow!("inner").context("outer");
        assert_eq!(describe(&error), "outer: inner");
    }
}
