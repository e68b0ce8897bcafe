//! The lesson's 1-DOF joint: a rigid body of inertia `I` about a fixed axis, driven by a
//! torque, with no gravity or friction about that axis.
//!
//! `I q̈ = τ`, so with `x = [q; q̇]`, `u = τ`:
//!
//! ```text
//! ẋ = Ac x + Bc u,   Ac = [[0, 1], [0, 0]],   Bc = [[0], [1/I]]
//! ```
//!
//! and the zero-order hold over `Ts` is exactly the lesson's (§2)
//! `A = [[1, Ts], [0, 1]]`, `B = [Ts²/(2I); Ts/I]`.
use crate::dynamics::{ContinuousLinearization, Dynamics};
use crate::error::DynamicsError;
use nalgebra::{DMatrix, DVector};
use recede_zoh::{Stage, ZohError};

/// The lesson's 1-DOF joint (double integrator) with inertia `I`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LessonJoint {
    inertia: f64,
}

impl LessonJoint {
    /// A joint of inertia `inertia` (kg·m²); it must be finite and positive.
    pub fn new(inertia: f64) -> Result<Self, DynamicsError> {
        if !(inertia.is_finite() && inertia > 0.0) {
            return Err(DynamicsError::InvalidParameter {
                what: "inertia",
                value: inertia,
                requirement: "finite and > 0 (kg·m²)",
            });
        }
        Ok(Self { inertia })
    }

    /// The joint inertia `I`.
    pub fn inertia(&self) -> f64 {
        self.inertia
    }

    /// Continuous model `(Ac, Bc)`.
    pub fn continuous(&self) -> (DMatrix<f64>, DMatrix<f64>) {
        let ac = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let bc = DMatrix::from_row_slice(2, 1, &[0.0, 1.0 / self.inertia]);
        (ac, bc)
    }

    /// Discrete model `(A, B)` (`d = 0`) by zero-order hold over `ts` (matrix exponential).
    pub fn discretize(&self, ts: f64) -> Result<Stage, ZohError> {
        let (ac, bc) = self.continuous();
        recede_zoh::discretize(&ac, &bc, ts)
    }

    /// The lesson's closed-form `A = [[1, Ts], [0, 1]]`, `B = [Ts²/(2I); Ts/I]`.
    pub fn lesson_matrices(&self, ts: f64) -> (DMatrix<f64>, DMatrix<f64>) {
        let a = DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.5 * ts * ts / self.inertia, ts / self.inertia]);
        (a, b)
    }

    fn check(what: &'static str, x: &DVector<f64>) -> Result<(), DynamicsError> {
        if x.len() != 1 {
            return Err(DynamicsError::DimensionMismatch {
                what,
                expected: 1,
                got: x.len(),
            });
        }
        if !x[0].is_finite() {
            return Err(DynamicsError::NonFinite { what, index: 0 });
        }
        Ok(())
    }
}

impl Dynamics for LessonJoint {
    fn duplicate(&self) -> Result<Option<Box<dyn Dynamics + Send>>, DynamicsError> {
        Ok(Some(Box::new(*self)))
    }
    fn nq(&self) -> usize {
        1
    }
    fn nv(&self) -> usize {
        1
    }
    fn integrate(
        &self,
        q: &DVector<f64>,
        dq: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError> {
        Self::check("q", q)?;
        Self::check("dq", dq)?;
        Ok(q + dq)
    }
    fn difference(
        &self,
        q0: &DVector<f64>,
        q1: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError> {
        Self::check("q0", q0)?;
        Self::check("q1", q1)?;
        Ok(q1 - q0)
    }
    fn integrate_into(
        &self,
        q: &DVector<f64>,
        dq: &DVector<f64>,
        out: &mut DVector<f64>,
    ) -> Result<(), DynamicsError> {
        Self::check("q", q)?;
        Self::check("dq", dq)?;
        if out.len() != 1 {
            return Err(DynamicsError::DimensionMismatch {
                what: "integrate output",
                expected: 1,
                got: out.len(),
            });
        }
        out[0] = q[0] + dq[0];
        Ok(())
    }
    fn difference_into(
        &self,
        q0: &DVector<f64>,
        q1: &DVector<f64>,
        out: &mut DVector<f64>,
    ) -> Result<(), DynamicsError> {
        Self::check("q0", q0)?;
        Self::check("q1", q1)?;
        if out.len() != 1 {
            return Err(DynamicsError::DimensionMismatch {
                what: "difference output",
                expected: 1,
                got: out.len(),
            });
        }
        out[0] = q1[0] - q0[0];
        Ok(())
    }
    fn neutral(&self) -> DVector<f64> {
        DVector::zeros(1)
    }
    fn aba(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError> {
        Self::check("q", q)?;
        Self::check("v", v)?;
        Self::check("tau", tau)?;
        Ok(tau / self.inertia)
    }
    fn rnea(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        a: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError> {
        Self::check("q", q)?;
        Self::check("v", v)?;
        Self::check("a", a)?;
        Ok(a * self.inertia)
    }
    fn mass_matrix(&mut self, q: &DVector<f64>) -> Result<DMatrix<f64>, DynamicsError> {
        Self::check("q", q)?;
        Ok(DMatrix::from_element(1, 1, self.inertia))
    }
    fn coriolis(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
    ) -> Result<DMatrix<f64>, DynamicsError> {
        Self::check("q", q)?;
        Self::check("v", v)?;
        Ok(DMatrix::zeros(1, 1))
    }
    fn gravity(&mut self, q: &DVector<f64>) -> Result<DVector<f64>, DynamicsError> {
        Self::check("q", q)?;
        Ok(DVector::zeros(1))
    }
    fn linearize(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
    ) -> Result<ContinuousLinearization, DynamicsError> {
        let mut out = ContinuousLinearization::zeros(1);
        self.linearize_into(q, v, tau, &mut out)?;
        Ok(out)
    }
    fn linearize_into(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
        out: &mut ContinuousLinearization,
    ) -> Result<(), DynamicsError> {
        Self::check("q", q)?;
        Self::check("v", v)?;
        Self::check("tau", tau)?;
        if !out.fits(1) {
            *out = ContinuousLinearization::zeros(1);
        }
        // Ac = [[0, 1], [0, 0]], Bc = [0; 1/I], f = [v; τ/I].
        out.ac.copy_from_slice(&[0.0, 0.0, 1.0, 0.0]);
        out.bc.copy_from_slice(&[0.0, 1.0 / self.inertia]);
        out.f.copy_from_slice(&[v[0], tau[0] / self.inertia]);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance in units in the last place between two finite doubles of the same sign.
    fn ulps(a: f64, b: f64) -> u64 {
        a.to_bits().abs_diff(b.to_bits())
    }

    /// The lesson's §2 matrices, `A = [[1, Ts], [0, 1]]`, `B = [Ts²/(2I); Ts/I]`, written out
    /// as decimals for three `(Ts, I)`: the ZOH and `lesson_matrices` both give them.
    #[test]
    fn zoh_gives_the_lessons_literal_matrices() {
        // (Ts, I, Ts²/(2I), Ts/I)
        for (ts, inertia, b0, b1) in [
            (0.02, 1.0, 0.0002, 0.02),
            (0.005, 2.5, 0.000005, 0.002),
            (0.001, 0.1, 0.000005, 0.01),
        ] {
            let joint = LessonJoint::new(inertia).unwrap();
            let zoh = joint.discretize(ts).unwrap();
            // Ac is nilpotent: A = I + Ac·Ts with no rounding.
            assert_eq!(
                zoh.a,
                DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0]),
                "A at ts={ts}, I={inertia}"
            );
            // B: the decimal literal and the computed value differ by the rounding of a
            // couple of operations, at most 2 ulps (measured 0–1).
            for (got, want) in [(zoh.b[0], b0), (zoh.b[1], b1)] {
                assert!(
                    ulps(got, want) <= 2,
                    "B at ts={ts}, I={inertia}: {got} vs {want}"
                );
            }
            let (a, b) = joint.lesson_matrices(ts);
            assert_eq!(a, zoh.a);
            for (got, want) in [(b[0], b0), (b[1], b1)] {
                assert!(
                    ulps(got, want) <= 2,
                    "lesson B at ts={ts}, I={inertia}: {got} vs {want}"
                );
            }
        }
    }

    #[test]
    fn rejects_non_positive_inertia() {
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            match LessonJoint::new(bad) {
                Err(DynamicsError::InvalidParameter {
                    what: "inertia",
                    value,
                    requirement: "finite and > 0 (kg·m²)",
                }) => assert_eq!(value.to_bits(), bad.to_bits()),
                other => panic!("inertia {bad}: {other:?}"),
            }
        }
    }

    /// `I q̈ = τ` with `I = 1.7`: RNEA is `τ = I·a`, ABA `a = τ/I`, `M = [I]`, no Coriolis or
    /// gravity, and the linearization is the double integrator with `Bc = [0; 1/I]`, checked
    /// against values worked out by hand.
    #[test]
    fn dynamics_are_tau_equals_inertia_times_acceleration() {
        let mut joint = LessonJoint::new(1.7).unwrap();
        let q = DVector::from_element(1, 0.3);
        let v = DVector::from_element(1, -0.2);
        // 1.7 · 4 = 6.8 and 1.7 · (−0.5) = −0.85, to the rounding of one product.
        for (a, tau) in [(4.0, 6.8), (-0.5, -0.85), (0.0, 0.0)] {
            let got = joint.rnea(&q, &v, &DVector::from_element(1, a)).unwrap()[0];
            assert!(
                (got - tau).abs() <= f64::EPSILON * tau.abs(),
                "RNEA({a}) = {got}"
            );
            let acc = joint.aba(&q, &v, &DVector::from_element(1, tau)).unwrap()[0];
            assert!(
                (acc - a).abs() <= f64::EPSILON * a.abs(),
                "ABA({tau}) = {acc}"
            );
        }
        assert_eq!(
            joint.mass_matrix(&q).unwrap(),
            DMatrix::from_element(1, 1, 1.7)
        );
        assert_eq!(joint.coriolis(&q, &v).unwrap(), DMatrix::zeros(1, 1));
        assert_eq!(joint.gravity(&q).unwrap(), DVector::zeros(1));
        let lin = joint
            .linearize(&q, &v, &DVector::from_element(1, 6.8))
            .unwrap();
        assert_eq!(lin.ac, DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]));
        assert_eq!(lin.bc, DMatrix::from_row_slice(2, 1, &[0.0, 1.0 / 1.7]));
        // f = [v; τ/I] = [−0.2; 4].
        assert_eq!(lin.f[0], -0.2);
        assert!((lin.f[1] - 4.0).abs() <= 4.0 * f64::EPSILON, "{}", lin.f[1]);
    }

    #[test]
    fn bad_arguments_are_named() {
        let mut joint = LessonJoint::new(1.7).unwrap();
        let q = DVector::from_element(1, 0.3);
        let tau = DVector::from_element(1, 1.0);
        assert!(matches!(
            joint.aba(&q, &DVector::zeros(2), &tau),
            Err(DynamicsError::DimensionMismatch {
                what: "v",
                expected: 1,
                got: 2
            })
        ));
        assert!(matches!(
            joint.aba(&DVector::from_element(1, f64::NAN), &q, &tau),
            Err(DynamicsError::NonFinite {
                what: "q",
                index: 0
            })
        ));
    }
}
