//! The bounds of one solve: checked, their finite entries recorded in the pattern that fixes
//! the QP's structure, and looked up per stage.
use nalgebra::DVector;

use super::{ConstrainedMpc, ConstraintSet};
use crate::linalg::{check_finite_v, check_len};
use crate::MpcError;

/// Bound `list[stage][j]` for a validated list of 0, 1 or N entries.
pub(super) fn bound_at(list: &[DVector<f64>], stage: usize, j: usize, absent: f64) -> f64 {
    match list.len() {
        0 => absent,
        1 => list[0][j],
        _ => list[stage][j],
    }
}

/// Checks a lower/upper pair of bound lists and records which entries are finite.
#[allow(clippy::too_many_arguments)]
fn check_box(
    kind: &'static str,
    (what_lo, what_hi): (&'static str, &'static str),
    (entry_lo, entry_hi): (&'static str, &'static str),
    lo: &[DVector<f64>],
    hi: &[DVector<f64>],
    n: usize,
    horizon: usize,
    finite: &mut [(bool, bool)],
) -> Result<(), MpcError> {
    for (what, entry, list) in [(what_lo, entry_lo, lo), (what_hi, entry_hi, hi)] {
        if !(list.is_empty() || list.len() == 1 || list.len() == horizon) {
            return Err(MpcError::DimensionMismatch {
                what,
                expected: (horizon, n),
                got: (list.len(), list.first().map_or(0, |v| v.len())),
            });
        }
        for v in list {
            check_len(entry, v, n)?;
        }
    }
    for stage in 0..horizon {
        for j in 0..n {
            let l = bound_at(lo, stage, j, f64::NEG_INFINITY);
            let u = bound_at(hi, stage, j, f64::INFINITY);
            for (what, v) in [(what_lo, l), (what_hi, u)] {
                if v.is_nan() {
                    return Err(MpcError::NanBound {
                        what,
                        stage,
                        index: j,
                    });
                }
            }
            if l > u || l == f64::INFINITY || u == f64::NEG_INFINITY {
                return Err(MpcError::InvalidBounds {
                    what: kind,
                    stage,
                    index: j,
                    lower: l,
                    upper: u,
                });
            }
            finite[stage * n + j] = (l.is_finite(), u.is_finite());
        }
    }
    Ok(())
}

impl ConstrainedMpc {
    /// Checks the reference window: `N` entries of length nx, all finite.
    pub(super) fn check_reference(&self, reference: &[DVector<f64>]) -> Result<(), MpcError> {
        if reference.len() != self.horizon {
            return Err(MpcError::DimensionMismatch {
                what: "reference",
                expected: (self.horizon, self.nx),
                got: (reference.len(), reference.first().map_or(0, |r| r.len())),
            });
        }
        for r in reference {
            check_len("reference entry", r, self.nx)?;
            check_finite_v("reference", r)?;
        }
        Ok(())
    }

    /// Validates the bounds and fills `self.pattern`.
    pub(super) fn check_constraints(&mut self, c: &ConstraintSet) -> Result<(), MpcError> {
        let (nx, nu, n) = (self.nx, self.nu, self.horizon);
        self.pattern.resize(nx, nu, n);
        check_box(
            "input box",
            ("u_min", "u_max"),
            ("u_min entry", "u_max entry"),
            &c.u_min,
            &c.u_max,
            nu,
            n,
            &mut self.pattern.input,
        )?;
        check_box(
            "state box",
            ("x_min", "x_max"),
            ("x_min entry", "x_max entry"),
            &c.x_min,
            &c.x_max,
            nx,
            n,
            &mut self.pattern.state,
        )?;
        if let Some(u_prev) = &c.u_prev {
            check_len("u_prev", u_prev, nu)?;
            check_finite_v("u_prev", u_prev)?;
        }
        if let Some(du) = &c.du_max {
            check_len("du_max", du, nu)?;
            for (index, &value) in du.iter().enumerate() {
                if value.is_nan() || value < 0.0 {
                    return Err(MpcError::InvalidRateLimit { index, value });
                }
                self.pattern.rate[index] = value.is_finite();
            }
            self.pattern.rate_first = c.u_prev.is_some();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::lesson;
    use super::*;

    #[test]
    fn bound_lists_of_one_or_n_entries() {
        let mut qp = lesson();
        let x = DVector::from_vec(vec![0.5, 0.0]);
        let per_stage: Vec<DVector<f64>> = (0..20)
            .map(|i| DVector::from_element(1, if i == 0 { -0.1 } else { -1.0 }))
            .collect();
        let c = ConstraintSet {
            u_min: per_stage,
            ..ConstraintSet::none()
        };
        let s = qp.solve(&x, None, &c).expect("valid");
        assert!((s.u[0] + 0.1).abs() < 1e-9 && s.u[1] < -0.1);
        let c = ConstraintSet {
            u_min: vec![DVector::from_element(1, -1.0); 3],
            ..ConstraintSet::none()
        };
        assert!(matches!(
            qp.solve(&x, None, &c).unwrap_err(),
            MpcError::DimensionMismatch {
                what: "u_min",
                expected: (20, 1),
                got: (3, 1)
            }
        ));
    }
}
