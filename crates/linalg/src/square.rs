//! Kernels on square `n×n` column-major slices that skip known zero rows (the augmented
//! matrices of the matrix exponential). No FMA: the AVX2 build only runs 4-wide, so both
//! builds round alike and `expm` gives the same bits on every x86-64 CPU.

/// Rows of the register tile of [`matmul`]: two 4-wide vectors per column, so that a tile
/// keeps eight independent sums in flight (a 4 × 4 tile waits on the add latency).
const MR: usize = 8;
/// Columns of the register tile of [`matmul`].
const NR: usize = 4;

/// `c = a·b` (`beta = 0`) or `c = a·b + c` (`beta = 1`) for `n×n` column-major slices.
pub fn matmul(n: usize, a: &[f64], b: &[f64], c: &mut [f64], accumulate: bool) {
    matmul_rows(n, n, a, b, c, accumulate);
}

crate::multiversion! {
    avx2 =>
    /// The first `r` rows of `c = a·b` (or `c + a·b`) for `n×n` column-major slices, the
    /// inner sum over `k < r` only: the whole product when the rows `r..` of `a` and of `b`
    /// are zero (powers of `[[F, G], [0, 0]]`). A last row tile that would end inside
    /// `r..n` runs whole: the rows of `c` it covers past `r` get the sum over `k < r` of
    /// those rows of `a` (zero when `a` is zero there in its first `r` columns, which the
    /// callers' zero rows give: `+0` is written, or added). Rows past the last tile are left
    /// as they are.
    pub fn matmul_rows(n: usize, r: usize, a: &[f64], b: &[f64], c: &mut [f64], accumulate: bool) {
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

crate::multiversion! {
    avx2 =>
    /// `y = a·x` for an `n×n` column-major `a` whose rows `r..` are zero (`r = n`: any `a`);
    /// `y[r..]` is set to 0. Blocks of 16 rows sum in registers over the columns
    /// (each entry in column order); a block that ends inside `r..n` runs whole, on the zero rows.
    pub fn matvec_rows(n: usize, r: usize, a: &[f64], x: &[f64], y: &mut [f64]) {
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

crate::multiversion! {
    avx2 =>
    /// `y = aᵀ·x` for an `n×n` column-major `a` whose rows `r..` are zero (`r = n`: any
    /// `a`): `y_j` is the dot product of the first `r` entries of column `j` with `x`, summed
    /// in row order. Four columns run side by side (independent chains).
    pub fn matvec_t_rows(n: usize, r: usize, a: &[f64], x: &[f64], y: &mut [f64]) {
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
pub fn matvec(n: usize, a: &[f64], x: &[f64], y: &mut [f64]) {
    matvec_rows(n, n, a, x, y);
}

crate::multiversion! {
    avx2 =>
    /// 1-norm (largest column sum of absolute values). Four columns are summed side by side
    /// (independent chains); each column's sum runs down its rows in order.
    pub fn norm1(n: usize, a: &[f64]) -> f64 {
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
