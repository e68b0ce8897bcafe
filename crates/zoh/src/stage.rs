//! The discrete affine model `x_{k+1} = A x_k + B u_k + d` and the [`Discretize`] trait of
//! the workspaces that produce it.

use nalgebra::{DMatrix, DVector};

use crate::expm::{check_finite, check_shape};
use crate::{augmented_size, check_dimension, ZohError};

/// One step `x_{k+1} = A_k x_k + B_k u_k + d_k` of a (possibly time-varying) affine model:
/// what a ZOH produces and what the MPC solvers consume.
#[derive(Debug, Clone, PartialEq)]
pub struct Stage {
    /// `A`, `nx×nx`.
    pub a: DMatrix<f64>,
    /// `B`, `nx×nu`.
    pub b: DMatrix<f64>,
    /// `d`, length `nx`.
    pub d: DVector<f64>,
}

impl Stage {
    /// Validated stage: `A` square, `B` with `nx` rows, `d` of length `nx`, every entry finite.
    pub fn new(a: DMatrix<f64>, b: DMatrix<f64>, d: DVector<f64>) -> Result<Self, ZohError> {
        let nx = a.nrows();
        if !a.is_square() {
            return Err(ZohError::NotSquare {
                what: "A",
                rows: nx,
                cols: a.ncols(),
            });
        }
        check_shape("B", &b, (nx, b.ncols()))?;
        check_shape("d", &d, (nx, 1))?;
        check_finite("A", &a)?;
        check_finite("B", &b)?;
        check_finite("d", &d)?;
        Ok(Self { a, b, d })
    }

    /// Linear stage (`d = 0`), validated as [`Stage::new`].
    pub fn linear(a: DMatrix<f64>, b: DMatrix<f64>) -> Result<Self, ZohError> {
        let d = DVector::zeros(a.nrows());
        Self::new(a, b, d)
    }

    /// The all-zero stage of `nx` states and `nu` inputs (a buffer for the `*_into` calls).
    ///
    /// Errors: [`ZohError::TooLarge`] when `nx + nu + 1 > MAX_DIMENSION`
    /// ([`crate::MAX_DIMENSION`]), the sizes the ZOH workspaces accept.
    pub fn zeros(nx: usize, nu: usize) -> Result<Self, ZohError> {
        check_dimension("nx + nu + 1", augmented_size(nx, nu))?;
        Ok(Self {
            a: DMatrix::zeros(nx, nx),
            b: DMatrix::zeros(nx, nu),
            d: DVector::zeros(nx),
        })
    }

    /// State dimension `nx`.
    pub fn nx(&self) -> usize {
        self.a.nrows()
    }

    /// Input dimension `nu`.
    pub fn nu(&self) -> usize {
        self.b.ncols()
    }
}

/// A ZOH workspace for fixed `(nx, nu)`: `(Ac, Bc, c, Ts) → (A, B, d)` without allocating.
///
/// Implemented by the general [`Zoh`](crate::Zoh) (Padé scaling and squaring of the
/// augmented matrix) and by [`SecondOrderZoh`](crate::SecondOrderZoh) (the power recurrence
/// of mechanical models, with the general one as fallback), so that code generic over
/// `D: Discretize` runs either.
pub trait Discretize {
    /// Number of states `nx`.
    fn nx(&self) -> usize;

    /// Number of inputs `nu`.
    fn nu(&self) -> usize;

    /// `A`, `B` of the ZOH of `ẋ = Ac x + Bc u` into `a` (`nx×nx`) and `b` (`nx×nu`).
    ///
    /// Errors: bad `ts`, wrong shapes (inputs or outputs), non-finite entries, overflow. On
    /// error the outputs are left untouched.
    fn discretize_into(
        &mut self,
        ac: &DMatrix<f64>,
        bc: &DMatrix<f64>,
        ts: f64,
        a: &mut DMatrix<f64>,
        b: &mut DMatrix<f64>,
    ) -> Result<(), ZohError>;

    /// `A`, `B`, `d` of the ZOH of `ẋ = Ac x + Bc u + c` into `a`, `b` and `d` (length `nx`).
    /// Errors as [`Discretize::discretize_into`]; on error the outputs are left untouched.
    #[allow(clippy::too_many_arguments)]
    fn discretize_affine_into(
        &mut self,
        ac: &DMatrix<f64>,
        bc: &DMatrix<f64>,
        c: &DVector<f64>,
        ts: f64,
        a: &mut DMatrix<f64>,
        b: &mut DMatrix<f64>,
        d: &mut DVector<f64>,
    ) -> Result<(), ZohError>;

    /// [`Discretize::discretize_affine_into`] into the blocks of `stage`.
    fn discretize_stage_into(
        &mut self,
        ac: &DMatrix<f64>,
        bc: &DMatrix<f64>,
        c: &DVector<f64>,
        ts: f64,
        stage: &mut Stage,
    ) -> Result<(), ZohError> {
        let Stage { a, b, d } = stage;
        self.discretize_affine_into(ac, bc, c, ts, a, b, d)
    }
}
