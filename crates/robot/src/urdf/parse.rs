//! The pass over the XML text, then urdf-rs.
//!
//! urdf-rs silently defaults a missing `<limit>` or `<inertial>` and unparsable vector
//! components, so the text is read first with xml-rs: it is checked element by element in
//! document order, and the facts urdf-rs drops are kept for the later passes.
use std::collections::HashSet;

use xml::reader::{EventReader, ParserConfig, XmlEvent};

use crate::error::RobotError;

/// XML nesting deeper than this is rejected before urdf-rs (whose XML crate recurses) sees it.
const MAX_XML_DEPTH: usize = 256;

/// Reads URDF text: the parsed tree, and the [`Facts`] only the text holds. Checks, in
/// order: empty text, well-formed XML, `<robot>` root, every element urdf-rs reads
/// (attributes present, numbers finite and counted right), then urdf-rs itself.
pub(super) fn read(xml: &str) -> Result<(urdf_rs::Robot, Facts), RobotError> {
    let xml = xml.strip_prefix('\u{feff}').unwrap_or(xml);
    if xml.trim().is_empty() {
        return Err(RobotError::EmptyFile);
    }
    let root = parse(xml)?;
    let facts = check(&root)?;
    let robot = read_with_urdf_rs(xml)?;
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

/// An XML element: name (with prefix if any), unprefixed attributes, children, line.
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

    fn child(&self, name: &str) -> Option<&Node> {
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
fn parse(text: &str) -> Result<Node, RobotError> {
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
fn check(root: &Node) -> Result<Facts, RobotError> {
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
