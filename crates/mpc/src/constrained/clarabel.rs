//! Clarabel as the QP's solver: the problem in the condensed or sparse form ([`Layout`]),
//! built once per bound pattern and settings and afterwards only refilled, a panic inside
//! Clarabel caught as a failed solve, and Clarabel's statuses and settings in recede's terms.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::Instant;

use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::DVector;

use super::bounds::bound_at;
use super::layout::{Layout, ModelData, Row};
use super::solution::RawSolution;
use super::{ConstrainedMpc, ConstraintSet, QpFormulation, QpSettings, QpSolution, QpStatus};
use crate::MpcError;

/// Clarabel's problem, kept between solves: its structure for the last bound pattern, the
/// values of `P`, `q`, `A`, `b` in that structure, and the solver with its symbolic
/// factorization and equilibration.
#[derive(Default)]
pub(super) struct ClarabelBackend {
    layout: Option<Layout>,
    p_val: Vec<f64>,
    a_val: Vec<f64>,
    q_val: Vec<f64>,
    b_val: Vec<f64>,
    solver: Option<DefaultSolver<f64>>,
}

impl ClarabelBackend {
    /// Drops the solver: the next solve builds it again (new settings).
    pub(super) fn rebuild(&mut self) {
        self.solver = None;
    }

    /// Drops the solver and the structure (new model storage).
    pub(super) fn clear(&mut self) {
        self.layout = None;
        self.solver = None;
    }

    /// `(rows, variables)` of the last problem built.
    pub(super) fn size(&self) -> Option<(usize, usize)> {
        self.layout.as_ref().map(|l| (l.m(), l.n()))
    }
}

impl QpSettings {
    /// Clarabel's settings for these.
    fn clarabel(&self) -> DefaultSettings<f64> {
        DefaultSettings {
            max_iter: self.max_iter,
            time_limit: self.time_limit,
            verbose: self.verbose,
            tol_gap_abs: self.tol_gap_abs,
            tol_gap_rel: self.tol_gap_rel,
            tol_feas: self.tol_feas,
            equilibrate_enable: self.equilibrate,
            iterative_refinement_enable: self.iterative_refinement,
            // Data updates need the problem exactly as given: no row elimination, no
            // dropped structural zeros.
            presolve_enable: false,
            input_sparse_dropzeros: false,
            direct_solve_method: "qdldl".to_string(),
            ..DefaultSettings::default()
        }
    }
}

impl QpStatus {
    /// Clarabel's status in recede's terms.
    fn from_clarabel(status: SolverStatus) -> Self {
        match status {
            SolverStatus::Solved => QpStatus::Solved,
            SolverStatus::AlmostSolved => QpStatus::AlmostSolved,
            SolverStatus::MaxIterations => QpStatus::MaxIterations,
            SolverStatus::MaxTime => QpStatus::TimeLimit,
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                QpStatus::Infeasible
            }
            // H ≻ 0 and ρ₁, ρ₂ ≥ 0 with s ≥ 0: the QP is bounded below, so dual
            // infeasibility can only be numerical.
            _ => QpStatus::NumericalError,
        }
    }
}

impl ConstrainedMpc {
    /// Condensed form: `x_free = A_bar x + d_bar`, `g = F x + B_barᵀ Q_bar (d_bar − R_k)`.
    fn condensed_terms(&mut self, x: &DVector<f64>, reference: Option<&[DVector<f64>]>) {
        let (nx, n) = (self.nx, self.horizon);
        self.x_free.copy_from(&self.d_bar);
        self.x_free.gemv(1.0, &self.a_bar, x, 1.0);
        self.e.copy_from(&self.d_bar);
        if let Some(reference) = reference {
            for (i, r) in reference.iter().enumerate() {
                let mut block = self.e.rows_mut(i * nx, nx);
                block -= r;
            }
        }
        for i in 0..n {
            let w = if i + 1 == n {
                &self.weights.p
            } else {
                &self.weights.q
            };
            self.qe
                .rows_mut(i * nx, nx)
                .gemv(1.0, w, &self.e.rows(i * nx, nx), 0.0);
        }
        self.g.gemv(1.0, &self.f, x, 0.0);
        self.g.gemv_tr(1.0, &self.b_bar, &self.qe, 1.0);
    }

    /// Clarabel on the QP in the form of [`QpSettings::clarabel_form`]. `handed_over`: the
    /// iterations of the interior point that passes this solve on (`Some(0)` for a
    /// rate-limited one); Clarabel then gets what is left of the time limit and the
    /// iterations count both.
    pub(super) fn solve_by_clarabel(
        &mut self,
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
        constraints: &ConstraintSet,
        start: Instant,
        handed_over: Option<u32>,
    ) -> Result<QpSolution, MpcError> {
        let (nx, nu, n) = (self.nx, self.nu, self.horizon);
        let form = self.settings.clarabel_form();
        let sparse = form == QpFormulation::Sparse;
        if sparse {
            if let Some(st) = self.stages.first() {
                self.a0x.gemv(1.0, &st.a, x, 0.0);
            }
        } else {
            self.condensed_terms(x, reference);
        }

        let rebuild_layout = self
            .clarabel
            .layout
            .as_ref()
            .is_none_or(|l| l.pattern != self.pattern || l.formulation != form);
        if rebuild_layout {
            self.clarabel.layout =
                Some(Layout::new(form, &self.pattern, &self.weights, (nx, nu, n)));
            self.clarabel.solver = None;
        }
        let Some(layout) = self.clarabel.layout.as_ref() else {
            return Err(MpcError::ModelNotSet);
        };

        // q: condensed [2g; ρ₁1], sparse [0; −2 W_i r_i; ρ₁1].
        self.clarabel.q_val.clear();
        if sparse {
            self.clarabel
                .q_val
                .extend(std::iter::repeat_n(0.0, layout.n_u));
            for i in 0..n {
                match reference {
                    Some(reference) => {
                        let wr = self.stage_weight(i) * &reference[i];
                        self.clarabel.q_val.extend(wr.iter().map(|v| -2.0 * v));
                    }
                    None => self.clarabel.q_val.extend(std::iter::repeat_n(0.0, nx)),
                }
            }
        } else {
            self.clarabel.q_val.extend(self.g.iter().map(|v| 2.0 * v));
        }
        self.clarabel
            .q_val
            .extend(std::iter::repeat_n(self.rho1, layout.n_s()));

        self.clarabel.b_val.clear();
        let du = constraints.du_max.as_ref();
        let u_prev = constraints.u_prev.as_ref();
        // The state rows' offset: the free response (condensed) or nothing (sparse).
        let offset = |r: usize| if sparse { 0.0 } else { self.x_free[r] };
        for row in &layout.rows {
            let v = match *row {
                Row::Dynamics { r } => {
                    let (i, j) = (r / nx, r % nx);
                    let d = self.stages.get(i).map_or(0.0, |st| st.d[j]);
                    if i == 0 {
                        d + self.a0x[j]
                    } else {
                        d
                    }
                }
                Row::InputUpper { stage, j } => {
                    bound_at(&constraints.u_max, stage, j, f64::INFINITY)
                }
                Row::InputLower { stage, j } => {
                    -bound_at(&constraints.u_min, stage, j, f64::NEG_INFINITY)
                }
                Row::RateUpper { stage, j } | Row::RateLower { stage, j } => {
                    let d = du.map_or(f64::INFINITY, |d| d[j]);
                    let p = if stage == 0 {
                        u_prev.map_or(0.0, |p| p[j])
                    } else {
                        0.0
                    };
                    if matches!(row, Row::RateUpper { .. }) {
                        d + p
                    } else {
                        d - p
                    }
                }
                Row::StateUpper { r, .. } => {
                    bound_at(&constraints.x_max, r / nx, r % nx, f64::INFINITY) - offset(r)
                }
                Row::StateLower { r, .. } => {
                    offset(r) - bound_at(&constraints.x_min, r / nx, r % nx, f64::NEG_INFINITY)
                }
                Row::SlackNonneg { .. } => 0.0,
            };
            self.clarabel.b_val.push(v);
        }

        let refill = self.clarabel.solver.is_none() || self.model_dirty;
        if refill {
            let model = ModelData {
                h: &self.h,
                b_bar: &self.b_bar,
                stages: &self.stages,
                weights: &self.weights,
                rho2: self.rho2,
            };
            layout.fill_p(&model, &mut self.clarabel.p_val);
            layout.fill_a(&model, &mut self.clarabel.a_val);
        }
        let updated = match self.clarabel.solver.as_mut() {
            Some(solver) => {
                let mut ok = true;
                if self.model_dirty {
                    ok &= solver.update_P(&self.clarabel.p_val).is_ok();
                    ok &= solver.update_A(&self.clarabel.a_val).is_ok();
                }
                ok &= solver.update_q(&self.clarabel.q_val).is_ok();
                ok &= solver.update_b(&self.clarabel.b_val).is_ok();
                ok
            }
            None => false,
        };
        if !updated {
            // First solve, new pattern or new settings (or a refused update): build.
            let p = layout.p_matrix(&self.clarabel.p_val);
            let a = layout.a_matrix(&self.clarabel.a_val);
            let mut cones = Vec::with_capacity(2);
            if layout.n_eq > 0 {
                cones.push(SupportedConeT::ZeroConeT(layout.n_eq));
            }
            if layout.m() > layout.n_eq {
                cones.push(SupportedConeT::NonnegativeConeT(layout.m() - layout.n_eq));
            }
            let settings = self.settings.clarabel();
            let built = catch_unwind(AssertUnwindSafe(|| {
                DefaultSolver::new(
                    &p,
                    &self.clarabel.q_val,
                    &a,
                    &self.clarabel.b_val,
                    &cones,
                    settings,
                )
            }));
            self.clarabel.solver = match built {
                Ok(Ok(solver)) => Some(solver),
                Ok(Err(e)) => {
                    return Err(MpcError::QpSetup {
                        reason: e.to_string(),
                    })
                }
                Err(_) => None,
            };
        }
        self.model_dirty = false;

        if handed_over.is_some() {
            if let Some(solver) = self.clarabel.solver.as_mut() {
                // What is left of the time limit after the interior point.
                let remaining = self.settings.time_limit - start.elapsed().as_secs_f64();
                let settings = DefaultSettings {
                    time_limit: remaining.max(f64::MIN_POSITIVE),
                    ..self.settings.clarabel()
                };
                if solver.update_settings(settings).is_err() {
                    self.clarabel.solver = None;
                    return Ok(self.failed_solution(start, true));
                }
            }
        }
        let solved = match self.clarabel.solver.as_mut() {
            Some(solver) => catch_unwind(AssertUnwindSafe(|| solver.solve())).is_ok(),
            None => false,
        };
        if !solved {
            // A panic may leave the solver inconsistent: rebuild it next time.
            self.clarabel.solver = None;
            return Ok(self.failed_solution(start, true));
        }
        let Some(layout) = self.clarabel.layout.take() else {
            return Ok(self.failed_solution(start, true));
        };
        let mut solution = self.extract(&layout, x, reference, constraints, start);
        self.clarabel.layout = Some(layout);
        solution.iterations += handed_over.unwrap_or(0);
        Ok(solution)
    }

    /// The solution from Clarabel's point.
    fn extract(
        &mut self,
        layout: &Layout,
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
        constraints: &ConstraintSet,
        start: Instant,
    ) -> QpSolution {
        let (nx, n) = (self.nx, self.horizon);
        let Some(solver) = self.clarabel.solver.as_ref() else {
            return self.failed_solution(start, true);
        };
        let sol = &solver.solution;
        let status = QpStatus::from_clarabel(sol.status);
        let at = |i: usize| sol.x.get(i).copied().unwrap_or(f64::NAN);
        let u = DVector::from_fn(layout.n_u, |i, _| at(i));
        let mut slack = DVector::zeros(n * nx);
        for (k, &r) in layout.slack_row.iter().enumerate() {
            slack[r] = at(layout.slack_col(k)).max(0.0);
        }
        let active = layout
            .rows
            .iter()
            .enumerate()
            .filter(|(m, row)| {
                row.is_physical()
                    && matches!((sol.z.get(*m), sol.s.get(*m)), (Some(z), Some(s)) if z > s)
            })
            .count();
        let iterations = sol.iterations;
        let raw = RawSolution {
            status,
            u,
            slack,
            active,
            iterations,
            by_clarabel: true,
        };
        self.finish(raw, &layout.slack_row, x, reference, constraints, start)
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::lesson;
    use super::*;

    #[test]
    fn status_mapping() {
        assert_eq!(
            QpStatus::from_clarabel(SolverStatus::Solved),
            QpStatus::Solved
        );
        assert_eq!(
            QpStatus::from_clarabel(SolverStatus::MaxTime),
            QpStatus::TimeLimit
        );
        assert_eq!(
            QpStatus::from_clarabel(SolverStatus::AlmostPrimalInfeasible),
            QpStatus::Infeasible
        );
        assert_eq!(
            QpStatus::from_clarabel(SolverStatus::DualInfeasible),
            QpStatus::NumericalError
        );
        assert_eq!(
            QpStatus::from_clarabel(SolverStatus::InsufficientProgress),
            QpStatus::NumericalError
        );
        assert!(QpStatus::AlmostSolved.is_usable() && !QpStatus::MaxIterations.is_usable());
    }

    #[test]
    fn pattern_changes_rebuild_and_equal_patterns_reuse() {
        let mut qp = lesson();
        let x = DVector::from_vec(vec![0.5, 0.0]);
        let one = DVector::from_element(1, 1.0);
        let boxed = ConstraintSet::none().with_input_box(-&one, one.clone());
        let s = qp.solve(&x, None, &boxed).expect("valid");
        assert_eq!(s.status, QpStatus::Solved);
        assert_eq!(qp.qp_size(), Some((40, 20)));
        // Same pattern, other values: the solver is reused and sees the new bounds.
        let half = DVector::from_element(1, 0.5);
        let tighter = ConstraintSet::none().with_input_box(-&half, half.clone());
        let s = qp.solve(&x, None, &tighter).expect("valid");
        assert_eq!(s.status, QpStatus::Solved);
        assert!(s.u.amax() <= 0.5);
        assert!((s.u[0] + 0.5).abs() < 1e-9, "u0 = {}", s.u[0]);
        // One-sided box: fewer rows.
        let lower_only = ConstraintSet {
            u_min: vec![-&half],
            ..ConstraintSet::none()
        };
        qp.solve(&x, None, &lower_only).expect("valid");
        assert_eq!(qp.qp_size(), Some((20, 20)));
    }
}
