//! Constrained MPC: the lesson's condensed problem with input, input-rate and (soft) state
//! limits, solved as a QP by Clarabel or by recede's own Riccati interior point.
//!
//! With constraints the minimization of `J_N` is no longer one linear solve but a convex
//! quadratic program. The problem is the generic affine LTV one; deviation variables
//! (`δx = x − x*`, `δu = u − τ*`) are the caller's business: the bounds are per stage, so
//! a torque box `τ_min ≤ τ*_i + δu_i ≤ τ_max` is passed as `u_min_i = τ_min − τ*_i`,
//! `u_max_i = τ_max − τ*_i`.
//!
//! [`QpSettings::solver`] picks the algorithm ([`QpSolver`]): Clarabel on the QP posed as
//! [`QpSettings::formulation`] says ([`QpFormulation`]), or recede's interior point, which
//! always works on the stages of the sparse form.
//!
//! ## QP (condensed, the default)
//!
//! ```text
//! decision    z = [U; s],  U = [u_k; …; u_{k+N−1}] ∈ R^{N·nu},  s ∈ R^{n_s}
//! prediction  X = A_bar x_k + B_bar U + d_bar = x_free + B_bar U
//! minimize    J(U, s) = UᵀHU + 2gᵀU + ρ₁·1ᵀs + ρ₂·sᵀs
//!             g = F x_k + B_barᵀ Q_bar (d_bar − R_k)
//! subject to  u_min_i ≤ u_i ≤ u_max_i                       i = 0 … N−1         (hard)
//!             −Δ ≤ u_i − u_{i−1} ≤ Δ,  u_{−1} = u_prev       i = 0 … N−1         (hard)
//!             x_min_i − s_{i,j} ≤ [x_{k+i+1}]_j ≤ x_max_i + s_{i,j}                (soft)
//!             s ≥ 0
//! ```
//! `UᵀHU + 2gᵀU` is `(X − R_k)ᵀQ_bar(X − R_k) + UᵀR_barU` minus a term that does not depend
//! on `U`, so without active constraints `U` is exactly [`CondensedMpc`]'s
//! `U* = −H⁻¹g`. Clarabel solves `min ½zᵀPz + qᵀz` s.t. `Az + σ = b`, `σ ∈ K` with
//! `P = diag(2H, 2ρ₂I)` and `q = [2g; ρ₁1]`, `K` the nonnegative orthant; only finite
//! bounds become rows of `A`. The rate rows at `i = 0` exist only when `u_prev` is given.
//!
//! ## QP (sparse, [`QpFormulation::Sparse`])
//!
//! The same problem with the predicted states kept as variables, `z = [U; X; s]`:
//! ```text
//! minimize    Σ_i (x_{k+i+1} − r_{k+i+1})ᵀ W_i (x_{k+i+1} − r_{k+i+1}) + Σ_i u_iᵀRu_i + ρ₁·1ᵀs + ρ₂·sᵀs
//! subject to  x_{k+i+1} = A_{k+i} x_{k+i} + B_{k+i} u_i + d_{k+i}      (zero cone)
//!             the same input, rate and soft state rows (state rows act on X directly)
//! ```
//! (`W_i = Q`, `W_{N−1} = P`). Eliminating `X` gives the condensed QP, so both have the
//! same minimizer. `P` is block diagonal and `A` block banded, which Clarabel's sparse
//! LDLᵀ factors in O(N·(nx + nu)³) instead of the dense `H` block's O((N·nu)³), and it
//! needs no `H`, `F`: at Panda size (nx = 14, nu = 7, N = 20, torque box active) it solves
//! about three times faster. The condensed form stays the default: it is the lesson's
//! form and can take a ready [`CondensedMpc`] ([`ConstrainedMpc::update_from_condensed`]).
//!
//! ## The sparse QP by Riccati recursion ([`QpSolver::InteriorPoint`])
//!
//! Three stages, each exact where it applies, each step of each one a Riccati recursion:
//!
//! 1. **The unconstrained minimizer.** [`crate::RiccatiMpc`] on the same stages and weights,
//!    then a forward pass for `X`. If `U` and `X` meet every bound, `(U, s = 0)` with every
//!    multiplier 0 and the multiplier of `s ≥ 0` at `ρ₁` satisfies the KKT conditions: it is
//!    the solution (`iterations` = 1), at the cost of the unconstrained step.
//! 2. **An active set on the input box** (the primal-dual active-set method, Hintermüller,
//!    Ito and Kunisch's semismooth Newton method for box constraints), when only input bounds
//!    are violated. From the last solve's set shifted by one stage, its first stage's inputs
//!    kept held (or the inputs the unconstrained `U` puts outside the box), each iteration
//!    solves the LQ problem with the
//!    inputs of the set `𝒜` held at their bounds and updates it:
//!    ```text
//!    λ_j = ∓(∇_{u_j} J + B_iᵀ ν_{i+1})_j        (upper/lower bound; ν the costates)
//!    j ∈ 𝒜 leaves where λ_j < 0;   j ∉ 𝒜 enters where u_j leaves [u_min_j, u_max_j]
//!    ```
//!    A held input gets a diagonal weight `ω = 10¹² (1 + ‖2R‖ + N ‖2P‖ ‖B‖²)` in `S`
//!    (its step is `~10⁻¹²` of a free one's) and is then set to its bound exactly. An
//!    unchanged set meets the KKT conditions of the QP with every state row inactive; it is
//!    the solution if `X` meets the state boxes. Otherwise (a state bound active, or no fixed
//!    point within 12 iterations: the method can cycle where `H` is far from an M-matrix) the
//!    interior point takes over. After a solve that held a state bound the next goes
//!    straight to it, and after one that held an input bound the next starts here. The
//!    recursion of an iteration after the first restarts at the last stage `i` whose held
//!    inputs changed, from the stored `P_{i+1}`: the stages after it are the same, so are
//!    their factors (bit for bit), and a change near the start of the horizon costs a few
//!    stages instead of N.
//! 3. **The interior point**, below.
//!
//! `iterations` counts the recursions of all three. The interior point solves the same
//! sparse problem without Clarabel by a primal-dual interior point
//! (Mehrotra predictor-corrector) that keeps the dynamics exact and eliminates the barrier
//! terms into the stage weights, so that every Newton step is one Riccati recursion,
//! O(N (nx³ + nx² nu + nu³)), instead of a sparse LDLᵀ of the whole KKT matrix. Every
//! inequality row `c_j(z) ≤ 0` (`z = (U, X, s)`, `a_j = ∇c_j`) gets a slack `t_j > 0` and a
//! multiplier `λ_j > 0`; the Newton step for `c + t = 0`, `t_jλ_j = σμ` and stationarity is
//!
//! ```text
//! min_Δz  ½Δzᵀ(∇²J + Σ_j (λ_j/t_j) a_j a_jᵀ)Δz + g̃ᵀΔz   s.t.  Δx_{i+1} = A_iΔx_i + B_iΔu_i,  Δx_0 = 0
//! g̃ = ∇J + Σ_j a_j (λ_j + (λ_j r_p,j − r_c,j)/t_j),   r_p = c + t,   r_c = tλ − σμ
//! ```
//!
//! The input rows add `D_u = λ/t` to the diagonal of `2R`; a state entry and its slack form a
//! 2 × 2 block that reduces to a diagonal `D_x` on the state (`Δs` is eliminated). The step
//! is then the LQ problem of [`crate::RiccatiMpc`] with `W_i → 2W_i + D_x,i` (`W_i = Q`, `P`
//! at the last stage) and `R → 2R + D_u,i` per stage, solved by its backward recursion (Joseph form for `P_i`) and forward pass; one
//! factorization serves the predictor (`σ = 0`) and the corrector (`σ = (μ_aff/μ)³`,
//! `r_c += Δt_aff Δλ_aff`). `μ = tᵀλ/m` over the `m` rows. The full derivation, the start and
//! the stopping tests are in the source (`constrained/ipm.rs`). Rate limits couple
//! consecutive inputs, outside the recursion's stage structure: a solve with a finite rate
//! limit goes to Clarabel (sparse form). `cargo bench -p recede-mpc --bench mpc -- constrained`
//! (nx = 14, nu = 7, N = 20, arm-like stages, saturated torque box and soft state boxes)
//! compares it with Clarabel on the same QP; the figures go to `docs/benchmarks.md`.
//! Its tolerances are comparable to Clarabel's (the same `tol_*` settings on its own
//! residuals, see `ipm.rs`); on random problems with active input and state bounds the two
//! agree to 1e-7 in the objective, the interior point's being the lower where they differ
//! (Clarabel meets its rows to ~3e-9 only) (`tests/constrained.rs`). When roundoff stalls
//! the last digits (a bound nearly active, barrier weights ~1e12), the best iterate that
//! meets Clarabel's reduced tolerances (gap 5e-5, feasibility 1e-4) is returned as
//! `AlmostSolved`. A solve without a usable point after 25 iterations (or after a numerical
//! failure) is handed to Clarabel in the time that is left; [`QpSolution::by_clarabel`]
//! says so and `iterations` counts both.
//!
//! **Slacks.** One slack `s_{i,j}` per predicted state entry `[x_{k+i+1}]_j` that has a
//! finite bound (lower, upper or both), shared by its two sides (they cannot both be
//! violated when `x_min ≤ x_max`). Per-entry slacks say *where* the box is violated
//! ([`QpSolution::slack`], [`QpSolution::slack_argmax`]).
//!
//! **Exact penalty.** Let `U°` solve the hard-constrained problem (all `s = 0`) with
//! multipliers `λ°_{i,j} ≥ 0` on the state rows. The soft problem's stationarity in
//! `s_{i,j}` reads `ρ₁ + 2ρ₂ s_{i,j} − λ_{i,j} − ν_{i,j} = 0` with `ν ≥ 0` the multiplier of
//! `s ≥ 0`. At `(U°, s = 0)` with `λ = λ°` it holds with `ν = ρ₁ − λ° ≥ 0` iff
//! `ρ₁ ≥ ‖λ°‖_∞`; the soft problem is strictly convex (`H ≻ 0`, `ρ₂ > 0`), so then
//! `(U°, 0)` is its unique solution: whenever the state box can be met, the slacks are
//! zero and the soft problem is the hard one. The quadratic term alone cannot do this
//! (its gradient vanishes at `s = 0`); it only keeps the slack block strictly convex.
//! `λ°` is a cost per unit of state, of the order of `2·Q·(distance to the reference)`
//! summed over the stages it influences; the default `ρ₁ = 10⁴ · max(diag Q, diag P)`
//! covers that for distances up to thousands of state units. Raise it
//! ([`QpSettings::slack_linear_weight`]) if slacks appear while the box is reachable.
//!
//! **Feasibility.** Any `U` in the input box is feasible with `s` large enough, so the QP is
//! always feasible when the hard rows are: the input box always is (`u_min ≤ u_max` is
//! checked), rate limits can conflict with it only at `i = 0` (`u_prev` farther than `Δ`
//! from the box), which Clarabel reports as [`QpStatus::Infeasible`].
//!
//! ## Status semantics (outcome vs error)
//!
//! [`ConstrainedMpc::solve`] returns `Err` only for bad input: wrong sizes, NaN in the state,
//! reference or bounds, `u_min > u_max`, negative rate limits, no model. A solve that does
//! not converge is an outcome, `Ok(QpSolution { status, .. })`:
//!
//! | status | meaning | `u` |
//! |---|---|---|
//! | `Solved` | full-accuracy tolerances met | the optimum, projected onto the input box |
//! | `AlmostSolved` | reduced-accuracy tolerances met (Clarabel's, or the interior point's best iterate) | usable, projected onto the input box |
//! | `MaxIterations`, `TimeLimit` | stopped by `max_iter` / `time_limit` | last iterate, do not apply |
//! | `Infeasible` | the hard rows (box + rate) conflict | certificate, do not apply |
//! | `NumericalError` | solver failure, lack of progress, NaN/inf in the result, or a panic inside the solver (caught) | do not apply |
//!
//! [`Fallback`] turns any status into a finite input within the box (shifted last plan,
//! then clamped LQR). The projection onto the input box moves `u` by at most the solver's
//! feasibility tolerance and makes the torque limits hold exactly.
//!
//! **Warm start.** [`QpSolver::InteriorPoint`] starts from the previous usable plan shifted by
//! one stage (its last input repeated; [`QpSettings::warm_start`], on by default), the
//! states simulated from it, and the active-set method from the previous active set. An interior point gains little from a primal guess (its
//! multipliers must still start away from the boundary): at Panda size the median iteration
//! count is the same with and without it. Clarabel 0.11 always starts from its own initial
//! point (it has no API for a primal/dual initial guess). The shifted plan is also what
//! [`Fallback`] applies when a solve fails.
//!
//! **Reuse.** The sparsity of `P` and `A` depends only on the formulation and on which
//! bounds are finite. It is built once per such pattern (symbolic factorization and
//! equilibration included); later solves only overwrite values with Clarabel's
//! `update_P`/`update_A` (after a model update) and `update_q`/`update_b` (every solve).
//! A change of pattern or settings rebuilds the solver.
//!
//! ## Notation
//!
//! | symbol | code | size |
//! |---|---|---|
//! | `u_min_i`, `u_max_i` | [`ConstraintSet`] `u_min[i]`, `u_max[i]` | nu, bounds `u_{k+i}` |
//! | `x_min_i`, `x_max_i` | `x_min[i]`, `x_max[i]` | nx, bounds `x_{k+i+1}` |
//! | `Δ`, `u_prev` | `du_max`, `u_prev` | nu, `u_prev` = input applied at `k−1` |
//! | `s`, `s_{i,j}` | [`QpSolution::slack`] (entry `i·nx + j`) | N·nx, 0 where unbounded |
//! | `ρ₁`, `ρ₂` | [`QpSettings`] `slack_linear_weight`, `slack_quadratic_weight` | scalars ≥ 0 |
//! | `x_free` | `A_bar x_k + d_bar` | N·nx |
//! | `g` | linear term `F x_k + B_barᵀ Q_bar (d_bar − R_k)` | N·nu |
//! | `X` | [`QpSolution::predicted`] | N·nx, `x_{k+1} … x_{k+N}` |
//! | `t_j`, `λ_j` | interior point: slack and multiplier of inequality row `j` | one per finite bound (+ `s ≥ 0`) |
//! | `μ`, `σ` | complementarity `tᵀλ/m`, centring parameter | scalars |
//! | `D_u,i`, `D_x,i` | barrier diagonals added to `2R`, `2W_i` at stage `i` | nu, nx |
//! | `𝒜`, `ω` | active-set method: the held inputs, the weight that holds them | ⊂ inputs, scalar |
//! | `ν_i` | costate of `x_i`: `ν_N = ∇_{x_N}J`, `ν_i = ∇_{x_i}J + A_iᵀν_{i+1}` | nx |

mod bounds;
mod clarabel;
mod fallback;
mod handover;
mod ipm;
mod layout;
mod problem;
mod solution;

pub use fallback::{Fallback, StepOutcome};
pub use problem::{
    ConstraintSet, QpFormulation, QpSettings, QpSolution, QpSolver, QpStatus, StateIndex,
};

use std::time::Instant;

use nalgebra::{DMatrix, DVector};

use self::clarabel::ClarabelBackend;
use crate::condensed::check_weights;
use crate::limits::{check_horizon, condensed_bytes, sum, Bytes};
use crate::linalg::{check_finite_v, check_len, shape};
use crate::prediction::check_window;
use crate::{CondensedMpc, MpcError, Stage, Weights};
use handover::InteriorPointBackend;
use layout::Pattern;
use solution::Scratch;

/// Constrained MPC over a fixed `(nx, nu, N)`: the model is set by [`Self::update`] /
/// [`Self::update_from_condensed`], the bounds are given per solve.
///
/// Clarabel's data (sparsity, symbolic factorization, equilibration) is kept between solves
/// and only its values are overwritten while the bound pattern stays the same.
pub struct ConstrainedMpc {
    nx: usize,
    nu: usize,
    horizon: usize,
    weights: Weights,
    settings: QpSettings,
    rho1: f64,
    rho2: f64,
    /// Builds `H`, `F`, `A_bar`, `B_bar`, `d_bar` for [`Self::update`] (condensed form).
    condensed: Option<CondensedMpc>,
    has_model: bool,
    model_dirty: bool,
    /// Condensed form: the prediction and cost matrices (0×0 in the sparse form).
    h: DMatrix<f64>,
    f: DMatrix<f64>,
    a_bar: DMatrix<f64>,
    b_bar: DMatrix<f64>,
    d_bar: DVector<f64>,
    /// Sparse form: the stages (empty in the condensed form).
    stages: Vec<Stage>,
    // Per-solve scratch.
    g: DVector<f64>,
    x_free: DVector<f64>,
    e: DVector<f64>,
    /// `Q_bar (d_bar − R_k)`.
    qe: DVector<f64>,
    /// Sparse form: `A_0 x_k`.
    a0x: DVector<f64>,
    /// Which bounds of the last checked [`ConstraintSet`] are finite.
    pattern: Pattern,
    clarabel: ClarabelBackend,
    interior: InteriorPointBackend,
    /// The last usable plan `U` (for the warm start).
    last_plan: Option<DVector<f64>>,
    /// Stage vectors of the prediction and the objective of a solution.
    scratch: Scratch,
}

impl std::fmt::Debug for ConstrainedMpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ConstrainedMpc")
            .field("nx", &self.nx)
            .field("nu", &self.nu)
            .field("horizon", &self.horizon)
            .field("settings", &self.settings)
            .field("rho1", &self.rho1)
            .field("rho2", &self.rho2)
            .field("has_model", &self.has_model)
            .field("qp_size", &self.qp_size())
            .finish_non_exhaustive()
    }
}

impl Clone for ConstrainedMpc {
    /// Clones the model and data; the clone builds its own solver on its first solve.
    fn clone(&self) -> Self {
        Self {
            nx: self.nx,
            nu: self.nu,
            horizon: self.horizon,
            weights: self.weights.clone(),
            settings: self.settings.clone(),
            rho1: self.rho1,
            rho2: self.rho2,
            condensed: self.condensed.clone(),
            has_model: self.has_model,
            model_dirty: true,
            h: self.h.clone(),
            f: self.f.clone(),
            a_bar: self.a_bar.clone(),
            b_bar: self.b_bar.clone(),
            d_bar: self.d_bar.clone(),
            stages: self.stages.clone(),
            g: self.g.clone(),
            x_free: self.x_free.clone(),
            e: self.e.clone(),
            qe: self.qe.clone(),
            a0x: self.a0x.clone(),
            pattern: self.pattern.clone(),
            clarabel: ClarabelBackend::default(),
            interior: InteriorPointBackend::default(),
            last_plan: self.last_plan.clone(),
            scratch: self.scratch.clone(),
        }
    }
}

impl ConstrainedMpc {
    /// Problem over `horizon` steps of a model with `nx` states and `nu` inputs; set the
    /// model with [`Self::update`] (or [`Self::update_from_condensed`]) before solving.
    ///
    /// Errors: an empty dimension, `horizon` 0 or above [`MAX_HORIZON`](crate::MAX_HORIZON),
    /// weights of other sizes, invalid settings, and [`MpcError::TooMuchMemory`] when the
    /// buffers of the chosen form exceed [`MAX_WORKSPACE_BYTES`](crate::MAX_WORKSPACE_BYTES)
    /// (the condensed form holds `H` and `B_bar` twice and Clarabel's `P`, about
    /// `(N·nx)² + 6·(N·nu)² + 3·N²·nx·nu` numbers; the sparse form and the interior point
    /// grow as `O(N)`), all before anything is allocated.
    pub fn new(
        nx: usize,
        nu: usize,
        horizon: usize,
        weights: &Weights,
        settings: QpSettings,
    ) -> Result<Self, MpcError> {
        if nx == 0 {
            return Err(MpcError::EmptyDimension { what: "nx" });
        }
        if nu == 0 {
            return Err(MpcError::EmptyDimension { what: "nu" });
        }
        check_horizon(horizon)?;
        check_weights(weights, nx, nu)?;
        settings.validate()?;
        check_memory(&settings, nx, nu, horizon)?;
        let (rho1, rho2) = Self::slack_weights_for(weights, &settings);
        let (n_u, n_x) = (horizon * nu, horizon * nx);
        let mut pattern = Pattern::default();
        pattern.resize(nx, nu, horizon);
        let mut qp = Self {
            nx,
            nu,
            horizon,
            weights: weights.clone(),
            settings,
            rho1,
            rho2,
            condensed: None,
            has_model: false,
            model_dirty: true,
            h: DMatrix::zeros(0, 0),
            f: DMatrix::zeros(0, 0),
            a_bar: DMatrix::zeros(0, 0),
            b_bar: DMatrix::zeros(0, 0),
            d_bar: DVector::zeros(0),
            stages: Vec::new(),
            g: DVector::zeros(n_u),
            x_free: DVector::zeros(n_x),
            e: DVector::zeros(n_x),
            qe: DVector::zeros(n_x),
            a0x: DVector::zeros(nx),
            pattern,
            clarabel: ClarabelBackend::default(),
            interior: InteriorPointBackend::default(),
            last_plan: None,
            scratch: Scratch::new(nx, nu),
        };
        qp.allocate_model();
        Ok(qp)
    }

    /// Sizes the model storage for the formulation and forgets the model.
    fn allocate_model(&mut self) {
        let (nx, nu, n) = (self.nx, self.nu, self.horizon);
        let (n_u, n_x) = (n * nu, n * nx);
        let condensed = self.settings.clarabel_form() == QpFormulation::Condensed;
        let dims = |r: usize, c: usize| if condensed { (r, c) } else { (0, 0) };
        let (r, c) = dims(n_u, n_u);
        self.h = DMatrix::zeros(r, c);
        let (r, c) = dims(n_u, nx);
        self.f = DMatrix::zeros(r, c);
        let (r, c) = dims(n_x, nx);
        self.a_bar = DMatrix::zeros(r, c);
        let (r, c) = dims(n_x, n_u);
        self.b_bar = DMatrix::zeros(r, c);
        self.d_bar = DVector::zeros(dims(n_x, 1).0);
        self.stages.clear();
        self.condensed = None;
        self.has_model = false;
        self.model_dirty = true;
        self.clarabel.clear();
        self.interior.clear();
        self.last_plan = None;
    }

    /// LTI problem for `x_{k+1} = A x_k + B u_k`.
    pub fn lti(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        weights: &Weights,
        horizon: usize,
        settings: QpSettings,
    ) -> Result<Self, MpcError> {
        let stage = Stage::linear(a.clone(), b.clone())?;
        let mut qp = Self::new(stage.nx(), stage.nu(), horizon, weights, settings)?;
        if qp.settings.clarabel_form() == QpFormulation::Condensed {
            let mpc = CondensedMpc::lti(a, b, weights, horizon)?;
            qp.copy_model(&mpc);
            qp.condensed = Some(mpc);
        } else {
            qp.update(&vec![stage; horizon])?;
        }
        Ok(qp)
    }

    /// LTV problem; `stages[i]` models step `k+i → k+i+1`, the horizon is `stages.len()`.
    pub fn ltv(
        stages: &[Stage],
        weights: &Weights,
        settings: QpSettings,
    ) -> Result<Self, MpcError> {
        let first = stages.first().ok_or(MpcError::EmptyStages)?;
        let mut qp = Self::new(first.nx(), first.nu(), stages.len(), weights, settings)?;
        qp.update(stages)?;
        Ok(qp)
    }

    fn slack_weights_for(weights: &Weights, settings: &QpSettings) -> (f64, f64) {
        let scale = weights
            .q
            .diagonal()
            .iter()
            .chain(weights.p.diagonal().iter())
            .fold(0.0_f64, |a, v| a.max(*v));
        let scale = if scale > 0.0 { scale } else { 1.0 };
        (
            settings.slack_linear_weight.unwrap_or(1e4 * scale),
            settings.slack_quadratic_weight.unwrap_or(scale),
        )
    }

    /// New model for the next solve: `stages.len()` must be the horizon and every stage
    /// `(nx, nu)`. A window of the wrong length is rejected and leaves the model as it was;
    /// on any other error the model is cleared (solves fail with `ModelNotSet`) until a
    /// successful update.
    pub fn update(&mut self, stages: &[Stage]) -> Result<(), MpcError> {
        if stages.len() == self.horizon {
            self.has_model = false;
        }
        check_window(stages, self.horizon, self.nx, self.nu)?;
        if self.settings.clarabel_form() != QpFormulation::Condensed {
            if self.stages.len() == stages.len() {
                for (dst, src) in self.stages.iter_mut().zip(stages) {
                    dst.a.copy_from(&src.a);
                    dst.b.copy_from(&src.b);
                    dst.d.copy_from(&src.d);
                }
            } else {
                self.stages = stages.to_vec();
            }
            self.has_model = true;
            self.model_dirty = true;
            self.interior.riccati_current = false;
            return Ok(());
        }
        match self.condensed.as_mut() {
            // Reuses the condensed problem's buffers.
            Some(mpc) => mpc.update_ltv(stages)?,
            None => self.condensed = Some(CondensedMpc::ltv(stages, &self.weights)?),
        }
        if let Some(mpc) = self.condensed.take() {
            self.copy_model(&mpc);
            self.condensed = Some(mpc);
        }
        Ok(())
    }

    /// Condensed form: takes `H`, `F`, `A_bar`, `B_bar`, `d_bar` from a condensed problem of
    /// the same sizes built with the same weights (avoids building them twice).
    pub fn update_from_condensed(&mut self, mpc: &CondensedMpc) -> Result<(), MpcError> {
        if self.settings.clarabel_form() != QpFormulation::Condensed {
            return Err(MpcError::Unsupported {
                what: "update_from_condensed with the sparse formulation",
                hint: "pass the stages to update() instead",
            });
        }
        let (n_u, n_x) = (self.horizon * self.nu, self.horizon * self.nx);
        let pred = mpc.prediction();
        for (what, got, expected) in [
            ("condensed H", shape(mpc.h()), (n_u, n_u)),
            ("condensed F", shape(mpc.f()), (n_u, self.nx)),
            ("condensed A_bar", shape(&pred.a_bar), (n_x, self.nx)),
            ("condensed B_bar", shape(&pred.b_bar), (n_x, n_u)),
            ("condensed d_bar", (pred.d_bar.len(), 1), (n_x, 1)),
            ("condensed Q_bar", shape(mpc.q_bar()), (n_x, n_x)),
            ("condensed R_bar", shape(mpc.r_bar()), (n_u, n_u)),
        ] {
            if got != expected {
                return Err(MpcError::DimensionMismatch {
                    what,
                    expected,
                    got,
                });
            }
        }
        let (nx, nu) = (self.nx, self.nu);
        for i in 0..self.horizon {
            let w = if i + 1 == self.horizon {
                &self.weights.p
            } else {
                &self.weights.q
            };
            if mpc.q_bar().view((i * nx, i * nx), (nx, nx)) != *w {
                return Err(MpcError::WeightsMismatch {
                    what: if i + 1 == self.horizon { "P" } else { "Q" },
                });
            }
            if mpc.r_bar().view((i * nu, i * nu), (nu, nu)) != self.weights.r {
                return Err(MpcError::WeightsMismatch { what: "R" });
            }
        }
        self.copy_model(mpc);
        Ok(())
    }

    fn copy_model(&mut self, mpc: &CondensedMpc) {
        let pred = mpc.prediction();
        self.h.copy_from(mpc.h());
        self.f.copy_from(mpc.f());
        self.a_bar.copy_from(&pred.a_bar);
        self.b_bar.copy_from(&pred.b_bar);
        self.d_bar.copy_from(&pred.d_bar);
        self.has_model = true;
        self.model_dirty = true;
    }

    /// Replaces the settings; the solver is rebuilt on the next solve. Changing the solver
    /// or the formulation also clears the model (set it again with [`Self::update`]).
    /// Errors (invalid settings, a form whose buffers exceed the memory budget) leave the
    /// settings as they were.
    pub fn set_settings(&mut self, settings: QpSettings) -> Result<(), MpcError> {
        settings.validate()?;
        check_memory(&settings, self.nx, self.nu, self.horizon)?;
        let (rho1, rho2) = Self::slack_weights_for(&self.weights, &settings);
        let new_form = settings.solver != self.settings.solver
            || settings.clarabel_form() != self.settings.clarabel_form();
        self.settings = settings;
        self.rho1 = rho1;
        self.rho2 = rho2;
        self.clarabel.rebuild();
        // ρ₂ sits in P: refill it.
        self.model_dirty = true;
        if new_form {
            self.allocate_model();
        }
        Ok(())
    }

    /// The settings in use.
    pub fn settings(&self) -> &QpSettings {
        &self.settings
    }

    /// The effective slack weights `(ρ₁, ρ₂)` (defaults resolved).
    pub fn slack_weights(&self) -> (f64, f64) {
        (self.rho1, self.rho2)
    }

    /// The cost weights.
    pub fn weights(&self) -> &Weights {
        &self.weights
    }

    /// Horizon N.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// State dimension nx.
    pub fn nx(&self) -> usize {
        self.nx
    }

    /// Input dimension nu.
    pub fn nu(&self) -> usize {
        self.nu
    }

    /// `(rows, variables)` of the QP built for Clarabel by the last solve that used it
    /// (`None` before; the interior point builds no such matrix).
    pub fn qp_size(&self) -> Option<(usize, usize)> {
        self.clarabel.size()
    }

    /// Weight of predicted block `i`: `Q`, and `P` for the last.
    fn stage_weight(&self, i: usize) -> &DMatrix<f64> {
        if i + 1 == self.horizon {
            &self.weights.p
        } else {
            &self.weights.q
        }
    }

    /// Solves the QP at state `x` for the reference `r_{k+1} … r_{k+N}` (`None` = 0) and
    /// the bounds `constraints`. Non-convergence is an `Ok` outcome ([`QpStatus`]); `Err`
    /// means bad input.
    pub fn solve(
        &mut self,
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
        constraints: &ConstraintSet,
    ) -> Result<QpSolution, MpcError> {
        let mut out = QpSolution::sized(self.horizon, self.nx, self.nu);
        self.solve_into(x, reference, constraints, &mut out)?;
        Ok(out)
    }

    /// [`Self::solve`] into `out`, whose buffers are reused: with the Riccati solver
    /// ([`QpSolver::InteriorPoint`]) a solve allocates nothing once `out` has the sizes of
    /// [`QpSolution::sized`] and a first solve has sized the workspace (Clarabel's solves
    /// and a hand-over to Clarabel do).
    pub fn solve_into(
        &mut self,
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
        constraints: &ConstraintSet,
        out: &mut QpSolution,
    ) -> Result<(), MpcError> {
        let start = Instant::now();
        if !self.has_model {
            return Err(MpcError::ModelNotSet);
        }
        check_len("x", x, self.nx)?;
        check_finite_v("x", x)?;
        if let Some(reference) = reference {
            self.check_reference(reference)?;
        }
        self.check_constraints(constraints)?;
        match self.settings.solver {
            QpSolver::InteriorPoint => {
                self.solve_by_interior_point(x, reference, constraints, start, out)
            }
            QpSolver::Clarabel => {
                *out = self.solve_by_clarabel(x, reference, constraints, start, None)?;
                Ok(())
            }
        }
    }
}

/// The buffers a [`ConstrainedMpc`] of these sizes allocates in the form `settings` pick,
/// against the memory budget.
fn check_memory(
    settings: &QpSettings,
    nx: usize,
    nu: usize,
    horizon: usize,
) -> Result<(), MpcError> {
    let n = horizon;
    // Scratch: g, x_free, e, qe, the bound pattern, the last plan and the warm start.
    let scratch = Bytes::f64s(&[n, sum(&[nu, nu, nu, nx, nx, nx])]) + Bytes::f64s(&[n, nx, 2]);
    let (what, bytes, hint) = if settings.clarabel_form() == QpFormulation::Condensed {
        // H, F, A_bar, B_bar, d_bar copied from a CondensedMpc, which is kept; Clarabel's P
        // holds the upper triangle of 2H (value and row index, in recede's layout and in
        // Clarabel's copy).
        let copies = Bytes::f64s(&[n, nu, n, nu])
            + Bytes::f64s(&[n, nu, nx])
            + Bytes::f64s(&[n, nx, nx])
            + Bytes::f64s(&[n, nx, n, nu])
            + Bytes::f64s(&[n, nx]);
        let clarabel_p = Bytes::f64s(&[n, nu, n, nu]).times(2);
        (
            "the condensed constrained QP (H twice, Clarabel's P, B_bar twice, Q_bar)",
            condensed_bytes(nx, nu, n) + copies + clarabel_p,
            "use QpFormulation::Sparse or QpSolver::InteriorPoint (memory O(N)), or a \
             shorter horizon",
        )
    } else {
        // The stages, the interior point's per-stage factors and its row data (slack,
        // multiplier and six step vectors per inequality row, two rows per input and three
        // per state entry), and Clarabel's banded P and A (value and row index, twice).
        let stages = crate::riccati::stage_bytes(nx, nu).times(n);
        let factors = (Bytes::f64s(&[nx, nx])
            + Bytes::f64s(&[nx, nu]).times(3)
            + Bytes::f64s(&[nu, nu]).times(2)
            + Bytes::headers(6))
        .times(n);
        let rows = Bytes::f64s(&[n, sum(&[nu, nu, nx, nx, nx])]).times(10);
        let vectors = Bytes::f64s(&[n, sum(&[nu; 7])]) + Bytes::f64s(&[n, nx, 13]);
        let per_stage_nnz = Bytes::f64s(&[nx, nx])
            + Bytes::f64s(&[nu, nu])
            + Bytes::f64s(&[nx, sum(&[nx, nu, 1])])
            + Bytes::f64s(&[4, sum(&[nx, nu])]);
        let clarabel = per_stage_nnz.times(n).times(4);
        (
            "the sparse constrained QP (stages, interior-point rows, Clarabel's P and A)",
            stages + factors + rows + vectors + clarabel,
            "use a shorter horizon",
        )
    };
    (bytes + scratch).check(what, (nx, nu, horizon), hint)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The lesson's joint with the default settings (Clarabel, condensed).
    pub(super) fn lesson() -> ConstrainedMpc {
        let ts = 0.02;
        let a = DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.5 * ts * ts, ts]);
        let w = Weights::diagonal(&[10.0, 1.0], &[0.1], &[10.0, 1.0]).expect("valid");
        ConstrainedMpc::lti(&a, &b, &w, 20, QpSettings::default()).expect("valid")
    }

    /// The figures the docs of `MAX_WORKSPACE_BYTES` quote: at arm size the condensed form
    /// fits up to this horizon, the sparse form and the interior point beyond `MAX_HORIZON`.
    #[test]
    fn documented_memory_limits_at_arm_size() {
        let largest = |settings: &QpSettings| {
            let fits = |n: usize| check_memory(settings, 14, 7, n).is_ok();
            (1..=crate::MAX_HORIZON).take_while(|&n| fits(n)).last()
        };
        assert_eq!(largest(&QpSettings::default()), Some(826));
        let sparse = QpSettings {
            solver: QpSolver::InteriorPoint,
            ..QpSettings::default()
        };
        assert_eq!(largest(&sparse), Some(crate::MAX_HORIZON));
        assert!(matches!(
            check_memory(&sparse, 140, 70, crate::MAX_HORIZON),
            Err(MpcError::TooMuchMemory { .. })
        ));
    }

    #[test]
    fn default_slack_weights_follow_the_state_weight_scale() {
        let qp = lesson();
        assert_eq!(qp.slack_weights(), (1e5, 10.0));
        let mut qp = qp;
        let settings = QpSettings {
            slack_linear_weight: Some(3.0),
            ..QpSettings::default()
        };
        qp.set_settings(settings).expect("valid");
        assert_eq!(qp.slack_weights(), (3.0, 10.0));
    }
}
