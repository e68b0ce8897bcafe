//! Affine ZOH of the lesson's joint (nx = 2, nu = 1) and of a Panda-sized arm
//! (nx = 14, nu = 7: a 22×22 exponential) through the allocation-free workspace.
//!
//! Also the tracker's call (no affine term) through `Zoh` (Padé) and `SecondOrderZoh` (power
//! recurrence) at Ts = 1 ms and 5 ms. Run with
//! `cargo bench -p recede-zoh -- --warm-up-time 1 --measurement-time 3`; the figures go to
//! `docs/benchmarks.md`.

use criterion::{criterion_group, criterion_main, Criterion};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use recede_zoh::nalgebra::{DMatrix, DVector};
use recede_zoh::{expm, Discretize, SecondOrderZoh, Zoh};
use std::hint::black_box;

/// `Ac = [[0, I], [K, D]]`, `Bc = [[0], [M⁻¹]]` with arm-like magnitudes.
fn arm(nq: usize, seed: u64) -> (DMatrix<f64>, DMatrix<f64>, DVector<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut u = |r, c, s: f64| DMatrix::from_fn(r, c, |_, _| s * rng.random_range(-1.0..1.0));
    let nx = 2 * nq;
    let mut ac = DMatrix::zeros(nx, nx);
    ac.view_mut((0, nq), (nq, nq)).fill_with_identity();
    ac.view_mut((nq, 0), (nq, nq)).copy_from(&u(nq, nq, 50.0));
    ac.view_mut((nq, nq), (nq, nq)).copy_from(&u(nq, nq, 5.0));
    let l = u(nq, nq, 1.0);
    let mut bc = DMatrix::zeros(nx, nq);
    bc.view_mut((nq, 0), (nq, nq))
        .copy_from(&(&l * l.transpose() * 20.0 + DMatrix::identity(nq, nq)));
    let c = DVector::from_fn(nx, |i, _| 0.1 * i as f64);
    (ac, bc, c)
}

fn bench(cr: &mut Criterion) {
    let lesson = (
        DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]),
        DMatrix::from_row_slice(2, 1, &[0.0, 1.0]),
        DVector::from_row_slice(&[0.0, 0.0]),
    );
    let panda = arm(7, 1);
    for (name, (ac, bc, c), ts) in [
        ("zoh_affine nx=2 nu=1 ts=0.02", lesson, 0.02),
        ("zoh_affine nx=14 nu=7 ts=0.005", panda.clone(), 0.005),
        ("zoh_affine nx=14 nu=7 ts=0.05", panda, 0.05),
    ] {
        let (nx, nu) = (ac.nrows(), bc.ncols());
        let mut zoh = Zoh::new(nx, nu).expect("small size");
        let mut a = DMatrix::zeros(nx, nx);
        let mut b = DMatrix::zeros(nx, nu);
        let mut d = DVector::zeros(nx);
        cr.bench_function(name, |bn| {
            bn.iter(|| {
                zoh.discretize_affine_into(
                    black_box(&ac),
                    black_box(&bc),
                    black_box(&c),
                    black_box(ts),
                    &mut a,
                    &mut b,
                    &mut d,
                )
                .expect("valid input")
            })
        });
    }
    // The same Panda-sized model through both workspaces, without the affine term (the
    // tracker's call), at 1 kHz and at 200 Hz.
    let (ac, bc, _) = arm(7, 1);
    for ts in [0.001, 0.005] {
        let (mut a, mut b) = (DMatrix::zeros(14, 14), DMatrix::zeros(14, 7));
        let (mut general, mut second_order) = (
            Zoh::new(14, 7).expect("small size"),
            SecondOrderZoh::new(7, 7).expect("small size"),
        );
        type Run<'a> = &'a mut dyn FnMut(&mut DMatrix<f64>, &mut DMatrix<f64>);
        let cases: [(&str, Run<'_>); 2] = [
            ("Zoh nx=14 nu=7", &mut |a, b| {
                general
                    .discretize_into(black_box(&ac), black_box(&bc), black_box(ts), a, b)
                    .expect("valid input")
            }),
            ("SecondOrderZoh nv=7 nu=7", &mut |a, b| {
                second_order
                    .discretize_into(black_box(&ac), black_box(&bc), black_box(ts), a, b)
                    .expect("valid input")
            }),
        ];
        for (name, run) in cases {
            cr.bench_function(&format!("{name} ts={ts}"), |bn| {
                bn.iter(|| run(&mut a, &mut b))
            });
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let big = DMatrix::from_fn(22, 22, |_, _| rng.random_range(-1.0..1.0)) * 30.0;
    cr.bench_function("expm 22x22 norm~300 (allocating)", |bn| {
        bn.iter(|| expm(black_box(&big)).expect("finite"))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
