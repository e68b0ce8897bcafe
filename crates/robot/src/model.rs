//! The kinematic-tree model read from a URDF: moving joints in Pinocchio's order,
//! with the mass properties of the body each joint moves.
//!
//! A *body* is the child link of a moving joint plus every link attached to it through
//! fixed (or locked) joints, exactly as Pinocchio merges them: `links[i].body` equals
//! Pinocchio's `model.inertias[i + 1]` and `links[i].placement` its
//! `model.jointPlacements[i + 1]`.

/// Type of a moving joint. Fixed joints are folded into their parent link;
/// floating and planar joints are rejected at load time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Bounded rotation about `axis`: nq = nv = 1.
    Revolute,
    /// Unbounded rotation about `axis`: nq = 2 (cos, sin) in Pinocchio, nv = 1.
    Continuous,
    /// Translation along `axis`: nq = nv = 1.
    Prismatic,
}

impl JointKind {
    /// Configuration-space size of this joint in Pinocchio.
    pub fn nq(self) -> usize {
        match self {
            JointKind::Continuous => 2,
            _ => 1,
        }
    }
}

impl std::fmt::Display for JointKind {
    /// The URDF `type` attribute: `revolute`, `continuous`, `prismatic`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            JointKind::Revolute => "revolute",
            JointKind::Continuous => "continuous",
            JointKind::Prismatic => "prismatic",
        })
    }
}

/// Limits of one joint, as in the URDF `<limit>` element (after registry overrides).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lower position bound (rad or m); `-inf` for continuous joints.
    pub lower: f64,
    /// Upper position bound (rad or m); `+inf` for continuous joints.
    pub upper: f64,
    /// Velocity bound (rad/s or m/s), > 0.
    pub velocity: f64,
    /// Effort bound (N·m or N), > 0.
    pub effort: f64,
}

/// A moving joint of the model.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub name: String,
    pub kind: JointKind,
    pub parent_link: String,
    pub child_link: String,
    /// Unit axis in the joint frame.
    pub axis: [f64; 3],
    pub limits: JointLimits,
    /// The URDF's `<dynamics damping friction>` (N·m·s/rad or N·s/m, N·m or N; 0 where it
    /// gives none). Not part of the rigid-body dynamics: a plant or model takes them by choice
    /// (`recede track --damping urdf`).
    pub damping: f64,
    pub friction: f64,
}

/// Mass properties of a rigid body in some link frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inertial {
    /// Mass (kg).
    pub mass: f64,
    /// Center of mass in the link frame (m).
    pub com: [f64; 3],
    /// Rotational inertia about the center of mass, in the axes of the link frame (kg·m²),
    /// row-major and symmetric.
    pub inertia: [[f64; 3]; 3],
}

/// A rigid transform `x_parent = rotation · x_child + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// Rotation matrix, row-major.
    pub rotation: [[f64; 3]; 3],
    /// Translation (m).
    pub translation: [f64; 3],
}

/// The body moved by one joint: `RobotModel::links[i]` belongs to `RobotModel::joints[i]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Link {
    /// The child link of the joint (its frame is the joint frame).
    pub name: String,
    /// Index (into `joints`) of the moving joint whose body this joint hangs from;
    /// `None` for the fixed base (Pinocchio's `parents[i + 1] - 1`, universe = `None`).
    pub parent: Option<usize>,
    /// Placement of the joint frame at q = 0 in the frame of the parent body
    /// (Pinocchio's `jointPlacements[i + 1]`), fixed and locked joints folded in.
    pub placement: Placement,
    /// The link's own `<inertial>`, in its frame.
    pub inertial: Inertial,
    /// The whole body: the link merged with every link attached through fixed or
    /// locked joints, in the link frame (Pinocchio's `inertias[i + 1]`).
    pub body: Inertial,
    /// Links merged into `body` besides `name` itself, in traversal order.
    pub merged_links: Vec<String>,
}

/// A fixed-base, fully actuated robot: the moving joints in depth-first order
/// from the root (Pinocchio's order), with locked joints removed.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotModel {
    pub name: String,
    /// Root link of the kinematic tree.
    pub root_link: String,
    /// Moving joints, in Pinocchio's order.
    pub joints: Vec<Joint>,
    /// The body moved by each joint: `links[i]` belongs to `joints[i]`.
    pub links: Vec<Link>,
    /// Mass properties fixed to the base (root link and everything attached to it without a
    /// moving joint), in the root link frame: Pinocchio's `inertias[0]`. Zero mass when none.
    pub base: Inertial,
    /// Joints locked at a fixed position (name, position), removed from `joints`.
    pub locked: Vec<(String, f64)>,
    /// Warnings raised while loading (degenerate limits and the like), one per line.
    pub warnings: Vec<String>,
}

impl RobotModel {
    /// Degrees of freedom = tangent-space dimension `nv` = number of actuators `nu`.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Configuration-space dimension `nq` in Pinocchio (continuous joints count 2).
    pub fn nq(&self) -> usize {
        self.joints.iter().map(|j| j.kind.nq()).sum()
    }

    /// Names of the moving joints, in order.
    pub fn joint_names(&self) -> Vec<&str> {
        self.joints.iter().map(|j| j.name.as_str()).collect()
    }

    /// Index of a moving joint by name.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Mass of each moving body, in joint order (kg).
    pub fn body_masses(&self) -> Vec<f64> {
        self.links.iter().map(|l| l.body.mass).collect()
    }

    /// Total mass of the moving bodies (the base excluded) (kg).
    pub fn moving_mass(&self) -> f64 {
        self.links.iter().map(|l| l.body.mass).sum()
    }

    /// Lower position limits, in joint order (`-inf` where unbounded).
    pub fn lower_limits(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.limits.lower).collect()
    }

    /// Upper position limits, in joint order (`+inf` where unbounded).
    pub fn upper_limits(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.limits.upper).collect()
    }

    /// Velocity limits, in joint order (`+inf` where unbounded).
    pub fn velocity_limits(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.limits.velocity).collect()
    }

    /// Effort limits, in joint order (`+inf` where unbounded).
    pub fn effort_limits(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.limits.effort).collect()
    }
}

impl Inertial {
    /// No mass at the origin.
    pub const ZERO: Inertial = Inertial {
        mass: 0.0,
        com: [0.0; 3],
        inertia: [[0.0; 3]; 3],
    };
}

impl Placement {
    /// The identity transform.
    pub const IDENTITY: Placement = Placement {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation: [0.0; 3],
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    fn joint(name: &str, kind: JointKind) -> Joint {
        Joint {
            name: name.into(),
            kind,
            parent_link: "a".into(),
            child_link: "b".into(),
            axis: [0.0, 0.0, 1.0],
            damping: 0.0,
            friction: 0.0,
            limits: JointLimits {
                lower: -1.0,
                upper: 1.0,
                velocity: 2.0,
                effort: 3.0,
            },
        }
    }

    fn link(mass: f64) -> Link {
        Link {
            name: "b".into(),
            parent: None,
            placement: Placement::IDENTITY,
            inertial: Inertial {
                mass,
                ..Inertial::ZERO
            },
            body: Inertial {
                mass,
                ..Inertial::ZERO
            },
            merged_links: vec![],
        }
    }

    #[test]
    fn sizes_count_continuous_twice_in_nq() {
        let m = RobotModel {
            name: "r".into(),
            root_link: "a".into(),
            joints: vec![
                joint("j1", JointKind::Continuous),
                joint("j2", JointKind::Prismatic),
            ],
            links: vec![link(1.5), link(2.0)],
            base: Inertial::ZERO,
            locked: vec![],
            warnings: vec![],
        };
        assert_eq!(m.dof(), 2);
        assert_eq!(m.nq(), 3);
        assert_eq!(m.joint_names(), ["j1", "j2"]);
        assert_eq!(m.joint_index("j2"), Some(1));
        assert_eq!(m.joint_index("nope"), None);
        assert_eq!(m.body_masses(), [1.5, 2.0]);
        assert_eq!(m.moving_mass(), 3.5);
        assert_eq!(m.velocity_limits(), [2.0, 2.0]);
        assert_eq!(m.lower_limits(), [-1.0, -1.0]);
    }
}
