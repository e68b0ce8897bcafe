//! The native `integrate`, `difference` and `neutral` against Pinocchio's own
//! `pin.integrate`, `pin.difference`, `pin.neutral`, on every arm (Kinova has three
//! continuous joints: nq = 9, nv = 6).
mod common;

use common::{max_abs, uniform, Arm, ARMS, KINOVA};
use nalgebra::{DMatrix, DVector};
use rand_chacha::ChaCha8Rng;
use recede_pinocchio::{PinocchioError, PinocchioModel};
use recede_robot::{Dynamics, DynamicsError, JointKind};
use std::f64::consts::PI;

/// Unit roundoff `2⁻⁵³`.
const U: f64 = f64::EPSILON / 2.0;

/// The round trips `q ⊕ (q1 ⊖ q)` and `(q ⊕ d) ⊖ q` round an angle of up to 2π twice:
/// measured ≤ 4·u (one ulp of a π-sized angle) over 200 points: 12·u.
const ROUND_TRIP_TOL: f64 = 12.0 * U;

/// A configuration built from angles without the code under test: `(cos θ, sin θ)` for
/// continuous joints, `θ` otherwise.
fn configuration(model: &PinocchioModel, angles: &DVector<f64>) -> DVector<f64> {
    let mut q = DVector::zeros(model.nq());
    for j in model.joints() {
        let theta = angles[j.idx_v];
        if j.kind == JointKind::Continuous {
            q[j.idx_q] = theta.cos();
            q[j.idx_q + 1] = theta.sin();
        } else {
            q[j.idx_q] = theta;
        }
    }
    q
}

fn random_configurations(model: &PinocchioModel, rng: &mut ChaCha8Rng, n: usize) -> DMatrix<f64> {
    let cols: Vec<_> = (0..n)
        .map(|_| configuration(model, &uniform(rng, model.nv(), PI)))
        .collect();
    DMatrix::from_columns(&cols)
}

fn tangents(model: &PinocchioModel, rng: &mut ChaCha8Rng, n: usize, scale: f64) -> DMatrix<f64> {
    let cols: Vec<_> = (0..n).map(|_| uniform(rng, model.nv(), scale)).collect();
    DMatrix::from_columns(&cols)
}

fn check_arm(arm: &Arm, seed: u64) {
    let model = common::load(arm);
    let mut rng = common::rng(seed);
    let n = 50;
    assert_eq!(
        model.neutral(),
        model.pinocchio_neutral().expect("pin.neutral"),
        "{}",
        arm.name
    );

    // Steps up to 2π: continuous joints wrap around.
    let q = random_configurations(&model, &mut rng, n);
    let dq = tangents(&model, &mut rng, n, 2.0 * PI);
    let reference = model.pinocchio_integrate(&q, &dq).expect("pin.integrate");
    for k in 0..n {
        let ours = model
            .integrate(&q.column(k).into_owned(), &dq.column(k).into_owned())
            .expect("integrate");
        for j in model.joints() {
            let (ours, theirs) = (
                ours.rows(j.idx_q, j.nq),
                reference.column(k).rows(j.idx_q, j.nq).into_owned(),
            );
            if j.kind == JointKind::Continuous {
                // Rotations of unit vectors, renormalized differently: a few roundings on
                // each side (measured ≤ 2·u over 150 joints): 6·u.
                let err = max_abs((ours - &theirs).iter());
                assert!(
                    err <= 6.0 * U,
                    "{}: integrate of {} differs from pin.integrate by {err:e}",
                    arm.name,
                    j.name
                );
            } else {
                // q + δ on both sides: the same bits.
                assert_eq!(ours, theirs, "{}: integrate of {}", arm.name, j.name);
            }
        }
    }

    let q1 = random_configurations(&model, &mut rng, n);
    let reference = model.pinocchio_difference(&q, &q1).expect("pin.difference");
    for k in 0..n {
        let ours = model
            .difference(&q.column(k).into_owned(), &q1.column(k).into_owned())
            .expect("difference");
        for j in model.joints() {
            let (d, theirs) = (ours[j.idx_v], reference[(j.idx_v, k)]);
            if j.kind == JointKind::Continuous {
                // We take atan2 of the relative rotation; Pinocchio's SO(2) log takes acos
                // of its trace, conditioned like u/|sin Δθ|, plus the rounding of Δθ itself
                // (measured ≤ 1.3·u·(|Δθ| + 1/|sin Δθ|) over 150 joints): 4× that.
                let tol = 4.0 * U * (d.abs() + 1.0 / d.sin().abs());
                assert!(
                    (d - theirs).abs() <= tol,
                    "{}: difference of {} is {d} against pin.difference's {theirs}",
                    arm.name,
                    j.name
                );
            } else {
                // q1 − q0 on both sides: the same bits.
                assert_eq!(d, theirs, "{}: difference of {}", arm.name, j.name);
            }
        }
    }

    // q ⊕ (q1 ⊖ q) = q1 and (q ⊕ d) ⊖ q = d for |d| < π.
    let d = tangents(&model, &mut rng, n, 3.0);
    for k in 0..n {
        let (qk, q1k, dk) = (
            q.column(k).into_owned(),
            q1.column(k).into_owned(),
            d.column(k).into_owned(),
        );
        let back = model
            .integrate(&qk, &model.difference(&qk, &q1k).expect("diff"))
            .expect("int");
        assert!(
            max_abs((&back - &q1k).iter()) <= ROUND_TRIP_TOL,
            "{}: q ⊕ (q1 ⊖ q) ≠ q1",
            arm.name
        );
        let d_back = model
            .difference(&qk, &model.integrate(&qk, &dk).expect("int"))
            .expect("diff");
        assert!(
            max_abs((&d_back - &dk).iter()) <= ROUND_TRIP_TOL,
            "{}: (q ⊕ d) ⊖ q ≠ d",
            arm.name
        );
    }
}

#[test]
fn integrate_and_difference_agree_with_pinocchio_on_all_arms() {
    for (i, arm) in ARMS.iter().enumerate() {
        check_arm(arm, 500 + i as u64);
    }
}

#[test]
fn kinova_continuous_joints_have_two_coordinates_and_wrap() {
    let model = common::load(&KINOVA);
    assert_eq!((model.nq(), model.nv()), (9, 6));
    let kinds: Vec<_> = model.joints().iter().map(|j| j.kind).collect();
    use JointKind::{Continuous as C, Revolute as R};
    assert_eq!(kinds, [C, R, R, C, R, C]);
    let neutral = model.neutral();
    assert_eq!(
        neutral.as_slice(),
        &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0]
    );

    // A full turn of a continuous joint returns to the same configuration, and the
    // difference across the ±π cut is the short way round.
    let mut turn = DVector::zeros(6);
    turn[0] = 2.0 * PI;
    let q = model.integrate(&neutral, &turn).expect("integrate");
    // cos and sin of the rounded 2π (measured 2.2·u): 6·u.
    let err = max_abs((&q - &neutral).iter());
    assert!(err <= 6.0 * U, "a full turn moves q by {err:e}");
    let mut a = DVector::zeros(6);
    a[0] = PI - 0.1;
    let mut b = DVector::zeros(6);
    b[0] = -PI + 0.1;
    let (qa, qb) = (configuration(&model, &a), configuration(&model, &b));
    let d = model.difference(&qa, &qb).expect("difference");
    // The rounding of π ∓ 0.1 and of their cos and sin (measured 3.75·u): 12·u.
    assert!((d[0] - 0.2).abs() <= 12.0 * U, "short way round: {}", d[0]);
    // The result stays on the unit circle even from a slightly denormalized start.
    let mut off = neutral.clone();
    off[0] = 1.0 + 1e-6;
    let q = model
        .integrate(&off, &turn.map(|x| x / 7.0))
        .expect("integrate");
    // Divided by its hypot: a unit vector to two roundings (measured: exactly 1).
    assert!((q[0].hypot(q[1]) - 1.0).abs() <= 2.0 * U, "{q}");
}

#[test]
fn wrong_sizes_are_rejected() {
    let model = common::load(&KINOVA);
    let q = model.neutral();
    let short = DVector::zeros(5);
    assert!(matches!(
        model.integrate(&q, &short),
        Err(DynamicsError::DimensionMismatch {
            what: "dq",
            expected: 6,
            got: 5
        })
    ));
    assert!(matches!(
        model.difference(&short, &q),
        Err(DynamicsError::DimensionMismatch {
            what: "q0",
            expected: 9,
            got: 5
        })
    ));
    let mut out = vec![0.0; 8];
    let err = model
        .integrate_into(q.as_slice(), &[0.0; 6], &mut out)
        .expect_err("output one short");
    assert!(
        matches!(
            err,
            PinocchioError::DimensionMismatch {
                what: "output q",
                point: None,
                expected: 9,
                got: 8
            }
        ),
        "{err:?}"
    );
    let mut out = vec![0.0; 5];
    let err = model
        .difference_into(q.as_slice(), q.as_slice(), &mut out)
        .expect_err("output one short");
    assert!(
        matches!(
            err,
            PinocchioError::DimensionMismatch {
                what: "output dq",
                point: None,
                expected: 6,
                got: 5
            }
        ),
        "{err:?}"
    );
}
