//! Linearization along the controller's own plan: real-time iteration and SQP
//! ([`Linearization::Rti`], [`Linearization::Sqp`]).
//!
//! Stage `i` of step `k` is linearized at a point `(x̄_i, ū_i)` near the plan instead of at
//! the nominal node `(x*_{k+i}, τ*_{k+i})`, and discretized there with its affine term:
//!
//! ```text
//! x̄_i = x*_{k+i} ⊕ δx̄_i,  ū_i = τ*_{k+i} + w̄_i
//! (Ac, Bc, f) = linearization of ẋ = f(x, u) at (x̄_i, ū_i),   (A_i, B_i, Γ_i f) = ZOH
//! x̂_{i+1} = x̄_i ⊕ Γ_i f                     (the step from x̄_i, one call of the dynamics)
//! d_i = (x̂_{i+1} ⊖ x*_{k+i+1}) − A_i δx̄_i − B_i w̄_i
//! ```
//!
//! so that `δx_{i+1} = A_i δx_i + B_i w_i + d_i` is exact at the point and first-order
//! accurate around it, and the QP keeps its variables (deviations from the nominal), its
//! cost and its bounds. The step `Γ f` is the exponential (Rosenbrock) Euler step of the
//! nonlinear dynamics: its local error is third order in `Ts` where the nominal's RK4 defect
//! is fifth.
//!
//! | symbol | meaning |
//! |---|---|
//! | `δx̄_i`, `w̄_i` | the linearization point of stage `i`, as deviations from the nominal |
//! | `W`, `δX` | the plan: the QP's inputs `w_0 … w_{N−1}` and its prediction `δx_1 … δx_N` |
//!
//! **RTI**: `δx̄_i = δx_{i+1}`, `w̄_i = w_{i+1}` of the last step's plan (shifted by one
//! period, the last input repeated), all of it computed by [`LtvTracker::prepare`] before the
//! measurement, then one QP from the measured state. Without a plan of the step before (the
//! first step, after a failed one or a replaced reference) the points are the nominal's and
//! the step iterates as SQP does, with its default tolerance and limit, until it has one.
//!
//! **SQP**: after the QP, every stage is linearized again at the new plan (`δx̄_0` the measured
//! state, `δx̄_i = δx_i`, `w̄_i = w_i`) and the QP solved again, until no input of the plan
//! moves by more than the tolerance (N·m) and no state by more than it (rad, rad/s), or the
//! iteration limit. Its fixed point meets the discretized dynamics at every stage: the plan
//! is then the nonlinear MPC's, up to the Jacobians, which are those of the linearized flow
//! rather than of the exponential Euler map (their difference is second order in `Ts`).
use nalgebra::DVector;
use recede_robot::Dynamics;
use std::time::Instant;

use super::spread::Slot;
use super::{discretize_point, linearize_point, point_at, stage_at_point, FirstStage, LtvTracker};
use crate::stage::StepTiming;
use crate::{Linearization, TrackError, SQP_MAX_ITERATIONS, SQP_TOLERANCE};

/// The plan the stages are linearized along and the points of the last linearization.
#[derive(Debug, Clone)]
pub(crate) struct AlongPlan {
    /// The plan: `W` (N·nv) and `δX` (N·2nv), and the step that made it.
    pub(crate) w: DVector<f64>,
    pub(crate) x: DVector<f64>,
    pub(crate) made_at: Option<usize>,
    /// The points of the current stages: `w̄` (N·nv) and `δx̄` (N·2nv).
    w_point: DVector<f64>,
    x_point: DVector<f64>,
    /// The step whose stages [`LtvTracker::prepare`] computed.
    pub(crate) prepared_for: Option<usize>,
    /// What the linearizations since the last step took (linearize and ZOH).
    timing: StepTiming,
    /// The point's buffers.
    point: FirstStage,
    dx_bar: DVector<f64>,
    w_bar: DVector<f64>,
    next: DVector<f64>,
}

impl AlongPlan {
    pub(crate) fn new(nq: usize, nv: usize, horizon: usize) -> Self {
        Self {
            w: DVector::zeros(horizon * nv),
            x: DVector::zeros(horizon * 2 * nv),
            made_at: None,
            w_point: DVector::zeros(horizon * nv),
            x_point: DVector::zeros(horizon * 2 * nv),
            prepared_for: None,
            timing: StepTiming::default(),
            point: FirstStage::new(nq, nv),
            dx_bar: DVector::zeros(2 * nv),
            w_bar: DVector::zeros(nv),
            next: DVector::zeros(2 * nv),
        }
    }
}

/// Where the points come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Guess {
    /// The last step's plan shifted by one period (the nominal without one).
    Shifted,
    /// This step's plan, from the measured state.
    Iterate,
}

impl<D: Dynamics> LtvTracker<D> {
    /// With [`Linearization::Rti`] or [`Linearization::Sqp`]: prepare step `k`'s stages, every
    /// one linearized and discretized along the last plan shifted by one period: all the step
    /// does before it needs the measurement. Call it between the steps (after step `k − 1`,
    /// before the state of step `k` is measured) to take it out of the time from measurement
    /// to torque; [`Self::step`] calls it when it was not. Nothing to do (`Ok`) along the
    /// nominal or in open loop. Costs one linearization and one ZOH per stage.
    pub fn prepare(&mut self, k: usize) -> Result<(), TrackError> {
        if !self.linearization.along_plan() || self.open_loop {
            return Ok(());
        }
        if k >= self.max_steps() {
            return Err(TrackError::ReferenceTooShort {
                step: k,
                needed: k.saturating_add(self.horizon),
                last: self.nominal.len() - 1,
            });
        }
        self.along.prepared_for = None;
        self.along.timing = StepTiming::default();
        self.linearize_along(k, Guess::Shifted)?;
        self.along.prepared_for = Some(k);
        Ok(())
    }

    /// Every stage of step `k` at the points of `guess`; with the second thread
    /// ([`super::spread`]) the discretizations run there.
    fn linearize_along(&mut self, k: usize, guess: Guess) -> Result<(), TrackError> {
        let (nv, n) = (self.model.nv(), self.horizon);
        let shifted = guess == Guess::Shifted && k > 0 && self.along.made_at == Some(k - 1);
        let along = &mut self.along;
        for i in 0..n {
            let mut x = along.x_point.rows_mut(i * 2 * nv, 2 * nv);
            let mut w = along.w_point.rows_mut(i * nv, nv);
            match guess {
                Guess::Shifted if shifted => {
                    x.copy_from(&along.x.rows(i * 2 * nv, 2 * nv));
                    w.copy_from(&along.w.rows((i + 1).min(n - 1) * nv, nv));
                }
                Guess::Shifted => {
                    x.fill(0.0);
                    w.fill(0.0);
                }
                Guess::Iterate => {
                    if i == 0 {
                        x.copy_from(&self.dx);
                    } else {
                        x.copy_from(&along.x.rows((i - 1) * 2 * nv, 2 * nv));
                    }
                    w.copy_from(&along.w.rows(i * nv, nv));
                }
            }
        }
        if self.spread.is_some() {
            self.linearize_spread(k)?;
        } else {
            for i in 0..n {
                let along = &mut self.along;
                along
                    .dx_bar
                    .copy_from(&along.x_point.rows(i * 2 * nv, 2 * nv));
                along.w_bar.copy_from(&along.w_point.rows(i * nv, nv));
                let j = k + i;
                point_at(
                    &self.model,
                    &self.nominal,
                    j,
                    &along.dx_bar,
                    &mut along.point,
                )?;
                stage_at_point(
                    &mut self.model,
                    &mut self.zoh,
                    &self.nominal,
                    &self.tau_star,
                    j,
                    &mut along.point,
                    &along.dx_bar,
                    &along.w_bar,
                    self.plan_rk4,
                    &mut self.stages[i],
                    &mut along.timing,
                )?;
            }
        }
        self.next_node = k + n - 1;
        self.mpc_window_current = false;
        Ok(())
    }

    /// [`Self::linearize_along`]'s stages with the second thread: this one linearizes
    /// each into its slot and publishes it, the second discretizes it; then the stages are
    /// swapped in. If the thread stops or is late, the discretizations are done here (the
    /// same bits) and the tracker goes on without it.
    fn linearize_spread(&mut self, k: usize) -> Result<(), TrackError> {
        let (nv, n) = (self.model.nv(), self.horizon);
        let Some(spread) = self.spread.as_ref() else {
            return Ok(());
        };
        let along = &mut self.along;
        spread.begin(k);
        let mut failed = None;
        let start = Instant::now();
        for i in 0..n {
            let mut slot = spread.slot(i);
            let Slot {
                point,
                dx_bar,
                w_bar,
                ..
            } = &mut *slot;
            dx_bar.copy_from(&along.x_point.rows(i * 2 * nv, 2 * nv));
            w_bar.copy_from(&along.w_point.rows(i * nv, nv));
            let linearized =
                point_at(&self.model, &self.nominal, k + i, dx_bar, point).and_then(|()| {
                    linearize_point(
                        &mut self.model,
                        &self.tau_star,
                        k + i,
                        point,
                        w_bar,
                        self.plan_rk4,
                    )
                });
            drop(slot);
            if let Err(e) = linearized {
                failed = Some(e);
                break;
            }
            spread.publish(i);
        }
        let linearized = Instant::now();
        along.timing.linearize_us += (linearized - start).as_secs_f64() * 1e6;
        if let Some(e) = failed {
            // The thread may still work on a published stage: it stops with the tracker's.
            self.spread = None;
            self.prefetch_stopped = Some(format!("stopped at a failed linearization: {e}"));
            return Err(e);
        }
        let waited = spread.wait(n);
        along.timing.wait_us += linearized.elapsed().as_secs_f64() * 1e6;
        let late = waited.err();
        let mut result = Ok(());
        for i in 0..n {
            let mut slot = spread.slot(i);
            let Slot {
                point,
                dx_bar,
                w_bar,
                stage,
                zoh_us,
                result: slot_result,
            } = &mut *slot;
            if late.is_some() && i >= spread.discretized() {
                let start = Instant::now();
                *slot_result = discretize_point(
                    &self.model,
                    &mut self.zoh,
                    &self.nominal,
                    k + i,
                    point,
                    dx_bar,
                    w_bar,
                    stage,
                );
                along.timing.zoh_us += start.elapsed().as_secs_f64() * 1e6;
            } else {
                along.timing.prefetch_zoh_us += *zoh_us;
            }
            if let Err(e) = std::mem::replace(slot_result, Ok(())) {
                if result.is_ok() {
                    result = Err(e);
                }
                continue;
            }
            std::mem::swap(&mut self.stages[i], stage);
        }
        if let Some(why) = late {
            self.spread = None;
            self.prefetch_stopped = Some(why);
        }
        result
    }

    /// The step along the plan: the stages prepared (by [`Self::prepare`] or here), then one
    /// QP (RTI) or QPs until the plan settles (SQP). `u` the torque.
    pub(crate) fn solve_along(&mut self, k: usize, u: &mut DVector<f64>) -> Result<(), TrackError> {
        // Without the last step's plan the stages are the nominal's: iterate as SQP does
        // until there is a plan, however far the state is from the nominal.
        let cold = !(k > 0 && self.along.made_at == Some(k - 1));
        if self.along.prepared_for != Some(k) {
            self.prepare(k)?;
        }
        self.along.prepared_for = None;
        self.take_linearization_timing();
        let (limit, tolerance) = match self.linearization {
            Linearization::Sqp {
                tolerance,
                max_iterations,
            } => (max_iterations, tolerance),
            _ if cold => (SQP_MAX_ITERATIONS, SQP_TOLERANCE),
            _ => (1, f64::INFINITY),
        };
        let mut iterations = 0;
        let result = loop {
            iterations += 1;
            if let Err(e) = self.solve_plan(k, u) {
                break Err(e);
            }
            let along = &self.along;
            let moved = along
                .w
                .iter()
                .zip(along.w_point.iter())
                .chain(
                    along
                        .x
                        .iter()
                        .zip(along.x_point.iter().skip(2 * self.model.nv())),
                )
                .fold(0.0_f64, |m, (a, b)| m.max((a - b).abs()));
            if iterations >= limit || moved <= tolerance {
                break Ok(());
            }
            let linearized = self.linearize_along(k, Guess::Iterate);
            self.take_linearization_timing();
            if let Err(e) = linearized {
                break Err(e);
            }
        };
        self.output.sqp_iterations = iterations;
        self.along.made_at = result.is_ok().then_some(k);
        result
    }

    /// The linearizations' times into the step's.
    fn take_linearization_timing(&mut self) {
        let t = std::mem::take(&mut self.along.timing);
        self.output.timing.linearize_us += t.linearize_us;
        self.output.timing.zoh_us += t.zoh_us;
        self.output.timing.wait_us += t.wait_us;
        self.output.timing.prefetch_zoh_us += t.prefetch_zoh_us;
    }

    /// One solve on the current stages from the measured deviation: the plan `W`, `δX`
    /// into [`AlongPlan`] and the torque `u = τ*_k + w_0 − d̂`.
    fn solve_plan(&mut self, k: usize, u: &mut DVector<f64>) -> Result<(), TrackError> {
        let (nv, n) = (self.model.nv(), self.horizon);
        if self.solve_constrained(k, u) {
            if let Some(constrained) = &self.constrained {
                self.along.w.copy_from(constrained.plan());
            }
        } else {
            let start = Instant::now();
            if self.mpc.is_none() {
                self.unconstrained()?;
            } else {
                self.update_unconstrained()?;
            }
            let built = Instant::now();
            if let Some(mpc) = self.mpc.as_mut() {
                mpc.solve_into(&self.dx, &mut self.along.w)?;
            }
            self.output.timing.build_us += (built - start).as_secs_f64() * 1e6;
            self.output.timing.solve_us += built.elapsed().as_secs_f64() * 1e6;
            u.copy_from(&self.along.w.rows(0, nv));
            *u += &self.tau_star[k];
            *u -= &self.input_offset;
        }
        // δx_{i+1} = A_i δx_i + B_i w_i + d_i from the measured δx_0.
        let along = &mut self.along;
        along.dx_bar.copy_from(&self.dx);
        for i in 0..n {
            let stage = &self.stages[i];
            along.next.copy_from(&stage.d);
            along.next.gemv(1.0, &stage.a, &along.dx_bar, 1.0);
            along
                .next
                .gemv(1.0, &stage.b, &along.w.rows(i * nv, nv), 1.0);
            along.dx_bar.copy_from(&along.next);
            along.x.rows_mut(i * 2 * nv, 2 * nv).copy_from(&along.next);
        }
        Ok(())
    }
}
