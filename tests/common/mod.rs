//! Helpers shared by the integration tests: the project's Python (for the NumPy/SciPy
//! references) and the `recede` binary.
#![allow(dead_code)]
use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};

/// The repository root.
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `$VIRTUAL_ENV/bin/python`, else the project's `.venv/bin/python`. Panics with the fix when
/// neither exists: these references are part of the suite, never skipped.
pub fn python() -> PathBuf {
    let candidates: Vec<PathBuf> = std::env::var_os("VIRTUAL_ENV")
        .map(|v| PathBuf::from(v).join("bin/python"))
        .into_iter()
        .chain(std::iter::once(repo().join(".venv/bin/python")))
        .collect();
    candidates.iter().find(|p| p.exists()).cloned().unwrap_or_else(|| {
        panic!("no Python venv found (tried {candidates:?}); run `make test`, which creates .venv from python/requirements.txt")
    })
}

/// Run `python/<script>` with `input` on stdin and parse its stdout as JSON.
pub fn run_python(script: &str, input: &serde_json::Value) -> serde_json::Value {
    let mut child = Command::new(python())
        .arg(repo().join("python").join(script))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the reference script");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(input.to_string().as_bytes())
        .expect("write stdin");
    let out = child
        .wait_with_output()
        .expect("wait for the reference script");
    assert!(
        out.status.success(),
        "python/{script} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("reference output is JSON")
}

/// The `recede` binary with `args`; returns (exit success, stdout, stderr).
pub fn recede(args: &[&str]) -> (bool, String, String) {
    run_recede(Command::new(env!("CARGO_BIN_EXE_recede")).args(args))
}

/// `recede track` on the planar arm for 0.05 s with `flags` fails without a panic, and the
/// first line of its error names `named` and holds `expected`.
pub fn track_refuses(flags: &[&str], named: &str, expected: &str) {
    let mut args = vec!["track", "--robot", "planar_2link", "--duration", "0.05"];
    args.extend_from_slice(flags);
    let (ok, stdout, stderr) = recede(&args);
    assert!(!ok, "recede {args:?} succeeded: {stdout}");
    assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    let first = stderr.lines().next().unwrap_or_default();
    for want in [named, expected] {
        assert!(first.contains(want), "{args:?}: `{first}` lacks `{want}`");
    }
}

/// [`recede`] with no venv (`VIRTUAL_ENV` names none, `RECEDE_VENV` unset).
pub fn recede_without_venv(args: &[&str]) -> (bool, String, String) {
    run_recede(
        Command::new(env!("CARGO_BIN_EXE_recede"))
            .args(args)
            .env("VIRTUAL_ENV", "/absent")
            .env_remove("RECEDE_VENV"),
    )
}

fn run_recede(command: &mut Command) -> (bool, String, String) {
    let out = command.output().expect("run recede");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A JSON array of numbers as f64s.
pub fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}
