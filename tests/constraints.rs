//! Torque, velocity and position limits from the URDF in the tracking QP (`--constraints urdf`).
mod common;

use common::recede;
use recede::setup::{load, pinocchio, RobotSpec};
use recede::track::{
    reference_nominal, run_tracking, ConstraintMode, QpFormulation, QpSolver, Scenario, TrackLog,
    TrackSummary,
};
use serde_json::Value;

fn panda(configure: impl FnOnce(&mut Scenario)) -> (TrackLog, TrackSummary) {
    let robot = load(&RobotSpec::Named("panda".into()), &[]).unwrap();
    let mut model = pinocchio(&robot).unwrap();
    let plant = model.with_mismatch(1.0, 0.0).unwrap();
    let mut scenario = Scenario::for_robot(&robot.model);
    configure(&mut scenario);
    let nominal = reference_nominal(&robot.model, &mut model, &robot.home, &scenario).unwrap();
    run_tracking(
        &robot.model,
        &robot.name,
        model,
        plant,
        nominal,
        &scenario,
        |_| {},
    )
    .unwrap()
}

/// Largest joint-coordinate difference between two runs of the same scenario (rad).
fn max_difference(a: &TrackLog, b: &TrackLog) -> f64 {
    a.q.iter()
        .zip(&b.q)
        .flat_map(|(a, b)| a.iter().zip(b.iter()).map(|(x, y)| (x - y).abs()))
        .fold(0.0, f64::max)
}

#[test]
fn inactive_constraints_give_the_unconstrained_solution() {
    let (free, _) = panda(|s| {
        s.tracker.constraints = ConstraintMode::None;
        s.duration = 1.0;
    });
    let (qp, summary) = panda(|s| {
        s.tracker.constraints = ConstraintMode::Urdf;
        s.duration = 1.0;
    });
    assert_eq!(summary.constraint_active_steps, 0);
    let mut worst: f64 = 0.0;
    for (a, b) in free.u.iter().zip(&qp.u) {
        worst = worst.max((a - b).amax() / a.amax());
    }
    // The interior-point solver stops at 1e-9 duality gap: 1e-6 relative on the inputs.
    assert!(worst < 1e-6, "inputs differ by {worst:e}");
}

fn track_json(args: &[&str]) -> Value {
    let mut all = vec!["track", "--robot", "panda"];
    all.extend_from_slice(args);
    all.push("--json");
    let (ok, stdout, stderr) = recede(&all);
    assert!(ok, "{all:?}: {stderr}");
    serde_json::from_str(&stdout).unwrap()
}

#[test]
fn saturating_offset_respects_every_limit_and_recovers() {
    let unconstrained = track_json(&[
        "--offset",
        "0.3",
        "--constraints",
        "none",
        "--duration",
        "0.2",
    ]);
    // Without limits the controller asks for several times the 87 N·m of the big joints.
    assert!(
        unconstrained["max_torque_ratio"].as_f64().unwrap() > 2.5,
        "{}",
        unconstrained["max_torque_ratio"]
    );

    let s = track_json(&["--offset", "0.3"]);
    assert!(
        s["max_torque_ratio"].as_f64().unwrap() <= 1.0 + 1e-9,
        "{}",
        s["max_torque_ratio"]
    );
    assert!(s["constraint_active_steps"].as_u64().unwrap() > 0);
    assert_eq!(s["limits_violated"], false, "{}", s["violations"]);
    assert_eq!(s["fallback_count"], 0);
    // Once the offset is worked off, tracking is as good as without saturation.
    assert!(
        s["max_tracking_error_rad"].as_f64().unwrap() <= 3e-5,
        "{}",
        s["max_tracking_error_rad"]
    );
}

#[test]
fn start_outside_the_position_limits_stays_feasible_and_is_named() {
    // −0.8 rad puts panda_joint4 at −3.156, beyond its lower limit −3.072.
    let s = track_json(&["--offset", "-0.8", "--duration", "0.5"]);
    // Every step has a usable solution (solved, or almost solved where the interior point's
    // last digits stall on the active limit), no fallback.
    let usable = ["solved", "almost_solved"]
        .iter()
        .map(|k| s["qp_status"][k].as_u64().unwrap_or(0))
        .sum::<u64>();
    assert_eq!(usable, 100, "{}", s["qp_status"]);
    assert_eq!(s["fallback_count"], 0);
    let slack = s["soft_limit_slack"].as_array().unwrap();
    let joint4 = slack
        .iter()
        .find(|v| v["joint"] == "panda_joint4" && v["kind"] == "position")
        .unwrap_or_else(|| panic!("{slack:?}"));
    assert_eq!(joint4["step"], 0);
    assert!(joint4["slack"].as_f64().unwrap() > 0.05);

    // README: "to 5.4e-6 rad starting outside a position limit (13 almost solved, none
    // handed over)": the same loop with every QP solved by Clarabel.
    let outside = |s: &mut Scenario| {
        s.offset = -0.8;
        s.duration = 0.5;
        s.tracker.relinearize_first = true;
    };
    let (ipm, si) = panda(outside);
    let (clarabel, _) = panda(|s| {
        outside(s);
        s.tracker.qp_solver = QpSolver::Clarabel;
        s.tracker.qp_formulation = QpFormulation::Sparse;
    });
    assert_eq!(si.qp_by_clarabel, 0, "the interior point handed steps over");
    assert_eq!(
        si.qp_status.get("almost_solved").copied().unwrap_or(0),
        13,
        "{:?}",
        si.qp_status
    );
    let worst = max_difference(&ipm, &clarabel);
    assert!(
        worst > 5.4e-6 / 1.2 && worst < 5.4e-6 * 1.2,
        "closed loops differ by {worst:e} rad, the README says 5.4e-6"
    );
}

#[test]
fn failed_solves_fall_back_and_never_fail_the_next_step() {
    let (log, summary) = panda(|s| {
        s.offset = 0.3;
        s.duration = 0.5;
        s.tracker.qp_max_iterations = 2;
    });
    assert!(
        summary
            .qp_status
            .get("max_iterations")
            .copied()
            .unwrap_or(0)
            > 0,
        "{:?}",
        summary.qp_status
    );
    assert!(summary.fallback_count > 0);
    assert!(
        summary.applied.contains_key("clamped_lqr") || summary.applied.contains_key("shifted_plan"),
        "{:?}",
        summary.applied
    );
    let robot = load(&RobotSpec::Named("panda".into()), &[]).unwrap();
    for u in &log.u {
        for (i, joint) in robot.model.joints.iter().enumerate() {
            assert!(
                u[i].is_finite() && u[i].abs() <= joint.limits.effort + 1e-9,
                "{} = {}",
                joint.name,
                u[i]
            );
        }
    }
    assert_eq!(log.u.len(), 100);
}

#[test]
fn cli_overrides_a_joint_limit() {
    let s = track_json(&[
        "--limit",
        "panda_joint1:effort=40",
        "--offset",
        "0.3",
        "--duration",
        "0.2",
    ]);
    assert!(s["max_torque_ratio"].as_f64().unwrap() <= 1.0 + 1e-9);
    let (ok, _, stderr) = recede(&[
        "track",
        "--robot",
        "panda",
        "--limit",
        "panda_joint9:effort=40",
    ]);
    assert!(!ok && stderr.contains("panda_joint9"), "{stderr}");
    let (ok, _, stderr) = recede(&[
        "track",
        "--robot",
        "panda",
        "--limit",
        "panda_joint1:torque=40",
    ]);
    assert!(
        !ok && stderr.contains("lower, upper, velocity or effort"),
        "{stderr}"
    );
}

#[test]
fn both_qp_solvers_run_the_same_saturating_closed_loop() {
    // README: "Against --qp-solver clarabel in the same scenario the joint trajectories agree
    // to 4.3e-6 rad in the saturating demo (6 of 600 steps almost solved, none handed over)";
    // "the box is active for the first 9 steps". As `recede track --offset 0.3` runs it.
    let saturating = |s: &mut Scenario| {
        s.offset = 0.3;
        s.tracker.relinearize_first = true;
    };
    let (ipm, si) = panda(saturating);
    let (clarabel, sc) = panda(|s| {
        saturating(s);
        s.tracker.qp_solver = QpSolver::Clarabel;
        s.tracker.qp_formulation = QpFormulation::Sparse;
    });
    assert_eq!(si.steps, 600);
    assert_eq!(sc.qp_by_clarabel, sc.steps);
    assert_eq!(si.qp_by_clarabel, 0, "the interior point handed steps over");
    assert_eq!(si.fallback_count, 0);
    assert_eq!(
        si.qp_status.get("almost_solved").copied().unwrap_or(0),
        6,
        "{:?}",
        si.qp_status
    );
    let active: Vec<usize> = ipm
        .reports
        .iter()
        .enumerate()
        .filter(|(_, r)| r.as_ref().is_some_and(|r| r.active > 0))
        .map(|(k, _)| k)
        .collect();
    assert_eq!(
        active,
        (0..9).collect::<Vec<_>>(),
        "steps with an active limit"
    );
    // README: one LQ solve per step at the median (no limit active), up to 18 LQ solves and
    // interior-point iterations while the box and a velocity limit hold.
    let iterations: Vec<u32> = ipm.reports.iter().flatten().map(|r| r.iterations).collect();
    assert_eq!(si.qp_iterations_median, 1);
    assert_eq!(
        iterations.iter().max(),
        Some(&18),
        "{:?}",
        &iterations[..12]
    );
    assert!(!si.limits_violated, "{:?}", si.violations);
    // Both stop at a relative gap of 1e-9 where a state limit holds, the interior point at
    // Clarabel's reduced tolerances where its last digits stall (6 steps); while the box is
    // saturated their inputs differ by up to ~0.1 N·m of 87, which moves the joints by the
    // README's 4.3e-6 rad.
    let worst = max_difference(&ipm, &clarabel);
    assert!(
        worst > 4.3e-6 / 1.2 && worst < 4.3e-6 * 1.2,
        "closed loops differ by {worst:e} rad, the README says 4.3e-6"
    );

    // `recede bench` times both in one run.
    let (ok, stdout, stderr) = recede(&[
        "bench",
        "--robot",
        "panda",
        "--constraints",
        "urdf",
        "--horizon",
        "10",
        "--duration",
        "0.05",
        "--json",
    ]);
    assert!(ok, "{stderr}");
    let out: Value = serde_json::from_str(&stdout).unwrap();
    let names: Vec<&str> = out["results"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["solver"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["qp (riccati ipm)", "qp (clarabel)"]);

    // From a saturating start it reports the steps with a limit active apart, and how far
    // the two closed loops are apart (Ts 5 ms: the box holds for the first 9 steps).
    let saturating = [
        "bench",
        "--robot",
        "panda",
        "--constraints",
        "urdf",
        "--ts",
        "0.005",
        "--offset",
        "0.3",
        "--duration",
        "0.1",
    ];
    let (ok, stdout, stderr) = recede(&saturating);
    assert!(ok, "{stderr}");
    for line in [
        "qp (riccati ipm) N = 20: 8 steps after the first with a limit active: median",
        "N = 20: the closed loops of qp (riccati ipm) and qp (clarabel) differ by",
    ] {
        assert!(stdout.contains(line), "{line:?} missing from\n{stdout}");
    }
    // Two identical runs pool their steps.
    let (ok, stdout, stderr) = recede(
        &[
            &saturating[..],
            &["--qp-solver", "ipm", "--runs", "2", "--json"],
        ]
        .concat(),
    );
    assert!(ok, "{stderr}");
    let out: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(out["results"][0]["runs"], 2);
    assert_eq!(out["results"][0]["active_steps"], 16);

    // The DDP peer's interpreter is checked before anything is timed.
    let (ok, _, stderr) = recede(&[
        "bench",
        "--robot",
        "panda",
        "--duration",
        "0.01",
        "--crocoddyl",
        "/nonexistent/python",
    ]);
    assert!(!ok && stderr.contains("/nonexistent/python"), "{stderr}");
}

/// `summary.json` records the QP solver by its `--qp-solver` name (`clarabel-condensed`
/// without the hyphen), the form Clarabel is given included, and `solver` says what solved.
#[test]
fn the_settings_record_the_qp_solver_by_name() {
    let mut s = Scenario::default_for(7);
    for (solver, formulation, key) in [
        (QpSolver::InteriorPoint, QpFormulation::Sparse, "ipm"),
        (QpSolver::Clarabel, QpFormulation::Sparse, "clarabel"),
        (
            QpSolver::Clarabel,
            QpFormulation::Condensed,
            "clarabelcondensed",
        ),
    ] {
        s.tracker.qp_solver = solver;
        s.tracker.qp_formulation = formulation;
        let json = serde_json::to_value(&s).unwrap();
        assert_eq!(json["qp_solver"], key);
        assert_eq!(json["solver"], s.tracker.qp_name());
        assert!(json.get("qp_formulation").is_none(), "{json}");
    }
    // Without limits the closed-form solver solved: no QP to name.
    s.tracker.constraints = recede::track::ConstraintMode::None;
    s.tracker.solver = recede::track::Solver::Riccati;
    let json = serde_json::to_value(&s).unwrap();
    assert_eq!(json["solver"], "riccati");
    assert!(json["qp_solver"].is_null(), "{json}");
}
