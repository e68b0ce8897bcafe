//! Zero-order-hold (ZOH) discretization of continuous linear dynamics by the matrix exponential.
//!
//! # Equations
//!
//! A continuous model with an affine term (the linearization of `ẋ = f(x, u)` about a point
//! that is not an equilibrium),
//!
//! ```text
//! ẋ(t) = Ac x(t) + Bc u(t) + c,
//! ```
//!
//! driven by an input held constant over each sample period, `u(t) = u_k` for
//! `t ∈ [k·Ts, (k+1)·Ts)`, is exactly
//!
//! ```text
//! x_{k+1} = A x_k + B u_k + d,
//! A = e^{Ac·Ts},   B = ∫₀^Ts e^{Ac·s} ds · Bc,   d = ∫₀^Ts e^{Ac·s} ds · c.
//! ```
//!
//! All three come from one exponential of the augmented `(nx+nu+1)×(nx+nu+1)` matrix
//! (Van Loan 1978): with `M = [[Ac, Bc, c], [0, 0, 0], [0, 0, 0]]`,
//!
//! ```text
//! exp(M·Ts) = [[A, B, d],
//!              [0, I, 0],
//!              [0, 0, 1]].
//! ```
//!
//! No inverse of `Ac` is needed, so singular `Ac` (every mechanical system: `Ac = [[0, I], …]`)
//! is fine. For the double integrator `Ac = [[0, 1], [0, 0]]`, `Bc = [0; 1/I]` the series
//! terminates and gives exactly `A = [[1, Ts], [0, 1]]`, `B = [Ts²/(2I); Ts/I]`.
//!
//! # Matrix exponential
//!
//! [`expm`] is scaling and squaring with diagonal Padé approximants (Higham 2005), with the
//! degree and scaling chosen as in Al-Mohy & Higham 2009, the algorithm behind SciPy's
//! `scipy.linalg.expm`:
//!
//! ```text
//! e^M = (r_m(2⁻ˢ M))^(2ˢ),   r_m(X) = q_m(X)⁻¹ p_m(X),   p_m(X) = Σ_{j=0}^{m} b_j X^j,   q_m(X) = p_m(−X).
//! ```
//!
//! Splitting `p_m = U + V` into its odd part `U` and even part `V` gives `q_m = V − U` and
//! `r_m = I + 2 (V − U)⁻¹ U`, solved by LU with partial pivoting. The degree
//! `m ∈ {3, 5, 7, 9, 13}` is the smallest with `η_m < θ_m` and `ℓ_m = 0` (below), where
//! `η = max(‖M^{2p}‖₁^{1/(2p)}, ‖M^{2p+2}‖₁^{1/(2p+2)})` (exact 1-norms of the even powers the
//! approximant needs anyway) and `θ₃ = 1.50e-2`, `θ₅ = 2.54e-1`, `θ₇ = 9.50e-1`,
//! `θ₉ = 2.10`, `θ₁₃ = 4.25` bound the backward error by the unit roundoff 2⁻⁵³. Only
//! `m = 13` scales: `s = ⌈log₂(η₁₃/θ₁₃)⌉`, plus Al-Mohy & Higham's correction `ℓ_m` for
//! strongly non-normal matrices, evaluated from `‖|M|^{2m+1}‖₁` (the 1-norm, as SciPy's C
//! code does; `tests.rs` checks the choice against these θ_m as literals and against SciPy's
//! `pick_pade_structure` on matrices where 1- and ∞-norms choose differently). The powers
//! `M⁴` and `M⁶` behind `η` for `m = 3, 5` are formed only when the choice needs them:
//! `‖M⁴‖ ≤ ‖M²‖²` and `‖M⁶‖ ≤ ‖M⁴‖‖M²‖` bound `η` from above, and a bound below `θ_m` makes
//! the same choice as the exact `η`. ZOH at a 1 kHz sample time is `m = 3` from `M²` alone (the
//! Panda's `M·Ts` has `‖M²‖^½ ≈ 0.013`). A diagonal `M` is
//! exponentiated entrywise; for triangular `M` (the augmented matrix of a triangular `Ac`,
//! e.g. a chain of integrators) the diagonal `e^{2⁻ⁱλ_j}` and first off-diagonal
//! `2⁻ⁱt_{j,j+1}·(e^{2⁻ⁱλ_{j+1}} − e^{2⁻ⁱλ_j})/(2⁻ⁱ(λ_{j+1} − λ_j))` are rewritten in closed form
//! after every squaring (Al-Mohy & Higham 2009, Code Fragment 2.1), which keeps stiff
//! triangular input accurate. The result is checked: a non-finite exponential is
//! [`ZohError::Overflow`], never a silent `inf`/`NaN`; so is `‖M‖ > 2⁵⁰` (for ZOH
//! `‖Ac‖·Ts ≳ 10¹⁵`) or `s > 64`: input no physical model produces.
//!
//! Agreement with SciPy 1.17 (`tests/zoh_scipy.rs`, 119 seeded matrices of sizes 2–22),
//! relative Frobenius difference per family, asserted at ~3× the measured worst: ordinary
//! (‖M‖ ≤ 8) ≤ 1.5e-14 (measured 4.9e-15), augmented ZOH ≤ 2e-15 (6.1e-16), ‖M‖ ≈ 1e2–1e3
//! and stiff (eigenvalues −1e-3…−1e4) ≤ 1e-12 (3.5e-13, the size of either code's own error
//! for those condition numbers).
//!
//! # The structure of `M`
//!
//! The rows `nx..` of `M` are zero, and so are those of every power of `M`; the Padé
//! denominator `V − U` is `[[X, Y], [0, b₀I]]`. [`Zoh`] therefore multiplies only the first
//! `nx` rows (`nx·n²` instead of `n³` multiply-adds, `n = nx + nu + 1`), factors only the
//! `nx×nx` block `X`, and squares `[[Φ, Γ], [0, I]]` as `[Φ·[Φ Γ] + [0 Γ]; 0 I]`. What is
//! left out are products with those zeros: the result equals [`expm`] of the full `M` bit
//! for bit (`tests.rs` checks 60 models over every Padé degree, with and without
//! squarings).
//!
//! # Mechanical systems: [`SecondOrderZoh`]
//!
//! The linearization of an arm in tangent space, `x = (q, v)`, has `Ac = [[0, I], [Aq, Av]]`,
//! `Bc = [[0], [Bv]]` (and `c = [0; cv]`). The first `nv` rows of `X = M·Ts` are then
//! `Ts·[0, I, 0]`, so the rows `nv..2nv` of its powers, `Z_k`, follow a two-term recurrence,
//! and the first rows of `X^k` are `Ts·Z_{k−1}`:
//!
//! ```text
//! Z_0 = [0, I, 0],  Z_1 = Ts·[Aq, Av, Bv, cv],  Z_k = (Ts²·Aq) Z_{k−2} + (Ts·Av) Z_{k−1},
//! e^X = I + Σ_{k≥1} [Ts·Z_{k−1}; Z_k] / k!      (first 2nv rows).
//! ```
//!
//! A power costs `2·nv²·W` multiply-adds (`W = 2nv + nu (+1)`) instead of the `2nv·W²` of a
//! dense product, and the Taylor sum needs no linear solve. With `ρ = ‖Ts·Ac‖₁ ≤ 1` the sum
//! stops at the first degree at which a rigorous column-wise tail bound
//! (`ρ·‖term‖₁/(m+1)/(1 − ρ/(m+2))`) is below `u = 2⁻⁵³` of the column: every column of `A`,
//! `B`, `d` is truncated below the unit roundoff relative to itself. Other input (no such
//! blocks, or `ρ > 1`, where scaling and squaring is what keeps the exponential accurate)
//! runs the general [`Zoh`], bit for bit; [`SecondOrderZoh::last_degree`] says which ran.
//! Against a dense Taylor series of the whole augmented matrix (52 seeded models, `nv` 1–20,
//! `ρ` 1e-4 … 1): every column within 0.6ε = 1.3e-16 relative (measured 0.19ε = 4.2e-17;
//! the rounding analysis of both sums at `ρ ≤ 1` allows 16ε), and within 8ε of the Padé ZOH
//! (measured 2.5ε = 5.6e-16). The tracker and the prefetch thread use it for every stage;
//! `cargo bench -p recede-zoh` compares it with [`Zoh`] on the tracker's shapes.
//!
//! # Workspaces
//!
//! [`Zoh`] and [`SecondOrderZoh`] (and [`Expm`]) allocate all buffers in `new`; both
//! implement [`Discretize`], whose `*_into` calls then allocate nothing, and write a
//! [`Stage`] `(A, B, d)` or its three blocks. The matrix products and the LU solve are the
//! square kernels of `recede-linalg` (nalgebra's dynamic `gemm` allocates a packing buffer
//! per call), compiled twice, for the baseline target and for AVX2 (picked at run time);
//! Rust does not contract `a·b + c` into an FMA, so both round identically. Products run in 8 × 4 register tiles
//! (eight independent sums in flight). The Padé solve substitutes the right-hand sides as
//! rows, one vector loop over all columns per row update; each entry sees the operations
//! of a column-by-column substitution in the same order. `|M|·w` sums 16 rows
//! in registers and the 1-norm runs down four columns at once. The allocating functions
//! [`discretize`], [`discretize_affine`] and [`expm`] build a fresh workspace and run the same
//! code.
//!
//! # Limits and errors
//!
//! Every constructor checks its size before it allocates: a workspace is at most
//! [`MAX_DIMENSION`] = 4096 in `n = nx + nu + 1` (ten `n×n` buffers, 1.3 GiB at the limit;
//! an arm has `n = 3·dof + 1`), and a larger size, or one whose sum overflows `usize`, is
//! [`ZohError::TooLarge`] naming the size, the value and the limit. [`Zoh::new`],
//! [`SecondOrderZoh::new`], [`Expm::new`] and [`Stage::zeros`] therefore return `Result`.
//! Bad numbers are errors too: `Ts` that is not finite and `> 0`
//! ([`ZohError::InvalidSampleTime`]), NaN or ±inf in `Ac`, `Bc`, `c` or `M`
//! ([`ZohError::NonFinite`], with the entry), and finite input whose exponential is not
//! finite or would need more than 64 squarings ([`ZohError::Overflow`]): no call loops, and
//! none returns `inf` or NaN.
//!
//! # Notation
//!
//! | math      | code       | meaning                                              |
//! |-----------|------------|------------------------------------------------------|
//! | `nx`      | `nx`       | number of states                                     |
//! | `nu`      | `nu`       | number of inputs                                     |
//! | `Ts`      | `ts`       | sample time (s), finite and > 0                      |
//! | `Ac`      | `ac`       | continuous state matrix, `nx×nx`                     |
//! | `Bc`      | `bc`       | continuous input matrix, `nx×nu`                     |
//! | `c`       | `c`        | continuous affine term, length `nx`                  |
//! | `A`       | `a`        | discrete state matrix `e^{Ac·Ts}`, `nx×nx`           |
//! | `B`       | `b`        | discrete input matrix, `nx×nu`                       |
//! | `d`       | `d`        | discrete affine term, length `nx`                    |
//! | `M`       | —          | augmented matrix, `(nx+nu+1)×(nx+nu+1)`              |
//! | `m`, `s`  | —          | Padé degree, number of squarings                     |
//! | `θ_m`     | `THETA`    | largest `η` for which degree `m` is accurate         |
//! | `nv`      | `nv`       | velocities of a mechanical model (`nx = 2nv`)        |
//! | `Aq`, `Av`, `Bv` | —   | the blocks `∂q̈/∂q`, `∂q̈/∂v`, `∂q̈/∂u` of `Ac`, `Bc`   |
//! | `Z_k`     | `z`        | rows `nv..2nv` of `(M·Ts)^k`                         |
//! | `ρ`       | `rho`      | `‖Ts·Ac‖₁`                                            |
//!
//! # Example
//!
//! The lesson's 1-DOF joint (`Ts = 0.02`, `I = 1`):
//!
//! ```
//! use recede_zoh::{discretize, nalgebra::dmatrix};
//!
//! let (ts, inertia) = (0.02, 1.0);
//! let ac = dmatrix![0.0, 1.0; 0.0, 0.0];
//! let bc = dmatrix![0.0; 1.0 / inertia];
//! let zoh = discretize(&ac, &bc, ts)?;
//! // Exactly, bit for bit.
//! assert_eq!(zoh.a, dmatrix![1.0, ts; 0.0, 1.0]);
//! assert_eq!(zoh.b, dmatrix![ts * ts / (2.0 * inertia); ts / inertia]);
//! # Ok::<(), recede_zoh::ZohError>(())
//! ```

pub use nalgebra;

mod display;
mod expm;
pub mod second_order;
mod stage;

use crate::display::Num;
pub use crate::expm::Expm;
use crate::expm::{all_finite, check_finite, check_shape};
pub use crate::second_order::SecondOrderZoh;
pub use crate::stage::{Discretize, Stage};
use nalgebra::{DMatrix, DVector};

/// Largest size `n` of a matrix exponential workspace: `n = nx + nu + 1` for [`Zoh`] (the
/// augmented matrix), `2·nv + nu + 1` for [`SecondOrderZoh`], `n` for [`Expm`]. A
/// workspace holds ten `n×n` buffers (`80·n²` bytes, 1.3 GiB at the limit) and one
/// exponential costs about `20·n³` flops (minutes at the limit); an arm's linearization has
/// `n = 3·dof + 1` (22 for a 7-DOF arm). Larger sizes are [`ZohError::TooLarge`], checked
/// before anything is allocated.
pub const MAX_DIMENSION: usize = 4096;

/// Everything that can go wrong when discretizing.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ZohError {
    /// The sample time is zero, negative, NaN or infinite.
    #[error("sample time ts = {} is invalid: it must be finite and > 0 (seconds)", Num(*ts))]
    InvalidSampleTime {
        /// The rejected sample time.
        ts: f64,
    },
    /// A matrix that must be square is not.
    #[error("{what} must be square, but it is {rows}×{cols}")]
    NotSquare {
        /// Which argument.
        what: &'static str,
        /// Its number of rows.
        rows: usize,
        /// Its number of columns.
        cols: usize,
    },
    /// An argument does not have the shape the others imply.
    #[error(
        "{what} is {}×{}, expected {}×{} (Ac is nx×nx, Bc nx×nu, c and d length nx)",
        got.0, got.1, expected.0, expected.1
    )]
    DimensionMismatch {
        /// Which argument.
        what: &'static str,
        /// Expected `(rows, cols)`.
        expected: (usize, usize),
        /// Actual `(rows, cols)`.
        got: (usize, usize),
    },
    /// An entry is NaN or infinite.
    #[error("{what}[({row}, {col})] is not finite (NaN or ±inf); every entry must be finite")]
    NonFinite {
        /// Which argument.
        what: &'static str,
        /// Row of the first offending entry (column-major scan).
        row: usize,
        /// Its column.
        col: usize,
    },
    /// The exponential is not representable (or would need absurd scaling).
    #[error(
        "matrix exponential is not finite in f64: the exponentiated matrix (for ZOH the \
         augmented [[Ac, Bc, c], [0, 0, 0]]·Ts) has 1-norm {norm_ts:e}; reduce Ts, or check Ac \
         for wrong units or very fast unstable modes"
    )]
    Overflow {
        /// 1-norm of the matrix that was exponentiated (the augmented `M·Ts` for ZOH).
        norm_ts: f64,
    },
    /// A workspace size is beyond [`MAX_DIMENSION`] (or overflows `usize`).
    #[error(
        "{what} = {value} is more than the maximum {max} (recede_zoh::MAX_DIMENSION): the \
         workspace would hold ten n×n matrices (80·n² bytes) and one exponential costs ~20·n³ \
         flops; discretize a smaller model (e.g. its decoupled blocks one by one)"
    )]
    TooLarge {
        /// Which size, e.g. `"nx + nu + 1"`.
        what: &'static str,
        /// Its value (`usize::MAX` when the sum itself overflows).
        value: usize,
        /// The limit, [`MAX_DIMENSION`].
        max: usize,
    },
}

/// Checks a workspace size `n` against [`MAX_DIMENSION`] before anything is allocated.
pub(crate) fn check_dimension(what: &'static str, n: usize) -> Result<usize, ZohError> {
    if n > MAX_DIMENSION {
        Err(ZohError::TooLarge {
            what,
            value: n,
            max: MAX_DIMENSION,
        })
    } else {
        Ok(n)
    }
}

/// `nx + nu + 1`, the augmented size, saturating (a saturated sum fails [`check_dimension`]).
pub(crate) fn augmented_size(nx: usize, nu: usize) -> usize {
    nx.saturating_add(nu).saturating_add(1)
}

/// Matrix exponential `e^m` (allocating; see [`Expm`] for the reusable workspace).
///
/// Errors: [`ZohError::NotSquare`], [`ZohError::TooLarge`], [`ZohError::NonFinite`],
/// [`ZohError::Overflow`].
pub fn expm(m: &DMatrix<f64>) -> Result<DMatrix<f64>, ZohError> {
    check_square("m", m)?;
    let mut expm = Expm::new(m.nrows())?;
    let mut out = DMatrix::zeros(m.nrows(), m.ncols());
    expm.expm_into(m, &mut out)?;
    Ok(out)
}

/// ZOH discretization `(Ac, Bc, Ts) → (A, B)` (the stage's `d` is zero); sizes are taken from
/// `ac` and `bc`.
pub fn discretize(ac: &DMatrix<f64>, bc: &DMatrix<f64>, ts: f64) -> Result<Stage, ZohError> {
    let (nx, nu) = sizes(ac, bc)?;
    let mut zoh = Zoh::new(nx, nu)?;
    let mut stage = Stage::zeros(nx, nu)?;
    zoh.discretize_into(ac, bc, ts, &mut stage.a, &mut stage.b)?;
    Ok(stage)
}

/// ZOH discretization with affine term `(Ac, Bc, c, Ts) → (A, B, d)`.
pub fn discretize_affine(
    ac: &DMatrix<f64>,
    bc: &DMatrix<f64>,
    c: &DVector<f64>,
    ts: f64,
) -> Result<Stage, ZohError> {
    let (nx, nu) = sizes(ac, bc)?;
    let mut zoh = Zoh::new(nx, nu)?;
    let mut stage = Stage::zeros(nx, nu)?;
    zoh.discretize_stage_into(ac, bc, c, ts, &mut stage)?;
    Ok(stage)
}

/// Allocation-free workspace for a fixed `(nx, nu)`: `new` allocates,
/// [`Discretize::discretize_affine_into`] reuses.
///
/// ```
/// use recede_zoh::{nalgebra::{dmatrix, dvector, DMatrix, DVector}, Discretize, Zoh};
///
/// // Damped joint ẍ = −2ẋ + τ + 0.5 (constant drift), Ts = 10 ms.
/// let mut zoh = Zoh::new(2, 1)?;
/// let (mut a, mut b, mut d) = (DMatrix::zeros(2, 2), DMatrix::zeros(2, 1), DVector::zeros(2));
/// let (ac, bc, c) = (dmatrix![0.0, 1.0; 0.0, -2.0], dmatrix![0.0; 1.0], dvector![0.0, 0.5]);
/// zoh.discretize_affine_into(&ac, &bc, &c, 0.01, &mut a, &mut b, &mut d)?;
/// // The drift enters like a constant input: d = B·0.5 (exactly: scaling a column by a power
/// // of two commutes with every rounding).
/// assert_eq!(d, &b * 0.5);
/// assert!((a[(1, 1)] - (-0.02f64).exp()).abs() < 1e-16);
/// # Ok::<(), recede_zoh::ZohError>(())
/// ```
#[derive(Debug, Clone)]
pub struct Zoh {
    nx: usize,
    nu: usize,
    expm: Expm,
}

impl Zoh {
    /// Allocates a workspace for `nx` states and `nu` inputs.
    ///
    /// Errors: [`ZohError::TooLarge`] when `nx + nu + 1 > MAX_DIMENSION`.
    pub fn new(nx: usize, nu: usize) -> Result<Self, ZohError> {
        let n = check_dimension("nx + nu + 1", augmented_size(nx, nu))?;
        Ok(Self {
            nx,
            nu,
            // M·Ts = [[Ac, Bc, c], [0, 0, 0]]·Ts: rows nx.. are zero.
            expm: Expm::with_zero_rows(n, nx)?,
        })
    }

    /// `A`, `B` (and `d`, for `c = Some`) for input that [`check_inputs`] (and, with `c`, the
    /// shapes of `c` and `d`) accepted; [`SecondOrderZoh`] falls back to it after its own
    /// checks.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn exponentiate(
        &mut self,
        ac: &DMatrix<f64>,
        bc: &DMatrix<f64>,
        c: Option<&DVector<f64>>,
        ts: f64,
        a: &mut DMatrix<f64>,
        b: &mut DMatrix<f64>,
        d: Option<&mut DVector<f64>>,
    ) -> Result<(), ZohError> {
        let (nx, nu) = (self.nx, self.nu);

        // M·Ts, column-major: columns 0..nx = [Ac; 0]·Ts, nx..nx+nu = [Bc; 0]·Ts, last = [c; 0]·Ts.
        let n = self.expm.n();
        let m = &mut self.expm.m;
        m.fill(0.0);
        for (j, col) in ac.as_slice().chunks_exact(nx.max(1)).take(nx).enumerate() {
            for (dst, x) in m[j * n..j * n + nx].iter_mut().zip(col) {
                *dst = x * ts;
            }
        }
        for (j, col) in bc.as_slice().chunks_exact(nx.max(1)).take(nu).enumerate() {
            for (dst, x) in m[(nx + j) * n..(nx + j) * n + nx].iter_mut().zip(col) {
                *dst = x * ts;
            }
        }
        if let Some(c) = c {
            let last = (nx + nu) * n;
            for (dst, x) in m[last..last + nx].iter_mut().zip(c.iter()) {
                *dst = x * ts;
            }
        }
        // Ac·Ts may overflow for extreme but finite input.
        if !all_finite(m) {
            return Err(ZohError::Overflow {
                norm_ts: f64::INFINITY,
            });
        }
        self.expm.compute()?;

        let e = &self.expm.u;
        for (j, col) in a
            .as_mut_slice()
            .chunks_exact_mut(nx.max(1))
            .take(nx)
            .enumerate()
        {
            col.copy_from_slice(&e[j * n..j * n + nx]);
        }
        for (j, col) in b
            .as_mut_slice()
            .chunks_exact_mut(nx.max(1))
            .take(nu)
            .enumerate()
        {
            col.copy_from_slice(&e[(nx + j) * n..(nx + j) * n + nx]);
        }
        if let Some(d) = d {
            let last = (nx + nu) * n;
            d.as_mut_slice().copy_from_slice(&e[last..last + nx]);
        }
        Ok(())
    }
}

impl Discretize for Zoh {
    fn nx(&self) -> usize {
        self.nx
    }

    fn nu(&self) -> usize {
        self.nu
    }

    #[allow(clippy::too_many_arguments)]
    fn discretize_affine_into(
        &mut self,
        ac: &DMatrix<f64>,
        bc: &DMatrix<f64>,
        c: &DVector<f64>,
        ts: f64,
        a: &mut DMatrix<f64>,
        b: &mut DMatrix<f64>,
        d: &mut DVector<f64>,
    ) -> Result<(), ZohError> {
        let nx = self.nx;
        check_shape("c", c, (nx, 1))?;
        check_shape("d (output)", d, (nx, 1))?;
        check_inputs(nx, self.nu, ac, bc, Some(c), ts, a, b)?;
        self.exponentiate(ac, bc, Some(c), ts, a, b, Some(d))
    }

    /// Without the affine term: `c = 0`, same code path.
    fn discretize_into(
        &mut self,
        ac: &DMatrix<f64>,
        bc: &DMatrix<f64>,
        ts: f64,
        a: &mut DMatrix<f64>,
        b: &mut DMatrix<f64>,
    ) -> Result<(), ZohError> {
        check_inputs(self.nx, self.nu, ac, bc, None, ts, a, b)?;
        self.exponentiate(ac, bc, None, ts, a, b, None)
    }
}

/// The checks of a ZOH call for `nx` states and `nu` inputs, in the order that decides which
/// error is reported: sample time, shapes (inputs, then outputs), finiteness.
#[allow(clippy::too_many_arguments)]
pub(crate) fn check_inputs(
    nx: usize,
    nu: usize,
    ac: &DMatrix<f64>,
    bc: &DMatrix<f64>,
    c: Option<&DVector<f64>>,
    ts: f64,
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
) -> Result<(), ZohError> {
    if !(ts.is_finite() && ts > 0.0) {
        return Err(ZohError::InvalidSampleTime { ts });
    }
    check_square("ac", ac)?;
    check_shape("ac", ac, (nx, nx))?;
    check_shape("bc", bc, (nx, nu))?;
    check_shape("a (output)", a, (nx, nx))?;
    check_shape("b (output)", b, (nx, nu))?;
    check_finite("ac", ac)?;
    check_finite("bc", bc)?;
    if let Some(c) = c {
        check_finite("c", c)?;
    }
    Ok(())
}

fn check_square(what: &'static str, m: &DMatrix<f64>) -> Result<(), ZohError> {
    if m.is_square() {
        Ok(())
    } else {
        Err(ZohError::NotSquare {
            what,
            rows: m.nrows(),
            cols: m.ncols(),
        })
    }
}

/// `(nx, nu)` implied by `ac` (square) and `bc` (its columns).
fn sizes(ac: &DMatrix<f64>, bc: &DMatrix<f64>) -> Result<(usize, usize), ZohError> {
    check_square("ac", ac)?;
    let (nx, nu) = (ac.nrows(), bc.ncols());
    check_shape("bc", bc, (nx, nu))?;
    Ok((nx, nu))
}

#[cfg(test)]
mod tests;
