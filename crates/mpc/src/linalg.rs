//! Small validation and dense linear-algebra helpers shared by the crate.

use nalgebra::{Complex, DMatrix, DVector, Schur, SymmetricEigen};

use crate::MpcError;

/// Relative tolerance on `max |M − Mᵀ| / max |M|` for weights read as symmetric.
/// Products such as `AᵀPA` are symmetric to ~1e-15 relative; 1e-10 leaves room for
/// matrices assembled by users while still catching real asymmetry.
pub(crate) const SYMMETRY_TOL: f64 = 1e-10;
/// Relative tolerance on a negative eigenvalue of a PSD weight: eigenvalues are
/// accurate to ~n·eps·‖M‖, so `−1e-10·‖M‖` only accepts roundoff.
pub(crate) const PSD_TOL: f64 = 1e-10;
/// Iteration caps for the eigen solvers (they converge in a few sweeps per eigenvalue).
const EIGEN_MAX_ITER: usize = 10_000;

pub(crate) fn shape(m: &DMatrix<f64>) -> (usize, usize) {
    (m.nrows(), m.ncols())
}

pub(crate) fn check_shape(
    what: &'static str,
    m: &DMatrix<f64>,
    expected: (usize, usize),
) -> Result<(), MpcError> {
    if shape(m) != expected {
        return Err(MpcError::DimensionMismatch {
            what,
            expected,
            got: shape(m),
        });
    }
    Ok(())
}

pub(crate) fn check_len(what: &'static str, v: &DVector<f64>, n: usize) -> Result<(), MpcError> {
    if v.len() != n {
        return Err(MpcError::DimensionMismatch {
            what,
            expected: (n, 1),
            got: (v.len(), 1),
        });
    }
    Ok(())
}

/// Square and non-empty; returns the size.
pub(crate) fn check_square(what: &'static str, m: &DMatrix<f64>) -> Result<usize, MpcError> {
    let n = m.nrows();
    if n == 0 {
        return Err(MpcError::EmptyDimension { what });
    }
    check_shape(what, m, (n, n))?;
    Ok(n)
}

pub(crate) fn check_finite_m(what: &'static str, m: &DMatrix<f64>) -> Result<(), MpcError> {
    if m.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(MpcError::NonFinite { what })
    }
}

pub(crate) fn check_finite_v(what: &'static str, v: &DVector<f64>) -> Result<(), MpcError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(MpcError::NonFinite { what })
    }
}

pub(crate) fn max_abs(m: &DMatrix<f64>) -> f64 {
    m.iter().fold(0.0_f64, |acc, v| acc.max(v.abs()))
}

pub(crate) fn asymmetry(m: &DMatrix<f64>) -> f64 {
    let n = m.nrows().min(m.ncols());
    let mut worst = 0.0_f64;
    for j in 0..n {
        for i in (j + 1)..n {
            worst = worst.max((m[(i, j)] - m[(j, i)]).abs());
        }
    }
    worst
}

pub(crate) fn check_symmetric(what: &'static str, m: &DMatrix<f64>) -> Result<(), MpcError> {
    let asym = asymmetry(m);
    if asym > SYMMETRY_TOL * max_abs(m) {
        return Err(MpcError::NotSymmetric {
            what,
            asymmetry: asym,
        });
    }
    Ok(())
}

/// `M ← (M + Mᵀ)/2`, in place.
pub(crate) fn symmetrize(m: &mut DMatrix<f64>) {
    let n = m.nrows().min(m.ncols());
    for j in 0..n {
        for i in (j + 1)..n {
            let avg = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = avg;
            m[(j, i)] = avg;
        }
    }
}

/// (min, max |.|) eigenvalues of a symmetric matrix; NaN if the eigen solver fails.
pub(crate) fn sym_eigen_range(m: &DMatrix<f64>) -> (f64, f64) {
    match SymmetricEigen::try_new(m.clone(), f64::EPSILON, EIGEN_MAX_ITER) {
        Some(eig) => {
            let min = eig
                .eigenvalues
                .iter()
                .copied()
                .fold(f64::INFINITY, f64::min);
            let scale = eig.eigenvalues.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
            (min, scale)
        }
        None => (f64::NAN, f64::NAN),
    }
}

pub(crate) fn min_eigenvalue(m: &DMatrix<f64>) -> f64 {
    sym_eigen_range(m).0
}

/// Symmetric (within [`SYMMETRY_TOL`]) and positive semidefinite (within [`PSD_TOL`]).
pub(crate) fn check_psd(what: &'static str, m: &DMatrix<f64>) -> Result<(), MpcError> {
    check_symmetric(what, m)?;
    let (min, scale) = sym_eigen_range(m);
    // NaN (solver failure) fails the test too.
    if min.is_nan() || min < -PSD_TOL * scale {
        return Err(MpcError::NotPositiveSemidefinite {
            what,
            min_eigenvalue: min,
        });
    }
    Ok(())
}

/// Symmetric and numerically positive definite: `λ_min > n·eps·λ_max`, the usual
/// numerical-rank criterion, so a matrix Cholesky can factor reliably.
pub(crate) fn check_pd(what: &'static str, m: &DMatrix<f64>) -> Result<(), MpcError> {
    check_symmetric(what, m)?;
    let (min, scale) = sym_eigen_range(m);
    let n = m.nrows() as f64;
    if min.is_nan() || min <= n * f64::EPSILON * scale || min <= 0.0 {
        return Err(MpcError::NotPositiveDefinite {
            what,
            min_eigenvalue: min,
        });
    }
    Ok(())
}

/// Eigenvalues of a general real square matrix (None if the Schur iteration fails or an
/// eigenvalue is not finite, as entries near f64::MAX can make it).
pub(crate) fn eigenvalues(m: &DMatrix<f64>) -> Option<Vec<Complex<f64>>> {
    let schur = Schur::try_new(m.clone(), f64::EPSILON, EIGEN_MAX_ITER)?;
    let eig: Vec<Complex<f64>> = schur.complex_eigenvalues().iter().copied().collect();
    eig.iter()
        .all(|l| l.re.is_finite() && l.im.is_finite())
        .then_some(eig)
}

/// max |λ(M)| (None if the Schur iteration fails).
pub(crate) fn spectral_radius(m: &DMatrix<f64>) -> Option<f64> {
    eigenvalues(m).map(|ev| ev.iter().fold(0.0_f64, |a, l| a.max(l.norm())))
}

/// Frobenius norm.
pub(crate) fn fro(m: &DMatrix<f64>) -> f64 {
    m.norm()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn symmetrize_and_asymmetry() {
        let mut m = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 4.0, 3.0]);
        assert_eq!(asymmetry(&m), 2.0);
        symmetrize(&mut m);
        assert_eq!(asymmetry(&m), 0.0);
        assert_eq!(m[(0, 1)], 3.0);
    }

    #[test]
    fn psd_and_pd_checks() {
        let psd = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 0.0]));
        assert!(check_psd("Q", &psd).is_ok());
        assert!(matches!(
            check_pd("R", &psd),
            Err(MpcError::NotPositiveDefinite { .. })
        ));
        let indef = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, -1.0]));
        assert!(matches!(
            check_psd("Q", &indef),
            Err(MpcError::NotPositiveSemidefinite { min_eigenvalue, .. }) if (min_eigenvalue + 1.0).abs() < 1e-14
        ));
    }

    #[test]
    fn spectral_radius_of_rotation_is_one() {
        let (s, c) = 0.3_f64.sin_cos();
        let rot = DMatrix::from_row_slice(2, 2, &[c, -s, s, c]);
        let rho = spectral_radius(&rot).expect("schur converges");
        assert!((rho - 1.0).abs() < 1e-14, "rho = {rho}");
    }
}
