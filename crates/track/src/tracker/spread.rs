//! Along the plan, the stages of a step prepared on two threads (the tracker's prefetch with
//! [`crate::Linearization::Rti`] or [`crate::Linearization::Sqp`]).
//!
//! Every stage of every step is linearized and discretized at its point. The step's
//! thread linearizes them one after the other (with Pinocchio that is a call into Python,
//! which holds the GIL: two threads linearizing would take turns), and a second thread
//! discretizes each (its ZOH and defect, no Python) as soon as it is published, so that
//! the discretizations run beside the linearizations and the step waits only for the last
//! one. The second thread has its own model instance ([`recede_robot::Dynamics::duplicate`],
//! for `integrate` and `difference`) and ZOH workspace and runs the code of the sequential
//! path on the same inputs: the stages are the same bits.
//!
//! Each stage has a slot (its point, linearization and stage buffer) behind a mutex that
//! the two threads take in turn; counters say how far each got. The second thread spins
//! while a step is under way and for [`SPIN`] after it, then sleeps until the next step
//! wakes it; the step itself waits by spinning. Stage buffers are swapped between the
//! slots and the tracker: nothing is allocated per step.
//!
//! Whenever the second thread cannot deliver (it stopped, or is [`TAKE_TIMEOUT`] late) the
//! step discretizes what is left itself, with the same result, and the tracker goes on
//! alone ([`crate::LtvTracker::prefetch_stopped`] says why). Dropping the tracker stops the
//! thread after the stage it may be on.
use nalgebra::DVector;
use recede_mpc::Stage;
use recede_robot::{Dynamics, NominalTrajectory};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use super::{discretize_point, FirstStage};
use crate::prefetch::TAKE_TIMEOUT;
use crate::TrackError;

/// How long the second thread spins for the next step before it sleeps: a step that comes
/// sooner (a loop at 1 kHz and faster) starts without the several µs a wake-up costs.
pub const SPIN: Duration = Duration::from_micros(200);

/// One stage of a step: its point and linearization (written by the step's thread), its
/// stage (written by the second thread).
pub(crate) struct Slot {
    pub(crate) point: FirstStage,
    pub(crate) dx_bar: DVector<f64>,
    pub(crate) w_bar: DVector<f64>,
    pub(crate) stage: Stage,
    pub(crate) zoh_us: f64,
    pub(crate) result: Result<(), TrackError>,
}

struct Shared {
    slots: Vec<Mutex<Slot>>,
    /// Bumped for each step; the step's first node.
    epoch: AtomicU64,
    k: AtomicUsize,
    /// Stages linearized (published) and discretized in this step.
    ready: AtomicUsize,
    done: AtomicUsize,
    stop: AtomicBool,
    /// The second thread returned.
    finished: AtomicBool,
    /// The second thread sleeps: the step wakes it.
    parked: Mutex<bool>,
    wake: Condvar,
}

impl Shared {
    fn slot(&self, i: usize) -> MutexGuard<'_, Slot> {
        // A slot is consistent between statements; a panic shows as a finished thread.
        self.slots[i].lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Marks the thread finished however it returns, so that a waiting step never hangs.
struct FinishOnDrop(Arc<Shared>);

impl Drop for FinishOnDrop {
    fn drop(&mut self) {
        self.0.finished.store(true, Ordering::Release);
    }
}

/// The second thread and its slots; dropping it stops the thread.
pub(crate) struct Spread {
    shared: Arc<Shared>,
}

impl Drop for Spread {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        let _parked = self.shared.parked.lock();
        self.shared.wake.notify_all();
    }
}

impl Spread {
    /// Starts the thread on `model` (an instance of its own) for steps of `horizon` stages
    /// shaped like `template`.
    pub(crate) fn spawn(
        model: Box<dyn Dynamics + Send>,
        nominal: NominalTrajectory,
        horizon: usize,
        template: &Stage,
    ) -> Result<Self, TrackError> {
        let (nq, nv) = (model.nq(), model.nv());
        let mut zoh = recede_zoh::SecondOrderZoh::new(nv, nv)?;
        let slots = (0..horizon)
            .map(|_| {
                Mutex::new(Slot {
                    point: FirstStage::new(nq, nv),
                    dx_bar: DVector::zeros(2 * nv),
                    w_bar: DVector::zeros(nv),
                    stage: template.clone(),
                    zoh_us: 0.0,
                    result: Ok(()),
                })
            })
            .collect();
        let shared = Arc::new(Shared {
            slots,
            epoch: AtomicU64::new(0),
            k: AtomicUsize::new(0),
            ready: AtomicUsize::new(0),
            done: AtomicUsize::new(0),
            stop: AtomicBool::new(false),
            finished: AtomicBool::new(false),
            parked: Mutex::new(false),
            wake: Condvar::new(),
        });
        let thread = Arc::clone(&shared);
        std::thread::Builder::new()
            .name("recede-spread".into())
            .spawn(move || {
                let shared = thread;
                let _finish = FinishOnDrop(Arc::clone(&shared));
                let mut seen = 0;
                loop {
                    let Some(epoch) = next_step(&shared, seen) else {
                        return;
                    };
                    seen = epoch;
                    let k = shared.k.load(Ordering::Acquire);
                    for m in 0..shared.slots.len() {
                        // Wait for stage m of this step (a newer step abandons this one).
                        while shared.ready.load(Ordering::Acquire) <= m {
                            if shared.stop.load(Ordering::Acquire)
                                || shared.epoch.load(Ordering::Acquire) != epoch
                            {
                                break;
                            }
                            std::hint::spin_loop();
                        }
                        if shared.ready.load(Ordering::Acquire) <= m {
                            break;
                        }
                        let mut slot = shared.slot(m);
                        let start = Instant::now();
                        let Slot {
                            point,
                            dx_bar,
                            w_bar,
                            stage,
                            ..
                        } = &mut *slot;
                        let result = discretize_point(
                            model.as_ref(),
                            &mut zoh,
                            &nominal,
                            k + m,
                            point,
                            dx_bar,
                            w_bar,
                            stage,
                        );
                        slot.zoh_us = start.elapsed().as_secs_f64() * 1e6;
                        slot.result = result;
                        drop(slot);
                        shared.done.store(m + 1, Ordering::Release);
                    }
                }
            })
            .map_err(|e| TrackError::Setting {
                what: "prefetch",
                message: format!("the thread that discretizes the stages did not start: {e}"),
            })?;
        Ok(Self { shared })
    }

    /// Starts step `k`: the thread waits for the slots to be published.
    pub(crate) fn begin(&self, k: usize) {
        let s = &self.shared;
        s.ready.store(0, Ordering::Release);
        s.done.store(0, Ordering::Release);
        s.k.store(k, Ordering::Release);
        s.epoch.fetch_add(1, Ordering::AcqRel);
        let parked = s.parked.lock().unwrap_or_else(|e| e.into_inner());
        if *parked {
            s.wake.notify_one();
        }
    }

    /// Slot `i`, for the step's thread to write its point and linearization.
    pub(crate) fn slot(&self, i: usize) -> MutexGuard<'_, Slot> {
        self.shared.slot(i)
    }

    /// Stage `i` is linearized: the thread may discretize it.
    pub(crate) fn publish(&self, i: usize) {
        self.shared.ready.store(i + 1, Ordering::Release);
    }

    /// Waits until the thread discretized the `n` stages of the step; `Err(why)` when it
    /// stopped or is late (the step then discretizes what is left).
    pub(crate) fn wait(&self, n: usize) -> Result<(), String> {
        let s = &self.shared;
        let start = Instant::now();
        while s.done.load(Ordering::Acquire) < n {
            if s.finished.load(Ordering::Acquire) {
                return Err("the thread that discretizes the stages stopped".into());
            }
            if start.elapsed() > TAKE_TIMEOUT {
                return Err(format!(
                    "the thread that discretizes the stages was {} ms late",
                    TAKE_TIMEOUT.as_millis()
                ));
            }
            std::hint::spin_loop();
        }
        Ok(())
    }

    /// How many stages of the step the thread discretized.
    pub(crate) fn discretized(&self) -> usize {
        self.shared.done.load(Ordering::Acquire)
    }
}

/// The epoch of the next step after `seen` (spinning for [`SPIN`], then asleep), or `None`
/// on stop.
fn next_step(shared: &Shared, seen: u64) -> Option<u64> {
    let start = Instant::now();
    loop {
        if shared.stop.load(Ordering::Acquire) {
            return None;
        }
        let epoch = shared.epoch.load(Ordering::Acquire);
        if epoch != seen {
            return Some(epoch);
        }
        if start.elapsed() < SPIN {
            std::hint::spin_loop();
            continue;
        }
        let mut parked = shared.parked.lock().unwrap_or_else(|e| e.into_inner());
        *parked = true;
        while shared.epoch.load(Ordering::Acquire) == seen && !shared.stop.load(Ordering::Acquire) {
            parked = shared
                .wake
                .wait_timeout(parked, Duration::from_millis(50))
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
        *parked = false;
    }
}
