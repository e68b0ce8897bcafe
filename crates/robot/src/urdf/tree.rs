//! The kinematic tree: link and joint names, the parent and child of every joint, the root,
//! Pinocchio's joint order, and the rigid transforms between frames.
use std::collections::{HashMap, HashSet};

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};

use crate::error::RobotError;
use crate::model::{JointKind, Placement};

/// Index of every link by name. Checks that there is a link and that no link or joint name
/// repeats: every later pass finds links and joints by name.
pub(super) fn index_names(robot: &urdf_rs::Robot) -> Result<HashMap<&str, usize>, RobotError> {
    if robot.links.is_empty() {
        return Err(RobotError::NoLinks {
            robot: robot.name.clone(),
        });
    }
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
    Ok(link_index)
}

/// The links and joints of a URDF as one tree, by index into `robot.links` / `robot.joints`.
pub(super) struct Tree {
    /// `(parent link, child link)` of every joint.
    pub ends: Vec<(usize, usize)>,
    /// The joints whose child is each link: at most one, the root has none.
    pub parent_joints: Vec<Vec<usize>>,
    /// The one link that is no joint's child.
    pub root: usize,
    /// Every joint, in Pinocchio's order (see the module docs).
    pub order: Vec<usize>,
}

impl Tree {
    /// Checks, in order: every joint names links that exist, no link has two parent joints,
    /// exactly one root, every link reachable from it (no cycle).
    pub(super) fn new(
        robot: &urdf_rs::Robot,
        link_index: &HashMap<&str, usize>,
    ) -> Result<Tree, RobotError> {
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
        Ok(Tree {
            ends,
            parent_joints,
            root,
            order,
        })
    }
}

/// A rigid transform `x_a = r · x_b + p`.
#[derive(Debug, Clone, Copy)]
pub(super) struct Frame {
    pub r: Matrix3<f64>,
    pub p: Vector3<f64>,
}

impl Frame {
    pub(super) const IDENTITY: Frame = Frame {
        r: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        p: Vector3::new(0.0, 0.0, 0.0),
    };

    /// The frame of a URDF `<origin>`.
    pub(super) fn from_pose(pose: &urdf_rs::Pose) -> Frame {
        let [x, y, z] = pose.xyz.0;
        let [roll, pitch, yaw] = pose.rpy.0;
        // URDF rpy is R = Rz(yaw) Ry(pitch) Rx(roll), which is nalgebra's convention.
        Frame {
            r: Rotation3::from_euler_angles(roll, pitch, yaw).into_inner(),
            p: Vector3::new(x, y, z),
        }
    }

    /// `self ∘ other`.
    pub(super) fn then(&self, other: &Frame) -> Frame {
        Frame {
            r: self.r * other.r,
            p: self.p + self.r * other.p,
        }
    }

    /// Motion of a joint at position `q` about / along its unit `axis`.
    pub(super) fn motion(kind: JointKind, axis: &Vector3<f64>, q: f64) -> Frame {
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

    pub(super) fn placement(&self) -> Placement {
        Placement {
            rotation: rows(&self.r),
            translation: [self.p.x, self.p.y, self.p.z],
        }
    }
}

/// A 3×3 matrix as rows, how the model stores rotations and inertias.
pub(super) fn rows(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
