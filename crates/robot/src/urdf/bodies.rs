//! The model's bodies: links merged across fixed and locked joints, as Pinocchio does.
use std::collections::HashMap;

use nalgebra::{Matrix3, Vector3};

use super::checks::inertia_matrix;
use super::joints::Moving;
use super::tree::{rows, Frame, Tree};
use super::LoadOptions;
use crate::model::{Inertial, Joint, Link, RobotModel};

/// The model, from inputs every earlier pass accepted: walks the tree in Pinocchio's order,
/// gives every moving joint a body, merges links across fixed and locked joints into their
/// parent body, and warns about limits left degenerate. Checks nothing.
pub(super) fn assemble(
    robot: &urdf_rs::Robot,
    tree: &Tree,
    link_index: &HashMap<&str, usize>,
    moving: &[Moving],
    options: &LoadOptions,
) -> RobotModel {
    let root = tree.root;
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
    for &j in &tree.order {
        let joint = &robot.joints[j];
        let (parent, child) = tree.ends[j];
        let Some(&(parent_body, parent_frame)) = state.get(&parent) else {
            continue;
        };
        let origin = parent_frame.then(&Frame::from_pose(&joint.origin));
        let moving_k = moving_of.get(&j).copied();
        let (body, frame) = match moving_k.map(|k| (k, moving[k].locked)) {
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
                    damping: joint.dynamics.as_ref().map_or(0.0, |d| d.damping),
                    friction: joint.dynamics.as_ref().map_or(0.0, |d| d.friction),
                });
                links.push(Link {
                    name: joint.child.link.clone(),
                    parent: parent_body,
                    placement: origin.placement(),
                    inertial: Inertial::ZERO,
                    body: Inertial::ZERO,
                    merged_links: Vec::new(),
                });
                if let Some(warning) = m.degenerate_warning(&joint.name) {
                    warnings.push(warning);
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

    RobotModel {
        name: robot.name.clone(),
        root_link: robot.links[root].name.clone(),
        joints,
        links,
        base: base.inertial(),
        locked: options.locked.clone(),
        warnings,
    }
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

    /// The merged body as the model stores it.
    fn inertial(&self) -> Inertial {
        Inertial {
            mass: self.mass,
            com: [self.com.x, self.com.y, self.com.z],
            inertia: rows(&self.inertia),
        }
    }
}
