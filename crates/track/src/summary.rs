//! A run's log, built from the step outputs, and its summary.
use nalgebra::DVector;

use crate::{
    outcome_name, status_name, Estimate, StepOutput, StepReport, StepTiming, TrackError,
    TrackerConfig,
};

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
    /// The QPs (or unconstrained solves) of each step ([`StepOutput::sqp_iterations`]).
    pub sqp_iterations: Vec<u32>,
    /// With an estimator: what it made of each step's measurement (empty without).
    pub estimates: Vec<Estimate>,
    /// The torque disturbance the plant really had at each step, as the controller's model
    /// sees it (`RNEA_model(q, v, q̈_plant) − u`), when the caller knows it (a simulation).
    pub disturbance: Vec<DVector<f64>>,
}

/// Median, 99th percentile and maximum.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Percentiles {
    pub median: f64,
    pub p99: f64,
    pub max: f64,
}

impl TrackLog {
    /// An empty log with room for `steps` steps: no reallocation during the run, and the
    /// memory it takes is known before it starts. Errors when that memory cannot be had.
    pub fn with_capacity(steps: usize) -> Result<Self, TrackError> {
        let mut log = Self::default();
        let refused = |_| TrackError::Setting {
            what: "log",
            message: format!("no memory for a log of {steps} steps: run fewer steps"),
        };
        log.t.try_reserve_exact(steps).map_err(refused)?;
        log.q.try_reserve_exact(steps).map_err(refused)?;
        log.q_ref.try_reserve_exact(steps).map_err(refused)?;
        log.v.try_reserve_exact(steps).map_err(refused)?;
        log.v_ref.try_reserve_exact(steps).map_err(refused)?;
        log.u.try_reserve_exact(steps).map_err(refused)?;
        log.step_us.try_reserve_exact(steps).map_err(refused)?;
        log.timing.try_reserve_exact(steps).map_err(refused)?;
        log.reports.try_reserve_exact(steps).map_err(refused)?;
        log.sqp_iterations
            .try_reserve_exact(steps)
            .map_err(refused)?;
        Ok(log)
    }

    /// Bytes one step of the log takes for `dof` joints (heap blocks of the vectors counted
    /// with the allocator's 16-byte header).
    pub fn bytes_per_step(dof: usize) -> usize {
        let vector = std::mem::size_of::<DVector<f64>>() + 8 * dof + 16;
        5 * vector
            + 2 * std::mem::size_of::<f64>()
            + std::mem::size_of::<StepTiming>()
            + std::mem::size_of::<Option<StepReport>>()
            + std::mem::size_of::<u32>()
    }

    /// Record one step: the time, the true joint coordinates and velocity, the reference at
    /// the step, and what [`crate::LtvTracker::step`] returned.
    pub fn record(
        &mut self,
        t: f64,
        q: DVector<f64>,
        q_ref: DVector<f64>,
        v: DVector<f64>,
        v_ref: DVector<f64>,
        out: &StepOutput,
    ) {
        self.t.push(t);
        self.q.push(q);
        self.q_ref.push(q_ref);
        self.v.push(v);
        self.v_ref.push(v_ref);
        self.u.push(out.u.clone());
        self.step_us.push(out.step_us);
        self.timing.push(out.timing);
        self.reports.push(out.report);
        self.sqp_iterations.push(out.sqp_iterations);
        if let Some(estimate) = &out.estimate {
            self.estimates.push(estimate.clone());
        }
    }

    /// Room for `steps` estimates and true disturbances (a run with an estimator).
    pub fn reserve_estimates(&mut self, steps: usize) -> Result<(), TrackError> {
        let refused = |_| TrackError::Setting {
            what: "log",
            message: format!("no memory for the estimates of {steps} steps: run fewer steps"),
        };
        self.estimates.try_reserve_exact(steps).map_err(refused)?;
        self.disturbance.try_reserve_exact(steps).map_err(refused)
    }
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

/// Why a run stopped early.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The plant left the bounds of [`crate::divergence`].
    Diverged,
    /// The controller's step returned an error.
    ControllerFailed,
    /// The simulated plant could not make the step.
    PlantFailed,
    /// The caller asked the run to stop (Ctrl-C).
    Interrupted,
}

/// A run that stopped at `step` (`t = step · Ts`): the log holds steps `0 … step − 1`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Stopped {
    pub reason: StopReason,
    pub step: usize,
    pub t: f64,
    /// What happened, as the command reports it.
    pub message: String,
}

/// Figures of a tracking run (`summary.json`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrackSummary<S = ()> {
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
    /// `Σ_k (δx_kᵀ Q δx_k + δu_kᵀ R δu_k)` over every step of the run, with the controller's
    /// `Q` and `R`, `δx_k` the true state's deviation from the reference and `δu_k = u_k − τ*_k`
    /// ([`closed_loop_cost`]); `None` where the caller did not compute it (it needs `τ*`).
    pub closed_loop_cost: Option<f64>,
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
    /// Median and largest number of QPs per step: 1 but with SQP.
    pub sqp_iterations_median: u32,
    pub sqp_iterations_max: u32,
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
    /// Whether the run made every step it was asked for (`steps` of them).
    pub completed: bool,
    /// Why the run stopped before its last step, or `None` when it completed.
    pub stopped: Option<Stopped>,
    /// With an estimator: how close its estimates were (`None` without).
    pub estimator: Option<EstimatorSummary>,
    /// What the run was (the caller's experiment and the controller's configuration).
    pub settings: S,
}

/// The estimator's errors over `t ≥ settle_time`, max over joints (the true values are the
/// log's: the simulation knows them).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EstimatorSummary {
    /// `max |θ̂ − θ|` (rad).
    pub max_position_error_rad: f64,
    /// `max |v̂ − v|` (rad/s).
    pub max_velocity_error_rad_s: f64,
    /// `max |d̂ − d|` against the true disturbance, when the log has it (N·m).
    pub max_disturbance_error_nm: Option<f64>,
    /// Per joint, `d̂` and the true disturbance at the last step (N·m).
    pub final_disturbance_estimate_nm: Vec<f64>,
    pub final_disturbance_nm: Vec<f64>,
    /// Per joint, the armature estimate `Ĵ` at the last step (kg·m²), when it is estimated
    /// ([`crate::armature`]; empty otherwise).
    pub final_armature_estimate_kg_m2: Vec<f64>,
}

/// [`EstimatorSummary`] of a log, over the steps `settled`.
fn estimator_summary(
    log: &TrackLog,
    config: &TrackerConfig,
    settled: &[usize],
) -> Option<EstimatorSummary> {
    let estimator = config.estimator.as_ref()?;
    if log.estimates.len() != log.t.len() || log.estimates.is_empty() {
        return None;
    }
    let offset_free = estimator.offset_free;
    let with_truth = offset_free && log.disturbance.len() == log.t.len();
    let (mut position, mut velocity, mut disturbance) = (0.0_f64, 0.0_f64, 0.0_f64);
    for &k in settled {
        let e = &log.estimates[k];
        position = position.max((&e.theta - &log.q[k]).amax());
        velocity = velocity.max((&e.v - &log.v[k]).amax());
        if with_truth {
            disturbance = disturbance.max((&e.disturbance - &log.disturbance[k]).amax());
        }
    }
    let last = log.estimates.len() - 1;
    Some(EstimatorSummary {
        max_position_error_rad: position,
        max_velocity_error_rad_s: velocity,
        max_disturbance_error_nm: with_truth.then_some(disturbance),
        final_disturbance_estimate_nm: log.estimates[last].disturbance.iter().copied().collect(),
        final_disturbance_nm: if with_truth {
            log.disturbance[last].iter().copied().collect()
        } else {
            Vec::new()
        },
        final_armature_estimate_kg_m2: if armature_estimated(config) {
            log.estimates[last].armature.iter().copied().collect()
        } else {
            Vec::new()
        },
    })
}

/// Whether `config` estimates the armature ([`crate::EstimatorConfig::armature`]: with
/// offset-free tracking, not with a known input delay).
pub fn armature_estimated(config: &TrackerConfig) -> bool {
    !config.open_loop
        && !config.model_delay
        && config
            .estimator
            .as_ref()
            .is_some_and(|e| e.offset_free && e.armature)
}

/// The summary of a run from its log: tracking errors over `t ≥ settle_time` (joint
/// coordinates), the largest `|u| / effort`, the first violation of each limit of `robot`,
/// and per step what the QP did, what was applied and how long it took.
/// The closed-loop cost `Σ_k (δx_kᵀ Q δx_k + δu_kᵀ R δu_k)` of a log, over its steps, with
/// the diagonal weights of `config` and `tau_star[k]` the nominal torque of step `k`:
/// `δx_k = (θ_k − θ*_k, v_k − v*_k)` of the logged true state, `δu_k = u_k − τ*_k` of the
/// commanded torque. The figure by which linearizations of one scenario compare.
pub fn closed_loop_cost(log: &TrackLog, config: &TrackerConfig, tau_star: &[DVector<f64>]) -> f64 {
    let w = &config.weights;
    let mut cost = 0.0;
    for (k, tau) in tau_star.iter().enumerate().take(log.t.len()) {
        for (j, tau_j) in tau.iter().enumerate().take(w.position.len()) {
            let (e, ev) = (log.q[k][j] - log.q_ref[k][j], log.v[k][j] - log.v_ref[k][j]);
            let du = log.u[k][j] - tau_j;
            cost += w.position[j] * e * e + w.velocity[j] * ev * ev + w.torque[j] * du * du;
        }
    }
    cost
}

pub fn summarize<S: Clone>(
    robot: &recede_robot::RobotModel,
    robot_name: &str,
    log: &TrackLog,
    config: &TrackerConfig,
    settle_time: f64,
    settings: &S,
) -> TrackSummary<S> {
    let dof = robot.dof();
    let settled: Vec<usize> = (0..log.t.len())
        .filter(|&k| log.t[k] >= settle_time - 1e-12)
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
        ts: config.ts,
        horizon: config.horizon,
        steps: log.t.len(),
        max_tracking_error_rad: max_err,
        rms_tracking_error_rad: rms,
        closed_loop_cost: None,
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
        sqp_iterations_median: {
            let mut n = log.sqp_iterations.clone();
            n.sort_unstable();
            n.get(n.len() / 2).copied().unwrap_or(0)
        },
        sqp_iterations_max: log.sqp_iterations.iter().copied().max().unwrap_or(0),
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
        completed: true,
        stopped: None,
        estimator: estimator_summary(log, config, &settled),
        settings: settings.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_too_large_to_allocate_is_an_error() {
        assert!(matches!(
            TrackLog::with_capacity(usize::MAX / 2),
            Err(TrackError::Setting { what: "log", .. })
        ));
        assert_eq!(TrackLog::with_capacity(10).unwrap().t.capacity(), 10);
    }
}
