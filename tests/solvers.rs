//! Condensed and Riccati solvers on the default tracking scenario, and `recede bench`.
mod common;

use common::recede;
use recede::setup::{load, pinocchio, RobotSpec};
use recede::track::{reference_nominal, run_tracking, ConstraintMode, Scenario, Solver};

#[test]
fn default_panda_scenario_gives_the_same_trajectory_with_both_solvers() {
    let robot = load(&RobotSpec::Named("panda".into()), &[]).unwrap();
    let run = |solver: Solver, prefetch: bool| {
        let mut model = pinocchio(&robot).unwrap();
        let plant = model.with_mismatch(1.0, 0.0).unwrap();
        let mut scenario = Scenario::for_robot(&robot.model);
        scenario.tracker.solver = solver;
        scenario.tracker.prefetch = prefetch;
        scenario.tracker.constraints = ConstraintMode::None;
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
        .0
    };
    let (condensed, riccati) = (run(Solver::Condensed, false), run(Solver::Riccati, false));
    assert_eq!(condensed.q.len(), 600);
    assert_eq!(riccati.q.len(), 600);
    // Both solve the same strictly convex QP exactly: they differ by rounding only, step by
    // step. Measured 4.4e-16 rad (q) and 4.4e-14 relative to 1 + |u| (torques up to 50 N·m).
    for (k, (a, b)) in condensed.q.iter().zip(&riccati.q).enumerate() {
        let err = (a - b).amax();
        assert!(err < 1.3e-15, "step {k}: q differs by {err:e}");
    }
    for (k, (a, b)) in condensed.u.iter().zip(&riccati.u).enumerate() {
        let err = (a - b).amax() / (1.0 + a.amax());
        assert!(err < 1.3e-13, "step {k}: u differs by {err:e}");
    }
    // The prefetch thread computes the same stages with its own Pinocchio data: same bits.
    let prefetched = run(Solver::Riccati, true);
    assert_eq!(prefetched.q, riccati.q);
    assert_eq!(prefetched.u, riccati.u);
    // Every stage after the first window came from the thread: the step linearized nothing.
    assert!(prefetched.timing[1..]
        .iter()
        .all(|t| t.prefetch_linearize_us > 0.0
            && t.prefetch_zoh_us > 0.0
            && t.linearize_us == 0.0));
}

#[test]
fn cli_bench_reports_every_combination() {
    let (ok, stdout, stderr) = recede(&[
        "bench",
        "--robot",
        "planar_2link",
        "--horizon",
        "5,10",
        "--solver",
        "riccati,condensed",
        "--duration",
        "0.2",
        "--prefetch",
        "both",
        "--json",
    ]);
    assert!(ok, "{stderr}");
    let out: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(out["robot"], "planar_2link");
    let results = out["results"].as_array().unwrap();
    // Each solver without and with prefetch, per horizon.
    assert_eq!(results.len(), 8);
    for (i, r) in results.iter().enumerate() {
        let prefetch = i % 2 == 1;
        assert_eq!(r["prefetch"], prefetch, "{r}");
        // With prefetch the stages come from the thread, and the step linearizes nothing.
        let thread = r["prefetch_linearize_us"].as_f64().unwrap();
        let own = r["linearize_us"].as_f64().unwrap();
        assert_eq!((thread > 0.0, own > 0.0), (prefetch, !prefetch), "{r}");
    }
    for r in results {
        for key in ["median", "p99", "max"] {
            assert!(r["step_us"][key].as_f64().unwrap() > 0.0, "{r}");
        }
        for key in [
            "solver",
            "horizon",
            "linearize_us",
            "zoh_us",
            "build_us",
            "solve_us",
        ] {
            assert!(r.get(key).is_some(), "missing {key}: {r}");
        }
    }
    let (ok, _, stderr) = recede(&["bench", "--robot", "panda", "--solver", "newton"]);
    assert!(!ok && stderr.contains("newton"), "{stderr}");
}

#[test]
fn cli_bench_peer_runs_the_python_baseline_on_the_same_loop() {
    let (ok, stdout, stderr) = recede(&[
        "bench",
        "--robot",
        "planar_2link",
        "--horizon",
        "10",
        "--solver",
        "condensed",
        "--duration",
        "0.3",
        "--peer",
        "--peer-steps",
        "100",
        "--json",
    ]);
    assert!(ok, "{stderr}");
    let out: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let peer = &out["peer"][0];
    assert_eq!(peer["solver"], "python-condensed", "{peer}");
    assert_eq!(
        (peer["horizon"].as_u64(), peer["steps"].as_u64()),
        (Some(10), Some(100))
    );
    let peer_median = peer["step_us"]["median"].as_f64().unwrap();
    assert!(peer_median > 0.0);
    // The ratio is the peer's median over recede's condensed median at the same horizon
    // (how it is computed, not how fast either is); no Riccati run, so no ratio to it.
    let ours = out["results"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["solver"] == "condensed" && r["prefetch"] == false && r["horizon"] == 10)
        .expect("recede's condensed run")["step_us"]["median"]
        .as_f64()
        .unwrap();
    assert_eq!(
        peer["ratio_to_condensed"].as_f64(),
        Some(peer_median / ours),
        "{peer}"
    );
    assert!(peer["ratio_to_riccati"].is_null(), "{peer}");
    // The peer runs the same controller on the same plant: same closed loop up to rounding.
    // Measured 5.6e-17 rad; the peer's OpenBLAS picks its kernels by CPU, so a few ulps
    // of positions below 2 rad rather than this machine's bits.
    assert!(
        peer["max_trajectory_difference"].as_f64().unwrap() < 4.0 * f64::EPSILON,
        "{peer}"
    );
}
