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
//! # The text read, as urdfdom reads it
//!
//! From URDF text the reader takes what urdfdom (Pinocchio's URDF reader) takes, and hands
//! only that to urdf-rs, which alone would read more:
//!
//! - elements and attributes with a namespace prefix (`<x:limit>`, `x:upper="..."`) are not
//!   URDF and are ignored with everything inside them (the prefix must be declared with
//!   `xmlns:x`, or the XML is malformed);
//! - where URDF has one `<origin>`, `<limit>`, `<inertial>`, ... the first is read and
//!   later ones ignored; values are attributes only (`<limit><upper>1</upper></limit>` sets
//!   no upper limit); unknown elements and attributes are ignored;
//! - the text is UTF-8, whatever `<?xml encoding=...?>` says.
//!
//! Refused: a file that is not a regular file (FIFO, device, directory), more than
//! [`MAX_URDF_BYTES`] (16 MiB), bytes that are not UTF-8, entity declarations
//! (`<!ENTITY`: urdfdom does not expand entities, and nested ones are the "billion laughs"),
//! anything outside the one `<robot>` root element (urdfdom ignores a second `<robot>`), and
//! elements nested deeper than [`MAX_XML_DEPTH`] (498 levels, TinyXML2's limit). Chains of
//! thousands of links load in well under a second: no pass is quadratic or recursive.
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
//! | `velocity = 0`        | `velocity = +inf`     |
//! | `effort = 0`          | `effort = +inf`       |
//!
//! and `RobotModel::warnings` gets one line per joint naming the joint, what was degenerate
//! and how to override it. A negative velocity or effort is an error, as in Pinocchio. [`LoadOptions::limit_overrides`] are applied after that (a
//! warning disappears when the overrides replace every degenerate value of its joint).
//!
//! # Errors
//!
//! Loading never panics; every problem is a [`RobotError`] whose message says the fix.
//!
//! | problem | error |
//! |---------|-------|
//! | file missing / unreadable | `FileNotFound { path }`, `Io { path, source }` |
//! | directory, FIFO, device, socket | `NotRegularFile { path, kind }` |
//! | more than [`MAX_URDF_BYTES`] | `TooLarge { path, size, at_least, max }` |
//! | file not UTF-8 | `NotUtf8 { path, offset }` |
//! | empty text | `EmptyFile` |
//! | `<!ENTITY` declaration | `XmlEntity { line }` |
//! | not well-formed XML (also NUL, undeclared prefix) | `MalformedXml { line, column, message }` |
//! | nesting deeper than [`MAX_XML_DEPTH`] | `TooDeep { line, max }` |
//! | a second root element | `SecondRoot { line, element }` |
//! | root element not `<robot>` | `NotUrdf { root }` |
//! | required attribute / element missing | `MissingAttribute`, `MissingElement` |
//! | number that does not parse, wrong count | `InvalidNumber` |
//! | NaN or inf in origin, axis, limit, mass, inertia, ... | `NonFinite` |
//! | joint `type` URDF does not define | `UnknownJointType { joint, kind }` |
//! | floating / planar / spherical joint | `FloatingJoint`, `PlanarJoint`, `UnsupportedJointType` |
//! | no link | `NoLinks` |
//! | duplicate link / joint / `<robot>` material name | `DuplicateLink`, `DuplicateJoint`, `DuplicateMaterial` |
//! | joint names a missing parent or child link | `UnknownLink { joint, link, role }` |
//! | link with two parent joints | `ClosedChain` |
//! | joints forming a cycle | `Cycle { links }` |
//! | several root links | `SeveralRoots { roots }` |
//! | zero joint axis | `ZeroAxis` |
//! | revolute / prismatic joint without `<limit>` | `MissingLimit` |
//! | negative velocity, effort or friction (Pinocchio refuses it) | `NegativeValue` |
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
//! Messages show at most 80 characters of a value and 10 names of a list.
//!
//! [`RobotModel::from_urdf_str`] and [`RobotModel::from_urdf_file`] check the XML text
//! first (urdf-rs silently defaults missing `<limit>`, `<inertial>` and unparsable vector
//! components), then the parsed tree. [`TryFrom<&urdf_rs::Robot>`] sees only the parsed tree:
//! there a missing `<inertial>` shows up as `NonPositiveMass` (urdf-rs gives mass 0) and a
//! missing `<limit>` as degenerate limits.
use std::fs::File;
use std::io::Read;
use std::path::Path;

use crate::error::RobotError;
use crate::model::RobotModel;

mod bodies;
mod checks;
mod joints;
mod parse;
mod tree;

pub use parse::MAX_XML_DEPTH;

/// Largest URDF read, in bytes (16 MiB). example-robot-data's URDFs are under 1 MB (the
/// largest, tiago_dual, 0.2 MB); the limit keeps a wrong path (a log, a disk image) from
/// being read into memory whole. A file at the limit made only of links and joints (a
/// 52 000-link chain) still loads, in ~8 s of CPU and ~1.1 GB, most of it urdf-rs's.
pub const MAX_URDF_BYTES: u64 = 16 << 20;

/// Relative tolerance of the triangle inequality on principal moments:
/// `I1 + I2 ≥ I3 − TRIANGLE_RTOL · (I1 + I2 + I3)`. URDF inertias are often printed with
/// about six significant digits, and a thin disc or rod sits exactly on the boundary.
pub const TRIANGLE_RTOL: f64 = 1e-6;

/// An axis shorter than this is a zero axis: far below any intended direction, far above
/// rounding noise of a typed-in unit vector.
pub const ZERO_AXIS_NORM: f64 = 1e-9;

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
    /// Reads a URDF file: a regular file of at most [`MAX_URDF_BYTES`] of UTF-8 text.
    /// A missing file is [`RobotError::FileNotFound`] with the path; a directory, FIFO or
    /// device is [`RobotError::NotRegularFile`] (checked before opening: a FIFO would block,
    /// `/dev/zero` never ends).
    pub fn from_urdf_file(
        path: impl AsRef<Path>,
        options: &LoadOptions,
    ) -> Result<RobotModel, RobotError> {
        let text = read_urdf_file(path.as_ref())?;
        RobotModel::from_urdf_str(&text, options)
    }

    /// Reads URDF text (at most [`MAX_URDF_BYTES`]): checks the XML itself, parses it with
    /// urdf-rs, builds the model.
    pub fn from_urdf_str(xml: &str, options: &LoadOptions) -> Result<RobotModel, RobotError> {
        check_size(None, xml.len() as u64, false)?;
        let (robot, facts) = parse::read(xml)?;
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

/// The text of a URDF file, within the limits [`RobotModel::from_urdf_file`] states.
fn read_urdf_file(path: &Path) -> Result<String, RobotError> {
    let io = |source: std::io::Error| {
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
    };
    let metadata = std::fs::metadata(path).map_err(io)?;
    check_regular(path, &metadata)?;
    check_size(Some(path), metadata.len(), false)?;
    let file = File::open(path).map_err(io)?;
    // The path may name another file by now: check the one opened, and read no more than
    // the limit, since a file can grow while it is read.
    let metadata = file.metadata().map_err(io)?;
    check_regular(path, &metadata)?;
    check_size(Some(path), metadata.len(), false)?;
    let size = usize::try_from(metadata.len()).unwrap_or(0);
    let bytes = read_capped(file, path, size)?;
    String::from_utf8(bytes).map_err(|e| RobotError::NotUtf8 {
        path: path.to_path_buf(),
        offset: e.utf8_error().valid_up_to(),
    })
}

/// At most [`MAX_URDF_BYTES`] from `source` (`size`: the expected length); `TooLarge` if
/// there is more.
fn read_capped(source: impl Read, path: &Path, size: usize) -> Result<Vec<u8>, RobotError> {
    let mut bytes = Vec::with_capacity(size);
    source
        .take(MAX_URDF_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|source| RobotError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    check_size(Some(path), bytes.len() as u64, true)?;
    Ok(bytes)
}

/// Only regular files are read.
fn check_regular(path: &Path, metadata: &std::fs::Metadata) -> Result<(), RobotError> {
    let t = metadata.file_type();
    if t.is_file() {
        return Ok(());
    }
    let kind = if t.is_dir() {
        "a directory"
    } else {
        special_kind(&t)
    };
    Err(RobotError::NotRegularFile {
        path: path.to_path_buf(),
        kind,
    })
}

#[cfg(unix)]
fn special_kind(t: &std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_fifo() {
        "a FIFO (named pipe)"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "a special file"
    }
}

#[cfg(not(unix))]
fn special_kind(_: &std::fs::FileType) -> &'static str {
    "a special file"
}

/// `size` bytes (`at_least`: a lower bound) are within [`MAX_URDF_BYTES`].
fn check_size(path: Option<&Path>, size: u64, at_least: bool) -> Result<(), RobotError> {
    if size <= MAX_URDF_BYTES {
        return Ok(());
    }
    Err(RobotError::TooLarge {
        path: path.map(Path::to_path_buf),
        size,
        at_least,
        max: MAX_URDF_BYTES,
    })
}

/// The passes over a parsed tree. Each returns the first fault it finds, so their order
/// decides which error an input with several faults gets. `facts` is what the text pass
/// found ([`parse::read`]); `None` for a tree built in code, where those checks cannot run.
fn build(
    robot: &urdf_rs::Robot,
    facts: Option<&parse::Facts>,
    options: &LoadOptions,
) -> Result<RobotModel, RobotError> {
    let link_index = tree::index_names(robot)?;
    checks::check_finite(robot)?;
    joints::check_supported(robot)?;
    let tree = tree::Tree::new(robot, &link_index)?;
    let mut moving = joints::moving_joints(robot, &tree.order, facts)?;
    joints::apply_overrides(robot, &mut moving, &options.limit_overrides)?;
    joints::apply_locks(robot, &mut moving, &options.locked)?;
    joints::check_mimic(robot, &moving)?;
    checks::check_mass_properties(robot, &tree, &moving, facts)?;
    Ok(bodies::assemble(
        robot,
        &tree,
        &link_index,
        &moving,
        options,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endless_input_stops_at_the_limit() {
        // What /dev/zero would give if it got past the file-type check.
        match read_capped(std::io::repeat(0), Path::new("endless"), 0) {
            Err(e @ RobotError::TooLarge { at_least: true, .. }) => {
                let RobotError::TooLarge { size, max, .. } = &e else {
                    unreachable!()
                };
                assert_eq!((*size, *max), (MAX_URDF_BYTES + 1, MAX_URDF_BYTES));
                assert!(e.to_string().contains("at least 16777217 bytes"), "{e}");
            }
            other => panic!("{:?}", other.map(|b| b.len())),
        }
    }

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
}
