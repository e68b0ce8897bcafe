//! The bad-URDF corpus (`tests/urdf/`, one file per case): every case is a typed error
//! whose message names the culprit and the fix; degenerate limits load with warnings;
//! locks and overrides are checked; nothing panics.
use std::path::PathBuf;
use std::time::{Duration, Instant};

use proptest::prelude::*;
use recede_robot::urdf::{LimitOverride, LoadOptions};
use recede_robot::{JointKind, RobotError, RobotModel};

fn corpus(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/urdf")
        .join(name)
}

fn load(name: &str) -> Result<RobotModel, RobotError> {
    RobotModel::from_urdf_file(corpus(name), &LoadOptions::default())
}

fn load_with(name: &str, options: &LoadOptions) -> Result<RobotModel, RobotError> {
    RobotModel::from_urdf_file(corpus(name), options)
}

/// The error of loading `name`, with its message checked for every `needle`.
fn error(name: &str, needles: &[&str]) -> RobotError {
    let e = match load(name) {
        Ok(m) => panic!("{name} loaded as {:?}, expected an error", m.joint_names()),
        Err(e) => e,
    };
    let message = e.to_string();
    for needle in needles {
        assert!(
            message.contains(needle),
            "{name}: message {message:?} lacks {needle:?}"
        );
    }
    e
}

#[test]
fn the_valid_base_case_loads() {
    let m = load("valid_2dof.urdf").unwrap();
    assert_eq!(m.joint_names(), ["joint1", "joint2"]);
    assert_eq!((m.dof(), m.nq()), (2, 2));
    assert_eq!(m.root_link, "base");
    assert!(m.warnings.is_empty(), "{:?}", m.warnings);
    assert_eq!(m.joints[1].axis, [0.0, 1.0, 0.0]);
}

#[test]
fn missing_file_names_the_path() {
    let path = corpus("does_not_exist.urdf");
    match RobotModel::from_urdf_file(&path, &LoadOptions::default()) {
        Err(e @ RobotError::FileNotFound { .. }) => {
            assert!(e.to_string().contains("does_not_exist.urdf"), "{e}")
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn empty_file() {
    assert!(matches!(
        error("empty.urdf", &["empty"]),
        RobotError::EmptyFile
    ));
    assert!(matches!(
        RobotModel::from_urdf_str(" \n\t ", &LoadOptions::default()),
        Err(RobotError::EmptyFile)
    ));
}

#[test]
fn malformed_xml_gives_the_line() {
    match error("malformed_xml.urdf", &["malformed XML", "line 4"]) {
        RobotError::MalformedXml { line, .. } => assert_eq!(line, 4),
        e => panic!("{e:?}"),
    }
}

#[test]
fn root_element_must_be_robot() {
    match error("not_a_robot.urdf", &["<model>"]) {
        RobotError::NotUrdf { root } => assert_eq!(root, "model"),
        e => panic!("{e:?}"),
    }
}

#[test]
fn unknown_links() {
    match error("unknown_parent_link.urdf", &["joint2", "link9", "parent"]) {
        RobotError::UnknownLink { joint, link, role } => assert_eq!(
            (joint.as_str(), link.as_str(), role),
            ("joint2", "link9", "parent")
        ),
        e => panic!("{e:?}"),
    }
    match error("unknown_child_link.urdf", &["joint2", "link9", "child"]) {
        RobotError::UnknownLink { role, .. } => assert_eq!(role, "child"),
        e => panic!("{e:?}"),
    }
}

#[test]
fn duplicate_names() {
    assert!(
        matches!(error("duplicate_link.urdf", &["link1", "unique"]), RobotError::DuplicateLink { name } if name == "link1")
    );
    assert!(
        matches!(error("duplicate_joint.urdf", &["joint1", "unique"]), RobotError::DuplicateJoint { name } if name == "joint1")
    );
}

#[test]
fn cycles_and_closed_chains() {
    match error("cycle.urdf", &["cycle", "tree"]) {
        RobotError::Cycle { links } => assert_eq!(links, ["link1", "link2"]),
        e => panic!("{e:?}"),
    }
    match error("cycle_detached.urdf", &["cycle"]) {
        RobotError::Cycle { links } => assert_eq!(links, ["a", "b"]),
        e => panic!("{e:?}"),
    }
    match error("closed_chain.urdf", &["link2", "closed kinematic chain"]) {
        RobotError::ClosedChain { link, joints } => {
            assert_eq!(link, "link2");
            assert_eq!(joints, ["joint2", "joint3"]);
        }
        e => panic!("{e:?}"),
    }
}

#[test]
fn several_roots() {
    match error("several_roots.urdf", &["'base'", "'base2'", "exactly one"]) {
        RobotError::SeveralRoots { roots } => assert_eq!(roots, ["base", "base2"]),
        e => panic!("{e:?}"),
    }
}

#[test]
fn unsupported_joint_types() {
    assert!(
        matches!(error("floating_joint.urdf", &["float", "fixed-base"]), RobotError::FloatingJoint { joint } if joint == "float")
    );
    assert!(
        matches!(error("planar_joint.urdf", &["joint2", "planar"]), RobotError::PlanarJoint { joint } if joint == "joint2")
    );
    match error("unknown_joint_type.urdf", &["joint2", "hinge", "revolute"]) {
        RobotError::UnknownJointType { joint, kind } => {
            assert_eq!((joint.as_str(), kind.as_str()), ("joint2", "hinge"))
        }
        e => panic!("{e:?}"),
    }
}

#[test]
fn mimic_joint_is_refused_unless_locked() {
    match error(
        "mimic_joint.urdf",
        &["joint2", "joint1", "not supported", "lock"],
    ) {
        RobotError::MimicJoint { joint, mimicked } => {
            assert_eq!((joint.as_str(), mimicked.as_str()), ("joint2", "joint1"))
        }
        e => panic!("{e:?}"),
    }
    let m = load_with(
        "mimic_joint.urdf",
        &LoadOptions::default().lock("joint2", 0.5),
    )
    .unwrap();
    assert_eq!(m.joint_names(), ["joint1"]);
    assert_eq!(m.locked, [("joint2".to_string(), 0.5)]);
    // link2 is merged into joint1's body.
    assert_eq!(m.links[0].merged_links, ["link2"]);
    assert_eq!(m.links[0].body.mass, 2.0);
}

#[test]
fn inertial_checks() {
    assert!(matches!(
        error("missing_inertial.urdf", &["link2", "joint2", "<inertial>"]),
        RobotError::MissingInertial { joint, link } if joint == "joint2" && link == "link2"
    ));
    assert!(
        matches!(error("zero_mass.urdf", &["link2", "mass 0"]), RobotError::NonPositiveMass { mass, .. } if mass == 0.0)
    );
    assert!(
        matches!(error("negative_mass.urdf", &["link2"]), RobotError::NonPositiveMass { mass, .. } if mass == -1.0)
    );
    match error(
        "inertia_not_positive_definite.urdf",
        &["link2", "positive definite"],
    ) {
        RobotError::InertiaNotPositiveDefinite { link, principal } => {
            assert_eq!(link, "link2");
            // Eigenvalues of [[0.01, 0.02], [0.02, 0.01]] ⊕ 0.01: -0.01, 0.01, 0.03 (a 3×3 solve: ~1e-17).
            for (got, want) in principal.iter().zip([-0.01, 0.01, 0.03]) {
                assert!((got - want).abs() < 1e-15, "{principal:?}");
            }
        }
        e => panic!("{e:?}"),
    }
    match error("inertia_triangle.urdf", &["link2", "triangle inequality"]) {
        RobotError::InertiaTriangleInequality { link, principal } => {
            assert_eq!(link, "link2");
            assert_eq!(principal, [0.01, 0.01, 0.05]);
        }
        e => panic!("{e:?}"),
    }
}

#[test]
fn zero_axis() {
    assert!(
        matches!(error("zero_axis.urdf", &["joint2", "zero axis"]), RobotError::ZeroAxis { joint, .. } if joint == "joint2")
    );
}

#[test]
fn non_finite_numbers_everywhere() {
    for (file, element, attribute) in [
        ("nan_origin.urdf", "joint 'joint2' <origin>", "xyz"),
        ("inf_axis.urdf", "joint 'joint2' <axis>", "xyz"),
        ("nan_limit.urdf", "joint 'joint2' <limit>", "upper"),
        ("inf_mass.urdf", "link 'link2' <inertial> <mass>", "value"),
        (
            "nan_inertia.urdf",
            "link 'link2' <inertial> <inertia>",
            "izz",
        ),
    ] {
        match error(file, &["not finite"]) {
            RobotError::NonFinite {
                element: e,
                attribute: a,
                line,
                ..
            } => {
                assert_eq!((e.as_str(), a.as_str()), (element, attribute), "{file}");
                assert!(line.is_some(), "{file}");
            }
            e => panic!("{file}: {e:?}"),
        }
    }
    match error("invalid_number.urdf", &["zero", "3 number"]) {
        RobotError::InvalidNumber {
            attribute,
            expected,
            ..
        } => assert_eq!((attribute.as_str(), expected), ("xyz", 3)),
        e => panic!("{e:?}"),
    }
}

#[test]
fn non_finite_in_a_parsed_robot() {
    // TryFrom sees what urdf-rs parsed: NaN reaches it through urdf-rs's float parsing.
    let text = std::fs::read_to_string(corpus("valid_2dof.urdf")).unwrap();
    let mut robot = urdf_rs::read_from_string(&text).unwrap();
    robot.joints[1].origin.rpy.0[2] = f64::NAN;
    match RobotModel::try_from(&robot) {
        Err(RobotError::NonFinite {
            element,
            attribute,
            line,
            ..
        }) => {
            assert_eq!(
                (element.as_str(), attribute.as_str(), line),
                ("joint 'joint2' <origin>", "rpy", None)
            );
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn missing_limits() {
    for (file, kind) in [
        ("missing_limit.urdf", JointKind::Revolute),
        ("missing_limit_prismatic.urdf", JointKind::Prismatic),
    ] {
        match error(file, &["joint2", "<limit"]) {
            RobotError::MissingLimit { joint, kind: k } => {
                assert_eq!((joint.as_str(), k), ("joint2", kind))
            }
            e => panic!("{file}: {e:?}"),
        }
    }
}

#[test]
fn missing_attributes_and_elements() {
    match error("missing_joint_type.urdf", &["joint2", "type"]) {
        RobotError::MissingAttribute { attribute, .. } => assert_eq!(attribute, "type"),
        e => panic!("{e:?}"),
    }
    match error("missing_child_element.urdf", &["joint2", "<child>"]) {
        RobotError::MissingElement { element, .. } => assert_eq!(element, "child"),
        e => panic!("{e:?}"),
    }
}

#[test]
fn no_links_and_no_moving_joints() {
    assert!(matches!(
        error("no_links.urdf", &["no <link>"]),
        RobotError::NoLinks { .. }
    ));
    assert!(matches!(
        error("no_moving_joint.urdf", &["no moving joint"]),
        RobotError::NoMovingJoints { locked: 0, .. }
    ));
    let all_locked = LoadOptions::default()
        .lock("joint1", 0.0)
        .lock("joint2", 0.0);
    match load_with("valid_2dof.urdf", &all_locked) {
        Err(e @ RobotError::NoMovingJoints { locked: 2, .. }) => {
            assert!(e.to_string().contains("after locking 2"), "{e}")
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn unknown_joint_in_lock_or_override_lists_the_known_joints() {
    for options in [
        LoadOptions::default().lock("joint3", 0.0),
        LoadOptions::default().limit_override(LimitOverride {
            velocity: Some(1.0),
            ..LimitOverride::new("joint3")
        }),
    ] {
        match load_with("valid_2dof.urdf", &options) {
            Err(e @ RobotError::UnknownJoint { .. }) => {
                let message = e.to_string();
                assert!(
                    message.contains("joint3") && message.contains("joint1, joint2"),
                    "{message}"
                );
                let RobotError::UnknownJoint { known, .. } = e else {
                    unreachable!()
                };
                assert_eq!(known, ["joint1", "joint2"]);
            }
            other => panic!("{other:?}"),
        }
    }
}

#[test]
fn locks_are_checked_against_limits() {
    for position in [2.5, -2.000001, f64::NAN, f64::INFINITY] {
        match load_with(
            "valid_2dof.urdf",
            &LoadOptions::default().lock("joint2", position),
        ) {
            Err(RobotError::LockOutsideLimits {
                joint,
                lower,
                upper,
                ..
            }) => assert_eq!((joint.as_str(), lower, upper), ("joint2", -2.0, 2.0)),
            other => panic!("{position}: {other:?}"),
        }
    }
    // On the bound is inside.
    let m = load_with(
        "valid_2dof.urdf",
        &LoadOptions::default().lock("joint2", 2.0),
    )
    .unwrap();
    assert_eq!(m.locked, [("joint2".to_string(), 2.0)]);
    // Widening the limits makes the lock valid (overrides come first).
    let widened = LoadOptions::default()
        .lock("joint2", 2.5)
        .limit_override(LimitOverride {
            upper: Some(3.0),
            ..LimitOverride::new("joint2")
        });
    assert_eq!(
        load_with("valid_2dof.urdf", &widened)
            .unwrap()
            .joint_names(),
        ["joint1"]
    );
    let twice = LoadOptions::default()
        .lock("joint2", 0.0)
        .lock("joint2", 0.1);
    assert!(
        matches!(load_with("valid_2dof.urdf", &twice), Err(RobotError::LockedTwice { joint }) if joint == "joint2")
    );
}

#[test]
fn degenerate_limits_load_unbounded_with_one_warning_per_joint() {
    let m = load("degenerate_limits.urdf").unwrap();
    let inf = f64::INFINITY;
    let l1 = m.joints[0].limits;
    assert_eq!(
        (l1.lower, l1.upper, l1.velocity, l1.effort),
        (-inf, inf, inf, inf)
    );
    let l2 = m.joints[1].limits;
    assert_eq!(
        (l2.lower, l2.upper, l2.velocity, l2.effort),
        (-1.0, 1.0, 3.0, inf)
    );
    assert_eq!(m.warnings.len(), 2, "{:?}", m.warnings);
    assert!(
        m.warnings[0].contains("joint1") && m.warnings[0].contains("lower = 0 >= upper = 0"),
        "{}",
        m.warnings[0]
    );
    assert!(
        m.warnings[0].contains("velocity = 0") && m.warnings[0].contains("effort = 0"),
        "{}",
        m.warnings[0]
    );
    assert!(
        m.warnings[0].contains("limit override"),
        "{}",
        m.warnings[0]
    );
    assert!(
        m.warnings[1].contains("joint2")
            && m.warnings[1].contains("effort")
            && !m.warnings[1].contains("velocity ="),
        "{}",
        m.warnings[1]
    );
}

#[test]
fn overrides_apply_after_the_degenerate_rule() {
    let options = LoadOptions::default()
        .limit_override(LimitOverride {
            lower: Some(-1.5),
            upper: Some(1.5),
            velocity: Some(4.0),
            effort: Some(20.0),
            ..LimitOverride::new("joint1")
        })
        .limit_override(LimitOverride {
            velocity: Some(5.0),
            ..LimitOverride::new("joint2")
        });
    let m = load_with("degenerate_limits.urdf", &options).unwrap();
    let l1 = m.joints[0].limits;
    assert_eq!(
        (l1.lower, l1.upper, l1.velocity, l1.effort),
        (-1.5, 1.5, 4.0, 20.0)
    );
    // joint2's effort stays degenerate: its warning stays, joint1's is gone.
    assert_eq!(m.warnings.len(), 1, "{:?}", m.warnings);
    assert!(m.warnings[0].contains("joint2"));
    assert_eq!(m.joints[1].limits.velocity, 5.0);

    for (o, needle) in [
        (
            LimitOverride {
                lower: Some(f64::NAN),
                ..LimitOverride::new("joint2")
            },
            "NaN",
        ),
        (
            LimitOverride {
                velocity: Some(0.0),
                ..LimitOverride::new("joint2")
            },
            "must be > 0",
        ),
        (
            LimitOverride {
                lower: Some(1.0),
                ..LimitOverride::new("joint2")
            },
            "below upper",
        ),
    ] {
        match load_with(
            "degenerate_limits.urdf",
            &LoadOptions::default().limit_override(o),
        ) {
            Err(e @ RobotError::InvalidLimitOverride { .. }) => {
                assert!(e.to_string().contains(needle), "{e}")
            }
            other => panic!("{needle}: {other:?}"),
        }
    }
}

#[test]
fn continuous_joints_have_no_position_limits() {
    let m = load("continuous_and_prismatic.urdf").unwrap();
    assert_eq!(m.joints[0].kind, JointKind::Continuous);
    assert_eq!(m.joints[1].kind, JointKind::Prismatic);
    assert_eq!((m.nq(), m.dof()), (3, 2));
    let l = m.joints[0].limits;
    assert_eq!(
        (l.lower, l.upper, l.velocity, l.effort),
        (f64::NEG_INFINITY, f64::INFINITY, 2.0, 10.0)
    );
    let o = LimitOverride {
        upper: Some(1.0),
        ..LimitOverride::new("joint1")
    };
    match load_with(
        "continuous_and_prismatic.urdf",
        &LoadOptions::default().limit_override(o),
    ) {
        Err(RobotError::InvalidLimitOverride { joint, reason }) => {
            assert_eq!(joint, "joint1");
            assert!(
                reason.contains("override velocity and effort only, or make the joint revolute"),
                "{reason}"
            );
        }
        other => panic!("{other:?}"),
    }
    // Any finite lock position is inside an unbounded joint.
    let m = load_with(
        "continuous_and_prismatic.urdf",
        &LoadOptions::default().lock("joint1", 10.0),
    )
    .unwrap();
    assert_eq!(m.joint_names(), ["joint2"]);
    assert_eq!(m.locked, [("joint1".to_string(), 10.0)]);
}

#[test]
fn namespaced_and_repeated_elements_are_read_as_urdfdom_reads_them() {
    // Pinocchio 4.1 (urdfdom) on these files: joint2 limits [-2, 2], velocity 2, effort 10;
    // `<x:...>` elements and attributes ignored, the first of two <limit> read.
    for file in ["namespaced_elements.urdf", "two_limits.urdf"] {
        let m = load(file).unwrap();
        assert_eq!(m.joint_names(), ["joint1", "joint2"], "{file}");
        assert_eq!(m.links.len(), 2, "{file}");
        let l = m.joints[1].limits;
        assert_eq!(
            (l.lower, l.upper, l.velocity, l.effort),
            (-2.0, 2.0, 2.0, 10.0),
            "{file}"
        );
    }
    // <lower> and <upper> child elements are not the attributes: lower = upper = 0.
    let m = load("limit_child_elements.urdf").unwrap();
    assert_eq!(m.warnings.len(), 1);
    assert!(
        m.warnings[0].contains("joint2") && m.warnings[0].contains("lower = 0 >= upper = 0"),
        "{}",
        m.warnings[0]
    );
    let m = load("latin1_declaration.urdf").unwrap();
    assert_eq!(m.links[0].name, "lïnk1");
    let m = load("tiny_number.urdf").unwrap();
    assert_eq!(m.links[1].placement.translation, [0.0, 0.0, 0.2]);
}

/// What loading a corpus file must give.
enum Outcome {
    /// A model with `dof` moving joints and `warnings` load warnings.
    Loads { dof: usize, warnings: usize },
    /// An error of the variant and fields `is`, whose message names the fix `fix`.
    Fails {
        is: fn(&RobotError) -> bool,
        fix: &'static str,
    },
}

/// Every file of `tests/urdf/`, with its expected outcome.
fn corpus_outcomes() -> Vec<(&'static str, Outcome)> {
    use Outcome::{Fails, Loads};
    use RobotError as E;
    vec![
        ("valid_2dof.urdf", Loads { dof: 2, warnings: 0 }),
        ("continuous_and_prismatic.urdf", Loads { dof: 2, warnings: 0 }),
        ("degenerate_limits.urdf", Loads { dof: 2, warnings: 2 }),
        ("doctype.urdf", Loads { dof: 2, warnings: 0 }),
        ("latin1_declaration.urdf", Loads { dof: 2, warnings: 0 }),
        ("limit_child_elements.urdf", Loads { dof: 2, warnings: 1 }),
        ("namespaced_elements.urdf", Loads { dof: 2, warnings: 0 }),
        ("tiny_number.urdf", Loads { dof: 2, warnings: 0 }),
        ("two_limits.urdf", Loads { dof: 2, warnings: 0 }),
        (
            "billion_laughs.urdf",
            Fails {
                is: |e| matches!(e, E::XmlEntity { line: 3 }),
                fix: "write the values out in place",
            },
        ),
        (
            "deep_nesting.urdf",
            Fails {
                is: |e| matches!(e, E::TooDeep { line: 5, max: 498 }),
                fix: "check the markup (unclosed tags)",
            },
        ),
        (
            "entity.urdf",
            Fails {
                is: |e| matches!(e, E::XmlEntity { line: 3 }),
                fix: "does not expand entities",
            },
        ),
        (
            "huge_negative_limit.urdf",
            Fails {
                is: |e| matches!(e, E::NonFinite { element, attribute, line: Some(_), .. } if element == "joint 'joint2' <limit>" && attribute == "lower"),
                fix: "every number in a URDF must be finite",
            },
        ),
        (
            "huge_number.urdf",
            Fails {
                is: |e| matches!(e, E::NonFinite { element, attribute, value, line: Some(_) } if element == "joint 'joint2' <origin>" && attribute == "xyz" && value == "0 0 1e400"),
                fix: "every number in a URDF must be finite",
            },
        ),
        (
            "nan_axis.urdf",
            Fails {
                is: |e| matches!(e, E::NonFinite { element, attribute, line: Some(_), .. } if element == "joint 'joint2' <axis>" && attribute == "xyz"),
                fix: "every number in a URDF must be finite",
            },
        ),
        (
            "nan_dynamics.urdf",
            Fails {
                is: |e| matches!(e, E::NonFinite { element, attribute, line: Some(_), .. } if element == "joint 'joint2' <dynamics>" && attribute == "damping"),
                fix: "every number in a URDF must be finite",
            },
        ),
        (
            "nan_inertial_origin.urdf",
            Fails {
                is: |e| matches!(e, E::NonFinite { element, attribute, line: Some(_), .. } if element == "link 'link2' <inertial> <origin>" && attribute == "rpy"),
                fix: "every number in a URDF must be finite",
            },
        ),
        (
            "nan_joint_rpy.urdf",
            Fails {
                is: |e| matches!(e, E::NonFinite { element, attribute, line: Some(_), .. } if element == "joint 'joint2' <origin>" && attribute == "rpy"),
                fix: "every number in a URDF must be finite",
            },
        ),
        (
            "nan_limit_velocity.urdf",
            Fails {
                is: |e| matches!(e, E::NonFinite { element, attribute, line: Some(_), .. } if element == "joint 'joint2' <limit>" && attribute == "velocity"),
                fix: "every number in a URDF must be finite",
            },
        ),
        (
            "nan_mass.urdf",
            Fails {
                is: |e| matches!(e, E::NonFinite { element, attribute, line: Some(_), .. } if element == "link 'link2' <inertial> <mass>" && attribute == "value"),
                fix: "every number in a URDF must be finite",
            },
        ),
        (
            "nan_product_of_inertia.urdf",
            Fails {
                is: |e| matches!(e, E::NonFinite { element, attribute, line: Some(_), .. } if element == "link 'link2' <inertial> <inertia>" && attribute == "ixy"),
                fix: "every number in a URDF must be finite",
            },
        ),
        (
            "namespaced_limit.urdf",
            Fails {
                is: |e| matches!(e, E::MissingLimit { joint, kind: JointKind::Revolute } if joint == "joint2"),
                fix: "add <limit lower=\"...\" upper=\"...\" velocity=\"...\" effort=\"...\"/>",
            },
        ),
        (
            "duplicate_material.urdf",
            Fails {
                is: |e| matches!(e, E::DuplicateMaterial { name } if name == "grey"),
                fix: "material names must be unique",
            },
        ),
        (
            "empty_dynamics.urdf",
            Fails {
                is: |e| matches!(e, E::MissingAttribute { element, attribute: "damping", line: 7 } if element == "joint 'joint2' <dynamics>"),
                fix: "has no `damping` attribute; add it",
            },
        ),
        (
            "negative_friction.urdf",
            Fails {
                is: |e| matches!(e, E::NegativeValue { joint, element: "dynamics", attribute: "friction", value } if joint == "joint2" && *value == -0.5),
                fix: "give its magnitude, or 0 if there is none",
            },
        ),
        (
            "negative_effort.urdf",
            Fails {
                is: |e| matches!(e, E::NegativeValue { joint, element: "limit", attribute: "effort", value } if joint == "joint2" && *value == -10.0),
                fix: "give its magnitude, or 0 if there is none",
            },
        ),
        (
            "negative_velocity.urdf",
            Fails {
                is: |e| matches!(e, E::NegativeValue { joint, element: "limit", attribute: "velocity", value } if joint == "joint2" && *value == -1.0),
                fix: "which cannot be negative (Pinocchio refuses it too)",
            },
        ),
        (
            "missing_effort.urdf",
            Fails {
                is: |e| matches!(e, E::MissingAttribute { element, attribute: "effort", line: 7 } if element == "joint 'joint2' <limit>"),
                fix: "has no `effort` attribute; add it",
            },
        ),
        (
            "padded_number.urdf",
            Fails {
                is: |e| matches!(e, E::InvalidNumber { element, attribute, value, expected: 1, .. } if element == "link 'link2' <inertial> <mass>" && attribute == "value" && value == "1.0 "),
                fix: "separated by spaces and nothing else",
            },
        ),
        (
            "tab_separated_vector.urdf",
            Fails {
                is: |e| matches!(e, E::InvalidNumber { element, attribute, expected: 3, .. } if element == "joint 'joint2' <origin>" && attribute == "xyz"),
                fix: "plain decimals (like -0.5 or 1e-3)",
            },
        ),
        (
            "non_utf8.urdf",
            Fails {
                is: |e| matches!(e, E::NotUtf8 { path, offset: 39 } if path.ends_with("non_utf8.urdf")),
                fix: "convert it (iconv -t UTF-8)",
            },
        ),
        (
            "nul_byte.urdf",
            Fails {
                is: |e| matches!(e, E::MalformedXml { line: 7, message, .. } if message.contains("U+0000")),
                fix: "fix the markup",
            },
        ),
        (
            "robot_without_name.urdf",
            Fails {
                is: |e| matches!(e, E::MissingAttribute { element, attribute: "name", line: 2 } if element == "<robot>"),
                fix: "has no `name` attribute; add it",
            },
        ),
        (
            "second_robot.urdf",
            Fails {
                is: |e| matches!(e, E::SecondRoot { line: 9, element } if element == "robot"),
                fix: "a URDF has exactly one root element: remove it, or move what it holds into the first <robot>",
            },
        ),
        (
            "single_link.urdf",
            Fails {
                is: |e| matches!(e, E::NoMovingJoints { robot, locked: 0 } if robot == "bad"),
                fix: "make at least one joint revolute, continuous or prismatic",
            },
        ),
        (
            "spherical_joint.urdf",
            Fails {
                is: |e| matches!(e, E::UnsupportedJointType { joint, kind } if joint == "joint2" && kind == "spherical"),
                fix: "use revolute, continuous, prismatic or fixed",
            },
        ),
        (
            "text_after_root.urdf",
            Fails {
                is: |e| matches!(e, E::MalformedXml { line: 9, message, .. } if message.contains("outside the root element")),
                fix: "fix the markup",
            },
        ),
        (
            "closed_chain.urdf",
            Fails {
                is: |e| matches!(e, E::ClosedChain { link, joints } if link == "link2" && joints == &["joint2", "joint3"]),
                fix: "give each link exactly one parent joint",
            },
        ),
        (
            "cycle.urdf",
            Fails {
                is: |e| matches!(e, E::Cycle { links } if links == &["link1", "link2"]),
                fix: "remove one joint of the cycle",
            },
        ),
        (
            "cycle_detached.urdf",
            Fails {
                is: |e| matches!(e, E::Cycle { links } if links == &["a", "b"]),
                fix: "remove one joint of the cycle",
            },
        ),
        (
            "duplicate_joint.urdf",
            Fails {
                is: |e| matches!(e, E::DuplicateJoint { name } if name == "joint1"),
                fix: "joint names must be unique",
            },
        ),
        (
            "duplicate_link.urdf",
            Fails {
                is: |e| matches!(e, E::DuplicateLink { name } if name == "link1"),
                fix: "link names must be unique",
            },
        ),
        (
            "empty.urdf",
            Fails {
                is: |e| matches!(e, E::EmptyFile),
                fix: "expected a <robot name=\"...\"> element with links and joints",
            },
        ),
        (
            "floating_joint.urdf",
            Fails {
                is: |e| matches!(e, E::FloatingJoint { joint } if joint == "float"),
                fix: "remove the floating joint and its world link",
            },
        ),
        (
            "inertia_not_positive_definite.urdf",
            Fails {
                is: |e| matches!(e, E::InertiaNotPositiveDefinite { link, .. } if link == "link2"),
                fix: "fix <inertia> (ixx, iyy, izz > 0, products of inertia small enough)",
            },
        ),
        (
            "inertia_triangle.urdf",
            Fails {
                is: |e| matches!(e, E::InertiaTriangleInequality { link, principal } if link == "link2" && principal == &[0.01, 0.01, 0.05]),
                fix: "no rigid body has this inertia; fix <inertia>",
            },
        ),
        (
            "inf_axis.urdf",
            Fails {
                is: |e| matches!(e, E::NonFinite { element, attribute, line: Some(_), .. } if element == "joint 'joint2' <axis>" && attribute == "xyz"),
                fix: "every number in a URDF must be finite",
            },
        ),
        (
            "inf_mass.urdf",
            Fails {
                is: |e| matches!(e, E::NonFinite { element, attribute, line: Some(_), .. } if element == "link 'link2' <inertial> <mass>" && attribute == "value"),
                fix: "every number in a URDF must be finite",
            },
        ),
        (
            "nan_inertia.urdf",
            Fails {
                is: |e| matches!(e, E::NonFinite { element, attribute, line: Some(_), .. } if element == "link 'link2' <inertial> <inertia>" && attribute == "izz"),
                fix: "every number in a URDF must be finite",
            },
        ),
        (
            "nan_limit.urdf",
            Fails {
                is: |e| matches!(e, E::NonFinite { element, attribute, line: Some(_), .. } if element == "joint 'joint2' <limit>" && attribute == "upper"),
                fix: "every number in a URDF must be finite",
            },
        ),
        (
            "nan_origin.urdf",
            Fails {
                is: |e| matches!(e, E::NonFinite { element, attribute, line: Some(_), .. } if element == "joint 'joint2' <origin>" && attribute == "xyz"),
                fix: "every number in a URDF must be finite",
            },
        ),
        (
            "invalid_number.urdf",
            Fails {
                is: |e| matches!(e, E::InvalidNumber { attribute, expected: 3, .. } if attribute == "xyz"),
                fix: "expected 3 number(s)",
            },
        ),
        (
            "malformed_xml.urdf",
            Fails {
                is: |e| matches!(e, E::MalformedXml { line: 4, .. }),
                fix: "fix the markup (unclosed tag, stray character, bad quoting)",
            },
        ),
        (
            "mimic_joint.urdf",
            Fails {
                is: |e| matches!(e, E::MimicJoint { joint, mimicked } if joint == "joint2" && mimicked == "joint1"),
                fix: "lock 'joint2' (LoadOptions::locked, or the registry's `lock` table) or remove its <mimic> element",
            },
        ),
        (
            "missing_child_element.urdf",
            Fails {
                is: |e| matches!(e, E::MissingElement { parent, element: "child", .. } if parent.contains("joint2")),
                fix: "has no <child> element; add it",
            },
        ),
        (
            "missing_inertial.urdf",
            Fails {
                is: |e| matches!(e, E::MissingInertial { joint, link } if joint == "joint2" && link == "link2"),
                fix: "add its mass, center of mass and inertia tensor, or lock joint 'joint2'",
            },
        ),
        (
            "missing_joint_type.urdf",
            Fails {
                is: |e| matches!(e, E::MissingAttribute { element, attribute: "type", .. } if element.contains("joint2")),
                fix: "has no `type` attribute; add it",
            },
        ),
        (
            "missing_limit.urdf",
            Fails {
                is: |e| matches!(e, E::MissingLimit { joint, kind: JointKind::Revolute } if joint == "joint2"),
                fix: "add <limit lower=\"...\" upper=\"...\" velocity=\"...\" effort=\"...\"/>",
            },
        ),
        (
            "missing_limit_prismatic.urdf",
            Fails {
                is: |e| matches!(e, E::MissingLimit { joint, kind: JointKind::Prismatic } if joint == "joint2"),
                fix: "add <limit lower=\"...\" upper=\"...\" velocity=\"...\" effort=\"...\"/>",
            },
        ),
        (
            "negative_mass.urdf",
            Fails {
                is: |e| matches!(e, E::NonPositiveMass { link, mass } if link == "link2" && *mass == -1.0),
                fix: "fix <mass value>",
            },
        ),
        (
            "zero_mass.urdf",
            Fails {
                is: |e| matches!(e, E::NonPositiveMass { link, mass } if link == "link2" && *mass == 0.0),
                fix: "fix <mass value>",
            },
        ),
        (
            "no_links.urdf",
            Fails {
                is: |e| matches!(e, E::NoLinks { robot } if robot == "bad"),
                fix: "a URDF needs at least a base link and one moving joint",
            },
        ),
        (
            "no_moving_joint.urdf",
            Fails {
                is: |e| matches!(e, E::NoMovingJoints { robot, locked: 0 } if robot == "bad"),
                fix: "make at least one joint revolute, continuous or prismatic",
            },
        ),
        (
            "not_a_robot.urdf",
            Fails {
                is: |e| matches!(e, E::NotUrdf { root } if root == "model"),
                fix: "xacro files must be expanded first",
            },
        ),
        (
            "planar_joint.urdf",
            Fails {
                is: |e| matches!(e, E::PlanarJoint { joint } if joint == "joint2"),
                fix: "model it as two prismatic joints and one revolute joint",
            },
        ),
        (
            "several_roots.urdf",
            Fails {
                is: |e| matches!(e, E::SeveralRoots { roots } if roots == &["base", "base2"]),
                fix: "connect them with joints so that exactly one link has no parent",
            },
        ),
        (
            "unknown_child_link.urdf",
            Fails {
                is: |e| matches!(e, E::UnknownLink { joint, link, role: "child" } if joint == "joint2" && link == "link9"),
                fix: "add <link name=\"link9\"/> or fix the name",
            },
        ),
        (
            "unknown_parent_link.urdf",
            Fails {
                is: |e| matches!(e, E::UnknownLink { joint, link, role: "parent" } if joint == "joint2" && link == "link9"),
                fix: "add <link name=\"link9\"/> or fix the name",
            },
        ),
        (
            "unknown_joint_type.urdf",
            Fails {
                is: |e| matches!(e, E::UnknownJointType { joint, kind } if joint == "joint2" && kind == "hinge"),
                fix: "use one of revolute, continuous, prismatic, fixed",
            },
        ),
        (
            "zero_axis.urdf",
            Fails {
                is: |e| matches!(e, E::ZeroAxis { joint, .. } if joint == "joint2"),
                fix: "give <axis xyz=\"...\"> a non-zero direction",
            },
        ),
    ]
}

#[test]
fn every_corpus_file_has_its_outcome_and_every_error_names_its_fix() {
    let outcomes = corpus_outcomes();
    let mut files: Vec<String> = std::fs::read_dir(corpus(""))
        .unwrap()
        .map(|entry| entry.unwrap().file_name().into_string().unwrap())
        .collect();
    files.sort();
    let mut listed: Vec<&str> = outcomes.iter().map(|(file, _)| *file).collect();
    listed.sort_unstable();
    assert_eq!(
        files, listed,
        "every corpus file needs an expected outcome here"
    );
    for (file, outcome) in outcomes {
        let start = Instant::now();
        let loaded = load(file);
        // The slowest case (a 500-deep nesting) takes well under a millisecond.
        assert!(
            start.elapsed() < Duration::from_secs(1),
            "{file}: {:?}",
            start.elapsed()
        );
        match (loaded, outcome) {
            (Ok(m), Outcome::Loads { dof, warnings }) => {
                assert_eq!(m.dof(), dof, "{file}");
                assert_eq!(m.warnings.len(), warnings, "{file}: {:?}", m.warnings);
            }
            (Err(e), Outcome::Fails { is, fix }) => {
                assert!(is(&e), "{file}: unexpected {e:?}");
                // Messages end up in CLI output: one line, naming the fix.
                let message = e.to_string();
                assert!(!message.contains('\n'), "{file}: {message}");
                assert!(
                    message.contains(fix),
                    "{file}: {message:?} lacks the fix {fix:?}"
                );
            }
            (Ok(m), Outcome::Fails { .. }) => {
                panic!("{file} loaded as {:?}, expected an error", m.joint_names())
            }
            (Err(e), Outcome::Loads { .. }) => panic!("{file}: expected a model, got {e}"),
        }
    }
}

/// A valid URDF to mutate.
fn valid_text() -> String {
    std::fs::read_to_string(corpus("valid_2dof.urdf")).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, rng_seed: proptest::test_runner::RngSeed::Fixed(7), failure_persistence: None, ..ProptestConfig::default() })]

    /// Nothing panics: random edits (deletions, insertions of XML-ish fragments) of a valid URDF
    /// give a model or an error.
    #[test]
    fn mutated_urdf_never_panics(
        edits in proptest::collection::vec((0.0f64..1.0, 0usize..12, 0usize..9), 1..6)
    ) {
        const FRAGMENTS: [&str; 9] = ["<", ">", "\"", "/>", "NaN", "-1", "<link name=\"x\"/>", "</joint>", " type=\"fixed\""];
        let mut text = valid_text();
        for (at, delete, fragment) in edits {
            let mut i = ((text.len() as f64) * at) as usize;
            while !text.is_char_boundary(i) { i -= 1; }
            let mut end = (i + delete).min(text.len());
            while !text.is_char_boundary(end) { end -= 1; }
            text.replace_range(i..end, FRAGMENTS[fragment]);
        }
        let _ = RobotModel::from_urdf_str(&text, &LoadOptions::default());
    }
}

#[test]
fn try_from_a_parsed_robot() {
    let text = std::fs::read_to_string(corpus("valid_2dof.urdf")).unwrap();
    let robot = urdf_rs::read_from_string(&text).unwrap();
    let m = RobotModel::try_from(&robot).unwrap();
    assert_eq!(
        m,
        RobotModel::from_urdf_str(&text, &LoadOptions::default()).unwrap()
    );
    // Without the XML text a missing <inertial> is urdf-rs's default mass 0.
    let text = std::fs::read_to_string(corpus("missing_inertial.urdf")).unwrap();
    let robot = urdf_rs::read_from_string(&text).unwrap();
    assert!(
        matches!(RobotModel::try_from(&robot), Err(RobotError::NonPositiveMass { link, .. }) if link == "link2")
    );
}
