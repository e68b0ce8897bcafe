//! Dense linear algebra for the small, fixed-shape problems of receding-horizon control:
//! the products and factorizations of a Riccati recursion, a condensed QP and a matrix
//! exponential, all allocation-free on caller-owned buffers.
//!
//! | kernel | computes | work |
//! |---|---|---|
//! | [`gemm`] | `C ← β C + α A B` on strided views ([`View`], [`ViewMut`]) | `2mnk` |
//! | [`gemm_lower`] | the lower triangle of a product known to be symmetric | `≈ mnk` |
//! | [`gemm_rows_within`] | `M[dst, :] ← A · M[src, :]` for two disjoint row ranges | `2mnk` |
//! | [`gemv`], [`gemv_t`], [`gemv_t_block_lower`] | `y ← β y + A x`, `y ← β y + Aᵀ x` | `2mn` |
//! | [`cholesky_in_place`] | `M = L Lᵀ`: blocked by panels of 16 columns in [`BLOCKED_SIZES`], faer's elsewhere | `n³/3` |
//! | [`cholesky_solve`], [`cholesky_solve_neg_columns`] | `x ← (LLᵀ)⁻¹ x` | `2n²` per column |
//! | [`spd_inverse_into`] | `α S⁻¹ = α L⁻ᵀ L⁻¹`, unrolled for `n ≤ 8`, faer beyond | `n³` |
//! | [`matmul_rows`], [`matvec_rows`], [`matvec_t_rows`], [`norm1`] | square products skipping zero rows | `2n²r` |
//! | [`two_products_padded`] | `Z = A₁ Z₁ + A₂ Z₂` on columns padded to 4-wide vectors | `4 ld k w` |
//! | [`lu_solve_rows`] | `A X = B`, partial pivoting, `n` right-hand sides as rows | `≈ 2n³` |
//! | [`transpose`], [`mirror_lower`] | `Aᵀ`; the lower triangle copied onto the upper | `n²` |
//!
//! [`display::Num`] is how every crate of the workspace shows a number in a message.
//!
//! # Notation
//!
//! | symbol | meaning |
//! |---|---|
//! | `m, n, k` | rows of `C`, columns of `C`, inner dimension of `A B` |
//! | `rs, cs` | row and column stride of a [`View`]: entry `(i, j)` is `data[i·rs + j·cs]` |
//! | `ld` | leading dimension of a [`ViewMut`] (column-major): entry `(i, j)` is `data[i + j·ld]` |
//! | `r` | rows known to be non-zero in the square kernels (rows `r..` are zero) |
//! | `L` | lower Cholesky factor, `M = L Lᵀ` |
//!
//! # Accuracy
//!
//! Every kernel is a plain sum of products in a fixed order, so its error is the textbook
//! bound of that sum: `|fl(AB) − AB| ≤ γ_k |A||B|` with `γ_k = k u / (1 − k u)`, `u = 2⁻⁵³`,
//! and Cholesky is backward stable (`LLᵀ = M + ΔM`, `|ΔM| ≤ γ_{n+1} |L||Lᵀ|`). The tests hold
//! each kernel to nalgebra within these bounds and the AVX2 builds to the baseline ones.
//!
//! # Dispatch
//!
//! The crates build for baseline x86-64. [`multiversion!`] compiles each kernel's body also
//! with AVX2 (square kernels, LU: no FMA, so both builds give the same bits) or AVX2 + FMA
//! (gemm, gemv, Cholesky: fused multiply-adds, so the builds differ by roundoff), and picks
//! at run time; [`gemm`]'s inner tile is hand-written with AVX2 intrinsics.
//!
//! # What is ours and what is faer's
//!
//! nalgebra's `gemm` on dynamic matrices packs through `matrixmultiply`, which allocates on
//! every call. The criterion bench `benches/kernels.rs` times each kernel here against faer
//! on the shapes of the Riccati recursion, the condensed QP and the matrix exponential; a
//! hand-written kernel stays only where that bench shows it ahead: the Cholesky is ours in
//! [`BLOCKED_SIZES`] and faer's elsewhere, and the inverse beyond the unrolled sizes is
//! faer's. One exception: the square product of the matrix exponential is level with faer's
//! and stays, because with the LU (which is ahead) it gives the same bits on every x86-64
//! CPU, which faer's FMA paths would not. `benches/paired.rs` times the same pairs in
//! interleaved rounds, for machines whose speed drifts between benchmarks. Run it with
//! `cargo bench -p recede-linalg --bench kernels`; `make bench` records it in
//! `docs/benchmarks.md`.

pub mod dispatch;
pub mod display;

mod cholesky;
mod copy;
mod gemm;
mod gemv;
mod lu;
mod padded;
mod square;
mod view;

pub use cholesky::{
    cholesky_in_place, cholesky_solve, cholesky_solve_neg_columns, spd_inverse_into,
    CholeskyScratch, NotPositiveDefinite, BLOCKED_SIZES,
};
pub use copy::{mirror_lower, transpose};
#[cfg(any(test, feature = "portable-switch"))]
pub use dispatch::with_portable_kernels;
pub use gemm::{gemm, gemm_lower, gemm_rows_within};
pub use gemv::{gemv, gemv_t, gemv_t_block_lower};
pub use lu::{lu_solve_in_place, lu_solve_rows, rhs_stride, Singular};
pub use padded::two_products_padded;
pub use square::{matmul, matmul_rows, matvec, matvec_rows, matvec_t_rows, norm1};
pub use view::{View, ViewMut};

#[cfg(test)]
mod tests;
