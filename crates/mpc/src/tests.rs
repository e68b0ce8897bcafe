//! Lesson-level tests spanning prediction, condensed MPC, DARE and the loop.

use nalgebra::{DMatrix, DVector};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::receding::{ConstantReference, LinearFeedback, LinearPlant, RecedingHorizonLoop};
use crate::{
    check_lyapunov_decrease, solve_dare, CondensedMpc, LoopError, MpcError, Stage, Weights,
};

const TS: f64 = 0.02;
const K_N_LESSON: [f64; 2] = [-5.204859280197937, -3.621290698565948];
/// `K_N` as the README prints it (12 decimals).
const K_N_README: [f64; 2] = [-5.204859280198, -3.621290698566];

/// The lesson's 1-DOF joint (Ts = 0.02 s, I = 1), by hand.
fn lesson_ab() -> (DMatrix<f64>, DMatrix<f64>) {
    let inertia = 1.0;
    let a = DMatrix::from_row_slice(2, 2, &[1.0, TS, 0.0, 1.0]);
    let b = DMatrix::from_row_slice(2, 1, &[0.5 * TS * TS / inertia, TS / inertia]);
    (a, b)
}

fn lesson_weights() -> Weights {
    Weights::diagonal(&[10.0, 1.0], &[0.1], &[10.0, 1.0]).expect("valid")
}

fn x0() -> DVector<f64> {
    DVector::from_vec(vec![0.5, 0.0])
}

fn dare_weights() -> Weights {
    let (a, b) = lesson_ab();
    let w = lesson_weights();
    Weights::dare_terminal(&a, &b, w.q, w.r).expect("stabilizable")
}

fn random_matrix(rng: &mut ChaCha8Rng, r: usize, c: usize, scale: f64) -> DMatrix<f64> {
    DMatrix::from_fn(r, c, |_, _| scale * rng.random_range(-1.0..1.0))
}

fn random_vector(rng: &mut ChaCha8Rng, n: usize) -> DVector<f64> {
    DVector::from_fn(n, |_, _| rng.random_range(-1.0..1.0))
}

/// Spectral condition number of a symmetric positive definite matrix.
fn cond_spd(m: &DMatrix<f64>) -> f64 {
    let eig = m.clone().symmetric_eigen().eigenvalues;
    eig.max() / eig.min()
}

const EPS: f64 = f64::EPSILON;

#[test]
fn lesson_base_case_k_n() {
    let (a, b) = lesson_ab();
    let mpc = CondensedMpc::lti(&a, &b, &lesson_weights(), 20).expect("valid");
    let k_n = mpc.k_n();
    assert_eq!(k_n.shape(), (1, 2));
    // The lesson prints NumPy's value, itself 3.4e-15 from the exact one (a 60-digit
    // Riccati recursion); measured 3.6e-15 and 4.0e-15.
    for j in 0..2 {
        assert!((k_n[(0, j)] - K_N_LESSON[j]).abs() < 1e-14, "{k_n}");
        // The README prints it rounded to 12 decimals.
        assert!((k_n[(0, j)] - K_N_README[j]).abs() <= 0.5e-12, "{k_n}");
    }
    assert_eq!((mpc.horizon(), mpc.nx(), mpc.nu()), (20, 2, 1));
    assert_eq!(mpc.h().shape(), (20, 20));
    assert_eq!(mpc.f().shape(), (20, 2));
    assert_eq!(mpc.q_bar().shape(), (40, 40));
    assert_eq!(mpc.q_bar()[(38, 38)], 10.0);
    assert_eq!(mpc.r_bar()[(19, 19)], 0.1);
}

/// The lesson's condensed matrices by its Python listing, transcribed: matrix powers, dense
/// `Q_bar`, explicit `H⁻¹` (no code of the crate).
struct Listing {
    a_bar: DMatrix<f64>,
    q_bar: DMatrix<f64>,
    f: DMatrix<f64>,
    h_inv: DMatrix<f64>,
}

fn lesson_listing(p: &DMatrix<f64>, n: usize) -> Listing {
    let (a, b) = lesson_ab();
    let (nx, nu) = (2, 1);
    let q = DMatrix::from_diagonal(&DVector::from_vec(vec![10.0, 1.0]));
    let r = DMatrix::from_element(1, 1, 0.1);
    let pow = |k: usize| (0..k).fold(DMatrix::identity(2, 2), |acc, _| acc * &a);
    let mut a_bar = DMatrix::zeros(n * nx, nx);
    let mut b_bar = DMatrix::zeros(n * nx, n * nu);
    for i in 0..n {
        a_bar.view_mut((i * nx, 0), (nx, nx)).copy_from(&pow(i + 1));
        for j in 0..=i {
            b_bar
                .view_mut((i * nx, j * nu), (nx, nu))
                .copy_from(&(pow(i - j) * &b));
        }
    }
    let mut q_bar = DMatrix::zeros(n * nx, n * nx);
    for i in 0..n {
        let w = if i == n - 1 { p } else { &q };
        q_bar.view_mut((i * nx, i * nx), (nx, nx)).copy_from(w);
    }
    let r_bar = DMatrix::from_diagonal_element(n * nu, n * nu, r[(0, 0)]);
    let h = b_bar.transpose() * &q_bar * &b_bar + r_bar;
    let f = b_bar.transpose() * &q_bar * &a_bar;
    let h_inv = h.try_inverse().expect("H is PD");
    Listing {
        a_bar,
        q_bar,
        f,
        h_inv,
    }
}

impl Listing {
    /// `V_N(x) = xᵀ(Q + A_barᵀQ_barA_bar − FᵀH⁻¹F)x` (r = 0, d = 0).
    fn value(&self, x: &DVector<f64>) -> f64 {
        let q = DMatrix::from_diagonal(&DVector::from_vec(vec![10.0, 1.0]));
        let m = q + self.a_bar.transpose() * &self.q_bar * &self.a_bar
            - self.f.transpose() * &self.h_inv * &self.f;
        (x.transpose() * m * x)[0]
    }
}

/// The listing's closed loop: `(t, q, q̇, u)` per step.
fn lesson_listing_trajectory() -> Vec<(f64, f64, f64, f64)> {
    let (a, b) = lesson_ab();
    let listing = lesson_listing(&lesson_weights().p, 20);
    let mut x = x0();
    let steps = (1.0 / TS) as usize;
    let mut traj = Vec::new();
    for k in 0..steps {
        let u = -(&listing.h_inv * (&listing.f * &x))[0];
        traj.push((k as f64 * TS, x[0], x[1], u));
        x = &a * &x + &b * u;
    }
    traj
}

#[test]
fn lesson_closed_loop_matches_the_listing() {
    let expected = lesson_listing_trajectory();
    assert_eq!(expected.len(), 50);
    let (a, b) = lesson_ab();
    let mut mpc = CondensedMpc::lti(&a, &b, &lesson_weights(), 20).expect("valid");
    let mut plant = LinearPlant::new(a, b, x0()).expect("valid");
    let mut observed = Vec::new();
    let cl = RecedingHorizonLoop::new()
        .run(
            &mut plant,
            &mut mpc,
            &ConstantReference::zeros(2).expect("small size"),
            50,
            |rec| {
                observed.push((rec.k as f64 * TS, rec.x[0], rec.x[1], rec.u[0]));
            },
        )
        .expect("loop runs");
    assert_eq!(observed.len(), 50);
    for (k, (got, want)) in observed.iter().zip(&expected).enumerate() {
        // Cholesky vs explicit inverse on O(1) values, cond(H) = 6.7: measured 1.3e-15.
        for (g, w) in [(got.1, want.1), (got.2, want.2), (got.3, want.3)] {
            assert!((g - w).abs() < 4e-15, "step {k}: {got:?} vs {want:?}");
        }
        assert_eq!(got.0, want.0);
        assert_eq!(cl.states[k][0], got.1);
        assert_eq!(cl.inputs[k][0], got.3);
    }
    assert_eq!(cl.len(), 50);
    assert_eq!(&cl.final_state, plant.state());
    // The regulator regulates: closed-loop poles ≈ −1.8 ± 1.4i rad/s leave |q| ≈ 0.115
    // of the initial 0.5 after 1 s.
    assert!(cl.final_state[0].abs() < 0.3 * 0.5, "{}", cl.final_state);
}

/// The lesson's stabilizing DARE solution and `K_∞` (Q = diag(10, 1), R = 0.1): a 60-digit
/// Riccati iteration (Python `decimal`, 1094 steps to a change below 1e-50), rounded to f64.
/// SciPy's `solve_discrete_are` agrees to 1.2e-15 relative.
const P_DARE_LESSON: [[f64; 2]; 2] = [
    [278.95253923466936, 50.02499375312305],
    [50.02499375312305, 27.908948127733062],
];
const K_INF_LESSON: [f64; 2] = [-9.46709367215527, -5.281739638040366];
/// `K_∞` as the README prints it (12 decimals).
const K_INF_README: [f64; 2] = [-9.467093672155, -5.281739638040];

fn k_inf_literal() -> DMatrix<f64> {
    DMatrix::from_row_slice(1, 2, &K_INF_LESSON)
}

/// `Q + AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA − P`, by the definition (explicit inverse), not by
/// the solver's own residual.
pub(crate) fn dare_equation_error(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> DMatrix<f64> {
    let s_inv = (r + b.transpose() * p * b)
        .try_inverse()
        .expect("R + BᵀPB ≻ 0");
    let bpa = b.transpose() * p * a;
    q + a.transpose() * p * a - bpa.transpose() * s_inv * bpa - p
}

#[test]
fn lesson_dare_and_k_inf_match_the_high_precision_reference_and_the_readme() {
    let (a, b) = lesson_ab();
    let w = lesson_weights();
    let dare = solve_dare(&a, &b, &w.q, &w.r).expect("solvable");
    let p_ref = DMatrix::from_fn(2, 2, |i, j| P_DARE_LESSON[i][j]);
    // Relative to the largest entry; measured 6.1e-16 (P) and 5.6e-16 (K).
    let ep = (&dare.p - &p_ref).amax() / p_ref.amax();
    let ek = (&dare.k - k_inf_literal()).amax() / K_INF_LESSON[0].abs();
    assert!(ep < 2e-15 && ek < 2e-15, "P {} K {}", dare.p, dare.k);
    // The equation itself, evaluated here on entries up to ‖P‖ = 279: measured 7.1e-15.
    let res = dare_equation_error(&a, &b, &w.q, &w.r, &dare.p).amax();
    assert!(res < 2e-14, "residual {res:e}");
    // The README's K_∞ is the value rounded to 12 decimals.
    for (j, readme) in K_INF_README.iter().enumerate() {
        assert!((dare.k[(0, j)] - readme).abs() <= 0.5e-12, "{}", dare.k);
    }
    let k_lqr = crate::lqr_gain(&a, &b, &w.q, &w.r).expect("solvable");
    assert!((k_lqr - k_inf_literal()).amax() / K_INF_LESSON[0].abs() < 2e-15);
}

#[test]
fn dare_terminal_weight_gives_k_n_equal_k_inf_for_every_horizon() {
    let (a, b) = lesson_ab();
    let w = dare_weights();
    let k_inf = k_inf_literal();
    for n in [1, 2, 5, 20, 100] {
        let mpc = CondensedMpc::lti(&a, &b, &w, n).expect("valid");
        let k_n = mpc.k_n();
        // K_N = −[H⁻¹F]_0 by Cholesky: forward error ≲ eps·cond(H) relative, plus the
        // literal's rounding; cond(H) = 1 (N = 1) … 337 (N = 100), measured 1.9e-16 …
        // 8.3e-15 (≤ 1.3 eps·(1 + cond)).
        let cond = cond_spd(mpc.h());
        let err = (&k_n - &k_inf).amax() / k_inf.amax();
        let tol = 4.0 * EPS * (1.0 + cond);
        assert!(
            err < tol,
            "N = {n}: |K_N − K_∞| = {err:e} (cond(H) = {cond:e})"
        );
    }
}

#[test]
fn terminal_q_gain_approaches_lqr_as_horizon_grows() {
    let (a, b) = lesson_ab();
    let w = lesson_weights();
    let k_inf = k_inf_literal();
    let errs: Vec<f64> = [1, 2, 5, 10, 20, 50, 100, 200]
        .iter()
        .map(|&n| {
            let k_n = CondensedMpc::lti(&a, &b, &w, n).expect("valid").k_n();
            (&k_n - &k_inf).norm()
        })
        .collect();
    for pair in errs.windows(2) {
        assert!(pair[1] <= pair[0], "not monotone: {errs:?}");
    }
    // Measured 10.7 at N = 1 and 1.8e-8 at N = 200.
    assert!(errs[0] > 10.0, "N = 1 should be far from LQR: {errs:?}");
    assert!(errs[7] < 5e-8, "N = 200 should reach LQR: {errs:?}");
}

/// The lesson's 50-step regulation from `x0` with the condensed MPC of `w`, N = 20.
fn lesson_closed_loop(w: &Weights) -> (CondensedMpc, crate::receding::ClosedLoop) {
    let (a, b) = lesson_ab();
    let mut mpc = CondensedMpc::lti(&a, &b, w, 20).expect("valid");
    let mut plant = LinearPlant::new(a, b, x0()).expect("valid");
    let cl = RecedingHorizonLoop::new()
        .run(
            &mut plant,
            &mut mpc,
            &ConstantReference::zeros(2).expect("small size"),
            50,
            |_| {},
        )
        .expect("loop runs");
    (mpc, cl)
}

#[test]
fn lyapunov_decrease_holds_with_dare_terminal_weight() {
    let w = dare_weights();
    let (mpc, cl) = lesson_closed_loop(&w);
    let states = cl.states_with_final();
    // With P = DARE, V_N(x) = xᵀPx (the recursion from P_N = P stays at P): the decrease
    // V(x_{k+1}) − V(x_k) + x_kᵀQx_k + u_kᵀRu_k is 0, here from the literal P.
    let p_ref = DMatrix::from_fn(2, 2, |i, j| P_DARE_LESSON[i][j]);
    let quad = |m: &DMatrix<f64>, x: &DVector<f64>| (x.transpose() * m * x)[0];
    let v0 = quad(&p_ref, &states[0]);
    let check = check_lyapunov_decrease(&mpc, &w, &states, &cl.inputs, 0.0).expect("valid");
    assert_eq!(check.per_step.len(), 50);
    let (mut worst_value, mut worst_margin, mut worst_diff) = (0.0_f64, 0.0_f64, 0.0_f64);
    for k in 0..50 {
        let (x, u, x_next) = (&states[k], &cl.inputs[k], &states[k + 1]);
        let v = mpc.value(x, None, None).expect("valid");
        worst_value = worst_value.max((v - quad(&p_ref, x)).abs() / v0);
        let margin = quad(&p_ref, x_next) - quad(&p_ref, x) + quad(&w.q, x) + quad(&w.r, u);
        worst_margin = worst_margin.max(margin.abs() / v0);
        worst_diff = worst_diff.max((check.per_step[k] - margin).abs() / v0);
    }
    // A few roundings of terms of size V(x_0): measured ≤ 1.4 eps relative to V(x_0).
    assert!(worst_value < 4.0 * EPS, "V_N vs xᵀPx: {worst_value:e}");
    assert!(worst_margin < 4.0 * EPS, "margin {worst_margin:e}");
    assert!(worst_diff < 4.0 * EPS, "check vs margin: {worst_diff:e}");
    assert!(check.worst_margin.abs() < 4.0 * EPS * v0);
    // A loop that does nothing violates the decrease by x_0ᵀQx_0 = 10·0.25 at every step.
    let idle: Vec<DVector<f64>> = vec![x0(); 5];
    let zeros = vec![DVector::zeros(1); 4];
    let bad = check_lyapunov_decrease(&mpc, &w, &idle, &zeros, 1e-9).expect("valid");
    assert!(!bad.holds);
    // Exact: V(x) − V(x) = 0 and 10·0.5² is exact in f64.
    assert_eq!(bad.worst_margin, 2.5);
    assert_eq!(bad.per_step, vec![2.5; 4]);
}

/// README: "with the lesson's P = Q it does not (worst margin +1.68)".
#[test]
fn lyapunov_decrease_fails_with_terminal_q_by_the_readme_margin() {
    let w = lesson_weights();
    let (mpc, cl) = lesson_closed_loop(&w);
    let states = cl.states_with_final();
    let listing = lesson_listing(&w.p, 20);
    let quad = |m: &DMatrix<f64>, x: &DVector<f64>| (x.transpose() * m * x)[0];
    let margins: Vec<f64> = (0..50)
        .map(|k| {
            let (x, u) = (&states[k], &cl.inputs[k]);
            listing.value(&states[k + 1]) - listing.value(x) + quad(&w.q, x) + quad(&w.r, u)
        })
        .collect();
    let check = check_lyapunov_decrease(&mpc, &w, &states, &cl.inputs, 0.0).expect("valid");
    let v0 = listing.value(&states[0]);
    // Cholesky vs explicit inverse: measured 7.3e-16 relative to V(x_0) = 48.4.
    for (k, (got, want)) in check.per_step.iter().zip(&margins).enumerate() {
        assert!((got - want).abs() < 2e-15 * v0, "step {k}: {got} vs {want}");
    }
    // 1.680288…, which the README rounds to two decimals.
    let worst = margins.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert!((worst - 1.68).abs() <= 0.005, "worst margin {worst}");
    assert!(!check.holds);
    assert!((check.worst_margin - worst).abs() < 2e-15 * v0);
}

#[test]
fn lyapunov_check_rejects_bad_inputs() {
    let (a, b) = lesson_ab();
    let w = dare_weights();
    let mpc = CondensedMpc::lti(&a, &b, &w, 5).expect("valid");
    let states = vec![x0(); 3];
    let err = check_lyapunov_decrease(&mpc, &w, &states, &[DVector::zeros(1)], 0.0).unwrap_err();
    assert_eq!(
        err,
        MpcError::DimensionMismatch {
            what: "inputs",
            expected: (2, 1),
            got: (1, 1)
        }
    );
    let err = check_lyapunov_decrease(&mpc, &w, &[DVector::zeros(3)], &[], 0.0).unwrap_err();
    assert!(matches!(
        err,
        MpcError::DimensionMismatch {
            what: "states entry",
            ..
        }
    ));
    let w3 = Weights::diagonal(&[1.0; 3], &[1.0], &[1.0; 3]).expect("valid");
    let err = check_lyapunov_decrease(&mpc, &w3, &states, &[], 0.0).unwrap_err();
    assert!(matches!(err, MpcError::DimensionMismatch { what: "Q", .. }));
    let empty = check_lyapunov_decrease(&mpc, &w, &[], &[], 0.0).expect("no steps");
    assert!(empty.holds && empty.per_step.is_empty());
}

#[test]
fn problem_2_u_star_is_linear_in_x_and_equals_minus_h_inv_f_x() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let (a, b) = lesson_ab();
    let mpc = CondensedMpc::lti(&a, &b, &lesson_weights(), 20).expect("valid");
    // H⁻¹ and F from the listing (matrix powers), not from the crate.
    let listing = lesson_listing(&lesson_weights().p, 20);
    // cond(H) = 1.9; measured 4.4e-16 (linearity), 1.6e-15 (explicit), 4.3e-16 (K_N x).
    for _ in 0..10 {
        let (x1, x2) = (random_vector(&mut rng, 2), random_vector(&mut rng, 2));
        let (al, be) = (rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0));
        let u1 = mpc.solve(&x1, None).expect("valid");
        let u2 = mpc.solve(&x2, None).expect("valid");
        let u12 = mpc.solve(&(&x1 * al + &x2 * be), None).expect("valid");
        let scale = u1.amax().max(u2.amax()) * (al.abs() + be.abs());
        assert!((&u12 - (&u1 * al + &u2 * be)).amax() <= 1.5e-15 * scale);
        let explicit = -(&listing.h_inv * (&listing.f * &x1));
        assert!((&u1 - &explicit).amax() <= 5e-15 * u1.amax());
        // K_N x = first move.
        let first = mpc.first_move(&x1, None).expect("valid");
        assert!((first[0] - (mpc.k_n() * &x1)[0]).abs() <= 1.5e-15 * u1.amax());
    }
}

#[test]
fn problem_3_horizon_one_gain() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (nx, nu) = (3, 2);
    let a = random_matrix(&mut rng, nx, nx, 1.0);
    let b = random_matrix(&mut rng, nx, nu, 1.0);
    let c = random_matrix(&mut rng, nx, nx, 1.0);
    let p = c.transpose() * &c;
    let q = DMatrix::identity(nx, nx) * 2.0;
    let r = DMatrix::identity(nu, nu) * 0.3;
    let w = Weights::new(q, r.clone(), p.clone()).expect("valid");
    let k_1 = CondensedMpc::lti(&a, &b, &w, 1).expect("valid").k_n();
    let s = b.transpose() * &p * &b + &r;
    let expected = -s.try_inverse().expect("PD") * b.transpose() * &p * &a;
    // cond(S) = 4.1: measured 7.5e-16 relative.
    assert!((&k_1 - &expected).amax() <= 2.5e-15 * expected.amax());
}

/// Explicit `J_N` by simulation of LTV stages (`reference[i] = r_{k+i+1}`).
fn explicit_cost(
    stages: &[Stage],
    w: &Weights,
    x0: &DVector<f64>,
    r_k: &DVector<f64>,
    reference: &[DVector<f64>],
    u: &DVector<f64>,
) -> f64 {
    let nu = w.nu();
    let n = stages.len();
    let quad = |m: &DMatrix<f64>, v: &DVector<f64>| (v.transpose() * m * v)[0];
    let mut x = x0.clone();
    let mut j = quad(&w.q, &(&x - r_k));
    for (i, st) in stages.iter().enumerate() {
        let ui = u.rows(i * nu, nu).into_owned();
        j += quad(&w.r, &ui);
        x = &st.a * &x + &st.b * &ui + &st.d;
        let wi = if i + 1 == n { &w.p } else { &w.q };
        j += quad(wi, &(&x - &reference[i]));
    }
    j
}

fn random_ltv(rng: &mut ChaCha8Rng, nx: usize, nu: usize, n: usize) -> Vec<Stage> {
    (0..n)
        .map(|_| {
            Stage::new(
                random_matrix(rng, nx, nx, 0.8),
                random_matrix(rng, nx, nu, 1.0),
                random_vector(rng, nx),
            )
            .expect("valid")
        })
        .collect()
}

/// The condensed problem of LTV stages by its definition, built here: transition products
/// `Φ(i+1, j+1) = A_i ⋯ A_{j+1}` multiplied out per block (the crate builds block rows
/// recursively), `Q_bar = diag(Q, …, Q, P)`, `R_bar = diag(R, …, R)`.
struct Stacked {
    a_bar: DMatrix<f64>,
    b_bar: DMatrix<f64>,
    d_bar: DVector<f64>,
    q_bar: DMatrix<f64>,
    r_bar: DMatrix<f64>,
}

fn stack(stages: &[Stage], w: &Weights) -> Stacked {
    let (n, nx, nu) = (stages.len(), w.nx(), w.nu());
    // Φ(i + 1, j) for j ≤ i + 1.
    let phi =
        |i: usize, j: usize| (j..=i).fold(DMatrix::identity(nx, nx), |acc, s| &stages[s].a * acc);
    let mut a_bar = DMatrix::zeros(n * nx, nx);
    let mut b_bar = DMatrix::zeros(n * nx, n * nu);
    let mut d_bar = DVector::zeros(n * nx);
    let mut q_bar = DMatrix::zeros(n * nx, n * nx);
    let mut r_bar = DMatrix::zeros(n * nu, n * nu);
    for i in 0..n {
        a_bar.view_mut((i * nx, 0), (nx, nx)).copy_from(&phi(i, 0));
        let mut d = DVector::zeros(nx);
        for (j, stage) in stages.iter().enumerate().take(i + 1) {
            let p = phi(i, j + 1);
            b_bar
                .view_mut((i * nx, j * nu), (nx, nu))
                .copy_from(&(&p * &stage.b));
            d += &p * &stage.d;
        }
        d_bar.rows_mut(i * nx, nx).copy_from(&d);
        let wi = if i + 1 == n { &w.p } else { &w.q };
        q_bar.view_mut((i * nx, i * nx), (nx, nx)).copy_from(wi);
        r_bar.view_mut((i * nu, i * nu), (nu, nu)).copy_from(&w.r);
    }
    Stacked {
        a_bar,
        b_bar,
        d_bar,
        q_bar,
        r_bar,
    }
}

impl Stacked {
    fn h(&self) -> DMatrix<f64> {
        self.b_bar.transpose() * &self.q_bar * &self.b_bar + &self.r_bar
    }

    /// `½∇J_N = H U + F x + B_barᵀ Q_bar (d_bar − R)`.
    fn half_gradient(
        &self,
        u: &DVector<f64>,
        x: &DVector<f64>,
        reference: &[DVector<f64>],
    ) -> DVector<f64> {
        let mut r = DVector::zeros(self.d_bar.len());
        let nx = x.len();
        for (i, ri) in reference.iter().enumerate() {
            r.rows_mut(i * nx, nx).copy_from(ri);
        }
        let f = self.b_bar.transpose() * &self.q_bar * &self.a_bar;
        self.h() * u + f * x + self.b_bar.transpose() * &self.q_bar * (&self.d_bar - r)
    }
}

#[test]
fn gradient_of_explicit_cost_vanishes_at_u_star() {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let (nx, nu, n) = (3, 2, 6);
    let stages = random_ltv(&mut rng, nx, nu, n);
    let c = random_matrix(&mut rng, nx, nx, 1.0);
    let w = Weights::new(
        DMatrix::identity(nx, nx) * 1.5,
        DMatrix::identity(nu, nu) * 0.2,
        c.transpose() * &c + DMatrix::identity(nx, nx),
    )
    .expect("valid");
    let mpc = CondensedMpc::ltv(&stages, &w).expect("valid");
    let x = random_vector(&mut rng, nx);
    let r_k = random_vector(&mut rng, nx);
    let reference: Vec<DVector<f64>> = (0..n).map(|_| random_vector(&mut rng, nx)).collect();
    let u_star = mpc.solve(&x, Some(&reference)).expect("valid");
    let j_star = explicit_cost(&stages, &w, &x, &r_k, &reference, &u_star);
    // V_N from the condensed form equals the simulated cost at U*.
    let v = mpc.value(&x, Some(&r_k), Some(&reference)).expect("valid");
    // Measured 2.0e-16 relative.
    assert!((v - j_star).abs() <= 2.0 * EPS * j_star.abs());
    // Central differences are exact on a quadratic up to the roundoff of the two costs,
    // ~eps·J each: |error| ≲ eps·J/h (measured 0.46 eps·J/h).
    let h = 1e-5;
    let grad = |u: &DVector<f64>| -> DVector<f64> {
        DVector::from_fn(u.len(), |i, _| {
            let mut up = u.clone();
            let mut dn = u.clone();
            up[i] += h;
            dn[i] -= h;
            (explicit_cost(&stages, &w, &x, &r_k, &reference, &up)
                - explicit_cost(&stages, &w, &x, &r_k, &reference, &dn))
                / (2.0 * h)
        })
    };
    let g = grad(&u_star);
    let tol = 2.0 * EPS * j_star.abs() / h;
    assert!(g.amax() < tol, "|∇J| = {} at U*", g.amax());
    // The exact gradient H U + F x + B_barᵀQ_bar(d_bar − R) from the matrices built here: a
    // backward-stable solve leaves a residual ~eps·‖H‖‖U‖ whatever cond(H) (66 here);
    // measured 2.5 eps·max|H|·max|U|.
    let stacked = stack(&stages, &w);
    let g_exact = stacked.half_gradient(&u_star, &x, &reference);
    let scale = stacked.h().amax() * u_star.amax();
    assert!(
        g_exact.amax() < 8.0 * EPS * scale,
        "|HU + g| = {:e}",
        g_exact.amax()
    );
    // Away from U* the gradient is 2 H (U − U*): large.
    let shifted = &u_star + DVector::from_element(u_star.len(), 0.1);
    assert!(grad(&shifted).amax() > 1e3 * tol);
    // And U* is a minimum.
    assert!(explicit_cost(&stages, &w, &x, &r_k, &reference, &shifted) > j_star);
}

#[test]
fn constant_joint_target_is_reached_without_steady_state_error() {
    let (a, b) = lesson_ab();
    let q_target = 0.8;
    let mut mpc = CondensedMpc::lti(&a, &b, &lesson_weights(), 20).expect("valid");
    let mut plant = LinearPlant::new(a, b, DVector::from_vec(vec![-0.3, 0.2])).expect("valid");
    let reference = ConstantReference(DVector::from_vec(vec![q_target, 0.0]));
    // Closed-loop decay ~e^{−1.8 t}: after 20 s (e^{−36} ≈ 2e-16) only roundoff is left,
    // a few ulps of q = 0.8: measured 5.6e-16 (q), 7.9e-16 (q̇), 7.7e-16 (u).
    let cl = RecedingHorizonLoop::new()
        .run(&mut plant, &mut mpc, &reference, 1000, |_| {})
        .expect("loop runs");
    let err = (cl.final_state[0] - q_target).abs();
    assert!(err < 2e-15, "|q − q_target| = {err}");
    assert!(cl.final_state[1].abs() < 2.5e-15);
    assert!(cl.inputs[999][0].abs() < 2.5e-15);
    // Regulating to zero instead leaves the target: the reference is what drives it.
    assert!((cl.states[0][0] - q_target).abs() > 1.0);
}

#[test]
fn affine_prediction_with_reference_matches_shifted_problem() {
    // x_{k+1} = A x + B u + d with d = (I − A) x_e − B u_e makes x_e an equilibrium under
    // u_e. In the deviations δx = x − x_e, δu = u − u_e, with the reference r = x_e, the
    // problem is the lesson's (d = 0, r = 0) with the input cost (δu + u_e)ᵀR(δu + u_e):
    // δU* = −H⁻¹(F δx_k + R_bar U_e), U* = U_e + δU*, with H, F of the listing.
    let (a, b) = lesson_ab();
    let w = lesson_weights();
    let x_e = DVector::from_vec(vec![0.4, 0.0]);
    let u_e = 0.7;
    let d = (DMatrix::identity(2, 2) - &a) * &x_e - &b * u_e;
    let stage = Stage::new(a, b, d).expect("valid");
    let n = 10;
    let mpc = CondensedMpc::ltv(&vec![stage; n], &w).expect("valid");
    let reference = vec![x_e.clone(); n];
    let listing = lesson_listing(&w.p, n);
    let u_e_stack = DVector::from_element(n, u_e);
    let r_bar = DMatrix::from_diagonal_element(n, n, w.r[(0, 0)]);
    // cond(H) = 1.2; measured 3.8e-16 and 2.6e-15 relative (U_e + δU cancels in part).
    for x in [x_e.clone(), &x_e + DVector::from_vec(vec![0.3, -0.5])] {
        let dx = &x - &x_e;
        let du = -(&listing.h_inv * (&listing.f * &dx + &r_bar * &u_e_stack));
        let expected = &u_e_stack + du;
        let u = mpc.solve(&x, Some(&reference)).expect("valid");
        let err = (&u - &expected).amax() / expected.amax();
        assert!(err < 8e-15, "x = {x}: {u} vs {expected}");
        // u = u_e is not optimal (R penalizes u, not u − u_e): the optimum trades effort.
        assert!((u[0] - u_e).abs() > 1e-2, "{u}");
    }
}

#[test]
fn affine_path_without_offset_equals_the_lti_path() {
    let n = 10;
    let (a, b) = lesson_ab();
    let lin = CondensedMpc::ltv(
        &vec![Stage::linear(a.clone(), b.clone()).expect("valid"); n],
        &lesson_weights(),
    )
    .expect("valid");
    let lti = CondensedMpc::lti(&a, &b, &lesson_weights(), n).expect("valid");
    let x = x0();
    let (u1, u2) = (
        lin.solve(&x, None).expect("ok"),
        lti.solve(&x, None).expect("ok"),
    );
    // The same products in the same order: bit for bit.
    assert_eq!(u1, u2);
}

#[test]
fn update_ltv_equals_a_fresh_build() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let (nx, nu, n) = (4, 2, 7);
    let w = Weights::diagonal(&[1.0, 2.0, 3.0, 4.0], &[0.5, 0.7], &[5.0; 4]).expect("valid");
    let s1 = random_ltv(&mut rng, nx, nu, n);
    let s2 = random_ltv(&mut rng, nx, nu, n);
    let mut mpc = CondensedMpc::ltv(&s1, &w).expect("valid");
    mpc.update_ltv(&s2).expect("same sizes");
    let fresh = CondensedMpc::ltv(&s2, &w).expect("valid");
    assert_eq!(mpc.prediction(), fresh.prediction());
    assert_eq!(mpc.h(), fresh.h());
    assert_eq!(mpc.f(), fresh.f());
    let x = random_vector(&mut rng, nx);
    let reference: Vec<DVector<f64>> = (0..n).map(|_| random_vector(&mut rng, nx)).collect();
    let mut u = DVector::zeros(n * nu);
    mpc.solve_into(&x, Some(&reference), &mut u).expect("valid");
    assert_eq!(u, fresh.solve(&x, Some(&reference)).expect("valid"));
    // Size changes are rejected and leave the problem unchanged.
    let err = mpc.update_ltv(&s1[..n - 1]).unwrap_err();
    assert!(matches!(
        err,
        MpcError::DimensionMismatch { what: "stages", .. }
    ));
    let wide = random_ltv(&mut rng, nx, nu + 1, n);
    let err = mpc.update_ltv(&wide).unwrap_err();
    assert!(matches!(
        err,
        MpcError::StageDimensionMismatch {
            stage: 0,
            what: "B",
            ..
        }
    ));
    let tall = random_ltv(&mut rng, nx + 1, nu, n);
    let err = mpc.update_ltv(&tall).unwrap_err();
    assert!(matches!(
        err,
        MpcError::StageDimensionMismatch {
            stage: 0,
            what: "A",
            ..
        }
    ));
    assert_eq!(mpc.h(), fresh.h());
}

#[test]
fn condensed_errors_are_reported() {
    let (a, b) = lesson_ab();
    let w = lesson_weights();
    assert_eq!(
        CondensedMpc::lti(&a, &b, &w, 0).unwrap_err(),
        MpcError::ZeroHorizon
    );
    assert!(matches!(
        CondensedMpc::lti(&DMatrix::identity(3, 3), &b, &w, 5).unwrap_err(),
        MpcError::DimensionMismatch { what: "B", .. }
    ));
    let w3 = Weights::diagonal(&[1.0; 3], &[1.0], &[1.0; 3]).expect("valid");
    assert_eq!(
        CondensedMpc::lti(&a, &b, &w3, 5).unwrap_err(),
        MpcError::DimensionMismatch {
            what: "Q",
            expected: (2, 2),
            got: (3, 3)
        }
    );
    let w_r2 = Weights::diagonal(&[1.0; 2], &[1.0, 1.0], &[1.0; 2]).expect("valid");
    assert!(matches!(
        CondensedMpc::lti(&a, &b, &w_r2, 5).unwrap_err(),
        MpcError::DimensionMismatch { what: "R", .. }
    ));
    let mut w_p = w.clone();
    w_p.p = DMatrix::identity(3, 3);
    assert!(matches!(
        CondensedMpc::lti(&a, &b, &w_p, 5).unwrap_err(),
        MpcError::DimensionMismatch { what: "P", .. }
    ));
    // Public fields edited into an invalid state are caught too.
    let mut w_bad = w.clone();
    w_bad.q[(0, 0)] = -1.0;
    assert!(matches!(
        CondensedMpc::lti(&a, &b, &w_bad, 5).unwrap_err(),
        MpcError::NotPositiveSemidefinite { what: "Q", .. }
    ));
    assert_eq!(
        CondensedMpc::ltv(&[], &w).unwrap_err(),
        MpcError::EmptyStages
    );

    let mut mpc = CondensedMpc::lti(&a, &b, &w, 4).expect("valid");
    assert_eq!(
        mpc.solve(&DVector::zeros(3), None).unwrap_err(),
        MpcError::DimensionMismatch {
            what: "x",
            expected: (2, 1),
            got: (3, 1)
        }
    );
    assert_eq!(
        mpc.solve(&DVector::from_vec(vec![f64::NAN, 0.0]), None)
            .unwrap_err(),
        MpcError::NonFinite { what: "x" }
    );
    let short = vec![DVector::zeros(2); 3];
    assert_eq!(
        mpc.solve(&x0(), Some(&short)).unwrap_err(),
        MpcError::DimensionMismatch {
            what: "reference",
            expected: (4, 2),
            got: (3, 2)
        }
    );
    let mut wrong = vec![DVector::zeros(2); 4];
    wrong[2] = DVector::zeros(1);
    assert!(matches!(
        mpc.solve(&x0(), Some(&wrong)).unwrap_err(),
        MpcError::DimensionMismatch {
            what: "reference entry",
            ..
        }
    ));
    let mut nan = vec![DVector::zeros(2); 4];
    nan[1][0] = f64::INFINITY;
    assert_eq!(
        mpc.solve(&x0(), Some(&nan)).unwrap_err(),
        MpcError::NonFinite { what: "reference" }
    );
    let mut u = DVector::zeros(3);
    assert!(matches!(
        mpc.solve_into(&x0(), None, &mut u).unwrap_err(),
        MpcError::DimensionMismatch { what: "u_star", .. }
    ));
    assert!(matches!(
        mpc.value(&x0(), Some(&DVector::zeros(1)), None)
            .unwrap_err(),
        MpcError::DimensionMismatch { what: "r_k", .. }
    ));
}

#[test]
fn numerically_singular_h_is_reported() {
    // Two identical input columns and R = 1e-300·I: H = BᵀQB + R is singular in f64.
    let a = DMatrix::identity(2, 2) * 0.9;
    let b = DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 0.0, 0.0]);
    let w = Weights::diagonal(&[1.0, 1.0], &[1e-300, 1e-300], &[1.0, 1.0]).expect("R ≻ 0");
    assert!(matches!(
        CondensedMpc::lti(&a, &b, &w, 3).unwrap_err(),
        MpcError::NotPositiveDefinite { what: "H", .. }
    ));
    // update_ltv into a singular H leaves the problem unusable until a good update.
    let good_b = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 1.0]);
    let good = vec![Stage::linear(a.clone(), good_b).expect("valid"); 3];
    let mut mpc = CondensedMpc::ltv(&good, &w).expect("valid");
    let bad = vec![Stage::linear(a, b).expect("valid"); 3];
    assert!(matches!(
        mpc.update_ltv(&bad).unwrap_err(),
        MpcError::NotPositiveDefinite { what: "H", .. }
    ));
    assert!(matches!(
        mpc.solve(&DVector::zeros(2), None).unwrap_err(),
        MpcError::NotPositiveDefinite { what: "H", .. }
    ));
    assert!(mpc.k_n().iter().all(|v| v.is_nan()));
    mpc.update_ltv(&good).expect("recovers");
    assert!(mpc.solve(&DVector::zeros(2), None).is_ok());
}

#[test]
fn lqr_feedback_loop_equals_mpc_with_dare_terminal_weight() {
    let (a, b) = lesson_ab();
    let w = dare_weights();
    let k_inf = solve_dare(&a, &b, &w.q, &w.r).expect("solvable").k;
    let mut mpc = CondensedMpc::lti(&a, &b, &w, 20).expect("valid");
    let mut lqr = LinearFeedback::new(k_inf).expect("valid");
    let zero = ConstantReference::zeros(2).expect("small size");
    let mut rh = RecedingHorizonLoop::with_dims(2, 1, 20).expect("small sizes");
    let mut p1 = LinearPlant::new(a.clone(), b.clone(), x0()).expect("valid");
    let mut p2 = LinearPlant::new(a, b, x0()).expect("valid");
    let c1 = rh.run(&mut p1, &mut mpc, &zero, 50, |_| {}).expect("runs");
    let c2 = rh.run(&mut p2, &mut lqr, &zero, 50, |_| {}).expect("runs");
    // K_N − K_∞ is roundoff (cond(H) = 6.7) on inputs up to 4.7: measured 3.6e-15.
    for (k, (u1, u2)) in c1.inputs.iter().zip(&c2.inputs).enumerate() {
        assert!((u1 - u2).amax() < 1e-14, "step {k}: {u1} vs {u2}");
    }
}

#[test]
fn loop_errors_are_typed() {
    let (a, b) = lesson_ab();
    let mut mpc = CondensedMpc::lti(&a, &b, &lesson_weights(), 5).expect("valid");
    let mut plant = LinearPlant::new(a.clone(), b.clone(), x0()).expect("valid");
    let mut rh = RecedingHorizonLoop::new();
    let err = rh
        .run(
            &mut plant,
            &mut mpc,
            &ConstantReference::zeros(3).expect("small size"),
            3,
            |_| {},
        )
        .unwrap_err();
    assert!(matches!(
        err,
        LoopError::DimensionMismatch {
            what: "reference",
            expected: 2,
            got: 3
        }
    ));
    // A controller producing NaN is stopped before the plant sees it.
    let mut nan_gain =
        LinearFeedback::new(DMatrix::from_row_slice(1, 2, &[1e308, 1e308])).expect("finite");
    let mut big =
        LinearPlant::new(a.clone(), b.clone(), DVector::from_vec(vec![1e10, 1e10])).expect("valid");
    let err = rh
        .run(
            &mut big,
            &mut nan_gain,
            &ConstantReference::zeros(2).expect("small size"),
            3,
            |_| {},
        )
        .unwrap_err();
    assert!(matches!(
        err,
        LoopError::NonFinite {
            what: "input",
            step: 0
        }
    ));
    assert_eq!(big.state()[0], 1e10);
    // Wrong-sized feedback gain.
    let mut bad = LinearFeedback::new(DMatrix::zeros(1, 3)).expect("finite");
    let err = rh
        .run(
            &mut plant,
            &mut bad,
            &ConstantReference::zeros(2).expect("small size"),
            1,
            |_| {},
        )
        .unwrap_err();
    assert!(matches!(
        err,
        LoopError::DimensionMismatch { what: "state", .. }
    ));
    // MPC errors pass through.
    let mut mpc1 = CondensedMpc::lti(
        &a,
        &DMatrix::from_row_slice(2, 1, &[0.0, 1.0]),
        &lesson_weights(),
        5,
    )
    .expect("valid");
    let mut plant3 = LinearPlant::new(a, b, x0()).expect("valid");
    let nan_ref = crate::FnReference(|k: usize, r: &mut DVector<f64>| {
        r.fill(if k > 2 { f64::NAN } else { 0.0 })
    });
    let err = rh
        .run(&mut plant3, &mut mpc1, &nan_ref, 3, |_| {})
        .unwrap_err();
    assert!(matches!(
        err,
        LoopError::NonFinite {
            what: "reference",
            step: 0
        }
    ));
    let e: LoopError = MpcError::ZeroHorizon.into();
    assert!(matches!(e, LoopError::Mpc(MpcError::ZeroHorizon)));
    let e = LoopError::plant("encoder lost");
    assert!(matches!(&e, LoopError::Plant(inner) if inner.to_string() == "encoder lost"));
    assert_eq!(e.to_string(), "plant: encoder lost");
}

#[test]
fn sampled_reference_holds_its_last_sample() {
    let s = crate::SampledReference::new(vec![
        DVector::from_vec(vec![1.0, 0.0]),
        DVector::from_vec(vec![2.0, 0.0]),
    ])
    .expect("valid");
    use crate::ReferenceSource;
    let mut window = vec![DVector::zeros(2); 3];
    s.fill(0, &mut window);
    assert_eq!(window[0][0], 2.0);
    assert_eq!(window[2][0], 2.0);
    let mut r = DVector::zeros(2);
    s.at(0, &mut r);
    assert_eq!(r[0], 1.0);
    assert_eq!(
        crate::SampledReference::new(vec![]).unwrap_err(),
        MpcError::EmptyDimension {
            what: "reference samples"
        }
    );
    assert_eq!(
        crate::SampledReference::new(vec![DVector::zeros(2), DVector::zeros(1)]).unwrap_err(),
        MpcError::DimensionMismatch {
            what: "reference sample",
            expected: (2, 1),
            got: (1, 1)
        }
    );
    let mut nan = DVector::zeros(2);
    nan[1] = f64::NAN;
    assert_eq!(
        crate::SampledReference::new(vec![DVector::zeros(2), nan]).unwrap_err(),
        MpcError::NonFinite {
            what: "reference sample"
        }
    );
}

/// Backward Riccati recursion from `P_N = P`: returns (K_0, P_0).
fn riccati_recursion(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    w: &Weights,
    n: usize,
) -> (DMatrix<f64>, DMatrix<f64>) {
    let mut p = w.p.clone();
    let mut k = DMatrix::zeros(b.ncols(), a.nrows());
    for _ in 0..n {
        let s = &w.r + b.transpose() * &p * b;
        k = -s.try_inverse().expect("R + BᵀPB is PD") * b.transpose() * &p * a;
        p = &w.q + a.transpose() * &p * a + a.transpose() * &p * b * &k;
    }
    (k, p)
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig {
        cases: 48,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed),
        failure_persistence: None,
        ..proptest::prelude::ProptestConfig::default()
    })]

    /// Dynamic programming and the condensed form give the same first gain and value.
    #[test]
    fn riccati_recursion_equals_condensed(seed in 0u64..u64::MAX, n in 1usize..16, nx in 1usize..5, nu in 1usize..4) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let a = random_matrix(&mut rng, nx, nx, 1.2 / (nx as f64).sqrt());
        let b = random_matrix(&mut rng, nx, nu, 1.0);
        let c = random_matrix(&mut rng, nx, nx, 1.0);
        let w = Weights::new(
            c.transpose() * &c,
            DMatrix::identity(nu, nu) * rng.random_range(0.1..1.0),
            DMatrix::identity(nx, nx) * rng.random_range(0.0..3.0),
        ).expect("valid");
        let mpc = CondensedMpc::lti(&a, &b, &w, n).expect("valid");
        let (k0, p0) = riccati_recursion(&a, &b, &w, n);
        // Both are backward stable: the gap is ≲ eps·cond(H) (cond(H) ≤ 603 in these
        // cases); measured ≤ 0.31 eps·cond(H) for K and ≤ 0.60 eps·cond(H) for V.
        let k_n = mpc.k_n();
        let tol = EPS * (1.0 + cond_spd(mpc.h()));
        let ek = (&k_n - &k0).amax() / (1.0 + k0.amax());
        proptest::prop_assert!(ek <= tol, "{} vs {}: {:e}", k_n, k0, ek);
        let x = random_vector(&mut rng, nx);
        let v = mpc.value(&x, None, None).expect("valid");
        let xpx = (x.transpose() * &p0 * &x)[0];
        let ev = (v - xpx).abs() / (1.0 + xpx.abs());
        proptest::prop_assert!(ev <= 2.0 * tol, "{} vs {}: {:e}", v, xpx, ev);
    }
}
