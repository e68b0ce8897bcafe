//! The Pinocchio bridge against recede's own models: joint order for every registry robot,
//! the planar 2-link arm's closed form, the linearization along a Panda trajectory, and
//! `recede linearize` against Pinocchio's Python API and SciPy's `expm`.
mod common;

use common::{floats, python, recede};
use nalgebra::{DMatrix, DVector, SymmetricEigen};
use rand::{RngExt, SeedableRng};
use recede::robot::linearization::linearize_trajectory;
use recede::robot::simulate::rk4_step;
use recede::robot::{Dynamics, NominalTrajectory, PlanarTwoLink, Registry, Sinusoid};
use recede::setup::{load, pinocchio, RobotSpec};
use std::io::Write;
use std::process::{Command, Stdio};

/// Unit roundoff `2⁻⁵³`.
const U: f64 = f64::EPSILON / 2.0;

/// `κ₂(M)`, from its eigenvalues.
fn condition(m: &DMatrix<f64>) -> f64 {
    let eig = SymmetricEigen::new(m.clone()).eigenvalues;
    eig.max() / eig.min()
}

#[test]
fn urdf_rs_and_pinocchio_agree_on_joints_for_every_registry_robot() {
    let registry = Registry::builtin().unwrap();
    for entry in registry.robots() {
        let robot = load(&RobotSpec::Named(entry.name.clone()), &[])
            .unwrap_or_else(|e| panic!("{}: {e}", entry.name));
        let model = pinocchio(&robot).unwrap_or_else(|e| panic!("{}: {e}", entry.name));
        let ours: Vec<&str> = robot.model.joint_names();
        let theirs: Vec<&str> = model.joint_names().iter().map(String::as_str).collect();
        assert_eq!(ours, theirs, "{}", entry.name);
        let ours: Vec<_> = robot.model.joints.iter().map(|j| j.kind).collect();
        let theirs: Vec<_> = model.joints().iter().map(|j| j.kind).collect();
        assert_eq!(ours, theirs, "{}: joint kinds", entry.name);
        assert_eq!(robot.model.nq(), model.nq(), "{}", entry.name);
        assert_eq!(robot.model.dof(), model.nv(), "{}", entry.name);
    }
}

#[test]
fn planar_two_link_matches_its_closed_form() {
    let robot = load(&RobotSpec::Named("planar_2link".into()), &[]).unwrap();
    let mut bridge = pinocchio(&robot).unwrap();
    let mut closed = PlanarTwoLink::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    for _ in 0..50 {
        let mut draw =
            |scale: f64| DVector::from_fn(2, |_, _| scale * (2.0 * rng.random::<f64>() - 1.0));
        let (q, v, tau) = (draw(3.0), draw(4.0), draw(20.0));
        // The same formulas evaluated two ways (Pinocchio's spatial algebra, the closed
        // form): a few roundings of O(1) sums. Measured over the 50 states, relative to the
        // largest entry: M ≤ 3.8·u, g ≤ 3.8·u; C ≤ 1.7·u relative to max|M|·max|v| (its
        // entries cancel). Bounds: 3× those.
        let m = closed.mass_matrix(&q).unwrap();
        let err = (bridge.mass_matrix(&q).unwrap() - &m).amax() / m.amax();
        assert!(err <= 12.0 * U, "M differs by {err:e}");
        let c = closed.coriolis(&q, &v).unwrap();
        let err = (bridge.coriolis(&q, &v).unwrap() - c).amax() / (m.amax() * v.amax());
        assert!(err <= 5.0 * U, "C differs by {err:e}");
        let g = closed.gravity(&q).unwrap();
        let err = (bridge.gravity(&q).unwrap() - &g).amax() / g.amax();
        assert!(err <= 12.0 * U, "g differs by {err:e}");
        let (lb, lc) = (
            bridge.linearize(&q, &v, &tau).unwrap(),
            closed.linearize(&q, &v, &tau).unwrap(),
        );
        // Derivatives, M⁻¹ and q̈ pass through a solve with M (κ from 5 to 44 here): κ(M)·u
        // relative to the block (measured ≤ 3.5·κ·u): 8·κ·u.
        let tol = 8.0 * condition(&m) * U;
        for (what, ours, theirs) in [
            ("Ac", &lb.ac, &lc.ac),
            ("Bc", &lb.bc, &lc.bc),
            (
                "f",
                &DMatrix::from_column_slice(4, 1, lb.f.as_slice()),
                &DMatrix::from_column_slice(4, 1, lc.f.as_slice()),
            ),
        ] {
            let err = (ours - theirs).amax() / theirs.amax();
            assert!(err <= tol, "{what} differs by {err:e} > {tol:e}");
        }
    }
}

fn panda_nominal(
    dynamics: &dyn Dynamics,
    home: &DVector<f64>,
    ts: f64,
    duration: f64,
) -> NominalTrajectory {
    let n = home.len();
    let path = Sinusoid {
        center: home.clone(),
        amplitude: DVector::from_element(n, 0.3),
        frequency: DVector::from_fn(n, |i, _| 0.4 + 0.1 * i as f64),
    };
    NominalTrajectory::sample(dynamics, &path, ts, (duration / ts).round() as usize + 1).unwrap()
}

#[test]
fn panda_defect_shrinks_quadratically_with_ts() {
    let robot = load(&RobotSpec::Named("panda".into()), &[]).unwrap();
    let mut model = pinocchio(&robot).unwrap();
    let mut max_defect = |ts: f64| {
        let nominal = panda_nominal(&model, &robot.home, ts, 0.5);
        let lin = linearize_trajectory(&mut model, &nominal, 4).unwrap();
        lin.stages.iter().map(|s| s.d.amax()).fold(0.0, f64::max)
    };
    let (d1, d2, d3) = (max_defect(0.01), max_defect(0.005), max_defect(0.0025));
    // Held torque against a torque that moves linearly over the period: the velocity defect
    // is O(Ts²) (position O(Ts³)). Measured 6.2e-3 at Ts = 10 ms; halving Ts divides it by
    // 3.92, then 3.96 (4 up to O(Ts)): within 3× that deviation of 4.
    assert!(d1 < 1e-2, "{d1:e}");
    for ratio in [d1 / d2, d2 / d3] {
        assert!((ratio - 4.0).abs() <= 0.25, "{d1:e} {d2:e} {d3:e}");
    }
}

#[test]
fn panda_affine_model_predicts_the_nonlinear_step_to_second_order() {
    let robot = load(&RobotSpec::Named("panda".into()), &[]).unwrap();
    let mut model = pinocchio(&robot).unwrap();
    let ts = 0.005;
    let nominal = panda_nominal(&model, &robot.home, ts, 0.2);
    let lin = linearize_trajectory(&mut model, &nominal, 4).unwrap();
    let nv = 7;
    let dx_dir = DVector::from_fn(2 * nv, |i, _| ((i * 7 + 3) % 11) as f64 / 11.0 - 0.5);
    let du_dir = DVector::from_fn(nv, |i, _| ((i * 5 + 1) % 7) as f64 / 7.0 - 0.5);
    for k in [0, 17, 33] {
        let stage = &lin.stages[k];
        let mut error = |eps: f64| {
            let (dx, du) = (&dx_dir * eps, &du_dir * eps);
            let q = model
                .integrate(&nominal.q[k], &dx.rows(0, nv).into_owned())
                .unwrap();
            let v = &nominal.v[k] + dx.rows(nv, nv);
            let (q1, v1) = rk4_step(&mut model, &q, &v, &(&lin.tau[k] + &du), ts, 4).unwrap();
            let mut actual = DVector::zeros(2 * nv);
            actual
                .rows_mut(0, nv)
                .copy_from(&model.difference(&nominal.q[k + 1], &q1).unwrap());
            actual.rows_mut(nv, nv).copy_from(&(v1 - &nominal.v[k + 1]));
            actual - (&stage.a * &dx + &stage.b * &du + &stage.d)
        };
        // e(ε) = ε E₁ + O(ε²), E₁ the ZOH's O(Ts²) Jacobian error (see
        // crates/robot/tests/linearization.rs): remove it, the rest is second order.
        let first = error(1e-6) / 1e-6;
        let step_size = (&stage.a * &dx_dir).amax();
        // Measured 3.4e-4–6.9e-4 of the step at these stages: 3× the largest.
        assert!(
            first.amax() < 2e-3 * step_size,
            "stage {k}: first-order error {:e}",
            first.amax()
        );
        let mut remainder = |eps: f64| (error(eps) - &first * eps).amax();
        let (r1, r2, r3) = (remainder(2e-2), remainder(1e-2), remainder(5e-3));
        // Second order: halving ε divides the remainder by 4 up to O(ε) (measured within
        // 0.026 of 4); a first- or third-order remainder gives 2 or 8.
        for ratio in [r1 / r2, r2 / r3] {
            assert!(
                (ratio - 4.0).abs() <= 0.075,
                "stage {k}: {r1:e} {r2:e} {r3:e}"
            );
        }
    }
}

#[test]
fn cli_robots_lists_every_robot_with_its_dof() {
    let (ok, stdout, stderr) = recede(&["robots"]);
    assert!(ok, "{stderr}");
    for (name, dof) in [
        ("panda", 7),
        ("ur3", 6),
        ("ur5", 6),
        ("ur10", 6),
        ("z1", 6),
        ("xarm7", 7),
        ("kinova", 6),
        ("talos_arm", 6),
        ("double_pendulum", 2),
        ("joint_1dof", 1),
        ("planar_2link", 2),
    ] {
        let line = stdout
            .lines()
            .find(|l| l.split_whitespace().next() == Some(name))
            .unwrap_or_else(|| panic!("{name} missing:\n{stdout}"));
        assert_eq!(
            line.split_whitespace().nth(1),
            Some(dof.to_string().as_str()),
            "{line}"
        );
        assert!(line.contains(".urdf"), "{line}");
    }
    assert!(!stdout.contains("error:"), "{stdout}");
}

/// Pinocchio's Python API and SciPy, independent of the bridge and of recede's ZOH: for each
/// case `{urdf, theta, v, tau, ts}`, `q = pin.integrate(model, neutral, theta)`, then `M`
/// (`crba`, upper triangle mirrored), `C`, `g`, the ABA derivatives and `scipy.linalg.expm`
/// of the augmented matrix `[[Ac, Bc, c], [0, 0, 0]]·Ts`.
const PINOCCHIO_REFERENCE: &str = r#"
import json, sys
import numpy as np
import pinocchio as pin
from scipy.linalg import expm

def upper(m):
    return np.triu(m) + np.triu(m, 1).T

out = []
for case in json.load(sys.stdin):
    model = pin.buildModelFromUrdf(case["urdf"])
    data = model.createData()
    nv, nx = model.nv, 2 * model.nv
    q = pin.integrate(model, pin.neutral(model), np.array(case["theta"], dtype=float))
    v = np.array(case["v"], dtype=float)
    tau = np.array(case["tau"], dtype=float)
    m = upper(np.array(pin.crba(model, data, q)))
    c = np.array(pin.computeCoriolisMatrix(model, data, q, v))
    g = np.array(pin.computeGeneralizedGravity(model, data, q))
    ddq_dq, ddq_dv, minv = (np.array(x) for x in pin.computeABADerivatives(model, data, q, v, tau))
    ac = np.block([[np.zeros((nv, nv)), np.eye(nv)], [ddq_dq, ddq_dv]])
    bc = np.vstack([np.zeros((nv, nv)), upper(minv)])
    f = np.concatenate([v, np.array(data.ddq)])
    e = np.zeros((nx + nv + 1, nx + nv + 1))
    e[:nx, :nx], e[:nx, nx:nx + nv], e[:nx, -1] = ac, bc, f
    phi = expm(e * case["ts"])
    out.append({
        "joint_names": list(model.names)[1:],
        "M": m.tolist(), "C": c.tolist(), "g": g.tolist(),
        "Ac": ac.tolist(), "Bc": bc.tolist(), "c": f.tolist(),
        "A": phi[:nx, :nx].tolist(), "B": phi[:nx, nx:nx + nv].tolist(), "d": phi[:nx, -1].tolist(),
    })
print(json.dumps(out))
"#;

/// Runs [`PINOCCHIO_REFERENCE`] on `cases` with the project's Python.
fn pinocchio_reference(cases: &serde_json::Value) -> Vec<serde_json::Value> {
    let mut child = Command::new(python())
        .args(["-c", PINOCCHIO_REFERENCE])
        .env("OPENBLAS_NUM_THREADS", "1")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the Pinocchio reference");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(cases.to_string().as_bytes())
        .expect("write stdin");
    let out = child.wait_with_output().expect("wait for the reference");
    assert!(
        out.status.success(),
        "the Pinocchio reference failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice::<serde_json::Value>(&out.stdout)
        .expect("JSON")
        .as_array()
        .expect("one result per case")
        .clone()
}

/// A JSON matrix (array of rows) or vector (one column).
fn matrix(v: &serde_json::Value) -> DMatrix<f64> {
    let rows = v.as_array().expect("array");
    if rows.first().is_some_and(|r| r.is_array()) {
        let rows: Vec<Vec<f64>> = rows.iter().map(floats).collect();
        DMatrix::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
    } else {
        DMatrix::from_column_slice(rows.len(), 1, &floats(v))
    }
}

/// `max|ours − theirs| / max|theirs|` for the matrix or vector `key` of two JSON objects.
fn relative_difference(key: &str, ours: &serde_json::Value, theirs: &DMatrix<f64>) -> f64 {
    let ours = matrix(&ours[key]);
    assert_eq!(ours.shape(), theirs.shape(), "{key}");
    (&ours - theirs).amax() / theirs.amax()
}

#[test]
fn cli_linearize_matches_pinocchio_python_and_scipy_expm() {
    let planar_args = ["--q", "0.3,-0.2", "--v", "1,0", "--tau", "0,1"];
    let kinova_args = [
        "--q",
        "0.4,2.9,1.3,-0.7,2.0,1.1",
        "--v",
        "0.3,-0.2,0.1,0.5,-0.4,0.2",
        "--tau",
        "1,-2,0.5,0.3,-0.1,0.2",
        "--ts",
        "0.01",
    ];
    let mut outputs = Vec::new();
    let mut cases = Vec::new();
    for (robot, extra) in [
        ("kinova", &[][..]),
        ("planar_2link", &planar_args[..]),
        ("kinova", &kinova_args[..]),
    ] {
        let mut args = vec!["linearize", "--robot", robot, "--json"];
        args.extend_from_slice(extra);
        let (ok, stdout, stderr) = recede(&args);
        assert!(ok, "{robot}: {stderr}");
        let out: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        let loaded = load(&RobotSpec::Named(robot.into()), &[]).unwrap();
        assert!(
            loaded.model.locked.is_empty(),
            "the reference loads no locks"
        );
        cases.push(serde_json::json!({
            "urdf": loaded.urdf, "theta": out["q"], "v": out["v"], "tau": out["tau"], "ts": out["ts"],
        }));
        outputs.push((robot, out));
    }
    assert_eq!(
        outputs[0].1["q"],
        serde_json::json!([0.0, 2.9, 1.3, 0.0, 2.0, 0.0]),
        "kinova's home"
    );
    assert_eq!(outputs[0].1["ts"], 0.005);
    let reference = pinocchio_reference(&serde_json::Value::Array(cases));
    for ((robot, ours), theirs) in outputs.iter().zip(&reference) {
        assert_eq!(ours["joint_names"], theirs["joint_names"], "{robot}");
        // The same Pinocchio functions on the same bits: the native `integrate` from the
        // neutral configuration gives `pin.integrate`'s bits here, and JSON carries f64s
        // exactly (measured: equal).
        for key in ["M", "C", "g", "Ac", "Bc", "c"] {
            assert_eq!(matrix(&ours[key]), matrix(&theirs[key]), "{robot}: {key}");
        }
        // Two exponentials of the same augmented matrix (SciPy's scaled Padé, recede's
        // ZOH), each accurate to a few u relative to its entries: measured ≤ 4.7·u
        // relative to the largest entry: 3× that.
        for key in ["A", "B", "d"] {
            let err = relative_difference(key, ours, &matrix(&theirs[key]));
            assert!(err <= 14.0 * U, "{robot}: {key} differs by {err:e}");
        }
    }
    // The planar arm's continuous model also against its closed form.
    let (_, planar) = &outputs[1];
    let (q, v, tau) = (
        DVector::from_vec(floats(&planar["q"])),
        DVector::from_vec(floats(&planar["v"])),
        DVector::from_vec(floats(&planar["tau"])),
    );
    let mut closed = PlanarTwoLink::default();
    let lin = closed.linearize(&q, &v, &tau).unwrap();
    let m = closed.mass_matrix(&q).unwrap();
    // The bounds of `planar_two_link_matches_its_closed_form` (measured here: M 1.1·u,
    // g 2.2·u, C 0.4·u of max|M|·max|v|, Ac/Bc/c ≤ 0.09·κ·u).
    let err = relative_difference("M", planar, &m);
    assert!(err <= 12.0 * U, "M differs by {err:e}");
    let g = DMatrix::from_column_slice(2, 1, closed.gravity(&q).unwrap().as_slice());
    let err = relative_difference("g", planar, &g);
    assert!(err <= 12.0 * U, "g differs by {err:e}");
    let c = closed.coriolis(&q, &v).unwrap();
    let err = (matrix(&planar["C"]) - &c).amax() / (m.amax() * v.amax());
    assert!(err <= 5.0 * U, "C differs by {err:e}");
    let tol = 8.0 * condition(&m) * U;
    for (key, want) in [
        ("Ac", lin.ac.clone()),
        ("Bc", lin.bc.clone()),
        ("c", DMatrix::from_column_slice(4, 1, lin.f.as_slice())),
    ] {
        let err = relative_difference(key, planar, &want);
        assert!(err <= tol, "{key} differs by {err:e} > {tol:e}");
    }
}

#[test]
fn cli_linearize_rejects_bad_input_with_the_fix() {
    // The first line of stderr, whole: what is wrong and what to give instead.
    for (args, line) in [
        (
            vec!["linearize", "--robot", "panda", "--q", "0,0,0"],
            "error: --q takes one value per DOF: 7 values (panda_joint1, panda_joint2, \
             panda_joint3, panda_joint4, panda_joint5, panda_joint6, panda_joint7), got 3",
        ),
        (
            vec!["linearize", "--robot", "panda", "--v", "0,0,0,0,0,0,nan"],
            "error: invalid value '0,0,0,0,0,0,nan' for '--v <V>': `nan` is not finite",
        ),
        (
            vec!["linearize", "--urdf", "/nonexistent/arm.urdf"],
            "error: URDF file not found: /nonexistent/arm.urdf; check the path (relative \
             paths start at the current directory)",
        ),
        (
            vec!["linearize", "--robot", "panda", "--ts", "0"],
            "error: invalid value '0' for '--ts <TS>': 0 must be > 0",
        ),
    ] {
        let (ok, _, stderr) = recede(&args);
        assert!(!ok, "{args:?} should fail");
        assert_eq!(stderr.lines().next(), Some(line), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
    // A misspelt robot: the registry's names follow (the list grows with the registry).
    let (ok, _, stderr) = recede(&["linearize", "--robot", "pandaa"]);
    assert!(!ok);
    assert!(
        stderr.starts_with("error: unknown robot 'pandaa'; known robots: panda, ur3, ur5,"),
        "{stderr}"
    );
}

#[test]
fn cli_degenerate_limits_by_path_warn_with_joint_names() {
    let data = recede::setup::robot_data_dir().unwrap();
    let path = data.join("double_pendulum_description/urdf/double_pendulum.urdf");
    let (ok, _, stderr) = recede(&["linearize", "--urdf", path.to_str().unwrap()]);
    assert!(ok, "{stderr}");
    // One warning per joint, in joint order, each naming the fix.
    let warnings: Vec<&str> = stderr
        .lines()
        .filter(|l| l.starts_with("warning"))
        .collect();
    assert_eq!(warnings.len(), 2, "{stderr}");
    for (line, joint) in warnings.iter().zip(["joint1", "joint2"]) {
        assert!(
            line.starts_with(&format!(
                "warning: joint '{joint}': degenerate limits in the URDF"
            )) && line.contains("treated as unbounded; give real limits with a limit override"),
            "{line}"
        );
    }
}

/// `recede track --robot planar_2link` runs the closed-form model (no Python); Pinocchio on the
/// same URDF gives the same closed loop to roundoff.
#[test]
fn planar_closed_loop_is_the_same_with_the_closed_form_and_pinocchio() {
    use recede::setup::{dynamics, load, pinocchio, RobotDynamics, RobotSpec};
    use recede::track::{reference_nominal, run_tracking, ConstraintMode, Scenario};
    let robot = load(&RobotSpec::Named("planar_2link".into()), &[]).unwrap();
    let native = dynamics(&robot).unwrap();
    assert!(matches!(native, RobotDynamics::Planar(_)));
    let mut scenario = Scenario::for_robot(&robot.model);
    scenario.tracker.constraints = ConstraintMode::None;
    scenario.mismatch = 1.2;
    scenario.payload = 0.5;
    let run = |mut model: RobotDynamics| {
        let plant = model
            .with_mismatch(scenario.mismatch, scenario.payload)
            .unwrap();
        let nominal = reference_nominal(&robot.model, &mut model, &robot.home, &scenario).unwrap();
        run_tracking(
            &robot.model,
            "planar_2link",
            model,
            plant,
            nominal,
            &scenario,
            |_| {},
        )
        .unwrap()
        .0
    };
    let closed_form = run(native);
    let with_pinocchio = run(RobotDynamics::Pinocchio(Box::new(
        pinocchio(&robot).unwrap(),
    )));
    let mut worst_q: f64 = 0.0;
    let mut worst_u: f64 = 0.0;
    for k in 0..closed_form.t.len() {
        worst_q = worst_q.max((&closed_form.q[k] - &with_pinocchio.q[k]).amax());
        worst_u = worst_u.max((&closed_form.u[k] - &with_pinocchio.u[k]).amax());
    }
    // Two implementations of the same dynamics, with the plant's mass error and payload:
    // measured 1.1e-16 rad and 2.0e-12 N·m over 600 steps; the bounds are ~3× those.
    assert!(worst_q < 4e-16, "positions differ by {worst_q:e} rad");
    assert!(worst_u < 6e-12, "torques differ by {worst_u:e} N·m");
}
