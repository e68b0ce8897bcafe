//! The 1-DOF base case against an independent NumPy implementation of the lesson
//! (`python/reference/lesson_ref.py`), and `recede lesson` end to end.
mod common;

use common::{floats, recede, run_python};
use recede::lesson::{run, LessonSettings, Terminal};
use serde_json::json;

/// Same equations, different code and library (matrix powers + explicit inverse in NumPy,
/// block recursion + Cholesky here). Measured: 4.4e-15 at worst over 50 steps of O(1)
/// values (every case below); the bound is ~100 ulp of 1.
const TOL: f64 = 2e-14;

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
    // The design's K_N (16 digits); ours differs by 3e-15 and 4e-15 (measured), NumPy's by
    // 1.5e-15 and 5.6e-15: the bound is 3× ours.
    let report = run(&LessonSettings::default()).unwrap();
    assert!((report.k_n[(0, 0)] - -5.204859280197937).abs() < 1.2e-14);
    assert!((report.k_n[(0, 1)] - -3.621290698565948).abs() < 1.2e-14);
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

/// The lesson's §5 and §6 evaluated independently by `lesson_ref.py` (SciPy's DARE, `V_N`
/// from NumPy's explicit inverse of `H`) against what `recede lesson` reports.
fn lesson_and_reference(terminal: Terminal) -> (recede::lesson::LessonReport, serde_json::Value) {
    let settings = LessonSettings {
        terminal,
        ..Default::default()
    };
    let report = run(&settings).unwrap();
    let name = match terminal {
        Terminal::Q => "q",
        Terminal::Dare => "dare",
    };
    (
        report,
        run_python("reference/lesson_ref.py", &json!({ "terminal": name })),
    )
}

#[test]
fn dare_terminal_gives_scipys_lqr_gain_and_the_lyapunov_decrease() {
    let (report, reference) = lesson_and_reference(Terminal::Dare);
    let k_inf = floats(&reference["K_inf"][0]);
    // README: K_∞ = [[-9.467093672155, -5.281739638040]] (printed to 12 decimals). SciPy's
    // DARE and ours agree to 5.3e-15 on |K| ≈ 9.5, K_N with P = P_dare to 1.2e-14
    // (measured); the bound is 3× that.
    for (i, want) in [-9.467093672155, -5.281739638040].iter().enumerate() {
        assert!(
            (k_inf[i] - want).abs() < 5e-13,
            "SciPy K_inf[{i}] = {}",
            k_inf[i]
        );
        assert!(
            (report.k_lqr[(0, i)] - k_inf[i]).abs() < 4e-14,
            "K_∞[{i}]: {} vs SciPy {}",
            report.k_lqr[(0, i)],
            k_inf[i]
        );
        assert!(
            (report.k_n[(0, i)] - k_inf[i]).abs() < 4e-14,
            "K_N[{i}] = {} with P = P_dare, SciPy's K_∞ = {}",
            report.k_n[(0, i)],
            k_inf[i]
        );
    }
    assert!(report.k_n_equals_k_lqr, "{}", report.k_n_minus_k_lqr);
    // §6 with P = P_dare: V_N(x) = xᵀPx and the decrease holds with equality up to roundoff
    // of V_N(x_0) ≈ 70: NumPy's margins reach 2.4e-14, ours 1.5e-14 (measured); the bound is
    // 4 eps·V_N(x_0) = 6.2e-14.
    let margins = floats(&reference["lyapunov_margins"]);
    assert_eq!(margins.len(), 50);
    let p = &report.p_dare;
    let v0 = 0.25 * p[(0, 0)];
    let roundoff = 4.0 * f64::EPSILON * v0;
    let numpy_worst = margins.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert!(
        numpy_worst <= roundoff,
        "NumPy worst margin {numpy_worst:e}"
    );
    assert!(
        (report.lyapunov_worst_margin - numpy_worst).abs() <= roundoff,
        "worst margin {:e} vs NumPy {numpy_worst:e}",
        report.lyapunov_worst_margin
    );
    assert!(report.lyapunov_decrease_holds);
}

#[test]
fn terminal_q_breaks_the_lyapunov_decrease_by_the_readmes_margin() {
    // README: "with the lesson's P = Q it does not (worst margin +1.68)".
    let (report, reference) = lesson_and_reference(Terminal::Q);
    let margins = floats(&reference["lyapunov_margins"]);
    let numpy_worst = margins.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert!(
        (numpy_worst - 1.68).abs() < 0.005,
        "NumPy worst margin {numpy_worst}"
    );
    // Same quantity from two implementations: they differ by 2.8e-14 (measured, differences
    // of values V_N ≈ 70); the bound is ~3× that.
    assert!(
        (report.lyapunov_worst_margin - numpy_worst).abs() < 1e-13,
        "worst margin {} vs NumPy {numpy_worst}",
        report.lyapunov_worst_margin
    );
    assert!(!report.lyapunov_decrease_holds);
    assert!(!report.k_n_equals_k_lqr);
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
            assert!((a[key].as_f64().unwrap() - b[i]).abs() < TOL);
        }
    }
    assert_eq!(floats(&out["A"][0]), vec![1.0, 0.02]);
}

#[test]
fn cli_bad_flags_fail_cleanly() {
    // Each bad value is refused by name, with what is required.
    for (args, message) in [
        (
            ["lesson", "--horizon", "0"],
            "'--horizon <HORIZON>': the horizon must be >= 1",
        ),
        (["lesson", "--ts", "-1"], "'--ts <TS>': -1 must be > 0"),
        (
            ["lesson", "--ts", "nan"],
            "'--ts <TS>': `nan` is not finite",
        ),
        (
            ["lesson", "--q", "10"],
            "'--q <Q>': expected 2 comma-separated values, got 1",
        ),
        (["lesson", "--r", "0"], "'--r <R>': 0 must be > 0"),
        (
            ["lesson", "--x0", "inf,0"],
            "'--x0 <X0>': `inf` is not finite",
        ),
        (
            ["lesson", "--terminal", "maybe"],
            "[possible values: q, dare]",
        ),
        (
            ["lesson", "--duration", "0"],
            "'--duration <DURATION>': 0 must be > 0",
        ),
        (
            ["lesson", "--inertia", "0"],
            "'--inertia <INERTIA>': 0 must be > 0",
        ),
    ] {
        let (ok, _, stderr) = recede(&args);
        assert!(!ok, "{args:?} should fail");
        assert!(stderr.contains(message), "{args:?}: {stderr}");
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
