//! ZOH of a mechanical system in tangent space by its second-order power recurrence.
//!
//! Every linearization of `q̈ = f(q, q̇, τ)` with state `x = (q, v)` has
//!
//! ```text
//! Ac = [[0, I], [Aq, Av]],   Bc = [[0], [Bv]],   c = [0; cv]        (nv + nv rows)
//! ```
//!
//! With `X = M·Ts` the augmented matrix of the crate docs, the first `nv` rows of `X` are
//! `Ts·[0, I, 0]`, and the rows of the inputs are zero. Write `Z_k` for rows `nv..2nv` of
//! `X^k` (`nv × W`, `W = 2nv + nu (+1)`). Rows `0..nv` of `X^k` are then `Ts·Z_{k−1}`, and
//!
//! ```text
//! Z_0 = [0, I, 0],   Z_1 = Ts·[Aq, Av, Bv, cv],
//! Z_k = (Ts²·Aq) Z_{k−2} + (Ts·Av) Z_{k−1}            (k ≥ 2),
//! e^X = I + Σ_{k≥1} X^k / k!:   rows 0..nv  = [I, 0, 0] + Σ_{k≥1} Ts·Z_{k−1} / k!,
//!                               rows nv..2nv = [0, I, 0] + Σ_{k≥1} Z_k / k!.
//! ```
//!
//! One power costs `2·nv²·W` multiply-adds instead of the `2nv·W²` of a dense product of the
//! augmented matrix, and the Taylor sum needs no linear solve.
//!
//! ## Degree
//!
//! With `Y_k` the first `2nv` rows of `X^k` and `ρ = ‖Ts·Ac‖₁`, `Y_{k+1} = (Ts·Ac)·Y_k` for
//! `k ≥ 1`, so the tail after degree `m` is bounded column by column:
//!
//! ```text
//! ‖Σ_{k>m} Y_k e_j / k!‖₁ ≤ ρ·‖Y_m e_j‖₁ / (m + 1)! / (1 − ρ/(m + 2)).
//! ```
//!
//! The sum stops at the first `m ≥ 2` at which this bound is at most `u = 2⁻⁵³` times the
//! 1-norm of column `j` of the partial sum, for every column: each column of `A`, `B` and
//! `d` is truncated below the unit roundoff relative to itself. The terms are
//! summed from the largest; for `ρ ≤ 1` each is at most `ρ^k/k!` times the first, so
//! the rounding error of the sum stays within a few units of roundoff of `e^ρ` (≤ e). For
//! `ρ > 1` (or input without the blocks above) [`SecondOrderZoh`] runs the general
//! [`crate::Zoh`] instead: scaling and squaring is what keeps large norms accurate.
//!
//! At the Panda's size and 1 kHz (`nv = nu = 7`, `ρ ≈ 0.11`, `‖(Ts·Ac)²‖₁^½ ≈ 0.011`) the
//! sum stops at `m = 6` or 7.

use nalgebra::{DMatrix, DVector};

use crate::expm::{all_finite, check_shape, MAX_NORM};
use crate::{augmented_size, check_dimension, check_inputs, Discretize, Zoh, ZohError};

/// Largest `ρ = ‖Ts·Ac‖₁` summed by the power recurrence (above: the general [`Zoh`]).
const RHO_MAX: f64 = 1.0;
/// Degree cap: `1/30! < 2⁻⁵³·1e-16`, far below what `ρ ≤ 1` needs (about 18).
const MAX_DEGREE: usize = 30;
/// Unit roundoff of f64.
const UNIT_ROUNDOFF: f64 = f64::EPSILON / 2.0;

/// Allocation-free ZOH workspace for mechanical systems, `nx = 2·nv` states and `nu` inputs
/// (see the module docs of [`crate::second_order`] for the recurrence).
///
/// The result is the ZOH of the given `(Ac, Bc, c)` whatever their blocks: input that does not
/// have the second-order form (top blocks exactly `0`, `I`, `0`, `0`), or has
/// `‖Ts·Ac‖₁ > 1`, goes through the general [`Zoh`], and [`SecondOrderZoh::last_degree`]
/// says which path ran.
///
/// ```
/// use recede_zoh::{nalgebra::{dmatrix, DMatrix}, Discretize, SecondOrderZoh, Zoh};
///
/// // A damped pendulum about its lower equilibrium: q̈ = −9.81 q − 0.5 q̇ + τ / 0.3.
/// let ac = dmatrix![0.0, 1.0; -9.81, -0.5];
/// let bc = dmatrix![0.0; 1.0 / 0.3];
/// let (mut a, mut b) = (DMatrix::zeros(2, 2), DMatrix::zeros(2, 1));
/// let mut zoh = SecondOrderZoh::new(1, 1)?;
/// zoh.discretize_into(&ac, &bc, 0.001, &mut a, &mut b)?;
/// assert!(zoh.last_degree().is_some()); // the power recurrence ran
///
/// let (mut a_pade, mut b_pade) = (DMatrix::zeros(2, 2), DMatrix::zeros(2, 1));
/// Zoh::new(2, 1)?.discretize_into(&ac, &bc, 0.001, &mut a_pade, &mut b_pade)?;
/// // Both within a few units of roundoff of e^{Ac·Ts} (measured: 1.1e-16 and 8.7e-19 apart).
/// assert!((&a - &a_pade).amax() < 3.3e-16 && (&b - &b_pade).amax() < 1e-18);
/// # Ok::<(), recede_zoh::ZohError>(())
/// ```
#[derive(Debug, Clone)]
pub struct SecondOrderZoh {
    nv: usize,
    nu: usize,
    /// Rows per column of the work buffers: `nv` rounded up to a multiple of 4 (the rows
    /// past `nv` stay zero), so that every column is whole 4-wide vectors.
    ld: usize,
    /// `Ts²·Aq` and `Ts·Av`, `ld × nv`.
    aq: Vec<f64>,
    av: Vec<f64>,
    /// `Z_{k−2}`, `Z_{k−1}`, `Z_k` in turn, `ld × W` each.
    z: [Vec<f64>; 3],
    /// Rows `0..nv` and `nv..2nv` of the partial sum, `ld × W` each.
    top: Vec<f64>,
    bottom: Vec<f64>,
    /// Degree of the last call (`None`: the general ZOH ran).
    degree: Option<usize>,
    general: Zoh,
}

impl SecondOrderZoh {
    /// Allocates a workspace for `2·nv` states (`nv` positions, `nv` velocities) and `nu`
    /// inputs.
    ///
    /// Errors: [`ZohError::TooLarge`] when `2·nv + nu + 1 > MAX_DIMENSION`
    /// ([`crate::MAX_DIMENSION`]).
    pub fn new(nv: usize, nu: usize) -> Result<Self, ZohError> {
        let w = check_dimension("2·nv + nu + 1", augmented_size(nv.saturating_mul(2), nu))?;
        // nv < w ≤ MAX_DIMENSION: none of the products below overflows.
        let ld = nv.div_ceil(4) * 4;
        let general = Zoh::new(2 * nv, nu)?;
        Ok(Self {
            nv,
            nu,
            ld,
            aq: vec![0.0; ld * nv],
            av: vec![0.0; ld * nv],
            z: [vec![0.0; ld * w], vec![0.0; ld * w], vec![0.0; ld * w]],
            top: vec![0.0; ld * w],
            bottom: vec![0.0; ld * w],
            degree: None,
            general,
        })
    }

    /// Number of velocities (half the states).
    pub fn nv(&self) -> usize {
        self.nv
    }

    /// Taylor degree `m` of the last successful call, or `None` if it ran the general
    /// [`Zoh`] (no second-order form, or `‖Ts·Ac‖₁ > 1`).
    pub fn last_degree(&self) -> Option<usize> {
        self.degree
    }

    /// Whether `(ac, bc, c)` has the second-order blocks `[[0, I], ·]`, `[0; ·]`, `[0; ·]`.
    fn is_second_order(
        &self,
        ac: &DMatrix<f64>,
        bc: &DMatrix<f64>,
        c: Option<&DVector<f64>>,
    ) -> bool {
        let nv = self.nv;
        let top_ac = (0..nv).all(|j| {
            let (q_col, v_col) = (
                &ac.as_slice()[j * 2 * nv..],
                &ac.as_slice()[(nv + j) * 2 * nv..],
            );
            (0..nv).all(|i| q_col[i] == 0.0 && v_col[i] == if i == j { 1.0 } else { 0.0 })
        });
        let top_bc = (0..self.nu).all(|j| {
            bc.as_slice()[j * 2 * nv..j * 2 * nv + nv]
                .iter()
                .all(|x| *x == 0.0)
        });
        let top_c = c.is_none_or(|c| c.as_slice()[..nv].iter().all(|x| *x == 0.0));
        top_ac && top_bc && top_c
    }

    /// The power recurrence into `top`/`bottom`; `false` (nothing to use) when the input
    /// needs the general ZOH or the sum is not finite.
    fn run(
        &mut self,
        ac: &DMatrix<f64>,
        bc: &DMatrix<f64>,
        c: Option<&DVector<f64>>,
        ts: f64,
    ) -> bool {
        self.degree = None;
        let (nv, nu, ld) = (self.nv, self.nu, self.ld);
        if nv == 0 || !self.is_second_order(ac, bc, c) {
            return false;
        }
        let nx = 2 * nv;
        let w = nx + nu + usize::from(c.is_some());
        let ac = ac.as_slice();
        // ρ = ‖Ts·Ac‖₁: columns q hold Ts·Aq, columns v hold Ts·(I; Av).
        let mut rho: f64 = 0.0;
        for j in 0..nx {
            let col = &ac[j * nx + nv..j * nx + nx];
            let sum: f64 =
                col.iter().map(|x| x.abs()).sum::<f64>() + if j >= nv { 1.0 } else { 0.0 };
            rho = rho.max(ts * sum);
        }
        // Inputs are finite, so ρ is a number (possibly +∞).
        if rho > RHO_MAX || beyond_norm_limit(nv, ts, ac, bc.as_slice(), c) {
            return false;
        }
        let ts2 = ts * ts;
        for j in 0..nv {
            for i in 0..nv {
                self.aq[i + j * ld] = ts2 * ac[nv + i + j * nx];
                self.av[i + j * ld] = ts * ac[nv + i + (nv + j) * nx];
            }
        }
        // Z_0 = [0, I, 0]; Z_1 = Ts·[Aq, Av, Bv, cv].
        let [z0, z1, _] = &mut self.z;
        z0[..ld * w].fill(0.0);
        z1[..ld * w].fill(0.0);
        for i in 0..nv {
            z0[i + (nv + i) * ld] = 1.0;
        }
        let bc = bc.as_slice();
        for j in 0..w {
            let src = if j < nx {
                &ac[j * nx + nv..j * nx + nx]
            } else if j < nx + nu {
                &bc[(j - nx) * nx + nv..(j - nx) * nx + nx]
            } else if let Some(c) = c {
                &c.as_slice()[nv..nx]
            } else {
                // w has the affine column only with c.
                break;
            };
            for (dst, x) in z1[j * ld..j * ld + nv].iter_mut().zip(src) {
                *dst = ts * x;
            }
        }
        // Degree 1: top = [I, 0, 0] + Ts·Z_0, bottom = [0, I, 0] + Z_1.
        self.top[..ld * w].fill(0.0);
        for i in 0..nv {
            self.top[i + i * ld] = 1.0;
            self.top[i + (nv + i) * ld] = ts;
        }
        self.bottom[..ld * w].copy_from_slice(&z1[..ld * w]);
        for i in 0..nv {
            self.bottom[i + (nv + i) * ld] += 1.0;
        }
        // z[older], z[newer]: Z_{k−2}, Z_{k−1}; the third buffer receives Z_k.
        let (mut older, mut newer) = (0, 1);
        let mut factorial = 1.0;
        for k in 2..=MAX_DEGREE {
            factorial *= k as f64;
            let next = 3 - older - newer;
            let [a, b, c] = &mut self.z;
            let (zm2, zm1, zk) = match (older, newer) {
                (0, 1) => (&*a, &*b, c),
                (1, 2) => (&*b, &*c, a),
                (2, 0) => (&*c, &*a, b),
                _ => unreachable!("the buffers rotate 0, 1, 2"),
            };
            let coef = 1.0 / factorial;
            let term = Term {
                coef_top: ts * coef,
                coef,
                tail_factor: rho / (k + 1) as f64 / (1.0 - rho / (k + 2) as f64),
            };
            recede_linalg::two_products_padded(nv, ld, w, &self.aq, &self.av, zm2, zm1, zk);
            let all = ..ld * w;
            add_term(
                term,
                &zm1[all],
                &zk[all],
                &mut self.top[all],
                &mut self.bottom[all],
            );
            if converged(ld, w, term, zm1, zk, &self.top, &self.bottom) {
                self.degree = Some(k);
                break;
            }
            older = newer;
            newer = next;
        }
        // Finite input can still overflow (Bc near f64::MAX): the general ZOH reports it.
        if !(all_finite(&self.top[..ld * w]) && all_finite(&self.bottom[..ld * w])) {
            self.degree = None;
        }
        self.degree.is_some()
    }

    /// Copies the sum into `A`, `B` (and `d`).
    fn write(&self, a: &mut DMatrix<f64>, b: &mut DMatrix<f64>, d: Option<&mut DVector<f64>>) {
        let (nv, nu, ld) = (self.nv, self.nu, self.ld);
        let nx = 2 * nv;
        let column = |j: usize, out: &mut [f64]| {
            out[..nv].copy_from_slice(&self.top[j * ld..j * ld + nv]);
            out[nv..].copy_from_slice(&self.bottom[j * ld..j * ld + nv]);
        };
        for (j, col) in a.as_mut_slice().chunks_exact_mut(nx).enumerate() {
            column(j, col);
        }
        for (j, col) in b.as_mut_slice().chunks_exact_mut(nx).take(nu).enumerate() {
            column(nx + j, col);
        }
        if let Some(d) = d {
            column(nx + nu, d.as_mut_slice());
        }
    }
}

/// The power recurrence when `(Ac, Bc, c)` has the second-order form and `‖Ts·Ac‖₁ ≤ 1`, the
/// general [`Zoh`] otherwise.
impl Discretize for SecondOrderZoh {
    fn nx(&self) -> usize {
        2 * self.nv
    }

    fn nu(&self) -> usize {
        self.nu
    }

    fn discretize_into(
        &mut self,
        ac: &DMatrix<f64>,
        bc: &DMatrix<f64>,
        ts: f64,
        a: &mut DMatrix<f64>,
        b: &mut DMatrix<f64>,
    ) -> Result<(), ZohError> {
        check_inputs(2 * self.nv, self.nu, ac, bc, None, ts, a, b)?;
        if self.run(ac, bc, None, ts) {
            self.write(a, b, None);
            Ok(())
        } else {
            self.general.exponentiate(ac, bc, None, ts, a, b, None)
        }
    }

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
    ) -> Result<(), ZohError> {
        let nx = 2 * self.nv;
        check_shape("c", c, (nx, 1))?;
        check_shape("d (output)", d, (nx, 1))?;
        check_inputs(2 * self.nv, self.nu, ac, bc, Some(c), ts, a, b)?;
        if self.run(ac, bc, Some(c), ts) {
            self.write(a, b, Some(d));
            Ok(())
        } else {
            self.general
                .exponentiate(ac, bc, Some(c), ts, a, b, Some(d))
        }
    }
}

/// Whether the augmented `X = M·Ts` has a 1-norm or ∞-norm above the general ZOH's limit
/// (2⁵⁰, input no physical model produces): it then reports the overflow.
fn beyond_norm_limit(nv: usize, ts: f64, ac: &[f64], bc: &[f64], c: Option<&DVector<f64>>) -> bool {
    let nx = 2 * nv;
    let inputs = bc.chunks_exact(nx).chain(c.map(|c| c.as_slice()));
    let column_max = inputs
        .map(|col| ts * col.iter().map(|x| x.abs()).sum::<f64>())
        .fold(0.0, f64::max);
    let row_max = (nv..nx)
        .map(|i| {
            let row = |m: &[f64]| m.iter().skip(i).step_by(nx).map(|x| x.abs()).sum::<f64>();
            ts * (row(ac) + row(bc) + c.map_or(0.0, |c| c[i].abs()))
        })
        .fold(ts, f64::max);
    !(column_max <= MAX_NORM && row_max <= MAX_NORM)
}

/// The coefficients of the degree-k term `[coef_top·Z_{k−1}; coef·Z_k]` (`coef = 1/k!`,
/// `coef_top = Ts/k!`), and `ρ/(k+1)/(1 − ρ/(k+2))`, which turns its norm into the bound
/// on the tail.
#[derive(Clone, Copy)]
pub(crate) struct Term {
    coef_top: f64,
    coef: f64,
    tail_factor: f64,
}

recede_linalg::multiversion! {
    avx2 =>
    /// Adds the degree-k term to the sums: `top += coef_top·Z_{k−1}`, `bottom += coef·Z_k`.
    fn add_term(term: Term, z_top: &[f64], z_bottom: &[f64], top: &mut [f64], bottom: &mut [f64]) {
        for (t, z) in top.iter_mut().zip(z_top) {
            *t += term.coef_top * z;
        }
        for (b, z) in bottom.iter_mut().zip(z_bottom) {
            *b += term.coef * z;
        }
    }
}

/// `Σ |x_i|` of a column padded to whole 4-wide vectors (four partial sums).
#[inline(always)]
fn column_abs_sum(x: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    for chunk in x.chunks_exact(4) {
        for l in 0..4 {
            acc[l] += chunk[l].abs();
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

recede_linalg::multiversion! {
    avx2 =>
    /// Whether every column's tail bound `tail_factor·‖term e_j‖₁` (the degree-k term is
    /// `[coef_top·Z_{k−1}; coef·Z_k]`) is at most `u·‖sum e_j‖₁`; stops at the first column
    /// that is not there yet.
    fn converged(ld: usize, w: usize, term: Term, zm1: &[f64], zk: &[f64], top: &[f64], bottom: &[f64]) -> bool {
        (0..w).all(|j| {
            let r = j * ld..(j + 1) * ld;
            let norm_term = term.coef_top * column_abs_sum(&zm1[r.clone()])
                + term.coef * column_abs_sum(&zk[r.clone()]);
            let norm_sum = column_abs_sum(&top[r.clone()]) + column_abs_sum(&bottom[r]);
            term.tail_factor * norm_term <= UNIT_ROUNDOFF * norm_sum
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const EPS: f64 = f64::EPSILON;

    /// A mechanical model `Ac = [[0, I], [Aq, Av]]`, `Bc = [[0], [Bv]]`, `c = [0; cv]`, with
    /// `Aq` of scale `stiffness` and `Av` of scale `√stiffness` (an arm's gravity and damping
    /// terms over its inertia) and `Bv` of scale 50 (an inverse inertia).
    fn mechanical(
        nv: usize,
        nu: usize,
        stiffness: f64,
        rng: &mut ChaCha8Rng,
    ) -> (DMatrix<f64>, DMatrix<f64>, DVector<f64>) {
        let mut u = |r, c, s: f64| DMatrix::from_fn(r, c, |_, _| s * rng.random_range(-1.0..1.0));
        let nx = 2 * nv;
        let mut ac = DMatrix::zeros(nx, nx);
        ac.view_mut((0, nv), (nv, nv)).fill_with_identity();
        ac.view_mut((nv, 0), (nv, nv))
            .copy_from(&u(nv, nv, stiffness));
        ac.view_mut((nv, nv), (nv, nv))
            .copy_from(&u(nv, nv, stiffness.sqrt()));
        let mut bc = DMatrix::zeros(nx, nu);
        bc.view_mut((nv, 0), (nv, nu)).copy_from(&u(nv, nu, 50.0));
        let mut c = DVector::zeros(nx);
        c.rows_mut(nv, nv).copy_from(&u(nv, 1, 2.0));
        (ac, bc, c)
    }

    fn norm1(m: &DMatrix<f64>) -> f64 {
        m.column_iter().map(|c| c.abs().sum()).fold(0.0, f64::max)
    }

    /// The dense Taylor series of the whole augmented matrix (no structure used), summed until
    /// the terms stop contributing: for `‖X‖₁ ≤ 1` a reference within a few units of roundoff.
    fn dense_taylor(
        ac: &DMatrix<f64>,
        bc: &DMatrix<f64>,
        c: &DVector<f64>,
        ts: f64,
    ) -> DMatrix<f64> {
        let (nx, nu) = (ac.nrows(), bc.ncols());
        let n = nx + nu + 1;
        let mut x = DMatrix::zeros(n, n);
        x.view_mut((0, 0), (nx, nx)).copy_from(&(ac * ts));
        x.view_mut((0, nx), (nx, nu)).copy_from(&(bc * ts));
        x.view_mut((0, nx + nu), (nx, 1)).copy_from(&(c * ts));
        let (mut sum, mut term) = (DMatrix::identity(n, n), DMatrix::identity(n, n));
        for k in 1..200 {
            term = &term * &x / k as f64;
            sum += &term;
            if term.amax() == 0.0 || term.amax() < 1e-40 * sum.amax() {
                break;
            }
        }
        sum
    }

    struct Out {
        a: DMatrix<f64>,
        b: DMatrix<f64>,
        d: DVector<f64>,
    }

    fn outputs(nv: usize, nu: usize) -> Out {
        Out {
            a: DMatrix::zeros(2 * nv, 2 * nv),
            b: DMatrix::zeros(2 * nv, nu),
            d: DVector::zeros(2 * nv),
        }
    }

    /// Relative 1-norm error of each column, the largest.
    fn column_error(got: &DMatrix<f64>, want: &DMatrix<f64>) -> f64 {
        got.column_iter()
            .zip(want.column_iter())
            .map(|(g, w)| (g - w).abs().sum() / w.abs().sum().max(f64::MIN_POSITIVE))
            .fold(0.0, f64::max)
    }

    /// Every column of `A`, `B` and `d` against the dense Taylor series and the general
    /// (Padé) ZOH, for `ρ = ‖Ts·Ac‖₁` from 1e-4 to 1 and sizes that take every kernel (4, 8,
    /// 12 and 16 rows per column, and the general one past 16).
    #[test]
    fn every_column_matches_the_dense_series_and_the_pade_zoh() {
        let mut rng = ChaCha8Rng::seed_from_u64(90);
        let mut worst: f64 = 0.0;
        let mut degrees = std::collections::BTreeSet::new();
        for (case, nv) in [1, 2, 3, 4, 5, 7, 8, 9, 12, 13, 16, 17, 20]
            .into_iter()
            .cycle()
            .take(52)
            .enumerate()
        {
            let nu = 1 + case % (nv + 1);
            let (ac, bc, c) = mechanical(nv, nu, 10f64.powi((case % 4) as i32), &mut rng);
            let rho = 10f64.powf(-4.0 + 4.0 * (case % 13) as f64 / 12.0);
            let ts = rho / norm1(&(&ac * 1.0));
            let reference = dense_taylor(&ac, &bc, &c, ts);
            let nx = 2 * nv;
            let mut zoh = SecondOrderZoh::new(nv, nu).expect("small size");
            let mut o = outputs(nv, nu);
            zoh.discretize_affine_into(&ac, &bc, &c, ts, &mut o.a, &mut o.b, &mut o.d)
                .expect("finite");
            degrees.insert(zoh.last_degree().expect("the recurrence ran"));
            let mut general = outputs(nv, nu);
            Zoh::new(nx, nu)
                .expect("small size")
                .discretize_affine_into(
                    &ac,
                    &bc,
                    &c,
                    ts,
                    &mut general.a,
                    &mut general.b,
                    &mut general.d,
                )
                .expect("finite");
            let d = DMatrix::from_column_slice(nx, 1, o.d.as_slice());
            for (got, want, pade, what) in [
                (
                    &o.a,
                    reference.view((0, 0), (nx, nx)).into_owned(),
                    &general.a,
                    "A",
                ),
                (
                    &o.b,
                    reference.view((0, nx), (nx, nu)).into_owned(),
                    &general.b,
                    "B",
                ),
                (
                    &d,
                    reference.view((0, nx + nu), (nx, 1)).into_owned(),
                    &DMatrix::from_column_slice(nx, 1, general.d.as_slice()),
                    "d",
                ),
            ] {
                let err = column_error(got, &want);
                worst = worst.max(err);
                // Truncation ≤ u per column by construction. Rounding: each sum adds ≤ 12
                // terms decaying like ρ^k/k! (together ≤ e^ρ − 1 ≤ 1.8 times the first),
                // a few u per column for this sum and for the reference alike, which 16ε
                // covers. Measured worst 0.19ε (B); held to 3× that.
                assert!(
                    err <= 0.6 * EPS,
                    "case {case} (nv {nv}, ρ {rho:e}): {what} off by {err:e}"
                );
                // The Padé ZOH has its own rounding (products, LU solve): measured worst 2.5ε.
                let pade_err = column_error(got, pade);
                assert!(
                    pade_err <= 8.0 * EPS,
                    "case {case}: {what} vs Padé {pade_err:e}"
                );
            }
            // Without the affine term (whose column can need a higher degree): A and B as
            // accurate.
            let mut no_drift = outputs(nv, nu);
            zoh.discretize_into(&ac, &bc, ts, &mut no_drift.a, &mut no_drift.b)
                .expect("finite");
            let (ra, rb) = (
                reference.view((0, 0), (nx, nx)).into_owned(),
                reference.view((0, nx), (nx, nu)).into_owned(),
            );
            let err = column_error(&no_drift.a, &ra).max(column_error(&no_drift.b, &rb));
            // Measured worst 0.19ε, as with c.
            assert!(err <= 0.6 * EPS, "case {case}, c = 0: off by {err:e}");
        }
        assert!(degrees.len() >= 6, "degrees {degrees:?}");
        eprintln!(
            "worst column error {worst:e} (u = {:e}), degrees {degrees:?}",
            EPS / 2.0
        );
    }

    /// The lesson's double integrator: the series ends after `Ts²/2`, exactly.
    #[test]
    fn double_integrator_is_the_lesson_exactly() {
        let (ts, inertia) = (0.02, 1.0);
        let ac = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let bc = DMatrix::from_row_slice(2, 1, &[0.0, 1.0 / inertia]);
        let mut o = outputs(1, 1);
        let mut zoh = SecondOrderZoh::new(1, 1).expect("small size");
        zoh.discretize_into(&ac, &bc, ts, &mut o.a, &mut o.b)
            .expect("finite");
        assert_eq!(o.a, DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0]));
        assert_eq!(
            o.b,
            DMatrix::from_row_slice(2, 1, &[ts * ts / (2.0 * inertia), ts / inertia])
        );
        assert_eq!(zoh.last_degree(), Some(3));
    }

    /// Input without the second-order blocks, or with `ρ > 1`, runs the general ZOH: the same
    /// bits as [`Zoh`], and `last_degree` says so.
    #[test]
    fn other_input_runs_the_general_zoh_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(91);
        let (nv, nu) = (3, 2);
        let (ac, bc, c) = mechanical(nv, nu, 10.0, &mut rng);
        let ts_small = 0.5 / norm1(&ac);
        let mut cases = vec![(ac.clone(), bc.clone(), c.clone(), 2.0 / norm1(&ac), "ρ = 2")];
        let mut off = ac.clone();
        off[(0, 0)] = 1e-300;
        cases.push((off, bc.clone(), c.clone(), ts_small, "Ac[0, 0] ≠ 0"));
        let mut scaled = ac.clone();
        scaled[(1, nv + 1)] = 1.0 + EPS;
        cases.push((
            scaled,
            bc.clone(),
            c.clone(),
            ts_small,
            "top-right block ≠ I",
        ));
        let mut actuated = bc.clone();
        actuated[(0, 1)] = 0.5;
        cases.push((ac.clone(), actuated, c.clone(), ts_small, "Bc[0, 1] ≠ 0"));
        let mut drift = c.clone();
        drift[nv - 1] = 0.1;
        cases.push((ac.clone(), bc.clone(), drift, ts_small, "c[nv − 1] ≠ 0"));
        for (ac, bc, c, ts, what) in cases {
            let mut zoh = SecondOrderZoh::new(nv, nu).expect("small size");
            let (mut o, mut g) = (outputs(nv, nu), outputs(nv, nu));
            zoh.discretize_affine_into(&ac, &bc, &c, ts, &mut o.a, &mut o.b, &mut o.d)
                .expect("finite");
            assert_eq!(zoh.last_degree(), None, "{what}");
            Zoh::new(2 * nv, nu)
                .expect("small size")
                .discretize_affine_into(&ac, &bc, &c, ts, &mut g.a, &mut g.b, &mut g.d)
                .expect("finite");
            assert_eq!((o.a, o.b, o.d), (g.a, g.b, g.d), "{what}");
        }
    }

    /// The baseline build and the AVX2 one round alike (no FMA contraction in either).
    #[test]
    fn avx2_and_baseline_kernels_round_alike() {
        if !crate::tests::avx2_or_say_skipped("second_order::avx2_and_baseline_kernels_round_alike")
        {
            return;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(92);
        for nv in [2, 7, 13, 17] {
            let (ac, bc, c) = mechanical(nv, nv, 100.0, &mut rng);
            let ts = 0.3 / norm1(&ac);
            let run = || {
                let mut o = outputs(nv, nv);
                SecondOrderZoh::new(nv, nv)
                    .expect("small size")
                    .discretize_affine_into(&ac, &bc, &c, ts, &mut o.a, &mut o.b, &mut o.d)
                    .expect("finite");
                (o.a, o.b, o.d)
            };
            let fast = run();
            assert_eq!(fast, recede_linalg::with_portable_kernels(run), "nv {nv}");
        }
    }

    /// Bad input gets the errors of [`Zoh`] (variant and fields), and the outputs stay
    /// untouched; a sum that overflows goes to the general ZOH, which reports it.
    #[test]
    fn errors_are_those_of_the_general_zoh() {
        let mut rng = ChaCha8Rng::seed_from_u64(93);
        let (nv, nu) = (2, 2);
        let (ac, bc, c) = mechanical(nv, nu, 1.0, &mut rng);
        let mut nan = ac.clone();
        nan[(3, 1)] = f64::NAN;
        let mut huge = bc.clone();
        huge[(3, 0)] = f64::MAX;
        let wrong = DMatrix::zeros(3, 3);
        let run = |ac: &DMatrix<f64>, bc: &DMatrix<f64>, c: &DVector<f64>, ts: f64| {
            let mut o = outputs(nv, nu);
            o.a.fill(7.0);
            let ours = SecondOrderZoh::new(nv, nu)
                .expect("small size")
                .discretize_affine_into(ac, bc, c, ts, &mut o.a, &mut o.b, &mut o.d);
            assert!(o.a.iter().all(|x| *x == 7.0), "outputs written on error");
            let mut g = outputs(nv, nu);
            let general = Zoh::new(2 * nv, nu)
                .expect("small size")
                .discretize_affine_into(ac, bc, c, ts, &mut g.a, &mut g.b, &mut g.d);
            (
                ours.expect_err("bad input"),
                general.expect_err("bad input"),
            )
        };
        let (ours, general) = run(&ac, &bc, &c, 0.0);
        assert_eq!(ours, ZohError::InvalidSampleTime { ts: 0.0 });
        assert_eq!(general, ours);
        for err in <[ZohError; 2]>::from(run(&ac, &bc, &c, f64::NAN)) {
            assert!(
                matches!(err, ZohError::InvalidSampleTime { ts } if ts.is_nan()),
                "{err:?}"
            );
        }
        let (ours, general) = run(&nan, &bc, &c, 0.01);
        assert_eq!(
            ours,
            ZohError::NonFinite {
                what: "ac",
                row: 3,
                col: 1
            }
        );
        assert_eq!(general, ours);
        let (ours, general) = run(&wrong, &bc, &c, 0.01);
        assert_eq!(
            ours,
            ZohError::DimensionMismatch {
                what: "ac",
                expected: (4, 4),
                got: (3, 3)
            }
        );
        assert_eq!(general, ours);
        let (ours, general) = run(&ac, &bc, &DVector::zeros(3), 0.01);
        assert_eq!(
            ours,
            ZohError::DimensionMismatch {
                what: "c",
                expected: (4, 1),
                got: (3, 1)
            }
        );
        assert_eq!(general, ours);
        // Bc[3, 0] = f64::MAX: the sum is not finite, and the general ZOH reports the
        // overflow with the 1-norm of Ts·[Bc; 0] (≈ Ts·f64::MAX, +∞ once that overflows).
        for ts in [1e-3, 0.3, 3.0] {
            let (ours, general) = run(&ac, &huge, &c, ts);
            assert_eq!(ours, general, "ts {ts}");
            match ours {
                ZohError::Overflow { norm_ts } => {
                    assert!(
                        norm_ts >= ts * f64::MAX * (1.0 - 1e-12),
                        "ts {ts}: {norm_ts:e}"
                    )
                }
                other => panic!("ts {ts}: {other:?}"),
            }
        }
    }
}
