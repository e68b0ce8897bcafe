//! Bad sizes and bad numbers at every public constructor and entry point come back as
//! typed errors: no panic, no abort, no allocation sized by the bad value.

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, RngSeed};
use recede_mpc::nalgebra::{DMatrix, DVector};
use recede_mpc::receding::{
    ConstantReference, Controller, LinearFeedback, LinearPlant, LoopError, Plant,
    RecedingHorizonLoop,
};
use recede_mpc::{
    check_stabilizable, dare_residual, lqr_gain, solve_dare, solve_dare_with, CondensedMpc,
    ConstrainedMpc, ConstraintSet, DareOptions, Fallback, MpcError, Prediction, QpSettings,
    QpSolver, RiccatiMpc, Stage, Weights, MAX_HORIZON, MAX_WORKSPACE_BYTES,
};

const TS: f64 = 0.02;

fn lesson() -> (DMatrix<f64>, DMatrix<f64>, Weights) {
    let a = DMatrix::from_row_slice(2, 2, &[1.0, TS, 0.0, 1.0]);
    let b = DMatrix::from_row_slice(2, 1, &[0.5 * TS * TS, TS]);
    let w = Weights::diagonal(&[10.0, 1.0], &[0.1], &[10.0, 1.0]).expect("valid weights");
    (a, b, w)
}

/// A 7-DOF arm's sizes (nx = 14, nu = 7): chained double integrators.
fn arm() -> (DMatrix<f64>, DMatrix<f64>, Weights) {
    let (nv, ts) = (7, 0.005);
    let mut a = DMatrix::identity(2 * nv, 2 * nv);
    let mut b = DMatrix::zeros(2 * nv, nv);
    for j in 0..nv {
        a[(j, nv + j)] = ts;
        b[(j, j)] = 0.5 * ts * ts;
        b[(nv + j, j)] = ts;
    }
    let w = Weights::diagonal(&[1e4; 14], &[1e-2; 7], &[1e4; 14]).expect("valid weights");
    (a, b, w)
}

fn is_too_large(err: &MpcError, value: usize) -> bool {
    matches!(
        err,
        MpcError::TooLarge { what: "horizon N", value: v, max: MAX_HORIZON, .. } if *v == value
    )
}

/// `TooMuchMemory` for `(nx, nu, N)` needing at least `min_bytes`.
fn is_too_much(err: &MpcError, sizes: (usize, usize, usize), min_bytes: u64) -> bool {
    matches!(
        err,
        MpcError::TooMuchMemory { nx, nu, horizon, bytes, max: MAX_WORKSPACE_BYTES, .. }
            if (*nx, *nu, *horizon) == sizes && *bytes >= min_bytes
    )
}

/// Every constructor that allocates from a horizon refuses one that overflows before it
/// allocates (were it not so, the multiplication would overflow or the allocation abort the
/// test process).
#[test]
fn overflowing_horizons_are_too_large() {
    let (a, b, w) = lesson();
    let huge = usize::MAX / 2;
    for n in [huge, usize::MAX, MAX_HORIZON + 1] {
        let settings = QpSettings::default;
        let errs = [
            Prediction::lti(&a, &b, n).unwrap_err(),
            CondensedMpc::lti(&a, &b, &w, n).unwrap_err(),
            RiccatiMpc::new(2, 1, n, &w).unwrap_err(),
            RiccatiMpc::lti(&a, &b, &w, n).unwrap_err(),
            ConstrainedMpc::new(2, 1, n, &w, settings()).unwrap_err(),
            ConstrainedMpc::lti(&a, &b, &w, n, settings()).unwrap_err(),
            Fallback::new(1, n).unwrap_err(),
        ];
        for (i, err) in errs.iter().enumerate() {
            assert!(is_too_large(err, n), "constructor {i}, N = {n}: {err:?}");
        }
        let err = RecedingHorizonLoop::with_dims(2, 1, n).unwrap_err();
        assert!(is_too_large(&err, n), "{err:?}");
    }
    let msg = RiccatiMpc::new(2, 1, usize::MAX, &w)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("horizon") && msg.contains("100000") && msg.contains("shorter"),
        "{msg}"
    );
}

/// Within the horizon limit, what does not fit in memory is refused up front with the
/// bytes it would need; the forms that grow as O(N) build.
#[test]
fn condensed_problems_beyond_the_memory_budget_are_refused_with_their_size() {
    let (a, b, w) = arm();
    // The tracker's largest horizon: the condensed problem alone is ~17 GiB.
    let n = 2_000;
    let err = CondensedMpc::lti(&a, &b, &w, n).unwrap_err();
    assert!(is_too_much(&err, (14, 7, n), 16 << 30), "{err:?}");
    let msg = err.to_string();
    assert!(
        msg.contains("GiB") && msg.contains("RiccatiMpc") && msg.contains("N = 2000"),
        "{msg}"
    );
    let err = Prediction::lti(&a, &b, MAX_HORIZON).unwrap_err();
    assert!(is_too_much(&err, (14, 7, MAX_HORIZON), 1 << 40), "{err:?}");
    let err = ConstrainedMpc::new(14, 7, n, &w, QpSettings::default()).unwrap_err();
    assert!(is_too_much(&err, (14, 7, n), 16 << 30), "{err:?}");
    assert!(err.to_string().contains("Sparse"), "{err}");
    let stages = vec![Stage::linear(a.clone(), b.clone()).expect("valid"); n];
    let err = CondensedMpc::ltv(&stages, &w).unwrap_err();
    assert!(is_too_much(&err, (14, 7, n), 16 << 30), "{err:?}");

    // O(N) forms at the same horizon: fine.
    RiccatiMpc::new(14, 7, n, &w).expect("O(N) memory");
    let interior = QpSettings {
        solver: QpSolver::InteriorPoint,
        ..QpSettings::default()
    };
    let mut qp = ConstrainedMpc::new(14, 7, n, &w, interior.clone()).expect("O(N) memory");
    // Switching that problem to the condensed form is refused and changes nothing.
    let err = qp.set_settings(QpSettings::default()).unwrap_err();
    assert!(is_too_much(&err, (14, 7, n), 16 << 30), "{err:?}");
    assert_eq!(qp.settings(), &interior);
}

/// A plant or controller reporting absurd sizes, and a step count whose record cannot be
/// held, stop the loop before it allocates.
#[test]
fn loop_sizes_and_step_counts_are_checked() {
    let (a, b, w) = lesson();
    let reference = ConstantReference::zeros(2).expect("small size");
    let mut plant = LinearPlant::new(a.clone(), b.clone(), DVector::zeros(2)).expect("valid");
    let mut controller = CondensedMpc::lti(&a, &b, &w, 20).expect("valid");
    for steps in [usize::MAX, usize::MAX / 16, 1 << 40] {
        let err = RecedingHorizonLoop::new()
            .run(&mut plant, &mut controller, &reference, steps, |_| {})
            .unwrap_err();
        assert!(
            matches!(&err, LoopError::Mpc(e) if is_too_much(e, (2, 1, steps), MAX_WORKSPACE_BYTES)),
            "steps {steps}: {err:?}"
        );
    }
    // Nothing ran: the plant is where it started.
    assert_eq!(plant.state(), &DVector::zeros(2));
    let msg = RecedingHorizonLoop::new()
        .run(&mut plant, &mut controller, &reference, usize::MAX, |_| {})
        .unwrap_err()
        .to_string();
    assert!(msg.contains("fewer steps") && msg.contains("EiB"), "{msg}");

    struct Huge;
    impl Plant for Huge {
        fn nx(&self) -> usize {
            usize::MAX
        }
        fn nu(&self) -> usize {
            1
        }
        fn measure(&mut self, _x: &mut DVector<f64>) -> Result<(), LoopError> {
            Ok(())
        }
        fn apply(&mut self, _u: &DVector<f64>) -> Result<(), LoopError> {
            Ok(())
        }
    }
    struct Farsighted;
    impl Controller for Farsighted {
        fn horizon(&self) -> usize {
            usize::MAX
        }
        fn control(
            &mut self,
            _k: usize,
            _x: &DVector<f64>,
            _reference: &[DVector<f64>],
            _u: &mut DVector<f64>,
        ) -> Result<(), LoopError> {
            Ok(())
        }
    }
    let mut feedback = LinearFeedback::new(DMatrix::zeros(1, 2)).expect("valid");
    let err = RecedingHorizonLoop::new()
        .step(0, &mut Huge, &mut feedback, &reference)
        .unwrap_err();
    assert!(
        matches!(&err, LoopError::Mpc(e) if is_too_much(e, (usize::MAX, 1, 0), MAX_WORKSPACE_BYTES)),
        "{err:?}"
    );
    let err = RecedingHorizonLoop::new()
        .step(0, &mut plant, &mut Farsighted, &reference)
        .unwrap_err();
    assert!(
        matches!(&err, LoopError::Mpc(e) if is_too_large(e, usize::MAX)),
        "{err:?}"
    );
    // The last step index: the reference window r_{k+1}… saturates instead of overflowing.
    RecedingHorizonLoop::new()
        .step(usize::MAX, &mut plant, &mut controller, &reference)
        .expect("k = usize::MAX is a valid step index");

    let err = RecedingHorizonLoop::with_dims(usize::MAX, 1, 20).unwrap_err();
    assert!(
        is_too_much(&err, (usize::MAX, 1, 20), MAX_WORKSPACE_BYTES),
        "{err:?}"
    );
    let err = ConstantReference::zeros(usize::MAX).unwrap_err();
    assert!(
        is_too_much(&err, (usize::MAX, 0, 0), MAX_WORKSPACE_BYTES),
        "{err:?}"
    );
    // Diagonals whose dense matrices would not fit (a 1M-entry slice is 8 MB, its n×n
    // matrix 8 TB).
    let big = vec![1.0; 1 << 20];
    let err = Weights::diagonal(&big, &[1.0], &big).unwrap_err();
    assert!(is_too_much(&err, (1 << 20, 1, 0), 16 << 40), "{err:?}");
    let err = Fallback::new(usize::MAX, 10).unwrap_err();
    assert!(
        is_too_much(&err, (0, usize::MAX, 10), MAX_WORKSPACE_BYTES),
        "{err:?}"
    );
}

/// NaN and ±inf anywhere in the model, the weights, a stage, the state, a reference or a
/// bound are typed errors naming the argument.
#[test]
fn non_finite_inputs_are_typed_errors() {
    let (a, b, w) = lesson();
    let q = w.q.clone();
    let r = w.r.clone();
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut a_bad = a.clone();
        a_bad[(0, 1)] = bad;
        let mut b_bad = b.clone();
        b_bad[(1, 0)] = bad;
        assert_eq!(
            Prediction::lti(&a_bad, &b, 5).unwrap_err(),
            MpcError::NonFinite { what: "A" }
        );
        assert_eq!(
            CondensedMpc::lti(&a, &b_bad, &w, 5).unwrap_err(),
            MpcError::NonFinite { what: "B" }
        );
        assert_eq!(
            solve_dare(&a_bad, &b, &q, &r).unwrap_err(),
            MpcError::NonFinite { what: "A" }
        );
        assert_eq!(
            check_stabilizable(&a, &b_bad).unwrap_err(),
            MpcError::NonFinite { what: "B" }
        );
        let mut q_bad = q.clone();
        q_bad[(1, 1)] = bad;
        assert_eq!(
            Weights::new(q_bad.clone(), r.clone(), q.clone()).unwrap_err(),
            MpcError::NonFinite { what: "Q" }
        );
        assert_eq!(
            Weights::new(q.clone(), r.clone(), q_bad.clone()).unwrap_err(),
            MpcError::NonFinite { what: "P" }
        );
        assert_eq!(
            lqr_gain(&a, &b, &q, &DMatrix::from_element(1, 1, bad)).unwrap_err(),
            MpcError::NonFinite { what: "R" }
        );
        assert_eq!(
            dare_residual(&a, &b, &q, &r, &q_bad).unwrap_err(),
            MpcError::NonFinite { what: "P" }
        );
        // Weights edited through their public fields are checked again.
        let mut edited = w.clone();
        edited.r[(0, 0)] = bad;
        assert_eq!(
            RiccatiMpc::new(2, 1, 5, &edited).unwrap_err(),
            MpcError::NonFinite { what: "R" }
        );

        let mut riccati = RiccatiMpc::lti(&a, &b, &w, 5).expect("valid");
        let mut stage = Stage::linear(a.clone(), b.clone()).expect("valid");
        stage.d[0] = bad;
        assert_eq!(
            riccati.shift(&stage).unwrap_err(),
            MpcError::NonFinite { what: "stage d" }
        );
        let mut condensed = CondensedMpc::lti(&a, &b, &w, 5).expect("valid");
        assert_eq!(
            condensed.update_ltv(&vec![stage.clone(); 5]).unwrap_err(),
            MpcError::NonFinite { what: "stage d" }
        );
        let mut x = DVector::zeros(2);
        x[1] = bad;
        let mut u = DVector::zeros(5);
        assert_eq!(
            riccati.solve_into(&x, None, &mut u).unwrap_err(),
            MpcError::NonFinite { what: "x" }
        );
        assert_eq!(
            condensed.solve(&x, None).unwrap_err(),
            MpcError::NonFinite { what: "x" }
        );
        let reference = vec![DVector::from_element(2, bad); 5];
        assert_eq!(
            condensed
                .solve(&DVector::zeros(2), Some(&reference))
                .unwrap_err(),
            MpcError::NonFinite { what: "reference" }
        );
        assert!(matches!(
            LinearPlant::new(a.clone(), b.clone(), x.clone()).unwrap_err(),
            MpcError::NonFinite { what: "x0" }
        ));

        let mut qp = ConstrainedMpc::lti(&a, &b, &w, 5, QpSettings::default()).expect("valid");
        let du = ConstraintSet::none().with_rate_limit(DVector::from_element(1, -1.0), None);
        assert!(matches!(
            qp.solve(&DVector::zeros(2), None, &du).unwrap_err(),
            MpcError::InvalidRateLimit { index: 0, .. }
        ));
        if bad.is_nan() {
            let c = ConstraintSet::none()
                .with_input_box(DVector::from_element(1, bad), DVector::from_element(1, 1.0));
            assert_eq!(
                qp.solve(&DVector::zeros(2), None, &c).unwrap_err(),
                MpcError::NanBound {
                    what: "u_min",
                    stage: 0,
                    index: 0
                }
            );
        }
    }
}

/// `R` not positive definite, `Q` or `P` not positive semidefinite: typed errors wherever
/// weights enter.
#[test]
fn non_positive_weights_are_typed_errors() {
    let (a, b, w) = lesson();
    for r in [0.0, -0.1, -1e300] {
        let err = Weights::diagonal(&[10.0, 1.0], &[r], &[10.0, 1.0]).unwrap_err();
        assert!(
            matches!(err, MpcError::NotPositiveDefinite { what: "R", .. }),
            "{err:?}"
        );
        let err = solve_dare(&a, &b, &w.q, &DMatrix::from_element(1, 1, r)).unwrap_err();
        assert!(
            matches!(err, MpcError::NotPositiveDefinite { what: "R", .. }),
            "{err:?}"
        );
    }
    let err = Weights::diagonal(&[10.0, -1.0], &[0.1], &[10.0, 1.0]).unwrap_err();
    assert!(
        matches!(err, MpcError::NotPositiveSemidefinite { what: "Q", min_eigenvalue } if min_eigenvalue == -1.0),
        "{err:?}"
    );
    let indefinite = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
    let err = Weights::new(w.q.clone(), w.r.clone(), indefinite.clone()).unwrap_err();
    assert!(
        matches!(err, MpcError::NotPositiveSemidefinite { what: "P", .. }),
        "{err:?}"
    );
    let err = solve_dare(&a, &b, &indefinite, &w.r).unwrap_err();
    assert!(
        matches!(err, MpcError::NotPositiveSemidefinite { what: "Q", .. }),
        "{err:?}"
    );
    let mut edited = w.clone();
    edited.p = indefinite;
    let err = CondensedMpc::lti(&a, &b, &edited, 5).unwrap_err();
    assert!(
        matches!(err, MpcError::NotPositiveSemidefinite { what: "P", .. }),
        "{err:?}"
    );
    let err = ConstrainedMpc::new(2, 1, 5, &edited, QpSettings::default()).unwrap_err();
    assert!(
        matches!(err, MpcError::NotPositiveSemidefinite { what: "P", .. }),
        "{err:?}"
    );
    // Huge values print as typed.
    let msg = Weights::diagonal(&[10.0, 1.0], &[-1e300], &[10.0, 1.0])
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("-1e300") && !msg.contains("0000000000"),
        "{msg}"
    );
}

/// Shapes that disagree are reported with the argument and both shapes, including
/// prediction matrices assembled by hand through the public fields.
#[test]
fn mismatched_dimensions_are_typed_errors() {
    let (a, b, w) = lesson();
    let w3 = Weights::diagonal(&[1.0; 3], &[1.0], &[1.0; 3]).expect("valid");
    assert!(matches!(
        CondensedMpc::lti(&a, &b, &w3, 5).unwrap_err(),
        MpcError::DimensionMismatch { what: "Q", .. }
    ));
    assert!(matches!(
        RiccatiMpc::new(3, 1, 5, &w).unwrap_err(),
        MpcError::DimensionMismatch { what: "Q", .. }
    ));
    assert_eq!(
        solve_dare(&a, &DMatrix::zeros(3, 1), &w.q, &w.r).unwrap_err(),
        MpcError::DimensionMismatch {
            what: "B",
            expected: (2, 1),
            got: (3, 1)
        }
    );
    assert!(matches!(
        RiccatiMpc::new(0, 1, 5, &w).unwrap_err(),
        MpcError::EmptyDimension { .. }
    ));
    let mut riccati = RiccatiMpc::lti(&a, &b, &w, 5).expect("valid");
    let stage = Stage::linear(a.clone(), b.clone()).expect("valid");
    assert!(matches!(
        riccati.update(&vec![stage.clone(); 4]).unwrap_err(),
        MpcError::DimensionMismatch { what: "stages", .. }
    ));
    let wide = Stage::linear(a.clone(), DMatrix::zeros(2, 2)).expect("valid");
    assert!(matches!(
        riccati.shift(&wide).unwrap_err(),
        MpcError::StageDimensionMismatch { what: "B", .. }
    ));
    let pred = Prediction::lti(&a, &b, 5).expect("valid");
    let broken = Prediction {
        d_bar: DVector::zeros(3),
        ..pred.clone()
    };
    assert_eq!(
        broken
            .predict(&DVector::zeros(2), &DVector::zeros(5))
            .unwrap_err(),
        MpcError::DimensionMismatch {
            what: "d_bar",
            expected: (10, 1),
            got: (3, 1)
        }
    );
    let broken = Prediction {
        b_bar: DMatrix::zeros(4, 5),
        ..pred
    };
    assert!(matches!(
        broken
            .predict(&DVector::zeros(2), &DVector::zeros(5))
            .unwrap_err(),
        MpcError::DimensionMismatch { what: "b_bar", .. }
    ));
}

/// DARE failures say that the DARE failed, why, and what to change.
#[test]
fn dare_failures_name_the_dare_the_cause_and_the_fix() {
    let (a, b, w) = lesson();
    let zero = DMatrix::zeros(2, 2);
    // Q = 0: the double integrator's mode λ = 1 is not in the cost.
    let err = solve_dare(&a, &b, &zero, &w.r).unwrap_err();
    assert_eq!(
        err,
        MpcError::UndetectableMode {
            eigenvalue_re: 1.0,
            eigenvalue_im: 0.0
        }
    );
    let msg = err.to_string();
    assert!(
        msg.contains("DARE") && msg.contains("Q = 0") && msg.contains("weight"),
        "{msg}"
    );
    assert_eq!(lqr_gain(&a, &b, &zero, &w.r).unwrap_err(), err);
    assert_eq!(
        Weights::dare_terminal(&a, &b, zero.clone(), w.r.clone()).unwrap_err(),
        err
    );
    // Q and R 600 orders of magnitude apart.
    let err = solve_dare(&a, &b, &(&w.q * 1e300), &(&w.r * 1e-300)).unwrap_err();
    assert!(matches!(err, MpcError::DareOverflow { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(
        msg.contains("DARE") && msg.contains("ratio of Q to R") && msg.contains("1e301"),
        "{msg}"
    );
    assert!(!msg.contains("0000000000"), "{msg}");
    // Both huge (or both tiny) is no problem: only the ratio matters.
    let base = lqr_gain(&a, &b, &w.q, &w.r).expect("solvable");
    for c in [1e-300, 1e300] {
        let k = lqr_gain(&a, &b, &(&w.q * c), &(&w.r * c)).expect("homogeneous");
        assert!((&k - &base).amax() <= 1e-14 * base.amax(), "c {c:e}");
    }
    // Options out of range.
    for options in [
        DareOptions {
            max_iterations: 0,
            ..DareOptions::default()
        },
        DareOptions {
            max_iterations: usize::MAX,
            ..DareOptions::default()
        },
        DareOptions {
            tolerance: f64::NAN,
            ..DareOptions::default()
        },
    ] {
        assert!(matches!(
            solve_dare_with(&a, &b, &w.q, &w.r, &options).unwrap_err(),
            MpcError::InvalidSetting { .. }
        ));
    }
    // An uncontrollable unstable mode.
    let a2 = DMatrix::from_diagonal(&DVector::from_vec(vec![2.0, 0.5]));
    let b2 = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
    assert!(matches!(
        solve_dare(&a2, &b2, &w.q, &w.r).unwrap_err(),
        MpcError::NotStabilizable { .. }
    ));
}

/// Finite input whose products leave f64 is an error, not a silent NaN.
#[test]
fn overflowing_products_are_errors() {
    let (_, b, w) = lesson();
    let a = DMatrix::identity(2, 2) * 1e200;
    let err = Prediction::lti(&a, &b, 5).unwrap_err();
    assert!(matches!(err, MpcError::Overflow { .. }), "{err:?}");
    assert!(err.to_string().contains("horizon"), "{err}");
    let err = CondensedMpc::lti(&a, &b, &w, 5).unwrap_err();
    assert!(matches!(err, MpcError::Overflow { .. }), "{err:?}");
    let err = RiccatiMpc::lti(&a, &b, &w, 5).unwrap_err();
    assert!(matches!(err, MpcError::Overflow { .. }), "{err:?}");
}

/// Values that break things: NaN, ±inf, ±1e300, a subnormal-scale 1e-300 and zero.
fn bad_value() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(0.0),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(-1e300),
        Just(1e300),
        Just(1e-300),
    ]
}

/// Moderate entries with up to two bad values at random places: a third of the cases
/// clean (they reach the solves), the others hostile in one or two entries.
fn entries(len: usize) -> impl Strategy<Value = Vec<f64>> {
    (
        proptest::collection::vec(-2.0f64..2.0, len),
        proptest::collection::vec((0..len, bad_value()), 0..3),
    )
        .prop_map(|(mut values, bad)| {
            for (i, v) in bad {
                values[i] = v;
            }
            values
        })
}

fn horizon() -> impl Strategy<Value = usize> {
    prop_oneof![
        8 => 1usize..6,
        1 => Just(0usize),
        1 => Just(usize::MAX),
        1 => Just(MAX_HORIZON + 1),
    ]
}

fn seeded(cases: u32) -> Config {
    Config {
        cases,
        rng_algorithm: RngAlgorithm::ChaCha,
        rng_seed: RngSeed::Fixed(0x0bad_5eed),
        failure_persistence: None,
        ..Config::default()
    }
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

proptest! {
    #![proptest_config(seeded(1000))]

    /// Random small sizes and horizons (with a few absurd ones), random entries: every
    /// public constructor returns `Ok` or a typed `Err` and never panics; what solves
    /// returns finite numbers.
    #[test]
    fn no_public_constructor_panics(
        nx in 1usize..4,
        nu in 1usize..3,
        n in horizon(),
        values in entries(48),
        diagonal in any::<bool>(),
    ) {
        let mut next = values.iter().copied().cycle();
        let mut fill = |r: usize, c: usize| DMatrix::from_fn(r, c, |_, _| next.next().unwrap_or(0.0));
        let a = fill(nx, nx);
        let b = fill(nx, nu);
        let (q, r) = if diagonal {
            (DMatrix::from_diagonal(&fill(nx, 1).column(0).abs()),
             DMatrix::from_diagonal(&fill(nu, 1).column(0).abs()))
        } else {
            let cq = fill(nx, nx);
            let cr = fill(nu, nu);
            (&cq * cq.transpose(), &cr * cr.transpose())
        };
        let x = DVector::from_column_slice(fill(nx, 1).as_slice());

        let _ = check_stabilizable(&a, &b);
        if let Ok(dare) = solve_dare(&a, &b, &q, &r) {
            prop_assert!(finite(dare.p.as_slice()) && finite(dare.k.as_slice()));
        }
        let _ = Prediction::lti(&a, &b, n);
        let Ok(w) = Weights::new(q.clone(), r.clone(), q.clone()) else {
            return Ok(());
        };
        let _ = Fallback::new(nu, n);
        let _ = RecedingHorizonLoop::with_dims(nx, nu, n);
        let _ = RiccatiMpc::new(nx, nu, n, &w);
        let _ = ConstrainedMpc::new(nx, nu, n, &w, QpSettings::default());
        if let Ok(mut mpc) = CondensedMpc::lti(&a, &b, &w, n) {
            if let Ok(u) = mpc.solve(&x, None) {
                prop_assert!(finite(u.as_slice()), "condensed U* {u}");
            }
            let mut u = DVector::zeros(nu);
            let _ = mpc.first_move_into(&x, None, &mut u);
        }
        if let Ok(mut riccati) = RiccatiMpc::lti(&a, &b, &w, n) {
            let mut u = DVector::zeros(nu);
            if riccati.first_move_into(&x, None, &mut u).is_ok() {
                prop_assert!(finite(u.as_slice()), "Riccati u {u}");
            }
        }
        let interior = QpSettings { solver: QpSolver::InteriorPoint, ..QpSettings::default() };
        for settings in [QpSettings::default(), interior] {
            if let Ok(mut qp) = ConstrainedMpc::lti(&a, &b, &w, n, settings) {
                let c = ConstraintSet::none()
                    .with_input_box(DVector::from_element(nu, -1.0), DVector::from_element(nu, 1.0));
                if let Ok(s) = qp.solve(&x, None, &c) {
                    if s.status.is_usable() {
                        prop_assert!(finite(s.u.as_slice()), "QP u {}", s.u);
                    }
                }
            }
        }
    }
}

/// A solution buffer of the wrong sizes is resized, not indexed out of range: every QP path
/// (no limit active, the active set, the interior point) gives the same result as `solve`.
#[test]
fn solve_into_a_buffer_of_other_sizes_resizes_it() {
    let (a, b, w) = lesson();
    let n = 10;
    let state_box = |v: f64| {
        (
            DVector::from_vec(vec![-10.0, -v]),
            DVector::from_vec(vec![10.0, v]),
        )
    };
    let (lo, hi) = state_box(100.0);
    let wide = ConstraintSet::none()
        .with_input_box(
            DVector::from_element(1, -100.0),
            DVector::from_element(1, 100.0),
        )
        .with_state_box(lo, hi);
    let input_held = wide.clone().with_input_box(
        DVector::from_element(1, -0.5),
        DVector::from_element(1, 0.5),
    );
    let (lo, hi) = state_box(0.02);
    let state_held = input_held.clone().with_state_box(lo, hi);
    let x = DVector::from_vec(vec![1.0, 0.0]);
    for c in [&wide, &input_held, &state_held] {
        let settings = QpSettings {
            solver: QpSolver::InteriorPoint,
            warm_start: false,
            ..QpSettings::default()
        };
        let mut qp = ConstrainedMpc::lti(&a, &b, &w, n, settings.clone()).expect("valid");
        let expected = qp.solve(&x, None, c).expect("valid");
        // One recursion, the active set's few, the interior point's many.
        let path = match expected.iterations {
            1 => 0,
            2..=4 => 1,
            _ => 2,
        };
        let kind = [&wide, &input_held, &state_held]
            .iter()
            .position(|k| std::ptr::eq(*k, c));
        assert_eq!(Some(path), kind, "{} iterations", expected.iterations);
        let mut qp = ConstrainedMpc::lti(&a, &b, &w, n, settings).expect("valid");
        for sizes in [(1, 1, 1), (n + 3, 2, 1), (0, 0, 0)] {
            let mut out = recede_mpc::QpSolution::sized(sizes.0, sizes.1, sizes.2);
            qp.solve_into(&x, None, c, &mut out).expect("valid");
            assert_eq!((out.u.len(), out.predicted.len()), (n, 2 * n));
            assert_eq!((&out.u, out.status), (&expected.u, expected.status));
        }
    }
}
