//! Every command refuses bad input and reports broken output in one clear line, and never
//! panics. Track runs use the native `planar_2link` (no Python) and very short durations.
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// A native registry robot: `track` runs it without Pinocchio.
const NATIVE: &str = "planar_2link";

fn recede() -> Command {
    Command::new(env!("CARGO_BIN_EXE_recede"))
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// Runs `recede args` and checks that it failed cleanly: a non-zero exit, no panic, and a
/// first line of stderr that contains every one of `expected`. Returns stderr.
fn fails(args: &[&str], expected: &[&str]) -> String {
    let out = recede().args(args).output().expect("run recede");
    let stderr = text(&out.stderr);
    assert!(
        !out.status.success(),
        "recede {args:?} succeeded; stdout: {}",
        text(&out.stdout)
    );
    assert!(
        !stderr.contains("panicked"),
        "recede {args:?} panicked: {stderr}"
    );
    let first = stderr.lines().next().unwrap_or_default();
    for e in expected {
        assert!(
            first.contains(e),
            "recede {args:?}: the first line of stderr lacks `{e}`: {stderr}"
        );
    }
    stderr
}

/// Runs `recede args` with stdout on `/dev/full` (every write fails with ENOSPC).
fn to_full_disk(args: &[&str]) -> Output {
    let full = std::fs::File::create("/dev/full").expect("/dev/full");
    recede()
        .args(args)
        .stdout(full)
        .output()
        .expect("run recede")
}

fn assert_stdout_failure(args: &[&str], out: &Output, reason: &str) {
    let stderr = text(&out.stderr);
    assert!(!out.status.success(), "recede {args:?} succeeded: {stderr}");
    assert!(!stderr.contains("panicked"), "recede {args:?}: {stderr}");
    assert!(
        stderr.contains("error: writing to stdout failed") && stderr.contains(reason),
        "recede {args:?}: {stderr}"
    );
    assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
}

#[test]
fn a_full_disk_on_stdout_is_an_error_for_lesson_robots_and_track() {
    let runs: [&[&str]; 4] = [
        &["lesson"],
        &["lesson", "--json"],
        &["robots"],
        &["track", "--robot", NATIVE, "--duration", "0.05"],
    ];
    for args in runs {
        let out = to_full_disk(args);
        assert_stdout_failure(args, &out, "no space left on the device");
    }
}

#[test]
fn track_json_to_a_full_disk_is_an_error() {
    let args = ["track", "--robot", NATIVE, "--duration", "0.05", "--json"];
    let out = to_full_disk(&args);
    assert_stdout_failure(&args, &out, "no space left on the device");
}

#[test]
fn help_to_a_full_disk_is_an_error() {
    let out = to_full_disk(&["--help"]);
    assert_stdout_failure(&["--help"], &out, "no space left on the device");
}

#[test]
fn a_closed_pipe_on_stdout_is_an_error_not_a_silent_exit() {
    for args in [
        &["lesson"][..],
        &["track", "--robot", NATIVE, "--duration", "0.05"][..],
    ] {
        // The reader is gone before recede starts: closed after the spawn, it could still
        // be open when a loaded machine lets recede write first.
        let (reader, writer) = std::io::pipe().expect("a pipe");
        drop(reader);
        let out = recede()
            .args(args)
            .stdout(Stdio::from(writer))
            .stderr(Stdio::piped())
            .output()
            .expect("run recede");
        assert_stdout_failure(args, &out, "the reader closed the pipe");
    }
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("recede-cli-errors-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch directory");
    dir
}

#[test]
fn os_errors_are_shown_once() {
    let dir = scratch("os-errors");
    let missing = dir.join("missing.urdf");
    let missing = missing.to_str().unwrap();
    let stderr = fails(&["track", "--urdf", missing], &[missing]);
    assert!(stderr.matches("os error").count() <= 1, "{stderr}");

    // A file where a directory of the path should be: the OS error, once.
    let file = dir.join("file");
    std::fs::write(&file, "").unwrap();
    let below_file = file.join("arm.urdf");
    let below_file = below_file.to_str().unwrap();
    let stderr = fails(
        &["track", "--urdf", below_file],
        &[below_file, "os error 20"],
    );
    assert_eq!(stderr.matches("os error 20").count(), 1, "{stderr}");
    // A directory where the URDF should be: said as such, before any read.
    let as_dir = dir.to_str().unwrap();
    fails(
        &["track", "--urdf", as_dir],
        &[as_dir, "is a directory, not a regular file"],
    );

    let csv = dir.join("missing.csv");
    let csv = csv.to_str().unwrap();
    let stderr = fails(
        &["track", "--robot", NATIVE, "--reference-csv", csv],
        &[csv, "os error 2"],
    );
    assert_eq!(stderr.matches("os error 2").count(), 1, "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn huge_numbers_are_shown_short() {
    for args in [
        &["lesson", "--duration", "1e300"][..],
        &["lesson", "--ts", "-1e300"][..],
        &["lesson", "--q", "1e300,1"][..],
        &["bench", "--robot", NATIVE, "--duration", "1e300"][..],
        &["linearize", "--robot", NATIVE, "--ts", "1e300"][..],
    ] {
        let stderr = fails(args, &["1e300"]);
        assert!(
            stderr.len() < 400,
            "{args:?}: {} chars: {stderr}",
            stderr.len()
        );
    }
}

/// Scenario::validate's messages (src/track.rs): short numbers, and the flag to change.
#[test]
fn track_settings_are_refused_with_their_flag_and_short_numbers() {
    for (flag, value) in [
        ("--duration", "1e300"),
        ("--ts", "1e300"),
        ("--ts", "1e-300"),
        ("--frequency", "1e300"),
    ] {
        let stderr = fails(&["track", "--robot", NATIVE, flag, value], &[flag]);
        assert!(
            stderr.len() < 300,
            "{flag} {value}: {} chars: {stderr}",
            stderr.len()
        );
    }
    for (flag, value) in [
        ("--qp-iterations", "0"),
        ("--w-position", "1e300"),
        ("--w-torque", "1e-300"),
        ("--mismatch", "1e300"),
        ("--payload", "1e300"),
        ("--disturbance", "1e300"),
        ("--random-disturbance", "1e300"),
        ("--noise", "1e300"),
        ("--seed", "-1"),
    ] {
        fails(
            &[
                "track",
                "--robot",
                NATIVE,
                "--duration",
                "0.05",
                flag,
                value,
            ],
            &[flag],
        );
    }
}

#[test]
fn lesson_weights_may_start_with_a_minus_and_are_checked() {
    fails(&["lesson", "--q", "-1,1"], &["--q", "weights must be >= 0"]);
    fails(&["lesson", "--x0", "-1,-2", "--q", "1,-1"], &["--q", "-1"]);
    fails(
        &["lesson", "--q", "0,0"],
        &["--q 0,0", "Q = 0", "DARE", "--q 10,1"],
    );
    fails(
        &["lesson", "--q", "0,1"],
        &["--q 0,1", "weight on q", "DARE"],
    );
    fails(&["lesson", "--q", "1e300,1"], &["--q", "DARE"]);
    fails(&["lesson", "--r", "1e-300"], &["--r", "DARE"]);
    fails(&["lesson", "--r", "1e300"], &["--r", "DARE"]);
    fails(&["lesson", "--q", "1"], &["--q", "expected 2"]);
    fails(&["lesson", "--r", "0"], &["--r", "must be > 0"]);
    // Negative numbers where they are allowed still parse.
    let out = recede()
        .args(["lesson", "--x0", "-0.5,-1", "--target", "-0.2", "--json"])
        .output()
        .expect("run recede");
    assert!(out.status.success(), "{}", text(&out.stderr));
}

#[test]
fn lesson_extreme_scales_are_refused_with_the_flag() {
    for (args, flag) in [
        (&["lesson", "--ts", "1e300"][..], "--"),
        (&["lesson", "--ts", "1e-300"][..], "--duration"),
        (&["lesson", "--inertia", "1e-300"][..], "--inertia"),
        (&["lesson", "--inertia", "1e300"][..], "--inertia"),
        (&["lesson", "--duration", "1e-9"][..], "--duration"),
        (&["lesson", "--horizon", "100000"][..], "--horizon"),
        (&["lesson", "--horizon", "0"][..], "--horizon"),
        (&["lesson", "--x0", "1e308,1e308"][..], "--x0"),
        (&["lesson", "--target", "nan"][..], "--target"),
    ] {
        fails(args, &[flag]);
    }
}

fn staging_files(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.contains(".tmp"))
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn plot_paths_that_cannot_be_written_say_why() {
    let dir = scratch("plot");
    let d = dir.to_str().unwrap();
    let example = dir.join("lesson.png");
    fails(
        &["lesson", "--plot", d],
        &["--plot", "is a directory", example.to_str().unwrap()],
    );

    let file = dir.join("file");
    std::fs::write(&file, "x").unwrap();
    let inside_file = file.join("lesson.png");
    fails(
        &["lesson", "--plot", inside_file.to_str().unwrap()],
        &["--plot", "is a file, not a directory"],
    );

    // Nothing can be created under /proc, not even by root.
    fails(
        &["lesson", "--plot", "/proc/recede-lesson.png"],
        &["--plot", "cannot write /proc/recede-lesson.png"],
    );

    // Missing parents are created; the plot lands whole, with no staging file left.
    let nested = dir.join("a/b/lesson.png");
    let out = recede()
        .args(["lesson", "--plot", nested.to_str().unwrap()])
        .output()
        .expect("run recede");
    assert!(out.status.success(), "{}", text(&out.stderr));
    let png = std::fs::read(&nested).expect("the plot");
    assert!(png.starts_with(b"\x89PNG"), "not a PNG");
    assert!(staging_files(&dir.join("a/b")).is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bench_refuses_durations_it_cannot_hold_before_allocating() {
    fails(
        &["bench", "--robot", NATIVE, "--duration", "1e308"],
        &["--duration", "at most", "shorten --duration"],
    );
    fails(
        &["bench", "--robot", NATIVE, "--duration", "1e5"],
        &["--duration", "at most", "shorten --duration"],
    );
    fails(
        &["bench", "--robot", NATIVE, "--duration", "0.001"],
        &["--duration", "fewer than 2 periods"],
    );
    fails(
        &["bench", "--robot", NATIVE, "--ts", "2", "--duration", "10"],
        &["--ts", "Nyquist"],
    );
    fails(
        &["bench", "--robot", NATIVE, "--horizon", "20,100000"],
        &["--horizon", "100000"],
    );
    fails(
        &["bench", "--robot", NATIVE, "--horizon", "20,"],
        &["--horizon"],
    );
    fails(
        &["bench", "--robot", NATIVE, "--peer-steps", "0"],
        &["--peer-steps"],
    );
}

/// `--substeps` of `recede track` is parsed by `args::parse_substeps`.
#[test]
fn track_substeps_are_bounded() {
    fails(
        // Short, so that an unbounded parser still ends quickly.
        &[
            "track",
            "--robot",
            NATIVE,
            "--duration",
            "0.05",
            "--substeps",
            "1001",
        ],
        &["--substeps", "at most 1000"],
    );
}

#[test]
fn rms_of_a_run_shorter_than_the_settle_time_is_not_nan() {
    let out = recede()
        .args(["track", "--robot", NATIVE, "--duration", "0.05"])
        .output()
        .expect("run recede");
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(!stdout.contains("NaN"), "{stdout}");
    assert!(
        stdout.contains("RMS tracking error per joint: no step after t = 1 s"),
        "{stdout}"
    );
}

#[test]
fn mistaken_flags_name_the_flag_and_never_panic() {
    let cases: &[(&[&str], &[&str])] = &[
        (&["track", "--robot", "nosuch"], &["nosuch", "known robots"]),
        (&["track", "--robot", ""], &["known robots"]),
        (&["linearize", "--robot", "nosuch"], &["nosuch"]),
        (&["bench", "--robot", "nosuch"], &["nosuch"]),
        (
            &["track", "--robot", NATIVE, "--duration", ""],
            &["--duration"],
        ),
        (
            &["track", "--robot", NATIVE, "--duration", "nan"],
            &["--duration"],
        ),
        (
            &["track", "--robot", NATIVE, "--duration", "-1"],
            &["--duration"],
        ),
        (&["track", "--robot", NATIVE, "--ts", "inf"], &["--ts"]),
        (&["track", "--robot", NATIVE, "--ts", "0"], &["--ts"]),
        (
            &["track", "--robot", NATIVE, "--w-position", "1,2,3"],
            &["--w-position", "one per joint"],
        ),
        (
            &["track", "--robot", NATIVE, "--w-position", "-1"],
            &["position"],
        ),
        (
            &["track", "--robot", NATIVE, "--w-torque", "0"],
            &["torque"],
        ),
        (
            &["track", "--robot", NATIVE, "--w-velocity", ""],
            &["--w-velocity"],
        ),
        (
            &["track", "--robot", NATIVE, "--limit", "joint1:effort"],
            &["--limit"],
        ),
        (
            &["track", "--robot", NATIVE, "--limit", "nosuch:effort=1"],
            &["nosuch"],
        ),
        (
            &["track", "--robot", NATIVE, "--limit-margin", "0.9"],
            &["margin"],
        ),
        (
            &["track", "--robot", NATIVE, "--settle-time", "-1"],
            &["--settle-time"],
        ),
        (&["track", "--urdf", ""], &["--urdf"]),
        (
            &[
                "track",
                "--robot",
                NATIVE,
                "--horizon",
                "99999999999999999999999",
            ],
            &["--horizon", "too large"],
        ),
        (
            &["linearize", "--robot", NATIVE, "--q", "1"],
            &["--q", "2 values"],
        ),
        (
            &["linearize", "--robot", NATIVE, "--q", "-1,nan"],
            &["--q", "nan"],
        ),
        (&["linearize", "--robot", NATIVE, "--ts", "-1"], &["--ts"]),
        (
            &["linearize", "--robot", NATIVE, "--v", "1e300,0"],
            &["--v 1e300,0"],
        ),
        (
            &["linearize", "--robot", NATIVE, "--tau", "1e300,0"],
            &["--tau 1e300,0"],
        ),
        (
            &["bench", "--robot", NATIVE, "--record", "/"],
            &["--record", "is a directory"],
        ),
        (
            &["bench", "--robot", NATIVE, "--substeps", "1001"],
            &["--substeps", "at most 1000"],
        ),
        (&["lesson", "--ts", ""], &["--ts"]),
        (&["lesson", "--terminal", "lqr"], &["--terminal"]),
        (&["lesson", "--duration", "inf"], &["--duration"]),
    ];
    for (args, expected) in cases {
        fails(args, expected);
    }
}
