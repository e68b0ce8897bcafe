//! # recede-mpc: condensed LTI/LTV MPC, DARE/LQR and the receding-horizon loop
//!
//! Unconstrained linear-quadratic model predictive control in the condensed (dense) form
//! of the lesson "Receding-Horizon Principle", for the affine, possibly time-varying model
//!
//! ```text
//! x_{k+1} = A_k x_k + B_k u_k + d_k        (LTI: A_k = A, B_k = B, d_k = 0)
//! ```
//!
//! ## Prediction ([`Prediction`])
//!
//! ```text
//! X = A_bar x_k + B_bar U + d_bar,   X = [x_{k+1}; …; x_{k+N}],   U = [u_k; …; u_{k+N−1}]
//! Φ(s, t) = A_{s−1} ⋯ A_t,  Φ(t, t) = I
//! A_bar block i        = Φ(k+i+1, k)                          = A^{i+1}       (LTI)
//! B_bar block (i, j≤i) = Φ(k+i+1, k+j+1) B_{k+j}              = A^{i−j} B     (LTI)
//! d_bar block i        = Σ_{j≤i} Φ(k+i+1, k+j+1) d_{k+j}      = 0             (LTI)
//! ```
//! For an LTI model `A_bar`, `B_bar` are exactly the lesson's `𝒜`, `ℬ`. They are built
//! recursively (block row i = A_{k+i} · block row i−1), O(N²) block operations, never
//! with matrix powers.
//!
//! ## Cost and solution ([`CondensedMpc`])
//!
//! ```text
//! J_N = (x_k − r_k)ᵀQ(x_k − r_k) + Σ_{i=1}^{N−1} (x_{k+i} − r_{k+i})ᵀQ(x_{k+i} − r_{k+i})
//!       + (x_{k+N} − r_{k+N})ᵀP(x_{k+N} − r_{k+N}) + Σ_{i=0}^{N−1} u_{k+i}ᵀ R u_{k+i}
//!     = (x_k − r_k)ᵀQ(x_k − r_k) + (X − R_k)ᵀ Q_bar (X − R_k) + Uᵀ R_bar U
//! Q_bar = diag(Q, …, Q, P)   (N blocks),   R_bar = diag(R, …, R)   (N blocks)
//! H = B_barᵀ Q_bar B_bar + R_bar,   F = B_barᵀ Q_bar A_bar
//! U* = −H⁻¹ (F x_k + B_barᵀ Q_bar (d_bar − R_k))          (r = 0, d = 0: U* = −H⁻¹ F x_k)
//! u_k = S U*,   S = [I_nu 0 … 0],   K_N = −S H⁻¹ F        (u_k = K_N x_k)
//! V_N(x) = min_U J_N(x, U)
//! ```
//!
//! **Reference indexing.** The lesson stacks `R_k = [r_k; …; r_{k+N}]`, but `X` holds
//! `x_{k+1} … x_{k+N}`: the `i = 0` term `(x_k − r_k)ᵀQ(x_k − r_k)` does not depend on `U`.
//! Here `R_k = [r_{k+1}; …; r_{k+N}]` pairs with `X` block by block, so every `reference`
//! argument is the slice `r_{k+1} … r_{k+N}` (`reference[i] = r_{k+i+1}`); `r_k` enters only
//! [`CondensedMpc::value`].
//!
//! `H` is factored once (Cholesky); each solve is two `O((N·nu)²)` triangular solves and
//! [`CondensedMpc::solve_into`] allocates nothing.
//!
//! ## DARE and LQR ([`solve_dare`], [`lqr_gain`])
//!
//! ```text
//! P = AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA + Q,     K_∞ = −(R + BᵀPB)⁻¹BᵀPA   (u = K_∞ x)
//! ```
//! solved for the stabilizing `P` by structure-preserving doubling, with a Newton fallback
//! and Newton polishing (see [`solve_dare_with`]). With `P` = DARE as terminal weight,
//! `K_N = K_∞` for every `N`, and (lesson §6)
//! `V_N(x_{k+1}) − V_N(x_k) ≤ −(x_kᵀQx_k + u_kᵀRu_k)` along the closed loop
//! ([`check_lyapunov_decrease`]).
//!
//! ## Receding-horizon loop ([`receding`])
//!
//! measure `x_k` → reference window → solve → apply `u_k` → `k + 1`, with [`receding::Plant`],
//! [`receding::Controller`] and [`receding::ReferenceSource`] as the plug points.
//!
//! ## Constrained MPC ([`constrained`], [`ConstrainedMpc`])
//!
//! ```text
//! min_{U, s ≥ 0}  UᵀHU + 2(F x_k + B_barᵀ Q_bar (d_bar − R_k))ᵀU + ρ₁·1ᵀs + ρ₂·sᵀs
//! s.t.            u_min_i ≤ u_i ≤ u_max_i,   |u_i − u_{i−1}| ≤ Δ  (u_{−1} = u_prev)     (hard)
//!                 x_min_i − s ≤ x_{k+i+1} ≤ x_max_i + s                                (soft)
//! ```
//! a QP solved by Clarabel (interior point) or, on the sparse form, by recede's Riccati
//! solver ([`QpSolver::InteriorPoint`]: the unconstrained minimizer where it meets every
//! bound, an active-set method where only the input box is active, else an interior point
//! with one Riccati recursion per Newton step; O(N) per recursion). The ℓ1 slack penalty is exact (slacks vanish
//! whenever the state box is reachable, for ρ₁ above the constraint multipliers), so the QP
//! is feasible whenever the input box and rate limits are. A non-converged solve is an
//! outcome ([`QpStatus`]), not an error; [`Fallback`] applies the shifted last plan, then
//! the clamped LQR move. [`QpFormulation::Sparse`] poses the same QP with the states as
//! variables and the dynamics as equalities (same minimizer, faster at arm sizes).
//!
//! ## Riccati recursion ([`RiccatiMpc`])
//!
//! The same LTV problem (same `U*`) without condensing, by dynamic programming on
//! `V_i(x) = xᵀP_i x + 2 p_iᵀx + const`:
//!
//! ```text
//! P_N = P,  p_N = −P r_{k+N},   S_i = R + B_iᵀP_{i+1}B_i,   K_i = −S_i⁻¹ B_iᵀP_{i+1}A_i
//! P_i = Q + A_iᵀP_{i+1}(A_i + B_i K_i),   q_i = P_{i+1}d_i + p_{i+1},   k_i = −S_i⁻¹B_iᵀq_i
//! p_i = −Q r_{k+i} + (A_i + B_i K_i)ᵀq_i,   u_i = K_i x_i + k_i   (forward from x_0 = x_k)
//! ```
//! O(N) per update and solve (the condensed build is O(N²) and its factorization O(N³));
//! `K_0` is the condensed `K_N`, and with `P` = DARE (LTI) every `K_i = K_∞`. In a receding
//! horizon the window moves on by one stage per step: [`RiccatiMpc::shift`] takes in only
//! the stage that enters and refactors, with the same result as `update` on the new window.
//!
//! ## Limits and errors
//!
//! Every constructor checks its sizes before it allocates. A horizon (or reference window,
//! or fallback plan) is at most [`MAX_HORIZON`] = 100 000 steps, else
//! [`MpcError::TooLarge`]. The buffers a problem needs are added up with saturating
//! arithmetic and compared with [`MAX_WORKSPACE_BYTES`] = 4 GiB; more is
//! [`MpcError::TooMuchMemory`] with the bytes it would need. The condensed problem holds
//! `(N·nx)² + 3·(N·nu)² + 2·N²·nx·nu` numbers: at `nx = 14`, `nu = 7` it fits up to
//! `N = 997` (the constrained condensed QP up to `N = 826`), while [`RiccatiMpc`] and the
//! sparse QP grow as `O(N)` (about 7 kB per stage) and reach [`MAX_HORIZON`]. The record
//! of [`RecedingHorizonLoop::run`] counts too (`steps·(nx + nu)` numbers). So
//! [`receding::RecedingHorizonLoop::with_dims`] and [`receding::ConstantReference::zeros`]
//! return `Result`.
//!
//! Bad numbers are typed errors, checked where the data enters (constructors, `update`,
//! the solves' `x` and reference), never inside the per-step kernels: NaN/inf in a model,
//! weight, stage, state, reference or bound ([`MpcError::NonFinite`],
//! [`MpcError::NanBound`]); `R` not positive definite, `Q` or `P` not positive semidefinite;
//! shapes that disagree. Finite input whose products leave f64 is [`MpcError::Overflow`]
//! (a prediction over a strongly unstable model, `H` or a Riccati gain, a solution), never a
//! silent NaN. The DARE says why it failed: [`MpcError::NotStabilizable`], a unit-circle
//! mode that `Q` does not weight ([`MpcError::UndetectableMode`]; `Q = 0` on the lesson's
//! double integrator is one), weights too far apart for f64 ([`MpcError::DareOverflow`];
//! weights that are merely huge or tiny together solve exactly, the DARE being homogeneous),
//! or [`MpcError::DareNoConvergence`] with the residual. Numbers in messages print short
//! (`1e300`, not 301 digits).
//!
//! ## Notation
//!
//! | symbol | code | size |
//! |---|---|---|
//! | `nx`, `nu`, `N` | `nx()`, `nu()`, `horizon()` | state, input dimension, horizon |
//! | `A_k`, `B_k`, `d_k` | [`Stage`] `a`, `b`, `d` | nx×nx, nx×nu, nx |
//! | `A_bar`, `B_bar`, `d_bar` | [`Prediction`] `a_bar`, `b_bar`, `d_bar` | N·nx×nx, N·nx×N·nu, N·nx |
//! | `Q`, `R`, `P` | [`Weights`] `q`, `r`, `p` | nx×nx ⪰ 0, nu×nu ≻ 0, nx×nx ⪰ 0 |
//! | `Q_bar`, `R_bar` | `q_bar()`, `r_bar()` | N·nx×N·nx, N·nu×N·nu |
//! | `H`, `F` | `h()`, `f()` | N·nu×N·nu, N·nu×nx |
//! | `R_k` | `reference: &[DVector]` | N entries `r_{k+1} … r_{k+N}` |
//! | `U*`, `u_k` | `solve`, `first_move` | N·nu, nu |
//! | `K_N`, `K_∞`, `P` (DARE) | `k_n()`, [`Dare`] `k`, `p` | nu×nx, nu×nx, nx×nx |
//! | `V_N` | `value()` | scalar |
//!
//! ## Example: the lesson's 1-DOF joint
//!
//! ```
//! use recede_mpc::nalgebra::{DMatrix, DVector};
//! use recede_mpc::{CondensedMpc, Weights};
//!
//! let (ts, inertia) = (0.02, 1.0);
//! let a = DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0]);
//! let b = DMatrix::from_row_slice(2, 1, &[0.5 * ts * ts / inertia, ts / inertia]);
//! let weights = Weights::diagonal(&[10.0, 1.0], &[0.1], &[10.0, 1.0])?; // P = Q
//! let mpc = CondensedMpc::lti(&a, &b, &weights, 20)?;
//! let k_n = mpc.k_n();
//! assert!((k_n[(0, 0)] - -5.204859280197937).abs() < 1e-12);
//! assert!((k_n[(0, 1)] - -3.621290698565948).abs() < 1e-12);
//!
//! // u_k = K_N x_k is the first move of U*.
//! let x = DVector::from_vec(vec![0.5, 0.0]);
//! let u = mpc.first_move(&x, None)?;
//! assert!((u[0] - (&k_n * &x)[0]).abs() < 1e-12);
//! # Ok::<(), recede_mpc::MpcError>(())
//! ```

pub use nalgebra;

mod condensed;
pub mod constrained;
mod dare;
mod error;
mod limits;
mod linalg;
mod lyapunov;
mod prediction;
pub mod receding;
mod riccati;
mod weights;

pub use condensed::CondensedMpc;
pub use constrained::{
    ConstrainedMpc, ConstraintSet, Fallback, QpFormulation, QpSettings, QpSolution, QpSolver,
    QpStatus, StateIndex, StepOutcome,
};
pub use dare::{
    check_stabilizable, dare_residual, lqr_gain, solve_dare, solve_dare_with, Dare, DareOptions,
};
pub use error::MpcError;
pub use limits::{MAX_HORIZON, MAX_WORKSPACE_BYTES};
pub use lyapunov::{check_lyapunov_decrease, LyapunovCheck};
pub use prediction::{Prediction, Stage};
pub use receding::{
    ClosedLoop, ConstantReference, Controller, FnReference, LinearFeedback, LinearPlant, LoopError,
    Plant, RecedingHorizonLoop, ReferenceSource, SampledReference, StepRecord,
};
pub use riccati::RiccatiMpc;
pub use weights::Weights;

#[cfg(test)]
mod tests;
