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

    /// `X` for `U` into `out`: `x_free + B_bar U` (condensed) or the stages run forward
    /// (sparse).
    fn predict_into(&mut self, x: &DVector<f64>, u: &DVector<f64>, out: &mut DVector<f64>) {
        match self.settings.clarabel_form() {
            QpFormulation::Sparse => {
                predict_states(&self.stages, x, u, &mut self.scratch.prev, out);
            }
            QpFormulation::Condensed => {
                out.copy_from(&self.x_free);
                out.gemv(1.0, &self.b_bar, u, 1.0);
            }
        }
    }

    /// The solution from a solver's raw point: [`Self::finish_into`] into a new
    /// [`QpSolution`].
    pub(super) fn finish(
        &mut self,
        raw: RawSolution,
        slack_rows: &[usize],
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
        constraints: &ConstraintSet,
        start: Instant,
    ) -> QpSolution {
        let mut out = QpSolution {
            status: raw.status,
            u: raw.u,
            predicted: DVector::zeros(self.horizon * self.nx),
            slack: raw.slack,
            slack_max: 0.0,
            slack_argmax: None,
            active_constraints: raw.active,
            iterations: raw.iterations,
            by_clarabel: raw.by_clarabel,
            solve_time: 0.0,
            objective: f64::NAN,
        };
        self.finish_into(
            &mut out,
            false,
            slack_rows,
            x,
            reference,
            constraints,
            start,
        );
        out
    }

    /// The solution from the solver's point in `out` (its `u`, `slack`, `status`,
    /// `active_constraints`, `iterations` and `by_clarabel` set; `predicted`: `out.predicted`
    /// already holds `X` of `out.u`, which meets the box): projection onto the input box,
    /// prediction, largest slack, objective; remembers a usable plan for the warm start.
    /// Allocates nothing once the warm-start plan exists.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn finish_into(
        &mut self,
        out: &mut QpSolution,
        predicted: bool,
        slack_rows: &[usize],
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
        constraints: &ConstraintSet,
        start: Instant,
    ) {
        let (nx, nu, n) = (self.nx, self.nu, self.horizon);
        let finite = out.u.iter().chain(out.slack.iter()).all(|v| v.is_finite());
        if !finite {
            out.status = QpStatus::NumericalError;
        }
        if out.status.is_usable() && !predicted {
            // Interior-point iterates meet the box to the feasibility tolerance; project so
            // that the hard limits hold exactly.
            for i in 0..n {
                for j in 0..nu {
                    let lo = bound_at(&constraints.u_min, i, j, f64::NEG_INFINITY);
                    let hi = bound_at(&constraints.u_max, i, j, f64::INFINITY);
                    let v = &mut out.u[i * nu + j];
                    *v = v.max(lo).min(hi);
                }
            }
        }
        if out.predicted.len() != n * nx {
            out.predicted = DVector::zeros(n * nx);
        }
        if !predicted {
            self.predict_into(x, &out.u, &mut out.predicted);
        }

        let (mut slack_max, mut slack_argmax) = (0.0_f64, None);
        for &r in slack_rows {
            if slack_argmax.is_none() || out.slack[r] > slack_max {
                slack_max = out.slack[r];
                slack_argmax = Some(StateIndex {
                    stage: r / nx,
                    component: r % nx,
                });
            }
        }
        out.slack_max = slack_max;
        out.slack_argmax = slack_argmax;
        if out.status == QpStatus::NumericalError {
            out.active_constraints = 0;
        }

        // Objective from the returned point (Clarabel's is on its scaled data).
        let mut objective = 0.0;
        for i in 0..n {
            let Scratch {
                error,
                weighted,
                input,
                ..
            } = &mut self.scratch;
            error.copy_from(&out.predicted.rows(i * nx, nx));
            if let Some(reference) = reference {
                *error -= &reference[i];
            }
            let w = if i + 1 == n {
                &self.weights.p
            } else {
                &self.weights.q
            };
            weighted.gemv(1.0, w, &*error, 0.0);
            objective += error.dot(&*weighted);
            let ui = out.u.rows(i * nu, nu);
            input.gemv(1.0, &self.weights.r, &ui, 0.0);
            objective += ui.dot(&*input);
        }
        objective += self.rho1 * out.slack.sum() + self.rho2 * out.slack.norm_squared();
        out.objective = objective;

        if out.status.is_usable() {
            match self.last_plan.as_mut() {
                Some(plan) if plan.len() == out.u.len() => plan.copy_from(&out.u),
                _ => self.last_plan = Some(out.u.clone()),
            }
        }
        out.solve_time = start.elapsed().as_secs_f64();
    }
}

/// `X = [x_1; …; x_N]` from `x_0 = x` and `u` by the stages, into `out` (`prev`: a state).
pub(super) fn predict_states(
    stages: &[crate::Stage],
    x: &DVector<f64>,
    u: &DVector<f64>,
    prev: &mut DVector<f64>,
    out: &mut DVector<f64>,
) {
    let nx = x.len();
    if prev.len() != nx {
        *prev = DVector::zeros(nx);
    }
    prev.copy_from(x);
    for (i, st) in stages.iter().enumerate() {
        let nu = st.b.ncols();
        let mut next = out.rows_mut(i * nx, nx);
        next.copy_from(&st.d);
        next.gemv(1.0, &st.a, &*prev, 1.0);
        next.gemv(1.0, &st.b, &u.rows(i * nu, nu), 1.0);
        prev.copy_from(&next);
    }
}

/// Vectors of one stage that [`ConstrainedMpc::finish_into`] works in.
#[derive(Debug, Clone)]
pub(super) struct Scratch {
    /// A state of the prediction.
    pub(super) prev: DVector<f64>,
    error: DVector<f64>,
    weighted: DVector<f64>,
    input: DVector<f64>,
}

impl Scratch {
    pub(super) fn new(nx: usize, nu: usize) -> Self {
        Self {
            prev: DVector::zeros(nx),
            error: DVector::zeros(nx),
            weighted: DVector::zeros(nx),
            input: DVector::zeros(nu),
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
