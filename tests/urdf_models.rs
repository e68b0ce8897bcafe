//! The example-robot-data arms and the project's own URDFs load with Pinocchio's joint
//! order, kinds, sizes and body masses.
//!
//! The expected tables are fixtures written down from Pinocchio 4.1.0
//! (`pin.buildModelFromUrdf`, Panda through `buildReducedModel` with both fingers locked at 0):
//! `list(model.names)[1:]`, `model.nq`, `model.nv`, `model.inertias[i].mass`.
use std::path::PathBuf;

use recede_robot::urdf::LoadOptions;
use recede_robot::{JointKind, RobotModel};

const R: JointKind = JointKind::Revolute;
const C: JointKind = JointKind::Continuous;

/// example-robot-data's `robots/` directory: `$RECEDE_ROBOT_DATA`, else asked from the
/// installed Python package (the project's venv, which `make test` creates).
fn robot_data() -> PathBuf {
    recede::setup::robot_data_dir().unwrap_or_else(|e| {
        panic!("{e}: run `make test` (it creates .venv with example-robot-data)")
    })
}

fn project_robot(file: &str) -> PathBuf {
    recede_robot::registry::project_robots_dir().join(file)
}

struct Expected {
    name: &'static str,
    urdf: &'static str,
    locked: &'static [&'static str],
    joints: &'static [&'static str],
    kinds: &'static [JointKind],
    nq: usize,
    /// Pinocchio's `inertias[1..]` masses (kg): child link plus links merged through fixed joints.
    masses: &'static [f64],
    /// Joints with degenerate URDF limits (one warning each).
    warnings: usize,
}

const UR_JOINTS: &[&str] = &[
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
];
const SEVEN_R: &[JointKind] = &[R, R, R, R, R, R, R];
const SIX_R: &[JointKind] = &[R, R, R, R, R, R];

const ROBOTS: &[Expected] = &[
    Expected {
        name: "panda",
        urdf: "panda_description/urdf/panda.urdf",
        locked: &["panda_finger_joint1", "panda_finger_joint2"],
        joints: &[
            "panda_joint1",
            "panda_joint2",
            "panda_joint3",
            "panda_joint4",
            "panda_joint5",
            "panda_joint6",
            "panda_joint7",
        ],
        kinds: SEVEN_R,
        nq: 7,
        masses: &[
            4.970684,
            0.646926,
            3.228604,
            3.587895,
            1.225946,
            1.666555,
            1.4955219999999998,
        ],
        warnings: 0,
    },
    Expected {
        name: "ur3",
        urdf: "ur_description/urdf/ur3_robot.urdf",
        locked: &[],
        joints: UR_JOINTS,
        kinds: SIX_R,
        nq: 6,
        masses: &[2.0, 3.42, 1.26, 0.8, 0.8, 0.35],
        warnings: 0,
    },
    Expected {
        name: "ur5",
        urdf: "ur_description/urdf/ur5_robot.urdf",
        locked: &[],
        joints: UR_JOINTS,
        kinds: SIX_R,
        nq: 6,
        masses: &[3.7, 8.393, 2.275, 1.219, 1.219, 0.1879],
        warnings: 0,
    },
    Expected {
        name: "ur10",
        urdf: "ur_description/urdf/ur10_robot.urdf",
        locked: &[],
        joints: UR_JOINTS,
        kinds: SIX_R,
        nq: 6,
        masses: &[7.778, 12.93, 3.87, 1.96, 1.96, 0.202],
        warnings: 0,
    },
    Expected {
        name: "z1",
        urdf: "z1_description/urdf/z1.urdf",
        locked: &[],
        joints: &[
            "joint1",
            "joint2",
            "joint3",
            "joint4",
            "joint5",
            "joint6",
            "jointGripper",
        ],
        kinds: SEVEN_R,
        nq: 7,
        masses: &[
            0.67332551, 1.19132258, 0.83940874, 0.56404563, 0.38938492, 0.81479462, 0.27621302,
        ],
        warnings: 0,
    },
    Expected {
        name: "xarm7",
        urdf: "xarm_description/urdf/xarm7.urdf",
        locked: &[],
        joints: &[
            "joint1", "joint2", "joint3", "joint4", "joint5", "joint6", "joint7",
        ],
        kinds: SEVEN_R,
        nq: 7,
        masses: &[2.382, 1.869, 1.6383, 1.7269, 1.3203, 1.325, 0.17],
        warnings: 0,
    },
    Expected {
        name: "kinova",
        urdf: "kinova_description/robots/kinova.urdf",
        locked: &[],
        joints: &[
            "j2s6s200_joint_1",
            "j2s6s200_joint_2",
            "j2s6s200_joint_3",
            "j2s6s200_joint_4",
            "j2s6s200_joint_5",
            "j2s6s200_joint_6",
        ],
        kinds: &[C, R, R, C, R, C],
        nq: 9,
        masses: &[0.7477, 0.99, 0.6763, 0.463, 0.463, 1.03],
        warnings: 0,
    },
    Expected {
        name: "talos_arm",
        urdf: "talos_data/robots/talos_left_arm.urdf",
        locked: &[],
        joints: &[
            "arm_left_2_joint",
            "arm_left_3_joint",
            "arm_left_4_joint",
            "arm_left_5_joint",
            "arm_left_6_joint",
            "arm_left_7_joint",
            "gripper_left_joint",
        ],
        kinds: SEVEN_R,
        nq: 7,
        masses: &[
            1.67729,
            1.47029,
            1.10216,
            1.77792,
            0.30931,
            1.5236210000000001,
            0.16889,
        ],
        warnings: 0,
    },
    Expected {
        name: "double_pendulum",
        urdf: "double_pendulum_description/urdf/double_pendulum.urdf",
        locked: &[],
        joints: &["joint1", "joint2"],
        kinds: &[R, R],
        nq: 2,
        masses: &[0.26703, 0.33238],
        warnings: 2,
    },
];

/// Unit roundoff `2⁻⁵³`.
const U: f64 = f64::EPSILON / 2.0;

/// Masses are sums of at most five URDF numbers: four roundings, relative (measured:
/// every mass equal to Pinocchio's).
const MASS_TOL: f64 = 4.0 * U;

/// `max_i |got_i − want_i| ≤ tol · max_i |want_i|`.
fn close(got: &[f64], want: &[f64], tol: f64) -> bool {
    let scale = want.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
    got.len() == want.len()
        && got
            .iter()
            .zip(want)
            .all(|(g, w)| (g - w).abs() <= tol * scale)
}

fn load(e: &Expected) -> RobotModel {
    let options = LoadOptions {
        locked: e.locked.iter().map(|j| (j.to_string(), 0.0)).collect(),
        ..LoadOptions::default()
    };
    RobotModel::from_urdf_file(robot_data().join(e.urdf), &options)
        .unwrap_or_else(|err| panic!("{}: {err}", e.name))
}

#[test]
fn registry_arms_match_pinocchio() {
    for e in ROBOTS {
        let m = load(e);
        assert_eq!(m.joint_names(), e.joints, "{}: joint order", e.name);
        let kinds: Vec<JointKind> = m.joints.iter().map(|j| j.kind).collect();
        assert_eq!(kinds, e.kinds, "{}: joint kinds", e.name);
        assert_eq!(
            (m.nq(), m.dof()),
            (e.nq, e.joints.len()),
            "{}: (nq, nv)",
            e.name
        );
        assert_eq!(m.links.len(), m.joints.len(), "{}", e.name);
        for (k, (got, want)) in m.body_masses().iter().zip(e.masses).enumerate() {
            assert!(
                (got - want).abs() <= MASS_TOL * want,
                "{}: body {k} mass {got} vs Pinocchio {want}",
                e.name
            );
        }
        assert_eq!(m.warnings.len(), e.warnings, "{}: {:?}", e.name, m.warnings);
        for j in &m.joints {
            let norm = j.axis.iter().map(|a| a * a).sum::<f64>().sqrt();
            // Normalized once from typed-in values: the norm of a unit vector to two
            // roundings (measured: exactly 1 on every arm).
            assert!(
                (norm - 1.0).abs() <= 2.0 * U,
                "{}: axis of {}",
                e.name,
                j.name
            );
            assert!(
                j.limits.velocity > 0.0 && j.limits.effort > 0.0 && j.limits.lower < j.limits.upper
            );
        }
        for l in &m.links {
            assert!(
                l.body.mass > 0.0 && l.inertial.mass > 0.0,
                "{}: {}",
                e.name,
                l.name
            );
        }
    }
}

#[test]
fn panda_locks_its_fingers() {
    let m = load(&ROBOTS[0]);
    assert_eq!((m.nq(), m.dof()), (7, 7));
    assert_eq!(m.locked.len(), 2);
    // The hand and both fingers are merged into link 7 (Pinocchio's buildReducedModel body 7),
    // visited in joint-name order: panda_finger_joint1 < panda_finger_joint2 < panda_hand_tcp_joint
    // although the file declares the tcp joint first.
    let body = &m.links[6];
    assert_eq!(
        body.merged_links,
        [
            "panda_link8",
            "panda_hand",
            "panda_leftfinger",
            "panda_rightfinger",
            "panda_hand_tcp"
        ]
    );
    let com = [
        0.0017208742976286579,
        0.00136035441716123,
        0.1004852811486558,
    ];
    let diag = [
        0.016529853712634626,
        0.014107248642161839,
        0.006676955556640956,
    ];
    // Composition of a few rigid transforms of O(0.1) m: measured ≤ 1.9·u of the largest
    // entry: 6·u.
    assert!(close(&body.body.com, &com, 6.0 * U), "{:?}", body.body.com);
    let got_diag: Vec<f64> = (0..3).map(|i| body.body.inertia[i][i]).collect();
    assert!(close(&got_diag, &diag, 6.0 * U), "{:?}", body.body.inertia);
    // Without locking, the second finger mimics the first.
    let unlocked =
        RobotModel::from_urdf_file(robot_data().join(ROBOTS[0].urdf), &LoadOptions::default());
    assert!(
        matches!(
            &unlocked,
            Err(recede_robot::RobotError::MimicJoint { joint, mimicked })
                if joint == "panda_finger_joint2" && mimicked == "panda_finger_joint1"
        ),
        "{unlocked:?}"
    );
}

#[test]
fn kinova_continuous_joints_make_nq_exceed_nv() {
    let m = load(&ROBOTS[6]);
    assert!(m.nq() > m.dof());
    assert_eq!((m.nq(), m.dof()), (9, 6));
    let first = m.joints[0].limits;
    assert_eq!(
        (first.lower, first.upper),
        (f64::NEG_INFINITY, f64::INFINITY)
    );
}

#[test]
fn ur5_placements_match_pinocchio() {
    let m = load(&ROBOTS[2]);
    // Pinocchio's jointPlacements[3] (elbow_joint) translation.
    assert_eq!(m.links[2].placement.translation, [0.0, -0.1197, 0.425]);
    let parents: Vec<Option<usize>> = m.links.iter().map(|l| l.parent).collect();
    assert_eq!(parents, [None, Some(0), Some(1), Some(2), Some(3), Some(4)]);
}

#[test]
fn double_pendulum_degenerate_limits_become_unbounded() {
    let m = load(&ROBOTS[8]);
    for (j, w) in m.joints.iter().zip(&m.warnings) {
        assert_eq!(
            (
                j.limits.lower,
                j.limits.upper,
                j.limits.velocity,
                j.limits.effort
            ),
            (
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::INFINITY,
                f64::INFINITY
            )
        );
        assert!(
            w.contains(&format!("'{}'", j.name)) && w.contains("limit override"),
            "{w}"
        );
    }
}

#[test]
fn joint_1dof_is_the_lessons_double_integrator() {
    let m = RobotModel::from_urdf_file(project_robot("joint_1dof.urdf"), &LoadOptions::default())
        .unwrap();
    assert_eq!(m.joint_names(), ["joint"]);
    assert_eq!((m.nq(), m.dof()), (1, 1));
    let j = &m.joints[0];
    assert_eq!((j.kind, j.axis), (R, [0.0, 0.0, 1.0]));
    let l = j.limits;
    assert_eq!(
        (l.lower, l.upper, l.velocity, l.effort),
        (-std::f64::consts::PI, std::f64::consts::PI, 10.0, 100.0)
    );
    // Inertia about the axis through a COM on the axis: exactly I = izz = 1, no gravity torque.
    let body = m.links[0].body;
    assert_eq!(body.com, [0.0; 3]);
    assert_eq!(body.inertia[2][2], 1.0);
    assert!(m.warnings.is_empty());
}

#[test]
fn planar_2link_has_the_documented_parameters() {
    let m = RobotModel::from_urdf_file(project_robot("planar_2link.urdf"), &LoadOptions::default())
        .unwrap();
    assert_eq!(m.joint_names(), ["joint1", "joint2"]);
    for j in &m.joints {
        assert_eq!(j.axis, [0.0, 1.0, 0.0]);
    }
    let (b1, b2) = (m.links[0].body, m.links[1].body);
    // m1, lc1, I1 and m2, lc2, I2 (iyy about the COM) of the closed form.
    assert_eq!(
        (b1.mass, b1.com, b1.inertia[1][1]),
        (2.0, [0.5, 0.0, 0.0], 0.15)
    );
    assert_eq!(
        (b2.mass, b2.com, b2.inertia[1][1]),
        (1.5, [0.4, 0.0, 0.0], 0.09)
    );
    // l1: joint2 sits at x = 1 in link1's frame.
    assert_eq!(m.links[1].placement.translation, [1.0, 0.0, 0.0]);
    assert_eq!(m.links[1].parent, Some(0));
}

#[test]
fn locking_mid_chain_folds_the_joint_motion_in() {
    // UR5 with elbow_joint locked at 0.7 rad, against Pinocchio's
    // buildReducedModel(model, [elbow_joint], q) with q_elbow = 0.7.
    let options = LoadOptions::default().lock("elbow_joint", 0.7);
    let m = RobotModel::from_urdf_file(robot_data().join(ROBOTS[2].urdf), &options).unwrap();
    assert_eq!(
        m.joint_names(),
        [
            "shoulder_pan_joint",
            "shoulder_lift_joint",
            "wrist_1_joint",
            "wrist_2_joint",
            "wrist_3_joint"
        ]
    );
    let parents: Vec<Option<usize>> = m.links.iter().map(|l| l.parent).collect();
    assert_eq!(parents, [None, Some(0), Some(1), Some(2), Some(3)]);
    let wrist_1 = m.links[2].placement;
    let rotation = [
        [-0.6442176872339459, 0.0, 0.764842187287643],
        [0.0, 1.0, 0.0],
        [-0.764842187287643, 0.0, -0.6442176872339459],
    ];
    let translation = [0.2526943878189843, -0.1197, 0.7250093479623405];
    let upper_arm = m.links[1].body;
    let com = [
        0.03434559520214067,
        -0.025526574803149602,
        0.35169844338376943,
    ];
    let inertia = [
        [
            0.4854785176320334,
            0.03450503088962853,
            -0.11926116150318188,
        ],
        [0.03450503088962853, 0.5250797042855649, 0.07203127472780126],
        [
            -0.11926116150318188,
            0.07203127472780126,
            0.11009373008561814,
        ],
    ];
    // A few rotations and parallel-axis terms of O(1) values: measured ≤ 1·u of the
    // largest entry (the placement and centre of mass exactly): 3·u.
    let tol = 3.0 * U;
    assert!(
        close(&wrist_1.translation, &translation, tol),
        "{wrist_1:?}"
    );
    assert!(close(&upper_arm.com, &com, tol), "{upper_arm:?}");
    assert!(
        close(
            wrist_1.rotation.as_flattened(),
            rotation.as_flattened(),
            tol
        ),
        "{wrist_1:?}"
    );
    assert!(
        close(
            upper_arm.inertia.as_flattened(),
            inertia.as_flattened(),
            tol
        ),
        "{upper_arm:?}"
    );
    assert!((upper_arm.mass - 10.668000000000001).abs() <= MASS_TOL * upper_arm.mass);
    assert_eq!(m.links[1].merged_links, ["forearm_link"]);
}
