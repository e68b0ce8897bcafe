//! The LTV tracker on native (Python-free) models: the lesson's joint.
use recede_mpc::receding::RecedingHorizonLoop;
use recede_robot::{LessonJoint, NominalTrajectory, Sinusoid};
use recede_track::RobotPlant;
mod common;

use common::planar_tracking_setup;
use recede_track::nalgebra::DVector;
use recede_track::{LtvTracker, Solver, TrackWeights, TrackerConfig};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;

/// The closed loop of the lesson's joint tracking a sinusoid, and its worst position error
/// from step 200 on.
fn closed_loop(
    use_defect: bool,
    offset: f64,
    solver: Solver,
) -> (recede_mpc::receding::ClosedLoop, f64) {
    let joint = LessonJoint::new(1.0).unwrap();
    let ts = 0.005;
    let horizon = 20;
    let steps = 600;
    let path = Sinusoid {
        center: DVector::from_element(1, 0.0),
        amplitude: DVector::from_element(1, 0.3),
        frequency: DVector::from_element(1, 0.5),
    };
    let nominal = NominalTrajectory::sample(&joint, &path, ts, steps + horizon + 1).unwrap();
    let q0 = nominal.q[0].add_scalar(offset);
    let v0 = nominal.v[0].clone();
    let mut scenario = TrackerConfig::default_for(1);
    scenario.ts = ts;
    scenario.horizon = horizon;
    scenario.weights = TrackWeights::uniform(1, 1e4, 1.0, 1e-3);
    scenario.substeps = 2;
    scenario.use_defect = use_defect;
    scenario.solver = solver;
    let mut tracker = LtvTracker::new(joint, nominal.clone(), &scenario).unwrap();
    let mut plant = RobotPlant::new(joint, q0, v0, ts, 2).unwrap();
    let mut worst: f64 = 0.0;
    let closed = RecedingHorizonLoop::new()
        .run(
            &mut plant,
            &mut tracker,
            &recede_mpc::receding::ConstantReference::zeros(2).unwrap(),
            steps,
            |_| {},
        )
        .unwrap();
    for (k, x) in closed.states.iter().enumerate().skip(200) {
        worst = worst.max((x[0] - nominal.q[k][0]).abs());
    }
    (closed, worst)
}

fn run(use_defect: bool, offset: f64, solver: Solver) -> f64 {
    closed_loop(use_defect, offset, solver).1
}

#[test]
fn double_integrator_tracks_a_sinusoid() {
    // For the double integrator the ZOH model and the defect are exact, so what remains is the
    // optimal compromise: a sampled sinusoid is not exactly reachable with piecewise-constant
    // torque (measured 3.1e-7 rad). Ignoring the defect leaves a model error (8.5e-6 rad).
    let with = run(true, 0.0, Solver::Condensed);
    let without = run(false, 0.0, Solver::Condensed);
    assert!(with < 1e-6, "with defect: {with:e}");
    assert!(
        without > 10.0 * with,
        "without defect: {without:e}, with: {with:e}"
    );
    // An initial offset decays as the closed loop of the exact LTI model.
    let offset = run(true, 0.05, Solver::Condensed);
    assert!(offset < 1e-5, "after an offset: {offset:e}");
}

#[test]
fn riccati_and_condensed_give_the_same_closed_loop() {
    let (condensed, _) = closed_loop(true, 0.05, Solver::Condensed);
    let (riccati, _) = closed_loop(true, 0.05, Solver::Riccati);
    assert_eq!(condensed.len(), riccati.len());
    // Two factorizations of the same QP (Cholesky of H against the backward recursion):
    // the moves agree to 7.4e-13 N·m on |u| ≤ 128 N·m and the states to 5.3e-15 (measured);
    // the bounds are 3× those.
    let mut worst_u: f64 = 0.0;
    let mut worst_x: f64 = 0.0;
    for k in 0..condensed.len() {
        worst_u = worst_u.max((&condensed.inputs[k] - &riccati.inputs[k]).amax());
        worst_x = worst_x.max((&condensed.states[k] - &riccati.states[k]).amax());
    }
    assert!(worst_u < 2.2e-12, "inputs differ by {worst_u:e}");
    assert!(worst_x < 1.6e-14, "states differ by {worst_x:e}");
}

/// The `Dynamics` methods of a test model that wraps the planar arm in `self.arm`, all but
/// the linearization (and `duplicate`), which the tests change.
macro_rules! delegate_to_arm {
    () => {
        fn nq(&self) -> usize {
            self.arm.nq()
        }
        fn nv(&self) -> usize {
            self.arm.nv()
        }
        fn integrate(&self, q: &DVector<f64>, dq: &DVector<f64>) -> Result<DVector<f64>, DynErr> {
            self.arm.integrate(q, dq)
        }
        fn difference(&self, q0: &DVector<f64>, q1: &DVector<f64>) -> Result<DVector<f64>, DynErr> {
            self.arm.difference(q0, q1)
        }
        fn neutral(&self) -> DVector<f64> {
            self.arm.neutral()
        }
        fn aba(&mut self, q: &Vec64, v: &Vec64, tau: &Vec64) -> Result<Vec64, DynErr> {
            self.arm.aba(q, v, tau)
        }
        fn rnea(&mut self, q: &Vec64, v: &Vec64, a: &Vec64) -> Result<Vec64, DynErr> {
            self.arm.rnea(q, v, a)
        }
        fn mass_matrix(
            &mut self,
            q: &Vec64,
        ) -> Result<recede_track::nalgebra::DMatrix<f64>, DynErr> {
            self.arm.mass_matrix(q)
        }
        fn coriolis(
            &mut self,
            q: &Vec64,
            v: &Vec64,
        ) -> Result<recede_track::nalgebra::DMatrix<f64>, DynErr> {
            self.arm.coriolis(q, v)
        }
        fn gravity(&mut self, q: &Vec64) -> Result<Vec64, DynErr> {
            self.arm.gravity(q)
        }
    };
}

/// The planar 2-link arm whose linearization fails once `fail` counts down to 0 (a backend
/// error in the middle of a run): `Some(n)` lets n more calls through, then one fails.
struct Flaky {
    arm: recede_robot::PlanarTwoLink,
    fail: std::rc::Rc<std::cell::Cell<Option<u32>>>,
}

impl recede_robot::Dynamics for Flaky {
    delegate_to_arm!();
    fn linearize(
        &mut self,
        q: &Vec64,
        v: &Vec64,
        tau: &Vec64,
    ) -> Result<recede_robot::ContinuousLinearization, DynErr> {
        match self.fail.get() {
            Some(0) => {
                self.fail.set(None);
                return Err(DynErr::NonFiniteResult {
                    what: "linearize (injected)",
                });
            }
            Some(n) => self.fail.set(Some(n - 1)),
            None => {}
        }
        self.arm.linearize(q, v, tau)
    }
}

type Vec64 = DVector<f64>;
type DynErr = recede_robot::DynamicsError;

/// A step whose entering node fails to linearize returns the error and leaves the stage
/// window as it was: retried, it gives the move of a tracker that never failed, bit for bit,
/// and so do the steps after it (the window slides on from the right place). Also when a
/// skipped step makes two nodes enter and the second fails.
#[test]
fn a_failed_linearization_leaves_the_window_for_a_retry() {
    use recede_mpc::receding::{Controller, Plant};
    let (arm, nominal, scenario, steps) = planar_tracking_setup(Solver::Riccati, 60);
    let ts = scenario.ts;
    let fail = std::rc::Rc::new(std::cell::Cell::new(None));
    let flaky = Flaky {
        arm,
        fail: fail.clone(),
    };
    let mut reference_tracker = LtvTracker::new(arm, nominal.clone(), &scenario).unwrap();
    let mut tracker = LtvTracker::new(flaky, nominal.clone(), &scenario).unwrap();
    let q0 = nominal.q[0].add_scalar(0.02);
    let robot = RobotPlant::new(arm, q0, nominal.v[0].clone(), ts, 2).unwrap();
    let mut plant = robot;
    let (mut u_want, mut u_got) = (DVector::zeros(2), DVector::zeros(2));
    let mut failures = 0;
    // Step 20 is skipped: at step 21 two nodes enter the window.
    for k in (0..steps).filter(|k| *k != 20) {
        let mut x = DVector::zeros(4);
        plant.measure(&mut x).unwrap();
        reference_tracker.control(k, &x, &[], &mut u_want).unwrap();
        if k % 7 == 3 || k == 21 {
            // At step 21 the first entering node linearizes, the second fails.
            fail.set(Some(u32::from(k == 21)));
            let err = tracker.control(k, &x, &[], &mut u_got).unwrap_err();
            assert!(
                matches!(&err, recede_mpc::receding::LoopError::Controller(e)
                if matches!(e.downcast_ref(), Some(recede_track::TrackError::Dynamics(
                    DynErr::NonFiniteResult { what: "linearize (injected)" }
                )))),
                "step {k}: {err}"
            );
            assert_eq!(fail.get(), None, "step {k}: the failure was not reached");
            failures += 1;
        }
        tracker.control(k, &x, &[], &mut u_got).unwrap();
        assert_eq!(u_got, u_want, "step {k}");
        plant.apply(&u_want).unwrap();
    }
    assert!(failures >= 5);
}

/// The planar arm whose linearization fails on call number `fail_at` (counted from 1 over
/// this instance's calls; 0: never). `Send`, unlike [`Flaky`]. `duplicate` gives the
/// instance in `second` (its call counter and `fail_at`), or `None` when that is `None`.
struct FailsOnce {
    arm: recede_robot::PlanarTwoLink,
    calls: Arc<AtomicU32>,
    fail_at: u32,
    /// Slept in every linearization of the instance `duplicate` gives.
    second_delay: std::time::Duration,
    second: Option<(Arc<AtomicU32>, u32)>,
    delay: std::time::Duration,
}

impl FailsOnce {
    fn new(fail_at: u32, second: Option<(Arc<AtomicU32>, u32)>) -> Self {
        Self {
            arm: recede_robot::PlanarTwoLink::default(),
            calls: Arc::new(AtomicU32::new(0)),
            fail_at,
            second_delay: std::time::Duration::ZERO,
            second,
            delay: std::time::Duration::ZERO,
        }
    }
}

impl recede_robot::Dynamics for FailsOnce {
    delegate_to_arm!();
    fn duplicate(&self) -> Result<Option<Box<dyn recede_robot::Dynamics + Send>>, DynErr> {
        Ok(self.second.as_ref().map(|(calls, fail_at)| {
            Box::new(FailsOnce {
                arm: self.arm,
                calls: Arc::clone(calls),
                fail_at: *fail_at,
                second_delay: std::time::Duration::ZERO,
                second: None,
                delay: self.second_delay,
            }) as Box<dyn recede_robot::Dynamics + Send>
        }))
    }
    fn linearize(
        &mut self,
        q: &Vec64,
        v: &Vec64,
        tau: &Vec64,
    ) -> Result<recede_robot::ContinuousLinearization, DynErr> {
        std::thread::sleep(self.delay);
        let call = 1 + self.calls.fetch_add(1, Ordering::SeqCst);
        if call == self.fail_at {
            return Err(DynErr::NonFiniteResult {
                what: "linearize (injected)",
            });
        }
        self.arm.linearize(q, v, tau)
    }
}

/// With the entering stages prepared on the prefetch thread, every move is that of the
/// tracker without it, bit for bit: also when a skipped step makes two stages enter at once
/// and at the end of the nominal, where the thread has nothing left to prepare.
#[test]
fn prefetch_gives_the_moves_of_the_sequential_tracker() {
    use recede_mpc::receding::{Controller, Plant};
    for solver in [Solver::Riccati, Solver::Condensed] {
        let (arm, nominal, scenario, steps) = planar_tracking_setup(solver, 60);
        let mut sequential = LtvTracker::new(arm, nominal.clone(), &scenario).unwrap();
        let mut prefetched = LtvTracker::new(arm, nominal.clone(), &scenario).unwrap();
        prefetched.enable_prefetch().unwrap();
        let q0 = nominal.q[0].add_scalar(0.02);
        let robot = RobotPlant::new(arm, q0, nominal.v[0].clone(), 0.01, 2).unwrap();
        let mut plant = robot;
        let (mut u_want, mut u_got) = (DVector::zeros(2), DVector::zeros(2));
        assert_eq!(sequential.max_steps(), steps + 1);
        for k in (0..=steps).filter(|k| *k != 20) {
            let mut x = DVector::zeros(4);
            plant.measure(&mut x).unwrap();
            sequential.control(k, &x, &[], &mut u_want).unwrap();
            prefetched.control(k, &x, &[], &mut u_got).unwrap();
            assert_eq!(u_got, u_want, "{solver:?}, step {k}");
            if k > 0 {
                // The entering stage came from the thread (step 21 takes two).
                let t = prefetched.last_output().timing;
                assert!(
                    t.prefetch_linearize_us > 0.0 && t.linearize_us == 0.0,
                    "step {k}: {t:?}"
                );
            }
            plant.apply(&u_want).unwrap();
        }
        assert!(prefetched.prefetching() && !sequential.prefetching());
        assert_eq!(prefetched.prefetch_stopped(), None);
    }
}

/// A stage that fails on the prefetch thread is prepared again by the step that needs it:
/// the step succeeds when the failure was the thread's alone, the tracker says why the
/// thread stopped, and every move is that of a tracker that never prefetched.
#[test]
fn a_failed_prefetch_stage_is_prepared_by_the_step() {
    use recede_mpc::receding::{Controller, Plant};
    let (arm, nominal, scenario, steps) = planar_tracking_setup(Solver::Riccati, 60);
    let mut reference = LtvTracker::new(arm, nominal.clone(), &scenario).unwrap();
    // The tracker's own instance never fails; the thread's fails on its fourth stage. The
    // thread starts at node N (the window holds 0 … N−1), so node N + 3 fails; it enters
    // the window at step 4.
    let thread_calls = Arc::new(AtomicU32::new(0));
    let model = FailsOnce::new(0, Some((Arc::clone(&thread_calls), 4)));
    let mut tracker = LtvTracker::new(model, nominal.clone(), &scenario).unwrap();
    tracker.enable_prefetch().unwrap();
    let q0 = nominal.q[0].add_scalar(0.02);
    let robot = RobotPlant::new(arm, q0, nominal.v[0].clone(), 0.01, 2).unwrap();
    let mut plant = robot;
    let (mut u_want, mut u_got) = (DVector::zeros(2), DVector::zeros(2));
    let horizon = scenario.horizon;
    for k in 0..steps {
        let mut x = DVector::zeros(4);
        plant.measure(&mut x).unwrap();
        reference.control(k, &x, &[], &mut u_want).unwrap();
        tracker.control(k, &x, &[], &mut u_got).unwrap();
        assert_eq!(u_got, u_want, "step {k}");
        assert_eq!(tracker.prefetching(), k < 4, "step {k}");
        if k >= 4 {
            // From the failed stage on, the steps linearize on their own thread.
            assert!(tracker.last_output().timing.linearize_us > 0.0, "step {k}");
        }
        plant.apply(&u_want).unwrap();
    }
    let why = tracker.prefetch_stopped().expect("the thread stopped");
    assert!(
        why.contains(&format!("stage {}", horizon + 3)) && why.contains("injected"),
        "{why}"
    );
    // The thread stopped at its failure.
    assert_eq!(thread_calls.load(Ordering::SeqCst), 4);
}

/// A backend without a second instance cannot prefetch: the tracker says so before it runs.
#[test]
fn prefetch_needs_a_backend_that_can_duplicate() {
    let registry = recede_robot::Registry::builtin().unwrap();
    let urdf = registry
        .get("planar_2link")
        .unwrap()
        .urdf_path(None)
        .unwrap();
    let robot = recede_robot::RobotModel::from_urdf_file(&urdf, &Default::default()).unwrap();
    let (_, nominal, mut config, _) = planar_tracking_setup(Solver::Riccati, 60);
    config.constraints = recede_track::ConstraintMode::None;
    config.prefetch = true;
    let model = FailsOnce::new(0, None);
    let Err(err) = LtvTracker::for_robot(&robot, model, nominal, &config) else {
        panic!("a tracker that cannot prefetch was built");
    };
    assert!(
        matches!(&err, recede_track::TrackError::Setting { what: "prefetch", message }
            if message.contains("cannot make a second instance")),
        "{err}"
    );
}

/// Dropping a tracker ends its prefetch thread (without joining it): the thread returns
/// and drops its model, also when it was waiting with a full queue.
#[test]
fn dropping_the_tracker_ends_the_prefetch_thread() {
    let (_, nominal, scenario, _) = planar_tracking_setup(Solver::Riccati, 60);
    let thread_calls = Arc::new(AtomicU32::new(0));
    let model = FailsOnce::new(0, Some((Arc::clone(&thread_calls), 0)));
    let mut tracker = LtvTracker::new(model, nominal, &scenario).unwrap();
    tracker.enable_prefetch().unwrap();
    // Here, in the tracker's own model (for its `duplicate`), and in the thread's model.
    assert_eq!(Arc::strong_count(&thread_calls), 3);
    let start = std::time::Instant::now();
    while thread_calls.load(Ordering::SeqCst) == 0 {
        assert!(start.elapsed().as_secs() < 5, "the thread never started");
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    drop(tracker);
    let start = std::time::Instant::now();
    while Arc::strong_count(&thread_calls) > 1 {
        assert!(start.elapsed().as_secs() < 5, "the thread is still running");
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
}

/// A thread that does not deliver (here 300 ms per stage, as when the step's caller holds
/// the GIL the thread waits for): the step waits `prefetch::TAKE_TIMEOUT` (100 ms), then
/// prepares its stage itself, and the moves stay those of the sequential tracker.
#[test]
fn a_step_does_not_wait_long_for_a_stuck_prefetch_thread() {
    use recede_mpc::receding::{Controller, Plant};
    let (arm, nominal, scenario, _) = planar_tracking_setup(Solver::Riccati, 60);
    let mut reference = LtvTracker::new(arm, nominal.clone(), &scenario).unwrap();
    let mut model = FailsOnce::new(0, Some((Arc::new(AtomicU32::new(0)), 0)));
    model.second_delay = std::time::Duration::from_millis(300);
    let mut tracker = LtvTracker::new(model, nominal.clone(), &scenario).unwrap();
    tracker.enable_prefetch().unwrap();
    let q0 = nominal.q[0].add_scalar(0.02);
    let robot = RobotPlant::new(arm, q0, nominal.v[0].clone(), 0.01, 2).unwrap();
    let mut plant = robot;
    let (mut u_want, mut u_got) = (DVector::zeros(2), DVector::zeros(2));
    for k in 0..3 {
        let mut x = DVector::zeros(4);
        plant.measure(&mut x).unwrap();
        reference.control(k, &x, &[], &mut u_want).unwrap();
        tracker.control(k, &x, &[], &mut u_got).unwrap();
        assert_eq!(u_got, u_want, "step {k}");
        // One wait of 100 ms, at the first stage that enters (step 1), then none.
        let wait = tracker.last_output().timing.wait_us;
        match k {
            1 => assert!(wait >= 1e5, "step {k}: waited {wait} µs"),
            _ => assert_eq!(wait, 0.0, "step {k}"),
        }
        plant.apply(&u_want).unwrap();
    }
    let why = tracker
        .prefetch_stopped()
        .expect("the step gave up on the thread");
    assert!(why.contains("did not deliver"), "{why}");
    assert!(!tracker.prefetching());
}

/// The plan of an unconstrained step starts with the move the step applied (bit for bit),
/// and its first predicted state is the plant's next state up to the linearization's
/// second-order error.
#[test]
fn the_plan_starts_with_the_applied_move_and_predicts_the_next_state() {
    for solver in [Solver::Riccati, Solver::Condensed] {
        let (arm, nominal, mut config, steps) = planar_tracking_setup(solver, 60);
        config.relinearize_first = true; // the first stage from the state reached
        let mut tracker = LtvTracker::new(arm, nominal.clone(), &config).unwrap();
        let q0 = nominal.q[0].add_scalar(0.02);
        let mut plant = RobotPlant::new(arm, q0, nominal.v[0].clone(), config.ts, 4).unwrap();
        let mut plan = recede_track::Plan::default();
        let mut worst_q: f64 = 0.0;
        for k in 0..steps {
            let u = tracker.step(k, &plant.q, &plant.v).unwrap().u.clone();
            tracker.plan_into(&mut plan).unwrap();
            assert_eq!(plan.u.len(), config.horizon);
            assert_eq!(plan.u[0], u, "{solver:?}, step {k}");
            plant.step(&u).unwrap();
            if k >= 15 {
                worst_q = worst_q.max((&plan.q[0] - &plant.q).amax());
            }
        }
        // The first stage is the linearized flow at the previous move: second order in the
        // step from there (the curvature of f over Ts) and in the change of the move,
        // 3.2e-7 rad from step 15 on (measured); the bound is 3× that.
        assert!(
            worst_q < 1e-6,
            "{solver:?}: predicted vs reached state {worst_q:e}"
        );
    }
}
