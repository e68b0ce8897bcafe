//! `Zoh::discretize_affine_into`, `Expm::expm_into` and `SecondOrderZoh` (the ZOH the
//! tracker runs for every stage) allocate nothing after `new`.

use recede_zoh::nalgebra::{DMatrix, DVector};
use recede_zoh::{Discretize, Expm, SecondOrderZoh, Zoh};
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

#[test]
fn workspace_paths_do_not_allocate() {
    let (nx, nu) = (14, 7);
    // Norms from tiny (degree 3) to large (degree 13 with squarings), and a triangular case.
    let inputs: Vec<(DMatrix<f64>, f64)> = vec![
        (
            DMatrix::from_fn(nx, nx, |i, j| ((i * 7 + j * 3) % 5) as f64 - 2.0),
            1e-4,
        ),
        (
            DMatrix::from_fn(nx, nx, |i, j| ((i * 7 + j * 3) % 5) as f64 - 2.0),
            0.05,
        ),
        (
            DMatrix::from_fn(nx, nx, |i, j| ((i * 5 + j) % 7) as f64 - 3.0),
            10.0,
        ),
        (
            DMatrix::from_fn(nx, nx, |i, j| if j >= i { 1.0 + i as f64 } else { 0.0 }),
            5.0,
        ),
    ];
    let bc = DMatrix::from_fn(nx, nu, |i, j| (i + j) as f64 * 0.1);
    let c = DVector::from_fn(nx, |i, _| i as f64 * 0.01);
    let mut zoh = Zoh::new(nx, nu).expect("small size");
    let (mut a, mut b, mut d) = (
        DMatrix::zeros(nx, nx),
        DMatrix::zeros(nx, nu),
        DVector::zeros(nx),
    );
    let mut expm = Expm::new(nx).expect("small size");
    let mut out = DMatrix::zeros(nx, nx);
    let scaled: Vec<DMatrix<f64>> = inputs.iter().map(|(ac, ts)| ac * *ts).collect();
    for ((ac, ts), m) in inputs.iter().zip(&scaled) {
        let n = allocations_during(|| {
            zoh.discretize_affine_into(ac, &bc, &c, *ts, &mut a, &mut b, &mut d)
                .expect("finite input");
            zoh.discretize_into(ac, &bc, *ts, &mut a, &mut b)
                .expect("finite input");
            expm.expm_into(m, &mut out).expect("finite input");
        });
        assert_eq!(n, 0, "ts = {ts}: {n} allocations");
        assert!(a.iter().chain(out.iter()).all(|x| x.is_finite()));
    }
    // The counter works: the allocating API is seen.
    assert!(allocations_during(|| drop(recede_zoh::expm(&scaled[0]))) > 0);
}

/// A mechanical linearization `Ac = [[0, I], [Aq, Av]]`, `Bc = [[0], [Bv]]`, `c = [0; cv]`
/// with deterministic entries of arm-like size (gravity ~10, damping ~1, M⁻¹ ~ 10).
fn mechanical(nv: usize, nu: usize) -> (DMatrix<f64>, DMatrix<f64>, DVector<f64>) {
    let nx = 2 * nv;
    let mut ac = DMatrix::zeros(nx, nx);
    ac.view_mut((0, nv), (nv, nv)).fill_with_identity();
    for i in 0..nv {
        for j in 0..nv {
            ac[(nv + i, j)] = ((i * 7 + j * 3) % 5) as f64 * 2.0 - 4.0;
            ac[(nv + i, nv + j)] = ((i + 2 * j) % 3) as f64 * 0.5 - 0.5;
        }
    }
    let bc = DMatrix::from_fn(nx, nu, |i, j| {
        if i < nv {
            0.0
        } else {
            ((i + j) % 4) as f64 * 3.0 + 1.0
        }
    });
    let c = DVector::from_fn(nx, |i, _| if i < nv { 0.0 } else { 0.1 * i as f64 });
    (ac, bc, c)
}

#[test]
fn second_order_zoh_does_not_allocate() {
    // The counter works: a fresh workspace is seen.
    assert!(allocations_during(|| drop(SecondOrderZoh::new(7, 7).expect("small size"))) > 0);
    // nv = 3, 7 (Panda), 12, 16 take the fixed-size kernels (4 … 16 rows per column), 20 the
    // general one; the second sample time makes ‖Ts·Ac‖₁ > 1, which runs the general ZOH.
    for nv in [3, 7, 12, 16, 20] {
        let nu = nv;
        let (ac, bc, c) = mechanical(nv, nu);
        let norm = ac
            .column_iter()
            .map(|col| col.abs().sum())
            .fold(0.0, f64::max);
        let mut zoh = SecondOrderZoh::new(nv, nu).expect("small size");
        let (mut a, mut b, mut d) = (
            DMatrix::zeros(2 * nv, 2 * nv),
            DMatrix::zeros(2 * nv, nu),
            DVector::zeros(2 * nv),
        );
        for (ts, recurrence) in [(1e-3, true), (3.0 / norm, false)] {
            let mut degrees = [None; 2];
            let n = allocations_during(|| {
                zoh.discretize_affine_into(&ac, &bc, &c, ts, &mut a, &mut b, &mut d)
                    .expect("finite input");
                degrees[0] = zoh.last_degree();
                zoh.discretize_into(&ac, &bc, ts, &mut a, &mut b)
                    .expect("finite input");
                degrees[1] = zoh.last_degree();
            });
            assert_eq!(n, 0, "nv = {nv}, ts = {ts}: {n} allocations");
            // Which path ran: the power recurrence, or the general ZOH (`None`).
            assert_eq!(
                degrees.map(|d| d.is_some()),
                [recurrence; 2],
                "nv = {nv}, ts = {ts}: {degrees:?}"
            );
            assert!(a.iter().chain(b.iter()).all(|x| x.is_finite()));
        }
    }
}
