//! `recede track` end to end on example-robot-data arms: the acceptance figures.
mod common;

use common::{floats, recede, recede_without_venv};
use serde_json::Value;

fn track(args: &[&str]) -> Value {
    let mut all = vec!["track"];
    all.extend_from_slice(args);
    all.push("--json");
    let (ok, stdout, stderr) = recede(&all);
    assert!(ok, "recede {all:?} failed: {stderr}");
    serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

fn max_error(summary: &Value) -> f64 {
    summary["max_tracking_error_rad"].as_f64().unwrap()
}

fn torque_ratio(summary: &Value) -> f64 {
    summary["max_torque_ratio"].as_f64().unwrap()
}

/// A figure of the README's tables: the runs are deterministic, so the bound is the README's
/// rounding plus room for small numerical changes (±20 %), tight enough that a doubled error
/// or a halved one fails.
fn assert_error_figure(what: &str, got: f64, readme: f64) {
    assert!(
        got >= readme / 1.2 && got <= readme * 1.2,
        "{what}: max error after 1 s is {got:.3e} rad, the README says {readme:.1e}"
    );
}

/// `max |u| / effort` as the README prints it (two decimals), within 0.01.
fn assert_ratio_figure(what: &str, got: f64, readme: f64) {
    assert!(
        (got - readme).abs() <= 0.01,
        "{what}: max |u|/effort is {got:.3}, the README says {readme:.2}"
    );
}

#[test]
fn panda_default_scenario_matches_the_readme_demo() {
    let s = track(&["--robot", "panda"]);
    assert_eq!(s["dof"], 7);
    assert_eq!(s["steps"], 600);
    assert_eq!(s["robot"], "panda");
    assert_eq!(s["horizon"], 20);
    assert_eq!(s["ts"], 0.005);
    // README demo: max error 9.592e-6 rad, max |u|/effort 0.590, no limit exceeded.
    assert_error_figure("panda", max_error(&s), 9.6e-6);
    // "from then on every joint stays within 1e-5 rad of the reference".
    assert!(max_error(&s) < 1e-5, "{}", max_error(&s));
    assert_ratio_figure("panda", torque_ratio(&s), 0.59);
    assert_eq!(s["limits_violated"], false, "{}", s["violations"]);
    // README demo: "RMS tracking error per joint: 2.47e-6 5.07e-6 5.08e-6 1.61e-6 5.15e-7
    // 1.89e-6 5.24e-7".
    let rms = floats(&s["rms_tracking_error_rad"]);
    let readme_rms = [
        2.47e-6, 5.07e-6, 5.08e-6, 1.61e-6, 5.15e-7, 1.89e-6, 5.24e-7,
    ];
    assert_eq!(rms.len(), 7);
    for (j, (got, want)) in rms.iter().zip(readme_rms).enumerate() {
        assert_error_figure(&format!("panda RMS joint {j}"), *got, want);
    }
    // README demo: "QP (URDF limits, riccati ipm): solved 600; applied: solved 600;
    // constraint active at 0 steps, 0 fallbacks; median 1 iteration".
    assert_eq!(s["qp_status"]["solved"], 600, "{}", s["qp_status"]);
    assert_eq!(s["applied"]["solved"], 600, "{}", s["applied"]);
    assert_eq!(s["constraint_active_steps"], 0);
    assert_eq!(s["fallback_count"], 0);
    assert_eq!(s["qp_by_clarabel"], 0);
    assert_eq!(s["qp_iterations_median"], 1);
    for key in ["median", "p99", "max"] {
        assert!(s["step_time_us"][key].as_f64().unwrap() > 0.0);
    }
}

/// README, "Every registry arm with its default reference": (robot, DOF, max error after 1 s,
/// max |u|/effort); no arm exceeds a limit.
const REGISTRY_ARMS: [(&str, u64, f64, f64); 8] = [
    ("ur3", 6, 2.6e-6, 0.30),
    ("ur5", 6, 1.2e-5, 0.80),
    ("ur10", 6, 1.2e-5, 0.89),
    ("z1", 6, 9.4e-6, 0.99),
    ("xarm7", 7, 2.2e-5, 0.87),
    ("kinova", 6, 4.7e-6, 0.51),
    ("talos_arm", 6, 1.7e-5, 0.93),
    ("double_pendulum", 2, 8.3e-6, 0.48),
];

#[test]
fn every_registry_arm_matches_its_readme_row() {
    for (robot, dof, error, ratio) in REGISTRY_ARMS {
        let s = track(&["--robot", robot]);
        assert_eq!(s["dof"], dof, "{robot}");
        assert_error_figure(robot, max_error(&s), error);
        assert_ratio_figure(robot, torque_ratio(&s), ratio);
        assert_eq!(s["limits_violated"], false, "{robot}: {}", s["violations"]);
    }
}

/// README, "Panda variations": (flags, max error after 1 s, max |u|/effort, limits exceeded,
/// steps with an active QP constraint).
const PANDA_VARIATIONS: [(&[&str], f64, f64, bool, u64); 5] = [
    (&["--no-defect"], 6.9e-5, 0.59, false, 0),
    (&["--mismatch", "1.2"], 6.5e-3, 0.59, false, 0),
    (&["--payload", "1"], 7.5e-3, 0.59, false, 0),
    (&["--offset", "0.3"], 9.7e-6, 1.00, false, 9),
    (
        &["--offset", "0.3", "--constraints", "none"],
        9.7e-6,
        3.85,
        true,
        0,
    ),
];

/// README, "Panda variations": without feedback the heavier arm falls, and the run ends as
/// diverged when joint 3 passes 10 × its velocity limit (2.175 rad/s), at t = 0.755 s.
#[test]
fn panda_open_loop_with_heavier_links_diverges_as_the_readme_says() {
    let dir = std::env::temp_dir().join(format!("recede-open-loop-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (ok, _, stderr) = recede(&[
        "track",
        "--robot",
        "panda",
        "--mismatch",
        "1.2",
        "--open-loop",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(!ok, "the open loop completed");
    assert!(
        stderr
            .contains("open loop diverged at step 151 (t = 0.755 s): joint panda_joint3 velocity"),
        "{stderr}"
    );
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["stopped"]["reason"], "diverged");
    assert_eq!(summary["steps"], 151);
    assert_eq!(summary["completed"], false);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn panda_variations_match_their_readme_rows() {
    for (flags, error, ratio, exceeded, active) in PANDA_VARIATIONS {
        let mut args = vec!["--robot", "panda"];
        args.extend_from_slice(flags);
        let s = track(&args);
        let what = flags.join(" ");
        assert_error_figure(&what, max_error(&s), error);
        assert_ratio_figure(&what, torque_ratio(&s), ratio);
        assert_eq!(
            s["limits_violated"], exceeded,
            "{what}: {}",
            s["violations"]
        );
        assert_eq!(s["constraint_active_steps"], active, "{what}");
    }
}

#[test]
fn panda_without_limits_and_the_nominal_first_stage_matches_the_readme() {
    // README: without the limits (condensed solver, nominal first stage) the demo "tracks to
    // 9.7e-6 rad"; leaving the defect out there costs a factor 7 (1.1e-4 rad).
    let free = [
        "--robot",
        "panda",
        "--constraints",
        "none",
        "--first-stage",
        "nominal",
    ];
    let with = track(&free);
    assert_error_figure("no limits", max_error(&with), 9.7e-6);
    let mut args = free.to_vec();
    args.push("--no-defect");
    let without = track(&args);
    assert_error_figure("no limits, no defect", max_error(&without), 1.1e-4);
}

#[test]
fn out_dir_gets_csv_summary_and_plots() {
    let dir = std::env::temp_dir().join(format!("recede-track-{}", std::process::id()));
    let (ok, stdout, stderr) = recede(&[
        "track",
        "--robot",
        "planar_2link",
        "--duration",
        "1.5",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    assert!(stdout.contains("max tracking error"), "{stdout}");
    let csv = std::fs::read_to_string(dir.join("track.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    for col in [
        "t",
        "q_joint1",
        "q_ref_joint2",
        "v_joint1",
        "v_ref_joint1",
        "u_joint2",
        "step_us",
    ] {
        assert!(
            header.split(',').any(|c| c == col),
            "missing column {col}: {header}"
        );
    }
    assert_eq!(csv.lines().count(), 1 + 300);
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["robot"], "planar_2link");
    for png in [
        "positions.png",
        "error.png",
        "torques.png",
        "step_times.png",
    ] {
        let bytes = std::fs::read(dir.join(png)).unwrap_or_else(|e| panic!("{png}: {e}"));
        assert_eq!(&bytes[..4], b"\x89PNG", "{png}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_input_fails_with_a_clear_message() {
    for (args, needle) in [
        (vec!["track", "--robot", "not_a_robot"], "panda"),
        (
            vec!["track", "--robot", "panda", "--horizon", "0"],
            "horizon",
        ),
        (vec!["track", "--robot", "panda", "--ts", "0"], "> 0"),
        (vec!["track", "--robot", "panda", "--ts", "-0.01"], "> 0"),
        (
            vec!["track", "--robot", "panda", "--amplitude", "nan"],
            "not finite",
        ),
        (
            vec!["track", "--robot", "panda", "--offset", "inf"],
            "not finite",
        ),
        (
            vec!["track", "--robot", "kinova", "--frequency", "2"],
            "velocity",
        ),
        (
            vec!["track", "--robot", "panda", "--frequency", "4"],
            "limits",
        ),
        (
            vec!["track", "--robot", "panda", "--w-position", "1,2,3"],
            "one per joint",
        ),
        (
            vec!["track", "--robot", "panda", "--w-torque", "0"],
            "--w-torque: 0 must be finite and > 0",
        ),
        (
            vec!["track", "--robot", "panda", "--frequency", "150"],
            "Nyquist",
        ),
        (
            vec!["track", "--robot", "panda", "--horizon", "100000"],
            "horizon",
        ),
    ] {
        let (ok, _, stderr) = recede(&args);
        assert!(!ok, "{args:?} should fail");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
}

#[test]
fn python_free_robots_track_without_a_venv() {
    // The registry's closed-form models need no Python: with no venv they run, while an
    // example-robot-data arm says what is missing.
    for robot in ["planar_2link", "joint_1dof"] {
        let (ok, stdout, stderr) = recede_without_venv(&["track", "--robot", robot, "--json"]);
        assert!(ok, "{robot}: {stderr}");
        let s: Value = serde_json::from_str(&stdout).unwrap();
        assert_eq!(s["steps"], 600, "{robot}");
        assert_eq!(s["limits_violated"], false, "{robot}");
        // Measured 3.0e-6 (planar_2link) and 9.2e-7 (joint_1dof) rad.
        assert!(max_error(&s) < 1e-5, "{robot}: {}", max_error(&s));
    }
    let (ok, _, stderr) = recede_without_venv(&["track", "--robot", "panda"]);
    assert!(!ok);
    assert!(
        stderr.contains("no Python venv found (tried /absent); fix: run `make venv`"),
        "{stderr}"
    );
}

/// `recede track --robot planar_2link ARGS` with no venv.
fn planar_without_venv(args: &[&str]) -> (bool, String, String) {
    let mut all = vec!["track", "--robot", "planar_2link"];
    all.extend_from_slice(args);
    recede_without_venv(&all)
}

#[test]
fn a_reference_from_csv_tracks_like_the_same_sine() {
    // The default sine of planar_2link (home [0.3, 0.5], 0.3 rad, 0.5 Hz) sampled every 2 ms
    // for 3.3 s: resampled at Ts = 5 ms by the spline it is the sine to ~1e-13 rad.
    let dir = std::env::temp_dir().join(format!("recede-reference-csv-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("reference.csv");
    let mut text = String::from("t,q_joint1,q_joint2\n");
    for i in 0..=1650 {
        let t = i as f64 * 0.002;
        let s = 0.3 * (std::f64::consts::PI * t).sin();
        text += &format!("{t},{},{}\n", 0.3 + s, 0.5 + s);
    }
    std::fs::write(&file, text).unwrap();
    let (ok, stdout, stderr) =
        planar_without_venv(&["--reference-csv", file.to_str().unwrap(), "--json"]);
    assert!(ok, "{stderr}");
    let from_file: Value = serde_json::from_str(&stdout).unwrap();
    let (ok, stdout, stderr) = planar_without_venv(&["--json"]);
    assert!(ok, "{stderr}");
    let sine: Value = serde_json::from_str(&stdout).unwrap();
    // Measured 3.029133e-6 against 3.029076e-6 rad: 5.7e-11 apart; the bound is 3× that.
    let gap = (max_error(&from_file) - max_error(&sine)).abs();
    assert!(
        gap < 1.7e-10,
        "{} vs {}",
        max_error(&from_file),
        max_error(&sine)
    );
    assert_eq!(
        from_file["settings"]["reference_csv"],
        file.to_str().unwrap()
    );

    // Bad files say what is wrong and how to fix it.
    for (name, contents, message) in [
        ("one_joint.csv", "t,q_joint1\n0,0.3\n1,0.4\n", "no `q_joint2` column: the header needs q_<joint> for every joint (joint1, joint2)"),
        ("repeated_t.csv", "t,q_joint1,q_joint2\n0,0.3,0.5\n0,0.4,0.5\n", "line 3: t = 0 does not increase (previous 0)"),
        ("short.csv", "t,q_joint1,q_joint2\n0,0.3,0.5\n1,0.3,0.5\n", "covers 1 s; the run needs duration + N·Ts = 3.1 s: shorten --duration or extend the file"),
        ("extra.csv", "t,q_joint1,q_joint2,x\n0,0.3,0.5,1\n1,0.3,0.5,1\n", "unknown column `x`"),
        ("text.csv", "t,q_joint1,q_joint2\n0,0.3,abc\n", "line 2: `abc` (q_joint2) is not a number"),
        // Quoted fields as the csv crate writes them; a blank line is skipped, not counted.
        ("quoted.csv", "t,\"q_joint1\",q_joint2\n\n0,0.3,\"1,5\"\n", "line 3: `1,5` (q_joint2) is not a number"),
        ("ragged.csv", "t,q_joint1,q_joint2\n0,0.3\n", "line 2: 2 values, the header has 3 columns"),
        ("binary.csv", "t,q_joint1,q_joint2\n0,\u{0}\u{1},1\n", "line 2: `\u{0}\u{1}` (q_joint1) is not a number"),
        ("/dev/zero", "", "not a regular file"),
    ] {
        let path = dir.join(name);
        if !name.starts_with('/') {
            std::fs::write(&path, contents).unwrap();
        }
        let (ok, _, stderr) = planar_without_venv(&["--reference-csv", path.to_str().unwrap()]);
        assert!(!ok, "{name}");
        assert!(
            stderr.starts_with(&format!("error: reference CSV: {}: {message}", path.display())),
            "{name}: {stderr}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}
