//! Hostile arguments to the tracker's public functions: typed errors that name the value,
//! never a panic, an abort or an allocation the size of the input.
mod common;

use common::planar_tracking_setup;
use proptest::prelude::*;
use recede_robot::simulate::MAX_SUBSTEPS;
use recede_robot::{DynamicsError, PlanarTwoLink, MAX_DOF};
use recede_track::limits::ConstrainedStep;
use recede_track::nalgebra::{DMatrix, DVector};
use recede_track::{
    JointBounds, LtvTracker, RobotPlant, Solver, TrackError, TrackWeights, TrackerConfig,
    MAX_HORIZON,
};

fn setting(result: Result<(), TrackError>) -> (&'static str, String) {
    match result {
        Err(TrackError::Setting { what, message }) => (what, message),
        other => panic!("expected a setting error, got {other:?}"),
    }
}

fn config() -> TrackerConfig {
    planar_tracking_setup(Solver::Riccati, 5).2
}

#[test]
fn validate_names_every_bad_field() {
    type Edit = fn(&mut TrackerConfig);
    let cases: [(Edit, &str, &str); 16] = [
        (|c| c.ts = f64::NAN, "ts", "NaN s must be finite"),
        (|c| c.ts = -1e300, "ts", "-1e300 s"),
        (|c| c.horizon = 0, "horizon", "at least 1"),
        (|c| c.horizon = usize::MAX, "horizon", "more than 2000"),
        (
            |c| c.limit_margin = 1.0,
            "limit margin",
            "1 must be in [0, 0.5)",
        ),
        (|c| c.limit_margin = f64::NAN, "limit margin", "NaN"),
        (
            |c| c.torque_rate = Some(0.0),
            "torque rate",
            "0 must be finite and > 0",
        ),
        (
            |c| c.torque_rate = Some(f64::INFINITY),
            "torque rate",
            "inf",
        ),
        (|c| c.qp_max_iterations = 0, "QP iterations", "at least 1"),
        (|c| c.qp_time_limit = -0.0, "QP time limit", "must be > 0"),
        (|c| c.substeps = 0, "substeps", "at least 1"),
        (|c| c.substeps = usize::MAX, "substeps", "more than 1000"),
        (
            |c| c.weights.torque[1] = 0.0,
            "torque weights",
            "0 must be finite and > 0",
        ),
        (
            |c| c.weights.position[0] = -1.0,
            "position weights",
            "-1 must be",
        ),
        (
            |c| c.weights.velocity[0] = f64::NAN,
            "velocity weights",
            "NaN",
        ),
        (
            |c| c.weights.torque.push(1.0),
            "torque weights",
            "expected 2 values",
        ),
    ];
    for (edit, what, fragment) in cases {
        let mut c = config();
        edit(&mut c);
        let (got, message) = setting(c.validate(2));
        assert_eq!(got, what, "{message}");
        assert!(message.contains(fragment), "{what}: {message}");
    }
    assert!(config().validate(2).is_ok());
    let mut c = config();
    c.substeps = MAX_SUBSTEPS;
    assert!(c.validate(2).is_ok());
}

#[test]
fn a_config_for_more_joints_than_max_dof_allocates_nothing_and_does_not_validate() {
    for dof in [usize::MAX, usize::MAX / 2, MAX_DOF + 1] {
        let c = TrackerConfig::default_for(dof);
        assert!(c.weights.position.is_empty() && c.weights.torque.is_empty());
        assert!(TrackWeights::uniform(dof, 1.0, 1.0, 1.0)
            .velocity
            .is_empty());
        let (what, message) = setting(c.validate(dof));
        assert_eq!(what, "joints");
        assert!(message.contains("1 to 1024"), "{message}");
    }
    assert_eq!(setting(config().validate(0)).0, "joints");
}

#[test]
fn plant_substeps_beyond_max_substeps_are_refused() {
    let q = DVector::zeros(2);
    for substeps in [usize::MAX, MAX_SUBSTEPS + 1] {
        assert!(matches!(
            RobotPlant::new(
                PlanarTwoLink::default(),
                q.clone(),
                q.clone(),
                0.01,
                substeps
            ),
            Err(DynamicsError::TooLarge {
                what: "substeps",
                max: MAX_SUBSTEPS,
                ..
            })
        ));
    }
    // Set through the public field after `new`: refused at the step, not looped.
    let mut plant =
        RobotPlant::new(PlanarTwoLink::default(), q.clone(), q.clone(), 0.01, 2).unwrap();
    plant.substeps = usize::MAX;
    assert!(matches!(
        plant.step(&q),
        Err(DynamicsError::TooLarge {
            what: "substeps",
            ..
        })
    ));
}

#[test]
fn plant_disturbance_of_the_wrong_size_is_a_typed_error() {
    let q = DVector::zeros(2);
    let mut plant =
        RobotPlant::new(PlanarTwoLink::default(), q.clone(), q.clone(), 0.01, 2).unwrap();
    plant.disturbance = DVector::zeros(5);
    assert!(matches!(
        plant.step(&q),
        Err(DynamicsError::DimensionMismatch {
            what: "disturbance",
            expected: 2,
            got: 5
        })
    ));
    plant.disturbance = DVector::zeros(2);
    for ts in [0.0, f64::NAN, -1.0] {
        plant.ts = ts;
        assert!(matches!(
            plant.step(&q),
            Err(DynamicsError::InvalidParameter { what: "ts", .. })
        ));
    }
}

#[test]
fn step_at_usize_max_is_reference_too_short() {
    let (arm, nominal, config, _) = planar_tracking_setup(Solver::Riccati, 5);
    let mut tracker = LtvTracker::new(arm, nominal, &config).unwrap();
    let q = DVector::zeros(2);
    for k in [usize::MAX, usize::MAX - 1, 6] {
        match tracker.step(k, &q, &q) {
            Err(TrackError::ReferenceTooShort { step, needed, .. }) => {
                assert_eq!(step, k);
                assert!(needed >= k);
            }
            other => panic!("k = {k}: {other:?}"),
        }
    }
}

#[test]
fn deviation_at_a_missing_node_or_of_a_short_state_is_a_typed_error() {
    let (arm, nominal, config, _) = planar_tracking_setup(Solver::Riccati, 5);
    let len = nominal.len();
    let tracker = LtvTracker::new(arm, nominal, &config).unwrap();
    for k in [len, usize::MAX] {
        let (what, message) = setting(tracker.deviation(k, &DVector::zeros(4)).map(|_| ()));
        assert_eq!(what, "node");
        assert!(message.contains("not in the reference"), "{message}");
    }
    let (what, _) = setting(tracker.deviation(0, &DVector::zeros(1)).map(|_| ()));
    assert_eq!(what, "state");
}

#[test]
fn a_nominal_with_nan_ts_or_uneven_columns_is_refused() {
    let (arm, nominal, config, _) = planar_tracking_setup(Solver::Condensed, 5);
    let mut nan = nominal.clone();
    nan.ts = f64::NAN;
    let (what, message) = setting(LtvTracker::new(arm, nan, &config).map(|_| ()));
    assert_eq!(what, "nominal");
    assert!(message.contains("NaN"), "{message}");
    let mut uneven = nominal.clone();
    uneven.a.pop();
    assert!(matches!(
        LtvTracker::new(arm, uneven, &config),
        Err(TrackError::Dynamics(DynamicsError::DimensionMismatch {
            what: "nominal a nodes (one per q)",
            ..
        }))
    ));
    let mut tracker = LtvTracker::new(arm, nominal.clone(), &config).unwrap();
    let mut tail = nominal.slice(10..12).unwrap();
    tail.ts = f64::NAN;
    assert_eq!(
        setting(tracker.replace_reference(10, &tail).map(|_| ())).0,
        "reference"
    );
    // A slice out of range is an error, not a panic.
    assert!(nominal.slice(10..usize::MAX).is_err());
}

fn bounds(nv: usize) -> JointBounds {
    JointBounds {
        lower: DVector::from_element(nv, -1.0),
        upper: DVector::from_element(nv, 1.0),
        velocity: DVector::from_element(nv, 2.0),
        effort: DVector::from_element(nv, 50.0),
        torque_rate: None,
        margin: 0.02,
    }
}

#[test]
fn joint_bounds_check_names_every_bad_value() {
    type Edit = fn(&mut JointBounds);
    let cases: [(Edit, &str); 9] = [
        (|b| b.lower[0] = f64::NAN, "position limits [NaN, 1]"),
        (|b| b.lower[1] = 2.0, "position limits [2, 1]"),
        (|b| b.upper[0] = f64::NEG_INFINITY, "not an interval"),
        (|b| b.velocity[1] = 0.0, "velocity limit 0 must be > 0"),
        (|b| b.effort[0] = f64::NAN, "effort limit NaN"),
        (
            |b| b.torque_rate = Some(DVector::from_element(2, -1.0)),
            "torque rate -1",
        ),
        (
            |b| b.torque_rate = Some(DVector::zeros(3)),
            "torque rate: expected 2 values",
        ),
        (|b| b.margin = 1.0, "margin 1 must be in [0, 1)"),
        (
            |b| b.effort = DVector::zeros(1),
            "effort: expected 2 values",
        ),
    ];
    for (edit, fragment) in cases {
        let mut b = bounds(2);
        edit(&mut b);
        let (what, message) = setting(b.check(2));
        assert_eq!(what, "bounds");
        assert!(message.contains(fragment), "{fragment}: {message}");
    }
    let mut unbounded = bounds(2);
    unbounded.lower[0] = f64::NEG_INFINITY;
    unbounded.upper[0] = f64::INFINITY;
    unbounded.velocity[0] = f64::INFINITY;
    assert!(unbounded.check(2).is_ok());
}

#[test]
fn constrained_step_refuses_a_horizon_beyond_max_horizon_and_a_misshapen_gain() {
    let (arm, nominal, config, _) = planar_tracking_setup(Solver::Riccati, 5);
    let tracker = LtvTracker::new(arm, nominal, &config).unwrap();
    let q = DMatrix::identity(4, 4);
    let r = DMatrix::identity(2, 2);
    let weights = recede_mpc::Weights::new(q.clone(), r, q).unwrap();
    let settings = ConstrainedStep::default_settings();
    let lqr = DMatrix::zeros(2, 4);
    for horizon in [0, usize::MAX, MAX_HORIZON + 1] {
        let r = ConstrainedStep::new(
            2,
            horizon,
            &weights,
            bounds(2),
            lqr.clone(),
            settings.clone(),
        );
        assert_eq!(setting(r.map(|_| ())).0, "horizon");
    }
    let r = ConstrainedStep::new(
        usize::MAX,
        3,
        &weights,
        bounds(2),
        lqr.clone(),
        settings.clone(),
    );
    assert_eq!(setting(r.map(|_| ())).0, "joints");
    assert!(matches!(
        ConstrainedStep::new(
            2,
            3,
            &weights,
            bounds(2),
            DMatrix::zeros(4, 2),
            settings.clone()
        ),
        Err(TrackError::Mpc(recede_mpc::MpcError::DimensionMismatch {
            what: "fallback LQR gain",
            ..
        }))
    ));
    // Through the tracker: bounds that are not an interval.
    let mut bad = bounds(2);
    bad.lower[0] = 5.0;
    assert_eq!(
        setting(tracker.with_constraints(bad, settings).map(|_| ())).0,
        "bounds"
    );
}

#[test]
fn constrained_step_with_short_or_misshapen_nodes_holds_the_nominal_torque() {
    let q = DMatrix::identity(4, 4);
    let weights = recede_mpc::Weights::new(q.clone(), DMatrix::identity(2, 2), q).unwrap();
    let settings = ConstrainedStep::default_settings();
    let mut step = ConstrainedStep::new(
        2,
        3,
        &weights,
        bounds(2),
        DMatrix::zeros(2, 4),
        settings.clone(),
    )
    .unwrap();
    let stage = recede_mpc::Stage {
        a: DMatrix::identity(4, 4),
        b: DMatrix::zeros(4, 2),
        d: DVector::zeros(4),
    };
    let stages = vec![stage; 3];
    let nodes = vec![DVector::zeros(2); 4];
    let mut misshapen = nodes.clone();
    misshapen[2] = DVector::zeros(1);
    let tau = vec![DVector::from_element(2, 7.0); 3];
    let mut u = DVector::zeros(2);
    for (k, theta) in [(0, &misshapen), (usize::MAX, &nodes), (2, &nodes)] {
        let report = step.step(
            k,
            &stages,
            &DVector::zeros(4),
            theta,
            &nodes,
            &tau,
            &DVector::zeros(2),
            &mut u,
        );
        assert_eq!(report.status, recede_mpc::QpStatus::NumericalError);
    }
    assert_eq!(u, DVector::from_element(2, 7.0));
}

fn hostile_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(0.0),
        Just(-0.0),
        Just(1e-300),
        Just(1e300),
        Just(-1e300),
        -1.0f64..1.0,
        any::<f64>(),
    ]
}

fn hostile_usize() -> impl Strategy<Value = usize> {
    prop_oneof![
        Just(0usize),
        Just(usize::MAX),
        Just(usize::MAX / 2),
        Just(MAX_HORIZON + 1),
        Just(MAX_SUBSTEPS + 1),
        0usize..30,
    ]
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 256,
        rng_algorithm: proptest::test_runner::RngAlgorithm::ChaCha,
        ..ProptestConfig::default()
    })]

    #[test]
    fn validate_and_plant_never_panic(
        ts in hostile_f64(),
        horizon in hostile_usize(),
        substeps in hostile_usize(),
        weight in hostile_f64(),
        margin in hostile_f64(),
        rate in prop::option::of(hostile_f64()),
        time_limit in hostile_f64(),
        dof in hostile_usize(),
        state in hostile_f64(),
    ) {
        let _ = TrackerConfig::default_for(dof).validate(dof);
        let mut config = config();
        config.ts = ts;
        config.horizon = horizon;
        config.substeps = substeps;
        config.weights.position[0] = weight;
        config.weights.torque[1] = weight;
        config.limit_margin = margin;
        config.torque_rate = rate;
        config.qp_time_limit = time_limit;
        let _ = config.validate(2);
        let x = DVector::from_element(2, state);
        // A plant whose period or substeps are refused is never stepped.
        let substeps = substeps.min(MAX_SUBSTEPS + 1);
        if let Ok(mut plant) = RobotPlant::new(PlanarTwoLink::default(), x.clone(), x.clone(), ts, substeps) {
            plant.disturbance = DVector::from_element(2, state);
            let _ = plant.step(&x);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 96,
        rng_algorithm: proptest::test_runner::RngAlgorithm::ChaCha,
        ..ProptestConfig::default()
    })]

    #[test]
    fn a_valid_tracker_fed_hostile_values_never_panics(
        horizon in 1usize..6,
        weight in prop_oneof![1 => Just(1e300), 1 => Just(1e-300), 1 => Just(0.0), 6 => 0.1f64..1e4],
        margin in prop_oneof![1 => Just(0.0), 1 => Just(0.49), 1 => Just(f64::NAN), 1 => Just(1.5), 4 => 0.0f64..0.5],
        rate in prop::option::weighted(0.3, hostile_f64()),
        k in hostile_usize(),
        state in hostile_f64(),
        bound in prop_oneof![1 => hostile_f64(), 3 => 0.5f64..100.0],
        relinearize in any::<bool>(),
        condensed in any::<bool>(),
    ) {
        let (arm, nominal, mut config, _) = planar_tracking_setup(Solver::Riccati, 20);
        config.horizon = horizon;
        config.weights.position[0] = weight;
        config.weights.torque[1] = weight.max(1e-300);
        config.relinearize_first = relinearize;
        config.use_defect = !relinearize;
        if condensed {
            config.solver = Solver::Condensed;
        }
        let x = DVector::from_element(2, state);
        let tracker = LtvTracker::new(arm, nominal.clone(), &config);
        let Ok(mut tracker) = tracker else { return Ok(()) };
        let _ = tracker.step(k, &x, &x);
        let _ = tracker.step(0, &x, &x);
        let _ = tracker.step(1, &DVector::zeros(2), &DVector::zeros(2));
        let _ = tracker.deviation(k, &DVector::from_element(4, state));
        let _ = tracker.push_reference(&x, &x, &x);
        if let Ok(tail) = nominal.slice(k.min(nominal.len())..nominal.len()) {
            let _ = tracker.replace_reference(k, &tail);
        }
        let mut plan = recede_track::Plan::default();
        let _ = tracker.plan_into(&mut plan);
        let mut b = bounds(2);
        b.margin = margin;
        b.upper[0] = bound;
        b.effort[1] = bound;
        b.torque_rate = rate.map(|r| DVector::from_element(2, r));
        if let Ok(mut limited) = tracker.with_constraints(b, config.qp_settings()) {
            let _ = limited.step(2, &x, &x);
            let _ = limited.step(3, &DVector::zeros(2), &DVector::zeros(2));
            let _ = limited.plan_into(&mut plan);
        }
    }
}
