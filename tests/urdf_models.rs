//! The example-robot-data arms and the project's own URDFs load with Pinocchio's joint
//! order, kinds, sizes and body masses.
//!
//! The expected tables are fixtures written down from Pinocchio 4.1.0
//! (`pin.buildModelFromUrdf`, Panda through `buildReducedModel` with both fingers locked at 0):
//! `list(model.names)[1:]`, `model.nq`, `model.nv`, `model.inertias[i].mass`.
//!
//! And recede reads what Pinocchio reads: every corpus file (`tests/urdf/`) and every edited
//! URDF that recede loads, the installed Pinocchio loads into the same joints, limits and
//! masses; the files it loads and recede refuses are listed with the reason.
mod common;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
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

/// Pinocchio's reading of each URDF file: `null` where `buildModelFromUrdf` refuses it, else
/// joint names, configuration size, per-joint q and v indices, limits and body masses.
fn pinocchio_reads(files: &[PathBuf]) -> Vec<serde_json::Value> {
    const SCRIPT: &str = r#"
import json, math, sys
import pinocchio as pin
def numbers(v):
    # JSON has no inf: non-finite values go as strings Rust parses.
    return [x if math.isfinite(x) else str(x) for x in v]
out = []
for path in json.load(sys.stdin):
    try:
        m = pin.buildModelFromUrdf(path)
    except Exception:
        out.append(None)
        continue
    joints = list(m.joints)[1:]
    out.append({"names": list(m.names)[1:], "nq": m.nq,
                "idx_q": [j.idx_q for j in joints], "idx_v": [j.idx_v for j in joints],
                "lower": numbers(m.lowerPositionLimit), "upper": numbers(m.upperPositionLimit),
                "velocity": numbers(m.velocityLimit), "effort": numbers(m.effortLimit),
                "masses": numbers([i.mass for i in list(m.inertias)[1:]])})
json.dump(out, sys.stdout)
"#;
    let paths: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
    let mut child = Command::new(common::python())
        .args(["-c", SCRIPT])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start Python");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(serde_json::to_string(&paths).unwrap().as_bytes())
        .expect("write stdin");
    let out = child.wait_with_output().expect("wait for Python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let reads: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(reads.len(), files.len());
    reads
}

/// Numbers from [`pinocchio_reads`], non-finite ones sent as strings.
fn numbers(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| {
            x.as_f64()
                .or_else(|| x.as_str()?.parse().ok())
                .expect("number")
        })
        .collect()
}

/// Corpus files Pinocchio 4.1 loads and recede refuses, on purpose: what the model would
/// hold is physically impossible, not a fixed-base fully actuated arm, or read differently
/// by other XML tools. Every other file recede refuses, Pinocchio refuses too.
const STRICTER_THAN_PINOCCHIO: &[(&str, &str)] = &[
    ("billion_laughs.urdf", "entity declarations"),
    ("closed_chain.urdf", "link with two parents"),
    ("cycle_detached.urdf", "links unreachable from the root"),
    ("floating_joint.urdf", "floating base"),
    ("inertia_not_positive_definite.urdf", "impossible inertia"),
    ("inertia_triangle.urdf", "impossible inertia"),
    ("inf_mass.urdf", "infinite mass"),
    ("mimic_joint.urdf", "mimic joint not locked"),
    ("missing_inertial.urdf", "moving link without inertia"),
    ("nan_inertia.urdf", "NaN inertia"),
    ("nan_inertial_origin.urdf", "NaN centre of mass frame"),
    ("nan_mass.urdf", "NaN mass"),
    ("nan_product_of_inertia.urdf", "NaN inertia"),
    ("negative_mass.urdf", "negative mass"),
    ("no_moving_joint.urdf", "nothing to control"),
    ("non_utf8.urdf", "not UTF-8"),
    (
        "padded_number.urdf",
        "a number urdfdom cannot parse (it drops the <inertial>)",
    ),
    ("planar_joint.urdf", "planar joint"),
    ("second_robot.urdf", "second root element"),
    ("single_link.urdf", "nothing to control"),
    ("zero_axis.urdf", "zero axis"),
    ("zero_mass.urdf", "moving link without mass"),
];

/// Checks that recede's model `m` of `file` is Pinocchio's reading `pin` of it: joint names
/// and order, nq, every limit recede keeps (degenerate ones, warned about, and continuous
/// joints' positions become unbounded), body masses.
fn assert_same_model(file: &str, m: &RobotModel, pin: &serde_json::Value) {
    let names: Vec<&str> = pin["names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    assert_eq!(m.joint_names(), names, "{file}");
    assert_eq!(m.nq() as u64, pin["nq"].as_u64().unwrap(), "{file}");
    let (lower, upper) = (numbers(&pin["lower"]), numbers(&pin["upper"]));
    let (velocity, effort) = (numbers(&pin["velocity"]), numbers(&pin["effort"]));
    for (k, j) in m.joints.iter().enumerate() {
        let q = pin["idx_q"][k].as_u64().unwrap() as usize;
        let v = pin["idx_v"][k].as_u64().unwrap() as usize;
        let l = j.limits;
        for (what, ours, theirs) in [
            ("lower", l.lower, lower[q]),
            ("upper", l.upper, upper[q]),
            ("velocity", l.velocity, velocity[v]),
            ("effort", l.effort, effort[v]),
        ] {
            assert!(
                !ours.is_finite() || ours == theirs,
                "{file}: {} {what} {ours} vs Pinocchio {theirs}",
                j.name
            );
        }
    }
    assert_eq!(m.body_masses(), numbers(&pin["masses"]), "{file}");
}

#[test]
fn corpus_files_recede_loads_are_the_models_pinocchio_reads() {
    let dir = common::repo().join("tests/urdf");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let mut stricter = Vec::new();
    for (file, pin) in files.iter().zip(pinocchio_reads(&files)) {
        let name = file.file_name().unwrap().to_string_lossy().into_owned();
        match (
            RobotModel::from_urdf_file(file, &LoadOptions::default()),
            pin.is_null(),
        ) {
            (Err(_), true) => {}
            (Err(_), false) => stricter.push(name),
            (Ok(_), true) => panic!("{name}: recede loads what Pinocchio refuses"),
            (Ok(m), false) => assert_same_model(&name, &m, &pin),
        }
    }
    let expected: Vec<&str> = STRICTER_THAN_PINOCCHIO.iter().map(|(f, _)| *f).collect();
    assert_eq!(
        stricter, expected,
        "files Pinocchio loads and recede refuses"
    );
}

/// Edits that URDF readers may take differently: numbers urdfdom parses otherwise or not at
/// all, namespaced, repeated and unknown elements, values moved between attributes.
fn edit(rng: &mut ChaCha8Rng, text: &mut String) {
    const NUMBERS: [&str; 14] = [
        "NaN", "1e400", "1e-400", "-1", "0", "-0", " 1", "1 ", "+1", ".5", "5.", "1e5", "0x1",
        "1\t2",
    ];
    const FRAGMENTS: [&str; 10] = [
        r#"<x:limit lower="-9" upper="9" velocity="1" effort="1"/>"#,
        r#"<limit lower="-3" upper="3" velocity="4" effort="5"/>"#,
        r#"<limit x:upper="3"/>"#,
        r#"<dynamics friction="-1"/>"#,
        r#"<dynamics damping="-1"/>"#,
        "<dynamics/>",
        r#"<material name="m"><color rgba="1 1 1 1"/></material>"#,
        r#"<origin xyz="1 2 3"/>"#,
        r#"<mass value="2"/>"#,
        "<upper>7</upper>",
    ];
    let at = |rng: &mut ChaCha8Rng, text: &str, pattern: &str| -> Option<usize> {
        let hits: Vec<usize> = text.match_indices(pattern).map(|(i, _)| i).collect();
        (!hits.is_empty()).then(|| hits[rng.random_range(0..hits.len())])
    };
    match rng.random_range(0..4) {
        0 => {
            // A number inside an attribute value.
            let Some(q) = at(rng, text, "=\"") else {
                return;
            };
            let start = q + 2;
            let Some(len) = text[start..].find('"') else {
                return;
            };
            let value = &text[start..start + len];
            let Some(token) = value.split(' ').find(|t| t.parse::<f64>().is_ok()) else {
                return;
            };
            let offset = value.find(token).unwrap_or(0);
            let replacement = NUMBERS[rng.random_range(0..NUMBERS.len())];
            text.replace_range(start + offset..start + offset + token.len(), replacement);
        }
        1 => {
            // A fragment right after some start tag's end.
            let Some(gt) = at(rng, text, ">") else { return };
            let fragment = FRAGMENTS[rng.random_range(0..FRAGMENTS.len())];
            text.insert_str(gt + 1, fragment);
        }
        2 => {
            // Repeat a self-closing element.
            let Some(lt) = at(rng, text, "<") else { return };
            let Some(len) = text[lt..].find("/>") else {
                return;
            };
            let element = text[lt..lt + len + 2].to_string();
            if !element[1..].contains('<') {
                text.insert_str(lt, &element);
            }
        }
        _ => {
            // Drop a self-closing element.
            let Some(lt) = at(rng, text, "<") else { return };
            let Some(len) = text[lt..].find("/>") else {
                return;
            };
            if !text[lt + 1..lt + len].contains('<') {
                text.replace_range(lt..lt + len + 2, "");
            }
        }
    }
}

#[test]
fn edited_urdfs_recede_loads_are_the_models_pinocchio_reads() {
    // Every URDF recede and Pinocchio both load unedited (Panda needs its fingers locked).
    let mut bases: Vec<PathBuf> = ROBOTS[1..]
        .iter()
        .map(|e| robot_data().join(e.urdf))
        .collect();
    bases.extend(["joint_1dof.urdf", "planar_2link.urdf"].map(project_robot));
    bases.extend(
        [
            "valid_2dof.urdf",
            "continuous_and_prismatic.urdf",
            "degenerate_limits.urdf",
            "namespaced_elements.urdf",
        ]
        .map(|f| common::repo().join("tests/urdf").join(f)),
    );
    let texts: Vec<String> = bases
        .iter()
        .map(|b| std::fs::read_to_string(b).unwrap())
        .collect();
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("urdf_models_edited");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut loaded = Vec::new();
    for k in 0..1000 {
        let mut text = texts[k % texts.len()].clone();
        for _ in 0..rng.random_range(1..=3) {
            edit(&mut rng, &mut text);
        }
        if let Ok(m) = RobotModel::from_urdf_str(&text, &LoadOptions::default()) {
            let file = dir.join(format!("{k}.urdf"));
            std::fs::write(&file, &text).unwrap();
            loaded.push((file, m));
        }
    }
    let files: Vec<PathBuf> = loaded.iter().map(|(f, _)| f.clone()).collect();
    for ((file, m), pin) in loaded.iter().zip(pinocchio_reads(&files)) {
        let name = file.display().to_string();
        assert!(
            !pin.is_null(),
            "{name}: recede loads what Pinocchio refuses"
        );
        assert_same_model(&name, m, &pin);
    }
    // Measured: 622 of the 1000 load.
    assert!(
        loaded.len() > 300,
        "only {} edited files load",
        loaded.len()
    );
}
