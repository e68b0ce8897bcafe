//! Time-varying linearization along a trajectory, on the closed-form planar 2-link arm
//! (no Python): the discrete defect's order in Ts and the second-order accuracy of
//! `A_k δx + B_k δu + d_k`.
use nalgebra::DVector;
use recede_robot::linearization::linearize_trajectory;
use recede_robot::simulate::rk4_step;
use recede_robot::{Dynamics, NominalTrajectory, PlanarTwoLink, Sinusoid};

fn nominal(arm: &PlanarTwoLink, ts: f64, duration: f64) -> NominalTrajectory {
    let path = Sinusoid {
        center: DVector::from_vec(vec![0.3, 0.5]),
        amplitude: DVector::from_vec(vec![0.4, 0.3]),
        frequency: DVector::from_vec(vec![0.7, 1.1]),
    };
    NominalTrajectory::sample(arm, &path, ts, (duration / ts).round() as usize + 1).unwrap()
}

/// Largest defect entry, and largest change of the nominal state over one period.
fn max_defect(ts: f64) -> (f64, f64) {
    let mut arm = PlanarTwoLink::default();
    let nominal = nominal(&arm, ts, 1.0);
    let lin = linearize_trajectory(&mut arm, &nominal, 4).unwrap();
    let defect = lin.stages.iter().map(|s| s.d.amax()).fold(0.0, f64::max);
    let step = (0..nominal.len() - 1)
        .map(|k| {
            (&nominal.q[k + 1] - &nominal.q[k])
                .amax()
                .max((&nominal.v[k + 1] - &nominal.v[k]).amax())
        })
        .fold(0.0, f64::max);
    (defect, step)
}

#[test]
fn defect_is_small_and_shrinks_at_least_quadratically() {
    let ((d1, step1), (d2, _), (d3, _)) = (max_defect(0.01), max_defect(0.005), max_defect(0.0025));
    // Holding τ* for a period misses the nominal's varying acceleration: the velocity miss is
    // O(Ts²) (position O(Ts³)) while the state moves O(Ts) per period, so halving Ts divides
    // the defect by ~4.
    assert!(
        d1 < 0.1 * step1,
        "defect {d1:e} against a per-period change of {step1:e}"
    );
    assert!(
        d1 / d2 > 3.5 && d2 / d3 > 3.5,
        "ratios {} {}",
        d1 / d2,
        d2 / d3
    );
}

/// `e(ε) = [Φ(x* ⊕ εδx, τ* + εδu) ⊖ x*_{k+1}] − [A_k εδx + B_k εδu + d_k]` at stage `k`.
fn prediction_error(ts: f64, k: usize, eps: f64) -> DVector<f64> {
    let mut arm = PlanarTwoLink::default();
    let nominal = nominal(&arm, ts, 0.2);
    let lin = linearize_trajectory(&mut arm, &nominal, 4).unwrap();
    let stage = &lin.stages[k];
    let dx = DVector::from_vec(vec![0.7, -0.4, 1.0, 0.3]) * eps;
    let du = DVector::from_vec(vec![2.0, -1.5]) * eps;
    let q = arm
        .integrate(&nominal.q[k], &dx.rows(0, 2).into_owned())
        .unwrap();
    let v = &nominal.v[k] + dx.rows(2, 2);
    let (q1, v1) = rk4_step(&mut arm, &q, &v, &(&lin.tau[k] + &du), ts, 4).unwrap();
    let mut actual = DVector::zeros(4);
    actual
        .rows_mut(0, 2)
        .copy_from(&arm.difference(&nominal.q[k + 1], &q1).unwrap());
    actual.rows_mut(2, 2).copy_from(&(v1 - &nominal.v[k + 1]));
    actual - (&stage.a * &dx + &stage.b * &du + &stage.d)
}

#[test]
fn affine_model_predicts_the_nonlinear_step_to_second_order() {
    // e(ε) = ε E₁ + ε² E₂ + …: E₁ is the ZOH's Jacobian error, (A_k, B_k) being the exponential
    // of the Jacobian at the node rather than the Jacobian of the flow over the period, so
    // E₁ = O(Ts²); what remains is second order in the deviation.
    for k in [0, 13, 27] {
        // Stage k at 5 ms and stage 2k at 2.5 ms start at the same time.
        let e1 = |ts: f64, k: usize| prediction_error(ts, k, 1e-6) / 1e-6;
        let (j1, j2) = (e1(0.005, k).amax(), e1(0.0025, 2 * k).amax());
        assert!(
            j1 / j2 > 3.5,
            "stage {k}: Jacobian error {j1:e} → {j2:e} when Ts halves"
        );
        assert!(j1 < 1e-3, "stage {k}: Jacobian error {j1:e}");
        let first = e1(0.005, k);
        let remainder = |eps: f64| (prediction_error(0.005, k, eps) - &first * eps).amax();
        let (r1, r2, r3) = (remainder(1e-2), remainder(5e-3), remainder(2.5e-3));
        assert!(
            r1 / r2 > 3.5 && r2 / r3 > 3.5,
            "stage {k}: remainders {r1:e} {r2:e} {r3:e}"
        );
    }
}
