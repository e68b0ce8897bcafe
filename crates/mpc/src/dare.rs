//! Discrete algebraic Riccati equation (DARE) and the LQR gain.

use nalgebra::{Cholesky, Complex, DMatrix, Dyn};

use crate::linalg::{
    check_finite_m, check_pd, check_psd, eigenvalues, fro, max_abs, min_eigenvalue, shape,
    spectral_radius, symmetrize,
};
use crate::prediction::check_model;
use crate::MpcError;

/// Stabilizing solution of `P = AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA + Q` and the gain
/// `K = −(R + BᵀPB)⁻¹BᵀPA` (`u = K x`; `A + BK` is Schur stable).
#[derive(Debug, Clone, PartialEq)]
pub struct Dare {
    pub p: DMatrix<f64>,
    pub k: DMatrix<f64>,
    /// Doubling plus Newton iterations used.
    pub iterations: usize,
    /// Relative residual `‖Q + AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA − P‖_F / max(‖P‖_F, ‖Q‖_F)`.
    pub residual: f64,
}

/// Limits of [`solve_dare_with`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DareOptions {
    /// Cap on doubling steps and (separately) on Newton steps, `1 ..= 10 000`
    /// ([`DareOptions::MAX_ITERATIONS`]). Doubling converges quadratically, in about
    /// `log2(1/(1 − ρ)) + 6` steps for closed-loop spectral radius ρ, so 100 covers every
    /// ρ representable below 1.
    pub max_iterations: usize,
    /// Largest accepted relative residual of the returned solution (finite, > 0).
    pub tolerance: f64,
}

impl Default for DareOptions {
    fn default() -> Self {
        // 1e-10: converged solutions of well-posed problems reach ~1e-15; anything above
        // 1e-10 means the answer cannot be trusted to the digits users compare against.
        Self {
            max_iterations: 100,
            tolerance: 1e-10,
        }
    }
}

impl DareOptions {
    /// Largest [`DareOptions::max_iterations`]: each step costs `O(nx³)`, and a doubling
    /// that has not settled in a few hundred steps never will.
    pub const MAX_ITERATIONS: usize = 10_000;

    /// Checks both fields' ranges ([`MpcError::InvalidSetting`]).
    pub fn validate(&self) -> Result<(), MpcError> {
        if !(1..=Self::MAX_ITERATIONS).contains(&self.max_iterations) {
            return Err(MpcError::InvalidSetting {
                what: "DareOptions::max_iterations",
                value: self.max_iterations as f64,
                hint: "use 1 ..= 10000 iterations (default 100)",
            });
        }
        if !(self.tolerance.is_finite() && self.tolerance > 0.0) {
            return Err(MpcError::InvalidSetting {
                what: "DareOptions::tolerance",
                value: self.tolerance,
                hint: "use a finite relative residual > 0 (default 1e-10)",
            });
        }
        Ok(())
    }
}

/// Relative change at which the doubling iteration has reached roundoff.
const SDA_STEP_TOL: f64 = 1e-14;
/// Modes with `|λ| ≥ 1 − UNIT_CIRCLE_TOL` must be controllable (PBH).
const UNIT_CIRCLE_TOL: f64 = 1e-10;
/// `σ_min([A − λI, B]) ≤ PBH_RANK_TOL·σ_max` counts as rank deficient.
const PBH_RANK_TOL: f64 = 1e-10;
/// Eigenvalues with `||λ| − 1| ≤ UNIT_CIRCLE_BAND` count as on the unit circle when a failed
/// DARE is diagnosed: roundoff moves the eigenvalues of a Jordan block by ~√ε ≈ 1.5e-8.
const UNIT_CIRCLE_BAND: f64 = 1e-7;

/// Why an inner iteration stopped without a result.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stop {
    /// NaN or an infinity appeared (finite input: overflow).
    NonFinite,
    /// The iteration cap was reached (or the series does not settle).
    NotConverged,
}

/// Solves the DARE with [`DareOptions::default`].
pub fn solve_dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<Dare, MpcError> {
    solve_dare_with(a, b, q, r, &DareOptions::default())
}

/// LQR gain `K_∞ = −(R + BᵀPB)⁻¹BᵀPA` (nu × nx) of the stabilizing DARE solution.
pub fn lqr_gain(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DMatrix<f64>, MpcError> {
    solve_dare(a, b, q, r).map(|d| d.k)
}

/// PBH test: `rank [A − λI, B] = nx` for every eigenvalue `λ` of `A` with `|λ| ≥ 1`.
pub fn check_stabilizable(a: &DMatrix<f64>, b: &DMatrix<f64>) -> Result<(), MpcError> {
    let (n, m) = check_model(a, b)?;
    let eig = eigenvalues(a).ok_or(MpcError::EigenFailure { what: "A" })?;
    for lambda in eig {
        if lambda.norm() < 1.0 - UNIT_CIRCLE_TOL || lambda.im < 0.0 {
            continue; // stable, or the conjugate of a mode tested already
        }
        let pencil = DMatrix::<Complex<f64>>::from_fn(n, n + m, |i, j| {
            if j < n {
                let diag = if i == j {
                    lambda
                } else {
                    Complex::new(0.0, 0.0)
                };
                Complex::new(a[(i, j)], 0.0) - diag
            } else {
                Complex::new(b[(i, j - n)], 0.0)
            }
        });
        if rank_deficient(pencil, "the PBH pencil [A − λI, B]")? {
            return Err(MpcError::NotStabilizable {
                eigenvalue_re: lambda.re,
                eigenvalue_im: lambda.im,
            });
        }
    }
    Ok(())
}

/// `σ_min(m) ≤ PBH_RANK_TOL·σ_max(m)`.
fn rank_deficient(mut m: DMatrix<Complex<f64>>, what: &'static str) -> Result<bool, MpcError> {
    // The rank test is scale invariant; entries ≤ 1 keep the SVD's sums of squares finite
    // (nalgebra's SVD panics on the NaN singular values that 1e300 entries produce).
    let scale = m
        .iter()
        .fold(0.0_f64, |a, z| a.max(z.re.abs()).max(z.im.abs()));
    if !scale.is_finite() {
        return Err(MpcError::EigenFailure { what });
    }
    if scale > 0.0 {
        m.iter_mut().for_each(|z| *z /= scale);
    }
    let sv = m
        .try_svd(false, false, f64::EPSILON, 10_000)
        .ok_or(MpcError::EigenFailure { what })?
        .singular_values;
    if !sv.iter().all(|s| s.is_finite()) {
        return Err(MpcError::EigenFailure { what });
    }
    let s_max = sv.iter().copied().fold(0.0_f64, f64::max);
    let s_min = sv.iter().copied().fold(f64::INFINITY, f64::min);
    Ok(s_min <= PBH_RANK_TOL * s_max)
}

/// A mode of `A` on the unit circle (within [`UNIT_CIRCLE_BAND`]) that `Q` does not weight:
/// PBH, `rank [A − λI; c·Q] < nx` with `c = max|A|/max|Q|` (the structure of `Q` counts, not its
/// size). Then `(A, Q^½)` is not detectable and the DARE has no stabilizing solution.
fn undetectable_unit_circle_mode(
    a: &DMatrix<f64>,
    q: &DMatrix<f64>,
) -> Result<Option<Complex<f64>>, MpcError> {
    let n = a.nrows();
    let eig = eigenvalues(a).ok_or(MpcError::EigenFailure { what: "A" })?;
    let (a_norm, q_norm) = (max_abs(a), max_abs(q));
    // Q/max|Q| first: a factor max|A|/max|Q| (or 1/max|Q|) overflows for a subnormal Q.
    let (q_div, a_scale) = if q_norm > 0.0 {
        (q_norm, a_norm.max(1.0))
    } else {
        (1.0, 0.0)
    };
    for lambda in eig {
        if (lambda.norm() - 1.0).abs() > UNIT_CIRCLE_BAND || lambda.im < 0.0 {
            continue;
        }
        let pencil = DMatrix::<Complex<f64>>::from_fn(2 * n, n, |i, j| {
            if i < n {
                let diag = if i == j {
                    lambda
                } else {
                    Complex::new(0.0, 0.0)
                };
                Complex::new(a[(i, j)], 0.0) - diag
            } else {
                Complex::new(q[(i - n, j)] / q_div * a_scale, 0.0)
            }
        });
        if rank_deficient(pencil, "the PBH pencil [A − λI; Q]")? {
            return Ok(Some(lambda));
        }
    }
    Ok(None)
}

/// Solves the DARE for its stabilizing solution.
///
/// 1. Validates `options`, shapes, finiteness, `Q ⪰ 0`, `R ≻ 0` and stabilizability (PBH).
/// 2. Scales `Q` and `R` by the power of two `2⁻ᵏ` that brings `max(‖Q‖_F, ‖R‖_F)` into
///    `[½, 1)`: the DARE is homogeneous (`P(cQ, cR) = c·P(Q, R)`, the same `K`) and a power
///    of two scales every rounding exactly, so weights of any magnitude solve alike;
///    `P` is scaled back at the end.
/// 3. Structure-preserving doubling (SDA; Chu, Fan, Lin 2005) from
///    `A₀ = A, G₀ = BR⁻¹Bᵀ, H₀ = Q`:
///    `A₊ = A(I + GH)⁻¹A`, `G₊ = G + A(I + GH)⁻¹GAᵀ`, `H₊ = H + AᵀH(I + GH)⁻¹A`, `H → P`
///    quadratically when `(Q, A)` is detectable.
/// 4. If SDA does not give a stabilizing `P` (e.g. `(Q, A)` not detectable), Newton–Hewer
///    iteration from the stabilizing gain of `(A, B, Q + I, R)`.
/// 5. Newton defect correction `ΔP − A_clᵀ ΔP A_cl = Res(P)` (Stein equation by Smith
///    doubling) polishes the result; the closed loop `A + BK` must be Schur stable and
///    the relative residual at most `options.tolerance`.
///
/// Errors name the cause: [`MpcError::UndetectableMode`] when a unit-circle mode of `A` is
/// not weighted by `Q` (`Q = 0` included), [`MpcError::DareOverflow`] when the iteration
/// leaves the range of f64 (weights out of range), [`MpcError::DareNoConvergence`] and
/// [`MpcError::NoStabilizingSolution`] otherwise.
pub fn solve_dare_with(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    options: &DareOptions,
) -> Result<Dare, MpcError> {
    options.validate()?;
    let (n, m) = check_model(a, b)?;
    for (what, mat, dim) in [("Q", q, n), ("R", r, m)] {
        if shape(mat) != (dim, dim) {
            return Err(MpcError::DimensionMismatch {
                what,
                expected: (dim, dim),
                got: shape(mat),
            });
        }
        check_finite_m(what, mat)?;
    }
    check_psd("Q", q)?;
    check_pd("R", r)?;
    check_stabilizable(a, b)?;
    let overflow = overflow_error(a, b, q, r);
    // Largest entries, not Frobenius norms: their squares would under- or overflow.
    let scale = power_of_two_scale(max_abs(q).max(max_abs(r)));
    let mut q_s = q * scale;
    symmetrize(&mut q_s);
    let mut r_s = r * scale;
    symmetrize(&mut r_s);
    // Scaling is exact unless it underflows: Q and R are then too far apart for f64.
    if check_pd("R", &r_s).is_err() || (max_abs(q) > 0.0 && max_abs(&q_s) == 0.0) {
        return Err(overflow);
    }
    let prob = Problem {
        a,
        b,
        q: &q_s,
        r: &r_s,
        overflow: &overflow,
    };
    match prob.solve(n, options) {
        Ok(mut dare) => {
            dare.p *= 1.0 / scale;
            if !dare.p.iter().all(|v| v.is_finite()) {
                return Err(overflow);
            }
            Ok(dare)
        }
        // A unit-circle mode that Q does not see is the root cause whatever broke down.
        Err(
            err @ (MpcError::NoStabilizingSolution { .. }
            | MpcError::DareNoConvergence { .. }
            | MpcError::DareOverflow { .. }),
        ) => match undetectable_unit_circle_mode(a, q)? {
            Some(lambda) => Err(MpcError::UndetectableMode {
                eigenvalue_re: lambda.re,
                eigenvalue_im: lambda.im,
            }),
            None => Err(err),
        },
        Err(err) => Err(err),
    }
}

/// [`MpcError::DareOverflow`] with the largest entry of each argument.
fn overflow_error(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> MpcError {
    MpcError::DareOverflow {
        q_max: max_abs(q),
        r_max: max_abs(r),
        a_max: max_abs(a),
        b_max: max_abs(b),
    }
}

/// `2⁻ᵏ` with `size·2⁻ᵏ ∈ [½, 1)` (1 for `size = 0`); exact in f64 for the sizes of finite
/// matrices (`k ∈ −1075 … 1024`).
fn power_of_two_scale(size: f64) -> f64 {
    if !(size > 0.0 && size.is_finite()) {
        return 1.0;
    }
    let k = size.log2().floor() as i32 + 1;
    // 2^−k in two factors: each stays within the normal range even when 2^−k alone is not.
    let half = k / 2;
    2f64.powi(-half) * 2f64.powi(half - k)
}

/// Relative DARE residual of a candidate `P` (see [`Dare::residual`]).
pub fn dare_residual(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> Result<f64, MpcError> {
    let (n, m) = check_model(a, b)?;
    for (what, mat, dim) in [("Q", q, n), ("R", r, m), ("P", p, n)] {
        if shape(mat) != (dim, dim) {
            return Err(MpcError::DimensionMismatch {
                what,
                expected: (dim, dim),
                got: shape(mat),
            });
        }
        check_finite_m(what, mat)?;
    }
    let overflow = overflow_error(a, b, q, r);
    Problem {
        a,
        b,
        q,
        r,
        overflow: &overflow,
    }
    .residual(p)
}

struct Problem<'a> {
    a: &'a DMatrix<f64>,
    b: &'a DMatrix<f64>,
    q: &'a DMatrix<f64>,
    r: &'a DMatrix<f64>,
    /// The error for NaN/inf met on the way.
    overflow: &'a MpcError,
}

impl Problem<'_> {
    /// Steps 3–5 of [`solve_dare_with`] on validated (and scaled) data.
    fn solve(&self, n: usize, options: &DareOptions) -> Result<Dare, MpcError> {
        let q = self.q;
        let max_it = options.max_iterations;
        let mut iterations = 0;
        let mut candidate = None;
        match self.sda(q, max_it) {
            Ok((p, it)) => {
                iterations += it;
                if self.is_stabilizing(&p)? {
                    candidate = Some(p);
                }
            }
            // Overflow from Q itself is not cured by the regularized start below.
            Err((Stop::NonFinite, _)) => return Err(self.overflow.clone()),
            Err((Stop::NotConverged, it)) => iterations += it,
        }
        if candidate.is_none() {
            // (Q, A) not detectable: get any stabilizing gain from a detectable problem, then
            // Newton–Hewer converges to the stabilizing solution of the original one.
            let scale = fro(q).max(1.0);
            let q_reg = q + DMatrix::identity(n, n) * scale;
            let (p_reg, it) = match self.sda(&q_reg, max_it) {
                Ok(found) => found,
                Err((Stop::NonFinite, _)) => return Err(self.overflow.clone()),
                Err((Stop::NotConverged, it)) => {
                    return Err(MpcError::DareNoConvergence {
                        iterations: iterations + it,
                        residual: f64::NAN,
                    })
                }
            };
            iterations += it;
            let (_, k0) = self.gain(&p_reg)?;
            let (p, it) = self.hewer(k0, max_it)?;
            iterations += it;
            candidate = Some(p);
        }
        let Some(mut p) = candidate else {
            return Err(MpcError::DareNoConvergence {
                iterations,
                residual: f64::NAN,
            });
        };

        // Defect correction while it helps (usually one step to reach roundoff).
        let mut residual = self.residual(&p)?;
        for _ in 0..4 {
            if residual <= 1e-15 {
                break;
            }
            let Some(next) = self.newton_step(&p)? else {
                break;
            };
            let next_res = self.residual(&next)?;
            iterations += 1;
            if next_res < residual {
                p = next;
                residual = next_res;
            } else {
                break;
            }
        }

        let (a_cl, k) = self.gain(&p)?;
        let rho = spectral_radius(&a_cl).ok_or(MpcError::EigenFailure {
            what: "A + BK (the DARE's closed loop)",
        })?;
        if rho >= 1.0 {
            return Err(MpcError::NoStabilizingSolution {
                spectral_radius: rho,
            });
        }
        if residual > options.tolerance || min_eigenvalue(&p) < -1e-8 * fro(&p) {
            // The stabilizing solution is PSD; a negative one signals a numerical failure.
            return Err(MpcError::DareNoConvergence {
                iterations,
                residual,
            });
        }
        Ok(Dare {
            p,
            k,
            iterations,
            residual,
        })
    }

    /// Doubling iteration with stage weight `h0`; on failure, why and the steps taken.
    fn sda(
        &self,
        h0: &DMatrix<f64>,
        max_iterations: usize,
    ) -> Result<(DMatrix<f64>, usize), (Stop, usize)> {
        let n = self.a.nrows();
        let chol_r = Cholesky::new(self.r.clone()).ok_or((Stop::NonFinite, 0))?;
        let mut g = self.b * chol_r.solve(&self.b.transpose());
        symmetrize(&mut g);
        if !g.iter().all(|v| v.is_finite()) {
            return Err((Stop::NonFinite, 0));
        }
        let mut ak = self.a.clone();
        let mut h = h0.clone();
        let eye = DMatrix::<f64>::identity(n, n);
        for it in 1..=max_iterations {
            let w = &eye + &g * &h;
            if !w.iter().all(|v| v.is_finite()) {
                return Err((Stop::NonFinite, it));
            }
            let lu = w.lu();
            // A singular I + GH (GH has the eigenvalue −1) is a breakdown of the doubling.
            let (Some(t1), Some(t2)) = (lu.solve(&ak), lu.solve(&g)) else {
                return Err((Stop::NotConverged, it));
            };
            let mut h_next = &h + ak.transpose() * &h * &t1;
            let mut g_next = &g + &ak * t2 * ak.transpose();
            let a_next = &ak * t1;
            symmetrize(&mut h_next);
            symmetrize(&mut g_next);
            if !(h_next.iter().chain(g_next.iter()).chain(a_next.iter())).all(|v| v.is_finite()) {
                return Err((Stop::NonFinite, it));
            }
            let step = fro(&(&h_next - &h));
            let size = fro(&h_next);
            h = h_next;
            g = g_next;
            ak = a_next;
            if step <= SDA_STEP_TOL * size || fro(&ak) <= f64::EPSILON {
                return Ok((h, it));
            }
        }
        Err((Stop::NotConverged, max_iterations))
    }

    /// `(A + BK, K)` with `K = −(R + BᵀPB)⁻¹BᵀPA`.
    fn gain(&self, p: &DMatrix<f64>) -> Result<(DMatrix<f64>, DMatrix<f64>), MpcError> {
        let pb = p * self.b;
        let mut s = self.r + self.b.transpose() * &pb;
        symmetrize(&mut s);
        let bpa = pb.transpose() * self.a;
        if !(s.iter().chain(bpa.iter()).all(|v| v.is_finite())) {
            return Err(self.overflow.clone());
        }
        let chol =
            Cholesky::<f64, Dyn>::new(s.clone()).ok_or_else(|| MpcError::NotPositiveDefinite {
                what: "R + BᵀPB",
                min_eigenvalue: min_eigenvalue(&s),
            })?;
        let k = -chol.solve(&bpa);
        let a_cl = self.a + self.b * &k;
        if !(k.iter().chain(a_cl.iter()).all(|v| v.is_finite())) {
            return Err(self.overflow.clone());
        }
        Ok((a_cl, k))
    }

    fn is_stabilizing(&self, p: &DMatrix<f64>) -> Result<bool, MpcError> {
        let (a_cl, _) = self.gain(p)?;
        Ok(spectral_radius(&a_cl).is_some_and(|rho| rho < 1.0))
    }

    /// `Res(P) = Q + AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA − P`.
    fn residual_matrix(&self, p: &DMatrix<f64>) -> Result<DMatrix<f64>, MpcError> {
        let (_, k) = self.gain(p)?;
        let pa = p * self.a;
        let bpa = self.b.transpose() * &pa;
        // −AᵀPB S⁻¹ BᵀPA = (BᵀPA)ᵀ K.
        let mut res = self.q + self.a.transpose() * pa + bpa.transpose() * k - p;
        symmetrize(&mut res);
        Ok(res)
    }

    fn residual(&self, p: &DMatrix<f64>) -> Result<f64, MpcError> {
        let res = self.residual_matrix(p)?;
        let scale = fro(p).max(fro(self.q)).max(f64::MIN_POSITIVE);
        let residual = fro(&res) / scale;
        if residual.is_finite() {
            Ok(residual)
        } else {
            Err(self.overflow.clone())
        }
    }

    /// One Newton step `P + ΔP`, `ΔP − A_clᵀ ΔP A_cl = Res(P)`; None if the step cannot be
    /// formed (`A_cl` not stable, or overflow: polishing stops there).
    fn newton_step(&self, p: &DMatrix<f64>) -> Result<Option<DMatrix<f64>>, MpcError> {
        let (a_cl, _) = self.gain(p)?;
        let res = self.residual_matrix(p)?;
        Ok(stein(&a_cl, &res, 100).ok().map(|dp| {
            let mut next = p + dp;
            symmetrize(&mut next);
            next
        }))
    }

    /// Newton–Hewer: `P_j = A_clᵀ P_j A_cl + Q + K_jᵀ R K_j`, `K_{j+1} = K(P_j)`.
    fn hewer(
        &self,
        mut k: DMatrix<f64>,
        max_iterations: usize,
    ) -> Result<(DMatrix<f64>, usize), MpcError> {
        let mut prev: Option<DMatrix<f64>> = None;
        for it in 1..=max_iterations {
            let a_cl = self.a + self.b * &k;
            let rhs = self.q + k.transpose() * self.r * &k;
            let Ok(p) = stein(&a_cl, &rhs, 200) else {
                return Err(MpcError::NoStabilizingSolution {
                    spectral_radius: spectral_radius(&a_cl).unwrap_or(f64::NAN),
                });
            };
            let (_, k_next) = self.gain(&p)?;
            if let Some(prev) = &prev {
                if fro(&(&p - prev)) <= 1e-13 * fro(&p).max(f64::MIN_POSITIVE) {
                    return Ok((p, it));
                }
            }
            prev = Some(p);
            k = k_next;
        }
        let residual = match &prev {
            Some(p) => self.residual(p)?,
            None => f64::NAN,
        };
        Err(MpcError::DareNoConvergence {
            iterations: max_iterations,
            residual,
        })
    }
}

/// Smith doubling for the Stein equation `X − AᵀXA = M`: `X = Σ_k (Aᵀ)^k M A^k`.
/// `NotConverged` if `A` is not Schur stable (the series does not settle or overflows).
fn stein(a: &DMatrix<f64>, m: &DMatrix<f64>, max_iterations: usize) -> Result<DMatrix<f64>, Stop> {
    let mut x = m.clone();
    let mut ak = a.clone();
    for _ in 0..max_iterations {
        let term = ak.transpose() * &x * &ak;
        x += &term;
        if !x.iter().all(|v| v.is_finite()) {
            // The series grows without bound: A is not Schur stable (to roundoff).
            return Err(Stop::NotConverged);
        }
        if fro(&term) <= f64::EPSILON * fro(&x) || fro(&ak) <= f64::EPSILON {
            symmetrize(&mut x);
            return Ok(x);
        }
        ak = &ak * &ak;
    }
    Err(Stop::NotConverged)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const EPS: f64 = f64::EPSILON;

    /// Evaluating `Res(P)` in f64 leaves ~n·eps relative (n-term sums of entries of the
    /// size of ‖P‖): the bound on a solution that is exact to roundoff. Measured ≤ 1.9 n·eps
    /// over the systems below.
    fn residual_bound(n: usize) -> f64 {
        4.0 * n as f64 * EPS
    }

    fn lesson() -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
        let ts = 0.02;
        let a = DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.5 * ts * ts, ts]);
        let q = DMatrix::from_row_slice(2, 2, &[10.0, 0.0, 0.0, 1.0]);
        let r = DMatrix::from_element(1, 1, 0.1);
        (a, b, q, r)
    }

    /// Plain Riccati iteration `P ← Q + AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA` as an independent check.
    fn riccati_iteration(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        steps: usize,
    ) -> DMatrix<f64> {
        let mut p = q.clone();
        for _ in 0..steps {
            let s = r + b.transpose() * &p * b;
            let bpa = b.transpose() * &p * a;
            let s_inv = s.try_inverse().expect("R + BᵀPB is PD");
            p = q + a.transpose() * &p * a - bpa.transpose() * s_inv * bpa;
        }
        p
    }

    /// `‖Q + AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA − P‖_F / max(‖P‖_F, ‖Q‖_F)`, evaluated by the
    /// definition, not by the solver's residual.
    fn equation_residual(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        p: &DMatrix<f64>,
    ) -> f64 {
        crate::tests::dare_equation_error(a, b, q, r, p).norm() / p.norm().max(q.norm())
    }

    #[test]
    fn lesson_dare_satisfies_the_equation_and_matches_riccati_iteration() {
        let (a, b, q, r) = lesson();
        let dare = solve_dare(&a, &b, &q, &r).expect("stabilizable, detectable");
        let res = equation_residual(&a, &b, &q, &r, &dare.p);
        assert!(res < residual_bound(2), "residual {res:e}");
        // The reported residual is this one (same definition, other evaluation order).
        assert!((dare.residual - res).abs() < residual_bound(2));
        // Closed-loop poles ~0.96: 20 000 Riccati steps reach the fixed point to roundoff
        // (measured 1.1e-16 relative).
        let p_it = riccati_iteration(&a, &b, &q, &r, 20_000);
        assert!((&dare.p - &p_it).norm() <= 1.5 * EPS * p_it.norm());
        // Measured 2.3e-16 relative.
        let s = &r + b.transpose() * &dare.p * &b;
        let k = -s.try_inverse().expect("PD") * b.transpose() * &dare.p * &a;
        assert!((&dare.k - &k).norm() <= 3.0 * EPS * k.norm());
        assert!(spectral_radius(&(&a + &b * &dare.k)).expect("converges") < 1.0);
        assert_eq!(lqr_gain(&a, &b, &q, &r).expect("solvable"), dare.k);
    }

    #[test]
    fn scalar_dare_closed_form() {
        // p = a²p − a²b²p²/(r + b²p) + q has the positive root below.
        let (a, b, q, r) = (1.3_f64, 0.7_f64, 2.0_f64, 0.5_f64);
        let c2 = b * b;
        // b²p² + (r(1 − a²) − q b²) p − q r = 0
        let lin = r * (1.0 - a * a) - q * c2;
        let p = (-lin + (lin * lin + 4.0 * c2 * q * r).sqrt()) / (2.0 * c2);
        let m = |v: f64| DMatrix::from_element(1, 1, v);
        let dare = solve_dare(&m(a), &m(b), &m(q), &m(r)).expect("solvable");
        // The closed form rounds a few times (square root, division); measured 0.
        assert!((dare.p[(0, 0)] - p).abs() <= 4.0 * EPS * p);
    }

    #[test]
    fn undetectable_unstable_mode_uses_the_newton_fallback() {
        // Q = 0, a = 2: SDA keeps H = 0; the stabilizing solution is p = (a² − 1) r / b² = 3.
        let m = |v: f64| DMatrix::from_element(1, 1, v);
        let dare =
            solve_dare(&m(2.0), &m(1.0), &m(0.0), &m(1.0)).expect("stabilizing solution exists");
        // Measured exact; a few roundings allowed.
        assert!(
            (dare.p[(0, 0)] - 3.0).abs() <= 4.0 * EPS * 3.0,
            "p = {}",
            dare.p[(0, 0)]
        );
        assert!((dare.k[(0, 0)] + 1.5).abs() <= 4.0 * EPS * 1.5);
        // Same in 3-D with a stable, an unstable unweighted and a weighted mode.
        let a = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![0.5, 1.5, 1.1]));
        let b = DMatrix::identity(3, 3);
        let q = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![0.0, 0.0, 1.0]));
        let r = DMatrix::identity(3, 3);
        let dare = solve_dare(&a, &b, &q, &r).expect("stabilizing solution exists");
        let res = equation_residual(&a, &b, &q, &r, &dare.p);
        assert!(res < residual_bound(3), "residual {res:e}");
        // p = a² − 1 = 1.25 for the unweighted unstable mode (measured 1 ulp off), 0 for the
        // stable unweighted one (measured 7e-53).
        assert!((dare.p[(1, 1)] - (1.5_f64 * 1.5 - 1.0)).abs() <= 3.0 * EPS);
        assert!(dare.p[(0, 0)].abs() <= EPS * dare.p.norm());
    }

    #[test]
    fn random_systems_satisfy_the_equation() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for case in 0..40 {
            let n = rng.random_range(1..9usize);
            let m = rng.random_range(1..=n);
            let a = DMatrix::from_fn(n, n, |_, _| {
                rng.random_range(-1.0..1.0) * 1.5 / (n as f64).sqrt()
            });
            let b = DMatrix::from_fn(n, m, |_, _| rng.random_range(-1.0..1.0));
            let c = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
            let q = c.transpose() * c + DMatrix::identity(n, n) * 0.01;
            let r = DMatrix::identity(m, m) * rng.random_range(0.1..2.0);
            let dare = solve_dare(&a, &b, &q, &r).unwrap_or_else(|e| panic!("case {case}: {e}"));
            let res = equation_residual(&a, &b, &q, &r, &dare.p);
            assert!(res < residual_bound(n), "case {case}: residual {res:e}");
            let rho = spectral_radius(&(&a + &b * &dare.k)).expect("converges");
            assert!(rho < 1.0, "case {case}: rho {rho}");
        }
    }

    #[test]
    fn not_stabilizable_pair_is_reported() {
        // The mode λ = 2 is not reachable from B = [0; 1].
        let a = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![2.0, 1.0]));
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let q = DMatrix::identity(2, 2);
        let r = DMatrix::identity(1, 1);
        assert_eq!(
            solve_dare(&a, &b, &q, &r).unwrap_err(),
            MpcError::NotStabilizable {
                eigenvalue_re: 2.0,
                eigenvalue_im: 0.0
            }
        );
        // An uncontrollable but stable mode is fine.
        let a = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![0.5, 1.0]));
        assert!(check_stabilizable(&a, &b).is_ok());
        // Complex unstable uncontrollable pair.
        let (s, c) = 0.4_f64.sin_cos();
        let a = DMatrix::from_row_slice(
            3,
            3,
            &[1.2 * c, -1.2 * s, 0.0, 1.2 * s, 1.2 * c, 0.0, 0.0, 0.0, 0.9],
        );
        let b = DMatrix::from_row_slice(3, 1, &[0.0, 0.0, 1.0]);
        // The mode 1.2·e^{0.4i}, to roundoff of |λ| = 1.2 (measured exact).
        let err = check_stabilizable(&a, &b).unwrap_err();
        let tol = 4.0 * EPS * 1.2;
        assert!(
            matches!(
                err,
                MpcError::NotStabilizable { eigenvalue_re, eigenvalue_im }
                    if (eigenvalue_re - 1.2 * c).abs() <= tol && (eigenvalue_im - 1.2 * s).abs() <= tol
            ),
            "{err:?}"
        );
    }

    #[test]
    fn unit_circle_mode_invisible_to_q_has_no_stabilizing_solution() {
        // Rotation A, Q = 0: P = 0 leaves the unit-circle modes in the closed loop; the
        // error names the mode e^{0.3i} that Q does not weight.
        let (s, c) = 0.3_f64.sin_cos();
        let a = DMatrix::from_row_slice(2, 2, &[c, -s, s, c]);
        let b = DMatrix::identity(2, 2);
        let err = solve_dare(&a, &b, &DMatrix::zeros(2, 2), &DMatrix::identity(2, 2)).unwrap_err();
        // A rotation's eigenvalues are e^{±0.3i} to roundoff.
        assert!(
            matches!(
                err,
                MpcError::UndetectableMode { eigenvalue_re, eigenvalue_im }
                    if (eigenvalue_re - c).abs() <= 4.0 * EPS && (eigenvalue_im - s).abs() <= 4.0 * EPS
            ),
            "{err:?}"
        );
    }

    /// The lesson's DARE with `Q = 0`: the double integrator's mode λ = 1 is not in the cost.
    #[test]
    fn lesson_with_zero_state_weight_names_the_unweighted_mode() {
        let (a, b, q, r) = lesson();
        let err = solve_dare(&a, &b, &(&q * 0.0), &r).unwrap_err();
        assert_eq!(
            err,
            MpcError::UndetectableMode {
                eigenvalue_re: 1.0,
                eigenvalue_im: 0.0
            }
        );
        let message = err.to_string();
        assert!(
            message.contains("DARE") && message.contains("Q = 0"),
            "{message}"
        );
        // Weight on the position alone sees the mode: solvable.
        let q_position = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![10.0, 0.0]));
        solve_dare(&a, &b, &q_position, &r).expect("(A, Q^½) detectable");
    }

    /// Weights scaled together by any power of ten give `c·P` and the same `K`.
    #[test]
    fn weights_of_extreme_magnitude_solve_like_moderate_ones() {
        let (a, b, q, r) = lesson();
        let base = solve_dare(&a, &b, &q, &r).expect("solvable");
        for c in [1e-300, 1e-150, 1e150, 1e300] {
            let dare = solve_dare(&a, &b, &(&q * c), &(&r * c)).expect("homogeneous");
            // The power-of-two scaling is exact; multiplying by c and back rounds twice.
            let err = (&dare.k - &base.k).amax() / base.k.amax();
            assert!(err <= 8.0 * EPS, "c {c:e}: K off by {err:e}");
            let p = &dare.p / c;
            assert!(
                (&p - &base.p).amax() <= 8.0 * EPS * base.p.amax(),
                "c {c:e}"
            );
        }
        // Q and R 600 orders of magnitude apart: out of range, said so.
        let err = solve_dare(&a, &b, &(&q * 1e300), &(&r * 1e-300)).unwrap_err();
        assert!(matches!(err, MpcError::DareOverflow { .. }), "{err:?}");
        let message = err.to_string();
        assert!(
            message.contains("DARE") && message.contains("ratio"),
            "{message}"
        );
        assert!(!message.contains("000000000"), "{message}");
    }

    #[test]
    fn iteration_cap_gives_no_convergence() {
        let (a, b, q, r) = lesson();
        let opts = DareOptions {
            max_iterations: 1,
            tolerance: 1e-10,
        };
        // One doubling step on the problem and one on the regularized problem of the
        // fallback, neither converged: no candidate, so no residual.
        let err = solve_dare_with(&a, &b, &q, &r, &opts).unwrap_err();
        assert!(
            matches!(err, MpcError::DareNoConvergence { iterations: 2, residual } if residual.is_nan()),
            "{err:?}"
        );
        for (max_iterations, tolerance) in
            [(0, 1e-10), (10_001, 1e-10), (100, f64::NAN), (100, 0.0)]
        {
            let opts = DareOptions {
                max_iterations,
                tolerance,
            };
            assert!(matches!(
                solve_dare_with(&a, &b, &q, &r, &opts).unwrap_err(),
                MpcError::InvalidSetting { .. }
            ));
        }
    }

    #[test]
    fn bad_inputs_are_reported() {
        let (a, b, q, r) = lesson();
        assert!(matches!(
            solve_dare(&a, &b, &DMatrix::identity(3, 3), &r).unwrap_err(),
            MpcError::DimensionMismatch { what: "Q", .. }
        ));
        assert!(matches!(
            solve_dare(&a, &b, &q, &DMatrix::identity(2, 2)).unwrap_err(),
            MpcError::DimensionMismatch { what: "R", .. }
        ));
        assert!(matches!(
            solve_dare(&a, &b, &q, &DMatrix::zeros(1, 1)).unwrap_err(),
            MpcError::NotPositiveDefinite { what: "R", .. }
        ));
        assert!(matches!(
            solve_dare(&a, &b, &(-&q), &r).unwrap_err(),
            MpcError::NotPositiveSemidefinite { what: "Q", .. }
        ));
        let mut q_nan = q.clone();
        q_nan[(1, 1)] = f64::NAN;
        assert_eq!(
            solve_dare(&a, &b, &q_nan, &r).unwrap_err(),
            MpcError::NonFinite { what: "Q" }
        );
        assert!(matches!(
            dare_residual(&a, &b, &q, &r, &DMatrix::zeros(1, 1)).unwrap_err(),
            MpcError::DimensionMismatch { what: "P", .. }
        ));
    }
}
