//! The control loop's in-place linearizations (`Dynamics::linearize_into`,
//! `Dynamics::linearize_at_acceleration_into`) make no Rust heap allocation once warm.
//!
//! What the count covers: every allocation through Rust's global allocator, i.e. the
//! bridge's own code, pyo3 and rust-numpy. CPython allocates its objects (the argument
//! tuple, Pinocchio's result tuple and array views) with its own allocators (pymalloc and
//! `PyMem_RawMalloc` → libc `malloc`), which a Rust global allocator does not see.
mod common;

use common::{random_state, uniform, Arm, KINOVA, PANDA};
use recede_robot::{ContinuousLinearization, Dynamics};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// Counts allocations made by the current thread (tests run on several threads).
struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator unchanged; only bumps a thread-local counter,
// which needs no allocation (const-initialized `Cell`).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` above.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations_during(f: impl FnOnce()) -> usize {
    let before = ALLOCATIONS.with(Cell::get);
    f();
    ALLOCATIONS.with(Cell::get) - before
}

fn check(arm: &Arm, seed: u64) {
    let mut model = common::load(arm);
    let nv = model.nv();
    let mut rng = common::rng(seed);
    let points: Vec<_> = (0..4)
        .map(|_| {
            let (q, v) = random_state(&model, &mut rng);
            let a = uniform(&mut rng, nv, 3.0);
            let tau = model.rnea(&q, &v, &a).expect("rnea");
            (q, v, a, tau)
        })
        .collect();
    let mut out = ContinuousLinearization::zeros(nv);
    // Warm-up: pyo3's interned attribute names and the model's input arrays exist from
    // here on.
    let (q, v, a, tau) = &points[0];
    model.linearize_into(q, v, tau, &mut out).expect("ABA");
    model
        .linearize_at_acceleration_into(q, v, a, tau, &mut out)
        .expect("RNEA");
    for (k, (q, v, a, tau)) in points.iter().enumerate() {
        let n = allocations_during(|| {
            model.linearize_into(q, v, tau, &mut out).expect("ABA");
        });
        assert_eq!(
            n, 0,
            "{} point {k}: linearize_into allocated {n} times",
            arm.name
        );
        let n = allocations_during(|| {
            model
                .linearize_at_acceleration_into(q, v, a, tau, &mut out)
                .expect("RNEA");
        });
        assert_eq!(
            n, 0,
            "{} point {k}: linearize_at_acceleration_into allocated {n} times",
            arm.name
        );
    }
    // The counter works: the allocating call is seen, exactly its result's `Ac`, `Bc`, `f`.
    let (q, v, _, tau) = &points[0];
    assert_eq!(
        allocations_during(|| drop(model.linearize(q, v, tau).expect("ABA"))),
        3
    );
}

#[test]
fn in_place_linearizations_do_not_allocate_on_panda() {
    check(&PANDA, 61);
}

/// Continuous joints: nq = 9, nv = 6.
#[test]
fn in_place_linearizations_do_not_allocate_on_kinova() {
    check(&KINOVA, 62);
}

/// Panda with its fingers free: nv = 9, above the sizes `−M⁻¹ ∂τ/∂x` unrolls.
#[test]
fn in_place_linearizations_do_not_allocate_with_nine_joints() {
    const PANDA_FREE: Arm = Arm {
        name: "panda, fingers free",
        urdf: PANDA.urdf,
        locked: &[],
    };
    check(&PANDA_FREE, 63);
}
