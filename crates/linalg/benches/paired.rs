//! The kernels of `benches/kernels.rs` timed against faer in interleaved rounds: each round
//! times a block of calls of ours, of faer's and of the input copy both need, in rotating
//! order, so that a machine whose speed drifts between seconds slows both sides alike
//! (criterion times one benchmark after the other). Medians of 200 rounds, copy subtracted.
//!
//! Run with `cargo bench -p recede-linalg --bench paired`; it writes
//! `target/paired-kernels.tsv`, which `python/kernel_record.py` adds to `docs/benchmarks.md`.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::linalg::lu::partial_pivoting as lu;
use faer::{Accum, Mat, MatMut, MatRef, Par};
use nalgebra::DMatrix;
use rand_chacha::ChaCha8Rng;
use recede_linalg::{
    cholesky_in_place, gemm, lu_solve_rows, matmul_rows, rhs_stride, spd_inverse_into,
    CholeskyScratch, View, ViewMut,
};
use std::hint::black_box;

mod common;
use common::{faer_cholesky, faer_scratch, random, rng, spd, to_faer};
use std::io::Write;
use std::time::Instant;

const ROUNDS: usize = 200;
/// Work per timed block: long enough for the clock, short against the machine's drift.
const BLOCK_NS: f64 = 20_000.0;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Nanoseconds per call of `ours` and `theirs`, each minus `copy` (the reset both do).
fn paired(copy: &mut dyn FnMut(), ours: &mut dyn FnMut(), theirs: &mut dyn FnMut()) -> (f64, f64) {
    let time = |f: &mut dyn FnMut(), reps: usize| {
        let t = Instant::now();
        for _ in 0..reps {
            f();
        }
        t.elapsed().as_nanos() as f64 / reps as f64
    };
    let probe = time(ours, 3).max(time(theirs, 3)).max(1.0);
    let reps = ((BLOCK_NS / probe) as usize).clamp(1, 100_000);
    let (mut c, mut o, mut t) = (Vec::new(), Vec::new(), Vec::new());
    for round in 0..ROUNDS {
        // Rotate the order so that no side always runs first in a round.
        for slot in 0..3 {
            match (round + slot) % 3 {
                0 => c.push(time(copy, reps)),
                1 => o.push(time(ours, reps)),
                _ => t.push(time(theirs, reps)),
            }
        }
    }
    let base = median(c);
    (median(o) - base, median(t) - base)
}

fn main() {
    let mut rows: Vec<(String, String, f64, f64)> = Vec::new();
    let mut rng = rng(11);
    let par = Par::Seq;

    for (m, k, n) in [(21, 14, 14), (21, 14, 21), (14, 7, 14), (7, 7, 14)] {
        let (a, b) = (random(&mut rng, m, k), random(&mut rng, k, n));
        let (fa, fb) = (to_faer(&a), to_faer(&b));
        let mut out = DMatrix::zeros(m, n);
        let mut fout = Mat::<f64>::zeros(m, n);
        let (o, t) = paired(
            &mut || {},
            &mut || {
                gemm(
                    1.0,
                    View::mat(black_box(&a)),
                    View::mat(&b),
                    0.0,
                    ViewMut::mat(&mut out),
                )
            },
            &mut || {
                faer::linalg::matmul::matmul(
                    fout.as_mut(),
                    Accum::Replace,
                    black_box(&fa).as_ref(),
                    fb.as_ref(),
                    1.0,
                    par,
                )
            },
        );
        rows.push(("gemm".into(), format!("{m}x{k}x{n}"), o, t));
    }

    for n in [7, 14, 28, 35, 70, 140, 210, 280, 350, 700] {
        let h = spd(&mut rng, n);
        let mut m = h.clone();
        let mut scratch = CholeskyScratch::new(n);
        let mut buf = faer_scratch(n);
        let cell = std::cell::RefCell::new(&mut m);
        let (o, t) = paired(
            &mut || cell.borrow_mut().copy_from(&h),
            &mut || {
                let mut m = cell.borrow_mut();
                m.copy_from(&h);
                cholesky_in_place(&mut m, &mut scratch).expect("SPD");
            },
            &mut || {
                let mut m = cell.borrow_mut();
                m.copy_from(&h);
                llt::factor::cholesky_in_place(
                    MatMut::from_column_major_slice_mut(m.as_mut_slice(), n, n),
                    Default::default(),
                    par,
                    MemStack::new(&mut buf),
                    Default::default(),
                )
                .expect("SPD");
            },
        );
        rows.push(("cholesky".into(), n.to_string(), o, t));
    }

    for n in [7, 14] {
        let h = spd(&mut rng, n);
        let mut s = h.clone();
        let (mut scratch, mut out) = (CholeskyScratch::new(n), DMatrix::zeros(n, n));
        let mut buf = faer_scratch(n);
        let mut fout = Mat::<f64>::zeros(n, n);
        let cell = std::cell::RefCell::new(&mut s);
        let (o, t) = paired(
            &mut || cell.borrow_mut().copy_from(&h),
            &mut || {
                let mut s = cell.borrow_mut();
                s.copy_from(&h);
                spd_inverse_into(1.0, &mut s, &mut scratch, &mut out).expect("SPD");
            },
            &mut || {
                let mut s = cell.borrow_mut();
                s.copy_from(&h);
                let l = MatMut::from_column_major_slice_mut(s.as_mut_slice(), n, n);
                faer_cholesky(l, &mut buf);
                llt::inverse::inverse(
                    fout.as_mut(),
                    MatRef::from_column_major_slice(s.as_slice(), n, n),
                    par,
                    MemStack::new(&mut buf),
                );
            },
        );
        rows.push(("spd_inverse".into(), n.to_string(), o, t));
    }

    // The matrix exponential's augmented 22 × 22 with its top 14 rows non-zero; faer gets
    // the product of the non-zero blocks and the LU solve of the 14 × 14 block.
    let (n, r) = (22, 14);
    let top = |rng: &mut ChaCha8Rng| {
        let mut m = random(rng, n, n);
        m.rows_mut(r, n - r).fill(0.0);
        m
    };
    let (a, b) = (top(&mut rng), top(&mut rng));
    let mut out = DMatrix::zeros(n, n);
    let fa = to_faer(&a.view((0, 0), (r, r)).into_owned());
    let fb = to_faer(&b.view((0, 0), (r, n)).into_owned());
    let mut fout = Mat::<f64>::zeros(r, n);
    let (o, t) = paired(
        &mut || {},
        &mut || {
            matmul_rows(
                n,
                r,
                black_box(a.as_slice()),
                b.as_slice(),
                out.as_mut_slice(),
                false,
            )
        },
        &mut || {
            faer::linalg::matmul::matmul(
                fout.as_mut(),
                Accum::Replace,
                black_box(&fa).as_ref(),
                fb.as_ref(),
                1.0,
                par,
            )
        },
    );
    rows.push(("expm".into(), "matmul 22 (r = 14)".into(), o, t));

    let mut v = &a * 0.1;
    for i in 0..n {
        v[(i, i)] += 1.0;
    }
    let u = top(&mut rng);
    let (mut lu_m, mut x) = (v.clone(), u.clone());
    let mut work = vec![0.0; n * rhs_stride(n)];
    let (fv, fu) = (
        to_faer(&v.view((0, 0), (r, r)).into_owned()),
        to_faer(&u.view((0, 0), (r, n)).into_owned()),
    );
    let (mut flu, mut fx) = (fv.clone(), fu.clone());
    let req = lu::factor::lu_in_place_scratch::<usize, f64>(r, r, par, Default::default())
        .or(lu::solve::solve_in_place_scratch::<usize, f64>(r, n, par));
    let mut buf = MemBuffer::new(req);
    let (mut perm, mut perm_inv) = (vec![0usize; r], vec![0usize; r]);
    let state = std::cell::RefCell::new((&mut lu_m, &mut x, &mut flu, &mut fx));
    let (o, t) = paired(
        &mut || {
            let mut st = state.borrow_mut();
            st.0.copy_from(&v);
            st.1.copy_from(&u);
        },
        &mut || {
            let mut st = state.borrow_mut();
            let (lu_m, x, _, _) = &mut *st;
            lu_m.copy_from(&v);
            x.copy_from(&u);
            lu_solve_rows(n, r, lu_m.as_mut_slice(), x.as_mut_slice(), &mut work).expect("regular");
        },
        &mut || {
            let mut st = state.borrow_mut();
            let (_, _, flu, fx) = &mut *st;
            flu.copy_from(&fv);
            fx.copy_from(&fu);
            let (_, p) = lu::factor::lu_in_place(
                flu.as_mut(),
                &mut perm,
                &mut perm_inv,
                par,
                MemStack::new(&mut buf),
                Default::default(),
            );
            lu::solve::solve_in_place(
                flu.as_ref(),
                flu.as_ref(),
                p,
                fx.as_mut(),
                par,
                MemStack::new(&mut buf),
            );
        },
    );
    rows.push(("expm".into(), "lu solve 22 (r = 14)".into(), o, t));

    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/paired-kernels.tsv");
    let mut file = std::fs::File::create(&path).expect("target/ is writable");
    println!(
        "{:<12} {:<22} {:>10} {:>10} {:>14}",
        "kernel", "shape", "recede ns", "faer ns", "faer / recede"
    );
    for (kernel, shape, o, t) in &rows {
        println!(
            "{kernel:<12} {shape:<22} {o:>10.1} {t:>10.1} {:>14.2}",
            t / o
        );
        writeln!(file, "{kernel}\t{shape}\t{o}\t{t}").expect("write");
    }
}
