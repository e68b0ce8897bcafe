//! recede-track: LTV MPC tracking of joint references on a robot arm, in deviation form
//! around a nominal trajectory, for a plant the caller owns (a robot, a simulator, or
//! `recede`'s RK4 simulation).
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
//! limits as a QP ([`ConstraintMode::Urdf`], see [`limits`]); the first stage modelled
//! from the measured state, the ZOH of the linearization at `(x_k, τ*_k + δu_{k−1})` with
//! its affine term `f`, `(A, B, Γf)` from one call of the dynamics, and
//! `d = (x_k ⊕ Γf) ⊖ x*_{k+1} − A δx_k − B δu_{k−1}` (`Γ = ∫₀^Ts e^{Ac s} ds`: the
//! linearized flow, second order in the step away from the nonlinear one), first-order
//! accurate however far the robot is from the nominal ([`TrackerConfig::relinearize_first`]);
//! the entering stages
//! prepared ahead on a second thread, with the same bits (
//! [`LtvTracker::enable_prefetch`], [`prefetch`]).
//!
//! The caller owns the loop (measure → step → apply):
//!
//! ```text
//! let mut tracker = LtvTracker::new(model, nominal, &config)?;      // or ::for_robot
//! loop { let out = tracker.step(k, &q, &v)?; apply(&out.u); ... }
//! ```
//!
//! [`LtvTracker::step`] returns a [`StepOutput`]: the torque, what the QP did and what was
//! applied ([`StepReport`]), the timing split, and on request the predicted plan
//! ([`LtvTracker::plan_into`]). The tracker is also a
//! [`recede_mpc::receding::Controller`], so [`recede_mpc::receding::RecedingHorizonLoop`] can
//! run it against any [`recede_mpc::receding::Plant`]; [`RobotPlant`] is the robot's full
//! nonlinear dynamics as such a plant (RK4 over each period, a constant torque bias added,
//! optional viscous and Coulomb friction per joint, [`recede_robot::simulate::JointFriction`],
//! inside the right-hand side).
//!
//! A loop of your own can tell a diverged plant from a poor one with
//! [`DivergenceBounds::check`] ([`divergence`]: non-finite, one range beyond the position
//! range, ten times the velocity limit); [`TrackLog`] and [`summarize`] keep the figures of a
//! run, and [`TrackSummary::stopped`] why it ended early.
//!
//! With limits ([`LtvTracker::for_robot`] and [`ConstraintMode::Urdf`]) the QP solves every
//! step and the unconstrained solver is never built; without, it is built once at
//! construction.
//!
//! The reference may change while the tracker runs: [`LtvTracker::replace_reference`]
//! swaps the nodes from some node on (only the stages of the window that use a new node are
//! prepared again: stage `j` uses nodes `j` and `j + 1`), [`LtvTracker::push_reference`]
//! appends one sample; step `k` needs nodes `0 … k + N`, else
//! [`TrackError::ReferenceTooShort`]. Streamed, or replaced before the horizon reaches the
//! new part, the moves are those of a tracker built from the start on the reference that
//! results; replaced inside the horizon, from that step on those of a tracker on the new
//! reference started there.
//!
//! The estimator between plant and controller ([`TrackerConfig::estimator`], [`estimator`]):
//! a Kalman filter on the same stages `(A_k, B_k, d_k)`, from measured positions or the
//! state, with an optional joint-torque disturbance `d̂` (random walk) for offset-free
//! tracking: the controller then solves in the model's input `w = δu + d̂` from `δx̂` and
//! applies `u = τ*_k + w − d̂`, the QP's box shifted so that it holds on `u`; a constant
//! unmodeled torque leaves no steady error. [`StepOutput::estimate`] says what it estimated.
//!
//! Joint friction the model knows ([`TrackerConfig::model_friction`], viscous `b` and
//! Coulomb `f_c` of each joint) stays out of the model's dynamics; each step adds the torque
//! that cancels it over the period,
//!
//! ```text
//! u = τ*_k + w − d̂ + c_k,   c_k = b v̄ + f_c tanh(v̄* / v_s),
//! v̄ = ½ (v*_k + δv̂_k + v*_{k+1} + δv_{k+1|k}),   δx_{k+1|k} = A_0 δx̂_k + B_0 w + d_0,   v̄* = ½ (v*_k + v*_{k+1})
//! ```
//!
//! (`v_s` = [`recede_robot::simulate::COULOMB_VELOCITY_SCALE`]; Coulomb friction on the
//! reference's velocity, whose sign flips where the reference reverses rather than with the
//! estimate's noise at rest). The estimator's time update takes `u − τ*_k − c_k`: in its
//! model compensation and friction cancel. The QP's box is shifted by `d̂ − c*_k` (`c*_k`
//! with `v̄*` for `v̄`), and the compensated torque is clamped to the effort.
//!
//! Offset-free tracking also estimates the rotor inertia (armature) `Ĵ` the model lacks
//! ([`armature`]: a fit of the measured motion's high-passed residual torque) and applies
//! it with the first stage's planned acceleration,
//!
//! ```text
//! u = τ*_k + w − d̂ + Ĵ ⊙ a_plan,   a_plan = (v*_{k+1} + δv_{k+1|k} − v*_k − δv̂_k) / Ts
//! ```
//!
//! the estimator's time update taking `u − Ĵ ⊙ a_plan` (not with a known input delay;
//! [`EstimatorConfig::armature`] turns it off).
//!
//! A one-period input delay the model knows ([`TrackerConfig::model_delay`]: the command of
//! step `k` drives period `k + 1`) is compensated by prediction. Step `k` moves its estimate
//! to the end of period `k`, which the command `u_{k−1}` of the last step drives,
//!
//! ```text
//! δx̂_{k+1|k} = A_k δx̂_k + B_k (u_{k−1} − τ*_k − c_k + d̂) + d_k
//! ```
//!
//! (the filter's time update with an estimator, the model's prediction without), and plans
//! node `k + 1` from it: the torque it returns is the one for period `k + 1`. The first step,
//! or one after a skipped step, sends `τ*_k + c*_k` (the plant holds it for two periods, which
//! no plan of one period assumes). Along the nominal, with feedback; step `k` then needs
//! nodes up to `k + N + 1`.
//!
//! Along the plan instead of the nominal ([`Linearization`]): every step, every stage `i` at
//! a point `(x̄_i, ū_i)`, the last plan shifted by one period (real-time iteration, one QP)
//! or the new plan again and again until it settles (SQP), as the first stage above:
//!
//! ```text
//! (A_i, B_i, Γ_i f) = ZOH of the linearization at (x̄_i, ū_i),  x̄_i = x*_{k+i} ⊕ δx̄_i, ū_i = τ*_{k+i} + w̄_i
//! d_i = (x̄_i ⊕ Γ_i f) ⊖ x*_{k+i+1} − A_i δx̄_i − B_i w̄_i
//! ```
//!
//! The QP keeps its variables, cost and bounds. [`LtvTracker::prepare`] does all of it
//! before the measurement; [`StepOutput::sqp_iterations`] counts the QPs of a step.
//!
//! The same stages along a whole nominal, outside the controller: [`linearize_trajectory`].
//!
//! Dependencies: recede-zoh, recede-mpc and recede-robot; the dynamics come in through
//! [`recede_robot::Dynamics`] (Pinocchio through `recede-pinocchio`, or the native models),
//! so this crate needs no Python.
//!
//! | symbol | meaning |
//! |---|---|
//! | `Ts`, `N` | control period, horizon (steps) |
//! | `Q = diag(w_q, w_v)`, `R = diag(w_τ)` | per-joint weights on position, velocity, torque deviation |
//! | `P` | terminal weight: `Q`, or the DARE solution of the first stage's `(A, B)` |
//! | `d_j` | discrete defect `Φ_Ts(x*_j, τ*_j) ⊖ x*_{j+1}` (zero when disabled) |
//! | `τ*_k` | `RNEA(q*_k, v*_k, a*_k)`, the nominal torque |
//! | `δx`, `δu` | deviations `x ⊖ x*`, `u − τ*` in the tangent space |
//! | `δx̂`, `d̂` | the estimator's deviation and joint-torque disturbance (N·m) |
//! | `w` | the model's input deviation, `δu + d̂` (`δu` without the estimator; `δu − c_k + d̂` with known friction) |
//! | `Ĵ`, `a_plan` | the estimated armature (kg·m²), the acceleration the first stage plans |
//! | `b`, `f_c`, `c_k` | joint friction the model knows, and the torque that compensates it in period `k` |
//! | `u_{k−1}`, `δx̂_{k+1|k}` | with the delay the model knows: the command that drives period `k`, and the deviation predicted at its end |
//! | `δx̄_i`, `w̄_i` | a stage's linearization point along the plan, as deviations |
pub use nalgebra;

pub mod armature;
mod config;
pub mod divergence;
mod error;
pub mod estimator;
pub mod limits;
mod plant;
pub mod prefetch;
mod stage;
mod summary;
mod tracker;
mod trajectory_linearization;

pub use armature::ArmatureEstimator;
pub use config::{
    default_limit_margin, ConstraintMode, Linearization, PlanDefect, Solver, Terminal,
    TrackWeights, TrackerConfig, DEFAULT_LIMIT_MARGIN, DEFAULT_POSITION_WEIGHT,
    DEFAULT_TORQUE_WEIGHT, DEFAULT_VELOCITY_WEIGHT, MAX_HORIZON, MAX_WEIGHT,
    OFFSET_FREE_LIMIT_MARGIN, SQP_MAX_ITERATIONS, SQP_TOLERANCE,
};
pub use divergence::{Divergence, DivergenceBounds};
pub use error::TrackError;
pub use estimator::{EstimatorConfig, Measurement};
pub use limits::{outcome_name, status_name, JointBounds, StepReport};
pub use plant::RobotPlant;
pub use recede_mpc::{QpFormulation, QpSolver};
pub use stage::StepTiming;
pub use summary::{
    armature_estimated, closed_loop_cost, summarize, EstimatorSummary, Percentiles, SoftViolation,
    StopReason, Stopped, TrackLog, TrackSummary, Violation,
};
pub use tracker::{Estimate, LtvTracker, Plan, StepOutput};
pub use trajectory_linearization::{linearize_trajectory, TrajectoryLinearization};
