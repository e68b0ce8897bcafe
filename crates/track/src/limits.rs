//! The robot's limits as constraints of the tracking QP, in the tracker's deviation
//! coordinates, and the fallback chain when the QP fails.
//!
//! At step `k`, for `i = 0 … N−1` and node `j = k + i`:
//!
//! ```text
//! hard   −τ_max − τ*_j ≤ δu_i ≤ τ_max − τ*_j                          (effort)
//! soft   θ_min − θ*_{j+1} − s ≤ δθ_{i+1} ≤ θ_max − θ*_{j+1} + s        (position)
//! soft   −v̄ − v*_{j+1} − s ≤ δv_{i+1} ≤ v̄ − v*_{j+1} + s,  v̄ = (1 − m) v_max   (velocity)
//! hard   |δu_0 − (u_{k−1} − τ*_k)| ≤ Δτ,  |δu_i − δu_{i−1}| ≤ Δτ       (torque rate, optional)
//! ```
//!
//! with exact-penalty slacks `s ≥ 0` (see [`recede_mpc::constrained`]), so the QP is always
//! feasible, and the margin `m` backs the velocity limit off for the model error (the
//! reference itself is checked against `v̄`). The rate limit is exact on the applied move `u_k − u_{k−1}`; further down the
//! horizon it bounds the feedback part, the nominal's own change `τ*_j − τ*_{j−1}` being
//! `O(Ts)`.
//!
//! The QP is solved by the Riccati interior point ([`QpSolver::InteriorPoint`], the default:
//! one Riccati recursion per Newton step) or by Clarabel (`--qp-solver clarabel`, and always
//! for a torque-rate limit); [`StepReport::by_clarabel`] says which.
//!
//! On a failed solve (max iterations, time limit, infeasible, numerical error, a non-finite
//! result) the controller applies the previous plan shifted by one step, and once that is
//! used up a clamped LQR move `τ* + clamp(K δx)`, `K` the LQR gain of the first stage.
use nalgebra::{DMatrix, DVector};
use recede_mpc::{
    ConstrainedMpc, ConstraintSet, Fallback, MpcError, QpFormulation, QpSettings, QpSolution,
    QpSolver, QpStatus, Stage, StepOutcome, Weights,
};
use recede_robot::display::Num;
use recede_robot::RobotModel;

use crate::{TrackError, MAX_HORIZON};

pub use crate::ConstraintMode;

/// Joint limits in joint coordinates, one entry per DOF.
#[derive(Debug, Clone, PartialEq)]
pub struct JointBounds {
    pub lower: DVector<f64>,
    pub upper: DVector<f64>,
    pub velocity: DVector<f64>,
    pub effort: DVector<f64>,
    /// Largest change of each joint's torque between two periods (N·m), if limited.
    pub torque_rate: Option<DVector<f64>>,
    /// Back-off of the soft velocity bounds, as a fraction of each limit, for the model error
    /// the QP cannot see (velocities react first to torque; positions integrate them).
    pub margin: f64,
}

impl JointBounds {
    /// The model's limits (continuous joints: ±inf in position, i.e. no bound).
    pub fn from_model(model: &RobotModel, torque_rate: Option<f64>, margin: f64) -> Self {
        let n = model.dof();
        let pick = |f: &dyn Fn(&recede_robot::Joint) -> f64| {
            DVector::from_iterator(n, model.joints.iter().map(f))
        };
        Self {
            // The loader gives continuous joints ±inf: no position bound.
            lower: pick(&|j| j.limits.lower),
            upper: pick(&|j| j.limits.upper),
            velocity: pick(&|j| j.limits.velocity),
            effort: pick(&|j| j.limits.effort),
            torque_rate: torque_rate.map(|r| DVector::from_element(n, r)),
            margin,
        }
    }
}

/// What happened at one constrained step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    pub status: QpStatus,
    pub outcome: StepOutcome,
    /// Constraints active at the solution.
    pub active: usize,
    /// Interior-point iterations of the QP.
    pub iterations: u32,
    /// Whether Clarabel solved it (see [`QpSolution::by_clarabel`]).
    pub by_clarabel: bool,
    /// Largest slack of the soft state constraints (0 when they all hold).
    pub slack_max: f64,
    /// Where that slack is: (joint index, true for velocity / false for position, horizon stage).
    pub slack_at: Option<(usize, bool, usize)>,
    /// QP solve time (µs).
    pub solve_us: f64,
    /// QP data update time (µs).
    pub update_us: f64,
}

/// The constrained controller state: the QP, its bounds buffers, the fallback and the LQR gain.
pub struct ConstrainedStep {
    qp: ConstrainedMpc,
    fallback: Fallback,
    bounds: JointBounds,
    lqr: DMatrix<f64>,
    set: ConstraintSet,
    last_u: Option<DVector<f64>>,
    /// `δU` of the last QP solution (zeros after a failed solve).
    plan: DVector<f64>,
    /// The solution the QP solves into, `K δx` of the fallback and the chosen move: kept,
    /// so that a step allocates nothing.
    solution: QpSolution,
    lqr_move: DVector<f64>,
    du: DVector<f64>,
    horizon: usize,
    nv: usize,
}

impl JointBounds {
    /// Checks what the public fields can break, for `nv` joints: one entry per joint,
    /// `lower <= upper` (±inf for none, never NaN), velocity and effort limits > 0 (inf for
    /// none), torque rates finite and > 0, the margin in `[0, 1)`.
    pub fn check(&self, nv: usize) -> Result<(), TrackError> {
        let bad = |message: String| TrackError::Setting {
            what: "bounds",
            message,
        };
        let rate = self.torque_rate.as_ref();
        for (what, b) in [
            ("lower", Some(&self.lower)),
            ("upper", Some(&self.upper)),
            ("velocity", Some(&self.velocity)),
            ("effort", Some(&self.effort)),
            ("torque rate", rate),
        ] {
            let Some(b) = b else { continue };
            if b.len() != nv {
                return Err(bad(format!(
                    "{what}: expected {nv} values (one per joint), got {}",
                    b.len()
                )));
            }
        }
        for i in 0..nv {
            let (lower, upper) = (self.lower[i], self.upper[i]);
            if !(lower <= upper && lower < f64::INFINITY && upper > f64::NEG_INFINITY) {
                return Err(bad(format!(
                    "joint {i}: position limits [{}, {}] are not an interval; pass lower <= \
                     upper, ±inf for none",
                    Num(lower),
                    Num(upper)
                )));
            }
            for (what, x) in [("velocity", self.velocity[i]), ("effort", self.effort[i])] {
                if x.is_nan() || x <= 0.0 {
                    return Err(bad(format!(
                        "joint {i}: {what} limit {} must be > 0 (inf for none)",
                        Num(x)
                    )));
                }
            }
            if let Some(r) = rate.map(|r| r[i]).filter(|r| !(r.is_finite() && *r > 0.0)) {
                return Err(bad(format!(
                    "joint {i}: torque rate {} must be finite and > 0 (N·m per period)",
                    Num(r)
                )));
            }
        }
        if !(0.0..1.0).contains(&self.margin) {
            return Err(bad(format!(
                "margin {} must be in [0, 1) (a fraction of each velocity limit)",
                Num(self.margin)
            )));
        }
        Ok(())
    }
}

impl ConstrainedStep {
    /// For `weights` over `horizon` stages (1 to [`MAX_HORIZON`]), with `lqr` the fallback
    /// gain (nu × nx); `bounds` as [`JointBounds::check`] wants them.
    pub fn new(
        nv: usize,
        horizon: usize,
        weights: &Weights,
        bounds: JointBounds,
        lqr: DMatrix<f64>,
        settings: QpSettings,
    ) -> Result<Self, TrackError> {
        if horizon == 0 || horizon > MAX_HORIZON {
            return Err(TrackError::Setting {
                what: "horizon",
                message: format!("{horizon} steps: use 1 to {MAX_HORIZON}"),
            });
        }
        if nv == 0 || nv > recede_robot::MAX_DOF {
            return Err(TrackError::Setting {
                what: "joints",
                message: format!("{nv} joints: use 1 to {}", recede_robot::MAX_DOF),
            });
        }
        bounds.check(nv)?;
        if lqr.shape() != (nv, 2 * nv) {
            return Err(MpcError::DimensionMismatch {
                what: "fallback LQR gain",
                expected: (nv, 2 * nv),
                got: lqr.shape(),
            }
            .into());
        }
        let qp = ConstrainedMpc::new(2 * nv, nv, horizon, weights, settings)?;
        let set = ConstraintSet {
            u_min: vec![DVector::zeros(nv); horizon],
            u_max: vec![DVector::zeros(nv); horizon],
            x_min: vec![DVector::zeros(2 * nv); horizon],
            x_max: vec![DVector::zeros(2 * nv); horizon],
            du_max: bounds.torque_rate.clone(),
            u_prev: None,
        };
        Ok(Self {
            qp,
            fallback: Fallback::new(nv, horizon)?,
            bounds,
            lqr,
            set,
            last_u: None,
            plan: DVector::zeros(horizon * nv),
            solution: QpSolution::sized(horizon, 2 * nv, nv),
            lqr_move: DVector::zeros(nv),
            du: DVector::zeros(nv),
            horizon,
            nv,
        })
    }

    /// `δU = [δu_k; …; δu_{k+N−1}]` of the last QP solution (N·nv).
    pub fn plan(&self) -> &DVector<f64> {
        &self.plan
    }

    /// Whether `u` holds some joint at its effort limit (to 1e-4 of the limit: the interior
    /// point stops just inside its bounds).
    /// Every torque with a finite effort limit into `[−effort, effort]`.
    pub fn clamp_effort(&self, u: &mut DVector<f64>) {
        for (u, e) in u.iter_mut().zip(self.bounds.effort.iter()) {
            if e.is_finite() {
                *u = u.clamp(-e, *e);
            }
        }
    }

    pub fn at_effort(&self, u: &DVector<f64>) -> bool {
        u.iter()
            .zip(self.bounds.effort.iter())
            .any(|(u, e)| e.is_finite() && u.abs() >= e * (1.0 - 1e-4))
    }

    /// The default QP settings of tracking: the sparse problem solved by the Riccati
    /// interior point ([`QpSolver::InteriorPoint`], O(N) per iteration).
    pub fn default_settings() -> QpSettings {
        QpSettings {
            solver: QpSolver::InteriorPoint,
            formulation: QpFormulation::Sparse,
            ..QpSettings::default()
        }
    }

    /// The input of step `k` (`u = τ*_k + w − d̂`) for deviation `dx`, and what happened:
    /// the QP's variable is the model's input deviation `w`, the applied torque leaves out
    /// the estimated disturbance `d̂` (`nv`; zeros without offset-free tracking), and the box
    /// holds on the applied torque. Never fails: a solver error is a failed step that falls back.
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &mut self,
        k: usize,
        stages: &[Stage],
        dx: &DVector<f64>,
        theta: &[DVector<f64>],
        v: &[DVector<f64>],
        tau: &[DVector<f64>],
        disturbance: &DVector<f64>,
        u: &mut DVector<f64>,
    ) -> StepReport {
        let (n, nv) = (self.horizon, self.nv);
        // Nodes k … k + N of every column, of nv entries each (no overflow for any k).
        let window = k.checked_add(n + 1).filter(|&end| {
            end <= theta.len()
                && end <= v.len()
                && end - 1 <= tau.len()
                && theta[k..end].iter().all(|x| x.len() == nv)
                && v[k..end].iter().all(|x| x.len() == nv)
                && tau[k..end - 1].iter().all(|x| x.len() == nv)
        });
        if window.is_none()
            || stages.len() != n
            || dx.len() != 2 * nv
            || u.len() != nv
            || disturbance.len() != nv
        {
            // A nominal too short for this step: hold τ*_k when there is one.
            if let Some(t) = tau.get(k).filter(|t| t.len() == u.len()) {
                u.copy_from(t);
            }
            return StepReport {
                status: QpStatus::NumericalError,
                outcome: StepOutcome::ClampedLqr,
                active: 0,
                iterations: 0,
                by_clarabel: false,
                slack_max: 0.0,
                slack_at: None,
                solve_us: 0.0,
                update_us: 0.0,
            };
        }
        let b = &self.bounds;
        let m_v = 1.0 - b.margin;
        for i in 0..n {
            let j = k + i;
            for m in 0..nv {
                self.set.u_min[i][m] = -b.effort[m] - tau[j][m] + disturbance[m];
                self.set.u_max[i][m] = b.effort[m] - tau[j][m] + disturbance[m];
                self.set.x_min[i][m] = b.lower[m] - theta[j + 1][m];
                self.set.x_max[i][m] = b.upper[m] - theta[j + 1][m];
                self.set.x_min[i][nv + m] = -m_v * b.velocity[m] - v[j + 1][m];
                self.set.x_max[i][nv + m] = m_v * b.velocity[m] - v[j + 1][m];
            }
        }
        self.set.u_prev = match (&self.bounds.torque_rate, &self.last_u) {
            (Some(_), Some(last)) => Some(last - &tau[k] + disturbance),
            _ => None,
        };
        let start = std::time::Instant::now();
        let updated = self.qp.update(stages);
        let update_us = start.elapsed().as_secs_f64() * 1e6;
        let solved =
            updated.and_then(|_| self.qp.solve_into(dx, None, &self.set, &mut self.solution));
        if solved.is_err() {
            self.solution = QpSolution::sized(n, 2 * nv, nv);
        }
        self.lqr_move.gemv(1.0, &self.lqr, dx, 0.0);
        self.lqr_move.iter_mut().for_each(|x| {
            if !x.is_finite() {
                *x = 0.0
            }
        });
        let outcome = match self.fallback.choose_into(
            &self.solution,
            &self.lqr_move,
            &self.set.u_min[0],
            &self.set.u_max[0],
            &mut self.du,
        ) {
            Ok(outcome) => outcome,
            // Only a malformed box gets here; hold the nominal torque.
            Err(_) => {
                self.du.fill(0.0);
                StepOutcome::ClampedLqr
            }
        };
        u.copy_from(&tau[k]);
        *u -= disturbance;
        *u += &self.du;
        match self.last_u.as_mut() {
            Some(last) => last.copy_from(u),
            None => self.last_u = Some(u.clone()),
        }
        let solution = &self.solution;
        self.plan.copy_from(&solution.u);
        let slack_at = solution
            .slack_argmax
            .filter(|_| solution.slack_max > 0.0)
            .map(|s| (s.component % nv, s.component >= nv, s.stage));
        StepReport {
            status: solution.status,
            outcome,
            active: solution.active_constraints,
            iterations: solution.iterations,
            by_clarabel: solution.by_clarabel,
            slack_max: solution.slack_max,
            slack_at,
            solve_us: solution.solve_time * 1e6,
            update_us,
        }
    }
}

/// A status as the log and summary name it.
pub fn status_name(status: QpStatus) -> &'static str {
    match status {
        QpStatus::Solved => "solved",
        QpStatus::AlmostSolved => "almost_solved",
        QpStatus::MaxIterations => "max_iterations",
        QpStatus::TimeLimit => "time_limit",
        QpStatus::Infeasible => "infeasible",
        QpStatus::NumericalError => "numerical_error",
        _ => "other",
    }
}

/// An outcome as the log and summary name it.
pub fn outcome_name(outcome: StepOutcome) -> &'static str {
    match outcome {
        StepOutcome::Solved => "solved",
        StepOutcome::AlmostSolved => "almost_solved",
        StepOutcome::ShiftedPlan { .. } => "shifted_plan",
        StepOutcome::ClampedLqr => "clamped_lqr",
        _ => "other",
    }
}
