//! One Python call per batch gives exactly the per-point results: same Pinocchio
//! algorithms on the same inputs, so equality is bitwise, not approximate.
mod common;

use common::{random_state, uniform, KINOVA, PANDA};
use nalgebra::{DMatrix, DVector};
use recede_pinocchio::PinocchioModel;
use recede_robot::Dynamics;

type Points = Vec<(DVector<f64>, DVector<f64>, DVector<f64>)>;

fn points(model: &PinocchioModel, seed: u64, n: usize) -> Points {
    let mut rng = common::rng(seed);
    (0..n)
        .map(|_| {
            let (q, v) = random_state(model, &mut rng);
            (q, v, uniform(&mut rng, model.nv(), 5.0))
        })
        .collect()
}

fn columns(points: &Points) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
    let q: Vec<_> = points.iter().map(|p| p.0.clone()).collect();
    let v: Vec<_> = points.iter().map(|p| p.1.clone()).collect();
    let x: Vec<_> = points.iter().map(|p| p.2.clone()).collect();
    (
        DMatrix::from_columns(&q),
        DMatrix::from_columns(&v),
        DMatrix::from_columns(&x),
    )
}

fn check(model: &mut PinocchioModel, seed: u64) {
    let pts = points(model, seed, 20);
    let (qs, vs, xs) = columns(&pts);

    let single: Vec<_> = pts
        .iter()
        .map(|(q, v, t)| model.linearize(q, v, t).expect("lin"))
        .collect();
    assert_eq!(model.linearize_batch(&pts).expect("batch"), single);
    // The in-place call of the control loop: one buffer reused over all points, first
    // given with wrong shapes (it is resized).
    let mut buffer = recede_robot::ContinuousLinearization {
        ac: DMatrix::from_element(1, 3, f64::NAN),
        bc: DMatrix::zeros(0, 0),
        f: DVector::from_element(5, f64::NAN),
    };
    for ((q, v, t), want) in pts.iter().zip(&single) {
        model
            .linearize_into(q, v, t, &mut buffer)
            .expect("lin into");
        assert_eq!(&buffer, want);
    }
    assert_eq!(
        model.linearize_batch_arrays(&qs, &vs, &xs).expect("arrays"),
        single
    );

    let tau: Vec<_> = pts
        .iter()
        .map(|(q, v, a)| model.rnea(q, v, a).expect("rnea"))
        .collect();
    assert_eq!(model.rnea_batch(&pts).expect("rnea batch"), tau);
    assert_eq!(
        model.rnea_batch_arrays(&qs, &vs, &xs).expect("rnea arrays"),
        DMatrix::from_columns(&tau)
    );

    let ddq: Vec<_> = pts
        .iter()
        .map(|(q, v, t)| model.aba(q, v, t).expect("aba"))
        .collect();
    assert_eq!(
        model.aba_batch_arrays(&qs, &vs, &xs).expect("aba arrays"),
        DMatrix::from_columns(&ddq)
    );

    let g: Vec<_> = pts
        .iter()
        .map(|(q, _, _)| model.gravity(q).expect("g"))
        .collect();
    assert_eq!(
        model.gravity_batch(&qs).expect("g batch"),
        DMatrix::from_columns(&g)
    );

    let m: Vec<_> = pts
        .iter()
        .map(|(q, _, _)| model.mass_matrix(q).expect("M"))
        .collect();
    assert_eq!(model.mass_matrix_batch(&qs).expect("M batch"), m);

    let c: Vec<_> = pts
        .iter()
        .map(|(q, v, _)| model.coriolis(q, v).expect("C"))
        .collect();
    assert_eq!(model.coriolis_batch(&qs, &vs).expect("C batch"), c);

    // Points are not mixed up: the batch is not constant.
    assert_ne!(single[0], single[1]);

    // A duplicate (its own pin.Data) on a second thread, calling while this one does: the
    // same bits at every point, and the original's results are not disturbed.
    let mut copy = model.duplicate().expect("duplicate");
    let from_thread = std::thread::scope(|scope| {
        let pts = &pts;
        let worker = scope.spawn(move || {
            pts.iter()
                .map(|(q, v, t)| copy.linearize(q, v, t).expect("lin on the copy"))
                .collect::<Vec<_>>()
        });
        let here: Vec<_> = pts
            .iter()
            .map(|(q, v, t)| model.linearize(q, v, t).expect("lin"))
            .collect();
        assert_eq!(here, single);
        worker.join().expect("thread")
    });
    assert_eq!(from_thread, single);
}

#[test]
fn panda_batches_equal_points() {
    let mut model = common::load(&PANDA);
    check(&mut model, 7);
}

#[test]
fn kinova_batches_equal_points() {
    let mut model = common::load(&KINOVA);
    check(&mut model, 8);
}

#[test]
fn empty_batches_are_empty() {
    let mut model = common::load(&PANDA);
    assert!(model.linearize_batch(&[]).expect("empty").is_empty());
    assert!(model.rnea_batch(&[]).expect("empty").is_empty());
    let (nq, nv) = (model.nq(), model.nv());
    let q = DMatrix::zeros(nq, 0);
    let v = DMatrix::zeros(nv, 0);
    assert_eq!(
        model.aba_batch_arrays(&q, &v, &v).expect("empty").ncols(),
        0
    );
    assert!(model.mass_matrix_batch(&q).expect("empty").is_empty());
}
