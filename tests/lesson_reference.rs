//! The 1-DOF base case against an independent NumPy implementation of the lesson
//! (`python/reference/lesson_ref.py`), and `recede lesson` end to end.
mod common;

use common::{floats, recede, run_python};
use recede::lesson::{run, LessonSettings, Terminal};
use serde_json::json;

/// Same equations, different code and library (matrix powers + explicit inverse in NumPy,
/// block recursion + Cholesky here): agreement to 1e-12 absolute on O(1) numbers leaves room
/// for the ~1e-14 roundoff each side accumulates over 50 steps.
const TOL: f64 = 1e-12;

fn compare(settings: &LessonSettings) {
    let report = run(settings).expect("lesson runs");
    let reference = run_python(
        "reference/lesson_ref.py",
        &json!({
            "ts": settings.ts, "inertia": settings.inertia, "q": settings.q, "r": settings.r,
            "horizon": settings.horizon, "x0": settings.x0, "steps": settings.steps(),
            "terminal": match settings.terminal { Terminal::Q => "q", Terminal::Dare => "dare" },
        }),
    );
    let k_ref = floats(&reference["K_N"][0]);
    for (i, k) in k_ref.iter().enumerate() {
        assert!(
            (report.k_n[(0, i)] - k).abs() < TOL,
            "K_N[{i}]: {} vs {k}",
            report.k_n[(0, i)]
        );
    }
    let traj_ref = reference["trajectory"].as_array().unwrap();
    assert_eq!(report.trajectory.len(), traj_ref.len());
    for (k, (ours, theirs)) in report.trajectory.iter().zip(traj_ref).enumerate() {
        let theirs = floats(theirs);
        for (name, a, b) in [
            ("t", ours.t, theirs[0]),
            ("q", ours.q, theirs[1]),
            ("qdot", ours.qdot, theirs[2]),
            ("u", ours.u, theirs[3]),
        ] {
            assert!((a - b).abs() < TOL, "step {k} {name}: {a} vs {b}");
        }
    }
}

#[test]
fn lesson_defaults_match_the_numpy_reference() {
    let settings = LessonSettings::default();
    assert_eq!(settings.steps(), 50);
    compare(&settings);
}

#[test]
fn lesson_k_n_matches_design_value() {
    let report = run(&LessonSettings::default()).unwrap();
    assert!((report.k_n[(0, 0)] - -5.204859280197937).abs() < 1e-12);
    assert!((report.k_n[(0, 1)] - -3.621290698565948).abs() < 1e-12);
}

#[test]
fn other_settings_match_the_numpy_reference() {
    compare(&LessonSettings {
        ts: 0.005,
        inertia: 2.5,
        horizon: 35,
        q: [50.0, 0.5],
        r: 0.02,
        x0: [-0.3, 1.0],
        duration: 0.6,
        ..Default::default()
    });
    compare(&LessonSettings {
        terminal: Terminal::Dare,
        horizon: 5,
        ..Default::default()
    });
}

#[test]
fn dare_terminal_gives_lqr_gain_and_lyapunov_decrease() {
    let report = run(&LessonSettings {
        terminal: Terminal::Dare,
        ..Default::default()
    })
    .unwrap();
    assert!(
        report.k_n_equals_k_lqr,
        "max |K_N − K_∞| = {}",
        report.k_n_minus_k_lqr
    );
    assert!(
        report.lyapunov_decrease_holds,
        "worst margin {}",
        report.lyapunov_worst_margin
    );
}

#[test]
fn constant_target_is_reached_without_steady_state_error() {
    // The closed loop contracts by a fixed factor per step: after 30 s (1500 steps) any
    // remaining error would be a steady-state offset, not a transient.
    let report = run(&LessonSettings {
        target: 0.8,
        duration: 30.0,
        ..Default::default()
    })
    .unwrap();
    let [q, qdot] = report.final_state;
    assert!(
        (q - 0.8).abs() < 1e-9 && qdot.abs() < 1e-9,
        "final state {q}, {qdot}"
    );
}

#[test]
fn cli_json_reproduces_the_lesson() {
    let (ok, stdout, stderr) = recede(&["lesson", "--json"]);
    assert!(ok, "{stderr}");
    let out: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON object");
    for key in [
        "A",
        "B",
        "K_N",
        "K_lqr",
        "P_dare",
        "trajectory",
        "lyapunov_decrease_holds",
    ] {
        assert!(out.get(key).is_some(), "missing {key}");
    }
    let reference = run_python("reference/lesson_ref.py", &json!({}));
    let ours = out["trajectory"].as_array().unwrap();
    let theirs = reference["trajectory"].as_array().unwrap();
    assert_eq!(ours.len(), 50);
    for (a, b) in ours.iter().zip(theirs) {
        let b = floats(b);
        for (i, key) in ["t", "q", "qdot", "u"].iter().enumerate() {
            assert!((a[key].as_f64().unwrap() - b[i]).abs() < 1e-12);
        }
    }
    assert_eq!(floats(&out["A"][0]), vec![1.0, 0.02]);
}

#[test]
fn cli_bad_flags_fail_cleanly() {
    for args in [
        vec!["lesson", "--horizon", "0"],
        vec!["lesson", "--ts", "-1"],
        vec!["lesson", "--ts", "nan"],
        vec!["lesson", "--q", "10"],
        vec!["lesson", "--r", "0"],
        vec!["lesson", "--x0", "inf,0"],
        vec!["lesson", "--terminal", "maybe"],
        vec!["lesson", "--duration", "0"],
        vec!["lesson", "--inertia", "0"],
    ] {
        let (ok, _, stderr) = recede(&args);
        assert!(!ok, "{args:?} should fail");
        assert!(stderr.contains("error"), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
    }
}

#[test]
fn cli_plot_writes_a_png() {
    let dir = std::env::temp_dir().join(format!("recede-lesson-plot-{}", std::process::id()));
    let path = dir.join("lesson.png");
    let (ok, _, stderr) = recede(&["lesson", "--plot", path.to_str().unwrap()]);
    assert!(ok, "{stderr}");
    let bytes = std::fs::read(&path).expect("plot written");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    std::fs::remove_dir_all(&dir).ok();
}
