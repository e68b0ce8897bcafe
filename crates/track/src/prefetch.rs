//! The stages that enter the horizon, linearized and discretized ahead of time on a thread
//! of their own (the tracker's prefetch, `recede track --prefetch`).
//!
//! The nominal, `τ*` and the defects are known before the run, so stage `j` (node `j`'s
//! linearization and its ZOH) does not depend on any measurement: the thread prepares up to
//! [`DEPTH`] stages ahead while the control steps run the recursion, and a step takes the
//! stage that enters its window from the queue. The work per step is unchanged (one
//! linearization, one ZOH, one recursion, one move); it runs on two cores, and the step
//! waits only for what the thread has not finished (`StepTiming::wait_us`).
//!
//! The thread has its own model instance ([`recede_robot::Dynamics::duplicate`]), ZOH
//! workspace and linearization buffer, and runs the code of the sequential path on the same
//! inputs: the stages are the same bits. Stage buffers travel between the thread and the
//! tracker by swaps, so a step allocates nothing for them, and in the steady state the step
//! makes no system call: it hands buffers back without waking the thread (a wake-up costs
//! several µs on a VM). The thread, when its queue is full, looks for free buffers every
//! [`POLL`] (10 000 short wake-ups a second while the tracker lives); a step wakes it only
//! when it sleeps and the queue runs low. With Pinocchio both threads take turns inside
//! Python (the GIL); the recursion of the step does not need it.
//!
//! Whenever the thread cannot deliver a stage (its linearization or ZOH failed, it stopped,
//! or a step waited [`TAKE_TIMEOUT`] for it, as when the step's caller holds the GIL the
//! thread needs), the tracker prepares that stage and all later ones itself, with the same
//! result, and records why ([`crate::LtvTracker::prefetch_stopped`]). Dropping the
//! tracker tells the thread to stop without joining it: it returns after the stage it may
//! be computing.

use crate::stage::{fill_stage, StepTiming};
use crate::TrackError;
use nalgebra::DVector;
use recede_mpc::Stage;
use recede_robot::{ContinuousLinearization, Dynamics, NominalTrajectory};
use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::Duration;
use std::time::Instant;

/// Stages prepared ahead. The thread needs the GIL for each Pinocchio call; a loop whose
/// plant is also simulated through Python (`recede bench`) can hold it off for several
/// steps, and a queue of this depth rides that out where 8 ran dry.
pub const DEPTH: usize = 32;

/// How often the idle thread looks for a free buffer.
pub const POLL: Duration = Duration::from_micros(100);

/// The longest a step waits for the thread before it prepares the stage itself: far above
/// what scheduling on a loaded machine holds a thread off (a few ms), so that it catches a
/// thread that cannot run at all (the step's caller holds the GIL), not a slow one.
pub const TAKE_TIMEOUT: Duration = Duration::from_millis(100);

/// What the thread reads: the nodes and their torques and defects.
pub(crate) struct StageSource {
    pub(crate) nominal: NominalTrajectory,
    pub(crate) tau_star: Vec<DVector<f64>>,
    pub(crate) defects: Vec<DVector<f64>>,
}

/// One prepared stage.
struct Prepared {
    node: usize,
    stage: Stage,
    /// The thread's linearization and ZOH times for it.
    timing: StepTiming,
    result: Result<(), TrackError>,
}

struct Queue {
    /// Prepared stages, in node order.
    ready: VecDeque<Prepared>,
    /// Buffers for the thread to fill.
    free: Vec<Stage>,
    /// The next node the thread prepares, and the end of the nominal's stages.
    next_node: usize,
    end_node: usize,
    /// Set by the tracker on drop: the thread returns.
    stop: bool,
    /// Set by the thread when it returns (after a failed stage, on stop, or if it panicked).
    finished: bool,
    /// The thread sleeps until its next look (its queue is full).
    idle: bool,
}

struct Shared {
    queue: Mutex<Queue>,
    /// Signalled when a stage is ready or the thread finished.
    ready: Condvar,
    /// Signalled when a buffer is free or on stop.
    space: Condvar,
}

impl Shared {
    /// The queue, also if a thread panicked while holding it (the queue is consistent
    /// between statements, and a panic is reported as a finished thread).
    fn lock(&self) -> MutexGuard<'_, Queue> {
        self.queue.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Marks the thread finished however it returns, so that a waiting step never hangs.
struct FinishOnDrop(Arc<Shared>);

impl Drop for FinishOnDrop {
    fn drop(&mut self) {
        self.0.lock().finished = true;
        self.0.ready.notify_all();
    }
}

/// The prefetch thread and its queue; dropping it stops the thread.
pub(crate) struct Prefetcher {
    shared: Arc<Shared>,
}

impl Prefetcher {
    /// Starts the thread on `model` (an instance of its own), preparing stages
    /// `first_node .. source.defects.len()` into buffers shaped like `template`.
    pub(crate) fn spawn(
        mut model: Box<dyn Dynamics + Send>,
        source: StageSource,
        first_node: usize,
        template: &Stage,
    ) -> Result<Self, TrackError> {
        let nv = model.nv();
        let shared = Arc::new(Shared {
            queue: Mutex::new(Queue {
                ready: VecDeque::with_capacity(DEPTH),
                free: vec![template.clone(); DEPTH],
                next_node: first_node,
                end_node: source.defects.len(),
                stop: false,
                finished: false,
                idle: false,
            }),
            ready: Condvar::new(),
            space: Condvar::new(),
        });
        let thread_shared = Arc::clone(&shared);
        let mut zoh = recede_zoh::SecondOrderZoh::new(nv, nv)?;
        std::thread::Builder::new()
            .name("recede-prefetch".into())
            .spawn(move || {
                let shared = thread_shared;
                let _finish = FinishOnDrop(Arc::clone(&shared));
                let mut lin = ContinuousLinearization::zeros(nv);
                loop {
                    let (node, mut stage) = {
                        let mut q = shared.lock();
                        loop {
                            if q.stop {
                                return;
                            }
                            if q.next_node >= q.end_node {
                                // Nothing left to prepare: sleep until the tracker drops.
                                q = shared.space.wait(q).unwrap_or_else(|e| e.into_inner());
                                continue;
                            }
                            if let Some(buffer) = q.free.pop() {
                                let node = q.next_node;
                                q.next_node += 1;
                                break (node, buffer);
                            }
                            q.idle = true;
                            q = shared
                                .space
                                .wait_timeout(q, POLL)
                                .unwrap_or_else(|e| e.into_inner())
                                .0;
                            q.idle = false;
                        }
                    };
                    let mut timing = StepTiming::default();
                    let result = fill_stage(
                        &mut *model,
                        &mut lin,
                        &mut zoh,
                        &source.nominal,
                        &source.tau_star,
                        &source.defects,
                        node,
                        &mut stage,
                        &mut timing,
                    );
                    let failed = result.is_err();
                    shared.lock().ready.push_back(Prepared {
                        node,
                        stage,
                        timing,
                        result,
                    });
                    shared.ready.notify_one();
                    if failed {
                        // The tracker computes this stage and the later ones itself.
                        return;
                    }
                }
            })
            .map_err(|e| TrackError::Setting {
                what: "prefetch",
                message: format!("cannot start the prefetch thread: {e}"),
            })?;
        Ok(Self { shared })
    }

    /// Stage `node` into `stage` (its old buffer goes back to the thread), waiting for the
    /// thread if it is not ready; the thread's times and the wait go into `timing`
    /// (`prefetch_linearize_us`, `prefetch_zoh_us`, `wait_us`).
    pub(crate) fn take(&self, node: usize, stage: &mut Stage, timing: &mut StepTiming) -> Take {
        let start = Instant::now();
        let taken = self.take_inner(node, stage, timing, start);
        timing.wait_us += start.elapsed().as_secs_f64() * 1e6;
        taken
    }

    fn take_inner(
        &self,
        node: usize,
        stage: &mut Stage,
        timing: &mut StepTiming,
        start: Instant,
    ) -> Take {
        let mut q = self.shared.lock();
        let mut prepared = loop {
            match q.ready.pop_front() {
                Some(p) if p.node == node => break p,
                // The tracker drops the thread after this: its stage needs no buffer back.
                Some(_) => return Take::Unavailable("the prefetch thread is not at this node"),
                None if q.finished => return Take::Unavailable("the prefetch thread stopped"),
                None => {
                    let Some(left) = TAKE_TIMEOUT.checked_sub(start.elapsed()) else {
                        return Take::Unavailable(
                            "the prefetch thread did not deliver within 100 ms \
                             (does the step's caller hold the GIL?)",
                        );
                    };
                    q = self
                        .shared
                        .ready
                        .wait_timeout(q, left)
                        .unwrap_or_else(|e| e.into_inner())
                        .0;
                }
            }
        };
        std::mem::swap(stage, &mut prepared.stage);
        q.free.push(prepared.stage);
        // A queue running low while the thread sleeps (a loop faster than its polling)
        // wakes it now, at the cost of a system call; otherwise it finds the buffer itself.
        let wake = q.idle && q.ready.len() < DEPTH / 4;
        drop(q);
        if wake {
            self.shared.space.notify_one();
        }
        timing.prefetch_linearize_us += prepared.timing.linearize_us;
        timing.prefetch_zoh_us += prepared.timing.zoh_us;
        Take::Ready(prepared.result)
    }
}

/// What [`Prefetcher::take`] gives.
pub(crate) enum Take {
    /// The thread's stage, or the error of its linearization or ZOH (the sequential path
    /// would give the same).
    Ready(Result<(), TrackError>),
    /// The thread cannot deliver the stage, and why: the caller prepares it itself.
    Unavailable(&'static str),
}

impl Drop for Prefetcher {
    /// Tells the thread to stop, without joining it: it returns after the stage it may be
    /// computing. Joining could deadlock a caller that drops the tracker while it holds the
    /// GIL, which that stage may be waiting for.
    fn drop(&mut self) {
        self.shared.lock().stop = true;
        self.shared.space.notify_all();
    }
}
