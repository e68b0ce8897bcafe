//! Error types of recede-robot.
use std::path::PathBuf;

use thiserror::Error;

use crate::display::Num;
use crate::model::JointKind;

/// Errors of model loading (URDF reading, locking, limit overrides) and of the registry.
///
/// Every message says what is wrong, where (file line, joint or link name) and how to fix it.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum RobotError {
    /// The URDF file does not exist.
    #[error("URDF file not found: {}; check the path (relative paths start at the current directory)", .path.display())]
    FileNotFound { path: PathBuf },
    /// The URDF file exists but could not be read (permissions, not UTF-8, ...).
    #[error("cannot read URDF file {}: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The URDF path is not a regular file (a directory, FIFO, device, socket): such input
    /// can block forever or never end, so it is not read.
    #[error("URDF path {} is {kind}, not a regular file; pass the path of a .urdf file (save piped or generated URDF to a file first)", .path.display())]
    NotRegularFile { path: PathBuf, kind: &'static str },
    /// The URDF is larger than [`crate::urdf::MAX_URDF_BYTES`].
    #[error("URDF {} is {}{size} bytes, over the limit of {max} bytes (real robot URDFs are under 1 MB); check that it is the right file, or strip what the model does not need (embedded meshes, comments)", .path.as_ref().map(|p| format!("file {}", p.display())).unwrap_or_else(|| "text".into()), if *.at_least { "at least " } else { "" })]
    TooLarge {
        /// The file, when read from one.
        path: Option<PathBuf>,
        /// Its size in bytes (a lower bound when `at_least`: the file grew while being read).
        size: u64,
        at_least: bool,
        max: u64,
    },
    /// The URDF file is not UTF-8 text.
    #[error("URDF file {} is not UTF-8 text (invalid byte at offset {offset}); URDF is UTF-8 XML: check that it is the right file, or convert it (iconv -t UTF-8)", .path.display())]
    NotUtf8 { path: PathBuf, offset: usize },
    /// The URDF declares XML entities (`<!ENTITY ...>`).
    #[error("line {line}: the URDF declares an XML entity (<!ENTITY ...>); urdfdom, which Pinocchio uses, does not expand entities, so the file would not mean the same to both: write the values out in place")]
    XmlEntity { line: u64 },
    /// XML elements nested deeper than [`crate::urdf::MAX_XML_DEPTH`].
    #[error("line {line}: XML elements are nested deeper than {max} levels; a URDF needs about five: check the markup (unclosed tags)")]
    TooDeep { line: u64, max: usize },
    /// A second root element after `<robot>` (urdfdom would ignore it).
    #[error("line {line}: a second root element <{element}> follows <robot>; a URDF has exactly one root element: remove it, or move what it holds into the first <robot>")]
    SecondRoot { line: u64, element: String },
    /// The URDF text is empty or only whitespace.
    #[error("the URDF is empty: expected a <robot name=\"...\"> element with links and joints")]
    EmptyFile,
    /// The text is not well-formed XML.
    #[error("malformed XML at line {line}, column {column}: {message}; fix the markup (unclosed tag, stray character, bad quoting)")]
    MalformedXml {
        line: u64,
        column: u64,
        message: String,
    },
    /// The XML root element is not `<robot>`.
    #[error("the XML root element is <{root}>, not <robot>: this is not a URDF (xacro files must be expanded first)")]
    NotUrdf { root: String },
    /// urdf-rs rejected the document for a reason not covered by the checks above.
    #[error("urdf-rs cannot read the URDF: {message}")]
    Urdf { message: String },
    /// A required attribute is missing.
    #[error("{element} (line {line}) has no `{attribute}` attribute; add it")]
    MissingAttribute {
        element: String,
        attribute: &'static str,
        line: u64,
    },
    /// A required child element is missing.
    #[error("{parent} (line {line}) has no <{element}> element; add it")]
    MissingElement {
        parent: String,
        element: &'static str,
        line: u64,
    },
    /// A numeric attribute does not parse, or has the wrong number of components.
    #[error("{element} (line {line}): `{attribute}=\"{}\"` is not valid: expected {expected} number(s), plain decimals (like -0.5 or 1e-3) separated by spaces and nothing else", shorten(.value))]
    InvalidNumber {
        element: String,
        attribute: String,
        value: String,
        expected: usize,
        line: u64,
    },
    /// A numeric attribute is NaN or infinite.
    #[error("{element}{}: `{attribute}` = {} is not finite; every number in a URDF must be finite", line_suffix(*.line), shorten(.value))]
    NonFinite {
        element: String,
        attribute: String,
        value: String,
        /// Line in the URDF text, when known (not for an already parsed `urdf_rs::Robot`).
        line: Option<u64>,
    },
    /// A joint `type` that URDF does not define.
    #[error("joint '{joint}' has unknown type \"{kind}\"; use one of revolute, continuous, prismatic, fixed (types are lower case)")]
    UnknownJointType { joint: String, kind: String },
    /// A joint type URDF defines but this crate does not support (other than floating and planar).
    #[error("joint '{joint}' has type \"{kind}\", which is not supported; use revolute, continuous, prismatic or fixed")]
    UnsupportedJointType { joint: String, kind: String },
    /// A floating joint (a free-flying base).
    #[error("joint '{joint}' is floating: only fixed-base arms are supported; remove the floating joint and its world link so the arm base is the root link")]
    FloatingJoint { joint: String },
    /// A planar joint.
    #[error("joint '{joint}' is planar, which is not supported; model it as two prismatic joints and one revolute joint")]
    PlanarJoint { joint: String },
    /// A moving joint with `<mimic>`.
    #[error("joint '{joint}' mimics joint '{mimicked}': mimic joints are not supported; lock '{joint}' (LoadOptions::locked, or the registry's `lock` table) or remove its <mimic> element")]
    MimicJoint { joint: String, mimicked: String },
    /// The URDF has no `<link>`.
    #[error("robot '{robot}' has no <link> element; a URDF needs at least a base link and one moving joint")]
    NoLinks { robot: String },
    /// Two links with one name.
    #[error("two links are named '{name}'; link names must be unique")]
    DuplicateLink { name: String },
    /// Two joints with one name.
    #[error("two joints are named '{name}'; joint names must be unique")]
    DuplicateJoint { name: String },
    /// A joint references a link that is not declared.
    #[error("joint '{joint}' names {role} link '{link}', which is not declared; add <link name=\"{link}\"/> or fix the name")]
    UnknownLink {
        joint: String,
        link: String,
        role: &'static str,
    },
    /// A link is the child of two or more joints (a closed kinematic chain).
    #[error("link '{link}' is the child of joints {}: closed kinematic chains are not supported; give each link exactly one parent joint", quoted(.joints))]
    ClosedChain { link: String, joints: Vec<String> },
    /// Links that cannot be reached from a root: the joints form a cycle.
    #[error("the joints form a cycle through links {}: a URDF must be a tree; remove one joint of the cycle", quoted(.links))]
    Cycle { links: Vec<String> },
    /// More than one link has no parent joint.
    #[error("the URDF has several root links ({}): connect them with joints so that exactly one link has no parent", quoted(.roots))]
    SeveralRoots { roots: Vec<String> },
    /// A moving joint whose axis is (numerically) zero.
    #[error(
        "joint '{joint}' has a zero axis {axis:?}; give <axis xyz=\"...\"> a non-zero direction"
    )]
    ZeroAxis { joint: String, axis: [f64; 3] },
    /// A revolute or prismatic joint without `<limit>`.
    #[error("{kind} joint '{joint}' has no <limit> element, which URDF requires; add <limit lower=\"...\" upper=\"...\" velocity=\"...\" effort=\"...\"/>")]
    MissingLimit { joint: String, kind: JointKind },
    /// A moving joint with a negative velocity or effort limit or friction.
    #[error("joint '{joint}' has <{element} {attribute}=\"{}\">, which cannot be negative (Pinocchio refuses it too); give its magnitude, or 0 if there is none", Num(*.value))]
    NegativeValue {
        joint: String,
        /// `limit` or `dynamics`.
        element: &'static str,
        attribute: &'static str,
        value: f64,
    },
    /// Two `<material>` elements of `<robot>` with one name.
    #[error("two <material> elements of <robot> are named '{name}'; material names must be unique (urdfdom refuses the file)")]
    DuplicateMaterial { name: String },
    /// The child link of a moving joint has no `<inertial>`.
    #[error("link '{link}' (moved by joint '{joint}') has no <inertial> element; add its mass, center of mass and inertia tensor, or lock joint '{joint}'")]
    MissingInertial { joint: String, link: String },
    /// A mass that is not positive (zero is allowed only on links that no joint moves by itself).
    #[error("link '{link}' has mass {mass}: a link moved by a joint needs a positive mass, and no link may have a negative mass; fix <mass value>")]
    NonPositiveMass { link: String, mass: f64 },
    /// An inertia tensor with a non-positive principal moment.
    #[error("link '{link}' has an inertia tensor that is not positive definite (principal moments {principal:?}); fix <inertia> (ixx, iyy, izz > 0, products of inertia small enough)")]
    InertiaNotPositiveDefinite { link: String, principal: [f64; 3] },
    /// Principal moments that violate the triangle inequality I1 + I2 ≥ I3.
    #[error("link '{link}' has principal moments {principal:?} that violate the triangle inequality (I1 + I2 >= I3 for every ordering): no rigid body has this inertia; fix <inertia>")]
    InertiaTriangleInequality { link: String, principal: [f64; 3] },
    /// No revolute, continuous or prismatic joint is left (after locking).
    #[error("robot '{robot}' has no moving joint (revolute, continuous or prismatic){}; nothing to control: make at least one joint revolute, continuous or prismatic{}", if *.locked > 0 { format!(" after locking {} joint(s)", .locked) } else { String::new() }, if *.locked > 0 { ", or lock fewer joints" } else { "" })]
    NoMovingJoints { robot: String, locked: usize },
    /// A lock or limit override names a joint that is not a moving joint of the URDF.
    #[error("{context} names joint '{joint}', which is not a moving joint of the URDF; known moving joints: {}", listed(.known))]
    UnknownJoint {
        joint: String,
        context: &'static str,
        known: Vec<String>,
    },
    /// One joint locked twice.
    #[error("joint '{joint}' is locked twice; lock each joint once")]
    LockedTwice { joint: String },
    /// A locked position outside the joint's limits (or not finite).
    #[error("joint '{joint}' is locked at {position}, outside its limits [{lower}, {upper}]; choose a position inside the limits or widen them with a limit override")]
    LockOutsideLimits {
        joint: String,
        position: f64,
        lower: f64,
        upper: f64,
    },
    /// A limit override with an invalid value.
    #[error("limit override of joint '{joint}': {reason}")]
    InvalidLimitOverride { joint: String, reason: String },
    /// A robot name the registry does not know.
    #[error("unknown robot '{name}'; known robots: {}; add one of your own in a registry file (--registry FILE or $RECEDE_REGISTRY, the format of robots/registry.toml)", .known.join(", "))]
    UnknownRobot { name: String, known: Vec<String> },
    /// A registry entry whose URDF lives in example-robot-data, with no data directory found.
    #[error("robot '{robot}' needs example-robot-data, whose robots/ directory was not found; run `make test` (or the project's setup) to create .venv, or set RECEDE_ROBOT_DATA to .../share/example-robot-data/robots")]
    RobotDataNotFound { robot: String },
    /// The registry file is malformed or inconsistent.
    #[error("robot registry: {message}")]
    Registry { message: String },
    /// A user registry file (`--registry`, `$RECEDE_REGISTRY`) that cannot be read or is
    /// malformed.
    #[error("robot registry {}: {message}", .path.display())]
    UserRegistry { path: PathBuf, message: String },
}

fn line_suffix(line: Option<u64>) -> String {
    line.map(|l| format!(" (line {l})")).unwrap_or_default()
}

/// Names as a message lists them: quoted, the first [`LISTED`] only.
fn quoted(names: &[String]) -> String {
    list(names, |n| format!("'{}'", shorten(n)))
}

/// Names as a message lists them: the first [`LISTED`] only.
fn listed(names: &[String]) -> String {
    list(names, shorten)
}

fn list(names: &[String], show: impl Fn(&str) -> String) -> String {
    let mut list = names
        .iter()
        .take(LISTED)
        .map(|n| show(n))
        .collect::<Vec<_>>()
        .join(", ");
    if names.len() > LISTED {
        list.push_str(&format!(" and {} more", names.len() - LISTED));
    }
    list
}

/// How many names a message lists.
const LISTED: usize = 10;

/// How many characters of a value a message shows.
const SHOWN: usize = 80;

/// A value as a message shows it: at most [`SHOWN`] characters, the length when cut.
fn shorten(value: &str) -> String {
    match value.char_indices().nth(SHOWN) {
        None => value.to_string(),
        Some((end, _)) => format!(
            "{}... ({} bytes)",
            value.get(..end).unwrap_or_default(),
            value.len()
        ),
    }
}

/// Errors of a dynamics backend (native or Pinocchio).
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum DynamicsError {
    /// An input vector or matrix has the wrong size.
    #[error("{what}: expected length {expected}, got {got}")]
    DimensionMismatch {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    /// An input holds NaN or infinity.
    #[error("{what} contains a non-finite value at index {index}")]
    NonFinite { what: &'static str, index: usize },
    /// A scalar parameter outside its domain (e.g. a sampling time that is not > 0).
    #[error("{what} = {value} is invalid: it must be {requirement}")]
    InvalidParameter {
        what: &'static str,
        value: f64,
        requirement: &'static str,
    },
    /// The backend computed a non-finite result (the state left the model's domain).
    #[error("{what} produced a non-finite result")]
    NonFiniteResult { what: &'static str },
    /// Discretization of a linearization failed.
    #[error(transparent)]
    Zoh(#[from] recede_zoh::ZohError),
    /// The backend (e.g. Pinocchio through Python) failed; the message says why.
    #[error("dynamics backend: {0}")]
    Backend(Box<dyn std::error::Error + Send + Sync>),
    /// A count (nodes, substeps, a stage index) beyond its documented maximum.
    #[error("{what} = {value} is more than {max}; {fix}")]
    TooLarge {
        what: &'static str,
        value: usize,
        max: usize,
        fix: &'static str,
    },
    /// The memory for `count` entries of `what` could not be reserved.
    #[error("no memory for {count} {what}; {fix}")]
    NoMemory {
        what: &'static str,
        count: usize,
        fix: &'static str,
    },
    /// A scalar outside its domain, shown short (see [`crate::display::Num`]).
    #[error("{what} = {} is invalid: it must be {requirement}", crate::display::Num(*.value))]
    OutOfRange {
        what: &'static str,
        value: f64,
        requirement: &'static str,
    },
}
