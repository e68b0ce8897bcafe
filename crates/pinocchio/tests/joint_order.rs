//! Pinocchio's joint order against the urdf-rs side (`RobotModel` or a list of names).
mod common;

use common::{KINOVA, PANDA};
use recede_pinocchio::{PinocchioError, PinocchioModel};
use recede_robot::{Inertial, Joint, JointKind, JointLimits, RobotModel};

const PANDA_JOINTS: [&str; 7] = [
    "panda_joint1",
    "panda_joint2",
    "panda_joint3",
    "panda_joint4",
    "panda_joint5",
    "panda_joint6",
    "panda_joint7",
];

#[test]
fn pinocchio_lists_the_panda_joints_in_urdf_order() {
    let model = common::load(&PANDA);
    assert_eq!(model.joint_names(), PANDA_JOINTS);
    model.check_joint_order(&PANDA_JOINTS).expect("same order");
}

#[test]
fn a_permuted_list_is_a_mismatch_at_the_first_difference() {
    let model = common::load(&PANDA);
    let mut names = PANDA_JOINTS;
    names.swap(2, 5);
    let err = model.check_joint_order(&names).expect_err("permuted");
    match &err {
        PinocchioError::JointMismatch {
            index,
            urdf,
            pinocchio,
        } => {
            assert_eq!(*index, 2);
            assert_eq!(urdf, "panda_joint6");
            assert_eq!(pinocchio, "panda_joint3");
        }
        other => panic!("expected JointMismatch, got {other:?}"),
    }
    assert!(
        err.to_string()
            .ends_with("must list the moving joints in the same (depth-first) order"),
        "{err}"
    );
}

#[test]
fn a_list_with_the_fingers_is_a_count_mismatch() {
    let model = common::load(&PANDA);
    let mut names = PANDA_JOINTS.to_vec();
    names.push("panda_finger_joint1");
    let err = model
        .check_joint_order(&names)
        .expect_err("one joint too many");
    match &err {
        PinocchioError::JointCountMismatch {
            urdf: 8,
            pinocchio: 7,
            urdf_names,
            pinocchio_names,
        } => {
            assert_eq!(urdf_names, &names);
            assert_eq!(pinocchio_names, &PANDA_JOINTS);
        }
        other => panic!("expected JointCountMismatch, got {other:?}"),
    }
    assert!(
        err.to_string()
            .ends_with("fix: lock the same joints on both sides"),
        "{err}"
    );
}

/// A `RobotModel` with Pinocchio's joints (only names, kinds and locks matter here).
fn robot_model(model: &PinocchioModel, locked: Vec<(String, f64)>) -> RobotModel {
    let limits = JointLimits {
        lower: -1.0,
        upper: 1.0,
        velocity: 1.0,
        effort: 1.0,
    };
    let no_mass = Inertial {
        mass: 0.0,
        com: [0.0; 3],
        inertia: [[0.0; 3]; 3],
    };
    RobotModel {
        name: "test".into(),
        root_link: "base".into(),
        joints: model
            .joints()
            .iter()
            .map(|j| Joint {
                name: j.name.clone(),
                kind: j.kind,
                parent_link: String::new(),
                child_link: String::new(),
                axis: [0.0, 0.0, 1.0],
                limits,
                damping: 0.0,
                friction: 0.0,
            })
            .collect(),
        links: Vec::new(),
        base: no_mass,
        locked,
        warnings: Vec::new(),
    }
}

#[test]
fn joint_kinds_are_checked() {
    let model = common::load(&KINOVA);
    let mut joints: Vec<(&str, JointKind)> = model
        .joints()
        .iter()
        .map(|j| (j.name.as_str(), j.kind))
        .collect();
    model.check_joints(&joints).expect("same joints");
    model
        .check_robot_model(&robot_model(&model, Vec::new()))
        .expect("same joints");
    // Kinova's first joint is continuous; a URDF side calling it revolute disagrees.
    joints[0].1 = JointKind::Revolute;
    match model.check_joints(&joints) {
        Err(PinocchioError::JointKindMismatch {
            joint,
            urdf,
            pinocchio,
        }) => {
            assert_eq!(joint, "j2s6s200_joint_1");
            assert_eq!(
                (urdf, pinocchio),
                (JointKind::Revolute, JointKind::Continuous)
            );
        }
        other => panic!("expected JointKindMismatch, got {other:?}"),
    }
}

#[test]
fn from_robot_model_uses_its_locks_and_checks_the_order() {
    let panda = common::load(&PANDA);
    let locked = vec![
        ("panda_finger_joint1".to_string(), 0.0),
        ("panda_finger_joint2".to_string(), 0.0),
    ];
    let robot = robot_model(&panda, locked);
    let model = PinocchioModel::from_robot_model(panda.urdf_path(), &robot).expect("consistent");
    assert_eq!(model.joint_names(), PANDA_JOINTS);
    assert_eq!(model.locked(), robot.locked.as_slice());

    let mut reversed = robot.clone();
    reversed.joints.reverse();
    let err = PinocchioModel::from_robot_model(panda.urdf_path(), &reversed)
        .expect_err("reversed joints");
    assert!(
        matches!(
            &err,
            PinocchioError::JointMismatch { index: 0, urdf, pinocchio }
                if urdf == "panda_joint7" && pinocchio == "panda_joint1"
        ),
        "{err:?}"
    );
}
