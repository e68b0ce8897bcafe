//! The crate's error type.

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
    #[error("{what} is not symmetric (max |M - Mᵀ| = {asymmetry:e}); pass (M + Mᵀ)/2")]
    NotSymmetric { what: &'static str, asymmetry: f64 },
    /// A weight that must be positive semidefinite (Q, P) has a negative eigenvalue.
    #[error("{what} is not positive semidefinite (min eigenvalue {min_eigenvalue:e}); state and terminal weights must be ⪰ 0")]
    NotPositiveSemidefinite {
        what: &'static str,
        min_eigenvalue: f64,
    },
    /// A matrix that must be positive definite (R, H, R + BᵀPB) is not.
    #[error("{what} is not positive definite (min eigenvalue {min_eigenvalue:e}); use an input weight R ≻ 0 that is not negligible against BᵀQB")]
    NotPositiveDefinite {
        what: &'static str,
        min_eigenvalue: f64,
    },
    /// (A, B) has an uncontrollable mode with |λ| >= 1 (PBH test), so no stabilizing LQR exists.
    #[error("(A, B) is not stabilizable: the mode λ = {eigenvalue_re} + {eigenvalue_im}i (|λ| >= 1) is not reachable from B; actuate that mode or change the model")]
    NotStabilizable {
        eigenvalue_re: f64,
        eigenvalue_im: f64,
    },
    /// An iterative solver stopped before meeting its tolerance.
    #[error("no convergence after {iterations} iterations (relative residual {residual:e}); raise max_iterations or check the conditioning of the problem")]
    NoConvergence { iterations: usize, residual: f64 },
    /// The DARE has no stabilizing solution (typically a mode of A on the unit circle that Q does not see).
    #[error("the DARE has no stabilizing solution (closed-loop spectral radius {spectral_radius}); make every unit-circle mode of A visible in Q")]
    NoStabilizingSolution { spectral_radius: f64 },
    /// A bound of a constrained problem is NaN (absent bounds are ±inf, not NaN).
    #[error("{what}[{stage}][{index}] is NaN; use -inf/+inf for an absent bound")]
    NanBound {
        what: &'static str,
        stage: usize,
        index: usize,
    },
    /// A lower bound exceeds its upper bound (or a bound is +inf below / −inf above).
    #[error("{what}: stage {stage}, component {index} has lower bound {lower} > upper bound {upper} (or an unreachable infinite bound); pass lower <= upper")]
    InvalidBounds {
        what: &'static str,
        stage: usize,
        index: usize,
        lower: f64,
        upper: f64,
    },
    /// An input-rate limit is negative or NaN.
    #[error(
        "du_max[{index}] = {value} is not a valid rate limit; use a value >= 0 (+inf for none)"
    )]
    InvalidRateLimit { index: usize, value: f64 },
    /// A solver setting is out of range.
    #[error("setting {what} = {value} is out of range; {hint}")]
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
    /// An operation that the current configuration does not support.
    #[error("{what} is not supported; {hint}")]
    Unsupported {
        what: &'static str,
        hint: &'static str,
    },
}
