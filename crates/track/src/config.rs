//! What the controller needs: period, horizon, weights, terminal weight, solver, limits and
//! QP settings, first-stage model, prefetch. What a simulation does to the plant (mismatch,
//! noise, disturbances, duration) is not here: that is the caller's experiment.
use recede_mpc::{QpFormulation, QpSolver};
use recede_robot::display::Num;
use recede_robot::simulate::{JointFriction, JointValues, MAX_SUBSTEPS};
use recede_robot::MAX_DOF;

use crate::estimator::EstimatorConfig;
use crate::TrackError;

/// Terminal weight `P` of the MPC cost.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Terminal {
    /// `P = Q`, the lesson's listing.
    Q,
    /// `P` = the DARE solution (of the first stage's `(A, B)` for the tracker): `K_N = K_∞`
    /// for every horizon of an LTI model.
    Dare,
}

/// Which limits constrain the tracking QP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ConstraintMode {
    /// The URDF's (after registry and command-line overrides): effort hard, position and
    /// velocity soft.
    Urdf,
    /// Unconstrained: the closed-form solvers.
    None,
}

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

    /// The same three weights on every one of `dof` joints. Above [`MAX_DOF`] joints the
    /// vectors are left empty instead of allocated ([`TrackerConfig::validate`] says why).
    pub fn uniform(dof: usize, position: f64, velocity: f64, torque: f64) -> Self {
        let dof = if dof > MAX_DOF { 0 } else { dof };
        Self {
            position: vec![position; dof],
            velocity: vec![velocity; dof],
            torque: vec![torque; dof],
        }
    }
}

/// Which solver computes `U*` of the tracking problem.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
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

/// Where the stages of the horizon are linearized.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(rename_all = "lowercase", tag = "mode")]
pub enum Linearization {
    /// Along the nominal (the reference): each stage once, when it enters the horizon, with
    /// the RK4 defect of the nominal. Right near the reference.
    Nominal,
    /// Real-time iteration: every step, every stage at the last plan shifted by one period
    /// (its predicted states and inputs; the last input repeated), the defect from the
    /// nonlinear dynamics at those points, then one QP: one Gauss–Newton step of the
    /// nonlinear problem per step. All but the QP is done before the measurement is needed
    /// ([`crate::LtvTracker::prepare`]). A step without the last step's plan (the first)
    /// iterates as [`Linearization::Sqp`] does until it has one.
    Rti,
    /// RTI's linearization iterated at each new plan, from the measured state, until the
    /// plan's inputs move less than `tolerance` (N·m, max norm) or after `max_iterations`
    /// QPs: the converged nonlinear MPC that RTI approximates.
    Sqp { tolerance: f64, max_iterations: u32 },
}

impl Linearization {
    /// `nominal`, `rti` or `sqp`.
    pub fn name(self) -> &'static str {
        match self {
            Linearization::Nominal => "nominal",
            Linearization::Rti => "rti",
            Linearization::Sqp { .. } => "sqp",
        }
    }

    /// Along the plan (RTI or SQP) rather than the nominal.
    pub fn along_plan(self) -> bool {
        !matches!(self, Linearization::Nominal)
    }
}

/// Where a stage along the plan takes the end of its step from, for the defect
/// ([`TrackerConfig::plan_defect`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlanDefect {
    /// `x̄ ⊕ Γ f(x̄, ū)`, the exponential Euler step, with the ZOH of the linearization: no
    /// further call of the dynamics. Local error third order in `Ts`; `(A, B)` are the
    /// linearized flow's, which differ from the derivatives of the step by second-order
    /// terms, so SQP's fixed point is that of those Jacobians.
    ExpEuler,
    /// The stage is the RK4 map of [`TrackerConfig::substeps`] steps from `x̄` under `ū`:
    /// its end, and its exact derivatives through the four stages of each step instead of
    /// the ZOH (`4·substeps` linearizations per stage, with allocations). Local error fifth
    /// order; with one substep the discretization of Crocoddyl's RK4 nodes, and SQP then
    /// converges to the stationary point of that discretized problem.
    Rk4,
}

/// Default [`Linearization::Sqp`] tolerance on the change of the plan's inputs (N·m).
pub const SQP_TOLERANCE: f64 = 1e-8;

/// Back-off of the soft position and velocity limits, as a fraction of each limit.
pub const DEFAULT_LIMIT_MARGIN: f64 = 0.02;

/// The back-off with offset-free tracking: the model is known to be wrong there, and the
/// disturbance estimate lags an error that changes with the motion (it is held while a joint
/// saturates), so velocities near a limit are predicted less exactly.
pub const OFFSET_FREE_LIMIT_MARGIN: f64 = 0.05;

/// The default back-off of the soft limits: [`OFFSET_FREE_LIMIT_MARGIN`] with offset-free
/// tracking, else [`DEFAULT_LIMIT_MARGIN`].
pub fn default_limit_margin(offset_free: bool) -> f64 {
    if offset_free {
        OFFSET_FREE_LIMIT_MARGIN
    } else {
        DEFAULT_LIMIT_MARGIN
    }
}
/// Default [`Linearization::Sqp`] iteration limit.
pub const SQP_MAX_ITERATIONS: u32 = 20;

/// The controller's configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerConfig {
    /// Control period `Ts` (s).
    pub ts: f64,
    /// Prediction horizon `N` (steps).
    pub horizon: usize,
    /// RK4 steps per period in the discrete defect of the nominal's stages.
    pub substeps: usize,
    pub weights: TrackWeights,
    pub terminal: Terminal,
    /// Solver of the unconstrained problem (`constraints = None`).
    pub solver: Solver,
    /// Limits in the optimization: the robot model's (a QP), or none (closed-form solvers).
    pub constraints: ConstraintMode,
    /// Back-off of the soft position and velocity limits in the QP, as a fraction of each
    /// limit (see [`crate::JointBounds::margin`]).
    pub limit_margin: f64,
    /// Largest torque change between two periods (N·m), when constrained.
    pub torque_rate: Option<f64>,
    /// Solver of the QP: the Riccati interior point (default) or Clarabel.
    pub qp_solver: QpSolver,
    /// The form Clarabel is given: sparse (default) or condensed (`U` only, dense `H`; every
    /// soft state row is dense in `U`, so it is the slow one). The interior point hands its
    /// solves over in the sparse form whatever this says.
    pub qp_formulation: QpFormulation,
    /// Interior-point iteration limit of the QP.
    pub qp_max_iterations: u32,
    /// Time limit of one QP solve (s).
    pub qp_time_limit: f64,
    /// Model the first stage of every horizon from the measured state (the ZOH of the
    /// linearization there, with its affine term: one call of the dynamics) instead of from
    /// the nominal: first-order accurate where the robot is far from the nominal, e.g. while
    /// torque limits hold it back.
    pub relinearize_first: bool,
    /// Where the stages are linearized: along the nominal, or along the controller's own
    /// plan (RTI, SQP). Along the plan every stage is prepared every step, so
    /// `relinearize_first` has no effect, and with `prefetch` a second thread discretizes
    /// each stage while the step linearizes the next.
    pub linearization: Linearization,
    /// Along the plan: the step whose end the defect takes ([`PlanDefect`]).
    pub plan_defect: PlanDefect,
    /// Prepare the entering stages on a second thread ([`crate::LtvTracker::enable_prefetch`]):
    /// the same moves, a shorter step on a machine with a core to spare.
    pub prefetch: bool,
    /// Put the discrete defect `d_k` in the prediction model.
    pub use_defect: bool,
    /// Apply `τ*` without feedback (the lesson's Problem 5).
    pub open_loop: bool,
    /// The plant applies each torque one period late: a command computed at step `k` drives
    /// period `k + 1`. The tracker then predicts the state at the end of period `k` under the
    /// command already sent and plans period `k + 1` from there (see [`crate::LtvTracker`]);
    /// along the nominal only.
    pub model_delay: bool,
    /// A Kalman filter between measurement and controller, optionally with a disturbance
    /// state for offset-free tracking ([`crate::estimator`]); `None`: the controller uses
    /// the measured state as it is.
    pub estimator: Option<EstimatorConfig>,
    /// Joint friction the controller's model knows, one per joint
    /// ([`recede_robot::simulate::joint_frictions`]): viscous damping `b` and Coulomb friction
    /// `f_c`, compensated on top of the solve (see [`crate::LtvTracker`]'s docs); empty (none)
    /// by default.
    pub model_friction: Vec<JointFriction>,
}

/// Largest horizon (the condensed problem holds `(N·nu)²` numbers).
pub const MAX_HORIZON: usize = 2_000;

/// Largest weight (and `1 / MAX_WEIGHT` the smallest torque weight) of
/// [`TrackerConfig::validate`], as the solvers see them (torque weights divided by effort²).
pub const MAX_WEIGHT: f64 = 1e15;
/// Default weight on position deviation (per rad²).
pub const DEFAULT_POSITION_WEIGHT: f64 = 1e4;
/// Default weight on velocity deviation (per (rad/s)²).
pub const DEFAULT_VELOCITY_WEIGHT: f64 = 30.0;
/// Default weight on torque deviation relative to the effort limit (per (τ/τ_max)²).
pub const DEFAULT_TORQUE_WEIGHT: f64 = 50.0;

impl TrackerConfig {
    /// The defaults of `recede track` for `model`: [`Self::default_for`] with the torque
    /// weights normalized by each joint's effort limit ([`TrackWeights::normalized`]).
    pub fn for_robot(model: &recede_robot::RobotModel) -> Self {
        let mut config = Self::default_for(model.dof());
        config.weights = TrackWeights::normalized(
            model,
            DEFAULT_POSITION_WEIGHT,
            DEFAULT_VELOCITY_WEIGHT,
            DEFAULT_TORQUE_WEIGHT,
        );
        config
    }

    /// Ts = 5 ms, N = 20, the URDF limits in a QP solved by the Riccati interior point,
    /// `P = Q`, the defect in the model. Without a model the torque weight is the same on
    /// every joint (that of an 87 N·m joint); [`Self::for_robot`] normalizes it per joint.
    /// Above [`MAX_DOF`] joints the weights are empty (see [`TrackWeights::uniform`]).
    pub fn default_for(dof: usize) -> Self {
        Self {
            ts: 0.005,
            horizon: 20,
            substeps: 4,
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
            linearization: Linearization::Nominal,
            plan_defect: PlanDefect::ExpEuler,
            prefetch: false,
            limit_margin: DEFAULT_LIMIT_MARGIN,
            torque_rate: None,
            qp_solver: QpSolver::InteriorPoint,
            qp_formulation: QpFormulation::Sparse,
            qp_max_iterations: 100,
            qp_time_limit: f64::INFINITY,
            use_defect: true,
            open_loop: false,
            model_delay: false,
            estimator: None,
            model_friction: Vec::new(),
        }
    }

    /// Checks every setting for `dof` joints; the message says what is wrong.
    pub fn validate(&self, dof: usize) -> Result<(), TrackError> {
        let bad = |what: &'static str, message: String| Err(TrackError::Setting { what, message });
        if dof == 0 || dof > MAX_DOF {
            return bad(
                "joints",
                format!("{dof} joints: a tracker needs 1 to {MAX_DOF} (recede_robot::MAX_DOF)"),
            );
        }
        if !(self.ts.is_finite() && self.ts > 0.0) {
            return bad("ts", format!("{} s must be finite and > 0", Num(self.ts)));
        }
        if self.horizon > MAX_HORIZON {
            return bad(
                "horizon",
                format!(
                    "{} is more than {MAX_HORIZON} steps; use a shorter horizon",
                    self.horizon
                ),
            );
        }
        if self.horizon == 0 {
            return bad("horizon", "0 steps: use a horizon of at least 1".into());
        }
        if !(self.limit_margin.is_finite() && (0.0..0.5).contains(&self.limit_margin)) {
            return bad(
                "limit margin",
                format!(
                    "{} must be in [0, 0.5) (a fraction of each limit)",
                    Num(self.limit_margin)
                ),
            );
        }
        if let Some(rate) = self.torque_rate {
            if !(rate.is_finite() && rate > 0.0) {
                return bad(
                    "torque rate",
                    format!("{} must be finite and > 0 (N·m per period)", Num(rate)),
                );
            }
        }
        if self.qp_max_iterations == 0 {
            return bad("QP iterations", "0: allow at least 1".into());
        }
        if self.qp_time_limit.is_nan() || self.qp_time_limit <= 0.0 {
            return bad(
                "QP time limit",
                format!(
                    "{} s must be > 0 (infinity for none)",
                    Num(self.qp_time_limit)
                ),
            );
        }
        check_substeps(self.substeps)?;
        if let Linearization::Sqp {
            tolerance,
            max_iterations,
        } = self.linearization
        {
            if !(tolerance.is_finite() && tolerance > 0.0) {
                return bad(
                    "SQP tolerance",
                    format!("{} N·m must be finite and > 0", Num(tolerance)),
                );
            }
            if max_iterations == 0 {
                return bad("SQP iterations", "0: allow at least 1".into());
            }
        }
        if self.model_delay && (self.open_loop || self.linearization.along_plan()) {
            return bad(
                "model delay",
                format!(
                    "the one-period input delay is compensated along the nominal, with \
                     feedback: use --linearize nominal, without --open-loop (got {}{})",
                    self.linearization.name(),
                    if self.open_loop { ", open loop" } else { "" }
                ),
            );
        }
        if self.linearization.along_plan() && self.open_loop {
            return bad(
                "linearization",
                format!(
                    "{} linearizes along the plan, and open loop has none: use nominal",
                    self.linearization.name()
                ),
            );
        }
        if !self.model_friction.is_empty() && self.model_friction.len() != dof {
            return bad(
                "model friction",
                format!(
                    "{} joints' friction for a robot with {dof} joints: give one per joint",
                    self.model_friction.len()
                ),
            );
        }
        for f in &self.model_friction {
            if let Err(e) = f.check() {
                return bad("model friction", e.to_string());
            }
        }
        if let Some(estimator) = &self.estimator {
            estimator.validate()?;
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
            if let Some(x) = w.iter().find(|x| x.is_finite() && **x > MAX_WEIGHT) {
                return bad(
                    what,
                    format!(
                        "{} is more than {}: the solvers keep 16 digits, and the spread of \
                         the weights has to fit in them",
                        Num(*x),
                        Num(MAX_WEIGHT)
                    ),
                );
            }
            if let Some(x) = w
                .iter()
                .find(|x| strict && **x < 1.0 / MAX_WEIGHT && **x > 0.0)
            {
                return bad(
                    what,
                    format!(
                        "{} is less than {}: the solvers keep 16 digits, and the spread of \
                         the weights has to fit in them",
                        Num(*x),
                        Num(1.0 / MAX_WEIGHT)
                    ),
                );
            }
            if let Some(x) = w
                .iter()
                .find(|x| !x.is_finite() || **x < 0.0 || (strict && **x <= 0.0))
            {
                return bad(
                    what,
                    format!(
                        "{} must be finite and {}",
                        Num(*x),
                        if strict { "> 0" } else { ">= 0" }
                    ),
                );
            }
        }
        Ok(())
    }

    /// The QP's solver and form as the summary line prints them: `riccati ipm`, `clarabel`
    /// or `clarabel, condensed`.
    pub fn qp_label(&self) -> &'static str {
        qp_names(self.qp_solver, self.qp_formulation).1
    }

    /// As `recede bench` names the run: `qp (…)`.
    pub fn qp_name(&self) -> String {
        format!("qp ({})", self.qp_label())
    }

    /// The QP settings of this configuration.
    pub fn qp_settings(&self) -> recede_mpc::QpSettings {
        recede_mpc::QpSettings {
            solver: self.qp_solver,
            formulation: self.qp_formulation,
            max_iter: self.qp_max_iterations,
            time_limit: self.qp_time_limit,
            ..crate::limits::ConstrainedStep::default_settings()
        }
    }
}

/// `substeps` RK4 steps per period, in `1 ..= MAX_SUBSTEPS`.
pub(crate) fn check_substeps(substeps: usize) -> Result<(), TrackError> {
    let message = if substeps == 0 {
        "0: use at least 1 RK4 step per period".to_string()
    } else if substeps > MAX_SUBSTEPS {
        format!(
            "{substeps} is more than {MAX_SUBSTEPS} RK4 steps per period; 1 to 20 are \
             accurate to rounding"
        )
    } else {
        return Ok(());
    };
    Err(TrackError::Setting {
        what: "substeps",
        message,
    })
}

/// `(key, label)` of a QP solver and form: `summary.json`'s `qp_solver` and the summary
/// line's name.
fn qp_names(solver: QpSolver, formulation: QpFormulation) -> (&'static str, &'static str) {
    match (solver, formulation) {
        (QpSolver::InteriorPoint, _) => ("ipm", "riccati ipm"),
        (_, QpFormulation::Condensed) => ("clarabelcondensed", "clarabel, condensed"),
        _ => ("clarabel", "clarabel"),
    }
}

impl serde::Serialize for TrackerConfig {
    /// The fields in order. `solver` names what solved each step (`qp (riccati ipm)` with
    /// limits, else `condensed` or `riccati`); `qp_solver` the QP's solver and form as one key
    /// (`ipm`, `clarabel` or `clarabelcondensed`), null without limits.
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        // Every field by name, so that a new one cannot be left out.
        let Self {
            ts,
            horizon,
            substeps,
            weights,
            terminal,
            solver,
            constraints,
            limit_margin,
            torque_rate,
            qp_solver,
            qp_formulation,
            qp_max_iterations,
            qp_time_limit,
            relinearize_first,
            linearization,
            plan_defect,
            prefetch,
            use_defect,
            open_loop,
            model_delay,
            estimator,
            model_friction,
        } = self;
        let mut s = serializer.serialize_struct("TrackerConfig", 22)?;
        s.serialize_field("ts", ts)?;
        s.serialize_field("horizon", horizon)?;
        s.serialize_field("substeps", substeps)?;
        s.serialize_field("weights", weights)?;
        s.serialize_field("terminal", terminal)?;
        // What solved each step: the QP with limits, else the closed-form solver.
        let constrained = *constraints != ConstraintMode::None;
        if constrained {
            s.serialize_field("solver", &self.qp_name())?;
        } else {
            s.serialize_field("solver", solver)?;
        }
        s.serialize_field("constraints", constraints)?;
        s.serialize_field("limit_margin", limit_margin)?;
        s.serialize_field("torque_rate", torque_rate)?;
        s.serialize_field(
            "qp_solver",
            &constrained.then(|| qp_names(*qp_solver, *qp_formulation).0),
        )?;
        s.serialize_field("qp_max_iterations", qp_max_iterations)?;
        s.serialize_field("qp_time_limit", qp_time_limit)?;
        s.serialize_field("relinearize_first", relinearize_first)?;
        s.serialize_field("linearization", linearization)?;
        s.serialize_field("plan_defect", plan_defect)?;
        s.serialize_field("prefetch", prefetch)?;
        s.serialize_field("use_defect", use_defect)?;
        s.serialize_field("open_loop", open_loop)?;
        s.serialize_field("model_delay", model_delay)?;
        s.serialize_field("estimator", estimator)?;
        s.serialize_field(
            "model_damping",
            &JointValues::from_joints(model_friction.iter().map(|f| f.damping)),
        )?;
        s.serialize_field(
            "model_friction",
            &JointValues::from_joints(model_friction.iter().map(|f| f.coulomb)),
        )?;
        s.end()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn qp_names_follow_the_solver_and_the_form_clarabel_is_given() {
        let mut config = TrackerConfig::default_for(2);
        assert_eq!(config.qp_name(), "qp (riccati ipm)");
        for (solver, formulation, key, label) in [
            (
                QpSolver::InteriorPoint,
                QpFormulation::Sparse,
                "ipm",
                "riccati ipm",
            ),
            (
                QpSolver::InteriorPoint,
                QpFormulation::Condensed,
                "ipm",
                "riccati ipm",
            ),
            (
                QpSolver::Clarabel,
                QpFormulation::Sparse,
                "clarabel",
                "clarabel",
            ),
            (
                QpSolver::Clarabel,
                QpFormulation::Condensed,
                "clarabelcondensed",
                "clarabel, condensed",
            ),
        ] {
            config.qp_solver = solver;
            config.qp_formulation = formulation;
            assert_eq!(qp_names(solver, formulation), (key, label));
            assert_eq!(config.qp_label(), label);
        }
    }
}
