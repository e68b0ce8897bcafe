//! Inputs and faer calls shared by the kernel benches.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::{Mat, MatMut, Par};
use nalgebra::DMatrix;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

pub fn random(rng: &mut ChaCha8Rng, r: usize, c: usize) -> DMatrix<f64> {
    DMatrix::from_fn(r, c, |_, _| rng.random_range(-1.0..1.0))
}

/// A well-conditioned SPD matrix (`X Xᵀ + n I`).
pub fn spd(rng: &mut ChaCha8Rng, n: usize) -> DMatrix<f64> {
    let x = random(rng, n, n);
    &x * x.transpose() + DMatrix::identity(n, n) * n as f64
}

pub fn to_faer(m: &DMatrix<f64>) -> Mat<f64> {
    Mat::from_fn(m.nrows(), m.ncols(), |i, j| m[(i, j)])
}

/// Scratch for faer's sequential Cholesky and its inverse of `n × n`.
pub fn faer_scratch(n: usize) -> MemBuffer {
    MemBuffer::new(
        llt::factor::cholesky_in_place_scratch::<f64>(n, Par::Seq, Default::default())
            .or(llt::inverse::inverse_scratch::<f64>(n, Par::Seq)),
    )
}

/// faer's sequential `M = L Lᵀ` in place.
pub fn faer_cholesky(m: MatMut<'_, f64>, buf: &mut MemBuffer) {
    llt::factor::cholesky_in_place(
        m,
        Default::default(),
        Par::Seq,
        MemStack::new(buf),
        Default::default(),
    )
    .expect("SPD");
}
