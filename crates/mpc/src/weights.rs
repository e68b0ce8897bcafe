//! Cost weights `Q`, `R`, `P`.

use nalgebra::{DMatrix, DVector};

use crate::limits::Bytes;
use crate::linalg::{check_finite_m, check_pd, check_psd, check_square, shape, symmetrize};
use crate::MpcError;

/// Stage weight `Q ⪰ 0` (nx × nx), input weight `R ≻ 0` (nu × nu) and terminal weight
/// `P ⪰ 0` (nx × nx) of the cost `J_N`.
///
/// Built through [`Weights::new`] the matrices are validated (finite, symmetric within
/// 1e-10 relative, PSD/PD) and stored exactly symmetric.
#[derive(Debug, Clone, PartialEq)]
pub struct Weights {
    pub q: DMatrix<f64>,
    pub r: DMatrix<f64>,
    pub p: DMatrix<f64>,
}

impl Weights {
    /// Validates and stores `Q`, `R`, `P`.
    pub fn new(q: DMatrix<f64>, r: DMatrix<f64>, p: DMatrix<f64>) -> Result<Self, MpcError> {
        let nx = check_square("Q", &q)?;
        check_square("R", &r)?;
        if shape(&p) != (nx, nx) {
            return Err(MpcError::DimensionMismatch {
                what: "P",
                expected: (nx, nx),
                got: shape(&p),
            });
        }
        check_finite_m("Q", &q)?;
        check_finite_m("R", &r)?;
        check_finite_m("P", &p)?;
        check_psd("Q", &q)?;
        check_pd("R", &r)?;
        check_psd("P", &p)?;
        let (mut q, mut r, mut p) = (q, r, p);
        symmetrize(&mut q);
        symmetrize(&mut r);
        symmetrize(&mut p);
        Ok(Self { q, r, p })
    }

    /// Diagonal weights from their diagonals.
    ///
    /// Errors as [`Weights::new`], and [`MpcError::TooMuchMemory`] when the three dense
    /// `n×n` matrices would exceed [`MAX_WORKSPACE_BYTES`](crate::MAX_WORKSPACE_BYTES)
    /// (checked before they are allocated).
    pub fn diagonal(q: &[f64], r: &[f64], p: &[f64]) -> Result<Self, MpcError> {
        let (nx, nu) = (q.len(), r.len());
        (Bytes::f64s(&[nx, nx]).times(2) + Bytes::f64s(&[nu, nu])).check(
            "the weights Q, R, P (dense)",
            (nx, nu, 0),
            "use fewer states and inputs",
        )?;
        let diag = |v: &[f64]| DMatrix::from_diagonal(&DVector::from_column_slice(v));
        Self::new(diag(q), diag(r), diag(p))
    }

    /// `Q`, `R` and the terminal weight `P = Q` (the lesson's "simple choice").
    pub fn terminal_q(q: DMatrix<f64>, r: DMatrix<f64>) -> Result<Self, MpcError> {
        let p = q.clone();
        Self::new(q, r, p)
    }

    /// `Q`, `R` and the terminal weight `P` = stabilizing DARE solution of `(A, B, Q, R)`,
    /// which makes `K_N = K_∞` for every horizon and `V_N` a Lyapunov function.
    pub fn dare_terminal(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        q: DMatrix<f64>,
        r: DMatrix<f64>,
    ) -> Result<Self, MpcError> {
        let dare = crate::solve_dare(a, b, &q, &r)?;
        Self::new(q, r, dare.p)
    }

    /// State dimension nx.
    pub fn nx(&self) -> usize {
        self.q.nrows()
    }

    /// Input dimension nu.
    pub fn nu(&self) -> usize {
        self.r.nrows()
    }

    /// Re-runs the checks of [`Weights::new`] (the fields are public and may have been edited).
    pub fn validate(&self) -> Result<(), MpcError> {
        Self::new(self.q.clone(), self.r.clone(), self.p.clone()).map(|_| ())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn diagonal_builds_the_lesson_weights() {
        let w = Weights::diagonal(&[10.0, 1.0], &[0.1], &[10.0, 1.0]).expect("valid weights");
        assert_eq!(w.q, DMatrix::from_row_slice(2, 2, &[10.0, 0.0, 0.0, 1.0]));
        assert_eq!(w.r, DMatrix::from_element(1, 1, 0.1));
        assert_eq!((w.nx(), w.nu()), (2, 1));
    }

    #[test]
    fn wrong_shapes_are_reported() {
        let q = DMatrix::<f64>::identity(2, 2);
        let r = DMatrix::<f64>::identity(1, 1);
        let err = Weights::new(q.clone(), r.clone(), DMatrix::identity(3, 3)).unwrap_err();
        assert_eq!(
            err,
            MpcError::DimensionMismatch {
                what: "P",
                expected: (2, 2),
                got: (3, 3)
            }
        );
        let err = Weights::new(DMatrix::zeros(2, 3), r.clone(), q.clone()).unwrap_err();
        assert!(matches!(err, MpcError::DimensionMismatch { what: "Q", .. }));
        let err = Weights::new(q.clone(), DMatrix::zeros(1, 2), q.clone()).unwrap_err();
        assert!(matches!(err, MpcError::DimensionMismatch { what: "R", .. }));
        let err = Weights::new(DMatrix::zeros(0, 0), r, q).unwrap_err();
        assert_eq!(err, MpcError::EmptyDimension { what: "Q" });
    }

    #[test]
    fn invalid_values_are_reported() {
        let err = Weights::diagonal(&[f64::NAN, 1.0], &[0.1], &[1.0, 1.0]).unwrap_err();
        assert_eq!(err, MpcError::NonFinite { what: "Q" });
        let err = Weights::diagonal(&[1.0, 1.0], &[f64::INFINITY], &[1.0, 1.0]).unwrap_err();
        assert_eq!(err, MpcError::NonFinite { what: "R" });
        let asym = DMatrix::from_row_slice(2, 2, &[1.0, 0.5, 0.0, 1.0]);
        let err = Weights::new(asym, DMatrix::identity(1, 1), DMatrix::identity(2, 2)).unwrap_err();
        assert_eq!(
            err,
            MpcError::NotSymmetric {
                what: "Q",
                asymmetry: 0.5
            }
        );
        let err = Weights::diagonal(&[1.0, -2.0], &[0.1], &[1.0, 1.0]).unwrap_err();
        assert!(matches!(
            err,
            MpcError::NotPositiveSemidefinite { what: "Q", min_eigenvalue } if min_eigenvalue == -2.0
        ));
        let err = Weights::diagonal(&[1.0, 1.0], &[0.1], &[1.0, -1.0]).unwrap_err();
        assert!(matches!(
            err,
            MpcError::NotPositiveSemidefinite { what: "P", .. }
        ));
        let err = Weights::diagonal(&[1.0, 1.0], &[0.0], &[1.0, 1.0]).unwrap_err();
        assert!(matches!(
            err,
            MpcError::NotPositiveDefinite { what: "R", .. }
        ));
        let err = Weights::diagonal(&[1.0, 1.0], &[-0.1], &[1.0, 1.0]).unwrap_err();
        assert!(
            matches!(err, MpcError::NotPositiveDefinite { what: "R", min_eigenvalue } if min_eigenvalue == -0.1)
        );
    }

    #[test]
    fn psd_q_with_zero_eigenvalue_is_accepted_and_symmetrized() {
        let q = DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 1.0 + 1e-14, 1.0]);
        let w = Weights::new(q.clone(), DMatrix::identity(1, 1), q).expect("PSD up to roundoff");
        assert_eq!(w.q[(0, 1)], w.q[(1, 0)]);
    }
}
