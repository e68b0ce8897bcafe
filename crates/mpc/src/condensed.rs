//! The condensed (dense) unconstrained MPC problem.

use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

use crate::linalg::{check_finite_v, check_len, min_eigenvalue, shape, symmetrize};
use crate::prediction::{check_model, check_stages};
use crate::{MpcError, Prediction, Stage, Weights};

/// Condensed MPC: `Q_bar`, `R_bar`, `H = B_barᵀ Q_bar B_bar + R_bar`, `F = B_barᵀ Q_bar A_bar`
/// and the Cholesky factor of `H`, built once; every solve is two triangular solves.
///
/// `U* = −H⁻¹ (F x_k + B_barᵀ Q_bar (d_bar − R_k))` with `R_k = [r_{k+1}; …; r_{k+N}]`.
#[derive(Debug, Clone)]
pub struct CondensedMpc {
    core: Core,
    /// Scratch `d_bar − R_k` (N·nx).
    e: DVector<f64>,
    /// Scratch `U*` for [`crate::receding::Controller`] use (N·nu).
    u_ws: DVector<f64>,
}

#[derive(Debug, Clone)]
struct Core {
    nx: usize,
    nu: usize,
    horizon: usize,
    weights: Weights,
    prediction: Prediction,
    q_bar: DMatrix<f64>,
    r_bar: DMatrix<f64>,
    /// `Q_bar B_bar`; its transpose is `B_barᵀ Q_bar` (Q_bar is symmetric).
    qb: DMatrix<f64>,
    h: DMatrix<f64>,
    f: DMatrix<f64>,
    /// None only after a failed [`CondensedMpc::update_ltv`].
    chol: Option<Cholesky<f64, Dyn>>,
    /// Whether `d_bar` has a nonzero entry (skips a product in the LTI case).
    affine: bool,
}

fn check_weights(weights: &Weights, nx: usize, nu: usize) -> Result<(), MpcError> {
    for (what, m, n) in [
        ("Q", &weights.q, nx),
        ("R", &weights.r, nu),
        ("P", &weights.p, nx),
    ] {
        if shape(m) != (n, n) {
            return Err(MpcError::DimensionMismatch {
                what,
                expected: (n, n),
                got: shape(m),
            });
        }
    }
    // The fields are public: re-check values, not only shapes.
    weights.validate()
}

impl CondensedMpc {
    /// LTI problem for `x_{k+1} = A x_k + B u_k` over `horizon` steps.
    pub fn lti(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        weights: &Weights,
        horizon: usize,
    ) -> Result<Self, MpcError> {
        let (nx, nu) = check_model(a, b)?;
        check_weights(weights, nx, nu)?;
        let prediction = Prediction::lti(a, b, horizon)?;
        Self::from_prediction(prediction, weights, nx, nu, horizon)
    }

    /// LTV problem; `stages[i]` models step `k+i → k+i+1` and the horizon is `stages.len()`.
    pub fn ltv(stages: &[Stage], weights: &Weights) -> Result<Self, MpcError> {
        let (nx, nu) = check_stages(stages)?;
        check_weights(weights, nx, nu)?;
        let prediction = Prediction::ltv(stages)?;
        Self::from_prediction(prediction, weights, nx, nu, stages.len())
    }

    fn from_prediction(
        prediction: Prediction,
        weights: &Weights,
        nx: usize,
        nu: usize,
        horizon: usize,
    ) -> Result<Self, MpcError> {
        let n = horizon;
        let mut q_bar = DMatrix::zeros(n * nx, n * nx);
        for i in 0..n {
            let w = if i + 1 == n { &weights.p } else { &weights.q };
            q_bar.view_mut((i * nx, i * nx), (nx, nx)).copy_from(w);
        }
        let mut r_bar = DMatrix::zeros(n * nu, n * nu);
        for i in 0..n {
            r_bar
                .view_mut((i * nu, i * nu), (nu, nu))
                .copy_from(&weights.r);
        }
        let mut core = Core {
            nx,
            nu,
            horizon,
            weights: weights.clone(),
            prediction,
            q_bar,
            r_bar,
            qb: DMatrix::zeros(n * nx, n * nu),
            h: DMatrix::zeros(n * nu, n * nu),
            f: DMatrix::zeros(n * nu, nx),
            chol: None,
            affine: false,
        };
        core.assemble()?;
        Ok(Self {
            core,
            e: DVector::zeros(n * nx),
            u_ws: DVector::zeros(n * nu),
        })
    }

    /// Rebuilds the prediction, `H`, `F` and the factor for new stages of the same sizes,
    /// reusing every buffer.
    ///
    /// Shape and finiteness errors leave `self` unchanged. If `H` cannot be factored
    /// (`NotPositiveDefinite { what: "H" }`, possible only when `R` is tiny against
    /// `B_barᵀ Q_bar B_bar`), the solves fail with that error until a successful update.
    pub fn update_ltv(&mut self, stages: &[Stage]) -> Result<(), MpcError> {
        let c = &self.core;
        if stages.len() != c.horizon {
            return Err(MpcError::DimensionMismatch {
                what: "stages",
                expected: (c.horizon, c.nx),
                got: (stages.len(), stages.first().map_or(0, |s| s.nx())),
            });
        }
        let (nx, nu) = check_stages(stages)?;
        if (nx, nu) != (c.nx, c.nu) {
            let (what, expected, got) = if nx != c.nx {
                ("A", (c.nx, c.nx), (nx, nx))
            } else {
                ("B", (c.nx, c.nu), (nx, nu))
            };
            return Err(MpcError::StageDimensionMismatch {
                stage: 0,
                what,
                expected,
                got,
            });
        }
        self.core.prediction.fill_ltv(stages, nx, nu);
        self.core.assemble()
    }

    /// Horizon N.
    pub fn horizon(&self) -> usize {
        self.core.horizon
    }

    /// State dimension nx.
    pub fn nx(&self) -> usize {
        self.core.nx
    }

    /// Input dimension nu.
    pub fn nu(&self) -> usize {
        self.core.nu
    }

    /// The weights the problem was built with.
    pub fn weights(&self) -> &Weights {
        &self.core.weights
    }

    /// `A_bar`, `B_bar`, `d_bar`.
    pub fn prediction(&self) -> &Prediction {
        &self.core.prediction
    }

    /// `H = B_barᵀ Q_bar B_bar + R_bar` ((N·nu) × (N·nu)).
    pub fn h(&self) -> &DMatrix<f64> {
        &self.core.h
    }

    /// `F = B_barᵀ Q_bar A_bar` ((N·nu) × nx).
    pub fn f(&self) -> &DMatrix<f64> {
        &self.core.f
    }

    /// `Q_bar = diag(Q, …, Q, P)` (N blocks).
    pub fn q_bar(&self) -> &DMatrix<f64> {
        &self.core.q_bar
    }

    /// `R_bar = diag(R, …, R)` (N blocks).
    pub fn r_bar(&self) -> &DMatrix<f64> {
        &self.core.r_bar
    }

    /// `B_barᵀ Q_bar` applied to a reference/affine stack is `(Q_bar B_bar)ᵀ`; this is `Q_bar B_bar`.
    pub fn q_bar_b_bar(&self) -> &DMatrix<f64> {
        &self.core.qb
    }

    /// Optimal input sequence `U* = [u_k; …; u_{k+N−1}]` for state `x` and reference
    /// `r_{k+1} … r_{k+N}` (`None` = 0). Allocates the result; see [`Self::solve_into`].
    pub fn solve(
        &self,
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
    ) -> Result<DVector<f64>, MpcError> {
        let mut e = DVector::zeros(self.core.horizon * self.core.nx);
        let mut u = DVector::zeros(self.core.horizon * self.core.nu);
        self.core.solve(&mut e, x, reference, &mut u)?;
        Ok(u)
    }

    /// [`Self::solve`] into `u_star` (length N·nu) using internal scratch: allocates nothing.
    pub fn solve_into(
        &mut self,
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
        u_star: &mut DVector<f64>,
    ) -> Result<(), MpcError> {
        self.core.solve(&mut self.e, x, reference, u_star)
    }

    /// First move `u_k = S U*` (allocates; the loop uses [`Self::first_move_into`]).
    pub fn first_move(
        &self,
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
    ) -> Result<DVector<f64>, MpcError> {
        let u = self.solve(x, reference)?;
        Ok(u.rows(0, self.core.nu).into_owned())
    }

    /// First move into `u` (length nu); allocates nothing.
    pub fn first_move_into(
        &mut self,
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
        u: &mut DVector<f64>,
    ) -> Result<(), MpcError> {
        check_len("u", u, self.core.nu)?;
        self.core.solve(&mut self.e, x, reference, &mut self.u_ws)?;
        u.copy_from(&self.u_ws.rows(0, self.core.nu));
        Ok(())
    }

    /// Receding-horizon gain `K_N = −S H⁻¹ F` (nu × nx): with `r = 0`, `d_bar = 0`,
    /// `u_k = K_N x_k`. NaN only after a failed [`Self::update_ltv`].
    pub fn k_n(&self) -> DMatrix<f64> {
        let c = &self.core;
        match &c.chol {
            Some(chol) => {
                let mut z = c.f.clone();
                chol.solve_mut(&mut z);
                -z.rows(0, c.nu)
            }
            None => DMatrix::from_element(c.nu, c.nx, f64::NAN),
        }
    }

    /// Optimal value `V_N(x) = (x − r_k)ᵀQ(x − r_k) + min_U [(X − R_k)ᵀ Q_bar (X − R_k) + Uᵀ R_bar U]`,
    /// i.e. `J_N` at `U*` including the constant stage cost at `i = 0` (`None` = 0).
    pub fn value(
        &self,
        x: &DVector<f64>,
        r_k: Option<&DVector<f64>>,
        reference: Option<&[DVector<f64>]>,
    ) -> Result<f64, MpcError> {
        let c = &self.core;
        let u = self.solve(x, reference)?;
        let mut e0 = x.clone();
        if let Some(r) = r_k {
            check_len("r_k", r, c.nx)?;
            check_finite_v("r_k", r)?;
            e0 -= r;
        }
        let mut err = c.prediction.predict(x, &u)?;
        if let Some(reference) = reference {
            for (i, r) in reference.iter().enumerate() {
                let mut block = err.rows_mut(i * c.nx, c.nx);
                block -= r;
            }
        }
        Ok(c.weights.q.quad(&e0) + c.q_bar.quad(&err) + c.r_bar.quad(&u))
    }
}

/// `vᵀ M v` without allocating.
trait Quad {
    fn quad(&self, v: &DVector<f64>) -> f64;
}

impl Quad for DMatrix<f64> {
    fn quad(&self, v: &DVector<f64>) -> f64 {
        let mut s = 0.0;
        for (j, vj) in v.iter().enumerate() {
            s += vj * self.column(j).dot(v);
        }
        s
    }
}

impl Core {
    /// `Q_bar B_bar`, `H`, `F` and the Cholesky factor of `H`, from the current prediction.
    fn assemble(&mut self) -> Result<(), MpcError> {
        let (nx, nu, n) = (self.nx, self.nu, self.horizon);
        let pred = &self.prediction;
        // Row block i of B_bar is zero right of column block i: multiply only the rest.
        for i in 0..n {
            let w = if i + 1 == n {
                &self.weights.p
            } else {
                &self.weights.q
            };
            let cols = (i + 1) * nu;
            self.qb.view_mut((i * nx, 0), (nx, cols)).gemm(
                1.0,
                w,
                &pred.b_bar.view((i * nx, 0), (nx, cols)),
                0.0,
            );
        }
        self.h.gemm_tr(1.0, &pred.b_bar, &self.qb, 0.0);
        self.h += &self.r_bar;
        symmetrize(&mut self.h);
        self.f.gemm_tr(1.0, &self.qb, &pred.a_bar, 0.0);
        self.affine = pred.d_bar.iter().any(|v| *v != 0.0);

        // Reuse the old factor's storage.
        let mut buf = match self.chol.take() {
            Some(chol) => chol.unpack_dirty(),
            None => DMatrix::zeros(n * nu, n * nu),
        };
        buf.copy_from(&self.h);
        match Cholesky::new(buf) {
            Some(chol) => {
                self.chol = Some(chol);
                Ok(())
            }
            None => Err(MpcError::NotPositiveDefinite {
                what: "H",
                min_eigenvalue: min_eigenvalue(&self.h),
            }),
        }
    }

    fn check_reference(&self, reference: &[DVector<f64>]) -> Result<(), MpcError> {
        if reference.len() != self.horizon {
            return Err(MpcError::DimensionMismatch {
                what: "reference",
                expected: (self.horizon, self.nx),
                got: (reference.len(), reference.first().map_or(0, |r| r.len())),
            });
        }
        for r in reference {
            check_len("reference entry", r, self.nx)?;
            check_finite_v("reference", r)?;
        }
        Ok(())
    }

    fn solve(
        &self,
        e: &mut DVector<f64>,
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
        u_star: &mut DVector<f64>,
    ) -> Result<(), MpcError> {
        check_len("x", x, self.nx)?;
        check_finite_v("x", x)?;
        check_len("u_star", u_star, self.horizon * self.nu)?;
        if let Some(reference) = reference {
            self.check_reference(reference)?;
        }
        let chol = self
            .chol
            .as_ref()
            .ok_or_else(|| MpcError::NotPositiveDefinite {
                what: "H",
                min_eigenvalue: min_eigenvalue(&self.h),
            })?;
        // g = F x + B_barᵀ Q_bar (d_bar − R_k), then U* = −H⁻¹ g.
        u_star.gemv(1.0, &self.f, x, 0.0);
        if reference.is_some() || self.affine {
            e.copy_from(&self.prediction.d_bar);
            if let Some(reference) = reference {
                for (i, r) in reference.iter().enumerate() {
                    let mut block = e.rows_mut(i * self.nx, self.nx);
                    block -= r;
                }
            }
            u_star.gemv_tr(1.0, &self.qb, e, 1.0);
        }
        chol.solve_mut(u_star);
        u_star.neg_mut();
        Ok(())
    }
}
