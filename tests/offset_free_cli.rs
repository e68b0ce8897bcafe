//! `recede track --offset-free`: the figures the README gives for Panda and every registry
//! arm, what the run writes about the estimator, and the flags' errors.
mod common;

use common::{recede, track_refuses};

/// `recede track --robot ROBOT --json` with `flags`; the summary.
fn summary(robot: &str, duration: &str, flags: &[&str]) -> serde_json::Value {
    let mut args = vec!["track", "--robot", robot, "--duration", duration, "--json"];
    args.extend_from_slice(flags);
    let (ok, stdout, stderr) = recede(&args);
    assert!(ok, "{args:?}: {stderr}");
    let s: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(s["completed"], true, "{args:?}: {}", s["stopped"]);
    s
}

fn max_error(s: &serde_json::Value) -> f64 {
    s["max_tracking_error_rad"].as_f64().unwrap()
}

/// The README's table "Panda, `recede track --robot panda --duration 3 ...`": flags, max
/// error after 1 s without and with `--offset-free` (rad).
const PANDA_TABLE: &[(&[&str], f64, f64)] = &[
    (&[], 9.6e-6, 1.0e-5),
    (&["--mismatch", "1.2"], 6.5e-3, 9.4e-5),
    (&["--payload", "1"], 7.5e-3, 1.1e-4),
    (&["--bias", "1"], 5.0e-2, 1.1e-5),
    (&["--damping", "1"], 4.3e-2, 1.9e-3),
    (&["--damping", "5"], 2.2e-1, 9.7e-3),
    (&["--friction", "0.3"], 1.5e-2, 3.5e-3),
    (&["--armature", "0.02"], 3.0e-3, 1.8e-5),
    (&["--armature", "0.1"], 1.5e-2, 3.6e-5),
    (
        &["--damping", "1", "--friction", "0.3", "--armature", "0.1"],
        6.3e-2,
        7.6e-4,
    ),
    (
        &[
            "--model-armature",
            "0.1",
            "--damping",
            "1",
            "--friction",
            "0.3",
        ],
        1.0e-2,
        9.0e-4,
    ),
    (
        &[
            "--model-armature",
            "0.1",
            "--model-damping",
            "1",
            "--model-friction",
            "0.3",
        ],
        1.2e-5,
        1.1e-5,
    ),
    (&["--encoder-noise", "1e-5"], 1.2e-5, 4.8e-5),
    (&["--model-delay"], 9.5e-6, 1.0e-5),
    (&["--model-delay", "--mismatch", "1.2"], 9.1e-3, 1.9e-4),
];

#[test]
fn panda_offset_free_matches_the_readme_table() {
    // Deterministic runs: the README's rounding plus ±20 %.
    for (flags, without, with) in PANDA_TABLE {
        let mut offset_free = flags.to_vec();
        offset_free.push("--offset-free");
        for (args, expected) in [(flags.to_vec(), without), (offset_free, with)] {
            let e = max_error(&summary("panda", "3", &args));
            assert!(
                (expected / 1.2..=expected * 1.2).contains(&e),
                "{args:?}: {e:.3e} rad, the README says {expected:.1e}"
            );
        }
    }
}

#[test]
fn panda_tracks_a_wrong_model_offset_free() {
    // Errors after 1 s of a 1.5 s run (8.5e-5 and 7.6e-5 rad; without the estimator
    // 6.5e-3 and 7.5e-3 rad).
    for flags in [["--mismatch", "1.2"], ["--payload", "1"]] {
        let plain = max_error(&summary("panda", "1.5", &flags));
        let mut with = flags.to_vec();
        with.push("--offset-free");
        let s = summary("panda", "1.5", &with);
        let e = max_error(&s);
        assert!(e <= 2e-4, "{flags:?} --offset-free: {e:.3e} rad");
        assert!(plain >= 5e-3, "{flags:?} without: {plain:.3e} rad");
        assert_eq!(s["limits_violated"], false, "{}", s["violations"]);
        // The estimator's figures: positions to 2.7e-8 and 4.3e-8 rad, the disturbance it
        // removes (4.4 and 4.5 N·m at most, the gravity of the extra mass) to 4.6e-4 and
        // 2.2e-4 of it at the last step, with the armature estimate's torque `Ĵ ⊙ a_plan`
        // (the fit takes part of the heavier links' inertia as armature).
        let estimator = &s["estimator"];
        assert!(estimator["max_position_error_rad"].as_f64().unwrap() < 2e-7);
        let d = estimator["final_disturbance_nm"].as_array().unwrap();
        let d_est = estimator["final_disturbance_estimate_nm"]
            .as_array()
            .unwrap();
        let largest = d
            .iter()
            .map(|x| x.as_f64().unwrap().abs())
            .fold(0.0, f64::max);
        assert!(largest > 0.5, "{flags:?}: the true disturbance is {d:?}");
        for (a, b) in d.iter().zip(d_est) {
            let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
            assert!((a - b).abs() <= 5e-4 * largest, "{flags:?}: d {a} vs d̂ {b}");
        }
    }
}

#[test]
fn panda_estimates_a_rotor_inertia_the_model_lacks() {
    // An armature of 0.1 kg·m² on every joint, 16 times the wrist's own inertia. Measured
    // over a 1.5 s run: 3.4e-5 rad with the estimate, Ĵ_7 = 0.080 (0.1/(1+ρ) = 0.083, the
    // ridge's shrink), and the disturbance (with the armature's torque) to 1.3e-2 N·m;
    // without it 1.2e-1 rad, past the limits.
    let flags = ["--armature", "0.1", "--offset-free"];
    let s = summary("panda", "1.5", &flags);
    let e = max_error(&s);
    assert!(e <= 1e-4, "{e:.3e} rad");
    assert_eq!(s["limits_violated"], false, "{}", s["violations"]);
    assert_eq!(s["settings"]["estimator"]["armature"], true);
    let estimator = &s["estimator"];
    let armature = estimator["final_armature_estimate_kg_m2"]
        .as_array()
        .unwrap();
    assert_eq!(armature.len(), 7);
    let wrist = armature[6].as_f64().unwrap();
    let shrunk = 0.1 / (1.0 + recede::track::armature::RIDGE);
    assert!((wrist - shrunk).abs() <= 0.015, "Ĵ_7 = {wrist}");
    assert!(
        estimator["max_disturbance_error_nm"].as_f64().unwrap() < 3e-2,
        "{estimator}"
    );
    let mut fixed = flags.to_vec();
    fixed.push("--estimate-armature=false");
    let s = summary("panda", "1.5", &fixed);
    assert!(max_error(&s) > 1e-2, "{}", max_error(&s));
    assert_eq!(s["settings"]["estimator"]["armature"], false);
    assert_eq!(
        s["estimator"]["final_armature_estimate_kg_m2"],
        serde_json::json!([])
    );
}

#[test]
fn panda_recovers_from_a_saturating_start_within_the_effort() {
    let s = summary(
        "panda",
        "2.0",
        &["--offset-free", "--mismatch", "1.2", "--offset", "0.3"],
    );
    assert!(
        s["max_torque_ratio"].as_f64().unwrap() <= 1.0 + 1e-9,
        "{}",
        s["max_torque_ratio"]
    );
    let e = max_error(&s);
    assert!(e <= 2e-4, "after 1 s: {e:.3e} rad");
    // d̂ is held while a joint is at its effort: without the hold the estimate learnt the
    // saturated periods and joints 5–7 passed their velocity limits by up to 13 %. With it,
    // and the soft limits backed off by 2 %, joints 4 and 7 passed them by 0.4 %; offset-free
    // tracking backs them off by 5 % by default, and no limit is passed.
    assert_eq!(s["settings"]["limit_margin"], 0.05);
    assert_eq!(s["limits_violated"], false, "{}", s["violations"]);
    let two_percent = summary(
        "panda",
        "2.0",
        &[
            "--offset-free",
            "--mismatch",
            "1.2",
            "--offset",
            "0.3",
            "--limit-margin",
            "0.02",
        ],
    );
    for violation in two_percent["violations"].as_array().unwrap() {
        assert_eq!(violation["kind"], "velocity", "{violation}");
        let (value, limit) = (
            violation["value"].as_f64().unwrap().abs(),
            violation["limit"].as_f64().unwrap(),
        );
        assert!(value <= 1.01 * limit, "{violation}");
    }
}

#[test]
fn every_registry_arm_tracks_a_heavier_plant_and_an_unknown_armature_offset_free() {
    let (ok, stdout, stderr) = recede(&["robots", "--json"]);
    assert!(ok, "{stderr}");
    let robots: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let names: Vec<String> = robots
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap().to_string())
        .collect();
    assert!(names.len() >= 10, "{names:?}");
    for name in &names {
        // The default 3 s: a disturbance estimate that lags shows at the later reversals.
        let s = summary(name, "3", &["--offset-free", "--mismatch", "1.2"]);
        let e = max_error(&s);
        // The README's figures: 1.4e-4 rad or less but the Talos arm 2.3e-4 and the xArm7
        // 3.3e-4.
        assert!(e <= 5e-4, "{name}: {e:.3e} rad");
        assert_eq!(s["limits_violated"], false, "{name}: {}", s["violations"]);
        // A rotor inertia the model lacks, 0.1 kg·m² on every joint (up to 16 times a
        // wrist's own on the Panda, more on the light arms): 6.3e-5 rad or less (xArm7)
        // with the armature estimate; without it the UR3, UR10, Z1, Kinova, xArm7 and
        // the double pendulum lose the loop already at 0.02.
        let s = summary(name, "3", &["--offset-free", "--armature", "0.1"]);
        let e = max_error(&s);
        assert!(e <= 1e-4, "{name} --armature 0.1: {e:.3e} rad");
        assert_eq!(s["limits_violated"], false, "{name}: {}", s["violations"]);
    }
}

#[test]
fn the_run_logs_and_plots_the_estimates() {
    let dir = std::env::temp_dir().join(format!("recede-offset-free-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.to_str().unwrap();
    let (ok, _, stderr) = recede(&[
        "track",
        "--robot",
        "planar_2link",
        "--duration",
        "0.5",
        "--offset-free",
        "--bias",
        "1.5",
        "--out",
        out,
    ]);
    assert!(ok, "{stderr}");
    let csv = std::fs::read_to_string(dir.join("track.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    for column in [
        "q_est_joint1",
        "v_est_joint2",
        "d_est_joint1",
        "d_true_joint2",
        "armature_est_joint2",
    ] {
        assert!(header.contains(&column), "{column} missing: {header:?}");
    }
    // The bias is the true disturbance while the arm is at the nominal's speed: both joints
    // see it, and d̂ settles on it.
    let last: Vec<&str> = csv.lines().last().unwrap().split(',').collect();
    let at = |name: &str| -> f64 {
        let i = header.iter().position(|h| *h == name).unwrap();
        last[i].parse().unwrap()
    };
    for joint in ["joint1", "joint2"] {
        let (d, d_est) = (
            at(&format!("d_true_{joint}")),
            at(&format!("d_est_{joint}")),
        );
        // The true disturbance is the bias to the CSV's 13 digits. d̂ holds it and what the
        // filter's model, the first stage's linearized flow, misses of the plant's RK4 step
        // (second order in Ts): 9.3e-5 N·m from the bias after 0.5 s (measured).
        assert!((d - 1.5).abs() < 1e-11, "{joint}: true disturbance {d}");
        assert!((d_est - d).abs() < 3e-4, "{joint}: d̂ {d_est} vs {d}");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["settings"]["estimator"]["offset_free"], true);
    assert_eq!(summary["settings"]["estimator"]["measurement"], "position");
    assert!(summary["estimator"]["max_disturbance_error_nm"].is_number());
    assert!(dir.join("estimate.png").metadata().unwrap().len() > 10_000);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn estimator_flags_name_themselves() {
    for (flag, value) in [
        ("--kf-position-noise", "0"),
        ("--kf-velocity-noise", "-1"),
        ("--kf-acceleration-noise", "nan"),
        ("--kf-disturbance-rate", "0"),
        ("--model-armature", "-1"),
        ("--measure", "velocity"),
    ] {
        track_refuses(&["--offset-free", flag, value], flag, "");
    }
    // Without an estimator the filter's settings are not used, and the run is today's.
    let plain = summary("planar_2link", "0.3", &[]);
    let state = summary("planar_2link", "0.3", &["--measure", "state"]);
    assert_eq!(
        plain["max_tracking_error_rad"],
        state["max_tracking_error_rad"]
    );
    assert!(plain["estimator"].is_null());
    assert!(plain["settings"]["estimator"].is_null());
}
