//! Copies between layouts: transpose, and the lower triangle mirrored onto the upper one.

use nalgebra::DMatrix;

use crate::{View, ViewMut};

/// `dst ← srcᵀ`.
pub fn transpose(src: View<'_>, dst: ViewMut<'_>) {
    assert!(
        src.rows == dst.cols && src.cols == dst.rows,
        "transpose: dimensions mismatch"
    );
    let ld = dst.ld;
    if dst.rows == 0 {
        return;
    }
    for j in 0..dst.cols {
        let col = &mut dst.data[j * ld..j * ld + dst.rows];
        if src.rs == 1 {
            // Row j of a column-major source: a strided walk without index checks.
            let row = src.data[j..].iter().step_by(src.cs.max(1));
            for (d, s) in col.iter_mut().zip(row) {
                *d = *s;
            }
        } else {
            for (i, d) in col.iter_mut().enumerate() {
                *d = src.at(j, i);
            }
        }
    }
}

/// Copies the strict lower triangle of a square matrix onto the strict upper one. Up to
/// 32 × 32 (the Riccati recursion's `P`, in L1) column `i` above the diagonal is row `i`
/// left of it, with unchecked indexing (half the time of the checked loop); larger ones
/// (the condensed Hessian) go by 16 × 16 tiles, since a plain loop then misses the cache
/// on every strided access.
pub fn mirror_lower(m: &mut DMatrix<f64>) {
    const T: usize = 16;
    let n = m.nrows();
    assert_eq!(m.ncols(), n, "mirror_lower: square matrix expected");
    if n <= 2 * T {
        let a = m.as_mut_slice().as_mut_ptr();
        for i in 1..n {
            for j in 0..i {
                // SAFETY: i, j < n, so both entries lie in the n × n matrix; they
                // differ (j < i), and nothing else borrows it.
                unsafe { *a.add(j + i * n) = *a.add(i + j * n) };
            }
        }
        return;
    }
    let a = m.as_mut_slice();
    for j0 in (0..n).step_by(T) {
        for i0 in (j0..n).step_by(T) {
            for j in j0..(j0 + T).min(n) {
                for i in i0.max(j + 1)..(i0 + T).min(n) {
                    a[j + i * n] = a[i + j * n];
                }
            }
        }
    }
}
