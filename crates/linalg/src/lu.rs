//! `A X = B` by Gaussian elimination with partial pivoting, on square column-major slices.

/// Gaussian elimination met a zero or non-finite pivot: the matrix is singular in `f64`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Singular {
    /// Column whose pivot failed (0-based).
    pub column: usize,
}

impl std::fmt::Display for Singular {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "matrix is singular in f64: no usable pivot in column {}",
            self.column
        )
    }
}

impl std::error::Error for Singular {}

/// Row stride of the right-hand sides in [`lu_solve_rows`]'s workspace: `n` rounded up to
/// whole 4-wide vectors, so that every row update runs on full vectors.
pub fn rhs_stride(n: usize) -> usize {
    n.div_ceil(4) * 4
}

/// Solves `lu · X = rhs` in place (`rhs` becomes `X`, `lu` its LU factors) by Gaussian
/// elimination with partial pivoting. `Err` on a zero or non-finite pivot.
pub fn lu_solve_in_place(n: usize, lu: &mut [f64], rhs: &mut [f64]) -> Result<(), Singular> {
    let mut work = vec![0.0; n * rhs_stride(n)];
    lu_solve_rows(n, n, lu, rhs, &mut work)
}

crate::multiversion! {
    avx2 =>
    /// [`lu_solve_in_place`] for the leading `r×r` block of `lu` and the first `r` rows of
    /// every column of `rhs`: the whole solve when `lu = [[X, Y], [0, βI]]` and the rows
    /// `r..` of `rhs` are zero (then those rows of the solution are zero). Partial pivoting
    /// picks the same rows either way (the entries below row `r` of the first `r` columns
    /// are zero), and the skipped terms are products with those zeros, so both round alike.
    ///
    /// The right-hand sides are substituted as rows (`work`: `r` rows of stride
    /// [`rhs_stride`]`(n)`), all `n` columns in one vector loop per row update. Each entry
    /// sees the operations of a column-by-column substitution in the same order, with the
    /// terms `l·0` included (they change at most the sign of a zero).
    pub fn lu_solve_rows(n: usize, r: usize, lu: &mut [f64], rhs: &mut [f64], work: &mut [f64]) -> Result<(), Singular> {
        let stride = rhs_stride(n);
        debug_assert!(lu.len() == n * n && rhs.len() == n * n && r <= n);
        debug_assert!(work.len() >= r * stride);
        let work = &mut work[..r * stride];
        for (i, row) in work.chunks_exact_mut(stride).enumerate() {
            for (j, x) in row[..n].iter_mut().enumerate() {
                *x = rhs[j * n + i];
            }
            row[n..].fill(0.0);
        }
        for k in 0..r {
            // Pivot: largest |entry| in column k at or below the diagonal.
            let col = &lu[k * n..k * n + r];
            let mut p = k;
            let mut best = col[k].abs();
            for (i, x) in col.iter().enumerate().skip(k + 1) {
                if x.abs() > best {
                    best = x.abs();
                    p = i;
                }
            }
            if !(best > 0.0 && best.is_finite()) {
                return Err(Singular { column: k });
            }
            if p != k {
                for j in 0..n {
                    lu.swap(j * n + k, j * n + p);
                }
                let (upper, lower) = work.split_at_mut(p * stride);
                upper[k * stride..(k + 1) * stride].swap_with_slice(&mut lower[..stride]);
            }
            let pivot = lu[k * n + k];
            for x in &mut lu[k * n + k + 1..k * n + r] {
                *x /= pivot;
            }
            // Rank-1 update of the trailing block, column by column (contiguous).
            let (left, right) = lu.split_at_mut((k + 1) * n);
            let l_col = &left[k * n + k + 1..k * n + r];
            for col in right.chunks_exact_mut(n).take(r - k - 1) {
                let f = col[k];
                if f != 0.0 {
                    for (x, l) in col[k + 1..r].iter_mut().zip(l_col) {
                        *x -= l * f;
                    }
                }
            }
        }
        // Forward substitution with the unit lower factor: row i −= l_ik · row k.
        for k in 0..r {
            let (done, rest) = work.split_at_mut((k + 1) * stride);
            let row_k = &done[k * stride..];
            for (row_i, l) in rest.chunks_exact_mut(stride).zip(&lu[k * n + k + 1..k * n + r]) {
                for (x, y) in row_i.iter_mut().zip(row_k) {
                    *x -= l * y;
                }
            }
        }
        // Back substitution: row k /= u_kk, then row i −= u_ik · row k for i < k.
        for k in (0..r).rev() {
            let pivot = lu[k * n + k];
            let (above, from_k) = work.split_at_mut(k * stride);
            let row_k = &mut from_k[..stride];
            for x in row_k.iter_mut() {
                *x /= pivot;
            }
            for (row_i, u) in above.chunks_exact_mut(stride).zip(&lu[k * n..k * n + k]) {
                for (x, y) in row_i.iter_mut().zip(row_k.iter()) {
                    *x -= u * y;
                }
            }
        }
        for (i, row) in work.chunks_exact(stride).enumerate() {
            for (j, x) in row[..n].iter().enumerate() {
                rhs[j * n + i] = *x;
            }
        }
        Ok(())
    }
}
