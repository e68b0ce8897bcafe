//! Condensed prediction `X = A_bar x_k + B_bar U + d_bar`.

use nalgebra::{DMatrix, DVector};

use crate::limits::{check_horizon, prediction_bytes, CONDENSED_HINT};
use crate::linalg::{check_finite_m, check_len, check_square, shape};
use crate::MpcError;
use recede_linalg::{self as dense, View};

pub use recede_zoh::Stage;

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

/// `0 < horizon ≤ MAX_HORIZON`, and `A_bar`, `B_bar`, `d_bar` within the memory budget.
fn check_prediction_size(nx: usize, nu: usize, horizon: usize) -> Result<(), MpcError> {
    check_horizon(horizon)?;
    prediction_bytes(nx, nu, horizon).check("the prediction", (nx, nu, horizon), CONDENSED_HINT)
}

/// Whether every entry is finite; a branch-free fold (so that it vectorizes): the
/// per-step update checks N·(nx² + nx·nu + nx) entries.
pub(crate) fn all_finite(v: &[f64]) -> bool {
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
    ///
    /// Errors: bad shapes or entries of `A`, `B`; `horizon` 0 or above
    /// [`MAX_HORIZON`](crate::MAX_HORIZON); buffers above
    /// [`MAX_WORKSPACE_BYTES`](crate::MAX_WORKSPACE_BYTES) ([`MpcError::TooMuchMemory`]);
    /// [`MpcError::Overflow`] when `A^N` leaves the range of f64.
    pub fn lti(a: &DMatrix<f64>, b: &DMatrix<f64>, horizon: usize) -> Result<Self, MpcError> {
        let (nx, nu) = check_model(a, b)?;
        check_prediction_size(nx, nu, horizon)?;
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
        let pred = Self {
            a_bar,
            b_bar,
            d_bar: DVector::zeros(n * nx),
        };
        pred.check_finite()?;
        Ok(pred)
    }

    /// LTV prediction; `stages[i]` is the model of step `k+i → k+i+1`, so the horizon is
    /// `stages.len()`.
    ///
    /// Row block `i` is `A_{k+i}` times row block `i − 1` (plus `B_{k+i}` on the diagonal,
    /// `d_{k+i}` in `d_bar`): N block-row products, no matrix powers.
    ///
    /// Errors as [`Prediction::lti`], for the stages.
    pub fn ltv(stages: &[Stage]) -> Result<Self, MpcError> {
        let (nx, nu) = check_stages(stages)?;
        let n = stages.len();
        check_prediction_size(nx, nu, n)?;
        let mut pred = Self {
            a_bar: DMatrix::zeros(n * nx, nx),
            b_bar: DMatrix::zeros(n * nx, n * nu),
            d_bar: DVector::zeros(n * nx),
        };
        pred.fill_ltv(stages, nx, nu);
        pred.check_finite()?;
        Ok(pred)
    }

    /// Finite input, non-finite product: `Φ` overflowed over the horizon.
    fn check_finite(&self) -> Result<(), MpcError> {
        let finite = |v: &[f64]| all_finite(v);
        if finite(self.a_bar.as_slice())
            && finite(self.b_bar.as_slice())
            && finite(self.d_bar.as_slice())
        {
            Ok(())
        } else {
            Err(MpcError::Overflow {
                what: "the prediction (products A_{k+N−1}⋯A_k)",
                hint: "the model grows by more than 1e308 over the horizon: shorten the \
                       horizon or check A for wrong units or sample time",
            })
        }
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
    ///
    /// The fields are public: their shapes are checked against each other first.
    pub fn predict(&self, x: &DVector<f64>, u: &DVector<f64>) -> Result<DVector<f64>, MpcError> {
        let rows = self.a_bar.nrows();
        if self.b_bar.nrows() != rows {
            return Err(MpcError::DimensionMismatch {
                what: "b_bar",
                expected: (rows, self.b_bar.ncols()),
                got: shape(&self.b_bar),
            });
        }
        check_len("d_bar", &self.d_bar, rows)?;
        check_len("x", x, self.nx())?;
        check_len("U", u, self.b_bar.ncols())?;
        let mut out = self.d_bar.clone();
        out.gemv(1.0, &self.a_bar, x, 1.0);
        out.gemv(1.0, &self.b_bar, u, 1.0);
        Ok(out)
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
            recede_zoh::ZohError::DimensionMismatch { what: "d", .. }
        ));
    }
}
