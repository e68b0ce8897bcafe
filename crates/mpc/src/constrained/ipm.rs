//! Primal-dual interior point for the sparse QP of [`super`] whose Newton steps are one
//! Riccati recursion each ([`super::QpSolver::InteriorPoint`]), and the active-set method
//! on the input box that comes before it (after the caller's unconstrained solve; see
//! [`super`]).
//!
//! ## Problem (the sparse QP with input and soft state boxes)
//!
//! ```text
//! minimize    J = Σ_i (x_{i+1} − r_{i+1})ᵀ W_i (x_{i+1} − r_{i+1}) + u_iᵀR u_i + ρ₁·1ᵀs + ρ₂·sᵀs
//! subject to  x_{i+1} = A_i x_i + B_i u_i + d_i,   x_0 = x_k                       (kept exact)
//!             c(z) ≤ 0:   u − u_max,  u_min − u,  x − s − x_max,  x_min − x − s,  −s
//! ```
//! (`W_i = Q`, `W_{N−1} = P`, `z = (u, x, s)`, one row per finite bound).
//!
//! ## Method (Mehrotra predictor-corrector, infeasible start in the inequalities)
//!
//! Each inequality row `c_j(z) + t_j = 0` has a slack `t_j > 0` and a multiplier `λ_j > 0`.
//! The iterates always satisfy the dynamics (the first by simulation, every step by
//! construction), so a Newton step is the LQ problem
//!
//! ```text
//! min_Δ  ½ Δzᵀ(∇²J + Σ_j (λ_j/t_j) a_j a_jᵀ)Δz + g̃ᵀΔz   s.t.  Δx_{i+1} = A_iΔx_i + B_iΔu_i,  Δx_0 = 0
//! g̃ = ∇J + Σ_j a_j (λ_j + (λ_j r_p,j − r_c,j)/t_j),   r_p = c(z) + t,   r_c = tλ − σμ (+ corrector)
//! ```
//! with `a_j = ∇c_j`. The barrier terms of an input bound add to the diagonal of `2R`; a
//! state entry and its slack form a 2 × 2 block that is reduced to the state's diagonal
//! (`Δs` is eliminated per entry). What is left has the shape of the unconstrained problem,
//! so the Riccati recursion of [`crate::RiccatiMpc`] with stage-dependent diagonals solves it:
//!
//! ```text
//! P_N = 2P + D_x,N,   S_i = 2R + D_u,i + B_iᵀP_{i+1}B_i,   K_i = −S_i⁻¹B_iᵀP_{i+1}A_i
//! P_i = 2W_{i−1} + D_x,i + (A_i + B_iK_i)ᵀP_{i+1}(A_i + B_iK_i) + K_iᵀ(2R + D_u,i)K_i
//! p_N = ĝ_x,N,   k_i = −S_i⁻¹(g̃_u,i + B_iᵀp_{i+1}),   p_i = ĝ_x,i + A_iᵀp_{i+1} + K_iᵀ(g̃_u,i + B_iᵀp_{i+1})
//! Δu_i = K_iΔx_i + k_i,   Δx_{i+1} = A_iΔx_i + B_iΔu_i
//! ```
//! `P_i` is the Joseph form of `2W + D_x + A_iᵀP_{i+1}(A_i + B_iK_i)` (equal in exact
//! arithmetic): a sum of PSD terms, which stays PSD when a barrier weight is ~1e12 and the
//! short form subtracts nearly equal numbers. One factorization
//! (O(N(nx³ + nx²nu + nu³))) serves the predictor and the corrector (two O(N nx²) vector
//! passes). Steps keep `t, λ > 0` with the fraction to the boundary `max(0.99, 1 − μ)`.
//!
//! **Start.** `u` = the warm start (or 0), `x` simulated. If that point meets every bound:
//! `s = 0`, `t = τ`, `λ = 1/τ`, one affine step from there and `t ← max(τ, |t + Δt|)`,
//! `λ ← max(1/τ, |λ + Δλ|)` (Nocedal–Wright's heuristic with a scale per row), `z` kept;
//! `τ = 1` on the input and state rows and `1/max(ρ₁, 1)` on `s ≥ 0`, whose multiplier is
//! `ρ₁` wherever the state bound holds. If it violates a bound (a start outside a limit, or
//! a saturated box): `u` 1 % of the box width inside the box, `s` = violation + 1, every
//! `t = −c(z) > 0` and `λ = ρ₁/t`, a centred point whose inequality residuals are 0 and stay
//! 0. (From an infeasible start the linear penalty `ρ₁s` drives `s` far below 0 wherever the
//! barrier of `s ≥ 0` is weak, and the iterates wander off before they come back.)
//!
//! **Stop.** With the costates `ν_N = ∇_{x_N}L`, `ν_i = ∇_{x_i}L + A_iᵀν_{i+1}` the reduced
//! dual residual is `∇_{u_i}L + B_iᵀν_{i+1}` and `∇_s L`; solved when it is below
//! `tol_feas` relative to its largest term (objective gradient, multipliers, `ν`, `Bᵀν`;
//! `1 + ρ₁ + 2ρ₂‖s‖∞` for `∇_s L`), `‖r_p‖∞ ≤ tol_feas (1 + ‖bounds, z‖∞)` and
//! `tᵀλ ≤ tol_gap_abs + tol_gap_rel |J|`. The best iterate by distance to Clarabel's reduced
//! tolerances (`5·10⁻⁵`, `10⁻⁴`) is kept: when the last digits stall (the multipliers of
//! nearly active rows carry the roundoff of `Δλ = (…)/t` with `t → 0`), at the iteration cap
//! or on a numerical failure, it is returned as almost solved if it meets them.

use std::time::Instant;

use nalgebra::DMatrix;

use crate::riccati::{stage_gain, StageGain};
use crate::{Stage, Weights};
use recede_linalg::{self as dense, View, ViewMut};
use recede_linalg::{CholeskyScratch, NotPositiveDefinite};

/// Clarabel's reduced-accuracy tolerances (an "almost solved" at the iteration cap).
const REDUCED_TOL_GAP: f64 = 5e-5;
const REDUCED_TOL_FEAS: f64 = 1e-4;
/// A step shorter than this makes no progress: numerical trouble.
const MIN_STEP: f64 = 1e-10;
/// Iterations without a better point, once it is almost solved, before giving up.
const STALL_ITERATIONS: u32 = 3;
/// LQ solves of [`InteriorPoint::input_active_set`] before the interior point takes over
/// (a cold start with nearly every input held takes 5 … 9).
const ACTIVE_SET_ITERATIONS: u32 = 12;
/// `ω` of the held inputs, relative to a bound on `S`'s diagonal: their step is `~10⁻¹²`
/// of a free one's, below the roundoff of the free inputs it perturbs.
const ACTIVE_SET_WEIGHT: f64 = 1e12;
/// Relative tolerance of the active-set tests (bounds and multipliers' signs), so that
/// roundoff does not cycle the set.
const ACTIVE_SET_TOLERANCE: f64 = 1e-9;
/// `δ` of [`InteriorPoint::feasible_start`] (state units).
const FEASIBLE_START_SLACK: f64 = 1.0;

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum IpmStatus {
    Solved,
    AlmostSolved,
    MaxIterations,
    TimeLimit,
    NumericalError,
}

/// Tolerances and limits (the fields of [`super::QpSettings`] that apply).
#[derive(Debug, Clone, Copy)]
pub(crate) struct IpmSettings {
    pub max_iter: u32,
    /// Stop with `MaxIterations` at this iteration unless within the reduced tolerances.
    pub hand_over_at: u32,
    pub time_limit: f64,
    pub tol_gap_abs: f64,
    pub tol_gap_rel: f64,
    pub tol_feas: f64,
}

/// The bounds of one solve, flattened: `u_*[i·nu + j]`, `x_*[i·nx + j]` (for `x_{i+1}`),
/// `±inf` where absent.
pub(crate) struct Bounds<'a> {
    pub u_min: &'a [f64],
    pub u_max: &'a [f64],
    pub x_min: &'a [f64],
    pub x_max: &'a [f64],
}

/// The problem data of one solve.
pub(crate) struct Problem<'a> {
    pub stages: &'a [Stage],
    pub weights: &'a Weights,
    pub rho1: f64,
    pub rho2: f64,
    pub x0: &'a [f64],
    /// `r_{i+1}` at `[i·nx ..]` (N·nx), or `None` for 0.
    pub reference: Option<&'a [f64]>,
    pub bounds: Bounds<'a>,
}

/// Result of [`InteriorPoint::solve`]; the primal point is in [`InteriorPoint::u`] and
/// [`InteriorPoint::slack`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct IpmOutcome {
    pub status: IpmStatus,
    pub iterations: u32,
    /// Physical rows (input and state bounds) with `λ > t` at the returned point.
    pub active: usize,
}

/// The five inequality families; `sign_*` are the coefficients of `a_j` on `(u, x, s)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Family {
    InputUpper,
    InputLower,
    StateUpper,
    StateLower,
    SlackNonneg,
}

const FAMILIES: [Family; 5] = [
    Family::InputUpper,
    Family::InputLower,
    Family::StateUpper,
    Family::StateLower,
    Family::SlackNonneg,
];

impl Family {
    fn index(self) -> usize {
        self as usize
    }

    fn on_input(self) -> bool {
        matches!(self, Family::InputUpper | Family::InputLower)
    }

    /// Starting slack `τ` of the Nocedal–Wright start (the multiplier starts at `1/τ`, so
    /// every product `tλ` is 1). Where a state bound holds, the multiplier of `s ≥ 0` is `ρ₁`
    /// at the solution, so that row starts at `τ = 1/ρ₁`: from `λ = 1` the iterations would
    /// have to grow it by `ρ₁`, a few percent per iteration.
    fn start_scale(self, rho1: f64) -> f64 {
        match self {
            Family::SlackNonneg => 1.0 / rho1.max(1.0),
            _ => 1.0,
        }
    }
}

/// One family's rows: slacks, multipliers and their steps (absent rows are inactive and
/// keep `t = 1`, `λ = 0`).
#[derive(Debug, Clone, Default)]
struct Rows {
    active: Vec<bool>,
    t: Vec<f64>,
    lam: Vec<f64>,
    rp: Vec<f64>,
    rc: Vec<f64>,
    dt: Vec<f64>,
    dlam: Vec<f64>,
    dt_aff: Vec<f64>,
    dlam_aff: Vec<f64>,
}

impl Rows {
    fn resize(&mut self, n: usize) {
        for v in [
            &mut self.t,
            &mut self.lam,
            &mut self.rp,
            &mut self.rc,
            &mut self.dt,
            &mut self.dlam,
            &mut self.dt_aff,
            &mut self.dlam_aff,
        ] {
            v.clear();
            v.resize(n, 0.0);
        }
        self.active.clear();
        self.active.resize(n, false);
    }
}

fn amax(v: &[f64]) -> f64 {
    v.iter().fold(0.0_f64, |a, x| a.max(x.abs()))
}

/// Workspace for fixed `(nx, nu, N)`; every buffer is reused across solves.
#[derive(Debug, Clone)]
pub(crate) struct InteriorPoint {
    nx: usize,
    nu: usize,
    horizon: usize,
    at: Vec<DMatrix<f64>>,
    bt: Vec<DMatrix<f64>>,
    k: Vec<DMatrix<f64>>,
    kt: Vec<DMatrix<f64>>,
    s: Vec<DMatrix<f64>>,
    s_inv_neg: Vec<DMatrix<f64>>,
    p: DMatrix<f64>,
    p_next: DMatrix<f64>,
    /// `P_{i+1}`, the cost-to-go entering stage `i`, of the last factorization.
    p_entering: Vec<DMatrix<f64>>,
    /// The `D_u` of the last factorization, when it had no state barrier and the stages
    /// are the current ones: a factorization with another `D_u` then restarts at the last
    /// stage where the two differ (the stages after it are unchanged).
    factored_du: Option<Vec<f64>>,
    spare_du: Vec<f64>,
    pb: DMatrix<f64>,
    pa: DMatrix<f64>,
    gt: DMatrix<f64>,
    chol_scratch: CholeskyScratch,
    /// `(A + BK)ᵀ` (nx × nx) and `(2R + D_u)K` (nu × nx).
    acl_t: DMatrix<f64>,
    rk: DMatrix<f64>,
    /// The iterate: `u` (N·nu), `x = x_1 … x_N` (N·nx), `s` (N·nx, 0 without a state bound).
    u: Vec<f64>,
    x: Vec<f64>,
    slack: Vec<f64>,
    rows: [Rows; 5],
    /// The rows' `active` flags while the active-set method switches them off.
    active_spare: [Vec<bool>; 5],
    /// The active input set (`1` held at the upper bound, `−1` at the lower, `0` free) of
    /// the last solve: the next one starts from it, shifted.
    active_set: Vec<i8>,
    /// `∇_u L + Bᵀν` of the active-set iterate (N·nu).
    g_reduced: Vec<f64>,
    /// LQ solves of this solve before the interior point's iterations (the probe and the
    /// active-set method's), counted with them.
    lq_solves_before: u32,
    /// The last solve returned a point with a state row held.
    state_bound_held: bool,
    /// Gradient of the Lagrangian without the dynamics: `∇_u L`, `∇_x L`, `∇_s L`.
    gu: Vec<f64>,
    gx: Vec<f64>,
    gs: Vec<f64>,
    /// Barrier diagonals: `D_u`, the reduced `D_x`, and the `(x, s)` blocks `h_xs`, `h_ss`.
    du_diag: Vec<f64>,
    dx_diag: Vec<f64>,
    h_xs: Vec<f64>,
    h_ss: Vec<f64>,
    // Newton direction and its right-hand sides.
    gu_t: Vec<f64>,
    gx_t: Vec<f64>,
    gs_t: Vec<f64>,
    step_u: Vec<f64>,
    step_x: Vec<f64>,
    step_s: Vec<f64>,
    kff: Vec<f64>,
    v_p: Vec<f64>,
    v_p_next: Vec<f64>,
    v_g: Vec<f64>,
    v_x: Vec<f64>,
    best: Snapshot,
    /// `max(‖2Ru‖∞, ‖2W(x − r)‖∞)` and `J` at the current point.
    objective_gradient_scale: f64,
    objective: f64,
}

/// The iterate with the smallest distance to the reduced tolerances.
#[derive(Debug, Clone, Default)]
struct Snapshot {
    merit: f64,
    iteration: u32,
    u: Vec<f64>,
    x: Vec<f64>,
    slack: Vec<f64>,
    t: [Vec<f64>; 5],
    lam: [Vec<f64>; 5],
}

impl InteriorPoint {
    pub(crate) fn new(nx: usize, nu: usize, horizon: usize) -> Self {
        let mats = |r: usize, c: usize| vec![DMatrix::zeros(r, c); horizon];
        let (n_u, n_x) = (horizon * nu, horizon * nx);
        let mut rows: [Rows; 5] = Default::default();
        for f in FAMILIES {
            rows[f.index()].resize(if f.on_input() { n_u } else { n_x });
        }
        Self {
            nx,
            nu,
            horizon,
            at: mats(nx, nx),
            bt: mats(nu, nx),
            k: mats(nu, nx),
            kt: mats(nx, nu),
            s: mats(nu, nu),
            s_inv_neg: mats(nu, nu),
            p: DMatrix::zeros(nx, nx),
            p_next: DMatrix::zeros(nx, nx),
            p_entering: mats(nx, nx),
            factored_du: None,
            spare_du: Vec::with_capacity(n_u),
            pb: DMatrix::zeros(nx, nu),
            pa: DMatrix::zeros(nx, nx),
            gt: DMatrix::zeros(nx, nu),
            chol_scratch: CholeskyScratch::new(nu),
            acl_t: DMatrix::zeros(nx, nx),
            rk: DMatrix::zeros(nu, nx),
            u: vec![0.0; n_u],
            x: vec![0.0; n_x],
            slack: vec![0.0; n_x],
            active_spare: rows.clone().map(|r| r.active),
            active_set: vec![0; n_u],
            g_reduced: vec![0.0; n_u],
            lq_solves_before: 0,
            state_bound_held: false,
            rows,
            gu: vec![0.0; n_u],
            gx: vec![0.0; n_x],
            gs: vec![0.0; n_x],
            du_diag: vec![0.0; n_u],
            dx_diag: vec![0.0; n_x],
            h_xs: vec![0.0; n_x],
            h_ss: vec![0.0; n_x],
            gu_t: vec![0.0; n_u],
            gx_t: vec![0.0; n_x],
            gs_t: vec![0.0; n_x],
            step_u: vec![0.0; n_u],
            step_x: vec![0.0; n_x],
            step_s: vec![0.0; n_x],
            kff: vec![0.0; n_u],
            v_p: vec![0.0; nx],
            v_p_next: vec![0.0; nx],
            v_g: vec![0.0; nu],
            v_x: vec![0.0; nx],
            best: Snapshot::default(),
            objective_gradient_scale: 0.0,
            objective: 0.0,
        }
    }

    /// The inputs `u_0 … u_{N−1}` of the last solve.
    pub(crate) fn u(&self) -> &[f64] {
        &self.u
    }

    /// The state slacks of the last solve (0 where the entry has no bound).
    pub(crate) fn slack(&self) -> &[f64] {
        &self.slack
    }

    /// Whether state entry `r` has a slack (a finite bound) in the last solve.
    pub(crate) fn has_slack(&self, r: usize) -> bool {
        self.rows[Family::SlackNonneg.index()].active[r]
    }

    /// Solves the QP from `warm` (N·nu, or 0). Never panics on finite data of the right
    /// sizes (the caller checks both).
    /// `unconstrained`: the minimizer without inequality rows `(u, x)` when the caller has
    /// solved that LQ problem and found that it leaves a bound: the active-set method starts
    /// from it.
    pub(crate) fn solve(
        &mut self,
        problem: &Problem<'_>,
        warm: Option<&[f64]>,
        unconstrained: Option<(&[f64], &[f64])>,
        settings: &IpmSettings,
        start: Instant,
    ) -> IpmOutcome {
        let (nu, n) = (self.nu, self.horizon);
        // New stages: no factorization to restart from.
        self.forget_factorization();
        for (i, st) in problem.stages.iter().enumerate() {
            dense::transpose(View::mat(&st.a), ViewMut::mat(&mut self.at[i]));
            dense::transpose(View::mat(&st.b), ViewMut::mat(&mut self.bt[i]));
        }
        self.set_rows(&problem.bounds);
        let m: usize = self
            .rows
            .iter()
            .map(|r| r.active.iter().filter(|a| **a).count())
            .sum();

        // Where only input bounds are active, a few LQ solves on the active set settle it.
        let shifted = warm.is_some_and(|w| w.len() == n * nu);
        self.shift_active_set(shifted);
        self.lq_solves_before = 0;
        // A state bound held at the last solve likely holds at this one: the active set
        // cannot meet it.
        let state_bound_held = shifted && self.state_bound_held;
        let input_bound_held = shifted && self.active_set.iter().any(|a| *a != 0);
        if m > 0 && !state_bound_held {
            match unconstrained {
                Some((u, x)) if u.len() == self.u.len() && x.len() == self.x.len() => {
                    self.u.copy_from_slice(u);
                    self.x.copy_from_slice(x);
                }
                // The shifted set is the better start: from the shifted plan. Without either
                // the active-set method starts from u = 0 and an empty set, so its first
                // solve is the unconstrained one.
                _ => {
                    match warm {
                        Some(w) if input_bound_held => self.u.copy_from_slice(w),
                        _ => self.u.fill(0.0),
                    }
                    self.slack.fill(0.0);
                    self.simulate(problem);
                }
            }
            // The caller's unconstrained solve counts.
            let probe = u32::from(unconstrained.is_some());
            match self.input_active_set(problem) {
                Ok(solves) => return self.outcome(IpmStatus::Solved, probe + solves),
                // Counted with the interior point's iterations.
                Err(solves) => self.lq_solves_before = probe + solves,
            }
        }

        // z̄: the warm start (or 0), the states simulated.
        match warm {
            Some(w) if w.len() == n * nu => self.u.copy_from_slice(w),
            _ => self.u.fill(0.0),
        }
        self.slack.fill(0.0);
        self.simulate(problem);
        for (f, rows) in FAMILIES.iter().zip(&mut self.rows) {
            let tau = f.start_scale(problem.rho1);
            for j in 0..rows.t.len() {
                let on = rows.active[j];
                rows.t[j] = if on { tau } else { 1.0 };
                rows.lam[j] = if on { 1.0 / tau } else { 0.0 };
            }
        }

        if m == 0 {
            // An equality-constrained QP: one Newton step from a feasible point is exact.
            self.gradients(problem);
            if self.barrier_and_factor(problem).is_err() {
                return self.outcome(IpmStatus::NumericalError, 0);
            }
            self.set_rc(0.0, false);
            self.direction(problem);
            self.take_step(1.0);
            let status = if self.finite() {
                IpmStatus::Solved
            } else {
                IpmStatus::NumericalError
            };
            return self.outcome(status, 1);
        }

        if self.start_violates(problem) {
            self.feasible_start(problem);
        } else {
            // Start (Nocedal–Wright): an affine step from t = τ, λ = 1/τ sets t and λ, z is kept.
            self.residuals(problem);
            self.gradients(problem);
            if self.barrier_and_factor(problem).is_err() {
                return self.outcome(IpmStatus::NumericalError, 0);
            }
            self.set_rc(0.0, false);
            self.direction(problem);
            for (f, rows) in FAMILIES.iter().zip(&mut self.rows) {
                let tau = f.start_scale(problem.rho1);
                for j in 0..rows.t.len() {
                    if rows.active[j] {
                        rows.t[j] = (rows.t[j] + rows.dt[j]).abs().max(tau);
                        rows.lam[j] = (rows.lam[j] + rows.dlam[j]).abs().max(1.0 / tau);
                    }
                }
            }
        }
        let mut iterations = 0;
        self.best.merit = f64::INFINITY;
        loop {
            self.residuals(problem);
            self.gradients(problem);
            let (gap, feas_p, feas_d) = self.measures(problem);
            let objective = self.objective;
            let gap_tol = |abs: f64, rel: f64| abs + rel * objective.abs();
            if !(gap.is_finite() && feas_p.is_finite() && feas_d.is_finite()) {
                return self.fail(IpmStatus::NumericalError, iterations);
            }
            if gap <= gap_tol(settings.tol_gap_abs, settings.tol_gap_rel)
                && feas_p <= settings.tol_feas
                && feas_d <= settings.tol_feas
            {
                return self.outcome(IpmStatus::Solved, iterations);
            }
            // Distance to the reduced tolerances (≤ 1: almost solved); keep the best point.
            let merit = (gap / gap_tol(REDUCED_TOL_GAP, REDUCED_TOL_GAP))
                .max(feas_p / REDUCED_TOL_FEAS)
                .max(feas_d / REDUCED_TOL_FEAS);
            if merit < self.best.merit {
                self.save_best(merit, iterations);
            } else if self.best.merit <= 1.0 && iterations >= self.best.iteration + STALL_ITERATIONS
            {
                // Accuracy stalls at the roundoff floor of nearly active bounds.
                return self.fail(IpmStatus::NumericalError, iterations);
            }
            if iterations >= settings.max_iter {
                return self.fail(IpmStatus::MaxIterations, iterations);
            }
            if iterations >= settings.hand_over_at && self.best.merit > 1.0 {
                return self.outcome(IpmStatus::MaxIterations, iterations);
            }
            if start.elapsed().as_secs_f64() > settings.time_limit {
                return self.fail(IpmStatus::TimeLimit, iterations);
            }
            iterations += 1;

            if self.barrier_and_factor(problem).is_err() {
                return self.fail(IpmStatus::NumericalError, iterations);
            }
            let mu = self.complementarity() / m as f64;
            // Predictor: the affine-scaling direction (σ = 0).
            self.set_rc(0.0, false);
            self.direction(problem);
            let alpha_aff = self.max_step();
            let mut mu_aff = 0.0;
            for rows in &self.rows {
                for j in 0..rows.t.len() {
                    if rows.active[j] {
                        mu_aff += (rows.t[j] + alpha_aff * rows.dt[j])
                            * (rows.lam[j] + alpha_aff * rows.dlam[j]);
                    }
                }
            }
            mu_aff /= m as f64;
            let sigma = if mu > 0.0 {
                (mu_aff / mu).clamp(0.0, 1.0).powi(3)
            } else {
                0.0
            };
            // Keep the affine step; the corrector's `direction` rewrites every Δt, Δλ.
            for rows in &mut self.rows {
                std::mem::swap(&mut rows.dt_aff, &mut rows.dt);
                std::mem::swap(&mut rows.dlam_aff, &mut rows.dlam);
            }
            // Corrector: centring σμ and the second-order term Δt_aff Δλ_aff.
            self.set_rc(sigma * mu, true);
            self.direction(problem);
            let alpha = (self.max_step() * (1.0 - mu).max(0.99)).min(1.0);
            if !(alpha.is_finite() && alpha > MIN_STEP) {
                return self.fail(IpmStatus::NumericalError, iterations);
            }
            self.take_step(alpha);
        }
    }

    /// Whether the next solve, warm-started (`shifted`), expects a bound to be active: the
    /// last one held a state bound (it goes straight to the interior point) or an input
    /// bound (it starts the active-set method from that set, shifted). Either way an
    /// unconstrained LQ solve first would likely be wasted: a saturated input rarely
    /// frees within one period.
    pub(crate) fn expects_bound(&self, shifted: bool) -> bool {
        shifted && (self.state_bound_held || self.active_set.iter().any(|a| *a != 0))
    }

    /// The caller's LQ solve met every bound: no bound is active for the next solve.
    pub(crate) fn solved_without_bounds(&mut self) {
        self.active_set.fill(0);
        self.state_bound_held = false;
    }

    /// The last solve's active input set, moved one stage on (the last stage repeats) when
    /// the solve is warm-started from the shifted plan; else emptied. An input held at the
    /// first stage stays held there unless the second stage held it at a bound: a
    /// saturated torque usually stays saturated for more than one period, and guessing it
    /// saves the active-set method an iteration to find it again.
    fn shift_active_set(&mut self, shifted: bool) {
        let nu = self.nu;
        if !shifted {
            self.active_set.fill(0);
            return;
        }
        if self.active_set.len() >= 2 * nu {
            for j in 0..nu {
                if self.active_set[nu + j] == 0 {
                    self.active_set[nu + j] = self.active_set[j];
                }
            }
        }
        self.active_set.copy_within(nu.., 0);
        let n_u = self.active_set.len();
        if n_u >= 2 * nu {
            self.active_set
                .copy_within(n_u - 2 * nu..n_u - nu, n_u - nu);
        }
    }

    /// The primal-dual active-set method on the input bounds (Hintermüller, Ito and
    /// Kunisch's semismooth Newton for box constraints), from the set of the last solve
    /// and the inputs the unconstrained minimizer in the iterate puts outside their box.
    /// Each iteration solves the LQ problem with the inputs of the set held at their bound
    /// (a diagonal weight `ω` far above `S`'s on them, then set exactly) and updates the
    /// set: a held input leaves it where its multiplier `λ = ∓(∇_u L + Bᵀν)` is negative, a
    /// free one enters where it leaves its box. An unchanged set meets the KKT conditions of
    /// the QP with every state row inactive; it is returned if the states then meet their
    /// bounds too (`Ok(LQ solves)`). `Err(LQ solves)` (a state bound
    /// violated, a failed factorization, or no fixed point within
    /// [`ACTIVE_SET_ITERATIONS`]): the interior point solves it.
    fn input_active_set(&mut self, problem: &Problem<'_>) -> Result<u32, u32> {
        let b = &problem.bounds;
        let (nu, n) = (self.nu, self.horizon);
        for j in 0..self.u.len() {
            if self.active_set[j] == 0 {
                if self.u[j] > b.u_max[j] {
                    self.active_set[j] = 1;
                } else if self.u[j] < b.u_min[j] {
                    self.active_set[j] = -1;
                }
            }
            // A held side without its bound (the box changed): free.
            if (self.active_set[j] == 1 && !b.u_max[j].is_finite())
                || (self.active_set[j] == -1 && !b.u_min[j].is_finite())
            {
                self.active_set[j] = 0;
            }
        }
        let w = problem.weights;
        let r_scale = (0..nu).fold(0.0_f64, |a, j| a.max(2.0 * w.r[(j, j)]));
        let p_scale = (0..self.nx).fold(0.0_f64, |a, j| a.max(2.0 * w.p[(j, j)].max(w.q[(j, j)])));
        let b_scale = problem
            .stages
            .iter()
            .fold(0.0_f64, |a, st| a.max(st.b.amax()));
        let omega = ACTIVE_SET_WEIGHT * (1.0 + r_scale + n as f64 * p_scale * b_scale * b_scale);
        for (rows, spare) in self.rows.iter_mut().zip(&mut self.active_spare) {
            std::mem::swap(&mut rows.active, spare);
            rows.active.clear();
            rows.active.resize(spare.len(), false);
            rows.t.fill(1.0);
            rows.lam.fill(0.0);
        }
        let mut solved = None;
        let mut solves = 0;
        let mut states_violated = false;
        for iteration in 1..=ACTIVE_SET_ITERATIONS {
            solves = iteration;
            // After the first iteration the iterate is simulated with its gradients; only
            // an input that enters the set moves it.
            if self.hold_active_inputs(b) || iteration == 1 {
                self.simulate(problem);
                self.gradients(problem);
            }
            for j in 0..self.u.len() {
                self.du_diag[j] = if self.active_set[j] != 0 { omega } else { 0.0 };
            }
            self.dx_diag.fill(0.0);
            self.h_ss.fill(1.0);
            self.h_xs.fill(0.0);
            if self.factor(problem.stages, problem.weights).is_err() {
                break;
            }
            self.set_rc(0.0, false);
            self.direction(problem);
            self.take_step(1.0);
            self.hold_active_inputs(b);
            self.simulate(problem);
            self.gradients(problem);
            if !self.finite() {
                break;
            }
            self.reduced_input_gradient(problem);
            let tol_u = |bound: f64| ACTIVE_SET_TOLERANCE * (1.0 + bound.abs());
            let tol_g = ACTIVE_SET_TOLERANCE * (1.0 + self.objective_gradient_scale);
            let mut changed = false;
            for j in 0..self.u.len() {
                let g = self.g_reduced[j];
                let next = match self.active_set[j] {
                    1 if -g < -tol_g => 0,
                    -1 if g < -tol_g => 0,
                    0 if self.u[j] > b.u_max[j] + tol_u(b.u_max[j]) => 1,
                    0 if self.u[j] < b.u_min[j] - tol_u(b.u_min[j]) => -1,
                    held => held,
                };
                changed |= next != self.active_set[j];
                self.active_set[j] = next;
            }
            if !changed {
                solved = Some(iteration);
                break;
            }
            // States beyond their box twice running: a state bound is active, which this
            // method does not hold.
            if self.states_violate(b) {
                if iteration >= 2 && states_violated {
                    break;
                }
                states_violated = true;
            } else {
                states_violated = false;
            }
        }
        for (rows, spare) in self.rows.iter_mut().zip(&mut self.active_spare) {
            std::mem::swap(&mut rows.active, spare);
        }
        let Some(iterations) = solved else {
            return Err(solves);
        };
        if self.states_violate(b) {
            return Err(solves);
        }
        // The multipliers of the returned point: a held input's row is tight with
        // λ = ∓(∇_u L + Bᵀν); the state rows hold with λ = 0, the slacks at 0 with ρ₁.
        let rho1 = problem.rho1;
        let [uu, ul, xu, xl, sn] = &mut self.rows;
        for j in 0..self.u.len() {
            let g = self.g_reduced[j];
            uu.t[j] = b.u_max[j] - self.u[j];
            ul.t[j] = self.u[j] - b.u_min[j];
            uu.lam[j] = if self.active_set[j] == 1 {
                (-g).max(0.0)
            } else {
                0.0
            };
            ul.lam[j] = if self.active_set[j] == -1 {
                g.max(0.0)
            } else {
                0.0
            };
        }
        for j in 0..self.x.len() {
            xu.t[j] = b.x_max[j] - self.x[j];
            xl.t[j] = self.x[j] - b.x_min[j];
            sn.t[j] = 0.0;
            sn.lam[j] = if sn.active[j] { rho1 } else { 0.0 };
        }
        Ok(iterations)
    }

    /// Whether a state of the iterate is beyond its box.
    fn states_violate(&self, b: &Bounds<'_>) -> bool {
        self.x
            .iter()
            .enumerate()
            .any(|(j, x)| *x > b.x_max[j] || *x < b.x_min[j])
    }

    /// Puts every input of the active set exactly at its bound; whether one moved.
    fn hold_active_inputs(&mut self, b: &Bounds<'_>) -> bool {
        let mut moved = false;
        for j in 0..self.u.len() {
            let held = match self.active_set[j] {
                1 => b.u_max[j],
                -1 => b.u_min[j],
                _ => continue,
            };
            moved |= self.u[j] != held;
            self.u[j] = held;
        }
        moved
    }

    /// `∇_{u_i} L + B_iᵀ ν_{i+1}` into `g_reduced`, with the costates
    /// `ν_N = ∇_{x_N} L`, `ν_i = ∇_{x_i} L + A_iᵀ ν_{i+1}` (the gradients of the iterate).
    fn reduced_input_gradient(&mut self, problem: &Problem<'_>) {
        let (nx, nu, n) = (self.nx, self.nu, self.horizon);
        self.v_p.copy_from_slice(&self.gx[(n - 1) * nx..]);
        for i in (0..n).rev() {
            let g = &mut self.g_reduced[i * nu..(i + 1) * nu];
            g.copy_from_slice(&self.gu[i * nu..(i + 1) * nu]);
            dense::gemv_t(&problem.stages[i].b, &self.v_p, 1.0, g);
            if i > 0 {
                self.v_p_next
                    .copy_from_slice(&self.gx[(i - 1) * nx..i * nx]);
                dense::gemv_t(&problem.stages[i].a, &self.v_p, 1.0, &mut self.v_p_next);
                std::mem::swap(&mut self.v_p, &mut self.v_p_next);
            }
        }
    }

    /// Whether the simulated start leaves the input box or a state box.
    fn start_violates(&self, problem: &Problem<'_>) -> bool {
        let b = &problem.bounds;
        let u_out = self
            .u
            .iter()
            .enumerate()
            .any(|(j, u)| *u > b.u_max[j] || *u < b.u_min[j]);
        let x_out = self
            .x
            .iter()
            .enumerate()
            .any(|(j, x)| *x > b.x_max[j] || *x < b.x_min[j]);
        u_out || x_out
    }

    /// The centred start from a point that violates a bound: `u` pulled 1 % of the box
    /// width inside it, `x` simulated, `s` = violation + `δ` (`δ = 1` state unit), every
    /// row's `t = −c(z) > 0` and `λ = μ₀/t` with `μ₀ = ρ₁δ`, so that a slack whose bound
    /// holds starts with its multiplier at `ρ₁`, its value at the solution. The input,
    /// slack and state rows then have `r_p = 0`, which every step keeps.
    fn feasible_start(&mut self, problem: &Problem<'_>) {
        let b = &problem.bounds;
        let delta = FEASIBLE_START_SLACK;
        let mu0 = problem.rho1.max(1.0) * delta;
        for j in 0..self.u.len() {
            let (lo, hi) = (b.u_min[j], b.u_max[j]);
            let margin = match (lo.is_finite(), hi.is_finite()) {
                (true, true) => 0.01 * (hi - lo),
                (true, false) => 0.01 * lo.abs().max(1.0),
                (false, true) => 0.01 * hi.abs().max(1.0),
                (false, false) => 0.0,
            };
            if hi.is_finite() {
                self.u[j] = self.u[j].min(hi - margin);
            }
            if lo.is_finite() {
                self.u[j] = self.u[j].max(lo + margin);
            }
        }
        self.simulate(problem);
        for j in 0..self.x.len() {
            let viol = (self.x[j] - b.x_max[j])
                .max(b.x_min[j] - self.x[j])
                .max(0.0);
            self.slack[j] = if self.rows[Family::SlackNonneg.index()].active[j] {
                viol + delta
            } else {
                0.0
            };
        }
        let [uu, ul, xu, xl, sn] = &mut self.rows;
        for j in 0..self.u.len() {
            uu.t[j] = b.u_max[j] - self.u[j];
            ul.t[j] = self.u[j] - b.u_min[j];
        }
        for j in 0..self.x.len() {
            let (x, s) = (self.x[j], self.slack[j]);
            xu.t[j] = b.x_max[j] + s - x;
            xl.t[j] = x + s - b.x_min[j];
            sn.t[j] = s;
        }
        for rows in &mut self.rows {
            for j in 0..rows.t.len() {
                if rows.active[j] {
                    // A zero-width box (u_min = u_max) has t = 0: start just off it.
                    rows.t[j] = rows.t[j].max(1e-8);
                    rows.lam[j] = mu0 / rows.t[j];
                } else {
                    rows.t[j] = 1.0;
                    rows.lam[j] = 0.0;
                }
            }
        }
    }

    fn save_best(&mut self, merit: f64, iteration: u32) {
        let b = &mut self.best;
        b.merit = merit;
        b.iteration = iteration;
        b.u.clone_from(&self.u);
        b.x.clone_from(&self.x);
        b.slack.clone_from(&self.slack);
        for (dst, rows) in b.t.iter_mut().zip(&self.rows) {
            dst.clone_from(&rows.t);
        }
        for (dst, rows) in b.lam.iter_mut().zip(&self.rows) {
            dst.clone_from(&rows.lam);
        }
    }

    /// A solve that stops short of the tolerances: the best point seen, almost solved if it
    /// meets the reduced tolerances, else `status` at the current point.
    fn fail(&mut self, status: IpmStatus, iterations: u32) -> IpmOutcome {
        if self.best.merit > 1.0 {
            return self.outcome(status, iterations);
        }
        let b = &self.best;
        self.u.clone_from(&b.u);
        self.x.clone_from(&b.x);
        self.slack.clone_from(&b.slack);
        for (rows, (t, lam)) in self.rows.iter_mut().zip(b.t.iter().zip(&b.lam)) {
            rows.t.clone_from(t);
            rows.lam.clone_from(lam);
        }
        self.outcome(IpmStatus::AlmostSolved, iterations)
    }

    fn outcome(&mut self, status: IpmStatus, iterations: u32) -> IpmOutcome {
        let status = if status != IpmStatus::NumericalError && !self.finite() {
            IpmStatus::NumericalError
        } else {
            status
        };
        // The input rows held at the returned point start the next solve's active set; a
        // failed solve leaves none.
        let usable = matches!(status, IpmStatus::Solved | IpmStatus::AlmostSolved);
        let [uu, ul, xu, xl, _] = &self.rows;
        self.state_bound_held = usable
            && (0..xu.t.len()).any(|j| {
                (xu.active[j] && xu.lam[j] > xu.t[j]) || (xl.active[j] && xl.lam[j] > xl.t[j])
            });
        for j in 0..self.active_set.len() {
            self.active_set[j] = if !usable {
                0
            } else if uu.active[j] && uu.lam[j] > uu.t[j] {
                1
            } else if ul.active[j] && ul.lam[j] > ul.t[j] {
                -1
            } else {
                0
            };
        }
        let mut active = 0;
        for f in [
            Family::InputUpper,
            Family::InputLower,
            Family::StateUpper,
            Family::StateLower,
        ] {
            let rows = &self.rows[f.index()];
            active += (0..rows.t.len())
                .filter(|&j| rows.active[j] && rows.lam[j] > rows.t[j])
                .count();
        }
        IpmOutcome {
            status,
            iterations: iterations + self.lq_solves_before,
            active,
        }
    }

    fn finite(&self) -> bool {
        self.u
            .iter()
            .chain(self.x.iter())
            .chain(self.slack.iter())
            .all(|v| v.is_finite())
    }

    fn set_rows(&mut self, b: &Bounds<'_>) {
        let [uu, ul, xu, xl, sn] = &mut self.rows;
        for j in 0..uu.active.len() {
            uu.active[j] = b.u_max[j].is_finite();
            ul.active[j] = b.u_min[j].is_finite();
        }
        for j in 0..xu.active.len() {
            xu.active[j] = b.x_max[j].is_finite();
            xl.active[j] = b.x_min[j].is_finite();
            sn.active[j] = xu.active[j] || xl.active[j];
        }
    }

    /// `x_{i+1} = A_i x_i + B_i u_i + d_i` from `x_0`.
    fn simulate(&mut self, problem: &Problem<'_>) {
        let (nx, nu) = (self.nx, self.nu);
        for (i, st) in problem.stages.iter().enumerate() {
            let (done, rest) = self.x.split_at_mut(i * nx);
            let prev = if i == 0 {
                problem.x0
            } else {
                &done[(i - 1) * nx..]
            };
            let next = &mut rest[..nx];
            next.copy_from_slice(st.d.as_slice());
            dense::gemv(&st.a, prev, 1.0, next);
            dense::gemv(&st.b, &self.u[i * nu..(i + 1) * nu], 1.0, next);
        }
    }

    /// `r_p = c(z) + t` for every active row.
    fn residuals(&mut self, problem: &Problem<'_>) {
        let b = &problem.bounds;
        let [uu, ul, xu, xl, sn] = &mut self.rows;
        for j in 0..self.u.len() {
            if uu.active[j] {
                uu.rp[j] = self.u[j] - b.u_max[j] + uu.t[j];
            }
            if ul.active[j] {
                ul.rp[j] = b.u_min[j] - self.u[j] + ul.t[j];
            }
        }
        for j in 0..self.x.len() {
            let (x, s) = (self.x[j], self.slack[j]);
            if xu.active[j] {
                xu.rp[j] = x - s - b.x_max[j] + xu.t[j];
            }
            if xl.active[j] {
                xl.rp[j] = b.x_min[j] - x - s + xl.t[j];
            }
            if sn.active[j] {
                sn.rp[j] = -s + sn.t[j];
            }
        }
    }

    /// `∇_u L = 2Ru + λ_uu − λ_ul`, `∇_x L = 2W(x − r) + λ_xu − λ_xl`,
    /// `∇_s L = ρ₁ + 2ρ₂s − λ_xu − λ_xl − λ_sn` (0 without a slack).
    fn gradients(&mut self, problem: &Problem<'_>) {
        let (nx, nu) = (self.nx, self.nu);
        let w = problem.weights;
        // J = ½ Σ (uᵀ(2Ru) + eᵀ(2We)) + ρ₁1ᵀs + ρ₂sᵀs from the same products.
        let mut objective = 0.0;
        for i in 0..self.horizon {
            let ui = &self.u[i * nu..(i + 1) * nu];
            let gu = &mut self.gu[i * nu..(i + 1) * nu];
            dense::gemv(&w.r, ui, 0.0, gu);
            gu.iter_mut().for_each(|v| *v *= 2.0);
            objective += 0.5 * ui.iter().zip(gu.iter()).map(|(a, b)| a * b).sum::<f64>();
            let e = &mut self.v_x;
            e.copy_from_slice(&self.x[i * nx..(i + 1) * nx]);
            if let Some(r) = problem.reference {
                for (ej, rj) in e.iter_mut().zip(&r[i * nx..(i + 1) * nx]) {
                    *ej -= rj;
                }
            }
            let wi = if i + 1 == self.horizon { &w.p } else { &w.q };
            let gx = &mut self.gx[i * nx..(i + 1) * nx];
            dense::gemv(wi, e, 0.0, gx);
            gx.iter_mut().for_each(|v| *v *= 2.0);
            objective += 0.5 * e.iter().zip(gx.iter()).map(|(a, b)| a * b).sum::<f64>();
        }
        for (r, s) in self.slack.iter().enumerate() {
            if self.rows[Family::SlackNonneg.index()].active[r] {
                objective += problem.rho1 * s + problem.rho2 * s * s;
            }
        }
        self.objective = objective;
        self.objective_gradient_scale = amax(&self.gu).max(amax(&self.gx));
        let [uu, ul, xu, xl, sn] = &self.rows;
        for j in 0..self.u.len() {
            self.gu[j] += uu.lam[j] - ul.lam[j];
        }
        for j in 0..self.x.len() {
            self.gx[j] += xu.lam[j] - xl.lam[j];
            self.gs[j] = if sn.active[j] {
                problem.rho1 + 2.0 * problem.rho2 * self.slack[j]
                    - xu.lam[j]
                    - xl.lam[j]
                    - sn.lam[j]
            } else {
                0.0
            };
        }
    }

    fn complementarity(&self) -> f64 {
        let mut sum = 0.0;
        for rows in &self.rows {
            for j in 0..rows.t.len() {
                if rows.active[j] {
                    sum += rows.t[j] * rows.lam[j];
                }
            }
        }
        sum
    }

    /// `(tᵀλ, primal residual, dual residual)`, the residuals relative to their scales.
    fn measures(&mut self, problem: &Problem<'_>) -> (f64, f64, f64) {
        let (nx, nu, n) = (self.nx, self.nu, self.horizon);
        let b = &problem.bounds;
        let mut rp: f64 = 0.0;
        let mut scale_p: f64 = amax(&self.u).max(amax(&self.x)).max(amax(&self.slack));
        for rows in &self.rows {
            for j in 0..rows.t.len() {
                if rows.active[j] {
                    rp = rp.max(rows.rp[j].abs());
                }
            }
        }
        for v in b.u_min.iter().chain(b.u_max).chain(b.x_min).chain(b.x_max) {
            if v.is_finite() {
                scale_p = scale_p.max(v.abs());
            }
        }
        // Costates ν backwards; the reduced input residual ∇_u L + Bᵀν.
        let mut rd: f64 = 0.0;
        // Relative to the largest of its terms, as Clarabel scales its dual residual by
        // max(‖Px‖, ‖Aᵀz‖, ‖q‖): the objective's gradient, the multipliers, the costates ν
        // (the multipliers of the dynamics rows in the sparse form) and Bᵀν.
        let mut scale_d = self.objective_gradient_scale;
        for rows in &self.rows[..4] {
            for (lam, on) in rows.lam.iter().zip(&rows.active) {
                if *on {
                    scale_d = scale_d.max(lam.abs());
                }
            }
        }
        self.v_p.copy_from_slice(&self.gx[(n - 1) * nx..]);
        for i in (0..n).rev() {
            dense::gemv_t(&problem.stages[i].b, &self.v_p, 0.0, &mut self.v_g);
            scale_d = scale_d.max(amax(&self.v_g)).max(amax(&self.v_p));
            for (g, r) in self.v_g.iter().zip(&self.gu[i * nu..(i + 1) * nu]) {
                rd = rd.max((g + r).abs());
            }
            if i > 0 {
                self.v_p_next
                    .copy_from_slice(&self.gx[(i - 1) * nx..i * nx]);
                dense::gemv_t(&problem.stages[i].a, &self.v_p, 1.0, &mut self.v_p_next);
                std::mem::swap(&mut self.v_p, &mut self.v_p_next);
            }
        }
        let feas_d = rd / (1.0 + scale_d);
        let scale_s = 1.0 + problem.rho1 + 2.0 * problem.rho2 * amax(&self.slack);
        let feas_s = amax(&self.gs) / scale_s;
        (
            self.complementarity(),
            rp / (1.0 + scale_p),
            feas_d.max(feas_s),
        )
    }

    /// Barrier diagonals from `w = λ/t`, then the Riccati factorization.
    fn barrier_and_factor(&mut self, problem: &Problem<'_>) -> Result<(), NotPositiveDefinite> {
        let w_of = |rows: &Rows, j: usize| {
            if rows.active[j] {
                rows.lam[j] / rows.t[j]
            } else {
                0.0
            }
        };
        let [uu, ul, xu, xl, sn] = &self.rows;
        for j in 0..self.u.len() {
            self.du_diag[j] = w_of(uu, j) + w_of(ul, j);
        }
        for j in 0..self.x.len() {
            let (w_u, w_l) = (w_of(xu, j), w_of(xl, j));
            if sn.active[j] && 2.0 * problem.rho2 + w_u + w_l + w_of(sn, j) > 0.0 {
                let h_ss = 2.0 * problem.rho2 + w_u + w_l + w_of(sn, j);
                let h_xs = w_l - w_u;
                self.h_ss[j] = h_ss;
                self.h_xs[j] = h_xs;
                // w_u + w_l − h_xs²/h_ss without the cancellation of two large terms.
                let rest = h_ss - w_u - w_l;
                self.dx_diag[j] = ((w_u + w_l) * rest + 4.0 * w_u * w_l) / h_ss;
            } else {
                self.h_ss[j] = 1.0;
                self.h_xs[j] = 0.0;
                self.dx_diag[j] = 0.0;
            }
        }
        self.factor(problem.stages, problem.weights)
    }

    /// The stored factorization no longer belongs to the stages (or failed).
    fn forget_factorization(&mut self) {
        if let Some(du) = self.factored_du.take() {
            // Keep the buffer for the next one.
            self.spare_du = du;
        }
    }

    /// The Riccati factorization for the current `D_u`, `D_x`. Without a state barrier it
    /// restarts from the last factorization at the last stage whose `D_u` differs: the
    /// same bits as a full one, at the cost of the stages before it.
    fn factor(&mut self, stages: &[Stage], w: &Weights) -> Result<(), NotPositiveDefinite> {
        let result = self.factor_stages(stages, w);
        let barrier = self.dx_diag.iter().any(|d| *d != 0.0);
        if result.is_ok() && !barrier {
            let mut du = self
                .factored_du
                .take()
                .unwrap_or_else(|| std::mem::take(&mut self.spare_du));
            du.clear();
            du.extend_from_slice(&self.du_diag);
            self.factored_du = Some(du);
        } else {
            self.forget_factorization();
        }
        result
    }

    fn factor_stages(&mut self, stages: &[Stage], w: &Weights) -> Result<(), NotPositiveDefinite> {
        let (nx, nu, n) = (self.nx, self.nu, self.horizon);
        // Barrier weights on states make P large in some directions, where the short form
        // loses definiteness; on inputs they only enlarge S.
        let barrier = self.dx_diag.iter().any(|d| *d != 0.0);
        let last = match (&self.factored_du, barrier) {
            (Some(done), false) => {
                let differs =
                    |i: usize| done[i * nu..(i + 1) * nu] != self.du_diag[i * nu..(i + 1) * nu];
                match (0..n).rev().find(|&i| differs(i)) {
                    Some(i) => i,
                    // The same factorization.
                    None => return Ok(()),
                }
            }
            _ => n - 1,
        };
        if last == n - 1 {
            self.p.copy_from(&w.p);
            self.p *= 2.0;
            for j in 0..nx {
                self.p[(j, j)] += self.dx_diag[(n - 1) * nx + j];
            }
        } else {
            self.p.copy_from(&self.p_entering[last]);
        }
        for i in (0..=last).rev() {
            let st = &stages[i];
            self.p_entering[i].copy_from(&self.p);
            // 2R + D_u, then S_i, −S_i⁻¹, K_i as in the unconstrained recursion.
            self.s[i].copy_from(&w.r);
            self.s[i] *= 2.0;
            for j in 0..nu {
                self.s[i][(j, j)] += self.du_diag[i * nu + j];
            }
            let gain = StageGain {
                s: &mut self.s[i],
                pb: &mut self.pb,
                gt: &mut self.gt,
                chol_scratch: &mut self.chol_scratch,
                s_inv_neg: &mut self.s_inv_neg[i],
                kt: &mut self.kt[i],
                k: &mut self.k[i],
            };
            stage_gain(&self.p, &st.b, &self.at[i], &self.bt[i], gain)?;
            if i > 0 {
                // (A + BK)ᵀ = Aᵀ + KᵀBᵀ, kept transposed so that the products below have a
                // unit-stride left factor (the vectorized kernel); PA = P(A + BK).
                self.acl_t.copy_from(&self.at[i]);
                dense::gemm(
                    1.0,
                    View::mat(&self.kt[i]),
                    View::mat(&self.bt[i]),
                    1.0,
                    ViewMut::mat(&mut self.acl_t),
                );
                dense::gemm(
                    1.0,
                    View::mat(&self.p),
                    View::mat(&self.acl_t).t(),
                    0.0,
                    ViewMut::mat(&mut self.pa),
                );
                self.p_next.copy_from(&w.q);
                self.p_next *= 2.0;
                if barrier {
                    // Joseph form P_i = 2W + D_x + (A + BK)ᵀP(A + BK) + Kᵀ(2R + D_u)K: a sum
                    // of PSD terms. The short form Aᵀ P (A + BK) subtracts nearly equal terms
                    // once a state's barrier weight is large (a bound almost active) and
                    // loses definiteness.
                    for j in 0..nx {
                        self.p_next[(j, j)] += self.dx_diag[(i - 1) * nx + j];
                    }
                    dense::gemm(
                        1.0,
                        View::mat(&self.acl_t),
                        View::mat(&self.pa),
                        1.0,
                        ViewMut::mat(&mut self.p_next),
                    );
                    // R̃K with R̃ = 2R + D_u, then Kᵀ(R̃K).
                    dense::gemm(
                        2.0,
                        View::mat(&w.r),
                        View::mat(&self.k[i]),
                        0.0,
                        ViewMut::mat(&mut self.rk),
                    );
                    for c in 0..nx {
                        for j in 0..nu {
                            self.rk[(j, c)] += self.du_diag[i * nu + j] * self.k[i][(j, c)];
                        }
                    }
                    dense::gemm(
                        1.0,
                        View::mat(&self.kt[i]),
                        View::mat(&self.rk),
                        1.0,
                        ViewMut::mat(&mut self.p_next),
                    );
                } else {
                    // No barrier on the states: the short form P_i = 2W + AᵀP(A + BK),
                    // K = −S⁻¹BᵀPA with S = 2R + D_u + BᵀPB.
                    dense::gemm(
                        1.0,
                        View::mat(&self.at[i]),
                        View::mat(&self.pa),
                        1.0,
                        ViewMut::mat(&mut self.p_next),
                    );
                }
                dense::mirror_lower(&mut self.p_next);
                std::mem::swap(&mut self.p, &mut self.p_next);
            }
        }
        Ok(())
    }

    /// `r_c = tλ − target` (plus `Δt_aff Δλ_aff` for the corrector).
    fn set_rc(&mut self, target: f64, corrector: bool) {
        for rows in &mut self.rows {
            for j in 0..rows.t.len() {
                rows.rc[j] = if rows.active[j] {
                    let mut rc = rows.t[j] * rows.lam[j] - target;
                    if corrector {
                        rc += rows.dt_aff[j] * rows.dlam_aff[j];
                    }
                    rc
                } else {
                    0.0
                };
            }
        }
    }

    /// The Newton direction for the current `r_p`, `r_c` and gradients.
    fn direction(&mut self, problem: &Problem<'_>) {
        let (nx, nu, n) = (self.nx, self.nu, self.horizon);
        let eta = |rows: &Rows, j: usize| {
            if rows.active[j] {
                (rows.lam[j] * rows.rp[j] - rows.rc[j]) / rows.t[j]
            } else {
                0.0
            }
        };
        let [uu, ul, xu, xl, sn] = &self.rows;
        for j in 0..self.u.len() {
            self.gu_t[j] = self.gu[j] + eta(uu, j) - eta(ul, j);
        }
        for j in 0..self.x.len() {
            let (e_u, e_l) = (eta(xu, j), eta(xl, j));
            let gx = self.gx[j] + e_u - e_l;
            if sn.active[j] {
                let gs = self.gs[j] - e_u - e_l - eta(sn, j);
                self.gs_t[j] = gs;
                self.gx_t[j] = gx - self.h_xs[j] * gs / self.h_ss[j];
            } else {
                self.gs_t[j] = 0.0;
                self.gx_t[j] = gx;
            }
        }
        // Backward: p_N = ĝ_x,N; k_i = −S_i⁻¹ g, g = g̃_u,i + B_iᵀ p_{i+1}.
        self.v_p.copy_from_slice(&self.gx_t[(n - 1) * nx..]);
        for i in (0..n).rev() {
            self.v_g.copy_from_slice(&self.gu_t[i * nu..(i + 1) * nu]);
            let st = &problem.stages[i];
            dense::gemv_t(&st.b, &self.v_p, 1.0, &mut self.v_g);
            dense::gemv(
                &self.s_inv_neg[i],
                &self.v_g,
                0.0,
                &mut self.kff[i * nu..(i + 1) * nu],
            );
            if i > 0 {
                self.v_p_next
                    .copy_from_slice(&self.gx_t[(i - 1) * nx..i * nx]);
                dense::gemv_t(&st.a, &self.v_p, 1.0, &mut self.v_p_next);
                dense::gemv(&self.kt[i], &self.v_g, 1.0, &mut self.v_p_next);
                std::mem::swap(&mut self.v_p, &mut self.v_p_next);
            }
        }
        // Forward from Δx_0 = 0.
        for i in 0..n {
            let (done, rest) = self.step_x.split_at_mut(i * nx);
            let du = &mut self.step_u[i * nu..(i + 1) * nu];
            du.copy_from_slice(&self.kff[i * nu..(i + 1) * nu]);
            let next = &mut rest[..nx];
            next.fill(0.0);
            if i > 0 {
                let prev = &done[(i - 1) * nx..];
                // K Δx as Kᵀ's column dot products.
                dense::gemv_t(&self.kt[i], prev, 1.0, du);
                dense::gemv(&problem.stages[i].a, prev, 0.0, next);
            }
            dense::gemv(&problem.stages[i].b, du, 1.0, next);
        }
        for j in 0..self.x.len() {
            self.step_s[j] = if self.rows[Family::SlackNonneg.index()].active[j] {
                -(self.gs_t[j] + self.h_xs[j] * self.step_x[j]) / self.h_ss[j]
            } else {
                0.0
            };
        }
        // Δt = −r_p − aᵀΔz, Δλ = (−r_c − λΔt)/t.
        for f in FAMILIES {
            let rows = &mut self.rows[f.index()];
            for j in 0..rows.t.len() {
                if !rows.active[j] {
                    rows.dt[j] = 0.0;
                    rows.dlam[j] = 0.0;
                    continue;
                }
                let a_dz = match f {
                    Family::InputUpper => self.step_u[j],
                    Family::InputLower => -self.step_u[j],
                    Family::StateUpper => self.step_x[j] - self.step_s[j],
                    Family::StateLower => -self.step_x[j] - self.step_s[j],
                    Family::SlackNonneg => -self.step_s[j],
                };
                let dt = -rows.rp[j] - a_dz;
                rows.dt[j] = dt;
                rows.dlam[j] = (-rows.rc[j] - rows.lam[j] * dt) / rows.t[j];
            }
        }
    }

    /// Largest `α ≤ 1` with `t + αΔt ≥ 0` and `λ + αΔλ ≥ 0`.
    fn max_step(&self) -> f64 {
        let mut alpha: f64 = 1.0;
        for rows in &self.rows {
            for j in 0..rows.t.len() {
                if rows.active[j] {
                    if rows.dt[j] < 0.0 {
                        alpha = alpha.min(-rows.t[j] / rows.dt[j]);
                    }
                    if rows.dlam[j] < 0.0 {
                        alpha = alpha.min(-rows.lam[j] / rows.dlam[j]);
                    }
                }
            }
        }
        alpha
    }

    fn take_step(&mut self, alpha: f64) {
        for (v, d) in self.u.iter_mut().zip(&self.step_u) {
            *v += alpha * d;
        }
        for (v, d) in self.x.iter_mut().zip(&self.step_x) {
            *v += alpha * d;
        }
        for (v, d) in self.slack.iter_mut().zip(&self.step_s) {
            *v += alpha * d;
        }
        for rows in &mut self.rows {
            for j in 0..rows.t.len() {
                if rows.active[j] {
                    rows.t[j] += alpha * rows.dt[j];
                    rows.lam[j] += alpha * rows.dlam[j];
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DVector;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn stages(rng: &mut ChaCha8Rng, nx: usize, nu: usize, n: usize) -> Vec<Stage> {
        let mut m = |r: usize, c: usize, scale: f64| {
            DMatrix::from_fn(r, c, |_, _| scale * rng.random_range(-1.0..1.0))
        };
        (0..n)
            .map(|_| {
                let a = DMatrix::identity(nx, nx) + m(nx, nx, 0.1);
                Stage::new(a, m(nx, nu, 0.5), DVector::zeros(nx)).expect("finite stage")
            })
            .collect()
    }

    /// A factorization restarted at the last stage whose `D_u` changed gives the bits of a
    /// full one, and one with an unchanged `D_u` keeps them.
    #[test]
    fn restarted_factorization_gives_the_bits_of_a_full_one() {
        let (nx, nu, n) = (6, 3, 8);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let stages = stages(&mut rng, nx, nu, n);
        let weights = Weights::diagonal(&[1.0; 6], &[0.1; 3], &[4.0; 6]).expect("valid");
        let mut restarted = InteriorPoint::new(nx, nu, n);
        restarted.du_diag.fill(0.0);
        restarted.du_diag[2 * nu + 1] = 1e9;
        restarted
            .factor(&stages, &weights)
            .expect("positive definite");
        // Stages 0 … 3 change: the restart factors only those.
        for j in 0..4 * nu {
            restarted.du_diag[j] = if j % 2 == 0 { 1e12 } else { 0.0 };
        }
        let mut full = InteriorPoint::new(nx, nu, n);
        full.du_diag.copy_from_slice(&restarted.du_diag);
        restarted.p_entering[5].fill(f64::NAN);
        // Stage 5's P is not read again: poisoning it shows the restart skips it…
        restarted
            .factor(&stages, &weights)
            .expect("positive definite");
        full.factor(&stages, &weights).expect("positive definite");
        for i in 0..n {
            assert_eq!(restarted.kt[i], full.kt[i], "stage {i}");
            assert_eq!(restarted.s_inv_neg[i], full.s_inv_neg[i], "stage {i}");
        }
        // …and the same D_u again is no work at all.
        restarted.p_entering[3].fill(f64::NAN);
        restarted
            .factor(&stages, &weights)
            .expect("positive definite");
        assert_eq!(restarted.kt[0], full.kt[0]);
        // New stages (a new solve) factor in full.
        restarted.forget_factorization();
        restarted
            .factor(&stages, &weights)
            .expect("positive definite");
        assert_eq!(restarted.kt[0], full.kt[0]);
    }
}
