//! The crate's error type.

use crate::limits::{ByteSize, Num};

/// Everything that can go wrong when building or solving an MPC problem or a DARE.
///
/// Shapes are `(rows, columns)`; vectors are reported as `(len, 1)`.
#[non_exhaustive]
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MpcError {
    /// A matrix or vector has the wrong shape.
    #[error(
        "{what} has shape {got:?} but {expected:?} is required; pass a matrix of the model's size"
    )]
    DimensionMismatch {
        what: &'static str,
        expected: (usize, usize),
        got: (usize, usize),
    },
    /// One stage of an LTV model has the wrong shape (all stages must share nx and nu).
    #[error("stage {stage}: {what} has shape {got:?} but {expected:?} is required; all stages must share nx and nu")]
    StageDimensionMismatch {
        stage: usize,
        what: &'static str,
        expected: (usize, usize),
        got: (usize, usize),
    },
    /// A stage `(A, B, d)` failed the checks of [`Stage::new`](crate::Stage::new).
    #[error("invalid stage: {0}")]
    InvalidStage(#[from] recede_zoh::ZohError),
    /// A dimension (nx or nu) is zero.
    #[error("{what} is empty; the model needs at least one state and one input")]
    EmptyDimension { what: &'static str },
    /// The prediction horizon is zero.
    #[error("the horizon is 0; use a horizon N >= 1")]
    ZeroHorizon,
    /// An LTV model was given no stages.
    #[error("no stages given; an LTV prediction needs one stage (A_k, B_k, d_k) per horizon step")]
    EmptyStages,
    /// A matrix or vector holds NaN or an infinity.
    #[error("{what} contains NaN or an infinity; check the model or measurement that produced it")]
    NonFinite { what: &'static str },
    /// A weight that must be symmetric is not.
    #[error("{what} is not symmetric (max |M - Mᵀ| = {}); pass (M + Mᵀ)/2", Num(*asymmetry))]
    NotSymmetric { what: &'static str, asymmetry: f64 },
    /// A weight that must be positive semidefinite (Q, P) has a negative eigenvalue.
    #[error("{what} is not positive semidefinite (min eigenvalue {}); state and terminal weights must be ⪰ 0", Num(*min_eigenvalue))]
    NotPositiveSemidefinite {
        what: &'static str,
        min_eigenvalue: f64,
    },
    /// A matrix that must be positive definite (R, H, R + BᵀPB) is not.
    #[error("{what} is not positive definite (min eigenvalue {}); use an input weight R ≻ 0 that is not negligible against BᵀQB", Num(*min_eigenvalue))]
    NotPositiveDefinite {
        what: &'static str,
        min_eigenvalue: f64,
    },
    /// (A, B) has an uncontrollable mode with |λ| >= 1 (PBH test), so no stabilizing LQR exists.
    #[error("(A, B) is not stabilizable: the mode λ = {} + {}i (|λ| >= 1) is not reachable from B; actuate that mode or change the model", Num(*eigenvalue_re), Num(*eigenvalue_im))]
    NotStabilizable {
        eigenvalue_re: f64,
        eigenvalue_im: f64,
    },
    /// An iterative solver stopped before meeting its tolerance.
    #[error("no convergence after {iterations} iterations (relative residual {}); raise max_iterations or check the conditioning of the problem", Num(*residual))]
    NoConvergence { iterations: usize, residual: f64 },
    /// The DARE has no stabilizing solution (typically a mode of A on the unit circle that Q does not see).
    #[error("the DARE has no stabilizing solution (closed-loop spectral radius {}); make every unit-circle mode of A visible in Q", Num(*spectral_radius))]
    NoStabilizingSolution { spectral_radius: f64 },
    /// A bound of a constrained problem is NaN (absent bounds are ±inf, not NaN).
    #[error("{what}[{stage}][{index}] is NaN; use -inf/+inf for an absent bound")]
    NanBound {
        what: &'static str,
        stage: usize,
        index: usize,
    },
    /// A lower bound exceeds its upper bound (or a bound is +inf below / −inf above).
    #[error("{what}: stage {stage}, component {index} has lower bound {} > upper bound {} (or an unreachable infinite bound); pass lower <= upper", Num(*lower), Num(*upper))]
    InvalidBounds {
        what: &'static str,
        stage: usize,
        index: usize,
        lower: f64,
        upper: f64,
    },
    /// An input-rate limit is negative or NaN.
    #[error(
        "du_max[{index}] = {} is not a valid rate limit; use a value >= 0 (+inf for none)",
        Num(*value)
    )]
    InvalidRateLimit { index: usize, value: f64 },
    /// A solver setting is out of range.
    #[error("setting {what} = {} is out of range; {hint}", Num(*value))]
    InvalidSetting {
        what: &'static str,
        value: f64,
        hint: &'static str,
    },
    /// A constrained problem was solved before any model was set.
    #[error("no prediction model is set; call update(stages) or update_from_condensed(mpc) before solve")]
    ModelNotSet,
    /// A condensed problem built with other weights was passed to a constrained problem.
    #[error("the condensed problem's {what} differs from the weights the constrained problem was built with; build both with the same Weights")]
    WeightsMismatch { what: &'static str },
    /// The QP solver rejected the problem data it was built from.
    #[error("the QP solver rejected its setup: {reason}")]
    QpSetup { reason: String },
    /// A size is beyond its documented maximum (e.g. a horizon above
    /// [`MAX_HORIZON`](crate::MAX_HORIZON)); checked before anything is allocated.
    #[error("{what} = {value} is more than the maximum {max}; {hint}")]
    TooLarge {
        what: &'static str,
        value: usize,
        max: usize,
        hint: &'static str,
    },
    /// The buffers of a problem of these sizes would exceed
    /// [`MAX_WORKSPACE_BYTES`](crate::MAX_WORKSPACE_BYTES) (`bytes` saturates at
    /// `u64::MAX`); checked before anything is allocated.
    #[error(
        "{what} for nx = {nx}, nu = {nu}, N = {horizon} would need at least {}, more than the \
         budget of {} (recede_mpc::MAX_WORKSPACE_BYTES); {hint}",
        ByteSize(*bytes),
        ByteSize(*max)
    )]
    TooMuchMemory {
        what: &'static str,
        nx: usize,
        nu: usize,
        horizon: usize,
        bytes: u64,
        max: u64,
        hint: &'static str,
    },
    /// Finite input produced NaN or an infinity (products beyond the range of f64).
    #[error("{what} overflowed to NaN/inf in f64; {hint}")]
    Overflow {
        what: &'static str,
        hint: &'static str,
    },
    /// An eigenvalue or singular value computation failed (did not converge or gave NaN,
    /// which finite input of moderate magnitude does not cause).
    #[error("the eigen- or singular values of {what} could not be computed; check it for entries of extreme magnitude (their products overflow f64)")]
    EigenFailure { what: &'static str },
    /// The DARE has no stabilizing solution because a mode of `A` on the unit circle does
    /// not appear in the cost: `(A, Q^½)` is not detectable there (`Q = 0` is the extreme case).
    #[error(
        "the DARE has no stabilizing solution: the mode λ = {} + {}i of A is on the unit \
         circle and Q does not weight it (Q v = 0 for its eigenvector v; with Q = 0 no state \
         is weighted), so leaving it alone costs nothing and no feedback is optimal; give Q \
         weight on that mode (e.g. Q ≻ 0)",
        Num(*eigenvalue_re),
        Num(*eigenvalue_im)
    )]
    UndetectableMode {
        eigenvalue_re: f64,
        eigenvalue_im: f64,
    },
    /// The DARE iteration produced NaN or an infinity from finite input: the weights (or the
    /// model) are beyond what products in f64 can carry.
    #[error(
        "the DARE iteration overflowed to NaN/inf (largest entries: Q {}, R {}, A {}, B {}); \
         the weights are out of range: only the ratio of Q to R matters, so bring it within \
         ~1e±100 (and check A, B for wrong units)",
        Num(*q_max),
        Num(*r_max),
        Num(*a_max),
        Num(*b_max)
    )]
    DareOverflow {
        q_max: f64,
        r_max: f64,
        a_max: f64,
        b_max: f64,
    },
    /// The DARE iteration stopped before its tolerance.
    #[error(
        "the DARE did not converge in {iterations} iterations (relative residual {}): the \
         problem is ill-conditioned, typically a closed-loop mode near the unit circle that Q \
         weights very little against R; raise Q on the slow modes (or lower R), or raise \
         DareOptions::max_iterations",
        Num(*residual)
    )]
    DareNoConvergence { iterations: usize, residual: f64 },
    /// An operation that the current configuration does not support.
    #[error("{what} is not supported; {hint}")]
    Unsupported {
        what: &'static str,
        hint: &'static str,
    },
}
