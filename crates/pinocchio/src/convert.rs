//! NumPy ↔ nalgebra conversion and input validation.
//!
//! NumPy arrays are row-major. A batch of `n` vectors of length `m` crosses as an `(n, m)`
//! C-order array, which has the same memory as the column-major `m × n` nalgebra matrix
//! whose columns are the points: no reordering either way.
use crate::error::PinocchioError;
use nalgebra::DMatrix;
use numpy::prelude::*;
use numpy::{PyArray1, PyArrayDyn};
use pyo3::prelude::*;

/// Fails with `DimensionMismatch` unless `got == expected`.
pub(crate) fn check_len(
    what: &'static str,
    point: Option<usize>,
    expected: usize,
    got: usize,
) -> Result<(), PinocchioError> {
    if expected == got {
        Ok(())
    } else {
        Err(PinocchioError::DimensionMismatch {
            what,
            point,
            expected,
            got,
        })
    }
}

/// Fails with `NonFinite` at the first NaN or infinity.
pub(crate) fn check_finite(
    what: &'static str,
    point: Option<usize>,
    values: &[f64],
) -> Result<(), PinocchioError> {
    // The branch-free scan first (it vectorizes); the position only on failure.
    if values.iter().fold(true, |ok, x| ok & x.is_finite()) {
        return Ok(());
    }
    match values.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(index) => Err(PinocchioError::NonFinite { what, point, index }),
    }
}

/// Checks a batch given as a matrix whose columns are points: `rows` rows, `n` columns,
/// all finite.
pub(crate) fn check_batch(
    what: &'static str,
    m: &DMatrix<f64>,
    rows: usize,
    n: usize,
) -> Result<(), PinocchioError> {
    check_len(what, None, rows, m.nrows())?;
    if m.ncols() != n {
        return Err(PinocchioError::DimensionMismatch {
            what: "number of points (columns)",
            point: None,
            expected: n,
            got: m.ncols(),
        });
    }
    for (k, col) in m.column_iter().enumerate() {
        if let Some(index) = col.iter().position(|x| !x.is_finite()) {
            return Err(PinocchioError::NonFinite {
                what,
                point: Some(k),
                index,
            });
        }
    }
    Ok(())
}

/// A 1-D NumPy copy of `values`.
pub(crate) fn vector_in<'py>(py: Python<'py>, values: &[f64]) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, values)
}

/// The `(n, rows)` C-order NumPy copy of a matrix whose `n` columns are points.
pub(crate) fn batch_in<'py>(
    py: Python<'py>,
    m: &DMatrix<f64>,
    what: &str,
) -> Result<Bound<'py, PyAny>, PinocchioError> {
    PyArray1::from_slice(py, m.as_slice())
        .reshape([m.ncols(), m.nrows()])
        .map(Bound::into_any)
        .map_err(|e| PinocchioError::Python {
            context: format!("building the NumPy array for {what}"),
            message: e.to_string(),
        })
}

/// `f` applied to the row-major entries of a float64 NumPy array of exactly `shape`, read
/// in place when the array is C-contiguous (Pinocchio's results are) and copied otherwise.
pub(crate) fn with_array<R>(
    obj: &Bound<'_, PyAny>,
    shape: &[usize],
    context: &str,
    f: impl FnOnce(&[f64]) -> R,
) -> Result<R, PinocchioError> {
    let arr = obj
        .cast::<PyArrayDyn<f64>>()
        .map_err(|e| PinocchioError::Python {
            context: context.to_owned(),
            message: format!("expected a float64 array: {e}"),
        })?;
    if arr.shape() == shape && arr.is_c_contiguous() {
        // SAFETY: the GIL is held while `f` runs and no Python code runs meanwhile, so
        // nothing writes the array; no mutable Rust view of it exists.
        if let Ok(values) = unsafe { arr.as_slice() } {
            return Ok(f(values));
        }
    }
    read_array(obj, shape, context).map(|values| f(&values))
}

/// [`with_array`] for an `n × n` array that may also come in Fortran order (Pinocchio
/// returns `data.M` so): `f(values, row_major)` reads it in place either way.
pub(crate) fn with_square_array<R>(
    obj: &Bound<'_, PyAny>,
    n: usize,
    context: &str,
    f: impl FnOnce(&[f64], bool) -> R,
) -> Result<R, PinocchioError> {
    if let Ok(arr) = obj.cast::<PyArrayDyn<f64>>() {
        if arr.shape() == [n, n] && arr.is_fortran_contiguous() && !arr.is_c_contiguous() {
            // SAFETY: as in `with_array`.
            if let Ok(values) = unsafe { arr.as_slice() } {
                return Ok(f(values, false));
            }
        }
    }
    with_array(obj, &[n, n], context, |values| f(values, true))
}

/// Copies a float64 NumPy array of exactly `shape` into a row-major `Vec`.
pub(crate) fn read_array(
    obj: &Bound<'_, PyAny>,
    shape: &[usize],
    context: &str,
) -> Result<Vec<f64>, PinocchioError> {
    let bad = |message: String| PinocchioError::Python {
        context: context.to_owned(),
        message,
    };
    let arr = obj
        .cast::<PyArrayDyn<f64>>()
        .map_err(|e| bad(format!("expected a float64 array: {e}")))?;
    let ro = arr.try_readonly().map_err(|e| bad(e.to_string()))?;
    let view = ro.as_array();
    if view.shape() != shape {
        return Err(bad(format!(
            "expected shape {shape:?}, got {:?}",
            view.shape()
        )));
    }
    // `iter` walks in logical (row-major) order whatever the strides (Eigen's memory is
    // column-major).
    Ok(match view.as_slice() {
        Some(s) => s.to_vec(),
        None => view.iter().copied().collect(),
    })
}

/// Fails with `NonFiniteResult` if any value is not finite; `chunk` values per point.
pub(crate) fn check_result(
    what: &'static str,
    batch: bool,
    values: &[f64],
    chunk: usize,
) -> Result<(), PinocchioError> {
    // The branch-free scan first (it vectorizes); the position only on failure.
    if values.iter().fold(true, |ok, x| ok & x.is_finite()) {
        return Ok(());
    }
    match values.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(PinocchioError::NonFiniteResult {
            what,
            point: batch.then(|| i / chunk.max(1)),
        }),
    }
}

/// Copies the upper triangle onto the lower one (Pinocchio fills only the upper triangle
/// of `M` and `M⁻¹`).
pub(crate) fn symmetrize_upper(m: &mut DMatrix<f64>) {
    let n = m.nrows().min(m.ncols());
    for j in 0..n {
        for i in (j + 1)..n {
            m[(i, j)] = m[(j, i)];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn symmetrize_copies_the_upper_triangle_down() {
        let mut m = DMatrix::from_row_slice(3, 3, &[1.0, 2.0, 3.0, 9.0, 4.0, 5.0, 9.0, 9.0, 6.0]);
        symmetrize_upper(&mut m);
        assert_eq!(
            m,
            DMatrix::from_row_slice(3, 3, &[1.0, 2.0, 3.0, 2.0, 4.0, 5.0, 3.0, 5.0, 6.0])
        );
    }

    #[test]
    fn batches_report_the_offending_point() {
        let mut m = DMatrix::zeros(2, 3);
        m[(1, 2)] = f64::NAN;
        match check_batch("q", &m, 2, 3) {
            Err(PinocchioError::NonFinite {
                what: "q",
                point: Some(2),
                index: 1,
            }) => {}
            other => panic!("unexpected {other:?}"),
        }
        assert!(matches!(
            check_batch("q", &m, 3, 3),
            Err(PinocchioError::DimensionMismatch {
                expected: 3,
                got: 2,
                ..
            })
        ));
        assert!(matches!(
            check_batch("q", &m, 2, 4),
            Err(PinocchioError::DimensionMismatch {
                expected: 4,
                got: 3,
                ..
            })
        ));
    }

    #[test]
    fn non_finite_results_name_the_point() {
        let v = [0.0, 1.0, 2.0, f64::INFINITY];
        assert!(matches!(
            check_result("ddq", true, &v, 2),
            Err(PinocchioError::NonFiniteResult {
                what: "ddq",
                point: Some(1)
            })
        ));
        assert!(check_result("ddq", false, &v[..3], 3).is_ok());
    }
}
