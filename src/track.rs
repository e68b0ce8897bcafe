//! Tracking experiments: a scenario (the controller's [`TrackerConfig`] and what the
//! simulation does to the plant), the simulated plant with noise and disturbances, the run
//! loop, its log and summary (`recede track`). The controller itself is
//! [`recede_track::LtvTracker`] (re-exported here with its configuration types).
use nalgebra::DVector;
use recede_mpc::receding::{LoopError, Plant};
use recede_robot::simulate::RobotPlant;
use recede_robot::{Dynamics, NominalTrajectory};

pub use recede_track::{
    outcome_name, status_name, ConstraintMode, JointBounds, LtvTracker, Plan, QpSolver, Solver,
    StepOutput, StepReport, StepTiming, Terminal, TrackError, TrackWeights, TrackerConfig,
    DEFAULT_POSITION_WEIGHT, DEFAULT_TORQUE_WEIGHT, DEFAULT_VELOCITY_WEIGHT, MAX_HORIZON,
};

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
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ReferenceKind {
    /// `θ_i(t) = home_i + a_i sin(2π f t)`, `a_i` clipped to the joint's position range.
    Sine,
    /// Minimum-jerk moves home → home + a → home − a → home, each lasting `1 / (2f)`.
    Minjerk,
}

/// A tracking run: the controller's configuration and the experiment around it (reference,
/// duration, initial offset, what the simulation does to the plant).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Scenario {
    /// What the controller needs (period, horizon, weights, solver, limits, ...).
    #[serde(flatten)]
    pub tracker: TrackerConfig,
    pub duration: f64,
    pub reference: ReferenceKind,
    /// rad (per joint, before clipping to the limits).
    pub amplitude: f64,
    /// Hz.
    pub frequency: f64,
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
    /// The default scenario of `recede track` for `model`: the controller of
    /// [`TrackerConfig::for_robot`] and the experiment of [`Self::default_for`].
    pub fn for_robot(model: &recede_robot::RobotModel) -> Self {
        Self {
            tracker: TrackerConfig::for_robot(model),
            ..Self::default_for(model.dof())
        }
    }

    /// The default scenario of `recede track` for `dof` joints: the controller of
    /// [`TrackerConfig::default_for`] (Ts = 5 ms, N = 20, URDF limits in a QP), a 0.3 rad,
    /// 0.5 Hz sinusoid on every joint around home, 0.05 rad initial offset, 3 s.
    pub fn default_for(dof: usize) -> Self {
        Self {
            tracker: TrackerConfig::default_for(dof),
            duration: 3.0,
            reference: ReferenceKind::Sine,
            amplitude: 0.3,
            frequency: 0.5,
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
        (self.duration / self.tracker.ts).round() as usize
    }

    /// Checks every setting; the message says what is wrong.
    pub fn validate(&self, dof: usize) -> Result<(), TrackError> {
        let bad = |what: &'static str, message: String| Err(TrackError::Setting { what, message });
        let ts = self.tracker.ts;
        for (what, v) in [("duration", self.duration), ("mismatch", self.mismatch)] {
            if !(v.is_finite() && v > 0.0) {
                return bad(what, format!("{v} must be finite and > 0"));
            }
        }
        self.tracker.validate(dof)?;
        if self.duration / ts > MAX_STEPS as f64 {
            return bad(
                "duration",
                format!(
                    "{} s at Ts = {} s is more than {MAX_STEPS} steps",
                    self.duration, ts
                ),
            );
        }
        // Above the Nyquist frequency the sampled reference is meaningless.
        if self.frequency > 0.5 / ts {
            return bad(
                "frequency",
                format!(
                    "{} Hz is above the Nyquist frequency 1/(2 Ts) = {} Hz",
                    self.frequency,
                    0.5 / ts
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
        if self.steps() == 0 {
            return bad(
                "duration",
                format!("{} s is shorter than one period ({} s)", self.duration, ts),
            );
        }
        Ok(())
    }
}

/// Largest number of control steps of one run.
pub const MAX_STEPS: usize = 10_000_000;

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
    let nodes = scenario.steps() + scenario.tracker.horizon + 1;
    let nominal = match scenario.reference {
        ReferenceKind::Sine => {
            NominalTrajectory::sample(dynamics, &sine, scenario.tracker.ts, nodes)?
        }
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
            NominalTrajectory::sample(dynamics, &path, scenario.tracker.ts, nodes)?
        }
    };
    // With limits in the QP the reference must stay inside the backed-off velocity limits too.
    let mut checked = model.clone();
    if scenario.tracker.constraints == ConstraintMode::Urdf {
        for joint in &mut checked.joints {
            joint.limits.velocity *= 1.0 - scenario.tracker.limit_margin;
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
    let mut tracker = LtvTracker::for_robot(robot, model, nominal, &scenario.tracker)?;
    if tracker.max_steps() < steps {
        return Err(TrackError::Setting {
            what: "nominal",
            message: format!(
                "covers {} steps with N = {}, the scenario needs {steps}",
                tracker.max_steps(),
                scenario.tracker.horizon
            ),
        });
    }
    let nominal = tracker.nominal().clone();
    let offset = DVector::from_element(dof, scenario.offset);
    let q0 = plant.integrate(&nominal.q[0], &offset)?;
    let mut robot_plant = RobotPlant::new(
        plant,
        q0,
        nominal.v[0].clone(),
        scenario.tracker.ts,
        scenario.tracker.substeps,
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
    let (mut q, mut v) = (DVector::zeros(nq), DVector::zeros(dof));
    for k in 0..steps {
        // The log records the true state, the controller sees the measured one.
        let q_true = plant.plant.q.clone();
        let v_true = plant.plant.v.clone();
        plant.measure(&mut x).map_err(|e| TrackError::Setting {
            what: "plant",
            message: e.to_string(),
        })?;
        q.copy_from(&x.rows(0, nq));
        v.copy_from(&x.rows(nq, dof));
        let out = tracker.step(k, &q, &v).map_err(|e| TrackError::Setting {
            what: "controller",
            message: format!("step {k}: {e}"),
        })?;
        let dq = plant.plant.dynamics.difference(&nominal.q[k], &q_true)?;
        log.t.push(k as f64 * scenario.tracker.ts);
        log.q.push(&nominal.theta[k] + dq);
        log.q_ref.push(nominal.theta[k].clone());
        log.v.push(v_true);
        log.v_ref.push(nominal.v[k].clone());
        log.u.push(out.u.clone());
        log.step_us.push(out.step_us);
        log.timing.push(out.timing);
        log.reports.push(out.report);
        plant.apply(&out.u).map_err(|e| TrackError::Setting {
            what: "plant",
            message: format!("step {k}: {e}"),
        })?;
        progress(k);
    }
    let mut summary = summarize(robot, robot_name, &log, scenario);
    summary.prefetch_stopped = tracker.prefetch_stopped().map(str::to_string);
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
        ts: scenario.tracker.ts,
        horizon: scenario.tracker.horizon,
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
