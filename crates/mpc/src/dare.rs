//! Discrete algebraic Riccati equation (DARE) and the LQR gain.

use nalgebra::{Cholesky, Complex, DMatrix, Dyn};

use crate::linalg::{
    check_finite_m, check_pd, check_psd, eigenvalues, fro, min_eigenvalue, shape, spectral_radius,
    symmetrize,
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
    /// Cap on doubling steps and (separately) on Newton steps. Doubling converges
    /// quadratically: ~log2(1/(1 − ρ)) + 6 steps for closed-loop spectral radius ρ.
    pub max_iterations: usize,
    /// Largest accepted relative residual of the returned solution.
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

/// Relative change at which the doubling iteration has reached roundoff.
const SDA_STEP_TOL: f64 = 1e-14;
/// Modes with `|λ| ≥ 1 − UNIT_CIRCLE_TOL` must be controllable (PBH).
const UNIT_CIRCLE_TOL: f64 = 1e-10;
/// `σ_min([A − λI, B]) ≤ PBH_RANK_TOL·σ_max` counts as rank deficient.
const PBH_RANK_TOL: f64 = 1e-10;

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
    let eig = eigenvalues(a).ok_or(MpcError::NoConvergence {
        iterations: 0,
        residual: f64::NAN,
    })?;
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
        let sv = pencil
            .try_svd(false, false, f64::EPSILON, 10_000)
            .ok_or(MpcError::NoConvergence {
                iterations: 10_000,
                residual: f64::NAN,
            })?
            .singular_values;
        let s_max = sv.iter().copied().fold(0.0_f64, f64::max);
        let s_min = sv.iter().copied().fold(f64::INFINITY, f64::min);
        if s_min <= PBH_RANK_TOL * s_max {
            return Err(MpcError::NotStabilizable {
                eigenvalue_re: lambda.re,
                eigenvalue_im: lambda.im,
            });
        }
    }
    Ok(())
}

/// Solves the DARE for its stabilizing solution.
///
/// 1. Validates shapes, finiteness, `Q ⪰ 0`, `R ≻ 0` and stabilizability (PBH).
/// 2. Structure-preserving doubling (SDA; Chu, Fan, Lin 2005) from
///    `A₀ = A, G₀ = BR⁻¹Bᵀ, H₀ = Q`:
///    `A₊ = A(I + GH)⁻¹A`, `G₊ = G + A(I + GH)⁻¹GAᵀ`, `H₊ = H + AᵀH(I + GH)⁻¹A`, `H → P`
///    quadratically when `(Q, A)` is detectable.
/// 3. If SDA does not give a stabilizing `P` (e.g. `(Q, A)` not detectable), Newton–Hewer
///    iteration from the stabilizing gain of `(A, B, Q + I, R)`.
/// 4. Newton defect correction `ΔP − A_clᵀ ΔP A_cl = Res(P)` (Stein equation by Smith
///    doubling) polishes the result; the closed loop `A + BK` must be Schur stable and
///    the relative residual at most `options.tolerance`.
pub fn solve_dare_with(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    options: &DareOptions,
) -> Result<Dare, MpcError> {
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
    let mut q = q.clone();
    symmetrize(&mut q);
    let mut r = r.clone();
    symmetrize(&mut r);
    check_stabilizable(a, b)?;
    let prob = Problem { a, b, q: &q, r: &r };

    let mut iterations = 0;
    let mut candidate = None;
    if let Some((p, it)) = prob.sda(&q, options.max_iterations) {
        iterations += it;
        if prob.is_stabilizing(&p)? {
            candidate = Some(p);
        }
    } else {
        iterations += options.max_iterations;
    }
    if candidate.is_none() {
        // (Q, A) not detectable: get any stabilizing gain from a detectable problem, then
        // Newton–Hewer converges to the stabilizing solution of the original one.
        let scale = fro(&q).max(1.0);
        let q_reg = &q + DMatrix::identity(n, n) * scale;
        let (p_reg, it) =
            prob.sda(&q_reg, options.max_iterations)
                .ok_or(MpcError::NoConvergence {
                    iterations: iterations + options.max_iterations,
                    residual: f64::NAN,
                })?;
        iterations += it;
        let (_, k0) = prob.gain(&p_reg)?;
        let (p, it) = prob.hewer(k0, options.max_iterations)?;
        iterations += it;
        candidate = Some(p);
    }
    let mut p = candidate.ok_or(MpcError::NoConvergence {
        iterations,
        residual: f64::NAN,
    })?;

    // Defect correction while it helps (usually one step to reach roundoff).
    let mut residual = prob.residual(&p)?;
    for _ in 0..4 {
        if residual <= 1e-15 {
            break;
        }
        let Some(next) = prob.newton_step(&p)? else {
            break;
        };
        let next_res = prob.residual(&next)?;
        iterations += 1;
        if next_res < residual {
            p = next;
            residual = next_res;
        } else {
            break;
        }
    }

    let (a_cl, k) = prob.gain(&p)?;
    let rho = spectral_radius(&a_cl).unwrap_or(f64::NAN);
    if rho.is_nan() || rho >= 1.0 {
        return Err(MpcError::NoStabilizingSolution {
            spectral_radius: rho,
        });
    }
    if residual.is_nan() || residual > options.tolerance {
        return Err(MpcError::NoConvergence {
            iterations,
            residual,
        });
    }
    if min_eigenvalue(&p) < -1e-8 * fro(&p) {
        // The stabilizing solution is PSD; a negative one signals a numerical failure.
        return Err(MpcError::NoConvergence {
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
    Problem { a, b, q, r }.residual(p)
}

struct Problem<'a> {
    a: &'a DMatrix<f64>,
    b: &'a DMatrix<f64>,
    q: &'a DMatrix<f64>,
    r: &'a DMatrix<f64>,
}

impl Problem<'_> {
    /// Doubling iteration with stage weight `h0`; None if it diverges or does not settle.
    fn sda(&self, h0: &DMatrix<f64>, max_iterations: usize) -> Option<(DMatrix<f64>, usize)> {
        let n = self.a.nrows();
        let chol_r = Cholesky::new(self.r.clone())?;
        let mut g = self.b * chol_r.solve(&self.b.transpose());
        symmetrize(&mut g);
        let mut ak = self.a.clone();
        let mut h = h0.clone();
        let eye = DMatrix::<f64>::identity(n, n);
        for it in 1..=max_iterations {
            let w = &eye + &g * &h;
            let lu = w.lu();
            let t1 = lu.solve(&ak)?; // (I + GH)⁻¹ A
            let t2 = lu.solve(&g)?; // (I + GH)⁻¹ G
            let mut h_next = &h + ak.transpose() * &h * &t1;
            let mut g_next = &g + &ak * t2 * ak.transpose();
            let a_next = &ak * t1;
            symmetrize(&mut h_next);
            symmetrize(&mut g_next);
            if !(h_next.iter().chain(g_next.iter()).chain(a_next.iter())).all(|v| v.is_finite()) {
                return None;
            }
            let step = fro(&(&h_next - &h));
            let size = fro(&h_next);
            h = h_next;
            g = g_next;
            ak = a_next;
            if step <= SDA_STEP_TOL * size || fro(&ak) <= f64::EPSILON {
                return Some((h, it));
            }
        }
        None
    }

    /// `(A + BK, K)` with `K = −(R + BᵀPB)⁻¹BᵀPA`.
    fn gain(&self, p: &DMatrix<f64>) -> Result<(DMatrix<f64>, DMatrix<f64>), MpcError> {
        let pb = p * self.b;
        let mut s = self.r + self.b.transpose() * &pb;
        symmetrize(&mut s);
        let bpa = pb.transpose() * self.a;
        let chol =
            Cholesky::<f64, Dyn>::new(s.clone()).ok_or_else(|| MpcError::NotPositiveDefinite {
                what: "R + BᵀPB",
                min_eigenvalue: min_eigenvalue(&s),
            })?;
        let k = -chol.solve(&bpa);
        let a_cl = self.a + self.b * &k;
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
        Ok(fro(&res) / scale)
    }

    /// One Newton step `P + ΔP`, `ΔP − A_clᵀ ΔP A_cl = Res(P)`; None if `A_cl` is not stable.
    fn newton_step(&self, p: &DMatrix<f64>) -> Result<Option<DMatrix<f64>>, MpcError> {
        let (a_cl, _) = self.gain(p)?;
        let res = self.residual_matrix(p)?;
        Ok(stein(&a_cl, &res, 100).map(|dp| {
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
            let Some(p) = stein(&a_cl, &rhs, 200) else {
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
        Err(MpcError::NoConvergence {
            iterations: max_iterations,
            residual,
        })
    }
}

/// Smith doubling for the Stein equation `X − AᵀXA = M`: `X = Σ_k (Aᵀ)^k M A^k`.
/// None if `A` is not Schur stable (the series does not settle).
fn stein(a: &DMatrix<f64>, m: &DMatrix<f64>, max_iterations: usize) -> Option<DMatrix<f64>> {
    let mut x = m.clone();
    let mut ak = a.clone();
    for _ in 0..max_iterations {
        let term = ak.transpose() * &x * &ak;
        x += &term;
        if !x.iter().all(|v| v.is_finite()) {
            return None;
        }
        if fro(&term) <= f64::EPSILON * fro(&x) || fro(&ak) <= f64::EPSILON {
            symmetrize(&mut x);
            return Some(x);
        }
        ak = &ak * &ak;
    }
    None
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
        // Rotation A, Q = 0: P = 0 leaves the unit-circle modes in the closed loop.
        let (s, c) = 0.3_f64.sin_cos();
        let a = DMatrix::from_row_slice(2, 2, &[c, -s, s, c]);
        let b = DMatrix::identity(2, 2);
        let err = solve_dare(&a, &b, &DMatrix::zeros(2, 2), &DMatrix::identity(2, 2)).unwrap_err();
        // A rotation's eigenvalues have modulus 1 to roundoff (measured exactly 1).
        assert!(
            matches!(
                err,
                MpcError::NoStabilizingSolution { spectral_radius }
                    if (spectral_radius - 1.0).abs() <= 4.0 * EPS
            ),
            "{err:?}"
        );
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
            matches!(err, MpcError::NoConvergence { iterations: 2, residual } if residual.is_nan()),
            "{err:?}"
        );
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
