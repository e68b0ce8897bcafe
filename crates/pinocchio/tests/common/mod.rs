//! Shared helpers of the integration tests: the example-robot-data arms and seeded states.
#![allow(dead_code)]

use nalgebra::DVector;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use recede_pinocchio::{example_robot_data_file, PinocchioModel};
use recede_robot::Dynamics;

/// An arm of example-robot-data: URDF path below the robots directory and locked joints.
pub struct Arm {
    pub name: &'static str,
    pub urdf: &'static str,
    pub locked: &'static [(&'static str, f64)],
}

pub const PANDA: Arm = Arm {
    name: "panda",
    urdf: "panda_description/urdf/panda.urdf",
    locked: &[("panda_finger_joint1", 0.0), ("panda_finger_joint2", 0.0)],
};
pub const UR5: Arm = Arm {
    name: "ur5",
    urdf: "ur_description/urdf/ur5_robot.urdf",
    locked: &[],
};
/// Continuous joints: nq = 9, nv = 6.
pub const KINOVA: Arm = Arm {
    name: "kinova",
    urdf: "kinova_description/robots/kinova.urdf",
    locked: &[],
};
pub const Z1: Arm = Arm {
    name: "z1",
    urdf: "z1_description/urdf/z1.urdf",
    locked: &[],
};

pub const ARMS: [Arm; 4] = [PANDA, UR5, KINOVA, Z1];

pub fn load(arm: &Arm) -> PinocchioModel {
    let path = example_robot_data_file(arm.urdf).expect("example-robot-data is installed");
    let locked: Vec<(String, f64)> = arm
        .locked
        .iter()
        .map(|(n, v)| (n.to_string(), *v))
        .collect();
    PinocchioModel::from_urdf(&path, &locked)
        .unwrap_or_else(|e| panic!("loading {}: {e}", arm.name))
}

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// A vector with entries uniform in `[-scale, scale]`.
pub fn uniform(rng: &mut ChaCha8Rng, n: usize, scale: f64) -> DVector<f64> {
    DVector::from_fn(n, |_, _| rng.random_range(-scale..=scale))
}

/// A random state `(q, v)`: joint angles in `[-π, π]` applied to the neutral
/// configuration through `integrate` (so continuous joints get unit `(cos, sin)`),
/// velocities in `[-2, 2]` rad/s.
pub fn random_state(model: &PinocchioModel, rng: &mut ChaCha8Rng) -> (DVector<f64>, DVector<f64>) {
    let nv = model.nv();
    let angles = uniform(rng, nv, std::f64::consts::PI);
    let q = model
        .integrate(&model.neutral(), &angles)
        .expect("sizes match");
    (q, uniform(rng, nv, 2.0))
}

/// Largest absolute entry.
pub fn max_abs<'a>(values: impl IntoIterator<Item = &'a f64>) -> f64 {
    values.into_iter().fold(0.0, |m, x| m.max(x.abs()))
}
