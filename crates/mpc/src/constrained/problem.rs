//! What a constrained solve is given and returns: the bounds, the solver and its settings,
//! the status and the solution.

use nalgebra::DVector;

use crate::MpcError;

/// Bounds of one solve. Every list holds `N` entries (one per stage), one entry (the same
/// for every stage), or none (no bound). `±inf` entries are absent bounds.
///
/// `u_min[i]`/`u_max[i]` (length nu) bound `u_{k+i}`, `x_min[i]`/`x_max[i]` (length nx)
/// bound the predicted `x_{k+i+1}` (soft), `du_max` (length nu, `≥ 0`) bounds
/// `|u_{k+i} − u_{k+i−1}|`, with `u_{k−1} = u_prev` when given (else from `i = 1` on).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ConstraintSet {
    pub u_min: Vec<DVector<f64>>,
    pub u_max: Vec<DVector<f64>>,
    pub x_min: Vec<DVector<f64>>,
    pub x_max: Vec<DVector<f64>>,
    pub du_max: Option<DVector<f64>>,
    pub u_prev: Option<DVector<f64>>,
}

impl ConstraintSet {
    /// No constraints (the QP then reproduces [`CondensedMpc`](crate::CondensedMpc)).
    pub fn none() -> Self {
        Self::default()
    }

    /// The same input box at every stage.
    pub fn with_input_box(mut self, u_min: DVector<f64>, u_max: DVector<f64>) -> Self {
        self.u_min = vec![u_min];
        self.u_max = vec![u_max];
        self
    }

    /// The same (soft) state box at every stage.
    pub fn with_state_box(mut self, x_min: DVector<f64>, x_max: DVector<f64>) -> Self {
        self.x_min = vec![x_min];
        self.x_max = vec![x_max];
        self
    }

    /// Rate limit `|u_{k+i} − u_{k+i−1}| ≤ du_max`, with the previously applied input.
    pub fn with_rate_limit(mut self, du_max: DVector<f64>, u_prev: Option<DVector<f64>>) -> Self {
        self.du_max = Some(du_max);
        self.u_prev = u_prev;
        self
    }
}

/// Which algorithm solves the QP (the same minimizer either way; see the module docs).
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum QpSolver {
    /// recede's primal-dual interior point on the stages, one Riccati recursion per Newton
    /// step (O(N) per iteration). Rate limits couple consecutive inputs, which the recursion
    /// does not cover: such a solve, and one without a usable point within its iterations,
    /// goes to Clarabel in the sparse form.
    InteriorPoint,
    /// Clarabel on the QP posed as [`QpSettings::formulation`] says.
    #[default]
    Clarabel,
}

/// How the QP is posed for Clarabel (the same minimizer either way; see the module docs).
/// The interior point works on the stages whatever this says.
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum QpFormulation {
    /// Decision `[U; s]`, dense `H` (the lesson's condensed form).
    #[default]
    Condensed,
    /// Decision `[U; X; s]` with the dynamics as equality rows.
    Sparse,
}

/// Solver settings.
#[derive(Debug, Clone, PartialEq)]
pub struct QpSettings {
    /// Clarabel (default) or the interior point.
    pub solver: QpSolver,
    /// Condensed (default) or sparse QP for Clarabel; the interior point hands its solves
    /// over in the sparse form whatever this says.
    pub formulation: QpFormulation,
    /// Interior-point iteration cap (≥ 1); hitting it gives [`QpStatus::MaxIterations`].
    pub max_iter: u32,
    /// Wall-clock limit of one Clarabel solve in seconds (`> 0`, `inf` = none).
    pub time_limit: f64,
    /// `ρ₁ ≥ 0`, the exact-penalty weight; `None` = `10⁴ · max(diag Q, diag P)`.
    pub slack_linear_weight: Option<f64>,
    /// `ρ₂ ≥ 0`; `None` = `max(diag Q, diag P)`.
    pub slack_quadratic_weight: Option<f64>,
    /// Absolute duality-gap tolerance of Clarabel and of the interior point (default 1e-9,
    /// tighter than Clarabel's 1e-8: in the sparse form a dynamics residual reaches `U`
    /// amplified by `B⁻¹ ~ Ts⁻²`; the last interior-point iterations converge fast, so it
    /// costs ≤ 1 iteration here).
    pub tol_gap_abs: f64,
    /// Relative duality-gap tolerance.
    pub tol_gap_rel: f64,
    /// Feasibility tolerance.
    pub tol_feas: f64,
    /// Clarabel's Ruiz equilibration (computed when the solver is built; Clarabel only).
    pub equilibrate: bool,
    /// Iterative refinement of every KKT solve (Clarabel only). Off by default: it costs up to half the
    /// solve time here and the Newton steps converge without it (see the tests).
    pub iterative_refinement: bool,
    /// Print Clarabel's iteration log to stdout (Clarabel only).
    pub verbose: bool,
    /// [`QpSolver::InteriorPoint`]: start from the previous plan shifted by one stage (its
    /// last input repeated) instead of `U = 0`. Clarabel takes no initial point.
    pub warm_start: bool,
}

impl Default for QpSettings {
    fn default() -> Self {
        Self {
            solver: QpSolver::Clarabel,
            formulation: QpFormulation::Condensed,
            max_iter: 100,
            time_limit: f64::INFINITY,
            slack_linear_weight: None,
            slack_quadratic_weight: None,
            tol_gap_abs: 1e-9,
            tol_gap_rel: 1e-9,
            tol_feas: 1e-9,
            equilibrate: true,
            iterative_refinement: false,
            verbose: false,
            warm_start: true,
        }
    }
}

impl QpSettings {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), MpcError> {
        let bad = |what, value: f64, hint| MpcError::InvalidSetting { what, value, hint };
        if self.max_iter == 0 {
            return Err(bad("max_iter", 0.0, "use at least 1 iteration"));
        }
        if self.time_limit.is_nan() || self.time_limit <= 0.0 {
            return Err(bad(
                "time_limit",
                self.time_limit,
                "use a positive number of seconds (inf for none)",
            ));
        }
        for (what, w) in [
            ("slack_linear_weight", self.slack_linear_weight),
            ("slack_quadratic_weight", self.slack_quadratic_weight),
        ] {
            if let Some(w) = w {
                if !w.is_finite() || w < 0.0 {
                    return Err(bad(what, w, "use a finite weight >= 0 (None = automatic)"));
                }
            }
        }
        for (what, t) in [
            ("tol_gap_abs", self.tol_gap_abs),
            ("tol_gap_rel", self.tol_gap_rel),
            ("tol_feas", self.tol_feas),
        ] {
            if !t.is_finite() || t <= 0.0 {
                return Err(bad(what, t, "use a finite tolerance > 0 (default 1e-9)"));
            }
        }
        Ok(())
    }

    /// The form the model is kept in and Clarabel is given: the interior point works on the
    /// stages, so it takes the sparse one.
    pub(super) fn clarabel_form(&self) -> QpFormulation {
        match self.solver {
            QpSolver::InteriorPoint => QpFormulation::Sparse,
            QpSolver::Clarabel => self.formulation,
        }
    }
}

/// Outcome of one QP solve (see the module docs for what each means for `u`).
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpStatus {
    Solved,
    AlmostSolved,
    MaxIterations,
    TimeLimit,
    Infeasible,
    NumericalError,
}

impl QpStatus {
    /// `Solved` or `AlmostSolved`: the plan may be applied.
    pub fn is_usable(&self) -> bool {
        matches!(self, QpStatus::Solved | QpStatus::AlmostSolved)
    }
}

/// A predicted state entry: component `component` of `x_{k+stage+1}`, i.e. the entry
/// bounded by `x_min[stage][component]`/`x_max[stage][component]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StateIndex {
    pub stage: usize,
    pub component: usize,
}

/// Result of [`ConstrainedMpc::solve`](super::ConstrainedMpc::solve).
#[derive(Debug, Clone, PartialEq)]
pub struct QpSolution {
    pub status: QpStatus,
    /// `U = [u_k; …; u_{k+N−1}]` (N·nu); apply only if `status.is_usable()`.
    pub u: DVector<f64>,
    /// `X = [x_{k+1}; …; x_{k+N}]`, the model's prediction for the returned `U` (N·nx).
    pub predicted: DVector<f64>,
    /// State-box slacks, entry `i·nx + j` for `[x_{k+i+1}]_j` (0 where unbounded).
    pub slack: DVector<f64>,
    /// `max s` (0 without state bounds).
    pub slack_max: f64,
    /// Where `max s` is attained (None without state bounds).
    pub slack_argmax: Option<StateIndex>,
    /// Input, rate and state rows with dual > primal slack (binding at the solution).
    pub active_constraints: usize,
    /// Iterations: Clarabel's, or the Riccati solver's LQ solves and interior-point
    /// iterations together (1 where no limit is active, 1 + the active-set solves where
    /// only input bounds are; a step handed to Clarabel counts both solvers').
    pub iterations: u32,
    /// Whether Clarabel computed this solution: always with [`QpSolver::Clarabel`]; with
    /// [`QpSolver::InteriorPoint`] when a rate limit is set or the interior point stopped
    /// short of the full-accuracy tolerances within its iterations (then `iterations` count
    /// both).
    pub by_clarabel: bool,
    /// Wall-clock time of the whole call (data update + solve) in seconds.
    pub solve_time: f64,
    /// `(X − R_k)ᵀQ_bar(X − R_k) + UᵀR_barU + ρ₁1ᵀs + ρ₂sᵀs` at the returned point, i.e.
    /// `V_N − (x_k − r_k)ᵀQ(x_k − r_k)` when no constraint is active.
    pub objective: f64,
}

impl QpSolution {
    /// A solution of `horizon` stages of `nx` states and `nu` inputs to solve into
    /// ([`ConstrainedMpc::solve_into`](super::ConstrainedMpc::solve_into)): status
    /// `NumericalError`, zeros.
    pub fn sized(horizon: usize, nx: usize, nu: usize) -> Self {
        Self {
            status: QpStatus::NumericalError,
            u: DVector::zeros(horizon * nu),
            predicted: DVector::zeros(horizon * nx),
            slack: DVector::zeros(horizon * nx),
            slack_max: 0.0,
            slack_argmax: None,
            active_constraints: 0,
            iterations: 0,
            by_clarabel: false,
            solve_time: 0.0,
            objective: f64::NAN,
        }
    }

    /// State entries whose slack exceeds `tol` (the soft box is violated there).
    pub fn softened(&self, nx: usize, tol: f64) -> Vec<StateIndex> {
        if nx == 0 {
            return Vec::new();
        }
        self.slack
            .iter()
            .enumerate()
            .filter(|(_, s)| **s > tol)
            .map(|(r, _)| StateIndex {
                stage: r / nx,
                component: r % nx,
            })
            .collect()
    }
}
