//! Integration of the full nonlinear dynamics `q̈ = ABA(q, q̇, τ)` under a zero-order-hold
//! torque: classical RK4 with `substeps` steps per control period.
//!
//! Joint configurations are integrated with [`Dynamics::integrate`]: every supported joint
//! (revolute, prismatic, continuous) is an abelian Lie group, so the RK4 tangent increments
//! compose exactly as in a vector space.
use crate::dynamics::Dynamics;
use crate::error::DynamicsError;
use nalgebra::DVector;

/// Most RK4 steps per control period. RK4's error falls as `(ts / substeps)⁴`: past a few
/// tens of substeps rounding dominates, and the bound keeps one period's work finite.
pub const MAX_SUBSTEPS: usize = 1000;

/// `ts` finite and positive, `substeps` in `1 ..= MAX_SUBSTEPS`.
pub fn check_period(ts: f64, substeps: usize) -> Result<(), DynamicsError> {
    if !(ts.is_finite() && ts > 0.0) {
        return Err(DynamicsError::InvalidParameter {
            what: "ts",
            value: ts,
            requirement: "finite and > 0 (s)",
        });
    }
    if substeps == 0 {
        return Err(DynamicsError::InvalidParameter {
            what: "substeps",
            value: 0.0,
            requirement: ">= 1",
        });
    }
    if substeps > MAX_SUBSTEPS {
        return Err(DynamicsError::TooLarge {
            what: "substeps",
            value: substeps,
            max: MAX_SUBSTEPS,
            fix: "RK4 is accurate to rounding with far fewer: use 1 to 20",
        });
    }
    Ok(())
}

/// One control period `ts` of the nonlinear flow `Φ_ts(q, v, τ)` with `τ` held constant,
/// by `substeps` RK4 steps. Returns `(q⁺, v⁺)`.
pub fn rk4_step(
    dynamics: &mut dyn Dynamics,
    q: &DVector<f64>,
    v: &DVector<f64>,
    tau: &DVector<f64>,
    ts: f64,
    substeps: usize,
) -> Result<(DVector<f64>, DVector<f64>), DynamicsError> {
    check_period(ts, substeps)?;
    let h = ts / substeps as f64;
    let mut q = q.clone();
    let mut v = v.clone();
    for _ in 0..substeps {
        let a1 = dynamics.aba(&q, &v, tau)?;
        let v1 = v.clone();

        let q2 = dynamics.integrate(&q, &(&v1 * (0.5 * h)))?;
        let v2 = &v + &a1 * (0.5 * h);
        let a2 = dynamics.aba(&q2, &v2, tau)?;

        let q3 = dynamics.integrate(&q, &(&v2 * (0.5 * h)))?;
        let v3 = &v + &a2 * (0.5 * h);
        let a3 = dynamics.aba(&q3, &v3, tau)?;

        let q4 = dynamics.integrate(&q, &(&v3 * h))?;
        let v4 = &v + &a3 * h;
        let a4 = dynamics.aba(&q4, &v4, tau)?;

        let dq = (&v1 + &v2 * 2.0 + &v3 * 2.0 + &v4) * (h / 6.0);
        let dv = (&a1 + &a2 * 2.0 + &a3 * 2.0 + &a4) * (h / 6.0);
        q = dynamics.integrate(&q, &dq)?;
        v += dv;
    }
    if q.iter().chain(v.iter()).any(|x| !x.is_finite()) {
        return Err(DynamicsError::NonFiniteResult { what: "RK4 step" });
    }
    Ok((q, v))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::joint1dof::LessonJoint;

    #[test]
    fn rk4_is_exact_on_the_double_integrator() {
        // Constant torque: q(t) is a quadratic, integrated exactly by RK4 (up to rounding).
        let mut joint = LessonJoint::new(2.0).unwrap();
        let q = DVector::from_element(1, 0.1);
        let v = DVector::from_element(1, -0.3);
        let tau = DVector::from_element(1, 1.5);
        let ts = 0.02;
        let (q1, v1) = rk4_step(&mut joint, &q, &v, &tau, ts, 3).unwrap();
        let a = 1.5 / 2.0;
        assert!((q1[0] - (0.1 - 0.3 * ts + 0.5 * a * ts * ts)).abs() < 1e-16);
        assert!((v1[0] - (-0.3 + a * ts)).abs() < 1e-16);
    }

    #[test]
    fn rejects_bad_period_and_substeps() {
        let mut joint = LessonJoint::new(1.0).unwrap();
        let z = DVector::zeros(1);
        for ts in [0.0, -0.01, f64::NAN, f64::INFINITY] {
            match rk4_step(&mut joint, &z, &z, &z, ts, 1) {
                Err(DynamicsError::InvalidParameter {
                    what: "ts",
                    value,
                    requirement: "finite and > 0 (s)",
                }) => assert_eq!(value.to_bits(), ts.to_bits()),
                other => panic!("ts = {ts}: {other:?}"),
            }
        }
        assert!(matches!(
            rk4_step(&mut joint, &z, &z, &z, 0.01, 0),
            Err(DynamicsError::InvalidParameter {
                what: "substeps",
                value: 0.0,
                requirement: ">= 1",
            })
        ));
        // A wrong-sized state reaches the dynamics, which names it.
        assert!(matches!(
            rk4_step(&mut joint, &DVector::zeros(2), &z, &z, 0.01, 1),
            Err(DynamicsError::DimensionMismatch {
                what: "q",
                expected: 1,
                got: 2
            })
        ));
    }
}
