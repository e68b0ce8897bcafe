//! One stage of the horizon: the linearization at a nominal node, its ZOH and defect, and
//! the deviation of a measured state from the nominal; the timing of a step's parts.
use nalgebra::{DMatrix, DVector};
use recede_mpc::Stage;
use recede_robot::linearization::discrete_defects;
use recede_robot::{ContinuousLinearization, Dynamics, NominalTrajectory};
use recede_zoh::Discretize;
use std::time::Instant;

use crate::TrackError;

/// Time spent in the parts of one controller step, in microseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct StepTiming {
    /// Linearization of the node entering the horizon (and of the measured first stage,
    /// with [`crate::TrackerConfig::relinearize_first`]) on the step's thread.
    pub linearize_us: f64,
    /// Its zero-order hold.
    pub zoh_us: f64,
    /// The solver's update for the new window: condensed `H`, `F` and the Cholesky of
    /// `H`, or the Riccati recursion (`P_i`, `K_i`, feedforward); the constrained QP's
    /// update.
    pub build_us: f64,
    /// The first move `u_k` from the measured state (condensed: `U*`, then its first
    /// block; Riccati: `K_0 x + k_0`), or the constrained QP's solve.
    pub solve_us: f64,
    /// With prefetch: how long the step waited for the prefetch thread.
    pub wait_us: f64,
    /// With prefetch: the prefetch thread's linearization of the stages this step took (one
    /// in the steady state), run beside the steps (not part of the step's time).
    pub prefetch_linearize_us: f64,
    /// With prefetch: the prefetch thread's ZOH of those stages.
    pub prefetch_zoh_us: f64,
}

impl StepTiming {
    /// The parts on the step's own thread.
    pub fn total_us(&self) -> f64 {
        self.linearize_us + self.zoh_us + self.build_us + self.solve_us + self.wait_us
    }
}

/// `dx = [q ⊖ q*_k; v − v*_k]` of `x = [q; v]`, with `q` and `dq` as buffers (`nq`, `nv`):
/// allocation-free where the backend's `difference_into` is.
pub(crate) fn deviation_into<D: Dynamics>(
    model: &D,
    nominal: &NominalTrajectory,
    k: usize,
    x: &DVector<f64>,
    q: &mut DVector<f64>,
    dq: &mut DVector<f64>,
    dx: &mut DVector<f64>,
) -> Result<(), TrackError> {
    let (nq, nv) = (q.len(), dq.len());
    if x.len() != nq + nv || dx.len() != 2 * nv {
        return Err(TrackError::Setting {
            what: "state",
            message: format!("expected x of {} entries, got {}", nq + nv, x.len()),
        });
    }
    let Some(v_star) = nominal.v.get(k).filter(|v| v.len() == nv) else {
        return Err(node_missing(nominal, k));
    };
    let Some(q_star) = nominal.q.get(k) else {
        return Err(node_missing(nominal, k));
    };
    q.copy_from(&x.rows(0, nq));
    model.difference_into(q_star, q, dq)?;
    dx.rows_mut(0, nv).copy_from(dq);
    let mut dv = dx.rows_mut(nv, nv);
    dv.copy_from(&x.rows(nq, nv));
    dv -= v_star;
    Ok(())
}

/// Node `k` is not in the nominal (or not of the model's size).
fn node_missing(nominal: &NominalTrajectory, k: usize) -> TrackError {
    TrackError::Setting {
        what: "node",
        message: format!(
            "node {k} is not in the reference (nodes 0 … {}) or not of the model's size",
            nominal.len().saturating_sub(1)
        ),
    }
}

/// Stage `j` into existing buffers (`lin` for the linearization): the linearization
/// crosses into the backend, the ZOH and the copy of `d_j` allocate nothing.
#[allow(clippy::too_many_arguments)]
pub(crate) fn fill_stage<D: Dynamics + ?Sized>(
    model: &mut D,
    lin: &mut ContinuousLinearization,
    zoh: &mut recede_zoh::SecondOrderZoh,
    nominal: &NominalTrajectory,
    tau_star: &[DVector<f64>],
    defects: &[DVector<f64>],
    j: usize,
    stage: &mut Stage,
    timing: &mut StepTiming,
) -> Result<(), TrackError> {
    let start = Instant::now();
    let (Some(q), Some(v), Some(a), Some(tau), Some(d)) = (
        nominal.q.get(j),
        nominal.v.get(j),
        nominal.a.get(j),
        tau_star.get(j),
        defects.get(j).filter(|d| d.len() == stage.d.len()),
    ) else {
        return Err(node_missing(nominal, j));
    };
    // τ* = RNEA(q*, v*, a*): the backend may linearize from a* (no forward dynamics).
    model.linearize_at_acceleration_into(q, v, a, tau, lin)?;
    let linearized = Instant::now();
    // c = f(x*, τ*) − ẋ* vanishes at the node (τ* = RNEA): no affine term to discretize.
    zoh.discretize_into(&lin.ac, &lin.bc, nominal.ts, &mut stage.a, &mut stage.b)?;
    stage.d.copy_from(d);
    timing.linearize_us += (linearized - start).as_secs_f64() * 1e6;
    timing.zoh_us += linearized.elapsed().as_secs_f64() * 1e6;
    Ok(())
}

/// Stage `j` in new buffers ([`fill_stage`] into a fresh stage and linearization).
pub(crate) fn new_stage<D: Dynamics + ?Sized>(
    model: &mut D,
    zoh: &mut recede_zoh::SecondOrderZoh,
    nominal: &NominalTrajectory,
    tau_star: &[DVector<f64>],
    defects: &[DVector<f64>],
    j: usize,
    timing: &mut StepTiming,
) -> Result<Stage, TrackError> {
    let nv = model.nv();
    let mut stage = Stage {
        a: DMatrix::zeros(2 * nv, 2 * nv),
        b: DMatrix::zeros(2 * nv, nv),
        d: DVector::zeros(2 * nv),
    };
    let mut lin = ContinuousLinearization::zeros(nv);
    fill_stage(
        model, &mut lin, zoh, nominal, tau_star, defects, j, &mut stage, timing,
    )?;
    Ok(stage)
}

/// `d_k` of every stage `k = 0 … len − 2` of `nominal` (one batch,
/// [`recede_robot::linearization::discrete_defects`]), or zeros when the defect is left out.
pub(crate) fn stage_defects<D: Dynamics>(
    model: &mut D,
    nominal: &NominalTrajectory,
    tau_star: &[DVector<f64>],
    substeps: usize,
    use_defect: bool,
) -> Result<Vec<DVector<f64>>, TrackError> {
    if use_defect {
        return Ok(discrete_defects(model, nominal, tau_star, substeps)?);
    }
    Ok(vec![
        DVector::zeros(2 * model.nv());
        nominal.len().saturating_sub(1)
    ])
}
