//! Hostile arguments to the public functions outside the URDF reader: each is a typed error
//! that names the value, never a panic, an abort or an allocation the size of the input.
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use recede_robot::linearization::{discrete_defect, discrete_defects, linearize_stage};
use recede_robot::simulate::{check_period, rk4_step, MAX_SUBSTEPS};
use recede_robot::trajectory::{first_limit_excess, sinusoid_within_limits, MAX_NODES};
use recede_robot::{
    linearize_trajectory, ContinuousLinearization, DynamicsError, JointPath, LessonJoint,
    MinimumJerk, NominalTrajectory, PlanarTwoLink, RobotModel, SampledPath, Sinusoid, MAX_DOF,
};

fn arm() -> PlanarTwoLink {
    PlanarTwoLink::default()
}

fn sine() -> Sinusoid {
    Sinusoid {
        center: DVector::from_vec(vec![0.2, -0.3]),
        amplitude: DVector::from_vec(vec![0.5, 0.4]),
        frequency: DVector::from_vec(vec![0.8, 1.3]),
    }
}

fn nominal(nodes: usize) -> NominalTrajectory {
    NominalTrajectory::sample(&arm(), &sine(), 0.01, nodes).unwrap()
}

fn planar_model() -> RobotModel {
    let text = std::fs::read_to_string(
        recede_robot::registry::project_robots_dir().join("planar_2link.urdf"),
    )
    .unwrap();
    RobotModel::from_urdf_str(&text, &Default::default()).unwrap()
}

#[test]
fn sample_refuses_more_nodes_than_max_nodes_before_allocating() {
    for nodes in [usize::MAX, usize::MAX / 2, MAX_NODES + 1] {
        match NominalTrajectory::sample(&arm(), &sine(), 0.01, nodes) {
            Err(DynamicsError::TooLarge {
                what: "nominal nodes",
                value,
                max: MAX_NODES,
                ..
            }) => assert_eq!(value, nodes),
            other => panic!("{nodes} nodes: {other:?}"),
        }
    }
    assert!(NominalTrajectory::sample(&arm(), &sine(), 0.01, 0)
        .unwrap()
        .is_empty());
}

#[test]
fn sample_refuses_a_sinusoid_of_mismatched_sizes() {
    let mut path = sine();
    path.frequency = DVector::from_element(1, 1.0);
    // Evaluating it holds the joint without a frequency still, and sampling names it.
    assert_eq!(path.evaluate(0.3).0.len(), 2);
    assert!(matches!(
        NominalTrajectory::sample(&arm(), &path, 0.01, 5),
        Err(DynamicsError::DimensionMismatch {
            what: "sinusoid frequency",
            expected: 2,
            got: 1
        })
    ));
}

#[test]
fn sample_refuses_non_finite_path_parameters_and_samples() {
    let mut path = sine();
    path.amplitude[1] = f64::NAN;
    assert!(matches!(
        NominalTrajectory::sample(&arm(), &path, 0.01, 5),
        Err(DynamicsError::NonFinite {
            what: "sinusoid amplitude",
            index: 1
        })
    ));
    // A finite frequency whose (2πf)² overflows: the acceleration sample is not finite.
    let mut path = sine();
    path.frequency[0] = 1e300;
    assert!(matches!(
        NominalTrajectory::sample(&arm(), &path, 0.01, 5),
        Err(DynamicsError::NonFinite {
            what: "path acceleration",
            index: 0
        })
    ));
}

#[test]
fn sample_refuses_bad_ts() {
    for ts in [0.0, -1.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        assert!(matches!(
            NominalTrajectory::sample(&arm(), &sine(), ts, 5),
            Err(DynamicsError::InvalidParameter { what: "ts", .. })
        ));
    }
    // Tiny and huge but finite: sampled, or a typed error, never a panic.
    assert_eq!(
        NominalTrajectory::sample(&arm(), &sine(), 1e-300, 3)
            .unwrap()
            .len(),
        3
    );
    assert!(NominalTrajectory::sample(&arm(), &sine(), 1e300, 3).is_ok());
}

#[test]
fn minimum_jerk_with_waypoints_of_different_sizes_is_a_typed_error() {
    let path = MinimumJerk {
        waypoints: vec![DVector::zeros(2), DVector::zeros(3)],
        segment_duration: 1.0,
    };
    // Evaluating does not panic, sampling names the waypoint.
    let _ = path.evaluate(0.5);
    assert!(matches!(
        NominalTrajectory::sample(&arm(), &path, 0.01, 5),
        Err(DynamicsError::DimensionMismatch {
            what: "waypoint",
            expected: 2,
            got: 3
        })
    ));
    for duration in [0.0, -1.0, f64::NAN, f64::NEG_INFINITY] {
        let path = MinimumJerk {
            waypoints: vec![DVector::zeros(2), DVector::from_element(2, 1.0)],
            segment_duration: duration,
        };
        match NominalTrajectory::sample(&arm(), &path, 0.01, 5) {
            Err(DynamicsError::OutOfRange {
                what: "segment duration",
                value,
                ..
            }) => assert_eq!(value.to_bits(), duration.to_bits()),
            other => panic!("duration {duration}: {other:?}"),
        }
    }
    // Infinity: the move never starts, the path rests at the first waypoint.
    let resting = MinimumJerk {
        waypoints: vec![DVector::from_element(2, 0.1), DVector::from_element(2, 1.0)],
        segment_duration: f64::INFINITY,
    };
    let nominal = NominalTrajectory::sample(&arm(), &resting, 0.01, 3).unwrap();
    assert_eq!(nominal.theta[2], DVector::from_element(2, 0.1));
}

#[test]
fn sampled_path_refuses_times_whose_shift_overflows_or_merges() {
    let two = || vec![DVector::zeros(1), DVector::from_element(1, 1.0)];
    // -1e308 … 1e308: t − t₀ overflows to inf.
    let err = SampledPath::new(&[-1e308, 1e308], two(), None, None).unwrap_err();
    assert!(matches!(err, DynamicsError::OutOfRange { .. }), "{err:?}");
    assert!(err.to_string().contains("inf"), "{err}");
    // Two times one ulp apart, far from the first: the shift merges them.
    let t1 = 1.0f64;
    let t2 = f64::from_bits(t1.to_bits() + 1);
    let three = vec![DVector::zeros(1); 3];
    assert!(matches!(
        SampledPath::new(&[-1e20, t1, t2], three, None, None),
        Err(DynamicsError::OutOfRange { .. })
    ));
}

#[test]
fn sampled_path_refuses_curvature_that_overflows() {
    let theta = vec![
        DVector::zeros(1),
        DVector::from_element(1, 1e300),
        DVector::zeros(1),
    ];
    assert!(matches!(
        SampledPath::new(&[0.0, 1e-300, 2e-300], theta, None, None),
        Err(DynamicsError::NonFinite { index: 0, .. })
    ));
}

#[test]
fn substeps_above_max_substeps_are_refused_before_the_loop() {
    let mut joint = LessonJoint::new(1.0).unwrap();
    let z = DVector::zeros(1);
    for substeps in [usize::MAX, usize::MAX / 2, MAX_SUBSTEPS + 1] {
        match rk4_step(&mut joint, &z, &z, &z, 0.01, substeps) {
            Err(DynamicsError::TooLarge {
                what: "substeps",
                value,
                max: MAX_SUBSTEPS,
                ..
            }) => assert_eq!(value, substeps),
            other => panic!("{substeps}: {other:?}"),
        }
    }
    assert!(check_period(0.01, MAX_SUBSTEPS).is_ok());
    let message = check_period(0.01, usize::MAX).unwrap_err().to_string();
    assert!(
        message.contains("substeps") && message.contains("1000"),
        "{message}"
    );
}

#[test]
fn stage_index_at_usize_max_is_a_typed_error() {
    let mut arm = arm();
    let nominal = nominal(4);
    let tau = DVector::zeros(2);
    for k in [3, usize::MAX, usize::MAX - 1] {
        assert!(
            matches!(
                linearize_stage(&mut arm, &nominal, k, &tau, 2),
                Err(DynamicsError::DimensionMismatch {
                    what: "stage index (needs node k + 1)",
                    expected: 3,
                    ..
                })
            ),
            "k = {k}"
        );
        assert!(matches!(
            discrete_defect(&mut arm, &nominal, k, &tau, 2),
            Err(DynamicsError::DimensionMismatch {
                what: "stage index (needs node k + 1)",
                ..
            })
        ));
    }
}

#[test]
fn nominal_with_columns_of_different_lengths_is_a_typed_error() {
    let mut arm = arm();
    let mut broken = nominal(5);
    broken.v.pop();
    let expect_v = |r: Result<_, DynamicsError>| {
        assert!(
            matches!(
                r,
                Err(DynamicsError::DimensionMismatch {
                    what: "nominal v nodes (one per q)",
                    expected: 5,
                    got: 4
                })
            ),
            "{:?}",
            r.err()
        )
    };
    expect_v(broken.inverse_dynamics(&mut arm).map(|_| ()));
    expect_v(linearize_trajectory(&mut arm, &broken, 2).map(|_| ()));
    let tau = vec![DVector::zeros(2); 5];
    expect_v(discrete_defects(&mut arm, &broken, &tau, 2).map(|_| ()));
    // Stage 3 needs v*_4, which is gone.
    assert!(matches!(
        discrete_defect(&mut arm, &broken, 3, &tau[0], 2),
        Err(DynamicsError::DimensionMismatch {
            what: "stage index (needs node k + 1)",
            ..
        })
    ));
    let mut short = nominal(5);
    short.a[2] = DVector::zeros(3);
    assert!(matches!(
        short.check(&arm),
        Err(DynamicsError::DimensionMismatch {
            what: "nominal a",
            expected: 2,
            got: 3
        })
    ));
    let mut nan = nominal(5);
    nan.ts = f64::NAN;
    assert!(matches!(
        nan.check(&arm),
        Err(DynamicsError::OutOfRange {
            what: "nominal ts",
            ..
        })
    ));
}

#[test]
fn slice_out_of_bounds_is_a_typed_error() {
    let nominal = nominal(5);
    assert_eq!(nominal.slice(1..5).unwrap().len(), 4);
    #[allow(clippy::reversed_empty_ranges)]
    for range in [0..6, 4..2, usize::MAX..usize::MAX, 3..usize::MAX] {
        assert!(
            matches!(
                nominal.slice(range.clone()),
                Err(DynamicsError::DimensionMismatch { expected: 5, .. })
            ),
            "{range:?}"
        );
    }
}

#[test]
fn limit_check_of_a_model_of_other_joints_is_a_typed_error() {
    let model = planar_model();
    let mut joint = LessonJoint::new(1.0).unwrap();
    let path = Sinusoid {
        center: DVector::zeros(1),
        amplitude: DVector::zeros(1),
        frequency: DVector::zeros(1),
    };
    let nominal = NominalTrajectory::sample(&joint, &path, 0.01, 3).unwrap();
    assert!(matches!(
        first_limit_excess(&model, &mut joint, &nominal),
        Err(DynamicsError::DimensionMismatch {
            expected: 1,
            got: 2,
            ..
        })
    ));
}

#[test]
fn sinusoid_within_limits_refuses_hostile_numbers() {
    let model = planar_model();
    let home = DVector::zeros(2);
    for (amplitude, frequency, margin, what) in [
        (f64::NAN, 1.0, 0.0, "amplitude"),
        (f64::INFINITY, 1.0, 0.0, "amplitude"),
        (0.1, -1.0, 0.0, "frequency"),
        (0.1, 1.0, f64::NAN, "margin"),
    ] {
        match sinusoid_within_limits(&model, &home, amplitude, frequency, margin) {
            Err(DynamicsError::InvalidParameter { what: got, .. }) => assert_eq!(got, what),
            other => panic!("{what}: {other:?}"),
        }
    }
    assert!(matches!(
        sinusoid_within_limits(&model, &DVector::zeros(3), 0.1, 1.0, 0.0),
        Err(DynamicsError::DimensionMismatch {
            what: "home",
            expected: 2,
            got: 3
        })
    ));
}

#[test]
fn linearization_buffers_beyond_max_dof_are_not_allocated() {
    for nv in [usize::MAX, usize::MAX / 2, MAX_DOF + 1] {
        let lin = ContinuousLinearization::zeros(nv);
        assert_eq!(lin.ac.len() + lin.bc.len() + lin.f.len(), 0);
        assert!(!lin.fits(nv));
    }
    assert!(ContinuousLinearization::zeros(3).fits(3));
}

#[test]
fn native_models_refuse_wrong_sizes_and_non_finite_inputs() {
    use recede_robot::Dynamics;
    let mut arm = arm();
    let good = DVector::zeros(2);
    let long = DVector::zeros(3);
    let nan = DVector::from_vec(vec![0.0, f64::NAN]);
    assert!(matches!(
        arm.aba(&good, &long, &good),
        Err(DynamicsError::DimensionMismatch { what: "v", .. })
    ));
    assert!(matches!(
        arm.rnea(&good, &good, &nan),
        Err(DynamicsError::NonFinite {
            what: "a",
            index: 1
        })
    ));
    let mut out = ContinuousLinearization {
        ac: DMatrix::zeros(0, 0),
        bc: DMatrix::zeros(1, 7),
        f: DVector::zeros(9),
    };
    // A misshapen buffer is replaced, not written out of bounds.
    arm.linearize_into(&good, &good, &good, &mut out).unwrap();
    assert!(out.fits(2));
    let mut joint = LessonJoint::new(1.0).unwrap();
    joint
        .linearize_into(
            &DVector::zeros(1),
            &DVector::zeros(1),
            &DVector::zeros(1),
            &mut out,
        )
        .unwrap();
    assert!(out.fits(1));
}

/// Any f64, the hostile ones much more often than chance would pick them.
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
        Just(f64::MIN_POSITIVE),
        Just(f64::MAX),
        -10.0..10.0,
        any::<f64>(),
    ]
}

fn hostile_usize() -> impl Strategy<Value = usize> {
    prop_oneof![
        Just(0usize),
        Just(1),
        Just(usize::MAX),
        Just(usize::MAX / 2),
        Just(MAX_NODES + 1),
        0usize..40,
    ]
}

fn hostile_vector() -> impl Strategy<Value = DVector<f64>> {
    prop::collection::vec(hostile_f64(), 0..4).prop_map(DVector::from_vec)
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 256,
        rng_algorithm: proptest::test_runner::RngAlgorithm::ChaCha,
        ..ProptestConfig::default()
    })]

    #[test]
    fn constructors_and_samplers_never_panic(
        center in hostile_vector(),
        amplitude in hostile_vector(),
        frequency in hostile_vector(),
        ts in hostile_f64(),
        nodes in hostile_usize(),
        substeps in hostile_usize(),
        inertia in hostile_f64(),
        times in prop::collection::vec(hostile_f64(), 0..5),
        duration in hostile_f64(),
        k in hostile_usize(),
    ) {
        let arm = arm();
        let path = Sinusoid { center: center.clone(), amplitude, frequency };
        let _ = path.evaluate(ts);
        // Few nodes whatever `nodes` is, unless it is refused before any work.
        let nodes = if nodes > 40 && nodes <= MAX_NODES { 40 } else { nodes };
        let sampled = NominalTrajectory::sample(&arm, &path, ts, nodes);
        let jerk = MinimumJerk { waypoints: vec![center.clone(), DVector::zeros(2)], segment_duration: duration };
        let _ = jerk.evaluate(ts);
        let _ = NominalTrajectory::sample(&arm, &jerk, 0.01, 4);
        let theta = times.iter().map(|&t| DVector::from_element(1, t)).collect();
        if let Ok(p) = SampledPath::new(&times, theta, None, None) {
            let _ = p.evaluate(ts);
            let _ = p.duration();
        }
        if let Ok(mut joint) = LessonJoint::new(inertia) {
            let z = DVector::zeros(1);
            let _ = rk4_step(&mut joint, &z, &z, &DVector::from_element(1, inertia), ts, substeps);
            let _ = joint.discretize(ts);
        }
        if let Ok(nominal) = sampled {
            let mut arm = arm;
            let _ = nominal.inverse_dynamics(&mut arm);
            if nominal.len() < 12 {
                let _ = linearize_trajectory(&mut arm, &nominal, substeps.min(MAX_SUBSTEPS + 1));
            }
            let _ = linearize_stage(&mut arm, &nominal, k, &DVector::zeros(2), 1);
            let _ = nominal.slice(k..k.saturating_add(2));
        }
    }
}

#[test]
fn planar_arm_with_nan_parameters_reports_non_finite_results() {
    use recede_robot::Dynamics;
    let mut arm = PlanarTwoLink {
        m2: f64::NAN,
        ..PlanarTwoLink::default()
    };
    let z = DVector::zeros(2);
    assert!(matches!(
        arm.aba(&z, &z, &z),
        Err(DynamicsError::NonFiniteResult { .. })
    ));
    assert!(matches!(
        arm.rnea(&z, &z, &z),
        Err(DynamicsError::NonFiniteResult { .. })
    ));
    let mut huge = PlanarTwoLink {
        gravity: 1e308,
        m1: 1e308,
        ..PlanarTwoLink::default()
    };
    assert!(matches!(
        huge.rnea(&z, &z, &z),
        Err(DynamicsError::NonFiniteResult { .. })
    ));
}
