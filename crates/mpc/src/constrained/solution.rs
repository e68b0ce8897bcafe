//! From a solver's point to a [`QpSolution`], the same for Clarabel and the interior point:
//! the input box made exact, the prediction, the largest slack and the objective.

use std::time::Instant;

use nalgebra::DVector;

use super::bounds::bound_at;
use super::{ConstrainedMpc, ConstraintSet, QpFormulation, QpSolution, QpStatus, StateIndex};

impl ConstrainedMpc {
    /// A `NumericalError` outcome; `by_clarabel` says whose failure it was.
    pub(super) fn failed_solution(&self, start: Instant, by_clarabel: bool) -> QpSolution {
        let (n_u, n_x) = (self.horizon * self.nu, self.horizon * self.nx);
        QpSolution {
            status: QpStatus::NumericalError,
            u: DVector::from_element(n_u, f64::NAN),
            predicted: DVector::from_element(n_x, f64::NAN),
            slack: DVector::zeros(n_x),
            slack_max: 0.0,
            slack_argmax: None,
            active_constraints: 0,
            iterations: 0,
            by_clarabel,
            solve_time: start.elapsed().as_secs_f64(),
            objective: f64::NAN,
        }
    }

    /// `X` for `U`: `x_free + B_bar U` (condensed) or the stages run forward (sparse).
    fn predict(&self, x: &DVector<f64>, u: &DVector<f64>) -> DVector<f64> {
        let (nx, nu) = (self.nx, self.nu);
        match self.settings.clarabel_form() {
            QpFormulation::Sparse => {
                let mut out = DVector::zeros(self.horizon * nx);
                let mut prev = x.clone();
                for (i, st) in self.stages.iter().enumerate() {
                    let mut next = st.d.clone();
                    next.gemv(1.0, &st.a, &prev, 1.0);
                    next.gemv(1.0, &st.b, &u.rows(i * nu, nu), 1.0);
                    out.rows_mut(i * nx, nx).copy_from(&next);
                    prev = next;
                }
                out
            }
            QpFormulation::Condensed => {
                let mut out = self.x_free.clone();
                out.gemv(1.0, &self.b_bar, u, 1.0);
                out
            }
        }
    }

    /// The solution from a solver's raw point: projection onto the input box, prediction,
    /// largest slack, objective; remembers a usable plan for the warm start.
    pub(super) fn finish(
        &mut self,
        raw: RawSolution,
        slack_rows: &[usize],
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
        constraints: &ConstraintSet,
        start: Instant,
    ) -> QpSolution {
        let (nx, nu, n) = (self.nx, self.nu, self.horizon);
        let RawSolution {
            mut status,
            mut u,
            slack,
            active,
            iterations,
            by_clarabel,
        } = raw;
        let finite = u.iter().chain(slack.iter()).all(|v| v.is_finite());
        if !finite {
            status = QpStatus::NumericalError;
        }
        if status.is_usable() {
            // Interior-point iterates meet the box to the feasibility tolerance; project so
            // that the hard limits hold exactly.
            for i in 0..n {
                for j in 0..nu {
                    let lo = bound_at(&constraints.u_min, i, j, f64::NEG_INFINITY);
                    let hi = bound_at(&constraints.u_max, i, j, f64::INFINITY);
                    let v = &mut u[i * nu + j];
                    *v = v.max(lo).min(hi);
                }
            }
        }
        let predicted = self.predict(x, &u);

        let (mut slack_max, mut slack_argmax) = (0.0_f64, None);
        for &r in slack_rows {
            if slack_argmax.is_none() || slack[r] > slack_max {
                slack_max = slack[r];
                slack_argmax = Some(StateIndex {
                    stage: r / nx,
                    component: r % nx,
                });
            }
        }
        let active_constraints = if status == QpStatus::NumericalError {
            0
        } else {
            active
        };

        // Objective from the returned point (Clarabel's is on its scaled data).
        let mut objective = 0.0;
        for i in 0..n {
            let mut err = predicted.rows(i * nx, nx).into_owned();
            if let Some(reference) = reference {
                err -= &reference[i];
            }
            objective += err.dot(&(self.stage_weight(i) * &err));
            let ui = u.rows(i * nu, nu);
            objective += ui.dot(&(&self.weights.r * ui));
        }
        objective += self.rho1 * slack.sum() + self.rho2 * slack.norm_squared();

        if status.is_usable() {
            self.last_plan = Some(u.clone());
        }
        QpSolution {
            status,
            u,
            predicted,
            slack,
            slack_max,
            slack_argmax,
            active_constraints,
            iterations,
            by_clarabel,
            solve_time: start.elapsed().as_secs_f64(),
            objective,
        }
    }
}

/// A solver's point before [`ConstrainedMpc::finish`].
pub(super) struct RawSolution {
    pub(super) status: QpStatus,
    pub(super) u: DVector<f64>,
    pub(super) slack: DVector<f64>,
    pub(super) active: usize,
    pub(super) iterations: u32,
    pub(super) by_clarabel: bool,
}
