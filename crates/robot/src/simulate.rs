//! Integration of the full nonlinear dynamics `q̈ = ABA(q, q̇, τ)` under a zero-order-hold
//! torque: classical RK4 with `substeps` steps per control period.
//!
//! Joint configurations are integrated with [`Dynamics::integrate`]: every supported joint
//! (revolute, prismatic, continuous) is an abelian Lie group, so the RK4 tangent increments
//! compose exactly as in a vector space.
use crate::dynamics::Dynamics;
use crate::error::DynamicsError;
use nalgebra::DVector;

/// `ts` finite and positive, `substeps` at least one.
pub(crate) fn check_period(ts: f64, substeps: usize) -> Result<(), DynamicsError> {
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

/// The robot as a plant of the receding-horizon loop: the full nonlinear dynamics of a
/// [`Dynamics`] backend, integrated by [`rk4_step`] over each control period, with an optional
/// torque disturbance added to the commanded input.
///
/// The measured state is `x = [q; v]` with `nq + nv` entries (configuration, not tangent).
pub struct RobotPlant<D: Dynamics> {
    pub dynamics: D,
    pub q: DVector<f64>,
    pub v: DVector<f64>,
    pub ts: f64,
    pub substeps: usize,
    /// Added to every applied input (N·m); zeros for none.
    pub disturbance: DVector<f64>,
    tau: DVector<f64>,
}

impl<D: Dynamics> RobotPlant<D> {
    /// A plant at `(q, v)` with period `ts` and `substeps` RK4 steps per period.
    pub fn new(
        dynamics: D,
        q: DVector<f64>,
        v: DVector<f64>,
        ts: f64,
        substeps: usize,
    ) -> Result<Self, DynamicsError> {
        let (nq, nv) = (dynamics.nq(), dynamics.nv());
        if q.len() != nq {
            return Err(DynamicsError::DimensionMismatch {
                what: "q",
                expected: nq,
                got: q.len(),
            });
        }
        if v.len() != nv {
            return Err(DynamicsError::DimensionMismatch {
                what: "v",
                expected: nv,
                got: v.len(),
            });
        }
        check_period(ts, substeps)?;
        Ok(Self {
            dynamics,
            q,
            v,
            ts,
            substeps,
            disturbance: DVector::zeros(nv),
            tau: DVector::zeros(nv),
        })
    }

    /// Advance one period holding `u` (plus the disturbance).
    pub fn step(&mut self, u: &DVector<f64>) -> Result<(), DynamicsError> {
        let nv = self.dynamics.nv();
        if u.len() != nv {
            return Err(DynamicsError::DimensionMismatch {
                what: "u",
                expected: nv,
                got: u.len(),
            });
        }
        if let Some(index) = u.iter().position(|x| !x.is_finite()) {
            return Err(DynamicsError::NonFinite { what: "u", index });
        }
        self.tau.copy_from(u);
        self.tau += &self.disturbance;
        let (q, v) = rk4_step(
            &mut self.dynamics,
            &self.q,
            &self.v,
            &self.tau,
            self.ts,
            self.substeps,
        )?;
        self.q = q;
        self.v = v;
        Ok(())
    }
}

/// The plant of a receding-horizon loop: measures the exact state `[q; v]`, applies `u` for
/// one period.
impl<D: Dynamics> recede_mpc::receding::Plant for RobotPlant<D> {
    fn nx(&self) -> usize {
        self.dynamics.nq() + self.dynamics.nv()
    }
    fn nu(&self) -> usize {
        self.dynamics.nv()
    }
    fn measure(&mut self, x: &mut DVector<f64>) -> Result<(), recede_mpc::receding::LoopError> {
        let nq = self.q.len();
        if x.len() != nq + self.v.len() {
            return Err(recede_mpc::receding::LoopError::DimensionMismatch {
                what: "measured state",
                expected: nq + self.v.len(),
                got: x.len(),
            });
        }
        x.rows_mut(0, nq).copy_from(&self.q);
        x.rows_mut(nq, self.v.len()).copy_from(&self.v);
        Ok(())
    }
    fn apply(&mut self, u: &DVector<f64>) -> Result<(), recede_mpc::receding::LoopError> {
        self.step(u).map_err(recede_mpc::receding::LoopError::plant)
    }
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
