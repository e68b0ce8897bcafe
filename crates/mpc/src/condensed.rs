//! The condensed (dense) unconstrained MPC problem.
//!
//! ## Structure-exploiting condensing
//!
//! `B_bar` is block lower triangular and `Q_bar` block diagonal, so no product touches a zero
//! block. With `Q_i` the weight of `x_{k+i+1}` (`Q`, and `P` for `i = N − 1`) and the backward
//! recursion
//!
//! ```text
//! W_{N−1} = P,   W_{j−1} = Q + A_{k+j}ᵀ W_j A_{k+j}      (W_j = Σ_{i≥j} Φ(k+i+1, k+j+1)ᵀ Q_i Φ(k+i+1, k+j+1))
//! G_j = W_j B_{k+j}
//! H(j, l) = G_jᵀ B_bar(j, l)  (l < j),   H(j, j) = G_jᵀ B_{k+j} + R,   H(l, j) = H(j, l)ᵀ
//! F(j)    = G_jᵀ A_bar(j)
//! ```
//!
//! every block of `H` and `F` costs one `nu × nx × nu` (`nu × nx × nx`) product: building
//! `H` is O(N² nx nu²), `A_bar`/`B_bar` (block row `i` = `A_{k+i}` · block row `i − 1`) and
//! `Q_bar B_bar` are O(N² nx² nu) (`Q_bar B_bar` is O(N² nx nu) for diagonal `Q`), the `W`
//! recursion O(N nx³). Only the lower triangle of `H` is computed; it is mirrored for
//! [`CondensedMpc::h`] and copied into a preallocated buffer that a blocked in-place
//! Cholesky overwrites with `L` (`H = L Lᵀ`, O((N nu)³/3)). [`CondensedMpc::update_ltv`]
//! and [`CondensedMpc::solve_into`] allocate nothing.
//!
//! Cost: O(N² nx² nu) for the prediction and `H`, O((N nu)³/3) for its Cholesky, which
//! dominates from N ≈ 50 on; measure with `cargo bench -p recede-mpc --bench mpc` (figures in
//! `docs/benchmarks.md`). From N ≈ 50 on the factorization
//! dominates; [`crate::RiccatiMpc`] solves the same problem in O(N).

use nalgebra::{DMatrix, DVector};

use crate::limits::{check_horizon, condensed_bytes, CONDENSED_HINT};
use crate::linalg::{check_finite_v, check_len, min_eigenvalue, shape, symmetrize};
use crate::prediction::{check_model, check_stages, check_window};
use crate::{MpcError, Prediction, Stage, Weights};
use recede_linalg::{self as dense, CholeskyScratch, View, ViewMut};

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
    /// Lower Cholesky factor of `H` (its strict upper triangle is not used).
    l: DMatrix<f64>,
    chol_scratch: CholeskyScratch,
    /// False only after a failed [`CondensedMpc::update_ltv`].
    factored: bool,
    /// Whether `d_bar` has a nonzero entry (skips a product in the LTI case).
    affine: bool,
    /// Diagonals of `Q` / `P` when the matrix is diagonal: `Q_bar B_bar` is then a row scaling.
    q_diag: Option<DVector<f64>>,
    p_diag: Option<DVector<f64>>,
    ws: Condense,
}

/// Scratch of the backward condensing recursion.
#[derive(Debug, Clone)]
struct Condense {
    /// `W_j`, `W_{j−1}` (nx × nx).
    w: DMatrix<f64>,
    w_next: DMatrix<f64>,
    /// `W_j A_{k+j}` and its transpose (nx × nx).
    t: DMatrix<f64>,
    tt: DMatrix<f64>,
    /// `G_j = W_j B_{k+j}` (nx × nu) and `G_jᵀ` (nu × nx).
    g: DMatrix<f64>,
    gt: DMatrix<f64>,
}

/// Where the condensing reads `A_{k+j}` (the prediction does not keep the stage matrices).
#[derive(Clone, Copy)]
enum Model<'a> {
    Lti(&'a DMatrix<f64>),
    Ltv(&'a [Stage]),
}

impl Model<'_> {
    /// `A_{k+j}`, `j < N` (the stages were validated to number N).
    fn a(&self, j: usize) -> &DMatrix<f64> {
        match self {
            Model::Lti(a) => a,
            Model::Ltv(stages) => &stages[j].a,
        }
    }
}

/// The diagonal of `m` if every off-diagonal entry is zero.
fn diagonal_of(m: &DMatrix<f64>) -> Option<DVector<f64>> {
    let n = m.nrows();
    let diagonal = m
        .iter()
        .enumerate()
        .all(|(idx, v)| *v == 0.0 || idx % n == idx / n);
    diagonal.then(|| m.diagonal())
}

/// Checks a reference window `r_{k+1} … r_{k+N}` (N entries of length nx, finite).
pub(crate) fn check_reference(
    reference: &[DVector<f64>],
    horizon: usize,
    nx: usize,
) -> Result<(), MpcError> {
    if reference.len() != horizon {
        return Err(MpcError::DimensionMismatch {
            what: "reference",
            expected: (horizon, nx),
            got: (reference.len(), reference.first().map_or(0, |r| r.len())),
        });
    }
    for r in reference {
        check_len("reference entry", r, nx)?;
        check_finite_v("reference", r)?;
    }
    Ok(())
}

pub(crate) fn check_weights(weights: &Weights, nx: usize, nu: usize) -> Result<(), MpcError> {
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

/// `0 < horizon ≤ MAX_HORIZON` and the condensed buffers within
/// [`MAX_WORKSPACE_BYTES`](crate::MAX_WORKSPACE_BYTES).
pub(crate) fn check_condensed_size(nx: usize, nu: usize, horizon: usize) -> Result<(), MpcError> {
    check_horizon(horizon)?;
    condensed_bytes(nx, nu, horizon).check(
        "the condensed problem (H, L, R_bar: (N·nu)², Q_bar: (N·nx)², B_bar, Q_bar B_bar)",
        (nx, nu, horizon),
        CONDENSED_HINT,
    )
}

impl CondensedMpc {
    /// LTI problem for `x_{k+1} = A x_k + B u_k` over `horizon` steps.
    ///
    /// Errors: bad model or weights; `horizon` 0 or above [`MAX_HORIZON`](crate::MAX_HORIZON);
    /// [`MpcError::TooMuchMemory`] when the dense matrices (about `(N·nx)² + 3·(N·nu)² +
    /// 2·N²·nx·nu` numbers) exceed [`MAX_WORKSPACE_BYTES`](crate::MAX_WORKSPACE_BYTES), checked before
    /// anything is allocated; [`MpcError::Overflow`] when products leave the range of f64.
    pub fn lti(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        weights: &Weights,
        horizon: usize,
    ) -> Result<Self, MpcError> {
        let (nx, nu) = check_model(a, b)?;
        check_weights(weights, nx, nu)?;
        check_condensed_size(nx, nu, horizon)?;
        let prediction = Prediction::lti(a, b, horizon)?;
        Self::from_prediction(prediction, Model::Lti(a), weights, nx, nu, horizon)
    }

    /// LTV problem; `stages[i]` models step `k+i → k+i+1` and the horizon is `stages.len()`.
    /// Errors as [`CondensedMpc::lti`].
    pub fn ltv(stages: &[Stage], weights: &Weights) -> Result<Self, MpcError> {
        let (nx, nu) = check_stages(stages)?;
        check_weights(weights, nx, nu)?;
        check_condensed_size(nx, nu, stages.len())?;
        let prediction = Prediction::ltv(stages)?;
        Self::from_prediction(
            prediction,
            Model::Ltv(stages),
            weights,
            nx,
            nu,
            stages.len(),
        )
    }

    fn from_prediction(
        prediction: Prediction,
        model: Model<'_>,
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
            l: DMatrix::zeros(n * nu, n * nu),
            chol_scratch: CholeskyScratch::new(n * nu),
            factored: false,
            affine: false,
            q_diag: diagonal_of(&weights.q),
            p_diag: diagonal_of(&weights.p),
            ws: Condense {
                w: DMatrix::zeros(nx, nx),
                w_next: DMatrix::zeros(nx, nx),
                t: DMatrix::zeros(nx, nx),
                tt: DMatrix::zeros(nx, nx),
                g: DMatrix::zeros(nx, nu),
                gt: DMatrix::zeros(nu, nx),
            },
        };
        core.assemble(model)?;
        Ok(Self {
            core,
            e: DVector::zeros(n * nx),
            u_ws: DVector::zeros(n * nu),
        })
    }

    /// Rebuilds the prediction, `H`, `F` and the factor for new stages of the same sizes,
    /// reusing every buffer (allocates nothing; see the module docs for the recursion).
    ///
    /// Shape and finiteness errors leave `self` unchanged. If `H` cannot be factored
    /// (`NotPositiveDefinite { what: "H" }`, possible only when `R` is tiny against
    /// `B_barᵀ Q_bar B_bar`), the solves fail with that error until a successful update.
    pub fn update_ltv(&mut self, stages: &[Stage]) -> Result<(), MpcError> {
        let c = &self.core;
        let (nx, nu) = (c.nx, c.nu);
        check_window(stages, c.horizon, nx, nu)?;
        self.core.prediction.fill_ltv(stages, nx, nu);
        self.core.assemble(Model::Ltv(stages))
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
        if !c.factored {
            return DMatrix::from_element(c.nu, c.nx, f64::NAN);
        }
        let mut z = c.f.clone();
        dense::cholesky_solve_neg_columns(&c.l, &mut z);
        z.rows(0, c.nu).into_owned()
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
    /// `Q_bar B_bar`, `H`, `F` and the Cholesky factor of `H` from the current prediction
    /// and the stage matrices `A_{k+j}` (module docs: backward `W` recursion).
    fn assemble(&mut self, model: Model<'_>) -> Result<(), MpcError> {
        let (nx, nu, n) = (self.nx, self.nu, self.horizon);
        let Core {
            weights,
            prediction: pred,
            qb,
            h,
            f,
            l,
            chol_scratch,
            ws,
            ..
        } = self;
        let b_bar = View::mat(&pred.b_bar);
        let a_bar = View::mat(&pred.a_bar);
        // Q_bar B_bar: block row i is Q_i times block row i of B_bar, zero right of block i.
        for i in 0..n {
            let (w, diag) = if i + 1 == n {
                (&weights.p, &self.p_diag)
            } else {
                (&weights.q, &self.q_diag)
            };
            let cols = (i + 1) * nu;
            if let Some(diag) = diag {
                let ld = n * nx;
                let (src, dst) = (pred.b_bar.as_slice(), qb.as_mut_slice());
                for c in 0..cols {
                    let rows = c * ld + i * nx..c * ld + (i + 1) * nx;
                    let (d, s) = (&mut dst[rows.clone()], &src[rows]);
                    for ((dr, sr), wr) in d.iter_mut().zip(s).zip(diag.as_slice()) {
                        *dr = wr * sr;
                    }
                }
            } else {
                gemm_into(w, b_bar.block(i * nx, 0, nx, cols), qb, (i * nx, 0));
            }
        }
        // Backward over block rows of H: W_j, G_j = W_j B_{k+j}, H(j, ≤ j), F(j), W_{j−1}.
        ws.w.copy_from(&weights.p);
        for j in (0..n).rev() {
            dense::gemm(
                1.0,
                View::mat(&ws.w),
                b_bar.block(j * nx, j * nu, nx, nu),
                0.0,
                ViewMut::mat(&mut ws.g),
            );
            dense::transpose(View::mat(&ws.g), ViewMut::mat(&mut ws.gt));
            let cols = (j + 1) * nu;
            gemm_into(&ws.gt, b_bar.block(j * nx, 0, nx, cols), h, (j * nu, 0));
            gemm_into(&ws.gt, a_bar.block(j * nx, 0, nx, nx), f, (j * nu, 0));
            if j > 0 {
                let a = View::mat(model.a(j));
                dense::gemm(1.0, View::mat(&ws.w), a, 0.0, ViewMut::mat(&mut ws.t));
                dense::transpose(View::mat(&ws.t), ViewMut::mat(&mut ws.tt));
                ws.w_next.copy_from(&weights.q);
                dense::gemm(1.0, View::mat(&ws.tt), a, 1.0, ViewMut::mat(&mut ws.w_next));
                symmetrize(&mut ws.w_next);
                std::mem::swap(&mut ws.w, &mut ws.w_next);
            }
        }
        for j in 0..n {
            let mut block = h.view_mut((j * nu, j * nu), (nu, nu));
            block += &weights.r;
        }
        dense::mirror_lower(h);
        self.affine = pred.d_bar.iter().any(|v| *v != 0.0);

        // Factor a copy (H stays available through `h()`); only the lower triangle is read.
        for c in 0..n * nu {
            l.view_mut((c, c), (n * nu - c, 1))
                .copy_from(&h.view((c, c), (n * nu - c, 1)));
        }
        self.factored = dense::cholesky_in_place(l, chol_scratch).is_ok();
        if self.factored {
            Ok(())
        } else {
            Err(not_factored(h))
        }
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
            check_reference(reference, self.horizon, self.nx)?;
        }
        if !self.factored {
            return Err(not_factored(&self.h));
        }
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
            // Column block j of Q_bar B_bar is zero above block row j.
            dense::gemv_t_block_lower(
                &self.qb,
                self.nx,
                self.nu,
                e.as_slice(),
                u_star.as_mut_slice(),
            );
        }
        dense::cholesky_solve(&self.l, u_star.as_mut_slice());
        u_star.neg_mut();
        // O(N·nu) next to the O((N·nu)²) solve: no silent inf from finite input.
        check_output("U*", u_star.as_slice())
    }
}

/// `Err(Overflow)` when a solve's finite input gave a non-finite `what`.
pub(crate) fn check_output(what: &'static str, v: &[f64]) -> Result<(), MpcError> {
    if crate::prediction::all_finite(v) {
        Ok(())
    } else {
        Err(MpcError::Overflow {
            what,
            hint: "the state or reference, times the model and weights, exceeds 1e308: check \
                   the units of x, the reference and the model",
        })
    }
}

/// Why `H` has no Cholesky factor (error path only: an eigenvalue decomposition of `H`).
fn not_factored(h: &DMatrix<f64>) -> MpcError {
    if !h.iter().all(|v| v.is_finite()) {
        return MpcError::Overflow {
            what: "H = B_barᵀ Q_bar B_bar + R_bar (behind U* and K_N)",
            hint: "the weights or the model's products exceed 1e308: scale Q, P and R down \
                   (only their ratio matters), shorten the horizon or check A, B for wrong units",
        };
    }
    MpcError::NotPositiveDefinite {
        what: "H",
        min_eigenvalue: min_eigenvalue(h),
    }
}

/// `M[r0.., c0..] ← A · B` for a whole matrix `A` and a block `B`.
fn gemm_into(a: &DMatrix<f64>, b: View<'_>, m: &mut DMatrix<f64>, (r0, c0): (usize, usize)) {
    let c = ViewMut::mat(m).block(r0, c0, a.nrows(), b.cols());
    dense::gemm(1.0, View::mat(a), b, 0.0, c);
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The textbook condensed problem, with dense products over all blocks (the lesson's
    /// listing generalized to LTV): the reference the structured build must reproduce.
    struct Naive {
        a_bar: DMatrix<f64>,
        b_bar: DMatrix<f64>,
        d_bar: DVector<f64>,
        qb: DMatrix<f64>,
        h: DMatrix<f64>,
        f: DMatrix<f64>,
    }

    /// `Φ(s, t) = A_{s−1} ⋯ A_t` (relative indices).
    fn phi(stages: &[Stage], s: usize, t: usize) -> DMatrix<f64> {
        let nx = stages[0].nx();
        let mut out = DMatrix::identity(nx, nx);
        for st in &stages[t..s] {
            out = &st.a * out;
        }
        out
    }

    fn naive(stages: &[Stage], w: &Weights) -> Naive {
        let (n, nx, nu) = (stages.len(), stages[0].nx(), stages[0].nu());
        let mut a_bar = DMatrix::zeros(n * nx, nx);
        let mut b_bar = DMatrix::zeros(n * nx, n * nu);
        let mut d_bar = DVector::zeros(n * nx);
        let mut q_bar = DMatrix::zeros(n * nx, n * nx);
        let mut r_bar = DMatrix::zeros(n * nu, n * nu);
        for i in 0..n {
            a_bar
                .view_mut((i * nx, 0), (nx, nx))
                .copy_from(&phi(stages, i + 1, 0));
            let mut di = DVector::zeros(nx);
            for j in 0..=i {
                b_bar
                    .view_mut((i * nx, j * nu), (nx, nu))
                    .copy_from(&(phi(stages, i + 1, j + 1) * &stages[j].b));
                di += phi(stages, i + 1, j + 1) * &stages[j].d;
            }
            d_bar.rows_mut(i * nx, nx).copy_from(&di);
            let qi = if i + 1 == n { &w.p } else { &w.q };
            q_bar.view_mut((i * nx, i * nx), (nx, nx)).copy_from(qi);
            r_bar.view_mut((i * nu, i * nu), (nu, nu)).copy_from(&w.r);
        }
        let qb = &q_bar * &b_bar;
        let h = b_bar.transpose() * &qb + r_bar;
        let f = qb.transpose() * &a_bar;
        Naive {
            a_bar,
            b_bar,
            d_bar,
            qb,
            h,
            f,
        }
    }

    /// `U* = −H⁻¹ (F x + B_barᵀ Q_bar (d_bar − R_k))` by LU of the dense `H`.
    fn naive_u(nv: &Naive, x: &DVector<f64>, reference: Option<&[DVector<f64>]>) -> DVector<f64> {
        let mut e = nv.d_bar.clone();
        if let Some(r) = reference {
            let nx = x.len();
            for (i, ri) in r.iter().enumerate() {
                let mut block = e.rows_mut(i * nx, nx);
                block -= ri;
            }
        }
        let g = &nv.f * x + nv.qb.transpose() * e;
        -nv.h.clone().lu().solve(&g).expect("H is invertible")
    }

    fn random_matrix(rng: &mut ChaCha8Rng, r: usize, c: usize, scale: f64) -> DMatrix<f64> {
        DMatrix::from_fn(r, c, |_, _| scale * rng.random_range(-1.0..1.0))
    }

    fn random_stages(rng: &mut ChaCha8Rng, nx: usize, nu: usize, n: usize) -> Vec<Stage> {
        (0..n)
            .map(|_| {
                let a = DMatrix::identity(nx, nx)
                    + random_matrix(rng, nx, nx, 0.3 / (nx as f64).sqrt());
                Stage::new(
                    a,
                    random_matrix(rng, nx, nu, 0.5),
                    DVector::from_fn(nx, |_, _| rng.random_range(-0.1..0.1)),
                )
                .expect("valid")
            })
            .collect()
    }

    /// Diagonal `Q` with a dense `P` (the tracker's DARE case), or all dense.
    fn random_weights(rng: &mut ChaCha8Rng, nx: usize, nu: usize, dense_q: bool) -> Weights {
        let c = random_matrix(rng, nx, nx, 1.0);
        let q = if dense_q {
            &c * c.transpose() + DMatrix::identity(nx, nx)
        } else {
            DMatrix::from_fn(nx, nx, |i, j| if i == j { 1.0 + i as f64 } else { 0.0 })
        };
        let cp = random_matrix(rng, nx, nx, 1.0);
        let p = &cp * cp.transpose() * 3.0;
        let cr = random_matrix(rng, nu, nu, 0.3);
        let r = &cr * cr.transpose() + DMatrix::identity(nu, nu) * 0.1;
        Weights::new(q, r, p).expect("valid weights")
    }

    fn rel(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
        (a - b).amax() / b.amax().max(f64::MIN_POSITIVE)
    }

    /// Same sums of products in another order: measured ≤ 1.3e-15 relative. The solves add
    /// cond(H)·eps: measured ≤ 7.2e-14 (U*), 4.1e-14 (K_N), 1.1e-14 (portable kernels).
    const BUILD_TOL: f64 = 4e-15;
    const SOLVE_TOL: f64 = 2.2e-13;

    #[test]
    fn structured_build_equals_the_dense_products() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for &(nx, nu, n, dense_q) in &[
            (1, 1, 1, false),
            (2, 1, 5, true),
            (3, 2, 7, false),
            (5, 3, 9, true),
            (14, 7, 1, false),
            (14, 7, 4, true),
            (14, 7, 20, false),
        ] {
            let stages = random_stages(&mut rng, nx, nu, n);
            let w = random_weights(&mut rng, nx, nu, dense_q);
            let nv = naive(&stages, &w);
            let mut mpc =
                CondensedMpc::ltv(&random_stages(&mut rng, nx, nu, n), &w).expect("valid");
            // The update path (buffers already used once) is the one the tracker runs.
            mpc.update_ltv(&stages).expect("valid");
            let pred = mpc.prediction();
            let case = format!("nx={nx} nu={nu} N={n} dense_q={dense_q}");
            assert!(rel(&pred.a_bar, &nv.a_bar) < BUILD_TOL, "A_bar {case}");
            assert!(rel(&pred.b_bar, &nv.b_bar) < BUILD_TOL, "B_bar {case}");
            let d_err = (&pred.d_bar - &nv.d_bar).amax() / nv.d_bar.amax();
            assert!(d_err < BUILD_TOL, "d_bar {case}");
            assert!(
                rel(mpc.q_bar_b_bar(), &nv.qb) < BUILD_TOL,
                "Q_bar B_bar {case}"
            );
            assert!(
                rel(mpc.h(), &nv.h) < BUILD_TOL,
                "H {case}: {}",
                rel(mpc.h(), &nv.h)
            );
            assert!(
                rel(mpc.f(), &nv.f) < BUILD_TOL,
                "F {case}: {}",
                rel(mpc.f(), &nv.f)
            );
            assert_eq!(mpc.h(), &mpc.h().transpose(), "H is exactly symmetric");

            let x = DVector::from_fn(nx, |_, _| rng.random_range(-1.0..1.0));
            let reference: Vec<DVector<f64>> = (0..n)
                .map(|_| DVector::from_fn(nx, |_, _| rng.random_range(-1.0..1.0)))
                .collect();
            for r in [None, Some(reference.as_slice())] {
                let expected = naive_u(&nv, &x, r);
                let mut u = DVector::zeros(n * nu);
                mpc.solve_into(&x, r, &mut u).expect("valid");
                let err = (&u - &expected).amax() / expected.amax();
                assert!(
                    err < SOLVE_TOL,
                    "U* {case} reference={}: {err:e}",
                    r.is_some()
                );
            }
            let k_expected = -nv.h.clone().lu().solve(&nv.f).expect("invertible");
            let k_n = mpc.k_n();
            assert!(
                rel(&k_n, &k_expected.rows(0, nu).into_owned()) < SOLVE_TOL,
                "K_N {case}"
            );
        }
    }

    #[test]
    fn portable_kernels_build_the_same_problem() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let (nx, nu, n) = (14, 7, 12);
        let stages = random_stages(&mut rng, nx, nu, n);
        let w = random_weights(&mut rng, nx, nu, false);
        let x = DVector::from_fn(nx, |_, _| rng.random_range(-1.0..1.0));
        let build = || {
            let mut mpc = CondensedMpc::ltv(&stages, &w).expect("valid");
            mpc.update_ltv(&stages).expect("valid");
            let u = mpc.solve(&x, None).expect("valid");
            (mpc, u)
        };
        let (fast, u_fast) = build();
        let (portable, u_portable) = recede_linalg::with_portable_kernels(build);
        assert!(rel(portable.h(), fast.h()) < BUILD_TOL);
        assert!(rel(portable.f(), fast.f()) < BUILD_TOL);
        assert!(rel(&portable.prediction().b_bar, &fast.prediction().b_bar) < BUILD_TOL);
        assert!((&u_portable - &u_fast).amax() / u_fast.amax() < SOLVE_TOL);
    }

    #[test]
    fn lti_build_equals_the_dense_products() {
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let (nx, nu, n) = (6, 3, 12);
        let stage = Stage::linear(
            random_matrix(&mut rng, nx, nx, 0.5),
            random_matrix(&mut rng, nx, nu, 1.0),
        )
        .expect("valid");
        let w = random_weights(&mut rng, nx, nu, true);
        let nv = naive(&vec![stage.clone(); n], &w);
        let mpc = CondensedMpc::lti(&stage.a, &stage.b, &w, n).expect("valid");
        assert!(rel(mpc.h(), &nv.h) < BUILD_TOL);
        assert!(rel(mpc.f(), &nv.f) < BUILD_TOL);
        assert!(rel(mpc.q_bar_b_bar(), &nv.qb) < BUILD_TOL);
    }
}
