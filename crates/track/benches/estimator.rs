//! One step of the offset-free Kalman filter at Panda size (nv = 7, 21 states, positions
//! measured): the measurement update and the time update of [`KalmanEstimator`] (block form
//! of `F`, leading identity of `C`, the workspace's kernels, no allocation), against the same
//! filter written with nalgebra's dense products (`F P Fᵀ`, `P Cᵀ S⁻¹`, LU inverse of `S`);
//! the block form again with an armature estimate (the disturbance's covariance input `B S`);
//! and one step of the armature estimate ([`ArmatureEstimator`]: second difference, residual
//! torque, high-pass, Gram update and the fit's `7 × 7` inverse).
//!
//! Run with `cargo bench -p recede-track --bench estimator -- --warm-up-time 1
//! --measurement-time 3`; `make bench` records it in `docs/benchmarks.md`.

use criterion::{criterion_group, criterion_main, Criterion};
use recede_track::estimator::KalmanEstimator;
use recede_track::nalgebra::{DMatrix, DVector};
use recede_track::ArmatureEstimator;
use recede_track::{EstimatorConfig, Measurement};
use std::hint::black_box;

const NV: usize = 7;
const TS: f64 = 0.001;

/// A stage of arm-like shape: `A = I + Ts [[0, I], [K, D]]`, `B = [Ts²/2 M⁻¹; Ts M⁻¹]`.
fn stage() -> (DMatrix<f64>, DMatrix<f64>, DVector<f64>, DMatrix<f64>) {
    let n = 2 * NV;
    let l = DMatrix::from_fn(NV, NV, |i, j| ((i * 7 + j * 3) % 11) as f64 / 11.0 - 0.4);
    let m = &l * l.transpose() + DMatrix::identity(NV, NV) * 0.05;
    let m_inv = m.clone().try_inverse().expect("M is positive definite");
    let mut a = DMatrix::identity(n, n);
    for i in 0..NV {
        a[(i, NV + i)] = TS;
        for j in 0..NV {
            a[(NV + i, j)] += TS * 0.3 * ((i + 2 * j) % 5) as f64;
            a[(NV + i, NV + j)] -= TS * 0.1 * ((3 * i + j) % 4) as f64;
        }
    }
    let mut b = DMatrix::zeros(n, NV);
    b.view_mut((0, 0), (NV, NV))
        .copy_from(&(&m_inv * (TS * TS / 2.0)));
    b.view_mut((NV, 0), (NV, NV)).copy_from(&(&m_inv * TS));
    (a, b, DVector::from_element(n, 1e-6), m)
}

/// The textbook filter with full matrices: the reference the block form is measured against.
struct Dense {
    z: DVector<f64>,
    p: DMatrix<f64>,
    f: DMatrix<f64>,
    g: DMatrix<f64>,
    c: DMatrix<f64>,
    v: DMatrix<f64>,
    w: DMatrix<f64>,
    affine: DVector<f64>,
}

impl Dense {
    fn step(&mut self, y: &DVector<f64>, du: &DVector<f64>) {
        let s = &self.c * &self.p * self.c.transpose() + &self.v;
        let gain = &self.p * self.c.transpose() * s.try_inverse().expect("S is invertible");
        self.z += &gain * (y - &self.c * &self.z);
        self.p = &self.p - &gain * &self.c * &self.p;
        self.z = &self.f * &self.z + &self.g * du + &self.affine;
        self.p = &self.f * &self.p * self.f.transpose() + &self.w;
    }
}

fn bench(c: &mut Criterion) {
    let (a, b, d, m) = stage();
    let config = EstimatorConfig::new(Measurement::Position, true);
    let mut filter = KalmanEstimator::new(NV, TS, &config, &m).expect("filter");
    let y = DVector::from_fn(NV, |i, _| 1e-4 * i as f64);
    let du = DVector::from_fn(NV, |i, _| 0.1 * i as f64);
    let mut group = c.benchmark_group("offset-free filter, nv = 7, positions measured");
    group.bench_function("KalmanEstimator update + predict", |bench| {
        bench.iter(|| {
            filter.update(black_box(&y)).expect("update");
            filter.predict(&a, &b, &d, black_box(&du));
        })
    });
    let mut with_armature = KalmanEstimator::new(NV, TS, &config, &m).expect("filter");
    with_armature.set_armature(&DMatrix::from_diagonal(&DVector::from_element(NV, 0.05)));
    group.bench_function(
        "KalmanEstimator update + predict, with an armature",
        |bench| {
            bench.iter(|| {
                with_armature.update(black_box(&y)).expect("update");
                with_armature.predict(&a, &b, &d, black_box(&du));
            })
        },
    );
    let (n, nz) = (2 * NV, 3 * NV);
    let mut f = DMatrix::identity(nz, nz);
    f.view_mut((0, 0), (n, n)).copy_from(&a);
    f.view_mut((0, n), (n, NV)).copy_from(&b);
    let mut g = DMatrix::zeros(nz, NV);
    g.view_mut((0, 0), (n, NV)).copy_from(&b);
    let mut affine = DVector::zeros(nz);
    affine.rows_mut(0, n).copy_from(&d);
    let mut dense = Dense {
        z: DVector::zeros(nz),
        p: filter.covariance().clone(),
        f,
        g,
        c: DMatrix::identity(nz, nz).rows(0, NV).into_owned(),
        v: DMatrix::identity(NV, NV) * 1e-10,
        w: DMatrix::identity(nz, nz) * 1e-8,
        affine,
    };
    group.bench_function("nalgebra dense F P Fᵀ", |bench| {
        bench.iter(|| dense.step(black_box(&y), black_box(&du)))
    });
    group.finish();
    let mut group = c.benchmark_group("armature estimate, nv = 7");
    let mut armature = ArmatureEstimator::new(NV, TS, &m);
    let velocity_input_inverse = &m / TS;
    let mut k = 0_usize;
    group.bench_function("ArmatureEstimator measure + applied", |bench| {
        bench.iter(|| {
            // A moving arm, so that every step fits.
            k += 1;
            let t = k as f64 * TS;
            let theta = DVector::from_fn(NV, |i, _| (t * (3.0 + i as f64)).sin() * 0.1);
            armature.measure(black_box(&theta), &velocity_input_inverse);
            armature.applied(black_box(&du), false);
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
