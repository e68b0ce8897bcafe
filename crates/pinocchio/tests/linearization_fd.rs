//! `Ac`, `Bc` and `f` against central finite differences of the bridge's own ABA, with the
//! configuration perturbed through `integrate` (tangent-space derivatives, as Pinocchio's
//! unit tests do).
mod common;

use common::{max_abs, random_state, uniform, Arm, ARMS};
use nalgebra::{DMatrix, DVector, SymmetricEigen};
use recede_pinocchio::PinocchioModel;
use recede_robot::Dynamics;

/// Central-difference step: √ε times the scale of the perturbed variable (angles, speeds
/// and torques here are O(1)).
const H: f64 = 1.4901161193847656e-8; // f64::EPSILON.sqrt()

/// Relative tolerance on each Jacobian block. The central difference's truncation error
/// is O(h²) ≈ 2e-16 (and zero for ∂/∂v, ∂/∂τ: ABA is quadratic in v, affine in τ); its
/// rounding error is ≈ δ·|q̈|/h, δ the relative error of one ABA evaluation (a few ε),
/// so ≈ √ε·|q̈| and errors are measured against max(|block|, |q̈|, 1). Measured worst case
/// over the four arms and 36 blocks: 1.43·√ε (κ(M) up to 3.5e3, |q̈| up to 1e4): 4·√ε. A
/// wrong sign, a missing symmetrization or a transposed block (O(1) relative errors) fail
/// by orders of magnitude.
const REL_TOL: f64 = 4.0 * H;

/// Unit roundoff `2⁻⁵³`.
const U: f64 = f64::EPSILON / 2.0;

/// `max|fd − exact| / max(|exact|, |f|, 1)`, `f = [v; q̈]` being the differentiated
/// function's scale.
fn relative_error(fd: &DMatrix<f64>, exact: &DMatrix<f64>, f: &DVector<f64>) -> f64 {
    max_abs((fd - exact).iter()) / max_abs(exact.iter()).max(max_abs(f.iter())).max(1.0)
}

/// `(ABA(x ⊕ h e_i) − ABA(x ⊕ −h e_i)) / 2h` column by column; `aba_at(δ)` evaluates ABA
/// at the perturbation `δ`.
fn central_difference(
    model: &mut PinocchioModel,
    nv: usize,
    mut aba_at: impl FnMut(&mut PinocchioModel, &DVector<f64>) -> DVector<f64>,
) -> DMatrix<f64> {
    let mut j = DMatrix::zeros(nv, nv);
    for i in 0..nv {
        let mut e = DVector::zeros(nv);
        e[i] = H;
        let plus = aba_at(model, &e);
        let minus = aba_at(model, &(-e));
        j.set_column(i, &((plus - minus) / (2.0 * H)));
    }
    j
}

fn check_arm(arm: &Arm, seed: u64) {
    let mut model = common::load(arm);
    let nv = model.nv();
    let mut rng = common::rng(seed);
    for trial in 0..3 {
        let (q, v) = random_state(&model, &mut rng);
        let tau = uniform(&mut rng, nv, 5.0);
        let lin = model.linearize(&q, &v, &tau).expect("linearization");

        let fd_q = central_difference(&mut model, nv, |m, dq| {
            let qp = m.integrate(&q, dq).expect("sizes");
            m.aba(&qp, &v, &tau).expect("aba")
        });
        let fd_v = central_difference(&mut model, nv, |m, dv| {
            m.aba(&q, &(&v + dv), &tau).expect("aba")
        });
        let fd_tau = central_difference(&mut model, nv, |m, dt| {
            m.aba(&q, &v, &(&tau + dt)).expect("aba")
        });

        let ddq_dq = lin.ac.view((nv, 0), (nv, nv)).into_owned();
        let ddq_dv = lin.ac.view((nv, nv), (nv, nv)).into_owned();
        let minv = lin.bc.view((nv, 0), (nv, nv)).into_owned();
        let errors = [
            ("∂q̈/∂q", relative_error(&fd_q, &ddq_dq, &lin.f)),
            ("∂q̈/∂v", relative_error(&fd_v, &ddq_dv, &lin.f)),
            ("M⁻¹", relative_error(&fd_tau, &minv, &lin.f)),
        ];
        for (what, err) in errors {
            assert!(
                err <= REL_TOL,
                "{} trial {trial}: {what} relative error {err:e}",
                arm.name
            );
        }

        // The fixed blocks: [[0, I], ·] and [[0], ·].
        assert_eq!(
            lin.ac.view((0, 0), (nv, nv)).into_owned(),
            DMatrix::zeros(nv, nv)
        );
        assert_eq!(
            lin.ac.view((0, nv), (nv, nv)).into_owned(),
            DMatrix::identity(nv, nv)
        );
        assert_eq!(
            lin.bc.view((0, 0), (nv, nv)).into_owned(),
            DMatrix::zeros(nv, nv)
        );
        assert_eq!(
            minv,
            minv.transpose(),
            "{}: M⁻¹ must be symmetric",
            arm.name
        );

        // f = [v; ABA(q, v, τ)]: computeABADerivatives runs its own ABA pass (in the world
        // frame); two backward-stable solves with M differ by O(κ(M)·u) relative to |q̈|
        // (measured ≤ 0.25·κ·u over the 12 points).
        let ddq = model.aba(&q, &v, &tau).expect("aba");
        assert_eq!(lin.f.rows(0, nv).into_owned(), v);
        let err = max_abs((lin.f.rows(nv, nv) - &ddq).iter()) / max_abs(ddq.iter()).max(1.0);
        let eig = SymmetricEigen::new(model.mass_matrix(&q).expect("M")).eigenvalues;
        let tol = eig.max() / eig.min() * U;
        assert!(
            err <= tol,
            "{}: f differs from ABA by {err:e} > {tol:e}",
            arm.name
        );
    }
}

#[test]
fn panda_matches_finite_differences() {
    check_arm(&ARMS[0], 11);
}

#[test]
fn ur5_matches_finite_differences() {
    check_arm(&ARMS[1], 12);
}

#[test]
fn kinova_with_continuous_joints_matches_finite_differences() {
    check_arm(&ARMS[2], 13);
}

#[test]
fn z1_matches_finite_differences() {
    check_arm(&ARMS[3], 14);
}
