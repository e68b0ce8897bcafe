//! `recede track --linearize nominal|rti|sqp` on the Panda (Pinocchio), in the scenarios
//! where the nominal's linearization is poor: a step in the reference, a large initial
//! offset, a push; and the default scenario, where it is right.
mod common;

use common::recede;
use serde_json::Value;

fn track(args: &[&str]) -> Value {
    let mut all = vec!["track", "--robot", "panda"];
    all.extend_from_slice(args);
    all.push("--json");
    let (ok, stdout, stderr) = recede(&all);
    assert!(ok, "recede {all:?} failed: {stderr}");
    serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

/// The closed-loop cost of each linearization, with every limit held.
fn costs(scenario: &[&str]) -> [f64; 3] {
    ["nominal", "rti", "sqp"].map(|mode| {
        let s = track(&[scenario, &["--duration", "1.5", "--linearize", mode]].concat());
        assert_eq!(
            s["limits_violated"], false,
            "{scenario:?} {mode}: {}",
            s["violations"]
        );
        assert_eq!(
            s["completed"], true,
            "{scenario:?} {mode}: {}",
            s["stopped"]
        );
        assert_eq!(s["settings"]["linearization"]["mode"], mode);
        if mode == "rti" {
            // One QP per step but the first (no plan to start from: it iterates).
            assert_eq!(s["sqp_iterations_median"], 1, "{scenario:?}");
        }
        s["closed_loop_cost"].as_f64().unwrap()
    })
}

/// RTI costs within 5 % of SQP and less than the nominal linearization. Measured (Ts 5 ms,
/// N 20, 1.5 s; nominal / RTI / SQP): step 0.5 rad 1.186699e5 / 1.185570e5 / 1.185577e5;
/// offset 0.5 rad 2.978043e5 / 2.951210e5 / 2.951207e5; push 1 N·m·s 2.694652e3 /
/// 2.694265e3 / 2.694265e3.
#[test]
fn rti_costs_what_sqp_costs_and_less_than_the_nominal_where_it_is_poor() {
    for scenario in [
        &["--reference", "step", "--amplitude", "0.5"][..],
        &["--offset", "0.5"][..],
        &["--push", "panda_joint2=1@0.5"][..],
    ] {
        let [nominal, rti, sqp] = costs(scenario);
        // Not `sqp ≤ rti`: each step's plan is optimal over its horizon, the closed loop
        // need not be (on the step RTI's is 6e-6 lower).
        assert!(rti <= 1.05 * sqp, "{scenario:?}: rti {rti:e}, sqp {sqp:e}");
        assert!(
            rti < nominal,
            "{scenario:?}: rti {rti:e}, nominal {nominal:e}"
        );
    }
}

/// On the default scenario RTI tracks as well as the nominal (≤ 1.1×): measured 8.9e-6 rad
/// against 9.6e-6 rad (2 s runs).
#[test]
fn rti_tracks_the_default_scenario_as_well_as_the_nominal() {
    let nominal = track(&["--duration", "2"]);
    let rti = track(&["--duration", "2", "--linearize", "rti"]);
    let error = |s: &Value| s["max_tracking_error_rad"].as_f64().unwrap();
    assert!(
        error(&rti) <= 1.1 * error(&nominal),
        "rti {:e} rad, nominal {:e} rad",
        error(&rti),
        error(&nominal)
    );
    assert!(error(&rti) < 1e-5, "{:e}", error(&rti));
}

/// Settings and pushes that cannot work are refused by flag.
#[test]
fn bad_linearization_settings_and_pushes_are_refused() {
    for (args, expected) in [
        (
            &["--linearize", "sqp", "--sqp-iterations", "0"][..],
            "--sqp-iterations",
        ),
        (&["--linearize", "rti", "--open-loop"][..], "--linearize"),
        (
            &["--push", "no_such_joint=1@0.5"][..],
            "no joint `no_such_joint`",
        ),
        (&["--push", "panda_joint2=1@9"][..], "the time in [0, 1) s"),
        (&["--push", "panda_joint2=1"][..], "JOINT=N·m·s@SECONDS"),
        (&["--push", "panda_joint2=x@1"][..], "is not a number"),
    ] {
        let mut all = vec!["track", "--robot", "panda", "--duration", "1"];
        all.extend_from_slice(args);
        let (ok, _, stderr) = recede(&all);
        assert!(!ok && stderr.contains(expected), "{args:?}: {stderr}");
    }
}

/// The converged SQP against Crocoddyl's converged FDDP on the same problem: step 0 from
/// 0.5 rad off the reference, nodes that are one RK4 step of ABA each (`--plan-defect rk4
/// --substeps 1`: the stage is the RK4 map with its exact derivatives) and the cost at the
/// nodes. Measured: costs 2.9e-16 apart (relative), inputs 3.2e-11 N·m. With the default
/// exponential Euler stages the same comparison gives 5.5e-6 (another discretization, and
/// the Jacobians of the linearized flow). Needs the peer's venv (`make crocoddyl-venv`,
/// which `make test` runs first).
#[test]
fn sqp_converges_to_crocoddyls_fddp_solution_on_the_same_problem() {
    let python =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv-crocoddyl/bin/python");
    if !python.is_file() {
        eprintln!(
            "skipped: {} is missing; `make crocoddyl-venv` (run by `make test`) creates it",
            python.display()
        );
        return;
    }
    let python = python.to_string_lossy().into_owned();
    let (ok, stdout, stderr) = recede(&[
        "bench",
        "--robot",
        "panda",
        "--ts",
        "0.005",
        "--horizon",
        "20",
        "--solver",
        "riccati",
        "--linearize",
        "sqp",
        "--plan-defect",
        "rk4",
        "--substeps",
        "1",
        "--offset",
        "0.5",
        "--duration",
        "0.02",
        "--crocoddyl",
        &python,
        "--json",
    ]);
    assert!(ok, "{stderr}");
    let out: Value = serde_json::from_str(&stdout).unwrap();
    let c = &out["converged"][0];
    assert_eq!(c["fddp_converged"], true, "{c}");
    let relative = c["relative_difference"].as_f64().unwrap();
    let inputs = c["max_input_difference"].as_f64().unwrap();
    // The same problem: the costs differ by the rounding of their sums, the inputs by what
    // the two iterative solvers leave at their tolerances.
    assert!(relative <= 1e-12, "{c}");
    assert!(inputs <= 1e-9, "{c}");
}
