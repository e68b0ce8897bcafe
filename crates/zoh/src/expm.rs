//! Scaling and squaring with Padé approximants (Al-Mohy & Higham 2009, as in SciPy's `expm`).

use crate::{check_dimension, ZohError};
use nalgebra::storage::{IsContiguous, RawStorage};
use nalgebra::{DMatrix, Dim, Matrix};
use recede_linalg::{lu_solve_rows, matmul_rows, matvec_rows, matvec_t_rows, norm1, rhs_stride};

/// θ_m: largest η for which the degree-m Padé approximant has backward error ≤ 2⁻⁵³
/// (Higham 2005, Table 2.3; θ₁₃ lowered to 4.25 as SciPy does). Digits as published.
#[allow(clippy::excessive_precision)]
pub(crate) const THETA: [f64; 5] = [
    1.495585217958292e-2,
    2.539398330063230e-1,
    9.504178996162932e-1,
    2.097847961257068,
    4.25,
];

/// u / |c_{2m+1}| for m = 3, 5, 7, 9, 13 (u = 2⁻⁵³, c the leading coefficient of the
/// Padé error series); these feed ℓ_m, the count of extra squarings that keeps the
/// backward-error bound honest for strongly non-normal matrices. Digits as in SciPy.
#[allow(clippy::excessive_precision)]
pub(crate) const ELL_COEFF: [f64; 5] = [
    1.1191048088221578e-11,
    1.1167770708198077e-06,
    4.9826124310493469e-01,
    6.5662862500000000e+05,
    1.2573361865339437e+19,
];

/// Above this `max(‖M‖₁, ‖M‖∞)` the powers (|M|ᵀ)^27·1 used for the degree choice could
/// overflow, and a finite e^M would need > 48 squarings; such input is reported as
/// [`ZohError::Overflow`] instead (for ZOH it means ‖Ac‖·Ts ≳ 10¹⁵).
pub(crate) const MAX_NORM: f64 = 1.125_899_906_842_624e15; // 2^50

/// More squarings than this means the input is far outside what ZOH of a physical model
/// produces (s ≤ 49 from `MAX_NORM`; ℓ₁₃ adds a few for non-normal input).
const MAX_SQUARINGS: i32 = 64;

/// Padé numerator coefficients b_0..b_{m-1} (b_m = 1).
const B3: [f64; 3] = [120.0, 60.0, 12.0];
const B5: [f64; 5] = [30240.0, 15120.0, 3360.0, 420.0, 30.0];
const B7: [f64; 7] = [
    17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0,
];
const B9: [f64; 9] = [
    17643225600.0,
    8821612800.0,
    2075673600.0,
    302702400.0,
    30270240.0,
    2162160.0,
    110880.0,
    3960.0,
    90.0,
];
const B13: [f64; 13] = [
    64764752532480000.0,
    32382376266240000.0,
    7771770303897600.0,
    1187353796428800.0,
    129060195264000.0,
    10559470521600.0,
    670442572800.0,
    33522128640.0,
    1323241920.0,
    40840800.0,
    960960.0,
    16380.0,
    182.0,
];

/// Allocation-free workspace for `e^M` with `M` of a fixed size `n×n`.
///
/// `new` allocates every buffer; [`Expm::expm_into`] reuses them.
#[derive(Debug, Clone)]
pub struct Expm {
    n: usize,
    /// Input M (scaled by 2⁻ˢ in place), then kept as the odd-part factor.
    pub(crate) m: Vec<f64>,
    m2: Vec<f64>,
    m4: Vec<f64>,
    m6: Vec<f64>,
    m8: Vec<f64>,
    /// Odd part U; after the solve and squarings it holds e^M.
    pub(crate) u: Vec<f64>,
    /// Even part V, then the LU factors of V − U.
    v: Vec<f64>,
    /// Scratch (M¹⁰, the inner factor of U for m = 13, the squaring target).
    t: Vec<f64>,
    abs_m: Vec<f64>,
    /// The right-hand sides of the Padé solve as rows.
    rows: Vec<f64>,
    w0: Vec<f64>,
    w1: Vec<f64>,
    /// (Padé degree, squarings) of the last call; degree 0 = diagonal shortcut.
    pub(crate) last: (usize, i32),
    /// Rows `top..` of the input are zero (`M = [[F, G], [0, 0]]`, the ZOH matrix): the
    /// products and the solve then work on the first `top` rows only (`top = n`: none).
    top: usize,
}

impl Expm {
    /// Allocates a workspace for `n×n` matrices.
    ///
    /// Errors: [`ZohError::TooLarge`] when `n > MAX_DIMENSION`.
    pub fn new(n: usize) -> Result<Self, ZohError> {
        // n ≤ MAX_DIMENSION: n·n and n·rhs_stride(n) cannot overflow.
        let n = check_dimension("n", n)?;
        let sq = || vec![0.0; n * n];
        Ok(Self {
            n,
            m: sq(),
            m2: sq(),
            m4: sq(),
            m6: sq(),
            m8: sq(),
            u: sq(),
            v: sq(),
            t: sq(),
            abs_m: sq(),
            rows: vec![0.0; n * rhs_stride(n)],
            w0: vec![0.0; n],
            w1: vec![0.0; n],
            last: (0, 0),
            top: n,
        })
    }

    /// A workspace for `n×n` inputs whose rows `top..` are zero, `M = [[F, G], [0, 0]]`
    /// with `F` `top×top`. Every power of `M` has the same zero rows and `V − U` is block
    /// upper triangular with `b₀I` in its corner, so the products need `top·n²` instead of
    /// `n³` multiply-adds and the Padé solve an LU of `top×top`. The terms left out are
    /// products with those zero rows: the result is that of [`Self::new`], bit for bit.
    pub(crate) fn with_zero_rows(n: usize, top: usize) -> Result<Self, ZohError> {
        Ok(Self {
            top: top.min(n),
            ..Self::new(n)?
        })
    }

    /// `c = a·b` for `a`, `b` with zero rows `top..` (so has `c`).
    fn power_product(n: usize, top: usize, a: &[f64], b: &[f64], c: &mut [f64]) {
        matmul_rows(n, top, a, b, c, false);
        if top < n {
            for col in c.chunks_exact_mut(n) {
                col[top..].fill(0.0);
            }
        }
    }

    /// `c = a·b` for `a` with zero rows `top..` and `b` whose rows `top..` are `β[0 I]`
    /// (a polynomial in `M` with the constant term `βI`): the rows `top..` of `c` are zero.
    fn power_product_identity(
        n: usize,
        top: usize,
        a: &[f64],
        b: &[f64],
        beta: f64,
        c: &mut [f64],
    ) {
        matmul_rows(n, top, a, b, c, false);
        for j in top..n {
            for i in 0..top {
                c[j * n + i] += beta * a[j * n + i];
            }
        }
        if top < n {
            for col in c.chunks_exact_mut(n) {
                col[top..].fill(0.0);
            }
        }
    }

    /// The size `n` this workspace was built for.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Writes `e^m` into `out` without allocating.
    ///
    /// Errors: `m` or `out` not `n×n` ([`ZohError::DimensionMismatch`]), a non-finite
    /// entry in `m` ([`ZohError::NonFinite`]), an exponential that is not finite
    /// ([`ZohError::Overflow`]).
    pub fn expm_into(&mut self, m: &DMatrix<f64>, out: &mut DMatrix<f64>) -> Result<(), ZohError> {
        let n = self.n;
        check_shape("m", m, (n, n))?;
        check_shape("out", out, (n, n))?;
        check_finite("m", m)?;
        self.m.copy_from_slice(m.as_slice());
        self.compute()?;
        out.as_mut_slice().copy_from_slice(&self.u);
        Ok(())
    }

    /// e^M for M in `self.m` (finite, checked by the caller); the result is left in `self.u`.
    pub(crate) fn compute(&mut self) -> Result<(), ZohError> {
        let n = self.n;
        if n == 0 {
            return Ok(());
        }
        let norm_1 = norm1(n, &self.m);
        for (a, x) in self.abs_m.iter_mut().zip(&self.m) {
            *a = x.abs();
        }
        self.w0.fill(1.0);
        let overflow = ZohError::Overflow { norm_ts: norm_1 };
        if norm_1 > MAX_NORM {
            return Err(overflow);
        }
        // ‖M‖∞ ≤ n·‖M‖₁: the row sums are needed for the size guard only when that is large.
        if n as f64 * norm_1 > MAX_NORM {
            matvec_rows(n, self.top, &self.abs_m, &self.w0, &mut self.w1);
            if self.w1.iter().copied().fold(0.0, f64::max) > MAX_NORM {
                return Err(overflow);
            }
        }
        // ℓ_m uses 1-norms (Al-Mohy & Higham 2009; SciPy's C code runs `dgemv("N")` on its
        // row-major |A|, i.e. |A|ᵀ·w): w1 = (|M|ᵀ)^p·1, whose largest entry is ‖|M|^p‖₁.
        matvec_t_rows(n, self.top, &self.abs_m, &self.w0, &mut self.w1);
        let mut norm_a = self.w1.iter().copied().fold(0.0, f64::max);

        if self.is_diagonal() {
            // Exact: e^diag(λ) = diag(e^λ).
            self.last = (0, 0);
            self.u.fill(0.0);
            for i in 0..n {
                self.u[i * n + i] = self.m[i * n + i].exp();
            }
            return self.finish(overflow);
        }

        let tri = self.triangle();
        let top = self.top;
        Self::power_product(n, top, &self.m, &self.m, &mut self.m2);
        // η₁ = max(‖M⁴‖^¼, ‖M⁶‖^⅙) as in SciPy, but M⁴ and M⁶ are formed only when the
        // choice needs them: ‖M⁴‖ ≤ ‖M²‖² and ‖M⁶‖ ≤ ‖M⁴‖‖M²‖ bound η₁ from above, and a
        // bound below θ_m already makes SciPy's choice (same m and s, so the same result). For ZOH
        // at a 1 kHz sample time that choice is m = 3, which needs M² only.
        let n2 = norm1(n, &self.m2);
        // The bounds hold for exact products and norms; the computed ones may exceed them by
        // the rounding of an n-term sum in each (≤ ~n·u relative): a bound counts only
        // below θ by more than that.
        let margin = 1.0 + 16.0 * (n as f64 + 2.0) * f64::EPSILON;
        // w1 = (|M|ᵀ)^p·1 with p = 1 so far; `spin` raises p.
        self.spin(6); // p = 7
        let ell3 = ell(&self.w1, norm_a, ELL_COEFF[0], 6.0);
        if ell3 == 0 && n2.sqrt() * margin < THETA[0] {
            self.pade_low(3);
            return self.solve_and_square(0, None, overflow);
        }
        Self::power_product(n, top, &self.m2, &self.m2, &mut self.m4);
        let n4 = norm1(n, &self.m4);
        let d4 = n4.powf(0.25);
        let eta1_bound = d4.max((n4 * n2).powf(1.0 / 6.0)) * margin;
        let mut d6 = None;
        if ell3 == 0 && self.eta1_below(THETA[0], d4, eta1_bound, &mut d6) {
            self.pade_low(3);
            return self.solve_and_square(0, None, overflow);
        }
        self.spin(4); // p = 11
        if ell(&self.w1, norm_a, ELL_COEFF[1], 10.0) == 0
            && self.eta1_below(THETA[1], d4, eta1_bound, &mut d6)
        {
            self.pade_low(5);
            return self.solve_and_square(0, None, overflow);
        }
        let d6 = d6.unwrap_or_else(|| self.form_m6());
        Self::power_product(n, top, &self.m4, &self.m4, &mut self.m8);
        let d8 = norm1(n, &self.m8).powf(0.125);
        let eta2 = d6.max(d8);
        self.spin(4); // p = 15
        if eta2 < THETA[2] && ell(&self.w1, norm_a, ELL_COEFF[2], 14.0) == 0 {
            self.pade_low(7);
            return self.solve_and_square(0, None, overflow);
        }
        self.spin(4); // p = 19
        if eta2 < THETA[3] && ell(&self.w1, norm_a, ELL_COEFF[3], 18.0) == 0 {
            self.pade_low(9);
            return self.solve_and_square(0, None, overflow);
        }

        // Degree 13 with scaling.
        Self::power_product(n, top, &self.m4, &self.m6, &mut self.t);
        let d10 = norm1(n, &self.t).powf(0.1);
        let eta3 = d8.max(d10);
        let eta4 = eta2.min(eta3);
        let mut s = ceil_nonneg((eta4 / THETA[4]).log2());
        if s != 0 {
            let f = exp2i(-s);
            self.abs_m.iter_mut().for_each(|x| *x *= f);
            let f19 = exp2i(-19 * s);
            self.w1.iter_mut().for_each(|x| *x *= f19);
            norm_a *= f;
        }
        self.spin(8); // p = 27, of 2⁻ˢ|M|
        s += ell(&self.w1, norm_a, ELL_COEFF[4], 26.0);
        if s > MAX_SQUARINGS {
            return Err(overflow);
        }
        if s != 0 {
            let scale = |v: &mut [f64], k: i32| {
                let f = exp2i(-k * s);
                v.iter_mut().for_each(|x| *x *= f);
            };
            scale(&mut self.m, 1);
            scale(&mut self.m2, 2);
            scale(&mut self.m4, 4);
            scale(&mut self.m6, 6);
        }
        self.last = (13, s);
        self.pade13();
        self.solve_and_square(s, tri, overflow)
    }

    /// Whether `η₁ = max(d₄, d₆) < θ`, given `d₄` and an upper bound of `η₁`; forms M⁶ (and
    /// stores `d₆`) only when neither settles it.
    fn eta1_below(&mut self, theta: f64, d4: f64, bound: f64, d6: &mut Option<f64>) -> bool {
        if d4 >= theta {
            return false;
        }
        if bound < theta {
            return true;
        }
        let d6 = *d6.get_or_insert_with(|| self.form_m6());
        d4.max(d6) < theta
    }

    /// M⁶ = M⁴·M² into `m6`; returns `d₆ = ‖M⁶‖₁^⅙`.
    fn form_m6(&mut self) -> f64 {
        Self::power_product(self.n, self.top, &self.m4, &self.m2, &mut self.m6);
        norm1(self.n, &self.m6).powf(1.0 / 6.0)
    }

    fn is_diagonal(&self) -> bool {
        let n = self.n;
        self.m
            .chunks_exact(n)
            .enumerate()
            .all(|(j, col)| col.iter().enumerate().all(|(i, x)| i == j || *x == 0.0))
    }

    /// `k` more products `w ← |M|ᵀ·w` (`|M|` has the zero rows of `M`).
    fn spin(&mut self, k: usize) {
        for _ in 0..k / 2 {
            matvec_t_rows(self.n, self.top, &self.abs_m, &self.w1, &mut self.w0);
            matvec_t_rows(self.n, self.top, &self.abs_m, &self.w0, &mut self.w1);
        }
    }

    /// U, V of degree 3, 5, 7 or 9: U = M·(M^m + Σ b_{odd} M^{2j}), V = Σ b_{even} M^{2j}.
    fn pade_low(&mut self, deg: usize) {
        let n = self.n;
        self.last = (deg, 0);
        let b: &[f64] = match deg {
            3 => &B3,
            5 => &B5,
            7 => &B7,
            _ => &B9,
        };
        // Even powers M², M⁴, ... available up to M^{deg−1}. One pass per power over whole
        // slices; each entry sums in the order odd = M^{deg−1} + Σ_{j=np−2…0} b_{2j+3} M^{2j+2},
        // even = Σ_{j=np−1…0} b_{2j+2} M^{2j+2}.
        let pows: [&[f64]; 4] = [&self.m2, &self.m4, &self.m6, &self.m8];
        let np = deg / 2; // number of even powers used, the last has coefficient b_deg = 1
        let t = &mut self.t;
        let v = &mut self.v;
        t.copy_from_slice(pows[np - 1]);
        v.fill(0.0);
        for j in (0..np).rev() {
            let p = pows[j];
            if j + 1 < np {
                let bo = b[2 * j + 3];
                t.iter_mut().zip(p).for_each(|(x, y)| *x += bo * y);
            }
            let be = b[2 * j + 2];
            v.iter_mut().zip(p).for_each(|(x, y)| *x += be * y);
        }
        for i in 0..n {
            t[i * n + i] += b[1];
            v[i * n + i] += b[0];
        }
        Self::power_product_identity(n, self.top, &self.m, &self.t, b[1], &mut self.u);
    }

    /// U = M·(M⁶·(M⁶ + b₁₁M⁴ + b₉M²) + b₇M⁶ + b₅M⁴ + b₃M² + b₁I),
    /// V = M⁶·(b₁₂M⁶ + b₁₀M⁴ + b₈M²) + b₆M⁶ + b₄M⁴ + b₂M² + b₀I.
    fn pade13(&mut self) {
        let n = self.n;
        let b = &B13;
        for idx in 0..n * n {
            let (p2, p4, p6) = (self.m2[idx], self.m4[idx], self.m6[idx]);
            self.t[idx] = p6 + b[11] * p4 + b[9] * p2;
            self.m8[idx] = b[12] * p6 + b[10] * p4 + b[8] * p2;
            self.u[idx] = b[7] * p6 + b[5] * p4 + b[3] * p2;
            self.v[idx] = b[6] * p6 + b[4] * p4 + b[2] * p2;
        }
        for i in 0..n {
            self.u[i * n + i] += b[1];
            self.v[i * n + i] += b[0];
        }
        // m8 and t have no constant term: their rows top.. are zero.
        matmul_rows(n, self.top, &self.m6, &self.m8, &mut self.v, true);
        // u = M⁶·t + u, then U = M·u (into t).
        matmul_rows(n, self.top, &self.m6, &self.t, &mut self.u, true);
        Self::power_product_identity(n, self.top, &self.m, &self.u, b[1], &mut self.t);
        std::mem::swap(&mut self.u, &mut self.t);
    }

    /// r_m = (V − U)⁻¹(V + U) = I + 2 (V − U)⁻¹ U, then s squarings.
    fn solve_and_square(
        &mut self,
        s: i32,
        tri: Option<Triangle>,
        overflow: ZohError,
    ) -> Result<(), ZohError> {
        let n = self.n;
        for (v, u) in self.v.iter_mut().zip(&self.u) {
            *v -= u;
        }
        // U's rows top.. are zero, V − U = [[X, Y], [0, b₀I]].
        if lu_solve_rows(n, self.top, &mut self.v, &mut self.u, &mut self.rows).is_err() {
            return Err(overflow);
        }
        self.u.iter_mut().for_each(|x| *x *= 2.0);
        for i in 0..n {
            self.u[i * n + i] += 1.0;
        }
        if let Some(tri) = tri {
            self.fix_triangle(tri, 1.0);
        }
        for i in (0..s).rev() {
            // e^{2⁻ⁱM} = [[Φ, Γ], [0, I]]: its square keeps the rows [0 I].
            Self::power_product_identity(n, self.top, &self.u, &self.u, 1.0, &mut self.t);
            for j in self.top..n {
                self.t[j * n + j] = 1.0;
            }
            std::mem::swap(&mut self.u, &mut self.t);
            if let Some(tri) = tri {
                // self.m holds 2⁻ˢM; 2^{s−i} of it is 2⁻ⁱM.
                self.fix_triangle(tri, exp2i(s - i));
            }
        }
        self.finish(overflow)
    }

    /// Upper or lower triangular (not diagonal, checked before)?
    fn triangle(&self) -> Option<Triangle> {
        let n = self.n;
        let (mut lower_zero, mut upper_zero) = (true, true);
        for (j, col) in self.m.chunks_exact(n).enumerate() {
            upper_zero &= col[..j].iter().all(|x| *x == 0.0);
            lower_zero &= col[j + 1..].iter().all(|x| *x == 0.0);
            if !(upper_zero || lower_zero) {
                return None;
            }
        }
        match (lower_zero, upper_zero) {
            (true, _) => Some(Triangle::Upper),
            (_, true) => Some(Triangle::Lower),
            _ => None,
        }
    }

    /// Al-Mohy & Higham 2009, Code Fragment 2.1: for triangular input the diagonal and the
    /// first off-diagonal of e^{2⁻ⁱM} are known in closed form; overwriting them after each
    /// squaring removes the error the squarings would otherwise accumulate there (large for
    /// stiff M, e.g. [[−1e6, 1], [0, −1]]). `scale·self.m` is 2⁻ⁱM.
    fn fix_triangle(&mut self, tri: Triangle, scale: f64) {
        let n = self.n;
        for j in 0..n {
            self.u[j * n + j] = (self.m[j * n + j] * scale).exp();
        }
        for j in 0..n.saturating_sub(1) {
            // (row, col) of the off-diagonal entry between λ_j and λ_{j+1}.
            let idx = match tri {
                Triangle::Upper => (j + 1) * n + j,
                Triangle::Lower => j * n + j + 1,
            };
            let l1 = self.m[j * n + j] * scale;
            let l2 = self.m[(j + 1) * n + j + 1] * scale;
            self.u[idx] = self.m[idx] * scale * exp_divided_difference(l1, l2);
        }
    }

    fn finish(&self, overflow: ZohError) -> Result<(), ZohError> {
        if self.u.iter().all(|x| x.is_finite()) {
            Ok(())
        } else {
            Err(overflow)
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Triangle {
    Upper,
    Lower,
}

/// (eᵇ − eᵃ)/(b − a) without cancellation: e^{(a+b)/2}·sinh(h)/h, h = (b − a)/2, when a ≈ b.
fn exp_divided_difference(a: f64, b: f64) -> f64 {
    let diff = b - a;
    if diff == 0.0 {
        a.exp()
    } else if diff.abs() < 1.0 {
        let h = 0.5 * diff;
        (0.5 * (a + b)).exp() * (h.sinh() / h)
    } else {
        (b.exp() - a.exp()) / diff
    }
}

/// ℓ_m = max(0, ⌈log₂(‖|M|^{2m+1}‖₁ / (‖M‖₁ · u/|c_{2m+1}|)) / (2m)⌉).
fn ell(w: &[f64], norm_a: f64, coeff: f64, two_m: f64) -> i32 {
    let norm_pow = w.iter().copied().fold(0.0, f64::max);
    ceil_nonneg((norm_pow / norm_a / coeff).log2() / two_m)
}

/// `max(0, ⌈x⌉)` as a small integer; NaN and −∞ (zero norms) give 0.
fn ceil_nonneg(x: f64) -> i32 {
    let c = x.ceil();
    if c > 0.0 {
        // Bounded by MAX_NORM: log₂ of it is 50, ℓ adds a few.
        c.min(1000.0) as i32
    } else {
        0
    }
}

/// 2^k, exact for integer k in the normal range.
fn exp2i(k: i32) -> f64 {
    f64::from(k).exp2()
}

pub(crate) fn check_shape<R: Dim, C: Dim, S: RawStorage<f64, R, C>>(
    what: &'static str,
    m: &Matrix<f64, R, C, S>,
    expected: (usize, usize),
) -> Result<(), ZohError> {
    if m.shape() == expected {
        Ok(())
    } else {
        Err(ZohError::DimensionMismatch {
            what,
            expected,
            got: m.shape(),
        })
    }
}

/// Whether every entry is finite: one pass without early exit, so that it vectorizes.
pub(crate) fn all_finite(values: &[f64]) -> bool {
    values.iter().fold(true, |ok, x| ok & x.is_finite())
}

pub(crate) fn check_finite<R: Dim, C: Dim, S: RawStorage<f64, R, C> + IsContiguous>(
    what: &'static str,
    m: &Matrix<f64, R, C, S>,
) -> Result<(), ZohError> {
    let values = m.as_slice();
    if all_finite(values) {
        return Ok(());
    }
    match values.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(k) => Err(ZohError::NonFinite {
            what,
            row: k % m.nrows(),
            col: k / m.nrows(),
        }),
    }
}
