//! Bad input becomes a typed error, never a panic: Pinocchio exceptions, bad locks, wrong
//! sizes, NaN, unsupported joints, non-finite results.
mod common;

use common::PANDA;
use nalgebra::{DMatrix, DVector};
use recede_pinocchio::{example_robot_data_file, PinocchioError, PinocchioModel};
use recede_robot::{Dynamics, DynamicsError};
use std::path::{Path, PathBuf};

fn temp_file(name: &str, contents: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("recede-pinocchio-errors-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join(name);
    std::fs::write(&path, contents).expect("write");
    path
}

fn panda_urdf() -> PathBuf {
    example_robot_data_file(PANDA.urdf).expect("example-robot-data")
}

fn locks(names: &[(&str, f64)]) -> Vec<(String, f64)> {
    names.iter().map(|(n, v)| (n.to_string(), *v)).collect()
}

#[test]
fn a_missing_urdf_is_a_python_error() {
    let path = Path::new("/nonexistent/robot.urdf");
    match PinocchioModel::from_urdf(path, &[]) {
        Err(PinocchioError::Python { context, message }) => {
            assert_eq!(
                context,
                "pinocchio.buildModelFromUrdf(/nonexistent/robot.urdf)"
            );
            assert_eq!(
                message,
                "ValueError: The file /nonexistent/robot.urdf does not contain a valid URDF model."
            );
        }
        other => panic!("expected a Python error, got {other:?}"),
    }
}

#[test]
fn a_garbage_urdf_is_a_python_error() {
    let path = temp_file("garbage.urdf", "<robot name='x'><link name=");
    match PinocchioModel::from_urdf(&path, &[]) {
        Err(PinocchioError::Python { context, message }) => {
            assert_eq!(
                context,
                format!("pinocchio.buildModelFromUrdf({})", path.display())
            );
            assert_eq!(
                message,
                format!(
                    "ValueError: The file {} does not contain a valid URDF model.",
                    path.display()
                )
            );
        }
        other => panic!("expected a Python error, got {other:?}"),
    }
}

#[test]
fn locking_an_unknown_joint_names_the_known_ones() {
    let err = PinocchioModel::from_urdf(&panda_urdf(), &locks(&[("panda_finger_joint3", 0.0)]))
        .expect_err("no such joint");
    let mut want: Vec<String> = (1..=7).map(|i| format!("panda_joint{i}")).collect();
    want.extend(["panda_finger_joint1".into(), "panda_finger_joint2".into()]);
    match &err {
        PinocchioError::UnknownJoint { joint, known } => {
            assert_eq!(joint, "panda_finger_joint3");
            assert_eq!(known, &want);
        }
        other => panic!("expected UnknownJoint, got {other:?}"),
    }
    assert!(
        err.to_string()
            .ends_with(&format!("(joints: {})", want.join(", "))),
        "{err}"
    );
}

#[test]
fn bad_locks_are_rejected() {
    let twice = locks(&[("panda_finger_joint1", 0.0), ("panda_finger_joint1", 0.01)]);
    let err = PinocchioModel::from_urdf(&panda_urdf(), &twice).expect_err("locked twice");
    assert!(
        matches!(&err, PinocchioError::DuplicateLock { joint } if joint == "panda_finger_joint1"),
        "{err:?}"
    );
    assert!(err.to_string().ends_with("fix: list it once"), "{err}");
    let nan = locks(&[
        ("panda_finger_joint1", 0.0),
        ("panda_finger_joint2", f64::NAN),
    ]);
    let err = PinocchioModel::from_urdf(&panda_urdf(), &nan).expect_err("NaN lock");
    assert!(
        matches!(
            err,
            PinocchioError::NonFinite {
                what: "locked joint positions",
                point: None,
                index: 1
            }
        ),
        "{err:?}"
    );
}

const PLANAR_URDF: &str = r#"<?xml version="1.0"?>
<robot name="planar_base">
  <link name="world"/>
  <link name="base">
    <inertial><mass value="1"/><origin xyz="0 0 0"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
  </link>
  <link name="arm">
    <inertial><mass value="1"/><origin xyz="0 0 0.5"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
  </link>
  <joint name="slide" type="planar">
    <parent link="world"/><child link="base"/><axis xyz="0 0 1"/>
  </joint>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="arm"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="10" velocity="5"/>
  </joint>
</robot>
"#;

#[test]
fn unsupported_joints_are_named() {
    let path = temp_file("planar.urdf", PLANAR_URDF);
    for locked in [vec![], locks(&[("slide", 0.0)])] {
        // A planar joint cannot be locked at one number either.
        let err = PinocchioModel::from_urdf(&path, &locked).expect_err("planar joint");
        assert!(
            matches!(
                &err,
                PinocchioError::UnsupportedJoint { joint, kind }
                    if joint == "slide" && kind == "JointModelPlanar"
            ),
            "{err:?}"
        );
        assert!(
            err.to_string()
                .ends_with("fix: lock it or use a fixed-base arm"),
            "{err}"
        );
    }
}

#[test]
fn wrong_sizes_and_nan_are_typed_errors() {
    let mut model = common::load(&PANDA);
    let q = model.neutral();
    let v = DVector::zeros(7);
    let short = DVector::zeros(6);
    assert!(matches!(
        model.aba(&q, &v, &short),
        Err(DynamicsError::DimensionMismatch {
            what: "tau",
            expected: 7,
            got: 6
        })
    ));
    assert!(matches!(
        model.linearize(&short, &v, &v),
        Err(DynamicsError::DimensionMismatch {
            what: "q",
            expected: 7,
            got: 6
        })
    ));
    let mut nan = v.clone();
    nan[4] = f64::NAN;
    assert!(matches!(
        model.rnea(&q, &nan, &v),
        Err(DynamicsError::NonFinite {
            what: "v",
            index: 4
        })
    ));
    let mut inf = q.clone();
    inf[2] = f64::INFINITY;
    assert!(matches!(
        model.mass_matrix(&inf),
        Err(DynamicsError::NonFinite {
            what: "q",
            index: 2
        })
    ));
    assert!(matches!(
        model.coriolis(&q, &short),
        Err(DynamicsError::DimensionMismatch {
            what: "v",
            expected: 7,
            got: 6
        })
    ));
    assert!(matches!(
        model.gravity(&short),
        Err(DynamicsError::DimensionMismatch {
            what: "q",
            expected: 7,
            got: 6
        })
    ));

    // Batches name the offending point; through the trait they travel as Backend.
    let pts = vec![
        (q.clone(), v.clone(), v.clone()),
        (q.clone(), short.clone(), v.clone()),
    ];
    match model.linearize_batch(&pts) {
        Err(DynamicsError::Backend(e)) => assert!(matches!(
            e.downcast_ref::<PinocchioError>(),
            Some(PinocchioError::DimensionMismatch {
                what: "v",
                point: Some(1),
                expected: 7,
                got: 6
            })
        )),
        other => panic!("expected Backend(DimensionMismatch), got {other:?}"),
    }
    let qs = DMatrix::from_columns(&[q.clone(), q.clone(), q.clone()]);
    let mut vs = DMatrix::zeros(7, 3);
    vs[(5, 2)] = f64::NAN;
    assert!(matches!(
        model.linearize_batch_arrays(&qs, &vs, &vs),
        Err(PinocchioError::NonFinite {
            what: "v",
            point: Some(2),
            index: 5
        })
    ));
    assert!(matches!(
        model.rnea_batch_arrays(&qs, &DMatrix::zeros(7, 2), &DMatrix::zeros(7, 2)),
        Err(PinocchioError::DimensionMismatch {
            what: "number of points (columns)",
            point: None,
            expected: 3,
            got: 2
        })
    ));
    assert!(matches!(
        model.mass_matrix_batch(&DMatrix::zeros(6, 3)),
        Err(PinocchioError::DimensionMismatch {
            what: "q",
            point: None,
            expected: 7,
            got: 6
        })
    ));
}

#[test]
fn non_finite_results_are_reported() {
    // v = 1e200 overflows the velocity products inside Pinocchio.
    let mut model = common::load(&PANDA);
    let q = model.neutral();
    let v = DVector::from_element(7, 1e200);
    let tau = DVector::zeros(7);
    let at_rest = model.aba(&q, &DVector::zeros(7), &tau).expect("finite");
    assert!(matches!(
        model.aba(&q, &v, &tau),
        Err(DynamicsError::NonFiniteResult {
            what: "pinocchio.aba"
        })
    ));
    assert!(matches!(
        model.linearize(&q, &v, &tau),
        Err(DynamicsError::NonFiniteResult {
            what: "computeABADerivatives"
        })
    ));
    let mut out = recede_robot::ContinuousLinearization::zeros(7);
    assert!(matches!(
        model.linearize_at_acceleration_point_into(&q, &v, &tau, &mut out),
        Err(PinocchioError::NonFiniteResult {
            what: "computeRNEADerivatives",
            point: None
        })
    ));
    let qs = DMatrix::from_columns(&[q.clone(), q.clone()]);
    let vs = DMatrix::from_columns(&[DVector::zeros(7), v.clone()]);
    assert!(matches!(
        model.rnea_batch_arrays(&qs, &vs, &DMatrix::zeros(7, 2)),
        Err(PinocchioError::NonFiniteResult {
            what: "pinocchio.rnea (batch)",
            point: Some(1)
        })
    ));
    // The model is still usable afterwards: the same bits as before the failures.
    assert_eq!(
        model.aba(&q, &DVector::zeros(7), &tau).expect("finite"),
        at_rest
    );
}

#[test]
fn a_missing_example_robot_data_file_is_an_error() {
    match example_robot_data_file("no_such_description/robot.urdf") {
        Err(PinocchioError::Python { context, message }) => {
            assert_eq!(
                context,
                r#"example_robot_data.getModelPath("no_such_description/robot.urdf")"#
            );
            assert_eq!(message, "OSError: no_such_description/robot.urdf not found");
        }
        other => panic!("expected a Python error, got {other:?}"),
    }
}
