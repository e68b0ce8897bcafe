//! The Pinocchio bridge against recede's own models: joint order for every registry robot,
//! the planar 2-link arm's closed form, and the linearization along a Panda trajectory.
mod common;

use common::recede;
use nalgebra::DVector;
use rand::{RngExt, SeedableRng};
use recede::robot::linearization::linearize_trajectory;
use recede::robot::simulate::rk4_step;
use recede::robot::{Dynamics, NominalTrajectory, PlanarTwoLink, Registry, Sinusoid};
use recede::setup::{load, pinocchio, RobotSpec};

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
        // Same formulas evaluated two ways: agreement to rounding, 1e-12 on O(10) quantities.
        let tol = 1e-12;
        assert!((bridge.mass_matrix(&q).unwrap() - closed.mass_matrix(&q).unwrap()).amax() < tol);
        assert!((bridge.coriolis(&q, &v).unwrap() - closed.coriolis(&q, &v).unwrap()).amax() < tol);
        assert!((bridge.gravity(&q).unwrap() - closed.gravity(&q).unwrap()).amax() < tol * 30.0);
        let (lb, lc) = (
            bridge.linearize(&q, &v, &tau).unwrap(),
            closed.linearize(&q, &v, &tau).unwrap(),
        );
        // Derivatives pass through M⁻¹ (condition number ~50 here): 1e-10.
        assert!(
            (&lb.ac - &lc.ac).amax() < 1e-10,
            "Ac differs by {}",
            (&lb.ac - &lc.ac).amax()
        );
        assert!((&lb.bc - &lc.bc).amax() < 1e-12);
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
fn panda_defect_shrinks_at_least_quadratically() {
    let robot = load(&RobotSpec::Named("panda".into()), &[]).unwrap();
    let mut model = pinocchio(&robot).unwrap();
    let mut max_defect = |ts: f64| {
        let nominal = panda_nominal(&model, &robot.home, ts, 0.5);
        let lin = linearize_trajectory(&mut model, &nominal, 4).unwrap();
        lin.stages.iter().map(|s| s.d.amax()).fold(0.0, f64::max)
    };
    let (d1, d2, d3) = (max_defect(0.01), max_defect(0.005), max_defect(0.0025));
    assert!(d1 < 1e-2, "{d1:e}");
    assert!(d1 / d2 > 3.5 && d2 / d3 > 3.5, "{d1:e} {d2:e} {d3:e}");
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
        assert!(
            first.amax() < 1e-2 * step_size,
            "stage {k}: first-order error {:e}",
            first.amax()
        );
        let mut remainder = |eps: f64| (error(eps) - &first * eps).amax();
        let (r1, r2, r3) = (remainder(2e-2), remainder(1e-2), remainder(5e-3));
        assert!(
            r1 / r2 > 3.0 && r2 / r3 > 3.0,
            "stage {k}: {r1:e} {r2:e} {r3:e}"
        );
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

#[test]
fn cli_linearize_prints_the_matrices() {
    let (ok, stdout, stderr) = recede(&["linearize", "--robot", "kinova", "--json"]);
    assert!(ok, "{stderr}");
    let out: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    for key in ["joint_names", "M", "C", "g", "Ac", "Bc", "c", "A", "B"] {
        assert!(out.get(key).is_some(), "missing {key}");
    }
    assert_eq!(out["A"].as_array().unwrap().len(), 12);
    assert_eq!(out["Bc"][0].as_array().unwrap().len(), 6);
    // Discrete A of a mechanical system over 5 ms: close to [[I, Ts I], [0, I]].
    assert!((out["A"][0][6].as_f64().unwrap() - 0.005).abs() < 1e-4);

    let (ok, stdout, _) = recede(&[
        "linearize",
        "--robot",
        "planar_2link",
        "--q",
        "0.3,-0.2",
        "--v",
        "1,0",
        "--tau",
        "0,1",
        "--json",
    ]);
    assert!(ok);
    let out: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let mut closed = PlanarTwoLink::default();
    let m = closed
        .mass_matrix(&DVector::from_vec(vec![0.3, -0.2]))
        .unwrap();
    assert!((out["M"][0][1].as_f64().unwrap() - m[(0, 1)]).abs() < 1e-12);
}

#[test]
fn cli_linearize_rejects_bad_input() {
    for (args, needle) in [
        (
            vec!["linearize", "--robot", "panda", "--q", "0,0,0"],
            "one value per DOF",
        ),
        (
            vec!["linearize", "--robot", "panda", "--v", "0,0,0,0,0,0,nan"],
            "not finite",
        ),
        (vec!["linearize", "--robot", "pandaa"], "panda"),
        (
            vec!["linearize", "--urdf", "/nonexistent/arm.urdf"],
            "/nonexistent/arm.urdf",
        ),
        (vec!["linearize", "--robot", "panda", "--ts", "0"], "> 0"),
    ] {
        let (ok, _, stderr) = recede(&args);
        assert!(!ok, "{args:?} should fail");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
}

#[test]
fn cli_degenerate_limits_by_path_warn_with_joint_names() {
    let data = recede::setup::robot_data_dir().unwrap();
    let path = data.join("double_pendulum_description/urdf/double_pendulum.urdf");
    let (ok, _, stderr) = recede(&["linearize", "--urdf", path.to_str().unwrap()]);
    assert!(ok, "{stderr}");
    assert!(
        stderr.contains("warning") && stderr.contains("joint1") && stderr.contains("joint2"),
        "{stderr}"
    );
}
