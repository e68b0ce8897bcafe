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

#[test]
fn lesson_base_case_k_n() {
    let (a, b) = lesson_ab();
    let mpc = CondensedMpc::lti(&a, &b, &lesson_weights(), 20).expect("valid");
    let k_n = mpc.k_n();
    assert_eq!(k_n.shape(), (1, 2));
    // The lesson's value is printed to 16 digits; H is well conditioned (cond ~ 10).
    assert!((k_n[(0, 0)] - K_N_LESSON[0]).abs() < 1e-12, "{k_n}");
    assert!((k_n[(0, 1)] - K_N_LESSON[1]).abs() < 1e-12, "{k_n}");
    assert_eq!((mpc.horizon(), mpc.nx(), mpc.nu()), (20, 2, 1));
    assert_eq!(mpc.h().shape(), (20, 20));
    assert_eq!(mpc.f().shape(), (20, 2));
    assert_eq!(mpc.q_bar().shape(), (40, 40));
    assert_eq!(mpc.q_bar()[(38, 38)], 10.0);
    assert_eq!(mpc.r_bar()[(19, 19)], 0.1);
}

/// The lesson's Python listing, transcribed: matrix powers, dense Q_bar, explicit H⁻¹.
fn lesson_listing_trajectory() -> Vec<(f64, f64, f64, f64)> {
    let (a, b) = lesson_ab();
    let (n, nx, nu) = (20, 2, 1);
    let q = DMatrix::from_diagonal(&DVector::from_vec(vec![10.0, 1.0]));
    let r = DMatrix::from_element(1, 1, 0.1);
    let p = q.clone();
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
        let w = if i == n - 1 { &p } else { &q };
        q_bar.view_mut((i * nx, i * nx), (nx, nx)).copy_from(w);
    }
    let r_bar = DMatrix::from_diagonal_element(n * nu, n * nu, r[(0, 0)]);
    let h = b_bar.transpose() * &q_bar * &b_bar + r_bar;
    let f = b_bar.transpose() * &q_bar * &a_bar;
    let h_inv = h.try_inverse().expect("H is PD");
    let mut x = x0();
    let steps = (1.0 / TS) as usize;
    let mut traj = Vec::new();
    for k in 0..steps {
        let u = -(&h_inv * (&f * &x))[0];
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
            &ConstantReference::zeros(2),
            50,
            |rec| {
                observed.push((rec.k as f64 * TS, rec.x[0], rec.x[1], rec.u[0]));
            },
        )
        .expect("loop runs");
    assert_eq!(observed.len(), 50);
    for (k, (got, want)) in observed.iter().zip(&expected).enumerate() {
        // Cholesky vs explicit inverse: roundoff of order 1e-15 on O(1) values.
        for (g, w) in [(got.1, want.1), (got.2, want.2), (got.3, want.3)] {
            assert!((g - w).abs() < 1e-12, "step {k}: {got:?} vs {want:?}");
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

#[test]
fn dare_terminal_weight_gives_k_n_equal_k_inf_for_every_horizon() {
    let (a, b) = lesson_ab();
    let w = dare_weights();
    let k_inf = solve_dare(&a, &b, &w.q, &w.r).expect("solvable").k;
    for n in [1, 2, 5, 20, 100] {
        let k_n = CondensedMpc::lti(&a, &b, &w, n).expect("valid").k_n();
        let err = (&k_n - &k_inf).amax();
        assert!(err < 1e-8, "N = {n}: |K_N − K_∞| = {err}");
    }
}

#[test]
fn terminal_q_gain_approaches_lqr_as_horizon_grows() {
    let (a, b) = lesson_ab();
    let w = lesson_weights();
    let k_inf = solve_dare(&a, &b, &w.q, &w.r).expect("solvable").k;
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
    assert!(errs[0] > 1.0, "N = 1 should be far from LQR: {errs:?}");
    assert!(errs[7] < 1e-6, "N = 200 should reach LQR: {errs:?}");
}

#[test]
fn lyapunov_decrease_holds_with_dare_terminal_weight() {
    let (a, b) = lesson_ab();
    let w = dare_weights();
    let mut mpc = CondensedMpc::lti(&a, &b, &w, 20).expect("valid");
    let mut plant = LinearPlant::new(a, b, x0()).expect("valid");
    let cl = RecedingHorizonLoop::new()
        .run(
            &mut plant,
            &mut mpc,
            &ConstantReference::zeros(2),
            50,
            |_| {},
        )
        .expect("loop runs");
    let states = cl.states_with_final();
    let v0 = mpc.value(&states[0], None, None).expect("valid");
    // With P = DARE, V_N(x) = xᵀPx and the decrease is an equality: only roundoff remains.
    let tol = 1e-9 * v0;
    let check = check_lyapunov_decrease(&mpc, &w, &states, &cl.inputs, tol).expect("valid");
    assert_eq!(check.per_step.len(), 50);
    assert!(check.holds, "worst margin {}", check.worst_margin);
    assert!(check.worst_margin.abs() < tol);
    // V_N(x) = xᵀ P x.
    let xpx = (states[3].transpose() * &w.p * &states[3])[0];
    let v3 = mpc.value(&states[3], None, None).expect("valid");
    assert!((v3 - xpx).abs() < 1e-12 * xpx);
    // A loop that does nothing violates the decrease (the check can fail).
    let idle: Vec<DVector<f64>> = vec![x0(); 5];
    let zeros = vec![DVector::zeros(1); 4];
    let bad = check_lyapunov_decrease(&mpc, &w, &idle, &zeros, tol).expect("valid");
    assert!(!bad.holds);
    assert!((bad.worst_margin - 10.0 * 0.25).abs() < 1e-9);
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
    let h_inv = mpc.h().clone().try_inverse().expect("PD");
    for _ in 0..10 {
        let (x1, x2) = (random_vector(&mut rng, 2), random_vector(&mut rng, 2));
        let (al, be) = (rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0));
        let u1 = mpc.solve(&x1, None).expect("valid");
        let u2 = mpc.solve(&x2, None).expect("valid");
        let u12 = mpc.solve(&(&x1 * al + &x2 * be), None).expect("valid");
        let scale = u1.amax().max(u2.amax()) * (al.abs() + be.abs());
        assert!((&u12 - (&u1 * al + &u2 * be)).amax() <= 1e-13 * scale);
        let explicit = -(&h_inv * (mpc.f() * &x1));
        assert!((&u1 - &explicit).amax() <= 1e-12 * u1.amax());
        // K_N x = first move.
        let first = mpc.first_move(&x1, None).expect("valid");
        assert!((first[0] - (mpc.k_n() * &x1)[0]).abs() <= 1e-13 * u1.amax());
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
    assert!((&k_1 - &expected).amax() <= 1e-12 * expected.amax());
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
    assert!((v - j_star).abs() <= 1e-10 * j_star.abs());
    // Central differences are exact on a quadratic up to roundoff ~eps·J/h.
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
    let tol = 1e-6 * (1.0 + j_star.abs());
    assert!(g.amax() < tol, "|∇J| = {} at U*", g.amax());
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
    // Closed-loop decay ~e^{−1.8 t}: 20 s brings the error from 1 to far below 1e-9.
    let cl = RecedingHorizonLoop::new()
        .run(&mut plant, &mut mpc, &reference, 1000, |_| {})
        .expect("loop runs");
    let err = (cl.final_state[0] - q_target).abs();
    assert!(err < 1e-9, "|q − q_target| = {err}");
    assert!(cl.final_state[1].abs() < 1e-9);
    assert!(cl.inputs[999][0].abs() < 1e-8);
    // Regulating to zero instead leaves the target: the reference is what drives it.
    assert!((cl.states[0][0] - q_target).abs() > 1.0);
}

#[test]
fn affine_prediction_with_reference_matches_shifted_problem() {
    // x_{k+1} = A x + B u + d with d = (I − A) x_e − B u_e makes x_e an equilibrium
    // under u_e; reference r = x_e: U* must be u_e in every block.
    let (a, b) = lesson_ab();
    let x_e = DVector::from_vec(vec![0.4, 0.0]);
    let u_e = DVector::from_vec(vec![0.7]);
    let d = (DMatrix::identity(2, 2) - &a) * &x_e - &b * &u_e;
    let stage = Stage::new(a, b, d).expect("valid");
    let n = 10;
    let mpc = CondensedMpc::ltv(&vec![stage; n], &lesson_weights()).expect("valid");
    let reference = vec![x_e.clone(); n];
    let u = mpc.solve(&x_e, Some(&reference)).expect("valid");
    // u = u_e is NOT optimal (R penalizes u, not u − u_e): the optimum trades effort.
    assert!((u[0] - u_e[0]).abs() > 1e-3);
    // With d = 0 and a zero reference, the affine and the LTI paths agree.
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
    assert!((&u1 - &u2).amax() < 1e-13);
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
    let zero = ConstantReference::zeros(2);
    let mut rh = RecedingHorizonLoop::with_dims(2, 1, 20);
    let mut p1 = LinearPlant::new(a.clone(), b.clone(), x0()).expect("valid");
    let mut p2 = LinearPlant::new(a, b, x0()).expect("valid");
    let c1 = rh.run(&mut p1, &mut mpc, &zero, 50, |_| {}).expect("runs");
    let c2 = rh.run(&mut p2, &mut lqr, &zero, 50, |_| {}).expect("runs");
    for (u1, u2) in c1.inputs.iter().zip(&c2.inputs) {
        assert!((u1 - u2).amax() < 1e-9);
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
            &ConstantReference::zeros(3),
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
            &ConstantReference::zeros(2),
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
            &ConstantReference::zeros(2),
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
    assert!(LoopError::plant("encoder lost")
        .to_string()
        .contains("encoder lost"));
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
    assert!(crate::SampledReference::new(vec![]).is_err());
    assert!(crate::SampledReference::new(vec![DVector::zeros(2), DVector::zeros(1)]).is_err());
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
        // Both are backward stable; H's condition number (≤ ~1e4 here) bounds the gap.
        let k_n = mpc.k_n();
        proptest::prop_assert!((&k_n - &k0).amax() <= 1e-9 * (1.0 + k0.amax()), "{} vs {}", k_n, k0);
        let x = random_vector(&mut rng, nx);
        let v = mpc.value(&x, None, None).expect("valid");
        let xpx = (x.transpose() * &p0 * &x)[0];
        proptest::prop_assert!((v - xpx).abs() <= 1e-9 * (1.0 + xpx.abs()), "{} vs {}", v, xpx);
    }
}
