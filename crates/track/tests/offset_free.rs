//! Offset-free tracking: the estimator's disturbance state removes the steady error a
//! constant unmodeled torque leaves, on the lesson's joint and the planar 2-link arm.
use recede_mpc::receding::{ClosedLoop, ConstantReference, RecedingHorizonLoop};
use recede_robot::{Dynamics, LessonJoint, NominalTrajectory, PlanarTwoLink, Sinusoid};
use recede_track::estimator::{check_detectable, KalmanEstimator};
use recede_track::nalgebra::{DMatrix, DVector};
use recede_track::{
    ConstraintMode, EstimatorConfig, LtvTracker, Measurement, RobotPlant, Solver, TrackWeights,
    TrackerConfig,
};

/// The closed loop of `model` (controller) against `plant` (its own dynamics, plus `bias`)
/// holding `center` for `steps` steps, and the tracker.
fn hold<D: Dynamics + Clone>(
    model: D,
    plant: D,
    center: &[f64],
    bias: &[f64],
    estimator: Option<EstimatorConfig>,
    steps: usize,
) -> (ClosedLoop, LtvTracker<D>, NominalTrajectory) {
    let nv = center.len();
    let (ts, horizon) = (0.005, 20);
    let path = Sinusoid {
        center: DVector::from_row_slice(center),
        amplitude: DVector::zeros(nv),
        frequency: DVector::zeros(nv),
    };
    let nominal = NominalTrajectory::sample(&model, &path, ts, steps + horizon + 1).unwrap();
    let mut config = TrackerConfig::default_for(nv);
    config.ts = ts;
    config.horizon = horizon;
    config.weights = TrackWeights::uniform(nv, 1e4, 1.0, 1e-3);
    config.solver = Solver::Riccati;
    config.constraints = ConstraintMode::None;
    config.estimator = estimator;
    let mut tracker = LtvTracker::new(model, nominal.clone(), &config).unwrap();
    let mut robot = RobotPlant::new(
        plant,
        nominal.q[0].clone(),
        nominal.v[0].clone(),
        ts,
        config.substeps,
    )
    .unwrap();
    robot.disturbance = DVector::from_row_slice(bias);
    let closed = RecedingHorizonLoop::new()
        .run(
            &mut robot,
            &mut tracker,
            &ConstantReference::zeros(2 * nv).unwrap(),
            steps,
            |_| {},
        )
        .unwrap();
    (closed, tracker, nominal)
}

/// Largest position error over the last `last` steps.
fn final_error(closed: &ClosedLoop, nominal: &NominalTrajectory, last: usize) -> f64 {
    let nv = nominal.q[0].len();
    let start = closed.states.len() - last;
    closed.states[start..]
        .iter()
        .enumerate()
        .flat_map(|(i, x)| (0..nv).map(move |j| (x[j] - nominal.q[start + i][j]).abs()))
        .fold(0.0, f64::max)
}

fn offset_free(measurement: Measurement) -> Option<EstimatorConfig> {
    Some(EstimatorConfig::new(measurement, true))
}

#[test]
fn a_constant_bias_leaves_no_steady_error_on_the_lesson_joint() {
    let joint = LessonJoint::new(1.0).unwrap();
    let bias = [2.0];
    let (plain, _, nominal) = hold(joint, joint, &[0.2], &bias, None, 1200);
    let steady = final_error(&plain, &nominal, 100);
    // Without the disturbance state the loop settles where the MPC's feedback balances the
    // bias: a proportional controller's offset (measured 7.8e-4 rad).
    assert!(steady > 3e-4, "plain MPC under a bias: {steady:e}");
    for measurement in [Measurement::Position, Measurement::State] {
        let (closed, tracker, nominal) =
            hold(joint, joint, &[0.2], &bias, offset_free(measurement), 1200);
        let error = final_error(&closed, &nominal, 100);
        // The integrator in the loop: the error decays to rounding (the loop is linear and
        // exact for the double integrator; after 6 s: 1.1e-16 and 5.6e-17 rad, an ulp of the
        // 0.2 rad angle; 1e-14 leaves room for the other builds' roundoff).
        assert!(
            error < 1e-14,
            "{measurement:?}: {error:e} (plain {steady:e})"
        );
        let estimate = tracker.last_output().estimate.as_ref().unwrap();
        // d̂ to rounding of the 2 N·m bias through the filter's gain (measured 1.3e-13).
        assert!(
            (estimate.disturbance[0] - bias[0]).abs() < 1e-12,
            "{measurement:?}: d̂ = {}",
            estimate.disturbance[0]
        );
    }
}

#[test]
fn a_constant_bias_and_heavier_links_leave_no_steady_error_on_the_planar_arm() {
    let model = PlanarTwoLink::default();
    // The plant: links 30 % heavier and a bias; at rest both are a constant torque.
    let mut plant = model;
    plant.m1 *= 1.3;
    plant.m2 *= 1.3;
    plant.i1 *= 1.3;
    plant.i2 *= 1.3;
    let bias = [1.5, -0.7];
    let center = [0.4, -0.6];
    let (plain, _, nominal) = hold(model, plant, &center, &bias, None, 1200);
    let steady = final_error(&plain, &nominal, 100);
    assert!(steady > 1e-3, "plain MPC: {steady:e}"); // measured 3.7e-3 rad
    let (closed, tracker, nominal) = hold(
        model,
        plant,
        &center,
        &bias,
        offset_free(Measurement::Position),
        1200,
    );
    let error = final_error(&closed, &nominal, 100);
    // Measured 3.3e-16 rad: rounding of the angles.
    assert!(error < 1e-14, "offset-free: {error:e} (plain {steady:e})");
    // d̂ is the torque the model misses at rest (plant: g_p = u + bias; model: g = u + d̂):
    // the bias less the extra gravity.
    let q = &nominal.q[0];
    let zero = DVector::zeros(2);
    let mut heavy = plant;
    let mut light = model;
    let missing = DVector::from_row_slice(&bias) - heavy.rnea(q, &zero, &zero).unwrap()
        + light.rnea(q, &zero, &zero).unwrap();
    let estimate = tracker.last_output().estimate.as_ref().unwrap();
    // Measured 3.6e-12 and 1.0e-12 N·m: the roundoff of the gravity torques (≈ 20 N·m).
    for j in 0..2 {
        assert!(
            (estimate.disturbance[j] - missing[j]).abs() < 1e-11,
            "joint {j}: d̂ = {}, missing torque {}",
            estimate.disturbance[j],
            missing[j]
        );
    }
}

#[test]
fn with_torque_limits_the_bias_is_met_within_the_effort() {
    // Offset-free with the QP: the box holds on the applied torque u = τ* + w − d̂.
    let registry = recede_robot::Registry::builtin().unwrap();
    let urdf = registry
        .get("planar_2link")
        .and_then(|entry| entry.urdf_path(None))
        .unwrap();
    let robot = recede_robot::RobotModel::from_urdf_file(&urdf, &Default::default()).unwrap();
    let model = PlanarTwoLink::default();
    let (ts, horizon, steps) = (0.005, 20, 1000);
    let path = Sinusoid {
        center: DVector::from_vec(vec![0.4, -0.6]),
        amplitude: DVector::zeros(2),
        frequency: DVector::zeros(2),
    };
    let nominal = NominalTrajectory::sample(&model, &path, ts, steps + horizon + 1).unwrap();
    let mut config = TrackerConfig::default_for(2);
    config.ts = ts;
    config.horizon = horizon;
    config.weights = TrackWeights::uniform(2, 1e4, 1.0, 1e-3);
    config.estimator = offset_free(Measurement::Position);
    let mut tracker = LtvTracker::for_robot(&robot, model, nominal.clone(), &config).unwrap();
    let effort: Vec<f64> = robot.joints.iter().map(|j| j.limits.effort).collect();
    let bias = [2.0, -1.0];
    let mut plant = RobotPlant::new(
        model,
        nominal.q[0].add_scalar(0.3),
        nominal.v[0].clone(),
        ts,
        config.substeps,
    )
    .unwrap();
    plant.disturbance = DVector::from_row_slice(&bias);
    let mut error: f64 = 0.0;
    for k in 0..steps {
        let out = tracker.step(k, &plant.q, &plant.v).unwrap();
        for (j, u) in out.u.iter().enumerate() {
            assert!(
                u.abs() <= effort[j] * (1.0 + 1e-9),
                "step {k} joint {j}: {u}"
            );
        }
        let u = out.u.clone();
        plant.step(&u).unwrap();
        if k + 100 >= steps {
            error = error.max((&plant.q - &nominal.q[k + 1]).amax());
        }
    }
    // Measured 3.3e-16 rad once the limits let go: rounding.
    assert!(error < 1e-14, "offset-free with limits: {error:e}");
}

#[test]
fn a_disturbance_that_does_not_move_the_arm_is_refused() {
    let joint = LessonJoint::new(1.0).unwrap();
    let stage = joint.discretize(0.01).unwrap();
    check_detectable(&stage.a, &stage.b, Measurement::Position, true).unwrap();
    // A torque that does not reach the joint: its disturbance cannot be estimated.
    let b = DMatrix::zeros(2, 1);
    let err = check_detectable(&stage.a, &b, Measurement::Position, true).unwrap_err();
    assert!(err.to_string().contains("cannot be told"), "{err}");
    // Without the disturbance state the same model is fine: positions observe the state.
    check_detectable(&stage.a, &b, Measurement::Position, false).unwrap();
    // A velocity-only world: a free position is not observable from a zero C row block.
    let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 1.0]);
    let err = check_detectable(&a, &stage.b, Measurement::Position, false).unwrap_err();
    assert!(err.to_string().contains("not observable"), "{err}");
}

#[test]
fn the_filter_matches_the_textbook_equations() {
    // The block-form products against the dense F P Fᵀ and K = P⁻Cᵀ(CP⁻Cᵀ + V)⁻¹ on the
    // planar arm's stages, over 50 steps with random inputs and measurements.
    let mut arm = PlanarTwoLink::default();
    let (nominal, config) = {
        let path = Sinusoid {
            center: DVector::from_vec(vec![0.3, -0.4]),
            amplitude: DVector::from_vec(vec![0.4, 0.5]),
            frequency: DVector::from_vec(vec![0.7, 0.9]),
        };
        let nominal = NominalTrajectory::sample(&arm, &path, 0.01, 61).unwrap();
        (nominal, EstimatorConfig::new(Measurement::Position, true))
    };
    let stages = recede_track::linearize_trajectory(&mut arm, &nominal, 4, true).unwrap();
    let m0 = arm.mass_matrix(&nominal.q[0]).unwrap();
    let mm = &m0 * &m0;
    let mut filter = KalmanEstimator::new(2, 0.01, &config, &m0).unwrap();
    let (n, nz) = (4, 6);
    let mut z = DVector::<f64>::zeros(nz);
    let mut p = DMatrix::<f64>::zeros(nz, nz);
    for i in 0..2 {
        p[(i, i)] = config.initial_position.powi(2);
        p[(2 + i, 2 + i)] = config.initial_velocity.powi(2);
    }
    p.view_mut((4, 4), (2, 2))
        .copy_from(&(&mm * config.initial_disturbance.powi(2)));
    let ts: f64 = 0.01;
    let mut w = DMatrix::<f64>::zeros(nz, nz);
    let sa2 = config.acceleration_noise.powi(2);
    for i in 0..2 {
        w[(i, i)] = sa2 * ts.powi(4) / 4.0;
        w[(i, 2 + i)] = sa2 * ts.powi(3) / 2.0;
        w[(2 + i, i)] = sa2 * ts.powi(3) / 2.0;
        w[(2 + i, 2 + i)] = sa2 * ts * ts;
    }
    // W_d per time update: σ_d² Ts³ B_v⁻¹ B_v⁻ᵀ, from the velocity rows of the stage's B.
    let disturbance_noise = |b: &DMatrix<f64>| {
        let bv_inv = b.rows(2, 2).into_owned().try_inverse().unwrap();
        &bv_inv * bv_inv.transpose() * (config.disturbance_rate.powi(2) * ts.powi(3))
    };
    let c = DMatrix::<f64>::identity(nz, nz).rows(0, 2).into_owned();
    let v = DMatrix::<f64>::identity(2, 2) * config.position_noise.powi(2);
    let mut seed = 7u64;
    let mut random = move || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    for k in 0..50 {
        let y = DVector::from_fn(4, |_, _| 1e-3 * random());
        // Every fifth update holds d̂ (as after a saturated period): the gain's disturbance
        // rows zero, P by the Joseph form.
        let hold = k % 5 == 4;
        let d_before = filter.disturbance().into_owned();
        filter.update_holding(&y, hold).unwrap();
        let s = &c * &p * c.transpose() + &v;
        let mut gain = &p * c.transpose() * s.try_inverse().unwrap();
        if hold {
            gain.rows_mut(4, 2).fill(0.0);
            assert_eq!(
                filter.disturbance(),
                d_before,
                "step {k}: d̂ moved while held"
            );
        }
        z += &gain * (y.rows(0, 2) - &c * &z);
        p = if hold {
            let t = DMatrix::<f64>::identity(nz, nz) - &gain * &c;
            &t * &p * t.transpose() + &gain * &v * gain.transpose()
        } else {
            &p - &gain * &c * &p
        };
        p = (&p + p.transpose()) * 0.5;
        let scale = z.amax().max(1e-12);
        // Measured ≤ 2.5e-11 of the largest entry: the gain's S⁻¹ cancels the prior's
        // variance down to the measurement's, as in the covariance below.
        let got = DVector::from_iterator(
            nz,
            filter
                .deviation()
                .iter()
                .chain(filter.disturbance().iter())
                .copied(),
        );
        assert!(
            (&got - &z).amax() <= 1e-10 * scale,
            "step {k}: {:e}",
            (&got - &z).amax()
        );
        let du = DVector::from_fn(2, |_, _| random());
        let (a, b, d) = (&stages.a[k], &stages.b[k], &stages.d[k]);
        let mut f = DMatrix::<f64>::identity(nz, nz);
        f.view_mut((0, 0), (n, n)).copy_from(a);
        f.view_mut((0, n), (n, 2)).copy_from(b);
        let mut g = DMatrix::<f64>::zeros(nz, 2);
        g.view_mut((0, 0), (n, 2)).copy_from(b);
        let mut affine = DVector::<f64>::zeros(nz);
        affine.rows_mut(0, n).copy_from(d);
        filter.predict(a, b, d, &du);
        z = &f * &z + &g * &du + affine;
        w.view_mut((4, 4), (2, 2)).copy_from(&disturbance_noise(b));
        p = &f * &p * f.transpose() + &w;
        p = (&p + p.transpose()) * 0.5;
        let relative = (filter.covariance() - &p).amax() / p.amax();
        // The update P⁻ − K C P⁻ cancels the prior's variance (1e-2 rad²) down to the
        // measurement's (1e-10): the two orders of the same sums differ by roundoff times
        // that ratio (measured ≤ 8.7e-12 of the largest entry).
        assert!(relative <= 3e-11, "step {k}: P differs by {relative:e}");
    }
}

#[test]
fn a_replaced_reference_keeps_the_estimated_state() {
    // Two trackers see the same measurements; one has its reference replaced from the next
    // step on. The filter's prediction is a deviation from the node it is for: re-expressed
    // from the new node, the estimate of the next step is the same state.
    let model = PlanarTwoLink::default();
    let (ts, horizon, steps) = (0.005, 20, 120);
    let path = |center: [f64; 2]| Sinusoid {
        center: DVector::from_row_slice(&center),
        amplitude: DVector::from_vec(vec![0.2, 0.3]),
        frequency: DVector::from_vec(vec![0.5, 0.7]),
    };
    let nominal =
        NominalTrajectory::sample(&model, &path([0.3, -0.4]), ts, steps + horizon + 1).unwrap();
    let other =
        NominalTrajectory::sample(&model, &path([0.5, -0.1]), ts, steps + horizon + 1).unwrap();
    let mut config = TrackerConfig::default_for(2);
    config.ts = ts;
    config.horizon = horizon;
    config.weights = TrackWeights::uniform(2, 1e4, 1.0, 1e-3);
    config.constraints = ConstraintMode::None;
    config.estimator = offset_free(Measurement::Position);
    // The filter's state alone: with the armature estimate the reported disturbance also
    // carries `Ĵ ⊙ a_plan`, which follows each tracker's own plan.
    if let Some(filter) = config.estimator.as_mut() {
        filter.armature = false;
    }
    let mut kept = LtvTracker::new(model, nominal.clone(), &config).unwrap();
    let mut switched = LtvTracker::new(model, nominal.clone(), &config).unwrap();
    let mut plant = model;
    plant.m2 *= 1.2;
    let mut robot = RobotPlant::new(
        plant,
        nominal.q[0].add_scalar(0.02),
        nominal.v[0].clone(),
        ts,
        4,
    )
    .unwrap();
    let m = 60;
    for k in 0..=m {
        if k == m {
            let tail = NominalTrajectory {
                ts,
                theta: other.theta[m..].to_vec(),
                q: other.q[m..].to_vec(),
                v: other.v[m..].to_vec(),
                a: other.a[m..].to_vec(),
            };
            switched.replace_reference(m, &tail).unwrap();
        }
        let u = kept.step(k, &robot.q, &robot.v).unwrap().u.clone();
        switched.step(k, &robot.q, &robot.v).unwrap();
        let (a, b) = (
            kept.last_output().estimate.clone().unwrap(),
            switched.last_output().estimate.clone().unwrap(),
        );
        for (what, x, y) in [
            ("θ̂", &a.theta, &b.theta),
            ("v̂", &a.v, &b.v),
            ("d̂", &a.disturbance, &b.disturbance),
        ] {
            // Re-expressed from the other node, δx rounds differently at ε, and the gain
            // from a position innovation to d̂ (~ M/Ts²) carries that into d̂: relative to the
            // estimate's size (measured ≤ 5.2e-13 at the switch).
            let scale = x.amax().max(1.0);
            assert!(
                (x - y).amax() <= 1e-12 * scale,
                "step {k}: {what} {x} vs {y}"
            );
        }
        robot.step(&u).unwrap();
    }
}
