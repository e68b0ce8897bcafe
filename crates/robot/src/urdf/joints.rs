//! Joints: which are supported, the moving ones with their unit axes and limits (the
//! degenerate-limit rule, overrides), locks, mimic joints.
use nalgebra::Vector3;

use super::parse::Facts;
use super::{LimitOverride, ZERO_AXIS_NORM};
use crate::error::RobotError;
use crate::model::{JointKind, JointLimits};

/// Joint types URDF allows but a fixed-base, fully actuated arm cannot have: floating,
/// planar and spherical joints are errors, checked in file order.
pub(super) fn check_supported(robot: &urdf_rs::Robot) -> Result<(), RobotError> {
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
    Ok(())
}

/// A moving joint (revolute, continuous, prismatic) of the URDF.
pub(super) struct Moving {
    /// Index into `robot.joints`.
    pub joint: usize,
    pub kind: JointKind,
    /// Unit axis.
    pub axis: Vector3<f64>,
    pub limits: JointLimits,
    /// What was degenerate in the URDF's limits, for the warning.
    notes: Vec<String>,
    /// `[position, velocity, effort]` still degenerate (not replaced by an override).
    degenerate: [bool; 3],
    /// Position the joint is locked at; `None` keeps it moving.
    pub locked: Option<f64>,
}

impl Moving {
    /// The warning for limits left degenerate after the overrides, if any.
    pub(super) fn degenerate_warning(&self, joint: &str) -> Option<String> {
        if !self.degenerate.iter().any(|&d| d) {
            return None;
        }
        Some(format!(
            "joint '{}': degenerate limits in the URDF ({}), treated as unbounded; give real limits with a limit override \
             (LimitOverride {{ joint: \"{}\", lower, upper, velocity, effort }}, or the registry's `limits` table)",
            joint,
            self.notes.join("; "),
            joint
        ))
    }
}

/// The moving joints in `order` (Pinocchio's), with unit axis and limits after the
/// degenerate-limit rule. Checks, joint by joint: a non-zero axis, a `<limit>` element on
/// revolute and prismatic joints (known only from the text: `facts`), no negative velocity
/// or effort limit or friction.
pub(super) fn moving_joints(
    robot: &urdf_rs::Robot,
    order: &[usize],
    facts: Option<&Facts>,
) -> Result<Vec<Moving>, RobotError> {
    let mut moving: Vec<Moving> = Vec::new();
    for &j in order {
        let joint = &robot.joints[j];
        let Some(kind) = moving_kind(&joint.joint_type) else {
            continue;
        };
        let axis = Vector3::from(joint.axis.xyz.0);
        let norm = axis.norm();
        // Finite: `check_finite` ran before this pass.
        if norm < ZERO_AXIS_NORM {
            return Err(RobotError::ZeroAxis {
                joint: joint.name.clone(),
                axis: joint.axis.xyz.0,
            });
        }
        let has_limit = facts.is_none_or(|f| f.joint_has_limit.get(j).copied().unwrap_or(false));
        if !has_limit && kind != JointKind::Continuous {
            return Err(RobotError::MissingLimit {
                joint: joint.name.clone(),
                kind,
            });
        }
        // Zero limits mean "not given" (the degenerate-limit rule); negative values
        // Pinocchio refuses (negative damping it takes).
        let friction = joint.dynamics.as_ref().map_or(0.0, |d| d.friction);
        for (element, attribute, value) in [
            ("limit", "velocity", joint.limit.velocity),
            ("limit", "effort", joint.limit.effort),
            ("dynamics", "friction", friction),
        ] {
            if value < 0.0 {
                return Err(RobotError::NegativeValue {
                    joint: joint.name.clone(),
                    element,
                    attribute,
                    value,
                });
            }
        }
        let (limits, notes, degenerate) = sanitize_limits(joint, kind, has_limit);
        moving.push(Moving {
            joint: j,
            kind,
            axis: axis / norm,
            limits,
            notes,
            degenerate,
            locked: None,
        });
    }
    Ok(moving)
}

/// Index of the moving joint `name`; `UnknownJoint` (listing the moving joints) otherwise.
fn find(
    robot: &urdf_rs::Robot,
    moving: &[Moving],
    name: &str,
    context: &'static str,
) -> Result<usize, RobotError> {
    moving
        .iter()
        .position(|m| robot.joints[m.joint].name == name)
        .ok_or_else(|| RobotError::UnknownJoint {
            joint: name.to_string(),
            context,
            known: moving
                .iter()
                .map(|m| robot.joints[m.joint].name.clone())
                .collect(),
        })
}

/// Applies the limit overrides in order. Checks that each names a moving joint and is
/// valid for it ([`apply_override`]); a degenerate value it replaces no longer warns.
pub(super) fn apply_overrides(
    robot: &urdf_rs::Robot,
    moving: &mut [Moving],
    overrides: &[LimitOverride],
) -> Result<(), RobotError> {
    for o in overrides {
        let k = find(robot, moving, &o.joint, "limit override")?;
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
    Ok(())
}

/// Locks joints at their positions. Checks that each names a moving joint, is locked once,
/// at a finite position inside its limits (after the overrides), and that some joint still
/// moves.
pub(super) fn apply_locks(
    robot: &urdf_rs::Robot,
    moving: &mut [Moving],
    locked: &[(String, f64)],
) -> Result<(), RobotError> {
    for (name, position) in locked {
        let k = find(robot, moving, name, "lock")?;
        if moving[k].locked.is_some() {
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
        moving[k].locked = Some(*position);
    }
    if moving.iter().all(|m| m.locked.is_some()) {
        return Err(RobotError::NoMovingJoints {
            robot: robot.name.clone(),
            locked: locked.len(),
        });
    }
    Ok(())
}

/// A moving joint that mimics another cannot be a degree of freedom of its own: it must be
/// locked.
pub(super) fn check_mimic(robot: &urdf_rs::Robot, moving: &[Moving]) -> Result<(), RobotError> {
    for m in moving {
        let joint = &robot.joints[m.joint];
        if let (None, Some(mimic)) = (m.locked, &joint.mimic) {
            return Err(RobotError::MimicJoint {
                joint: joint.name.clone(),
                mimicked: mimic.joint.clone(),
            });
        }
    }
    Ok(())
}

/// The kind of a moving joint; `None` for fixed (and the unsupported) types.
fn moving_kind(t: &urdf_rs::JointType) -> Option<JointKind> {
    match t {
        urdf_rs::JointType::Revolute => Some(JointKind::Revolute),
        urdf_rs::JointType::Continuous => Some(JointKind::Continuous),
        urdf_rs::JointType::Prismatic => Some(JointKind::Prismatic),
        _ => None,
    }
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

/// Replaces `limits` with the override's values. Checks, in order: no NaN, no position
/// limits on a continuous joint, positive velocity and effort, lower below upper.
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
