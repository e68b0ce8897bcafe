//! The tracker's unconstrained step (deviation, entering stage, recursion or condensed
//! solve, first move) and its constrained step with no limit active (the first stage at the
//! measured state, the QP's one LQ solve, the fallback's choice), with and without the
//! offset-free Kalman filter, on a native model, counted by a global allocator.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use recede_track::RobotPlant;

mod common;

use common::planar_tracking_setup;
use recede_track::nalgebra::DVector;
use recede_track::{EstimatorConfig, JointBounds, LtvTracker, Measurement, Solver};

/// Counts allocations made by the current thread (the test harness's threads do not count).
struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn bump() {
    // try_with: the slot may be gone while the thread shuts down.
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        bump();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        bump();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        bump();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> usize {
    ALLOCATIONS.with(|c| c.get())
}

/// Limits the planar arm's tracking run never reaches.
fn wide_limits() -> JointBounds {
    JointBounds {
        lower: DVector::from_element(2, -3.0),
        upper: DVector::from_element(2, 3.0),
        velocity: DVector::from_element(2, 10.0),
        effort: DVector::from_element(2, 500.0),
        torque_rate: None,
        margin: 0.02,
    }
}

/// Allocations of each [`LtvTracker::step`] after two warm-up steps: the plant's move
/// happens outside the counted window. `constrained`: with [`wide_limits`] as a QP and the
/// first stage from the measured state, as `recede track` runs an arm.
fn step_allocations(
    solver: Solver,
    estimator: Option<EstimatorConfig>,
    constrained: bool,
) -> Vec<usize> {
    let (arm, nominal, mut scenario, steps) = planar_tracking_setup(solver, 40);
    scenario.estimator = estimator;
    scenario.relinearize_first = constrained;
    let ts = scenario.ts;
    let mut tracker = LtvTracker::new(arm, nominal.clone(), &scenario).unwrap();
    if constrained {
        tracker = tracker
            .with_constraints(wide_limits(), scenario.qp_settings())
            .unwrap();
    }
    let q0 = nominal.q[0].add_scalar(0.02);
    let robot = RobotPlant::new(arm, q0, nominal.v[0].clone(), ts, 2).unwrap();
    let mut plant = robot;
    let mut u = DVector::zeros(2);
    let mut counts = Vec::with_capacity(steps);
    for k in 0..steps {
        let before = allocations();
        let out = tracker.step(k, &plant.q, &plant.v).unwrap();
        counts.push(allocations() - before);
        assert_eq!(out.report.is_some(), constrained);
        if let Some(report) = &out.report {
            // No limit active: the QP's one LQ solve.
            assert_eq!((report.active, report.iterations), (0, 1), "step {k}");
        }
        u.copy_from(&out.u);
        plant.step(&u).unwrap();
    }
    counts.split_off(2)
}

#[test]
fn the_counter_sees_this_threads_allocations() {
    let before = allocations();
    let probe = std::hint::black_box(vec![1u8; 16]);
    assert!(allocations() > before && probe.len() == 16);
}

#[test]
fn the_unconstrained_step_allocates_nothing() {
    let filters = [
        None,
        Some(EstimatorConfig::new(Measurement::Position, true)),
        Some(EstimatorConfig::new(Measurement::State, true)),
        Some(EstimatorConfig::new(Measurement::Position, false)),
    ];
    for solver in [Solver::Riccati, Solver::Condensed] {
        for filter in &filters {
            let counts = step_allocations(solver, filter.clone(), false);
            assert!(
                counts.iter().all(|&c| c == 0),
                "{solver:?}, {filter:?}: allocations per step {counts:?}"
            );
        }
    }
}

#[test]
fn the_constrained_step_with_no_limit_active_allocates_nothing() {
    let filters = [
        None,
        Some(EstimatorConfig::new(Measurement::Position, true)),
        Some(EstimatorConfig::new(Measurement::State, true)),
    ];
    for filter in &filters {
        let counts = step_allocations(Solver::Riccati, filter.clone(), true);
        assert!(
            counts.iter().all(|&c| c == 0),
            "{filter:?}: allocations per step {counts:?}"
        );
    }
}

/// Along the plan (RTI: every stage linearized and discretized at the shifted plan, then
/// one solve) the step allocates nothing either, unconstrained and with the QP, on one
/// thread or with the ZOHs on the second.
#[test]
fn the_step_along_the_plan_allocates_nothing() {
    for (constrained, prefetch) in [(false, false), (true, false), (false, true)] {
        let (arm, nominal, mut config, steps) = planar_tracking_setup(Solver::Riccati, 30);
        config.linearization = recede_track::Linearization::Rti;
        let ts = config.ts;
        let mut tracker = LtvTracker::new(arm, nominal.clone(), &config).unwrap();
        if constrained {
            tracker = tracker
                .with_constraints(wide_limits(), config.qp_settings())
                .unwrap();
        }
        if prefetch {
            tracker.enable_prefetch().unwrap();
        }
        let q0 = nominal.q[0].add_scalar(0.02);
        let mut plant = RobotPlant::new(arm, q0, nominal.v[0].clone(), ts, 2).unwrap();
        let mut u = DVector::zeros(2);
        let mut counts = Vec::with_capacity(steps);
        for k in 0..steps {
            let before = allocations();
            let out = tracker.step(k, &plant.q, &plant.v).unwrap();
            counts.push(allocations() - before);
            u.copy_from(&out.u);
            plant.step(&u).unwrap();
        }
        // After two warm-up steps (the first iterates from the nominal: no plan yet).
        let counts = counts.split_off(2);
        assert!(
            counts.iter().all(|&c| c == 0),
            "constrained {constrained}, prefetch {prefetch}: allocations per step {counts:?}"
        );
    }
}
