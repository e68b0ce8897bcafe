//! Strided views on `f64` slices: what the kernels read and write, without copies.

use nalgebra::{DMatrix, DVector};

/// Read-only strided block: element `(i, j)` is `data[i·rs + j·cs]`.
#[derive(Clone, Copy, Debug)]
pub struct View<'a> {
    pub(crate) data: &'a [f64],
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    pub(crate) rs: usize,
    pub(crate) cs: usize,
}

/// Mutable column-major block: element `(i, j)` is `data[i + j·ld]`.
#[derive(Debug)]
pub struct ViewMut<'a> {
    pub(crate) data: &'a mut [f64],
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    pub(crate) ld: usize,
}

/// Number of slice entries a `rows × cols` block with strides `(rs, cs)` spans.
fn extent(rows: usize, cols: usize, rs: usize, cs: usize) -> usize {
    if rows == 0 || cols == 0 {
        0
    } else {
        (rows - 1) * rs + (cols - 1) * cs + 1
    }
}

impl<'a> View<'a> {
    /// Panics if the block does not fit in `data` (an internal size error, never user input).
    #[inline]
    pub fn new(data: &'a [f64], rows: usize, cols: usize, rs: usize, cs: usize) -> Self {
        assert!(
            extent(rows, cols, rs, cs) <= data.len(),
            "view out of bounds"
        );
        Self {
            data,
            rows,
            cols,
            rs,
            cs,
        }
    }

    #[inline]
    pub fn mat(m: &'a DMatrix<f64>) -> Self {
        Self::new(m.as_slice(), m.nrows(), m.ncols(), 1, m.nrows())
    }

    #[inline]
    pub fn vec(v: &'a DVector<f64>) -> Self {
        Self::new(v.as_slice(), v.len(), 1, 1, v.len())
    }

    /// `rows × cols` sub-block starting at `(r0, c0)`.
    #[inline]
    pub fn block(self, r0: usize, c0: usize, rows: usize, cols: usize) -> Self {
        assert!(
            r0 + rows <= self.rows && c0 + cols <= self.cols,
            "block out of bounds"
        );
        let off = if rows == 0 || cols == 0 {
            0
        } else {
            r0 * self.rs + c0 * self.cs
        };
        Self::new(&self.data[off..], rows, cols, self.rs, self.cs)
    }

    #[inline]
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// The transpose (no copy: strides swap).
    #[inline]
    pub fn t(self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
            ..self
        }
    }

    #[inline]
    pub(crate) fn at(&self, i: usize, j: usize) -> f64 {
        self.data[i * self.rs + j * self.cs]
    }
}

impl<'a> ViewMut<'a> {
    #[inline]
    pub fn new(data: &'a mut [f64], rows: usize, cols: usize, ld: usize) -> Self {
        assert!(
            rows <= ld || cols <= 1,
            "leading dimension below the row count"
        );
        assert!(
            extent(rows, cols, 1, ld) <= data.len(),
            "view out of bounds"
        );
        Self {
            data,
            rows,
            cols,
            ld,
        }
    }

    #[inline]
    pub fn mat(m: &'a mut DMatrix<f64>) -> Self {
        let (rows, cols) = m.shape();
        Self::new(m.as_mut_slice(), rows, cols, rows)
    }

    #[inline]
    pub fn vec(v: &'a mut DVector<f64>) -> Self {
        let n = v.len();
        Self::new(v.as_mut_slice(), n, 1, n)
    }

    /// `rows × cols` sub-block starting at `(r0, c0)`.
    #[inline]
    pub fn block(self, r0: usize, c0: usize, rows: usize, cols: usize) -> Self {
        assert!(
            r0 + rows <= self.rows && c0 + cols <= self.cols,
            "block out of bounds"
        );
        let off = if rows == 0 || cols == 0 {
            0
        } else {
            r0 + c0 * self.ld
        };
        let ld = self.ld;
        Self::new(&mut self.data[off..], rows, cols, ld)
    }
}
