//! `recede track` end to end on example-robot-data arms: the acceptance figures.
mod common;

use common::recede;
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

#[test]
fn panda_default_scenario_tracks_to_3e_5_and_the_defect_matters() {
    let with = track(&["--robot", "panda"]);
    assert_eq!(with["dof"], 7);
    assert_eq!(with["steps"], 600);
    assert!(max_error(&with) <= 3e-5, "max error {}", max_error(&with));
    assert_eq!(with["limits_violated"], false, "{}", with["violations"]);
    let without = track(&["--robot", "panda", "--no-defect"]);
    // Ignoring d_k costs a factor ~7 here (measured 6.9e-5 against 9.7e-6 with the default
    // measured first stage; 1.1e-4 with the nominal first stage).
    assert!(
        max_error(&without) > 5.0 * max_error(&with),
        "{} vs {}",
        max_error(&without),
        max_error(&with)
    );
    for key in [
        "robot",
        "ts",
        "horizon",
        "rms_tracking_error_rad",
        "max_torque_ratio",
        "step_time_us",
        "settings",
    ] {
        assert!(with.get(key).is_some(), "missing {key}");
    }
    for key in ["median", "p99", "max"] {
        assert!(with["step_time_us"][key].as_f64().unwrap() > 0.0);
    }
    assert_eq!(with["rms_tracking_error_rad"].as_array().unwrap().len(), 7);
}

#[test]
fn panda_with_heavier_links_stays_within_1e_2_and_open_loop_is_far_worse() {
    let closed = track(&["--robot", "panda", "--mismatch", "1.2"]);
    let open = track(&["--robot", "panda", "--mismatch", "1.2", "--open-loop"]);
    assert!(max_error(&closed) <= 1e-2, "{}", max_error(&closed));
    assert!(
        max_error(&open) >= 100.0 * max_error(&closed),
        "open {} closed {}",
        max_error(&open),
        max_error(&closed)
    );
}

#[test]
fn every_registry_arm_tracks_its_default_reference_inside_its_limits() {
    for robot in [
        "ur3",
        "ur5",
        "ur10",
        "z1",
        "xarm7",
        "kinova",
        "talos_arm",
        "double_pendulum",
    ] {
        let s = track(&["--robot", robot]);
        assert!(max_error(&s) <= 1e-3, "{robot}: {}", max_error(&s));
        assert_eq!(s["limits_violated"], false, "{robot}: {}", s["violations"]);
    }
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
            "torque weights",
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
