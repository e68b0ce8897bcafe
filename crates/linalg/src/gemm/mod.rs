//! `C ← β C + α A B` on strided views, and its variants (lower triangle only, row ranges of
//! one matrix).

use nalgebra::DMatrix;

#[cfg(target_arch = "x86_64")]
use crate::dispatch::has_avx2_fma;
use crate::{View, ViewMut};

#[cfg(target_arch = "x86_64")]
mod avx2;

/// `C ← β C + α A B` (`β = 0`: `C` is not read).
pub fn gemm(alpha: f64, a: View<'_>, b: View<'_>, beta: f64, c: ViewMut<'_>) {
    assert!(
        a.rows == c.rows && b.cols == c.cols && a.cols == b.rows,
        "gemm: dimensions mismatch"
    );
    // SAFETY: the views are in bounds (checked when built) and `c` is an exclusive
    // borrow, so it overlaps neither `a` nor `b`.
    unsafe {
        gemm_ptr(
            c.rows,
            c.cols,
            a.cols,
            alpha,
            a.data.as_ptr(),
            a.rs,
            a.cs,
            b.data.as_ptr(),
            b.rs,
            b.cs,
            beta,
            c.data.as_mut_ptr(),
            c.ld,
        );
    }
}

/// `M[dst .. dst + a.rows, c0 .. c0 + ncols] ← A · M[src .. src + a.cols, c0 .. c0 + ncols]`
/// for two disjoint row ranges of the same matrix (they share columns, so no pair of
/// slices can express this).
pub fn gemm_rows_within(
    a: View<'_>,
    m: &mut DMatrix<f64>,
    src: usize,
    dst: usize,
    c0: usize,
    ncols: usize,
) {
    let (nrows, mcols) = m.shape();
    assert!(
        src + a.cols <= nrows && dst + a.rows <= nrows && c0 + ncols <= mcols,
        "gemm_rows_within: block out of bounds"
    );
    assert!(
        src + a.cols <= dst || dst + a.rows <= src,
        "gemm_rows_within: row ranges overlap"
    );
    if a.rows == 0 || ncols == 0 {
        return;
    }
    let base = m.as_mut_slice().as_mut_ptr();
    // SAFETY: both blocks lie inside `m` (checked above) and their row ranges are
    // disjoint, so the source entries read are never written; both pointers derive
    // from the same exclusive borrow of `m`, and `a` is a different matrix.
    unsafe {
        gemm_ptr(
            a.rows,
            ncols,
            a.cols,
            1.0,
            a.data.as_ptr(),
            a.rs,
            a.cs,
            base.add(src + c0 * nrows).cast_const(),
            1,
            nrows,
            0.0,
            base.add(dst + c0 * nrows),
            nrows,
        );
    }
}

/// `C ← β C + α A B` on raw pointers: `A` is `m × k` with strides `(ars, acs)`, `B` is
/// `k × n` with strides `(brs, bcs)`, `C` is `m × n` column-major with leading dimension `ldc`.
///
/// # Safety
/// Every addressed entry must be valid, and `C` must not overlap `A` or `B`.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn gemm_ptr(
    m: usize,
    n: usize,
    k: usize,
    alpha: f64,
    a: *const f64,
    ars: usize,
    acs: usize,
    b: *const f64,
    brs: usize,
    bcs: usize,
    beta: f64,
    c: *mut f64,
    ldc: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if ars == 1 && has_avx2_fma() {
        // SAFETY: AVX2 and FMA are available; the caller's contract covers the pointers.
        unsafe { avx2::gemm(m, n, k, alpha, a, acs, b, brs, bcs, beta, c, ldc) };
        return;
    }
    // SAFETY: the caller's contract.
    unsafe { gemm_generic(m, n, k, alpha, a, ars, acs, b, brs, bcs, beta, c, ldc) };
}

/// Portable `C ← β C + α A B` (column-axpy order).
///
/// # Safety
/// As [`gemm_ptr`].
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn gemm_generic(
    m: usize,
    n: usize,
    k: usize,
    alpha: f64,
    a: *const f64,
    ars: usize,
    acs: usize,
    b: *const f64,
    brs: usize,
    bcs: usize,
    beta: f64,
    c: *mut f64,
    ldc: usize,
) {
    for j in 0..n {
        // SAFETY: the caller's contract (column j of C, row p of B, column p of A).
        unsafe {
            let cj = c.add(j * ldc);
            for i in 0..m {
                let v = cj.add(i);
                *v = if beta == 0.0 { 0.0 } else { beta * *v };
            }
            for p in 0..k {
                let s = alpha * *b.add(p * brs + j * bcs);
                let ap = a.add(p * acs);
                for i in 0..m {
                    *cj.add(i) += *ap.add(i * ars) * s;
                }
            }
        }
    }
}

/// Column panel of [`gemm_lower`]: the row tile of the AVX2 kernel, so that every panel
/// starts on a tile boundary.
pub(crate) const LOWER_PANEL: usize = 8;

/// `C ← β C + α A B` on the lower triangle of a square `C` only (for a product known to
/// be symmetric): column panels from their diagonal block down. Entries above the
/// diagonal inside a diagonal block are written too; the rest of the upper triangle is
/// left untouched (see [`mirror_lower`](crate::mirror_lower)).
pub fn gemm_lower(alpha: f64, a: View<'_>, b: View<'_>, beta: f64, c: &mut DMatrix<f64>) {
    let n = c.nrows();
    assert!(
        c.ncols() == n && a.rows == n && b.cols == n && a.cols == b.rows,
        "gemm_lower: dimensions mismatch"
    );
    for j0 in (0..n).step_by(LOWER_PANEL) {
        let width = LOWER_PANEL.min(n - j0);
        gemm(
            alpha,
            a.block(j0, 0, n - j0, a.cols),
            b.block(0, j0, b.rows, width),
            beta,
            ViewMut::mat(c).block(j0, j0, n - j0, width),
        );
    }
}
