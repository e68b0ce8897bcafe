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
//! G_i = B_iᵀ P_{i+1} A_i,   K_i = −S_i⁻¹ G_i
//! P_i = Q + A_iᵀ P_{i+1} A_i + K_iᵀ G_i   (= Q + A_iᵀ P_{i+1} (A_i + B_i K_i))   (i ≥ 1)
//! q_i = P_{i+1} d_i + p_{i+1}
//! k_i = −S_i⁻¹ B_iᵀ q_i
//! p_i = −Q r_i + A_iᵀ q_i + K_iᵀ (B_iᵀ q_i)                        (= −Q r_i + (A_i + B_i K_i)ᵀ q_i)
//! u_i = K_i x_i + k_i,   x_{i+1} = A_i x_i + B_i u_i + d_i        (forward pass from x_0 = x_k)
//! ```
//!
//! [`RiccatiMpc::update`] runs the matrix recursion (`P_i`, `K_i`, `−S_i⁻¹`, `P_{i+1} d_i`)
//! and, inside it, the vector recursion for `r = 0`: O(N (nx³ + nx² nu + nu³)). Each stage
//! is stored as one block `[B_i d_i A_i]` and as `[B_iᵀ; A_iᵀ]`, so that one product gives
//! `P_{i+1}[B_i d_i A_i]`, a second `[B_i A_i]ᵀ[P_{i+1}B_i, q_i]` (`S_i − R`, `G_iᵀ`, and
//! the `r = 0` feedforward's `B_iᵀq_i`, `A_iᵀq_i` in one more column, the same bits as
//! its own product), and a third `K_iᵀ = G_iᵀ(−S_i⁻¹)` without a transpose; both symmetric products
//! of `P_i` (`A_iᵀP_{i+1}A_i` and `K_iᵀG_i = −G_iᵀS_i⁻¹G_i`) are formed on the lower
//! triangle only. The stages sit in a
//! ring: [`RiccatiMpc::shift`], the receding-horizon update (the window moves on by one
//! stage), copies only the stage that enters and gives the factors of `update` on the
//! shifted window, bit for bit. `S_i⁻¹` is formed once per stage from the Cholesky factor
//! (nu³ work): every later use (`K_i`, each `k_i`) is then a product instead of two chains
//! of dependent substitutions per column, which at nu ≈ 7 are latency-bound. For nu ≤ 8
//! the Cholesky factor, `L⁻¹` and `−S⁻¹` run on arrays of constant size (unrolled, a
//! fraction of the instructions of the general loops). `P_i` keeps its lower triangle (it is symmetric up to roundoff). Each solve runs the vector recursion for the reference
//! (`p_i`, `k_i`, O(N nx²)) and the forward pass (O(N nx²)); a solve without reference
//! reuses the `r = 0` feedforward of the update. Neither allocates. The first move alone
//! ([`RiccatiMpc::first_move_into`], what a receding-horizon loop applies) skips the forward
//! pass.
//!
//! Cost: O(N (nx³ + nx² nu + nu³)) per `update`, the same per `shift` (the recursion runs
//! over the whole window; only the copy-in is one stage), O(N nx²) per solve with a
//! reference, O(nx nu) for the first move alone. Measure with
//! `cargo bench -p recede-mpc --bench mpc` (criterion, against the condensed build at the
//! same N) and `recede bench` (the closed loop); the figures go to `docs/benchmarks.md`.

use nalgebra::{DMatrix, DVector};

use crate::condensed::{check_output, check_reference, check_weights};
use crate::limits::{check_horizon, sum, Bytes};
use crate::linalg::{check_finite_v, check_len, min_eigenvalue};
use crate::prediction::{check_stages, check_stages_as, check_window};
use crate::receding::{Controller, LoopError};
use crate::{MpcError, Stage, Weights};
use recede_linalg::{self as dense, CholeskyScratch, NotPositiveDefinite, View, ViewMut};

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
    /// Each stage as one `nx × (nu + 1 + nx)` block `[B_i d_i A_i]` (one product with
    /// `P_{i+1}` gives `P B`, `P d` and `P A`), and `[B_i A_i]ᵀ = [B_iᵀ; A_iᵀ]` (`(nu + nx) ×
    /// nx`: one product with `[P B, q_i]` gives `BᵀPB`, `Gᵀ = AᵀPB` and `[Bᵀq_i; Aᵀq_i]`).
    /// Stored as a ring: stage `i` of the window is in slot `(head + i) mod N`, so that
    /// [`RiccatiMpc::shift`] copies only the stage that enters.
    bda: Vec<DMatrix<f64>>,
    ba_t: Vec<DMatrix<f64>>,
    /// Whether the stage in each slot has a nonzero `d`.
    slot_affine: Vec<bool>,
    head: usize,
    /// Whether the slots hold a window (false before the first update).
    has_window: bool,
    /// `K_iᵀ` (nx × nu); `K_i x` is formed as `(K_iᵀ)ᵀ x`.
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
    /// `Ok` after a successful update; the error a solve returns otherwise.
    status: Result<(), MpcError>,
    // Scratch of the matrix recursion.
    p: DMatrix<f64>,
    p_next: DMatrix<f64>,
    /// `P_{i+1} [B d A]`, its column `P d` then turned into `q_i = P_{i+1} d_i + p_{i+1}`
    /// of the `r = 0` feedforward, and `[B A]ᵀ [P_{i+1} B, q_i]` (the blocks `BᵀPB`,
    /// `Gᵀ = AᵀPB`, `Bᵀq_i`, `Aᵀq_i`).
    p_bda: DMatrix<f64>,
    ba_t_pb: DMatrix<f64>,
    /// Factorization scratch for `nu > 8`.
    chol_scratch: CholeskyScratch,
    // Scratch of the vector recursion and the forward pass.
    v_p: DVector<f64>,
    v_q: DVector<f64>,
    /// `[B A]ᵀ q` (nu + nx).
    v_baq: DVector<f64>,
    v_x: DVector<f64>,
    v_x_next: DVector<f64>,
}

impl RiccatiMpc {
    /// Workspace for `nx` states, `nu` inputs and horizon `horizon`; call [`Self::update`]
    /// before solving (solves before that fail with [`MpcError::EmptyStages`]).
    ///
    /// Errors: an empty dimension, weights of other sizes, `horizon` 0 or above
    /// [`MAX_HORIZON`](crate::MAX_HORIZON), or [`MpcError::TooMuchMemory`] (about
    /// `N·(2nx² + 3nx·nu + 2nu² + 2nx + nu)` numbers), all before anything is allocated.
    pub fn new(nx: usize, nu: usize, horizon: usize, weights: &Weights) -> Result<Self, MpcError> {
        if nx == 0 {
            return Err(MpcError::EmptyDimension { what: "A" });
        }
        if nu == 0 {
            return Err(MpcError::EmptyDimension { what: "B" });
        }
        check_horizon(horizon)?;
        check_weights(weights, nx, nu)?;
        riccati_bytes(nx, nu, horizon).check(
            "the Riccati workspace",
            (nx, nu, horizon),
            "use a shorter horizon",
        )?;
        let mats = |r, c| vec![DMatrix::zeros(r, c); horizon];
        let vecs = |n| vec![DVector::zeros(n); horizon];
        Ok(Self {
            nx,
            nu,
            horizon,
            weights: weights.clone(),
            bda: mats(nx, nu + 1 + nx),
            ba_t: mats(nu + nx, nx),
            slot_affine: vec![false; horizon],
            head: 0,
            has_window: false,
            kt: mats(nx, nu),
            s: mats(nu, nu),
            s_inv_neg: mats(nu, nu),
            pd: vecs(nx),
            kff: vecs(nu),
            feedforward: Feedforward::NoReference,
            status: Err(MpcError::EmptyStages),
            p: DMatrix::zeros(nx, nx),
            p_next: DMatrix::zeros(nx, nx),
            p_bda: DMatrix::zeros(nx, nu + 1 + nx),
            ba_t_pb: DMatrix::zeros(nu + nx, nu + 1),
            chol_scratch: CholeskyScratch::new(nu),
            v_p: DVector::zeros(nx),
            v_q: DVector::zeros(nx),
            v_baq: DVector::zeros(nu + nx),
            v_x: DVector::zeros(nx),
            v_x_next: DVector::zeros(nx),
        })
    }

    /// [`Self::new`] followed by [`Self::update`]; the horizon is `stages.len()`. Errors as
    /// both.
    pub fn ltv(stages: &[Stage], weights: &Weights) -> Result<Self, MpcError> {
        let (nx, nu) = check_stages(stages)?;
        let mut mpc = Self::new(nx, nu, stages.len(), weights)?;
        mpc.update(stages)?;
        Ok(mpc)
    }

    /// The LTI problem `x_{k+1} = A x_k + B u_k` over `horizon` steps. Errors as
    /// [`Self::new`] and [`Self::update`].
    pub fn lti(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        weights: &Weights,
        horizon: usize,
    ) -> Result<Self, MpcError> {
        let stage = Stage::linear(a.clone(), b.clone())?;
        let (nx, nu) = (stage.nx(), stage.nu());
        check_horizon(horizon)?;
        // The window of N copies of the stage comes on top of the workspace.
        (riccati_bytes(nx, nu, horizon) + stage_bytes(nx, nu).times(horizon)).check(
            "the Riccati workspace and its LTI window",
            (nx, nu, horizon),
            "use a shorter horizon",
        )?;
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
        self.head = 0;
        for (i, st) in stages.iter().enumerate() {
            self.store_slot(i, st);
        }
        self.has_window = true;
        self.refactor()
    }

    /// Moves the horizon one step on: the window `k+1 … k+N` from the stored `k … k+N−1`
    /// and the stage that enters, `entering` (step `k+N → k+N+1`). The same factors as
    /// [`Self::update`] with the shifted window, bit for bit, but only `entering` is copied.
    /// Allocates nothing.
    ///
    /// Errors as [`Self::update`] (`stage` 0 names `entering`); [`MpcError::EmptyStages`]
    /// before the first update, when there is no window to shift.
    pub fn shift(&mut self, entering: &Stage) -> Result<(), MpcError> {
        if !self.has_window {
            return Err(MpcError::EmptyStages);
        }
        check_stages_as(std::slice::from_ref(entering), self.nx, self.nu)?;
        let last = self.head;
        self.head = (self.head + 1) % self.horizon;
        self.store_slot(last, entering);
        self.refactor()
    }

    /// Slot of window stage `i`.
    fn slot(&self, i: usize) -> usize {
        (self.head + i) % self.horizon
    }

    /// Copies `st` into slot `j`.
    fn store_slot(&mut self, j: usize, st: &Stage) {
        let (nx, nu) = (self.nx, self.nu);
        let bda = &mut self.bda[j];
        bda.columns_mut(0, nu).copy_from(&st.b);
        bda.column_mut(nu).copy_from(&st.d);
        bda.columns_mut(nu + 1, nx).copy_from(&st.a);
        let ba_t = ViewMut::mat(&mut self.ba_t[j]);
        dense::transpose(View::mat(&st.b), ba_t.block(0, 0, nu, nx));
        let ba_t = ViewMut::mat(&mut self.ba_t[j]);
        dense::transpose(View::mat(&st.a), ba_t.block(nu, 0, nx, nx));
        self.slot_affine[j] = st.d.iter().any(|v| *v != 0.0);
    }

    /// The recursion over the stored window, with the `r = 0` feedforward.
    fn refactor(&mut self) -> Result<(), MpcError> {
        self.status = self.factor();
        if self.status.is_ok() {
            self.feedforward = Feedforward::NoReference;
        }
        self.status.clone()
    }

    /// The backward recursion over the stored stages, with the `r = 0` feedforward. Per
    /// stage: one
    /// product `P [B d A]`, one `[B A]ᵀ [P B, q]` (giving `S − R`, `Gᵀ = AᵀPB`, `Bᵀq`,
    /// `Aᵀq` with `q = P d + p` of `r = 0`), `−S⁻¹`, the gain `Kᵀ = Gᵀ(−S⁻¹)`, the `r = 0`
    /// feedforward `k = −S⁻¹Bᵀq` and `p = Aᵀq + KᵀBᵀq`, and `P_i = Q + AᵀPA + KᵀG`
    /// (`KᵀG = −GᵀS⁻¹G`) on its lower triangle.
    fn factor(&mut self) -> Result<(), MpcError> {
        let (nx, nu) = (self.nx, self.nu);
        self.p.copy_from(&self.weights.p);
        // p_N = −P r_N = 0.
        self.v_p.fill(0.0);
        for i in (0..self.horizon).rev() {
            let j = self.slot(i);
            dense::gemm(
                1.0,
                View::mat(&self.p),
                View::mat(&self.bda[j]),
                0.0,
                ViewMut::mat(&mut self.p_bda),
            );
            // P d, then q = P d + p_{i+1} in its place (v_p holds p_{i+1} of r = 0).
            let pd_column = &mut self.p_bda.as_mut_slice()[nu * nx..(nu + 1) * nx];
            self.pd[i].as_mut_slice().copy_from_slice(pd_column);
            for (q, p) in pd_column.iter_mut().zip(self.v_p.iter()) {
                *q += p;
            }
            // [B A]ᵀ[P B, q]: S − R, Gᵀ, Bᵀq and Aᵀq in one product.
            let pbq = View::mat(&self.p_bda).block(0, 0, nx, nu + 1);
            dense::gemm(
                1.0,
                View::mat(&self.ba_t[j]),
                pbq,
                0.0,
                ViewMut::mat(&mut self.ba_t_pb),
            );
            // S = R + BᵀPB: the first nu rows of [B A]ᵀPB.
            let s = &mut self.s[i];
            for ((sc, rc), tc) in s
                .as_mut_slice()
                .chunks_exact_mut(nu)
                .zip(self.weights.r.as_slice().chunks_exact(nu))
                .zip(self.ba_t_pb.as_slice().chunks_exact(nu + nx))
            {
                for ((x, r), t) in sc.iter_mut().zip(rc).zip(tc) {
                    *x = r + t;
                }
            }
            if i > 0 {
                // Q + AᵀPA first: it does not need S⁻¹.
                self.p_next
                    .as_mut_slice()
                    .copy_from_slice(self.weights.q.as_slice());
                let a_t = View::mat(&self.ba_t[j]).block(nu, 0, nx, nx);
                let pa = View::mat(&self.p_bda).block(0, nu + 1, nx, nx);
                dense::gemm_lower(1.0, a_t, pa, 1.0, &mut self.p_next);
            }
            if dense::spd_inverse_into(
                -1.0,
                &mut self.s[i],
                &mut self.chol_scratch,
                &mut self.s_inv_neg[i],
            )
            .is_err()
            {
                // Error path only: rebuild S_i for the diagnostic.
                let s = &self.weights.r + self.ba_t_pb.view((0, 0), (nu, nu));
                if !s.iter().all(|v| v.is_finite()) {
                    return Err(MpcError::Overflow {
                        what: "R + BᵀP_{i+1}B of the Riccati recursion",
                        hint: "the weights or the model's products exceed 1e308: scale Q, P \
                               and R down (only their ratio matters), shorten the horizon or \
                               check A, B for wrong units",
                    });
                }
                return Err(MpcError::NotPositiveDefinite {
                    what: "R + BᵀPB",
                    min_eigenvalue: min_eigenvalue(&s),
                });
            }
            // Kᵀ = Gᵀ(−S⁻¹) (−S⁻¹ is exactly symmetric), straight from the product: no transpose.
            let g_t = View::mat(&self.ba_t_pb).block(nu, 0, nx, nu);
            dense::gemm(
                1.0,
                g_t,
                View::mat(&self.s_inv_neg[i]),
                0.0,
                ViewMut::mat(&mut self.kt[i]),
            );
            // The r = 0 feedforward, with the products of the vector pass of a reference solve.
            let baq = &self.ba_t_pb.as_slice()[nu * (nu + nx)..(nu + 1) * (nu + nx)];
            feedforward_step(
                &self.s_inv_neg[i],
                &self.kt[i],
                baq,
                &mut self.kff[i],
                (i > 0).then_some(&mut self.v_p),
            );
            if i > 0 {
                // KᵀG, with G read through the strides of Gᵀ.
                dense::gemm_lower(1.0, View::mat(&self.kt[i]), g_t.t(), 1.0, &mut self.p_next);
                // Symmetric up to roundoff: keep the lower triangle.
                dense::mirror_lower(&mut self.p_next);
                std::mem::swap(&mut self.p, &mut self.p_next);
            }
        }
        // A non-finite P_{i+1} makes S_i non-finite, which the factorization rejects; what
        // can still overflow unseen is the last stage's gain and feedforward (O(nx·nu)).
        let finite = |v: &[f64]| v.iter().fold(true, |ok, x| ok & x.is_finite());
        if !(finite(self.kt[0].as_slice()) && finite(self.kff[0].as_slice())) {
            return Err(MpcError::Overflow {
                what: "the Riccati gain K_0",
                hint: "the weights or the model's products exceed 1e308: scale Q, P and R \
                       down (only their ratio matters) or check A, B for wrong units",
            });
        }
        Ok(())
    }

    /// The vector part of the backward recursion alone: `k_i` for `reference` (`None` = 0,
    /// the same bits as the feedforward [`Self::factor`] forms). `reference` was checked to
    /// hold N entries of length nx.
    fn backward_vectors(&mut self, reference: Option<&[DVector<f64>]>) {
        self.feedforward = if reference.is_some() {
            Feedforward::Reference
        } else {
            Feedforward::NoReference
        };
        if reference.is_none() && !self.slot_affine.contains(&true) {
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
            self.vector_stage(i, self.slot(i), reference);
        }
    }

    /// One stage of the vector recursion, window stage `i` in slot `j`: from `v_p = p_{i+1}`,
    /// `q_i = P_{i+1} d_i + p_{i+1}`, `g = Bᵀ q_i`, `k_i = −S_i⁻¹ g`, and (for `i ≥ 1`)
    /// `v_p = p_i = Aᵀ q_i + Kᵀ g − Q r_i`.
    fn vector_stage(&mut self, i: usize, j: usize, reference: Option<&[DVector<f64>]>) {
        self.v_q.copy_from(&self.pd[i]);
        self.v_q += &self.v_p;
        // [Bᵀq; Aᵀq] in one product.
        dense::gemm(
            1.0,
            View::mat(&self.ba_t[j]),
            View::vec(&self.v_q),
            0.0,
            ViewMut::vec(&mut self.v_baq),
        );
        feedforward_step(
            &self.s_inv_neg[i],
            &self.kt[i],
            self.v_baq.as_slice(),
            &mut self.kff[i],
            (i > 0).then_some(&mut self.v_p),
        );
        if i > 0 {
            if let Some(r) = reference {
                dense::gemm(
                    -1.0,
                    View::mat(&self.weights.q),
                    View::vec(&r[i - 1]),
                    1.0,
                    ViewMut::vec(&mut self.v_p),
                );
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
            let u_i = &mut u_star.as_mut_slice()[i * nu..(i + 1) * nu];
            dense::gemv_t(&self.kt[i], self.v_x.as_slice(), 1.0, u_i);
            if i + 1 < n {
                // x_{i+1} = A_i x_i + B_i u_i + d_i.
                let (nx, j) = (self.nx, self.slot(i));
                let bda = View::mat(&self.bda[j]);
                self.v_x_next.copy_from(&self.bda[j].column(nu));
                dense::gemm(
                    1.0,
                    bda.block(0, nu + 1, nx, nx),
                    View::vec(&self.v_x),
                    1.0,
                    ViewMut::vec(&mut self.v_x_next),
                );
                dense::gemm(
                    1.0,
                    bda.block(0, 0, nx, nu),
                    View::vec(u_star).block(i * nu, 0, nu, 1),
                    1.0,
                    ViewMut::vec(&mut self.v_x_next),
                );
                std::mem::swap(&mut self.v_x, &mut self.v_x_next);
            }
        }
        check_output("U*", u_star.as_slice())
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
        dense::gemv_t(&self.kt[0], x.as_slice(), 1.0, u.as_mut_slice());
        check_output("u_k", u.as_slice())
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

    /// Feedback gains `K_0 … K_{N−1}` (nu × nx each) of the last [`Self::update`] or
    /// [`Self::shift`]: along the optimal prediction `u_i = K_i x_i + k_i`
    /// ([`Self::feedforward`]). For an LTI model with `P` = DARE solution every `K_i` is
    /// `K_∞`; in general `K_0 = K_N` of the condensed form. Zero before the first update;
    /// unspecified after a failed one. Allocates: the recursion keeps `K_iᵀ`.
    pub fn gains(&self) -> Vec<DMatrix<f64>> {
        self.kt.iter().map(|kt| kt.transpose()).collect()
    }

    /// Feedforward terms `k_0 … k_{N−1}` (nu each) for the reference of the last solve
    /// (for `r = 0` after [`Self::update`] or a solve without reference): they carry the
    /// affine terms `d_i` and the reference.
    pub fn feedforward(&self) -> &[DVector<f64>] {
        &self.kff
    }
}

/// The buffers of [`RiccatiMpc::new`]: per stage `[B d A]`, `[B A]ᵀ`, `Kᵀ`, `S`, `−S⁻¹`,
/// `P d`, `k` and their headers, plus the `nx × nx` and vector scratch.
fn riccati_bytes(nx: usize, nu: usize, horizon: usize) -> Bytes {
    let per_stage = Bytes::f64s(&[nx, sum(&[nu, 1, nx])])
        + Bytes::f64s(&[sum(&[nu, nx]), nx])
        + Bytes::f64s(&[nx, nu])
        + Bytes::f64s(&[nu, nu]).times(2)
        + Bytes::f64s(&[sum(&[nx, nu])])
        + Bytes::headers(7);
    let scratch = Bytes::f64s(&[nx, nx]).times(2)
        + Bytes::f64s(&[nx, sum(&[nu, 1, nx])])
        + Bytes::f64s(&[sum(&[nu, nx]), sum(&[nu, 1])])
        + Bytes::f64s(&[sum(&[nx, nx, nx, nx, nu, nx, nx])]);
    per_stage.times(horizon) + scratch
}

/// One [`Stage`] `(A, B, d)` with its headers.
pub(crate) fn stage_bytes(nx: usize, nu: usize) -> Bytes {
    Bytes::f64s(&[nx, sum(&[nx, nu, 1])]) + Bytes::headers(3)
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

/// One stage of the feedforward from `baq = [Bᵀq; Aᵀq]`: `k = −S⁻¹ Bᵀq` into `kff` and,
/// when `p` is given (stages `i ≥ 1`), `p = Aᵀq + Kᵀ(Bᵀq)` (without the reference term).
fn feedforward_step(
    s_inv_neg: &DMatrix<f64>,
    kt: &DMatrix<f64>,
    baq: &[f64],
    kff: &mut DVector<f64>,
    p: Option<&mut DVector<f64>>,
) {
    let nu = kff.len();
    let g = View::new(&baq[..nu], nu, 1, 1, nu);
    dense::gemm(1.0, View::mat(s_inv_neg), g, 0.0, ViewMut::vec(kff));
    if let Some(p) = p {
        p.as_mut_slice().copy_from_slice(&baq[nu..]);
        dense::gemm(1.0, View::mat(kt), g, 1.0, ViewMut::vec(p));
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
    /// Factorization scratch for `nu > 8`.
    pub(crate) chol_scratch: &'a mut CholeskyScratch,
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
) -> Result<(), NotPositiveDefinite> {
    dense::gemm(1.0, View::mat(p), View::mat(b), 0.0, ViewMut::mat(g.pb));
    dense::gemm(1.0, View::mat(bt), View::mat(g.pb), 1.0, ViewMut::mat(g.s));
    dense::gemm(1.0, View::mat(at), View::mat(g.pb), 0.0, ViewMut::mat(g.gt));
    dense::spd_inverse_into(-1.0, g.s, g.chol_scratch, g.s_inv_neg)?;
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

    /// `n` stages near the identity, `A_k = I + 0.05 E_k`, `B_k = 0.3 E_k` (first nu
    /// columns) and `d_k = d_scale · E_k[:, d_column]`, with `E_k[i, j] = entry(k, i, j)`,
    /// and the weights `Q = P = diag(1 … nx)`, `R = 0.1 I`.
    fn smooth_window(
        nx: usize,
        nu: usize,
        n: usize,
        entry: impl Fn(usize, usize, usize) -> f64,
        (d_scale, d_column): (f64, usize),
    ) -> (Vec<Stage>, Weights) {
        let stages = (0..n)
            .map(|k| {
                let f = |i: usize, j: usize| entry(k, i, j);
                Stage::new(
                    DMatrix::identity(nx, nx) + DMatrix::from_fn(nx, nx, f) * 0.05,
                    DMatrix::from_fn(nx, nu, f) * 0.3,
                    DVector::from_fn(nx, |i, _| d_scale * f(i, d_column)),
                )
                .expect("valid")
            })
            .collect();
        let q = DMatrix::from_diagonal(&DVector::from_fn(nx, |i, _| 1.0 + i as f64));
        let w = Weights::terminal_q(q, DMatrix::identity(nu, nu) * 0.1).expect("valid");
        (stages, w)
    }

    /// The `r = 0` feedforward formed inside the matrix recursion is the vector pass's, bit
    /// for bit: after a solve with a reference, a solve without one runs the vector pass.
    #[test]
    fn folded_feedforward_is_the_vector_pass() {
        let (nx, nu, n) = (6, 3, 7);
        let entry = |k: usize, i: usize, j: usize| (((k + 2) * (5 * i + 3 * j + 1)) as f64).cos();
        let (stages, w) = smooth_window(nx, nu, n, entry, (0.02, 1));
        let mut mpc = RiccatiMpc::ltv(&stages, &w).expect("valid");
        let folded = mpc.feedforward().to_vec();
        assert!(folded.iter().all(|k| k.amax() > 0.0));
        let x = DVector::from_element(nx, 0.1);
        let mut u = DVector::zeros(n * nu);
        let reference = vec![DVector::from_element(nx, 0.2); n];
        mpc.solve_into(&x, Some(&reference), &mut u).expect("valid");
        assert_ne!(mpc.feedforward(), &folded[..]);
        mpc.solve_into(&x, None, &mut u).expect("valid");
        assert_eq!(mpc.feedforward(), &folded[..]);
    }

    #[test]
    fn portable_kernels_give_the_same_solution() {
        let (nx, nu, n) = (14, 7, 8);
        let entry = |k: usize, i: usize, j: usize| (((k + 1) * (3 * i + 7 * j + 1)) as f64).sin();
        let (stages, w) = smooth_window(nx, nu, n, entry, (0.01, 0));
        let x = DVector::from_fn(nx, |i, _| (i as f64).cos());
        let reference = vec![DVector::from_element(nx, 0.1); n];
        let run = || {
            let mut mpc = RiccatiMpc::ltv(&stages, &w).expect("valid");
            let mut u = DVector::zeros(n * nu);
            mpc.solve_into(&x, Some(&reference), &mut u).expect("valid");
            u
        };
        let fast = run();
        let portable = recede_linalg::with_portable_kernels(run);
        #[cfg(target_arch = "x86_64")]
        if !(std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")) {
            eprintln!("this CPU lacks AVX2/FMA: both runs took the portable path");
        }
        // FMA vs separate multiply-add: roundoff only, measured 2.0e-13 relative.
        assert!((&fast - &portable).amax() < 6e-13 * fast.amax());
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

    #[test]
    fn shift_gives_the_factors_of_update_on_the_shifted_window_bit_for_bit() {
        let (nx, nu, n) = (6, 3, 5);
        let stage = |k: usize| {
            let f = |i: usize, j: usize| (((k + 2) * (5 * i + 3 * j + 1)) as f64).sin();
            Stage::new(
                DMatrix::identity(nx, nx) + DMatrix::from_fn(nx, nx, f) * 0.05,
                DMatrix::from_fn(nx, nu, f) * 0.3,
                // Only some stages affine: the feedforward must follow the window.
                DVector::from_fn(nx, |i, _| if k % 3 == 1 { 0.01 * f(i, 1) } else { 0.0 }),
            )
            .expect("valid")
        };
        let stages: Vec<Stage> = (0..3 * n + 2).map(stage).collect();
        let w = Weights::diagonal(&[3.0; 6], &[0.2; 3], &[5.0; 6]).expect("valid");
        let x = DVector::from_fn(nx, |i, _| (i as f64).cos());
        let reference = vec![DVector::from_element(nx, 0.1); n];
        let mut shifted = RiccatiMpc::new(nx, nu, n, &w).expect("valid");
        assert!(matches!(
            shifted.shift(&stages[0]).unwrap_err(),
            MpcError::EmptyStages
        ));
        shifted.update(&stages[..n]).expect("valid");
        // More shifts than the horizon: the ring wraps around twice.
        for k in 1..=2 * n + 1 {
            shifted.shift(&stages[k + n - 1]).expect("valid");
            let fresh = RiccatiMpc::ltv(&stages[k..k + n], &w).expect("valid");
            assert_eq!(shifted.gains(), fresh.gains(), "shift {k}");
            assert_eq!(shifted.feedforward(), fresh.feedforward(), "shift {k}");
            let (mut u_shifted, mut u_fresh) = (DVector::zeros(n * nu), DVector::zeros(n * nu));
            shifted
                .solve_into(&x, Some(&reference), &mut u_shifted)
                .expect("valid");
            fresh
                .clone()
                .solve_into(&x, Some(&reference), &mut u_fresh)
                .expect("valid");
            assert_eq!(u_shifted, u_fresh, "shift {k}");
        }
        // A bad entering stage leaves the window (and the ring) as it was: the factors stay,
        // and the next good shift continues from the same window.
        let before = shifted.gains();
        let wrong = Stage::linear(DMatrix::identity(nx, nx), DMatrix::zeros(nx, nu + 1));
        assert_eq!(
            shifted.shift(&wrong.expect("valid")).unwrap_err(),
            MpcError::StageDimensionMismatch {
                stage: 0,
                what: "B",
                expected: (6, 3),
                got: (6, 4)
            }
        );
        let mut nan = stages[0].clone();
        nan.a[(1, 2)] = f64::NAN;
        assert!(matches!(
            shifted.shift(&nan).unwrap_err(),
            MpcError::NonFinite { what: "stage A" }
        ));
        assert_eq!(shifted.gains(), before);
        shifted.shift(&stages[3 * n + 1]).expect("valid");
        let fresh = RiccatiMpc::ltv(&stages[2 * n + 2..3 * n + 2], &w).expect("valid");
        assert_eq!(shifted.gains(), fresh.gains());
        assert_eq!(shifted.feedforward(), fresh.feedforward());
    }
}
