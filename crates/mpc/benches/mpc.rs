//! One LTV control step at Panda size (nx = 14, nu = 7): rebuild the problem for new stages
//! `(A_k, B_k, d_k)`, then solve for `U*` with a reference, by condensing
//! ([`CondensedMpc::update_ltv`] + `solve_into`) and by the Riccati recursion
//! ([`RiccatiMpc::update`] or [`RiccatiMpc::shift`] + `solve_into`).
//!
//! Run with `cargo bench -p recede-mpc --bench mpc -- --warm-up-time 1 --measurement-time 3`;
//! `shift` is the receding-horizon update (one new stage). The figures go to
//! `docs/benchmarks.md`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use recede_mpc::nalgebra::{DMatrix, DVector};
use recede_mpc::{
    CondensedMpc, ConstrainedMpc, ConstraintSet, QpFormulation, QpSettings, QpSolver, RiccatiMpc,
    Stage, Weights,
};
use std::hint::black_box;

const NQ: usize = 7;
const TS: f64 = 0.005;
const HORIZONS: [usize; 4] = [10, 20, 50, 100];

/// Arm-like stages: `Ac = [[0, I], [K_k, D_k]]`, `Bc = [[0], [M_k⁻¹]]`, drift `c_k`,
/// discretized by ZOH at Ts = 5 ms; every stage is a different linearization.
fn stages(n: usize, seed: u64) -> Vec<Stage> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut u = |r, c, s: f64| DMatrix::from_fn(r, c, |_, _| s * rng.random_range(-1.0..1.0));
    let nx = 2 * NQ;
    let l = u(NQ, NQ, 1.0);
    let m_inv = &l * l.transpose() * 20.0 + DMatrix::identity(NQ, NQ);
    let (k0, d0) = (u(NQ, NQ, 50.0), u(NQ, NQ, 5.0));
    (0..n)
        .map(|_| {
            let mut ac = DMatrix::zeros(nx, nx);
            ac.view_mut((0, NQ), (NQ, NQ)).fill_with_identity();
            ac.view_mut((NQ, 0), (NQ, NQ))
                .copy_from(&(&k0 + u(NQ, NQ, 5.0)));
            ac.view_mut((NQ, NQ), (NQ, NQ))
                .copy_from(&(&d0 + u(NQ, NQ, 0.5)));
            let mut bc = DMatrix::zeros(nx, NQ);
            bc.view_mut((NQ, 0), (NQ, NQ)).copy_from(&m_inv);
            let c = DVector::from_fn(nx, |i, _| if i < NQ { 0.0 } else { 0.1 });
            let z = recede_zoh::discretize_affine(&ac, &bc, &c, TS).expect("finite model");
            Stage::new(z.a, z.b, z.d).expect("valid stage")
        })
        .collect()
}

fn weights() -> Weights {
    let q: Vec<f64> = (0..2 * NQ)
        .map(|i| if i < NQ { 1e4 } else { 10.0 })
        .collect();
    Weights::diagonal(&q, &[1e-3; NQ], &q).expect("valid weights")
}

/// Two stage windows to alternate (so that no update sees the stages of the last one),
/// a reference and a state.
struct Window {
    s1: Vec<Stage>,
    s2: Vec<Stage>,
    r: Vec<DVector<f64>>,
    x: DVector<f64>,
}

impl Window {
    fn new(n: usize) -> Self {
        Self {
            s1: stages(n, 1),
            s2: stages(n, 2),
            r: reference(n),
            x: DVector::from_fn(2 * NQ, |i, _| 0.01 * i as f64),
        }
    }
}

fn reference(n: usize) -> Vec<DVector<f64>> {
    (0..n)
        .map(|k| DVector::from_fn(2 * NQ, |i, _| 0.01 * ((k + i) as f64).sin()))
        .collect()
}

fn condensed(cr: &mut Criterion) {
    let mut group = cr.benchmark_group("condensed update_ltv+solve_into nx=14 nu=7");
    for n in HORIZONS {
        let Window { s1, s2, r, x } = Window::new(n);
        let mut mpc = CondensedMpc::ltv(&s1, &weights()).expect("valid problem");
        let mut u = DVector::zeros(n * NQ);
        let mut flip = false;
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                // Alternate the stages so that every step really rebuilds.
                flip = !flip;
                let s = if flip { &s1 } else { &s2 };
                mpc.update_ltv(black_box(s)).expect("same sizes");
                mpc.solve_into(black_box(&x), Some(&r), &mut u)
                    .expect("valid input");
            })
        });
    }
    group.finish();
}

fn riccati(cr: &mut Criterion) {
    let mut group = cr.benchmark_group("riccati update+solve_into nx=14 nu=7");
    for n in HORIZONS {
        let Window { s1, s2, r, x } = Window::new(n);
        let mut mpc = RiccatiMpc::new(2 * NQ, NQ, n, &weights()).expect("valid problem");
        let mut u = DVector::zeros(n * NQ);
        let mut flip = false;
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                flip = !flip;
                let s = if flip { &s1 } else { &s2 };
                mpc.update(black_box(s)).expect("same sizes");
                mpc.solve_into(black_box(&x), Some(&r), &mut u)
                    .expect("valid input");
            })
        });
    }
    group.finish();
}

/// The receding-horizon update: one stage enters (`shift`), the rest of the window is kept.
fn riccati_shift(cr: &mut Criterion) {
    let mut group = cr.benchmark_group("riccati shift+solve_into nx=14 nu=7");
    for n in HORIZONS {
        let Window { s1, s2, r, x } = Window::new(n);
        let mut mpc = RiccatiMpc::ltv(&s1, &weights()).expect("valid problem");
        let mut u = DVector::zeros(n * NQ);
        let mut next = 0;
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                next = (next + 1) % n;
                mpc.shift(black_box(&s2[next])).expect("same sizes");
                mpc.solve_into(black_box(&x), Some(&r), &mut u)
                    .expect("valid input");
            })
        });
    }
    group.finish();
}

/// Stable arm-like stages (what a gravity-loaded arm around a stable configuration gives):
/// `Ac = [[0, I], [−M⁻¹K_k, −M⁻¹D]]` with `K_k`, `D` positive definite.
fn stable_stages(n: usize, seed: u64) -> Vec<Stage> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut u = |r, c, s: f64| DMatrix::from_fn(r, c, |_, _| s * rng.random_range(-1.0..1.0));
    let nx = 2 * NQ;
    let l = u(NQ, NQ, 1.0);
    let m_inv = &l * l.transpose() * 20.0 + DMatrix::identity(NQ, NQ);
    (0..n)
        .map(|_| {
            let g = u(NQ, NQ, 1.0);
            let stiffness = &g * g.transpose() * 5.0 + DMatrix::identity(NQ, NQ) * 20.0;
            let mut ac = DMatrix::zeros(nx, nx);
            ac.view_mut((0, NQ), (NQ, NQ)).fill_with_identity();
            ac.view_mut((NQ, 0), (NQ, NQ))
                .copy_from(&(-&m_inv * stiffness));
            ac.view_mut((NQ, NQ), (NQ, NQ)).copy_from(&(-&m_inv * 0.5));
            let mut bc = DMatrix::zeros(nx, NQ);
            bc.view_mut((NQ, 0), (NQ, NQ)).copy_from(&m_inv);
            let c = DVector::from_fn(nx, |i, _| if i < NQ { 0.0 } else { 0.1 });
            let z = recede_zoh::discretize_affine(&ac, &bc, &c, TS).expect("finite model");
            Stage::new(z.a, z.b, z.d).expect("valid stage")
        })
        .collect()
}

/// The constrained QP at N = 20 on stable arm-like stages, with a torque box that the 0.3 rad
/// offset saturates and soft position/velocity boxes: Clarabel on the sparse form against
/// the Riccati solver; the Riccati solver with the torque box alone (the active-set
/// method, which on one of the two problems does not settle within its iterations and hands
/// over to the interior point) and where no bound is active (one LQ solve). (On the open-loop unstable stages of the other benches the
/// interior point needs up to ~40 iterations and hands some solves to Clarabel.)
fn constrained(cr: &mut Criterion) {
    let mut group = cr.benchmark_group("constrained qp nx=14 nu=7 N=20");
    let n = 20;
    let (s1, s2) = (stable_stages(n, 1), stable_stages(n, 2));
    let x = DVector::from_fn(2 * NQ, |i, _| if i < NQ { 0.3 } else { 0.0 });
    let tau = DVector::from_vec(vec![87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]);
    let x_max = DVector::from_fn(2 * NQ, |i, _| if i < NQ { 2.5 } else { 2.0 });
    let c = ConstraintSet::none()
        .with_input_box(-&tau, tau.clone())
        .with_state_box(-&x_max, x_max.clone());
    // The same offset 50× smaller: no bound is active, the tracking steps' usual case.
    let x_small = &x * 0.02;
    // The torque box alone: the active-set method holds it.
    let torque_only = ConstraintSet::none().with_input_box(-&tau, tau.clone());
    for (name, solver, x, c) in [
        ("clarabel sparse", QpSolver::Clarabel, &x, &c),
        ("riccati ipm", QpSolver::InteriorPoint, &x, &c),
        (
            "riccati torque box active",
            QpSolver::InteriorPoint,
            &x,
            &torque_only,
        ),
        (
            "riccati no bound active",
            QpSolver::InteriorPoint,
            &x_small,
            &c,
        ),
    ] {
        let settings = QpSettings {
            solver,
            formulation: QpFormulation::Sparse,
            ..QpSettings::default()
        };
        let mut qp = ConstrainedMpc::ltv(&s1, &weights(), settings).expect("valid problem");
        let mut out = recede_mpc::QpSolution::sized(n, 2 * NQ, NQ);
        let mut flip = false;
        group.bench_function(name, |b| {
            b.iter(|| {
                flip = !flip;
                let s = if flip { &s1 } else { &s2 };
                qp.update(black_box(s)).expect("same sizes");
                qp.solve_into(black_box(x), None, c, &mut out)
                    .expect("valid input");
                out.iterations
            })
        });
    }
    group.finish();
}

criterion_group!(benches, condensed, riccati, riccati_shift, constrained);
criterion_main!(benches);
