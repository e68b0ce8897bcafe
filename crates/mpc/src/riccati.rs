//! The same unconstrained LTV problem as [`crate::CondensedMpc`], solved by the backward
//! Riccati recursion in O(N) instead of condensing into an O(N²)-sized dense QP.
//!
//! ## Problem
//!
//! ```text
//! min_U  Σ_{i=0}^{N−1} [(x_i − r_i)ᵀQ(x_i − r_i) + u_iᵀR u_i] + (x_N − r_N)ᵀP(x_N − r_N)
//! s.t.   x_{i+1} = A_i x_i + B_i u_i + d_i,   x_0 = x_k
//! ```
//!
//! (`x_i = x_{k+i|k}`, `A_i = A_{k+i}`, …). The `i = 0` state cost is a constant; for
//! `i ≥ 1`, `r_i = reference[i − 1]`: the same window `r_{k+1} … r_{k+N}` and the same
//! `Q_bar = diag(Q, …, Q, P)` on `x_1 … x_N` as the condensed form, so both return the same `U*`.
//!
//! ## Recursion
//!
//! With the value function `V_i(x) = xᵀP_i x + 2 p_iᵀx + const`:
//!
//! ```text
//! P_N = P,   p_N = −P r_N
//! S_i = R + B_iᵀ P_{i+1} B_i = L_i L_iᵀ   (Cholesky),   S_i⁻¹ = L_i⁻ᵀ L_i⁻¹
//! K_i = −S_i⁻¹ B_iᵀ P_{i+1} A_i
//! P_i = Q + A_iᵀ P_{i+1} (A_i + B_i K_i)                          (i ≥ 1)
//! q_i = P_{i+1} d_i + p_{i+1}
//! k_i = −S_i⁻¹ B_iᵀ q_i
//! p_i = −Q r_i + A_iᵀ q_i + K_iᵀ (B_iᵀ q_i)                        (= −Q r_i + (A_i + B_i K_i)ᵀ q_i)
//! u_i = K_i x_i + k_i,   x_{i+1} = A_i x_i + B_i u_i + d_i        (forward pass from x_0 = x_k)
//! ```
//!
//! [`RiccatiMpc::update`] runs the matrix recursion (`P_i`, `K_i`, `−S_i⁻¹`, `P_{i+1} d_i`):
//! O(N (nx³ + nx² nu + nu³)). `S_i⁻¹` is formed once per stage from the Cholesky factor
//! (nu³ work): every later use (`K_i`, each `k_i`) is then a product instead of two chains
//! of dependent substitutions per column, which at nu ≈ 7 are latency-bound. `P_i` keeps its lower triangle
//! (it is symmetric up to roundoff). Each solve runs the vector recursion for the reference
//! (`p_i`, `k_i`, O(N nx²)) and the forward pass (O(N nx²)); a solve without reference
//! reuses the `r = 0` feedforward of the update. Neither allocates.
//!
//! Measured on this machine (shared 2-core AMD EPYC VM, x86-64 baseline build with
//! run-time AVX2/FMA dispatch; `cargo bench -p recede-mpc --bench mpc -- --warm-up-time 1
//! --measurement-time 3`, 2026-12-13), median of one `update` + `solve_into` (with a
//! reference) at nx = 14, nu = 7:
//!
//! | N   | Riccati | condensed `update_ltv` + `solve_into` |
//! |-----|---------|---------------------------------------|
//! | 10  | 24 µs   | 34 µs                                 |
//! | 20  | 48 µs   | 145 µs                                |
//! | 50  | 119 µs  | 1.02 ms                               |
//! | 100 | 268 µs  | 7.8 ms                                |
//!
//! Linear in N (≈ 2.5 µs per stage). Against the first measured condensed build (5.0 ms for
//! `update_ltv` alone at N = 20) a full Riccati step at N = 20 is ~100× faster.

use nalgebra::{DMatrix, DVector};

use crate::condensed::{check_reference, check_weights};
use crate::linalg::{check_finite_v, check_len, min_eigenvalue};
use crate::prediction::dense::{self, View, ViewMut};
use crate::prediction::{check_stages, check_window};
use crate::receding::{Controller, LoopError};
use crate::{MpcError, Stage, Weights};

/// What the feedforward terms `k_i` currently hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Feedforward {
    /// `k_i` for `r = 0` (zero when every `d_i` is zero too).
    NoReference,
    /// `k_i` for the reference of the last solve.
    Reference,
}

/// Workspace of the Riccati recursion for fixed `(nx, nu, N)`: [`RiccatiMpc::new`] allocates,
/// [`RiccatiMpc::update`] and the solves reuse every buffer.
///
/// ```
/// use recede_mpc::nalgebra::{DMatrix, DVector};
/// use recede_mpc::{CondensedMpc, RiccatiMpc, Stage, Weights};
///
/// let (ts, inertia) = (0.02, 1.0);
/// let a = DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0]);
/// let b = DMatrix::from_row_slice(2, 1, &[0.5 * ts * ts / inertia, ts / inertia]);
/// let weights = Weights::diagonal(&[10.0, 1.0], &[0.1], &[10.0, 1.0])?;
/// let mut riccati = RiccatiMpc::new(2, 1, 20, &weights)?;
/// riccati.update(&vec![Stage::linear(a.clone(), b.clone())?; 20])?;
///
/// // The lesson's K_N is the first gain of the recursion.
/// let k_n = CondensedMpc::lti(&a, &b, &weights, 20)?.k_n();
/// assert!((&riccati.gains()[0] - &k_n).amax() < 1e-12);
///
/// let x = DVector::from_vec(vec![0.5, 0.0]);
/// let mut u_star = DVector::zeros(20);
/// riccati.solve_into(&x, None, &mut u_star)?;
/// assert!((u_star[0] - (&k_n * &x)[0]).abs() < 1e-12);
/// # Ok::<(), recede_mpc::MpcError>(())
/// ```
#[derive(Debug, Clone)]
pub struct RiccatiMpc {
    nx: usize,
    nu: usize,
    horizon: usize,
    weights: Weights,
    /// Copies of the stages and of their transposes (the solves need them).
    a: Vec<DMatrix<f64>>,
    at: Vec<DMatrix<f64>>,
    b: Vec<DMatrix<f64>>,
    bt: Vec<DMatrix<f64>>,
    d: Vec<DVector<f64>>,
    /// `K_i` (nu × nx) and `K_iᵀ`.
    k: Vec<DMatrix<f64>>,
    kt: Vec<DMatrix<f64>>,
    /// `S_i = R + B_iᵀ P_{i+1} B_i`, overwritten by its Cholesky factor `L_i`.
    s: Vec<DMatrix<f64>>,
    /// `−S_i⁻¹ = −L_i⁻ᵀ L_i⁻¹` (nu × nu).
    s_inv_neg: Vec<DMatrix<f64>>,
    /// `P_{i+1} d_i`.
    pd: Vec<DVector<f64>>,
    /// Feedforward `k_i` (nu).
    kff: Vec<DVector<f64>>,
    feedforward: Feedforward,
    /// Whether some `d_i` is nonzero.
    affine: bool,
    /// `Ok` after a successful update; the error a solve returns otherwise.
    status: Result<(), MpcError>,
    // Scratch of the matrix recursion.
    p: DMatrix<f64>,
    p_next: DMatrix<f64>,
    pb: DMatrix<f64>,
    pa: DMatrix<f64>,
    /// `(Bᵀ P A)ᵀ = Aᵀ P B` (nx × nu) and `L_i⁻ᵀ` (nu × nu).
    gt: DMatrix<f64>,
    l_inv_t: DMatrix<f64>,
    // Scratch of the vector recursion and the forward pass.
    v_p: DVector<f64>,
    v_q: DVector<f64>,
    v_g: DVector<f64>,
    v_x: DVector<f64>,
    v_x_next: DVector<f64>,
}

impl RiccatiMpc {
    /// Workspace for `nx` states, `nu` inputs and horizon `horizon`; call [`Self::update`]
    /// before solving (solves before that fail with [`MpcError::EmptyStages`]).
    pub fn new(nx: usize, nu: usize, horizon: usize, weights: &Weights) -> Result<Self, MpcError> {
        if nx == 0 {
            return Err(MpcError::EmptyDimension { what: "A" });
        }
        if nu == 0 {
            return Err(MpcError::EmptyDimension { what: "B" });
        }
        if horizon == 0 {
            return Err(MpcError::ZeroHorizon);
        }
        check_weights(weights, nx, nu)?;
        let mats = |r, c| vec![DMatrix::zeros(r, c); horizon];
        let vecs = |n| vec![DVector::zeros(n); horizon];
        Ok(Self {
            nx,
            nu,
            horizon,
            weights: weights.clone(),
            a: mats(nx, nx),
            at: mats(nx, nx),
            b: mats(nx, nu),
            bt: mats(nu, nx),
            d: vecs(nx),
            k: mats(nu, nx),
            kt: mats(nx, nu),
            s: mats(nu, nu),
            s_inv_neg: mats(nu, nu),
            pd: vecs(nx),
            kff: vecs(nu),
            feedforward: Feedforward::NoReference,
            affine: false,
            status: Err(MpcError::EmptyStages),
            p: DMatrix::zeros(nx, nx),
            p_next: DMatrix::zeros(nx, nx),
            pb: DMatrix::zeros(nx, nu),
            pa: DMatrix::zeros(nx, nx),
            gt: DMatrix::zeros(nx, nu),
            l_inv_t: DMatrix::zeros(nu, nu),
            v_p: DVector::zeros(nx),
            v_q: DVector::zeros(nx),
            v_g: DVector::zeros(nu),
            v_x: DVector::zeros(nx),
            v_x_next: DVector::zeros(nx),
        })
    }

    /// [`Self::new`] followed by [`Self::update`]; the horizon is `stages.len()`.
    pub fn ltv(stages: &[Stage], weights: &Weights) -> Result<Self, MpcError> {
        let (nx, nu) = check_stages(stages)?;
        let mut mpc = Self::new(nx, nu, stages.len(), weights)?;
        mpc.update(stages)?;
        Ok(mpc)
    }

    /// The LTI problem `x_{k+1} = A x_k + B u_k` over `horizon` steps.
    pub fn lti(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        weights: &Weights,
        horizon: usize,
    ) -> Result<Self, MpcError> {
        let stage = Stage::linear(a.clone(), b.clone())?;
        if horizon == 0 {
            return Err(MpcError::ZeroHorizon);
        }
        Self::ltv(&vec![stage; horizon], weights)
    }

    /// Factors for the stages `(A_i, B_i, d_i)`, `i = 0 … N−1` (`stages[i]` models step
    /// `k+i → k+i+1`): the backward recursion for `P_i`, `K_i`, `S_i⁻¹`, `P_{i+1} d_i`, and
    /// the feedforward for `r = 0`. Allocates nothing.
    ///
    /// Shape and finiteness errors leave `self` unchanged. If some `S_i` cannot be factored
    /// (`NotPositiveDefinite { what: "R + BᵀPB" }`, possible only when `R` is negligible
    /// against `BᵀPB`), the solves fail with that error until a successful update.
    pub fn update(&mut self, stages: &[Stage]) -> Result<(), MpcError> {
        check_window(stages, self.horizon, self.nx, self.nu)?;
        for (i, st) in stages.iter().enumerate() {
            self.a[i].copy_from(&st.a);
            self.b[i].copy_from(&st.b);
            self.d[i].copy_from(&st.d);
            dense::transpose(View::mat(&st.a), ViewMut::mat(&mut self.at[i]));
            dense::transpose(View::mat(&st.b), ViewMut::mat(&mut self.bt[i]));
        }
        self.affine = stages.iter().any(|st| st.d.iter().any(|v| *v != 0.0));
        self.status = self.factor();
        if self.status.is_ok() {
            self.backward_vectors(None);
        }
        self.status.clone()
    }

    /// The matrix part of the backward recursion over the stored stages.
    fn factor(&mut self) -> Result<(), MpcError> {
        let w = &self.weights;
        self.p.copy_from(&w.p);
        for i in (0..self.horizon).rev() {
            // S_i = R + Bᵀ(P B) and its factor, (Bᵀ P A)ᵀ = Aᵀ(P B), −S_i⁻¹, K_i; then P A, P d.
            self.s[i].copy_from(&w.r);
            let gain = StageGain {
                s: &mut self.s[i],
                pb: &mut self.pb,
                gt: &mut self.gt,
                l_inv_t: &mut self.l_inv_t,
                s_inv_neg: &mut self.s_inv_neg[i],
                kt: &mut self.kt[i],
                k: &mut self.k[i],
            };
            if stage_gain(&self.p, &self.b[i], &self.at[i], &self.bt[i], gain).is_err() {
                // Error path only: rebuild S_i for the diagnostic.
                let s = &w.r + self.b[i].transpose() * &self.p * &self.b[i];
                return Err(MpcError::NotPositiveDefinite {
                    what: "R + BᵀPB",
                    min_eigenvalue: min_eigenvalue(&s),
                });
            }
            let p = View::mat(&self.p);
            dense::gemm(
                1.0,
                p,
                View::mat(&self.a[i]),
                0.0,
                ViewMut::mat(&mut self.pa),
            );
            dense::gemm(
                1.0,
                p,
                View::vec(&self.d[i]),
                0.0,
                ViewMut::vec(&mut self.pd[i]),
            );
            if i > 0 {
                // P_i = Q + Aᵀ (P A + P B K).
                let k_i = View::mat(&self.k[i]);
                dense::gemm(
                    1.0,
                    View::mat(&self.pb),
                    k_i,
                    1.0,
                    ViewMut::mat(&mut self.pa),
                );
                self.p_next.copy_from(&w.q);
                dense::gemm(
                    1.0,
                    View::mat(&self.at[i]),
                    View::mat(&self.pa),
                    1.0,
                    ViewMut::mat(&mut self.p_next),
                );
                // Symmetric up to roundoff: keep the lower triangle.
                dense::mirror_lower(&mut self.p_next);
                std::mem::swap(&mut self.p, &mut self.p_next);
            }
        }
        Ok(())
    }

    /// The vector part of the backward recursion: `k_i` for `reference` (`None` = 0).
    /// `reference` was checked to hold N entries of length nx.
    fn backward_vectors(&mut self, reference: Option<&[DVector<f64>]>) {
        self.feedforward = if reference.is_some() {
            Feedforward::Reference
        } else {
            Feedforward::NoReference
        };
        if reference.is_none() && !self.affine {
            for k in &mut self.kff {
                k.fill(0.0);
            }
            return;
        }
        let n = self.horizon;
        let w = &self.weights;
        // p_N = −P r_N.
        match reference.and_then(|r| r.last()) {
            Some(r_n) => dense::gemm(
                -1.0,
                View::mat(&w.p),
                View::vec(r_n),
                0.0,
                ViewMut::vec(&mut self.v_p),
            ),
            None => self.v_p.fill(0.0),
        }
        for i in (0..n).rev() {
            // q_i = P_{i+1} d_i + p_{i+1},   g = Bᵀ q_i,   k_i = −S_i⁻¹ g.
            self.v_q.copy_from(&self.pd[i]);
            self.v_q += &self.v_p;
            dense::gemm(
                1.0,
                View::mat(&self.bt[i]),
                View::vec(&self.v_q),
                0.0,
                ViewMut::vec(&mut self.v_g),
            );
            dense::gemm(
                1.0,
                View::mat(&self.s_inv_neg[i]),
                View::vec(&self.v_g),
                0.0,
                ViewMut::vec(&mut self.kff[i]),
            );
            if i > 0 {
                // p_i = Aᵀ q_i + Kᵀ g − Q r_i.
                dense::gemm(
                    1.0,
                    View::mat(&self.at[i]),
                    View::vec(&self.v_q),
                    0.0,
                    ViewMut::vec(&mut self.v_p),
                );
                dense::gemm(
                    1.0,
                    View::mat(&self.kt[i]),
                    View::vec(&self.v_g),
                    1.0,
                    ViewMut::vec(&mut self.v_p),
                );
                if let Some(r) = reference {
                    dense::gemm(
                        -1.0,
                        View::mat(&w.q),
                        View::vec(&r[i - 1]),
                        1.0,
                        ViewMut::vec(&mut self.v_p),
                    );
                }
            }
        }
    }

    /// Checks the solve inputs, then makes the feedforward match `reference`.
    fn prepare(
        &mut self,
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
    ) -> Result<(), MpcError> {
        self.status.clone()?;
        check_len("x", x, self.nx)?;
        check_finite_v("x", x)?;
        match reference {
            Some(r) => {
                check_reference(r, self.horizon, self.nx)?;
                self.backward_vectors(Some(r));
            }
            None if self.feedforward == Feedforward::Reference => self.backward_vectors(None),
            None => {}
        }
        Ok(())
    }

    /// `U* = [u_k; …; u_{k+N−1}]` for state `x` and reference `r_{k+1} … r_{k+N}` (`None` = 0;
    /// same semantics as [`crate::CondensedMpc::solve`]) into `u_star` (length N·nu).
    /// Allocates nothing.
    pub fn solve_into(
        &mut self,
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
        u_star: &mut DVector<f64>,
    ) -> Result<(), MpcError> {
        check_len("u_star", u_star, self.horizon * self.nu)?;
        self.prepare(x, reference)?;
        let (n, nu) = (self.horizon, self.nu);
        self.v_x.copy_from(x);
        for i in 0..n {
            // u_i = K_i x_i + k_i.
            {
                let mut u_i = u_star.rows_mut(i * nu, nu);
                u_i.copy_from(&self.kff[i]);
            }
            dense::gemm(
                1.0,
                View::mat(&self.k[i]),
                View::vec(&self.v_x),
                1.0,
                ViewMut::vec(u_star).block(i * nu, 0, nu, 1),
            );
            if i + 1 < n {
                // x_{i+1} = A_i x_i + B_i u_i + d_i.
                self.v_x_next.copy_from(&self.d[i]);
                dense::gemm(
                    1.0,
                    View::mat(&self.a[i]),
                    View::vec(&self.v_x),
                    1.0,
                    ViewMut::vec(&mut self.v_x_next),
                );
                dense::gemm(
                    1.0,
                    View::mat(&self.b[i]),
                    View::vec(u_star).block(i * nu, 0, nu, 1),
                    1.0,
                    ViewMut::vec(&mut self.v_x_next),
                );
                std::mem::swap(&mut self.v_x, &mut self.v_x_next);
            }
        }
        Ok(())
    }

    /// First move `u_k = K_0 x + k_0` into `u` (length nu): the backward vector pass only,
    /// no forward pass. Allocates nothing.
    pub fn first_move_into(
        &mut self,
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
        u: &mut DVector<f64>,
    ) -> Result<(), MpcError> {
        check_len("u", u, self.nu)?;
        self.prepare(x, reference)?;
        u.copy_from(&self.kff[0]);
        dense::gemm(
            1.0,
            View::mat(&self.k[0]),
            View::vec(x),
            1.0,
            ViewMut::vec(u),
        );
        Ok(())
    }

    /// Horizon N.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// State dimension nx.
    pub fn nx(&self) -> usize {
        self.nx
    }

    /// Input dimension nu.
    pub fn nu(&self) -> usize {
        self.nu
    }

    /// The weights the workspace was built with.
    pub fn weights(&self) -> &Weights {
        &self.weights
    }

    /// Feedback gains `K_0 … K_{N−1}` (nu × nx each) of the last [`Self::update`]: along the
    /// optimal prediction `u_i = K_i x_i + k_i` ([`Self::feedforward`]). For an LTI model with
    /// `P` = DARE solution every `K_i` is `K_∞`; in general `K_0 = K_N` of the condensed form.
    /// Zero before the first update; unspecified after a failed one.
    pub fn gains(&self) -> &[DMatrix<f64>] {
        &self.k
    }

    /// Feedforward terms `k_0 … k_{N−1}` (nu each) for the reference of the last solve
    /// (for `r = 0` after [`Self::update`] or a solve without reference): they carry the
    /// affine terms `d_i` and the reference.
    pub fn feedforward(&self) -> &[DVector<f64>] {
        &self.kff
    }
}

/// LTV use of the recursion: `u_k = K_0 x_k + k_0(r_{k+1} … r_{k+N})`.
impl Controller for RiccatiMpc {
    fn horizon(&self) -> usize {
        RiccatiMpc::horizon(self)
    }

    fn control(
        &mut self,
        _k: usize,
        x: &DVector<f64>,
        reference: &[DVector<f64>],
        u: &mut DVector<f64>,
    ) -> Result<(), LoopError> {
        self.first_move_into(x, Some(reference), u)?;
        Ok(())
    }
}

/// The buffers of one stage of a backward Riccati recursion ([`stage_gain`]).
pub(crate) struct StageGain<'a> {
    /// In: the stage's input weight `R̃`. Out: the Cholesky factor `L` of `S = R̃ + BᵀPB`.
    pub(crate) s: &'a mut DMatrix<f64>,
    /// `P B` (nx × nu).
    pub(crate) pb: &'a mut DMatrix<f64>,
    /// `(BᵀPA)ᵀ = AᵀPB` (nx × nu).
    pub(crate) gt: &'a mut DMatrix<f64>,
    /// Scratch: `L⁻ᵀ` (nu × nu).
    pub(crate) l_inv_t: &'a mut DMatrix<f64>,
    /// `−S⁻¹` (nu × nu).
    pub(crate) s_inv_neg: &'a mut DMatrix<f64>,
    /// `Kᵀ` (nx × nu) and `K = −S⁻¹BᵀPA` (nu × nx).
    pub(crate) kt: &'a mut DMatrix<f64>,
    pub(crate) k: &'a mut DMatrix<f64>,
}

/// One stage's gain from `P = P_{i+1}`: `S = R̃ + BᵀPB = LLᵀ`, `−S⁻¹ = −L⁻ᵀL⁻¹`, `Kᵀ = AᵀPB(−S⁻¹)`
/// and `K`. `S⁻¹` is formed once (nu³ work): every later use (`K`, each `k_i`) is then a
/// product instead of two chains of dependent substitutions per column, which at nu ≈ 7
/// are latency-bound. `Err` when `S` is not numerically positive definite.
pub(crate) fn stage_gain(
    p: &DMatrix<f64>,
    b: &DMatrix<f64>,
    at: &DMatrix<f64>,
    bt: &DMatrix<f64>,
    g: StageGain<'_>,
) -> Result<(), ()> {
    dense::gemm(1.0, View::mat(p), View::mat(b), 0.0, ViewMut::mat(g.pb));
    dense::gemm(1.0, View::mat(bt), View::mat(g.pb), 1.0, ViewMut::mat(g.s));
    dense::gemm(1.0, View::mat(at), View::mat(g.pb), 0.0, ViewMut::mat(g.gt));
    if dense::cholesky_in_place(g.s).is_err() {
        return Err(());
    }
    dense::lower_inverse_transposed(g.s, g.l_inv_t);
    // −X Xᵀ with X = L⁻ᵀ: symmetric by construction (the same products for (i, j), (j, i)).
    let x_inv = View::mat(g.l_inv_t);
    dense::gemm(-1.0, x_inv, x_inv.t(), 0.0, ViewMut::mat(g.s_inv_neg));
    dense::gemm(
        1.0,
        View::mat(g.gt),
        View::mat(g.s_inv_neg),
        0.0,
        ViewMut::mat(g.kt),
    );
    // K = (Kᵀ)ᵀ, −S⁻¹ being exactly symmetric.
    dense::transpose(View::mat(g.kt), ViewMut::mat(g.k));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lesson() -> (DMatrix<f64>, DMatrix<f64>, Weights) {
        let ts = 0.02;
        let a = DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.5 * ts * ts, ts]);
        let w = Weights::diagonal(&[10.0, 1.0], &[0.1], &[10.0, 1.0]).expect("valid");
        (a, b, w)
    }

    #[test]
    fn lesson_gain_is_the_first_riccati_gain() {
        let (a, b, w) = lesson();
        let mpc = RiccatiMpc::lti(&a, &b, &w, 20).expect("valid");
        // K_N of the lesson (P = Q, N = 20), to the digits the lesson's listing prints.
        let k0 = &mpc.gains()[0];
        assert!((k0[(0, 0)] - -5.204859280197937).abs() < 1e-12, "{k0}");
        assert!((k0[(0, 1)] - -3.621290698565948).abs() < 1e-12, "{k0}");
        // No d, no reference: no feedforward.
        assert!(mpc
            .feedforward()
            .iter()
            .all(|k| k.iter().all(|v| *v == 0.0)));
    }

    #[test]
    fn portable_kernels_give_the_same_solution() {
        let (nx, nu, n) = (14, 7, 8);
        let stages: Vec<Stage> = (0..n)
            .map(|k| {
                let f = |i: usize, j: usize| (((k + 1) * (3 * i + 7 * j + 1)) as f64).sin();
                Stage::new(
                    DMatrix::identity(nx, nx) + DMatrix::from_fn(nx, nx, f) * 0.05,
                    DMatrix::from_fn(nx, nu, f) * 0.3,
                    DVector::from_fn(nx, |i, _| 0.01 * f(i, 0)),
                )
                .expect("valid")
            })
            .collect();
        let q = DMatrix::from_diagonal(&DVector::from_fn(nx, |i, _| 1.0 + i as f64));
        let w = Weights::terminal_q(q, DMatrix::identity(nu, nu) * 0.1).expect("valid");
        let x = DVector::from_fn(nx, |i, _| (i as f64).cos());
        let reference = vec![DVector::from_element(nx, 0.1); n];
        let run = || {
            let mut mpc = RiccatiMpc::ltv(&stages, &w).expect("valid");
            let mut u = DVector::zeros(n * nu);
            mpc.solve_into(&x, Some(&reference), &mut u).expect("valid");
            u
        };
        let fast = run();
        let portable = crate::prediction::dense::with_portable_kernels(run);
        // FMA vs separate multiply-add: roundoff only.
        assert!((&fast - &portable).amax() < 1e-11 * fast.amax());
        assert!(fast.amax() > 0.0);
    }

    #[test]
    fn solve_before_update_and_bad_sizes_are_reported() {
        let (a, b, w) = lesson();
        let mut mpc = RiccatiMpc::new(2, 1, 3, &w).expect("valid");
        let x = DVector::zeros(2);
        let mut u = DVector::zeros(3);
        assert_eq!(mpc.solve_into(&x, None, &mut u), Err(MpcError::EmptyStages));
        assert_eq!(
            RiccatiMpc::new(2, 1, 0, &w).unwrap_err(),
            MpcError::ZeroHorizon
        );
        assert_eq!(
            RiccatiMpc::new(0, 1, 3, &w).unwrap_err(),
            MpcError::EmptyDimension { what: "A" }
        );
        assert!(matches!(
            RiccatiMpc::new(3, 1, 3, &w).unwrap_err(),
            MpcError::DimensionMismatch { what: "Q", .. }
        ));
        let stages = vec![Stage::linear(a, b).expect("valid"); 3];
        mpc.update(&stages).expect("valid");
        assert!(matches!(
            mpc.update(&stages[..2]).unwrap_err(),
            MpcError::DimensionMismatch { what: "stages", .. }
        ));
        // A failed validation leaves the factorization usable.
        mpc.solve_into(&x, None, &mut u).expect("still factored");
        assert!(matches!(
            mpc.solve_into(&x, None, &mut DVector::zeros(2))
                .unwrap_err(),
            MpcError::DimensionMismatch { what: "u_star", .. }
        ));
        assert!(matches!(
            mpc.first_move_into(&DVector::zeros(3), None, &mut DVector::zeros(1))
                .unwrap_err(),
            MpcError::DimensionMismatch { what: "x", .. }
        ));
        let mut x_nan = x.clone();
        x_nan[1] = f64::NAN;
        assert_eq!(
            mpc.solve_into(&x_nan, None, &mut u).unwrap_err(),
            MpcError::NonFinite { what: "x" }
        );
        let short = vec![DVector::zeros(2); 2];
        assert!(matches!(
            mpc.solve_into(&x, Some(&short), &mut u).unwrap_err(),
            MpcError::DimensionMismatch {
                what: "reference",
                ..
            }
        ));
    }

    #[test]
    fn singular_stage_hessian_is_reported_until_a_good_update() {
        // Two identical input columns, P = I and R = 1e-300·I: S = R + BᵀPB = [[1, 1], [1, 1]]
        // in f64, whose second pivot is exactly 0.
        let a = DMatrix::identity(2, 2) * 0.9;
        let b = DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 0.0, 0.0]);
        let w = Weights::diagonal(&[1.0, 1.0], &[1e-300, 1e-300], &[1.0, 1.0]).expect("R ≻ 0");
        let mut mpc = RiccatiMpc::new(2, 2, 3, &w).expect("valid");
        let bad = vec![Stage::linear(a.clone(), b).expect("valid"); 3];
        assert!(matches!(
            mpc.update(&bad).unwrap_err(),
            MpcError::NotPositiveDefinite {
                what: "R + BᵀPB",
                ..
            }
        ));
        let x = DVector::zeros(2);
        let mut u = DVector::zeros(6);
        assert!(matches!(
            mpc.solve_into(&x, None, &mut u).unwrap_err(),
            MpcError::NotPositiveDefinite {
                what: "R + BᵀPB",
                ..
            }
        ));
        let good = vec![Stage::linear(a, DMatrix::identity(2, 2)).expect("valid"); 3];
        mpc.update(&good).expect("recovers");
        mpc.solve_into(&x, None, &mut u).expect("factored again");
    }
}
