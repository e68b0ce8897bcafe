//! Matrix–vector products and the level-1 helpers the factorizations share.

use nalgebra::DMatrix;

/// `y ← y + α x`.
#[inline(always)]
pub(crate) fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += alpha * xi;
    }
}

/// `xᵀy` with four independent partial sums (so that it vectorizes).
#[inline(always)]
pub(crate) fn dot(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len().min(y.len());
    let (x, y) = (&x[..n], &y[..n]);
    let mut acc = [0.0; 4];
    let (xc, yc) = (x.chunks_exact(4), y.chunks_exact(4));
    let (xr, yr) = (xc.remainder(), yc.remainder());
    for (xs, ys) in xc.zip(yc) {
        for l in 0..4 {
            acc[l] += xs[l] * ys[l];
        }
    }
    let mut tail = 0.0;
    for (a, b) in xr.iter().zip(yr) {
        tail += a * b;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

crate::multiversion! {
    avx2_fma =>
    /// `y ← β y + A x` for a column-major `A` (column axpys: unit stride, no packing;
    /// the per-call cost of [`gemm`](crate::gemm) dominates at the sizes of one stage).
    pub fn gemv(a: &DMatrix<f64>, x: &[f64], beta: f64, y: &mut [f64]) {
        let (rows, cols) = a.shape();
        assert!(x.len() == cols && y.len() == rows, "gemv: dimensions mismatch");
        if beta == 0.0 {
            y.fill(0.0);
        } else if beta != 1.0 {
            y.iter_mut().for_each(|v| *v *= beta);
        }
        if rows == 0 {
            return;
        }
        for (col, xj) in a.as_slice().chunks_exact(rows).zip(x) {
            for (yi, aij) in y.iter_mut().zip(col) {
                *yi += aij * xj;
            }
        }
    }
}

crate::multiversion! {
    avx2_fma =>
    /// `y ← β y + Aᵀ x` for a column-major `A` (one dot product per column).
    pub fn gemv_t(a: &DMatrix<f64>, x: &[f64], beta: f64, y: &mut [f64]) {
        let (rows, cols) = a.shape();
        assert!(x.len() == rows && y.len() == cols, "gemv_t: dimensions mismatch");
        if rows == 0 {
            y.iter_mut().for_each(|v| *v *= beta);
            return;
        }
        for (col, yj) in a.as_slice().chunks_exact(rows).zip(y.iter_mut()) {
            let dot: f64 = col.iter().zip(x).map(|(a, b)| a * b).sum();
            *yj = if beta == 0.0 { dot } else { beta * *yj + dot };
        }
    }
}

crate::multiversion! {
    avx2_fma =>
    /// `y ← y + Mᵀ x` for a matrix whose column block `j` (width `col_step`) is zero above
    /// row `j · row_step` (like `Q_bar B_bar`): only the lower part is visited.
    pub fn gemv_t_block_lower(
        m: &DMatrix<f64>,
        row_step: usize,
        col_step: usize,
        x: &[f64],
        y: &mut [f64],
    ) {
        let nrows = m.nrows();
        assert!(
            x.len() == nrows && y.len() == m.ncols() && col_step > 0,
            "gemv_t_block_lower: dimensions mismatch"
        );
        let columns = m.as_slice().chunks_exact(nrows.max(1));
        for (c, (col, yc)) in columns.zip(y.iter_mut()).enumerate() {
            let r0 = ((c / col_step) * row_step).min(nrows);
            *yc += dot(&col[r0..], &x[r0..]);
        }
    }
}
