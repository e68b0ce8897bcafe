//! Identities between Pinocchio's algorithms, as seen through the bridge:
//! `M q̈ + C q̇ + g = RNEA(q, q̇, q̈)`, `M ≻ 0`, `Ṁ − 2C` skew-symmetric,
//! `ABA(q, v, RNEA(q, v, a)) = a`, `M · M⁻¹ = I`, `g(q) = RNEA(q, 0, 0)`.
mod common;

use common::{max_abs, random_state, uniform, Arm, ARMS};
use nalgebra::{DMatrix, DVector, SymmetricEigen};
use recede_robot::Dynamics;

const TRIALS: usize = 4;

/// Unit roundoff `2⁻⁵³`.
const U: f64 = f64::EPSILON / 2.0;

/// `κ₂(M)`, from its eigenvalues.
fn condition(m: &DMatrix<f64>) -> f64 {
    let eig = SymmetricEigen::new(m.clone()).eigenvalues;
    eig.max() / eig.min()
}

fn check_equation_of_motion(arm: &Arm, seed: u64) {
    let mut model = common::load(arm);
    let nv = model.nv();
    let mut rng = common::rng(seed);
    for _ in 0..TRIALS {
        let (q, v) = random_state(&model, &mut rng);
        let a = uniform(&mut rng, nv, 3.0);
        let m = model.mass_matrix(&q).expect("M");
        let c = model.coriolis(&q, &v).expect("C");
        let g = model.gravity(&q).expect("g");
        let tau = model.rnea(&q, &v, &a).expect("RNEA");
        let (ma, cv) = (&m * &a, &c * &v);
        let scale = max_abs(ma.iter()) + max_abs(cv.iter()) + max_abs(g.iter());
        let err = max_abs((&ma + &cv + &g - &tau).iter()) / scale;
        // RNEA and `M q̈ + C q̇ + g` are different sums of the same O(1)-conditioned
        // products: nv-term dot products, so nv·u relative to the largest term (measured
        // ≤ 3.6·u). A wrong or missing term is an O(1) error.
        let tol = nv as f64 * U;
        assert!(
            err <= tol,
            "{}: M q̈ + C q̇ + g − τ relative error {err:e} > {tol:e}",
            arm.name
        );

        // computeGeneralizedGravity is RNEA's passes with v = a = 0: the same operations,
        // so the same bits (measured: equal at every point).
        let zero = DVector::zeros(nv);
        let g_rnea = model.rnea(&q, &zero, &zero).expect("RNEA");
        assert_eq!(g, g_rnea, "{}: g(q) vs RNEA(q, 0, 0)", arm.name);
    }
}

fn check_mass_matrix(arm: &Arm, seed: u64) {
    let mut model = common::load(arm);
    let nv = model.nv();
    let mut rng = common::rng(seed);
    for _ in 0..TRIALS {
        let (q, v) = random_state(&model, &mut rng);
        let m = model.mass_matrix(&q).expect("M");
        assert_eq!(
            m,
            m.transpose(),
            "{}: M must be exactly symmetric",
            arm.name
        );
        assert!(
            m.clone().cholesky().is_some(),
            "{}: M must be positive definite",
            arm.name
        );

        // Bc's block is M⁻¹: the residual of a backward-stable inverse is O(κ(M)·u)
        // (κ from 1e2 to 4e3 here; measured ≤ 1.25·κ·u): 4·κ·u.
        let tau = uniform(&mut rng, nv, 5.0);
        let lin = model.linearize(&q, &v, &tau).expect("linearize");
        let minv = lin.bc.view((nv, 0), (nv, nv)).into_owned();
        let err = max_abs((&m * &minv - DMatrix::<f64>::identity(nv, nv)).iter());
        let kappa = condition(&m);
        let tol = 4.0 * kappa * U;
        assert!(
            err <= tol,
            "{}: ‖M M⁻¹ − I‖ = {err:e} > {tol:e} (κ(M) = {kappa:.0})",
            arm.name
        );
    }
}

/// Step for `Ṁ` by central differences along `v`: ε^(1/3) balances the O(h²) truncation
/// error and the O(ε/h) rounding error, both ≈ 5e-11 relative to ‖M‖.
const MDOT_STEP: f64 = 6.0554544523933e-6; // ≈ f64::EPSILON.cbrt()

/// `Ṁ − 2C + (Ṁ − 2C)ᵀ` vanishes up to the finite-difference error of `Ṁ` (≈ 1e-10
/// relative, doubled by the symmetric sum; measured ≤ 3.3e-10 relative to
/// max(‖Ṁ‖, ‖C‖) over the 16 states): 3× that. A `C` with `C + Cᵀ ≠ Ṁ` (e.g. half of it,
/// or one missing a term) leaves an O(1) symmetric part.
const SKEW_TOL: f64 = 1e-9;

fn check_skew_symmetry(arm: &Arm, seed: u64) {
    let mut model = common::load(arm);
    let mut rng = common::rng(seed);
    for _ in 0..TRIALS {
        let (q, v) = random_state(&model, &mut rng);
        let h = MDOT_STEP;
        let m_plus = model
            .mass_matrix(&model.integrate(&q, &(&v * h)).expect("q+"))
            .expect("M+");
        let m_minus = model
            .mass_matrix(&model.integrate(&q, &(&v * -h)).expect("q-"))
            .expect("M-");
        let m_dot = (m_plus - m_minus) / (2.0 * h);
        let c = model.coriolis(&q, &v).expect("C");
        let n = &m_dot - &c * 2.0;
        let scale = max_abs(m_dot.iter()).max(max_abs(c.iter())).max(1e-3);
        let err = max_abs((&n + n.transpose()).iter()) / scale;
        assert!(
            err < SKEW_TOL,
            "{}: Ṁ − 2C not skew-symmetric, relative {err:e}",
            arm.name
        );
        // Guard against a vacuous pass: C must be non-trivial at a moving state.
        assert!(max_abs(c.iter()) > 1e-6, "{}: C vanished", arm.name);
    }
}

fn check_aba_inverts_rnea(arm: &Arm, seed: u64) {
    let mut model = common::load(arm);
    let nv = model.nv();
    let mut rng = common::rng(seed);
    for _ in 0..TRIALS {
        let (q, v) = random_state(&model, &mut rng);
        let a = uniform(&mut rng, nv, 3.0);
        let tau = model.rnea(&q, &v, &a).expect("RNEA");
        let a_back = model.aba(&q, &v, &tau).expect("ABA");
        let err = max_abs((&a_back - &a).iter()) / max_abs(a.iter()).max(1.0);
        // ABA is a backward-stable solve with M: the round trip loses O(κ(M)·u) relative
        // to |a| (measured ≤ 0.33·κ·u over the 16 states).
        let kappa = condition(&model.mass_matrix(&q).expect("M"));
        let tol = kappa * U;
        assert!(
            err <= tol,
            "{}: ABA(RNEA(a)) − a relative {err:e} > {tol:e} (κ(M) = {kappa:.0})",
            arm.name
        );
    }
}

#[test]
fn equation_of_motion_holds_on_all_arms() {
    for (i, arm) in ARMS.iter().enumerate() {
        check_equation_of_motion(arm, 100 + i as u64);
    }
}

#[test]
fn mass_matrix_is_symmetric_positive_definite_and_inverts_minv() {
    for (i, arm) in ARMS.iter().enumerate() {
        check_mass_matrix(arm, 200 + i as u64);
    }
}

#[test]
fn mdot_minus_two_c_is_skew_symmetric() {
    for (i, arm) in ARMS.iter().enumerate() {
        check_skew_symmetry(arm, 300 + i as u64);
    }
}

#[test]
fn aba_inverts_rnea() {
    for (i, arm) in ARMS.iter().enumerate() {
        check_aba_inverts_rnea(arm, 400 + i as u64);
    }
}
