//! Condensed prediction `X = A_bar x_k + B_bar U + d_bar`.

use nalgebra::{DMatrix, DVector};

use crate::linalg::{check_finite_m, check_finite_v, check_len, check_square, shape};
use crate::MpcError;
use dense::View;

/// One step `x_{k+1} = A_k x_k + B_k u_k + d_k` of a (possibly time-varying) affine model.
#[derive(Debug, Clone, PartialEq)]
pub struct Stage {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub d: DVector<f64>,
}

impl Stage {
    /// Validated stage (shapes agree, entries finite).
    pub fn new(a: DMatrix<f64>, b: DMatrix<f64>, d: DVector<f64>) -> Result<Self, MpcError> {
        check_model(&a, &b)?;
        check_len("d", &d, a.nrows())?;
        check_finite_v("d", &d)?;
        Ok(Self { a, b, d })
    }

    /// Linear stage (`d = 0`).
    pub fn linear(a: DMatrix<f64>, b: DMatrix<f64>) -> Result<Self, MpcError> {
        let d = DVector::zeros(a.nrows());
        Self::new(a, b, d)
    }

    /// State dimension nx.
    pub fn nx(&self) -> usize {
        self.a.nrows()
    }

    /// Input dimension nu.
    pub fn nu(&self) -> usize {
        self.b.ncols()
    }
}

/// Checks `A` (nx × nx, nx ≥ 1) and `B` (nx × nu, nu ≥ 1), both finite; returns (nx, nu).
pub(crate) fn check_model(a: &DMatrix<f64>, b: &DMatrix<f64>) -> Result<(usize, usize), MpcError> {
    let nx = check_square("A", a)?;
    if b.nrows() != nx {
        return Err(MpcError::DimensionMismatch {
            what: "B",
            expected: (nx, b.ncols()),
            got: shape(b),
        });
    }
    let nu = b.ncols();
    if nu == 0 {
        return Err(MpcError::EmptyDimension { what: "B" });
    }
    check_finite_m("A", a)?;
    check_finite_m("B", b)?;
    Ok((nx, nu))
}

/// Checks that all stages share (nx, nu) and are finite; returns (nx, nu).
pub(crate) fn check_stages(stages: &[Stage]) -> Result<(usize, usize), MpcError> {
    let first = stages.first().ok_or(MpcError::EmptyStages)?;
    let (nx, nu) = check_model(&first.a, &first.b)?;
    check_stages_as(stages, nx, nu)?;
    Ok((nx, nu))
}

/// A new window for a problem of horizon `horizon` and sizes `(nx, nu)`: `horizon` stages,
/// each `(nx, nu)` and finite.
pub(crate) fn check_window(
    stages: &[Stage],
    horizon: usize,
    nx: usize,
    nu: usize,
) -> Result<(), MpcError> {
    if stages.len() != horizon {
        return Err(MpcError::DimensionMismatch {
            what: "stages",
            expected: (horizon, nx),
            got: (stages.len(), stages.first().map_or(0, |s| s.nx())),
        });
    }
    check_stages_as(stages, nx, nu)
}

/// Checks that every stage is `(nx, nu)` and finite.
pub(crate) fn check_stages_as(stages: &[Stage], nx: usize, nu: usize) -> Result<(), MpcError> {
    for (stage, st) in stages.iter().enumerate() {
        for (what, got, expected) in [
            ("A", shape(&st.a), (nx, nx)),
            ("B", shape(&st.b), (nx, nu)),
            ("d", (st.d.len(), 1), (nx, 1)),
        ] {
            if got != expected {
                return Err(MpcError::StageDimensionMismatch {
                    stage,
                    what,
                    expected,
                    got,
                });
            }
        }
        for (what, v) in [
            ("stage A", st.a.as_slice()),
            ("stage B", st.b.as_slice()),
            ("stage d", st.d.as_slice()),
        ] {
            if !all_finite(v) {
                return Err(MpcError::NonFinite { what });
            }
        }
    }
    Ok(())
}

/// Whether every entry is finite; a branch-free fold (so that it vectorizes): the
/// per-step update checks N·(nx² + nx·nu + nx) entries.
fn all_finite(v: &[f64]) -> bool {
    v.iter().fold(true, |ok, x| ok & x.is_finite())
}

/// Stacked prediction over a horizon N: `X = A_bar x_k + B_bar U + d_bar` with
/// `X = [x_{k+1}; …; x_{k+N}]`, `U = [u_k; …; u_{k+N−1}]`.
///
/// Block `i` of `A_bar` is `Φ(k+i+1, k) = A_{k+i}⋯A_k`, block `(i, j ≤ i)` of `B_bar` is
/// `Φ(k+i+1, k+j+1) B_{k+j}` and block `i` of `d_bar` is `Σ_{j≤i} Φ(k+i+1, k+j+1) d_{k+j}`
/// (`Φ(s, s) = I`). For an LTI model these are the lesson's `𝒜 = [A; A²; …; A^N]` and the
/// lower block-Toeplitz `ℬ` with blocks `A^{i−j} B`, and `d_bar = 0`.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// (N·nx) × nx
    pub a_bar: DMatrix<f64>,
    /// (N·nx) × (N·nu), block lower triangular
    pub b_bar: DMatrix<f64>,
    /// N·nx
    pub d_bar: DVector<f64>,
}

impl Prediction {
    /// LTI prediction of `x_{k+1} = A x_k + B u_k` over `horizon` steps.
    ///
    /// Builds the first block column `[B; AB; …; A^{N−1}B]` and `A_bar` by N − 1 products
    /// each, then copies the Toeplitz blocks: O(N) block products, O(N²) block copies.
    pub fn lti(a: &DMatrix<f64>, b: &DMatrix<f64>, horizon: usize) -> Result<Self, MpcError> {
        let (nx, nu) = check_model(a, b)?;
        if horizon == 0 {
            return Err(MpcError::ZeroHorizon);
        }
        let n = horizon;
        let mut a_bar = DMatrix::zeros(n * nx, nx);
        let mut col0 = DMatrix::zeros(n * nx, nu);
        a_bar.view_mut((0, 0), (nx, nx)).copy_from(a);
        col0.view_mut((0, 0), (nx, nu)).copy_from(b);
        for i in 1..n {
            let (prev, mut cur) =
                a_bar.rows_range_pair_mut((i - 1) * nx..i * nx, i * nx..(i + 1) * nx);
            cur.gemm(1.0, a, &prev, 0.0);
            let (prev, mut cur) =
                col0.rows_range_pair_mut((i - 1) * nx..i * nx, i * nx..(i + 1) * nx);
            cur.gemm(1.0, a, &prev, 0.0);
        }
        let mut b_bar = DMatrix::zeros(n * nx, n * nu);
        for i in 0..n {
            for j in 0..=i {
                b_bar
                    .view_mut((i * nx, j * nu), (nx, nu))
                    .copy_from(&col0.view(((i - j) * nx, 0), (nx, nu)));
            }
        }
        Ok(Self {
            a_bar,
            b_bar,
            d_bar: DVector::zeros(n * nx),
        })
    }

    /// LTV prediction; `stages[i]` is the model of step `k+i → k+i+1`, so the horizon is
    /// `stages.len()`.
    ///
    /// Row block `i` is `A_{k+i}` times row block `i − 1` (plus `B_{k+i}` on the diagonal,
    /// `d_{k+i}` in `d_bar`): N block-row products, no matrix powers.
    pub fn ltv(stages: &[Stage]) -> Result<Self, MpcError> {
        let (nx, nu) = check_stages(stages)?;
        let n = stages.len();
        let mut pred = Self {
            a_bar: DMatrix::zeros(n * nx, nx),
            b_bar: DMatrix::zeros(n * nx, n * nu),
            d_bar: DVector::zeros(n * nx),
        };
        pred.fill_ltv(stages, nx, nu);
        Ok(pred)
    }

    /// Overwrites the blocks in place from validated stages of matching sizes. Only the
    /// blocks on and below the diagonal of `B_bar` are written: the others are zero from
    /// construction ([`Prediction::ltv`], [`Prediction::lti`]) and nothing writes them.
    ///
    /// Row blocks `i − 1` and `i` of `A_bar`/`B_bar` share their columns, so the product
    /// `A_{k+i} · (row block i − 1)` is written by [`dense::gemm_rows_within`] (no copy, no
    /// allocation).
    pub(crate) fn fill_ltv(&mut self, stages: &[Stage], nx: usize, nu: usize) {
        for (i, st) in stages.iter().enumerate() {
            if i == 0 {
                self.a_bar.rows_mut(0, nx).copy_from(&st.a);
                self.d_bar.rows_mut(0, nx).copy_from(&st.d);
            } else {
                let a = View::mat(&st.a);
                let (prev, cur) = ((i - 1) * nx, i * nx);
                dense::gemm_rows_within(a, &mut self.a_bar, prev, cur, 0, nx);
                dense::gemm_rows_within(a, &mut self.b_bar, prev, cur, 0, i * nu);
                let (prev, mut cur) = self
                    .d_bar
                    .rows_range_pair_mut((i - 1) * nx..i * nx, i * nx..(i + 1) * nx);
                cur.copy_from(&st.d);
                cur.gemv(1.0, &st.a, &prev, 1.0);
            }
            self.b_bar
                .view_mut((i * nx, i * nu), (nx, nu))
                .copy_from(&st.b);
        }
    }

    /// Horizon N.
    pub fn horizon(&self) -> usize {
        self.a_bar.nrows().checked_div(self.nx()).unwrap_or(0)
    }

    /// State dimension nx.
    pub fn nx(&self) -> usize {
        self.a_bar.ncols()
    }

    /// Input dimension nu.
    pub fn nu(&self) -> usize {
        self.b_bar.ncols().checked_div(self.horizon()).unwrap_or(0)
    }

    /// Predicted states `X = A_bar x + B_bar U + d_bar` (stacked `x_{k+1} … x_{k+N}`).
    pub fn predict(&self, x: &DVector<f64>, u: &DVector<f64>) -> Result<DVector<f64>, MpcError> {
        check_len("x", x, self.nx())?;
        check_len("U", u, self.b_bar.ncols())?;
        let mut out = self.d_bar.clone();
        out.gemv(1.0, &self.a_bar, x, 1.0);
        out.gemv(1.0, &self.b_bar, u, 1.0);
        Ok(out)
    }
}

/// Allocation-free dense kernels on column-major storage, shared by the prediction, the
/// condensing and the Riccati recursion.
///
/// nalgebra's `gemm` hands dynamic matrices larger than 5×5 to `matrixmultiply`, which
/// allocates its packing buffers on every call, and its `Cholesky` is unblocked. These
/// kernels never allocate. On x86-64 CPUs with AVX2 and FMA (detected at run time) the
/// product uses an 8×4 register-blocked micro-kernel and the loop-level routines are
/// compiled for AVX2; elsewhere the same routines run as portable loops.
pub(crate) mod dense {
    use nalgebra::{DMatrix, DVector};

    /// Read-only strided block: element `(i, j)` is `data[i·rs + j·cs]`.
    #[derive(Clone, Copy, Debug)]
    pub(crate) struct View<'a> {
        data: &'a [f64],
        rows: usize,
        cols: usize,
        rs: usize,
        cs: usize,
    }

    /// Mutable column-major block: element `(i, j)` is `data[i + j·ld]`.
    #[derive(Debug)]
    pub(crate) struct ViewMut<'a> {
        data: &'a mut [f64],
        rows: usize,
        cols: usize,
        ld: usize,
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
        pub(crate) fn new(data: &'a [f64], rows: usize, cols: usize, rs: usize, cs: usize) -> Self {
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

        pub(crate) fn mat(m: &'a DMatrix<f64>) -> Self {
            Self::new(m.as_slice(), m.nrows(), m.ncols(), 1, m.nrows())
        }

        pub(crate) fn vec(v: &'a DVector<f64>) -> Self {
            Self::new(v.as_slice(), v.len(), 1, 1, v.len())
        }

        /// `rows × cols` sub-block starting at `(r0, c0)`.
        pub(crate) fn block(self, r0: usize, c0: usize, rows: usize, cols: usize) -> Self {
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

        pub(crate) fn cols(&self) -> usize {
            self.cols
        }

        /// The transpose (no copy: strides swap).
        pub(crate) fn t(self) -> Self {
            Self {
                rows: self.cols,
                cols: self.rows,
                rs: self.cs,
                cs: self.rs,
                ..self
            }
        }

        fn at(&self, i: usize, j: usize) -> f64 {
            self.data[i * self.rs + j * self.cs]
        }
    }

    impl<'a> ViewMut<'a> {
        pub(crate) fn new(data: &'a mut [f64], rows: usize, cols: usize, ld: usize) -> Self {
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

        pub(crate) fn mat(m: &'a mut DMatrix<f64>) -> Self {
            let (rows, cols) = m.shape();
            Self::new(m.as_mut_slice(), rows, cols, rows)
        }

        pub(crate) fn vec(v: &'a mut DVector<f64>) -> Self {
            let n = v.len();
            Self::new(v.as_mut_slice(), n, 1, n)
        }

        /// `rows × cols` sub-block starting at `(r0, c0)`.
        pub(crate) fn block(self, r0: usize, c0: usize, rows: usize, cols: usize) -> Self {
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

    #[cfg(test)]
    thread_local! {
        static PORTABLE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    }

    /// Runs `f` on this thread with the portable code paths only (what CPUs without AVX2 run).
    #[cfg(test)]
    pub(crate) fn with_portable_kernels<T>(f: impl FnOnce() -> T) -> T {
        PORTABLE.with(|p| p.set(true));
        let out = f();
        PORTABLE.with(|p| p.set(false));
        out
    }

    #[cfg(target_arch = "x86_64")]
    fn has_avx2_fma() -> bool {
        #[cfg(test)]
        if PORTABLE.with(|p| p.get()) {
            return false;
        }
        // std caches the CPUID answer: this is two relaxed atomic loads.
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }

    /// Defines `pub(crate) fn $name` twice from one body: once compiled for AVX2 + FMA
    /// (chosen at run time when the CPU has them), once for the baseline target.
    macro_rules! multiversion {
        ($(#[$attr:meta])* fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
            $(#[$attr])*
            pub(crate) fn $name($($arg: $ty),*) $(-> $ret)? {
                #[inline(always)]
                fn imp($($arg: $ty),*) $(-> $ret)? $body
                #[cfg(target_arch = "x86_64")]
                {
                    #[target_feature(enable = "avx2,fma")]
                    unsafe fn fast($($arg: $ty),*) $(-> $ret)? {
                        imp($($arg),*)
                    }
                    if has_avx2_fma() {
                        // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                        return unsafe { fast($($arg),*) };
                    }
                }
                imp($($arg),*)
            }
        };
    }

    /// `C ← β C + α A B` (`β = 0`: `C` is not read).
    pub(crate) fn gemm(alpha: f64, a: View<'_>, b: View<'_>, beta: f64, c: ViewMut<'_>) {
        assert!(
            a.rows == c.rows && b.cols == c.cols && a.cols == b.rows,
            "gemm: dimensions mismatch"
        );
        // SAFETY: the views are in bounds (checked when built) and `c` is an exclusive
        // borrow, so it overlaps neither `a` nor `b`.
        unsafe {
            gemm_ptr(
                c.rows,
                c.cols,
                a.cols,
                alpha,
                a.data.as_ptr(),
                a.rs,
                a.cs,
                b.data.as_ptr(),
                b.rs,
                b.cs,
                beta,
                c.data.as_mut_ptr(),
                c.ld,
            );
        }
    }

    /// `M[dst .. dst + a.rows, c0 .. c0 + ncols] ← A · M[src .. src + a.cols, c0 .. c0 + ncols]`
    /// for two disjoint row ranges of the same matrix (they share columns, so no pair of
    /// slices can express this).
    pub(crate) fn gemm_rows_within(
        a: View<'_>,
        m: &mut DMatrix<f64>,
        src: usize,
        dst: usize,
        c0: usize,
        ncols: usize,
    ) {
        let (nrows, mcols) = m.shape();
        assert!(
            src + a.cols <= nrows && dst + a.rows <= nrows && c0 + ncols <= mcols,
            "gemm_rows_within: block out of bounds"
        );
        assert!(
            src + a.cols <= dst || dst + a.rows <= src,
            "gemm_rows_within: row ranges overlap"
        );
        if a.rows == 0 || ncols == 0 {
            return;
        }
        let base = m.as_mut_slice().as_mut_ptr();
        // SAFETY: both blocks lie inside `m` (checked above) and their row ranges are
        // disjoint, so the source entries read are never written; both pointers derive
        // from the same exclusive borrow of `m`, and `a` is a different matrix.
        unsafe {
            gemm_ptr(
                a.rows,
                ncols,
                a.cols,
                1.0,
                a.data.as_ptr(),
                a.rs,
                a.cs,
                base.add(src + c0 * nrows).cast_const(),
                1,
                nrows,
                0.0,
                base.add(dst + c0 * nrows),
                nrows,
            );
        }
    }

    /// `C ← β C + α A B` on raw pointers: `A` is `m × k` with strides `(ars, acs)`, `B` is
    /// `k × n` with strides `(brs, bcs)`, `C` is `m × n` column-major with leading dimension `ldc`.
    ///
    /// # Safety
    /// Every addressed entry must be valid, and `C` must not overlap `A` or `B`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) unsafe fn gemm_ptr(
        m: usize,
        n: usize,
        k: usize,
        alpha: f64,
        a: *const f64,
        ars: usize,
        acs: usize,
        b: *const f64,
        brs: usize,
        bcs: usize,
        beta: f64,
        c: *mut f64,
        ldc: usize,
    ) {
        if m == 0 || n == 0 {
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if ars == 1 && has_avx2_fma() {
            // SAFETY: AVX2 and FMA are available; the caller's contract covers the pointers.
            unsafe { avx2::gemm(m, n, k, alpha, a, acs, b, brs, bcs, beta, c, ldc) };
            return;
        }
        // SAFETY: the caller's contract.
        unsafe { gemm_generic(m, n, k, alpha, a, ars, acs, b, brs, bcs, beta, c, ldc) };
    }

    /// Portable `C ← β C + α A B` (column-axpy order).
    ///
    /// # Safety
    /// As [`gemm_ptr`].
    #[allow(clippy::too_many_arguments)]
    unsafe fn gemm_generic(
        m: usize,
        n: usize,
        k: usize,
        alpha: f64,
        a: *const f64,
        ars: usize,
        acs: usize,
        b: *const f64,
        brs: usize,
        bcs: usize,
        beta: f64,
        c: *mut f64,
        ldc: usize,
    ) {
        for j in 0..n {
            // SAFETY: the caller's contract (column j of C, row p of B, column p of A).
            unsafe {
                let cj = c.add(j * ldc);
                for i in 0..m {
                    let v = cj.add(i);
                    *v = if beta == 0.0 { 0.0 } else { beta * *v };
                }
                for p in 0..k {
                    let s = alpha * *b.add(p * brs + j * bcs);
                    let ap = a.add(p * acs);
                    for i in 0..m {
                        *cj.add(i) += *ap.add(i * ars) * s;
                    }
                }
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    mod avx2 {
        use core::arch::x86_64::*;

        /// Register tile: 8 rows (two 4-wide vectors) × 4 columns of C, all of k per tile.
        const MR: usize = 8;
        const NR: usize = 4;
        /// Depth of one pass: an 8 × 256 tile of A is 16 KiB.
        const KC: usize = 256;

        /// `C ← β C + α A B` with unit row stride in `A`.
        ///
        /// # Safety
        /// AVX2 + FMA available; pointers as in `gemm_ptr`.
        #[target_feature(enable = "avx2,fma")]
        #[allow(clippy::too_many_arguments)]
        pub(super) unsafe fn gemm(
            m: usize,
            n: usize,
            k: usize,
            alpha: f64,
            a: *const f64,
            lda: usize,
            b: *const f64,
            brs: usize,
            bcs: usize,
            beta: f64,
            c: *mut f64,
            ldc: usize,
        ) {
            // k in chunks of KC so that one A tile (8 × KC) stays in L1 while it meets every
            // column group of B; row tiles outer, column groups inner.
            let mut p0 = 0;
            loop {
                let kc = (k - p0).min(KC);
                let beta = if p0 == 0 { beta } else { 1.0 };
                let (a, b) = (a.add(p0 * lda), b.add(p0 * brs));
                let mut i = 0;
                while i < m {
                    let mr = (m - i).min(MR);
                    let mut j = 0;
                    while j < n {
                        let nr = (n - j).min(NR);
                        // SAFETY: tile (i, j) of this k chunk lies inside the caller's blocks.
                        unsafe {
                            let (ai, bj, cij) = (a.add(i), b.add(j * bcs), c.add(i + j * ldc));
                            macro_rules! go {
                                ($nr:literal) => {
                                    match mr {
                                        8 => tile::<$nr, 2, true>(
                                            mr, kc, alpha, ai, lda, bj, brs, bcs, beta, cij, ldc,
                                        ),
                                        5..=7 => tile::<$nr, 2, false>(
                                            mr, kc, alpha, ai, lda, bj, brs, bcs, beta, cij, ldc,
                                        ),
                                        4 => tile::<$nr, 1, true>(
                                            mr, kc, alpha, ai, lda, bj, brs, bcs, beta, cij, ldc,
                                        ),
                                        _ => tile::<$nr, 1, false>(
                                            mr, kc, alpha, ai, lda, bj, brs, bcs, beta, cij, ldc,
                                        ),
                                    }
                                };
                            }
                            match nr {
                                4 => go!(4),
                                3 => go!(3),
                                2 => go!(2),
                                _ => go!(1),
                            }
                        }
                        j += NR;
                    }
                    i += MR;
                }
                p0 += kc;
                if p0 >= k {
                    break;
                }
            }
        }

        /// Lane mask with the first `n` (1..=4) lanes on.
        ///
        /// # Safety
        /// AVX available (inlined into `gemm`).
        #[inline(always)]
        unsafe fn lane_mask(n: usize) -> __m256i {
            let on = |l: usize| if l < n { -1_i64 } else { 0 };
            // SAFETY: the caller runs with AVX enabled.
            unsafe { _mm256_setr_epi64x(on(0), on(1), on(2), on(3)) }
        }

        /// One `mr × NC` tile (`V` vectors of 4 rows; `FULL`: the last vector has 4 rows).
        ///
        /// # Safety
        /// As `gemm`; rows beyond `mr` are neither read (masked loads) nor written.
        #[inline(always)]
        #[allow(clippy::too_many_arguments)]
        unsafe fn tile<const NC: usize, const V: usize, const FULL: bool>(
            mr: usize,
            k: usize,
            alpha: f64,
            a: *const f64,
            lda: usize,
            b: *const f64,
            brs: usize,
            bcs: usize,
            beta: f64,
            c: *mut f64,
            ldc: usize,
        ) {
            let last = mr - 4 * (V - 1);
            // SAFETY: inlined into `gemm`, which runs with AVX2 + FMA enabled.
            let (mask, mut acc) = unsafe { (lane_mask(last), [[_mm256_setzero_pd(); V]; NC]) };
            // SAFETY: the loads address column p of the A tile (masked past `mr`) and
            // entries (p, q) of the B tile, all inside the caller's blocks.
            unsafe {
                for p in 0..k {
                    let ap = a.add(p * lda);
                    let mut av = [_mm256_setzero_pd(); V];
                    for (v, slot) in av.iter_mut().enumerate() {
                        *slot = if v + 1 < V || FULL {
                            _mm256_loadu_pd(ap.add(4 * v))
                        } else {
                            _mm256_maskload_pd(ap.add(4 * v), mask)
                        };
                    }
                    let bp = b.add(p * brs);
                    for (q, accq) in acc.iter_mut().enumerate() {
                        let bq = _mm256_broadcast_sd(&*bp.add(q * bcs));
                        for v in 0..V {
                            accq[v] = _mm256_fmadd_pd(av[v], bq, accq[v]);
                        }
                    }
                }
                let va = _mm256_set1_pd(alpha);
                let vb = _mm256_set1_pd(beta);
                for (q, accq) in acc.iter().enumerate() {
                    let cq = c.add(q * ldc);
                    for (v, accv) in accq.iter().enumerate() {
                        let lanes = if v + 1 < V || FULL { 4 } else { last };
                        let p = cq.add(4 * v);
                        let mut r = _mm256_mul_pd(va, *accv);
                        if beta != 0.0 {
                            let old = if lanes == 4 {
                                _mm256_loadu_pd(p)
                            } else {
                                _mm256_maskload_pd(p, mask)
                            };
                            r = _mm256_fmadd_pd(vb, old, r);
                        }
                        // Partial vectors by 128- and 64-bit stores: masked stores are
                        // slow on some CPUs, and a lane loop compiles to a `memcpy` call.
                        let low = _mm256_castpd256_pd128(r);
                        match lanes {
                            4 => _mm256_storeu_pd(p, r),
                            3 => {
                                _mm_storeu_pd(p, low);
                                _mm_storel_pd(p.add(2), _mm256_extractf128_pd::<1>(r));
                            }
                            2 => _mm_storeu_pd(p, low),
                            _ => _mm_storel_pd(p, low),
                        }
                    }
                }
            }
        }
    }

    /// `y ← y + α x`.
    #[inline(always)]
    fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
        for (yi, xi) in y.iter_mut().zip(x) {
            *yi += alpha * xi;
        }
    }

    /// `xᵀy` with four independent partial sums (so that it vectorizes).
    #[inline(always)]
    fn dot(x: &[f64], y: &[f64]) -> f64 {
        let n = x.len().min(y.len());
        let (x, y) = (&x[..n], &y[..n]);
        let mut acc = [0.0; 4];
        let (xc, yc) = (x.chunks_exact(4), y.chunks_exact(4));
        let (xr, yr) = (xc.remainder(), yc.remainder());
        for (xs, ys) in xc.zip(yc) {
            for l in 0..4 {
                acc[l] += xs[l] * ys[l];
            }
        }
        let mut tail = 0.0;
        for (a, b) in xr.iter().zip(yr) {
            tail += a * b;
        }
        (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
    }

    /// Block size of the blocked Cholesky (columns per panel).
    const CHOL_BLOCK: usize = 16;

    multiversion! {
        /// In-place Cholesky `M = L Lᵀ` of a square matrix: reads and overwrites the lower
        /// triangle (the strict upper triangle is left untouched). Left-looking by panels of
        /// [`CHOL_BLOCK`] columns: one product per panel brings in all previous columns, the
        /// panel itself is factored column by column.
        ///
        /// `Err(j)`: pivot `j` is not positive (or not finite): `M` is not numerically
        /// positive definite; the lower triangle is then partly overwritten.
        fn cholesky_in_place(m: &mut DMatrix<f64>) -> Result<(), usize> {
            let n = m.nrows();
            assert_eq!(m.ncols(), n, "cholesky: square matrix expected");
            let a = m.as_mut_slice();
            let mut j0 = 0;
            while j0 < n {
                let nb = CHOL_BLOCK.min(n - j0);
                let (left, right) = a.split_at_mut(j0 * n);
                if j0 > 0 {
                    // M[j0.., panel] −= L[j0.., ..j0] · L[panel, ..j0]ᵀ
                    // SAFETY: A and B address columns < j0 (`left`), C the panel (`right`);
                    // all indices are below n in both dimensions.
                    unsafe {
                        gemm_ptr(
                            n - j0,
                            nb,
                            j0,
                            -1.0,
                            left.as_ptr().add(j0),
                            1,
                            n,
                            left.as_ptr().add(j0),
                            n,
                            1,
                            1.0,
                            right.as_mut_ptr().add(j0),
                            n,
                        );
                    }
                }
                for c in 0..nb {
                    let col = j0 + c;
                    let (done, rest) = right.split_at_mut(c * n);
                    let target = &mut rest[col..n];
                    for p in 0..c {
                        let lp = &done[p * n + col..(p + 1) * n];
                        axpy(-lp[0], lp, target);
                    }
                    let d = target[0];
                    // `!(d > 0)` also rejects NaN.
                    if !(d > 0.0 && d.is_finite()) {
                        return Err(col);
                    }
                    let s = d.sqrt();
                    target[0] = s;
                    let inv = 1.0 / s;
                    for t in &mut target[1..] {
                        *t *= inv;
                    }
                }
                j0 += nb;
            }
            Ok(())
        }
    }

    /// Up to this size the triangular solves use plain scalar loops: setting up vector
    /// loops costs more than they save on a handful of entries.
    const SMALL: usize = 16;

    /// `x ← (L Lᵀ)⁻¹ x` for the lower factor `l` (n × n, n = x.len()).
    #[inline(always)]
    fn chol_solve_slice(l: &[f64], n: usize, x: &mut [f64]) {
        if n <= SMALL {
            for c in 0..n {
                let mut v = x[c];
                for p in 0..c {
                    v -= l[c + p * n] * x[p];
                }
                x[c] = v / l[c * n + c];
            }
            for c in (0..n).rev() {
                let mut v = x[c];
                for p in c + 1..n {
                    v -= l[p + c * n] * x[p];
                }
                x[c] = v / l[c * n + c];
            }
            return;
        }
        for c in 0..n {
            let v = x[c] / l[c * n + c];
            x[c] = v;
            axpy(-v, &l[c * n + c + 1..(c + 1) * n], &mut x[c + 1..n]);
        }
        for c in (0..n).rev() {
            let s = dot(&l[c * n + c + 1..(c + 1) * n], &x[c + 1..n]);
            x[c] = (x[c] - s) / l[c * n + c];
        }
    }

    multiversion! {
        /// `y ← β y + A x` for a column-major `A` (column axpys: unit stride, no packing;
        /// the per-call cost of [`gemm`] dominates at the sizes of one stage).
        fn gemv(a: &DMatrix<f64>, x: &[f64], beta: f64, y: &mut [f64]) {
            let (rows, cols) = a.shape();
            assert!(x.len() == cols && y.len() == rows, "gemv: dimensions mismatch");
            if beta == 0.0 {
                y.fill(0.0);
            } else if beta != 1.0 {
                y.iter_mut().for_each(|v| *v *= beta);
            }
            if rows == 0 {
                return;
            }
            for (col, xj) in a.as_slice().chunks_exact(rows).zip(x) {
                for (yi, aij) in y.iter_mut().zip(col) {
                    *yi += aij * xj;
                }
            }
        }
    }

    multiversion! {
        /// `y ← β y + Aᵀ x` for a column-major `A` (one dot product per column).
        fn gemv_t(a: &DMatrix<f64>, x: &[f64], beta: f64, y: &mut [f64]) {
            let (rows, cols) = a.shape();
            assert!(x.len() == rows && y.len() == cols, "gemv_t: dimensions mismatch");
            if rows == 0 {
                y.iter_mut().for_each(|v| *v *= beta);
                return;
            }
            for (col, yj) in a.as_slice().chunks_exact(rows).zip(y.iter_mut()) {
                let dot: f64 = col.iter().zip(x).map(|(a, b)| a * b).sum();
                *yj = if beta == 0.0 { dot } else { beta * *yj + dot };
            }
        }
    }

    multiversion! {
        /// `x ← (L Lᵀ)⁻¹ x` with the factor of [`cholesky_in_place`].
        fn cholesky_solve(l: &DMatrix<f64>, x: &mut [f64]) {
            let n = l.nrows();
            assert_eq!(x.len(), n, "cholesky_solve: length mismatch");
            chol_solve_slice(l.as_slice(), n, x);
        }
    }

    multiversion! {
        /// `X ← −(L Lᵀ)⁻¹ X`, column by column.
        fn cholesky_solve_neg_columns(l: &DMatrix<f64>, x: &mut DMatrix<f64>) {
            let n = l.nrows();
            assert_eq!(x.nrows(), n, "cholesky_solve: row count mismatch");
            if n == 0 {
                return;
            }
            for col in x.as_mut_slice().chunks_exact_mut(n) {
                chol_solve_slice(l.as_slice(), n, col);
                for v in col.iter_mut() {
                    *v = -*v;
                }
            }
        }
    }

    /// `out ← L⁻ᵀ` (upper triangular; its strict lower triangle is zeroed) for the lower
    /// factor `L` of [`cholesky_in_place`] (only its lower triangle is read). Column `j` of
    /// `L⁻¹` by forward substitution, stored as row `j` of `out`.
    pub(crate) fn lower_inverse_transposed(l: &DMatrix<f64>, out: &mut DMatrix<f64>) {
        let n = l.nrows();
        assert!(
            l.shape() == (n, n) && out.shape() == (n, n),
            "lower_inverse: size mismatch"
        );
        let (a, x) = (l.as_slice(), out.as_mut_slice());
        // The diagonal of L⁻¹ first: n independent divisions, so that the substitutions
        // below chain multiplications instead of divisions.
        for j in 0..n {
            x[j + j * n] = 1.0 / a[j + j * n];
        }
        for j in 0..n {
            for i in 0..j {
                x[j + i * n] = 0.0;
            }
            for i in j + 1..n {
                // (L⁻¹)[i, j] = −(Σ_{j ≤ p < i} L[i, p] (L⁻¹)[p, j]) / L[i, i]
                let mut s = 0.0;
                for p in j..i {
                    s += a[i + p * n] * x[j + p * n];
                }
                x[j + i * n] = -s * x[i + i * n];
            }
        }
    }

    multiversion! {
        /// `y ← y + Mᵀ x` for a matrix whose column block `j` (width `col_step`) is zero above
        /// row `j · row_step` (like `Q_bar B_bar`): only the lower part is visited.
        fn gemv_t_block_lower(
            m: &DMatrix<f64>,
            row_step: usize,
            col_step: usize,
            x: &[f64],
            y: &mut [f64],
        ) {
            let nrows = m.nrows();
            assert!(
                x.len() == nrows && y.len() == m.ncols() && col_step > 0,
                "gemv_t_block_lower: dimensions mismatch"
            );
            let columns = m.as_slice().chunks_exact(nrows.max(1));
            for (c, (col, yc)) in columns.zip(y.iter_mut()).enumerate() {
                let r0 = ((c / col_step) * row_step).min(nrows);
                *yc += dot(&col[r0..], &x[r0..]);
            }
        }
    }

    /// `dst ← srcᵀ`.
    pub(crate) fn transpose(src: View<'_>, dst: ViewMut<'_>) {
        assert!(
            src.rows == dst.cols && src.cols == dst.rows,
            "transpose: dimensions mismatch"
        );
        let ld = dst.ld;
        if dst.rows == 0 {
            return;
        }
        for j in 0..dst.cols {
            let col = &mut dst.data[j * ld..j * ld + dst.rows];
            if src.rs == 1 {
                // Row j of a column-major source: a strided walk without index checks.
                let row = src.data[j..].iter().step_by(src.cs.max(1));
                for (d, s) in col.iter_mut().zip(row) {
                    *d = *s;
                }
            } else {
                for (i, d) in col.iter_mut().enumerate() {
                    *d = src.at(j, i);
                }
            }
        }
    }

    /// Column panel of [`gemm_lower`]: the row tile of the AVX2 kernel, so that every panel
    /// starts on a tile boundary.
    const LOWER_PANEL: usize = 8;

    /// `C ← β C + α A B` on the lower triangle of a square `C` only (for a product known to
    /// be symmetric): column panels from their diagonal block down. Entries above the
    /// diagonal inside a diagonal block are written too; the rest of the upper triangle is
    /// left untouched (see [`mirror_lower`]).
    pub(crate) fn gemm_lower(
        alpha: f64,
        a: View<'_>,
        b: View<'_>,
        beta: f64,
        c: &mut DMatrix<f64>,
    ) {
        let n = c.nrows();
        assert!(
            c.ncols() == n && a.rows == n && b.cols == n && a.cols == b.rows,
            "gemm_lower: dimensions mismatch"
        );
        for j0 in (0..n).step_by(LOWER_PANEL) {
            let width = LOWER_PANEL.min(n - j0);
            gemm(
                alpha,
                a.block(j0, 0, n - j0, a.cols),
                b.block(0, j0, b.rows, width),
                beta,
                ViewMut::mat(c).block(j0, j0, n - j0, width),
            );
        }
    }

    /// Copies the strict lower triangle of a square matrix onto the strict upper one. Up to
    /// 32 × 32 (the Riccati recursion's `P`, in L1) column `i` above the diagonal is row `i`
    /// left of it, with unchecked indexing (half the time of the checked loop); larger ones
    /// (the condensed Hessian) go by 16 × 16 tiles, since a plain loop then misses the cache
    /// on every strided access.
    pub(crate) fn mirror_lower(m: &mut DMatrix<f64>) {
        const T: usize = 16;
        let n = m.nrows();
        assert_eq!(m.ncols(), n, "mirror_lower: square matrix expected");
        if n <= 2 * T {
            let a = m.as_mut_slice().as_mut_ptr();
            for i in 1..n {
                for j in 0..i {
                    // SAFETY: i, j < n, so both entries lie in the n × n matrix; they
                    // differ (j < i), and nothing else borrows it.
                    unsafe { *a.add(j + i * n) = *a.add(i + j * n) };
                }
            }
            return;
        }
        let a = m.as_mut_slice();
        for j0 in (0..n).step_by(T) {
            for i0 in (j0..n).step_by(T) {
                for j in j0..(j0 + T).min(n) {
                    for i in i0.max(j + 1)..(i0 + T).min(n) {
                        a[j + i * n] = a[i + j * n];
                    }
                }
            }
        }
    }

    #[cfg(test)]
    mod tests {
        use super::*;
        use rand::{RngExt, SeedableRng};
        use rand_chacha::ChaCha8Rng;

        fn random(rng: &mut ChaCha8Rng, r: usize, c: usize) -> DMatrix<f64> {
            DMatrix::from_fn(r, c, |_, _| rng.random_range(-1.0..1.0))
        }

        /// Sums of ≤ 600 products of entries ≤ 1 in magnitude (typical size ~√600): a few
        /// hundred ulps at most.
        const TOL: f64 = 1e-12;

        #[test]
        fn gemm_matches_nalgebra_for_every_tile_shape_and_stride() {
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            for &(m, n, k) in &[
                (1, 1, 1),
                (3, 2, 5),
                (4, 4, 4),
                (7, 7, 14),
                (8, 5, 3),
                (14, 14, 14),
                (17, 9, 0),
                (14, 1, 14),
                (29, 13, 40),
                // Deeper than one k chunk (KC = 256) of the AVX2 kernel.
                (9, 6, 600),
            ] {
                let a = random(&mut rng, m, k);
                let b = random(&mut rng, k, n);
                let bt = b.transpose();
                let c0 = random(&mut rng, m, n);
                for (alpha, beta) in [(1.0, 0.0), (-0.5, 1.0), (2.0, -3.0)] {
                    let expected = &a * &b * alpha + &c0 * beta;
                    let mut c = c0.clone();
                    gemm(
                        alpha,
                        View::mat(&a),
                        View::mat(&b),
                        beta,
                        ViewMut::mat(&mut c),
                    );
                    assert!((&c - &expected).amax() < TOL, "NN {m}×{n}×{k}");
                    // B given through its transpose (strided B).
                    let mut c = c0.clone();
                    gemm(
                        alpha,
                        View::mat(&a),
                        View::mat(&bt).t(),
                        beta,
                        ViewMut::mat(&mut c),
                    );
                    assert!((&c - &expected).amax() < TOL, "NT {m}×{n}×{k}");
                    // Strided A takes the portable path.
                    let at = a.transpose();
                    let mut c = c0.clone();
                    gemm(
                        alpha,
                        View::mat(&at).t(),
                        View::mat(&b),
                        beta,
                        ViewMut::mat(&mut c),
                    );
                    assert!((&c - &expected).amax() < TOL, "TN {m}×{n}×{k}");
                    // The portable kernel directly (the CPU may pick the AVX2 one above).
                    let mut c = c0.clone();
                    // SAFETY: all three are whole, distinct matrices of matching sizes.
                    unsafe {
                        gemm_generic(
                            m,
                            n,
                            k,
                            alpha,
                            a.as_ptr(),
                            1,
                            m,
                            b.as_ptr(),
                            1,
                            k,
                            beta,
                            c.as_mut_ptr(),
                            m,
                        );
                    }
                    assert!((&c - &expected).amax() < TOL, "generic {m}×{n}×{k}");
                }
            }
        }

        #[test]
        fn gemm_with_beta_zero_ignores_nan_in_c_and_writes_only_its_block() {
            let mut rng = ChaCha8Rng::seed_from_u64(4);
            let a = random(&mut rng, 6, 3);
            let b = random(&mut rng, 3, 5);
            let mut big = DMatrix::from_element(10, 9, f64::NAN);
            gemm(
                1.0,
                View::mat(&a),
                View::mat(&b),
                0.0,
                ViewMut::mat(&mut big).block(2, 3, 6, 5),
            );
            let expected = &a * &b;
            for j in 0..9 {
                for i in 0..10 {
                    let inside = (2..8).contains(&i) && (3..8).contains(&j);
                    if inside {
                        assert!((big[(i, j)] - expected[(i - 2, j - 3)]).abs() < TOL);
                    } else {
                        assert!(big[(i, j)].is_nan(), "({i}, {j}) was written");
                    }
                }
            }
        }

        #[test]
        fn gemm_rows_within_equals_the_product_of_copies() {
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let a = random(&mut rng, 5, 5);
            let mut m = random(&mut rng, 15, 11);
            let src = m.view((0, 2), (5, 7)).into_owned();
            let untouched = m.clone();
            gemm_rows_within(View::mat(&a), &mut m, 0, 10, 2, 7);
            assert!((m.view((10, 2), (5, 7)) - &a * &src).amax() < TOL);
            assert_eq!(m.rows(0, 10), untouched.rows(0, 10));
            assert_eq!(m.view((10, 0), (5, 2)), untouched.view((10, 0), (5, 2)));
            assert_eq!(m.view((10, 9), (5, 2)), untouched.view((10, 9), (5, 2)));
        }

        #[test]
        #[should_panic(expected = "overlap")]
        fn gemm_rows_within_rejects_overlapping_rows() {
            let a = DMatrix::identity(4, 4);
            let mut m = DMatrix::zeros(6, 2);
            gemm_rows_within(View::mat(&a), &mut m, 0, 2, 0, 2);
        }

        #[test]
        fn cholesky_matches_nalgebra_and_solves() {
            let mut rng = ChaCha8Rng::seed_from_u64(6);
            for n in [1, 2, 7, 15, 16, 17, 40, 140, 300] {
                let c = random(&mut rng, n, n);
                let h = &c * c.transpose() + DMatrix::identity(n, n) * 0.5;
                let mut l = h.clone();
                cholesky_in_place(&mut l).expect("positive definite");
                let reference = nalgebra::Cholesky::new(h.clone()).expect("positive definite");
                let l_ref = reference.l();
                let scale = l_ref.amax();
                for j in 0..n {
                    for i in j..n {
                        assert!(
                            (l[(i, j)] - l_ref[(i, j)]).abs() <= 1e-12 * scale,
                            "n = {n}, L[{i},{j}]"
                        );
                    }
                }
                let b = random(&mut rng, n, 1);
                let mut x = b.clone();
                cholesky_solve(&l, x.as_mut_slice());
                // ‖H x − b‖ ≤ cond(H)·eps·‖b‖; cond ≤ ~1e4 for these matrices.
                assert!((&h * &x - &b).amax() < 1e-10, "n = {n}");
                let mut xs = DMatrix::from_columns(&[b.column(0), b.column(0)]);
                cholesky_solve_neg_columns(&l, &mut xs);
                assert!((xs.column(1) + &x).amax() < 1e-14);
                // L⁻ᵀ Lᵀ = I (substitution error ~ cond(L)·eps, cond(L) ≤ ~1e2 here).
                let mut l_inv_t = DMatrix::from_element(n, n, f64::NAN);
                lower_inverse_transposed(&l, &mut l_inv_t);
                let ll = l.lower_triangle();
                assert!(
                    (&l_inv_t * ll.transpose() - DMatrix::identity(n, n)).amax() < 1e-12,
                    "n = {n}"
                );
                assert_eq!(l_inv_t, l_inv_t.upper_triangle(), "n = {n}");
            }
        }

        #[test]
        fn portable_paths_match_the_fast_ones() {
            let mut rng = ChaCha8Rng::seed_from_u64(9);
            let n = 45;
            let c = random(&mut rng, n, n);
            let h = &c * c.transpose() + DMatrix::identity(n, n);
            let (a, b) = (random(&mut rng, 14, 30), random(&mut rng, 30, 9));
            let run = || {
                let mut l = h.clone();
                cholesky_in_place(&mut l).expect("positive definite");
                let mut x = DVector::from_fn(n, |i, _| (i as f64).sin());
                cholesky_solve(&l, x.as_mut_slice());
                let mut xr = DMatrix::from_fn(n, 4, |i, j| ((i + j) as f64).cos());
                cholesky_solve_neg_columns(&l, &mut xr);
                let mut prod = DMatrix::zeros(14, 9);
                gemm(
                    1.0,
                    View::mat(&a),
                    View::mat(&b),
                    0.0,
                    ViewMut::mat(&mut prod),
                );
                (l, x, xr, prod)
            };
            #[cfg(target_arch = "x86_64")]
            assert!(
                !with_portable_kernels(has_avx2_fma),
                "the switch takes effect"
            );
            #[cfg(target_arch = "x86_64")]
            if !has_avx2_fma() {
                eprintln!("this CPU lacks AVX2/FMA: both runs take the portable path");
            }
            let fast = run();
            let portable = with_portable_kernels(run);
            // FMA vs separate multiply-add: roundoff differences only (measured 3.3e-15,
            // 1.4e-15, 1.4e-15, 1.3e-15 on entries up to 6.7, 0.77, 0.83, 5.8).
            assert!((&fast.0 - &portable.0).amax() < 1e-14);
            assert!((&fast.1 - &portable.1).amax() < 4.2e-15);
            assert!((&fast.2 - &portable.2).amax() < 4.3e-15);
            assert!((&fast.3 - &portable.3).amax() < 4e-15);
        }

        #[test]
        fn cholesky_reports_the_first_bad_pivot() {
            let mut m =
                DMatrix::from_row_slice(3, 3, &[4.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
            assert_eq!(cholesky_in_place(&mut m), Err(1));
            let mut m = DMatrix::from_row_slice(2, 2, &[f64::NAN, 0.0, 0.0, 1.0]);
            assert_eq!(cholesky_in_place(&mut m), Err(0));
        }

        #[test]
        fn block_lower_gemv_t_skips_only_zero_blocks() {
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            let (nx, nu, n) = (3, 2, 4);
            let mut m = random(&mut rng, n * nx, n * nu);
            for j in 0..n {
                m.view_mut((0, j * nu), (j * nx, nu)).fill(0.0);
            }
            let x = random(&mut rng, n * nx, 1);
            let mut y = random(&mut rng, n * nu, 1);
            let expected = m.transpose() * &x + &y;
            gemv_t_block_lower(&m, nx, nu, x.as_slice(), y.as_mut_slice());
            assert!((y - expected).amax() < TOL);
        }

        #[test]
        fn transpose_and_mirror() {
            let mut rng = ChaCha8Rng::seed_from_u64(8);
            let a = random(&mut rng, 3, 5);
            let mut t = DMatrix::zeros(5, 3);
            transpose(View::mat(&a), ViewMut::mat(&mut t));
            assert_eq!(t, a.transpose());
            // Both paths: up to 32 (unchecked columns) and past it (tiles).
            for n in [1, 4, 14, 32, 33, 50] {
                let s0 = random(&mut rng, n, n);
                let mut s = s0.clone();
                mirror_lower(&mut s);
                assert_eq!(s, s.transpose(), "n = {n}");
                assert_eq!(s.lower_triangle(), s0.lower_triangle(), "n = {n}");
            }
        }

        #[test]
        fn gemm_lower_writes_the_lower_triangle_of_the_product_and_no_more() {
            let mut rng = ChaCha8Rng::seed_from_u64(9);
            for &(n, k) in &[(1, 1), (7, 3), (8, 14), (14, 14), (14, 7), (17, 5)] {
                let (a, b) = (random(&mut rng, n, k), random(&mut rng, k, n));
                let c0 = random(&mut rng, n, n);
                let mut c = c0.clone();
                gemm_lower(-0.5, View::mat(&a), View::mat(&b), 2.0, &mut c);
                // The full product by the same kernel sums each entry in the same order, so
                // the lower triangle must match it exactly (the kernel itself is checked
                // against nalgebra in `gemm_matches_nalgebra_for_every_tile_shape_and_stride`).
                let mut want = c0.clone();
                gemm(
                    -0.5,
                    View::mat(&a),
                    View::mat(&b),
                    2.0,
                    ViewMut::mat(&mut want),
                );
                for j in 0..n {
                    for i in 0..n {
                        let panel = j / LOWER_PANEL * LOWER_PANEL;
                        if i >= j {
                            assert_eq!(c[(i, j)], want[(i, j)], "n={n} ({i},{j})");
                        } else if i < panel {
                            // Above the diagonal block of its panel: untouched.
                            assert_eq!(c[(i, j)], c0[(i, j)], "n={n} ({i},{j})");
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The lesson's 1-DOF joint (Ts = 0.02, I = 1), written out by hand.
    fn lesson_ab() -> (DMatrix<f64>, DMatrix<f64>) {
        let ts = 0.02;
        let inertia = 1.0;
        let a = DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.5 * ts * ts / inertia, ts / inertia]);
        (a, b)
    }

    fn matrix_power(a: &DMatrix<f64>, p: usize) -> DMatrix<f64> {
        let mut out = DMatrix::identity(a.nrows(), a.ncols());
        for _ in 0..p {
            out = &out * a;
        }
        out
    }

    fn random_matrix(rng: &mut ChaCha8Rng, r: usize, c: usize, scale: f64) -> DMatrix<f64> {
        DMatrix::from_fn(r, c, |_, _| scale * rng.random_range(-1.0..1.0))
    }

    #[test]
    fn lti_matches_the_lessons_matrix_power_listing() {
        let (a, b) = lesson_ab();
        let (n, nx, nu) = (20, 2, 1);
        let pred = Prediction::lti(&a, &b, n).expect("valid model");
        // The lesson's listing: A_bar block i = A^{i+1}, B_bar block (i, j) = A^{i−j} B.
        let mut a_ref = DMatrix::zeros(n * nx, nx);
        let mut b_ref = DMatrix::zeros(n * nx, n * nu);
        for i in 0..n {
            a_ref
                .view_mut((i * nx, 0), (nx, nx))
                .copy_from(&matrix_power(&a, i + 1));
            for j in 0..=i {
                b_ref
                    .view_mut((i * nx, j * nu), (nx, nu))
                    .copy_from(&(matrix_power(&a, i - j) * &b));
            }
        }
        // Both build the same products in a different order: roundoff only (measured 0 on
        // A_bar, entries up to 1, and 2.6e-18 on B_bar, entries up to 0.02).
        assert!((&pred.a_bar - &a_ref).amax() <= 4.0 * f64::EPSILON);
        assert!((&pred.b_bar - &b_ref).amax() < 8e-18);
        assert_eq!(pred.d_bar, DVector::zeros(n * nx));
        assert_eq!((pred.horizon(), pred.nx(), pred.nu()), (n, nx, nu));
    }

    #[test]
    fn scalar_closed_form_problem_1() {
        let (a, b, n) = (0.93_f64, 0.37_f64, 12);
        let pred = Prediction::lti(
            &DMatrix::from_element(1, 1, a),
            &DMatrix::from_element(1, 1, b),
            n,
        )
        .expect("valid model");
        for i in 0..n {
            let expected = a.powi(i as i32 + 1);
            // Measured ≤ 5.3e-16 relative.
            assert!((pred.a_bar[(i, 0)] - expected).abs() <= 1.6e-15 * expected.abs());
            for j in 0..n {
                let expected = if j <= i {
                    a.powi((i - j) as i32) * b
                } else {
                    0.0
                };
                // Products of ≤ 12 factors: a few ulps of relative error (measured
                // ≤ 3.1e-16).
                assert!(
                    (pred.b_bar[(i, j)] - expected).abs() <= 1e-15 * expected.abs(),
                    "B_bar[{i},{j}] = {} vs {expected}",
                    pred.b_bar[(i, j)]
                );
            }
        }
    }

    #[test]
    fn ltv_with_equal_stages_equals_lti() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (nx, nu, n) = (4, 2, 15);
        let a = random_matrix(&mut rng, nx, nx, 0.6);
        let b = random_matrix(&mut rng, nx, nu, 1.0);
        let lti = Prediction::lti(&a, &b, n).expect("valid");
        let stage = Stage::linear(a, b).expect("valid");
        let ltv = Prediction::ltv(&vec![stage; n]).expect("valid");
        let scale = lti.b_bar.amax().max(lti.a_bar.amax());
        // Measured 5.8e-17 relative (both).
        assert!((&lti.a_bar - &ltv.a_bar).amax() <= 1.8e-16 * scale);
        assert!((&lti.b_bar - &ltv.b_bar).amax() <= 1.8e-16 * scale);
        assert_eq!(ltv.d_bar, DVector::zeros(n * nx));
    }

    #[test]
    fn ltv_matches_forward_simulation_with_affine_terms() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (nx, nu, n) = (5, 3, 9);
        let stages: Vec<Stage> = (0..n)
            .map(|_| {
                Stage::new(
                    random_matrix(&mut rng, nx, nx, 0.7),
                    random_matrix(&mut rng, nx, nu, 1.0),
                    DVector::from_fn(nx, |_, _| rng.random_range(-1.0..1.0)),
                )
                .expect("valid")
            })
            .collect();
        let pred = Prediction::ltv(&stages).expect("valid");
        let x0 = DVector::from_fn(nx, |_, _| rng.random_range(-1.0..1.0));
        let u = DVector::from_fn(n * nu, |_, _| rng.random_range(-1.0..1.0));
        let stacked = pred.predict(&x0, &u).expect("sizes agree");
        let mut x = x0.clone();
        for (i, st) in stages.iter().enumerate() {
            x = &st.a * &x + &st.b * u.rows(i * nu, nu) + &st.d;
            let err = (&x - stacked.rows(i * nx, nx)).amax();
            // Measured ≤ 2.4e-16.
            assert!(err < 7e-16 * (1.0 + x.amax()), "step {i}: error {err}");
        }
        // Same check with x0 = 0, U = 0 isolates d_bar.
        let zero = pred
            .predict(&DVector::zeros(nx), &DVector::zeros(n * nu))
            .expect("sizes agree");
        assert_eq!(zero, pred.d_bar);
        assert!(pred.d_bar.amax() > 0.1);
    }

    #[test]
    fn bad_inputs_are_reported() {
        let (a, b) = lesson_ab();
        assert_eq!(
            Prediction::lti(&a, &b, 0).unwrap_err(),
            MpcError::ZeroHorizon
        );
        assert!(matches!(
            Prediction::lti(&DMatrix::zeros(2, 3), &b, 5).unwrap_err(),
            MpcError::DimensionMismatch { what: "A", .. }
        ));
        assert_eq!(
            Prediction::lti(&a, &DMatrix::zeros(3, 1), 5).unwrap_err(),
            MpcError::DimensionMismatch {
                what: "B",
                expected: (2, 1),
                got: (3, 1)
            }
        );
        assert_eq!(
            Prediction::lti(&a, &DMatrix::zeros(2, 0), 5).unwrap_err(),
            MpcError::EmptyDimension { what: "B" }
        );
        let mut a_nan = a.clone();
        a_nan[(0, 1)] = f64::NAN;
        assert_eq!(
            Prediction::lti(&a_nan, &b, 5).unwrap_err(),
            MpcError::NonFinite { what: "A" }
        );
        assert_eq!(Prediction::ltv(&[]).unwrap_err(), MpcError::EmptyStages);
        let good = Stage::linear(a.clone(), b.clone()).expect("valid");
        let mut bad = good.clone();
        bad.b = DMatrix::zeros(2, 2);
        assert_eq!(
            Prediction::ltv(&[good.clone(), bad]).unwrap_err(),
            MpcError::StageDimensionMismatch {
                stage: 1,
                what: "B",
                expected: (2, 1),
                got: (2, 2)
            }
        );
        let mut bad = good.clone();
        bad.d = DVector::from_vec(vec![0.0, f64::INFINITY]);
        assert_eq!(
            Prediction::ltv(&[good.clone(), bad]).unwrap_err(),
            MpcError::NonFinite { what: "stage d" }
        );
        assert!(matches!(
            Stage::new(a, b, DVector::zeros(3)).unwrap_err(),
            MpcError::DimensionMismatch { what: "d", .. }
        ));
    }
}
