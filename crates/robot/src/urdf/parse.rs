//! The pass over the XML text, then urdf-rs.
//!
//! The text is read once with xml-rs into a tree of the elements urdfdom (Pinocchio's URDF
//! reader) would see, checked element by element in document order, and written back as the
//! plain XML urdf-rs parses. urdf-rs alone would read more than urdfdom does: namespaced
//! elements (`<x:limit>`), child elements standing in for attributes
//! (`<limit><upper>1</upper>`), a second `<limit>`, a second root. Giving it only what
//! urdfdom reads keeps the two readers on one model, and the facts urdf-rs drops (a missing
//! `<limit>` or `<inertial>`) are kept for the later passes.
use std::fmt::Write as _;

use xml::reader::{EventReader, ParserConfig, XmlEvent};

use crate::error::RobotError;

/// Deepest element nesting read, the `<robot>` root being level 1: TinyXML2's limit as
/// Pinocchio 4.1 (urdfdom) applies it (498 levels load, 499 do not). URDF itself needs five.
/// Nothing deeper is stored, so depth costs no stack in the passes that follow.
pub const MAX_XML_DEPTH: usize = 498;

/// Reads URDF text: the parsed tree, and the [`Facts`] only the text holds. Checks, in
/// order: empty text, no entity declaration, well-formed XML with one `<robot>` root, every
/// element urdf-rs reads (attributes present, numbers finite and counted right), then
/// urdf-rs itself.
pub(super) fn read(xml: &str) -> Result<(urdf_rs::Robot, Facts), RobotError> {
    let xml = xml.strip_prefix('\u{feff}').unwrap_or(xml);
    if xml.trim().is_empty() {
        return Err(RobotError::EmptyFile);
    }
    refuse_entities(xml)?;
    let root = parse(xml)?;
    let facts = check(&root)?;
    let robot = read_with_urdf_rs(&canonical(&root))?;
    if robot.links.len() != facts.link_has_inertial.len()
        || robot.joints.len() != facts.joint_has_limit.len()
    {
        return Err(RobotError::Urdf {
            message: format!(
                "urdf-rs read {} links and {} joints where the text has {} and {}",
                robot.links.len(),
                robot.joints.len(),
                facts.link_has_inertial.len(),
                facts.joint_has_limit.len()
            ),
        });
    }
    Ok((robot, facts))
}

/// urdf-rs on text the XML pass accepted; what it still rejects is [`RobotError::Urdf`].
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

/// Entity declarations are refused before parsing: urdfdom does not expand entities (it
/// reads `&v;` as text), so an expanded file would mean something else to Pinocchio; and
/// nested entities ("billion laughs") are the classic way to make a small XML file huge.
fn refuse_entities(xml: &str) -> Result<(), RobotError> {
    match xml.find("<!ENTITY") {
        Some(at) => Err(RobotError::XmlEntity {
            line: line_of(xml, at),
        }),
        None => Ok(()),
    }
}

/// 1-based line of byte `at`.
fn line_of(text: &str, at: usize) -> u64 {
    let before = text.get(..at).unwrap_or(text);
    before.bytes().filter(|&b| b == b'\n').count() as u64 + 1
}

/// An element urdfdom reads: name, the attributes it reads (document order), children, line.
#[derive(Debug)]
struct Node {
    name: String,
    attrs: Vec<(String, String)>,
    children: Vec<Node>,
    line: u64,
}

impl Node {
    fn attr(&self, name: &str) -> Option<&str> {
        self.attrs
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }

    /// The first child named `name`: urdfdom's `FirstChildElement`.
    fn child(&self, name: &str) -> Option<&Node> {
        self.children.iter().find(|c| c.name == name)
    }
}

/// Facts only the text can tell, by index into `robot.links` / `robot.joints` (document
/// order, which urdf-rs keeps).
#[derive(Debug, Default)]
pub(super) struct Facts {
    /// Whether each joint has a `<limit>` element.
    pub joint_has_limit: Vec<bool>,
    /// Whether each link has an `<inertial>` element.
    pub link_has_inertial: Vec<bool>,
}

/// A name as written, with its prefix.
fn qualified(name: &xml::name::OwnedName) -> String {
    match &name.prefix {
        Some(p) => format!("{p}:{}", name.local_name),
        None => name.local_name.clone(),
    }
}

/// Whether urdfdom reads the unprefixed element `name` as a child of `parent` (the root when
/// `None`): a child its [`schema`] names, the first only of those it reads once.
fn read_by_urdfdom(parent: Option<&Node>, name: &xml::name::OwnedName) -> bool {
    let Some(parent) = parent else {
        return true;
    };
    let seen = |n: &str| parent.children.iter().any(|c| c.name == n);
    match schema(&parent.name) {
        Some((_, children)) => children
            .iter()
            .any(|&(n, every)| n == name.local_name && (every || !seen(n))),
        // <geometry>: its first child element is the shape.
        None => parent.children.is_empty(),
    }
}

/// Parses well-formed XML into the tree of what urdfdom reads (iteratively: deep input
/// cannot overflow the stack).
///
/// Kept are the elements and attributes [`schema`] lists: others, and everything inside
/// them, are left out as urdfdom ignores them. An element or attribute with a namespace
/// prefix is not a URDF one (TinyXML2 matches names as written: `x:limit` is not `limit`).
/// Only UTF-8 is read, whatever the XML declaration says (TinyXML2 does the same).
fn parse(text: &str) -> Result<Node, RobotError> {
    let config = ParserConfig::new()
        .trim_whitespace(true)
        .ignore_comments(true)
        .override_encoding(Some(xml::Encoding::Utf8))
        .ignore_invalid_encoding_declarations(true)
        .allow_multiple_root_elements(true);
    let mut reader = EventReader::new_with_config(text.as_bytes(), config);
    let mut stack: Vec<Node> = Vec::new();
    let mut root: Option<Node> = None;
    // Depth inside an element being left out.
    let mut skipped = 0usize;
    loop {
        let event = reader.next().map_err(|e| {
            let pos = xml::common::Position::position(&e);
            RobotError::MalformedXml {
                line: pos.row + 1,
                column: pos.column + 1,
                message: e.msg().to_string(),
            }
        })?;
        let line = xml::common::Position::position(&reader).row + 1;
        match event {
            XmlEvent::StartElement {
                name, attributes, ..
            } => {
                let depth = stack.len() + skipped;
                if depth >= MAX_XML_DEPTH {
                    return Err(RobotError::TooDeep {
                        line,
                        max: MAX_XML_DEPTH,
                    });
                }
                if depth == 0 {
                    // xml-rs itself refuses text outside the root.
                    if root.is_some() {
                        return Err(RobotError::SecondRoot {
                            line,
                            element: qualified(&name),
                        });
                    }
                    if name.prefix.is_some() {
                        return Err(RobotError::NotUrdf {
                            root: qualified(&name),
                        });
                    }
                }
                if skipped > 0 || name.prefix.is_some() || !read_by_urdfdom(stack.last(), &name) {
                    skipped += 1;
                    continue;
                }
                let read = schema(&name.local_name).map_or(&[][..], |(a, _)| a);
                let attrs = attributes
                    .into_iter()
                    .filter(|a| {
                        a.name.prefix.is_none() && read.contains(&a.name.local_name.as_str())
                    })
                    .map(|a| (a.name.local_name, a.value))
                    .collect();
                stack.push(Node {
                    name: name.local_name,
                    attrs,
                    children: Vec::new(),
                    line,
                });
            }
            XmlEvent::EndElement { .. } => {
                if skipped > 0 {
                    skipped -= 1;
                } else if let Some(node) = stack.pop() {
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
fn check(root: &Node) -> Result<Facts, RobotError> {
    if root.name != "robot" {
        return Err(RobotError::NotUrdf {
            root: root.name.clone(),
        });
    }
    // urdfdom refuses a robot without a name.
    required_attr(root, "name", "<robot>")?;
    // URDF 1.2 makes every <limit> attribute optional (urdf-rs follows).
    let limits_optional = root
        .attr("version")
        .and_then(|v| {
            let (major, minor) = v.trim().split_once('.')?;
            Some((major.parse::<u32>().ok()?, minor.parse::<u32>().ok()?))
        })
        .is_some_and(|v| v >= (1, 2));
    let mut facts = Facts::default();
    let mut materials = std::collections::HashSet::new();
    for node in &root.children {
        match node.name.as_str() {
            "link" => check_link(node, &mut facts)?,
            "joint" => check_joint(node, limits_optional, &mut facts)?,
            "material" => {
                let name = required_attr(node, "name", "<material>")?;
                if !materials.insert(name) {
                    return Err(RobotError::DuplicateMaterial {
                        name: name.to_string(),
                    });
                }
            }
            _ => {}
        }
    }
    Ok(facts)
}

fn check_link(node: &Node, facts: &mut Facts) -> Result<(), RobotError> {
    let name = required_attr(node, "name", "<link>")?;
    let inertial = node.child("inertial");
    facts.link_has_inertial.push(inertial.is_some());
    let Some(inertial) = inertial else {
        return Ok(());
    };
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

fn check_joint(node: &Node, limits_optional: bool, facts: &mut Facts) -> Result<(), RobotError> {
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
    let limit = node.child("limit");
    facts.joint_has_limit.push(limit.is_some());
    if let Some(limit) = limit {
        let lctx = format!("{ctx} <limit>");
        for attr in ["lower", "upper"] {
            numbers(limit, attr, 1, false, &lctx)?;
        }
        // urdfdom requires both before URDF 1.2.
        numbers(limit, "effort", 1, !limits_optional, &lctx)?;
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
        let dctx = format!("{ctx} <dynamics>");
        for attr in ["damping", "friction"] {
            numbers(dynamics, attr, 1, false, &dctx)?;
        }
        // urdfdom refuses a <dynamics> with neither.
        if dynamics.attr("friction").is_none() {
            required_attr(dynamics, "damping", &dctx)?;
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

/// Checks that `attribute` (when present) holds `count` finite numbers, written as urdfdom
/// reads them: a single number exactly (urdfdom refuses `"1 "`, or drops the whole
/// `<inertial>` and reads mass 0), components separated by spaces only (a tab is not a
/// separator to urdfdom).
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
    // A single number is the whole value; components are what lies between spaces. At
    // most `count` are kept: a value can be megabytes long.
    let mut tokens: Vec<&str> = Vec::with_capacity(count);
    if count == 1 {
        tokens.push(value);
    } else {
        for token in value.split(' ').filter(|t| !t.is_empty()) {
            if tokens.len() == count {
                return Err(invalid());
            }
            tokens.push(token);
        }
    }
    if tokens.len() != count {
        return Err(invalid());
    }
    // f64's grammar is urdfdom's for finite numbers, and refuses any whitespace.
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

/// What urdfdom reads of one element: attributes, then child elements with whether it
/// reads every one of them (`true`) or only the first (`false`, `FirstChildElement`).
type Schema = (&'static [&'static str], &'static [(&'static str, bool)]);

const ORIGIN: (&str, bool) = ("origin", false);

/// The attributes and children urdfdom reads of `element`, as far as urdf-rs reads them too;
/// `None` for `<geometry>`, whose first child element is the shape, whatever its name
/// (urdf-rs refuses an unknown one, as urdfdom does).
fn schema(element: &str) -> Option<Schema> {
    Some(match element {
        "robot" => (
            &["name", "version"],
            &[("link", true), ("joint", true), ("material", true)],
        ),
        "link" => (
            &["name"],
            &[("inertial", false), ("visual", true), ("collision", true)],
        ),
        "inertial" => (&[], &[ORIGIN, ("mass", false), ("inertia", false)]),
        "origin" => (&["xyz", "rpy", "quat_xyzw"], &[]),
        "mass" => (&["value"], &[]),
        "inertia" => (&["ixx", "ixy", "ixz", "iyy", "iyz", "izz"], &[]),
        "visual" => (
            &["name"],
            &[ORIGIN, ("geometry", false), ("material", false)],
        ),
        "collision" => (&["name"], &[ORIGIN, ("geometry", false)]),
        "geometry" => return None,
        "box" => (&["size"], &[]),
        "cylinder" | "capsule" => (&["radius", "length"], &[]),
        "sphere" => (&["radius"], &[]),
        "mesh" => (&["filename", "scale"], &[]),
        "material" => (&["name"], &[("color", false), ("texture", false)]),
        "color" => (&["rgba"], &[]),
        "texture" => (&["filename"], &[]),
        "joint" => (
            &["name", "type"],
            &[
                ORIGIN,
                ("parent", false),
                ("child", false),
                ("axis", false),
                ("limit", false),
                ("calibration", false),
                ("dynamics", false),
                ("mimic", false),
                ("safety_controller", false),
            ],
        ),
        "parent" | "child" => (&["link"], &[]),
        "axis" => (&["xyz"], &[]),
        "limit" => (
            &[
                "lower",
                "upper",
                "effort",
                "velocity",
                "acceleration",
                "deceleration",
                "jerk",
            ],
            &[],
        ),
        "calibration" => (&["rising", "falling"], &[]),
        "dynamics" => (&["damping", "friction"], &[]),
        "mimic" => (&["joint", "multiplier", "offset"], &[]),
        "safety_controller" => (
            &[
                "soft_lower_limit",
                "soft_upper_limit",
                "k_position",
                "k_velocity",
            ],
            &[],
        ),
        _ => (&[], &[]),
    })
}

/// The tree as plain XML, for urdf-rs.
fn canonical(root: &Node) -> String {
    let mut out = String::new();
    // Explicit stack: nothing here recurses on input.
    let mut stack: Vec<(&Node, bool)> = vec![(root, false)];
    while let Some((node, closing)) = stack.pop() {
        if closing {
            let _ = write!(out, "</{}>", node.name);
            continue;
        }
        let _ = write!(out, "<{}", node.name);
        for (k, v) in &node.attrs {
            let _ = write!(out, " {k}=\"{}\"", escape(v));
        }
        out.push('>');
        stack.push((node, true));
        for child in node.children.iter().rev() {
            stack.push((child, false));
        }
    }
    out
}

/// An attribute value as XML text; whitespace characters stay what they are.
fn escape(value: &str) -> String {
    let mut out = String::with_capacity(value.len());
    for c in value.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\t' => out.push_str("&#9;"),
            '\n' => out.push_str("&#10;"),
            '\r' => out.push_str("&#13;"),
            c => out.push(c),
        }
    }
    out
}
