//! The rotor inertia (armature) the model lacks, estimated online from the measured motion
//! and the applied torques, for offset-free tracking ([`crate::EstimatorConfig::armature`]).
//!
//! A motor's rotor reflected through its gear adds `J_j` to the diagonal of the joint-space
//! inertia, and URDFs rarely carry it: on a light wrist it can be ten times the link's own
//! inertia. The disturbance state of the filter sees it as `d = −J a`, a torque that follows
//! the acceleration the controller itself commands; cancelling it one sample late turns the
//! controller's torque into its running sum, and the loop is lost once `J` is a few times
//! `M_jj` (see the README). Knowing `J`, the tracker applies `J a` with the acceleration it
//! plans, in the same period.
//!
//! The plant, with `h` the model's bias forces and `d₀` whatever else it lacks:
//!
//! ```text
//! (M + J) a = u − h + d₀,   J = diag(J_1 … J_n) ≥ 0
//! ```
//!
//! Over two periods of zero-order-held torque the second difference of the measured joint
//! coordinates is the mean acceleration, so the residual torque of the model is
//!
//! ```text
//! ā_k = (θ_k − 2 θ_{k−1} + θ_{k−2}) / Ts²,   ū_k = (u_{k−1} + u_{k−2}) / 2
//! r_k = ū_k − M ā_k = J ā_k + h − d₀
//! ```
//!
//! `h` and `d₀` move with the trajectory (gravity, Coriolis, a payload, friction along the
//! reference), `J ā` also with the controller's corrections. A second-order high-pass
//! `H(s) = (s / (s + ω_h))²` (backward Euler, `ω_h` [`CUTOFF`]) keeps the latter:
//!
//! ```text
//! Θ = argmin_Θ Σ_k ‖H r_k − Θᵀ H ā_k‖² + ρ Σ_i G_ii ‖Θ_i‖²,   G = Σ_k H ā_k (H ā_k)ᵀ
//! Ĵ_j = min(max(Θ_jj, 0), J_max,j)
//! ```
//!
//! `Θ` is a full `n × n` matrix: the inertia errors of wrong link masses couple the joints,
//! and a diagonal fit would load them onto the diagonal; only the diagonal is the armature.
//! Nothing is learned while the torque is at an effort limit, or before the history holds
//! [`SETTLE`] seconds; from the first fit `Ĵ` comes in linearly over [`RAMP`], and it is
//! fitted again every [`FIT_PERIOD`]. The tracker then applies
//! `u = τ* + w − d̂ + Ĵ ⊙ a_plan`, with
//! `a_plan = (v̂_{k+1|plan} − v̂_k) / Ts` the first stage's acceleration under the solve's
//! input `w`, and gives the filter `u − Ĵ ⊙ a_plan`: the arm then moves as the model
//! plans, and `d̂` keeps estimating what is not inertia. The filter's disturbance random
//! walk is shaped by `M + diag(Ĵ)`, and the torque it has not estimated yet moves the arm
//! through `(M + Ĵ)⁻¹` in its covariance ([`crate::estimator`]): the compensation is for
//! the planned acceleration, not for the one a surprise torque causes.
//!
//! With measurement noise `ā` is noisy and its noise is correlated with the torque that
//! answers it; the fit's diagonal then leans negative and `Ĵ` stays at 0.
//!
//! | symbol | meaning |
//! |---|---|
//! | `M` | the model's joint-space inertia at the last stage, `Ts B_v⁻¹` of the filter |
//! | `J`, `Ĵ` | armature per joint (kg·m²), and its estimate |
//! | `θ_k`, `u_k` | measured joint coordinates at step `k`, torque applied over period `k` |
//! | `ā_k`, `ū_k`, `r_k` | mean acceleration, mean torque and residual torque of periods `k−2`, `k−1` |
//! | `H`, `ω_h` | the high-pass filter and its cutoff |
//! | `Θ`, `G`, `ρ` | least-squares coefficients, Gram matrix, relative ridge [`RIDGE`] |
use nalgebra::{DMatrix, DVector};
use recede_linalg::{spd_inverse_into, CholeskyScratch};

/// `ω_h` (rad/s): above the references' frequencies (a few Hz at most), below the
/// filter's bandwidth.
pub const CUTOFF: f64 = 60.0;
/// `ρ`: each coefficient is held toward 0 by this fraction of its regressor's power, so an
/// armature is found `1/(1+ρ)` of its size where the accelerations of the joints are
/// uncorrelated, and less where they are. The compensation is on the diagonal only, and an
/// inertia error that couples the joints (a payload) is then over-compensated in some
/// direction: at `ρ = 0.01` a 1 kg payload drove the double pendulum, Kinova and Talos arm
/// out of the loop and the UR3, Z1 and xArm7 past a velocity limit; at 0.2 all track it
/// within their limits.
pub const RIDGE: f64 = 0.2;
/// Time of history before the first fit (s).
pub const SETTLE: f64 = 0.04;
/// Time over which `Ĵ` comes in from the first fit (s): a fit of the start's transient on a
/// few samples is rough, and applied at once it drove the double pendulum (`--mismatch 1.2`)
/// past a velocity limit, and the xArm7's coupled joints 1 and 3 when the fit started later;
/// a later start leaves an armature the model lacks uncompensated for longer (the Kinova
/// with `--armature 0.1` passed a velocity limit before a fit at 0.3 s).
pub const RAMP: f64 = 0.1;
/// Time between fits (s): the Gram matrix takes every period, the fit (a `7 × 7` inverse
/// for an arm) one in this time, every period at 5 ms and above.
pub const FIT_PERIOD: f64 = 0.005;
/// `J_max,j = MAX_RATIO · M_jj(q*_0)`.
pub const MAX_RATIO: f64 = 1e3;

/// The estimator of the module docs; allocation-free per step.
#[derive(Debug, Clone)]
pub struct ArmatureEstimator {
    nv: usize,
    ts: f64,
    /// Backward-Euler high-pass coefficient `τ / (τ + Ts)`, `τ = 1/ω_h`.
    alpha: f64,
    max: DVector<f64>,
    armature: DVector<f64>,
    /// `θ_k, θ_{k−1}, θ_{k−2}` and `u_{k−1}, u_{k−2}` with whether each held a limit.
    theta: [DVector<f64>; 3],
    torque: [DVector<f64>; 2],
    at_effort: [bool; 2],
    /// `[ā; r]` raw, after the first and after the second high-pass, and the first's last
    /// input and output.
    raw: DVector<f64>,
    raw_last: DVector<f64>,
    first: DVector<f64>,
    first_last: DVector<f64>,
    second: DVector<f64>,
    gram: DMatrix<f64>,
    cross: DMatrix<f64>,
    ridged: DMatrix<f64>,
    inverse: DMatrix<f64>,
    /// `diag(Ĵ)`, as the filter takes it.
    inertia_error: DMatrix<f64>,
    scratch: CholeskyScratch,
    /// Periods of continuous history, of it before the first fit, and between fits.
    history: usize,
    settle: usize,
    fit_every: usize,
}

impl ArmatureEstimator {
    /// For `nv` joints at period `ts`; `inertia` is `M(q*_0)`, whose diagonal caps `Ĵ`.
    pub fn new(nv: usize, ts: f64, inertia: &DMatrix<f64>) -> Self {
        let tau = 1.0 / CUTOFF;
        let zeros = || DVector::zeros(nv);
        Self {
            nv,
            ts,
            alpha: tau / (tau + ts),
            max: DVector::from_fn(nv, |j, _| MAX_RATIO * inertia[(j, j)].abs()),
            armature: zeros(),
            theta: [zeros(), zeros(), zeros()],
            torque: [zeros(), zeros()],
            at_effort: [true, true],
            raw: DVector::zeros(2 * nv),
            raw_last: DVector::zeros(2 * nv),
            first: DVector::zeros(2 * nv),
            first_last: DVector::zeros(2 * nv),
            second: DVector::zeros(2 * nv),
            gram: DMatrix::zeros(nv, nv),
            cross: DMatrix::zeros(nv, nv),
            ridged: DMatrix::zeros(nv, nv),
            inverse: DMatrix::zeros(nv, nv),
            inertia_error: DMatrix::zeros(nv, nv),
            scratch: CholeskyScratch::new(nv),
            history: 0,
            settle: ((SETTLE / ts).ceil() as usize).max(4),
            fit_every: ((FIT_PERIOD / ts).round() as usize).max(1),
        }
    }

    /// `diag(Ĵ)` (`nv × nv`).
    pub fn inertia_error(&self) -> &DMatrix<f64> {
        &self.inertia_error
    }

    /// `Ĵ` (kg·m² per joint).
    pub fn armature(&self) -> &DVector<f64> {
        &self.armature
    }

    /// The history restarts (a skipped step): the fit and `Ĵ` are kept.
    pub fn restart(&mut self) {
        self.history = 0;
    }

    /// Back to no estimate.
    pub fn reset(&mut self) {
        self.history = 0;
        self.armature.fill(0.0);
        self.inertia_error.fill(0.0);
        self.gram.fill(0.0);
        self.cross.fill(0.0);
    }

    /// The measured joint coordinates `θ_k` of this step, with `velocity_input_inverse`
    /// `B_v⁻¹` of the stage before it (`nv × nv`; `M ≈ Ts B_v⁻¹`).
    pub fn measure(&mut self, theta: &DVector<f64>, velocity_input_inverse: &DMatrix<f64>) {
        let (nv, ts) = (self.nv, self.ts);
        self.theta.rotate_right(1);
        self.theta[0].copy_from(theta);
        self.history += 1;
        if self.history < 3 {
            return;
        }
        // raw = [ā; ū − M ā].
        for j in 0..nv {
            self.raw[j] =
                (self.theta[0][j] - 2.0 * self.theta[1][j] + self.theta[2][j]) / (ts * ts);
        }
        for j in 0..nv {
            let mut r = 0.5 * (self.torque[0][j] + self.torque[1][j]);
            for i in 0..nv {
                r -= ts * velocity_input_inverse[(j, i)] * self.raw[i];
            }
            self.raw[nv + j] = r;
        }
        if self.history == 3 {
            // The filters start at rest on the first sample.
            self.first.fill(0.0);
            self.second.fill(0.0);
            self.first_last.fill(0.0);
        } else {
            let a = self.alpha;
            for i in 0..2 * nv {
                let first = a * (self.first[i] + self.raw[i] - self.raw_last[i]);
                self.second[i] = a * (self.second[i] + first - self.first_last[i]);
                self.first_last[i] = first;
                self.first[i] = first;
            }
        }
        self.raw_last.copy_from(&self.raw);
        if self.history < self.settle || self.at_effort.iter().any(|&held| held) {
            return;
        }
        let (acc, res) = (self.second.rows(0, nv), self.second.rows(nv, nv));
        self.gram.ger(1.0, &acc, &acc, 1.0);
        self.cross.ger(1.0, &acc, &res, 1.0);
        if (self.history - self.settle) % self.fit_every != 0 || !self.fit() {
            return;
        }
        self.inertia_error.fill(0.0);
        for j in 0..nv {
            self.inertia_error[(j, j)] = self.armature[j];
        }
    }

    /// `Ĵ` from the diagonal of `Θ = (G + ρ diag G)⁻¹ C`, ramped in over [`RAMP`] from the
    /// first fit; kept (and `false`) where `G` is not yet definite.
    fn fit(&mut self) -> bool {
        let nv = self.nv;
        self.ridged.copy_from(&self.gram);
        for i in 0..nv {
            let g = self.gram[(i, i)];
            if !(g > 0.0 && g.is_finite()) {
                return false;
            }
            self.ridged[(i, i)] += RIDGE * g;
        }
        if spd_inverse_into(1.0, &mut self.ridged, &mut self.scratch, &mut self.inverse).is_err() {
            return false;
        }
        let ramp = ((self.history - self.settle) as f64 * self.ts / RAMP).min(1.0);
        for j in 0..nv {
            let theta_jj: f64 = (0..nv)
                .map(|i| self.inverse[(j, i)] * self.cross[(i, j)])
                .sum();
            if !theta_jj.is_finite() {
                return false;
            }
            self.armature[j] = ramp * theta_jj.clamp(0.0, self.max[j]);
        }
        true
    }

    /// The torque applied over the period this step starts, and whether it held a joint at
    /// its effort limit (such periods are not learned from).
    pub fn applied(&mut self, u: &DVector<f64>, at_effort: bool) {
        self.torque.rotate_right(1);
        self.torque[0].copy_from(u);
        self.at_effort.rotate_right(1);
        self.at_effort[0] = at_effort;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    const TS: f64 = 0.005;

    /// A two-joint arm of constant inertia `plant` driven by zero-order-held torques (a
    /// broadband sequence on a slow sine, against a slow bias `h`): exact samples of
    /// `θ`, fed to an estimator whose model has `model`. Returns `Ĵ`.
    fn learn(plant: DMatrix<f64>, model: &DMatrix<f64>, steps: usize, held: bool) -> DVector<f64> {
        let velocity_input_inverse = model / TS;
        let mut estimator = ArmatureEstimator::new(2, TS, model);
        let plant_inverse = plant.try_inverse().unwrap();
        let (mut theta, mut v) = (DVector::zeros(2), DVector::zeros(2));
        let mut seed = 12345_u64;
        let mut noise = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for k in 0..steps {
            estimator.measure(&theta, &velocity_input_inverse);
            let t = k as f64 * TS;
            let u = DVector::from_fn(2, |j, _| {
                (2.0 + j as f64) * (3.0 * t).sin() + 0.5 * noise() - 2.0 * theta[j] - 0.5 * v[j]
            });
            let bias = DVector::from_fn(2, |j, _| 1.0 + 0.5 * (1.3 * t + j as f64).cos());
            estimator.applied(&u, held);
            let a = &plant_inverse * (&u - &bias);
            theta += &v * TS + &a * (0.5 * TS * TS);
            v += &a * TS;
        }
        estimator.armature().clone()
    }

    fn model() -> DMatrix<f64> {
        DMatrix::from_row_slice(2, 2, &[1.0, 0.3, 0.3, 0.5])
    }

    #[test]
    fn the_armature_of_a_zero_order_held_arm_is_found() {
        let armature = [2.0, 0.5];
        let mut plant = model();
        for j in 0..2 {
            plant[(j, j)] += armature[j];
        }
        let estimate = learn(plant, &model(), 2000, false);
        println!("Ĵ = {estimate:?}");
        // The second difference is the exact mean acceleration of ZOH periods: the fit is
        // the armature shrunk by the ridge, J/(1+ρ) for uncorrelated accelerations, but for
        // their correlation and the bias's leak through the high-pass. Measured 1.3e-2
        // relative to J/(1+ρ) on both joints.
        for j in 0..2 {
            let shrunk = armature[j] / (1.0 + RIDGE);
            let relative = (estimate[j] - shrunk).abs() / shrunk;
            assert!(
                relative < 3e-2,
                "joint {j}: {} against {shrunk}",
                estimate[j]
            );
        }
    }

    #[test]
    fn coupled_inertia_errors_stay_off_the_diagonal() {
        // Heavier links couple the joints: M + ΔM with ΔM full. The fit's diagonal is never
        // more than ΔM_jj/(1+ρ) (a diagonal fit would add ΔM_ji ā_i / ā_j), and the ridge
        // shrinks correlated regressors more than that: measured 0.42 and 0.51 of ΔM_jj.
        let delta = DMatrix::from_row_slice(2, 2, &[0.2, 0.15, 0.15, 0.1]);
        let plant = model() + &delta;
        let estimate = learn(plant, &model(), 2000, false);
        println!("Ĵ = {estimate:?}");
        for j in 0..2 {
            let share = estimate[j] / delta[(j, j)];
            assert!(
                (0.3..=1.0 / (1.0 + RIDGE)).contains(&share),
                "joint {j}: {} against {}",
                estimate[j],
                delta[(j, j)]
            );
        }
    }

    #[test]
    fn a_lighter_arm_and_saturated_periods_give_no_armature() {
        let lighter = model() * 0.7;
        assert_eq!(learn(lighter, &model(), 2000, false), DVector::zeros(2));
        let mut heavier = model();
        heavier[(0, 0)] += 1.0;
        assert_eq!(learn(heavier, &model(), 2000, true), DVector::zeros(2));
    }
}
