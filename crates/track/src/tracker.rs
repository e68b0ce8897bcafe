//! The LTV tracker (see the crate docs).
mod along_plan;
mod spread;

use nalgebra::{DMatrix, DVector};
use recede_mpc::receding::{Controller, LoopError};
use recede_mpc::{solve_dare, CondensedMpc, MpcError, QpSettings, RiccatiMpc, Stage, Weights};
use recede_robot::display::Num;
use recede_robot::simulate::{frictionless, JointFriction, COULOMB_VELOCITY_SCALE};
use recede_robot::{ContinuousLinearization, Dynamics, NominalTrajectory};
use recede_zoh::Discretize;
use std::collections::VecDeque;
use std::time::Instant;

use crate::armature::ArmatureEstimator;
use crate::estimator::{check_detectable, KalmanEstimator};
use crate::limits::{ConstrainedStep, JointBounds, StepReport};
use crate::prefetch::{Prefetcher, StageSource, Take};
use crate::stage::{deviation_into, fill_stage, new_stage, stage_defects, StepTiming};
use crate::{Linearization, Solver, Terminal, TrackError, TrackerConfig};
use along_plan::AlongPlan;

/// The unconstrained solver's workspace ([`Solver`]), built once and updated in place every
/// step.
enum Unconstrained {
    Condensed(Box<CondensedMpc>),
    Riccati(Box<RiccatiMpc>),
}

impl Unconstrained {
    fn update(&mut self, stages: &[Stage]) -> Result<(), MpcError> {
        match self {
            Unconstrained::Condensed(m) => m.update_ltv(stages),
            Unconstrained::Riccati(m) => m.update(stages),
        }
    }

    /// The window moved on by one stage since the last successful update: the Riccati
    /// recursion copies only the last stage; the condensed form rebuilds from `stages`.
    fn shift(&mut self, stages: &[Stage]) -> Result<(), MpcError> {
        match (self, stages.last()) {
            (Unconstrained::Riccati(m), Some(entering)) => m.shift(entering),
            (m, _) => m.update(stages),
        }
    }

    /// The whole `U*` (N·nu) for deviation `x` and reference 0.
    fn solve_into(&mut self, x: &DVector<f64>, u: &mut DVector<f64>) -> Result<(), MpcError> {
        match self {
            Unconstrained::Condensed(m) => m.solve_into(x, None, u),
            Unconstrained::Riccati(m) => m.solve_into(x, None, u),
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
            Unconstrained::Condensed(m) => m.first_move_into(x, reference, u),
            Unconstrained::Riccati(m) => m.first_move_into(x, reference, u),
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
    horizon: usize,
    /// The unconstrained solver; built when first needed: a tracker with limits or in open
    /// loop never needs it (the condensed form at N = 500 alone takes a minute to build).
    mpc: Option<Unconstrained>,
    solver: Solver,
    /// Whether `mpc` holds the factors of the current stage window (then a window that moves
    /// on by one stage is a [`Unconstrained::shift`]).
    mpc_window_current: bool,
    zoh: recede_zoh::SecondOrderZoh,
    /// The measured first stage's point and buffers.
    first: FirstStage,
    dx: DVector<f64>,
    /// Buffers of the deviation: the measured `q` and `q ⊖ q*_k`.
    q_measured: DVector<f64>,
    dq: DVector<f64>,
    /// The first move of the last solve, `δu_k = u_k − τ*_k`.
    du_first: DVector<f64>,
    /// Model the first stage from the measured state rather than the nominal.
    relinearize_first: bool,
    substeps: usize,
    /// `u_{k−1} − τ*_{k−1}`, the last applied deviation.
    last_du: DVector<f64>,
    /// The QP with the robot's limits, when constrained.
    constrained: Option<ConstrainedStep>,
    weights: Weights,
    /// The thread that prepares the entering stages ahead ([`LtvTracker::enable_prefetch`]).
    prefetch: Option<Prefetcher>,
    /// Why the prefetch thread stopped delivering, if it did.
    prefetch_stopped: Option<String>,
    /// `[q; v]` of [`Self::step`]'s arguments.
    x_measured: DVector<f64>,
    output: StepOutput,
    /// `δU*` of the last plan.
    plan_du: DVector<f64>,
    /// The last step that succeeded.
    last_step: Option<usize>,
    use_defect: bool,
    /// The Kalman filter between measurement and controller ([`TrackerConfig::estimator`]).
    estimator: Option<KalmanEstimator>,
    /// The step the filter's prediction is for.
    predicted_for: Option<usize>,
    /// The armature estimate of offset-free tracking ([`crate::armature`]), the measured
    /// joint coordinates it reads, the solve's model input `w`, the planned acceleration
    /// `a_plan` and the torque `Ĵ ⊙ a_plan` the last step applied for it.
    armature: Option<ArmatureEstimator>,
    theta_measured: DVector<f64>,
    planned_acceleration: DVector<f64>,
    model_w: DVector<f64>,
    armature_torque: DVector<f64>,
    /// `d̂`, the estimated torque disturbance (zeros without offset-free tracking): the
    /// controller's input is `w = δu + d̂`, the applied torque `τ* + w − d̂` (plus `c_k`, the
    /// compensation of the friction the model knows).
    disturbance: DVector<f64>,
    /// The joint friction the model knows ([`TrackerConfig::model_friction`]), the torque
    /// that compensated it in the last step, and the planned next deviation it was taken
    /// from.
    /// One per joint; empty when the model knows none.
    model_friction: Vec<JointFriction>,
    compensation: DVector<f64>,
    planned_next: DVector<f64>,
    /// `d̂ − c*_k` (`c*_k` the friction compensation along the reference): the applied torque
    /// is `τ* + w − input_offset` before the planned part of the compensation, and the QP's
    /// torque box is shifted by it.
    input_offset: DVector<f64>,
    /// Whether the last applied torque held a joint at its effort limit (the next update then
    /// holds `d̂`).
    saturated: bool,
    /// With the input delay the model knows ([`TrackerConfig::model_delay`]): the model input
    /// `u − τ* − c` of the command sent last, the period it drives, and whether it is at an
    /// effort limit.
    model_delay: bool,
    pending: DVector<f64>,
    pending_for: Option<usize>,
    pending_saturated: bool,
    /// Whether this step plans from a predicted state rather than a measured one, and
    /// whether the last step sent the reference's torque without a plan (the first of a
    /// delayed loop).
    from_prediction: bool,
    sent_nominal: bool,
    /// Along the nominal or along the plan ([`TrackerConfig::linearization`]), and the plan
    /// and buffers of the latter.
    linearization: Linearization,
    /// Along the plan with [`crate::PlanDefect::Rk4`]: `(Ts, substeps)` of its RK4 step.
    plan_rk4: Option<(f64, usize)>,
    along: AlongPlan,
    /// Along the plan with prefetch: the second thread that discretizes each step's stages
    /// while this one linearizes them.
    spread: Option<spread::Spread>,
}

/// What one [`LtvTracker::step`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct StepOutput {
    /// The step (node of the nominal).
    pub k: usize,
    /// The torque to apply, `u_k = τ*_k + δu_k` (`nv`).
    pub u: DVector<f64>,
    /// With limits: the QP's status, what was applied (the solution or a fallback), its
    /// iterations, active constraints and soft-limit slack. `None` without limits.
    pub report: Option<StepReport>,
    /// The parts of the step (µs).
    pub timing: StepTiming,
    /// Wall time of the whole step (µs).
    pub step_us: f64,
    /// With an estimator: the state the controller used and the estimated disturbance.
    pub estimate: Option<Estimate>,
    /// The QPs (or unconstrained solves) of the step: 1, but up to the iteration limit
    /// with [`Linearization::Sqp`].
    pub sqp_iterations: u32,
}

/// What the estimator made of a step's measurement ([`StepOutput::estimate`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// `θ̂ = θ*_k + δq̂`, the estimated joint coordinates (`nv`).
    pub theta: DVector<f64>,
    /// `v̂ = v*_k + δv̂` (`nv`).
    pub v: DVector<f64>,
    /// `d̂`, the estimated joint-torque disturbance (N·m, `nv`; zeros without offset-free
    /// tracking); with the armature estimate `d̂ − Ĵ ⊙ a_plan`, all the torque the tracker
    /// puts down to what the model lacks over the period.
    pub disturbance: DVector<f64>,
    /// `Ĵ`, the estimated armature (kg·m², `nv`; zeros without its estimate, see
    /// [`crate::armature`]).
    pub armature: DVector<f64>,
}

/// A plan over the horizon ([`LtvTracker::plan_into`]): `q[i]`, `v[i]` the predicted state
/// at step `k + i + 1`, `u[i]` the input at step `k + i`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Plan {
    pub q: Vec<DVector<f64>>,
    pub v: Vec<DVector<f64>>,
    pub u: Vec<DVector<f64>>,
}

impl Plan {
    fn resize(&mut self, horizon: usize, nq: usize, nv: usize) {
        self.q.resize(horizon, DVector::zeros(nq));
        self.v.resize(horizon, DVector::zeros(nv));
        self.u.resize(horizon, DVector::zeros(nv));
    }
}

impl<D: Dynamics> LtvTracker<D> {
    /// An unconstrained tracker of `nominal` (at least `horizon + 1` nodes, sampled every
    /// `config.ts`) with the horizon, weights, terminal weight, solver, defect, first-stage
    /// and open-loop settings of `config`; [`Self::for_robot`] adds the limits and prefetch.
    pub fn new(
        model: D,
        nominal: NominalTrajectory,
        config: &TrackerConfig,
    ) -> Result<Self, TrackError> {
        Self::build(model, nominal, config, true)
    }

    /// [`Self::new`], with the unconstrained solver built only when `build_unconstrained`
    /// (a tracker about to get limits solves a QP instead).
    fn build(
        mut model: D,
        nominal: NominalTrajectory,
        config: &TrackerConfig,
        build_unconstrained: bool,
    ) -> Result<Self, TrackError> {
        let (horizon, weights, substeps) = (config.horizon, &config.weights, config.substeps);
        let nv = model.nv();
        // Every setting (Ts, N, weights per joint, QP settings) is checked in one place.
        config.validate(nv)?;
        if !(nominal.ts.is_finite() && (nominal.ts - config.ts).abs() <= 1e-12 * config.ts) {
            return Err(TrackError::Setting {
                what: "nominal",
                message: format!(
                    "sampled at {} s but the controller runs at Ts = {} s",
                    Num(nominal.ts),
                    Num(config.ts)
                ),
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
        let tau_star = nominal.inverse_dynamics(&mut model)?;
        let nq = model.nq();
        let q = DMatrix::from_diagonal(&DVector::from_iterator(
            2 * nv,
            weights.position.iter().chain(&weights.velocity).copied(),
        ));
        let r = DMatrix::from_diagonal(&DVector::from_row_slice(&weights.torque));
        let mut zoh = recede_zoh::SecondOrderZoh::new(nv, nv)?;
        // The defect depends on the nominal alone: all stages in one batch, up front.
        let defects = stage_defects(&mut model, &nominal, &tau_star, substeps, config.use_defect)?;
        let mut stages = VecDeque::with_capacity(horizon + 1);
        for j in 0..horizon {
            stages.push_back(new_stage(
                &mut model,
                &mut zoh,
                &nominal,
                &tau_star,
                &defects,
                j,
                &mut StepTiming::default(),
            )?);
        }
        let p = match config.terminal {
            Terminal::Q => q.clone(),
            Terminal::Dare => solve_dare(&stages[0].a, &stages[0].b, &q, &r)?.p,
        };
        let weights = Weights::new(q, r, p)?;
        let estimator = match (&config.estimator, config.open_loop) {
            (Some(estimator), false) => {
                check_detectable(
                    &stages[0].a,
                    &stages[0].b,
                    estimator.measurement,
                    estimator.offset_free,
                )?;
                let inertia = model.mass_matrix(&nominal.q[0])?;
                let armature = crate::summary::armature_estimated(config)
                    .then(|| ArmatureEstimator::new(nv, config.ts, &inertia));
                Some((
                    KalmanEstimator::new(nv, config.ts, estimator, &inertia)?,
                    armature,
                ))
            }
            _ => None,
        };
        let (estimator, armature) = match estimator {
            Some((estimator, armature)) => (Some(estimator), armature),
            None => (None, None),
        };
        let mut tracker = Self {
            model,
            nominal,
            tau_star,
            defects,
            open_loop: config.open_loop,
            spare_stage: stages[0].clone(),
            lin: ContinuousLinearization::zeros(nv),
            stages,
            next_node: horizon - 1,
            horizon,
            mpc: None,
            solver: config.solver,
            mpc_window_current: false,
            zoh,
            first: FirstStage::new(nq, nv),
            dx: DVector::zeros(2 * nv),
            q_measured: DVector::zeros(nq),
            dq: DVector::zeros(nv),
            du_first: DVector::zeros(nv),
            relinearize_first: config.relinearize_first,
            substeps,
            last_du: DVector::zeros(nv),
            constrained: None,
            weights,
            prefetch: None,
            prefetch_stopped: None,
            x_measured: DVector::zeros(nq + nv),
            output: StepOutput {
                k: 0,
                u: DVector::zeros(nv),
                report: None,
                timing: StepTiming::default(),
                step_us: 0.0,
                estimate: estimator.as_ref().map(|_| Estimate {
                    theta: DVector::zeros(nv),
                    v: DVector::zeros(nv),
                    disturbance: DVector::zeros(nv),
                    armature: DVector::zeros(nv),
                }),
                sqp_iterations: 1,
            },
            plan_du: DVector::zeros(horizon * nv),
            last_step: None,
            use_defect: config.use_defect,
            estimator,
            predicted_for: None,
            armature,
            theta_measured: DVector::zeros(nv),
            planned_acceleration: DVector::zeros(nv),
            model_w: DVector::zeros(nv),
            armature_torque: DVector::zeros(nv),
            disturbance: DVector::zeros(nv),
            model_friction: if frictionless(&config.model_friction) {
                Vec::new()
            } else {
                config.model_friction.clone()
            },
            compensation: DVector::zeros(nv),
            planned_next: DVector::zeros(2 * nv),
            input_offset: DVector::zeros(nv),
            saturated: false,
            model_delay: config.model_delay,
            pending: DVector::zeros(nv),
            pending_for: None,
            pending_saturated: false,
            from_prediction: false,
            sent_nominal: false,
            linearization: config.linearization,
            plan_rk4: (config.plan_defect == crate::PlanDefect::Rk4)
                .then_some((config.ts, config.substeps)),
            along: AlongPlan::new(nq, nv, horizon),
            spread: None,
        };
        if !build_unconstrained || config.open_loop {
            return Ok(tracker);
        }
        tracker.unconstrained()?;
        Ok(tracker)
    }

    /// The unconstrained solver, built on the current window the first time it is needed.
    fn unconstrained(&mut self) -> Result<&mut Unconstrained, TrackError> {
        if self.mpc.is_none() {
            let window = self.stages.make_contiguous();
            self.mpc = Some(match self.solver {
                Solver::Condensed => {
                    Unconstrained::Condensed(Box::new(CondensedMpc::ltv(window, &self.weights)?))
                }
                Solver::Riccati => {
                    Unconstrained::Riccati(Box::new(RiccatiMpc::ltv(window, &self.weights)?))
                }
            });
            self.mpc_window_current = true;
        }
        self.mpc.as_mut().ok_or_else(|| TrackError::Setting {
            what: "solver",
            message: "the unconstrained solver could not be built".into(),
        })
    }

    /// The tracker `config` describes for `robot`: [`Self::new`], then the robot's limits as
    /// a QP when `config.constraints` is [`crate::ConstraintMode::Urdf`] and the prefetch
    /// thread when `config.prefetch` (neither in open loop). `robot` is the urdf-rs model of
    /// the same joints as `model`, in the same order.
    pub fn for_robot(
        robot: &recede_robot::RobotModel,
        model: D,
        nominal: NominalTrajectory,
        config: &TrackerConfig,
    ) -> Result<Self, TrackError> {
        if robot.dof() != model.nv() {
            return Err(TrackError::Setting {
                what: "robot",
                message: format!(
                    "the robot model has {} joints, the dynamics {}",
                    robot.dof(),
                    model.nv()
                ),
            });
        }
        let limited = config.constraints == crate::ConstraintMode::Urdf && !config.open_loop;
        let mut tracker = Self::build(model, nominal, config, !limited)?;
        if config.prefetch && !config.open_loop {
            tracker.enable_prefetch()?;
        }
        if limited {
            tracker = tracker.with_constraints(
                JointBounds::from_model(robot, config.torque_rate, config.limit_margin),
                config.qp_settings(),
            )?;
        }
        Ok(tracker)
    }

    /// One control step from the measured `q` (`nq`) and `v` (`nv`) at step `k` (node `k` of
    /// the nominal): the torque to apply, what the QP did and what was applied, and the
    /// timing. Allocates nothing in the unconstrained path, nor in the constrained one where
    /// no limit is active, along the nominal or the plan (but with
    /// [`crate::PlanDefect::Rk4`]), with a backend whose `difference_into`,
    /// `integrate_into`, `linearize_into` and `linearize_at_acceleration_into` allocate
    /// nothing. On error the
    /// tracker is unchanged but for the stages that entered the window, so the step can be
    /// retried; no input is returned.
    pub fn step(
        &mut self,
        k: usize,
        q: &DVector<f64>,
        v: &DVector<f64>,
    ) -> Result<&StepOutput, TrackError> {
        let start = Instant::now();
        let (nq, nv) = (self.model.nq(), self.model.nv());
        if q.len() != nq || v.len() != nv {
            return Err(TrackError::Setting {
                what: "state",
                message: format!(
                    "expected q of {nq} and v of {nv} entries, got {} and {}",
                    q.len(),
                    v.len()
                ),
            });
        }
        // A NaN from a sensor would reach the solver and come back as a NaN torque.
        if let Some((what, i, value)) = first_non_finite(q, v) {
            return Err(TrackError::Setting {
                what: "state",
                message: format!(
                    "measured {what}[{i}] is {value} at step {k}: pass a finite measurement"
                ),
            });
        }
        let mut x = std::mem::take(&mut self.x_measured);
        x.rows_mut(0, nq).copy_from(q);
        x.rows_mut(nq, nv).copy_from(v);
        let mut u = std::mem::take(&mut self.output.u);
        let result = self.control_step(k, &x, &mut u);
        self.x_measured = x;
        self.output.u = u;
        result?;
        self.output.step_us = start.elapsed().as_secs_f64() * 1e6;
        Ok(&self.output)
    }

    /// Replace the reference from node `from` on by `tail` (its node 0 becomes node `from`;
    /// sampled at the tracker's `Ts`). Nodes before `from` stay; so do the stages that use
    /// only them. The stages in the horizon that use a replaced node (stage `j` uses nodes
    /// `j` and `j + 1`) are linearized and discretized again, and `τ*` and the defects of the
    /// replaced part are computed: the cost is one linearization and one ZOH per replaced
    /// stage of the window, not a rebuild. `from` may be the reference's length (append),
    /// and must be after the last step (the past is not rewritten). Returns how many stages
    /// of the window were prepared again. On error the tracker is unchanged.
    pub fn replace_reference(
        &mut self,
        from: usize,
        tail: &NominalTrajectory,
    ) -> Result<usize, TrackError> {
        let (nq, nv) = (self.model.nq(), self.model.nv());
        let bad = |message: String| TrackError::Setting {
            what: "reference",
            message,
        };
        if let Some(last) = self.last_step.filter(|&last| from <= last) {
            return Err(bad(format!(
                "node {from} is at or before the last step ({last}): only later nodes can change"
            )));
        }
        if from > self.nominal.len() {
            return Err(bad(format!(
                "node {from} leaves a gap after the last node {}",
                self.nominal.len() - 1
            )));
        }
        if !(tail.ts.is_finite() && (tail.ts - self.nominal.ts).abs() <= 1e-12 * self.nominal.ts) {
            return Err(bad(format!(
                "sampled at {} s, the tracker runs at Ts = {} s",
                Num(tail.ts),
                Num(self.nominal.ts)
            )));
        }
        if tail.is_empty() {
            return Err(bad("the new part has no node".into()));
        }
        for (what, part, n) in [
            ("theta", &tail.theta, nv),
            ("q", &tail.q, nq),
            ("v", &tail.v, nv),
            ("a", &tail.a, nv),
        ] {
            if part.len() != tail.len() {
                return Err(bad(format!(
                    "{what} has {} nodes, q has {}",
                    part.len(),
                    tail.len()
                )));
            }
            if let Some((i, x)) = part.iter().enumerate().find(|(_, x)| x.len() != n) {
                return Err(bad(format!(
                    "{what} of node {} has {} entries, expected {n}",
                    from + i,
                    x.len()
                )));
            }
            if let Some(i) = part.iter().position(|x| x.iter().any(|e| !e.is_finite())) {
                return Err(bad(format!("{what} of node {} is not finite", from + i)));
            }
        }
        let new_len = from + tail.len();
        if new_len <= self.next_node + 1 {
            return Err(bad(format!(
                "the reference would end at node {}, before the horizon's last stage {}",
                new_len - 1,
                self.next_node
            )));
        }
        // Everything that can fail is computed on the changed part alone, nodes
        // first_changed … (stage j's defect needs nodes j and j + 1), before anything changes.
        let first_changed = from.saturating_sub(1);
        let mut part = tail.clone();
        let mut part_tau = tail.inverse_dynamics(&mut self.model)?;
        if from > 0 {
            let k = from - 1;
            part.theta.insert(0, self.nominal.theta[k].clone());
            part.q.insert(0, self.nominal.q[k].clone());
            part.v.insert(0, self.nominal.v[k].clone());
            part.a.insert(0, self.nominal.a[k].clone());
            part_tau.insert(0, self.tau_star[k].clone());
        }
        let part_defects = stage_defects(
            &mut self.model,
            &part,
            &part_tau,
            self.substeps,
            self.use_defect,
        )?;
        // The window's stages that use a changed node, prepared into new buffers.
        let window_start = self.next_node + 1 - self.stages.len();
        let mut prepared = Vec::new();
        for (i, j) in (window_start..=self.next_node).enumerate() {
            if j >= first_changed {
                let mut stage = self.stages[i].clone();
                fill_stage(
                    &mut self.model,
                    &mut self.lin,
                    &mut self.zoh,
                    &part,
                    &part_tau,
                    &part_defects,
                    j - first_changed,
                    &mut stage,
                    &mut StepTiming::default(),
                )?;
                prepared.push((i, stage));
            }
        }
        // The filter's prediction is a deviation from the node it is for: from the new node
        // when that node changes (the same state, `x*_old ⊕ δx = x*_new ⊕ δx'`).
        let mut moved_prediction = None;
        if let (Some(estimator), Some(p)) = (self.estimator.as_ref(), self.predicted_for) {
            if p >= from && estimator.has_prediction() {
                let nv = self.disturbance.len();
                let dx = estimator.deviation();
                let q = self
                    .model
                    .integrate(&self.nominal.q[p], &dx.rows(0, nv).into_owned())?;
                let v = &self.nominal.v[p] + dx.rows(nv, nv);
                if let (Some(q_new), Some(v_new)) = (tail.q.get(p - from), tail.v.get(p - from)) {
                    let mut moved = DVector::zeros(2 * nv);
                    moved
                        .rows_mut(0, nv)
                        .copy_from(&self.model.difference(q_new, &q)?);
                    moved.rows_mut(nv, nv).copy_from(&(v - v_new));
                    moved_prediction = Some(moved);
                }
            }
        }
        // Nothing fails from here on.
        if let (Some(estimator), Some(moved)) = (self.estimator.as_mut(), moved_prediction) {
            estimator.set_deviation(&moved);
        }
        let replaced = prepared.len();
        for (i, stage) in prepared {
            self.stages[i] = stage;
        }
        if replaced > 0 {
            self.mpc_window_current = false;
        }
        let skip = from - first_changed; // the node before `from` stays as it was
        let nominal = &mut self.nominal;
        for (old, new) in [
            (&mut nominal.theta, &part.theta),
            (&mut nominal.q, &part.q),
            (&mut nominal.v, &part.v),
            (&mut nominal.a, &part.a),
        ] {
            old.truncate(from);
            old.extend_from_slice(&new[skip..]);
        }
        self.tau_star.truncate(from);
        self.tau_star.extend_from_slice(&part_tau[skip..]);
        self.defects.truncate(first_changed);
        self.defects.extend(part_defects);
        // The prefetch thread prepared stages from the old reference: start it again (if it
        // cannot start, the steps prepare their stages themselves, with the same result).
        if self.prefetch.take().is_some() || self.spread.take().is_some() {
            if let Err(e) = self.enable_prefetch() {
                self.prefetch_stopped = Some(format!("restart on the new reference: {e}"));
            }
        }
        // A plan along the old reference: the next step starts from the new nominal.
        self.along.made_at = None;
        self.along.prepared_for = None;
        Ok(replaced)
    }

    /// Append one reference sample (joint coordinates `theta`, velocity `v`, acceleration
    /// `a`, each `nv`) after the last node: a reference that arrives while the tracker runs
    /// (teleoperation, a planner beside it). Step `k` needs nodes up to `k + N`; a step past
    /// what has been pushed is [`TrackError::ReferenceTooShort`].
    pub fn push_reference(
        &mut self,
        theta: &DVector<f64>,
        v: &DVector<f64>,
        a: &DVector<f64>,
    ) -> Result<(), TrackError> {
        let nv = self.model.nv();
        if theta.len() != nv {
            return Err(TrackError::Setting {
                what: "reference",
                message: format!("theta has {} entries, expected {nv}", theta.len()),
            });
        }
        let q = self.model.integrate(&self.model.neutral(), theta)?;
        let sample = NominalTrajectory {
            ts: self.nominal.ts,
            theta: vec![theta.clone()],
            q: vec![q],
            v: vec![v.clone()],
            a: vec![a.clone()],
        };
        self.replace_reference(self.nominal.len(), &sample)
            .map(|_| ())
    }

    /// What the last step did: through [`Self::step`], or through
    /// [`recede_mpc::receding::Controller::control`] (then `step_us` is not measured).
    pub fn last_output(&self) -> &StepOutput {
        &self.output
    }

    /// The plan of the last step over the horizon: the optimal inputs
    /// `u_{k+i} = τ*_{k+i} + δu*_i` (i = 0 … N−1) and the model's prediction
    /// `x_{k+i+1} = x*_{k+i+1} ⊕ δx_{i+1}`, `δx_{i+1} = A_i δx_i + B_i δu*_i + d_i` from the
    /// measured `δx_0`, into `plan` (resized on first use). With limits this is the QP's
    /// solution (also when a fallback was applied instead: [`StepOutput::report`] says so).
    /// With the input delay the model knows, `k` is the node the step planned from (one past
    /// the step) and `δx_0` its predicted deviation.
    /// Costs one forward pass over the horizon; the step itself computes the first move only.
    pub fn plan_into(&mut self, plan: &mut Plan) -> Result<(), TrackError> {
        let (nq, nv, n) = (self.model.nq(), self.model.nv(), self.horizon);
        let Some(k) = self.last_step else {
            return Err(TrackError::Setting {
                what: "plan",
                message: "no step has run yet".into(),
            });
        };
        if self.open_loop {
            return Err(TrackError::Setting {
                what: "plan",
                message: "an open-loop tracker applies τ* and has no plan".into(),
            });
        }
        if self.sent_nominal {
            return Err(TrackError::Setting {
                what: "plan",
                message: "the first step of a delayed loop sends τ* and plans nothing: the \
                          next step has a plan"
                    .into(),
            });
        }
        match &self.constrained {
            Some(constrained) => self.plan_du.copy_from(constrained.plan()),
            None => {
                let built = self.mpc.is_none();
                self.unconstrained()?;
                // After a replaced reference the solver has not seen the new stages yet.
                if !self.mpc_window_current && !built {
                    self.update_unconstrained()?;
                }
                if let Some(mpc) = self.mpc.as_mut() {
                    mpc.solve_into(&self.dx, &mut self.plan_du)?
                }
            }
        }
        plan.resize(n, nq, nv);
        let mut dx = self.dx.clone();
        for i in 0..n {
            let du = self.plan_du.rows(i * nv, nv);
            plan.u[i].copy_from(&(&self.tau_star[k + i] + du - &self.disturbance));
            if !self.model_friction.is_empty() {
                for j in 0..nv {
                    plan.u[i][j] += self.reference_compensation(k + i, j);
                }
            }
            let stage = &self.stages[i];
            dx = &stage.a * &dx + &stage.b * du + &stage.d;
            let node = k + i + 1;
            plan.q[i] = self
                .model
                .integrate(&self.nominal.q[node], &dx.rows(0, nv).into_owned())?;
            plan.v[i].copy_from(&(&self.nominal.v[node] + dx.rows(nv, nv)));
        }
        Ok(())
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
        // The QP solves every step from here on; the unconstrained factors are not needed.
        self.mpc = None;
        self.constrained = Some(ConstrainedStep::new(
            nv,
            self.horizon,
            &self.weights,
            bounds,
            lqr,
            settings,
        )?);
        Ok(self)
    }

    /// Whether a prefetch thread prepares the entering stages ([`Self::enable_prefetch`];
    /// false again once it could not deliver one, see [`Self::prefetch_stopped`]).
    pub fn prefetching(&self) -> bool {
        self.prefetch.is_some() || self.spread.is_some()
    }

    /// Why the prefetch thread stopped delivering stages (the tracker then prepares them
    /// itself, with the same result), or `None`.
    pub fn prefetch_stopped(&self) -> Option<&str> {
        self.prefetch_stopped.as_deref()
    }

    /// Number of control steps the nominal supports (`len − N`; one fewer with the input
    /// delay the model knows, whose step `k` plans from node `k + 1`).
    pub fn max_steps(&self) -> usize {
        (self.nominal.len() - self.horizon).saturating_sub(usize::from(self.model_delay))
    }

    /// The node the last step planned from ([`Self::plan_into`]'s `k`): the step, or with the
    /// input delay the model knows the node after it; `None` before the first step.
    pub fn plan_node(&self) -> Option<usize> {
        self.last_step
    }

    pub fn nominal(&self) -> &NominalTrajectory {
        &self.nominal
    }

    /// The controller's dynamics, for queries between steps (RNEA of a logged state, say);
    /// the stages already prepared are not recomputed.
    pub fn dynamics_mut(&mut self) -> &mut D {
        &mut self.model
    }

    /// `τ*_k` along the nominal.
    pub fn tau_star(&self) -> &[DVector<f64>] {
        &self.tau_star
    }

    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// The stage window, first stage first.
    #[cfg(test)]
    pub(crate) fn stages(&self) -> &VecDeque<Stage> {
        &self.stages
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
        while self.next_node < k + self.horizon - 1 {
            let j = self.next_node + 1;
            // Into the spare buffers first: a failed linearization or ZOH leaves the window
            // as it was, so that a retry of the step starts from it.
            let taken = self
                .prefetch
                .as_ref()
                .map(|p| p.take(j, &mut self.spare_stage, &mut self.output.timing));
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
                    &mut self.output.timing,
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
        self.output.timing = StepTiming::default();
        if k >= self.max_steps() {
            return Err(TrackError::ReferenceTooShort {
                step: k,
                needed: k.saturating_add(self.horizon + usize::from(self.model_delay)),
                last: self.nominal.len() - 1,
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
            self.reference_torque(k, u);
            self.last_step = Some(k);
            self.output.k = k;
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
        self.measure_armature(k);
        if let Err(e) = self.filter_measurement(k) {
            self.restart_armature();
            return Err(e);
        }
        // With the input delay the model knows, the command sent last drives this period:
        // the step plans the next one from the state this one ends in.
        self.from_prediction = self.model_delay && self.pending_for == Some(k);
        self.sent_nominal = self.model_delay && !self.from_prediction;
        let delayed = if self.sent_nominal {
            self.first_delayed_command(k, u)
        } else if self.from_prediction {
            self.predict_pending(k)
        } else {
            Ok(())
        };
        if let Err(e) = delayed {
            if let Some(estimator) = self.estimator.as_mut() {
                estimator.restore();
            }
            self.restart_armature();
            return Err(e);
        }
        if self.sent_nominal {
            return Ok(());
        }
        let node = k + usize::from(self.from_prediction);
        self.input_offset.copy_from(&self.disturbance);
        if !self.model_friction.is_empty() {
            for j in 0..nv {
                self.input_offset[j] -= self.reference_compensation(node, j);
            }
        }
        if let Err(e) = self.solve_step(node, x, u) {
            // The filter goes back to its prediction, so that the step can be retried.
            if let Some(estimator) = self.estimator.as_mut() {
                estimator.restore();
            }
            self.restart_armature();
            return Err(e);
        }
        if self.armature.is_some() {
            // w of the solve's u = τ* + w − input_offset, before any compensation.
            self.model_w.copy_from(u);
            self.model_w -= &self.tau_star[node];
            self.model_w += &self.input_offset;
        }
        if !self.model_friction.is_empty() {
            self.compensate_friction(node, u);
        }
        if self.armature.is_some() {
            self.compensate_armature(node, u);
        }
        let at_effort = self.model_input(node, u);
        if self.from_prediction {
            // Period k ran on the command sent last; this one drives period k + 1.
            self.saturated = self.pending_saturated;
            self.predicted_for = self.estimator.as_ref().map(|_| k + 1);
            self.pending.copy_from(&self.last_du);
            self.pending_for = Some(k + 1);
            self.pending_saturated = at_effort;
        } else {
            self.predict_applied(k, 0, at_effort);
        }
        self.last_du += &self.disturbance;
        if let Some(armature) = self.armature.as_mut() {
            // The torque that moves the model's arm: the plant's known friction takes `c`.
            self.model_w.copy_from(u);
            self.model_w -= &self.compensation;
            armature.applied(&self.model_w, at_effort);
        }
        self.last_step = Some(node);
        self.output.k = k;
        Ok(())
    }

    /// The armature estimate's measurement: `θ_k` as measured (before the filter), the
    /// model's inertia `Ts B_v⁻¹` of the filter's last time update. A step that does not
    /// follow the last restarts its history.
    fn measure_armature(&mut self, k: usize) {
        let (Some(armature), Some(estimator)) = (self.armature.as_mut(), self.estimator.as_ref())
        else {
            return;
        };
        if self.predicted_for != Some(k) {
            armature.restart();
        }
        let nv = self.theta_measured.len();
        self.theta_measured.copy_from(&self.nominal.theta[k]);
        self.theta_measured += self.dx.rows(0, nv);
        armature.measure(&self.theta_measured, estimator.velocity_input_inverse());
        if let Some(estimator) = self.estimator.as_mut() {
            estimator.set_armature(armature.inertia_error());
        }
        if let Some(estimate) = self.output.estimate.as_mut() {
            estimate.armature.copy_from(armature.armature());
        }
    }

    /// After a step that failed: the armature estimate's history holds a measurement whose
    /// torque was never applied, and starts again (`Ĵ` is kept).
    fn restart_armature(&mut self) {
        if let Some(armature) = self.armature.as_mut() {
            armature.restart();
        }
    }

    /// `u += Ĵ ⊙ a_plan`: the armature's torque at the acceleration the first stage plans
    /// under the solve's `w`, `a_plan = (δv_{k+1} + v*_{k+1} − δv̂_k − v*_k) / Ts` with
    /// `δx_{k+1} = A δx̂ + B w + d`. With limits the torque is clamped to the effort.
    fn compensate_armature(&mut self, k: usize, u: &mut DVector<f64>) {
        let Some(armature) = self.armature.as_ref() else {
            return;
        };
        let nv = self.armature_torque.len();
        plan_next(
            &self.stages[0],
            &self.dx,
            &self.model_w,
            &mut self.planned_next,
        );
        let (v, v_next) = (&self.nominal.v[k], &self.nominal.v[k + 1]);
        for j in 0..nv {
            self.planned_acceleration[j] =
                (self.planned_next[nv + j] + v_next[j] - self.dx[nv + j] - v[j]) / self.nominal.ts;
        }
        self.armature_torque.gemv(
            1.0,
            armature.inertia_error(),
            &self.planned_acceleration,
            0.0,
        );
        *u += &self.armature_torque;
        if let Some(constrained) = self.constrained.as_ref() {
            constrained.clamp_effort(u);
        }
        // What the model lacks over the period, as the log's true disturbance counts it.
        if let Some(estimate) = self.output.estimate.as_mut() {
            estimate.disturbance -= &self.armature_torque;
        }
    }

    /// `last_du = u − τ*_node − c`: the applied deviation less the friction compensation (the
    /// model's plant has no friction: compensation and friction cancel), the model's input
    /// but for `d̂`. Whether `u` is at an effort limit.
    fn model_input(&mut self, node: usize, u: &DVector<f64>) -> bool {
        self.last_du.copy_from(u);
        self.last_du -= &self.tau_star[node];
        self.last_du -= &self.compensation;
        if self.armature.is_some() {
            self.last_du -= &self.armature_torque;
        }
        self.constrained
            .as_ref()
            .is_some_and(|constrained| constrained.at_effort(u))
    }

    /// The first command of a delayed loop (the first step, or one after a skip): the plant
    /// holds it through this period and the next, longer than any plan of one period
    /// assumes, so the tracker sends the reference's own torque `τ*_k + c*_k` and plans from
    /// the next step on, from the state that torque leads to.
    fn first_delayed_command(&mut self, k: usize, u: &mut DVector<f64>) -> Result<(), TrackError> {
        let stage_k = self.stage_at(k)?;
        self.reference_torque(k, u);
        if let Some(constrained) = self.constrained.as_ref() {
            constrained.clamp_effort(u);
        }
        self.output.report = None;
        // The model input over period k, and over period k + 1 (node k + 1) below.
        let at_effort = self.model_input(k, u);
        self.predict_applied(k, stage_k, at_effort);
        self.pending.copy_from(&self.last_du);
        self.pending += &self.tau_star[k];
        self.pending -= &self.tau_star[k + 1];
        self.pending_for = Some(k + 1);
        self.pending_saturated = at_effort;
        self.last_du += &self.disturbance;
        self.last_step = Some(k);
        self.output.k = k;
        Ok(())
    }

    /// `u = τ*_k + c*_k`, the reference's own torque, with `compensation = c*_k` (zero
    /// without known friction).
    fn reference_torque(&mut self, k: usize, u: &mut DVector<f64>) {
        self.compensation.fill(0.0);
        for j in 0..self.model_friction.len() {
            self.compensation[j] = self.reference_compensation(k, j);
        }
        u.copy_from(&self.tau_star[k]);
        *u += &self.compensation;
    }

    /// The filter's time update over period `k` through stage `stage` of the window, with
    /// the model input `last_du`; `at_effort`: whether that input held a joint at its limit.
    fn predict_applied(&mut self, k: usize, stage: usize, at_effort: bool) {
        if let Some(estimator) = self.estimator.as_mut() {
            let stage = &self.stages[stage];
            estimator.predict(&stage.a, &stage.b, &stage.d, &self.last_du);
            self.predicted_for = Some(k + 1);
            self.saturated = at_effort;
        }
    }

    /// The index of stage `k` in the window, which is moved on to start at `k` where it does
    /// not hold it (after a skipped step).
    fn stage_at(&mut self, k: usize) -> Result<usize, TrackError> {
        let first = (self.next_node + 1).saturating_sub(self.horizon);
        if k < first {
            return Err(TrackError::Setting {
                what: "step",
                message: format!(
                    "step {k} is before the stages of the last step ({first} on): step on"
                ),
            });
        }
        if k > self.next_node {
            self.advance_window(k)?;
            return Ok(0);
        }
        Ok(k - first)
    }

    /// The deviation at the end of period `k` under the command sent last (`pending`): the
    /// filter's time update through stage `k`, or without a filter the model's
    /// `A_k δx + B_k w + d_k`, into `dx`.
    fn predict_pending(&mut self, k: usize) -> Result<(), TrackError> {
        let stage_k = self.stage_at(k)?;
        let stage = &self.stages[stage_k];
        if let Some(estimator) = self.estimator.as_mut() {
            estimator.predict(&stage.a, &stage.b, &stage.d, &self.pending);
            self.dx.copy_from(&estimator.deviation());
        } else {
            plan_next(stage, &self.dx, &self.pending, &mut self.planned_next);
            self.dx.copy_from(&self.planned_next);
        }
        Ok(())
    }

    /// `c*_k` of joint `j`: the torque that cancels the model's joint friction along the
    /// reference over period `k`, `b v̄* + f_c tanh(v̄* / v_s)` with `v̄*` the reference's mean
    /// velocity over the period.
    fn reference_compensation(&self, k: usize, j: usize) -> f64 {
        let f = self.model_friction[j];
        let v = 0.5 * (self.nominal.v[k][j] + self.nominal.v[k + 1][j]);
        f.damping * v + f.coulomb * (v / COULOMB_VELOCITY_SCALE).tanh()
    }

    /// `u = τ*_k + w − d̂ + c_k` from the solve's `u = τ*_k + w − (d̂ − c*_k)`: `c_k = b v̄ +
    /// f_c tanh(v̄* / v_s)` cancels the model's joint friction over the period, with `v̄` the
    /// mean velocity the controller plans (the deviation now and the first stage's prediction
    /// under `w`) and `v̄*` the reference's. Coulomb
    /// friction follows the reference: its sign flips where the reference reverses, not with
    /// the estimate's noise at rest. With limits the torque is clamped to the effort.
    fn compensate_friction(&mut self, k: usize, u: &mut DVector<f64>) {
        let nv = self.compensation.len();
        // w, the model's input, and the planned next deviation A δx + B w + d.
        self.last_du.copy_from(u);
        self.last_du -= &self.tau_star[k];
        self.last_du += &self.input_offset;
        plan_next(
            &self.stages[0],
            &self.dx,
            &self.last_du,
            &mut self.planned_next,
        );
        for j in 0..nv {
            // c_k = c*_k + b (v̄ − v̄*): the planned deviation's mean velocity on top.
            let deviation = 0.5 * (self.dx[nv + j] + self.planned_next[nv + j]);
            self.compensation[j] =
                self.reference_compensation(k, j) + self.model_friction[j].damping * deviation;
        }
        u.copy_from(&self.tau_star[k]);
        *u += &self.last_du;
        *u -= &self.disturbance;
        *u += &self.compensation;
        if let Some(constrained) = self.constrained.as_ref() {
            constrained.clamp_effort(u);
        }
    }

    /// The measurement update of the estimator, if there is one: `dx` becomes the estimated
    /// deviation, `disturbance` the estimated `d̂`. A step that does not follow the one the
    /// filter predicted for (the first, or after a skip) starts from the prior.
    fn filter_measurement(&mut self, k: usize) -> Result<(), TrackError> {
        let Some(estimator) = self.estimator.as_mut() else {
            return Ok(());
        };
        if self.predicted_for != Some(k) {
            estimator.reset();
            self.saturated = false;
        }
        estimator.save();
        // The period just ended drove a joint at its effort limit: hold d̂ (anti-windup).
        estimator.update_holding(&self.dx, self.saturated)?;
        self.dx.copy_from(&estimator.deviation());
        let nv = self.disturbance.len();
        if estimator.config().offset_free {
            self.disturbance.copy_from(&estimator.disturbance());
        }
        if let Some(estimate) = self.output.estimate.as_mut() {
            estimate.theta.copy_from(&self.nominal.theta[k]);
            estimate.theta += self.dx.rows(0, nv);
            estimate.v.copy_from(&self.nominal.v[k]);
            estimate.v += self.dx.rows(nv, nv);
            estimate.disturbance.copy_from(&self.disturbance);
        }
        Ok(())
    }

    /// Window, first stage and solve of a step from the deviation in `dx`: `u` the torque.
    fn solve_step(
        &mut self,
        k: usize,
        x: &DVector<f64>,
        u: &mut DVector<f64>,
    ) -> Result<(), TrackError> {
        if self.linearization.along_plan() {
            return self.solve_along(k, u);
        }
        let entered = if k > 0 { self.advance_window(k)? } else { 0 };
        if self.relinearize_first {
            self.mpc_window_current = false;
            let (nq, nv) = (self.model.nq(), self.model.nv());
            let first = &mut self.first;
            if self.estimator.is_some() || self.from_prediction {
                first.tangent.copy_from(&self.dx.rows(0, nv));
                self.model
                    .integrate_into(&self.nominal.q[k], &first.tangent, &mut first.q)?;
                first.v.copy_from(&self.nominal.v[k]);
                first.v += self.dx.rows(nv, nv);
            } else {
                first.q.copy_from(&x.rows(0, nq));
                first.v.copy_from(&x.rows(nq, nv));
            }
            self.measured_first_stage(k)?;
        }
        if self.constrained.is_some() {
            // The QP keeps its own factors; `mpc` is left behind the window.
            self.mpc_window_current = false;
            self.solve_constrained(k, u);
        } else {
            if entered > 0 || !self.mpc_window_current || self.mpc.is_none() {
                let start = Instant::now();
                if self.mpc.is_none() {
                    self.unconstrained()?;
                } else if entered == 1 && self.mpc_window_current {
                    let window = self.stages.make_contiguous();
                    let updated = match self.mpc.as_mut() {
                        Some(mpc) => mpc.shift(window),
                        None => Ok(()),
                    };
                    self.mpc_window_current = updated.is_ok();
                    updated?;
                } else {
                    self.update_unconstrained()?;
                }
                self.output.timing.build_us = start.elapsed().as_secs_f64() * 1e6;
            }
            let start = Instant::now();
            if let Some(mpc) = self.mpc.as_mut() {
                mpc.first_move_into(&self.dx, None, &mut self.du_first)?;
            }
            self.output.timing.solve_us = start.elapsed().as_secs_f64() * 1e6;
            u.copy_from(&self.du_first);
            *u += &self.tau_star[k];
            *u -= &self.input_offset;
        }
        Ok(())
    }

    /// The QP on the current stages from `dx`, when constrained: its report, its times added
    /// to the step's, `u` the torque; whether there is a QP.
    fn solve_constrained(&mut self, k: usize, u: &mut DVector<f64>) -> bool {
        let Some(constrained) = self.constrained.as_mut() else {
            return false;
        };
        let report = constrained.step(
            k,
            self.stages.make_contiguous(),
            &self.dx,
            &self.nominal.theta,
            &self.nominal.v,
            &self.tau_star,
            &self.input_offset,
            u,
        );
        self.output.timing.solve_us += report.solve_us;
        self.output.timing.build_us += report.update_us;
        self.output.report = Some(report);
        true
    }

    /// Rebuilds the unconstrained solver's factors from the whole window.
    fn update_unconstrained(&mut self) -> Result<(), TrackError> {
        let window = self.stages.make_contiguous();
        let updated = match self.mpc.as_mut() {
            Some(mpc) => mpc.update(window),
            None => Ok(()),
        };
        self.mpc_window_current = updated.is_ok();
        Ok(updated?)
    }

    /// Replace the first stage by the model of the step from the measured state
    /// (`first.q`, `first.v`): the ZOH of the linearization at `(x_k, τ*_k + δu_g)` (δu_g the
    /// last applied deviation) with its affine term `f(x_k, τ*_k + δu_g)`, one call of the
    /// dynamics. The step from `x_k` at `δu = δu_g` is then the linearized flow `Γ f`
    /// (`Γ = ∫₀^Ts e^{Ac s} ds`), which differs from the nonlinear step by terms of second
    /// order in the step (the curvature of `f` over a period), and the model is first-order
    /// accurate around it however far `x_k` is from the nominal. Allocates nothing with a
    /// backend whose `linearize_into`, `integrate_into` and `difference_into` do not.
    fn measured_first_stage(&mut self, k: usize) -> Result<(), TrackError> {
        stage_at_point(
            &mut self.model,
            &mut self.zoh,
            &self.nominal,
            &self.tau_star,
            k,
            &mut self.first,
            &self.dx,
            &self.last_du,
            None,
            &mut self.stages[0],
            &mut self.output.timing,
        )
    }
}

/// `next = A δx + B w + d`: the deviation the first stage plans under the model's input `w`.
fn plan_next(stage: &Stage, dx: &DVector<f64>, w: &DVector<f64>, next: &mut DVector<f64>) {
    next.gemv(1.0, &stage.a, dx, 0.0);
    next.gemv(1.0, &stage.b, w, 1.0);
    *next += &stage.d;
}

/// The stage from node `j` at the point `(point.q, point.v)`, whose deviation from the
/// nominal is `dx_bar`, with the model's input `τ*_j + w_bar`: the ZOH of the linearization
/// there with its affine term `f`, so that the step from the point is `Γ f`
/// (`Γ = ∫₀^Ts e^{Ac s} ds`), and `d = (x̄ ⊕ Γ f) ⊖ x*_{j+1} − A δx̄ − B w̄`: exact at the point,
/// first-order accurate around it, one call of the dynamics. Allocates nothing with a
/// backend whose `linearize_into`, `integrate_into` and `difference_into` do not. With
/// `rk4 = Some((ts, substeps))` the stage is the RK4 map instead ([`linearize_point`]).
#[allow(clippy::too_many_arguments)]
pub(crate) fn stage_at_point<D: Dynamics>(
    model: &mut D,
    zoh: &mut recede_zoh::SecondOrderZoh,
    nominal: &NominalTrajectory,
    tau_star: &[DVector<f64>],
    j: usize,
    point: &mut FirstStage,
    dx_bar: &DVector<f64>,
    w_bar: &DVector<f64>,
    rk4: Option<(f64, usize)>,
    stage: &mut Stage,
    timing: &mut StepTiming,
) -> Result<(), TrackError> {
    let start = Instant::now();
    linearize_point(model, tau_star, j, point, w_bar, rk4)?;
    let linearized = Instant::now();
    discretize_point(model, zoh, nominal, j, point, dx_bar, w_bar, stage)?;
    timing.linearize_us += (linearized - start).as_secs_f64() * 1e6;
    timing.zoh_us += linearized.elapsed().as_secs_f64() * 1e6;
    Ok(())
}

/// The first half of [`stage_at_point`]: the linearization at the point, the input
/// `τ*_j + w_bar` into `point.u`; with `rk4 = Some((ts, substeps))` instead the RK4 step
/// from the point, its end and exact derivatives into `point.end`, `point.rk4`
/// ([`crate::PlanDefect::Rk4`]).
pub(crate) fn linearize_point<D: Dynamics>(
    model: &mut D,
    tau_star: &[DVector<f64>],
    j: usize,
    point: &mut FirstStage,
    w_bar: &DVector<f64>,
    rk4: Option<(f64, usize)>,
) -> Result<(), TrackError> {
    point.u.copy_from(&tau_star[j]);
    point.u += w_bar;
    match rk4 {
        Some((ts, substeps)) => {
            let (q, v, a, b) = recede_robot::simulate::rk4_step_linearized(
                model, &point.q, &point.v, &point.u, ts, substeps,
            )?;
            point.end = Some((q, v));
            point.rk4 = Some((a, b));
        }
        None => {
            model.linearize_into(&point.q, &point.v, &point.u, &mut point.lin)?;
            point.end = None;
            point.rk4 = None;
        }
    }
    Ok(())
}

/// The second half of [`stage_at_point`]: the ZOH of `point.lin` and the defect.
#[allow(clippy::too_many_arguments)]
pub(crate) fn discretize_point<D: Dynamics + ?Sized>(
    model: &D,
    zoh: &mut recede_zoh::SecondOrderZoh,
    nominal: &NominalTrajectory,
    j: usize,
    point: &mut FirstStage,
    dx_bar: &DVector<f64>,
    w_bar: &DVector<f64>,
    stage: &mut Stage,
) -> Result<(), TrackError> {
    let nv = model.nv();
    match &point.rk4 {
        // The RK4 map's own derivatives.
        Some((a, b)) => {
            stage.a.copy_from(a);
            stage.b.copy_from(b);
        }
        None => zoh.discretize_affine_into(
            &point.lin.ac,
            &point.lin.bc,
            &point.lin.f,
            nominal.ts,
            &mut stage.a,
            &mut stage.b,
            &mut point.step,
        )?,
    }
    match &point.end {
        // The RK4 step's end.
        Some((q_end, v_end)) => {
            model.difference_into(&nominal.q[j + 1], q_end, &mut point.tangent)?;
            stage.d.rows_mut(0, nv).copy_from(&point.tangent);
            for m in 0..nv {
                stage.d[nv + m] = v_end[m] - nominal.v[j + 1][m];
            }
        }
        // x̄ ⊕ Γ f.
        None => {
            point.tangent.copy_from(&point.step.rows(0, nv));
            model.integrate_into(&point.q, &point.tangent, &mut point.q_next)?;
            model.difference_into(&nominal.q[j + 1], &point.q_next, &mut point.tangent)?;
            stage.d.rows_mut(0, nv).copy_from(&point.tangent);
            for m in 0..nv {
                stage.d[nv + m] = point.v[m] + point.step[nv + m] - nominal.v[j + 1][m];
            }
        }
    }
    // d −= A δx̄ + B w̄: exact at the point.
    point.step.gemv(1.0, &stage.a, dx_bar, 0.0);
    point.step.gemv(1.0, &stage.b, w_bar, 1.0);
    stage.d -= &point.step;
    Ok(())
}

/// The point `x*_j ⊕ dx_bar` into `point.q`, `point.v`.
pub(crate) fn point_at<D: Dynamics + ?Sized>(
    model: &D,
    nominal: &NominalTrajectory,
    j: usize,
    dx_bar: &DVector<f64>,
    point: &mut FirstStage,
) -> Result<(), TrackError> {
    let nv = model.nv();
    point.tangent.copy_from(&dx_bar.rows(0, nv));
    model.integrate_into(&nominal.q[j], &point.tangent, &mut point.q)?;
    point.v.copy_from(&nominal.v[j]);
    point.v += dx_bar.rows(nv, nv);
    Ok(())
}

/// A stage's point and buffers ([`stage_at_point`]): the measured first stage's, and those
/// of the stages along the plan.
#[derive(Debug, Clone)]
pub(crate) struct FirstStage {
    /// The state the stage starts from and the torque it is linearized at.
    q: DVector<f64>,
    v: DVector<f64>,
    u: DVector<f64>,
    lin: recede_robot::ContinuousLinearization,
    /// `Γ f`, the stage's step from `x_k` (`2nv`); then `A δx + B δu_g`.
    step: DVector<f64>,
    /// A tangent vector (`nv`) and the configuration the step reaches (`nq`).
    tangent: DVector<f64>,
    q_next: DVector<f64>,
    /// With [`crate::PlanDefect::Rk4`]: the end `(q, v)` of the RK4 step from the point,
    /// and its derivatives `(A, B)`.
    end: Option<(DVector<f64>, DVector<f64>)>,
    rk4: Option<(DMatrix<f64>, DMatrix<f64>)>,
}

impl FirstStage {
    pub(crate) fn new(nq: usize, nv: usize) -> Self {
        Self {
            q: DVector::zeros(nq),
            v: DVector::zeros(nv),
            u: DVector::zeros(nv),
            lin: recede_robot::ContinuousLinearization::zeros(nv),
            step: DVector::zeros(2 * nv),
            tangent: DVector::zeros(nv),
            q_next: DVector::zeros(nq),
            end: None,
            rk4: None,
        }
    }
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
        self.control_step(k, x, u).map_err(LoopError::controller)?;
        self.output.u.copy_from(u);
        Ok(())
    }
}

impl<D: Dynamics> LtvTracker<D> {
    /// Prepare the stages that enter the horizon (linearization at the nominal node and
    /// ZOH) on a thread of their own, up to [`crate::prefetch::DEPTH`] stages ahead, while
    /// the steps run the recursion. The thread works on an independent instance of the
    /// tracker's model ([`Dynamics::duplicate`]); the moves are those of the tracker without
    /// prefetch, bit for bit, and a step waits only for what the thread has not finished.
    /// If the thread cannot deliver a stage, the tracker prepares the stages itself from
    /// then on ([`Self::prefetch_stopped`] says why). Along the plan
    /// ([`TrackerConfig::linearization`]) every stage is prepared every step: the step
    /// linearizes them one after the other (with Pinocchio, inside Python), and the thread
    /// discretizes each (ZOH and defect) as soon as it is linearized, with the same bits.
    /// Errors (the tracker is unchanged): the backend cannot make a second instance, or the
    /// thread cannot start.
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
        if self.linearization.along_plan() {
            // Every stage every step: the thread discretizes while this one linearizes.
            self.spread = Some(spread::Spread::spawn(
                worker,
                self.nominal.clone(),
                self.horizon,
                &self.spare_stage,
            )?);
            self.prefetch_stopped = None;
            return Ok(());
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

/// The first entry of `q`, then `v`, that is NaN or infinite.
fn first_non_finite(q: &DVector<f64>, v: &DVector<f64>) -> Option<(&'static str, usize, f64)> {
    let find = |what, x: &DVector<f64>| {
        x.iter()
            .position(|e| !e.is_finite())
            .map(|i| (what, i, x[i]))
    };
    find("q", q).or_else(|| find("v", v))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ConstraintMode, TrackWeights};
    use recede_robot::{PlanarTwoLink, Sinusoid};

    fn planar(constraints: ConstraintMode) -> LtvTracker<PlanarTwoLink> {
        let registry = recede_robot::Registry::builtin().expect("the built-in registry");
        let urdf = registry
            .get("planar_2link")
            .and_then(|entry| entry.urdf_path(None))
            .expect("the project's planar arm");
        let robot = recede_robot::RobotModel::from_urdf_file(&urdf, &Default::default())
            .expect("the planar arm loads");
        let arm = PlanarTwoLink::default();
        let path = Sinusoid {
            center: DVector::from_vec(vec![0.3, -0.4]),
            amplitude: DVector::from_vec(vec![0.2, 0.2]),
            frequency: DVector::from_vec(vec![0.5, 0.5]),
        };
        let mut config = TrackerConfig::default_for(2);
        config.ts = 0.01;
        config.horizon = 10;
        config.weights = TrackWeights::uniform(2, 1e4, 1.0, 1e-3);
        config.solver = Solver::Condensed;
        config.constraints = constraints;
        let nominal = NominalTrajectory::sample(&arm, &path, config.ts, 30).expect("nominal");
        LtvTracker::for_robot(&robot, arm, nominal, &config).expect("tracker")
    }

    #[test]
    fn a_tracker_with_limits_never_builds_the_unconstrained_solver() {
        let mut tracker = planar(ConstraintMode::Urdf);
        assert!(tracker.mpc.is_none(), "built at construction");
        let nominal = tracker.nominal().clone();
        for k in 0..3 {
            tracker.step(k, &nominal.q[k], &nominal.v[k]).expect("step");
        }
        assert!(tracker.mpc.is_none(), "built by a step");
        let mut plan = Plan::default();
        tracker.plan_into(&mut plan).expect("plan");
        assert!(tracker.mpc.is_none(), "built by the plan");
        // Without limits the solver is there from the start.
        assert!(planar(ConstraintMode::None).mpc.is_some());
    }

    #[test]
    fn a_non_finite_measurement_is_refused_and_the_tracker_keeps_going() {
        for constraints in [ConstraintMode::Urdf, ConstraintMode::None] {
            let mut tracker = planar(constraints);
            let nominal = tracker.nominal().clone();
            tracker
                .step(0, &nominal.q[0], &nominal.v[0])
                .expect("step 0");
            let mut v = nominal.v[1].clone();
            v[1] = f64::NAN;
            let Err(err) = tracker.step(1, &nominal.q[1], &v) else {
                panic!("a NaN velocity was accepted");
            };
            assert!(
                err.to_string().contains("measured v[1] is NaN at step 1"),
                "{err}"
            );
            let out = tracker
                .step(1, &nominal.q[1], &nominal.v[1])
                .expect("retry");
            assert!(out.u.iter().all(|u| u.is_finite()));
        }
    }
}
