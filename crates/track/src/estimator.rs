//! The estimator between plant and controller: a Kalman filter on the tracker's own
//! time-varying discrete model, optionally with a joint-torque disturbance state for
//! offset-free tracking.
//!
//! The filter's state is the deviation from the nominal and, for offset-free tracking, a
//! torque disturbance `d̂` (`nv`) that enters like the input and follows a random walk:
//!
//! ```text
//! z = [δx; d̂],   z_{k+1} = F_k z_k + G_k δu_k + [d_k; 0] + w_k,   y_k = C z_k + e_k
//! F_k = [[A_k, B_k], [0, I]],   G_k = [B_k; 0],   C = [I_ny 0]
//! ```
//!
//! with `(A_k, B_k, d_k)` the stage the controller predicts step `k` with (the nominal's, or
//! the one modelled at the estimate when the first stage is relinearized), `δu_k = u_k − τ*_k`
//! the applied deviation, and `y_k` the measured position deviation `q ⊖ q*_k` (`ny = nv`,
//! [`Measurement::Position`]) or the state deviation `[q ⊖ q*_k; v − v*_k]` (`ny = 2nv`,
//! [`Measurement::State`]). Without the disturbance state `z = δx`, `F = A`, `G = B`.
//!
//! With the armature estimate ([`crate::armature`]) the tracker applies `Ĵ ⊙ a_plan` for
//! the acceleration it plans, not for the one that a torque it has not estimated yet
//! causes: the part of the disturbance not in `d̂` moves the arm with its rotors,
//! `M + Ĵ`. The covariance's disturbance input is then `B_k S_k`,
//! `S_k = (I + diag(Ĵ) B_v,k / Ts)⁻¹ ≈ M (M + Ĵ)⁻¹`, while the mean keeps `B_k d̂` (the
//! cancellation `−d̂` and the armature's torque at the acceleration it plans move the arm
//! as `d̂` moves the model).
//!
//! Each step runs the measurement update, then (after the controller's solve) the time
//! update to the next step, so the prediction is ready before the next measurement:
//!
//! ```text
//! S = C P⁻ Cᵀ + V,   K = P⁻ Cᵀ S⁻¹,   z = z⁻ + K (y − C z⁻),   P = P⁻ − K C P⁻
//! z⁻' = F z + G δu + [d; 0],   P⁻' = F' P F'ᵀ + W,   F' = [[A, B S], [0, I]]  (S = I without Ĵ)
//! ```
//!
//! `P` is kept exactly symmetric (the lower triangle is mirrored after every update). The
//! products use the block form of `F` (`[A B] P` once, then `Aᵀ` and `Bᵀ` from the right;
//! the disturbance block is carried, not multiplied) and of `C` (a leading identity: `S`
//! and `C P⁻` are copies of blocks of `P⁻`).
//!
//! Noise model ([`EstimatorConfig`]): per joint, white acceleration noise of density `σ_a`
//! over the period, `W_{q,v} = σ_a² [[Ts⁴/4, Ts³/2], [Ts³/2, Ts²]]`; a disturbance random
//! walk of the acceleration it causes, `W_d,k = σ_d² Ts³ S_k S_kᵀ`, `S_k = B_v,k⁻¹ +
//! diag(Ĵ) / Ts` with `B_v,k` the velocity rows of the stage's `B_k` (`≈ Ts M(q*_k)⁻¹`, so
//! `W_d,k ≈ σ_d² Ts (M_k + Ĵ)(M_k + Ĵ)`: the torque `(M_k + Ĵ) Δa` of an acceleration
//! change `Δa` is as likely on a wrist as on the base, in every configuration the stage is
//! at) and `Ĵ` the armature the tracker estimates ([`crate::armature`]; zero without it);
//! measurement noise `V = diag(σ_q² I, σ_v² I)`.
//! The first update starts from `z⁻ = 0` (the nominal, no disturbance) with
//! `P⁻ = diag(σ_q0² I, σ_v0² I, σ_d0² M₀ M₀)`, `M₀ = M(q*_0)`.
//!
//! Why the disturbance noise is shaped by the inertia: a torque noise the same on every
//! joint is, in acceleration, `σ/m_min` along the arm's lightest inertia direction (a
//! Panda's is 0.0065 kg·m²); the filter then estimates `d̂` there within a sample, as a
//! lagged second difference of the positions, and a torque the model lacks that changes
//! within a sample (viscous damping `b` with `b Ts / m_min ≈ 1`) destabilizes the loop
//! through the cancellation `u = τ* + w − d̂`. With `W_d ∝ M M` every direction gets the
//! same acceleration bandwidth: the linear closed loop of the Panda at rest (`σ_a = 1`,
//! `σ_d = 30`) has spectral radius 0.917 at `b = 0` and `1` and 0.940 at `b = 5` N·m·s/rad,
//! where the same torque noise on every joint gives 1.44 at `b = 1`. The shape follows the
//! stage rather than staying at `M₀`: the principal directions of an arm's inertia turn as
//! it moves, and a shape fixed at the start gives the estimate the wrong bandwidth along
//! the directions that have turned.
//!
//! Anti-windup: after a period whose torque held a joint at its effort limit the tracker
//! calls [`KalmanEstimator::update_holding`], which keeps `d̂`: what the arm did under a
//! saturated torque says more about the limit than about the disturbance.
//!
//! Offset-free tracking: the controller solves its problem in the model's input
//! `w = δu + d̂` (the problem of the tracker without estimator, from `δx̂`), and applies
//! `u = τ* + w − d̂`. A constant disturbance `d` is estimated without bias (`d̂ → d`), so in
//! steady state `δx → 0`: the disturbance state is the integrator in the loop. This needs
//! the augmented pair `(F, C)` detectable; [`check_detectable`] tests the sufficient
//! condition that `(A, C)` is observable and `[[A − I, B], [C, 0]]` has full column rank.
//!
//! | symbol | meaning |
//! |---|---|
//! | `z`, `z⁻` | filtered and predicted estimate, `2nv (+ nv)` entries |
//! | `P`, `P⁻` | their covariances |
//! | `y`, `C`, `V` | measurement, its matrix, its noise covariance |
//! | `W` | process noise covariance per step |
//! | `K`, `S` | Kalman gain, innovation covariance |
//! | `d̂` | estimated joint-torque disturbance (N·m), added to the applied torque in the model |
use nalgebra::{DMatrix, DVector};
use recede_linalg::{
    gemm, gemv, lu_solve_rows, mirror_lower, rhs_stride, spd_inverse_into, CholeskyScratch, View,
    ViewMut,
};
use recede_robot::display::Num;
use std::ops::SubAssign;

use crate::TrackError;

/// What the controller measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Measurement {
    /// Joint positions only (encoders): velocities are estimated.
    Position,
    /// Joint positions and velocities.
    State,
}

impl Measurement {
    pub fn name(self) -> &'static str {
        match self {
            Measurement::Position => "position",
            Measurement::State => "state",
        }
    }
}

/// The filter's settings (see the module docs for the noise model).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EstimatorConfig {
    pub measurement: Measurement,
    /// Estimate a joint-torque disturbance and track offset-free.
    pub offset_free: bool,
    /// `σ_q`: measurement noise of the joint positions (rad).
    pub position_noise: f64,
    /// `σ_v`: measurement noise of the joint velocities (rad/s), with [`Measurement::State`].
    pub velocity_noise: f64,
    /// `σ_a`: standard deviation of the model's acceleration error, constant over a period
    /// (rad/s²).
    pub acceleration_noise: f64,
    /// `σ_d`: random-walk rate of the disturbance, as the acceleration it causes
    /// (rad/s² per √s; the torque's covariance is shaped by the stage's inertia, see the
    /// module docs).
    pub disturbance_rate: f64,
    /// `σ_q0`, `σ_v0`, `σ_d0`: the prior's standard deviations (rad, rad/s, and rad/s² of
    /// the acceleration the disturbance causes).
    pub initial_position: f64,
    pub initial_velocity: f64,
    pub initial_disturbance: f64,
    /// With offset-free tracking: estimate the rotor inertia the model lacks and apply it
    /// with the planned acceleration ([`crate::armature`]); not with a known input delay.
    #[serde(default = "default_armature")]
    pub armature: bool,
}

fn default_armature() -> bool {
    true
}

/// Time updates that keep `S` of the armature's covariance input while `Ĵ` is the same
/// (`B_v` moves little over a few periods).
const ARMATURE_REUSE: usize = 4;

/// Default `σ_q` (rad): a 19-bit encoder's count is 1.2e-5 rad.
pub const DEFAULT_POSITION_NOISE: f64 = 1e-5;
/// Default `σ_v` (rad/s).
pub const DEFAULT_VELOCITY_NOISE: f64 = 1e-3;
/// Default `σ_a` (rad/s²). What the filter does not put down to the acceleration noise it
/// puts down to the disturbance, whose estimate reacts to a position innovation with a gain
/// of order `M / Ts²` and is cancelled in the torque: encoder noise reaches the arm through
/// `d̂` unless `σ_a` takes its share. The Panda with `σ_q = 1e-5` rad of encoder noise and
/// the exact model tracks to 4.2e-5 … 4.9e-5 rad over eight seeds at 3, to 5.0e-5 … 6.3e-5
/// at 0.3; with `--mismatch 1.2` the xArm7 goes from 1.8e-4 to 3.5e-4 rad, and at 5 past
/// 5e-4.
pub const DEFAULT_ACCELERATION_NOISE: f64 = 3.0;
/// Default `σ_d` (rad/s² per √s).
pub const DEFAULT_DISTURBANCE_RATE: f64 = 30.0;
/// Default `σ_d0` (rad/s²).
pub const DEFAULT_INITIAL_DISTURBANCE: f64 = 10.0;

impl EstimatorConfig {
    /// The defaults for `measurement`, with or without the disturbance state.
    pub fn new(measurement: Measurement, offset_free: bool) -> Self {
        Self {
            measurement,
            offset_free,
            position_noise: DEFAULT_POSITION_NOISE,
            velocity_noise: DEFAULT_VELOCITY_NOISE,
            acceleration_noise: DEFAULT_ACCELERATION_NOISE,
            disturbance_rate: DEFAULT_DISTURBANCE_RATE,
            initial_position: 0.1,
            initial_velocity: 1.0,
            initial_disturbance: DEFAULT_INITIAL_DISTURBANCE,
            armature: offset_free,
        }
    }

    /// Every standard deviation finite and > 0 (the velocity noise only when measured; the
    /// disturbance's only with the disturbance state).
    pub fn validate(&self) -> Result<(), TrackError> {
        let state = self.measurement == Measurement::State;
        for (what, value, used) in [
            ("estimator position noise", self.position_noise, true),
            ("estimator velocity noise", self.velocity_noise, state),
            (
                "estimator acceleration noise",
                self.acceleration_noise,
                true,
            ),
            (
                "estimator disturbance rate",
                self.disturbance_rate,
                self.offset_free,
            ),
            ("estimator initial position", self.initial_position, true),
            ("estimator initial velocity", self.initial_velocity, true),
            (
                "estimator initial disturbance",
                self.initial_disturbance,
                self.offset_free,
            ),
        ] {
            if used && !(value.is_finite() && value > 0.0 && value < 1e150) {
                return Err(TrackError::Setting {
                    what,
                    message: format!(
                        "{} must be finite and > 0 (a standard deviation)",
                        Num(value)
                    ),
                });
            }
        }
        Ok(())
    }
}

/// The noise a caller sets for the filter (`σ_q`, `σ_v`, `σ_a`, `σ_d`); the prior keeps the
/// defaults of [`EstimatorConfig::new`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterNoise {
    pub position: f64,
    pub velocity: f64,
    pub acceleration: f64,
    pub disturbance_rate: f64,
}

impl Default for FilterNoise {
    fn default() -> Self {
        Self {
            position: DEFAULT_POSITION_NOISE,
            velocity: DEFAULT_VELOCITY_NOISE,
            acceleration: DEFAULT_ACCELERATION_NOISE,
            disturbance_rate: DEFAULT_DISTURBANCE_RATE,
        }
    }
}

/// The filter that offset-free tracking and the measurement ask for, as `recede track` and
/// the Python package read them: offset-free measures positions unless told otherwise;
/// without it, measuring positions takes a filter without disturbance state, and measuring
/// the state (or saying nothing) takes none: the controller uses the state as measured.
pub fn requested(
    offset_free: bool,
    measure: Option<Measurement>,
    noise: FilterNoise,
) -> Option<EstimatorConfig> {
    let measurement = match (measure, offset_free) {
        (Some(m), _) => m,
        (None, true) => Measurement::Position,
        (None, false) => return None,
    };
    if measurement == Measurement::State && !offset_free {
        return None;
    }
    let mut config = EstimatorConfig::new(measurement, offset_free);
    config.position_noise = noise.position;
    config.velocity_noise = noise.velocity;
    config.acceleration_noise = noise.acceleration;
    config.disturbance_rate = noise.disturbance_rate;
    Some(config)
}

/// The Kalman filter of the module docs, on caller-owned stages; allocation-free per step
/// but for a held update ([`Self::update_holding`], after a saturated period).
#[derive(Debug, Clone)]
pub struct KalmanEstimator {
    config: EstimatorConfig,
    nv: usize,
    /// Measured entries (`nv` or `2nv`).
    ny: usize,
    /// Disturbance entries (`nv` or 0).
    nd: usize,
    z: DVector<f64>,
    p: DMatrix<f64>,
    /// Process noise of the deviation per step (`2nv × 2nv`) and of the disturbance
    /// (`σ_d² Ts³ S Sᵀ`, `S = B_v⁻¹ + diag(Ĵ)/Ts` of the last stage predicted through).
    w_disturbance: DMatrix<f64>,
    w_state: DMatrix<f64>,
    ts: f64,
    /// `B_v` factored in place, `B_v⁻¹` and the LU's workspace.
    velocity_input: Vec<f64>,
    velocity_input_inverse: DMatrix<f64>,
    lu_work: Vec<f64>,
    /// `M₀ M₀`, the shape of the disturbance's prior.
    inertia_squared: DMatrix<f64>,
    /// `Ĵ`, the armature the tracker estimates ([`crate::armature`]), added to the inertia
    /// that shapes the disturbance's random walk.
    inertia_error: DMatrix<f64>,
    shaping_inverse: DMatrix<f64>,
    /// With `Ĵ ≠ 0`: `S = (I + diag(Ĵ) B_v / Ts)⁻¹ ≈ M (M + Ĵ)⁻¹` (its LU in place) and the
    /// disturbance's input `B S`, through which `d̂` moves the heavier arm.
    armature_lu: Vec<f64>,
    armature_gain: DMatrix<f64>,
    disturbance_input: DMatrix<f64>,
    armature_active: bool,
    /// Whether `Ĵ` changed since `S` was computed, and the time updates since then.
    armature_changed: bool,
    armature_age: usize,
    /// Whether `z`, `p` hold a prediction (else the prior is used at the next update).
    predicted: bool,
    // Buffers.
    t1: DMatrix<f64>,
    p_next: DMatrix<f64>,
    s: DMatrix<f64>,
    s_inv: DMatrix<f64>,
    gain: DMatrix<f64>,
    cp: DMatrix<f64>,
    innovation: DVector<f64>,
    input: DVector<f64>,
    x_next: DVector<f64>,
    /// [`Self::save`]'s copy of `z`, `p` and `predicted`.
    saved: (DVector<f64>, DMatrix<f64>, bool),
    scratch: CholeskyScratch,
}

impl KalmanEstimator {
    /// A filter for `nv` joints at period `ts`; `inertia` is `M₀`, the joint-space inertia
    /// at the first node that shapes the disturbance's prior (`nv × nv`, symmetric positive
    /// definite); each time update shapes its random walk by that stage's `B` instead.
    pub fn new(
        nv: usize,
        ts: f64,
        config: &EstimatorConfig,
        inertia: &DMatrix<f64>,
    ) -> Result<Self, TrackError> {
        config.validate()?;
        if inertia.shape() != (nv, nv) || inertia.iter().any(|m| !m.is_finite()) {
            return Err(TrackError::Setting {
                what: "estimator",
                message: format!(
                    "the inertia M₀ is {}×{} or not finite; expected a finite {nv}×{nv} matrix",
                    inertia.nrows(),
                    inertia.ncols()
                ),
            });
        }
        let inertia_squared = inertia * inertia;
        let n = 2 * nv;
        let ny = match config.measurement {
            Measurement::Position => nv,
            Measurement::State => n,
        };
        let nd = if config.offset_free { nv } else { 0 };
        let nz = n + nd;
        let mut w_state = DMatrix::zeros(n, n);
        let sa2 = config.acceleration_noise.powi(2);
        for i in 0..nv {
            w_state[(i, i)] = sa2 * ts.powi(4) / 4.0;
            w_state[(i, nv + i)] = sa2 * ts.powi(3) / 2.0;
            w_state[(nv + i, i)] = sa2 * ts.powi(3) / 2.0;
            w_state[(nv + i, nv + i)] = sa2 * ts * ts;
        }
        let mut estimator = Self {
            config: config.clone(),
            nv,
            ny,
            nd,
            z: DVector::zeros(nz),
            p: DMatrix::zeros(nz, nz),
            w_disturbance: &inertia_squared * (config.disturbance_rate.powi(2) * ts),
            w_state,
            ts,
            velocity_input: vec![0.0; nv * nv],
            velocity_input_inverse: DMatrix::zeros(nv, nv),
            lu_work: vec![0.0; nv * rhs_stride(nv)],
            inertia_squared,
            inertia_error: DMatrix::zeros(nv, nv),
            shaping_inverse: DMatrix::zeros(nv, nv),
            armature_lu: vec![0.0; nv * nv],
            armature_gain: DMatrix::zeros(nv, nv),
            disturbance_input: DMatrix::zeros(n, nv),
            armature_active: false,
            armature_changed: false,
            armature_age: 0,
            predicted: false,
            t1: DMatrix::zeros(n, nz),
            p_next: DMatrix::zeros(nz, nz),
            s: DMatrix::zeros(ny, ny),
            s_inv: DMatrix::zeros(ny, ny),
            gain: DMatrix::zeros(nz, ny),
            cp: DMatrix::zeros(ny, nz),
            innovation: DVector::zeros(ny),
            input: DVector::zeros(nv),
            x_next: DVector::zeros(n),
            saved: (DVector::zeros(nz), DMatrix::zeros(nz, nz), false),
            scratch: CholeskyScratch::new(ny),
        };
        estimator.reset();
        Ok(estimator)
    }

    pub fn config(&self) -> &EstimatorConfig {
        &self.config
    }

    /// Back to the prior: the next update starts from `z⁻ = 0`, `P⁻ = P₀`.
    pub fn reset(&mut self) {
        let (nv, c) = (self.nv, &self.config);
        self.z.fill(0.0);
        self.p.fill(0.0);
        for i in 0..nv {
            self.p[(i, i)] = c.initial_position.powi(2);
            self.p[(nv + i, nv + i)] = c.initial_velocity.powi(2);
        }
        let prior = c.initial_disturbance.powi(2);
        for j in 0..self.nd {
            for i in 0..self.nd {
                self.p[(2 * nv + i, 2 * nv + j)] = prior * self.inertia_squared[(i, j)];
            }
        }
        self.predicted = false;
    }

    /// Keep the estimate and covariance, for [`Self::restore`].
    pub fn save(&mut self) {
        self.saved.0.copy_from(&self.z);
        self.saved.1.copy_from(&self.p);
        self.saved.2 = self.predicted;
    }

    /// Back to what [`Self::save`] kept.
    pub fn restore(&mut self) {
        self.z.copy_from(&self.saved.0);
        self.p.copy_from(&self.saved.1);
        self.predicted = self.saved.2;
    }

    /// Whether the next update continues from a prediction (else it starts from the prior).
    pub fn has_prediction(&self) -> bool {
        self.predicted
    }

    /// Measured entries: `nv` (positions) or `2nv` (state).
    pub fn measured(&self) -> usize {
        self.ny
    }

    /// The measurement update with `y` (the first [`Self::measured`] entries of `δx`). On
    /// `Err` (a covariance that is not positive definite) the filter is back at the prior.
    pub fn update(&mut self, y: &DVector<f64>) -> Result<(), TrackError> {
        self.update_holding(y, false)
    }

    /// [`Self::update`], with `hold_disturbance` keeping `d̂` as it is: the gain's disturbance
    /// rows are zero and `P` follows the Joseph form `(I − KC) P⁻ (I − KC)ᵀ + K V Kᵀ`, right
    /// for that gain (a Schmidt "consider" update: `d̂` is not learned, its uncertainty is
    /// kept). The tracker holds it after a period whose torque was at an effort limit: the
    /// motion of a saturated period says more about the limit than about the disturbance,
    /// and learning it there winds the estimate up.
    pub fn update_holding(
        &mut self,
        y: &DVector<f64>,
        hold_disturbance: bool,
    ) -> Result<(), TrackError> {
        let (ny, nz) = (self.ny, self.z.len());
        if y.len() < ny {
            return Err(TrackError::Setting {
                what: "estimator",
                message: format!("a measurement of {} entries, expected {ny}", y.len()),
            });
        }
        // S = P⁻[y, y] + V; C P⁻ = P⁻[y, :].
        let (sq, sv) = (
            self.config.position_noise.powi(2),
            self.config.velocity_noise.powi(2),
        );
        for j in 0..ny {
            for i in 0..ny {
                self.s[(i, j)] = self.p[(i, j)];
            }
            self.s[(j, j)] += if j < self.nv { sq } else { sv };
        }
        for j in 0..nz {
            for i in 0..ny {
                self.cp[(i, j)] = self.p[(i, j)];
            }
        }
        if spd_inverse_into(1.0, &mut self.s, &mut self.scratch, &mut self.s_inv).is_err() {
            self.reset();
            return Err(TrackError::Setting {
                what: "estimator",
                message: "the innovation covariance is not positive definite: the filter \
                          restarts from its prior"
                    .into(),
            });
        }
        // K = (C P⁻)ᵀ S⁻¹ (P⁻ symmetric).
        gemm(
            1.0,
            View::mat(&self.cp).t(),
            View::mat(&self.s_inv),
            0.0,
            ViewMut::mat(&mut self.gain),
        );
        for i in 0..ny {
            self.innovation[i] = y[i] - self.z[i];
        }
        let n = 2 * self.nv;
        let hold = hold_disturbance && self.nd > 0;
        if hold {
            for j in 0..ny {
                for i in n..nz {
                    self.gain[(i, j)] = 0.0;
                }
            }
        }
        gemv(
            &self.gain,
            self.innovation.as_slice(),
            1.0,
            self.z.as_mut_slice(),
        );
        if hold {
            let mut t = DMatrix::<f64>::identity(nz, nz);
            t.columns_mut(0, ny).sub_assign(&self.gain);
            let mut v = DMatrix::<f64>::zeros(ny, ny);
            for i in 0..ny {
                v[(i, i)] = if i < self.nv { sq } else { sv };
            }
            let joseph = &t * &self.p * t.transpose() + &self.gain * v * self.gain.transpose();
            self.p.copy_from(&joseph);
            mirror_lower(&mut self.p);
            self.predicted = false;
            return Ok(());
        }
        // P = P⁻ − K (C P⁻), symmetric.
        gemm(
            -1.0,
            View::mat(&self.gain),
            View::mat(&self.cp),
            1.0,
            ViewMut::mat(&mut self.p),
        );
        mirror_lower(&mut self.p);
        self.predicted = false;
        Ok(())
    }

    /// The time update through stage `(a, b, d)` with the applied deviation `du = u − τ*`.
    pub fn predict(
        &mut self,
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        d: &DVector<f64>,
        du: &DVector<f64>,
    ) {
        let (nv, nd) = (self.nv, self.nd);
        let (n, nz) = (2 * nv, 2 * nv + nd);
        if nd > 0 {
            self.shape_disturbance_noise(b);
        }
        let scaled = nd > 0 && self.armature_input(b);
        // z⁻ = [A δx + B (δu + d̂) + d; d̂].
        self.input.copy_from(du);
        for i in 0..nd {
            self.input[i] += self.z[n + i];
        }
        gemv(a, &self.z.as_slice()[..n], 0.0, self.x_next.as_mut_slice());
        gemv(b, self.input.as_slice(), 1.0, self.x_next.as_mut_slice());
        let b_d = if scaled { &self.disturbance_input } else { b };
        for i in 0..n {
            self.z[i] = self.x_next[i] + d[i];
        }
        // T1 = [A B] P (n × nz).
        gemm(
            1.0,
            View::mat(a),
            View::mat(&self.p).block(0, 0, n, nz),
            0.0,
            ViewMut::mat(&mut self.t1),
        );
        if nd > 0 {
            gemm(
                1.0,
                View::mat(b_d),
                View::mat(&self.p).block(n, 0, nd, nz),
                1.0,
                ViewMut::mat(&mut self.t1),
            );
        }
        // P⁻[x, x] = T1[:, x] Aᵀ + T1[:, d] Bᵀ + W;  P⁻[x, d] = T1[:, d];  P⁻[d, d] = P[d, d] + W_d.
        gemm(
            1.0,
            View::mat(&self.t1).block(0, 0, n, n),
            View::mat(a).t(),
            0.0,
            ViewMut::mat(&mut self.p_next).block(0, 0, n, n),
        );
        if nd > 0 {
            gemm(
                1.0,
                View::mat(&self.t1).block(0, n, n, nd),
                View::mat(b_d).t(),
                1.0,
                ViewMut::mat(&mut self.p_next).block(0, 0, n, n),
            );
            for j in 0..nd {
                for i in 0..n {
                    self.p_next[(i, n + j)] = self.t1[(i, n + j)];
                    self.p_next[(n + j, i)] = self.t1[(i, n + j)];
                }
                for i in 0..nd {
                    self.p_next[(n + i, n + j)] =
                        self.p[(n + i, n + j)] + self.w_disturbance[(i, j)];
                }
            }
        }
        for j in 0..n {
            for i in 0..n {
                self.p_next[(i, j)] += self.w_state[(i, j)];
            }
        }
        mirror_lower(&mut self.p_next);
        std::mem::swap(&mut self.p, &mut self.p_next);
        self.predicted = true;
    }

    /// `W_d = σ_d² Ts³ S Sᵀ`, `S = B_v⁻¹ + diag(Ĵ)/Ts`, from the velocity rows `B_v` of the
    /// stage's `B`: the disturbance's random walk moves every velocity direction of the arm
    /// with the estimated armature by the same `σ_d Ts √Ts` per step. A singular `B_v` (no
    /// physical arm has one) keeps the last `W_d`.
    fn shape_disturbance_noise(&mut self, b: &DMatrix<f64>) {
        let nv = self.nv;
        for j in 0..nv {
            for i in 0..nv {
                self.velocity_input[j * nv + i] = b[(nv + i, j)];
            }
        }
        if !inverse_into(
            &mut self.velocity_input,
            &mut self.velocity_input_inverse,
            &mut self.lu_work,
        ) {
            return;
        }
        self.shaping_inverse.copy_from(&self.velocity_input_inverse);
        for j in 0..nv {
            for i in 0..nv {
                self.shaping_inverse[(i, j)] += self.inertia_error[(i, j)] / self.ts;
            }
        }
        gemm(
            self.config.disturbance_rate.powi(2) * self.ts.powi(3),
            View::mat(&self.shaping_inverse),
            View::mat(&self.shaping_inverse).t(),
            0.0,
            ViewMut::mat(&mut self.w_disturbance),
        );
        mirror_lower(&mut self.w_disturbance);
    }

    /// With `Ĵ ≠ 0`, `disturbance_input = B S`, `S = (I + diag(Ĵ) B_v / Ts)⁻¹`; whether it
    /// holds it (else `d̂` enters through `B`: no armature, or a singular `I + Ĵ B_v / Ts`).
    fn armature_input(&mut self, b: &DMatrix<f64>) -> bool {
        if !self.armature_changed && self.armature_active && self.armature_age < ARMATURE_REUSE {
            // The same Ĵ as last step and a stage close to it: S kept, B S of this stage.
            self.armature_age += 1;
        } else if !self.refactor_armature_gain(b) {
            return false;
        }
        gemm(
            1.0,
            View::mat(b),
            View::mat(&self.armature_gain),
            0.0,
            ViewMut::mat(&mut self.disturbance_input),
        );
        true
    }

    /// `S = (I + diag(Ĵ) B_v / Ts)⁻¹` into `armature_gain`; whether `Ĵ ≠ 0` and `S` exists.
    fn refactor_armature_gain(&mut self, b: &DMatrix<f64>) -> bool {
        let nv = self.nv;
        self.armature_changed = false;
        self.armature_age = 0;
        self.armature_active = self.inertia_error.iter().any(|&j| j != 0.0);
        if !self.armature_active {
            return false;
        }
        for j in 0..nv {
            for i in 0..nv {
                let identity = if i == j { 1.0 } else { 0.0 };
                let mut t = identity;
                for l in 0..nv {
                    t += self.inertia_error[(i, l)] / self.ts * b[(nv + l, j)];
                }
                self.armature_lu[j * nv + i] = t;
            }
        }
        if !inverse_into(
            &mut self.armature_lu,
            &mut self.armature_gain,
            &mut self.lu_work,
        ) {
            self.armature_active = false;
            return false;
        }
        true
    }

    /// The inertia the plant has on top of the model, `diag(Ĵ)` of the armature estimate
    /// (`nv × nv`, kg·m²): from the next time update on, the disturbance's random walk is
    /// shaped by `M + diag(Ĵ)` and its covariance input is `B S`.
    pub fn set_armature(&mut self, inertia_error: &DMatrix<f64>) {
        if self.inertia_error != *inertia_error {
            self.inertia_error.copy_from(inertia_error);
            self.armature_changed = true;
        }
    }

    /// `B_v⁻¹` of the last time update's stage (`nv × nv`, `≈ M / Ts`; zeros before the first
    /// update, and without the disturbance state).
    pub fn velocity_input_inverse(&self) -> &DMatrix<f64> {
        &self.velocity_input_inverse
    }

    /// `δx̂` (`2nv`): the estimated deviation from the nominal.
    pub fn deviation(&self) -> nalgebra::DVectorView<'_, f64> {
        self.z.rows(0, 2 * self.nv)
    }

    /// Replace `δx̂` (`2nv`; the covariance stays): the same state seen from another
    /// nominal node, when the reference changes under a prediction.
    pub fn set_deviation(&mut self, dx: &DVector<f64>) {
        self.z.rows_mut(0, 2 * self.nv).copy_from(dx);
    }

    /// `d̂` (`nv`, N·m), or empty without the disturbance state.
    pub fn disturbance(&self) -> nalgebra::DVectorView<'_, f64> {
        self.z.rows(2 * self.nv, self.nd)
    }

    /// The covariance of [`Self::deviation`] and [`Self::disturbance`] (after an update:
    /// the filtered one; after a prediction: the predicted one).
    pub fn covariance(&self) -> &DMatrix<f64> {
        &self.p
    }
}

/// `out = A⁻¹` from `lu` (`A`, column-major, factored in place); whether it is finite.
fn inverse_into(lu: &mut [f64], out: &mut DMatrix<f64>, work: &mut [f64]) -> bool {
    let n = out.nrows();
    let inverse = out.as_mut_slice();
    inverse.fill(0.0);
    for i in 0..n {
        inverse[i * n + i] = 1.0;
    }
    lu_solve_rows(n, n, lu, inverse, work).is_ok() && inverse.iter().all(|x| x.is_finite())
}

/// Checks at `(a, b)` that the filter's augmented model is detectable from `measurement`:
/// `(A, C)` observable (rank of `[C; C A; …]`) and, with the disturbance state,
/// `[[A − I, B], [C, 0]]` of full column rank (no constant disturbance hides from the
/// measurement). Sufficient, not necessary; the error says which condition failed.
pub fn check_detectable(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    measurement: Measurement,
    offset_free: bool,
) -> Result<(), TrackError> {
    let n = a.nrows();
    let nv = b.ncols();
    let ny = match measurement {
        Measurement::Position => n / 2,
        Measurement::State => n,
    };
    let blocks = n.div_ceil(ny.max(1));
    let mut observability = DMatrix::zeros(blocks * ny, n);
    let mut power = DMatrix::<f64>::identity(n, n);
    for k in 0..blocks {
        let rows = power.rows(0, ny).into_owned();
        observability
            .view_mut((k * ny, 0), (ny, n))
            .copy_from(&rows);
        power = &power * a;
    }
    // Rows of C A^k are the first ny rows of A^k.
    let bad = |message: String| TrackError::Setting {
        what: "offset-free",
        message,
    };
    if let Some((rank, tol)) = deficient(observability, n) {
        return Err(bad(format!(
            "the joint state is not observable from the measured {} (rank {rank} of {n} at \
             relative tolerance {}): measure the state, or check the model's inertia",
            measurement.name(),
            Num(tol)
        )));
    }
    if offset_free {
        let mut m = DMatrix::zeros(n + ny, n + nv);
        m.view_mut((0, 0), (n, n)).copy_from(a);
        for i in 0..n {
            m[(i, i)] -= 1.0;
        }
        m.view_mut((0, n), (n, nv)).copy_from(b);
        for i in 0..ny {
            m[(n + i, i)] = 1.0;
        }
        if let Some((rank, tol)) = deficient(m, n + nv) {
            return Err(bad(format!(
                "a constant torque disturbance cannot be told from the state by the measured {}: \
                 [[A − I, B], [C, 0]] has rank {rank} of {} (relative tolerance {}); a joint \
                 whose torque does not move it (zero column of B) cannot be tracked offset-free",
                measurement.name(),
                n + nv,
                Num(tol)
            )));
        }
    }
    Ok(())
}

/// `Some((rank, tol))` when `m` has fewer than `cols` singular values above `tol·σ_max`.
fn deficient(m: DMatrix<f64>, cols: usize) -> Option<(usize, f64)> {
    const TOL: f64 = 1e-10;
    let sv = m.singular_values();
    let max = sv.iter().copied().fold(0.0, f64::max);
    let rank = sv.iter().filter(|&&s| s > TOL * max).count();
    (rank < cols || !max.is_finite()).then_some((rank, TOL))
}
