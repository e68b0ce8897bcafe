//! The Riccati recursion solves the condensed problem: same `U*`, same first gain, and for
//! an LTI model with the DARE terminal weight the LQR gain at every stage.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use recede_mpc::nalgebra::{DMatrix, DVector};
use recede_mpc::{
    CondensedMpc, ConstantReference, LinearPlant, RecedingHorizonLoop, RiccatiMpc, Stage, Weights,
};

fn random_matrix(rng: &mut ChaCha8Rng, r: usize, c: usize, scale: f64) -> DMatrix<f64> {
    DMatrix::from_fn(r, c, |_, _| scale * rng.random_range(-1.0..1.0))
}

fn random_vector(rng: &mut ChaCha8Rng, n: usize, scale: f64) -> DVector<f64> {
    DVector::from_fn(n, |_, _| scale * rng.random_range(-1.0..1.0))
}

/// Stages with spectral radius near 1 (`I + E`, `‖E‖ ≲ 0.2`) and affine terms, so that long
/// horizons stay well conditioned.
fn random_stages(rng: &mut ChaCha8Rng, nx: usize, nu: usize, n: usize) -> Vec<Stage> {
    (0..n)
        .map(|_| {
            let a = DMatrix::identity(nx, nx) * 0.97
                + random_matrix(rng, nx, nx, 0.2 / (nx as f64).sqrt());
            Stage::new(
                a,
                random_matrix(rng, nx, nu, 0.5),
                random_vector(rng, nx, 0.05),
            )
            .expect("valid stage")
        })
        .collect()
}

/// Panda-like stages: ZOH (Ts = 5 ms) of `ẋ = [[0, I], [K_k, D_k]] x + [[0], [M⁻¹]] u + c_k`.
fn arm_stages(rng: &mut ChaCha8Rng, n: usize) -> Vec<Stage> {
    let nq = 7;
    let l = random_matrix(rng, nq, nq, 1.0);
    let m_inv = &l * l.transpose() * 20.0 + DMatrix::identity(nq, nq);
    (0..n)
        .map(|_| {
            let mut ac = DMatrix::zeros(2 * nq, 2 * nq);
            ac.view_mut((0, nq), (nq, nq)).fill_with_identity();
            ac.view_mut((nq, 0), (nq, nq))
                .copy_from(&random_matrix(rng, nq, nq, 50.0));
            ac.view_mut((nq, nq), (nq, nq))
                .copy_from(&random_matrix(rng, nq, nq, 5.0));
            let mut bc = DMatrix::zeros(2 * nq, nq);
            bc.view_mut((nq, 0), (nq, nq)).copy_from(&m_inv);
            let c = random_vector(rng, 2 * nq, 0.5);
            let z = recede_zoh::discretize_affine(&ac, &bc, &c, 0.005).expect("finite");
            Stage::new(z.a, z.b, z.d).expect("valid stage")
        })
        .collect()
}

/// Diagonal Q, dense P and R (all three paths of the condensed build are then used).
fn random_weights(rng: &mut ChaCha8Rng, nx: usize, nu: usize) -> Weights {
    let q = DMatrix::from_diagonal(&DVector::from_fn(nx, |_, _| rng.random_range(0.5..5.0)));
    let cp = random_matrix(rng, nx, nx, 1.0);
    let cr = random_matrix(rng, nu, nu, 0.5);
    Weights::new(
        q,
        &cr * cr.transpose() + DMatrix::identity(nu, nu) * 0.2,
        &cp * cp.transpose() + DMatrix::identity(nx, nx),
    )
    .expect("valid weights")
}

fn rel_err(a: &DVector<f64>, b: &DVector<f64>) -> f64 {
    (a - b).amax() / b.amax().max(f64::MIN_POSITIVE)
}

/// How far two backward-stable solutions of the same problem may lie apart: the condensed
/// solve's forward error is ≲ eps·cond(H) (cond(H) = 1.1 … 5.3e5 below). Measured over
/// these cases: ≤ 0.92 eps·(1 + cond(H)) for `U*`, ≤ 0.38 for `K_0`, ≤ 0.55 for
/// `u_i − (K_i x_i + k_i)`, ≤ 0.45 in the proptest.
fn agree(condensed: &CondensedMpc) -> f64 {
    let eig = condensed.h().clone().symmetric_eigen().eigenvalues;
    3.0 * f64::EPSILON * (1.0 + eig.max() / eig.min())
}

/// Solves one problem both ways (with and without reference) and compares `U*`, the
/// first move, the first gain and the meaning of the gains along the prediction.
fn check_agreement(stages: &[Stage], w: &Weights, rng: &mut ChaCha8Rng, case: &str) {
    let (n, nx, nu) = (stages.len(), stages[0].nx(), stages[0].nu());
    let condensed = CondensedMpc::ltv(stages, w).expect("valid");
    let tol = agree(&condensed);
    let mut riccati = RiccatiMpc::new(nx, nu, n, w).expect("valid");
    // The update overwrites a factorization of other stages (the tracker's path).
    riccati
        .update(&random_stages(rng, nx, nu, n))
        .expect("valid");
    riccati.update(stages).expect("valid");
    let x = random_vector(rng, nx, 1.0);
    let reference: Vec<DVector<f64>> = (0..n).map(|_| random_vector(rng, nx, 1.0)).collect();
    let mut u = DVector::zeros(n * nu);
    let mut u0 = DVector::zeros(nu);
    // Reference, then none: the feedforward must follow the argument, not the history.
    for r in [Some(reference.as_slice()), None, Some(reference.as_slice())] {
        let expected = condensed.solve(&x, r).expect("valid");
        riccati.solve_into(&x, r, &mut u).expect("valid");
        let err = rel_err(&u, &expected);
        assert!(
            err < tol,
            "{case} reference={}: U* differs by {err:e}",
            r.is_some()
        );
        riccati.first_move_into(&x, r, &mut u0).expect("valid");
        assert_eq!(u0, u.rows(0, nu), "{case}: first move");

        // u_i = K_i x_i + k_i along the predicted trajectory.
        let mut xi = x.clone();
        for (i, st) in stages.iter().enumerate() {
            let ui = u.rows(i * nu, nu).into_owned();
            let fb = &riccati.gains()[i] * &xi + &riccati.feedforward()[i];
            assert!(
                (&fb - &ui).amax() <= tol * (1.0 + ui.amax()),
                "{case}: u_{i} != K_{i} x_{i} + k_{i}"
            );
            xi = &st.a * &xi + &st.b * &ui + &st.d;
        }
    }
    let k_n = condensed.k_n();
    let k0 = &riccati.gains()[0];
    let err = (k0 - &k_n).amax() / k_n.amax();
    assert!(err < tol, "{case}: K_0 differs from K_N by {err:e}");
}

#[test]
fn riccati_equals_condensed_on_random_ltv_problems() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x71cc);
    for &(nx, nu) in &[(1, 1), (2, 1), (4, 2), (5, 3), (3, 4)] {
        for n in [1, 2, 3, 10] {
            let stages = random_stages(&mut rng, nx, nu, n);
            let w = random_weights(&mut rng, nx, nu);
            check_agreement(&stages, &w, &mut rng, &format!("nx={nx} nu={nu} N={n}"));
        }
    }
}

#[test]
fn riccati_equals_condensed_at_panda_size() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x9a14);
    for n in [1, 2, 10, 50] {
        let stages = random_stages(&mut rng, 14, 7, n);
        let w = random_weights(&mut rng, 14, 7);
        check_agreement(&stages, &w, &mut rng, &format!("random 14×7 N={n}"));
        let stages = arm_stages(&mut rng, n);
        // The tracker's weights: stiff on positions, light on torques, DARE-like dense P.
        let q: Vec<f64> = (0..14).map(|i| if i < 7 { 1e3 } else { 1.0 }).collect();
        let cp = random_matrix(&mut rng, 14, 14, 1.0);
        let w = Weights::new(
            DMatrix::from_diagonal(&DVector::from_vec(q.clone())),
            DMatrix::identity(7, 7) * 1e-2,
            DMatrix::from_diagonal(&DVector::from_vec(q)) + &cp * cp.transpose(),
        )
        .expect("valid");
        check_agreement(&stages, &w, &mut rng, &format!("arm 14×7 N={n}"));
    }
}

/// `K_∞` of the lesson's joint (Q = diag(10, 1), R = 0.1): a 60-digit Riccati iteration
/// (Python `decimal`) rounded to f64; SciPy's `solve_discrete_are` agrees to 1.2e-15.
const K_INF_LESSON: [f64; 2] = [-9.46709367215527, -5.281739638040366];

#[test]
fn lti_with_dare_terminal_weight_gives_k_inf_at_every_stage() {
    // The lesson's joint against the literal: measured 5.6e-16 relative at every stage.
    let ts = 0.02;
    let a = DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0]);
    let b = DMatrix::from_row_slice(2, 1, &[0.5 * ts * ts, ts]);
    let (q, r) = (
        DMatrix::from_diagonal(&DVector::from_vec(vec![10.0, 1.0])),
        DMatrix::from_element(1, 1, 0.1),
    );
    let w = Weights::dare_terminal(&a, &b, q, r).expect("stabilizable");
    let k_inf = DMatrix::from_row_slice(1, 2, &K_INF_LESSON);
    for n in [1, 20, 100] {
        let mpc = RiccatiMpc::lti(&a, &b, &w, n).expect("valid");
        for (i, k) in mpc.gains().iter().enumerate() {
            let err = (k - &k_inf).amax() / k_inf.amax();
            assert!(err < 1.7e-15, "N={n}: K_{i} differs from K_∞ by {err:e}");
        }
    }

    let mut rng = ChaCha8Rng::seed_from_u64(31);
    // Per case: 3× the largest measured |K_i − K_∞| / max|K_∞| (1.2e-15, 9.1e-16, 4.2e-15).
    for &(nx, nu, n, tol) in &[
        (2, 1, 20, 3.6e-15),
        (6, 2, 15, 2.7e-15),
        (14, 7, 30, 1.3e-14),
    ] {
        let a = random_matrix(&mut rng, nx, nx, 1.3 / (nx as f64).sqrt());
        let b = random_matrix(&mut rng, nx, nu, 1.0);
        let q = DMatrix::identity(nx, nx);
        let r = DMatrix::identity(nu, nu) * 0.5;
        let w = Weights::dare_terminal(&a, &b, q.clone(), r.clone()).expect("stabilizable");
        // P = w.p solves the DARE (checked here by its definition, to the ~n·eps that
        // evaluating it leaves; measured ≤ 0.16 n·eps), K_∞ = K(P) formed here.
        let p = &w.p;
        let s_inv = (&r + b.transpose() * p * &b)
            .try_inverse()
            .expect("R + BᵀPB ≻ 0");
        let bpa = b.transpose() * p * &a;
        let res = &q + a.transpose() * p * &a - bpa.transpose() * &s_inv * &bpa - p;
        assert!(res.norm() <= 4.0 * nx as f64 * f64::EPSILON * p.norm());
        let k_inf = -&s_inv * &bpa;
        let mpc = RiccatiMpc::lti(&a, &b, &w, n).expect("valid");
        // P_i = P for every i, so K_i = K_∞.
        for (i, k) in mpc.gains().iter().enumerate() {
            let err = (k - &k_inf).amax() / k_inf.amax();
            assert!(
                err < tol,
                "nx={nx} N={n}: K_{i} differs from K_∞ by {err:e}"
            );
        }
    }
}

#[test]
fn receding_horizon_loop_with_riccati_equals_condensed() {
    // The lesson's joint tracking a constant reference: same closed loop step by step.
    let ts = 0.02;
    let a = DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0]);
    let b = DMatrix::from_row_slice(2, 1, &[0.5 * ts * ts, ts]);
    let w = Weights::diagonal(&[10.0, 1.0], &[0.1], &[10.0, 1.0]).expect("valid");
    let reference = ConstantReference(DVector::from_vec(vec![0.2, 0.0]));
    let x0 = DVector::from_vec(vec![0.5, 0.0]);
    let run = |controller: &mut dyn recede_mpc::Controller| {
        let mut plant = LinearPlant::new(a.clone(), b.clone(), x0.clone()).expect("valid");
        RecedingHorizonLoop::with_dims(2, 1, 20)
            .expect("small sizes")
            .run(&mut plant, controller, &reference, 50, |_| {})
            .expect("loop runs")
    };
    let mut condensed = CondensedMpc::lti(&a, &b, &w, 20).expect("valid");
    let mut riccati = RiccatiMpc::lti(&a, &b, &w, 20).expect("valid");
    let (c, r) = (run(&mut condensed), run(&mut riccati));
    // Roundoff only: measured 7.8e-16 on inputs up to 3, 5.6e-17 (2 ulps) on the final
    // position 0.2.
    for (k, (uc, ur)) in c.inputs.iter().zip(&r.inputs).enumerate() {
        assert!((uc - ur).amax() < 2.5e-15, "step {k}: {uc} vs {ur}");
    }
    assert!((&c.final_state - &r.final_state).amax() < 2e-16);
    // The loop did move the joint: the position error 0.3 drops below 0.1 within 1 s.
    assert!((r.final_state[0] - 0.2).abs() < 0.1, "{}", r.final_state);
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig {
        cases: 64,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x71cc),
        failure_persistence: None,
        ..proptest::prelude::ProptestConfig::default()
    })]

    /// Dynamic programming and condensing give the same optimal sequence.
    #[test]
    fn riccati_is_condensed(seed in 0u64..u64::MAX, n in 1usize..12, nx in 1usize..6, nu in 1usize..5) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let stages = random_stages(&mut rng, nx, nu, n);
        let w = random_weights(&mut rng, nx, nu);
        let x = random_vector(&mut rng, nx, 1.0);
        let reference: Vec<DVector<f64>> = (0..n).map(|_| random_vector(&mut rng, nx, 1.0)).collect();
        let condensed = CondensedMpc::ltv(&stages, &w).expect("valid");
        let expected = condensed.solve(&x, Some(&reference)).expect("valid");
        let mut riccati = RiccatiMpc::ltv(&stages, &w).expect("valid");
        let mut u = DVector::zeros(n * nu);
        riccati.solve_into(&x, Some(&reference), &mut u).expect("valid");
        let err = rel_err(&u, &expected);
        proptest::prop_assert!(err < agree(&condensed), "U* differs by {:e}", err);
    }
}
