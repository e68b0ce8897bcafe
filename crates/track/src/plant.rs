//! The robot as the plant of a receding-horizon loop: the full nonlinear dynamics, not the
//! linearization the controller predicts with.

use nalgebra::DVector;
use recede_mpc::receding::{LoopError, Plant};
use recede_robot::simulate::{
    check_period, damping_substeps, rk4_step_with_friction, JointFriction,
};
use recede_robot::{Dynamics, DynamicsError};

/// The robot as a plant of the receding-horizon loop: the full nonlinear dynamics of a
/// [`Dynamics`] backend, integrated by [`rk4_step_with_friction`] over each control period,
/// with an optional constant torque bias (`disturbance`) added to the commanded input and an
/// optional joint friction (viscous and smooth Coulomb, [`JointFriction`]) inside the
/// right-hand side: `q̈ = ABA(q, v, u + disturbance − b v − f_c tanh(v / v_s))`. A period
/// takes `substeps` RK4 steps, or more where a joint's damping needs them to stay stable
/// ([`recede_robot::simulate::damping_substeps`]).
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
    /// Joint friction of the plant, one per joint ([`recede_robot::simulate::joint_frictions`]);
    /// empty for none.
    pub friction: Vec<JointFriction>,
    tau: DVector<f64>,
}

impl<D: Dynamics> RobotPlant<D> {
    /// A plant at `(q, v)` with period `ts` and `substeps` RK4 steps per period (at most
    /// [`recede_robot::simulate::MAX_SUBSTEPS`]).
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
            friction: Vec::new(),
            tau: DVector::zeros(nv),
        })
    }

    /// The plant's acceleration at its state under the applied torque `u`:
    /// `q̈ = ABA(q, v, u + disturbance − b v − f_c tanh(v / v_s))`, what a period starts with.
    pub fn acceleration(&mut self, u: &DVector<f64>) -> Result<DVector<f64>, DynamicsError> {
        let nv = self.dynamics.nv();
        if u.len() != nv || self.disturbance.len() != nv {
            return Err(DynamicsError::DimensionMismatch {
                what: "u",
                expected: nv,
                got: u.len(),
            });
        }
        let mut tau = u + &self.disturbance;
        for (i, f) in self.friction.iter().enumerate().take(nv) {
            tau[i] += f.torque(self.v[i]);
        }
        self.dynamics.aba(&self.q, &self.v, &tau)
    }

    /// Advance one period holding `u` (plus the disturbance, with the friction).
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
        // The fields are public: sizes set after `new` are checked here.
        for (what, x) in [
            ("disturbance", &self.disturbance),
            ("torque buffer", &self.tau),
        ] {
            if x.len() != nv {
                return Err(DynamicsError::DimensionMismatch {
                    what,
                    expected: nv,
                    got: x.len(),
                });
            }
        }
        self.tau.copy_from(u);
        self.tau += &self.disturbance;
        // A light joint's damping can need more substeps than asked for (RK4 is only
        // conditionally stable against it).
        let substeps = self.substeps.max(damping_substeps(
            &mut self.dynamics,
            &self.q,
            &self.friction,
            self.ts,
        )?);
        let (q, v) = rk4_step_with_friction(
            &mut self.dynamics,
            &self.q,
            &self.v,
            &self.tau,
            &self.friction,
            self.ts,
            substeps,
        )?;
        self.q = q;
        self.v = v;
        Ok(())
    }
}

/// The plant of a receding-horizon loop: measures the exact state `[q; v]`, applies `u` for
/// one period.
impl<D: Dynamics> Plant for RobotPlant<D> {
    fn nx(&self) -> usize {
        self.dynamics.nq() + self.dynamics.nv()
    }
    fn nu(&self) -> usize {
        self.dynamics.nv()
    }
    fn measure(&mut self, x: &mut DVector<f64>) -> Result<(), LoopError> {
        let nq = self.q.len();
        if x.len() != nq + self.v.len() {
            return Err(LoopError::DimensionMismatch {
                what: "measured state",
                expected: nq + self.v.len(),
                got: x.len(),
            });
        }
        x.rows_mut(0, nq).copy_from(&self.q);
        x.rows_mut(nq, self.v.len()).copy_from(&self.v);
        Ok(())
    }
    fn apply(&mut self, u: &DVector<f64>) -> Result<(), LoopError> {
        self.step(u).map_err(LoopError::plant)
    }
}
