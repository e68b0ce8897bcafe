//! Lesson §6: the optimal value `V_N` as a Lyapunov function of the closed loop.

use nalgebra::DVector;

use crate::linalg::{check_len, shape};
use crate::{CondensedMpc, MpcError, Weights};

/// Outcome of [`check_lyapunov_decrease`].
#[derive(Debug, Clone, PartialEq)]
pub struct LyapunovCheck {
    /// Every entry of `per_step` is `≤ tol`.
    pub holds: bool,
    /// Largest entry of `per_step` (`−∞` if there are no steps).
    pub worst_margin: f64,
    /// `V_N(x_{k+1}) − V_N(x_k) + x_kᵀQx_k + u_kᵀRu_k` for each step k; ≤ 0 when `V_N`
    /// decreases by at least the stage cost.
    pub per_step: Vec<f64>,
}

/// Checks `V_N(x_{k+1}) − V_N(x_k) ≤ −(x_kᵀQx_k + u_kᵀRu_k)` (with `r = 0`) along a
/// recorded closed loop: `states[k]` is the state at step k and `inputs[k]` the input
/// applied at it, so `inputs` needs at least `states.len() − 1` entries (a
/// [`crate::receding::ClosedLoop`] with `final_state` pushed onto `states` fits).
///
/// With `P` = DARE solution `V_N(x) = xᵀPx` and the decrease holds with equality up to
/// roundoff; pass `tol` of order `1e-9·V_N(x_0)`.
pub fn check_lyapunov_decrease(
    mpc: &CondensedMpc,
    weights: &Weights,
    states: &[DVector<f64>],
    inputs: &[DVector<f64>],
    tol: f64,
) -> Result<LyapunovCheck, MpcError> {
    let (nx, nu) = (mpc.nx(), mpc.nu());
    for (what, m, n) in [("Q", &weights.q, nx), ("R", &weights.r, nu)] {
        if shape(m) != (n, n) {
            return Err(MpcError::DimensionMismatch {
                what,
                expected: (n, n),
                got: shape(m),
            });
        }
    }
    if tol.is_nan() {
        return Err(MpcError::NonFinite { what: "tol" });
    }
    let steps = states.len().saturating_sub(1);
    if inputs.len() < steps {
        return Err(MpcError::DimensionMismatch {
            what: "inputs",
            expected: (steps, nu),
            got: (inputs.len(), nu),
        });
    }
    for x in states {
        check_len("states entry", x, nx)?;
    }
    for u in &inputs[..steps] {
        check_len("inputs entry", u, nu)?;
    }
    let mut per_step = Vec::with_capacity(steps);
    let mut v_prev = match states.first() {
        Some(x) => mpc.value(x, None, None)?,
        None => 0.0,
    };
    for k in 0..steps {
        let (x, u) = (&states[k], &inputs[k]);
        let v_next = mpc.value(&states[k + 1], None, None)?;
        let stage = weights.q.dot(&(x * x.transpose())) + weights.r.dot(&(u * u.transpose()));
        per_step.push(v_next - v_prev + stage);
        v_prev = v_next;
    }
    let worst_margin = per_step.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Ok(LyapunovCheck {
        holds: per_step.iter().all(|m| *m <= tol),
        worst_margin,
        per_step,
    })
}
