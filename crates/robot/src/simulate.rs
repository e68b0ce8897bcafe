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

/// Velocity scale `v_s` of the smooth Coulomb model `−f_c tanh(v / v_s)` (rad/s): above a
/// few `v_s` the torque is `−f_c sign(v)`. The discontinuous `sign` would make the right-hand
/// side of `q̈` non-Lipschitz at `v = 0`, where RK4 loses its order and chatters; `tanh` keeps
/// it smooth at the price of a slip of `v_s` under a torque below `f_c`.
pub const COULOMB_VELOCITY_SCALE: f64 = 1e-3;

/// Joint friction of a simulated plant, the same on every joint: viscous damping `b`
/// (N·m·s/rad) and smooth Coulomb friction `f_c` (N·m), the joint torque
/// `τ_f(v) = −b v − f_c tanh(v / v_s)` with `v_s` = [`COULOMB_VELOCITY_SCALE`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointFriction {
    /// Viscous damping `b` (N·m·s/rad), `>= 0`.
    pub damping: f64,
    /// Coulomb friction `f_c` (N·m), `>= 0`.
    pub coulomb: f64,
}

impl JointFriction {
    /// No friction (`b = f_c = 0`).
    pub const NONE: Self = Self {
        damping: 0.0,
        coulomb: 0.0,
    };

    /// Both coefficients finite and `>= 0`.
    pub fn check(&self) -> Result<(), DynamicsError> {
        for (what, value) in [
            ("damping", self.damping),
            ("Coulomb friction", self.coulomb),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(DynamicsError::InvalidParameter {
                    what,
                    value,
                    requirement: "finite and >= 0",
                });
            }
        }
        Ok(())
    }

    /// Whether both coefficients are zero.
    pub fn is_none(&self) -> bool {
        self.damping == 0.0 && self.coulomb == 0.0
    }

    /// The friction torque of one joint at velocity `v`: `−b v − f_c tanh(v / v_s)`.
    pub fn torque(&self, v: f64) -> f64 {
        -self.damping * v - self.coulomb * (v / COULOMB_VELOCITY_SCALE).tanh()
    }

    /// `τ + τ_f(v)` into `out`.
    fn add_to(&self, tau: &DVector<f64>, v: &DVector<f64>, out: &mut DVector<f64>) {
        for i in 0..out.len() {
            out[i] = tau[i] + self.torque(v[i]);
        }
    }
}

/// `ABA(q, v, τ + τ_f(v))`, with `τ + τ_f(v)` written into `tau_eff`.
fn aba_with_friction(
    dynamics: &mut dyn Dynamics,
    q: &DVector<f64>,
    v: &DVector<f64>,
    tau: &DVector<f64>,
    friction: &JointFriction,
    tau_eff: &mut DVector<f64>,
) -> Result<DVector<f64>, DynamicsError> {
    if friction.is_none() || tau.len() != v.len() || tau_eff.len() != v.len() {
        // A wrong-sized v or τ reaches the dynamics, which names it.
        return dynamics.aba(q, v, tau);
    }
    friction.add_to(tau, v, tau_eff);
    dynamics.aba(q, v, tau_eff)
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
    rk4_step_with_friction(dynamics, q, v, tau, &JointFriction::NONE, ts, substeps)
}

/// [`rk4_step`] with the joint friction torque `τ_f(v)` of `friction` added to `τ` inside
/// the right-hand side, `q̈ = ABA(q, v, τ + τ_f(v))`, evaluated at every RK4 stage.
/// With [`JointFriction::NONE`] it is [`rk4_step`], bit for bit.
pub fn rk4_step_with_friction(
    dynamics: &mut dyn Dynamics,
    q: &DVector<f64>,
    v: &DVector<f64>,
    tau: &DVector<f64>,
    friction: &JointFriction,
    ts: f64,
    substeps: usize,
) -> Result<(DVector<f64>, DVector<f64>), DynamicsError> {
    check_period(ts, substeps)?;
    friction.check()?;
    let h = ts / substeps as f64;
    let mut q = q.clone();
    let mut v = v.clone();
    let mut tau_eff = tau.clone();
    for _ in 0..substeps {
        let a1 = aba_with_friction(dynamics, &q, &v, tau, friction, &mut tau_eff)?;
        let v1 = v.clone();

        let q2 = dynamics.integrate(&q, &(&v1 * (0.5 * h)))?;
        let v2 = &v + &a1 * (0.5 * h);
        let a2 = aba_with_friction(dynamics, &q2, &v2, tau, friction, &mut tau_eff)?;

        let q3 = dynamics.integrate(&q, &(&v2 * (0.5 * h)))?;
        let v3 = &v + &a2 * (0.5 * h);
        let a3 = aba_with_friction(dynamics, &q3, &v3, tau, friction, &mut tau_eff)?;

        let q4 = dynamics.integrate(&q, &(&v3 * h))?;
        let v4 = &v + &a3 * h;
        let a4 = aba_with_friction(dynamics, &q4, &v4, tau, friction, &mut tau_eff)?;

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
    fn friction_torque_is_viscous_plus_smooth_coulomb() {
        let f = JointFriction {
            damping: 2.0,
            coulomb: 0.5,
        };
        assert_eq!(f.torque(0.0), 0.0);
        // Far above v_s the Coulomb part is −f_c sign(v).
        assert!((f.torque(1.0) - (-2.0 - 0.5)).abs() < 1e-15);
        assert!((f.torque(-1.0) - (2.0 + 0.5)).abs() < 1e-15);
        let vs = COULOMB_VELOCITY_SCALE;
        assert!((f.torque(vs) - (-2.0 * vs - 0.5 * 1f64.tanh())).abs() < 1e-15);
        assert!(JointFriction::NONE.is_none() && !f.is_none());
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            let f = JointFriction {
                damping: bad,
                coulomb: 0.0,
            };
            assert!(matches!(
                f.check(),
                Err(DynamicsError::InvalidParameter {
                    what: "damping",
                    ..
                })
            ));
        }
    }

    #[test]
    fn no_friction_is_rk4_bit_for_bit() {
        let mut joint = LessonJoint::new(2.0).unwrap();
        let q = DVector::from_element(1, 0.1);
        let v = DVector::from_element(1, -0.3);
        let tau = DVector::from_element(1, 1.5);
        let a = rk4_step(&mut joint, &q, &v, &tau, 0.01, 4).unwrap();
        let b = rk4_step_with_friction(&mut joint, &q, &v, &tau, &JointFriction::NONE, 0.01, 4)
            .unwrap();
        assert_eq!(a, b);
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
