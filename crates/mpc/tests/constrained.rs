//! Constrained MPC (QP by Clarabel, condensed and sparse, and by the Riccati interior
//! point): agreement with the unconstrained solution, optimality with active input limits,
//! soft state limits, rate limits, statuses, fallback, bad input, and agreement of the
//! solvers at Panda size.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use recede_mpc::nalgebra::{DMatrix, DVector};
use recede_mpc::{
    CondensedMpc, ConstrainedMpc, ConstraintSet, Fallback, MpcError, QpFormulation, QpSettings,
    QpSolver, QpStatus, Stage, StateIndex, StepOutcome, Weights,
};

const TS: f64 = 0.02;

fn lesson_model() -> (DMatrix<f64>, DMatrix<f64>, Weights) {
    let a = DMatrix::from_row_slice(2, 2, &[1.0, TS, 0.0, 1.0]);
    let b = DMatrix::from_row_slice(2, 1, &[0.5 * TS * TS, TS]);
    let w = Weights::diagonal(&[10.0, 1.0], &[0.1], &[10.0, 1.0]).expect("valid weights");
    (a, b, w)
}

fn lesson_qp(settings: QpSettings) -> ConstrainedMpc {
    let (a, b, w) = lesson_model();
    ConstrainedMpc::lti(&a, &b, &w, 20, settings).expect("valid problem")
}

/// A solver and the form Clarabel is given.
type Form = (QpSolver, QpFormulation);
/// Clarabel on the condensed QP.
const CONDENSED: Form = (QpSolver::Clarabel, QpFormulation::Condensed);
/// Clarabel on the sparse QP.
const SPARSE: Form = (QpSolver::Clarabel, QpFormulation::Sparse);
/// The Riccati interior point (on the stages; Clarabel gets the sparse QP).
const RICCATI: Form = (QpSolver::InteriorPoint, QpFormulation::Sparse);

fn settings((solver, formulation): Form) -> QpSettings {
    QpSettings {
        solver,
        formulation,
        ..QpSettings::default()
    }
}

fn v(x: &[f64]) -> DVector<f64> {
    DVector::from_column_slice(x)
}

fn rel_err(a: &DVector<f64>, b: &DVector<f64>) -> f64 {
    (a - b).norm() / b.norm().max(1e-300)
}

const EPS: f64 = f64::EPSILON;

/// Boxes far from the solution: every row exists, none is active.
fn wide(nx: usize, nu: usize, width: f64) -> ConstraintSet {
    ConstraintSet::none()
        .with_input_box(
            DVector::from_element(nu, -width),
            DVector::from_element(nu, width),
        )
        .with_state_box(
            DVector::from_element(nx, -width),
            DVector::from_element(nx, width),
        )
        .with_rate_limit(
            DVector::from_element(nu, 2.0 * width),
            Some(DVector::zeros(nu)),
        )
}

fn random_stages(rng: &mut ChaCha8Rng, nx: usize, nu: usize, n: usize) -> Vec<Stage> {
    let base = DMatrix::from_fn(nx, nx, |_, _| rng.random_range(-1.0..1.0));
    (0..n)
        .map(|_| {
            let a = DMatrix::identity(nx, nx)
                + &base * 0.05
                + DMatrix::from_fn(nx, nx, |_, _| 0.01 * rng.random_range(-1.0..1.0));
            let b = DMatrix::from_fn(nx, nu, |_, _| 0.1 * rng.random_range(-1.0..1.0));
            let d = DVector::from_fn(nx, |_, _| 0.01 * rng.random_range(-1.0..1.0));
            Stage::new(a, b, d).expect("valid stage")
        })
        .collect()
}

fn wide_boxes_reproduce_the_lesson_solution(form: Form) {
    let (a, b, w) = lesson_model();
    let mpc = CondensedMpc::lti(&a, &b, &w, 20).expect("valid");
    let mut qp = lesson_qp(settings(form));
    let x = v(&[0.5, 0.0]);
    let u_star = mpc.solve(&x, None).expect("valid");
    let sol = qp.solve(&x, None, &wide(2, 1, 1e3)).expect("valid");
    assert_eq!(sol.status, QpStatus::Solved);
    assert_eq!(sol.active_constraints, 0);
    // Far from every bound the barrier terms vanish to roundoff: measured 5.3e-15
    // (condensed) and 4.4e-15 (sparse; the rate limit sends the Riccati form there too).
    let err = rel_err(&sol.u, &u_star);
    assert!(err < 1.6e-14, "relative error {err:e}");
    // Measured 4.8e-16 and 2.3e-15.
    assert!(sol.slack_max < 7e-15, "slack {}", sol.slack_max);
    // objective + the i = 0 stage cost is V_N, up to ρ₁·Σs = 1e5·Σs (measured 4.0e-11 and
    // 1.2e-10 relative).
    let v_n = mpc.value(&x, None, None).expect("valid");
    let j0 = 10.0 * 0.25;
    assert!(
        (sol.objective + j0 - v_n).abs() < 3.6e-10 * v_n,
        "{} vs {v_n}",
        sol.objective + j0
    );
    // And the same with no constraint at all: Clarabel stops at its tolerances (measured
    // 7.1e-11 condensed, 2.5e-10 sparse); the interior point takes one exact Newton step
    // (measured 1.9e-16).
    let sol = qp.solve(&x, None, &ConstraintSet::none()).expect("valid");
    assert_eq!(sol.status, QpStatus::Solved);
    let tol = match form {
        RICCATI => 3.0 * EPS,
        _ => 7.5e-10,
    };
    assert!(
        rel_err(&sol.u, &u_star) < tol,
        "{:e}",
        rel_err(&sol.u, &u_star)
    );
}

#[test]
fn wide_boxes_reproduce_the_lesson_solution_condensed() {
    wide_boxes_reproduce_the_lesson_solution(CONDENSED);
}

#[test]
fn wide_boxes_reproduce_the_lesson_solution_sparse() {
    wide_boxes_reproduce_the_lesson_solution(SPARSE);
}

#[test]
fn wide_boxes_reproduce_the_lesson_solution_riccati() {
    wide_boxes_reproduce_the_lesson_solution(RICCATI);
}

fn wide_boxes_reproduce_a_random_ltv_problem_with_affine_terms(form: Form) {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let (nx, nu, n) = (14, 7, 20);
    let stages = random_stages(&mut rng, nx, nu, n);
    let w = Weights::diagonal(&[5.0; 14], &[0.2; 7], &[20.0; 14]).expect("valid");
    let mpc = CondensedMpc::ltv(&stages, &w).expect("valid");
    let mut qp = ConstrainedMpc::ltv(&stages, &w, settings(form)).expect("valid");
    let x = DVector::from_fn(nx, |_, _| rng.random_range(-1.0..1.0));
    let reference: Vec<DVector<f64>> = (0..n)
        .map(|_| DVector::from_fn(nx, |_, _| rng.random_range(-0.5..0.5)))
        .collect();
    let u_star = mpc.solve(&x, Some(&reference)).expect("valid");
    let width = 1e3 * u_star.amax().max(1.0);
    let sol = qp
        .solve(&x, Some(&reference), &wide(nx, nu, width))
        .expect("valid");
    assert_eq!(sol.status, QpStatus::Solved);
    assert_eq!(sol.active_constraints, 0);
    // Measured 5.2e-14 (condensed) and 4.0e-14 (sparse, where the rate limit sends the
    // Riccati form too).
    let err = rel_err(&sol.u, &u_star);
    assert!(err < 1.6e-13, "relative error {err:e}");
    // predicted is the model's forward simulation of U: measured 0 (condensed, the same
    // products) and 1.6e-15 (stage by stage).
    let x_pred = mpc.prediction().predict(&x, &sol.u).expect("valid");
    assert!((&x_pred - &sol.predicted).amax() < 5e-15 * (1.0 + x_pred.amax()));

    // The same model handed over as a condensed problem gives the same QP; the sparse form
    // has no use for it and says so.
    let mut qp2 = ConstrainedMpc::new(nx, nu, n, &w, settings(form)).expect("valid");
    if form != CONDENSED {
        assert!(matches!(
            qp2.update_from_condensed(&mpc).unwrap_err(),
            MpcError::Unsupported { .. }
        ));
        return;
    }
    qp2.update_from_condensed(&mpc)
        .expect("same sizes and weights");
    let sol2 = qp2
        .solve(&x, Some(&reference), &wide(nx, nu, width))
        .expect("valid");
    // Same data, same solver path: the same bits.
    assert_eq!(sol2.u, sol.u);
}

#[test]
fn wide_boxes_reproduce_a_random_ltv_problem_with_affine_terms_condensed() {
    wide_boxes_reproduce_a_random_ltv_problem_with_affine_terms(CONDENSED);
}

#[test]
fn wide_boxes_reproduce_a_random_ltv_problem_with_affine_terms_sparse() {
    wide_boxes_reproduce_a_random_ltv_problem_with_affine_terms(SPARSE);
}

#[test]
fn wide_boxes_reproduce_a_random_ltv_problem_with_affine_terms_riccati() {
    wide_boxes_reproduce_a_random_ltv_problem_with_affine_terms(RICCATI);
}

/// Accelerated projected gradient (FISTA) for min UᵀHU + 2gᵀU over a box: slow but
/// obviously correct.
fn box_qp_reference(h: &DMatrix<f64>, g: &DVector<f64>, lo: f64, hi: f64) -> DVector<f64> {
    let lipschitz = 2.0 * h.clone().symmetric_eigenvalues().max();
    let project = |u: DVector<f64>| u.map(|v| v.clamp(lo, hi));
    let mut u = DVector::zeros(g.len());
    let mut y = u.clone();
    let mut t = 1.0_f64;
    for _ in 0..200_000 {
        let grad = 2.0 * (h * &y + g);
        let u_next = project(&y - grad / lipschitz);
        let t_next = 0.5 * (1.0 + (1.0 + 4.0 * t * t).sqrt());
        y = &u_next + (&u_next - &u) * ((t - 1.0) / t_next);
        let step = (&u_next - &u).amax();
        u = u_next;
        t = t_next;
        if step < 1e-15 {
            break;
        }
    }
    u
}

fn active_input_box_solution_satisfies_kkt(form: Form) {
    let (a, b, w) = lesson_model();
    let mpc = CondensedMpc::lti(&a, &b, &w, 20).expect("valid");
    let mut qp = lesson_qp(settings(form));
    let x = v(&[0.5, 0.0]);
    let c = ConstraintSet::none().with_input_box(v(&[-1.0]), v(&[1.0]));
    let sol = qp.solve(&x, None, &c).expect("valid");
    assert_eq!(sol.status, QpStatus::Solved);
    // The projection onto the box makes the hard limits exact.
    assert!(sol.u.iter().all(|u| u.abs() <= 1.0), "{:?}", sol.u);
    // Unconstrained u_0 = K_N x_0 ≈ −2.6: the lower limit binds at least at stage 0; the
    // iterate stops at μ/z from it (measured 1.7e-12, 4.3e-13, 7.3e-12 for the condensed,
    // Riccati and sparse forms).
    assert!(sol.active_constraints >= 1);
    assert!((sol.u[0] + 1.0).abs() < 2.2e-11, "u_0 = {}", sol.u[0]);

    // KKT of min UᵀHU + 2gᵀU, −1 ≤ U ≤ 1: ∇ = 2(HU + g) vanishes on free entries, is
    // ≥ 0 at the lower bound and ≤ 0 at the upper bound.
    let g = mpc.f() * &x;
    let grad = 2.0 * (mpc.h() * &sol.u + &g);
    // An interior point stops at distance ≈ μ/z from a bound with multiplier z: for the
    // weakest binding entry here (z ≈ 2e-3) that is 1e-8 … 3.1e-7 depending on where the
    // formulation's iterate stops, hence `at` (the sign test is only weaker near a bound).
    // On the free entries the gradient is at most 5.4e-11 of its scale (sparse; 2.1e-11
    // condensed, 2.0e-12 Riccati).
    let tol = 1.6e-10 * grad.amax().max(g.amax());
    let at = 1e-6;
    for (i, (&u, &gi)) in sol.u.iter().zip(grad.iter()).enumerate() {
        if u <= -1.0 + at {
            assert!(gi >= -tol, "lower bound at {i} with gradient {gi}");
        } else if u >= 1.0 - at {
            assert!(gi <= tol, "upper bound at {i} with gradient {gi}");
        } else {
            assert!(gi.abs() <= tol, "free entry {i} with gradient {gi}");
        }
    }
    // Same minimizer as an independent projected-gradient solver: the gap is the entry
    // that stops μ/z from its bound (measured 3.3e-9 condensed, 1.0e-7 Riccati, 9.0e-8
    // sparse).
    let u_ref = box_qp_reference(mpc.h(), &g, -1.0, 1.0);
    let err = rel_err(&sol.u, &u_ref);
    assert!(err < 3e-7, "relative error vs projected gradient {err:e}");
    let cost = |u: &DVector<f64>| u.dot(&(mpc.h() * u)) + 2.0 * g.dot(u);
    let j = cost(&sol.u);
    // The reference's cost is lower by at most 2.0e-10 relative (measured).
    assert!(
        (cost(&u_ref) - j).abs() < 6e-10 * j.abs(),
        "{} vs {j}",
        cost(&u_ref)
    );
    // And no feasible perturbation of 1e-3 lowers the cost (the least increase measured:
    // 2.6e-6 relative).
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..200 {
        let d = DVector::from_fn(20, |_, _| rng.random_range(-1.0..1.0) * 1e-3);
        let u = (&sol.u + d).map(|v| v.clamp(-1.0, 1.0));
        assert!(cost(&u) > j, "{} < {j}", cost(&u));
    }
}

#[test]
fn active_input_box_solution_satisfies_kkt_condensed() {
    active_input_box_solution_satisfies_kkt(CONDENSED);
}

#[test]
fn active_input_box_solution_satisfies_kkt_sparse() {
    active_input_box_solution_satisfies_kkt(SPARSE);
}

#[test]
fn active_input_box_solution_satisfies_kkt_riccati() {
    active_input_box_solution_satisfies_kkt(RICCATI);
}

fn soft_state_box_is_always_feasible_and_reports_where_it_is_violated(form: Form) {
    let mut qp = lesson_qp(settings(form));
    // Position 1.2 outside |q| ≤ 1 with |u| ≤ 1: x_{k+1} cannot be back inside.
    let x = v(&[1.2, 0.0]);
    let c = ConstraintSet::none()
        .with_input_box(v(&[-1.0]), v(&[1.0]))
        .with_state_box(v(&[-1.0, f64::NEG_INFINITY]), v(&[1.0, f64::INFINITY]));
    let sol = qp.solve(&x, None, &c).expect("valid");
    assert_eq!(sol.status, QpStatus::Solved);
    assert_eq!(
        sol.slack_argmax,
        Some(StateIndex {
            stage: 0,
            component: 0
        })
    );
    // Full braking is optimal (ρ₁ dwarfs everything else): u_i = −1, so from rest
    // q_{i+1} = 1.2 − ½Ts²(i + 1)² and the slack at stage i is 0.2 − 2e-4·(i + 1)².
    // Measured: slacks to 2.8e-11, inputs to 8.3e-9 (condensed, sparse) and 2.5e-8
    // (Riccati; the last inputs move the slacks least).
    for i in 0..20 {
        let braked = 0.2 - 0.5 * TS * TS * ((i + 1) * (i + 1)) as f64;
        assert!(
            (sol.slack[2 * i] - braked).abs() < 8.5e-11,
            "stage {i}: slack {} vs {braked}",
            sol.slack[2 * i]
        );
        assert!((sol.u[i] + 1.0).abs() < 7.5e-8, "u_{i} = {}", sol.u[i]);
    }
    // The slack is exactly the violation of the predicted position (it is minimized):
    // measured 2.7e-11 (condensed, sparse) and 5.6e-12 (Riccati).
    for i in 0..20 {
        let q = sol.predicted[2 * i];
        let violation = (q - 1.0).max(0.0);
        assert!(
            (sol.slack[2 * i] - violation).abs() < 8e-11,
            "stage {i}: slack {} vs violation {violation}",
            sol.slack[2 * i]
        );
        assert_eq!(sol.slack[2 * i + 1], 0.0, "velocity has no box");
    }
    // Every stage's position is softened, no velocity.
    let softened = sol.softened(2, 1e-6);
    let positions: Vec<StateIndex> = (0..20)
        .map(|stage| StateIndex {
            stage,
            component: 0,
        })
        .collect();
    assert_eq!(softened, positions);
    assert!(sol.u.iter().all(|u| u.abs() <= 1.0));

    // A reachable box that binds: v ≥ −0.2 (the braked approach would go faster).
    let free = qp
        .solve(
            &v(&[0.5, 0.0]),
            None,
            &ConstraintSet::none().with_input_box(v(&[-1.0]), v(&[1.0])),
        )
        .expect("valid");
    assert!(free
        .predicted
        .iter()
        .skip(1)
        .step_by(2)
        .any(|&vel| vel < -0.2));
    let c = ConstraintSet::none()
        .with_input_box(v(&[-1.0]), v(&[1.0]))
        .with_state_box(
            v(&[f64::NEG_INFINITY, -0.2]),
            v(&[f64::INFINITY, f64::INFINITY]),
        );
    let sol = qp.solve(&v(&[0.5, 0.0]), None, &c).expect("valid");
    assert_eq!(sol.status, QpStatus::Solved);
    // Exact penalty: no slack (measured 5.4e-17, 2.5e-16, 2.1e-15 for the condensed,
    // Riccati and sparse forms), the box holds (every iterate measured inside it) and it
    // is active: the lowest velocity is −0.2 to 4.3e-11 (measured, sparse; 8.9e-13
    // condensed, 1.0e-13 Riccati).
    assert!(sol.slack_max < 6.4e-15, "slack {}", sol.slack_max);
    let lowest = sol
        .predicted
        .iter()
        .skip(1)
        .step_by(2)
        .fold(f64::INFINITY, |m, &vel| m.min(vel));
    assert!(
        (-0.2..-0.2 + 1.3e-10).contains(&lowest),
        "lowest velocity {lowest}"
    );
    assert!(sol.active_constraints > free.active_constraints);
    // Beyond the exactness threshold the solution does not depend on ρ₁.
    let (rho1, rho2) = qp.slack_weights();
    qp.set_settings(QpSettings {
        slack_linear_weight: Some(100.0 * rho1),
        slack_quadratic_weight: Some(rho2),
        ..settings(form)
    })
    .expect("valid");
    let sol100 = qp.solve(&v(&[0.5, 0.0]), None, &c).expect("valid");
    // Measured 6.3e-9 (condensed), 1.7e-12 (Riccati), 4.0e-8 (sparse).
    assert!(
        rel_err(&sol100.u, &sol.u) < 1.2e-7,
        "{:e}",
        rel_err(&sol100.u, &sol.u)
    );
}

#[test]
fn soft_state_box_is_always_feasible_and_reports_where_it_is_violated_condensed() {
    soft_state_box_is_always_feasible_and_reports_where_it_is_violated(CONDENSED);
}

#[test]
fn soft_state_box_is_always_feasible_and_reports_where_it_is_violated_sparse() {
    soft_state_box_is_always_feasible_and_reports_where_it_is_violated(SPARSE);
}

#[test]
fn soft_state_box_is_always_feasible_and_reports_where_it_is_violated_riccati() {
    soft_state_box_is_always_feasible_and_reports_where_it_is_violated(RICCATI);
}

fn rate_limits_are_respected(form: Form) {
    let mut qp = lesson_qp(settings(form));
    let x = v(&[0.5, 0.0]);
    let u_prev = 0.3;
    let c = ConstraintSet::none().with_rate_limit(v(&[0.25]), Some(v(&[u_prev])));
    let sol = qp.solve(&x, None, &c).expect("valid");
    assert_eq!(sol.status, QpStatus::Solved);
    assert!(sol.by_clarabel, "a rate limit goes to Clarabel");
    let mut prev = u_prev;
    // Rate rows are not projected, but Clarabel's iterates measured inside them (by 1.5e-11
    // and more).
    for (i, &u) in sol.u.iter().enumerate() {
        assert!((u - prev).abs() <= 0.25, "stage {i}: |{u} − {prev}|");
        prev = u;
    }
    // The first move binds: measured 2.0e-11 (condensed) and 3.9e-13 (sparse) from it.
    assert!(
        (sol.u[0] - (u_prev - 0.25)).abs() < 6e-11,
        "u_0 = {}",
        sol.u[0]
    );
    assert!(sol.active_constraints >= 2);
    // Without u_prev only the moves inside the horizon are limited.
    let c = ConstraintSet::none().with_rate_limit(v(&[0.25]), None);
    let sol = qp.solve(&x, None, &c).expect("valid");
    assert!(sol.u[0] < -0.5);
    for w in sol.u.as_slice().windows(2) {
        assert!((w[1] - w[0]).abs() <= 0.25);
    }
    // u_prev far outside the box: the hard rows conflict, an outcome, not an error.
    let c = ConstraintSet::none()
        .with_input_box(v(&[-1.0]), v(&[1.0]))
        .with_rate_limit(v(&[0.1]), Some(v(&[5.0])));
    let sol = qp.solve(&x, None, &c).expect("valid input");
    assert_eq!(sol.status, QpStatus::Infeasible);
}

#[test]
fn rate_limits_are_respected_condensed() {
    rate_limits_are_respected(CONDENSED);
}

#[test]
fn rate_limits_are_respected_sparse() {
    rate_limits_are_respected(SPARSE);
}

#[test]
fn rate_limits_are_respected_riccati() {
    rate_limits_are_respected(RICCATI);
}

#[test]
fn max_iterations_is_an_outcome_and_the_fallback_covers_it() {
    let x = v(&[0.5, 0.0]);
    let (lo, hi) = (v(&[-1.0]), v(&[1.0]));
    let c = ConstraintSet::none().with_input_box(lo.clone(), hi.clone());
    let one_iter = QpSettings {
        max_iter: 1,
        ..QpSettings::default()
    };
    let mut qp = lesson_qp(one_iter.clone());
    let sol = qp
        .solve(&x, None, &c)
        .expect("non-convergence is not an error");
    assert_eq!(sol.status, QpStatus::MaxIterations);
    assert_eq!(sol.iterations, 1);

    let (a, b, w) = lesson_model();
    let k_n = CondensedMpc::lti(&a, &b, &w, 20).expect("valid").k_n();
    let lqr = &k_n * &x; // ≈ −2.6, outside the box
    let mut fallback = Fallback::new(1, 20).expect("valid");
    let (outcome, u) = fallback.choose(&sol, &lqr, &lo, &hi).expect("valid");
    assert_eq!(outcome, StepOutcome::ClampedLqr);
    assert_eq!(u[0], -1.0);

    // A good solve stores the plan; the next failure applies its second move.
    qp.set_settings(QpSettings::default()).expect("valid");
    let good = qp.solve(&x, None, &c).expect("valid");
    let (outcome, u) = fallback.choose(&good, &lqr, &lo, &hi).expect("valid");
    assert_eq!((outcome, u[0]), (StepOutcome::Solved, good.u[0]));
    qp.set_settings(one_iter).expect("valid");
    let bad = qp.solve(&x, None, &c).expect("valid");
    assert_eq!(bad.status, QpStatus::MaxIterations);
    let (outcome, u) = fallback.choose(&bad, &lqr, &lo, &hi).expect("valid");
    assert_eq!(outcome, StepOutcome::ShiftedPlan { age: 1 });
    assert_eq!(u[0], good.u[1]);
    assert!(u[0].is_finite() && u[0].abs() <= 1.0);

    // NaN in the state is bad input.
    assert_eq!(
        qp.solve(&v(&[f64::NAN, 0.0]), None, &c).unwrap_err(),
        MpcError::NonFinite { what: "x" }
    );
}

fn ltv_updates_reuse_the_solver_and_match_a_fresh_one(form: Form) {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let (nx, nu, n) = (6, 3, 10);
    let w = Weights::diagonal(&[10.0; 6], &[0.05; 3], &[10.0; 6]).expect("valid");
    let s1 = random_stages(&mut rng, nx, nu, n);
    let s2 = random_stages(&mut rng, nx, nu, n);
    let x = DVector::from_fn(nx, |_, _| rng.random_range(-1.0..1.0));
    let c = ConstraintSet::none()
        .with_input_box(
            DVector::from_element(nu, -0.5),
            DVector::from_element(nu, 0.5),
        )
        .with_state_box(
            DVector::from_element(nx, -1.0),
            DVector::from_element(nx, 1.0),
        )
        .with_rate_limit(DVector::from_element(nu, 0.3), Some(DVector::zeros(nu)));
    let mut qp = ConstrainedMpc::ltv(&s1, &w, settings(form)).expect("valid");
    let first = qp.solve(&x, None, &c).expect("valid");
    assert_eq!(first.status, QpStatus::Solved);
    qp.update(&s2).expect("valid");
    let updated = qp.solve(&x, None, &c).expect("valid");
    let mut fresh = ConstrainedMpc::ltv(&s2, &w, settings(form)).expect("valid");
    let reference = fresh.solve(&x, None, &c).expect("valid");
    assert_eq!(updated.status, QpStatus::Solved);
    assert!(updated.active_constraints > 0, "the test needs active rows");
    // Both are interior-point solutions of the same QP (different equilibration):
    // measured 7.2e-8 (condensed) and 1.0e-11 (sparse, where the rate limit sends the
    // Riccati form too).
    let tol = match form {
        CONDENSED => 2.2e-7,
        _ => 3e-11,
    };
    let err = rel_err(&updated.u, &reference.u);
    assert!(err < tol, "relative error {err:e}");
    // Measured 1.25.
    assert!(
        rel_err(&updated.u, &first.u) > 1.0,
        "the model change must show"
    );
}

#[test]
fn ltv_updates_reuse_the_solver_and_match_a_fresh_one_condensed() {
    ltv_updates_reuse_the_solver_and_match_a_fresh_one(CONDENSED);
}

#[test]
fn ltv_updates_reuse_the_solver_and_match_a_fresh_one_sparse() {
    ltv_updates_reuse_the_solver_and_match_a_fresh_one(SPARSE);
}

#[test]
fn ltv_updates_reuse_the_solver_and_match_a_fresh_one_riccati() {
    ltv_updates_reuse_the_solver_and_match_a_fresh_one(RICCATI);
}

/// A random LTV tracking QP: `nx = 6`, `nu = 3`, `N = 15`, diagonal weights, a start and a
/// reference, and the half-width of a symmetric input box that saturates it.
struct RandomQp {
    nx: usize,
    nu: usize,
    n: usize,
    w: Weights,
    stages: Vec<Stage>,
    x: DVector<f64>,
    reference: Vec<DVector<f64>>,
    u_box: f64,
}

fn random_qp(rng: &mut ChaCha8Rng) -> RandomQp {
    let (nx, nu, n) = (6, 3, 15);
    let q: Vec<f64> = (0..nx).map(|_| rng.random_range(1.0..20.0)).collect();
    let r: Vec<f64> = (0..nu).map(|_| rng.random_range(0.01..0.5)).collect();
    let w = Weights::diagonal(&q, &r, &q).expect("valid");
    let stages = random_stages(rng, nx, nu, n);
    let x = DVector::from_fn(nx, |_, _| rng.random_range(-1.5..1.5));
    let reference: Vec<DVector<f64>> = (0..n)
        .map(|_| DVector::from_fn(nx, |_, _| rng.random_range(-0.5..0.5)))
        .collect();
    let u_box = rng.random_range(0.2..0.6);
    RandomQp {
        nx,
        nu,
        n,
        w,
        stages,
        x,
        reference,
        u_box,
    }
}

/// The interior point against Clarabel on random LTV problems whose input boxes and (soft)
/// state boxes are active, some of them beyond reach (positive slacks).
#[test]
fn riccati_interior_point_matches_clarabel_with_active_input_and_state_bounds() {
    let mut softened_cases = 0;
    for seed in 0..12 {
        let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
        let RandomQp {
            nx,
            nu,
            n,
            w,
            stages,
            x,
            reference,
            u_box,
        } = random_qp(&mut rng);
        // Some state entries start outside their box: their slacks must be positive.
        let x_box = DVector::from_fn(nx, |_, _| rng.random_range(0.5..1.5));
        let c = ConstraintSet::none()
            .with_input_box(
                DVector::from_element(nu, -u_box),
                DVector::from_element(nu, u_box),
            )
            .with_state_box(-&x_box, x_box.clone());
        let mut clarabel = ConstrainedMpc::ltv(&stages, &w, settings(SPARSE)).expect("valid");
        let mut ipm = ConstrainedMpc::ltv(&stages, &w, settings(RICCATI)).expect("valid");
        let a = clarabel.solve(&x, Some(&reference), &c).expect("valid");
        let b = ipm.solve(&x, Some(&reference), &c).expect("valid");
        assert_eq!(a.status, QpStatus::Solved, "seed {seed}");
        assert!(b.status.is_usable(), "seed {seed}: {:?}", b.status);
        assert!(!b.by_clarabel, "seed {seed}: handed over to Clarabel");
        assert!(a.active_constraints > 0, "seed {seed}: nothing active");
        // Largest violation of the softened rows x − s ≤ x_max, x_min − x − s ≤ 0.
        let violation = |sol: &recede_mpc::QpSolution| {
            (0..n * nx)
                .map(|r| {
                    let (x, s, bound) = (sol.predicted[r], sol.slack[r], x_box[r % nx]);
                    (x - s - bound).max(-bound - x - s)
                })
                .fold(f64::NEG_INFINITY, f64::max)
        };
        // The interior point keeps the dynamics exact and meets its rows to roundoff
        // (measured ≤ 6.7e-16 on bounds up to 1.5).
        assert!(
            violation(&b) < 2e-15,
            "seed {seed}: violation {:e}",
            violation(&b)
        );
        // Clarabel meets them to its feasibility tolerance (measured up to 3.6e-9), and each
        // unit of state it gains saves ρ₁ = 2e5 per unit of slack: the objectives agree to
        // 1.0e-8 relative (measured), Clarabel's the lower one where it is less feasible.
        assert!(
            violation(&a) < 1.1e-8,
            "seed {seed}: Clarabel's violation {:e}",
            violation(&a)
        );
        assert!(
            (a.objective - b.objective).abs() < 3.2e-8 * a.objective.abs(),
            "seed {seed}: objective {} vs {}",
            a.objective,
            b.objective
        );
        // U enters the objective with weight 2R ≥ 0.02 only (it is dominated by ρ₁·s), so
        // the two stopping points may differ more in U: measured up to 1.2e-5 relative.
        let err = rel_err(&b.u, &a.u);
        assert!(err < 3.6e-5, "seed {seed}: relative |ΔU| {err:e}");
        // Measured up to 8.0e-8.
        assert!((&a.slack - &b.slack).amax() < 2.4e-7, "seed {seed}: slacks");
        assert_eq!(a.slack_argmax.is_some(), b.slack_argmax.is_some());
        if a.slack_max > 1e-3 {
            softened_cases += 1;
            assert_eq!(a.slack_argmax, b.slack_argmax, "seed {seed}");
        }
        assert!(b.u.amax() <= u_box, "the torque box holds exactly");
    }
    assert!(
        softened_cases >= 3,
        "only {softened_cases} cases soften the state box"
    );
}

/// Where only input bounds are active the Riccati solver's point comes from the active-set
/// method: the KKT conditions of the condensed QP hold to roundoff (held inputs exactly at
/// their bound, the gradient's sign there, zero gradient on the free ones), the same minimizer
/// as an independent projected-gradient solver, in a few LQ solves.
#[test]
fn riccati_active_set_meets_the_kkt_conditions_of_input_boxes() {
    let mut worst_free: f64 = 0.0;
    for seed in 0..12 {
        let mut rng = ChaCha8Rng::seed_from_u64(300 + seed);
        let RandomQp {
            nx,
            nu,
            n,
            w,
            stages,
            x,
            reference,
            u_box,
        } = random_qp(&mut rng);
        let c = ConstraintSet::none().with_input_box(
            DVector::from_element(nu, -u_box),
            DVector::from_element(nu, u_box),
        );
        let mut ipm = ConstrainedMpc::ltv(&stages, &w, settings(RICCATI)).expect("valid");
        let sol = ipm.solve(&x, Some(&reference), &c).expect("valid");
        assert_eq!(sol.status, QpStatus::Solved, "seed {seed}");
        assert!(
            !sol.by_clarabel && sol.active_constraints > 0,
            "seed {seed}"
        );
        // Most inputs held (measured 40 … 45 of 45): the unconstrained solve and 5 … 9 of
        // the active set's from a cold start.
        assert!(
            (2..=13).contains(&sol.iterations),
            "seed {seed}: {} iterations",
            sol.iterations
        );

        let mpc = CondensedMpc::ltv(&stages, &w).expect("valid");
        let pred = mpc.prediction();
        let r_stacked =
            DVector::from_iterator(n * nx, reference.iter().flat_map(|r| r.iter().copied()));
        let g = mpc.f() * &x + pred.b_bar.transpose() * (mpc.q_bar() * (&pred.d_bar - &r_stacked));
        let grad = 2.0 * (mpc.h() * &sol.u + &g);
        let scale = grad.amax().max(g.amax());
        for (i, (&u, &gi)) in sol.u.iter().zip(grad.iter()).enumerate() {
            if u == -u_box {
                assert!(
                    gi >= -1e-9 * scale,
                    "seed {seed}: lower bound at {i}, gradient {gi}"
                );
            } else if u == u_box {
                assert!(
                    gi <= 1e-9 * scale,
                    "seed {seed}: upper bound at {i}, gradient {gi}"
                );
            } else {
                assert!(
                    u.abs() < u_box,
                    "seed {seed}: entry {i} = {u} outside the box"
                );
                worst_free = worst_free.max(gi.abs() / scale);
            }
        }
        let u_ref = box_qp_reference(mpc.h(), &g, -u_box, u_box);
        let err = rel_err(&sol.u, &u_ref);
        // The reference stops at a step of 1e-15: measured up to 2.0e-11.
        assert!(
            err < 6e-11,
            "seed {seed}: relative error vs projected gradient {err:e}"
        );
    }
    // The free entries' gradient relative to its scale, the held inputs' `1/ω` step:
    // measured up to 3.4e-12.
    assert!(worst_free < 1e-11, "free gradient {worst_free:e}");
}

#[test]
fn riccati_interior_point_statuses() {
    // The saturating lesson problem.
    let mut qp = lesson_qp(settings(RICCATI));
    let x = v(&[3.0, 0.0]);
    let c = ConstraintSet::none().with_input_box(v(&[-1.0]), v(&[1.0]));
    let full = qp.solve(&x, None, &c).expect("valid");
    assert_eq!(full.status, QpStatus::Solved);
    assert!(!full.by_clarabel, "the Riccati solver solves it itself");
    // Only input bounds active: the unconstrained solve, then the active-set method's.
    assert!(
        full.active_constraints > 0 && (2..=9).contains(&full.iterations),
        "{} active, {} iterations",
        full.active_constraints,
        full.iterations
    );
    // With a velocity bound active too the interior point iterates; one iteration cannot
    // meet the tolerances: it hands the solve to Clarabel, which stops after its one
    // iteration too; all count.
    let boxed = c.clone();
    let c = c.with_state_box(v(&[-10.0, -0.2]), v(&[10.0, 0.2]));
    let both = qp.solve(&x, None, &c).expect("valid");
    assert!(
        both.status == QpStatus::Solved && !both.by_clarabel && both.iterations > 3,
        "{:?}, by Clarabel {}, {} iterations",
        both.status,
        both.by_clarabel,
        both.iterations
    );
    qp.set_settings(QpSettings {
        max_iter: 1,
        warm_start: false,
        ..settings(RICCATI)
    })
    .expect("valid");
    let capped = qp.solve(&x, None, &c).expect("valid");
    assert_eq!(capped.status, QpStatus::MaxIterations);
    assert!(capped.by_clarabel);
    // The unconstrained solve, the active-set method's two (whose point leaves the velocity
    // box), the interior point's one iteration, Clarabel's one.
    assert_eq!(capped.iterations, 5);
    // A time limit that is over before the first iteration.
    qp.set_settings(QpSettings {
        time_limit: 1e-12,
        warm_start: false,
        ..settings(RICCATI)
    })
    .expect("valid");
    assert_eq!(
        qp.solve(&x, None, &c).expect("valid").status,
        QpStatus::TimeLimit
    );
    // Back to the defaults: a failed solve leaves nothing behind (the active set it ended
    // with included).
    qp.set_settings(settings(RICCATI)).expect("valid");
    let again = qp.solve(&x, None, &boxed).expect("valid");
    assert_eq!(again.status, QpStatus::Solved);
    // Roundoff only (measured 5.7e-17).
    assert!(rel_err(&again.u, &full.u) < 3.0 * EPS);
    // Without any bound the QP is the unconstrained problem: one Newton step.
    let free = qp.solve(&x, None, &ConstraintSet::none()).expect("valid");
    assert_eq!((free.status, free.iterations), (QpStatus::Solved, 1));
    let (a, b, w) = lesson_model();
    let u_star = CondensedMpc::lti(&a, &b, &w, 20)
        .expect("valid")
        .solve(&x, None)
        .expect("valid");
    // An exact Newton step against the Cholesky solve, cond(H) = 6.7: measured 2.0e-16.
    assert!(rel_err(&free.u, &u_star) < 3.0 * EPS);
}

/// The interior point works on the stages whatever the formulation says: with
/// `QpFormulation::Condensed` it solves, and hands a rate-limited solve over, exactly as with
/// the sparse one, and takes no condensed model.
#[test]
fn the_interior_point_ignores_the_formulation() {
    let mut sparse = lesson_qp(settings(RICCATI));
    let mut condensed = lesson_qp(settings((
        QpSolver::InteriorPoint,
        QpFormulation::Condensed,
    )));
    let x = v(&[3.0, 0.0]);
    let boxed = ConstraintSet::none().with_input_box(v(&[-1.0]), v(&[1.0]));
    let rated = boxed.clone().with_rate_limit(v(&[0.05]), Some(v(&[0.0])));
    for (c, by_clarabel) in [(&boxed, false), (&rated, true)] {
        let a = sparse.solve(&x, None, c).expect("valid");
        let b = condensed.solve(&x, None, c).expect("valid");
        assert_eq!((a.status, b.status), (QpStatus::Solved, QpStatus::Solved));
        assert_eq!((a.by_clarabel, b.by_clarabel), (by_clarabel, by_clarabel));
        assert_eq!((&a.u, a.iterations), (&b.u, b.iterations));
    }
    let (a, b, w) = lesson_model();
    let mpc = CondensedMpc::lti(&a, &b, &w, 20).expect("valid");
    assert!(matches!(
        condensed.update_from_condensed(&mpc).unwrap_err(),
        MpcError::Unsupported { .. }
    ));
}

/// The warm start (the previous plan shifted by one stage) changes the starting point, not
/// the solution.
#[test]
fn riccati_warm_start_gives_the_cold_solution() {
    let (a, b, _) = lesson_model();
    let c = ConstraintSet::none()
        .with_input_box(v(&[-1.0]), v(&[1.0]))
        .with_state_box(v(&[-10.0, -0.8]), v(&[10.0, 0.8]));
    let mut warm = lesson_qp(settings(RICCATI));
    let mut cold = lesson_qp(QpSettings {
        warm_start: false,
        ..settings(RICCATI)
    });
    let mut x = v(&[3.0, 0.0]);
    for k in 0..30 {
        let sw = warm.solve(&x, None, &c).expect("valid");
        let sc = cold.solve(&x, None, &c).expect("valid");
        assert_eq!(
            (sw.status, sc.status),
            (QpStatus::Solved, QpStatus::Solved),
            "step {k}"
        );
        // Measured up to 9.4e-15.
        assert!(
            rel_err(&sw.u, &sc.u) < 2.8e-14,
            "step {k}: {:e}",
            rel_err(&sw.u, &sc.u)
        );
        x = &a * &x + &b * sw.u.rows(0, 1);
    }
}

#[test]
fn sparse_and_condensed_forms_agree_with_active_constraints() {
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let (nx, nu, n) = (6, 3, 12);
    let w = Weights::diagonal(&[10.0; 6], &[0.05; 3], &[30.0; 6]).expect("valid");
    let stages = random_stages(&mut rng, nx, nu, n);
    let x = DVector::from_fn(nx, |_, _| rng.random_range(-1.0..1.0));
    let reference: Vec<DVector<f64>> = (0..n)
        .map(|_| DVector::from_fn(nx, |_, _| rng.random_range(-0.3..0.3)))
        .collect();
    let c = ConstraintSet::none()
        .with_input_box(
            DVector::from_element(nu, -0.4),
            DVector::from_element(nu, 0.4),
        )
        .with_state_box(
            DVector::from_element(nx, -0.9),
            DVector::from_element(nx, 0.9),
        )
        .with_rate_limit(DVector::from_element(nu, 0.2), Some(DVector::zeros(nu)));
    let mut dense = ConstrainedMpc::ltv(&stages, &w, settings(CONDENSED)).expect("valid");
    let mut sparse = ConstrainedMpc::ltv(&stages, &w, settings(SPARSE)).expect("valid");
    let a = dense.solve(&x, Some(&reference), &c).expect("valid");
    let b = sparse.solve(&x, Some(&reference), &c).expect("valid");
    assert_eq!((a.status, b.status), (QpStatus::Solved, QpStatus::Solved));
    // Rows binding with a (near-)zero multiplier could count on either side of `z > s`
    // depending on where each iterate stops; here both count 40.
    assert!(a.active_constraints > 10);
    assert_eq!(
        a.active_constraints, b.active_constraints,
        "{} vs {} active rows",
        a.active_constraints, b.active_constraints
    );
    // Two interior-point solutions of one strictly convex QP, each to ~1e-9 in the gap:
    // measured 3.5e-7 (U), 1.7e-11 (objective), 1.5e-16 (slacks).
    assert!(rel_err(&b.u, &a.u) < 1.1e-6, "{:e}", rel_err(&b.u, &a.u));
    assert!((a.objective - b.objective).abs() < 5e-11 * a.objective.abs());
    assert!((&a.slack - &b.slack).amax() < 5e-16);
    // Both report the model's prediction of their U.
    let x_pred = CondensedMpc::ltv(&stages, &w)
        .expect("valid")
        .prediction()
        .predict(&x, &b.u)
        .expect("valid");
    // Measured 6.7e-16.
    assert!((&x_pred - &b.predicted).amax() < 2e-15);
}

#[test]
fn bad_input_is_an_error() {
    let (a, b, w) = lesson_model();
    let x = v(&[0.5, 0.0]);
    let none = ConstraintSet::none();
    let mut empty = ConstrainedMpc::new(2, 1, 20, &w, QpSettings::default()).expect("valid");
    assert_eq!(
        empty.solve(&x, None, &none).unwrap_err(),
        MpcError::ModelNotSet
    );
    assert_eq!(
        ConstrainedMpc::new(0, 1, 20, &w, QpSettings::default()).unwrap_err(),
        MpcError::EmptyDimension { what: "nx" }
    );
    assert_eq!(
        ConstrainedMpc::new(2, 1, 0, &w, QpSettings::default()).unwrap_err(),
        MpcError::ZeroHorizon
    );
    assert!(matches!(
        ConstrainedMpc::new(3, 1, 20, &w, QpSettings::default()).unwrap_err(),
        MpcError::DimensionMismatch { what: "Q", .. }
    ));
    // Settings.
    for (settings, what) in [
        (
            QpSettings {
                max_iter: 0,
                ..QpSettings::default()
            },
            "max_iter",
        ),
        (
            QpSettings {
                time_limit: -1.0,
                ..QpSettings::default()
            },
            "time_limit",
        ),
        (
            QpSettings {
                time_limit: f64::NAN,
                ..QpSettings::default()
            },
            "time_limit",
        ),
        (
            QpSettings {
                slack_linear_weight: Some(-1.0),
                ..QpSettings::default()
            },
            "slack_linear_weight",
        ),
        (
            QpSettings {
                slack_quadratic_weight: Some(f64::NAN),
                ..QpSettings::default()
            },
            "slack_quadratic_weight",
        ),
        (
            QpSettings {
                tol_feas: 0.0,
                ..QpSettings::default()
            },
            "tol_feas",
        ),
    ] {
        let err = ConstrainedMpc::new(2, 1, 20, &w, settings).unwrap_err();
        assert!(
            matches!(err, MpcError::InvalidSetting { what: got, .. } if got == what),
            "{what}: {err:?}"
        );
    }
    // Model updates.
    let stage = Stage::linear(a.clone(), b.clone()).expect("valid");
    assert!(matches!(
        empty.update(&vec![stage.clone(); 19]).unwrap_err(),
        MpcError::DimensionMismatch { what: "stages", .. }
    ));
    let wide_b = Stage::linear(a.clone(), DMatrix::zeros(2, 2)).expect("valid");
    assert!(matches!(
        empty.update(&vec![wide_b; 20]).unwrap_err(),
        MpcError::StageDimensionMismatch { what: "B", .. }
    ));
    let other = Weights::diagonal(&[1.0, 1.0], &[0.1], &[10.0, 1.0]).expect("valid");
    let mpc_other = CondensedMpc::lti(&a, &b, &other, 20).expect("valid");
    assert_eq!(
        empty.update_from_condensed(&mpc_other).unwrap_err(),
        MpcError::WeightsMismatch { what: "Q" }
    );
    let mpc_short = CondensedMpc::lti(&a, &b, &w, 10).expect("valid");
    assert!(matches!(
        empty.update_from_condensed(&mpc_short).unwrap_err(),
        MpcError::DimensionMismatch {
            what: "condensed H",
            ..
        }
    ));
    empty.update(&vec![stage; 20]).expect("valid");
    assert_eq!(
        empty.solve(&x, None, &none).expect("valid").status,
        QpStatus::Solved
    );

    let mut qp = lesson_qp(QpSettings::default());
    assert!(matches!(
        qp.solve(&v(&[0.5]), None, &none).unwrap_err(),
        MpcError::DimensionMismatch { what: "x", .. }
    ));
    let short_ref = vec![v(&[0.0, 0.0]); 3];
    assert!(matches!(
        qp.solve(&x, Some(&short_ref), &none).unwrap_err(),
        MpcError::DimensionMismatch {
            what: "reference",
            ..
        }
    ));
    let nan_ref = vec![v(&[f64::NAN, 0.0]); 20];
    assert_eq!(
        qp.solve(&x, Some(&nan_ref), &none).unwrap_err(),
        MpcError::NonFinite { what: "reference" }
    );
    // Bounds.
    let c = none.clone().with_input_box(v(&[1.0]), v(&[-1.0]));
    assert_eq!(
        qp.solve(&x, None, &c).unwrap_err(),
        MpcError::InvalidBounds {
            what: "input box",
            stage: 0,
            index: 0,
            lower: 1.0,
            upper: -1.0
        }
    );
    let c = none
        .clone()
        .with_input_box(v(&[f64::INFINITY]), v(&[f64::INFINITY]));
    assert!(matches!(
        qp.solve(&x, None, &c).unwrap_err(),
        MpcError::InvalidBounds {
            what: "input box",
            ..
        }
    ));
    let c = none.clone().with_input_box(v(&[-1.0]), v(&[f64::NAN]));
    assert_eq!(
        qp.solve(&x, None, &c).unwrap_err(),
        MpcError::NanBound {
            what: "u_max",
            stage: 0,
            index: 0
        }
    );
    let c = none.clone().with_state_box(v(&[0.0, 0.0]), v(&[1.0, -1.0]));
    assert!(matches!(
        qp.solve(&x, None, &c).unwrap_err(),
        MpcError::InvalidBounds {
            what: "state box",
            stage: 0,
            index: 1,
            ..
        }
    ));
    let c = none.clone().with_state_box(v(&[0.0]), v(&[1.0]));
    assert!(matches!(
        qp.solve(&x, None, &c).unwrap_err(),
        MpcError::DimensionMismatch {
            what: "x_min entry",
            ..
        }
    ));
    let c = ConstraintSet {
        x_max: vec![v(&[1.0, 1.0]); 7],
        ..ConstraintSet::none()
    };
    assert!(matches!(
        qp.solve(&x, None, &c).unwrap_err(),
        MpcError::DimensionMismatch { what: "x_max", .. }
    ));
    let c = none.clone().with_rate_limit(v(&[-0.1]), None);
    assert_eq!(
        qp.solve(&x, None, &c).unwrap_err(),
        MpcError::InvalidRateLimit {
            index: 0,
            value: -0.1
        }
    );
    let c = none.clone().with_rate_limit(v(&[f64::NAN]), None);
    assert!(matches!(
        qp.solve(&x, None, &c).unwrap_err(),
        MpcError::InvalidRateLimit { index: 0, .. }
    ));
    let c = none.clone().with_rate_limit(v(&[0.1, 0.1]), None);
    assert!(matches!(
        qp.solve(&x, None, &c).unwrap_err(),
        MpcError::DimensionMismatch { what: "du_max", .. }
    ));
    let c = none
        .clone()
        .with_rate_limit(v(&[0.1]), Some(v(&[f64::INFINITY])));
    assert_eq!(
        qp.solve(&x, None, &c).unwrap_err(),
        MpcError::NonFinite { what: "u_prev" }
    );
    // The problem still works after all those rejections.
    assert_eq!(
        qp.solve(&x, None, &none).expect("valid").status,
        QpStatus::Solved
    );
}

/// A Panda-sized arm model: 7 joints, ZOH at Ts = 5 ms of `q̈ = M⁻¹(τ − K q − D q̇)` with a
/// coupled inertia (eigenvalues 0.02 … 1.5 kg·m²) and gravity stiffness, as the
/// Pinocchio linearization gives around a configuration.
fn panda_like_stages(rng: &mut ChaCha8Rng, n: usize) -> Vec<Stage> {
    let nq = 7;
    let ts = 0.005;
    let q_rand = DMatrix::from_fn(nq, nq, |_, _| rng.random_range(-1.0..1.0));
    let orth = q_rand.qr().q();
    let eig = DVector::from_fn(nq, |i, _| 1.5 * (0.02_f64 / 1.5).powf(i as f64 / 6.0));
    let m = &orth * DMatrix::from_diagonal(&eig) * orth.transpose();
    let m_inv = m.clone().try_inverse().expect("SPD");
    (0..n)
        .map(|k| {
            let stiff = DMatrix::from_fn(nq, nq, |i, j| {
                if i == j {
                    20.0 + 0.1 * k as f64
                } else {
                    2.0 * (((i + j) % 3) as f64 - 1.0)
                }
            });
            let damp = DMatrix::identity(nq, nq) * 0.5;
            let mut ac = DMatrix::zeros(14, 14);
            ac.view_mut((0, 7), (7, 7)).fill_with_identity();
            ac.view_mut((7, 0), (7, 7)).copy_from(&(-&m_inv * stiff));
            ac.view_mut((7, 7), (7, 7)).copy_from(&(-&m_inv * damp));
            let mut bc = DMatrix::zeros(14, 7);
            bc.view_mut((7, 0), (7, 7)).copy_from(&m_inv);
            let c = DVector::from_fn(14, |i, _| if i >= 7 { 0.01 } else { 0.0 });
            let dis = recede_zoh::discretize_affine(&ac, &bc, &c, ts).expect("finite");
            Stage::new(dis.a, dis.b, dis.d).expect("valid")
        })
        .collect()
}

/// Closed loop of 50 steps at Panda size with the torque box that the 0.3 rad offset
/// saturates; returns the applied inputs and the median iteration count.
fn panda_closed_loop(settings: &QpSettings) -> (Vec<DVector<f64>>, u32) {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (nx, nu, n) = (14, 7, 20);
    let stages = panda_like_stages(&mut rng, n + 60);
    let mut q_diag = vec![1e4; 7];
    q_diag.extend([10.0; 7]);
    let w = Weights::diagonal(&q_diag, &[1e-3; 7], &q_diag).expect("valid");
    let tau = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0];
    let (u_min, u_max) = (-v(&tau), v(&tau));
    let c = ConstraintSet::none().with_input_box(u_min.clone(), u_max.clone());
    let mut qp = ConstrainedMpc::ltv(&stages[..n], &w, settings.clone()).expect("valid");
    let mut x = DVector::from_fn(nx, |i, _| if i < 7 { 0.3 } else { 0.0 });
    let (mut applied, mut iters) = (vec![], vec![]);
    let mut saturated_steps = 0;
    for k in 0..50 {
        qp.update(&stages[k..k + n]).expect("valid");
        let sol = qp.solve(&x, None, &c).expect("valid");
        iters.push(sol.iterations);
        assert_eq!(sol.status, QpStatus::Solved, "step {k}");
        for i in 0..n * nu {
            let j = i % nu;
            assert!(sol.u[i] >= u_min[j] && sol.u[i] <= u_max[j]);
        }
        if k == 0 {
            assert!(sol.active_constraints > 0, "the torque box must be active");
        }
        if sol.active_constraints > 0 {
            saturated_steps += 1;
        }
        let st = &stages[k];
        let u0 = sol.u.rows(0, nu).into_owned();
        x = &st.a * &x + &st.b * &u0 + &st.d;
        applied.push(u0);
    }
    // The 0.3 rad offset keeps the box active over the whole 50 steps (measured).
    assert_eq!(
        saturated_steps, 50,
        "only {saturated_steps} steps hit the box"
    );
    iters.sort_unstable();
    (applied, iters[iters.len() / 2])
}

/// Every formulation runs the saturating closed loop to the same inputs. Timing is in
/// `cargo bench -p recede-mpc --bench mpc -- constrained` and `recede bench --constraints urdf`.
#[test]
fn panda_size_closed_loop_with_active_torque_box_agrees_across_solvers() {
    let (reference, _) = panda_closed_loop(&settings(SPARSE));
    // Inputs up to 87 N·m; the solvers stop at 1e-9 relative gap and feasibility, and the
    // closed loops compound their differences over 50 steps. Largest |Δu| measured against
    // the sparse form: 1.5e-5 (condensed), 3.6e-4 (Riccati, warm or cold), 2.3e-5
    // (condensed + iterative refinement).
    for (name, settings, tol) in [
        ("condensed", settings(CONDENSED), 4.5e-5),
        ("riccati", settings(RICCATI), 8.7e-4),
        (
            "riccati, cold start",
            QpSettings {
                warm_start: false,
                ..settings(RICCATI)
            },
            8.7e-4,
        ),
        (
            "condensed + iterative refinement",
            QpSettings {
                iterative_refinement: true,
                ..QpSettings::default()
            },
            6.8e-5,
        ),
    ] {
        let (applied, iters) = panda_closed_loop(&settings);
        eprintln!("{name}: median iterations {iters}");
        for (k, (a, b)) in applied.iter().zip(&reference).enumerate() {
            let err = (a - b).amax();
            assert!(err < tol, "{name}, step {k}: |Δu| = {err:e}");
        }
    }
}
