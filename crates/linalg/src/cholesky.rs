//! Cholesky `M = L Lᵀ` of a symmetric positive definite matrix, its solves and inverses.

use nalgebra::DMatrix;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::{self, factor::LltError};
use faer::{MatMut, Par};

use crate::gemm::gemm_ptr;
use crate::gemv::{axpy, dot};

/// A matrix that should be symmetric positive definite is not, numerically: pivot `pivot`
/// of its Cholesky factorization is not positive, or not finite.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NotPositiveDefinite {
    /// Index of the first failed pivot (0-based).
    pub pivot: usize,
}

impl std::fmt::Display for NotPositiveDefinite {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "matrix is not numerically positive definite: Cholesky pivot {} is not positive",
            self.pivot
        )
    }
}

impl std::error::Error for NotPositiveDefinite {}

/// Sizes at which the hand-written blocked factorization is ahead of faer (the condensed
/// Hessian `N·nu` of short and medium horizons); faer factors the rest. Measured in
/// interleaved rounds by `benches/paired.rs` from n = 7 to 700.
pub const BLOCKED_SIZES: std::ops::RangeInclusive<usize> = 30..=256;

/// Block size of the blocked Cholesky (columns per panel).
const CHOL_BLOCK: usize = 16;

crate::multiversion! {
    avx2_fma =>
    /// [`cholesky_in_place`] for [`BLOCKED_SIZES`]: left-looking by panels of [`CHOL_BLOCK`]
    /// columns; one product per panel brings in all previous columns, the panel itself is
    /// factored column by column.
    fn cholesky_blocked(m: &mut DMatrix<f64>) -> Result<(), NotPositiveDefinite> {
        let n = m.nrows();
        assert_eq!(m.ncols(), n, "cholesky: square matrix expected");
        let a = m.as_mut_slice();
        let mut j0 = 0;
        while j0 < n {
            let nb = CHOL_BLOCK.min(n - j0);
            let (left, right) = a.split_at_mut(j0 * n);
            if j0 > 0 {
                // M[j0.., panel] −= L[j0.., ..j0] · L[panel, ..j0]ᵀ
                // SAFETY: A and B address columns < j0 (`left`), C the panel (`right`);
                // all indices are below n in both dimensions.
                unsafe {
                    gemm_ptr(
                        n - j0,
                        nb,
                        j0,
                        -1.0,
                        left.as_ptr().add(j0),
                        1,
                        n,
                        left.as_ptr().add(j0),
                        n,
                        1,
                        1.0,
                        right.as_mut_ptr().add(j0),
                        n,
                    );
                }
            }
            for c in 0..nb {
                let col = j0 + c;
                let (done, rest) = right.split_at_mut(c * n);
                let target = &mut rest[col..n];
                for p in 0..c {
                    let lp = &done[p * n + col..(p + 1) * n];
                    axpy(-lp[0], lp, target);
                }
                let d = target[0];
                // `!(d > 0)` also rejects NaN.
                if !(d > 0.0 && d.is_finite()) {
                    return Err(NotPositiveDefinite { pivot: col });
                }
                let s = d.sqrt();
                target[0] = s;
                let inv = 1.0 / s;
                for t in &mut target[1..] {
                    *t *= inv;
                }
            }
            j0 += nb;
        }
        Ok(())
    }
}

/// faer's scratch for [`cholesky_in_place`] and the general-size [`spd_inverse_into`] of
/// matrices up to `n × n`: allocated once, so that the factorizations allocate nothing.
pub struct CholeskyScratch {
    buf: MemBuffer,
    n: usize,
}

impl CholeskyScratch {
    /// Scratch for matrices up to `n × n`.
    pub fn new(n: usize) -> Self {
        let par = Par::Seq;
        let req = llt::factor::cholesky_in_place_scratch::<f64>(n, par, Default::default())
            .or(llt::inverse::inverse_scratch::<f64>(n, par));
        Self {
            buf: MemBuffer::new(req),
            n,
        }
    }

    /// The largest size it serves.
    pub fn size(&self) -> usize {
        self.n
    }
}

impl Clone for CholeskyScratch {
    fn clone(&self) -> Self {
        Self::new(self.n)
    }
}

impl std::fmt::Debug for CholeskyScratch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CholeskyScratch")
            .field("n", &self.n)
            .finish()
    }
}

/// The first non-finite diagonal entry of `l` among the first `upto`.
fn first_non_finite_diagonal(l: &DMatrix<f64>, upto: usize) -> Option<usize> {
    (0..upto).find(|&j| !l[(j, j)].is_finite())
}

/// In-place Cholesky `M = L Lᵀ` of a square matrix: reads and overwrites the lower
/// triangle; the strict upper triangle is not read. Sizes in [`BLOCKED_SIZES`] run the
/// hand-written blocked factorization, the others faer's (sequential, with `scratch`); the
/// input sizes of an arm go through the unrolled [`spd_inverse_into`] instead.
///
/// `Err`: pivot `j` is not positive or not finite: `M` is not numerically positive
/// definite; the lower triangle is then partly overwritten. Panics if `m` is not square, or
/// is outside [`BLOCKED_SIZES`] and larger than `scratch` serves.
pub fn cholesky_in_place(
    m: &mut DMatrix<f64>,
    scratch: &mut CholeskyScratch,
) -> Result<(), NotPositiveDefinite> {
    let n = m.nrows();
    assert_eq!(m.ncols(), n, "cholesky: square matrix expected");
    if BLOCKED_SIZES.contains(&n) {
        return cholesky_blocked(m);
    }
    assert!(
        n <= scratch.n,
        "cholesky: scratch serves up to {} × {}",
        scratch.n,
        scratch.n
    );
    let result = llt::factor::cholesky_in_place(
        MatMut::from_column_major_slice_mut(m.as_mut_slice(), n, n),
        Default::default(),
        Par::Seq,
        MemStack::new(&mut scratch.buf),
        Default::default(),
    );
    // faer rejects `!(d > 0)` (NaN included); an infinite pivot passes it and is caught here.
    let failed = match result {
        Ok(_) => first_non_finite_diagonal(m, n),
        Err(LltError::NonPositivePivot { index }) => {
            Some(first_non_finite_diagonal(m, index).unwrap_or(index))
        }
    };
    match failed {
        Some(pivot) => Err(NotPositiveDefinite { pivot }),
        None => Ok(()),
    }
}

/// Up to this size the triangular solves use plain scalar loops: setting up vector
/// loops costs more than they save on a handful of entries.
const SMALL: usize = 16;

/// `x ← (L Lᵀ)⁻¹ x` for the lower factor `l` (n × n, n = x.len()).
#[inline(always)]
fn chol_solve_slice(l: &[f64], n: usize, x: &mut [f64]) {
    if n <= SMALL {
        for c in 0..n {
            let mut v = x[c];
            for p in 0..c {
                v -= l[c + p * n] * x[p];
            }
            x[c] = v / l[c * n + c];
        }
        for c in (0..n).rev() {
            let mut v = x[c];
            for p in c + 1..n {
                v -= l[p + c * n] * x[p];
            }
            x[c] = v / l[c * n + c];
        }
        return;
    }
    for c in 0..n {
        let v = x[c] / l[c * n + c];
        x[c] = v;
        axpy(-v, &l[c * n + c + 1..(c + 1) * n], &mut x[c + 1..n]);
    }
    for c in (0..n).rev() {
        let s = dot(&l[c * n + c + 1..(c + 1) * n], &x[c + 1..n]);
        x[c] = (x[c] - s) / l[c * n + c];
    }
}

crate::multiversion! {
    avx2_fma =>
    /// `x ← (L Lᵀ)⁻¹ x` with the factor of [`cholesky_in_place`].
    pub fn cholesky_solve(l: &DMatrix<f64>, x: &mut [f64]) {
        let n = l.nrows();
        assert_eq!(x.len(), n, "cholesky_solve: length mismatch");
        chol_solve_slice(l.as_slice(), n, x);
    }
}

crate::multiversion! {
    avx2_fma =>
    /// `X ← −(L Lᵀ)⁻¹ X`, column by column.
    pub fn cholesky_solve_neg_columns(l: &DMatrix<f64>, x: &mut DMatrix<f64>) {
        let n = l.nrows();
        assert_eq!(x.nrows(), n, "cholesky_solve: row count mismatch");
        if n == 0 {
            return;
        }
        for col in x.as_mut_slice().chunks_exact_mut(n) {
            chol_solve_slice(l.as_slice(), n, col);
            for v in col.iter_mut() {
                *v = -*v;
            }
        }
    }
}

/// `S = LLᵀ` in place (`s` keeps `L` in its lower triangle; its strict upper triangle is not
/// read) and `out ← α S⁻¹ = α L⁻ᵀL⁻¹`, exactly symmetric. Sizes up to 8 (the inputs of an
/// arm) run an unrolled fixed-size build, well ahead of faer there; larger ones run faer
/// (with `scratch`, which must serve `n`). On `Err`, `s` is partly overwritten and `out` is
/// not written.
pub fn spd_inverse_into(
    alpha: f64,
    s: &mut DMatrix<f64>,
    scratch: &mut CholeskyScratch,
    out: &mut DMatrix<f64>,
) -> Result<(), NotPositiveDefinite> {
    let n = s.nrows();
    assert!(
        s.shape() == (n, n) && out.shape() == (n, n),
        "spd_inverse_into: size mismatch"
    );
    macro_rules! fixed {
        ($($n:literal)*) => {
            match n {
                $($n => return spd_inverse_fixed::<$n>(alpha, s.as_mut_slice(), out.as_mut_slice()),)*
                _ => {}
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8);
    spd_inverse_general(alpha, s, scratch, out)
}

/// [`spd_inverse_into`] for any size: faer's factorization and inverse, then the scaling
/// (exact for `α = ±1`).
pub(crate) fn spd_inverse_general(
    alpha: f64,
    s: &mut DMatrix<f64>,
    scratch: &mut CholeskyScratch,
    out: &mut DMatrix<f64>,
) -> Result<(), NotPositiveDefinite> {
    cholesky_in_place(s, scratch)?;
    let n = s.nrows();
    llt::inverse::inverse(
        MatMut::from_column_major_slice_mut(out.as_mut_slice(), n, n),
        faer::MatRef::from_column_major_slice(s.as_slice(), n, n),
        Par::Seq,
        MemStack::new(&mut scratch.buf),
    );
    // faer writes the lower triangle: mirror it, scaled, so that `out` is exactly symmetric.
    for j in 0..n {
        out[(j, j)] *= alpha;
        for i in j + 1..n {
            let v = alpha * out[(i, j)];
            out[(i, j)] = v;
            out[(j, i)] = v;
        }
    }
    Ok(())
}

/// [`spd_inverse_into`] for `N × N`, `N ≤ 8`: the same algorithm on arrays of constant size,
/// so that every loop unrolls into straight-line code (at these sizes the loop and bounds
/// overhead of the general code is most of its instructions).
// Index loops: the entries of two columns meet in each update, as in the formulas.
#[allow(clippy::needless_range_loop)]
fn spd_inverse_fixed<const N: usize>(
    alpha: f64,
    s: &mut [f64],
    out: &mut [f64],
) -> Result<(), NotPositiveDefinite> {
    debug_assert!(s.len() == N * N && out.len() == N * N);
    // l[c][i] = L[i, c], as the general code's column axpys.
    let mut l = [[0.0; N]; N];
    for c in 0..N {
        for i in c..N {
            l[c][i] = s[i + c * N];
        }
    }
    for c in 0..N {
        for p in 0..c {
            let f = -l[p][c];
            for i in c..N {
                l[c][i] += f * l[p][i];
            }
        }
        let d = l[c][c];
        // `!(d > 0)` also rejects NaN.
        if !(d > 0.0 && d.is_finite()) {
            return Err(NotPositiveDefinite { pivot: c });
        }
        let root = d.sqrt();
        l[c][c] = root;
        let inv = 1.0 / root;
        for i in c + 1..N {
            l[c][i] *= inv;
        }
    }
    for c in 0..N {
        for i in c..N {
            s[i + c * N] = l[c][i];
        }
    }
    // y[j][i] = (L⁻¹)[i, j], column j by forward substitution (diagonal first: the
    // divisions are independent, the substitutions then chain multiplications only).
    let mut y = [[0.0; N]; N];
    for j in 0..N {
        y[j][j] = 1.0 / l[j][j];
    }
    for j in 0..N {
        for i in j + 1..N {
            let mut acc = 0.0;
            for p in j..i {
                acc += l[p][i] * y[j][p];
            }
            y[j][i] = -acc * y[i][i];
        }
    }
    // S⁻¹[i, j] = Σ_k (L⁻¹)[k, i] (L⁻¹)[k, j] over k ≥ max(i, j); the lower triangle, mirrored.
    for j in 0..N {
        for i in j..N {
            let mut acc = 0.0;
            for k in i..N {
                acc += y[i][k] * y[j][k];
            }
            out[i + j * N] = alpha * acc;
            out[j + i * N] = alpha * acc;
        }
    }
    Ok(())
}
