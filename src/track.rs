//! Tracking experiments: a scenario (the controller's [`TrackerConfig`] and what the
//! simulation does to the plant), the simulated plant with noise and disturbances, the run
//! loop, its log and summary (`recede track`). The controller itself is
//! [`recede_track::LtvTracker`] (re-exported here with its configuration types).
use nalgebra::DVector;
use recede_mpc::receding::{LoopError, Plant};
use recede_robot::display::Num;
use recede_robot::simulate::{joint_frictions, JointValues};
use recede_robot::{Dynamics, NominalTrajectory};
use recede_track::RobotPlant;
use std::ops::ControlFlow;

/// The summary of a `recede track` run, with its scenario.
pub type TrackSummary = recede_track::TrackSummary<Scenario>;

pub use recede_track::{
    armature, armature_estimated, estimator, Estimate, EstimatorConfig, Measurement,
};
pub use recede_track::{
    default_limit_margin, Linearization, PlanDefect, DEFAULT_LIMIT_MARGIN,
    OFFSET_FREE_LIMIT_MARGIN, SQP_MAX_ITERATIONS, SQP_TOLERANCE,
};
pub use recede_track::{
    outcome_name, status_name, summarize, ConstraintMode, Divergence, DivergenceBounds,
    JointBounds, LtvTracker, Percentiles, Plan, QpFormulation, QpSolver, SoftViolation, Solver,
    StepOutput, StepReport, StepTiming, StopReason, Stopped, Terminal, TrackError, TrackLog,
    TrackWeights, TrackerConfig, Violation, DEFAULT_POSITION_WEIGHT, DEFAULT_TORQUE_WEIGHT,
    DEFAULT_VELOCITY_WEIGHT, MAX_HORIZON,
};

/// Normally distributed samples by Box–Muller from a seeded generator.
pub struct Gaussian {
    rng: rand_chacha::ChaCha8Rng,
}

impl Gaussian {
    pub fn new(seed: u64) -> Self {
        Self::with_stream(seed, 0)
    }

    /// Samples from stream `stream` of the ChaCha8 generator of `seed`: a sequence
    /// independent of the other streams of the same seed ([`Self::new`] is stream 0).
    pub fn with_stream(seed: u64, stream: u64) -> Self {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        Self { rng }
    }

    /// One sample of N(0, 1).
    pub fn sample(&mut self) -> f64 {
        use rand::RngExt;
        let u1: f64 = 1.0 - self.rng.random::<f64>(); // (0, 1]: ln stays finite
        let u2: f64 = self.rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// A [`RobotPlant`] as a loop [`Plant`], with measurement noise, encoder noise and
/// quantization of the measured positions, a random torque disturbance on top of its
/// constant one, and an optional one-period input delay.
///
/// The measurement of period `k`: `q̃ = ((q ⊕ n_q) ⊕ e)` rounded to the encoder,
/// `ṽ = v + n_v`, with `n_q, n_v ~ N(0, noise_std²)`, `e ~ N(0, encoder_noise_std²)`.
/// `n_q`, `n_v` and the random disturbance are drawn from stream 0 of the ChaCha8 generator
/// of the seed, `e` from stream 1 ([`ENCODER_NOISE_STREAM`]): with `encoder_noise_std = 0`
/// nothing is drawn from stream 1, and the other draws are the same with or without it.
pub struct TrackedPlant<D: Dynamics> {
    pub plant: RobotPlant<D>,
    /// Standard deviation of the noise added to measured joint positions (rad) and
    /// velocities (rad/s).
    pub noise_std: f64,
    /// Standard deviation of a random torque disturbance drawn each period (N·m).
    pub random_disturbance_std: f64,
    /// Encoder resolution `r` (rad; 0 = exact): every measured joint angle, after the noise,
    /// is rounded to a multiple of `r`, `round(θ / r)·r` (see [`quantize`]).
    pub encoder_resolution: f64,
    /// Standard deviation of the encoder noise (rad): Gaussian noise on the measured joint
    /// positions only (velocities untouched), added after `noise_std`'s and before the
    /// quantization by `encoder_resolution`.
    pub encoder_noise_std: f64,
    /// One-period input delay: the torque given to [`Plant::apply`] at step `k` drives the
    /// plant during period `k + 1`. During period 0 no earlier command exists and the first
    /// one drives it.
    pub delay: bool,
    /// Torques added during one period each: `(joint, N·m, period)`
    /// ([`Push`]: `impulse / Ts` in the period of the step nearest its time).
    pub pushes: Vec<(usize, f64, usize)>,
    /// Periods applied so far.
    period: usize,
    constant_disturbance: DVector<f64>,
    gaussian: Gaussian,
    encoder_gaussian: Gaussian,
    /// With `delay`: the command of the previous step (valid once `held_valid`), and the
    /// torque applied this period.
    held: DVector<f64>,
    held_valid: bool,
    applied: DVector<f64>,
}

/// Stream of the scenario seed's ChaCha8 generator that the encoder noise draws from (the
/// measurement noise and the random disturbance draw from stream 0).
pub const ENCODER_NOISE_STREAM: u64 = 1;

impl<D: Dynamics> TrackedPlant<D> {
    pub fn new(
        plant: RobotPlant<D>,
        noise_std: f64,
        random_disturbance_std: f64,
        seed: u64,
    ) -> Self {
        let constant_disturbance = plant.disturbance.clone();
        let nv = plant.dynamics.nv();
        Self {
            plant,
            noise_std,
            random_disturbance_std,
            encoder_resolution: 0.0,
            encoder_noise_std: 0.0,
            delay: false,
            pushes: Vec::new(),
            period: 0,
            constant_disturbance,
            gaussian: Gaussian::new(seed),
            encoder_gaussian: Gaussian::with_stream(seed, ENCODER_NOISE_STREAM),
            held: DVector::zeros(nv),
            held_valid: false,
            applied: DVector::zeros(nv),
        }
    }

    /// The torque the last [`Plant::apply`] drove the plant with (before the disturbances):
    /// its command, or with [`Self::delay`] the previous one. `None` before the first.
    pub fn applied(&self) -> Option<&DVector<f64>> {
        self.held_valid.then_some(&self.applied)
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
        if self.encoder_noise_std > 0.0 {
            let e = DVector::from_iterator(
                nv,
                (0..nv).map(|_| self.encoder_noise_std * self.encoder_gaussian.sample()),
            );
            let q = x.rows(0, nq).into_owned();
            let q = self
                .plant
                .dynamics
                .integrate(&q, &e)
                .map_err(LoopError::plant)?;
            x.rows_mut(0, nq).copy_from(&q);
        }
        if self.encoder_resolution > 0.0 {
            // Joint angles θ = q ⊖ q₀ (a continuous joint's (cos, sin) pair has one).
            let neutral = self.plant.dynamics.neutral();
            let q = x.rows(0, nq).into_owned();
            let theta = self
                .plant
                .dynamics
                .difference(&neutral, &q)
                .map_err(LoopError::plant)?;
            let theta = theta.map(|t| quantize(t, self.encoder_resolution));
            let q = self
                .plant
                .dynamics
                .integrate(&neutral, &theta)
                .map_err(LoopError::plant)?;
            x.rows_mut(0, nq).copy_from(&q);
        }
        Ok(())
    }
    fn apply(&mut self, u: &DVector<f64>) -> Result<(), LoopError> {
        if self.random_disturbance_std > 0.0 {
            for i in 0..self.plant.disturbance.len() {
                self.plant.disturbance[i] = self.constant_disturbance[i]
                    + self.random_disturbance_std * self.gaussian.sample();
            }
        } else if !self.pushes.is_empty() {
            self.plant.disturbance.copy_from(&self.constant_disturbance);
        }
        let period = self.period;
        self.period += 1;
        for &(joint, torque, _) in self.pushes.iter().filter(|p| p.2 == period) {
            if let Some(d) = self.plant.disturbance.get_mut(joint) {
                *d += torque;
            }
        }
        if u.len() != self.applied.len() {
            // The plant's own error for a torque of the wrong size.
            return self.plant.step(u).map_err(LoopError::plant);
        }
        if self.delay && self.held_valid {
            self.applied.copy_from(&self.held);
            self.held.copy_from(u);
        } else {
            self.applied.copy_from(u);
            self.held.copy_from(u);
        }
        self.held_valid = true;
        self.plant.step(&self.applied).map_err(LoopError::plant)
    }
}

/// An encoder reading of the angle `theta` with resolution `r` (rad): `round(θ / r)·r`, or
/// `theta` itself for `r = 0`.
pub fn quantize(theta: f64, r: f64) -> f64 {
    if r > 0.0 {
        (theta / r).round() * r
    } else {
        theta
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
    /// `θ(t) = home` before [`Scenario::step_time`], `home + a` from it on, at rest: a
    /// reference the arm cannot follow (its nominal has a jump, the defect of that stage
    /// carries it).
    Step,
}

/// A step reference ([`ReferenceKind::Step`]) as a [`recede_robot::JointPath`].
#[derive(Debug, Clone, PartialEq)]
pub struct StepPath {
    pub before: DVector<f64>,
    pub after: DVector<f64>,
    /// When it steps (s).
    pub at: f64,
}

impl recede_robot::JointPath for StepPath {
    fn dof(&self) -> usize {
        self.before.len()
    }

    fn evaluate(&self, t: f64) -> (DVector<f64>, DVector<f64>, DVector<f64>) {
        let theta = if t < self.at {
            self.before.clone()
        } else {
            self.after.clone()
        };
        let rest = DVector::zeros(theta.len());
        (theta, rest.clone(), rest)
    }

    fn check(&self) -> Result<(), recede_robot::DynamicsError> {
        use recede_robot::DynamicsError;
        if self.before.len() != self.after.len() {
            return Err(DynamicsError::DimensionMismatch {
                what: "step reference: the position after the step",
                expected: self.before.len(),
                got: self.after.len(),
            });
        }
        for (what, v) in [
            ("step reference: the position before", &self.before),
            ("step reference: the position after", &self.after),
        ] {
            if let Some(index) = v.iter().position(|x| !x.is_finite()) {
                return Err(DynamicsError::NonFinite { what, index });
            }
        }
        Ok(())
    }
}

/// An impulse on one joint of the plant (`--push JOINT=N·m·s@t`): the torque `impulse / Ts`
/// added during the period that starts at the step nearest `t`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Push {
    pub joint: String,
    /// N·m·s.
    pub impulse: f64,
    /// s.
    pub time: f64,
}

/// `JOINT=IMPULSE@TIME` with the shortest digits that read back as the same numbers.
impl std::fmt::Display for Push {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}={:?}@{:?}", self.joint, self.impulse, self.time)
    }
}

/// `JOINT=IMPULSE@TIME` (N·m·s, s), as `recede track --push` takes it.
impl std::str::FromStr for Push {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        let form = || format!("`{text}` is not JOINT=N·m·s@SECONDS (e.g. panda_joint2=2@0.5)");
        let (joint, rest) = text.split_once('=').ok_or_else(form)?;
        let (impulse, time) = rest.split_once('@').ok_or_else(form)?;
        let number = |what: &str, v: &str| -> Result<f64, String> {
            let x: f64 = v
                .trim()
                .parse()
                .map_err(|_| format!("the {what} `{}` of `{text}` is not a number", v.trim()))?;
            if x.is_finite() {
                Ok(x)
            } else {
                Err(format!("the {what} of `{text}` must be finite"))
            }
        };
        let time = number("time", time)?;
        if time < 0.0 {
            return Err(format!("the time of `{text}` must be ≥ 0 s"));
        }
        Ok(Push {
            joint: joint.trim().to_string(),
            impulse: number("impulse", impulse)?,
            time,
        })
    }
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
    /// A reference from a CSV file instead of `reference` ([`crate::reference_file`]).
    pub reference_csv: Option<std::path::PathBuf>,
    /// rad (per joint, before clipping to the limits).
    pub amplitude: f64,
    /// Hz.
    pub frequency: f64,
    /// Initial position offset on every joint (rad).
    pub offset: f64,
    /// Constant torque bias of the plant (N·m; one value for every joint or one per joint),
    /// added to the commanded torque (`--bias`, also `--disturbance`).
    pub disturbance: JointValues,
    /// Standard deviation of a random torque disturbance drawn every period (N·m).
    pub random_disturbance: f64,
    /// Standard deviation of measurement noise on positions (rad) and velocities (rad/s).
    pub noise: f64,
    /// Standard deviation of encoder noise on the measured positions only (rad), added after
    /// `noise` and before the encoder's quantization; drawn from its own stream of the seed
    /// ([`TrackedPlant`]), so that a run with `0` is the run without it.
    pub encoder_noise: f64,
    /// One-period input delay: the torque the controller computes at step `k` drives the
    /// plant during period `k + 1` (the first command also drives period 0). The log holds
    /// the commanded torque: with the delay, the torque applied in period `k ≥ 1` is the
    /// log's `u` at step `k − 1`.
    pub delay: bool,
    /// Plant masses and inertias scaled by this factor (1 = no mismatch).
    pub mismatch: f64,
    /// Payload mass at the last link of the plant (kg).
    pub payload: f64,
    /// Viscous damping `b` of the plant's joints (N·m·s/rad; one value for every joint or one
    /// per joint): torque `−b v`, on top of the damping the model knows
    /// (`tracker.model_friction`, the plant's too).
    pub damping: JointValues,
    /// Coulomb friction `f_c` of the plant's joints (N·m; every joint or per joint): torque
    /// `−f_c tanh(v / v_s)` ([`recede_robot::simulate::COULOMB_VELOCITY_SCALE`]), on top of
    /// the friction the model knows.
    pub friction: JointValues,
    /// Armature (rotor inertia) added to the plant's joints (kg·m²; every joint or per
    /// joint): the plant's forward dynamics use `M(q) + diag(armature)`
    /// ([`crate::setup::RobotDynamics::with_armature`]).
    pub armature: JointValues,
    /// Armature in the controller's model (kg·m²; every joint or per joint): a rotor inertia
    /// the model knows; the plant has it too, plus [`Self::armature`].
    pub model_armature: JointValues,
    /// Encoder resolution `r` of the measured joint positions (rad; 0 = exact): the
    /// controller measures `round(q / r)·r` (after the noise); the log keeps the true state.
    pub encoder_resolution: f64,
    pub seed: u64,
    /// Tracking errors are summarized over `t ≥ settle_time` (s).
    pub settle_time: f64,
    /// When the step reference steps (s; [`ReferenceKind::Step`]).
    pub step_time: f64,
    /// Impulses on the plant's joints.
    pub pushes: Vec<Push>,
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
            reference_csv: None,
            amplitude: 0.3,
            frequency: 0.5,
            offset: 0.05,
            disturbance: JointValues::ZERO,
            random_disturbance: 0.0,
            noise: 0.0,
            encoder_noise: 0.0,
            delay: false,
            mismatch: 1.0,
            payload: 0.0,
            damping: JointValues::ZERO,
            friction: JointValues::ZERO,
            armature: JointValues::ZERO,
            model_armature: JointValues::ZERO,
            encoder_resolution: 0.0,
            seed: 1,
            settle_time: 1.0,
            step_time: 0.1,
            pushes: Vec::new(),
        }
    }

    /// The controller's model and the simulated plant from the robot's dynamics `robot`: the
    /// model with [`Self::model_armature`]; the plant that model with the mismatch, payload
    /// and [`Self::armature`] it lacks. Friction, damping and bias act in the loop
    /// ([`RobotPlant`]).
    pub fn model_and_plant(
        &self,
        robot: &crate::setup::RobotDynamics,
    ) -> Result<(crate::setup::RobotDynamics, crate::setup::RobotDynamics), crate::setup::SetupError>
    {
        let model = robot.with_armature(&self.model_armature)?;
        let plant = model
            .with_mismatch(self.mismatch, self.payload)?
            .with_armature(&self.armature)?;
        Ok((model, plant))
    }

    /// Number of control steps: `duration / ts`, rounded.
    pub fn steps(&self) -> usize {
        (self.duration / self.tracker.ts).round() as usize
    }

    /// Bytes a run of this scenario on `dof` joints holds at its peak: the log
    /// ([`TrackLog::bytes_per_step`]), the reference over `steps + N + 1` nodes with its
    /// `τ*` and defects (and their copies), the series of the plots, and the tracker's stage window (`N` stages
    /// of `A`, `B`, `d` and the prefetch queue). Saturates instead of overflowing.
    pub fn memory_estimate(&self, dof: usize) -> usize {
        let steps = self.steps();
        let nodes = steps.saturating_add(self.tracker.horizon).saturating_add(1);
        let vector = std::mem::size_of::<DVector<f64>>() + 16 + 8 * 2 * dof;
        // q, v, a, θ of the tracker's nominal and of the loop's copy, τ* and the defect
        // (2 nv) of every node; the prefetch thread holds a copy of its own.
        let per_node = 11 + if self.tracker.prefetch { 7 } else { 0 };
        let reference = nodes.saturating_mul(per_node * vector);
        let mut log = steps.saturating_mul(TrackLog::bytes_per_step(dof));
        if self.tracker.estimator.is_some() {
            // θ̂, v̂, d̂ and the true disturbance of every step.
            let estimate = 4 * (std::mem::size_of::<DVector<f64>>() + 16 + 8 * dof);
            log = log.saturating_add(steps.saturating_mul(estimate));
        }
        // Plots: 6 series of every joint over every step.
        let plots = steps.saturating_mul(dof).saturating_mul(6 * 8);
        let (nx, nu) = (2 * dof, dof);
        let stage = 8 * (nx * nx + nx * nu + nx);
        let window =
            (self.tracker.horizon + recede_track::prefetch::DEPTH + 2).saturating_mul(stage);
        reference
            .saturating_add(log)
            .saturating_add(plots)
            .saturating_add(window)
    }

    /// Checks every setting; the message says what is wrong.
    pub fn validate(&self, dof: usize) -> Result<(), TrackError> {
        let bad = |what: &'static str, message: String| Err(TrackError::Setting { what, message });
        let ts = self.tracker.ts;
        for (what, v) in [("duration", self.duration), ("mismatch", self.mismatch)] {
            if !(v.is_finite() && v > 0.0) {
                return bad(what, format!("{} must be finite and > 0", Num(v)));
            }
        }
        self.tracker.validate(dof)?;
        if !(self.step_time.is_finite() && self.step_time >= 0.0) {
            return bad(
                "step time",
                format!("{} s must be finite and ≥ 0", Num(self.step_time)),
            );
        }
        if self.duration / ts > MAX_STEPS as f64 {
            return bad(
                "duration",
                format!(
                    "{} s at Ts = {} s is more than {MAX_STEPS} steps: shorten --duration or raise --ts",
                    Num(self.duration),
                    Num(ts)
                ),
            );
        }
        if ts > MAX_TS {
            return bad(
                "ts",
                format!(
                    "{} s is more than {} s: give the control period of the arm (milliseconds)",
                    Num(ts),
                    Num(MAX_TS)
                ),
            );
        }
        // Above the Nyquist frequency the sampled reference is meaningless.
        if self.frequency > 0.5 / ts {
            return bad(
                "frequency",
                format!(
                    "{} Hz is above the Nyquist frequency 1/(2 Ts) = {} Hz",
                    Num(self.frequency),
                    Num(0.5 / ts)
                ),
            );
        }
        let model_damping =
            JointValues::from_joints(self.tracker.model_friction.iter().map(|f| f.damping));
        let model_friction =
            JointValues::from_joints(self.tracker.model_friction.iter().map(|f| f.coulomb));
        let non_negative_per_joint = [
            ("damping", &self.damping),
            ("friction", &self.friction),
            ("armature", &self.armature),
            ("model armature", &self.model_armature),
            ("model damping", &model_damping),
            ("model friction", &model_friction),
        ];
        let bias = ("bias", &self.disturbance);
        for (what, values) in non_negative_per_joint.iter().chain([&bias]) {
            if let Err(e) = values.values(dof) {
                return bad(what, e.to_string());
            }
        }
        let non_negative = [
            ("amplitude", self.amplitude),
            ("frequency", self.frequency),
            ("noise", self.noise),
            ("encoder noise", self.encoder_noise),
            ("payload", self.payload),
            ("encoder resolution", self.encoder_resolution),
            ("random disturbance", self.random_disturbance),
            ("settle time", self.settle_time),
        ]
        .into_iter()
        .chain(
            non_negative_per_joint
                .iter()
                .flat_map(|(what, values)| values.iter().map(move |v| (*what, v))),
        );
        for (what, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return bad(what, format!("{} must be finite and >= 0", Num(v)));
            }
        }
        let finite = [("offset", self.offset)]
            .into_iter()
            .chain(self.disturbance.iter().map(|v| ("bias", v)));
        for (what, v) in finite {
            if !v.is_finite() {
                return bad(what, format!("{} must be finite", Num(v)));
            }
        }
        // Beyond these the simulation says nothing about the controller (a plant a
        // thousand times heavier, a torque of a million N·m): refused, not simulated.
        for (what, v, max, unit) in [
            ("mismatch", self.mismatch, MAX_MISMATCH, ""),
            (
                "mismatch",
                1.0 / self.mismatch,
                MAX_MISMATCH,
                " (as 1 / mismatch)",
            ),
            ("payload", self.payload, MAX_PAYLOAD, " kg"),
            ("damping", self.damping.max_abs(), MAX_DAMPING, " N·m·s/rad"),
            (
                "model damping",
                model_damping.max_abs(),
                MAX_DAMPING,
                " N·m·s/rad",
            ),
            (
                "model friction",
                model_friction.max_abs(),
                MAX_TORQUE,
                " N·m",
            ),
            ("friction", self.friction.max_abs(), MAX_TORQUE, " N·m"),
            ("armature", self.armature.max_abs(), MAX_ARMATURE, " kg·m²"),
            (
                "model armature",
                self.model_armature.max_abs(),
                MAX_ARMATURE,
                " kg·m²",
            ),
            (
                "encoder resolution",
                self.encoder_resolution,
                MAX_ENCODER_RESOLUTION,
                " rad",
            ),
            ("bias", self.disturbance.max_abs(), MAX_TORQUE, " N·m"),
            (
                "random disturbance",
                self.random_disturbance,
                MAX_TORQUE,
                " N·m",
            ),
            ("noise", self.noise, MAX_OFFSET, " rad"),
            ("encoder noise", self.encoder_noise, MAX_OFFSET, " rad"),
            ("offset", self.offset.abs(), MAX_OFFSET, " rad"),
        ] {
            if v > max {
                return bad(
                    what,
                    format!("{}{unit} is more than {}{unit}", Num(v), Num(max)),
                );
            }
        }
        if self.steps() == 0 {
            return bad(
                "duration",
                format!(
                    "{} s is shorter than one period ({} s)",
                    Num(self.duration),
                    Num(ts)
                ),
            );
        }
        Ok(())
    }
}

/// Largest number of control steps of one run.
pub const MAX_STEPS: usize = 10_000_000;
/// Longest control period of a run (s).
pub const MAX_TS: f64 = 1.0;
/// Largest plant mass scale (and `1 / MAX_MISMATCH` the smallest).
pub const MAX_MISMATCH: f64 = 1e3;
/// Largest payload (kg).
pub const MAX_PAYLOAD: f64 = 1e4;
/// Largest constant or random torque disturbance (N·m).
pub const MAX_TORQUE: f64 = 1e6;
/// Largest initial offset, measurement noise and encoder noise (rad or m).
pub const MAX_OFFSET: f64 = 10.0;
/// Largest viscous joint damping of the plant (N·m·s/rad).
pub const MAX_DAMPING: f64 = 1e4;
/// Largest armature of a plant joint (kg·m²).
pub const MAX_ARMATURE: f64 = 1e4;
/// Largest encoder resolution (rad): one count per radian is already a coarse encoder.
pub const MAX_ENCODER_RESOLUTION: f64 = 1.0;

/// The reference of a scenario as a nominal over `steps + horizon + 1` nodes, checked against
/// the model's velocity and effort limits (positions are clipped by construction).
pub fn reference_nominal(
    model: &recede_robot::RobotModel,
    dynamics: &mut dyn Dynamics,
    home: &DVector<f64>,
    scenario: &Scenario,
) -> Result<NominalTrajectory, TrackError> {
    let nodes = scenario.steps() + scenario.tracker.horizon + 1;
    scenario_reference(
        model,
        dynamics,
        home,
        scenario,
        nodes,
        "the run needs duration + N·Ts",
    )
}

/// [`reference_nominal`] over `nodes` nodes (`t_k = k·Ts`, `k = 0 … nodes − 1`) instead of a
/// run's `steps + horizon + 1`: e.g. `steps + 1` for the stages of the duration alone.
pub fn reference_nominal_nodes(
    model: &recede_robot::RobotModel,
    dynamics: &mut dyn Dynamics,
    home: &DVector<f64>,
    scenario: &Scenario,
    nodes: usize,
) -> Result<NominalTrajectory, TrackError> {
    let needs = format!(
        "{nodes} nodes at Ts = {} s need (nodes − 1)·Ts",
        Num(scenario.tracker.ts)
    );
    scenario_reference(model, dynamics, home, scenario, nodes, &needs)
}

/// The scenario's reference (CSV, sine or minimum jerk) over `nodes` nodes; `needs` says
/// what asks for its length in the message of a CSV file that is too short.
fn scenario_reference(
    model: &recede_robot::RobotModel,
    dynamics: &mut dyn Dynamics,
    home: &DVector<f64>,
    scenario: &Scenario,
    nodes: usize,
    needs: &str,
) -> Result<NominalTrajectory, TrackError> {
    use recede_robot::trajectory::sinusoid_within_limits;
    let margin = 0.02;
    let sine = sinusoid_within_limits(model, home, scenario.amplitude, scenario.frequency, margin)?;
    let hint = "lower --amplitude or --frequency";
    match (&scenario.reference_csv, scenario.reference) {
        (Some(file), _) => {
            let path = crate::reference_file::read_reference_csv(file, model)?;
            let needed = nodes.saturating_sub(1) as f64 * scenario.tracker.ts;
            if path.duration() + 1e-9 * needed < needed {
                return Err(TrackError::Setting {
                    what: "reference CSV",
                    message: format!(
                        "{}: covers {} s; {needs} = {needed} s: shorten --duration or extend the file",
                        file.display(),
                        path.duration()
                    ),
                });
            }
            sample_path(
                model,
                dynamics,
                &path,
                scenario,
                nodes,
                "change the file's samples",
            )
        }
        (None, ReferenceKind::Sine) => sample_path(model, dynamics, &sine, scenario, nodes, hint),
        (None, ReferenceKind::Minjerk) => sample_path(
            model,
            dynamics,
            &minimum_jerk(home, &sine.amplitude, scenario.frequency),
            scenario,
            nodes,
            hint,
        ),
        (None, ReferenceKind::Step) => sample_path(
            model,
            dynamics,
            &StepPath {
                before: home.clone(),
                after: home + &sine.amplitude,
                at: scenario.step_time,
            },
            scenario,
            nodes,
            "lower --amplitude",
        ),
    }
}

/// Minimum-jerk moves `home → home + a → home − a → home`, each lasting `1 / (2 frequency)`
/// (at rest at home when the frequency is 0).
pub fn minimum_jerk(
    home: &DVector<f64>,
    amplitude: &DVector<f64>,
    frequency: f64,
) -> recede_robot::MinimumJerk {
    recede_robot::MinimumJerk {
        waypoints: vec![
            home.clone(),
            home + amplitude,
            home - amplitude,
            home.clone(),
        ],
        // f = 0: no segment ever starts (the path rests at home).
        segment_duration: if frequency > 0.0 {
            0.5 / frequency
        } else {
            f64::INFINITY
        },
    }
}

/// `path` sampled every `Ts` over the `steps + horizon + 1` nodes of `scenario`, refused
/// (with `hint` saying how to fix it) where it leaves the robot's velocity or effort limits;
/// with limits in the QP, the backed-off velocity limits.
pub fn sample_reference(
    model: &recede_robot::RobotModel,
    dynamics: &mut dyn Dynamics,
    path: &dyn recede_robot::JointPath,
    scenario: &Scenario,
    hint: &str,
) -> Result<NominalTrajectory, TrackError> {
    let nodes = scenario.steps() + scenario.tracker.horizon + 1;
    sample_path(model, dynamics, path, scenario, nodes, hint)
}

fn sample_path(
    model: &recede_robot::RobotModel,
    dynamics: &mut dyn Dynamics,
    path: &dyn recede_robot::JointPath,
    scenario: &Scenario,
    nodes: usize,
    hint: &str,
) -> Result<NominalTrajectory, TrackError> {
    let nominal = NominalTrajectory::sample(dynamics, path, scenario.tracker.ts, nodes)?;
    check_reference_limits(model, dynamics, &nominal, &scenario.tracker, hint)?;
    Ok(nominal)
}

/// Refuses a nominal that leaves the robot's velocity or effort limits (with limits in the
/// QP, the velocity limits backed off by the margin the QP uses).
pub fn check_reference_limits(
    model: &recede_robot::RobotModel,
    dynamics: &mut dyn Dynamics,
    nominal: &NominalTrajectory,
    config: &recede_track::TrackerConfig,
    hint: &str,
) -> Result<(), TrackError> {
    let mut checked = model.clone();
    if config.constraints == ConstraintMode::Urdf {
        for joint in &mut checked.joints {
            joint.limits.velocity *= 1.0 - config.limit_margin;
        }
    }
    match recede_robot::trajectory::first_limit_excess(&checked, dynamics, nominal)? {
        Some(excess) => Err(TrackError::Setting {
            what: "reference",
            message: format!("it leaves the robot's limits: {excess}; {hint}"),
        }),
        None => Ok(()),
    }
}

/// Run a scenario to its end: [`run_tracking_until`] without interruption, a run that stops
/// early being an error ([`TrackError::Stopped`]: divergence, a failed step).
pub fn run_tracking<M: Dynamics, P: Dynamics>(
    robot: &recede_robot::RobotModel,
    robot_name: &str,
    model: M,
    plant: P,
    nominal: NominalTrajectory,
    scenario: &Scenario,
    mut progress: impl FnMut(usize),
) -> Result<(TrackLog, TrackSummary), TrackError> {
    let (log, summary) =
        run_tracking_until(robot, robot_name, model, plant, nominal, scenario, |k| {
            progress(k);
            ControlFlow::Continue(())
        })?;
    match summary.stopped {
        Some(stopped) => Err(TrackError::Stopped(Box::new(stopped))),
        None => Ok((log, summary)),
    }
}

/// Run a scenario: `model` is the controller's dynamics, `plant` the simulated robot's (a
/// separate instance, possibly with mismatch). `progress(k)` is called after every step; it
/// stops the run by returning [`ControlFlow::Break`].
///
/// Errors in setting up the run are `Err`. Once the loop runs, it always returns the log of
/// the steps made and their summary; a run that ends early says why in
/// [`TrackSummary::stopped`](recede_track::TrackSummary::stopped): the plant diverged
/// ([`recede_track::divergence`]: checked on the true state before every step), the
/// controller or the plant failed at a step, or `progress` asked to stop.
pub fn run_tracking_until<M: Dynamics, P: Dynamics>(
    robot: &recede_robot::RobotModel,
    robot_name: &str,
    model: M,
    plant: P,
    nominal: NominalTrajectory,
    scenario: &Scenario,
    mut progress: impl FnMut(usize) -> ControlFlow<()>,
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
    let sized = |what: &'static str| {
        move |e: recede_robot::simulate::JointValuesError| TrackError::Setting {
            what,
            message: e.to_string(),
        }
    };
    robot_plant.disturbance =
        DVector::from_vec(scenario.disturbance.values(dof).map_err(sized("bias"))?);
    // The friction the model knows is the plant's too, as the model's armature is.
    let known = &scenario.tracker.model_friction;
    let known_damping = JointValues::from_joints(known.iter().map(|f| f.damping));
    let known_coulomb = JointValues::from_joints(known.iter().map(|f| f.coulomb));
    robot_plant.friction = joint_frictions(
        &scenario
            .damping
            .plus(&known_damping)
            .map_err(sized("damping"))?,
        &scenario
            .friction
            .plus(&known_coulomb)
            .map_err(sized("friction"))?,
        dof,
    )
    .map_err(sized("friction"))?;
    let mut plant = TrackedPlant::new(
        robot_plant,
        scenario.noise,
        scenario.random_disturbance,
        scenario.seed,
    );
    plant.encoder_resolution = scenario.encoder_resolution;
    plant.encoder_noise_std = scenario.encoder_noise;
    // A delay the model knows is the plant's too.
    plant.delay = scenario.delay || scenario.tracker.model_delay;
    plant.pushes = plant_pushes(robot, scenario)?;

    let ts = scenario.tracker.ts;
    let bounds = DivergenceBounds::from_model(robot);
    let nq = plant.plant.dynamics.nq();
    let mut log = TrackLog::with_capacity(steps)?;
    if scenario.tracker.estimator.is_some() {
        log.reserve_estimates(steps)?;
    }
    let mut x = DVector::zeros(nq + dof);
    let (mut q, mut v) = (DVector::zeros(nq), DVector::zeros(dof));
    let mut stopped = None;
    let looped = if scenario.tracker.open_loop {
        "open loop"
    } else {
        "closed loop"
    };
    // "<what> at step k (t = … s): <detail>"
    let stop = |reason, k: usize, what: &str, detail: String| Stopped {
        reason,
        step: k,
        t: k as f64 * ts,
        message: format!(
            "{what} at step {k} (t = {} s): {detail}",
            Num(k as f64 * ts)
        ),
    };
    for k in 0..steps {
        // The log records the true state, the controller sees the measured one.
        let q_true = plant.plant.q.clone();
        let v_true = plant.plant.v.clone();
        let theta = match plant.plant.dynamics.difference(&nominal.q[k], &q_true) {
            Ok(dq) => &nominal.theta[k] + dq,
            Err(e) => {
                let detail = format!("its state: {e}");
                stopped = Some(stop(StopReason::PlantFailed, k, "the plant failed", detail));
                break;
            }
        };
        if let Some(divergence) = bounds.check(&theta, &v_true) {
            let what = format!("{looped} diverged");
            stopped = Some(stop(StopReason::Diverged, k, &what, divergence.to_string()));
            break;
        }
        if let Err(e) = plant.measure(&mut x) {
            let detail = format!("measuring it: {e}");
            stopped = Some(stop(StopReason::PlantFailed, k, "the plant failed", detail));
            break;
        }
        q.copy_from(&x.rows(0, nq));
        v.copy_from(&x.rows(nq, dof));
        let detail = match tracker.step(k, &q, &v) {
            Ok(out) if out.u.iter().all(|u| u.is_finite()) => None,
            Ok(_) => Some("it returned a non-finite torque".to_string()),
            Err(e) => Some(e.to_string()),
        };
        if let Some(detail) = detail {
            let failed = "the controller failed";
            stopped = Some(stop(StopReason::ControllerFailed, k, failed, detail));
            break;
        }
        if tracker.last_output().estimate.is_some() {
            // The torque the model misses this period: RNEA_model(q, v, q̈_plant) − u.
            let applied = match (plant.delay, log.u.last()) {
                (true, Some(previous)) => previous.clone(),
                _ => tracker.last_output().u.clone(),
            };
            let missing = plant.plant.acceleration(&applied).and_then(|a| {
                tracker
                    .dynamics_mut()
                    .rnea(&plant.plant.q, &plant.plant.v, &a)
            });
            match missing {
                Ok(tau) => log.disturbance.push(tau - applied),
                Err(e) => {
                    let detail = format!("its dynamics: {e}");
                    stopped = Some(stop(StopReason::PlantFailed, k, "the plant failed", detail));
                    break;
                }
            }
        }
        let out = tracker.last_output();
        log.record(
            k as f64 * ts,
            theta,
            nominal.theta[k].clone(),
            v_true,
            nominal.v[k].clone(),
            out,
        );
        if let Err(e) = plant.apply(&out.u) {
            // A step that overflows is the end of a divergence the bounds had not yet seen.
            let (reason, what) = if is_non_finite(&e) {
                (StopReason::Diverged, format!("{looped} diverged"))
            } else {
                (StopReason::PlantFailed, "the plant failed".to_string())
            };
            let detail = format!("the plant's step from step {k}: {e}");
            stopped = Some(stop(reason, k + 1, &what, detail));
            break;
        }
        if progress(k).is_break() {
            if k + 1 < steps {
                let detail = format!("{} of {steps} steps made", k + 1);
                stopped = Some(stop(StopReason::Interrupted, k + 1, "interrupted", detail));
            }
            break;
        }
    }
    let mut summary = summarize(
        robot,
        robot_name,
        &log,
        &scenario.tracker,
        scenario.settle_time,
        scenario,
    );
    summary.prefetch_stopped = tracker.prefetch_stopped().map(str::to_string);
    summary.closed_loop_cost = Some(recede_track::closed_loop_cost(
        &log,
        &scenario.tracker,
        tracker.tau_star(),
    ));
    summary.completed = stopped.is_none();
    summary.stopped = stopped;
    Ok((log, summary))
}

/// The scenario's pushes as `(joint index, torque, period)` for [`TrackedPlant::pushes`]; an
/// unknown joint, a push after the run or a non-finite impulse is an error.
pub fn plant_pushes(
    robot: &recede_robot::RobotModel,
    scenario: &Scenario,
) -> Result<Vec<(usize, f64, usize)>, TrackError> {
    let ts = scenario.tracker.ts;
    let steps = scenario.steps();
    scenario
        .pushes
        .iter()
        .map(|p| {
            let joint = robot
                .joints
                .iter()
                .position(|j| j.name == p.joint)
                .ok_or_else(|| TrackError::Setting {
                    what: "push",
                    message: format!(
                        "no joint `{}`; the joints are {}",
                        p.joint,
                        robot
                            .joints
                            .iter()
                            .map(|j| j.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                })?;
            let period = (p.time / ts).round();
            if !(p.impulse.is_finite() && p.time.is_finite() && p.time >= 0.0)
                || period >= steps as f64
            {
                return Err(TrackError::Setting {
                    what: "push",
                    message: format!(
                        "{}={}@{}: the impulse must be finite and the time in [0, {}) s",
                        p.joint,
                        Num(p.impulse),
                        Num(p.time),
                        Num(scenario.duration)
                    ),
                });
            }
            Ok((joint, p.impulse / ts, period as usize))
        })
        .collect()
}

/// Whether a plant failure is a non-finite value in its dynamics.
fn is_non_finite(error: &LoopError) -> bool {
    use recede_robot::DynamicsError;
    let mut source: Option<&(dyn std::error::Error + 'static)> = Some(error);
    while let Some(e) = source {
        if let Some(DynamicsError::NonFiniteResult { .. } | DynamicsError::NonFinite { .. }) =
            e.downcast_ref::<DynamicsError>()
        {
            return true;
        }
        source = e.source();
    }
    false
}
