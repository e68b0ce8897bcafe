//! The linearization from inverse-dynamics derivatives at `(q, v, a)` against the ABA
//! derivatives at `(q, v, τ = RNEA(q, v, a))`: two of Pinocchio's algorithms for the same
//! Jacobians, on every arm.
mod common;

use common::{max_abs, random_state, uniform, ARMS};
use nalgebra::{DMatrix, SymmetricEigen};
use recede_pinocchio::{PinocchioError, PinocchioModel};
use recede_robot::{ContinuousLinearization, Dynamics};

/// `κ₂(M)`, from its eigenvalues.
fn condition(m: &DMatrix<f64>) -> f64 {
    let eig = SymmetricEigen::new(m.clone()).eigenvalues;
    eig.max() / eig.min()
}

#[test]
fn inverse_dynamics_derivatives_give_the_aba_linearization() {
    for (n, arm) in ARMS.iter().enumerate() {
        let mut model: PinocchioModel = common::load(arm);
        let nv = model.nv();
        let mut rng = common::rng(40 + n as u64);
        let mut from_a = ContinuousLinearization::zeros(nv);
        for trial in 0..4 {
            let (q, v) = random_state(&model, &mut rng);
            let a = uniform(&mut rng, nv, 3.0);
            let tau = model.rnea(&q, &v, &a).expect("rnea");
            let aba = model.linearize(&q, &v, &tau).expect("ABA derivatives");
            model
                .linearize_at_acceleration_into(&q, &v, &a, &tau, &mut from_a)
                .expect("RNEA derivatives");
            // Both are backward stable in M: they differ by O(κ(M)·u) relative to the
            // blocks (the ABA's own q̈ is a* only to that accuracy too). The documented
            // 8·κ(M)·u, u = 2⁻⁵³; measured ≤ 1.01·κ·u over the 16 points.
            let kappa = condition(&model.mass_matrix(&q).expect("crba"));
            let tol = 8.0 * kappa * (f64::EPSILON / 2.0);
            for (got, want, what) in [(&from_a.ac, &aba.ac, "Ac"), (&from_a.bc, &aba.bc, "Bc")] {
                let err = max_abs((got - want).iter()) / max_abs(want.iter());
                assert!(
                    err <= tol,
                    "{} trial {trial}: {what} differs by {err:e} (κ(M) = {kappa:.0})",
                    arm.name
                );
            }
            // The kinematic blocks are exact, and f = [v; a].
            assert_eq!(
                from_a.ac.view((0, 0), (nv, nv)),
                DMatrix::<f64>::zeros(nv, nv)
            );
            assert_eq!(
                from_a.ac.view((0, nv), (nv, nv)),
                DMatrix::<f64>::identity(nv, nv)
            );
            assert_eq!(
                from_a.bc.view((0, 0), (nv, nv)),
                DMatrix::<f64>::zeros(nv, nv)
            );
            assert_eq!(from_a.f.rows(0, nv), v.rows(0, nv));
            assert_eq!(from_a.f.rows(nv, nv), a.rows(0, nv));
            // M⁻¹ is exactly symmetric (the same sums for (i, j) and (j, i)).
            let minv = from_a.bc.rows(nv, nv).into_owned();
            assert_eq!(minv, minv.transpose());
        }
    }
}

#[test]
fn bad_accelerations_are_rejected_before_pinocchio() {
    let mut model = common::load(&ARMS[0]);
    let nv = model.nv();
    let (q, v) = random_state(&model, &mut common::rng(1));
    let mut out = ContinuousLinearization::zeros(nv);
    let mut a = uniform(&mut common::rng(2), nv, 1.0);
    a[2] = f64::NAN;
    let err = model
        .linearize_at_acceleration_point_into(&q, &v, &a, &mut out)
        .expect_err("NaN acceleration");
    assert!(
        matches!(
            err,
            PinocchioError::NonFinite {
                what: "a",
                point: None,
                index: 2
            }
        ),
        "{err:?}"
    );
    let short = uniform(&mut common::rng(3), nv - 1, 1.0);
    let err = model
        .linearize_at_acceleration_point_into(&q, &v, &short, &mut out)
        .expect_err("short acceleration");
    assert!(
        matches!(
            err,
            PinocchioError::DimensionMismatch {
                what: "a",
                point: None,
                expected: 7,
                got: 6
            }
        ),
        "{err:?}"
    );
    // Through the trait, single-point errors become their `DynamicsError` twins.
    let tau = uniform(&mut common::rng(4), nv, 1.0);
    let err = model
        .linearize_at_acceleration_into(&q, &v, &a, &tau, &mut out)
        .expect_err("NaN acceleration");
    assert!(
        matches!(
            err,
            recede_robot::DynamicsError::NonFinite {
                what: "a",
                index: 2
            }
        ),
        "{err:?}"
    );
}
