//! When a closed loop has diverged: the plant's state is non-finite or far outside anything
//! the robot can reach, so that no later step can bring it back and the figures of the run
//! stop meaning anything.
//!
//! ```text
//! diverged  ⇔  some θ_i or v_i is not finite
//!           or  θ_i ∉ [lower_i − RANGE_MULTIPLE·(upper_i − lower_i), upper_i + RANGE_MULTIPLE·(upper_i − lower_i)]
//!           or  |v_i| > SPEED_MULTIPLE · velocity_i      (velocity_i = MAX_SPEED when the URDF gives none)
//! ```
//!
//! A joint without position limits (continuous) has no position bound. A run that merely
//! exceeds a limit is not diverged: it is reported as a [`crate::Violation`].
use nalgebra::DVector;
use recede_robot::display::Num;
use recede_robot::RobotModel;

/// The position bound is the joint's range widened by this many ranges on each side.
pub const RANGE_MULTIPLE: f64 = 1.0;
/// The speed bound is this many times the joint's velocity limit.
pub const SPEED_MULTIPLE: f64 = 10.0;
/// Speed bound (rad/s or m/s) of a joint whose URDF has no finite velocity limit.
pub const MAX_SPEED: f64 = 1e3;

/// The divergence bounds of each joint of a model (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct DivergenceBounds {
    names: Vec<String>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    speed: Vec<f64>,
}

/// The first joint found outside its divergence bound.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Divergence {
    pub joint: String,
    /// `position` or `velocity`.
    pub kind: &'static str,
    /// The value (rad, m, rad/s or m/s; NaN or ±inf when not finite).
    pub value: f64,
    /// The bound it crossed (the nearer end for a position).
    pub bound: f64,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.value.is_finite() {
            write!(
                f,
                "joint {} {} at {:.4} (bound {:.4})",
                self.joint,
                self.kind,
                Num(self.value),
                Num(self.bound)
            )
        } else {
            write!(f, "joint {} {} is {}", self.joint, self.kind, self.value)
        }
    }
}

impl DivergenceBounds {
    pub fn from_model(model: &RobotModel) -> Self {
        let mut bounds = Self {
            names: Vec::with_capacity(model.dof()),
            lower: Vec::with_capacity(model.dof()),
            upper: Vec::with_capacity(model.dof()),
            speed: Vec::with_capacity(model.dof()),
        };
        for joint in &model.joints {
            let (lo, hi) = (joint.limits.lower, joint.limits.upper);
            let width = RANGE_MULTIPLE * (hi - lo);
            let (lo, hi) = if width.is_finite() {
                (lo - width, hi + width)
            } else {
                (f64::NEG_INFINITY, f64::INFINITY)
            };
            let velocity = joint.limits.velocity;
            bounds.names.push(joint.name.clone());
            bounds.lower.push(lo);
            bounds.upper.push(hi);
            bounds
                .speed
                .push(if velocity.is_finite() && velocity > 0.0 {
                    SPEED_MULTIPLE * velocity
                } else {
                    MAX_SPEED
                });
        }
        bounds
    }

    /// The first joint of `theta` (joint coordinates) or `v` outside its bound, if any.
    /// Vectors shorter than the model are checked as far as they go.
    pub fn check(&self, theta: &DVector<f64>, v: &DVector<f64>) -> Option<Divergence> {
        let found = |i: usize, kind, value, bound| Divergence {
            joint: self.names[i].clone(),
            kind,
            value,
            bound,
        };
        for (i, &x) in theta.iter().enumerate().take(self.names.len()) {
            if !x.is_finite() {
                return Some(found(i, "position", x, f64::NAN));
            }
            if x < self.lower[i] {
                return Some(found(i, "position", x, self.lower[i]));
            }
            if x > self.upper[i] {
                return Some(found(i, "position", x, self.upper[i]));
            }
        }
        for (i, &x) in v.iter().enumerate().take(self.names.len()) {
            if x.is_nan() || x.abs() > self.speed[i] {
                return Some(found(i, "velocity", x, self.speed[i].copysign(x)));
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_joints() -> RobotModel {
        let registry = recede_robot::Registry::builtin().expect("the built-in registry");
        let urdf = registry
            .get("planar_2link")
            .and_then(|entry| entry.urdf_path(None))
            .expect("the project's planar arm");
        let mut model =
            RobotModel::from_urdf_file(&urdf, &Default::default()).expect("the planar arm loads");
        model.joints[0].limits.lower = -1.0;
        model.joints[0].limits.upper = 1.0;
        model.joints[0].limits.velocity = 2.0;
        model.joints[1].limits.lower = f64::NEG_INFINITY;
        model.joints[1].limits.upper = f64::INFINITY;
        model.joints[1].limits.velocity = f64::INFINITY;
        model
    }

    #[test]
    fn divergence_bounds_are_the_documented_multiples() {
        let bounds = DivergenceBounds::from_model(&two_joints());
        let v0 = DVector::zeros(2);
        let theta = |a: f64, b: f64| DVector::from_vec(vec![a, b]);
        // Range [-1, 1] widened by one range (2) on each side: [-3, 3].
        assert_eq!(bounds.check(&theta(2.999, 1e9), &v0), None);
        let d = bounds
            .check(&theta(3.001, 0.0), &v0)
            .expect("beyond the bound");
        assert_eq!((d.kind, d.bound), ("position", 3.0));
        assert_eq!(
            bounds.check(&theta(-3.001, 0.0), &v0).map(|d| d.bound),
            Some(-3.0)
        );
        // 10 × 2 rad/s; the second joint has no limit: MAX_SPEED.
        let v = |a: f64, b: f64| DVector::from_vec(vec![a, b]);
        assert_eq!(bounds.check(&theta(0.0, 0.0), &v(19.9, 999.0)), None);
        assert_eq!(
            bounds
                .check(&theta(0.0, 0.0), &v(-20.1, 0.0))
                .map(|d| d.bound),
            Some(-20.0)
        );
        assert_eq!(
            bounds
                .check(&theta(0.0, 0.0), &v(0.0, 1000.1))
                .map(|d| d.bound),
            Some(MAX_SPEED)
        );
    }

    #[test]
    fn non_finite_state_is_divergence() {
        let bounds = DivergenceBounds::from_model(&two_joints());
        let zero = DVector::zeros(2);
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let at = DVector::from_vec(vec![0.0, bad]);
            let d = bounds.check(&at, &zero).expect("non-finite position");
            assert_eq!(d.kind, "position");
            assert!(d.to_string().contains("is"), "{d}");
            let d = bounds.check(&zero, &at).expect("non-finite velocity");
            assert_eq!(d.kind, "velocity");
        }
    }
}
