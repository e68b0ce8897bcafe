//! The receding-horizon loop of lesson §4: measure → reference → predict → solve →
//! apply the first move → advance.
//!
//! A [`Plant`] is measured and driven, a [`Controller`] maps the state and the reference
//! window `r_{k+1} … r_{k+N}` to the input, a [`ReferenceSource`] fills that window.
//! [`RecedingHorizonLoop`] owns every per-step buffer, so once built a step allocates
//! nothing (plant, controller and reference permitting; all types here comply).

use std::error::Error;

use nalgebra::{DMatrix, DVector};

use crate::limits::{check_horizon, sum, Bytes};
use crate::linalg::{check_finite_v, check_len};
use crate::prediction::check_model;
use crate::{CondensedMpc, MpcError};

/// Errors of the loop and of the pieces plugged into it.
#[non_exhaustive]
#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    /// The MPC problem rejected its input.
    #[error(transparent)]
    Mpc(#[from] MpcError),
    /// The plant failed (simulation, hardware, …).
    #[error("plant: {0}")]
    Plant(#[source] Box<dyn Error + Send + Sync>),
    /// A user controller failed.
    #[error("controller: {0}")]
    Controller(#[source] Box<dyn Error + Send + Sync>),
    /// A vector passed through the loop has the wrong length.
    #[error("{what} has length {got} but {expected} is required; plant, controller and reference must agree on nx and nu")]
    DimensionMismatch {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    /// NaN or an infinity appeared at step `step`.
    #[error("{what} is not finite at step {step}; the plant or controller diverged")]
    NonFinite { what: &'static str, step: usize },
}

impl LoopError {
    /// Wraps any error as a plant failure.
    pub fn plant(e: impl Into<Box<dyn Error + Send + Sync>>) -> Self {
        Self::Plant(e.into())
    }

    /// Wraps any error as a controller failure.
    pub fn controller(e: impl Into<Box<dyn Error + Send + Sync>>) -> Self {
        Self::Controller(e.into())
    }
}

fn check_len_loop(what: &'static str, v: &DVector<f64>, n: usize) -> Result<(), LoopError> {
    if v.len() != n {
        return Err(LoopError::DimensionMismatch {
            what,
            expected: n,
            got: v.len(),
        });
    }
    Ok(())
}

fn check_finite_loop(what: &'static str, v: &DVector<f64>, step: usize) -> Result<(), LoopError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(LoopError::NonFinite { what, step })
    }
}

/// The system under control.
pub trait Plant {
    /// State dimension.
    fn nx(&self) -> usize;
    /// Input dimension.
    fn nu(&self) -> usize;
    /// Writes the current (measured or estimated) state into `x` (length nx).
    fn measure(&mut self, x: &mut DVector<f64>) -> Result<(), LoopError>;
    /// Holds `u` (length nu) for one sampling period and advances the plant.
    fn apply(&mut self, u: &DVector<f64>) -> Result<(), LoopError>;
}

/// A feedback law `u_k = κ(k, x_k, r_{k+1} … r_{k+N})`.
pub trait Controller {
    /// Number of future reference samples `N` the controller reads (0 for none).
    fn horizon(&self) -> usize;
    /// Writes the input for step `k` into `u` (length nu); `reference[i] = r_{k+i+1}`.
    fn control(
        &mut self,
        k: usize,
        x: &DVector<f64>,
        reference: &[DVector<f64>],
        u: &mut DVector<f64>,
    ) -> Result<(), LoopError>;
}

/// A state reference `r_k`.
pub trait ReferenceSource {
    /// Writes `r_k` into `r` (length nx, preallocated by the caller).
    fn at(&self, k: usize, r: &mut DVector<f64>);

    /// Writes the window `r_{k+1} … r_{k+N}`: `window[i] = r_{k+i+1}` (the index saturates
    /// at `usize::MAX`).
    fn fill(&self, k: usize, window: &mut [DVector<f64>]) {
        for (i, r) in window.iter_mut().enumerate() {
            self.at(k.saturating_add(i).saturating_add(1), r);
        }
    }

    /// The reference dimension if known; the loop checks it against the plant's nx.
    fn nx(&self) -> Option<usize> {
        None
    }
}

impl<P: Plant + ?Sized> Plant for &mut P {
    fn nx(&self) -> usize {
        (**self).nx()
    }
    fn nu(&self) -> usize {
        (**self).nu()
    }
    fn measure(&mut self, x: &mut DVector<f64>) -> Result<(), LoopError> {
        (**self).measure(x)
    }
    fn apply(&mut self, u: &DVector<f64>) -> Result<(), LoopError> {
        (**self).apply(u)
    }
}

impl<C: Controller + ?Sized> Controller for &mut C {
    fn horizon(&self) -> usize {
        (**self).horizon()
    }
    fn control(
        &mut self,
        k: usize,
        x: &DVector<f64>,
        reference: &[DVector<f64>],
        u: &mut DVector<f64>,
    ) -> Result<(), LoopError> {
        (**self).control(k, x, reference, u)
    }
}

/// Constant reference `r_k = r` for all k.
#[derive(Debug, Clone, PartialEq)]
pub struct ConstantReference(pub DVector<f64>);

impl ConstantReference {
    /// `r_k = 0` (regulation to the origin, the lesson's case).
    ///
    /// Errors: [`MpcError::TooMuchMemory`] for `nx` beyond the memory budget
    /// ([`MAX_WORKSPACE_BYTES`](crate::MAX_WORKSPACE_BYTES)).
    pub fn zeros(nx: usize) -> Result<Self, MpcError> {
        Bytes::f64s(&[nx]).check("the reference", (nx, 0, 0), "use fewer states")?;
        Ok(Self(DVector::zeros(nx)))
    }
}

impl ReferenceSource for ConstantReference {
    fn at(&self, _k: usize, r: &mut DVector<f64>) {
        if r.len() == self.0.len() {
            r.copy_from(&self.0);
        } else {
            // Caught by the loop's finiteness check instead of a panic.
            r.fill(f64::NAN);
        }
    }

    fn nx(&self) -> Option<usize> {
        Some(self.0.len())
    }
}

/// Reference given by a closure `|k, r| …` writing `r_k` into `r`.
#[derive(Debug, Clone)]
pub struct FnReference<F>(pub F);

impl<F: Fn(usize, &mut DVector<f64>)> ReferenceSource for FnReference<F> {
    fn at(&self, k: usize, r: &mut DVector<f64>) {
        (self.0)(k, r);
    }
}

/// Sampled trajectory `r_0, r_1, …`; holds the last sample past its end.
#[derive(Debug, Clone, PartialEq)]
pub struct SampledReference {
    samples: Vec<DVector<f64>>,
}

impl SampledReference {
    /// Non-empty samples of equal, finite length.
    pub fn new(samples: Vec<DVector<f64>>) -> Result<Self, MpcError> {
        let nx = samples
            .first()
            .ok_or(MpcError::EmptyDimension {
                what: "reference samples",
            })?
            .len();
        for s in &samples {
            check_len("reference sample", s, nx)?;
            check_finite_v("reference sample", s)?;
        }
        Ok(Self { samples })
    }

    /// The samples.
    pub fn samples(&self) -> &[DVector<f64>] {
        &self.samples
    }
}

impl ReferenceSource for SampledReference {
    fn at(&self, k: usize, r: &mut DVector<f64>) {
        match self.samples.get(k).or(self.samples.last()) {
            Some(s) if s.len() == r.len() => r.copy_from(s),
            _ => r.fill(f64::NAN),
        }
    }

    fn nx(&self) -> Option<usize> {
        self.samples.first().map(|s| s.len())
    }
}

/// The lesson's plant `x_{k+1} = A x_k + B u_k` (exact discrete model, no disturbance).
#[derive(Debug, Clone, PartialEq)]
pub struct LinearPlant {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    x: DVector<f64>,
    next: DVector<f64>,
}

impl LinearPlant {
    /// Plant with model `(A, B)` starting at `x0`.
    pub fn new(a: DMatrix<f64>, b: DMatrix<f64>, x0: DVector<f64>) -> Result<Self, MpcError> {
        let (nx, _) = check_model(&a, &b)?;
        check_len("x0", &x0, nx)?;
        check_finite_v("x0", &x0)?;
        Ok(Self {
            a,
            b,
            next: DVector::zeros(nx),
            x: x0,
        })
    }

    /// Current state.
    pub fn state(&self) -> &DVector<f64> {
        &self.x
    }

    /// Resets the state.
    pub fn set_state(&mut self, x: &DVector<f64>) -> Result<(), MpcError> {
        check_len("x", x, self.x.len())?;
        check_finite_v("x", x)?;
        self.x.copy_from(x);
        Ok(())
    }

    /// `A`.
    pub fn a(&self) -> &DMatrix<f64> {
        &self.a
    }

    /// `B`.
    pub fn b(&self) -> &DMatrix<f64> {
        &self.b
    }
}

impl Plant for LinearPlant {
    fn nx(&self) -> usize {
        self.a.nrows()
    }

    fn nu(&self) -> usize {
        self.b.ncols()
    }

    fn measure(&mut self, x: &mut DVector<f64>) -> Result<(), LoopError> {
        check_len_loop("measured state", x, self.x.len())?;
        x.copy_from(&self.x);
        Ok(())
    }

    fn apply(&mut self, u: &DVector<f64>) -> Result<(), LoopError> {
        check_len_loop("input", u, self.b.ncols())?;
        self.next.gemv(1.0, &self.a, &self.x, 0.0);
        self.next.gemv(1.0, &self.b, u, 1.0);
        std::mem::swap(&mut self.x, &mut self.next);
        Ok(())
    }
}

/// Static state feedback `u = K x` (e.g. the LQR gain or `K_N`); reads no reference.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearFeedback {
    pub k: DMatrix<f64>,
}

impl LinearFeedback {
    /// `u = K x` with `K` of shape nu × nx.
    pub fn new(k: DMatrix<f64>) -> Result<Self, MpcError> {
        if k.nrows() == 0 || k.ncols() == 0 {
            return Err(MpcError::EmptyDimension { what: "K" });
        }
        crate::linalg::check_finite_m("K", &k)?;
        Ok(Self { k })
    }
}

impl Controller for LinearFeedback {
    fn horizon(&self) -> usize {
        0
    }

    fn control(
        &mut self,
        _k: usize,
        x: &DVector<f64>,
        _reference: &[DVector<f64>],
        u: &mut DVector<f64>,
    ) -> Result<(), LoopError> {
        check_len_loop("state", x, self.k.ncols())?;
        check_len_loop("input", u, self.k.nrows())?;
        u.gemv(1.0, &self.k, x, 0.0);
        Ok(())
    }
}

/// LTI use of the condensed MPC: `u_k = S U*(x_k, r_{k+1} … r_{k+N})`.
impl Controller for CondensedMpc {
    fn horizon(&self) -> usize {
        CondensedMpc::horizon(self)
    }

    fn control(
        &mut self,
        _k: usize,
        x: &DVector<f64>,
        reference: &[DVector<f64>],
        u: &mut DVector<f64>,
    ) -> Result<(), LoopError> {
        self.first_move_into(x, Some(reference), u)?;
        Ok(())
    }
}

/// One step as seen by an observer.
#[derive(Debug, Clone, Copy)]
pub struct StepRecord<'a> {
    /// Step index.
    pub k: usize,
    /// State measured at step k (before the input is applied).
    pub x: &'a DVector<f64>,
    /// Input applied at step k.
    pub u: &'a DVector<f64>,
    /// Reference window `r_{k+1} … r_{k+N}` the controller saw.
    pub reference: &'a [DVector<f64>],
}

/// A recorded closed loop, as the lesson's listing records it.
#[derive(Debug, Clone, PartialEq)]
pub struct ClosedLoop {
    /// `states[k]`: state before step k.
    pub states: Vec<DVector<f64>>,
    /// `inputs[k]`: input applied at step k.
    pub inputs: Vec<DVector<f64>>,
    /// State measured after the last step.
    pub final_state: DVector<f64>,
}

impl ClosedLoop {
    /// Number of steps.
    pub fn len(&self) -> usize {
        self.inputs.len()
    }

    /// No steps recorded.
    pub fn is_empty(&self) -> bool {
        self.inputs.is_empty()
    }

    /// `states` followed by `final_state` (`steps + 1` states).
    pub fn states_with_final(&self) -> Vec<DVector<f64>> {
        let mut all = self.states.clone();
        all.push(self.final_state.clone());
        all
    }
}

/// The loop's buffers for a plant of `nx` states and `nu` inputs and a controller that reads
/// `horizon` reference samples: at most [`MAX_HORIZON`](crate::MAX_HORIZON) samples (0 is
/// a controller without preview) and `(horizon + 1)·nx + nu` numbers within the budget.
fn check_loop_sizes(nx: usize, nu: usize, horizon: usize) -> Result<(), MpcError> {
    if horizon > 0 {
        check_horizon(horizon)?;
    }
    (Bytes::f64s(&[horizon, nx]) + Bytes::headers(horizon) + Bytes::f64s(&[sum(&[nx, nu])])).check(
        "the loop's state, input and reference window",
        (nx, nu, horizon),
        "check the plant's nx()/nu() and the controller's horizon()",
    )
}

/// Receding-horizon driver with preallocated state, input and reference buffers.
#[derive(Debug, Clone, Default)]
pub struct RecedingHorizonLoop {
    x: DVector<f64>,
    u: DVector<f64>,
    window: Vec<DVector<f64>>,
}

impl RecedingHorizonLoop {
    /// Empty loop; buffers are sized on first use.
    pub fn new() -> Self {
        Self::default()
    }

    /// Loop with buffers for nx states, nu inputs and an N-sample reference window.
    ///
    /// Errors as the sizes of [`Self::step`]: `horizon` above
    /// [`MAX_HORIZON`](crate::MAX_HORIZON), buffers above
    /// [`MAX_WORKSPACE_BYTES`](crate::MAX_WORKSPACE_BYTES).
    pub fn with_dims(nx: usize, nu: usize, horizon: usize) -> Result<Self, MpcError> {
        check_loop_sizes(nx, nu, horizon)?;
        let mut l = Self::new();
        l.prepare(nx, nu, horizon);
        Ok(l)
    }

    /// Resizes the buffers if (and only if) the sizes changed.
    fn prepare(&mut self, nx: usize, nu: usize, horizon: usize) {
        if self.x.len() != nx {
            self.x = DVector::zeros(nx);
        }
        if self.u.len() != nu {
            self.u = DVector::zeros(nu);
        }
        if self.window.len() != horizon || self.window.iter().any(|r| r.len() != nx) {
            self.window = vec![DVector::zeros(nx); horizon];
        }
    }

    fn check_parts<P, C, R>(
        plant: &P,
        controller: &C,
        reference: &R,
    ) -> Result<(usize, usize, usize), LoopError>
    where
        P: Plant + ?Sized,
        C: Controller + ?Sized,
        R: ReferenceSource + ?Sized,
    {
        let (nx, nu) = (plant.nx(), plant.nu());
        if nx == 0 || nu == 0 {
            return Err(MpcError::EmptyDimension { what: "plant" }.into());
        }
        let horizon = controller.horizon();
        check_loop_sizes(nx, nu, horizon)?;
        if let Some(n) = reference.nx() {
            if n != nx {
                return Err(LoopError::DimensionMismatch {
                    what: "reference",
                    expected: nx,
                    got: n,
                });
            }
        }
        Ok((nx, nu, horizon))
    }

    /// One pass of the loop at step `k`: measure, fill the reference window, compute and
    /// apply the input. Returns the record of the step (borrowing the loop's buffers).
    pub fn step<P, C, R>(
        &mut self,
        k: usize,
        plant: &mut P,
        controller: &mut C,
        reference: &R,
    ) -> Result<StepRecord<'_>, LoopError>
    where
        P: Plant + ?Sized,
        C: Controller + ?Sized,
        R: ReferenceSource + ?Sized,
    {
        let (nx, nu, horizon) = Self::check_parts(plant, controller, reference)?;
        self.prepare(nx, nu, horizon);
        self.step_prepared(k, plant, controller, reference)?;
        Ok(StepRecord {
            k,
            x: &self.x,
            u: &self.u,
            reference: &self.window,
        })
    }

    fn step_prepared<P, C, R>(
        &mut self,
        k: usize,
        plant: &mut P,
        controller: &mut C,
        reference: &R,
    ) -> Result<(), LoopError>
    where
        P: Plant + ?Sized,
        C: Controller + ?Sized,
        R: ReferenceSource + ?Sized,
    {
        let nx = self.x.len();
        plant.measure(&mut self.x)?;
        check_len_loop("measured state", &self.x, nx)?;
        check_finite_loop("measured state", &self.x, k)?;
        reference.fill(k, &mut self.window);
        for r in &self.window {
            check_len_loop("reference", r, nx)?;
            check_finite_loop("reference", r, k)?;
        }
        let nu = self.u.len();
        controller.control(k, &self.x, &self.window, &mut self.u)?;
        check_len_loop("input", &self.u, nu)?;
        check_finite_loop("input", &self.u, k)?;
        plant.apply(&self.u)
    }

    /// Runs `steps` steps from `k = 0`, calling `observer` after each applied input, and
    /// returns the recorded closed loop (allocated up front; the steps allocate nothing).
    ///
    /// Errors before the first step: the sizes of [`Self::step`], and
    /// [`MpcError::TooMuchMemory`] when the record, `steps·(nx + nu)` numbers, exceeds
    /// [`MAX_WORKSPACE_BYTES`](crate::MAX_WORKSPACE_BYTES) (at `nx = 14`, `nu = 7` about
    /// 20 million steps); drive the loop with [`Self::step`] to keep less.
    pub fn run<P, C, R>(
        &mut self,
        plant: &mut P,
        controller: &mut C,
        reference: &R,
        steps: usize,
        mut observer: impl FnMut(&StepRecord<'_>),
    ) -> Result<ClosedLoop, LoopError>
    where
        P: Plant + ?Sized,
        C: Controller + ?Sized,
        R: ReferenceSource + ?Sized,
    {
        let (nx, nu, horizon) = Self::check_parts(plant, controller, reference)?;
        let record = (Bytes::f64s(&[sum(&[nx, nu])]) + Bytes::headers(2)).times(steps);
        record.check(
            "the closed-loop record (N = steps)",
            (nx, nu, steps),
            "run fewer steps per call, or drive the loop with step() and keep what you need",
        )?;
        self.prepare(nx, nu, horizon);
        let mut out = ClosedLoop {
            states: vec![DVector::zeros(nx); steps],
            inputs: vec![DVector::zeros(nu); steps],
            final_state: DVector::zeros(nx),
        };
        for k in 0..steps {
            self.step_prepared(k, plant, controller, reference)?;
            if let (Some(xs), Some(us)) = (out.states.get_mut(k), out.inputs.get_mut(k)) {
                xs.copy_from(&self.x);
                us.copy_from(&self.u);
            }
            observer(&StepRecord {
                k,
                x: &self.x,
                u: &self.u,
                reference: &self.window,
            });
        }
        plant.measure(&mut out.final_state)?;
        check_len_loop("measured state", &out.final_state, nx)?;
        Ok(out)
    }
}
