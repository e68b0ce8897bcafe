//! Time-varying linearization of the rigid-body dynamics along a nominal trajectory.
//!
//! For nodes `k = 0 … K−1` of a nominal `(q*_k, v*_k, a*_k)` sampled at `Ts`:
//!
//! ```text
//! τ*_k  = RNEA(q*_k, v*_k, a*_k)                                  nominal torque
//! Ac_k  = [[0, I], [∂q̈/∂q, ∂q̈/∂v]],  Bc_k = [[0], [M⁻¹(q*_k)]]     at (q*_k, v*_k, τ*_k)
//! A_k   = e^{Ac_k Ts},  B_k = ∫₀^Ts e^{Ac_k s} ds Bc_k             zero-order hold
//! d_k   = Φ_Ts(x*_k, τ*_k) ⊖ x*_{k+1}                              discrete defect
//! ```
//!
//! so that deviations `δx_k = x_k ⊖ x*_k`, `δu_k = u_k − τ*_k` obey
//! `δx_{k+1} ≈ A_k δx_k + B_k δu_k + d_k` to second order in `(δx, δu)`.
//!
//! `Φ_Ts` is one control period of the nonlinear flow with `τ*_k` held (RK4, see
//! [`crate::simulate`]); `⊖` is [`Dynamics::difference`] on `q` and plain subtraction on `v`.
//! Holding `τ*_k` does not keep the robot on the nominal, because `a*` varies within the
//! period: `d_k` is that miss, `O(Ts²)` in position for a smooth nominal. The continuous
//! affine term `c = f(x*_k, τ*_k) − ẋ*_k` vanishes at the node by construction of `τ*_k`, so
//! its ZOH image carries no information that `d_k` does not.
use crate::dynamics::Dynamics;
use crate::error::DynamicsError;
use crate::simulate::{check_period, rk4_step};
use crate::trajectory::NominalTrajectory;
use nalgebra::{DMatrix, DVector};
use recede_zoh::{Discretize, Stage};

/// Per-stage discrete models along a nominal.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearizedTrajectory {
    pub ts: f64,
    /// `τ*_k` for every node of the nominal.
    pub tau: Vec<DVector<f64>>,
    /// `(A_k, B_k, d_k)` for `k = 0 … len − 2` (stage `k` maps node `k` to node `k + 1`).
    pub stages: Vec<Stage>,
}

/// One stage `(A_k, B_k, d_k)` at node `k` (`k + 1 < nominal.len()`), given `τ*_k`.
pub fn linearize_stage(
    dynamics: &mut dyn Dynamics,
    nominal: &NominalTrajectory,
    k: usize,
    tau_k: &DVector<f64>,
    substeps: usize,
) -> Result<Stage, DynamicsError> {
    check_stage_index(nominal, k)?;
    let lin = dynamics.linearize(&nominal.q[k], &nominal.v[k], tau_k)?;
    let nv = dynamics.nv();
    let (mut a, mut b) = (DMatrix::zeros(2 * nv, 2 * nv), DMatrix::zeros(2 * nv, nv));
    recede_zoh::SecondOrderZoh::new(nv, nv)?
        .discretize_into(&lin.ac, &lin.bc, nominal.ts, &mut a, &mut b)?;
    let d = discrete_defect(dynamics, nominal, k, tau_k, substeps)?;
    Ok(Stage { a, b, d })
}

/// Stage `k` needs nodes `k` and `k + 1` in every column of the nominal.
fn check_stage_index(nominal: &NominalTrajectory, k: usize) -> Result<(), DynamicsError> {
    if nominal.has_stage(k) {
        return Ok(());
    }
    Err(DynamicsError::DimensionMismatch {
        what: "stage index (needs node k + 1)",
        expected: nominal.len().saturating_sub(1),
        got: k,
    })
}

/// `v` of `nv` entries: `v_end − v*_{k+1}` subtracts it.
fn check_velocity(what: &'static str, v: &DVector<f64>, nv: usize) -> Result<(), DynamicsError> {
    if v.len() == nv {
        return Ok(());
    }
    Err(DynamicsError::DimensionMismatch {
        what,
        expected: nv,
        got: v.len(),
    })
}

/// `d_k = Φ_Ts(x*_k, τ*_k) ⊖ x*_{k+1}` (`k + 1 < nominal.len()`).
pub fn discrete_defect(
    dynamics: &mut dyn Dynamics,
    nominal: &NominalTrajectory,
    k: usize,
    tau_k: &DVector<f64>,
    substeps: usize,
) -> Result<DVector<f64>, DynamicsError> {
    check_stage_index(nominal, k)?;
    let nv = dynamics.nv();
    check_velocity("nominal v", &nominal.v[k + 1], nv)?;
    let (q_end, v_end) = rk4_step(
        dynamics,
        &nominal.q[k],
        &nominal.v[k],
        tau_k,
        nominal.ts,
        substeps,
    )?;
    let dq = dynamics.difference(&nominal.q[k + 1], &q_end)?;
    check_velocity("difference result", &dq, nv)?;
    check_velocity("RK4 velocity", &v_end, nv)?;
    let mut d = DVector::zeros(2 * nv);
    d.rows_mut(0, nv).copy_from(&dq);
    d.rows_mut(nv, nv).copy_from(&(v_end - &nominal.v[k + 1]));
    Ok(d)
}

/// `d_k` for every stage `k = 0 … len − 2` at once: the RK4 steps of all stages advance
/// together, so a batching backend makes `4 · substeps` calls in all instead of per stage.
/// Equal to [`discrete_defect`] stage by stage.
pub fn discrete_defects(
    dynamics: &mut dyn Dynamics,
    nominal: &NominalTrajectory,
    tau: &[DVector<f64>],
    substeps: usize,
) -> Result<Vec<DVector<f64>>, DynamicsError> {
    let ts = nominal.ts;
    check_period(ts, substeps)?;
    nominal.check(&*dynamics)?;
    let stages = nominal.len().saturating_sub(1);
    if tau.len() < stages {
        return Err(DynamicsError::DimensionMismatch {
            what: "tau* (one per stage)",
            expected: stages,
            got: tau.len(),
        });
    }
    let nv = dynamics.nv();
    let h = ts / substeps as f64;
    let mut q: Vec<DVector<f64>> = nominal.q[..stages].to_vec();
    let mut v: Vec<DVector<f64>> = nominal.v[..stages].to_vec();
    let accelerations = |dynamics: &mut dyn Dynamics, q: &[DVector<f64>], v: &[DVector<f64>]| {
        let points: Vec<_> = (0..stages)
            .map(|k| (q[k].clone(), v[k].clone(), tau[k].clone()))
            .collect();
        let a = dynamics.aba_batch(&points)?;
        if a.len() != stages {
            return Err(DynamicsError::DimensionMismatch {
                what: "forward dynamics results (one per stage)",
                expected: stages,
                got: a.len(),
            });
        }
        for x in &a {
            check_velocity("forward dynamics result", x, nv)?;
        }
        Ok(a)
    };
    for _ in 0..substeps {
        // The same stages as `rk4_step`, for all stages at once.
        let a1 = accelerations(dynamics, &q, &v)?;
        let v1 = v.clone();
        let q2 = (0..stages)
            .map(|k| dynamics.integrate(&q[k], &(&v1[k] * (0.5 * h))))
            .collect::<Result<Vec<_>, _>>()?;
        let v2: Vec<_> = (0..stages).map(|k| &v[k] + &a1[k] * (0.5 * h)).collect();
        let a2 = accelerations(dynamics, &q2, &v2)?;
        let q3 = (0..stages)
            .map(|k| dynamics.integrate(&q[k], &(&v2[k] * (0.5 * h))))
            .collect::<Result<Vec<_>, _>>()?;
        let v3: Vec<_> = (0..stages).map(|k| &v[k] + &a2[k] * (0.5 * h)).collect();
        let a3 = accelerations(dynamics, &q3, &v3)?;
        let q4 = (0..stages)
            .map(|k| dynamics.integrate(&q[k], &(&v3[k] * h)))
            .collect::<Result<Vec<_>, _>>()?;
        let v4: Vec<_> = (0..stages).map(|k| &v[k] + &a3[k] * h).collect();
        let a4 = accelerations(dynamics, &q4, &v4)?;
        for k in 0..stages {
            let dq = (&v1[k] + &v2[k] * 2.0 + &v3[k] * 2.0 + &v4[k]) * (h / 6.0);
            let dv = (&a1[k] + &a2[k] * 2.0 + &a3[k] * 2.0 + &a4[k]) * (h / 6.0);
            q[k] = dynamics.integrate(&q[k], &dq)?;
            v[k] += dv;
        }
    }
    (0..stages)
        .map(|k| {
            if q[k].iter().chain(v[k].iter()).any(|x| !x.is_finite()) {
                return Err(DynamicsError::NonFiniteResult {
                    what: "RK4 step of the discrete defect",
                });
            }
            let dq = dynamics.difference(&nominal.q[k + 1], &q[k])?;
            check_velocity("difference result", &dq, nv)?;
            let mut d = DVector::zeros(2 * nv);
            d.rows_mut(0, nv).copy_from(&dq);
            d.rows_mut(nv, nv).copy_from(&(&v[k] - &nominal.v[k + 1]));
            Ok(d)
        })
        .collect()
}

/// Linearize and discretize the whole nominal: one batched RNEA, one batched linearization,
/// the batched discrete defects ([`discrete_defects`]), then the ZOH of each stage.
pub fn linearize_trajectory(
    dynamics: &mut dyn Dynamics,
    nominal: &NominalTrajectory,
    substeps: usize,
) -> Result<LinearizedTrajectory, DynamicsError> {
    if nominal.len() < 2 {
        return Err(DynamicsError::DimensionMismatch {
            what: "nominal nodes (at least 2)",
            expected: 2,
            got: nominal.len(),
        });
    }
    let tau = nominal.inverse_dynamics(dynamics)?;
    crate::trajectory::check_torques(&tau, nominal.len(), dynamics.nv())?;
    let lin_points: Vec<_> = (0..nominal.len() - 1)
        .map(|k| (nominal.q[k].clone(), nominal.v[k].clone(), tau[k].clone()))
        .collect();
    let continuous = dynamics.linearize_batch(&lin_points)?;
    if continuous.len() != lin_points.len() {
        return Err(DynamicsError::DimensionMismatch {
            what: "linearizations (one per stage)",
            expected: lin_points.len(),
            got: continuous.len(),
        });
    }
    let defects = discrete_defects(dynamics, nominal, &tau, substeps)?;
    let nv = dynamics.nv();
    let mut zoh = recede_zoh::SecondOrderZoh::new(nv, nv)?;
    let mut stages = Vec::with_capacity(continuous.len());
    for (lin, d) in continuous.iter().zip(defects) {
        let mut a = DMatrix::zeros(2 * nv, 2 * nv);
        let mut b = DMatrix::zeros(2 * nv, nv);
        zoh.discretize_into(&lin.ac, &lin.bc, nominal.ts, &mut a, &mut b)?;
        stages.push(Stage { a, b, d });
    }
    Ok(LinearizedTrajectory {
        ts: nominal.ts,
        tau,
        stages,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{PlanarTwoLink, Sinusoid};

    #[test]
    fn batched_defects_equal_per_stage_defects() {
        let mut arm = PlanarTwoLink::default();
        let path = Sinusoid {
            center: DVector::from_vec(vec![0.2, -0.3]),
            amplitude: DVector::from_vec(vec![0.5, 0.4]),
            frequency: DVector::from_vec(vec![0.8, 1.3]),
        };
        let nominal = NominalTrajectory::sample(&arm, &path, 0.01, 30).unwrap();
        let tau = nominal.inverse_dynamics(&mut arm).unwrap();
        let batched = discrete_defects(&mut arm, &nominal, &tau, 3).unwrap();
        assert_eq!(batched.len(), nominal.len() - 1);
        for (k, d) in batched.iter().enumerate() {
            let single = discrete_defect(&mut arm, &nominal, k, &tau[k], 3).unwrap();
            // Same arithmetic in the same order: bitwise equal.
            assert_eq!(d, &single, "stage {k}");
        }
    }
}
