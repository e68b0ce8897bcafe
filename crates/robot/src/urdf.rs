//! URDF reading (urdf-rs) into a [`RobotModel`].
//!
//! # What is read
//!
//! A URDF is a tree of links connected by joints. The model keeps the *moving* joints
//! (revolute, continuous, prismatic); fixed joints, and joints locked through
//! [`LoadOptions::locked`], are folded into the body of their parent, as Pinocchio does.
//! For every moving joint the model records its child link's `<inertial>` and the merged
//! body inertia (`RobotModel::links`), so the model carries everything rigid-body dynamics
//! needs.
//!
//! # Joint order
//!
//! `RobotModel::joints` is in **Pinocchio's order**: depth-first (preorder) from the root link.
//! urdfdom, which Pinocchio uses to read URDFs, stores joints in a `std::map` keyed by joint
//! name, so the children of one link are visited in **byte-wise order of the joint names**, not
//! in file order (a branch reached through a fixed joint `_base_fixed` comes before a sibling
//! revolute joint `a_joint`). Locking a joint removes it without changing the order of the
//! others (Pinocchio's `buildReducedModel`).
//!
//! # Locking
//!
//! `LoadOptions::locked` holds `(joint, position)` pairs. A locked joint becomes a fixed joint
//! at that position: the links it carries are merged into the parent body at that
//! configuration. This is how mimic joints (Panda's second finger) and grippers are removed.
//! The position must lie inside the joint's limits (after the degenerate-limit rule and the
//! overrides below); continuous joints accept any finite position.
//!
//! # Limits
//!
//! A revolute or prismatic joint must have a `<limit>` element (URDF requires it; urdf-rs
//! fills in zeros when it is absent, so the XML text itself is checked). Continuous joints
//! have no position limits (`∓inf`); URDF position limits given on them are ignored, as
//! urdfdom does. Some URDFs declare meaningless limits (example-robot-data's double pendulum
//! has `lower = upper = 0`, `velocity = effort = 0`). Such **degenerate** limits do not stop
//! the load:
//!
//! | degenerate            | treated as            |
//! |-----------------------|-----------------------|
//! | `lower >= upper`      | `lower = -inf`, `upper = +inf` |
//! | `velocity <= 0`       | `velocity = +inf`     |
//! | `effort <= 0`         | `effort = +inf`       |
//!
//! and `RobotModel::warnings` gets one line per joint naming the joint, what was degenerate
//! and how to override it. [`LoadOptions::limit_overrides`] are applied after that (a
//! warning disappears when the overrides replace every degenerate value of its joint).
//!
//! # Errors
//!
//! Loading never panics; every problem is a [`RobotError`] whose message says the fix.
//!
//! | problem | error |
//! |---------|-------|
//! | file missing / unreadable | `FileNotFound { path }`, `Io { path, source }` |
//! | empty text | `EmptyFile` |
//! | not well-formed XML | `MalformedXml { line, column, message }` |
//! | root element not `<robot>` | `NotUrdf { root }` |
//! | required attribute / element missing | `MissingAttribute`, `MissingElement` |
//! | number that does not parse, wrong count | `InvalidNumber` |
//! | NaN or inf in origin, axis, limit, mass, inertia, ... | `NonFinite` |
//! | joint `type` URDF does not define | `UnknownJointType { joint, kind }` |
//! | floating / planar / spherical joint | `FloatingJoint`, `PlanarJoint`, `UnsupportedJointType` |
//! | no link | `NoLinks` |
//! | duplicate link / joint name | `DuplicateLink`, `DuplicateJoint` |
//! | joint names a missing parent or child link | `UnknownLink { joint, link, role }` |
//! | link with two parent joints | `ClosedChain` |
//! | joints forming a cycle | `Cycle { links }` |
//! | several root links | `SeveralRoots { roots }` |
//! | zero joint axis | `ZeroAxis` |
//! | revolute / prismatic joint without `<limit>` | `MissingLimit` |
//! | lock or override of a joint that is not a moving joint | `UnknownJoint { known, .. }` |
//! | joint locked twice / outside its limits | `LockedTwice`, `LockOutsideLimits` |
//! | override with NaN, non-positive velocity, lower ≥ upper | `InvalidLimitOverride` |
//! | no moving joint left | `NoMovingJoints` |
//! | moving joint with `<mimic>` | `MimicJoint` (lock it) |
//! | moving joint's child link without `<inertial>` | `MissingInertial` |
//! | mass ≤ 0 (moving link) or < 0 (any link) | `NonPositiveMass` |
//! | inertia not positive definite (moving link) / not PSD (any link) | `InertiaNotPositiveDefinite` |
//! | principal moments violating I1 + I2 ≥ I3 | `InertiaTriangleInequality` |
//! | anything else urdf-rs rejects | `Urdf { message }` |
//!
//! [`RobotModel::from_urdf_str`] and [`RobotModel::from_urdf_file`] check the XML text
//! first (urdf-rs silently defaults missing `<limit>`, `<inertial>` and unparsable vector
//! components), then the parsed tree. [`TryFrom<&urdf_rs::Robot>`] sees only the parsed tree:
//! there a missing `<inertial>` shows up as `NonPositiveMass` (urdf-rs gives mass 0) and a
//! missing `<limit>` as degenerate limits.
use std::collections::{HashMap, HashSet};
use std::path::Path;

use nalgebra::{Matrix3, Rotation3, SymmetricEigen, Unit, Vector3};

use crate::error::RobotError;
use crate::model::{Inertial, Joint, JointKind, JointLimits, Link, Placement, RobotModel};

/// Relative tolerance of the triangle inequality on principal moments:
/// `I1 + I2 ≥ I3 − TRIANGLE_RTOL · (I1 + I2 + I3)`. URDF inertias are often printed with
/// about six significant digits, and a thin disc or rod sits exactly on the boundary.
pub const TRIANGLE_RTOL: f64 = 1e-6;

/// An axis shorter than this is a zero axis: far below any intended direction, far above
/// rounding noise of a typed-in unit vector.
pub const ZERO_AXIS_NORM: f64 = 1e-9;

/// XML nesting deeper than this is rejected before urdf-rs (whose XML crate recurses) sees it.
const MAX_XML_DEPTH: usize = 256;

/// How to turn a URDF into a [`RobotModel`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LoadOptions {
    /// Joints to lock, with their positions (rad or m).
    pub locked: Vec<(String, f64)>,
    /// Limits replacing the URDF's, applied after the degenerate-limit rule.
    pub limit_overrides: Vec<LimitOverride>,
}

/// Replacement limits for one joint; `None` keeps the URDF's value.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LimitOverride {
    pub joint: String,
    pub lower: Option<f64>,
    pub upper: Option<f64>,
    pub velocity: Option<f64>,
    pub effort: Option<f64>,
}

impl LoadOptions {
    /// Adds a locked joint.
    pub fn lock(mut self, joint: impl Into<String>, position: f64) -> Self {
        self.locked.push((joint.into(), position));
        self
    }

    /// Adds a limit override.
    pub fn limit_override(mut self, limits: LimitOverride) -> Self {
        self.limit_overrides.push(limits);
        self
    }
}

impl LimitOverride {
    /// An override of `joint` that changes nothing yet.
    pub fn new(joint: impl Into<String>) -> Self {
        LimitOverride {
            joint: joint.into(),
            ..Default::default()
        }
    }
}

impl RobotModel {
    /// Reads a URDF file. A missing file is [`RobotError::FileNotFound`] with the path.
    pub fn from_urdf_file(
        path: impl AsRef<Path>,
        options: &LoadOptions,
    ) -> Result<RobotModel, RobotError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| {
            if source.kind() == std::io::ErrorKind::NotFound {
                RobotError::FileNotFound {
                    path: path.to_path_buf(),
                }
            } else {
                RobotError::Io {
                    path: path.to_path_buf(),
                    source,
                }
            }
        })?;
        RobotModel::from_urdf_str(&text, options)
    }

    /// Reads URDF text: checks the XML itself, parses it with urdf-rs, builds the model.
    pub fn from_urdf_str(xml: &str, options: &LoadOptions) -> Result<RobotModel, RobotError> {
        let xml = xml.strip_prefix('\u{feff}').unwrap_or(xml);
        if xml.trim().is_empty() {
            return Err(RobotError::EmptyFile);
        }
        let root = raw::parse(xml)?;
        let facts = raw::check(&root)?;
        let robot = read_with_urdf_rs(xml)?;
        build(&robot, Some(&facts), options)
    }

    /// Builds the model from a tree urdf-rs already parsed (see the module docs for what
    /// cannot be detected without the XML text).
    pub fn from_urdf_robot(
        robot: &urdf_rs::Robot,
        options: &LoadOptions,
    ) -> Result<RobotModel, RobotError> {
        build(robot, None, options)
    }
}

impl TryFrom<&urdf_rs::Robot> for RobotModel {
    type Error = RobotError;

    /// Same as [`RobotModel::from_urdf_robot`] with default options (nothing locked).
    fn try_from(robot: &urdf_rs::Robot) -> Result<Self, Self::Error> {
        build(robot, None, &LoadOptions::default())
    }
}

fn read_with_urdf_rs(xml: &str) -> Result<urdf_rs::Robot, RobotError> {
    // urdf-rs and its XML crates are third-party code: a panic in them must not escape
    // this API, whatever the input.
    match std::panic::catch_unwind(|| urdf_rs::read_from_string(xml)) {
        Ok(Ok(robot)) => Ok(robot),
        Ok(Err(e)) => Err(RobotError::Urdf {
            message: e.to_string(),
        }),
        Err(_) => Err(RobotError::Urdf {
            message: "urdf-rs failed internally on this input".into(),
        }),
    }
}

/// The pass over the XML text: what urdf-rs would silently default or drop.
mod raw {
    use std::collections::HashSet;

    use xml::reader::{EventReader, ParserConfig, XmlEvent};

    use super::MAX_XML_DEPTH;
    use crate::error::RobotError;

    /// An XML element: name (with prefix if any), unprefixed attributes, children, line.
    #[derive(Debug)]
    pub(super) struct Node {
        pub name: String,
        attrs: Vec<(String, String)>,
        pub children: Vec<Node>,
        pub line: u64,
    }

    impl Node {
        pub fn attr(&self, name: &str) -> Option<&str> {
            self.attrs
                .iter()
                .find(|(k, _)| k == name)
                .map(|(_, v)| v.as_str())
        }

        pub fn child(&self, name: &str) -> Option<&Node> {
            self.children.iter().find(|c| c.name == name)
        }
    }

    /// Facts only the text can tell.
    #[derive(Debug, Default)]
    pub(super) struct Facts {
        /// Joints that have a `<limit>` element.
        pub joints_with_limit: HashSet<String>,
        /// Links that have an `<inertial>` element.
        pub links_with_inertial: HashSet<String>,
    }

    /// Parses well-formed XML into a tree (iteratively: deep input cannot overflow the stack).
    pub(super) fn parse(text: &str) -> Result<Node, RobotError> {
        let config = ParserConfig::new()
            .trim_whitespace(true)
            .ignore_comments(true);
        let mut reader = EventReader::new_with_config(text.as_bytes(), config);
        let mut stack: Vec<Node> = Vec::new();
        let mut root: Option<Node> = None;
        loop {
            let event = reader.next().map_err(|e| {
                let pos = xml::common::Position::position(&e);
                RobotError::MalformedXml {
                    line: pos.row + 1,
                    column: pos.column + 1,
                    message: e.msg().to_string(),
                }
            })?;
            match event {
                XmlEvent::StartElement {
                    name, attributes, ..
                } => {
                    let pos = xml::common::Position::position(&reader);
                    if stack.len() >= MAX_XML_DEPTH {
                        return Err(RobotError::MalformedXml {
                            line: pos.row + 1,
                            column: pos.column + 1,
                            message: format!("elements nested deeper than {MAX_XML_DEPTH} levels"),
                        });
                    }
                    let name = match name.prefix {
                        Some(p) => format!("{p}:{}", name.local_name),
                        None => name.local_name,
                    };
                    let attrs = attributes
                        .into_iter()
                        .filter(|a| a.name.prefix.is_none())
                        .map(|a| (a.name.local_name, a.value))
                        .collect();
                    stack.push(Node {
                        name,
                        attrs,
                        children: Vec::new(),
                        line: pos.row + 1,
                    });
                }
                XmlEvent::EndElement { .. } => {
                    if let Some(node) = stack.pop() {
                        match stack.last_mut() {
                            Some(parent) => parent.children.push(node),
                            None => root = Some(node),
                        }
                    }
                }
                XmlEvent::EndDocument => break,
                _ => {}
            }
        }
        root.ok_or(RobotError::EmptyFile)
    }

    /// Joint types URDF defines (plus `spherical`, which urdf-rs reads).
    const JOINT_TYPES: [&str; 7] = [
        "revolute",
        "continuous",
        "prismatic",
        "fixed",
        "floating",
        "planar",
        "spherical",
    ];

    /// Checks the elements urdf-rs reads, in document order; returns the facts it drops.
    pub(super) fn check(root: &Node) -> Result<Facts, RobotError> {
        if root.name != "robot" {
            return Err(RobotError::NotUrdf {
                root: root.name.clone(),
            });
        }
        // URDF 1.2 makes every <limit> attribute optional (urdf-rs follows).
        let limits_optional = root
            .attr("version")
            .and_then(|v| {
                let (major, minor) = v.trim().split_once('.')?;
                Some((major.parse::<u32>().ok()?, minor.parse::<u32>().ok()?))
            })
            .is_some_and(|v| v >= (1, 2));
        let mut facts = Facts::default();
        for node in &root.children {
            match node.name.as_str() {
                "link" => check_link(node, &mut facts)?,
                "joint" => check_joint(node, limits_optional, &mut facts)?,
                _ => {}
            }
        }
        Ok(facts)
    }

    fn check_link(node: &Node, facts: &mut Facts) -> Result<(), RobotError> {
        let name = required_attr(node, "name", "<link>")?;
        let Some(inertial) = node.child("inertial") else {
            return Ok(());
        };
        facts.links_with_inertial.insert(name.to_string());
        let ctx = format!("link '{name}' <inertial>");
        if let Some(origin) = inertial.child("origin") {
            check_origin(origin, &format!("{ctx} <origin>"))?;
        }
        let mass = required_child(inertial, "mass", &ctx)?;
        numbers(mass, "value", 1, true, &format!("{ctx} <mass>"))?;
        let inertia = required_child(inertial, "inertia", &ctx)?;
        for attr in ["ixx", "ixy", "ixz", "iyy", "iyz", "izz"] {
            numbers(inertia, attr, 1, true, &format!("{ctx} <inertia>"))?;
        }
        Ok(())
    }

    fn check_joint(
        node: &Node,
        limits_optional: bool,
        facts: &mut Facts,
    ) -> Result<(), RobotError> {
        let name = required_attr(node, "name", "<joint>")?;
        let ctx = format!("joint '{name}'");
        let kind = required_attr(node, "type", &ctx)?;
        if !JOINT_TYPES.contains(&kind) {
            return Err(RobotError::UnknownJointType {
                joint: name.to_string(),
                kind: kind.to_string(),
            });
        }
        for tag in ["parent", "child"] {
            let element = required_child(node, tag, &ctx)?;
            required_attr(element, "link", &format!("{ctx} <{tag}>"))?;
        }
        if let Some(origin) = node.child("origin") {
            check_origin(origin, &format!("{ctx} <origin>"))?;
        }
        if let Some(axis) = node.child("axis") {
            numbers(axis, "xyz", 3, true, &format!("{ctx} <axis>"))?;
        }
        if let Some(limit) = node.child("limit") {
            facts.joints_with_limit.insert(name.to_string());
            let lctx = format!("{ctx} <limit>");
            for attr in ["lower", "upper", "effort"] {
                numbers(limit, attr, 1, false, &lctx)?;
            }
            numbers(limit, "velocity", 1, !limits_optional, &lctx)?;
            if limits_optional {
                for attr in ["acceleration", "deceleration", "jerk"] {
                    numbers(limit, attr, 1, false, &lctx)?;
                }
            }
        }
        if let Some(mimic) = node.child("mimic") {
            let mctx = format!("{ctx} <mimic>");
            required_attr(mimic, "joint", &mctx)?;
            numbers(mimic, "multiplier", 1, false, &mctx)?;
            numbers(mimic, "offset", 1, false, &mctx)?;
        }
        if let Some(dynamics) = node.child("dynamics") {
            for attr in ["damping", "friction"] {
                numbers(dynamics, attr, 1, false, &format!("{ctx} <dynamics>"))?;
            }
        }
        if let Some(calibration) = node.child("calibration") {
            for attr in ["rising", "falling"] {
                numbers(calibration, attr, 1, false, &format!("{ctx} <calibration>"))?;
            }
        }
        if let Some(safety) = node.child("safety_controller") {
            let sctx = format!("{ctx} <safety_controller>");
            for attr in ["soft_lower_limit", "soft_upper_limit", "k_position"] {
                numbers(safety, attr, 1, false, &sctx)?;
            }
            numbers(safety, "k_velocity", 1, true, &sctx)?;
        }
        Ok(())
    }

    fn check_origin(origin: &Node, ctx: &str) -> Result<(), RobotError> {
        numbers(origin, "xyz", 3, false, ctx)?;
        numbers(origin, "rpy", 3, false, ctx)?;
        numbers(origin, "quat_xyzw", 4, false, ctx)
    }

    fn required_attr<'a>(
        node: &'a Node,
        attribute: &'static str,
        element: &str,
    ) -> Result<&'a str, RobotError> {
        node.attr(attribute)
            .ok_or_else(|| RobotError::MissingAttribute {
                element: element.to_string(),
                attribute,
                line: node.line,
            })
    }

    fn required_child<'a>(
        node: &'a Node,
        element: &'static str,
        parent: &str,
    ) -> Result<&'a Node, RobotError> {
        node.child(element)
            .ok_or_else(|| RobotError::MissingElement {
                parent: parent.to_string(),
                element,
                line: node.line,
            })
    }

    /// Checks that `attribute` (when present) holds `count` finite numbers.
    fn numbers(
        node: &Node,
        attribute: &'static str,
        count: usize,
        required: bool,
        element: &str,
    ) -> Result<(), RobotError> {
        let Some(value) = node.attr(attribute) else {
            return if required {
                required_attr(node, attribute, element).map(|_| ())
            } else {
                Ok(())
            };
        };
        let invalid = || RobotError::InvalidNumber {
            element: element.to_string(),
            attribute: attribute.to_string(),
            value: value.to_string(),
            expected: count,
            line: node.line,
        };
        let tokens: Vec<&str> = value.split_whitespace().collect();
        if tokens.len() != count {
            return Err(invalid());
        }
        for token in tokens {
            match token.parse::<f64>() {
                Ok(v) if v.is_finite() => {}
                Ok(_) => {
                    return Err(RobotError::NonFinite {
                        element: element.to_string(),
                        attribute: attribute.to_string(),
                        value: value.to_string(),
                        line: Some(node.line),
                    })
                }
                Err(_) => return Err(invalid()),
            }
        }
        Ok(())
    }
}

/// A rigid transform `x_a = r · x_b + p`.
#[derive(Debug, Clone, Copy)]
struct Frame {
    r: Matrix3<f64>,
    p: Vector3<f64>,
}

impl Frame {
    const IDENTITY: Frame = Frame {
        r: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        p: Vector3::new(0.0, 0.0, 0.0),
    };

    fn from_pose(pose: &urdf_rs::Pose) -> Frame {
        let [x, y, z] = pose.xyz.0;
        let [roll, pitch, yaw] = pose.rpy.0;
        // URDF rpy is R = Rz(yaw) Ry(pitch) Rx(roll), which is nalgebra's convention.
        Frame {
            r: Rotation3::from_euler_angles(roll, pitch, yaw).into_inner(),
            p: Vector3::new(x, y, z),
        }
    }

    /// `self ∘ other`.
    fn then(&self, other: &Frame) -> Frame {
        Frame {
            r: self.r * other.r,
            p: self.p + self.r * other.p,
        }
    }

    /// Motion of a joint at position `q` about / along its unit `axis`.
    fn motion(kind: JointKind, axis: &Vector3<f64>, q: f64) -> Frame {
        match kind {
            JointKind::Revolute | JointKind::Continuous => Frame {
                r: Rotation3::from_axis_angle(&Unit::new_unchecked(*axis), q).into_inner(),
                p: Vector3::zeros(),
            },
            JointKind::Prismatic => Frame {
                r: Matrix3::identity(),
                p: axis * q,
            },
        }
    }

    fn placement(&self) -> Placement {
        Placement {
            rotation: rows(&self.r),
            translation: [self.p.x, self.p.y, self.p.z],
        }
    }
}

fn rows(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

fn inertia_matrix(i: &urdf_rs::Inertia) -> Matrix3<f64> {
    Matrix3::new(
        i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
    )
}

/// A rigid body being merged from links: mass, COM and inertia about the COM, in the body frame.
#[derive(Debug, Clone, Copy)]
struct MassSum {
    mass: f64,
    com: Vector3<f64>,
    inertia: Matrix3<f64>,
}

impl MassSum {
    const ZERO: MassSum = MassSum {
        mass: 0.0,
        com: Vector3::new(0.0, 0.0, 0.0),
        inertia: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };

    /// Adds a link's inertial (given in the link frame) placed at `frame` in the body frame.
    /// Same arithmetic as Pinocchio's `Inertia::operator+=`: combining about the two COMs
    /// avoids the cancellation of summing second moments about the origin.
    fn add(&mut self, inertial: &urdf_rs::Inertial, frame: &Frame) {
        let f = frame.then(&Frame::from_pose(&inertial.origin));
        let (mb, cb) = (inertial.mass.value, f.p);
        let ib = f.r * inertia_matrix(&inertial.inertia) * f.r.transpose();
        let mab = self.mass + mb;
        let mab_inv = 1.0 / mab.max(f64::EPSILON);
        let d = self.com - cb;
        self.com = self.com * (self.mass * mab_inv) + cb * (mb * mab_inv);
        self.inertia += ib
            + (Matrix3::identity() * d.norm_squared() - d * d.transpose())
                * (self.mass * mb * mab_inv);
        self.mass = mab;
    }

    fn inertial(&self) -> Inertial {
        Inertial {
            mass: self.mass,
            com: [self.com.x, self.com.y, self.com.z],
            inertia: rows(&self.inertia),
        }
    }
}

/// Principal moments, ascending. Scaled to unit size first so huge entries cannot overflow;
/// `None` if the eigen-solver does not converge.
fn principal_moments(m: &Matrix3<f64>) -> Option<[f64; 3]> {
    let scale = m.amax();
    if scale == 0.0 {
        return Some([0.0; 3]);
    }
    let eig = SymmetricEigen::try_new(m / scale, f64::EPSILON, 1000)?;
    let mut e = [
        eig.eigenvalues[0] * scale,
        eig.eigenvalues[1] * scale,
        eig.eigenvalues[2] * scale,
    ];
    e.sort_by(f64::total_cmp);
    Some(e)
}

/// Checks a link's mass and inertia. `moving`: the link is the child of a moving joint, so it
/// needs positive mass and a positive definite inertia; other links may be massless.
fn check_inertial(
    link: &str,
    inertial: &urdf_rs::Inertial,
    moving: bool,
) -> Result<(), RobotError> {
    let mass = inertial.mass.value;
    if mass < 0.0 || (moving && mass <= 0.0) {
        return Err(RobotError::NonPositiveMass {
            link: link.to_string(),
            mass,
        });
    }
    let not_pd = |principal| RobotError::InertiaNotPositiveDefinite {
        link: link.to_string(),
        principal,
    };
    let principal = principal_moments(&inertia_matrix(&inertial.inertia))
        .ok_or_else(|| not_pd([f64::NAN; 3]))?;
    let [i1, i2, i3] = principal;
    // Relative to the largest moment: eigenvalues carry rounding of that size.
    let noise = 1e-12 * i3.abs();
    let definite = if moving {
        i3 > 0.0 && i1 > noise
    } else {
        i1 >= -noise
    };
    if !definite {
        return Err(not_pd(principal));
    }
    if i1 + i2 < i3 - TRIANGLE_RTOL * (i1 + i2 + i3).abs() {
        return Err(RobotError::InertiaTriangleInequality {
            link: link.to_string(),
            principal,
        });
    }
    Ok(())
}

fn moving_kind(t: &urdf_rs::JointType) -> Option<JointKind> {
    match t {
        urdf_rs::JointType::Revolute => Some(JointKind::Revolute),
        urdf_rs::JointType::Continuous => Some(JointKind::Continuous),
        urdf_rs::JointType::Prismatic => Some(JointKind::Prismatic),
        _ => None,
    }
}

/// Finite-ness of the parsed numbers (the text pass already rejects NaN/inf; this covers a
/// `urdf_rs::Robot` built or edited in code). Limits may be infinite: urdf-rs uses inf for
/// omitted limits of URDF 1.2.
fn check_finite(robot: &urdf_rs::Robot) -> Result<(), RobotError> {
    let non_finite = |element: String, attribute: &str, value: String| RobotError::NonFinite {
        element,
        attribute: attribute.to_string(),
        value,
        line: None,
    };
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    for link in &robot.links {
        let ctx = format!("link '{}' <inertial>", link.name);
        let i = &link.inertial;
        if !finite(&i.origin.xyz.0) {
            return Err(non_finite(
                format!("{ctx} <origin>"),
                "xyz",
                format!("{:?}", i.origin.xyz.0),
            ));
        }
        if !finite(&i.origin.rpy.0) {
            return Err(non_finite(
                format!("{ctx} <origin>"),
                "rpy",
                format!("{:?}", i.origin.rpy.0),
            ));
        }
        if !i.mass.value.is_finite() {
            return Err(non_finite(
                format!("{ctx} <mass>"),
                "value",
                i.mass.value.to_string(),
            ));
        }
        let m = &i.inertia;
        for (attr, v) in [
            ("ixx", m.ixx),
            ("ixy", m.ixy),
            ("ixz", m.ixz),
            ("iyy", m.iyy),
            ("iyz", m.iyz),
            ("izz", m.izz),
        ] {
            if !v.is_finite() {
                return Err(non_finite(format!("{ctx} <inertia>"), attr, v.to_string()));
            }
        }
    }
    for joint in &robot.joints {
        let ctx = format!("joint '{}'", joint.name);
        if !finite(&joint.origin.xyz.0) {
            return Err(non_finite(
                format!("{ctx} <origin>"),
                "xyz",
                format!("{:?}", joint.origin.xyz.0),
            ));
        }
        if !finite(&joint.origin.rpy.0) {
            return Err(non_finite(
                format!("{ctx} <origin>"),
                "rpy",
                format!("{:?}", joint.origin.rpy.0),
            ));
        }
        if !finite(&joint.axis.xyz.0) {
            return Err(non_finite(
                format!("{ctx} <axis>"),
                "xyz",
                format!("{:?}", joint.axis.xyz.0),
            ));
        }
        let l = &joint.limit;
        for (attr, v) in [
            ("lower", l.lower),
            ("upper", l.upper),
            ("velocity", l.velocity),
            ("effort", l.effort),
        ] {
            if v.is_nan() {
                return Err(non_finite(format!("{ctx} <limit>"), attr, v.to_string()));
            }
        }
    }
    Ok(())
}

/// Limits after the degenerate-limit rule, and what was degenerate (for the warning).
fn sanitize_limits(
    joint: &urdf_rs::Joint,
    kind: JointKind,
    has_limit: bool,
) -> (JointLimits, Vec<String>, [bool; 3]) {
    let l = &joint.limit;
    let mut notes = Vec::new();
    // [position, velocity, effort] degenerate
    let mut degenerate = [false; 3];
    let (lower, upper) = match kind {
        JointKind::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
        _ if l.lower < l.upper => (l.lower, l.upper),
        _ => {
            notes.push(format!("lower = {} >= upper = {}", l.lower, l.upper));
            degenerate[0] = true;
            (f64::NEG_INFINITY, f64::INFINITY)
        }
    };
    let mut positive = |value: f64, what: &str, slot: usize| {
        if value > 0.0 {
            value
        } else {
            notes.push(format!("{what} = {value} <= 0"));
            degenerate[slot] = true;
            f64::INFINITY
        }
    };
    let velocity = positive(l.velocity, "velocity", 1);
    let effort = positive(l.effort, "effort", 2);
    if !has_limit {
        notes = vec!["no <limit> element".into()];
    }
    (
        JointLimits {
            lower,
            upper,
            velocity,
            effort,
        },
        notes,
        degenerate,
    )
}

fn apply_override(
    limits: &mut JointLimits,
    kind: JointKind,
    o: &LimitOverride,
) -> Result<(), RobotError> {
    let invalid = |reason: String| RobotError::InvalidLimitOverride {
        joint: o.joint.clone(),
        reason,
    };
    for (what, v) in [
        ("lower", o.lower),
        ("upper", o.upper),
        ("velocity", o.velocity),
        ("effort", o.effort),
    ] {
        if v.is_some_and(f64::is_nan) {
            return Err(invalid(format!("{what} is NaN; give a number")));
        }
    }
    if kind == JointKind::Continuous && (o.lower.is_some() || o.upper.is_some()) {
        return Err(invalid(
            "continuous joints have no position limits (nq = 2: cos, sin); override velocity and effort only, or make the joint revolute".into(),
        ));
    }
    for (what, v) in [("velocity", o.velocity), ("effort", o.effort)] {
        if let Some(v) = v {
            if v <= 0.0 {
                return Err(invalid(format!(
                    "{what} = {v} must be > 0 (use inf for no limit)"
                )));
            }
        }
    }
    let lower = o.lower.unwrap_or(limits.lower);
    let upper = o.upper.unwrap_or(limits.upper);
    if lower >= upper {
        return Err(invalid(format!(
            "lower = {lower} must be below upper = {upper}"
        )));
    }
    limits.lower = lower;
    limits.upper = upper;
    limits.velocity = o.velocity.unwrap_or(limits.velocity);
    limits.effort = o.effort.unwrap_or(limits.effort);
    Ok(())
}

fn build(
    robot: &urdf_rs::Robot,
    facts: Option<&raw::Facts>,
    options: &LoadOptions,
) -> Result<RobotModel, RobotError> {
    if robot.links.is_empty() {
        return Err(RobotError::NoLinks {
            robot: robot.name.clone(),
        });
    }

    // Names.
    let mut link_index: HashMap<&str, usize> = HashMap::new();
    for (i, link) in robot.links.iter().enumerate() {
        if link_index.insert(link.name.as_str(), i).is_some() {
            return Err(RobotError::DuplicateLink {
                name: link.name.clone(),
            });
        }
    }
    let mut seen = HashSet::new();
    for joint in &robot.joints {
        if !seen.insert(joint.name.as_str()) {
            return Err(RobotError::DuplicateJoint {
                name: joint.name.clone(),
            });
        }
    }
    check_finite(robot)?;

    // Joint types URDF allows but a fixed-base, fully actuated arm cannot have.
    for joint in &robot.joints {
        let name = joint.name.clone();
        match joint.joint_type {
            urdf_rs::JointType::Floating => return Err(RobotError::FloatingJoint { joint: name }),
            urdf_rs::JointType::Planar => return Err(RobotError::PlanarJoint { joint: name }),
            urdf_rs::JointType::Spherical => {
                return Err(RobotError::UnsupportedJointType {
                    joint: name,
                    kind: "spherical".into(),
                })
            }
            _ => {}
        }
    }

    // Topology: parent and child links of every joint, one parent per link, one root.
    let mut ends = Vec::with_capacity(robot.joints.len());
    for joint in &robot.joints {
        let lookup = |link: &str, role: &'static str| {
            link_index
                .get(link)
                .copied()
                .ok_or_else(|| RobotError::UnknownLink {
                    joint: joint.name.clone(),
                    link: link.to_string(),
                    role,
                })
        };
        ends.push((
            lookup(&joint.parent.link, "parent")?,
            lookup(&joint.child.link, "child")?,
        ));
    }
    let mut parent_joints: Vec<Vec<usize>> = vec![Vec::new(); robot.links.len()];
    for (j, &(_, child)) in ends.iter().enumerate() {
        if let Some(v) = parent_joints.get_mut(child) {
            v.push(j);
        }
    }
    for (l, parents) in parent_joints.iter().enumerate() {
        if parents.len() > 1 {
            return Err(RobotError::ClosedChain {
                link: robot.links[l].name.clone(),
                joints: parents
                    .iter()
                    .map(|&j| robot.joints[j].name.clone())
                    .collect(),
            });
        }
    }
    let roots: Vec<usize> = (0..robot.links.len())
        .filter(|&l| parent_joints[l].is_empty())
        .collect();
    let root = match roots.as_slice() {
        [] => {
            return Err(RobotError::Cycle {
                links: robot.links.iter().map(|l| l.name.clone()).collect(),
            })
        }
        [root] => *root,
        _ => {
            return Err(RobotError::SeveralRoots {
                roots: roots.iter().map(|&l| robot.links[l].name.clone()).collect(),
            })
        }
    };
    // Children of each link in byte-wise joint-name order (urdfdom's std::map).
    let mut child_joints: Vec<Vec<usize>> = vec![Vec::new(); robot.links.len()];
    for (j, &(parent, _)) in ends.iter().enumerate() {
        if let Some(v) = child_joints.get_mut(parent) {
            v.push(j);
        }
    }
    for v in &mut child_joints {
        v.sort_by(|&a, &b| {
            robot.joints[a]
                .name
                .as_bytes()
                .cmp(robot.joints[b].name.as_bytes())
        });
    }
    // Depth-first preorder; links it never reaches hang on a cycle.
    let mut order = Vec::with_capacity(robot.joints.len());
    let mut reached = vec![false; robot.links.len()];
    let mut stack = vec![root];
    while let Some(l) = stack.pop() {
        if std::mem::replace(&mut reached[l], true) {
            continue;
        }
        for &j in child_joints[l].iter().rev() {
            stack.push(ends[j].1);
        }
        if let Some(&j) = parent_joints[l].first() {
            order.push(j);
        }
    }
    // Children were pushed in reverse, so they pop in name order and each subtree is
    // finished before the next sibling: `order` is the recursive preorder, Pinocchio's order.
    let unreached: Vec<String> = (0..robot.links.len())
        .filter(|&l| !reached[l])
        .map(|l| robot.links[l].name.clone())
        .collect();
    if !unreached.is_empty() {
        return Err(RobotError::Cycle { links: unreached });
    }

    // Moving joints in Pinocchio's order: kind, unit axis, limits.
    struct Moving {
        joint: usize,
        kind: JointKind,
        axis: Vector3<f64>,
        limits: JointLimits,
        notes: Vec<String>,
        degenerate: [bool; 3],
    }
    let mut moving: Vec<Moving> = Vec::new();
    for &j in &order {
        let joint = &robot.joints[j];
        let Some(kind) = moving_kind(&joint.joint_type) else {
            continue;
        };
        let axis = Vector3::from(joint.axis.xyz.0);
        let norm = axis.norm();
        // Finite: checked above.
        if norm < ZERO_AXIS_NORM {
            return Err(RobotError::ZeroAxis {
                joint: joint.name.clone(),
                axis: joint.axis.xyz.0,
            });
        }
        let has_limit = facts.is_none_or(|f| f.joints_with_limit.contains(&joint.name));
        if !has_limit && kind != JointKind::Continuous {
            return Err(RobotError::MissingLimit {
                joint: joint.name.clone(),
                kind,
            });
        }
        let (limits, notes, degenerate) = sanitize_limits(joint, kind, has_limit);
        moving.push(Moving {
            joint: j,
            kind,
            axis: axis / norm,
            limits,
            notes,
            degenerate,
        });
    }
    let names: Vec<String> = moving
        .iter()
        .map(|m| robot.joints[m.joint].name.clone())
        .collect();
    let known = || names.clone();
    let find = |name: &str| names.iter().position(|n| n == name);

    for o in &options.limit_overrides {
        let Some(k) = find(&o.joint) else {
            return Err(RobotError::UnknownJoint {
                joint: o.joint.clone(),
                context: "limit override",
                known: known(),
            });
        };
        let m = &mut moving[k];
        apply_override(&mut m.limits, m.kind, o)?;
        let covered = [
            o.lower.is_some() || o.upper.is_some(),
            o.velocity.is_some(),
            o.effort.is_some(),
        ];
        for (d, c) in m.degenerate.iter_mut().zip(covered) {
            *d &= !c;
        }
    }

    let mut locked_at: Vec<Option<f64>> = vec![None; moving.len()];
    for (name, position) in &options.locked {
        let Some(k) = find(name) else {
            return Err(RobotError::UnknownJoint {
                joint: name.clone(),
                context: "lock",
                known: known(),
            });
        };
        if locked_at[k].is_some() {
            return Err(RobotError::LockedTwice {
                joint: name.clone(),
            });
        }
        let l = moving[k].limits;
        if !(position.is_finite() && l.lower <= *position && *position <= l.upper) {
            return Err(RobotError::LockOutsideLimits {
                joint: name.clone(),
                position: *position,
                lower: l.lower,
                upper: l.upper,
            });
        }
        locked_at[k] = Some(*position);
    }
    if locked_at.iter().all(Option::is_some) {
        return Err(RobotError::NoMovingJoints {
            robot: robot.name.clone(),
            locked: options.locked.len(),
        });
    }
    for (m, lock) in moving.iter().zip(&locked_at) {
        let joint = &robot.joints[m.joint];
        if let (None, Some(mimic)) = (lock, &joint.mimic) {
            return Err(RobotError::MimicJoint {
                joint: joint.name.clone(),
                mimicked: mimic.joint.clone(),
            });
        }
    }

    // Mass properties: strict for the child link of every remaining moving joint.
    let mut body_link = vec![false; robot.links.len()];
    for (m, lock) in moving.iter().zip(&locked_at) {
        if lock.is_none() {
            body_link[ends[m.joint].1] = true;
        }
    }
    for (l, link) in robot.links.iter().enumerate() {
        let strict = body_link[l];
        if strict && facts.is_some_and(|f| !f.links_with_inertial.contains(&link.name)) {
            let joint = parent_joints[l]
                .first()
                .map(|&j| robot.joints[j].name.clone())
                .unwrap_or_default();
            return Err(RobotError::MissingInertial {
                joint,
                link: link.name.clone(),
            });
        }
        check_inertial(&link.name, &link.inertial, strict)?;
    }

    // Bodies: walk the tree again, merging links across fixed and locked joints.
    let mut state: HashMap<usize, (Option<usize>, Frame)> = HashMap::new(); // link -> (body, frame in body)
    let moving_of: HashMap<usize, usize> = moving
        .iter()
        .enumerate()
        .map(|(k, m)| (m.joint, k))
        .collect();
    let mut sums = vec![MassSum::ZERO; moving.len()];
    let mut base = MassSum::ZERO;
    let mut joints = Vec::new();
    let mut links: Vec<Link> = Vec::new();
    let mut body_of_moving: Vec<Option<usize>> = vec![None; moving.len()];
    let mut warnings = Vec::new();
    state.insert(root, (None, Frame::IDENTITY));
    base.add(&robot.links[root].inertial, &Frame::IDENTITY);
    for &j in &order {
        let joint = &robot.joints[j];
        let (parent, child) = ends[j];
        let Some(&(parent_body, parent_frame)) = state.get(&parent) else {
            continue;
        };
        let origin = parent_frame.then(&Frame::from_pose(&joint.origin));
        let moving_k = moving_of.get(&j).copied();
        let (body, frame) = match moving_k.map(|k| (k, locked_at[k])) {
            Some((k, None)) => {
                let m = &moving[k];
                let index = joints.len();
                body_of_moving[k] = Some(index);
                joints.push(Joint {
                    name: joint.name.clone(),
                    kind: m.kind,
                    parent_link: joint.parent.link.clone(),
                    child_link: joint.child.link.clone(),
                    axis: [m.axis.x, m.axis.y, m.axis.z],
                    limits: m.limits,
                });
                links.push(Link {
                    name: joint.child.link.clone(),
                    parent: parent_body,
                    placement: origin.placement(),
                    inertial: Inertial::ZERO,
                    body: Inertial::ZERO,
                    merged_links: Vec::new(),
                });
                if m.degenerate.iter().any(|&d| d) {
                    warnings.push(format!(
                        "joint '{}': degenerate limits in the URDF ({}), treated as unbounded; give real limits with a limit override \
                         (LimitOverride {{ joint: \"{}\", lower, upper, velocity, effort }}, or the registry's `limits` table)",
                        joint.name,
                        m.notes.join("; "),
                        joint.name
                    ));
                }
                (Some(index), Frame::IDENTITY)
            }
            Some((k, Some(q))) => (
                parent_body,
                origin.then(&Frame::motion(moving[k].kind, &moving[k].axis, q)),
            ),
            None => (parent_body, origin),
        };
        let inertial = &robot.links[child].inertial;
        match body {
            Some(b) => {
                if let (Some(sum), Some(link)) = (sums.get_mut(b), links.get_mut(b)) {
                    sum.add(inertial, &frame);
                    if link.name != robot.links[child].name {
                        link.merged_links.push(robot.links[child].name.clone());
                    }
                }
            }
            None => base.add(inertial, &frame),
        }
        state.insert(child, (body, frame));
    }
    for (b, link) in links.iter_mut().enumerate() {
        if let (Some(sum), Some(&li)) = (sums.get(b), link_index.get(link.name.as_str())) {
            link.body = sum.inertial();
            let mut own = MassSum::ZERO;
            own.add(&robot.links[li].inertial, &Frame::IDENTITY);
            link.inertial = own.inertial();
        }
    }

    Ok(RobotModel {
        name: robot.name.clone(),
        root_link: robot.links[root].name.clone(),
        joints,
        links,
        base: base.inertial(),
        locked: options.locked.clone(),
        warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const INERTIAL: &str = r#"<inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>"#;

    fn revolute(name: &str, parent: &str, child: &str) -> String {
        format!(
            r#"<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>"#
        )
    }

    #[test]
    fn children_are_visited_in_joint_name_order() {
        // Pinocchio 4.1 on this tree: [c_joint, a_joint, Z_joint, b_joint, tip2_joint]
        // ('_' sorts between 'Z' and 'a').
        let links: String = ["zz", "yy", "aa", "tip", "tip2"]
            .iter()
            .map(|l| format!(r#"<link name="{l}">{INERTIAL}</link>"#))
            .collect();
        let xml = format!(
            r#"<robot name="t"><link name="base"/><link name="mid"/>{links}{}{}{}{}<joint name="_fixed" type="fixed"><parent link="base"/><child link="mid"/></joint>{}</robot>"#,
            revolute("b_joint", "base", "aa"),
            revolute("tip2_joint", "aa", "tip2"),
            revolute("a_joint", "base", "zz"),
            revolute("Z_joint", "zz", "yy"),
            revolute("c_joint", "mid", "tip"),
        );
        let m = RobotModel::from_urdf_str(&xml, &LoadOptions::default()).unwrap();
        assert_eq!(
            m.joint_names(),
            ["c_joint", "a_joint", "Z_joint", "b_joint", "tip2_joint"]
        );
        let parents: Vec<_> = m.links.iter().map(|l| l.parent).collect();
        assert_eq!(parents, [None, None, Some(1), None, Some(3)]);
    }

    #[test]
    fn rpy_is_z_y_x() {
        let pose = urdf_rs::Pose {
            xyz: urdf_rs::Vec3([0.0; 3]),
            rpy: urdf_rs::Vec3([0.1, 0.2, 0.3]),
        };
        let r = Frame::from_pose(&pose).r;
        let expected = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.3)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), 0.2)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), 0.1);
        // Two products of three rotations: a few ulps.
        assert!((r - expected.into_inner()).amax() < 1e-15);
    }

    #[test]
    fn merged_body_obeys_parallel_axis_theorem() {
        // Two unit point-ish masses at x = ±1 on a fixed joint: COM at 0, Iyy = Izz grow by 2·1·1².
        let xml = format!(
            r#"<robot name="t"><link name="base"/>
            <link name="a"><inertial><origin xyz="1 0 0"/><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
            <link name="b"><inertial><origin xyz="1 0 0"/><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
            {}
            <joint name="f" type="fixed"><origin xyz="-2 0 0"/><parent link="a"/><child link="b"/></joint></robot>"#,
            revolute("j", "base", "a")
        );
        let m = RobotModel::from_urdf_str(&xml, &LoadOptions::default()).unwrap();
        let body = m.links[0].body;
        assert_eq!(body.mass, 2.0);
        assert!((body.com[0] - 0.0).abs() < 1e-15 && body.com[1] == 0.0);
        let i = body.inertia;
        // Sums of a handful of O(1) terms: 1e-14.
        assert!((i[0][0] - 0.2).abs() < 1e-14);
        assert!((i[1][1] - 2.2).abs() < 1e-14);
        assert!((i[2][2] - 2.2).abs() < 1e-14);
        assert_eq!(m.links[0].merged_links, ["b"]);
    }

    #[test]
    fn principal_moments_of_rotated_tensor() {
        let r = Rotation3::from_euler_angles(0.3, -0.7, 1.1).into_inner();
        let d = Matrix3::from_diagonal(&Vector3::new(1.0, 2.0, 2.5));
        let e = principal_moments(&(r * d * r.transpose())).unwrap();
        for (got, want) in e.iter().zip([1.0, 2.0, 2.5]) {
            assert!((got - want).abs() < 1e-13, "{e:?}");
        }
    }

    #[test]
    fn triangle_boundary_is_accepted_and_beyond_rejected() {
        let inertial = |izz: f64| urdf_rs::Inertial {
            origin: Default::default(),
            mass: urdf_rs::Mass { value: 1.0 },
            inertia: urdf_rs::Inertia {
                ixx: 0.5,
                ixy: 0.0,
                ixz: 0.0,
                iyy: 0.5,
                iyz: 0.0,
                izz,
            },
        };
        // A thin disc sits exactly on I1 + I2 = I3.
        assert!(check_inertial("disc", &inertial(1.0), true).is_ok());
        assert!(matches!(
            check_inertial("bad", &inertial(1.01), true),
            Err(RobotError::InertiaTriangleInequality { .. })
        ));
    }
}
