//! Closed-loop joint tracking: LTV condensed MPC around a nominal trajectory, against the full
//! nonlinear dynamics.
//!
//! The nominal `(q*_k, v*_k, a*_k)` is the reference itself; `τ*_k = RNEA(q*_k, v*_k, a*_k)`.
//! At step `k` the controller works in deviation form
//!
//! ```text
//! δx_k = x_k ⊖ x*_k = [q_k ⊖ q*_k; v_k − v*_k],     δu = u − τ*
//! δx_{k+i+1} = A_{k+i} δx_{k+i} + B_{k+i} δu_{k+i} + d_{k+i},    i = 0 … N−1
//! ```
//!
//! with `(A_j, B_j)` the ZOH of the linearization at node `j` and `d_j` the discrete defect
//! (see [`recede_robot::linearization`]), minimizes the lesson's cost with reference
//! `δx = 0`, and applies `u_k = τ*_k + δu*_k`. The stage window slides with `k`: each step
//! linearizes and discretizes only node `k + N − 1`, the one that enters the horizon, and
//! the Riccati solver takes just that stage in ([`recede_mpc::RiccatiMpc::shift`]); the
//! condensed form rebuilds from the whole window. Only the first move `δu*_k` is computed
//! (for Riccati `K_0 δx_k + k_0`, no forward pass over the horizon). The defects depend on
//! the nominal alone and are computed once, in one batch, at construction. A stage's
//! linearization is taken from the nominal acceleration (`Dynamics::linearize_at_acceleration_into`:
//! with Pinocchio, the inverse-dynamics derivatives at `(q*_j, v*_j, a*_j)`, no forward
//! dynamics) and discretized by [`recede_zoh::SecondOrderZoh`] (the power recurrence of
//! `[[0, I], [Aq, Av]]`, no Padé solve).
//!
//! Options: the Riccati recursion instead of the condensed solve ([`Solver`]); the robot's
//! limits as a QP ([`ConstraintMode::Urdf`], see [`crate::limits`]); the first stage modelled
//! from the measured state, `(A, B)` at `(x_k, τ*_k + δu_{k−1})` and
//! `d = Φ_Ts(x_k, τ*_k + δu_{k−1}) ⊖ x*_{k+1} − A δx_k − B δu_{k−1}`, exact however far the
//! robot is from the nominal ([`Scenario::relinearize_first`]); the entering stages
//! prepared ahead on a second thread, with the same bits (
//! [`LtvTracker::enable_prefetch`], [`crate::prefetch`]).
//!
//! | symbol | meaning |
//! |---|---|
//! | `Ts`, `N` | control period, horizon (steps) |
//! | `Q = diag(w_q, w_v)`, `R = diag(w_τ)` | per-joint weights on position, velocity, torque deviation |
//! | `P` | terminal weight: `Q`, or the DARE solution of the first stage's `(A, B)` |
//! | `d_j` | discrete defect `Φ_Ts(x*_j, τ*_j) ⊖ x*_{j+1}` (zero when disabled) |
use nalgebra::{DMatrix, DVector};
use recede_mpc::receding::{Controller, LoopError, Plant};
use recede_mpc::{solve_dare, CondensedMpc, MpcError, RiccatiMpc, Stage, Weights};
use recede_robot::linearization::discrete_defects;
use recede_robot::simulate::{rk4_step, RobotPlant};
use recede_robot::{ContinuousLinearization, Dynamics, NominalTrajectory};
use std::collections::VecDeque;
use std::time::Instant;

pub use crate::lesson::Terminal;
pub use crate::limits::ConstraintMode;
pub use crate::limits::JointBounds;
use crate::limits::{outcome_name, status_name, ConstrainedStep, StepReport};
use crate::prefetch::{Prefetcher, StageSource, Take};
use recede_mpc::{QpFormulation, QpSettings};

/// Per-joint weights of the tracking cost.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrackWeights {
    /// On position deviation, per joint.
    pub position: Vec<f64>,
    /// On velocity deviation, per joint.
    pub velocity: Vec<f64>,
    /// On torque deviation from `τ*`, per joint.
    pub torque: Vec<f64>,
}

impl TrackWeights {
    /// Position and velocity weights on every joint; torque weights `torque / effort_i²`, so
    /// that each joint pays the same for the same fraction of its effort limit (a joint without
    /// a finite effort limit is weighted as if it had the largest limit of the others, or
    /// 100 N·m when none has one).
    pub fn normalized(
        model: &recede_robot::RobotModel,
        position: f64,
        velocity: f64,
        torque: f64,
    ) -> Self {
        let dof = model.dof();
        Self::normalized_per_joint(
            model,
            vec![position; dof],
            vec![velocity; dof],
            &vec![torque; dof],
        )
    }

    /// Per-joint weights, the torque weights `torque_i / effort_i²` (see [`Self::normalized`]).
    pub fn normalized_per_joint(
        model: &recede_robot::RobotModel,
        position: Vec<f64>,
        velocity: Vec<f64>,
        torque: &[f64],
    ) -> Self {
        let finite = |e: f64| e.is_finite() && e > 0.0;
        let fallback = model
            .joints
            .iter()
            .map(|j| j.limits.effort)
            .filter(|&e| finite(e))
            .fold(f64::NAN, f64::max);
        let fallback = if fallback.is_nan() { 100.0 } else { fallback };
        let torque = model
            .joints
            .iter()
            .zip(torque)
            .map(|(j, &w)| {
                let e = if finite(j.limits.effort) {
                    j.limits.effort
                } else {
                    fallback
                };
                w / (e * e)
            })
            .collect();
        Self {
            position,
            velocity,
            torque,
        }
    }

    /// The same three weights on every one of `dof` joints.
    pub fn uniform(dof: usize, position: f64, velocity: f64, torque: f64) -> Self {
        Self {
            position: vec![position; dof],
            velocity: vec![velocity; dof],
            torque: vec![torque; dof],
        }
    }
}

/// Time spent in the parts of one controller step, in microseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct StepTiming {
    /// Linearization of the node entering the horizon (and of the measured first stage,
    /// with [`Scenario::relinearize_first`]) on the step's thread.
    pub linearize_us: f64,
    /// Its zero-order hold.
    pub zoh_us: f64,
    /// The solver's update for the new window: condensed `H`, `F` and the Cholesky of
    /// `H`, or the Riccati recursion (`P_i`, `K_i`, feedforward); the constrained QP's
    /// update.
    pub build_us: f64,
    /// The first move `u_k` from the measured state (condensed: `U*`, then its first
    /// block; Riccati: `K_0 x + k_0`), or the constrained QP's solve.
    pub solve_us: f64,
    /// With prefetch: how long the step waited for the prefetch thread.
    pub wait_us: f64,
    /// With prefetch: the prefetch thread's linearization of the stages this step took (one
    /// in the steady state), run beside the steps (not part of the step's time).
    pub prefetch_linearize_us: f64,
    /// With prefetch: the prefetch thread's ZOH of those stages.
    pub prefetch_zoh_us: f64,
}

impl StepTiming {
    /// The parts on the step's own thread.
    pub fn total_us(&self) -> f64 {
        self.linearize_us + self.zoh_us + self.build_us + self.solve_us + self.wait_us
    }
}

/// Errors while setting up or running a tracker.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrackError {
    #[error("{what}: {message}")]
    Setting { what: &'static str, message: String },
    #[error(transparent)]
    Dynamics(#[from] recede_robot::DynamicsError),
    #[error(transparent)]
    Mpc(#[from] recede_mpc::MpcError),
    #[error(transparent)]
    Zoh(#[from] recede_zoh::ZohError),
}

/// Which solver computes `U*` of the tracking problem.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Solver {
    /// The lesson's condensed problem: `H`, `F`, Cholesky of `H`; O(N²) build.
    Condensed,
    /// Backward Riccati recursion of the same problem; O(N).
    Riccati,
}

impl Solver {
    pub fn name(self) -> &'static str {
        match self {
            Solver::Condensed => "condensed",
            Solver::Riccati => "riccati",
        }
    }
}

/// Which solver runs the QP of the constrained problem (`--constraints urdf`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum QpSolver {
    /// recede's interior point with one Riccati recursion per Newton step (O(N) per
    /// iteration); a torque-rate limit is passed to Clarabel.
    #[default]
    Ipm,
    /// Clarabel on the sparse QP (general sparse LDLᵀ).
    Clarabel,
    /// Clarabel on the lesson's condensed QP (`U` only, dense `H`; every soft state row is
    /// dense in `U`, ~40 ms per step on Panda at N = 20).
    ClarabelCondensed,
}

impl QpSolver {
    /// The solver alone, as the summary line prints it.
    pub fn label(self) -> &'static str {
        match self {
            QpSolver::Ipm => "riccati ipm",
            QpSolver::Clarabel => "clarabel",
            QpSolver::ClarabelCondensed => "clarabel, condensed",
        }
    }

    /// As `recede bench` names the run: `qp (…)`.
    pub fn name(self) -> String {
        format!("qp ({})", self.label())
    }

    /// The QP formulation that runs this solver.
    pub fn formulation(self) -> QpFormulation {
        match self {
            QpSolver::Ipm => QpFormulation::Riccati,
            QpSolver::Clarabel => QpFormulation::Sparse,
            QpSolver::ClarabelCondensed => QpFormulation::Condensed,
        }
    }
}

/// The solver state, built once and updated in place every step.
enum Backend {
    Condensed(Box<CondensedMpc>),
    Riccati(Box<RiccatiMpc>),
}

impl Backend {
    fn horizon(&self) -> usize {
        match self {
            Backend::Condensed(m) => m.horizon(),
            Backend::Riccati(m) => m.horizon(),
        }
    }

    fn update(&mut self, stages: &[Stage]) -> Result<(), MpcError> {
        match self {
            Backend::Condensed(m) => m.update_ltv(stages),
            Backend::Riccati(m) => m.update(stages),
        }
    }

    /// The window moved on by one stage since the last successful update: the Riccati
    /// recursion copies only the last stage; the condensed form rebuilds from `stages`.
    fn shift(&mut self, stages: &[Stage]) -> Result<(), MpcError> {
        match (self, stages.last()) {
            (Backend::Riccati(m), Some(entering)) => m.shift(entering),
            (m, _) => m.update(stages),
        }
    }

    /// The first move `u_k` alone: the receding horizon applies nothing else, and the
    /// Riccati recursion then skips the forward pass over the horizon.
    fn first_move_into(
        &mut self,
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
        u: &mut DVector<f64>,
    ) -> Result<(), MpcError> {
        match self {
            Backend::Condensed(m) => m.first_move_into(x, reference, u),
            Backend::Riccati(m) => m.first_move_into(x, reference, u),
        }
    }
}

/// The LTV MPC tracker of the module docs, as a [`Controller`] of the receding-horizon loop:
/// the condensed or Riccati solver ([`Solver`]), or the QP with the robot's limits after
/// [`LtvTracker::with_constraints`]. The measured state is `[q; v]` (`nq + nv` entries).
pub struct LtvTracker<D: Dynamics> {
    model: D,
    nominal: NominalTrajectory,
    tau_star: Vec<DVector<f64>>,
    /// `d_k` for every stage (zeros when the defect is left out).
    defects: Vec<DVector<f64>>,
    open_loop: bool,
    stages: VecDeque<Stage>,
    /// Buffers the entering stage is built in before it joins `stages`.
    spare_stage: Stage,
    /// The linearization of the entering node.
    lin: ContinuousLinearization,
    /// Node of the last stage in `stages`.
    next_node: usize,
    mpc: Backend,
    /// Whether `mpc` holds the factors of the current stage window (then a window that moves
    /// on by one stage is a [`Backend::shift`]).
    mpc_window_current: bool,
    zoh: recede_zoh::SecondOrderZoh,
    dx: DVector<f64>,
    /// Buffers of the deviation: the measured `q` and `q ⊖ q*_k`.
    q_measured: DVector<f64>,
    dq: DVector<f64>,
    /// The first move of the last solve, `δu_k = u_k − τ*_k`.
    du_first: DVector<f64>,
    /// Timing of the last step.
    pub timing: StepTiming,
    /// Model the first stage from the measured state rather than the nominal.
    relinearize_first: bool,
    substeps: usize,
    /// `u_{k−1} − τ*_{k−1}`, the last applied deviation.
    last_du: DVector<f64>,
    /// The QP with the robot's limits, when constrained.
    constrained: Option<ConstrainedStep>,
    /// What the constrained step did last (None when unconstrained).
    pub report: Option<StepReport>,
    weights: Weights,
    /// The thread that prepares the entering stages ahead ([`LtvTracker::enable_prefetch`]).
    prefetch: Option<Prefetcher>,
    /// Why the prefetch thread stopped delivering, if it did.
    prefetch_stopped: Option<String>,
}

impl<D: Dynamics> LtvTracker<D> {
    /// A tracker of `nominal` (at least `horizon + 1` nodes) with the horizon, weights,
    /// terminal weight, solver, defect and open-loop settings of `scenario`.
    pub fn new(
        mut model: D,
        nominal: NominalTrajectory,
        scenario: &Scenario,
    ) -> Result<Self, TrackError> {
        let (horizon, weights, substeps) = (scenario.horizon, &scenario.weights, scenario.substeps);
        let nv = model.nv();
        if horizon == 0 {
            return Err(TrackError::Setting {
                what: "horizon",
                message: "must be >= 1".into(),
            });
        }
        if nominal.len() <= horizon {
            return Err(TrackError::Setting {
                what: "nominal",
                message: format!(
                    "needs at least horizon + 1 = {} nodes, has {}",
                    horizon + 1,
                    nominal.len()
                ),
            });
        }
        for (what, w) in [
            ("position weights", &weights.position),
            ("velocity weights", &weights.velocity),
            ("torque weights", &weights.torque),
        ] {
            if w.len() != nv {
                return Err(TrackError::Setting {
                    what,
                    message: format!("expected {nv} values (one per joint), got {}", w.len()),
                });
            }
        }
        let tau_star = nominal.inverse_dynamics(&mut model)?;
        let nq = model.nq();
        let q = DMatrix::from_diagonal(&DVector::from_iterator(
            2 * nv,
            weights.position.iter().chain(&weights.velocity).copied(),
        ));
        let r = DMatrix::from_diagonal(&DVector::from_row_slice(&weights.torque));
        let mut zoh = recede_zoh::SecondOrderZoh::new(nv, nv);
        // The defect depends on the nominal alone: all stages in one batch, up front.
        let defects = if scenario.use_defect {
            discrete_defects(&mut model, &nominal, &tau_star, substeps)?
        } else {
            vec![DVector::zeros(2 * nv); nominal.len() - 1]
        };
        let mut stages = VecDeque::with_capacity(horizon + 1);
        for j in 0..horizon {
            stages.push_back(Self::stage(
                &mut model,
                &mut zoh,
                &nominal,
                &tau_star,
                &defects,
                j,
                &mut StepTiming::default(),
            )?);
        }
        let p = match scenario.terminal {
            Terminal::Q => q.clone(),
            Terminal::Dare => solve_dare(&stages[0].a, &stages[0].b, &q, &r)?.p,
        };
        let weights = Weights::new(q, r, p)?;
        let mpc = match scenario.solver {
            Solver::Condensed => Backend::Condensed(Box::new(CondensedMpc::ltv(
                stages.make_contiguous(),
                &weights,
            )?)),
            Solver::Riccati => Backend::Riccati(Box::new(RiccatiMpc::ltv(
                stages.make_contiguous(),
                &weights,
            )?)),
        };
        Ok(Self {
            model,
            nominal,
            tau_star,
            defects,
            open_loop: scenario.open_loop,
            spare_stage: stages[0].clone(),
            lin: ContinuousLinearization::zeros(nv),
            stages,
            next_node: horizon - 1,
            mpc,
            mpc_window_current: true,
            zoh,
            dx: DVector::zeros(2 * nv),
            q_measured: DVector::zeros(nq),
            dq: DVector::zeros(nv),
            du_first: DVector::zeros(nv),
            timing: StepTiming::default(),
            relinearize_first: scenario.relinearize_first,
            substeps,
            last_du: DVector::zeros(nv),
            constrained: None,
            report: None,
            weights,
            prefetch: None,
            prefetch_stopped: None,
        })
    }

    /// Constrain the tracker by `bounds` (effort hard; position and velocity soft), solving
    /// the QP with `settings`; the fallback LQR gain is that of the first stage.
    pub fn with_constraints(
        mut self,
        bounds: JointBounds,
        settings: QpSettings,
    ) -> Result<Self, TrackError> {
        let nv = self.model.nv();
        for (what, b) in [
            ("lower", &bounds.lower),
            ("upper", &bounds.upper),
            ("velocity", &bounds.velocity),
            ("effort", &bounds.effort),
        ] {
            if b.len() != nv {
                return Err(TrackError::Setting {
                    what: "bounds",
                    message: format!("{what}: expected {nv} values, got {}", b.len()),
                });
            }
        }
        let first = &self.stages[0];
        let lqr = solve_dare(&first.a, &first.b, &self.weights.q, &self.weights.r)?.k;
        self.constrained = Some(ConstrainedStep::new(
            nv,
            self.mpc.horizon(),
            &self.weights,
            bounds,
            lqr,
            settings,
        )?);
        Ok(self)
    }

    #[allow(clippy::too_many_arguments)]
    fn stage(
        model: &mut D,
        zoh: &mut recede_zoh::SecondOrderZoh,
        nominal: &NominalTrajectory,
        tau_star: &[DVector<f64>],
        defects: &[DVector<f64>],
        j: usize,
        timing: &mut StepTiming,
    ) -> Result<Stage, TrackError> {
        let nv = model.nv();
        let mut stage = Stage {
            a: DMatrix::zeros(2 * nv, 2 * nv),
            b: DMatrix::zeros(2 * nv, nv),
            d: DVector::zeros(2 * nv),
        };
        let mut lin = ContinuousLinearization::zeros(nv);
        fill_stage(
            model, &mut lin, zoh, nominal, tau_star, defects, j, &mut stage, timing,
        )?;
        Ok(stage)
    }

    /// Whether a prefetch thread prepares the entering stages ([`Self::enable_prefetch`];
    /// false again once it could not deliver one, see [`Self::prefetch_stopped`]).
    pub fn prefetching(&self) -> bool {
        self.prefetch.is_some()
    }

    /// Why the prefetch thread stopped delivering stages (the tracker then prepares them
    /// itself, with the same result), or `None`.
    pub fn prefetch_stopped(&self) -> Option<&str> {
        self.prefetch_stopped.as_deref()
    }

    /// Number of control steps the nominal supports (`len − N`).
    pub fn max_steps(&self) -> usize {
        self.nominal.len() - self.mpc.horizon()
    }

    pub fn nominal(&self) -> &NominalTrajectory {
        &self.nominal
    }

    /// `τ*_k` along the nominal.
    pub fn tau_star(&self) -> &[DVector<f64>] {
        &self.tau_star
    }

    pub fn horizon(&self) -> usize {
        self.mpc.horizon()
    }

    /// `δx = [q ⊖ q*_k; v − v*_k]` of a measured `x = [q; v]`.
    pub fn deviation(&self, k: usize, x: &DVector<f64>) -> Result<DVector<f64>, TrackError> {
        let (nq, nv) = (self.model.nq(), self.model.nv());
        let mut dx = DVector::zeros(2 * nv);
        let (mut q, mut dq) = (DVector::zeros(nq), DVector::zeros(nv));
        deviation_into(&self.model, &self.nominal, k, x, &mut q, &mut dq, &mut dx)?;
        Ok(dx)
    }

    /// Brings the stage window to `k … k+N−1`; returns how many stages entered.
    fn advance_window(&mut self, k: usize) -> Result<usize, TrackError> {
        let mut entered = 0;
        while self.next_node < k + self.mpc.horizon() - 1 {
            let j = self.next_node + 1;
            // Into the spare buffers first: a failed linearization or ZOH leaves the window
            // as it was, so that a retry of the step starts from it.
            let taken = self
                .prefetch
                .as_ref()
                .map(|p| p.take(j, &mut self.spare_stage, &mut self.timing));
            // A stage the thread cannot deliver is prepared here, and so are all later ones:
            // the same code on the same inputs (a deterministic failure fails here too).
            let from_thread = match taken {
                Some(Take::Ready(Ok(()))) => true,
                Some(Take::Ready(Err(e))) => {
                    self.stop_prefetch(format!("stage {j} failed on the thread: {e}"));
                    false
                }
                Some(Take::Unavailable(why)) => {
                    self.stop_prefetch(format!("stage {j}: {why}"));
                    false
                }
                None => false,
            };
            let filled = if from_thread {
                Ok(())
            } else {
                fill_stage(
                    &mut self.model,
                    &mut self.lin,
                    &mut self.zoh,
                    &self.nominal,
                    &self.tau_star,
                    &self.defects,
                    j,
                    &mut self.spare_stage,
                    &mut self.timing,
                )
            };
            if let Err(e) = filled {
                if entered > 0 {
                    // The window moved part of the way: more than one stage from `mpc`'s.
                    self.mpc_window_current = false;
                }
                return Err(e);
            }
            // The stage that leaves the horizon becomes the next spare (no allocation).
            let Some(left) = self.stages.pop_front() else {
                return Err(TrackError::Setting {
                    what: "horizon",
                    message: "empty stage window".into(),
                });
            };
            let entering = std::mem::replace(&mut self.spare_stage, left);
            self.stages.push_back(entering);
            self.next_node = j;
            entered += 1;
        }
        Ok(entered)
    }

    /// Drops the prefetch thread (it stops on its own) and records why.
    fn stop_prefetch(&mut self, why: String) {
        self.prefetch = None;
        self.prefetch_stopped = Some(why);
    }

    fn control_step(
        &mut self,
        k: usize,
        x: &DVector<f64>,
        u: &mut DVector<f64>,
    ) -> Result<(), TrackError> {
        self.timing = StepTiming::default();
        if k >= self.max_steps() {
            return Err(TrackError::Setting {
                what: "step",
                message: format!(
                    "step {k} is past the nominal's end ({} steps)",
                    self.max_steps()
                ),
            });
        }
        let (nq, nv) = (self.model.nq(), self.model.nv());
        if x.len() != nq + nv || u.len() != nv {
            return Err(TrackError::Setting {
                what: "state or input",
                message: format!(
                    "expected x of {} and u of {nv} entries, got {} and {}",
                    nq + nv,
                    x.len(),
                    u.len()
                ),
            });
        }
        if self.open_loop {
            u.copy_from(&self.tau_star[k]);
            return Ok(());
        }
        deviation_into(
            &self.model,
            &self.nominal,
            k,
            x,
            &mut self.q_measured,
            &mut self.dq,
            &mut self.dx,
        )?;
        let entered = if k > 0 { self.advance_window(k)? } else { 0 };
        if self.relinearize_first {
            self.mpc_window_current = false;
            self.measured_first_stage(k, x)?;
        }
        if let Some(constrained) = self.constrained.as_mut() {
            // The QP keeps its own factors; `mpc` is left behind the window.
            self.mpc_window_current = false;
            let report = constrained.step(
                k,
                self.stages.make_contiguous(),
                &self.dx,
                &self.nominal.theta,
                &self.nominal.v,
                &self.tau_star,
                u,
            );
            self.timing.solve_us = report.solve_us;
            self.timing.build_us = report.update_us;
            self.report = Some(report);
        } else {
            if entered > 0 || !self.mpc_window_current {
                let start = Instant::now();
                let window = self.stages.make_contiguous();
                let updated = if entered == 1 && self.mpc_window_current {
                    self.mpc.shift(window)
                } else {
                    self.mpc.update(window)
                };
                self.mpc_window_current = updated.is_ok();
                updated?;
                self.timing.build_us = start.elapsed().as_secs_f64() * 1e6;
            }
            let start = Instant::now();
            self.mpc
                .first_move_into(&self.dx, None, &mut self.du_first)?;
            self.timing.solve_us = start.elapsed().as_secs_f64() * 1e6;
            u.copy_from(&self.du_first);
            *u += &self.tau_star[k];
        }
        self.last_du.copy_from(u);
        self.last_du -= &self.tau_star[k];
        Ok(())
    }

    /// Replace the first stage by the model of the step from the measured state: the
    /// Jacobians at `(x_k, τ*_k + δu_g)` (δu_g the last applied deviation) and the nonlinear
    /// step from there, so that `A δx_k + B δu + d` is exact at `δu = δu_g` and first-order
    /// accurate around it however far `x_k` is from the nominal.
    fn measured_first_stage(&mut self, k: usize, x: &DVector<f64>) -> Result<(), TrackError> {
        let (nq, nv) = (self.model.nq(), self.model.nv());
        let start = Instant::now();
        let q = x.rows(0, nq).into_owned();
        let v = x.rows(nq, nv).into_owned();
        let u_guess = &self.tau_star[k] + &self.last_du;
        let lin = self.model.linearize(&q, &v, &u_guess)?;
        let (q1, v1) = rk4_step(
            &mut self.model,
            &q,
            &v,
            &u_guess,
            self.nominal.ts,
            self.substeps,
        )?;
        let dq1 = self.model.difference(&self.nominal.q[k + 1], &q1)?;
        let linearized = Instant::now();
        let stage = &mut self.stages[0];
        // The affine part comes from the nonlinear step below, not from c.
        self.zoh.discretize_into(
            &lin.ac,
            &lin.bc,
            self.nominal.ts,
            &mut stage.a,
            &mut stage.b,
        )?;
        stage.d.rows_mut(0, nv).copy_from(&dq1);
        stage
            .d
            .rows_mut(nv, nv)
            .copy_from(&(v1 - &self.nominal.v[k + 1]));
        stage.d -= &stage.a * &self.dx + &stage.b * &self.last_du;
        self.timing.linearize_us += (linearized - start).as_secs_f64() * 1e6;
        self.timing.zoh_us += linearized.elapsed().as_secs_f64() * 1e6;
        Ok(())
    }
}

/// `dx = [q ⊖ q*_k; v − v*_k]` of `x = [q; v]`, with `q` and `dq` as buffers (`nq`, `nv`):
/// allocation-free where the backend's `difference_into` is.
fn deviation_into<D: Dynamics>(
    model: &D,
    nominal: &NominalTrajectory,
    k: usize,
    x: &DVector<f64>,
    q: &mut DVector<f64>,
    dq: &mut DVector<f64>,
    dx: &mut DVector<f64>,
) -> Result<(), TrackError> {
    let (nq, nv) = (q.len(), dq.len());
    q.copy_from(&x.rows(0, nq));
    model.difference_into(&nominal.q[k], q, dq)?;
    dx.rows_mut(0, nv).copy_from(dq);
    let mut dv = dx.rows_mut(nv, nv);
    dv.copy_from(&x.rows(nq, nv));
    dv -= &nominal.v[k];
    Ok(())
}

/// Stage `j` into existing buffers (`lin` for the linearization): the linearization
/// crosses into the backend, the ZOH and the copy of `d_j` allocate nothing.
#[allow(clippy::too_many_arguments)]
pub(crate) fn fill_stage<D: Dynamics + ?Sized>(
    model: &mut D,
    lin: &mut ContinuousLinearization,
    zoh: &mut recede_zoh::SecondOrderZoh,
    nominal: &NominalTrajectory,
    tau_star: &[DVector<f64>],
    defects: &[DVector<f64>],
    j: usize,
    stage: &mut Stage,
    timing: &mut StepTiming,
) -> Result<(), TrackError> {
    let start = Instant::now();
    // τ* = RNEA(q*, v*, a*): the backend may linearize from a* (no forward dynamics).
    model.linearize_at_acceleration_into(
        &nominal.q[j],
        &nominal.v[j],
        &nominal.a[j],
        &tau_star[j],
        lin,
    )?;
    let linearized = Instant::now();
    // c = f(x*, τ*) − ẋ* vanishes at the node (τ* = RNEA): no affine term to discretize.
    zoh.discretize_into(&lin.ac, &lin.bc, nominal.ts, &mut stage.a, &mut stage.b)?;
    stage.d.copy_from(&defects[j]);
    timing.linearize_us += (linearized - start).as_secs_f64() * 1e6;
    timing.zoh_us += linearized.elapsed().as_secs_f64() * 1e6;
    Ok(())
}

impl<D: Dynamics> Controller for LtvTracker<D> {
    fn horizon(&self) -> usize {
        0
    }

    fn control(
        &mut self,
        k: usize,
        x: &DVector<f64>,
        _reference: &[DVector<f64>],
        u: &mut DVector<f64>,
    ) -> Result<(), LoopError> {
        self.control_step(k, x, u).map_err(LoopError::controller)
    }
}

impl<D: Dynamics> LtvTracker<D> {
    /// Prepare the stages that enter the horizon (linearization at the nominal node and
    /// ZOH) on a thread of their own, up to [`crate::prefetch::DEPTH`] stages ahead, while
    /// the steps run the recursion. The thread works on an independent instance of the
    /// tracker's model ([`Dynamics::duplicate`]); the moves are those of the tracker without
    /// prefetch, bit for bit, and a step waits only for what the thread has not finished.
    /// If the thread cannot deliver a stage, the tracker prepares the stages itself from
    /// then on ([`Self::prefetch_stopped`] says why). Errors (the tracker is unchanged): the
    /// backend cannot make a second instance, or the thread cannot start.
    pub fn enable_prefetch(&mut self) -> Result<(), TrackError> {
        let worker = self.model.duplicate()?.ok_or_else(|| TrackError::Setting {
            what: "prefetch",
            message: "this dynamics backend cannot make a second instance for the prefetch \
                      thread (Dynamics::duplicate): run without prefetch"
                .into(),
        })?;
        if (worker.nq(), worker.nv()) != (self.model.nq(), self.model.nv()) {
            return Err(TrackError::Setting {
                what: "prefetch",
                message: format!(
                    "the backend's second instance has nq = {}, nv = {}; the model has {}, {}",
                    worker.nq(),
                    worker.nv(),
                    self.model.nq(),
                    self.model.nv()
                ),
            });
        }
        let source = StageSource {
            nominal: self.nominal.clone(),
            tau_star: self.tau_star.clone(),
            defects: self.defects.clone(),
        };
        self.prefetch = Some(Prefetcher::spawn(
            worker,
            source,
            self.next_node + 1,
            &self.spare_stage,
        )?);
        self.prefetch_stopped = None;
        Ok(())
    }
}

/// Normally distributed samples by Box–Muller from a seeded generator.
pub struct Gaussian {
    rng: rand_chacha::ChaCha8Rng,
}

impl Gaussian {
    pub fn new(seed: u64) -> Self {
        use rand::SeedableRng;
        Self {
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// One sample of N(0, 1).
    pub fn sample(&mut self) -> f64 {
        use rand::RngExt;
        let u1: f64 = 1.0 - self.rng.random::<f64>(); // (0, 1]: ln stays finite
        let u2: f64 = self.rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// A [`RobotPlant`] as a loop [`Plant`], with measurement noise and a random torque
/// disturbance on top of its constant one.
pub struct TrackedPlant<D: Dynamics> {
    pub plant: RobotPlant<D>,
    /// Standard deviation of the noise added to measured joint positions (rad) and
    /// velocities (rad/s).
    pub noise_std: f64,
    /// Standard deviation of a random torque disturbance drawn each period (N·m).
    pub random_disturbance_std: f64,
    constant_disturbance: DVector<f64>,
    gaussian: Gaussian,
}

impl<D: Dynamics> TrackedPlant<D> {
    pub fn new(
        plant: RobotPlant<D>,
        noise_std: f64,
        random_disturbance_std: f64,
        seed: u64,
    ) -> Self {
        let constant_disturbance = plant.disturbance.clone();
        Self {
            plant,
            noise_std,
            random_disturbance_std,
            constant_disturbance,
            gaussian: Gaussian::new(seed),
        }
    }
}

impl<D: Dynamics> Plant for TrackedPlant<D> {
    fn nx(&self) -> usize {
        self.plant.dynamics.nq() + self.plant.dynamics.nv()
    }
    fn nu(&self) -> usize {
        self.plant.dynamics.nv()
    }
    fn measure(&mut self, x: &mut DVector<f64>) -> Result<(), LoopError> {
        let (nq, nv) = (self.plant.dynamics.nq(), self.plant.dynamics.nv());
        if self.noise_std > 0.0 {
            let dq = DVector::from_iterator(
                nv,
                (0..nv).map(|_| self.noise_std * self.gaussian.sample()),
            );
            let q = self
                .plant
                .dynamics
                .integrate(&self.plant.q, &dq)
                .map_err(LoopError::plant)?;
            x.rows_mut(0, nq).copy_from(&q);
            for i in 0..nv {
                x[nq + i] = self.plant.v[i] + self.noise_std * self.gaussian.sample();
            }
        } else {
            x.rows_mut(0, nq).copy_from(&self.plant.q);
            x.rows_mut(nq, nv).copy_from(&self.plant.v);
        }
        Ok(())
    }
    fn apply(&mut self, u: &DVector<f64>) -> Result<(), LoopError> {
        if self.random_disturbance_std > 0.0 {
            for i in 0..self.plant.disturbance.len() {
                self.plant.disturbance[i] = self.constant_disturbance[i]
                    + self.random_disturbance_std * self.gaussian.sample();
            }
        }
        self.plant.step(u).map_err(LoopError::plant)
    }
}

/// Shape of the tracking reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ReferenceKind {
    /// `θ_i(t) = home_i + a_i sin(2π f t)`, `a_i` clipped to the joint's position range.
    Sine,
    /// Minimum-jerk moves home → home + a → home − a → home, each lasting `1 / (2f)`.
    Minjerk,
}

/// A tracking run: reference, controller, plant and disturbances.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Scenario {
    pub ts: f64,
    pub horizon: usize,
    pub duration: f64,
    /// RK4 steps per control period, in the plant and in the discrete defect.
    pub substeps: usize,
    pub reference: ReferenceKind,
    /// rad (per joint, before clipping to the limits).
    pub amplitude: f64,
    /// Hz.
    pub frequency: f64,
    pub weights: TrackWeights,
    pub terminal: Terminal,
    pub solver: Solver,
    /// Limits in the optimization: the URDF's (a QP), or none (closed-form solvers).
    pub constraints: ConstraintMode,
    /// Back-off of the soft position and velocity limits in the QP, as a fraction of each
    /// limit (see [`JointBounds::margin`]).
    pub limit_margin: f64,
    /// Largest torque change between two periods (N·m), when constrained.
    pub torque_rate: Option<f64>,
    /// Solver of the QP.
    pub qp_solver: QpSolver,
    /// Interior-point iteration limit of the QP.
    pub qp_max_iterations: u32,
    /// Time limit of one QP solve (s).
    pub qp_time_limit: f64,
    /// Model the first stage of every horizon from the measured state (Jacobians and one
    /// nonlinear step there) instead of from the nominal: exact where the robot is far from
    /// the nominal, e.g. while torque limits hold it back.
    pub relinearize_first: bool,
    /// Prepare the entering stages on a second thread ([`LtvTracker::enable_prefetch`]):
    /// the same moves, a shorter step on a machine with a core to spare.
    pub prefetch: bool,
    /// Put the discrete defect `d_k` in the prediction model.
    pub use_defect: bool,
    /// Apply `τ*` without feedback.
    pub open_loop: bool,
    /// Initial position offset on every joint (rad).
    pub offset: f64,
    /// Constant torque disturbance on every joint (N·m).
    pub disturbance: f64,
    /// Standard deviation of a random torque disturbance drawn every period (N·m).
    pub random_disturbance: f64,
    /// Standard deviation of measurement noise on positions (rad) and velocities (rad/s).
    pub noise: f64,
    /// Plant masses and inertias scaled by this factor (1 = no mismatch).
    pub mismatch: f64,
    /// Payload mass at the last link of the plant (kg).
    pub payload: f64,
    pub seed: u64,
    /// Tracking errors are summarized over `t ≥ settle_time` (s).
    pub settle_time: f64,
}

impl Scenario {
    /// The default scenario of `recede track` for `model`: [`Self::default_for`] with the
    /// torque weights normalized by each joint's effort limit ([`TrackWeights::normalized`]).
    pub fn for_robot(model: &recede_robot::RobotModel) -> Self {
        let mut scenario = Self::default_for(model.dof());
        scenario.weights = TrackWeights::normalized(
            model,
            DEFAULT_POSITION_WEIGHT,
            DEFAULT_VELOCITY_WEIGHT,
            DEFAULT_TORQUE_WEIGHT,
        );
        scenario
    }

    /// The default scenario of `recede track` for `dof` joints: Ts = 5 ms, N = 20, a 0.3 rad,
    /// 0.5 Hz sinusoid on every joint around home, 0.05 rad initial offset, 3 s, URDF limits in
    /// a QP. Without a model the torque weight is the same on every joint (that of an 87 N·m
    /// joint); [`Self::for_robot`] normalizes it per joint.
    pub fn default_for(dof: usize) -> Self {
        Self {
            ts: 0.005,
            horizon: 20,
            duration: 3.0,
            substeps: 4,
            reference: ReferenceKind::Sine,
            amplitude: 0.3,
            frequency: 0.5,
            weights: TrackWeights::uniform(
                dof,
                DEFAULT_POSITION_WEIGHT,
                DEFAULT_VELOCITY_WEIGHT,
                DEFAULT_TORQUE_WEIGHT / 87.0_f64.powi(2),
            ),
            terminal: Terminal::Q,
            solver: Solver::Condensed,
            constraints: ConstraintMode::Urdf,
            relinearize_first: false,
            prefetch: false,
            limit_margin: 0.02,
            torque_rate: None,
            qp_solver: QpSolver::Ipm,
            qp_max_iterations: 100,
            qp_time_limit: f64::INFINITY,
            use_defect: true,
            open_loop: false,
            offset: 0.05,
            disturbance: 0.0,
            random_disturbance: 0.0,
            noise: 0.0,
            mismatch: 1.0,
            payload: 0.0,
            seed: 1,
            settle_time: 1.0,
        }
    }

    /// Number of control steps: `duration / ts`, rounded.
    pub fn steps(&self) -> usize {
        (self.duration / self.ts).round() as usize
    }

    /// Checks every setting; the message says what is wrong.
    pub fn validate(&self, dof: usize) -> Result<(), TrackError> {
        let bad = |what: &'static str, message: String| Err(TrackError::Setting { what, message });
        let positive = [
            ("ts", self.ts),
            ("duration", self.duration),
            ("mismatch", self.mismatch),
        ];
        for (what, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(what, format!("{v} must be finite and > 0"));
            }
        }
        if self.duration / self.ts > MAX_STEPS as f64 {
            return bad(
                "duration",
                format!(
                    "{} s at Ts = {} s is more than {MAX_STEPS} steps",
                    self.duration, self.ts
                ),
            );
        }
        if self.horizon > MAX_HORIZON {
            return bad(
                "horizon",
                format!("{} is more than {MAX_HORIZON} steps", self.horizon),
            );
        }
        // Above the Nyquist frequency the sampled reference is meaningless.
        if self.frequency > 0.5 / self.ts {
            return bad(
                "frequency",
                format!(
                    "{} Hz is above the Nyquist frequency 1/(2 Ts) = {} Hz",
                    self.frequency,
                    0.5 / self.ts
                ),
            );
        }
        let non_negative = [
            ("amplitude", self.amplitude),
            ("frequency", self.frequency),
            ("noise", self.noise),
            ("payload", self.payload),
            ("random disturbance", self.random_disturbance),
            ("settle time", self.settle_time),
        ];
        for (what, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return bad(what, format!("{v} must be finite and >= 0"));
            }
        }
        for (what, v) in [("offset", self.offset), ("disturbance", self.disturbance)] {
            if !v.is_finite() {
                return bad(what, format!("{v} must be finite"));
            }
        }
        if self.horizon == 0 {
            return bad("horizon", "must be >= 1".into());
        }
        if !(self.limit_margin.is_finite() && (0.0..0.5).contains(&self.limit_margin)) {
            return bad(
                "limit margin",
                format!("{} must be in [0, 0.5)", self.limit_margin),
            );
        }
        if let Some(rate) = self.torque_rate {
            if !(rate.is_finite() && rate > 0.0) {
                return bad(
                    "torque rate",
                    format!("{rate} must be finite and > 0 (N·m per period)"),
                );
            }
        }
        if self.qp_max_iterations == 0 {
            return bad("QP iterations", "must be >= 1".into());
        }
        if self.qp_time_limit.is_nan() || self.qp_time_limit <= 0.0 {
            return bad(
                "QP time limit",
                format!("{} must be > 0 s", self.qp_time_limit),
            );
        }
        if self.substeps == 0 {
            return bad("substeps", "must be >= 1".into());
        }
        if self.steps() == 0 {
            return bad(
                "duration",
                format!(
                    "{} s is shorter than one period ({} s)",
                    self.duration, self.ts
                ),
            );
        }
        for (what, w, strict) in [
            ("position weights", &self.weights.position, false),
            ("velocity weights", &self.weights.velocity, false),
            ("torque weights", &self.weights.torque, true),
        ] {
            if w.len() != dof {
                return bad(
                    what,
                    format!("expected {dof} values (one per joint), got {}", w.len()),
                );
            }
            if let Some(x) = w
                .iter()
                .find(|x| !x.is_finite() || **x < 0.0 || (strict && **x <= 0.0))
            {
                return bad(
                    what,
                    format!(
                        "{x} must be finite and {}",
                        if strict { "> 0" } else { ">= 0" }
                    ),
                );
            }
        }
        Ok(())
    }
}

/// Largest number of control steps of one run.
pub const MAX_STEPS: usize = 10_000_000;
/// Largest horizon (the condensed problem holds `(N·nu)²` numbers).
pub const MAX_HORIZON: usize = 2_000;

/// Default weight on position deviation (per rad²).
pub const DEFAULT_POSITION_WEIGHT: f64 = 1e4;
/// Default weight on velocity deviation (per (rad/s)²).
pub const DEFAULT_VELOCITY_WEIGHT: f64 = 30.0;
/// Default weight on torque deviation relative to the effort limit (per (τ/τ_max)²).
pub const DEFAULT_TORQUE_WEIGHT: f64 = 50.0;

/// The reference of a scenario as a nominal over `steps + horizon + 1` nodes, checked against
/// the model's velocity and effort limits (positions are clipped by construction).
pub fn reference_nominal(
    model: &recede_robot::RobotModel,
    dynamics: &mut dyn Dynamics,
    home: &DVector<f64>,
    scenario: &Scenario,
) -> Result<NominalTrajectory, TrackError> {
    use recede_robot::trajectory::{first_limit_excess, sinusoid_within_limits};
    let margin = 0.02;
    let sine = sinusoid_within_limits(model, home, scenario.amplitude, scenario.frequency, margin)?;
    let nodes = scenario.steps() + scenario.horizon + 1;
    let nominal = match scenario.reference {
        ReferenceKind::Sine => NominalTrajectory::sample(dynamics, &sine, scenario.ts, nodes)?,
        ReferenceKind::Minjerk => {
            let a = &sine.amplitude;
            let path = recede_robot::MinimumJerk {
                waypoints: vec![home.clone(), home + a, home - a, home.clone()],
                // f = 0: no segment ever starts (the path rests at home).
                segment_duration: if scenario.frequency > 0.0 {
                    0.5 / scenario.frequency
                } else {
                    f64::INFINITY
                },
            };
            NominalTrajectory::sample(dynamics, &path, scenario.ts, nodes)?
        }
    };
    // With limits in the QP the reference must stay inside the backed-off velocity limits too.
    let mut checked = model.clone();
    if scenario.constraints == ConstraintMode::Urdf {
        for joint in &mut checked.joints {
            joint.limits.velocity *= 1.0 - scenario.limit_margin;
        }
    }
    if let Some(excess) = first_limit_excess(&checked, dynamics, &nominal)? {
        return Err(TrackError::Setting {
            what: "reference",
            message: format!(
                "it leaves the robot's limits: {excess}; lower --amplitude or --frequency"
            ),
        });
    }
    Ok(nominal)
}

/// Per-step log of a tracking run. Joint coordinates `θ` are `θ*_k + (q_k ⊖ q*_k)`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrackLog {
    pub t: Vec<f64>,
    pub q: Vec<DVector<f64>>,
    pub q_ref: Vec<DVector<f64>>,
    pub v: Vec<DVector<f64>>,
    pub v_ref: Vec<DVector<f64>>,
    pub u: Vec<DVector<f64>>,
    /// Wall time of the controller step (µs).
    pub step_us: Vec<f64>,
    pub timing: Vec<StepTiming>,
    /// What each constrained step did (None when unconstrained).
    pub reports: Vec<Option<StepReport>>,
}

/// Median, 99th percentile and maximum.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Percentiles {
    pub median: f64,
    pub p99: f64,
    pub max: f64,
}

impl Percentiles {
    pub fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Self::default();
        }
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let at = |p: f64| v[((p * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
        Self {
            median: at(0.5),
            p99: at(0.99),
            max: v[v.len() - 1],
        }
    }
}

/// A limit the plant exceeded.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Violation {
    pub joint: String,
    pub kind: String,
    pub step: usize,
    pub value: f64,
    pub limit: f64,
}

/// A soft state limit the QP had to relax.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SoftViolation {
    pub joint: String,
    /// `position` or `velocity`.
    pub kind: String,
    /// Control step at which it happened.
    pub step: usize,
    /// Horizon stage of the predicted state (1 = the next state).
    pub stage: usize,
    /// Size of the slack (rad or rad/s).
    pub slack: f64,
}

/// Figures of a tracking run (`summary.json`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrackSummary {
    pub robot: String,
    pub dof: usize,
    pub joint_names: Vec<String>,
    pub ts: f64,
    pub horizon: usize,
    pub steps: usize,
    /// Max over joints of `|q ⊖ q*|` for `t ≥ settle_time`.
    pub max_tracking_error_rad: f64,
    /// Per joint, RMS of `q ⊖ q*` for `t ≥ settle_time`.
    pub rms_tracking_error_rad: Vec<f64>,
    /// Max over joints and steps of `|u| / effort limit`.
    pub max_torque_ratio: f64,
    /// Any position, velocity or effort limit exceeded by the plant.
    pub limits_violated: bool,
    /// The first violation of each joint and kind.
    pub violations: Vec<Violation>,
    /// Steps at which the QP had an active constraint.
    pub constraint_active_steps: usize,
    /// Count of each QP status (`solved`, `almost_solved`, `max_iterations`, `time_limit`,
    /// `infeasible`, `numerical_error`).
    pub qp_status: std::collections::BTreeMap<String, usize>,
    /// Count of what was applied (`solved`, `almost_solved`, `shifted_plan`, `clamped_lqr`).
    pub applied: std::collections::BTreeMap<String, usize>,
    /// Steps that applied a fallback (shifted plan or clamped LQR).
    pub fallback_count: usize,
    /// Steps whose QP Clarabel solved: all with `--qp-solver clarabel`; with `ipm`, those
    /// with a torque-rate limit or that the interior point handed over.
    pub qp_by_clarabel: usize,
    /// Median interior-point iterations per QP (0 without constraints).
    pub qp_iterations_median: u32,
    /// First step at which each joint needed slack on a soft limit.
    pub soft_limit_slack: Vec<SoftViolation>,
    pub step_time_us: Percentiles,
    pub linearize_us: Percentiles,
    pub zoh_us: Percentiles,
    pub build_us: Percentiles,
    pub solve_us: Percentiles,
    /// With prefetch: what the steps waited for the prefetch thread, and that thread's
    /// linearization and ZOH per step (one stage per step in the steady state).
    pub wait_us: Percentiles,
    pub prefetch_linearize_us: Percentiles,
    pub prefetch_zoh_us: Percentiles,
    /// With prefetch: why the thread stopped delivering stages during the run (the steps
    /// then prepared them themselves), or `None`.
    pub prefetch_stopped: Option<String>,
    pub settings: Scenario,
}

/// Times a controller's `control` calls.
struct Timed<'a, C> {
    inner: &'a mut C,
    last_us: f64,
}

impl<C: Controller> Controller for Timed<'_, C> {
    fn horizon(&self) -> usize {
        self.inner.horizon()
    }
    fn control(
        &mut self,
        k: usize,
        x: &DVector<f64>,
        reference: &[DVector<f64>],
        u: &mut DVector<f64>,
    ) -> Result<(), LoopError> {
        let start = Instant::now();
        let out = self.inner.control(k, x, reference, u);
        self.last_us = start.elapsed().as_secs_f64() * 1e6;
        out
    }
}

/// Run a scenario: `model` is the controller's dynamics, `plant` the simulated robot's (a
/// separate instance, possibly with mismatch). `progress(k)` is called after every step.
pub fn run_tracking<M: Dynamics, P: Dynamics>(
    robot: &recede_robot::RobotModel,
    robot_name: &str,
    model: M,
    plant: P,
    nominal: NominalTrajectory,
    scenario: &Scenario,
    mut progress: impl FnMut(usize),
) -> Result<(TrackLog, TrackSummary), TrackError> {
    let dof = robot.dof();
    scenario.validate(dof)?;
    let steps = scenario.steps();
    if (nominal.ts - scenario.ts).abs() > 1e-12 * scenario.ts {
        return Err(TrackError::Setting {
            what: "nominal",
            message: format!(
                "sampled at {} s but the scenario runs at Ts = {} s",
                nominal.ts, scenario.ts
            ),
        });
    }
    let mut tracker = LtvTracker::new(model, nominal, scenario)?;
    if scenario.prefetch && !scenario.open_loop {
        tracker.enable_prefetch()?;
    }
    if tracker.max_steps() < steps {
        return Err(TrackError::Setting {
            what: "nominal",
            message: format!(
                "covers {} steps with N = {}, the scenario needs {steps}",
                tracker.max_steps(),
                scenario.horizon
            ),
        });
    }
    if scenario.constraints == ConstraintMode::Urdf && !scenario.open_loop {
        let settings = QpSettings {
            formulation: scenario.qp_solver.formulation(),
            max_iter: scenario.qp_max_iterations,
            time_limit: scenario.qp_time_limit,
            ..ConstrainedStep::default_settings()
        };
        tracker = tracker.with_constraints(
            JointBounds::from_model(robot, scenario.torque_rate, scenario.limit_margin),
            settings,
        )?;
    }
    let nominal = tracker.nominal().clone();
    let offset = DVector::from_element(dof, scenario.offset);
    let q0 = plant.integrate(&nominal.q[0], &offset)?;
    let mut robot_plant = RobotPlant::new(
        plant,
        q0,
        nominal.v[0].clone(),
        scenario.ts,
        scenario.substeps,
    )?;
    robot_plant.disturbance = DVector::from_element(dof, scenario.disturbance);
    let mut plant = TrackedPlant::new(
        robot_plant,
        scenario.noise,
        scenario.random_disturbance,
        scenario.seed,
    );

    let nq = plant.plant.dynamics.nq();
    let mut log = TrackLog::default();
    let mut x = DVector::zeros(nq + dof);
    let mut u = DVector::zeros(dof);
    let mut timed = Timed {
        inner: &mut tracker,
        last_us: 0.0,
    };
    for k in 0..steps {
        // The log records the true state, the controller sees the measured one.
        let q_true = plant.plant.q.clone();
        let v_true = plant.plant.v.clone();
        plant.measure(&mut x).map_err(|e| TrackError::Setting {
            what: "plant",
            message: e.to_string(),
        })?;
        timed
            .control(k, &x, &[], &mut u)
            .map_err(|e| TrackError::Setting {
                what: "controller",
                message: format!("step {k}: {e}"),
            })?;
        let step_us = timed.last_us;
        let dq = plant.plant.dynamics.difference(&nominal.q[k], &q_true)?;
        log.t.push(k as f64 * scenario.ts);
        log.q.push(&nominal.theta[k] + dq);
        log.q_ref.push(nominal.theta[k].clone());
        log.v.push(v_true);
        log.v_ref.push(nominal.v[k].clone());
        log.u.push(u.clone());
        log.step_us.push(step_us);
        log.timing.push(timed.inner.timing);
        log.reports.push(timed.inner.report);
        plant.apply(&u).map_err(|e| TrackError::Setting {
            what: "plant",
            message: format!("step {k}: {e}"),
        })?;
        progress(k);
    }
    let mut summary = summarize(robot, robot_name, &log, scenario);
    summary.prefetch_stopped = timed.inner.prefetch_stopped().map(str::to_string);
    Ok((log, summary))
}

fn summarize(
    robot: &recede_robot::RobotModel,
    robot_name: &str,
    log: &TrackLog,
    scenario: &Scenario,
) -> TrackSummary {
    let dof = robot.dof();
    let settled: Vec<usize> = (0..log.t.len())
        .filter(|&k| log.t[k] >= scenario.settle_time - 1e-12)
        .collect();
    let mut max_err: f64 = 0.0;
    let mut rms = vec![0.0; dof];
    for &k in &settled {
        for (i, r) in rms.iter_mut().enumerate() {
            let e = log.q[k][i] - log.q_ref[k][i];
            max_err = max_err.max(e.abs());
            *r += e * e;
        }
    }
    for r in &mut rms {
        *r = (*r / settled.len().max(1) as f64).sqrt();
    }
    if settled.is_empty() {
        // Nothing after the settling time: no figure (null in JSON), not a zero.
        max_err = f64::NAN;
        rms.iter_mut().for_each(|r| *r = f64::NAN);
    }
    let mut max_torque_ratio: f64 = 0.0;
    let mut violations: Vec<Violation> = Vec::new();
    let mut note = |joint: &str, kind: &str, step: usize, value: f64, limit: f64| {
        if !violations
            .iter()
            .any(|v| v.joint == joint && v.kind == kind)
        {
            violations.push(Violation {
                joint: joint.to_string(),
                kind: kind.to_string(),
                step,
                value,
                limit,
            });
        }
    };
    for k in 0..log.t.len() {
        for (i, joint) in robot.joints.iter().enumerate() {
            let l = &joint.limits;
            let ratio = log.u[k][i].abs() / l.effort;
            max_torque_ratio = max_torque_ratio.max(ratio);
            if log.u[k][i].abs() > l.effort {
                note(&joint.name, "effort", k, log.u[k][i], l.effort);
            }
            if log.v[k][i].abs() > l.velocity {
                note(&joint.name, "velocity", k, log.v[k][i], l.velocity);
            }
            let p = log.q[k][i];
            if p > l.upper {
                note(&joint.name, "position", k, p, l.upper);
            } else if p < l.lower {
                note(&joint.name, "position", k, p, l.lower);
            }
        }
    }
    let part =
        |f: fn(&StepTiming) -> f64| Percentiles::of(&log.timing.iter().map(f).collect::<Vec<_>>());
    let mut qp_status = std::collections::BTreeMap::new();
    let mut applied = std::collections::BTreeMap::new();
    let mut soft_limit_slack: Vec<SoftViolation> = Vec::new();
    let (mut constraint_active_steps, mut fallback_count, mut qp_by_clarabel) = (0, 0, 0);
    let mut iterations = Vec::new();
    for (k, report) in log.reports.iter().enumerate() {
        let Some(r) = report else { continue };
        iterations.push(r.iterations);
        if r.by_clarabel {
            qp_by_clarabel += 1;
        }
        *qp_status
            .entry(status_name(r.status).to_string())
            .or_insert(0) += 1;
        let outcome = outcome_name(r.outcome);
        *applied.entry(outcome.to_string()).or_insert(0) += 1;
        if matches!(outcome, "shifted_plan" | "clamped_lqr") {
            fallback_count += 1;
        }
        if r.active > 0 {
            constraint_active_steps += 1;
        }
        // Slack below the QP's tolerance is rounding, not a relaxed limit.
        if let Some((joint, velocity, stage)) = r.slack_at.filter(|_| r.slack_max > 1e-6) {
            let kind = if velocity { "velocity" } else { "position" };
            let name = &robot.joints[joint].name;
            if !soft_limit_slack
                .iter()
                .any(|v| &v.joint == name && v.kind == kind)
            {
                soft_limit_slack.push(SoftViolation {
                    joint: name.clone(),
                    kind: kind.into(),
                    step: k,
                    stage: stage + 1,
                    slack: r.slack_max,
                });
            }
        }
    }
    TrackSummary {
        robot: robot_name.to_string(),
        dof,
        joint_names: robot.joint_names().iter().map(|s| s.to_string()).collect(),
        ts: scenario.ts,
        horizon: scenario.horizon,
        steps: log.t.len(),
        max_tracking_error_rad: max_err,
        rms_tracking_error_rad: rms,
        max_torque_ratio,
        limits_violated: !violations.is_empty(),
        violations,
        constraint_active_steps,
        qp_status,
        applied,
        fallback_count,
        qp_by_clarabel,
        qp_iterations_median: {
            iterations.sort_unstable();
            iterations.get(iterations.len() / 2).copied().unwrap_or(0)
        },
        soft_limit_slack,
        step_time_us: Percentiles::of(&log.step_us),
        linearize_us: part(|t| t.linearize_us),
        zoh_us: part(|t| t.zoh_us),
        build_us: part(|t| t.build_us),
        solve_us: part(|t| t.solve_us),
        wait_us: part(|t| t.wait_us),
        prefetch_linearize_us: part(|t| t.prefetch_linearize_us),
        prefetch_zoh_us: part(|t| t.prefetch_zoh_us),
        prefetch_stopped: None,
        settings: scenario.clone(),
    }
}
