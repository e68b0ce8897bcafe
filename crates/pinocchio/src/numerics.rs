//! The linear algebra on Pinocchio's results: `Ac`, `Bc`, `f` from their blocks, and
//! `M⁻¹` and `−M⁻¹ D` for the inverse-dynamics linearization. Plain slices and nalgebra
//! matrices, no Python, so the tests here need no venv.
use crate::error::PinocchioError;
use nalgebra::DMatrix;
use recede_robot::ContinuousLinearization;

/// `Ac = [[0, I], [∂q̈/∂q, ∂q̈/∂v]]`, `Bc = [[0], [M⁻¹]]`, `f = [v; q̈]` from row-major
/// blocks; `M⁻¹` is symmetrized from its upper triangle.
pub(crate) fn assemble(
    nv: usize,
    v: &[f64],
    ddq_dq: &[f64],
    ddq_dv: &[f64],
    minv: &[f64],
    ddq: &[f64],
) -> ContinuousLinearization {
    let mut out = ContinuousLinearization::zeros(nv);
    clear_linearization(&mut out, nv);
    write_lower_block(&mut out.ac, nv, 0, ddq_dq);
    write_lower_block(&mut out.ac, nv, nv, ddq_dv);
    write_lower_block(&mut out.bc, nv, 0, minv);
    symmetrize_minv(&mut out.bc, nv);
    out.f.rows_mut(0, nv).copy_from_slice(v);
    out.f.rows_mut(nv, nv).copy_from_slice(ddq);
    out
}

/// Reallocates `out` only if its shapes are not those of `nv` velocities.
pub(crate) fn fit_linearization(out: &mut ContinuousLinearization, nv: usize) {
    let nx = 2 * nv;
    if out.ac.shape() != (nx, nx) || out.bc.shape() != (nx, nv) || out.f.len() != nx {
        *out = ContinuousLinearization::zeros(nv);
    }
}
/// The fixed blocks of a linearization: `Ac = [[0, I], [·, ·]]`, `Bc = [[0], [·]]`.
pub(crate) fn clear_linearization(out: &mut ContinuousLinearization, nv: usize) {
    // On the slices: nalgebra's strided views are slower per entry here.
    let ac = out.ac.as_mut_slice();
    ac.fill(0.0);
    for i in 0..nv {
        ac[i + (nv + i) * 2 * nv] = 1.0;
    }
    for col in out.bc.as_mut_slice().chunks_exact_mut(2 * nv) {
        col[..nv].fill(0.0);
    }
}

/// A row-major `nv × nv` block into rows `nv..2nv`, columns `c0..c0 + nv` of the
/// column-major `m` (`2nv` rows).
pub(crate) fn write_lower_block(m: &mut DMatrix<f64>, nv: usize, c0: usize, values: &[f64]) {
    let columns = m.as_mut_slice().chunks_exact_mut(2 * nv).skip(c0).take(nv);
    for (c, col) in columns.enumerate() {
        for (dst, x) in col[nv..].iter_mut().zip(values[c..].iter().step_by(nv)) {
            *dst = *x;
        }
    }
}

/// `M⁻¹` in rows `nv..` of `Bc` from its upper triangle (Pinocchio guarantees that one).
pub(crate) fn symmetrize_minv(bc: &mut DMatrix<f64>, nv: usize) {
    for c in 0..nv {
        for r in c + 1..nv {
            bc[(nv + r, c)] = bc[(nv + c, r)];
        }
    }
}

/// Scratch of [`inverse_inertia`]: `M` (then `L`) and `M⁻¹`, each `nv × nv`, and the
/// factorization scratch for `nv > 8`.
#[derive(Debug, Clone)]
pub(crate) struct InertiaWork {
    m: DMatrix<f64>,
    scratch: recede_linalg::CholeskyScratch,
    inverse: DMatrix<f64>,
}

impl InertiaWork {
    pub(crate) fn new(nv: usize) -> Self {
        Self {
            m: DMatrix::zeros(nv, nv),
            scratch: recede_linalg::CholeskyScratch::new(nv),
            inverse: DMatrix::zeros(nv, nv),
        }
    }
}

/// `M⁻¹ = L⁻ᵀL⁻¹` (`M = LLᵀ` by Cholesky) into rows `nv..` of `Bc` from the upper triangle
/// of `M` (row-major or column-major), exactly symmetric. `Err` when `M` is not numerically
/// positive definite.
pub(crate) fn inverse_inertia(
    m: &[f64],
    row_major: bool,
    nv: usize,
    work: &mut InertiaWork,
    bc: &mut DMatrix<f64>,
) -> Result<(), PinocchioError> {
    // The lower triangle of `M` from the upper one (Pinocchio fills only that).
    for j in 0..nv {
        for i in j..nv {
            work.m[(i, j)] = if row_major {
                m[j * nv + i]
            } else {
                m[i * nv + j]
            };
        }
    }
    recede_linalg::spd_inverse_into(1.0, &mut work.m, &mut work.scratch, &mut work.inverse)
        .map_err(|e| PinocchioError::NotPositiveDefinite {
            what: "the joint-space inertia M(q) (computeRNEADerivatives)",
            pivot: e.pivot,
        })?;
    bc.rows_mut(nv, nv).copy_from(&work.inverse);
    Ok(())
}

/// Rows `nv..` of columns `c0..c0 + nv` of `Ac` ← `−M⁻¹ D` for the row-major `D`, with `M⁻¹`
/// in rows `nv..` of `bc`.
pub(crate) fn minus_minv_times(
    bc: &DMatrix<f64>,
    nv: usize,
    d: &[f64],
    ac: &mut DMatrix<f64>,
    c0: usize,
) {
    use recede_linalg::{gemm, View, ViewMut};
    let minv = View::mat(bc).block(nv, 0, nv, nv);
    // Row-major `D`: entry (i, j) at `d[i·nv + j]`.
    let d = View::new(d, nv, nv, nv, 1);
    gemm(-1.0, minv, d, 0.0, ViewMut::mat(ac).block(nv, c0, nv, nv));
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `M⁻¹` from either storage order of `M` (Pinocchio returns `data.M` in Fortran order),
    /// using its upper triangle only; a matrix that is not positive definite is named.
    #[test]
    fn inertia_inverse_reads_the_upper_triangle_in_either_order() {
        for nv in [3, 11] {
            let x = DMatrix::from_fn(nv, nv, |i, j| ((i * 7 + j * 3) % 5) as f64 * 0.1);
            let m = &x * x.transpose() + DMatrix::identity(nv, nv) * 2.0;
            inertia_inverse_case(nv, &m);
        }
    }

    fn inertia_inverse_case(nv: usize, m: &DMatrix<f64>) {
        let want = m.clone().try_inverse().expect("invertible");
        for row_major in [true, false] {
            // The strict lower triangle holds garbage: only the upper one may be read.
            let mut stored = m.clone();
            for j in 0..nv {
                for i in j + 1..nv {
                    stored[(i, j)] = f64::NAN;
                }
            }
            let values: Vec<f64> = if row_major {
                stored.transpose().as_slice().to_vec()
            } else {
                stored.as_slice().to_vec()
            };
            let mut work = InertiaWork::new(nv);
            let mut bc = DMatrix::zeros(2 * nv, nv);
            inverse_inertia(&values, row_major, nv, &mut work, &mut bc).expect("SPD");
            let got = bc.rows(nv, nv).into_owned();
            // κ(M) < 4 here: a few units of roundoff of |M⁻¹| on either side (measured
            // ≤ 5.3·u against nalgebra's LU inverse): 16·u.
            let err = (&got - &want).amax() / want.amax();
            assert!(
                err <= 8.0 * f64::EPSILON,
                "nv {nv}, row-major {row_major}: {err:e}"
            );
            assert_eq!(got, got.transpose());
        }
        // Pivot 1 fails: M[1, 1] − M[1, 0]²/M[0, 0] = 1 − 4 < 0.
        let mut indefinite = m.clone();
        indefinite[(0, 0)] = 1.0;
        indefinite[(1, 1)] = 1.0;
        indefinite[(0, 1)] = 2.0;
        indefinite[(1, 0)] = 2.0;
        let values = indefinite.as_slice().to_vec();
        let mut bc = DMatrix::zeros(2 * nv, nv);
        let err = inverse_inertia(&values, true, nv, &mut InertiaWork::new(nv), &mut bc)
            .expect_err("indefinite");
        assert!(
            matches!(
                err,
                PinocchioError::NotPositiveDefinite {
                    what: "the joint-space inertia M(q) (computeRNEADerivatives)",
                    pivot: 1
                }
            ),
            "{err:?}"
        );
        assert!(
            err.to_string()
                .ends_with("check the URDF's link masses and inertias"),
            "{err}"
        );
    }

    #[test]
    fn assembled_linearization_has_the_documented_blocks() {
        let nv = 2;
        let lin = assemble(
            nv,
            &[0.5, -0.5],
            &[1.0, 2.0, 3.0, 4.0],
            &[5.0, 6.0, 7.0, 8.0],
            &[9.0, 10.0, 0.0, 11.0], // lower triangle unset, as Pinocchio leaves it
            &[12.0, 13.0],
        );
        #[rustfmt::skip]
        let ac = DMatrix::from_row_slice(4, 4, &[
            0.0, 0.0, 1.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
            1.0, 2.0, 5.0, 6.0,
            3.0, 4.0, 7.0, 8.0,
        ]);
        let bc = DMatrix::from_row_slice(4, 2, &[0.0, 0.0, 0.0, 0.0, 9.0, 10.0, 10.0, 11.0]);
        assert_eq!(lin.ac, ac);
        assert_eq!(lin.bc, bc);
        assert_eq!(lin.f.as_slice(), &[0.5, -0.5, 12.0, 13.0]);
    }
}
