//! The interior point on the stages ([`QpSolver::InteriorPoint`](super::QpSolver)) and
//! when it hands a solve over to Clarabel: a rate limit (it couples consecutive inputs,
//! outside the recursion's stage structure), no usable point within [`HAND_OVER_AT`]
//! iterations, or a numerical failure. Clarabel then solves the sparse QP in the time that
//! is left.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::Instant;

use nalgebra::DVector;

use super::bounds::bound_at;
use super::ipm::{Bounds, InteriorPoint, IpmSettings, IpmStatus, Problem};
use super::solution::predict_states;
use super::{ConstrainedMpc, ConstraintSet, QpSolution, QpStatus};
use crate::MpcError;
use crate::RiccatiMpc;

/// Iterations after which the interior point hands a solve to Clarabel unless it is within
/// the reduced tolerances by then (it then goes on to `max_iter`). It needs 6–10 on the
/// tracking problems, up to ~20 from a start that violates a bound.
const HAND_OVER_AT: u32 = 25;

/// Bounds and reference flattened per stage for [`InteriorPoint`].
#[derive(Debug, Clone, Default)]
struct FlatBounds {
    u_min: Vec<f64>,
    u_max: Vec<f64>,
    x_min: Vec<f64>,
    x_max: Vec<f64>,
    reference: Vec<f64>,
}

/// The interior point's workspace and its buffers, kept between solves.
#[derive(Default)]
pub(super) struct InteriorPointBackend {
    ipm: Option<InteriorPoint>,
    flat: FlatBounds,
    /// The last usable plan shifted by one stage (the warm start).
    warm: Vec<f64>,
    /// The state entries with a slack in the last solve.
    slack_rows: Vec<usize>,
    /// The unconstrained problem's Riccati recursion (the LQ solve tried first), and
    /// whether it is factored for the current stages.
    riccati: Option<RiccatiMpc>,
    pub(super) riccati_current: bool,
}

impl InteriorPointBackend {
    /// Drops the workspace (new model storage).
    pub(super) fn clear(&mut self) {
        self.ipm = None;
        self.riccati = None;
        self.riccati_current = false;
    }
}

impl ConstrainedMpc {
    /// The interior point, or Clarabel on the sparse QP for a rate-limited solve and for
    /// one the interior point cannot finish.
    pub(super) fn solve_by_interior_point(
        &mut self,
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
        constraints: &ConstraintSet,
        start: Instant,
        out: &mut QpSolution,
    ) -> Result<(), MpcError> {
        if self.pattern.rate.iter().any(|r| *r) {
            *out = self.solve_by_clarabel(x, reference, constraints, start, Some(0))?;
            return Ok(());
        }
        self.run_interior_point(x, reference, constraints, start, out);
        if out.status.is_usable() || out.status == QpStatus::TimeLimit {
            return Ok(());
        }
        // No usable point within its iterations (or a numerical failure): Clarabel
        // solves the same sparse QP in the time that is left.
        if start.elapsed().as_secs_f64() >= self.settings.time_limit {
            out.status = QpStatus::TimeLimit;
            return Ok(());
        }
        let iterations = out.iterations;
        *out = self.solve_by_clarabel(x, reference, constraints, start, Some(iterations))?;
        Ok(())
    }

    /// The interior point on the stages, without rate limits, into `out`.
    fn run_interior_point(
        &mut self,
        x: &DVector<f64>,
        reference: Option<&[DVector<f64>]>,
        constraints: &ConstraintSet,
        start: Instant,
        out: &mut QpSolution,
    ) {
        let (nx, nu, n) = (self.nx, self.nu, self.horizon);
        if out.u.len() != n * nu || out.predicted.len() != n * nx || out.slack.len() != n * nx {
            *out = QpSolution::sized(n, nx, nu);
        }
        let flat = &mut self.interior.flat;
        for (dst, list, absent, m) in [
            (&mut flat.u_min, &constraints.u_min, f64::NEG_INFINITY, nu),
            (&mut flat.u_max, &constraints.u_max, f64::INFINITY, nu),
            (&mut flat.x_min, &constraints.x_min, f64::NEG_INFINITY, nx),
            (&mut flat.x_max, &constraints.x_max, f64::INFINITY, nx),
        ] {
            dst.clear();
            for i in 0..n {
                dst.extend((0..m).map(|j| bound_at(list, i, j, absent)));
            }
        }
        flat.reference.clear();
        if let Some(reference) = reference {
            for r in reference {
                flat.reference.extend(r.iter());
            }
        }
        let warm = match (&self.last_plan, self.settings.warm_start) {
            (Some(plan), true) if plan.len() == n * nu => {
                // Shift by one stage and repeat the last input.
                self.interior.warm.clear();
                self.interior.warm.extend(plan.iter().skip(nu));
                self.interior.warm.extend(plan.iter().skip((n - 1) * nu));
                Some(self.interior.warm.as_slice())
            }
            _ => None,
        };
        let ipm = self
            .interior
            .ipm
            .get_or_insert_with(|| InteriorPoint::new(nx, nu, n));
        // Most steps have no active limit: the unconstrained minimizer, by the Riccati
        // recursion of the unconstrained solver, is then the solution (every multiplier 0,
        // the slacks 0 with the multiplier of s ≥ 0 at ρ₁: the KKT conditions hold).
        let mut unconstrained = false;
        if !ipm.expects_bound(warm.is_some()) {
            if self.interior.riccati.is_none() {
                self.interior.riccati = RiccatiMpc::new(nx, nu, n, &self.weights).ok();
            }
            if let Some(riccati) = self.interior.riccati.as_mut() {
                if !self.interior.riccati_current {
                    self.interior.riccati_current = riccati.update(&self.stages).is_ok();
                }
                unconstrained = self.interior.riccati_current
                    && riccati.solve_into(x, reference, &mut out.u).is_ok();
            }
        }
        if unconstrained {
            let (u, predicted) = (&out.u, &mut out.predicted);
            predict_states(&self.stages, x, u, &mut self.scratch.prev, predicted);
            let flat = &self.interior.flat;
            let within = |v: &[f64], lo: &[f64], hi: &[f64]| {
                v.iter()
                    .zip(lo.iter().zip(hi))
                    .all(|(v, (lo, hi))| lo <= v && v <= hi)
            };
            if within(out.u.as_slice(), &flat.u_min, &flat.u_max)
                && within(out.predicted.as_slice(), &flat.x_min, &flat.x_max)
            {
                let mut slack_rows = std::mem::take(&mut self.interior.slack_rows);
                slack_rows.clear();
                slack_rows.extend(
                    (0..n * nx).filter(|&r| flat.x_min[r].is_finite() || flat.x_max[r].is_finite()),
                );
                out.slack.fill(0.0);
                out.status = QpStatus::Solved;
                out.active_constraints = 0;
                out.iterations = 1;
                out.by_clarabel = false;
                if let Some(ipm) = self.interior.ipm.as_mut() {
                    ipm.solved_without_bounds();
                }
                self.finish_into(out, true, &slack_rows, x, reference, constraints, start);
                self.interior.slack_rows = slack_rows;
                return;
            }
        }
        let flat = &self.interior.flat;
        let ipm = self
            .interior
            .ipm
            .get_or_insert_with(|| InteriorPoint::new(nx, nu, n));
        let problem = Problem {
            stages: &self.stages,
            weights: &self.weights,
            rho1: self.rho1,
            rho2: self.rho2,
            x0: x.as_slice(),
            reference: reference.map(|_| flat.reference.as_slice()),
            bounds: Bounds {
                u_min: &flat.u_min,
                u_max: &flat.u_max,
                x_min: &flat.x_min,
                x_max: &flat.x_max,
            },
        };
        let settings = IpmSettings {
            max_iter: self.settings.max_iter,
            hand_over_at: HAND_OVER_AT,
            time_limit: self.settings.time_limit,
            tol_gap_abs: self.settings.tol_gap_abs,
            tol_gap_rel: self.settings.tol_gap_rel,
            tol_feas: self.settings.tol_feas,
        };
        let outcome = catch_unwind(AssertUnwindSafe(|| {
            let lq = unconstrained.then_some((out.u.as_slice(), out.predicted.as_slice()));
            ipm.solve(&problem, warm, lq, &settings, start)
        }));
        let Ok(outcome) = outcome else {
            // A panic may leave the workspace inconsistent: start afresh next time.
            self.interior.ipm = None;
            *out = self.failed_solution(start, false);
            return;
        };
        out.status = match outcome.status {
            IpmStatus::Solved => QpStatus::Solved,
            IpmStatus::AlmostSolved => QpStatus::AlmostSolved,
            IpmStatus::MaxIterations => QpStatus::MaxIterations,
            IpmStatus::TimeLimit => QpStatus::TimeLimit,
            IpmStatus::NumericalError => QpStatus::NumericalError,
        };
        out.u.copy_from_slice(ipm.u());
        // The entries with a slack, in a buffer kept across solves.
        let mut slack_rows = std::mem::take(&mut self.interior.slack_rows);
        slack_rows.clear();
        slack_rows.extend((0..n * nx).filter(|&r| ipm.has_slack(r)));
        out.slack.fill(0.0);
        for &r in &slack_rows {
            out.slack[r] = ipm.slack()[r].max(0.0);
        }
        out.active_constraints = outcome.active;
        out.iterations = outcome.iterations;
        out.by_clarabel = false;
        self.finish_into(out, false, &slack_rows, x, reference, constraints, start);
        self.interior.slack_rows = slack_rows;
    }
}
