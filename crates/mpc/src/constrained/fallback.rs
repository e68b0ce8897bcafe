//! What to apply when the QP does not deliver: last good plan, shifted, then clamped LQR.

use nalgebra::DVector;

use super::{QpSolution, QpStatus};
use crate::limits::{check_horizon, Bytes};
use crate::linalg::check_len;
use crate::MpcError;

/// Which input [`Fallback::choose`] applied.
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepOutcome {
    /// The QP was solved: its first move.
    Solved,
    /// The QP was solved to reduced accuracy: its first move.
    AlmostSolved,
    /// The QP failed: move `age` of the last usable plan (`age` steps after it was computed).
    ShiftedPlan { age: usize },
    /// The QP failed and no unused plan move was left: the LQR move clamped to the input box.
    ClampedLqr,
}

/// Last-move-on-failure logic (as in MATLAB's MPC Toolbox), reusable across controllers.
///
/// On `Solved`/`AlmostSolved` the first move of the QP plan is applied and the plan is
/// stored. On any other status the stored plan is shifted by one step per failed solve
/// (move 1, 2, …, N−1 of the last usable plan); once it is exhausted (or if there never was
/// one) the caller's LQR move is used. The applied input is always clamped to the current
/// input box `[u_min, u_max]`, so it is finite whenever the box is finite, and LQR entries
/// that are NaN/±inf are replaced by 0 before clamping, so it is finite always.
#[derive(Debug, Clone)]
pub struct Fallback {
    nu: usize,
    horizon: usize,
    plan: DVector<f64>,
    /// Index of the next plan move to apply on failure; `horizon` = exhausted.
    next: usize,
}

impl Fallback {
    /// Empty plan buffer for inputs of size `nu` over `horizon` steps.
    ///
    /// Errors: `nu = 0`, `horizon` 0 or above [`MAX_HORIZON`](crate::MAX_HORIZON), a plan
    /// (`N·nu` numbers) above [`MAX_WORKSPACE_BYTES`](crate::MAX_WORKSPACE_BYTES).
    pub fn new(nu: usize, horizon: usize) -> Result<Self, MpcError> {
        if nu == 0 {
            return Err(MpcError::EmptyDimension { what: "nu" });
        }
        check_horizon(horizon)?;
        Bytes::f64s(&[nu, horizon]).check(
            "the fallback plan",
            (0, nu, horizon),
            "use fewer inputs or a shorter horizon",
        )?;
        Ok(Self {
            nu,
            horizon,
            plan: DVector::zeros(nu * horizon),
            next: horizon,
        })
    }

    /// Forgets the stored plan (e.g. after the reference or model jumped).
    pub fn reset(&mut self) {
        self.next = self.horizon;
    }

    /// Number of stored plan moves still available to a failed step.
    pub fn remaining(&self) -> usize {
        self.horizon - self.next
    }

    /// Picks the input to apply for this step (see the type docs) and returns it with the
    /// outcome. `u_min`/`u_max` (length nu, ±inf allowed) are the current step's input box.
    pub fn choose(
        &mut self,
        solution: &QpSolution,
        lqr_move: &DVector<f64>,
        u_min: &DVector<f64>,
        u_max: &DVector<f64>,
    ) -> Result<(StepOutcome, DVector<f64>), MpcError> {
        let mut u = DVector::zeros(self.nu);
        let outcome = self.choose_into(solution, lqr_move, u_min, u_max, &mut u)?;
        Ok((outcome, u))
    }

    /// [`Self::choose`] into `u` (nu entries), allocating nothing.
    pub fn choose_into(
        &mut self,
        solution: &QpSolution,
        lqr_move: &DVector<f64>,
        u_min: &DVector<f64>,
        u_max: &DVector<f64>,
        u: &mut DVector<f64>,
    ) -> Result<StepOutcome, MpcError> {
        let nu = self.nu;
        check_len("u", u, nu)?;
        check_len("lqr_move", lqr_move, nu)?;
        check_len("u_min", u_min, nu)?;
        check_len("u_max", u_max, nu)?;
        for j in 0..nu {
            let (lo, hi) = (u_min[j], u_max[j]);
            if lo.is_nan() {
                return Err(MpcError::NanBound {
                    what: "u_min",
                    stage: 0,
                    index: j,
                });
            }
            if hi.is_nan() {
                return Err(MpcError::NanBound {
                    what: "u_max",
                    stage: 0,
                    index: j,
                });
            }
            if lo > hi || lo == f64::INFINITY || hi == f64::NEG_INFINITY {
                return Err(MpcError::InvalidBounds {
                    what: "fallback input box",
                    stage: 0,
                    index: j,
                    lower: lo,
                    upper: hi,
                });
            }
        }
        let clamp = |v: f64, j: usize| {
            let v = if v.is_finite() { v } else { 0.0 };
            v.max(u_min[j]).min(u_max[j])
        };

        let usable = solution.status.is_usable() && solution.u.iter().all(|v| v.is_finite());
        if usable {
            check_len("solution.u", &solution.u, nu * self.horizon)?;
            self.plan.copy_from(&solution.u);
            self.next = 1;
            for j in 0..nu {
                u[j] = clamp(self.plan[j], j);
            }
            let outcome = if solution.status == QpStatus::Solved {
                StepOutcome::Solved
            } else {
                StepOutcome::AlmostSolved
            };
            return Ok(outcome);
        }
        if self.next < self.horizon {
            let age = self.next;
            for j in 0..nu {
                u[j] = clamp(self.plan[age * nu + j], j);
            }
            self.next += 1;
            return Ok(StepOutcome::ShiftedPlan { age });
        }
        for j in 0..nu {
            u[j] = clamp(lqr_move[j], j);
        }
        Ok(StepOutcome::ClampedLqr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn solution(status: QpStatus, u: Vec<f64>) -> QpSolution {
        let n = u.len();
        QpSolution {
            status,
            u: DVector::from_vec(u),
            predicted: DVector::zeros(n),
            slack: DVector::zeros(n),
            slack_max: 0.0,
            slack_argmax: None,
            active_constraints: 0,
            iterations: 0,
            by_clarabel: false,
            solve_time: 0.0,
            objective: 0.0,
        }
    }

    #[test]
    fn shifts_the_last_plan_then_falls_back_to_clamped_lqr() {
        let mut fb = Fallback::new(1, 3).expect("valid sizes");
        let (lo, hi) = (
            DVector::from_element(1, -1.0),
            DVector::from_element(1, 1.0),
        );
        let lqr = DVector::from_element(1, 5.0);
        let failed = solution(QpStatus::MaxIterations, vec![f64::NAN; 3]);

        // No plan yet: clamped LQR.
        let (outcome, u) = fb.choose(&failed, &lqr, &lo, &hi).expect("valid");
        assert_eq!((outcome, u[0]), (StepOutcome::ClampedLqr, 1.0));

        let good = solution(QpStatus::Solved, vec![0.1, 0.2, 3.0]);
        let (outcome, u) = fb.choose(&good, &lqr, &lo, &hi).expect("valid");
        assert_eq!((outcome, u[0]), (StepOutcome::Solved, 0.1));
        assert_eq!(fb.remaining(), 2);

        let (outcome, u) = fb.choose(&failed, &lqr, &lo, &hi).expect("valid");
        assert_eq!((outcome, u[0]), (StepOutcome::ShiftedPlan { age: 1 }, 0.2));
        // The plan's own move 2 (3.0) is outside the box: clamped.
        let (outcome, u) = fb.choose(&failed, &lqr, &lo, &hi).expect("valid");
        assert_eq!((outcome, u[0]), (StepOutcome::ShiftedPlan { age: 2 }, 1.0));
        assert_eq!(fb.remaining(), 0);
        // Exhausted: LQR again; NaN LQR entries become 0 (inside this box).
        let nan_lqr = DVector::from_element(1, f64::NAN);
        let (outcome, u) = fb.choose(&failed, &nan_lqr, &lo, &hi).expect("valid");
        assert_eq!((outcome, u[0]), (StepOutcome::ClampedLqr, 0.0));

        let almost = solution(QpStatus::AlmostSolved, vec![-0.5, 0.0, 0.0]);
        let (outcome, u) = fb.choose(&almost, &lqr, &lo, &hi).expect("valid");
        assert_eq!((outcome, u[0]), (StepOutcome::AlmostSolved, -0.5));
        fb.reset();
        let (outcome, _) = fb.choose(&failed, &lqr, &lo, &hi).expect("valid");
        assert_eq!(outcome, StepOutcome::ClampedLqr);
    }

    #[test]
    fn a_usable_status_with_nan_is_treated_as_failure() {
        let mut fb = Fallback::new(2, 2).expect("valid sizes");
        let lo = DVector::from_element(2, f64::NEG_INFINITY);
        let hi = DVector::from_element(2, f64::INFINITY);
        let bad = solution(QpStatus::Solved, vec![f64::NAN, 0.0, 0.0, 0.0]);
        let lqr = DVector::from_vec(vec![0.3, f64::INFINITY]);
        let (outcome, u) = fb.choose(&bad, &lqr, &lo, &hi).expect("valid");
        assert_eq!(outcome, StepOutcome::ClampedLqr);
        assert_eq!(u.as_slice(), &[0.3, 0.0]);
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert_eq!(
            Fallback::new(0, 3).unwrap_err(),
            MpcError::EmptyDimension { what: "nu" }
        );
        assert_eq!(Fallback::new(1, 0).unwrap_err(), MpcError::ZeroHorizon);
        let mut fb = Fallback::new(1, 2).expect("valid sizes");
        let sol = solution(QpStatus::Solved, vec![0.0, 0.0]);
        let one = DVector::from_element(1, 1.0);
        let two = DVector::zeros(2);
        assert!(matches!(
            fb.choose(&sol, &two, &one, &one).unwrap_err(),
            MpcError::DimensionMismatch {
                what: "lqr_move",
                ..
            }
        ));
        assert!(matches!(
            fb.choose(&sol, &one, &one, &-&one).unwrap_err(),
            MpcError::InvalidBounds { .. }
        ));
        let nan = DVector::from_element(1, f64::NAN);
        assert!(matches!(
            fb.choose(&sol, &one, &nan, &one).unwrap_err(),
            MpcError::NanBound { what: "u_min", .. }
        ));
        let short = solution(QpStatus::Solved, vec![0.0]);
        assert!(matches!(
            fb.choose(&short, &one, &-&one, &one).unwrap_err(),
            MpcError::DimensionMismatch {
                what: "solution.u",
                ..
            }
        ));
    }
}
