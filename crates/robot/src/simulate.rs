//! Integration of the full nonlinear dynamics `q̈ = ABA(q, q̇, τ)` under a zero-order-hold
//! torque: classical RK4 with `substeps` steps per control period.
//!
//! Joint configurations are integrated with [`Dynamics::integrate`]: every supported joint
//! (revolute, prismatic, continuous) is an abelian Lie group, so the RK4 tangent increments
//! compose exactly as in a vector space.
use crate::dynamics::Dynamics;
use crate::error::DynamicsError;
use nalgebra::{DMatrix, DVector};

/// Most RK4 steps per control period. RK4's error falls as `(ts / substeps)⁴`: past a few
/// tens of substeps rounding dominates, and the bound keeps one period's work finite.
pub const MAX_SUBSTEPS: usize = 1000;

/// `ts` finite and positive, `substeps` in `1 ..= MAX_SUBSTEPS`.
pub fn check_period(ts: f64, substeps: usize) -> Result<(), DynamicsError> {
    if !(ts.is_finite() && ts > 0.0) {
        return Err(DynamicsError::InvalidParameter {
            what: "ts",
            value: ts,
            requirement: "finite and > 0 (s)",
        });
    }
    if substeps == 0 {
        return Err(DynamicsError::InvalidParameter {
            what: "substeps",
            value: 0.0,
            requirement: ">= 1",
        });
    }
    if substeps > MAX_SUBSTEPS {
        return Err(DynamicsError::TooLarge {
            what: "substeps",
            value: substeps,
            max: MAX_SUBSTEPS,
            fix: "RK4 is accurate to rounding with far fewer: use 1 to 20",
        });
    }
    Ok(())
}

/// Velocity scale `v_s` of the smooth Coulomb model `−f_c tanh(v / v_s)` (rad/s): above a
/// few `v_s` the torque is `−f_c sign(v)`. The discontinuous `sign` would make the right-hand
/// side of `q̈` non-Lipschitz at `v = 0`, where RK4 loses its order and chatters; `tanh` keeps
/// it smooth at the price of a slip of `v_s` under a torque below `f_c`.
pub const COULOMB_VELOCITY_SCALE: f64 = 1e-3;

/// Friction of one joint: viscous damping `b` (N·m·s/rad) and smooth Coulomb friction `f_c`
/// (N·m), the joint torque `τ_f(v) = −b v − f_c tanh(v / v_s)` with `v_s` =
/// [`COULOMB_VELOCITY_SCALE`]. A plant or model holds one per joint ([`joint_frictions`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointFriction {
    /// Viscous damping `b` (N·m·s/rad), `>= 0`.
    pub damping: f64,
    /// Coulomb friction `f_c` (N·m), `>= 0`.
    pub coulomb: f64,
}

impl JointFriction {
    /// No friction (`b = f_c = 0`).
    pub const NONE: Self = Self {
        damping: 0.0,
        coulomb: 0.0,
    };

    /// Both coefficients finite and `>= 0`.
    pub fn check(&self) -> Result<(), DynamicsError> {
        for (what, value) in [
            ("damping", self.damping),
            ("Coulomb friction", self.coulomb),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(DynamicsError::InvalidParameter {
                    what,
                    value,
                    requirement: "finite and >= 0",
                });
            }
        }
        Ok(())
    }

    /// Whether both coefficients are zero.
    pub fn is_none(&self) -> bool {
        self.damping == 0.0 && self.coulomb == 0.0
    }

    /// The friction torque of one joint at velocity `v`: `−b v − f_c tanh(v / v_s)`.
    pub fn torque(&self, v: f64) -> f64 {
        -self.damping * v - self.coulomb * (v / COULOMB_VELOCITY_SCALE).tanh()
    }
}

/// Largest `h λ` of a substep against viscous damping, `λ` the fastest decay rate of
/// `q̈ = −M⁻¹ diag(b) q̇`. RK4's stability interval on the negative real axis ends at 2.785;
/// at 2 it still damps (`|R(−2)| = 1/3`), past 2.785 a light, damped joint grows without bound.
pub const DAMPING_STEP: f64 = 2.0;

/// The fewest RK4 substeps of one period `ts` that keep the viscous part of `friction`
/// (one per joint) stable at `q`: `⌈ts · max_j b_j / (λ_min(M(q)) · DAMPING_STEP)⌉`, from
/// `λ(M⁻¹ diag(b)) ≤ max_j b_j / λ_min(M)`; 1 without damping. A light joint (a wrist of
/// 1e-4 kg·m²) under 1 N·m·s/rad needs about 20 at 5 ms where a Panda's needs 1. The smooth
/// Coulomb term is bounded (`|τ_f| ≤ f_c`) and left out: an under-resolved `tanh` chatters
/// within a few `v_s` of rest but does not grow.
pub fn damping_substeps(
    dynamics: &mut dyn Dynamics,
    q: &DVector<f64>,
    friction: &[JointFriction],
    ts: f64,
) -> Result<usize, DynamicsError> {
    let b_max = friction.iter().fold(0.0_f64, |m, f| m.max(f.damping));
    if b_max == 0.0 {
        return Ok(1);
    }
    let m = dynamics.mass_matrix(q)?;
    let lambda_min = nalgebra::SymmetricEigen::new(m).eigenvalues.min();
    if !(lambda_min.is_finite() && lambda_min > 0.0) {
        return Err(DynamicsError::NonFiniteResult {
            what: "mass matrix (not positive definite)",
        });
    }
    let needed = (ts * b_max / (lambda_min * DAMPING_STEP)).ceil();
    if needed > MAX_SUBSTEPS as f64 {
        return Err(DynamicsError::TooLarge {
            what: "RK4 substeps the joint damping needs",
            value: if needed.is_finite() {
                needed as usize
            } else {
                usize::MAX
            },
            max: MAX_SUBSTEPS,
            fix: "the damping is too stiff for the lightest joint at this period: lower it or Ts",
        });
    }
    Ok((needed as usize).max(1))
}

/// One [`JointFriction`] per joint from per-joint damping and Coulomb coefficients; empty
/// (no friction) when both are zero on every joint.
pub fn joint_frictions(
    damping: &JointValues,
    coulomb: &JointValues,
    nv: usize,
) -> Result<Vec<JointFriction>, JointValuesError> {
    let (b, f) = (damping.values(nv)?, coulomb.values(nv)?);
    if damping.is_zero() && coulomb.is_zero() {
        return Ok(Vec::new());
    }
    Ok(b.into_iter()
        .zip(f)
        .map(|(damping, coulomb)| JointFriction { damping, coulomb })
        .collect())
}

/// Whether `friction` (one per joint, or empty) has no friction on any joint.
pub fn frictionless(friction: &[JointFriction]) -> bool {
    friction.iter().all(JointFriction::is_none)
}

/// `τ + τ_f(v)` into `out`, `friction` one per joint.
fn add_friction(
    friction: &[JointFriction],
    tau: &DVector<f64>,
    v: &DVector<f64>,
    out: &mut DVector<f64>,
) {
    for (i, f) in friction.iter().enumerate() {
        out[i] = tau[i] + f.torque(v[i]);
    }
}

/// A joint parameter: one value for every joint, or one per joint in model order (damping,
/// Coulomb friction, armature, a torque bias). Serialized as a number or a list; parsed from
/// `"0.1"` or `"0.1,0.2,…"`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub enum JointValues {
    /// The same value on every joint.
    Every(f64),
    /// One value per joint, in model order.
    Each(Vec<f64>),
}

impl Default for JointValues {
    fn default() -> Self {
        Self::ZERO
    }
}

impl From<f64> for JointValues {
    fn from(value: f64) -> Self {
        Self::Every(value)
    }
}

/// A [`JointValues`] of the wrong length for its robot.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{got} values for a robot with {expected} joints: give one value for every joint, or one per joint in model order")]
pub struct JointValuesError {
    pub expected: usize,
    pub got: usize,
}

impl JointValues {
    /// Zero on every joint.
    pub const ZERO: Self = Self::Every(0.0);

    /// Per-joint values as one number when they are all equal (or there are none: 0), else
    /// the list.
    pub fn from_joints(values: impl IntoIterator<Item = f64>) -> Self {
        let values: Vec<f64> = values.into_iter().collect();
        match values.first() {
            None => Self::ZERO,
            Some(&first) if values.iter().all(|&x| x == first) => Self::Every(first),
            Some(_) => Self::Each(values),
        }
    }

    /// The values of `n` joints; a list must have `n` entries.
    pub fn values(&self, n: usize) -> Result<Vec<f64>, JointValuesError> {
        match self {
            Self::Every(x) => Ok(vec![*x; n]),
            Self::Each(values) if values.len() == n => Ok(values.clone()),
            Self::Each(values) => Err(JointValuesError {
                expected: n,
                got: values.len(),
            }),
        }
    }

    /// Every value, once each (one for [`Self::Every`]).
    pub fn iter(&self) -> impl Iterator<Item = f64> + '_ {
        let values: &[f64] = match self {
            Self::Every(x) => std::slice::from_ref(x),
            Self::Each(values) => values,
        };
        values.iter().copied()
    }

    /// Whether every value is zero.
    pub fn is_zero(&self) -> bool {
        self.iter().all(|x| x == 0.0)
    }

    /// The first value that is not finite or is negative, if any.
    pub fn first_invalid(&self) -> Option<f64> {
        self.iter().find(|x| !(x.is_finite() && *x >= 0.0))
    }

    /// The largest `|value|` (0 for an empty list).
    pub fn max_abs(&self) -> f64 {
        self.iter().fold(0.0, |m, x| {
            if x.abs() > m || x.is_nan() {
                x.abs()
            } else {
                m
            }
        })
    }

    /// `self + other`, joint by joint (a list if either is one).
    pub fn plus(&self, other: &Self) -> Result<Self, JointValuesError> {
        match (self, other) {
            (Self::Every(a), Self::Every(b)) => Ok(Self::Every(a + b)),
            (Self::Each(a), _) | (_, Self::Each(a)) => {
                let n = a.len();
                let (x, y) = (self.values(n)?, other.values(n)?);
                Ok(Self::Each(x.iter().zip(&y).map(|(x, y)| x + y).collect()))
            }
        }
    }
}

impl std::fmt::Display for JointValues {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Every(x) => write!(f, "{x}"),
            Self::Each(values) => {
                for (i, x) in values.iter().enumerate() {
                    if i > 0 {
                        f.write_str(",")?;
                    }
                    write!(f, "{x}")?;
                }
                Ok(())
            }
        }
    }
}

impl std::str::FromStr for JointValues {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let values = s
            .split(',')
            .map(|x| {
                x.trim().parse::<f64>().map_err(|_| {
                    format!(
                        "`{}` is not a number: give one value for every joint, or one per \
                         joint as V1,V2,…",
                        x.trim()
                    )
                })
            })
            .collect::<Result<Vec<f64>, String>>()?;
        Ok(match values.as_slice() {
            [x] => Self::Every(*x),
            _ => Self::Each(values),
        })
    }
}

/// `ABA(q, v, τ + τ_f(v))`, with `τ + τ_f(v)` written into `tau_eff`.
fn aba_with_friction(
    dynamics: &mut dyn Dynamics,
    q: &DVector<f64>,
    v: &DVector<f64>,
    tau: &DVector<f64>,
    friction: &[JointFriction],
    tau_eff: &mut DVector<f64>,
) -> Result<DVector<f64>, DynamicsError> {
    if frictionless(friction) || tau.len() != v.len() || tau_eff.len() != v.len() {
        // A wrong-sized v or τ reaches the dynamics, which names it.
        return dynamics.aba(q, v, tau);
    }
    add_friction(friction, tau, v, tau_eff);
    dynamics.aba(q, v, tau_eff)
}

/// One control period `ts` of the nonlinear flow `Φ_ts(q, v, τ)` with `τ` held constant,
/// by `substeps` RK4 steps. Returns `(q⁺, v⁺)`.
pub fn rk4_step(
    dynamics: &mut dyn Dynamics,
    q: &DVector<f64>,
    v: &DVector<f64>,
    tau: &DVector<f64>,
    ts: f64,
    substeps: usize,
) -> Result<(DVector<f64>, DVector<f64>), DynamicsError> {
    rk4_step_with_friction(dynamics, q, v, tau, &[], ts, substeps)
}

/// [`rk4_step`] with the joint friction torque `τ_f(v)` of `friction` (one per joint, or
/// empty for none) added to `τ` inside the right-hand side, `q̈ = ABA(q, v, τ + τ_f(v))`,
/// evaluated at every RK4 stage. Without friction it is [`rk4_step`], bit for bit.
pub fn rk4_step_with_friction(
    dynamics: &mut dyn Dynamics,
    q: &DVector<f64>,
    v: &DVector<f64>,
    tau: &DVector<f64>,
    friction: &[JointFriction],
    ts: f64,
    substeps: usize,
) -> Result<(DVector<f64>, DVector<f64>), DynamicsError> {
    check_period(ts, substeps)?;
    if !friction.is_empty() && friction.len() != v.len() {
        return Err(DynamicsError::DimensionMismatch {
            what: "joint friction",
            expected: v.len(),
            got: friction.len(),
        });
    }
    for f in friction {
        f.check()?;
    }
    let h = ts / substeps as f64;
    let mut q = q.clone();
    let mut v = v.clone();
    let mut tau_eff = tau.clone();
    for _ in 0..substeps {
        let a1 = aba_with_friction(dynamics, &q, &v, tau, friction, &mut tau_eff)?;
        let v1 = v.clone();

        let q2 = dynamics.integrate(&q, &(&v1 * (0.5 * h)))?;
        let v2 = &v + &a1 * (0.5 * h);
        let a2 = aba_with_friction(dynamics, &q2, &v2, tau, friction, &mut tau_eff)?;

        let q3 = dynamics.integrate(&q, &(&v2 * (0.5 * h)))?;
        let v3 = &v + &a2 * (0.5 * h);
        let a3 = aba_with_friction(dynamics, &q3, &v3, tau, friction, &mut tau_eff)?;

        let q4 = dynamics.integrate(&q, &(&v3 * h))?;
        let v4 = &v + &a3 * h;
        let a4 = aba_with_friction(dynamics, &q4, &v4, tau, friction, &mut tau_eff)?;

        let dq = (&v1 + &v2 * 2.0 + &v3 * 2.0 + &v4) * (h / 6.0);
        let dv = (&a1 + &a2 * 2.0 + &a3 * 2.0 + &a4) * (h / 6.0);
        q = dynamics.integrate(&q, &dq)?;
        v += dv;
    }
    if q.iter().chain(v.iter()).any(|x| !x.is_finite()) {
        return Err(DynamicsError::NonFiniteResult { what: "RK4 step" });
    }
    Ok((q, v))
}

/// [`rk4_step`] without friction and its exact derivatives in the tangent space: the end
/// `(q, v)` of `substeps` RK4 steps from `(q, v)` under `τ`, and `A = ∂x⁺/∂x` (`2nv × 2nv`),
/// `B = ∂x⁺/∂τ` (`2nv × nv`), by the chain rule through the four stages of each step:
///
/// ```text
/// K_s = f(x + c_s h K_{s−1}),  c = (0, ½, ½, 1),   x⁺ = x + h/6 (K_1 + 2K_2 + 2K_3 + K_4)
/// ∂K_s/∂x = Ac_s (I + c_s h ∂K_{s−1}/∂x),   ∂K_s/∂τ = Ac_s c_s h ∂K_{s−1}/∂τ + Bc_s
/// ```
///
/// with `(Ac_s, Bc_s)` the continuous linearization at stage `s` (4·`substeps` calls of
/// [`Dynamics::linearize`]). The stage points are `q ⊕ c_s h v_{s−1}`, as in [`rk4_step`];
/// the derivatives take `⊕` as `+`, exact for revolute and prismatic joints (for a
/// continuous joint's `(cos, sin)` pair they leave out the curvature of `integrate`).
#[allow(clippy::type_complexity)]
pub fn rk4_step_linearized(
    dynamics: &mut dyn Dynamics,
    q: &DVector<f64>,
    v: &DVector<f64>,
    tau: &DVector<f64>,
    ts: f64,
    substeps: usize,
) -> Result<(DVector<f64>, DVector<f64>, DMatrix<f64>, DMatrix<f64>), DynamicsError> {
    check_period(ts, substeps)?;
    let nv = dynamics.nv();
    let h = ts / substeps as f64;
    let (mut q, mut v) = (q.clone(), v.clone());
    let mut a_total = DMatrix::identity(2 * nv, 2 * nv);
    let mut b_total = DMatrix::zeros(2 * nv, nv);
    let eye = DMatrix::<f64>::identity(2 * nv, 2 * nv);
    for _ in 0..substeps {
        let mut k_prev = DVector::zeros(2 * nv);
        let mut dk_dx_prev = DMatrix::zeros(2 * nv, 2 * nv);
        let mut dk_du_prev = DMatrix::zeros(2 * nv, nv);
        let mut sum_k = DVector::zeros(2 * nv);
        let mut sum_dx = DMatrix::zeros(2 * nv, 2 * nv);
        let mut sum_du = DMatrix::zeros(2 * nv, nv);
        for (c, weight) in [(0.0, 1.0), (0.5, 2.0), (0.5, 2.0), (1.0, 1.0)] {
            let qs = dynamics.integrate(&q, &(k_prev.rows(0, nv) * (c * h)))?;
            let vs = &v + k_prev.rows(nv, nv) * (c * h);
            let lin = dynamics.linearize(&qs, &vs, tau)?;
            let dk_dx = &lin.ac * (&eye + &dk_dx_prev * (c * h));
            let dk_du = &lin.ac * &dk_du_prev * (c * h) + &lin.bc;
            sum_k += &lin.f * weight;
            sum_dx += &dk_dx * weight;
            sum_du += &dk_du * weight;
            k_prev = lin.f;
            dk_dx_prev = dk_dx;
            dk_du_prev = dk_du;
        }
        let step_a = &eye + sum_dx * (h / 6.0);
        let step_b = sum_du * (h / 6.0);
        b_total = &step_a * b_total + step_b;
        a_total = step_a * a_total;
        let dx = sum_k * (h / 6.0);
        q = dynamics.integrate(&q, &dx.rows(0, nv).into_owned())?;
        v += dx.rows(nv, nv);
    }
    if q.iter().chain(v.iter()).any(|x| !x.is_finite()) {
        return Err(DynamicsError::NonFiniteResult { what: "RK4 step" });
    }
    Ok((q, v, a_total, b_total))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::joint1dof::LessonJoint;

    #[test]
    fn rk4_is_exact_on_the_double_integrator() {
        // Constant torque: q(t) is a quadratic, integrated exactly by RK4 (up to rounding).
        let mut joint = LessonJoint::new(2.0).unwrap();
        let q = DVector::from_element(1, 0.1);
        let v = DVector::from_element(1, -0.3);
        let tau = DVector::from_element(1, 1.5);
        let ts = 0.02;
        let (q1, v1) = rk4_step(&mut joint, &q, &v, &tau, ts, 3).unwrap();
        let a = 1.5 / 2.0;
        assert!((q1[0] - (0.1 - 0.3 * ts + 0.5 * a * ts * ts)).abs() < 1e-16);
        assert!((v1[0] - (-0.3 + a * ts)).abs() < 1e-16);
    }

    #[test]
    fn friction_torque_is_viscous_plus_smooth_coulomb() {
        let f = JointFriction {
            damping: 2.0,
            coulomb: 0.5,
        };
        assert_eq!(f.torque(0.0), 0.0);
        // Far above v_s the Coulomb part is −f_c sign(v).
        assert!((f.torque(1.0) - (-2.0 - 0.5)).abs() < 1e-15);
        assert!((f.torque(-1.0) - (2.0 + 0.5)).abs() < 1e-15);
        let vs = COULOMB_VELOCITY_SCALE;
        assert!((f.torque(vs) - (-2.0 * vs - 0.5 * 1f64.tanh())).abs() < 1e-15);
        assert!(JointFriction::NONE.is_none() && !f.is_none());
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            let f = JointFriction {
                damping: bad,
                coulomb: 0.0,
            };
            assert!(matches!(
                f.check(),
                Err(DynamicsError::InvalidParameter {
                    what: "damping",
                    ..
                })
            ));
        }
    }

    #[test]
    fn joint_values_are_one_for_every_joint_or_one_per_joint() {
        let every: JointValues = "0.5".parse().unwrap();
        let each: JointValues = " 0.1, 0.2 ".parse().unwrap();
        assert_eq!(every, JointValues::Every(0.5));
        assert_eq!(each, JointValues::Each(vec![0.1, 0.2]));
        assert_eq!(every.values(3).unwrap(), vec![0.5; 3]);
        assert_eq!(each.values(2).unwrap(), vec![0.1, 0.2]);
        let wrong = each.values(3).unwrap_err();
        assert_eq!((wrong.expected, wrong.got), (3, 2));
        assert!(wrong
            .to_string()
            .contains("2 values for a robot with 3 joints"));
        assert!("0.1,x"
            .parse::<JointValues>()
            .unwrap_err()
            .contains("`x` is not a number"));
        assert_eq!(
            (every.to_string(), each.to_string()),
            ("0.5".into(), "0.1,0.2".into())
        );
        assert_eq!(
            every.plus(&each).unwrap(),
            JointValues::Each(vec![0.6, 0.7])
        );
        assert_eq!(every.plus(&every).unwrap(), JointValues::Every(1.0));
        assert!(each.plus(&JointValues::Each(vec![1.0; 3])).is_err());
        assert_eq!(
            JointValues::from_joints([0.3, 0.3]),
            JointValues::Every(0.3)
        );
        assert_eq!(JointValues::from_joints([]), JointValues::ZERO);
        assert_eq!(
            JointValues::from_joints([0.3, 0.0]),
            JointValues::Each(vec![0.3, 0.0])
        );
        assert!(JointValues::Each(vec![0.0, 0.0]).is_zero() && !each.is_zero());
        assert_eq!(
            JointValues::Each(vec![0.1, -2.0]).first_invalid(),
            Some(-2.0)
        );
        assert_eq!(JointValues::Each(vec![0.1, -2.0]).max_abs(), 2.0);
        assert!(JointValues::Every(f64::NAN).max_abs().is_nan());
        // A number or a list in a file, either way round.
        #[derive(serde::Serialize, serde::Deserialize, PartialEq, Debug)]
        struct File {
            damping: JointValues,
        }
        for values in [every, each] {
            let file = File { damping: values };
            let text = toml::to_string(&file).unwrap();
            assert_eq!(toml::from_str::<File>(&text).unwrap(), file, "{text}");
        }
    }

    #[test]
    fn friction_acts_joint_by_joint() {
        let (damping, coulomb) = (JointValues::Each(vec![2.0, 0.0]), JointValues::ZERO);
        let friction = joint_frictions(&damping, &coulomb, 2).unwrap();
        assert_eq!(friction[0].damping, 2.0);
        assert!(friction[1].is_none());
        assert!(joint_frictions(&JointValues::ZERO, &JointValues::ZERO, 2)
            .unwrap()
            .is_empty());
        assert!(joint_frictions(&damping, &coulomb, 3).is_err());
        // Damping on the first joint only: the second moves as without friction.
        let mut arm = crate::PlanarTwoLink::default();
        let q = DVector::from_vec(vec![0.2, -0.4]);
        let v = DVector::from_vec(vec![1.0, -0.5]);
        let tau = DVector::from_vec(vec![0.0, 0.0]);
        let free = arm.aba(&q, &v, &tau).unwrap();
        let mut out = DVector::zeros(2);
        let damped = aba_with_friction(&mut arm, &q, &v, &tau, &friction, &mut out).unwrap();
        assert_eq!(out, DVector::from_vec(vec![-2.0, 0.0]));
        let expected = arm
            .aba(&q, &v, &DVector::from_vec(vec![-2.0, 0.0]))
            .unwrap();
        assert_eq!(damped, expected);
        assert_ne!(damped, free);
        // One friction per joint, or none.
        let three = vec![JointFriction::NONE; 3];
        assert!(matches!(
            rk4_step_with_friction(&mut arm, &q, &v, &tau, &three, 0.01, 1),
            Err(DynamicsError::DimensionMismatch { got: 3, .. })
        ));
    }

    #[test]
    fn a_light_damped_joint_gets_the_substeps_rk4_needs() {
        // J = 1e-4 kg·m², b = 1 N·m·s/rad: the free decay rate b/J = 1e4 1/s.
        let mut joint = LessonJoint::new(1e-4).unwrap();
        let q = DVector::from_element(1, 0.0);
        let friction = [JointFriction {
            damping: 1.0,
            coulomb: 0.0,
        }];
        let ts = 5e-3;
        let n = damping_substeps(&mut joint, &q, &friction, ts).unwrap();
        // ⌈ts b / (J · 2)⌉ = 25.
        assert_eq!(n, 25);
        assert_eq!(damping_substeps(&mut joint, &q, &[], ts).unwrap(), 1);
        // 4 substeps (h λ = 12.5) blow up; 25 (h λ = 2) decay by at least |R(−2)| = 1/3 each.
        let v = DVector::from_element(1, 1.0);
        let tau = DVector::zeros(1);
        let (_, blown) =
            rk4_step_with_friction(&mut joint, &q, &v, &tau, &friction, ts, 4).unwrap();
        assert!(blown[0].abs() > 1e3, "{blown}");
        let (_, decayed) =
            rk4_step_with_friction(&mut joint, &q, &v, &tau, &friction, ts, n).unwrap();
        assert!(decayed[0].abs() < 1.0 / 3f64.powi(25) * 1.01, "{decayed}");
        // Past MAX_SUBSTEPS: refused with what to change.
        let stiff = [JointFriction {
            damping: 1e3,
            coulomb: 0.0,
        }];
        let message = damping_substeps(&mut joint, &q, &stiff, ts)
            .unwrap_err()
            .to_string();
        assert!(message.contains("damping"), "{message}");
    }

    #[test]
    fn no_friction_is_rk4_bit_for_bit() {
        let mut joint = LessonJoint::new(2.0).unwrap();
        let q = DVector::from_element(1, 0.1);
        let v = DVector::from_element(1, -0.3);
        let tau = DVector::from_element(1, 1.5);
        let a = rk4_step(&mut joint, &q, &v, &tau, 0.01, 4).unwrap();
        for none in [&[][..], &[JointFriction::NONE][..]] {
            let b = rk4_step_with_friction(&mut joint, &q, &v, &tau, none, 0.01, 4).unwrap();
            assert_eq!(a, b);
        }
    }

    #[test]
    fn rejects_bad_period_and_substeps() {
        let mut joint = LessonJoint::new(1.0).unwrap();
        let z = DVector::zeros(1);
        for ts in [0.0, -0.01, f64::NAN, f64::INFINITY] {
            match rk4_step(&mut joint, &z, &z, &z, ts, 1) {
                Err(DynamicsError::InvalidParameter {
                    what: "ts",
                    value,
                    requirement: "finite and > 0 (s)",
                }) => assert_eq!(value.to_bits(), ts.to_bits()),
                other => panic!("ts = {ts}: {other:?}"),
            }
        }
        assert!(matches!(
            rk4_step(&mut joint, &z, &z, &z, 0.01, 0),
            Err(DynamicsError::InvalidParameter {
                what: "substeps",
                value: 0.0,
                requirement: ">= 1",
            })
        ));
        // A wrong-sized state reaches the dynamics, which names it.
        assert!(matches!(
            rk4_step(&mut joint, &DVector::zeros(2), &z, &z, 0.01, 1),
            Err(DynamicsError::DimensionMismatch {
                what: "q",
                expected: 1,
                got: 2
            })
        ));
    }

    /// The RK4 step's derivatives against central differences of [`rk4_step`] on the
    /// planar arm (closed-form dynamics), and its end against [`rk4_step`]'s.
    #[test]
    fn rk4_derivatives_match_finite_differences() {
        let mut arm = crate::PlanarTwoLink::default();
        let q = DVector::from_vec(vec![0.4, -0.7]);
        let v = DVector::from_vec(vec![1.3, -0.6]);
        let tau = DVector::from_vec(vec![3.0, -1.0]);
        let (ts, substeps) = (0.01, 2);
        let (q1, v1, a, b) = rk4_step_linearized(&mut arm, &q, &v, &tau, ts, substeps).unwrap();
        let (q_ref, v_ref) = rk4_step(&mut arm, &q, &v, &tau, ts, substeps).unwrap();
        // The same stages in another order of operations: a few units of roundoff.
        assert!((&q1 - &q_ref).amax() < 1e-14 && (&v1 - &v_ref).amax() < 1e-14);
        let eps = 1e-6;
        let end = |arm: &mut crate::PlanarTwoLink,
                   q: &DVector<f64>,
                   v: &DVector<f64>,
                   t: &DVector<f64>| {
            let (q, v) = rk4_step(arm, q, v, t, ts, substeps).unwrap();
            DVector::from_iterator(4, q.iter().chain(v.iter()).copied())
        };
        for c in 0..6 {
            let (mut qp, mut vp, mut tp) = (q.clone(), v.clone(), tau.clone());
            let (mut qm, mut vm, mut tm) = (q.clone(), v.clone(), tau.clone());
            match c {
                0 | 1 => {
                    qp[c] += eps;
                    qm[c] -= eps;
                }
                2 | 3 => {
                    vp[c - 2] += eps;
                    vm[c - 2] -= eps;
                }
                _ => {
                    tp[c - 4] += eps;
                    tm[c - 4] -= eps;
                }
            }
            let fd = (end(&mut arm, &qp, &vp, &tp) - end(&mut arm, &qm, &vm, &tm)) / (2.0 * eps);
            let exact = if c < 4 {
                a.column(c).into_owned()
            } else {
                b.column(c - 4).into_owned()
            };
            // Central differences at 1e-6: truncation ~1e-12 · third derivatives, roundoff
            // ~1e-10; measured 3.2e-11 … 1.2e-10 relative.
            let error = (&fd - &exact).amax() / exact.amax().max(1.0);
            assert!(error < 1e-9, "column {c}: {error:e}");
        }
    }
}
