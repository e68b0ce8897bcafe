//! Hostile arguments to the Pinocchio bridge: typed errors that name the value, never a
//! panic across the FFI boundary.

use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use recede::pinocchio::{PinocchioError, PinocchioModel};
use recede::robot::{Dynamics, DynamicsError};
use std::path::PathBuf;

/// A revolute joint and a continuous one (nq = 3, nv = 2): both Lie groups of the bridge.
const URDF: &str = r#"<robot name="hostile">
  <link name="base"/>
  <link name="l1"><inertial><mass value="1"/><origin xyz="0.5 0 0"/>
    <inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="l2"><inertial><mass value="0.5"/><origin xyz="0.3 0 0"/>
    <inertia ixx="0.05" iyy="0.05" izz="0.05" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <axis xyz="0 1 0"/><limit lower="-3" upper="3" velocity="5" effort="50"/></joint>
  <joint name="j2" type="continuous"><parent link="l1"/><child link="l2"/>
    <origin xyz="1 0 0"/><axis xyz="0 1 0"/><limit velocity="5" effort="50"/></joint>
</robot>"#;

fn model() -> PinocchioModel {
    let dir = std::env::temp_dir().join(format!("recede-bridge-hostile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // One file per call: the tests run in parallel, and a file being rewritten reads empty.
    static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let path: PathBuf = dir.join(format!("hostile-{n}.urdf"));
    std::fs::write(&path, URDF).unwrap();
    PinocchioModel::from_urdf(&path, &[]).unwrap()
}

#[test]
fn mismatch_parameters_out_of_range_name_the_value() {
    let model = model();
    for (scale, payload, what, shown) in [
        (0.0, 0.0, "mass scale", "0"),
        (-1e300, 0.0, "mass scale", "-1e300"),
        (f64::NAN, 0.0, "mass scale", "NaN"),
        (f64::INFINITY, 0.0, "mass scale", "inf"),
        (1.0, -0.5, "payload", "-0.5"),
        (1.0, f64::NAN, "payload", "NaN"),
    ] {
        match model.with_mismatch(scale, payload) {
            Err(e @ PinocchioError::InvalidParameter { what: got, .. }) => {
                assert_eq!(got, what);
                let message = e.to_string();
                assert!(message.contains(&format!("= {shown} ")), "{message}");
            }
            Err(other) => panic!("({scale}, {payload}): {other:?}"),
            Ok(_) => panic!("({scale}, {payload}) accepted"),
        }
    }
    // As a dynamics error it keeps the value.
    let e: DynamicsError = model.with_mismatch(-2.0, 0.0).err().unwrap().into();
    assert!(matches!(
        e,
        DynamicsError::OutOfRange {
            what: "mass scale",
            value: -2.0,
            ..
        }
    ));
}

#[test]
fn extreme_but_finite_mismatch_gives_results_or_typed_errors() {
    let model = model();
    for (scale, payload) in [(1e300, 0.0), (1e-300, 0.0), (1.0, 1e300)] {
        let mut m = model.with_mismatch(scale, payload).unwrap();
        let q = m.neutral();
        let v = DVector::zeros(2);
        let tau = DVector::from_element(2, 1.0);
        if let Ok(lin) = m.linearize(&q, &v, &tau) {
            assert!(lin.ac.iter().all(|x| x.is_finite()));
        }
        if let Ok(a) = m.aba(&q, &v, &tau) {
            assert!(a.iter().all(|x| x.is_finite()));
        }
    }
}

#[test]
fn a_continuous_joint_at_the_origin_of_the_plane_integrates_without_panic() {
    let model = model();
    let q = DVector::zeros(3); // (cos, sin) = (0, 0): no angle
    let dq = model.integrate(&q, &DVector::from_element(2, 0.3)).unwrap();
    assert!(dq.iter().all(|x| x.is_finite()));
    assert!(model
        .difference(&q, &q)
        .unwrap()
        .iter()
        .all(|x| x.is_finite()));
}

#[test]
fn batches_of_mismatched_or_zero_columns_are_typed() {
    let mut model = model();
    let q = DMatrix::zeros(3, 4);
    let v = DMatrix::zeros(2, 3);
    let tau = DMatrix::zeros(2, 4);
    assert!(matches!(
        model.linearize_batch_arrays(&q, &v, &tau),
        Err(PinocchioError::DimensionMismatch {
            what: "number of points (columns)",
            expected: 4,
            got: 3,
            ..
        })
    ));
    let empty = |rows| DMatrix::<f64>::zeros(rows, 0);
    assert!(model
        .linearize_batch_arrays(&empty(3), &empty(2), &empty(2))
        .map(|v| v.is_empty())
        .unwrap_or(true));
    assert!(model.rnea_batch(&[]).map(|v| v.is_empty()).unwrap_or(true));
}

fn hostile_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(0.0),
        Just(1e-300),
        Just(1e300),
        Just(-1e300),
        -5.0..5.0,
    ]
}

fn vector(max: usize) -> impl Strategy<Value = DVector<f64>> {
    prop::collection::vec(hostile_f64(), 0..max).prop_map(DVector::from_vec)
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 64,
        rng_algorithm: proptest::test_runner::RngAlgorithm::ChaCha,
        ..ProptestConfig::default()
    })]

    #[test]
    fn the_bridge_never_panics_on_hostile_points(
        q in vector(5),
        v in vector(4),
        x in vector(4),
        scale in hostile_f64(),
    ) {
        thread_local! {
            static MODEL: std::cell::RefCell<Option<PinocchioModel>> = const { std::cell::RefCell::new(None) };
        }
        MODEL.with(|cell| {
            let mut cell = cell.borrow_mut();
            let m = cell.get_or_insert_with(model);
            let _ = m.aba(&q, &v, &x);
            let _ = m.rnea(&q, &v, &x);
            let _ = m.linearize(&q, &v, &x);
            let _ = m.mass_matrix(&q);
            let _ = m.coriolis(&q, &v);
            let _ = m.gravity(&q);
            let _ = m.integrate(&q, &v);
            let _ = m.difference(&q, &q);
            let mut out = recede::robot::ContinuousLinearization::zeros(2);
            let _ = m.linearize_at_acceleration_into(&q, &v, &x, &x, &mut out);
            let _ = m.rnea_batch(&[(q.clone(), v.clone(), x.clone())]);
            let _ = m.with_mismatch(scale, 0.0);
        });
    }
}
