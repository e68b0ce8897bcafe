//! The effects of the simulated plant that the controller does not model: joint damping,
//! Coulomb friction, encoder quantization and noise, input delay and torque bias, checked
//! against closed-form balances and hand-stepped plants, and their flags on `recede track`.
mod common;

use common::{recede, track_refuses};
use nalgebra::DVector;
use recede::track::{quantize, TrackLog, TrackSummary, TrackedPlant};
use recede_mpc::receding::Plant;
use recede_robot::simulate::{JointFriction, JointValues, COULOMB_VELOCITY_SCALE};
use recede_robot::{Dynamics, LessonJoint, PlanarTwoLink};
use recede_track::RobotPlant;

/// Total energy of the planar arm: `½ vᵀ M(q) v + V(q)` with the potential whose gradient is
/// the arm's `g(q)` (`V = −g ((m₁ lc₁ + m₂ l₁) sin q₁ + m₂ lc₂ sin(q₁ + q₂))`).
fn planar_energy(arm: &mut PlanarTwoLink, q: &DVector<f64>, v: &DVector<f64>) -> f64 {
    let m = arm.mass_matrix(q).unwrap();
    let kinetic = 0.5 * v.dot(&(&m * v));
    let potential = -arm.gravity
        * ((arm.m1 * arm.lc1 + arm.m2 * arm.l1) * q[0].sin()
            + arm.m2 * arm.lc2 * (q[0] + q[1]).sin());
    kinetic + potential
}

#[test]
fn the_planar_potential_is_the_gravity_of_the_model() {
    // The energy below is only a check if V is the potential of the backend's g(q).
    let mut arm = PlanarTwoLink::default();
    let q = DVector::from_vec(vec![0.4, -0.7]);
    let z = DVector::zeros(2);
    let g = arm.gravity(&q).unwrap();
    let eps = 1e-6;
    for i in 0..2 {
        let mut qp = q.clone();
        let mut qm = q.clone();
        qp[i] += eps;
        qm[i] -= eps;
        let dv =
            (planar_energy(&mut arm, &qp, &z) - planar_energy(&mut arm, &qm, &z)) / (2.0 * eps);
        assert!((dv - g[i]).abs() < 1e-8, "∂V/∂q{i} = {dv}, g = {}", g[i]);
    }
}

#[test]
fn damping_dissipates_the_energy_of_a_free_swing_as_b_v_squared() {
    // dE/dt = vᵀ τ_f = −b |v|²: E(T) − E(0) = −∫ b |v|² dt.
    let b = 0.5;
    let (ts, periods) = (1e-3, 500);
    let mut arm = PlanarTwoLink::default();
    let q0 = DVector::from_vec(vec![0.3, -0.2]);
    let v0 = DVector::zeros(2);
    let e0 = planar_energy(&mut arm, &q0, &v0);
    let mut plant = RobotPlant::new(arm, q0, v0, ts, 10).unwrap();
    plant.friction = vec![
        JointFriction {
            damping: b,
            coulomb: 0.0,
        };
        2
    ];
    let u = DVector::zeros(2);
    let mut power = vec![b * plant.v.norm_squared()];
    for _ in 0..periods {
        plant.step(&u).unwrap();
        power.push(b * plant.v.norm_squared());
    }
    // Simpson's rule over the periods (error ~ ts⁴, far below the tolerance).
    let dissipated = (ts / 3.0)
        * power
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let w = if k == 0 || k == periods {
                    1.0
                } else if k % 2 == 1 {
                    4.0
                } else {
                    2.0
                };
                w * p
            })
            .sum::<f64>();
    let (q, v) = (plant.q.clone(), plant.v.clone());
    let e1 = planar_energy(&mut plant.dynamics, &q, &v);
    assert!(dissipated > 0.1, "the swing dissipates {dissipated} J");
    let balance = (e1 - e0) + dissipated;
    // Measured: 1.334 J dissipated, residual 1.9e-12 J (RK4 at h = 0.1 ms and roundoff).
    assert!(
        balance.abs() < 6e-12,
        "E(T) − E(0) = {:.12e} J, −∫ b v² dt = {:.12e} J (residual {balance:.3e})",
        e1 - e0,
        -dissipated
    );
    // Without damping the same swing keeps its energy (the check is not vacuous).
    let mut free = RobotPlant::new(PlanarTwoLink::default(), q.clone(), v.clone(), ts, 10).unwrap();
    let e_start = planar_energy(&mut free.dynamics, &q, &v);
    for _ in 0..periods {
        free.step(&u).unwrap();
    }
    let (qf, vf) = (free.q.clone(), free.v.clone());
    let e_end = planar_energy(&mut free.dynamics, &qf, &vf);
    assert!(
        (e_end - e_start).abs() < 6e-12,
        "free swing: energy drifts by {:.3e} J",
        e_end - e_start
    );
}

/// The lesson joint (a double integrator of inertia 1) under a constant torque `tau` against
/// Coulomb friction 1 N·m, for 1 s from rest: `(q, v)`.
fn lesson_joint_under(tau: f64) -> (f64, f64) {
    let joint = LessonJoint::new(1.0).unwrap();
    let z = DVector::zeros(1);
    // h = 0.5 ms: h f_c / (v_s J) = 0.5, inside RK4's stability region at v ≈ 0.
    let mut plant = RobotPlant::new(joint, z.clone(), z, 0.01, 20).unwrap();
    plant.friction = vec![JointFriction {
        damping: 0.0,
        coulomb: 1.0,
    }];
    let u = DVector::from_element(1, tau);
    for _ in 0..100 {
        plant.step(&u).unwrap();
    }
    (plant.q[0], plant.v[0])
}

#[test]
fn coulomb_friction_holds_the_joint_below_f_c_and_lets_it_move_above() {
    // Below f_c: the smooth model creeps at v = v_s atanh(τ / f_c) (0.55 mrad/s here).
    let (q, v) = lesson_joint_under(0.5);
    let creep = COULOMB_VELOCITY_SCALE * 0.5f64.atanh();
    // Measured: v equals the creep to the last bit after 1 s; q = 5.5e-4 rad (creep × 1 s).
    assert!((v - creep).abs() < 1e-12, "v = {v}, creep {creep}");
    assert!(q.abs() < 1e-3, "q = {q} rad after 1 s under 0.5 N·m");
    // Above f_c: accelerates at (τ − f_c) / J = 1 rad/s² once |v| ≫ v_s (measured: v − 1 and
    // q − 0.5 are 4.6e-4, the head start while |v| is still below a few v_s).
    let (q, v) = lesson_joint_under(2.0);
    assert!(
        (v - 1.0).abs() < 1e-3,
        "v = {v} rad/s after 1 s under 2 N·m"
    );
    assert!((q - 0.5).abs() < 1e-2, "q = {q} rad after 1 s under 2 N·m");
    // The same torque the other way round moves it the other way.
    let (q_neg, v_neg) = lesson_joint_under(-2.0);
    assert!((q_neg + q).abs() < 1e-12 && (v_neg + v).abs() < 1e-12);
}

#[test]
fn the_encoder_quantizes_the_measured_positions_only() {
    let arm = PlanarTwoLink::default();
    let q = DVector::from_vec(vec![0.123456, -0.987654]);
    let v = DVector::from_vec(vec![0.3, -0.1]);
    let plant = RobotPlant::new(arm, q.clone(), v.clone(), 0.005, 4).unwrap();
    let mut tracked = TrackedPlant::new(plant, 0.0, 0.0, 1);
    let r = 1e-3;
    tracked.encoder_resolution = r;
    let mut x = DVector::zeros(4);
    tracked.measure(&mut x).unwrap();
    for i in 0..2 {
        assert_eq!(x[i], (q[i] / r).round() * r);
        assert_eq!(x[i], quantize(q[i], r));
        assert!((x[i] - q[i]).abs() <= 0.5 * r);
        assert_eq!(x[2 + i], v[i], "velocities are not quantized");
    }
    assert_eq!(x[0], 123.0 * r);
    assert_eq!(x[1], -988.0 * r);
    // The plant keeps its true state.
    assert_eq!(tracked.plant.q, q);
    // Resolution 0: the exact state.
    tracked.encoder_resolution = 0.0;
    tracked.measure(&mut x).unwrap();
    assert_eq!(x.rows(0, 2), q.rows(0, 2));
    assert_eq!(quantize(0.123, 0.0), 0.123);
}

fn track_fails(flag: &str, value: &str, expected: &str) {
    track_fails_naming(flag, value, flag, expected);
}

fn track_fails_naming(flag: &str, value: &str, named: &str, expected: &str) {
    track_refuses(&[flag, value], named, expected);
}

#[test]
fn every_plant_flag_names_itself_and_its_bound() {
    for flag in [
        "--damping",
        "--friction",
        "--armature",
        "--encoder-resolution",
    ] {
        track_fails(flag, "-1", "must be >= 0");
        track_fails(flag, "nan", "");
        track_fails(flag, "inf", "");
        track_fails(flag, "1e300", "is more than");
    }
    track_fails("--encoder-noise", "-1", "must be >= 0");
    track_fails("--encoder-noise", "nan", "");
    track_fails("--encoder-noise", "inf", "");
    track_fails("--encoder-noise", "20", "20 rad is more than 10 rad");
    // --disturbance is an alias of --bias: the errors name --bias (and the alias where
    // the message is recede's own).
    for flag in ["--bias", "--disturbance"] {
        track_fails_naming(flag, "nan", "--bias", "not finite");
        track_fails_naming(flag, "inf", "--bias", "not finite");
        track_fails(flag, "2e6", "2e6 N·m is more than 1e6 N·m");
        track_fails(flag, "-2e6", "2e6 N·m is more than 1e6 N·m");
    }
    // A flag, not an option with a value.
    track_fails_naming("--delay", "1", "unexpected argument '1'", "");
    track_fails(
        "--damping",
        "2e4",
        "20000 N·m·s/rad is more than 10000 N·m·s/rad",
    );
    track_fails("--friction", "2e6", "N·m is more than");
    track_fails("--armature", "2e4", "kg·m² is more than");
    track_fails("--encoder-resolution", "2", "2 rad is more than 1 rad");
    // One value per joint: as many as the robot has joints, each one checked.
    for flag in [
        "--damping",
        "--friction",
        "--armature",
        "--bias",
        "--model-armature",
    ] {
        track_fails(flag, "0.1,0.2,0.3", "3 values for a robot with 2 joints");
        track_fails(flag, "0.1,abc", "`abc` is not a number");
    }
    for flag in ["--damping", "--friction", "--armature", "--model-damping"] {
        track_fails(flag, "0.1,-1", "-1 must be >= 0");
    }
    track_fails("--bias", "1,inf", "not finite");
    track_fails_naming(
        "--model-friction",
        "1,2,3",
        "--model-damping, --model-friction",
        "3 values for a robot with 2 joints",
    );
    track_fails("--armature", "0.1,2e4", "kg·m² is more than");
}

/// The xArm7's lightest joint (1.4e-4 kg·m² at home) under 1 N·m·s/rad decays at 7e3 1/s:
/// 4 RK4 substeps of 5 ms blew up at the first step; the plant takes the substeps it needs,
/// and the run is the one 200 substeps give.
#[test]
fn damping_on_a_light_joint_is_simulated_stably() {
    let run = |substeps: &str| -> f64 {
        let (ok, stdout, stderr) = recede(&[
            "track",
            "--robot",
            "xarm7",
            "--duration",
            "0.3",
            "--settle-time",
            "0",
            "--damping",
            "1",
            "--substeps",
            substeps,
            "--json",
        ]);
        assert!(ok, "{stderr}");
        let summary: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        assert_eq!(summary["completed"], true, "{stdout}");
        summary["max_tracking_error_rad"].as_f64().unwrap()
    };
    let (asked, fine) = (run("4"), run("200"));
    // Measured 0.1739 rad both, 6.9e-10 relative apart (RK4's error at the larger step).
    assert!(((asked - fine) / fine).abs() < 1e-8, "{asked} vs {fine}");
}

/// `urdf` takes each joint's `<dynamics>` from the URDF: the xArm7's gives damping 10, 10, 5,
/// 5, 5, 2, 2 N·m·s/rad and friction 1 N·m. In the plant alone it is a large unmodeled
/// friction; known to the model as well, it is compensated.
#[test]
fn urdf_dynamics_become_the_plants_or_the_models_joint_friction() {
    let run = |flags: &[&str]| -> serde_json::Value {
        let mut args = vec![
            "track",
            "--robot",
            "xarm7",
            "--duration",
            "0.6",
            "--settle-time",
            "0.3",
            "--json",
        ];
        args.extend_from_slice(flags);
        let (ok, stdout, stderr) = recede(&args);
        assert!(ok, "{args:?}: {stderr}");
        serde_json::from_str(&stdout).unwrap()
    };
    let urdf = serde_json::json!([10.0, 10.0, 5.0, 5.0, 5.0, 2.0, 2.0]);
    let unknown = run(&["--damping", "urdf", "--friction", "urdf"]);
    let known = run(&["--model-damping", "urdf", "--model-friction", "urdf"]);
    assert_eq!(unknown["settings"]["damping"], urdf);
    assert_eq!(unknown["settings"]["friction"], 1.0);
    assert_eq!(known["settings"]["model_damping"], urdf);
    assert_eq!(known["settings"]["model_friction"], 1.0);
    assert_eq!(known["settings"]["damping"], 0.0);
    let max_error = |s: &serde_json::Value| s["max_tracking_error_rad"].as_f64().unwrap();
    let (e_unknown, e_known) = (max_error(&unknown), max_error(&known));
    // Measured 0.232 and 4.9e-4 rad.
    assert!(e_known < 1e-2 * e_unknown, "{e_known:e} vs {e_unknown:e}");
    // A URDF without <dynamics> gives zeros; `urdf` is no number for the rotor inertia.
    let (ok, stdout, _) = recede(&[
        "track",
        "--robot",
        "planar_2link",
        "--duration",
        "0.05",
        "--damping",
        "urdf",
        "--json",
    ]);
    assert!(ok);
    let planar: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(planar["settings"]["damping"], 0.0);
    track_fails("--armature", "urdf", "`urdf` is not a number");
}

#[test]
fn plant_effects_take_one_value_per_joint() {
    let dir = std::env::temp_dir().join(format!("recede-per-joint-{}", std::process::id()));
    let out = dir.to_str().unwrap();
    let (ok, stdout, stderr) = recede(&[
        "track",
        "--robot",
        "planar_2link",
        "--duration",
        "0.3",
        "--damping",
        "0.2,0",
        "--armature",
        "0,0.05",
        "--model-friction",
        "0.1,0",
        "--out",
        out,
    ]);
    assert!(ok, "{stderr}");
    assert!(
        stdout.contains("damping 0.2,0 N·m·s/rad, armature 0,0.05 kg·m²")
            && stdout.contains("model friction 0.1,0 N·m"),
        "{stdout}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let settings = &summary["settings"];
    assert_eq!(settings["damping"], serde_json::json!([0.2, 0.0]));
    assert_eq!(settings["armature"], serde_json::json!([0.0, 0.05]));
    assert_eq!(settings["model_friction"], serde_json::json!([0.1, 0.0]));
    assert_eq!(settings["friction"], serde_json::json!(0.0));
    let scenario = std::fs::read_to_string(dir.join("scenario.toml")).unwrap();
    for line in [
        "damping = [0.2, 0.0]",
        "model-friction = [0.1, 0.0]",
        "friction = 0.0",
    ] {
        assert!(
            scenario.lines().any(|l| l == line),
            "no `{line}` in\n{scenario}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn planar_arm_tracks_with_the_plant_effects_and_says_so() {
    let (ok, stdout, stderr) = recede(&[
        "track",
        "--robot",
        "planar_2link",
        "--duration",
        "1.5",
        "--damping",
        "0.2",
        "--friction",
        "0.1",
        "--encoder-resolution",
        "1e-4",
        "--json",
    ]);
    assert!(ok, "{stderr}");
    let s: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(s["completed"], true, "{}", s["stopped"]);
    let settings = &s["settings"];
    assert_eq!(settings["damping"], 0.2, "{settings}");
    assert_eq!(settings["friction"], 0.1);
    assert_eq!(settings["encoder_resolution"], 1e-4);
    let e = s["max_tracking_error_rad"].as_f64().unwrap();
    // Measured: 6.0e-4 rad (3.0e-6 on the exact plant); deterministic, held to ±20 %.
    assert!(
        (6.0e-4 / 1.2..=6.0e-4 * 1.2).contains(&e),
        "max error {e} rad"
    );
}

/// `(M(q) + diag(I_a))⁻¹ (τ − RNEA(q, v, 0))` from the dynamics without armature.
fn armature_reference(
    plain: &mut dyn Dynamics,
    armature: &[f64],
    q: &DVector<f64>,
    v: &DVector<f64>,
    tau: &DVector<f64>,
) -> DVector<f64> {
    let nv = plain.nv();
    let m = plain.mass_matrix(q).unwrap()
        + nalgebra::DMatrix::from_diagonal(&DVector::from_column_slice(armature));
    let bias = plain.rnea(q, v, &DVector::zeros(nv)).unwrap();
    m.lu().solve(&(tau - bias)).unwrap()
}

fn relative(a: &DVector<f64>, b: &DVector<f64>) -> f64 {
    (a - b).amax() / b.amax()
}

#[test]
fn pinocchio_armature_adds_to_the_diagonal_of_the_mass_matrix() {
    use rand::{RngExt, SeedableRng};
    use recede::setup::{load, pinocchio, RobotSpec};
    let robot = load(&RobotSpec::Named("panda".into()), &[]).unwrap();
    let mut plain = pinocchio(&robot).unwrap();
    let nv = plain.nv();
    // A different rotor inertia on every joint, as real drives have.
    let armature: Vec<f64> = (0..nv).map(|j| 0.02 + 0.03 * j as f64).collect();
    let mut heavy = plain.with_armature(&armature).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut random = |scale: f64| {
        DVector::from_iterator(
            nv,
            (0..nv).map(|_| scale * (2.0 * rng.random::<f64>() - 1.0)),
        )
    };
    let mut worst: f64 = 0.0;
    for _ in 0..5 {
        let q = &robot.home + random(0.5);
        let (v, tau) = (random(1.0), random(10.0));
        let ours = heavy.aba(&q, &v, &tau).unwrap();
        let reference = armature_reference(&mut plain, &armature, &q, &v, &tau);
        worst = worst.max(relative(&ours, &reference));
        // The armature changes the motion (the check is not vacuous).
        let without = plain.aba(&q, &v, &tau).unwrap();
        assert!(relative(&without, &reference) > 1e-3);
    }
    // Measured: 1.9e-15 (Pinocchio's ABA against an LU solve, to rounding).
    assert!(worst < 1e-14, "relative difference {worst:.3e}");
    // Zero armature: the model as loaded.
    let mut same = plain.with_armature(&vec![0.0; nv]).unwrap();
    let (q, v, tau) = (robot.home.clone(), random(1.0), random(10.0));
    assert_eq!(
        same.aba(&q, &v, &tau).unwrap(),
        plain.aba(&q, &v, &tau).unwrap()
    );
    let mut bad = vec![0.0; nv];
    for value in [-1.0, f64::NAN] {
        bad[nv - 1] = value;
        assert!(plain.with_armature(&bad).is_err());
    }
    // One value per joint, no more and no fewer.
    assert!(plain.with_armature(&vec![0.1; nv + 1]).is_err());
}

#[test]
fn native_armature_adds_to_the_diagonal_of_the_mass_matrix() {
    use recede::setup::RobotDynamics;
    let armature = [0.25, 0.05];
    let q = DVector::from_vec(vec![0.3, -0.8]);
    let v = DVector::from_vec(vec![0.7, -1.2]);
    let tau = DVector::from_vec(vec![3.0, -1.0]);
    let planar = RobotDynamics::Planar(PlanarTwoLink::default());
    let per_joint = JointValues::Each(armature.to_vec());
    let RobotDynamics::Planar(mut heavy) = planar.with_armature(&per_joint).unwrap() else {
        panic!("the planar arm stays the planar arm");
    };
    let reference = armature_reference(&mut PlanarTwoLink::default(), &armature, &q, &v, &tau);
    let ours = heavy.aba(&q, &v, &tau).unwrap();
    assert!(relative(&ours, &reference) < 1e-14, "{ours} vs {reference}");

    let joint = RobotDynamics::Joint(LessonJoint::new(2.0).unwrap());
    let RobotDynamics::Joint(mut heavy) = joint.with_armature(&armature[0].into()).unwrap() else {
        panic!("the lesson joint stays the lesson joint");
    };
    let (q1, v1, t1) = (
        DVector::from_element(1, 0.1),
        DVector::from_element(1, 0.2),
        DVector::from_element(1, 1.5),
    );
    let reference = armature_reference(
        &mut LessonJoint::new(2.0).unwrap(),
        &armature[..1],
        &q1,
        &v1,
        &t1,
    );
    assert!((heavy.aba(&q1, &v1, &t1).unwrap()[0] - reference[0]).abs() < 1e-15);
    assert!(planar.with_armature(&(-0.1).into()).is_err());
    // Three values for two joints.
    let message = planar
        .with_armature(&JointValues::Each(vec![0.1; 3]))
        .err()
        .expect("refused")
        .to_string();
    assert!(
        message.contains("3 values") && message.contains("2 joints"),
        "{message}"
    );
}

/// The README's rows "Plant effects on the Panda" (`--duration 1.5`): flags, max error after
/// 1 s (rad), max |u|/effort, whether a limit is exceeded.
const PANDA_EFFECTS: &[(&[&str], f64, f64, bool)] = &[
    (&[], 9.6e-6, 0.59, false),
    (&["--damping", "1"], 4.3e-2, 0.59, false),
    (&["--friction", "0.3"], 1.5e-2, 0.59, false),
    (&["--armature", "0.1"], 1.5e-2, 0.59, false),
    (
        &["--damping", "1", "--friction", "0.3", "--armature", "0.1"],
        6.1e-2,
        0.59,
        false,
    ),
    (&["--encoder-resolution", "1e-4"], 1.9e-5, 0.59, false),
    (&["--encoder-noise", "1e-4"], 8.0e-5, 0.59, false),
    (&["--bias", "1"], 5.0e-2, 0.59, false),
    (&["--delay"], 5.7e-2, 1.0, true),
];

#[test]
fn panda_tracks_plants_with_the_effects_as_the_readme_says() {
    for (flags, error, ratio, exceeded) in PANDA_EFFECTS {
        let mut args = vec!["track", "--robot", "panda", "--duration", "1.5", "--json"];
        args.extend_from_slice(flags);
        let (ok, stdout, stderr) = recede(&args);
        assert!(ok, "{args:?}: {stderr}");
        let s: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        let what = flags.join(" ");
        assert_eq!(s["completed"], true, "{what}: {}", s["stopped"]);
        assert_eq!(
            s["limits_violated"], *exceeded,
            "{what}: {}",
            s["violations"]
        );
        // Deterministic runs: the README's rounding plus ±20 %.
        let e = s["max_tracking_error_rad"].as_f64().unwrap();
        assert!(
            (error / 1.2..=error * 1.2).contains(&e),
            "{what}: max error {e:.3e} rad, the README says {error:.1e}"
        );
        let r = s["max_torque_ratio"].as_f64().unwrap();
        assert!((r - ratio).abs() <= 0.01, "{what}: max |u|/effort {r:.3}");
    }
    let (_, stdout, _) = recede(&[
        "track",
        "--robot",
        "panda",
        "--duration",
        "0.05",
        "--armature",
        "0.1",
        "--friction",
        "0.3",
        "--json",
    ]);
    let s: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(s["settings"]["armature"], 0.1);
    assert_eq!(s["settings"]["friction"], 0.3);
}

#[test]
fn encoder_noise_perturbs_the_measured_positions_only() {
    // 5000 readings of 2 joints at rest: n = 10⁴ samples of q̃ − q. For N(0, σ²) the sample
    // mean has standard error σ/√n = 1e-2 σ and the sample standard deviation a relative one
    // of 1/√(2n) = 0.71 %; the bounds are 4 standard errors (seeded: the figures are fixed).
    let sigma = 1e-3;
    let q = DVector::from_vec(vec![0.4, -0.9]);
    let v = DVector::from_vec(vec![0.25, -0.5]);
    let plant = RobotPlant::new(PlanarTwoLink::default(), q.clone(), v.clone(), 0.005, 4).unwrap();
    let mut tracked = TrackedPlant::new(plant, 0.0, 0.0, 3);
    tracked.encoder_noise_std = sigma;
    let mut x = DVector::zeros(4);
    let mut errors = Vec::new();
    for _ in 0..5000 {
        tracked.measure(&mut x).unwrap();
        for i in 0..2 {
            errors.push(x[i] - q[i]);
            assert_eq!(x[2 + i], v[i], "the velocities are measured exactly");
        }
    }
    assert_eq!(tracked.plant.q, q, "the plant keeps its true state");
    let n = errors.len() as f64;
    let mean = errors.iter().sum::<f64>() / n;
    let std = (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    // Measured: mean −3.2e-6 rad (−0.32 standard errors), std 1.0039 σ (0.55 of them).
    assert!(mean.abs() < 4.0 * sigma / n.sqrt(), "mean {mean:.3e} rad");
    assert!(
        (std / sigma - 1.0).abs() < 4.0 / (2.0 * n).sqrt(),
        "std {std:.4e} rad for σ = {sigma:e}"
    );
}

#[test]
fn encoder_noise_draws_apart_from_the_measurement_noise() {
    // With --noise as well, the velocity readings (drawn after the position noise, from the
    // same generator) are those of the run without encoder noise bit for bit, and the
    // positions differ: the encoder noise has a generator of its own.
    let q = DVector::from_vec(vec![0.4, -0.9]);
    let v = DVector::from_vec(vec![0.25, -0.5]);
    let tracked = |encoder_noise: f64| {
        let plant =
            RobotPlant::new(PlanarTwoLink::default(), q.clone(), v.clone(), 0.005, 4).unwrap();
        let mut tracked = TrackedPlant::new(plant, 1e-3, 0.0, 5);
        tracked.encoder_noise_std = encoder_noise;
        tracked
    };
    let (mut plain, mut zero, mut noisy) = (tracked(0.0), tracked(0.0), tracked(1e-3));
    let (mut a, mut b, mut c) = (DVector::zeros(4), DVector::zeros(4), DVector::zeros(4));
    for _ in 0..100 {
        plain.measure(&mut a).unwrap();
        zero.measure(&mut b).unwrap();
        noisy.measure(&mut c).unwrap();
        assert_eq!(a, b, "σ_e = 0 is the plant without encoder noise");
        assert_eq!(
            a.rows(2, 2),
            c.rows(2, 2),
            "the velocity noise is unchanged"
        );
        assert!((0..2).all(|i| a[i] != c[i]), "{a} vs {c}");
    }
}

/// The planar arm's scenario of `recede track --duration 1.5`, changed by `change`, run to
/// its end through the library: the log and the summary.
fn planar_run(change: impl FnOnce(&mut recede::track::Scenario)) -> (TrackLog, TrackSummary) {
    use recede::setup::{dynamics, load, RobotSpec};
    use recede::track::{reference_nominal, run_tracking, Scenario};
    let robot = load(&RobotSpec::Named("planar_2link".into()), &[]).unwrap();
    let mut scenario = Scenario::for_robot(&robot.model);
    scenario.duration = 1.5;
    scenario.amplitude = robot.reference.amplitude;
    scenario.frequency = robot.reference.frequency;
    change(&mut scenario);
    let mut model = dynamics(&robot).unwrap();
    let plant = model
        .with_mismatch(scenario.mismatch, scenario.payload)
        .unwrap();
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

fn same_trajectory(a: &TrackLog, b: &TrackLog) -> bool {
    a.q == b.q && a.v == b.v && a.u == b.u
}

#[test]
fn zero_encoder_noise_leaves_a_noisy_run_bit_for_bit() {
    let noisy = |s: &mut recede::track::Scenario| {
        s.noise = 1e-4;
        s.random_disturbance = 0.05;
        s.encoder_resolution = 1e-4;
    };
    let (plain, _) = planar_run(noisy);
    let (zero, summary) = planar_run(|s| {
        noisy(s);
        s.encoder_noise = 0.0;
    });
    assert!(same_trajectory(&plain, &zero));
    assert_eq!(summary.settings.encoder_noise, 0.0);
    // Encoder noise does change the run (the comparison is not vacuous).
    let (encoded, _) = planar_run(|s| {
        noisy(s);
        s.encoder_noise = 1e-4;
    });
    assert!(!same_trajectory(&plain, &encoded));
}

#[test]
fn delay_drives_the_plant_with_the_previous_command() {
    // The delayed plant against a RobotPlant stepped by hand with u₀, u₀, u₁, …, u₈.
    let q = DVector::from_vec(vec![0.3, -0.6]);
    let v = DVector::from_vec(vec![0.1, 0.2]);
    let commands: Vec<DVector<f64>> = (0..10)
        .map(|k| DVector::from_vec(vec![(k as f64).sin() * 3.0, 2.0 - 0.5 * k as f64]))
        .collect();
    let new_plant = || RobotPlant::new(PlanarTwoLink::default(), q.clone(), v.clone(), 0.01, 4);
    let mut delayed = TrackedPlant::new(new_plant().unwrap(), 0.0, 0.0, 1);
    delayed.delay = true;
    assert!(delayed.applied().is_none());
    let mut by_hand = new_plant().unwrap();
    let mut undelayed = TrackedPlant::new(new_plant().unwrap(), 0.0, 0.0, 1);
    for (k, u) in commands.iter().enumerate() {
        delayed.apply(u).unwrap();
        undelayed.apply(u).unwrap();
        let previous = &commands[k.saturating_sub(1)];
        by_hand.step(previous).unwrap();
        assert_eq!(delayed.applied(), Some(previous), "period {k}");
        assert_eq!(undelayed.applied(), Some(u), "period {k}");
        assert_eq!(delayed.plant.q, by_hand.q, "q after period {k}");
        assert_eq!(delayed.plant.v, by_hand.v, "v after period {k}");
    }
    // Not the plant without the delay.
    assert_ne!(delayed.plant.q, undelayed.plant.q);
    // A torque of the wrong size is the plant's error, not a panic.
    assert!(delayed.apply(&DVector::zeros(3)).is_err());
}

#[test]
fn delay_makes_tracking_worse() {
    let (plain, plain_summary) = planar_run(|_| {});
    let (delayed, summary) = planar_run(|s| s.delay = true);
    assert!(summary.completed && plain_summary.completed);
    assert!(summary.settings.delay);
    // The log holds the commands the controller computed, which now differ.
    assert_eq!(delayed.u.len(), plain.u.len());
    assert_ne!(delayed.u, plain.u);
    let (e, e0) = (
        summary.max_tracking_error_rad,
        plain_summary.max_tracking_error_rad,
    );
    // Measured: 8.0e-2 rad delayed, 3.0e-6 rad without.
    assert!(
        e > e0,
        "max error {e:.3e} rad delayed, {e0:.3e} rad without"
    );
    let rms = |s: &TrackSummary| s.rms_tracking_error_rad.iter().sum::<f64>();
    assert!(rms(&summary) > rms(&plain_summary));
}

#[test]
fn bias_is_disturbance_bit_for_bit() {
    let dir = std::env::temp_dir().join(format!("recede-bias-{}", std::process::id()));
    let run = |flag: &str, value: &str| {
        let out = dir.join(format!("{}{value}", flag.trim_start_matches('-')));
        let out = out.to_str().unwrap();
        let (ok, stdout, stderr) = recede(&[
            "track",
            "--robot",
            "planar_2link",
            "--duration",
            "1.2",
            flag,
            value,
            "--out",
            out,
            "--json",
        ]);
        assert!(ok, "{flag}: {stderr}");
        let s: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        assert_eq!(s["settings"]["disturbance"], value.parse::<f64>().unwrap());
        // track.csv without the wall times of the steps.
        let csv = std::fs::read_to_string(std::path::Path::new(out).join("track.csv")).unwrap();
        let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        let timing = header.iter().position(|h| *h == "step_us").unwrap();
        let rows: Vec<Vec<String>> = csv
            .lines()
            .map(|line| {
                let mut cells: Vec<String> = line.split(',').map(String::from).collect();
                cells.remove(timing);
                cells
            })
            .collect();
        (rows, s["max_tracking_error_rad"].as_f64().unwrap())
    };
    let (bias, e_bias) = run("--bias", "-0.7");
    let (disturbance, e_disturbance) = run("--disturbance", "-0.7");
    let (none, e_none) = run("--bias", "0");
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(bias.len(), 241, "a header and 240 steps");
    assert!(bias == disturbance, "--bias and --disturbance differ");
    assert_eq!(e_bias, e_disturbance);
    // The bias does change the run (the comparison is not vacuous).
    assert!(bias != none && e_bias != e_none);
}

#[test]
fn the_new_plant_flags_reach_summary_json_and_the_report() {
    let args = [
        "track",
        "--robot",
        "planar_2link",
        "--duration",
        "0.2",
        "--encoder-noise",
        "1e-5",
        "--delay",
        "--bias",
        "0.25",
    ];
    let (ok, stdout, stderr) = recede(&[&args[..], &["--json"]].concat());
    assert!(ok, "{stderr}");
    let s: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let settings = &s["settings"];
    assert_eq!(settings["encoder_noise"], 1e-5, "{settings}");
    assert_eq!(settings["delay"], true);
    assert_eq!(settings["disturbance"], 0.25);
    let (ok, stdout, stderr) = recede(&args);
    assert!(ok, "{stderr}");
    let first = stdout.lines().next().unwrap_or_default();
    for want in [
        "encoder noise 1e-5 rad",
        "bias 0.25 N·m",
        "input delay 1 period",
    ] {
        assert!(first.contains(want), "`{first}` lacks `{want}`");
    }
    // Without them the settings are off.
    let (_, stdout, _) = recede(&[
        "track",
        "--robot",
        "planar_2link",
        "--duration",
        "0.05",
        "--json",
    ]);
    let s: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(s["settings"]["encoder_noise"], 0.0);
    assert_eq!(s["settings"]["delay"], false);
    assert_eq!(s["settings"]["disturbance"], 0.0);
}
