//! The tracker's prediction model along a whole nominal, stage by stage, for use outside
//! the controller (export, analysis, another solver).
//!
//! For the stages `k = 0 … K−1` of a nominal of `K + 1` nodes, each mapping node `k` to node
//! `k + 1`:
//!
//! ```text
//! τ*_k        = RNEA(q*_k, v*_k, a*_k)
//! (Ac_k, Bc_k) = linearization of ẋ = [v; ABA(q, v, τ)] at (q*_k, v*_k, τ*_k), from a*_k
//! A_k = e^{Ac_k Ts},   B_k = ∫₀^Ts e^{Ac_k s} ds · Bc_k                (zero-order hold)
//! d_k = Φ_Ts(x*_k, τ*_k) ⊖ x*_{k+1}                  (0 when the defect is left out)
//! ```
//!
//! so that `δx_{k+1} ≈ A_k δx_k + B_k δu_k + d_k` for `δx_k = x_k ⊖ x*_k`, `δu_k = u_k − τ*_k`.
//! These are the stages [`crate::LtvTracker`] builds from the same nominal, bit for bit: the
//! same code computes both (`Dynamics::linearize_at_acceleration_into`, then
//! [`recede_zoh::SecondOrderZoh`]; the defects in one batch,
//! [`recede_robot::linearization::discrete_defects`]).
//!
//! | symbol | meaning |
//! |---|---|
//! | `K` | number of stages, `nominal.len() − 1` |
//! | `Ts` | the nominal's sampling period |
//! | `x = [q; v]`, `nx = 2 nv` | state; its tangent deviation has `2 nv` entries |
//! | `nu = nv` | inputs (joint torques) |
//! | `Φ_Ts(x, τ)` | one period of the nonlinear flow with `τ` held (RK4, `substeps` steps) |
//! | `⊖` | `q ⊖ q' = Dynamics::difference(q', q)` on positions, `v − v'` on velocities |
use nalgebra::{DMatrix, DVector};
use recede_robot::{Dynamics, NominalTrajectory};

use crate::config::check_substeps;
use crate::stage::{new_stage, stage_defects, StepTiming};
use crate::TrackError;

/// The discrete LTV model along a nominal ([`linearize_trajectory`]): entry `k` of each
/// field belongs to stage `k` (node `k` → `k + 1`), `k = 0 … K−1`.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryLinearization {
    /// `A_k = e^{Ac_k Ts}`, `2nv × 2nv`.
    pub a: Vec<DMatrix<f64>>,
    /// `B_k = ∫₀^Ts e^{Ac_k s} ds · Bc_k`, `2nv × nv`.
    pub b: Vec<DMatrix<f64>>,
    /// `d_k = Φ_Ts(x*_k, τ*_k) ⊖ x*_{k+1}` (`2nv`; zeros without the defect).
    pub d: Vec<DVector<f64>>,
    /// `τ*_k = RNEA(q*_k, v*_k, a*_k)` (`nv`).
    pub tau_star: Vec<DVector<f64>>,
}

impl TrajectoryLinearization {
    /// Number of stages `K`.
    pub fn len(&self) -> usize {
        self.a.len()
    }

    /// True when there is no stage.
    pub fn is_empty(&self) -> bool {
        self.a.is_empty()
    }
}

/// The stages `(A_k, B_k, d_k)` and torques `τ*_k` of `nominal` (module docs), with the
/// defect by `substeps` RK4 steps per period when `use_defect` (else `d_k = 0`): equal, bit for
/// bit, to the stages an [`crate::LtvTracker`] with the same `substeps` and defect setting
/// builds on `nominal`.
///
/// Errors: [`TrackError::Setting`] with `what: "nominal"` for fewer than 2 nodes (no stage),
/// `what: "substeps"` for `substeps` 0 or above [`recede_robot::simulate::MAX_SUBSTEPS`]
/// (checked also without the defect); the backend's errors ([`TrackError::Dynamics`], for a
/// nominal that does not fit the model or is not finite, too) and the ZOH's
/// ([`TrackError::Zoh`]).
pub fn linearize_trajectory<D: Dynamics>(
    model: &mut D,
    nominal: &NominalTrajectory,
    substeps: usize,
    use_defect: bool,
) -> Result<TrajectoryLinearization, TrackError> {
    if nominal.len() < 2 {
        return Err(TrackError::Setting {
            what: "nominal",
            message: format!(
                "has {} node{}: a stage needs nodes k and k + 1, give at least 2",
                nominal.len(),
                if nominal.len() == 1 { "" } else { "s" }
            ),
        });
    }
    check_substeps(substeps)?;
    let stages = nominal.len() - 1;
    let mut tau_star = nominal.inverse_dynamics(model)?;
    let defects = stage_defects(model, nominal, &tau_star, substeps, use_defect)?;
    let nv = model.nv();
    let mut zoh = recede_zoh::SecondOrderZoh::new(nv, nv)?;
    let mut out = TrajectoryLinearization {
        a: Vec::with_capacity(stages),
        b: Vec::with_capacity(stages),
        d: Vec::with_capacity(stages),
        tau_star: Vec::new(),
    };
    for k in 0..stages {
        let stage = new_stage(
            model,
            &mut zoh,
            nominal,
            &tau_star,
            &defects,
            k,
            &mut StepTiming::default(),
        )?;
        out.a.push(stage.a);
        out.b.push(stage.b);
        out.d.push(stage.d);
    }
    // τ* of the last node belongs to no stage.
    tau_star.truncate(stages);
    out.tau_star = tau_star;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{LtvTracker, TrackerConfig};
    use recede_robot::simulate::MAX_SUBSTEPS;
    use recede_robot::{LessonJoint, PlanarTwoLink, Sinusoid};

    const TS: f64 = 0.01;
    const STAGES: usize = 30;

    fn sine(dof: usize) -> Sinusoid {
        Sinusoid {
            center: DVector::from_fn(dof, |i, _| 0.3 - 0.7 * i as f64),
            amplitude: DVector::from_fn(dof, |i, _| 0.5 - 0.1 * i as f64),
            frequency: DVector::from_fn(dof, |i, _| 0.8 + 0.5 * i as f64),
        }
    }

    fn sine_nominal(model: &dyn Dynamics) -> NominalTrajectory {
        NominalTrajectory::sample(model, &sine(model.nv()), TS, STAGES + 1).expect("nominal")
    }

    fn same_bits(what: &str, k: usize, got: &[f64], want: &[f64]) {
        assert_eq!(got.len(), want.len(), "{what}_{k}: length");
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert_eq!(g.to_bits(), w.to_bits(), "{what}_{k}[{i}]: {g:e} vs {w:e}");
        }
    }

    /// The stages of an [`LtvTracker`] whose horizon spans the whole nominal.
    fn assert_equals_the_trackers_stages<D: Dynamics + Clone>(model: D) {
        let nominal = sine_nominal(&model);
        for (use_defect, substeps) in [(true, 3), (false, 1)] {
            let mut config = TrackerConfig::default_for(model.nv());
            config.ts = TS;
            config.horizon = STAGES;
            config.substeps = substeps;
            config.use_defect = use_defect;
            let tracker =
                LtvTracker::new(model.clone(), nominal.clone(), &config).expect("tracker");
            let lin = linearize_trajectory(&mut model.clone(), &nominal, substeps, use_defect)
                .expect("linearization");
            assert_eq!(lin.len(), STAGES);
            assert_eq!(tracker.stages().len(), STAGES);
            for (k, stage) in tracker.stages().iter().enumerate() {
                same_bits("A", k, lin.a[k].as_slice(), stage.a.as_slice());
                same_bits("B", k, lin.b[k].as_slice(), stage.b.as_slice());
                same_bits("d", k, lin.d[k].as_slice(), stage.d.as_slice());
                same_bits(
                    "tau*",
                    k,
                    lin.tau_star[k].as_slice(),
                    tracker.tau_star()[k].as_slice(),
                );
                if !use_defect {
                    assert!(lin.d[k].iter().all(|&x| x.to_bits() == 0), "d_{k} not +0");
                }
            }
        }
    }

    #[test]
    fn stages_equal_the_trackers_bit_for_bit() {
        assert_equals_the_trackers_stages(PlanarTwoLink::default());
        assert_equals_the_trackers_stages(LessonJoint::new(1.7).expect("joint"));
    }

    /// `‖got_j − want_j‖₁ / ‖want_j‖₁`, the worst column `j`.
    fn column_error(got: &DMatrix<f64>, want: &DMatrix<f64>) -> f64 {
        got.column_iter()
            .zip(want.column_iter())
            .map(|(g, w)| (g - w).abs().sum() / w.abs().sum().max(f64::MIN_POSITIVE))
            .fold(0.0, f64::max)
    }

    #[test]
    fn a_and_b_match_the_pade_zoh_of_the_forward_dynamics_linearization() {
        let mut arm = PlanarTwoLink::default();
        let nominal = sine_nominal(&arm);
        let lin = linearize_trajectory(&mut arm, &nominal, 2, true).expect("linearization");
        let mut worst: f64 = 0.0;
        for k in 0..STAGES {
            let tau = &lin.tau_star[k];
            let continuous = arm
                .linearize(&nominal.q[k], &nominal.v[k], tau)
                .expect("ABA linearization");
            let zero = DVector::zeros(4);
            let pade = recede_zoh::discretize_affine(&continuous.ac, &continuous.bc, &zero, TS)
                .expect("Padé ZOH");
            worst = worst
                .max(column_error(&lin.a[k], &pade.a))
                .max(column_error(&lin.b[k], &pade.b));
        }
        // The closed-form arm linearizes at τ* also from a*, so both ZOHs see the same
        // (Ac, Bc): what is left is the ZOHs' own rounding, which recede-zoh bounds by 8ε per
        // column between the power recurrence and the Padé path (measured here: 1.7ε).
        assert!(
            worst <= 8.0 * f64::EPSILON,
            "worst column {:.2}ε",
            worst / f64::EPSILON
        );
    }

    /// `substeps` classical RK4 steps of `q̈ = ABA(q, v, τ)` over `TS`, written out here.
    fn rk4(
        arm: &mut PlanarTwoLink,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
        substeps: usize,
    ) -> (DVector<f64>, DVector<f64>) {
        let h = TS / substeps as f64;
        let (mut q, mut v) = (q.clone(), v.clone());
        let mut f = |q: &DVector<f64>, v: &DVector<f64>| arm.aba(q, v, tau).expect("ABA");
        for _ in 0..substeps {
            let (k1q, k1v) = (v.clone(), f(&q, &v));
            let (k2q, k2v) = (
                &v + &k1v * (h / 2.0),
                f(&(&q + &k1q * (h / 2.0)), &(&v + &k1v * (h / 2.0))),
            );
            let (k3q, k3v) = (
                &v + &k2v * (h / 2.0),
                f(&(&q + &k2q * (h / 2.0)), &(&v + &k2v * (h / 2.0))),
            );
            let (k4q, k4v) = (&v + &k3v * h, f(&(&q + &k3q * h), &(&v + &k3v * h)));
            q += (k1q + k2q * 2.0 + k3q * 2.0 + k4q) * (h / 6.0);
            v += (k1v + k2v * 2.0 + k3v * 2.0 + k4v) * (h / 6.0);
        }
        (q, v)
    }

    #[test]
    fn defects_match_rk4_of_the_nonlinear_dynamics_and_the_joints_closed_form() {
        // Planar arm (revolute joints: q ⊖ q' = q − q'): an RK4 of this test's own.
        let mut arm = PlanarTwoLink::default();
        let nominal = sine_nominal(&arm);
        let substeps = 4;
        let lin = linearize_trajectory(&mut arm, &nominal, substeps, true).expect("linearization");
        let mut worst: f64 = 0.0;
        for k in 0..STAGES {
            let (q, v) = rk4(
                &mut arm,
                &nominal.q[k],
                &nominal.v[k],
                &lin.tau_star[k],
                substeps,
            );
            let want = DVector::from_iterator(
                4,
                (q - &nominal.q[k + 1])
                    .iter()
                    .chain((v - &nominal.v[k + 1]).iter())
                    .copied(),
            );
            worst = worst.max((&lin.d[k] - want).amax());
        }
        // Rounding only: a few ulps of the largest state entry, |v| ≤ 3.3 rad/s, whose ulp is
        // 4.4e-16 (measured 0: this RK4 makes the library's operations in the same order).
        assert!(
            worst <= 1e-15,
            "planar defects {worst:e} from the test's RK4"
        );

        // The lesson's joint I q̈ = τ with τ held is a parabola, which RK4 integrates exactly.
        let inertia = 1.7;
        let mut joint = LessonJoint::new(inertia).expect("joint");
        let nominal = sine_nominal(&joint);
        let lin = linearize_trajectory(&mut joint, &nominal, 1, true).expect("linearization");
        let mut worst: f64 = 0.0;
        for k in 0..STAGES {
            let (q, v, acc) = (
                nominal.q[k][0],
                nominal.v[k][0],
                lin.tau_star[k][0] / inertia,
            );
            let dq = q + v * TS + 0.5 * acc * TS * TS - nominal.q[k + 1][0];
            let dv = v + acc * TS - nominal.v[k + 1][0];
            worst = worst
                .max((lin.d[k][0] - dq).abs())
                .max((lin.d[k][1] - dv).abs());
        }
        // Rounding only, on |q| ≤ 0.8 rad, |v| ≤ 2.6 rad/s (ulp 2.2e-16 and 4.4e-16; measured
        // 2.2e-16).
        assert!(
            worst <= 5e-16,
            "joint defects {worst:e} from the closed form"
        );
    }

    #[test]
    fn refuses_a_nominal_without_a_stage_and_bad_substeps() {
        let mut arm = PlanarTwoLink::default();
        let whole = sine_nominal(&arm);
        for nodes in [0, 1] {
            let short = whole.slice(0..nodes).expect("slice");
            match linearize_trajectory(&mut arm, &short, 4, true) {
                Err(TrackError::Setting {
                    what: "nominal",
                    message,
                }) => assert_eq!(
                    message,
                    format!(
                        "has {nodes} node{}: a stage needs nodes k and k + 1, give at least 2",
                        if nodes == 1 { "" } else { "s" }
                    )
                ),
                other => panic!("{nodes} nodes: {other:?}"),
            }
        }
        for use_defect in [true, false] {
            match linearize_trajectory(&mut arm, &whole, 0, use_defect) {
                Err(TrackError::Setting {
                    what: "substeps",
                    message,
                }) => {
                    assert_eq!(message, "0: use at least 1 RK4 step per period")
                }
                other => panic!("substeps 0: {other:?}"),
            }
            match linearize_trajectory(&mut arm, &whole, MAX_SUBSTEPS + 1, use_defect) {
                Err(TrackError::Setting {
                    what: "substeps",
                    message,
                }) => assert_eq!(
                    message,
                    format!(
                        "{} is more than {MAX_SUBSTEPS} RK4 steps per period; 1 to 20 are \
                         accurate to rounding",
                        MAX_SUBSTEPS + 1
                    )
                ),
                other => panic!("substeps {}: {other:?}", MAX_SUBSTEPS + 1),
            }
        }
        // MAX_SUBSTEPS itself is accepted.
        linearize_trajectory(
            &mut arm,
            &whole.slice(0..2).expect("slice"),
            MAX_SUBSTEPS,
            true,
        )
        .expect("MAX_SUBSTEPS");
    }
}
