//! Allocation-free dense kernels on square column-major `n×n` slices.
//!
//! nalgebra's `gemm` hands dynamic matrices to `matrixmultiply`, which allocates a packing
//! buffer on every call; the workspace path must not allocate, so the few kernels it needs
//! live here. Sizes are internal invariants (every buffer is `n*n`), checked by `debug_assert`.
//!
//! The build targets baseline x86-64 (SSE2); each kernel is also compiled for AVX2 and
//! chosen at run time when the CPU has it. Rust never contracts `a·b + c` into an FMA on
//! its own, so both versions round identically: the AVX2 one only runs 4-wide.

#[cfg(test)]
thread_local! {
    static PORTABLE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f` on this thread with the baseline kernels only (what CPUs without AVX2 run).
#[cfg(test)]
pub(crate) fn with_portable_kernels<T>(f: impl FnOnce() -> T) -> T {
    PORTABLE.with(|p| p.set(true));
    let out = f();
    PORTABLE.with(|p| p.set(false));
    out
}

/// Whether the AVX2 kernels run on this CPU, for the tests that compare them with the
/// baseline ones: without AVX2 both sides would run the baseline kernels, and the test says
/// so on stderr instead of passing without comparing anything.
#[cfg(test)]
pub(crate) fn avx2_or_say_skipped(test: &str) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        // The switch the comparison relies on: inside it the baseline kernels run.
        assert!(!with_portable_kernels(has_avx2));
        if has_avx2() {
            return true;
        }
    }
    eprintln!("{test}: skipped: this CPU lacks AVX2 (both sides would run the baseline kernels)");
    false
}

#[cfg(target_arch = "x86_64")]
pub(crate) fn has_avx2() -> bool {
    #[cfg(test)]
    if PORTABLE.with(|p| p.get()) {
        return false;
    }
    // std caches the CPUID answer: this is one relaxed atomic load.
    std::is_x86_feature_detected!("avx2")
}

/// Defines `pub(crate) fn $name` twice from one body: once compiled for AVX2 (chosen at
/// run time when the CPU has it), once for the baseline target.
macro_rules! multiversion {
    ($(#[$attr:meta])* fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$attr])*
        pub(crate) fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn imp($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                unsafe fn fast($($arg: $ty),*) $(-> $ret)? {
                    imp($($arg),*)
                }
                if has_avx2() {
                    // SAFETY: the CPU supports AVX2 (checked just above).
                    return unsafe { fast($($arg),*) };
                }
            }
            imp($($arg),*)
        }
    };
}

/// Rows of the register tile of [`matmul`]: two 4-wide vectors per column, so that a tile
/// keeps eight independent sums in flight (a 4 × 4 tile waits on the add latency).
const MR: usize = 8;
/// Columns of the register tile of [`matmul`].
const NR: usize = 4;

/// `c = a·b` (`beta = 0`) or `c = a·b + c` (`beta = 1`) for `n×n` column-major slices.
#[cfg(test)]
pub(crate) fn matmul(n: usize, a: &[f64], b: &[f64], c: &mut [f64], accumulate: bool) {
    matmul_rows(n, n, a, b, c, accumulate);
}

multiversion! {
    /// The first `r` rows of `c = a·b` (or `c + a·b`) for `n×n` column-major slices, the
    /// inner sum over `k < r` only: the whole product when the rows `r..` of `a` and of `b`
    /// are zero (powers of `[[F, G], [0, 0]]`). A last row tile that would end inside
    /// `r..n` runs whole: the rows of `c` it covers past `r` get the sum over `k < r` of
    /// those rows of `a` (zero when `a` is zero there in its first `r` columns, which the
    /// callers' zero rows give: `+0` is written, or added). Rows past the last tile are left
    /// as they are.
    fn matmul_rows(n: usize, r: usize, a: &[f64], b: &[f64], c: &mut [f64], accumulate: bool) {
        debug_assert!(a.len() == n * n && b.len() == n * n && c.len() == n * n && r <= n);
        let mut j0 = 0;
        while j0 < n {
            let nr = NR.min(n - j0);
            let mut i0 = 0;
            while i0 < r {
                let mr = MR.min(r - i0);
                if (mr == MR || i0 + MR <= n) && nr == NR {
                    tile_full(n, r, a, b, c, i0, j0, accumulate);
                } else {
                    tile_edge(n, r, a, b, c, i0, j0, mr, nr, accumulate);
                }
                i0 += MR;
            }
            j0 += NR;
        }
    }
}

/// One `MR×NR` block of `c`, accumulated in registers over the inner dimension `0..inner`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn tile_full(
    n: usize,
    inner: usize,
    a: &[f64],
    b: &[f64],
    c: &mut [f64],
    i0: usize,
    j0: usize,
    acc: bool,
) {
    let mut t = [[0.0f64; MR]; NR];
    for k in 0..inner {
        let ak: &[f64; MR] = a[k * n + i0..k * n + i0 + MR]
            .try_into()
            .expect("tile lies inside the matrix");
        for (jj, tj) in t.iter_mut().enumerate() {
            let bkj = b[(j0 + jj) * n + k];
            for (tij, aik) in tj.iter_mut().zip(ak) {
                *tij += aik * bkj;
            }
        }
    }
    for (jj, tj) in t.iter().enumerate() {
        let cj = &mut c[(j0 + jj) * n + i0..(j0 + jj) * n + i0 + MR];
        for (cij, tij) in cj.iter_mut().zip(tj) {
            *cij = if acc { *cij + tij } else { *tij };
        }
    }
}

/// Border blocks (`mr ≤ MR`, `nr ≤ NR`) when `n` is not a multiple of the tile.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn tile_edge(
    n: usize,
    inner: usize,
    a: &[f64],
    b: &[f64],
    c: &mut [f64],
    i0: usize,
    j0: usize,
    mr: usize,
    nr: usize,
    acc: bool,
) {
    let mut t = [[0.0f64; MR]; NR];
    for k in 0..inner {
        let ak = &a[k * n + i0..k * n + i0 + mr];
        for (jj, tj) in t.iter_mut().enumerate().take(nr) {
            let bkj = b[(j0 + jj) * n + k];
            for (tij, aik) in tj.iter_mut().zip(ak) {
                *tij += aik * bkj;
            }
        }
    }
    for (jj, tj) in t.iter().enumerate().take(nr) {
        let cj = &mut c[(j0 + jj) * n + i0..(j0 + jj) * n + i0 + mr];
        for (cij, tij) in cj.iter_mut().zip(tj) {
            *cij = if acc { *cij + tij } else { *tij };
        }
    }
}

/// Rows of `y` that [`matvec_rows`] keeps in registers across the columns.
const MV_ROWS: usize = 16;

multiversion! {
    /// `y = a·x` for an `n×n` column-major `a` whose rows `r..` are zero (`r = n`: any `a`);
    /// `y[r..]` is set to 0. Blocks of [`MV_ROWS`] rows sum in registers over the columns
    /// (each entry in column order); a block that ends inside `r..n` runs whole, on the zero rows.
    fn matvec_rows(n: usize, r: usize, a: &[f64], x: &[f64], y: &mut [f64]) {
        debug_assert!(a.len() == n * n && x.len() == n && y.len() == n && r <= n);
        y.fill(0.0);
        let mut i0 = 0;
        while i0 < r {
            if i0 + MV_ROWS <= n {
                let mut acc = [0.0f64; MV_ROWS];
                for (col, xk) in a.chunks_exact(n).zip(x) {
                    let c: &[f64; MV_ROWS] = col[i0..i0 + MV_ROWS]
                        .try_into()
                        .expect("block lies inside the column");
                    for (s, aik) in acc.iter_mut().zip(c) {
                        *s += aik * xk;
                    }
                }
                let len = MV_ROWS.min(r - i0);
                y[i0..i0 + len].copy_from_slice(&acc[..len]);
            } else {
                for (col, xk) in a.chunks_exact(n).zip(x) {
                    for (yi, aik) in y[i0..r].iter_mut().zip(&col[i0..r]) {
                        *yi += aik * xk;
                    }
                }
            }
            i0 += MV_ROWS;
        }
    }
}

multiversion! {
    /// `y = aᵀ·x` for an `n×n` column-major `a` whose rows `r..` are zero (`r = n`: any
    /// `a`): `y_j` is the dot product of the first `r` entries of column `j` with `x`, summed
    /// in row order. Four columns run side by side (independent chains).
    fn matvec_t_rows(n: usize, r: usize, a: &[f64], x: &[f64], y: &mut [f64]) {
        debug_assert!(a.len() == n * n && x.len() == n && y.len() == n && r <= n);
        let x = &x[..r];
        let mut j = 0;
        while j + 4 <= n {
            let mut s = [0.0f64; 4];
            for (i, xi) in x.iter().enumerate() {
                for (l, sl) in s.iter_mut().enumerate() {
                    *sl += a[(j + l) * n + i] * xi;
                }
            }
            y[j..j + 4].copy_from_slice(&s);
            j += 4;
        }
        for (jj, yj) in y.iter_mut().enumerate().skip(j) {
            let mut s = 0.0f64;
            for (aij, xi) in a[jj * n..jj * n + r].iter().zip(x) {
                s += aij * xi;
            }
            *yj = s;
        }
    }
}

/// `y = a·x` for an `n×n` column-major `a`.
#[cfg(test)]
pub(crate) fn matvec(n: usize, a: &[f64], x: &[f64], y: &mut [f64]) {
    matvec_rows(n, n, a, x, y);
}

multiversion! {
    /// 1-norm (largest column sum of absolute values). Four columns are summed side by side
    /// (independent chains); each column's sum runs down its rows in order.
    fn norm1(n: usize, a: &[f64]) -> f64 {
        debug_assert!(a.len() == n * n);
        let mut best = 0.0f64;
        let mut groups = a.chunks_exact(4 * n.max(1));
        for g in groups.by_ref() {
            let (c0, rest) = g.split_at(n);
            let (c1, rest) = rest.split_at(n);
            let (c2, c3) = rest.split_at(n);
            let mut s = [0.0f64; 4];
            for i in 0..n {
                s[0] += c0[i].abs();
                s[1] += c1[i].abs();
                s[2] += c2[i].abs();
                s[3] += c3[i].abs();
            }
            best = s.iter().copied().fold(best, f64::max);
        }
        for col in groups.remainder().chunks_exact(n.max(1)) {
            best = best.max(col.iter().map(|x| x.abs()).sum::<f64>());
        }
        best
    }
}

/// Row stride of the right-hand sides in [`lu_solve_rows`]'s workspace: `n` rounded up to
/// whole 4-wide vectors, so that every row update runs on full vectors.
pub(crate) fn rhs_stride(n: usize) -> usize {
    n.div_ceil(4) * 4
}

/// Solves `lu · X = rhs` in place (`rhs` becomes `X`, `lu` its LU factors) by Gaussian
/// elimination with partial pivoting. Returns `false` on a zero or non-finite pivot.
#[cfg(test)]
pub(crate) fn lu_solve_in_place(n: usize, lu: &mut [f64], rhs: &mut [f64]) -> bool {
    let mut work = vec![0.0; n * rhs_stride(n)];
    lu_solve_rows(n, n, lu, rhs, &mut work)
}

multiversion! {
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
    fn lu_solve_rows(n: usize, r: usize, lu: &mut [f64], rhs: &mut [f64], work: &mut [f64]) -> bool {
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
                return false;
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
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(n: usize, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
        DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0))
    }

    #[test]
    fn matmul_matches_nalgebra_for_all_tile_remainders() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for n in 1..=13 {
            let a = random(n, &mut rng);
            let b = random(n, &mut rng);
            let c0 = random(n, &mut rng);
            let want = &a * &b;
            let mut c = c0.clone();
            matmul(n, a.as_slice(), b.as_slice(), c.as_mut_slice(), false);
            // Same products, different summation order: a few ulps of n·max|a||b|.
            assert!((&c - &want).amax() < 1e-14 * n as f64, "n = {n}");
            let mut c = c0.clone();
            matmul(n, a.as_slice(), b.as_slice(), c.as_mut_slice(), true);
            assert!((&c - (&want + &c0)).amax() < 1e-14 * n as f64, "n = {n}");
        }
    }

    #[test]
    fn matvec_and_norm1_match_nalgebra() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let n = 7;
        let a = random(n, &mut rng);
        let x = nalgebra::DVector::from_fn(n, |_, _| rng.random_range(-1.0..1.0));
        let mut y = vec![0.0; n];
        matvec(n, a.as_slice(), x.as_slice(), &mut y);
        let want = &a * &x;
        for (yi, wi) in y.iter().zip(want.iter()) {
            assert!((yi - wi).abs() < 1e-15 * n as f64);
        }
        let want_norm = a.column_iter().map(|c| c.abs().sum()).fold(0.0, f64::max);
        assert_eq!(norm1(n, a.as_slice()), want_norm);
    }

    #[test]
    fn transposed_matvec_matches_nalgebra_with_and_without_zero_rows() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for n in 1..=13 {
            for r in [n, n / 2] {
                let mut a = random(n, &mut rng);
                a.rows_mut(r, n - r).fill(0.0);
                let x = nalgebra::DVector::from_fn(n, |_, _| rng.random_range(-1.0..1.0));
                let mut y = vec![f64::NAN; n];
                matvec_t_rows(n, r, a.as_slice(), x.as_slice(), &mut y);
                let want = a.transpose() * &x;
                for (yi, wi) in y.iter().zip(want.iter()) {
                    // Same products, possibly another summation order: ≤ n·u of Σ|a||x| ≤ n.
                    assert!(
                        (yi - wi).abs() < n as f64 * f64::EPSILON,
                        "n = {n}, r = {r}"
                    );
                }
            }
        }
    }

    #[test]
    fn lu_solve_matches_nalgebra_and_needs_pivoting() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for n in 1..=9 {
            let mut a = random(n, &mut rng);
            // A zero leading entry forces a row exchange.
            a[(0, 0)] = 0.0;
            let b = random(n, &mut rng);
            let mut lu = a.clone();
            let mut x = b.clone();
            if n == 1 {
                assert!(!lu_solve_in_place(n, lu.as_mut_slice(), x.as_mut_slice()));
                continue;
            }
            assert!(lu_solve_in_place(n, lu.as_mut_slice(), x.as_mut_slice()));
            let residual = (&a * &x - &b).amax();
            // Backward stable solve: residual ~ eps·‖A‖·‖X‖ with modest random matrices.
            assert!(residual < 1e-12, "n = {n}, residual {residual}");
        }
    }

    #[test]
    fn lu_reports_singular_matrix() {
        let n = 3;
        let mut lu = DMatrix::from_row_slice(3, 3, &[1.0, 2.0, 3.0, 2.0, 4.0, 6.0, 0.0, 0.0, 0.0]);
        let mut rhs = DMatrix::<f64>::identity(3, 3);
        assert!(!lu_solve_in_place(n, lu.as_mut_slice(), rhs.as_mut_slice()));
    }
}
