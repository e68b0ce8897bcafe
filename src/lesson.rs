//! The lesson's example (Chapter 10, Lesson 1, §8): receding-horizon control of the 1-DOF
//! joint, with the lesson's defaults.
//!
//! The model comes from [`LessonJoint`] through the ZOH module, the controller is the
//! condensed MPC of [`recede_mpc`], and the loop is [`RecedingHorizonLoop`] with the lesson's
//! plant `x⁺ = A x + B u`.
use nalgebra::{DMatrix, DVector};
use recede_mpc::receding::{ConstantReference, LinearPlant, RecedingHorizonLoop};
use recede_mpc::{check_lyapunov_decrease, solve_dare, CondensedMpc, Weights};
use recede_robot::display::Num;
use recede_robot::LessonJoint;
use serde::Serialize;

pub use recede_track::Terminal;

/// Settings of the lesson's example; [`Default`] is the lesson's.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LessonSettings {
    pub ts: f64,
    pub inertia: f64,
    pub horizon: usize,
    /// Diagonal of `Q`.
    pub q: [f64; 2],
    pub r: f64,
    pub terminal: Terminal,
    pub x0: [f64; 2],
    pub duration: f64,
    /// Constant joint target (rad); the reference is `r_k = [target, 0]`.
    pub target: f64,
}

impl Default for LessonSettings {
    fn default() -> Self {
        Self {
            ts: 0.02,
            inertia: 1.0,
            horizon: 20,
            q: [10.0, 1.0],
            r: 0.1,
            terminal: Terminal::Q,
            x0: [0.5, 0.0],
            duration: 1.0,
            target: 0.0,
        }
    }
}

/// One step as the lesson's listing records it: the state before the step and the input
/// applied at it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Sample {
    pub t: f64,
    pub q: f64,
    pub qdot: f64,
    pub u: f64,
}

/// Everything the example computes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LessonReport {
    pub settings: LessonSettings,
    pub steps: usize,
    #[serde(rename = "A", serialize_with = "rows")]
    pub a: DMatrix<f64>,
    #[serde(rename = "B", serialize_with = "rows")]
    pub b: DMatrix<f64>,
    /// Terminal weight used.
    #[serde(rename = "P", serialize_with = "rows")]
    pub p: DMatrix<f64>,
    #[serde(rename = "K_N", serialize_with = "rows")]
    pub k_n: DMatrix<f64>,
    #[serde(rename = "K_lqr", serialize_with = "rows")]
    pub k_lqr: DMatrix<f64>,
    #[serde(rename = "P_dare", serialize_with = "rows")]
    pub p_dare: DMatrix<f64>,
    /// `max |K_N − K_∞|`.
    pub k_n_minus_k_lqr: f64,
    /// `K_N = K_∞` to 1e-8 (exact in theory when `P` is the DARE solution).
    pub k_n_equals_k_lqr: bool,
    pub trajectory: Vec<Sample>,
    /// Lesson §6 along the closed loop (around the target).
    pub lyapunov_decrease_holds: bool,
    /// Largest `V_N(x_{k+1}) − V_N(x_k) + ℓ(x_k, u_k)` (≤ 0 when the decrease holds).
    pub lyapunov_worst_margin: f64,
    /// Final state `[q, q̇]` after the last step.
    pub final_state: [f64; 2],
}

fn rows<S: serde::Serializer>(m: &DMatrix<f64>, s: S) -> Result<S::Ok, S::Error> {
    let rows: Vec<Vec<f64>> = (0..m.nrows())
        .map(|i| m.row(i).iter().copied().collect())
        .collect();
    rows.serialize(s)
}

/// Errors of the lesson example: bad settings, or a failure of the pieces it runs.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LessonError {
    #[error("{what} = {value}: {requirement}")]
    Setting {
        what: &'static str,
        value: String,
        requirement: String,
    },
    #[error(transparent)]
    Model(#[from] recede_robot::DynamicsError),
    #[error(transparent)]
    Zoh(#[from] recede_zoh::ZohError),
    #[error(transparent)]
    Mpc(#[from] recede_mpc::MpcError),
    #[error(transparent)]
    Loop(#[from] recede_mpc::receding::LoopError),
}

impl LessonSettings {
    /// Number of closed-loop steps: `duration / ts`, rounded (the lesson's 1 s / 20 ms = 50).
    /// Saturates for settings that [`run`] refuses (more than [`MAX_STEPS`]).
    pub fn steps(&self) -> usize {
        let steps = (self.duration / self.ts).round();
        if steps.is_nan() {
            0
        } else {
            steps.clamp(0.0, (MAX_STEPS + 1) as f64) as usize
        }
    }

    fn validate(&self) -> Result<(), LessonError> {
        let bad = |what, value: f64, requirement: String| {
            Err(LessonError::Setting {
                what,
                value: Num(value).to_string(),
                requirement,
            })
        };
        for (what, v) in [
            ("ts", self.ts),
            ("inertia", self.inertia),
            ("duration", self.duration),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(what, v, "must be finite and > 0".into());
            }
        }
        if self.horizon == 0 {
            return bad("horizon", 0.0, "must be >= 1".into());
        }
        for (what, v) in [
            ("x0[0]", self.x0[0]),
            ("x0[1]", self.x0[1]),
            ("target", self.target),
        ] {
            if !v.is_finite() {
                return bad(what, v, "must be finite".into());
            }
        }
        // Checked before `steps()` converts the ratio to a count.
        if self.duration / self.ts > MAX_STEPS as f64 {
            return bad(
                "duration",
                self.duration,
                format!(
                    "is more than {MAX_STEPS} periods of Ts = {} s; shorten it or lengthen Ts",
                    Num(self.ts)
                ),
            );
        }
        if self.horizon > MAX_HORIZON {
            return bad(
                "horizon",
                self.horizon as f64,
                format!("must be at most {MAX_HORIZON} steps"),
            );
        }
        if self.steps() == 0 {
            return bad(
                "duration",
                self.duration,
                format!(
                    "is less than half a period Ts = {} s; cover at least one period (lengthen it or shorten Ts)",
                    Num(self.ts)
                ),
            );
        }
        Ok(())
    }
}

/// Largest number of closed-loop steps of the example.
pub const MAX_STEPS: usize = 10_000_000;
/// Largest horizon of the example (`H` is `N × N`).
pub const MAX_HORIZON: usize = 2_000;

/// Run the lesson's example.
pub fn run(settings: &LessonSettings) -> Result<LessonReport, LessonError> {
    settings.validate()?;
    let joint = LessonJoint::new(settings.inertia)?;
    let model = joint.discretize(settings.ts)?;
    let q = DMatrix::from_diagonal(&DVector::from_row_slice(&settings.q));
    let r = DMatrix::from_element(1, 1, settings.r);
    // Validates Q ⪰ 0, R ≻ 0 before anything else uses them.
    Weights::new(q.clone(), r.clone(), q.clone())?;
    let dare = solve_dare(&model.a, &model.b, &q, &r)?;
    let p = match settings.terminal {
        Terminal::Q => q.clone(),
        Terminal::Dare => dare.p.clone(),
    };
    let weights = Weights::new(q, r, p.clone())?;
    let mut mpc = CondensedMpc::lti(&model.a, &model.b, &weights, settings.horizon)?;
    let k_n = mpc.k_n();
    let k_n_minus_k_lqr = (&k_n - &dare.k).amax();

    let x0 = DVector::from_row_slice(&settings.x0);
    let mut plant = LinearPlant::new(model.a.clone(), model.b.clone(), x0)?;
    let reference = ConstantReference(DVector::from_vec(vec![settings.target, 0.0]));
    let steps = settings.steps();
    let closed = RecedingHorizonLoop::new().run(&mut plant, &mut mpc, &reference, steps, |_| {})?;

    let trajectory = closed
        .states
        .iter()
        .zip(&closed.inputs)
        .enumerate()
        .map(|(k, (x, u))| Sample {
            t: k as f64 * settings.ts,
            q: x[0],
            qdot: x[1],
            u: u[0],
        })
        .collect();
    // The double integrator rests at [target, 0] with u = 0: the lesson's §6 applies to the
    // deviation from it.
    let deviations: Vec<DVector<f64>> = closed
        .states_with_final()
        .iter()
        .map(|x| DVector::from_vec(vec![x[0] - settings.target, x[1]]))
        .collect();
    let v0 = mpc.value(&deviations[0], None, None)?;
    let lyapunov = check_lyapunov_decrease(
        &mpc,
        &weights,
        &deviations,
        &closed.inputs,
        1e-9 * v0.max(1e-12),
    )?;
    Ok(LessonReport {
        settings: settings.clone(),
        steps,
        a: model.a,
        b: model.b,
        p,
        k_n,
        k_lqr: dare.k,
        p_dare: dare.p,
        k_n_minus_k_lqr,
        k_n_equals_k_lqr: k_n_minus_k_lqr <= 1e-8,
        trajectory,
        lyapunov_decrease_holds: lyapunov.holds,
        lyapunov_worst_margin: lyapunov.worst_margin,
        final_state: [closed.final_state[0], closed.final_state[1]],
    })
}
