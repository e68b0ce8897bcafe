//! Each kernel of recede-linalg against faer on the shapes the crates run: the Riccati
//! recursion of a 7-joint arm (`nx = 14`, `nu = 7`, stacked `[B A]` of 21 columns), the
//! condensed Hessian (`N·nu = 140` at N = 20) and the matrix exponential of the ZOH
//! (`nx + nu + 1 = 22`, top `r = 14` rows non-zero).
//!
//! Run with `cargo bench -p recede-linalg --bench kernels`; `make bench` records the
//! medians in `docs/benchmarks.md`. faer runs sequentially (`Par::Seq`) with its scratch
//! allocated once outside the timed loop, as our kernels do.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::linalg::lu::partial_pivoting as lu;
use faer::{Accum, Mat, Par};
use nalgebra::DMatrix;
use rand_chacha::ChaCha8Rng;
use recede_linalg::{
    cholesky_in_place, gemm, lu_solve_rows, matmul_rows, rhs_stride, spd_inverse_into,
    CholeskyScratch, View, ViewMut,
};
use std::hint::black_box;

mod common;
use common::{faer_cholesky, faer_scratch, random, rng, spd, to_faer};

/// `C = A B` for the products of one Riccati stage.
fn gemm_shapes(c: &mut Criterion) {
    let mut rng = rng(1);
    let mut group = c.benchmark_group("gemm");
    for (m, k, n) in [(21, 14, 14), (21, 14, 21), (14, 7, 14), (7, 7, 14)] {
        let (a, b) = (random(&mut rng, m, k), random(&mut rng, k, n));
        let mut out = DMatrix::zeros(m, n);
        group.bench_function(format!("{m}x{k}x{n}/recede"), |bench| {
            bench.iter(|| {
                gemm(
                    1.0,
                    View::mat(black_box(&a)),
                    View::mat(black_box(&b)),
                    0.0,
                    ViewMut::mat(&mut out),
                )
            })
        });
        let (fa, fb) = (to_faer(&a), to_faer(&b));
        let mut fout = Mat::<f64>::zeros(m, n);
        group.bench_function(format!("{m}x{k}x{n}/faer"), |bench| {
            bench.iter(|| {
                faer::linalg::matmul::matmul(
                    fout.as_mut(),
                    Accum::Replace,
                    black_box(&fa).as_ref(),
                    black_box(&fb).as_ref(),
                    1.0,
                    Par::Seq,
                )
            })
        });
    }
    group.finish();
}

/// `M = L Lᵀ` at the stage Hessian's size (7), the state size (14) and the condensed
/// Hessian's `N·nu` at N = 10, 20, 50, 100 (70, 140, 350, 700): our blocked code inside
/// `BLOCKED_SIZES`, faer outside.
fn cholesky_sizes(c: &mut Criterion) {
    let mut rng = rng(2);
    let mut group = c.benchmark_group("cholesky");
    for n in [7, 14, 70, 140, 350, 700] {
        let m = spd(&mut rng, n);
        let mut scratch = CholeskyScratch::new(n);
        group.bench_function(format!("{n}/recede"), |bench| {
            bench.iter_batched_ref(
                || m.clone(),
                |x| cholesky_in_place(x, &mut scratch).expect("SPD"),
                BatchSize::SmallInput,
            )
        });
        let fm = to_faer(&m);
        let mut buf = faer_scratch(n);
        group.bench_function(format!("{n}/faer"), |bench| {
            bench.iter_batched_ref(
                || fm.clone(),
                |x| faer_cholesky(x.as_mut(), &mut buf),
                BatchSize::SmallInput,
            )
        });
    }
    group.finish();
}

/// `S⁻¹` of the stage Hessian (n = nu = 7: the unrolled build) and beyond the unrolled
/// sizes (14).
fn spd_inverse_sizes(c: &mut Criterion) {
    let mut rng = rng(3);
    let mut group = c.benchmark_group("spd_inverse");
    for n in [7, 14] {
        let m = spd(&mut rng, n);
        let (mut scratch, mut out) = (CholeskyScratch::new(n), DMatrix::zeros(n, n));
        group.bench_function(format!("{n}/recede"), |bench| {
            bench.iter_batched_ref(
                || m.clone(),
                |x| spd_inverse_into(1.0, x, &mut scratch, &mut out).expect("SPD"),
                BatchSize::SmallInput,
            )
        });
        let fm = to_faer(&m);
        let par = Par::Seq;
        let mut buf = faer_scratch(n);
        let mut fout = Mat::<f64>::zeros(n, n);
        group.bench_function(format!("{n}/faer"), |bench| {
            bench.iter_batched_ref(
                || fm.clone(),
                |x| {
                    faer_cholesky(x.as_mut(), &mut buf);
                    llt::inverse::inverse(fout.as_mut(), x.as_ref(), par, MemStack::new(&mut buf));
                },
                BatchSize::SmallInput,
            )
        });
    }
    group.finish();
}

/// The matrix exponential's augmented `22 × 22` with the top 14 rows non-zero: its squaring
/// product and its Padé solve `V X = U`. faer gets the same work in its own terms: the
/// product of the non-zero blocks (`14 × 14` by `14 × 22`), and LU + solve of the `14 × 14`
/// block with 22 right-hand sides.
fn expm_shapes(c: &mut Criterion) {
    let (n, r) = (22, 14);
    let mut rng = rng(4);
    let top = |rng: &mut ChaCha8Rng| {
        let mut m = random(rng, n, n);
        m.rows_mut(r, n - r).fill(0.0);
        m
    };
    let (a, b) = (top(&mut rng), top(&mut rng));
    let mut group = c.benchmark_group("expm");
    let mut out = DMatrix::zeros(n, n);
    group.bench_function("matmul 22 (r = 14)/recede", |bench| {
        bench.iter(|| {
            matmul_rows(
                n,
                r,
                black_box(a.as_slice()),
                black_box(b.as_slice()),
                out.as_mut_slice(),
                false,
            )
        })
    });
    let fa = to_faer(&a.view((0, 0), (r, r)).into_owned());
    let fb = to_faer(&b.view((0, 0), (r, n)).into_owned());
    let mut fout = Mat::<f64>::zeros(r, n);
    group.bench_function("matmul 22 (r = 14)/faer", |bench| {
        bench.iter(|| {
            faer::linalg::matmul::matmul(
                fout.as_mut(),
                Accum::Replace,
                black_box(&fa).as_ref(),
                black_box(&fb).as_ref(),
                1.0,
                Par::Seq,
            )
        })
    });

    // A well-conditioned V (as the Padé denominator is: near I) and a dense right-hand side.
    let mut v = a.clone() * 0.1;
    for i in 0..n {
        v[(i, i)] += 1.0;
    }
    let u = top(&mut rng);
    let mut rows = vec![0.0; n * rhs_stride(n)];
    group.bench_function("lu solve 22 (r = 14)/recede", |bench| {
        bench.iter_batched_ref(
            || (v.clone(), u.clone()),
            |(lu, x)| {
                lu_solve_rows(n, r, lu.as_mut_slice(), x.as_mut_slice(), &mut rows)
                    .expect("regular")
            },
            BatchSize::SmallInput,
        )
    });
    let fv = to_faer(&v.view((0, 0), (r, r)).into_owned());
    let fu = to_faer(&u.view((0, 0), (r, n)).into_owned());
    let par = Par::Seq;
    let req = lu::factor::lu_in_place_scratch::<usize, f64>(r, r, par, Default::default())
        .or(lu::solve::solve_in_place_scratch::<usize, f64>(r, n, par));
    let mut buf = MemBuffer::new(req);
    let (mut perm, mut perm_inv) = (vec![0usize; r], vec![0usize; r]);
    group.bench_function("lu solve 22 (r = 14)/faer", |bench| {
        bench.iter_batched_ref(
            || (fv.clone(), fu.clone()),
            |(lu_m, x)| {
                let (_, p) = lu::factor::lu_in_place(
                    lu_m.as_mut(),
                    &mut perm,
                    &mut perm_inv,
                    par,
                    MemStack::new(&mut buf),
                    Default::default(),
                );
                lu::solve::solve_in_place(
                    lu_m.as_ref(),
                    lu_m.as_ref(),
                    p,
                    x.as_mut(),
                    par,
                    MemStack::new(&mut buf),
                );
            },
            BatchSize::SmallInput,
        )
    });
    group.finish();
}

criterion_group!(
    kernels,
    gemm_shapes,
    cholesky_sizes,
    spd_inverse_sizes,
    expm_shapes
);
criterion_main!(kernels);
