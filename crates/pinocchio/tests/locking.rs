//! Locked joints are removed from the model at their given position
//! (`pin.buildReducedModel` with the reference configuration built from the locks).
mod common;

use common::{max_abs, uniform, KINOVA, PANDA, UR5};
use nalgebra::DVector;
use recede_pinocchio::{example_robot_data_file, PinocchioModel};
use recede_robot::Dynamics;

fn locks(names: &[(&str, f64)]) -> Vec<(String, f64)> {
    names.iter().map(|(n, v)| (n.to_string(), *v)).collect()
}

fn load(urdf: &str, locked: &[(&str, f64)]) -> PinocchioModel {
    let path = example_robot_data_file(urdf).expect("example-robot-data");
    PinocchioModel::from_urdf(&path, &locks(locked)).expect("model")
}

#[test]
fn locked_fingers_sit_at_their_given_positions() {
    // Opening one finger by 4 cm moves its mass sideways: g(q) changes by
    // ≈ 0.015 kg · 9.81 m/s² · 0.04 m · O(1) ≈ 3e-3 N·m (measured 3.2e-3); the arm stays
    // 7-DOF. (Opening both fingers symmetrically would keep the centre of mass.)
    let mut at_zero = common::load(&PANDA);
    let mut open = load(
        PANDA.urdf,
        &[("panda_finger_joint1", 0.04), ("panda_finger_joint2", 0.0)],
    );
    assert_eq!(open.nv(), 7);
    assert_eq!(open.joint_names(), at_zero.joint_names());
    let mut q = at_zero.neutral();
    q[1] = 0.7;
    let (g0, g1) = (
        at_zero.gravity(&q).expect("g"),
        open.gravity(&q).expect("g"),
    );
    assert!((g0 - g1).amax() > 1e-3, "the lock position must matter");
    // Each reduced model is the full 9-joint model with its fingers held there.
    let mut full = load(PANDA.urdf, &[]);
    assert_eq!(full.nv(), 9);
    for (reduced, finger) in [(&mut at_zero, 0.0), (&mut open, 0.04)] {
        let mut q_full = DVector::zeros(9);
        q_full.rows_mut(0, 7).copy_from(&q);
        q_full[7] = finger;
        check_reduced_gravity(&mut full, reduced, &q_full);
    }
}

/// Gravity is static (`g = ∂V/∂q`), so the reduced model's `g` equals the full model's `g`
/// at the same configuration, restricted to the remaining joints. The two sums over the
/// bodies differ only in the order of rounding: `n·u` relative to max |g|, `n` the full
/// model's joints (measured ≤ 2.5·u).
fn check_reduced_gravity(
    full: &mut PinocchioModel,
    reduced: &mut PinocchioModel,
    q_full: &DVector<f64>,
) {
    let g_full = full.gravity(q_full).expect("g full");
    let mut q_red = DVector::zeros(reduced.nq());
    let mut kept = Vec::new();
    for j in reduced.joints() {
        let f = full
            .joints()
            .iter()
            .find(|f| f.name == j.name)
            .expect("kept joint in the full model");
        q_red
            .rows_mut(j.idx_q, j.nq)
            .copy_from(&q_full.rows(f.idx_q, f.nq));
        kept.push(g_full[f.idx_v]);
    }
    let g_red = reduced.gravity(&q_red).expect("g reduced");
    let err = max_abs(
        g_red
            .iter()
            .zip(&kept)
            .map(|(a, b)| a - b)
            .collect::<Vec<_>>()
            .iter(),
    );
    let tol = full.nv() as f64 * (f64::EPSILON / 2.0) * max_abs(g_full.iter());
    assert!(err <= tol, "reduced gravity off by {err:e} > {tol:e}");
}

#[test]
fn a_locked_elbow_keeps_the_rest_of_the_dynamics() {
    let mut full = common::load(&UR5);
    let mut reduced = load(UR5.urdf, &[("elbow_joint", 0.3)]);
    assert_eq!(reduced.nv(), 5);
    assert!(!reduced.joint_names().iter().any(|n| n == "elbow_joint"));
    let mut rng = common::rng(21);
    let mut angles = uniform(&mut rng, 6, 2.0);
    angles[2] = 0.3;
    let q_full = full.integrate(&full.neutral(), &angles).expect("q");
    check_reduced_gravity(&mut full, &mut reduced, &q_full);
}

#[test]
fn a_locked_continuous_joint_is_set_to_cos_sin() {
    // j2s6s200_joint_4 is continuous: locking it at θ must set (cos θ, sin θ).
    let mut full = common::load(&KINOVA);
    let mut reduced = load(KINOVA.urdf, &[("j2s6s200_joint_4", 0.7)]);
    assert_eq!((reduced.nq(), reduced.nv()), (7, 5));
    let mut rng = common::rng(22);
    let mut angles = uniform(&mut rng, 6, 2.0);
    angles[3] = 0.7;
    let q_full = full.integrate(&full.neutral(), &angles).expect("q");
    check_reduced_gravity(&mut full, &mut reduced, &q_full);
}
