//! Rigid-body dynamics backends: `M(q) q̈ + C(q, q̇) q̇ + g(q) = τ`.
use crate::error::DynamicsError;
use nalgebra::{DMatrix, DVector};

/// Continuous linearization of `ẋ = f(x, u) = [v; ABA(q, v, τ)]` at `(x*, u*)` in the
/// tangent space: `δẋ ≈ Ac δx + Bc δu + c`.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousLinearization {
    /// `[[0, I], [∂q̈/∂q, ∂q̈/∂v]]`, `2nv × 2nv`.
    pub ac: DMatrix<f64>,
    /// `[[0], [M⁻¹(q*)]]`, `2nv × nv`.
    pub bc: DMatrix<f64>,
    /// `f(x*, u*) = [v*; q̈*]`, `2nv` (the caller subtracts `ẋ*` where it has one).
    pub f: DVector<f64>,
}

/// Largest tangent dimension `nv` the buffers of this crate are made for. Pinocchio's data
/// alone takes `64 nv³` bytes (69 GB at 1024), so no backend reaches it.
pub const MAX_DOF: usize = 1024;

impl ContinuousLinearization {
    /// Whether the blocks have the shapes of `nv` velocities.
    pub fn fits(&self, nv: usize) -> bool {
        let Some(nx) = nv.checked_mul(2) else {
            return false;
        };
        self.ac.shape() == (nx, nx) && self.bc.shape() == (nx, nv) && self.f.len() == nx
    }

    /// Zero blocks for `nv` velocities (`Ac` 2nv × 2nv, `Bc` 2nv × nv, `f` 2nv): a buffer
    /// for [`Dynamics::linearize_into`]. Above [`MAX_DOF`] the blocks are empty rather than
    /// an allocation that cannot succeed (`fits(nv)` is then false).
    pub fn zeros(nv: usize) -> Self {
        let nv = if nv > MAX_DOF { 0 } else { nv };
        Self {
            ac: DMatrix::zeros(2 * nv, 2 * nv),
            bc: DMatrix::zeros(2 * nv, nv),
            f: DVector::zeros(2 * nv),
        }
    }
}

/// A dynamics backend for a fixed-base, fully actuated robot (`nu = nv`).
///
/// Configurations `q` have `nq` entries (continuous joints take two, `cos θ, sin θ`, as in
/// Pinocchio); velocities, accelerations and torques have `nv`.
pub trait Dynamics {
    /// Configuration-space dimension.
    fn nq(&self) -> usize;
    /// Tangent-space dimension (= number of actuated joints).
    fn nv(&self) -> usize;
    /// `q ⊕ δq`.
    fn integrate(&self, q: &DVector<f64>, dq: &DVector<f64>)
        -> Result<DVector<f64>, DynamicsError>;
    /// [`Self::integrate`] into `out` (`nq` entries; the control loop's per-step call):
    /// backends override this to write in place. On error `out` is unspecified.
    fn integrate_into(
        &self,
        q: &DVector<f64>,
        dq: &DVector<f64>,
        out: &mut DVector<f64>,
    ) -> Result<(), DynamicsError> {
        let q1 = self.integrate(q, dq)?;
        if out.len() != q1.len() {
            return Err(DynamicsError::DimensionMismatch {
                what: "integrate output",
                expected: q1.len(),
                got: out.len(),
            });
        }
        out.copy_from(&q1);
        Ok(())
    }
    /// `q1 ⊖ q0`, the tangent vector taking `q0` to `q1`.
    fn difference(
        &self,
        q0: &DVector<f64>,
        q1: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError>;
    /// [`Self::difference`] into `out` (`nv` entries; the control loop's per-step call):
    /// backends override this to write in place. On error `out` is unspecified.
    fn difference_into(
        &self,
        q0: &DVector<f64>,
        q1: &DVector<f64>,
        out: &mut DVector<f64>,
    ) -> Result<(), DynamicsError> {
        let dq = self.difference(q0, q1)?;
        if out.len() != dq.len() {
            return Err(DynamicsError::DimensionMismatch {
                what: "difference output",
                expected: dq.len(),
                got: out.len(),
            });
        }
        out.copy_from(&dq);
        Ok(())
    }
    /// The neutral configuration (all joint angles zero).
    fn neutral(&self) -> DVector<f64>;
    /// Forward dynamics `q̈ = ABA(q, v, τ)`.
    fn aba(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError>;
    /// Inverse dynamics `τ = RNEA(q, v, a)`.
    fn rnea(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        a: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError>;
    /// Joint-space inertia `M(q)`, symmetric positive definite.
    fn mass_matrix(&mut self, q: &DVector<f64>) -> Result<DMatrix<f64>, DynamicsError>;
    /// Coriolis matrix `C(q, v)` with `Ṁ − 2C` skew-symmetric.
    fn coriolis(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
    ) -> Result<DMatrix<f64>, DynamicsError>;
    /// Generalized gravity `g(q)`.
    fn gravity(&mut self, q: &DVector<f64>) -> Result<DVector<f64>, DynamicsError>;
    /// Continuous linearization at `(q, v, τ)`.
    fn linearize(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
    ) -> Result<ContinuousLinearization, DynamicsError>;
    /// [`Self::linearize`] into `out` (the control loop's per-step call): backends override
    /// this to reuse `out`'s buffers. On error `out` is unspecified.
    fn linearize_into(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
        out: &mut ContinuousLinearization,
    ) -> Result<(), DynamicsError> {
        *out = self.linearize(q, v, tau)?;
        Ok(())
    }
    /// [`Self::linearize_into`] at a point given by its acceleration: `a` is `q̈` at
    /// `(q, v, τ)`, i.e. `τ = RNEA(q, v, a)` (a nominal trajectory has both). A backend with
    /// inverse-dynamics derivatives overrides this to linearize from `a` with no
    /// forward-dynamics pass (`∂q̈/∂q = −M⁻¹ ∂τ/∂q`, `∂q̈/∂v = −M⁻¹ ∂τ/∂v` at fixed `τ`); the
    /// default linearizes at `tau`. Both give the same `Ac`, `Bc` up to roundoff; the
    /// acceleration part of `f` is `a` or `ABA(q, v, τ)`. On error `out` is unspecified.
    fn linearize_at_acceleration_into(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        a: &DVector<f64>,
        tau: &DVector<f64>,
        out: &mut ContinuousLinearization,
    ) -> Result<(), DynamicsError> {
        let _ = a;
        self.linearize_into(q, v, tau, out)
    }
    /// An independent instance with the same dynamics, bit for bit, and workspaces of its
    /// own, that can move to another thread: for a second thread of one controller (the
    /// tracker's prefetch thread). `Ok(None)` (the default) when the backend cannot make one.
    fn duplicate(&self) -> Result<Option<Box<dyn Dynamics + Send>>, DynamicsError> {
        Ok(None)
    }
    /// Linearize at many points; backends override this to make one call per batch.
    fn linearize_batch(
        &mut self,
        points: &[(DVector<f64>, DVector<f64>, DVector<f64>)],
    ) -> Result<Vec<ContinuousLinearization>, DynamicsError> {
        points
            .iter()
            .map(|(q, v, tau)| self.linearize(q, v, tau))
            .collect()
    }
    /// Forward dynamics at many points `(q, v, τ)`; backends override this to make one call per
    /// batch.
    fn aba_batch(
        &mut self,
        points: &[(DVector<f64>, DVector<f64>, DVector<f64>)],
    ) -> Result<Vec<DVector<f64>>, DynamicsError> {
        points
            .iter()
            .map(|(q, v, tau)| self.aba(q, v, tau))
            .collect()
    }
    /// Inverse dynamics at many points; backends override this to make one call per batch.
    fn rnea_batch(
        &mut self,
        points: &[(DVector<f64>, DVector<f64>, DVector<f64>)],
    ) -> Result<Vec<DVector<f64>>, DynamicsError> {
        points.iter().map(|(q, v, a)| self.rnea(q, v, a)).collect()
    }
}
