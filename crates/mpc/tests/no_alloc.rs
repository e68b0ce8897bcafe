//! The per-step path of the receding-horizon loop (measure, fill the reference window,
//! solve, apply) allocates nothing once built.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use recede_mpc::nalgebra::{DMatrix, DVector};
use recede_mpc::{
    CondensedMpc, ConstantReference, Controller, LinearPlant, RecedingHorizonLoop, RiccatiMpc,
    Stage, Weights,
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
    let mut rh = RecedingHorizonLoop::with_dims(2, 1, 20).expect("small sizes");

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

/// Panda-sized (nx = 14, nu = 7) LTV stages with affine terms: every dimension is above the
/// 5×5 threshold at which nalgebra's `gemm` switches to an allocating `matrixmultiply`.
fn panda_stages(seed: u64, n: usize) -> Vec<Stage> {
    let (nx, nu) = (14, 7);
    let mut state = seed;
    // A small LCG keeps this file free of extra dependencies.
    let mut next = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    (0..n)
        .map(|_| {
            let a = DMatrix::identity(nx, nx) + DMatrix::from_fn(nx, nx, |_, _| 0.05 * next());
            let b = DMatrix::from_fn(nx, nu, |_, _| 0.1 * next());
            let d = DVector::from_fn(nx, |_, _| 0.01 * next());
            Stage::new(a, b, d).expect("valid stage")
        })
        .collect()
}

fn panda_weights() -> Weights {
    let q: Vec<f64> = (0..14).map(|i| if i < 7 { 100.0 } else { 1.0 }).collect();
    // Dense P (as from the DARE) exercises the general Q_bar B_bar block.
    let c = DMatrix::from_fn(14, 14, |i, j| ((i * 14 + j) as f64).sin());
    let p = DMatrix::from_diagonal(&DVector::from_vec(q.clone())) + &c * c.transpose();
    Weights::new(
        DMatrix::from_diagonal(&DVector::from_vec(q)),
        DMatrix::identity(7, 7) * 1e-2,
        p,
    )
    .expect("valid weights")
}

#[test]
fn panda_sized_ltv_update_and_solve_allocate_nothing() {
    let n = 20;
    let (s1, s2) = (panda_stages(1, n), panda_stages(2, n));
    let weights = panda_weights();
    let x = DVector::from_fn(14, |i, _| 0.01 * i as f64);
    let window: Vec<DVector<f64>> = (0..n)
        .map(|k| DVector::from_fn(14, |i, _| 0.001 * (k + i) as f64))
        .collect();
    let mut u_star = DVector::zeros(n * 7);
    let mut u = DVector::zeros(7);

    let mut condensed = CondensedMpc::ltv(&s1, &weights).expect("valid");
    let mut riccati = RiccatiMpc::new(14, 7, n, &weights).expect("valid");
    riccati.update(&s1).expect("valid"); // warm-up (nothing is lazily allocated, but be fair)
    condensed
        .solve_into(&x, Some(&window), &mut u_star)
        .expect("valid");
    riccati
        .solve_into(&x, Some(&window), &mut u_star)
        .expect("valid");

    // The counter sees what the old build did: nalgebra's `gemm` on 14×14 dynamic
    // matrices allocates `matrixmultiply` packing buffers even into a preallocated output.
    let mut prod = DMatrix::zeros(14, 14);
    let before = allocations();
    prod.gemm(1.0, &s1[0].a, &s1[1].a, 0.0);
    assert!(
        allocations() > before,
        "the counter misses matrixmultiply's buffers"
    );

    let before = allocations();
    for step in 0..6 {
        let stages = if step % 2 == 0 { &s2 } else { &s1 };
        condensed.update_ltv(stages).expect("same sizes");
        condensed
            .solve_into(&x, Some(&window), &mut u_star)
            .expect("valid");
        condensed.solve_into(&x, None, &mut u_star).expect("valid");
        condensed
            .first_move_into(&x, Some(&window), &mut u)
            .expect("valid");
    }
    let condensed_allocs = allocations() - before;

    let before = allocations();
    for step in 0..6 {
        let stages = if step % 2 == 0 { &s2 } else { &s1 };
        riccati.update(stages).expect("same sizes");
        riccati
            .solve_into(&x, Some(&window), &mut u_star)
            .expect("valid");
        riccati.solve_into(&x, None, &mut u_star).expect("valid");
        riccati
            .first_move_into(&x, Some(&window), &mut u)
            .expect("valid");
        riccati.control(step, &x, &window, &mut u).expect("valid");
        // The receding-horizon update: one stage enters, the ring moves on; the tracker
        // then applies the first move of the r = 0 feedforward.
        riccati.shift(&stages[step]).expect("same sizes");
        riccati.first_move_into(&x, None, &mut u).expect("valid");
        riccati
            .solve_into(&x, Some(&window), &mut u_star)
            .expect("valid");
    }
    let riccati_allocs = allocations() - before;
    assert_eq!(
        condensed_allocs, 0,
        "CondensedMpc update_ltv / solve allocated"
    );
    assert_eq!(
        riccati_allocs, 0,
        "RiccatiMpc update / shift / solve allocated"
    );
    // The work was real: both give the same nonzero first move (on the same window).
    riccati.update(&s1).expect("same sizes");
    let mut u_c = DVector::zeros(7);
    condensed
        .first_move_into(&x, Some(&window), &mut u_c)
        .expect("valid");
    riccati
        .first_move_into(&x, Some(&window), &mut u)
        .expect("valid");
    // Two backward-stable solutions of one problem: measured 5.0e-14 relative.
    assert!(u.amax() > 0.0 && (&u - &u_c).amax() <= 1.5e-13 * u.amax());
}

/// The Riccati QP solver into a kept [`QpSolution`]: nothing is allocated, for one LQ solve
/// (no limit active, or no bound at all) and for the interior point's iterations with an
/// active bound alike, once a first solve of each kind has sized the buffers.
///
/// [`QpSolution`]: recede_mpc::QpSolution
#[test]
fn constrained_riccati_solve_into_allocates_nothing() {
    use recede_mpc::{
        ConstrainedMpc, ConstraintSet, QpFormulation, QpSettings, QpSolution, QpSolver, QpStatus,
    };

    let c0 = allocations();
    let probe = std::hint::black_box(vec![1u8; 16]);
    assert!(allocations() > c0 && probe.len() == 16);

    let ts = 0.02;
    let a = DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0]);
    let b = DMatrix::from_row_slice(2, 1, &[0.5 * ts * ts, ts]);
    let weights = Weights::diagonal(&[10.0, 1.0], &[0.1], &[10.0, 1.0]).expect("valid");
    let settings = QpSettings {
        solver: QpSolver::InteriorPoint,
        formulation: QpFormulation::Sparse,
        ..QpSettings::default()
    };
    // Boxes far from the solution: every row exists, none is active.
    let wide = ConstraintSet::none()
        .with_input_box(
            DVector::from_element(1, -100.0),
            DVector::from_element(1, 100.0),
        )
        .with_state_box(
            DVector::from_element(2, -100.0),
            DVector::from_element(2, 100.0),
        );
    // The input held back at the start.
    let active = wide.clone().with_input_box(
        DVector::from_element(1, -0.01),
        DVector::from_element(1, 0.01),
    );
    // And the velocity held too: the interior point iterates.
    let state_active = active.clone().with_state_box(
        DVector::from_vec(vec![-100.0, -0.0005]),
        DVector::from_vec(vec![100.0, 0.0005]),
    );
    let x = DVector::from_vec(vec![0.5, 0.0]);
    for n in [5, 20] {
        let reference = vec![DVector::from_vec(vec![0.1, 0.0]); n];
        let mut qp = ConstrainedMpc::lti(&a, &b, &weights, n, settings.clone()).expect("valid");
        // Warm-up solves: the first sizes the buffers, the second the warm start's, the
        // iterations the best point's.
        for constraints in [&wide, &wide, &active, &state_active] {
            qp.solve(&x, Some(&reference), constraints).expect("valid");
        }
        let mut iterations = vec![];
        let mut sol = QpSolution::sized(n, 2, 1);
        for constraints in [&state_active, &active, &wide, &ConstraintSet::none()] {
            for _ in 0..3 {
                let before = allocations();
                qp.solve_into(&x, Some(&reference), constraints, &mut sol)
                    .expect("valid");
                let count = allocations() - before;
                let some_active =
                    std::ptr::eq(constraints, &active) || std::ptr::eq(constraints, &state_active);
                assert!(
                    sol.status == QpStatus::Solved
                        && (sol.active_constraints > 0) == some_active
                        && !sol.by_clarabel,
                    "{:?}, {} active",
                    sol.status,
                    sol.active_constraints
                );
                assert_eq!(count, 0, "N = {n}, {} iterations", sol.iterations);
                iterations.push(sol.iterations);
            }
        }
        // The interior point's iterations with a state bound active (and at the next solve,
        // which expects it still held), the active-set method's LQ solves with the input
        // bound alone (and at the next, which expects it), one LQ solve where no bound is
        // active (the unconstrained minimizer meets the wide boxes) or there are none.
        assert!(
            iterations[..4].iter().all(|i| *i > 3)
                && iterations[4..7].iter().all(|i| *i == 2)
                && iterations[7..].iter().all(|i| *i == 1),
            "{iterations:?}"
        );
    }
}
