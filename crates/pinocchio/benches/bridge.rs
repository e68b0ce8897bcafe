//! Cost of the bridge on Panda (7 DOF, fingers locked) from Rust.
//!
//! Compares the two single-point linearizations (ABA derivatives at `τ`, and the
//! inverse-dynamics derivatives at `a` that the tracker's stages call) and the batches. Run
//! with `cargo bench -p recede-pinocchio --bench bridge -- --warm-up-time 1
//! --measurement-time 3`; the figures go to `docs/benchmarks.md`.
use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use nalgebra::{DMatrix, DVector};
use recede_pinocchio::{example_robot_data_file, PinocchioModel};
use recede_robot::{ContinuousLinearization, Dynamics};

fn nv_of(model: &PinocchioModel) -> usize {
    model.nv()
}
use std::hint::black_box;

const HORIZON: usize = 20;

fn panda() -> PinocchioModel {
    let urdf = example_robot_data_file("panda_description/urdf/panda.urdf")
        .expect("example-robot-data is installed in the venv");
    let locked = [
        ("panda_finger_joint1".to_string(), 0.0),
        ("panda_finger_joint2".to_string(), 0.0),
    ];
    PinocchioModel::from_urdf(&urdf, &locked).expect("panda loads")
}

/// A deterministic trajectory-like set of points: smooth in k, away from singularities.
fn points(model: &PinocchioModel, n: usize) -> Vec<(DVector<f64>, DVector<f64>, DVector<f64>)> {
    let nv = model.nv();
    (0..n)
        .map(|k| {
            let t = k as f64 * 0.005;
            let angles = DVector::from_fn(nv, |i, _| 0.3 * (1.0 + i as f64 + t).sin());
            let q = model
                .integrate(&model.neutral(), &angles)
                .expect("sizes match");
            let v = DVector::from_fn(nv, |i, _| 0.5 * (2.0 * t + i as f64).cos());
            let tau = DVector::from_fn(nv, |i, _| (i as f64 - 3.0) * 0.7);
            (q, v, tau)
        })
        .collect()
}

fn columns(points: &[(DVector<f64>, DVector<f64>, DVector<f64>)], pick: usize) -> DMatrix<f64> {
    let cols: Vec<DVector<f64>> = points
        .iter()
        .map(|p| match pick {
            0 => p.0.clone(),
            1 => p.1.clone(),
            _ => p.2.clone(),
        })
        .collect();
    DMatrix::from_columns(&cols)
}

fn bench(c: &mut Criterion) {
    let mut model = panda();
    let pts = points(&model, HORIZON);
    let (q, v, tau) = pts[0].clone();
    let (qs, vs, taus) = (columns(&pts, 0), columns(&pts, 1), columns(&pts, 2));

    let mut g = c.benchmark_group("panda");
    g.bench_function("linearize (1 point)", |b| {
        b.iter(|| black_box(model.linearize(black_box(&q), &v, &tau).expect("finite")))
    });
    let a = DVector::from_fn(nv_of(&model), |i, _| 0.2 * i as f64 - 0.5);
    let tau_a = model.rnea(&q, &v, &a).expect("finite");
    let mut out = ContinuousLinearization::zeros(nv_of(&model));
    g.bench_function("linearize_point_into (ABA derivatives, 1 point)", |b| {
        b.iter(|| {
            model
                .linearize_point_into(black_box(&q), &v, &tau_a, &mut out)
                .expect("finite")
        })
    });
    g.bench_function(
        "linearize_at_acceleration_point_into (RNEA derivatives, 1 point)",
        |b| {
            b.iter(|| {
                model
                    .linearize_at_acceleration_point_into(black_box(&q), &v, &a, &mut out)
                    .expect("finite")
            })
        },
    );
    g.bench_function("linearize_batch_arrays (20 points)", |b| {
        b.iter(|| {
            black_box(
                model
                    .linearize_batch_arrays(black_box(&qs), &vs, &taus)
                    .expect("finite"),
            )
        })
    });
    g.bench_function("Dynamics::linearize_batch (20 points)", |b| {
        b.iter(|| black_box(model.linearize_batch(black_box(&pts)).expect("finite")))
    });
    g.bench_function("linearize x20 (20 calls)", |b| {
        b.iter(|| {
            for (q, v, tau) in &pts {
                black_box(model.linearize(q, v, tau).expect("finite"));
            }
        })
    });
    g.bench_function("aba (1 point)", |b| {
        b.iter(|| black_box(model.aba(black_box(&q), &v, &tau).expect("finite")))
    });
    g.bench_function("rnea_batch_arrays (20 points)", |b| {
        b.iter(|| {
            black_box(
                model
                    .rnea_batch_arrays(black_box(&qs), &vs, &taus)
                    .expect("finite"),
            )
        })
    });
    g.bench_function("integrate (native)", |b| {
        b.iter_batched(
            || v.clone(),
            |dq| black_box(model.integrate(&q, &dq)),
            BatchSize::SmallInput,
        )
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
