//! `recede.Tracker`: the LTV MPC tracker, stepped by the caller's loop.
use crate::convert::{
    array1, damping_values, error, friction_values, joint_values, stack_rows, vector, vector_into,
    OrRaise,
};
use crate::reference::PyReference;
use crate::robot::PyRobot;
use nalgebra::DVector;
use numpy::PyArray1;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use recede::setup::RobotDynamics;
use recede::track::{check_reference_limits, Linearization, PlanDefect};
use recede_robot::simulate::JointValues;
use recede_robot::{Dynamics, NominalTrajectory};
use recede_track::estimator::{self, FilterNoise};
use recede_track::{
    outcome_name, status_name, ConstraintMode, Estimate, LtvTracker, Measurement, Plan, Solver,
    Terminal, TrackWeights, TrackerConfig, DEFAULT_POSITION_WEIGHT, DEFAULT_TORQUE_WEIGHT,
    DEFAULT_VELOCITY_WEIGHT,
};
use std::sync::{Mutex, MutexGuard, TryLockError};

/// One number for every joint, or one per joint.
pub(crate) fn per_joint(
    what: &str,
    value: Option<&Bound<'_, PyAny>>,
    default: f64,
    dof: usize,
) -> PyResult<Vec<f64>> {
    let Some(value) = value.filter(|v| !v.is_none()) else {
        return Ok(vec![default; dof]);
    };
    if let Ok(x) = value.extract::<f64>() {
        return Ok(vec![x; dof]);
    }
    let v = vector(what, value, None)?;
    match v.len() {
        1 => Ok(vec![v[0]; dof]),
        n if n == dof => Ok(v.as_slice().to_vec()),
        n => Err(error(format!(
            "{what} takes one number or one per joint ({dof}), got {n}"
        ))),
    }
}

pub(crate) fn choice<T: Copy>(what: &str, value: &str, options: &[(&str, T)]) -> PyResult<T> {
    options
        .iter()
        .find(|(name, _)| *name == value)
        .map(|(_, v)| *v)
        .ok_or_else(|| {
            let names: Vec<&str> = options.iter().map(|(n, _)| *n).collect();
            error(format!(
                "{what} = {value:?}: use one of {}",
                names
                    .iter()
                    .map(|n| format!("{n:?}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })
}

pub(crate) const CONSTRAINTS: &[(&str, ConstraintMode)] = &[
    ("urdf", ConstraintMode::Urdf),
    ("none", ConstraintMode::None),
];
pub(crate) const SOLVERS: &[(&str, Solver)] = &[
    ("condensed", Solver::Condensed),
    ("riccati", Solver::Riccati),
];
pub(crate) const TERMINALS: &[(&str, Terminal)] = &[("q", Terminal::Q), ("dare", Terminal::Dare)];
pub(crate) const FIRST_STAGES: &[(&str, bool)] = &[("measured", true), ("nominal", false)];
pub(crate) const LINEARIZATIONS: &[(&str, u8)] = &[("nominal", 0), ("rti", 1), ("sqp", 2)];
pub(crate) const PLAN_DEFECTS: &[(&str, PlanDefect)] = &[
    ("exp-euler", PlanDefect::ExpEuler),
    ("rk4", PlanDefect::Rk4),
];
pub(crate) const MEASUREMENTS: &[(&str, Measurement)] = &[
    ("position", Measurement::Position),
    ("state", Measurement::State),
];

/// The controller settings of `Tracker(...)` and `recede.track(...)`, as `recede track`
/// fills them from its flags.
pub(crate) struct Settings<'a, 'py> {
    pub ts: f64,
    pub horizon: usize,
    pub constraints: &'a str,
    pub solver: Option<&'a str>,
    pub w_position: Option<&'a Bound<'py, PyAny>>,
    pub w_velocity: Option<&'a Bound<'py, PyAny>>,
    pub w_torque: Option<&'a Bound<'py, PyAny>>,
    pub terminal: &'a str,
    pub first_stage: Option<&'a str>,
    pub prefetch: bool,
    pub substeps: usize,
    pub defect: bool,
    pub limit_margin: f64,
    pub torque_rate: Option<f64>,
    pub offset_free: bool,
    /// With `offset_free`: estimate the armature the model lacks ([`recede::track::armature`]).
    pub estimate_armature: bool,
    pub measure: Option<&'a str>,
    /// `linearize` (`nominal`, `rti`, `sqp`) and SQP's `sqp_tolerance`, `sqp_iterations`.
    pub linearize: &'a str,
    pub sqp_tolerance: f64,
    pub sqp_iterations: u32,
    pub plan_defect: &'a str,
    /// `kf_position_noise`, `kf_velocity_noise`, `kf_acceleration_noise`,
    /// `kf_disturbance_rate`.
    pub filter_noise: FilterNoise,
}

impl Settings<'_, '_> {
    pub(crate) fn config(&self, robot: &PyRobot) -> PyResult<TrackerConfig> {
        let model = &robot.loaded.model;
        let dof = model.dof();
        let mut config = TrackerConfig::for_robot(model);
        config.ts = self.ts;
        config.horizon = self.horizon;
        config.constraints = choice("constraints", self.constraints, CONSTRAINTS)?;
        config.solver = match self.solver {
            Some(s) => choice("solver", s, SOLVERS)?,
            None => Solver::Condensed,
        };
        let torque = per_joint("torque weight", self.w_torque, DEFAULT_TORQUE_WEIGHT, dof)?;
        config.weights = TrackWeights::normalized_per_joint(
            model,
            per_joint(
                "position weight",
                self.w_position,
                DEFAULT_POSITION_WEIGHT,
                dof,
            )?,
            per_joint(
                "velocity weight",
                self.w_velocity,
                DEFAULT_VELOCITY_WEIGHT,
                dof,
            )?,
            &torque,
        );
        // A non-positive torque weight is refused by name (after normalization it would
        // still be non-positive, but the message would show the normalized value).
        if let Some((i, w)) = torque
            .iter()
            .enumerate()
            .find(|(_, w)| !(w.is_finite() && **w > 0.0))
        {
            return Err(error(format!(
                "torque weight of joint {} is {w}: weights must be finite and > 0",
                model.joints[i].name
            )));
        }
        config.terminal = choice("terminal", self.terminal, TERMINALS)?;
        config.relinearize_first = match self.first_stage {
            Some(s) => choice("first_stage", s, FIRST_STAGES)?,
            None => config.constraints == ConstraintMode::Urdf,
        };
        config.linearization = match choice("linearize", self.linearize, LINEARIZATIONS)? {
            0 => Linearization::Nominal,
            1 => Linearization::Rti,
            _ => Linearization::Sqp {
                tolerance: self.sqp_tolerance,
                max_iterations: self.sqp_iterations,
            },
        };
        config.plan_defect = choice("plan_defect", self.plan_defect, PLAN_DEFECTS)?;
        config.prefetch = self.prefetch;
        config.substeps = self.substeps;
        config.use_defect = self.defect;
        config.limit_margin = self.limit_margin;
        config.torque_rate = self.torque_rate;
        let noise = self.filter_noise;
        // Refused by keyword whether or not a filter runs, as `recede track` refuses its flags.
        for (what, value) in [
            ("kf_position_noise", noise.position),
            ("kf_velocity_noise", noise.velocity),
            ("kf_acceleration_noise", noise.acceleration),
            ("kf_disturbance_rate", noise.disturbance_rate),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(error(format!(
                    "{what} = {value}: a standard deviation, must be finite and > 0"
                )));
            }
        }
        let measure = self
            .measure
            .map(|m| choice("measure", m, MEASUREMENTS))
            .transpose()?;
        config.estimator = estimator::requested(self.offset_free, measure, noise);
        if let Some(filter) = config.estimator.as_mut() {
            filter.armature = filter.offset_free && self.estimate_armature;
        }
        config.validate(dof).or_raise()?;
        Ok(config)
    }
}

/// Weights given as `{"position": …, "velocity": …, "torque": …}`.
fn weights_from_dict<'py>(
    weights: Option<&Bound<'py, PyAny>>,
) -> PyResult<[Option<Bound<'py, PyAny>>; 3]> {
    let mut out = [None, None, None];
    let Some(weights) = weights.filter(|w| !w.is_none()) else {
        return Ok(out);
    };
    let dict = weights.cast::<PyDict>().map_err(|_| {
        error("weights: pass a dict {\"position\": w_q, \"velocity\": w_v, \"torque\": w_tau}")
    })?;
    for (key, value) in dict.iter() {
        let key: String = key.extract()?;
        let slot = match key.as_str() {
            "position" => 0,
            "velocity" => 1,
            "torque" => 2,
            other => {
                return Err(error(format!(
                    "weights: unknown key {other:?}; use \"position\", \"velocity\", \"torque\""
                )))
            }
        };
        out[slot] = Some(value);
    }
    Ok(out)
}

/// The tracker and what the Python side keeps beside it.
///
/// The tracker's nominal is the reference's nodes `0 … last_sample` followed by `N` nodes
/// holding the last one at rest (so that the horizon is covered): steps `0 … last_sample − 1`
/// are those of `recede track` on the same duration. A pushed sample goes after
/// `last_sample`, in place of the held nodes.
struct State {
    tracker: LtvTracker<RobotDynamics>,
    /// Node of the last sample of the reference (not of the nodes that hold it).
    last_sample: usize,
    k: usize,
    q: DVector<f64>,
    v: DVector<f64>,
    stepped: bool,
    plan: Plan,
}

/// The LTV MPC tracker of `recede track`, stepped by your loop: measure → `step` → apply.
///
/// `constraints`: `"urdf"` (the robot's limits in a QP every step) or `"none"`; `solver`:
/// `"condensed"` or `"riccati"` (without limits; default condensed); `weights`:
/// `{"position": w_q, "velocity": w_v, "torque": w_tau}`, each a number or one per joint
/// (defaults 1e4, 30, 50; the torque weight is divided by each joint's effort limit
/// squared, as in `recede track`); `terminal`: `"q"` or `"dare"`; `first_stage`:
/// `"measured"` or `"nominal"` (default: measured with limits, nominal without);
/// `prefetch`: prepare the entering stages on a second thread (along the plan: each stage's
/// ZOH while the step linearizes the next). `offset_free`: a Kalman
/// filter estimates a joint-torque disturbance with the state and the controller cancels
/// it, and (unless `estimate_armature=False`, or with `model_delay`) the rotor inertia the
/// model lacks is estimated and applied with the planned acceleration, as
/// `recede track --estimate-armature`; `measure`: `"position"` (a filter estimates the velocities; the default with
/// `offset_free`) or `"state"` (without `offset_free`: no filter, the state is used as
/// measured); `kf_position_noise`, `kf_velocity_noise`, `kf_acceleration_noise`,
/// `kf_disturbance_rate`: the filter's `σ_q` (rad), `σ_v` (rad/s), `σ_a` (rad/s²), `σ_d`
/// (rad/s²/√s, shaped by the mass matrix), as `recede track --kf-*`. `model_armature`:
/// the rotor inertia (kg·m²) of the tracker's model's joints, as
/// `recede track --model-armature`; `model_damping` (N·m·s/rad), `model_friction` (N·m):
/// joint friction the model knows, compensated on top of each solve, as
/// `--model-damping`, `--model-friction`; each a number for every joint or a sequence of
/// one per joint. `linearize`: `"nominal"` (along the reference), `"rti"`
/// (every stage, every step, along the last plan shifted by one period: call `prepare()`
/// after a step to do that before the next measurement) or `"sqp"` (iterated to
/// `sqp_tolerance`, at most `sqp_iterations` QPs), as `recede track --linearize`;
/// `plan_defect`: `"exp-euler"` or `"rk4"`, as `--plan-defect`.
///
/// `step` releases the GIL while the Rust core works. A call that uses the tracker itself
/// (`step`, `set_reference`, `push_reference`, `reset`, `prediction`) while another thread is
/// inside one is refused with `recede.Error`; `k`, `steps` and `stats` read what the last
/// finished call left, at any time.
#[pyclass(module = "recede._recede", name = "Tracker", frozen)]
pub struct PyTracker {
    robot: Py<PyRobot>,
    config: TrackerConfig,
    /// Rotor inertia of the tracker's model's joints (kg·m²; zero: the robot's model).
    model_armature: JointValues,
    /// The reference the tracker was built with (for `reset`).
    initial: NominalTrajectory,
    state: Mutex<State>,
    /// What the reads see, copied out of `state` by the calls that change it: a read never
    /// waits for, nor gets in the way of, a step in another thread.
    seen: Mutex<Seen>,
    /// The estimate of the last step, as the reads see it (with an estimator, after a step).
    seen_estimate: Mutex<Option<Estimate>>,
}

/// The tracker as its reads see it.
#[derive(Debug, Clone, Copy, Default)]
struct Seen {
    k: usize,
    steps: usize,
    last: Option<LastStep>,
}

/// The parts of the last step's output that `stats` reports.
#[derive(Debug, Clone, Copy)]
struct LastStep {
    k: usize,
    report: Option<recede_track::StepReport>,
    timing: recede_track::StepTiming,
    step_us: f64,
    sqp_iterations: u32,
}

impl PyTracker {
    fn lock(&self) -> PyResult<MutexGuard<'_, State>> {
        match self.state.try_lock() {
            Ok(guard) => Ok(guard),
            Err(TryLockError::WouldBlock) => Err(error(
                "this Tracker is in use by another thread: step one Tracker from one thread at \
                 a time (make one Tracker per loop)",
            )),
            // Nothing panics while the lock is held; should it, the state is still whole.
            Err(TryLockError::Poisoned(p)) => Ok(p.into_inner()),
        }
    }

    /// The tracker's model: the robot's, with `model_armature` added to its joints.
    fn model_dynamics(robot: &PyRobot, model_armature: &JointValues) -> PyResult<RobotDynamics> {
        robot
            .new_dynamics()?
            .with_armature(model_armature)
            .or_raise()
    }

    fn build(
        py: Python<'_>,
        robot: &PyRobot,
        config: &TrackerConfig,
        nominal: NominalTrajectory,
        model_armature: &JointValues,
    ) -> PyResult<State> {
        let last_sample = nominal.len() - 1 - config.horizon;
        let dynamics = Self::model_dynamics(robot, model_armature)?;
        let model = robot.loaded.model.clone();
        let config_ = config.clone();
        let tracker = py
            .detach(move || LtvTracker::for_robot(&model, dynamics, nominal, &config_))
            .or_raise()?;
        Ok(State {
            tracker,
            last_sample,
            k: 0,
            q: DVector::zeros(robot.nq()),
            v: DVector::zeros(robot.nv()),
            stepped: false,
            plan: Plan::default(),
        })
    }

    /// `reference` over `round(duration / ts) + N + 1` nodes, within the robot's limits.
    fn sample(
        robot: &PyRobot,
        reference: &PyReference,
        config: &TrackerConfig,
        model_armature: &JointValues,
    ) -> PyResult<NominalTrajectory> {
        let nodes = reference.steps(config.ts) + config.horizon + 1;
        let nv = robot.nv();
        // The tracker keeps a copy of the nominal, τ* and the defect of every node.
        let vector = |n: usize| std::mem::size_of::<DVector<f64>>() + 8 * n;
        let tracker_per_node = 4 * vector(nv) + vector(robot.nq()) + vector(nv) + vector(2 * nv);
        let sampled = |d: &mut RobotDynamics| {
            let nominal = reference.nominal(robot, d, config.ts, nodes, tracker_per_node)?;
            check_reference_limits(&robot.loaded.model, d, &nominal, config, LIMIT_HINT)
                .or_raise()?;
            Ok(nominal)
        };
        if !model_armature.is_zero() {
            // τ* and its effort check with the model's rotor inertia.
            sampled(&mut Self::model_dynamics(robot, model_armature)?)
        } else {
            robot.with_dynamics(sampled)
        }
    }

    /// What the reads see now.
    fn seen(&self) -> Seen {
        *self.seen.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Publishes `state` to the reads (called with the GIL held, never across a detach).
    fn publish(&self, state: &State) {
        let last = state.stepped.then(|| {
            let out = state.tracker.last_output();
            LastStep {
                k: out.k,
                report: out.report,
                timing: out.timing,
                step_us: out.step_us,
                sqp_iterations: out.sqp_iterations,
            }
        });
        *self.seen.lock().unwrap_or_else(|p| p.into_inner()) = Seen {
            k: state.k,
            steps: state.last_sample,
            last,
        };
        let estimate = state
            .tracker
            .last_output()
            .estimate
            .as_ref()
            .filter(|_| state.stepped);
        let mut seen = self.seen_estimate.lock().unwrap_or_else(|p| p.into_inner());
        match (seen.as_mut(), estimate) {
            (Some(old), Some(new)) => old.clone_from(new),
            (_, new) => *seen = new.cloned(),
        }
    }

    /// Whether `step` reads positions only (a filter estimates the velocities).
    fn measures_positions(&self) -> bool {
        self.config
            .estimator
            .as_ref()
            .is_some_and(|e| e.measurement == Measurement::Position)
    }
}

/// How to fix a reference beyond the robot's velocity or effort limits (checked with and
/// without limits in the QP, as `recede track` does).
const LIMIT_HINT: &str =
    "slow the reference down or keep it inside the robot's velocity and effort limits";

#[pymethods]
impl PyTracker {
    #[new]
    #[pyo3(signature = (
        robot, reference, ts = 0.005, horizon = 20, constraints = "urdf", solver = None,
        weights = None, terminal = "q", first_stage = None, prefetch = false, substeps = 4,
        defect = true, limit_margin = None, torque_rate = None, offset_free = false,
        estimate_armature = true, measure = None, kf_position_noise = estimator::DEFAULT_POSITION_NOISE,
        kf_velocity_noise = estimator::DEFAULT_VELOCITY_NOISE,
        kf_acceleration_noise = estimator::DEFAULT_ACCELERATION_NOISE,
        kf_disturbance_rate = estimator::DEFAULT_DISTURBANCE_RATE, model_armature = None,
        model_damping = None, model_friction = None, model_delay = false, linearize = "nominal", sqp_tolerance = recede::track::SQP_TOLERANCE,
        sqp_iterations = recede::track::SQP_MAX_ITERATIONS, plan_defect = "exp-euler"
    ))]
    #[allow(clippy::too_many_arguments)]
    fn py_new(
        py: Python<'_>,
        robot: Bound<'_, PyRobot>,
        reference: &PyReference,
        ts: f64,
        horizon: i64,
        constraints: &str,
        solver: Option<&str>,
        weights: Option<&Bound<'_, PyAny>>,
        terminal: &str,
        first_stage: Option<&str>,
        prefetch: bool,
        substeps: i64,
        defect: bool,
        limit_margin: Option<f64>,
        torque_rate: Option<f64>,
        offset_free: bool,
        estimate_armature: bool,
        measure: Option<&str>,
        kf_position_noise: f64,
        kf_velocity_noise: f64,
        kf_acceleration_noise: f64,
        kf_disturbance_rate: f64,
        model_armature: Option<&Bound<'_, PyAny>>,
        model_damping: Option<&Bound<'_, PyAny>>,
        model_friction: Option<&Bound<'_, PyAny>>,
        model_delay: bool,
        linearize: &str,
        sqp_tolerance: f64,
        sqp_iterations: u32,
        plan_defect: &str,
    ) -> PyResult<Self> {
        let [w_position, w_velocity, w_torque] = weights_from_dict(weights)?;
        let horizon = crate::convert::count("horizon", horizon)?;
        let substeps = crate::convert::count("substeps", substeps)?;
        let config = Settings {
            ts,
            horizon,
            constraints,
            solver,
            w_position: w_position.as_ref(),
            w_velocity: w_velocity.as_ref(),
            w_torque: w_torque.as_ref(),
            terminal,
            first_stage,
            prefetch,
            substeps,
            defect,
            limit_margin: limit_margin.unwrap_or(recede::track::default_limit_margin(offset_free)),
            torque_rate,
            offset_free,
            estimate_armature,
            measure,
            linearize,
            sqp_tolerance,
            sqp_iterations,
            plan_defect,
            filter_noise: FilterNoise {
                position: kf_position_noise,
                velocity: kf_velocity_noise,
                acceleration: kf_acceleration_noise,
                disturbance_rate: kf_disturbance_rate,
            },
        }
        .config(robot.get())?;
        let mut config = config;
        let nv = robot.get().nv();
        let urdf = &robot.get().loaded.model;
        let model_damping = damping_values("model_damping", model_damping, urdf)?;
        let model_friction = friction_values("model_friction", model_friction, urdf)?;
        config.model_friction =
            recede_robot::simulate::joint_frictions(&model_damping, &model_friction, nv)
                .map_err(|e| error(e.to_string()))?;
        config.model_delay = model_delay;
        let model_armature = joint_values(
            "model_armature",
            model_armature,
            nv,
            recede::track::MAX_ARMATURE,
            "a rotor inertia in kg·m²",
        )?;
        if solver.is_some() && config.constraints == ConstraintMode::Urdf {
            // As `recede track` notes it: the QP solves every step with limits.
            let warning = py.get_type::<pyo3::exceptions::PyUserWarning>();
            PyErr::warn(
                py,
                &warning,
                c"solver applies to constraints=\"none\"; with the URDF limits the QP solves each step",
                1,
            )?;
        }
        let initial = Self::sample(robot.get(), reference, &config, &model_armature)?;
        let state = Self::build(py, robot.get(), &config, initial.clone(), &model_armature)?;
        let seen = Seen {
            k: 0,
            steps: state.last_sample,
            last: None,
        };
        Ok(Self {
            robot: robot.unbind(),
            config,
            model_armature,
            initial,
            state: Mutex::new(state),
            seen: Mutex::new(seen),
            seen_estimate: Mutex::new(None),
        })
    }

    /// Step `k` from the measured configuration `q` (`nq`) and velocity `v` (`nv`): the torque
    /// to apply (`nv`). Then `k` advances. On error `k` stays and the step can be retried.
    /// When positions alone are measured (`measure="position"`, the default with
    /// `offset_free`) `v` may be omitted; it is not used.
    #[pyo3(signature = (q, v = None))]
    fn step<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        v: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let v = v.filter(|v| !v.is_none());
        if v.is_none() && !self.measures_positions() {
            return Err(error(
                "step(q) without v: this Tracker measures the state; pass v, or build it with \
                 measure=\"position\" to estimate the velocities from the positions",
            ));
        }
        let mut guard = self.lock()?;
        let state: &mut State = &mut guard;
        vector_into("q", q, &mut state.q)?;
        match v {
            Some(v) => vector_into("v", v, &mut state.v)?,
            // Not read by the tracker; kept finite for its checks.
            None => state.v.fill(0.0),
        }
        let k = state.k;
        let steps = state.last_sample;
        if k >= steps {
            return Err(error(format!(
                "step {k}: the reference covers steps 0 … {} (with the horizon of {}); extend it \
                 with push_reference or set_reference",
                steps.saturating_sub(1),
                state.tracker.horizon()
            )));
        }
        let (tracker, qm, vm) = (&mut state.tracker, &state.q, &state.v);
        py.detach(|| tracker.step(k, qm, vm).map(|_| ()))
            .or_raise_in(&format!("step {k}"))?;
        state.k += 1;
        state.stepped = true;
        self.publish(state);
        Ok(array1(py, &state.tracker.last_output().u))
    }

    /// With `linearize="rti"` or `"sqp"`: linearize and discretize the next step's stages
    /// along the last plan now, before its measurement (the step then only solves); nothing
    /// to do along the nominal. Releases the GIL while it works.
    fn prepare(&self, py: Python<'_>) -> PyResult<()> {
        let mut guard = self.lock()?;
        let state: &mut State = &mut guard;
        let k = state.k;
        if k >= state.last_sample {
            return Err(error(format!(
                "prepare step {k}: the reference covers steps 0 … {}; extend it with \
                 push_reference or set_reference",
                state.last_sample.saturating_sub(1)
            )));
        }
        let tracker = &mut state.tracker;
        py.detach(|| tracker.prepare(k))
            .or_raise_in(&format!("prepare step {k}"))
    }

    /// Replace the reference from step `from_step` (default: the next step, `k`) on: the new
    /// reference's `t = 0` is that step. Returns how many stages of the horizon were prepared
    /// again.
    #[pyo3(signature = (reference, from_step = None))]
    fn set_reference(
        &self,
        py: Python<'_>,
        reference: &PyReference,
        from_step: Option<i64>,
    ) -> PyResult<usize> {
        let from_step = from_step
            .map(|f| crate::convert::count("from_step", f))
            .transpose()?;
        let robot = self.robot.get();
        let tail = Self::sample(robot, reference, &self.config, &self.model_armature)?;
        let mut guard = self.lock()?;
        let state: &mut State = &mut guard;
        // With model_delay the torque of period k is sent already: node k + 1 is the first
        // a later step plans from.
        let sent = usize::from(self.config.model_delay && state.stepped);
        let from = from_step.unwrap_or(state.k + sent);
        if from < state.k {
            return Err(error(format!(
                "from_step = {from}: steps before {} are done; replace from the next step on",
                state.k
            )));
        }
        let tracker = &mut state.tracker;
        let prepared = py
            .detach(|| tracker.replace_reference(from, &tail))
            .or_raise_in("set_reference")?;
        state.last_sample = from + tail.len() - 1 - self.config.horizon;
        self.publish(state);
        Ok(prepared)
    }

    /// Append one sample (`nv` joint coordinates) after the last; `v` and `a` default to the
    /// backward differences `(θ − θ_prev) / ts` and `(v − v_prev) / ts`.
    #[pyo3(signature = (q, v = None, a = None))]
    fn push_reference(
        &self,
        py: Python<'_>,
        q: &Bound<'_, PyAny>,
        v: Option<&Bound<'_, PyAny>>,
        a: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        let nv = self.robot.get().nv();
        let theta = vector("q", q, Some(nv))?;
        let mut guard = self.lock()?;
        let state: &mut State = &mut guard;
        let ts = self.config.ts;
        let last = state.last_sample;
        let nominal = state.tracker.nominal();
        let v = match v.filter(|x| !x.is_none()) {
            Some(v) => vector("v", v, Some(nv))?,
            None => (&theta - &nominal.theta[last]) / ts,
        };
        let a = match a.filter(|x| !x.is_none()) {
            Some(a) => vector("a", a, Some(nv))?,
            None => (&v - &nominal.v[last]) / ts,
        };
        // The sample, then N nodes holding it at rest in place of the old held nodes.
        let q = self
            .robot
            .get()
            .with_dynamics(|d| d.integrate(&d.neutral(), &theta).or_raise())?;
        let held = self.config.horizon;
        let zero = DVector::zeros(nv);
        let tail = NominalTrajectory {
            ts,
            theta: vec![theta; held + 1],
            q: vec![q; held + 1],
            v: std::iter::once(v)
                .chain(std::iter::repeat_n(zero.clone(), held))
                .collect(),
            a: std::iter::once(a)
                .chain(std::iter::repeat_n(zero, held))
                .collect(),
        };
        // The sample is held to the limits a whole reference is.
        let sample = NominalTrajectory {
            ts,
            theta: tail.theta[..1].to_vec(),
            q: tail.q[..1].to_vec(),
            v: tail.v[..1].to_vec(),
            a: tail.a[..1].to_vec(),
        };
        self.robot.get().with_dynamics(|d| {
            check_reference_limits(
                &self.robot.get().loaded.model,
                d,
                &sample,
                &self.config,
                LIMIT_HINT,
            )
            .or_raise_in("push_reference")
        })?;
        let from = last + 1;
        let tracker = &mut state.tracker;
        py.detach(|| tracker.replace_reference(from, &tail))
            .or_raise_in("push_reference")?;
        state.last_sample = from;
        self.publish(state);
        Ok(())
    }

    /// Back to step 0 on the reference the tracker was built with.
    fn reset(&self, py: Python<'_>) -> PyResult<()> {
        let fresh = Self::build(
            py,
            self.robot.get(),
            &self.config,
            self.initial.clone(),
            &self.model_armature,
        )?;
        let mut guard = self.lock()?;
        *guard = fresh;
        self.publish(&guard);
        Ok(())
    }

    /// The robot the tracker controls.
    #[getter]
    fn robot(&self, py: Python<'_>) -> Py<PyRobot> {
        self.robot.clone_ref(py)
    }

    /// Control period (s).
    #[getter]
    fn ts(&self) -> f64 {
        self.config.ts
    }

    /// Horizon (steps).
    #[getter]
    fn horizon(&self) -> usize {
        self.config.horizon
    }

    /// The next step (0 after construction or `reset`).
    #[getter]
    fn k(&self) -> usize {
        self.seen().k
    }

    /// Steps the reference covers now: `step` works while `k < steps`. A reference of
    /// duration `T` covers `round(T / ts)` steps, as many as `recede track --duration T`
    /// runs; each pushed sample one more.
    #[getter]
    fn steps(&self) -> usize {
        self.seen().steps
    }

    /// What the last step did (empty before the first): `k`, `solver`, `status`, `applied`,
    /// `iterations`, `active_constraints`, `slack`, the timing in µs (`step_us`,
    /// `linearize_us`, `zoh_us`, `build_us`, `solve_us`, `wait_us`) and `sqp_iterations`
    /// (the QPs of the step: 1 but with `linearize="sqp"` and RTI's first step).
    #[getter]
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        let Some(last) = self.seen().last else {
            return Ok(out);
        };
        out.set_item("k", last.k)?;
        match &last.report {
            Some(r) => {
                out.set_item("solver", self.config.qp_name())?;
                out.set_item("status", status_name(r.status))?;
                out.set_item("applied", outcome_name(r.outcome))?;
                out.set_item("iterations", r.iterations)?;
                out.set_item("active_constraints", r.active)?;
                out.set_item("slack", r.slack_max)?;
            }
            None => {
                out.set_item("solver", self.config.solver.name())?;
                // As track.csv logs a step without limits, or the first of a delayed loop
                // (which sends τ* without a solve).
                let what = if last.k == 0 && self.config.model_delay {
                    "nominal"
                } else {
                    "unconstrained"
                };
                out.set_item("status", what)?;
                out.set_item("applied", what)?;
                out.set_item("iterations", 0)?;
                out.set_item("active_constraints", 0)?;
                out.set_item("slack", 0.0)?;
            }
        }
        let t = &last.timing;
        out.set_item("step_us", last.step_us)?;
        out.set_item("linearize_us", t.linearize_us)?;
        out.set_item("zoh_us", t.zoh_us)?;
        out.set_item("build_us", t.build_us)?;
        out.set_item("solve_us", t.solve_us)?;
        out.set_item("wait_us", t.wait_us)?;
        out.set_item("sqp_iterations", last.sqp_iterations)?;
        Ok(out)
    }

    /// What the estimator made of the last step's measurement: `None` without estimator (and
    /// before the first step), else `k`, `q` (`nq`, the estimated configuration), `v` (`nv`)
    /// and `disturbance` (`nv`, the estimated joint-torque disturbance `d̂` in N·m, with the
    /// armature's torque `−Ĵ ⊙ a_plan` when it is estimated; zeros without `offset_free`),
    /// `armature` (`nv`, the estimate `Ĵ` in kg·m²; zeros when not estimated).
    #[getter]
    fn estimate<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let k = self.seen().last.map(|l| l.k);
        let estimate = self
            .seen_estimate
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone();
        let (Some(k), Some(e)) = (k, estimate) else {
            return Ok(None);
        };
        let robot = self.robot.get();
        let q = robot.with_dynamics(|d| d.integrate(&d.neutral(), &e.theta).or_raise())?;
        let out = PyDict::new(py);
        out.set_item("k", k)?;
        out.set_item("q", array1(py, &q))?;
        out.set_item("v", array1(py, &e.v))?;
        out.set_item("disturbance", array1(py, &e.disturbance))?;
        out.set_item("armature", array1(py, &e.armature))?;
        Ok(Some(out))
    }

    /// The plan of the last step over the horizon: `t (N,)`, `q (N, nq)`, `v (N, nv)` (the
    /// predicted states at steps `k+1 … k+N`), `u (N, nv)` (the inputs at steps `k … k+N−1`).
    #[getter]
    fn prediction<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let mut guard = self.lock()?;
        let state: &mut State = &mut guard;
        if !state.stepped {
            return Err(error("no prediction before the first step"));
        }
        let (tracker, plan) = (&mut state.tracker, &mut state.plan);
        py.detach(|| tracker.plan_into(plan)).or_raise()?;
        // The plan's first input is for this node (the step after the last with model_delay).
        let k = state.tracker.plan_node().unwrap_or(0);
        let n = self.config.horizon;
        let t: Vec<f64> = (1..=n).map(|i| (k + i) as f64 * self.config.ts).collect();
        let robot = self.robot.get();
        let out = PyDict::new(py);
        out.set_item("t", PyArray1::from_vec(py, t))?;
        out.set_item("q", stack_rows(py, &state.plan.q, robot.nq()))?;
        out.set_item("v", stack_rows(py, &state.plan.v, robot.nv()))?;
        out.set_item("u", stack_rows(py, &state.plan.u, robot.nv()))?;
        Ok(out)
    }

    fn __repr__(&self) -> PyResult<String> {
        let k = self.seen().k;
        Ok(format!(
            "Tracker({}: Ts = {} s, N = {}, {}, k = {k})",
            self.robot.get().loaded.name,
            self.config.ts,
            self.config.horizon,
            if self.config.constraints == ConstraintMode::Urdf {
                self.config.qp_name()
            } else {
                self.config.solver.name().to_owned()
            }
        ))
    }
}
