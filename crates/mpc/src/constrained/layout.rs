//! Sparsity structure of the QP: which rows exist, where every nonzero of `P` and `A`
//! sits and where its value comes from.
//!
//! The structure depends only on the formulation and on which bounds are finite (the
//! *pattern*), never on bound values or on the model, so it is built once per pattern and
//! every later solve only rewrites values (Clarabel's `update_P`/`update_A`/`update_q`/
//! `update_b`).

use nalgebra::DMatrix;
#[cfg(test)]
use nalgebra::DVector;

use super::QpFormulation;
use crate::{Stage, Weights};

/// One row `a_rowᵀ z (= or ≤) b_row` of the QP.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Row {
    /// Sparse form only: `x_{i+1,j} − A_i[j,:] x_i − B_i[j,:] u_i = d_i[j]`, `r = i·nx + j`
    /// (`A_0 x_k` moves to the right-hand side). Zero cone.
    Dynamics { r: usize },
    /// `u_{i,j} ≤ u_max`.
    InputUpper { stage: usize, j: usize },
    /// `−u_{i,j} ≤ −u_min`.
    InputLower { stage: usize, j: usize },
    /// `u_{i,j} − u_{i−1,j} ≤ Δ_j` (stage 0: `u_{0,j} ≤ u_prev_j + Δ_j`).
    RateUpper { stage: usize, j: usize },
    /// `u_{i−1,j} − u_{i,j} ≤ Δ_j` (stage 0: `−u_{0,j} ≤ Δ_j − u_prev_j`).
    RateLower { stage: usize, j: usize },
    /// `x_r − s_k ≤ x_max`, with `x_r = x_free[r] + B_bar[r,:] U` (condensed) or the
    /// variable `x_r` (sparse).
    StateUpper { r: usize, k: usize },
    /// `−x_r − s_k ≤ −x_min`.
    StateLower { r: usize, k: usize },
    /// `−s_k ≤ 0`.
    SlackNonneg { k: usize },
}

impl Row {
    /// Rows that are physical limits (counted as active constraints).
    pub(crate) fn is_physical(&self) -> bool {
        !matches!(self, Row::SlackNonneg { .. } | Row::Dynamics { .. })
    }
}

/// Where a nonzero of `A` takes its value from.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Source {
    Const(f64),
    /// `±B_bar[r, c]` (condensed).
    BBar {
        r: usize,
        c: usize,
        neg: bool,
    },
    /// `−A_i[r, c]` (sparse).
    NegA {
        i: usize,
        r: usize,
        c: usize,
    },
    /// `−B_i[r, c]` (sparse).
    NegB {
        i: usize,
        r: usize,
        c: usize,
    },
}

/// Which bounds are finite, per entry; two layouts with equal patterns have equal
/// sparsity.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct Pattern {
    /// Per `i·nu + j`: (lower finite, upper finite).
    pub(crate) input: Vec<(bool, bool)>,
    /// Per `j`: rate limit finite.
    pub(crate) rate: Vec<bool>,
    /// Whether `u_prev` is given (adds the stage-0 rate rows).
    pub(crate) rate_first: bool,
    /// Per `i·nx + j`: (lower finite, upper finite).
    pub(crate) state: Vec<(bool, bool)>,
}

impl Pattern {
    pub(crate) fn resize(&mut self, nx: usize, nu: usize, horizon: usize) {
        self.input.clear();
        self.input.resize(horizon * nu, (false, false));
        self.rate.clear();
        self.rate.resize(nu, false);
        self.rate_first = false;
        self.state.clear();
        self.state.resize(horizon * nx, (false, false));
    }
}

/// The model data values are taken from.
pub(crate) struct ModelData<'a> {
    /// Condensed: `H`.
    pub(crate) h: &'a DMatrix<f64>,
    /// Condensed: `B_bar`.
    pub(crate) b_bar: &'a DMatrix<f64>,
    /// Sparse: the stages.
    pub(crate) stages: &'a [Stage],
    pub(crate) weights: &'a Weights,
    pub(crate) rho2: f64,
}

/// The QP's structure for one formulation and [`Pattern`].
#[derive(Debug, Clone)]
pub(crate) struct Layout {
    pub(crate) formulation: QpFormulation,
    pub(crate) pattern: Pattern,
    nx: usize,
    nu: usize,
    horizon: usize,
    /// Number of input variables N·nu.
    pub(crate) n_u: usize,
    /// Number of state variables (N·nx sparse, 0 condensed).
    pub(crate) n_xv: usize,
    /// `slack_row[k] = r`: slack `k` relaxes the box of predicted entry `r = i·nx + j`.
    pub(crate) slack_row: Vec<usize>,
    pub(crate) rows: Vec<Row>,
    /// Leading rows in the zero cone (the sparse form's dynamics).
    pub(crate) n_eq: usize,
    p_colptr: Vec<usize>,
    p_rowval: Vec<usize>,
    a_colptr: Vec<usize>,
    a_rowval: Vec<usize>,
    a_src: Vec<Source>,
}

impl Layout {
    pub(crate) fn new(
        formulation: QpFormulation,
        pattern: &Pattern,
        weights: &Weights,
        (nx, nu, horizon): (usize, usize, usize),
    ) -> Self {
        let sparse = formulation != QpFormulation::Condensed;
        let n_u = horizon * nu;
        let n_xv = if sparse { horizon * nx } else { 0 };
        let mut rows = Vec::new();
        if sparse {
            rows.extend((0..horizon * nx).map(|r| Row::Dynamics { r }));
        }
        let n_eq = rows.len();
        for stage in 0..horizon {
            for j in 0..nu {
                let (lo, hi) = pattern.input[stage * nu + j];
                if hi {
                    rows.push(Row::InputUpper { stage, j });
                }
                if lo {
                    rows.push(Row::InputLower { stage, j });
                }
            }
        }
        for stage in 0..horizon {
            if stage == 0 && !pattern.rate_first {
                continue;
            }
            for j in 0..nu {
                if pattern.rate[j] {
                    rows.push(Row::RateUpper { stage, j });
                    rows.push(Row::RateLower { stage, j });
                }
            }
        }
        let mut slack_row = Vec::new();
        for (r, &(lo, hi)) in pattern.state.iter().enumerate() {
            if !(lo || hi) {
                continue;
            }
            let k = slack_row.len();
            slack_row.push(r);
            if hi {
                rows.push(Row::StateUpper { r, k });
            }
            if lo {
                rows.push(Row::StateLower { r, k });
            }
        }
        for k in 0..slack_row.len() {
            rows.push(Row::SlackNonneg { k });
        }
        let n_s = slack_row.len();
        let x_col = |r: usize| n_u + r;
        let s_col = |k: usize| n_u + n_xv + k;

        // A in CSC: bucket the entries of every row by column (rows arrive in order, so
        // each column's row indices come out sorted).
        let n = n_u + n_xv + n_s;
        let mut cols: Vec<Vec<(usize, Source)>> = vec![Vec::new(); n];
        for (m, row) in rows.iter().enumerate() {
            match *row {
                Row::Dynamics { r } => {
                    let (i, j) = (r / nx, r % nx);
                    cols[x_col(r)].push((m, Source::Const(1.0)));
                    // Dense A_i, B_i blocks (structural zeros kept for LTV updates).
                    for c in 0..nu {
                        cols[i * nu + c].push((m, Source::NegB { i, r: j, c }));
                    }
                    if i > 0 {
                        for c in 0..nx {
                            cols[x_col((i - 1) * nx + c)].push((m, Source::NegA { i, r: j, c }));
                        }
                    }
                }
                Row::InputUpper { stage, j } => cols[stage * nu + j].push((m, Source::Const(1.0))),
                Row::InputLower { stage, j } => cols[stage * nu + j].push((m, Source::Const(-1.0))),
                Row::RateUpper { stage, j } | Row::RateLower { stage, j } => {
                    let sign = if matches!(row, Row::RateUpper { .. }) {
                        1.0
                    } else {
                        -1.0
                    };
                    if stage > 0 {
                        cols[(stage - 1) * nu + j].push((m, Source::Const(-sign)));
                    }
                    cols[stage * nu + j].push((m, Source::Const(sign)));
                }
                Row::StateUpper { r, k } | Row::StateLower { r, k } => {
                    let neg = matches!(row, Row::StateLower { .. });
                    if sparse {
                        let v = if neg { -1.0 } else { 1.0 };
                        cols[x_col(r)].push((m, Source::Const(v)));
                    } else {
                        // Row block i of B_bar is zero right of column block i; store every
                        // entry left of it (structural zeros included) for LTV updates.
                        let width = (r / nx + 1) * nu;
                        for (c, col) in cols.iter_mut().enumerate().take(width) {
                            col.push((m, Source::BBar { r, c, neg }));
                        }
                    }
                    cols[s_col(k)].push((m, Source::Const(-1.0)));
                }
                Row::SlackNonneg { k } => cols[s_col(k)].push((m, Source::Const(-1.0))),
            }
        }
        let nnz: usize = cols.iter().map(Vec::len).sum();
        let mut a_colptr = Vec::with_capacity(n + 1);
        let mut a_rowval = Vec::with_capacity(nnz);
        let mut a_src = Vec::with_capacity(nnz);
        a_colptr.push(0);
        for col in &cols {
            for &(m, src) in col {
                a_rowval.push(m);
                a_src.push(src);
            }
            a_colptr.push(a_rowval.len());
        }

        // P, upper triangle by columns. Condensed: 2H dense. Sparse: block diagonal
        // 2R, …, 2R, 2Q, …, 2Q, 2P; the weights are fixed, so only their nonzeros (and the
        // diagonal) are stored. Then 2ρ₂ per slack.
        let mut p_colptr = Vec::with_capacity(n + 1);
        let mut p_rowval = Vec::new();
        p_colptr.push(0);
        if sparse {
            for i in 0..horizon {
                for c in 0..nu {
                    p_rowval.extend(
                        (0..=c)
                            .filter(|&r| r == c || weights.r[(r, c)] != 0.0)
                            .map(|r| i * nu + r),
                    );
                    p_colptr.push(p_rowval.len());
                }
            }
            for i in 0..horizon {
                let w = if i + 1 == horizon {
                    &weights.p
                } else {
                    &weights.q
                };
                for c in 0..nx {
                    p_rowval.extend(
                        (0..=c)
                            .filter(|&r| r == c || w[(r, c)] != 0.0)
                            .map(|r| x_col(i * nx + r)),
                    );
                    p_colptr.push(p_rowval.len());
                }
            }
        } else {
            for c in 0..n_u {
                p_rowval.extend(0..=c);
                p_colptr.push(p_rowval.len());
            }
        }
        for k in 0..n_s {
            p_rowval.push(s_col(k));
            p_colptr.push(p_rowval.len());
        }

        Self {
            formulation,
            pattern: pattern.clone(),
            nx,
            nu,
            horizon,
            n_u,
            n_xv,
            slack_row,
            rows,
            n_eq,
            p_colptr,
            p_rowval,
            a_colptr,
            a_rowval,
            a_src,
        }
    }

    /// Number of slacks.
    pub(crate) fn n_s(&self) -> usize {
        self.slack_row.len()
    }

    /// Column of slack `k`.
    pub(crate) fn slack_col(&self, k: usize) -> usize {
        self.n_u + self.n_xv + k
    }

    /// Number of decision variables.
    pub(crate) fn n(&self) -> usize {
        self.n_u + self.n_xv + self.n_s()
    }

    /// Number of rows.
    pub(crate) fn m(&self) -> usize {
        self.rows.len()
    }

    /// Values of `P` in the layout's order.
    pub(crate) fn fill_p(&self, model: &ModelData<'_>, out: &mut Vec<f64>) {
        out.clear();
        let (nx, nu, n) = (self.nx, self.nu, self.horizon);
        match self.formulation {
            QpFormulation::Condensed => {
                for c in 0..self.n_u {
                    out.extend((0..=c).map(|r| 2.0 * model.h[(r, c)]));
                }
            }
            QpFormulation::Sparse => {
                // Walk the stored pattern: row indices say which weight entry each is.
                for c in 0..self.n_u + self.n_xv {
                    for &row in &self.p_rowval[self.p_colptr[c]..self.p_colptr[c + 1]] {
                        let v = if c < self.n_u {
                            model.weights.r[(row % nu, c % nu)]
                        } else {
                            let (rx, cx) = (row - self.n_u, c - self.n_u);
                            let w = if cx / nx + 1 == n {
                                &model.weights.p
                            } else {
                                &model.weights.q
                            };
                            w[(rx % nx, cx % nx)]
                        };
                        out.push(2.0 * v);
                    }
                }
            }
        }
        out.extend(std::iter::repeat_n(2.0 * model.rho2, self.n_s()));
    }

    /// Values of `A` in the layout's order.
    pub(crate) fn fill_a(&self, model: &ModelData<'_>, out: &mut Vec<f64>) {
        out.clear();
        out.extend(self.a_src.iter().map(|src| match *src {
            Source::Const(v) => v,
            Source::BBar { r, c, neg } => {
                if neg {
                    -model.b_bar[(r, c)]
                } else {
                    model.b_bar[(r, c)]
                }
            }
            Source::NegA { i, r, c } => -model.stages[i].a[(r, c)],
            Source::NegB { i, r, c } => -model.stages[i].b[(r, c)],
        }));
    }

    pub(crate) fn p_matrix(&self, values: &[f64]) -> clarabel::algebra::CscMatrix<f64> {
        clarabel::algebra::CscMatrix::new(
            self.n(),
            self.n(),
            self.p_colptr.clone(),
            self.p_rowval.clone(),
            values.to_vec(),
        )
    }

    pub(crate) fn a_matrix(&self, values: &[f64]) -> clarabel::algebra::CscMatrix<f64> {
        clarabel::algebra::CscMatrix::new(
            self.m(),
            self.n(),
            self.a_colptr.clone(),
            self.a_rowval.clone(),
            values.to_vec(),
        )
    }

    /// `A z` for a dense `z` (tests).
    #[cfg(test)]
    pub(crate) fn a_times(&self, values: &[f64], z: &DVector<f64>) -> DVector<f64> {
        let mut out = DVector::zeros(self.m());
        for c in 0..self.n() {
            for k in self.a_colptr[c]..self.a_colptr[c + 1] {
                out[self.a_rowval[k]] += values[k] * z[c];
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dense_a(layout: &Layout, a_val: &[f64]) -> DMatrix<f64> {
        let mut dense = DMatrix::zeros(layout.m(), layout.n());
        for c in 0..layout.n() {
            let z = DVector::from_fn(layout.n(), |i, _| if i == c { 1.0 } else { 0.0 });
            dense.set_column(c, &layout.a_times(a_val, &z));
        }
        dense
    }

    fn small_pattern(nx: usize, nu: usize, n: usize) -> Pattern {
        let mut pattern = Pattern::default();
        pattern.resize(nx, nu, n);
        pattern.input = vec![(true, true), (false, true), (true, false)];
        pattern.rate = vec![true];
        pattern.rate_first = true;
        // Only the position of x_{k+2} has a box (both sides).
        pattern.state[2] = (true, true);
        pattern
    }

    #[test]
    fn condensed_rows_and_csc_match_the_formulation() {
        let (nx, nu, n) = (2, 1, 3);
        let weights = Weights::diagonal(&[1.0, 2.0], &[0.5], &[3.0, 4.0]).expect("valid");
        let pattern = small_pattern(nx, nu, n);
        let layout = Layout::new(QpFormulation::Condensed, &pattern, &weights, (nx, nu, n));
        // 4 input rows, 3·2 rate rows, 2 state rows, 1 slack row.
        assert_eq!(layout.m(), 4 + 6 + 2 + 1);
        assert_eq!(
            (layout.n_u, layout.n_s(), layout.n(), layout.n_eq),
            (3, 1, 4, 0)
        );
        assert_eq!(layout.slack_row, vec![2]);

        let b_bar = DMatrix::from_fn(n * nx, n * nu, |r, c| {
            if c <= r / nx {
                1.0 + r as f64 + 10.0 * c as f64
            } else {
                0.0
            }
        });
        let h = DMatrix::from_fn(3, 3, |r, c| 1.0 + (r + c) as f64);
        let model = ModelData {
            h: &h,
            b_bar: &b_bar,
            stages: &[],
            weights: &weights,
            rho2: 0.25,
        };
        let mut a_val = Vec::new();
        layout.fill_a(&model, &mut a_val);
        layout.a_matrix(&a_val).check_format().expect("valid CSC");
        let dense = dense_a(&layout, &a_val);
        let expected_rows: Vec<Vec<f64>> = vec![
            vec![1.0, 0.0, 0.0, 0.0],                        // u0 ≤
            vec![-1.0, 0.0, 0.0, 0.0],                       // −u0 ≤
            vec![0.0, 1.0, 0.0, 0.0],                        // u1 ≤
            vec![0.0, 0.0, -1.0, 0.0],                       // −u2 ≤
            vec![1.0, 0.0, 0.0, 0.0],                        // u0 − u_prev ≤
            vec![-1.0, 0.0, 0.0, 0.0],                       // u_prev − u0 ≤
            vec![-1.0, 1.0, 0.0, 0.0],                       // u1 − u0 ≤
            vec![1.0, -1.0, 0.0, 0.0],                       // u0 − u1 ≤
            vec![0.0, -1.0, 1.0, 0.0],                       // u2 − u1 ≤
            vec![0.0, 1.0, -1.0, 0.0],                       // u1 − u2 ≤
            vec![b_bar[(2, 0)], b_bar[(2, 1)], 0.0, -1.0],   // x ≤ x_max + s
            vec![-b_bar[(2, 0)], -b_bar[(2, 1)], 0.0, -1.0], // −x ≤ −x_min + s
            vec![0.0, 0.0, 0.0, -1.0],                       // −s ≤ 0
        ];
        for (m, row) in expected_rows.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                assert_eq!(dense[(m, c)], *v, "A[{m},{c}]");
            }
        }

        let mut p_val = Vec::new();
        layout.fill_p(&model, &mut p_val);
        let p = layout.p_matrix(&p_val);
        p.check_format().expect("valid CSC");
        assert_eq!(p.nnz(), 6 + 1);
        assert_eq!(p.get_entry((0, 2)), Some(2.0 * h[(0, 2)]));
        assert_eq!(p.get_entry((3, 3)), Some(0.5));
    }

    #[test]
    fn sparse_rows_and_csc_match_the_formulation() {
        let (nx, nu, n) = (2, 1, 3);
        let q = DMatrix::from_row_slice(2, 2, &[2.0, 0.5, 0.5, 1.0]);
        let weights = Weights::new(q, DMatrix::from_element(1, 1, 0.5), DMatrix::identity(2, 2))
            .expect("valid");
        let pattern = small_pattern(nx, nu, n);
        let layout = Layout::new(QpFormulation::Sparse, &pattern, &weights, (nx, nu, n));
        // 6 dynamics rows first, then as in the condensed form.
        assert_eq!(layout.n_eq, 6);
        assert_eq!(layout.m(), 6 + 4 + 6 + 2 + 1);
        assert_eq!((layout.n_u, layout.n_xv, layout.n()), (3, 6, 10));
        let stages: Vec<Stage> = (0..n)
            .map(|i| {
                let a = DMatrix::from_fn(2, 2, |r, c| (10 * i + 2 * r + c) as f64 + 1.0);
                let b = DMatrix::from_fn(2, 1, |r, _| -(r as f64) - 0.5 - i as f64);
                Stage::linear(a, b).expect("valid")
            })
            .collect();
        let empty = DMatrix::zeros(0, 0);
        let model = ModelData {
            h: &empty,
            b_bar: &empty,
            stages: &stages,
            weights: &weights,
            rho2: 0.25,
        };
        let mut a_val = Vec::new();
        layout.fill_a(&model, &mut a_val);
        layout.a_matrix(&a_val).check_format().expect("valid CSC");
        let dense = dense_a(&layout, &a_val);
        // Dynamics row of x_{k+2}, component 1: x_{2,1} − A_1[1,:] x_1 − B_1[1] u_1.
        let row = dense.row(3);
        let (a1, b1) = (&stages[1].a, &stages[1].b);
        let mut expected = DMatrix::zeros(1, 10);
        expected[(0, 1)] = -b1[(1, 0)];
        expected[(0, 3)] = -a1[(1, 0)];
        expected[(0, 4)] = -a1[(1, 1)];
        expected[(0, 3 + 3)] = 1.0;
        assert_eq!(row, expected.row(0));
        // The first stage has no state column to the left: A_0 x_k is on the right side.
        assert_eq!(dense.row(0).iter().filter(|v| **v != 0.0).count(), 2);
        // State rows act on the variable x_{k+2} (column 3 + 2) and the slack (column 9).
        let upper = dense.row(6 + 10);
        assert_eq!(
            (
                upper[5],
                upper[9],
                upper.iter().filter(|v| **v != 0.0).count()
            ),
            (1.0, -1.0, 2)
        );

        let mut p_val = Vec::new();
        layout.fill_p(&model, &mut p_val);
        let p = layout.p_matrix(&p_val);
        p.check_format().expect("valid CSC");
        // 3 R entries, 2 Q blocks with 3 upper entries, the diagonal P block, 1 slack.
        assert_eq!(p.nnz(), 3 + 2 * 3 + 2 + 1);
        assert_eq!(p.get_entry((3, 4)), Some(1.0));
        assert_eq!(p.get_entry((7, 7)), Some(2.0));
        assert_eq!(p.get_entry((9, 9)), Some(0.5));
    }
}
