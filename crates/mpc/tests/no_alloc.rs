//! The per-step path of the receding-horizon loop (measure, fill the reference window,
//! solve, apply) allocates nothing once built.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use recede_mpc::nalgebra::{DMatrix, DVector};
use recede_mpc::{
    CondensedMpc, ConstantReference, LinearPlant, RecedingHorizonLoop, Stage, Weights,
};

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

#[test]
fn lesson_loop_allocates_nothing_per_step() {
    // The counter sees this thread's allocations (otherwise the test proves nothing).
    let c0 = allocations();
    let probe = std::hint::black_box(vec![1u8; 16]);
    assert!(allocations() > c0 && probe.len() == 16);

    let ts = 0.02;
    let a = DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0]);
    let b = DMatrix::from_row_slice(2, 1, &[0.5 * ts * ts, ts]);
    let weights = Weights::diagonal(&[10.0, 1.0], &[0.1], &[10.0, 1.0]).expect("valid");
    let mut mpc = CondensedMpc::lti(&a, &b, &weights, 20).expect("valid");
    let mut plant =
        LinearPlant::new(a.clone(), b.clone(), DVector::from_vec(vec![0.5, 0.0])).expect("valid");
    // A nonzero reference exercises the B_barᵀ Q_bar (d_bar − R_k) path too.
    let reference = ConstantReference(DVector::from_vec(vec![0.1, 0.0]));
    let mut rh = RecedingHorizonLoop::with_dims(2, 1, 20);

    let mut counts = Vec::with_capacity(64);
    let cl = rh
        .run(&mut plant, &mut mpc, &reference, 50, |rec| {
            // Vec::push within capacity does not allocate.
            counts.push((rec.k, allocations()));
        })
        .expect("loop runs");
    assert_eq!(counts.len(), 50);
    let (_, after_warmup) = counts[1];
    let (_, at_end) = counts[49];
    assert_eq!(
        at_end - after_warmup,
        0,
        "allocations inside the loop: {counts:?}"
    );
    // Even the first step allocates nothing: all buffers exist before it.
    assert_eq!(counts[0].1, counts[49].1);
    // The loop did run.
    assert!(cl.inputs[0][0].abs() > 0.0);

    // Manual stepping and the LTV update path with the same buffers.
    let stage = Stage::linear(a, b).expect("valid");
    let stages = vec![stage; 20];
    let mut ltv = CondensedMpc::ltv(&stages, &weights).expect("valid");
    let mut u_star = DVector::zeros(20);
    let x = DVector::from_vec(vec![0.3, -0.1]);
    let window = vec![DVector::from_vec(vec![0.1, 0.0]); 20];
    ltv.update_ltv(&stages).expect("same sizes"); // warm-up
    let before = allocations();
    for k in 0..10 {
        ltv.update_ltv(&stages).expect("same sizes");
        ltv.solve_into(&x, Some(&window), &mut u_star)
            .expect("valid");
        let rec = rh
            .step(50 + k, &mut plant, &mut mpc, &reference)
            .expect("step");
        assert_eq!(rec.k, 50 + k);
    }
    assert_eq!(
        allocations() - before,
        0,
        "update_ltv / solve_into / step allocated"
    );
}
