//! The planar 2-link arm of `robots/planar_2link.urdf` in closed form: a native dynamics
//! backend and an independent reference for the Pinocchio bridge.
//!
//! Two revolute joints about `+y`, links along `+x`, gravity `−g ẑ` (positive `q` lowers the
//! link). With `c₂ = cos q₂`, `s₂ = sin q₂`, `c₁ = cos q₁`, `c₁₂ = cos(q₁ + q₂)`:
//!
//! ```text
//! M₁₁ = I₁ + I₂ + m₁ lc₁² + m₂ (l₁² + lc₂² + 2 l₁ lc₂ c₂)
//! M₁₂ = M₂₁ = I₂ + m₂ (lc₂² + l₁ lc₂ c₂),    M₂₂ = I₂ + m₂ lc₂²
//! h   = −m₂ l₁ lc₂ s₂,    C = [[h q̇₂, h (q̇₁ + q̇₂)], [−h q̇₁, 0]]
//! g₁  = −g ((m₁ lc₁ + m₂ l₁) c₁ + m₂ lc₂ c₁₂),    g₂ = −g m₂ lc₂ c₁₂
//! ```
//!
//! | symbol | value in the URDF | meaning |
//! |---|---|---|
//! | `l₁`, `l₂` | 1.0, 0.8 m | link lengths |
//! | `m₁`, `m₂` | 2.0, 1.5 kg | link masses |
//! | `lc₁`, `lc₂` | 0.5, 0.4 m | joint-to-COM distances |
//! | `I₁`, `I₂` | 0.15, 0.09 kg·m² | inertias about the COM, about `y` |
//! | `g` | 9.81 m/s² | gravity (Pinocchio's default) |
//! | `I_a` | 0 kg·m² | armature (rotor inertia) of each joint: `M + diag(I_a)` |
use crate::dynamics::{ContinuousLinearization, Dynamics};
use crate::error::DynamicsError;
use nalgebra::{DMatrix, DVector, Matrix2, Vector2};

/// Parameters of a planar 2-link arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanarTwoLink {
    pub l1: f64,
    pub m1: f64,
    pub m2: f64,
    pub lc1: f64,
    pub lc2: f64,
    pub i1: f64,
    pub i2: f64,
    pub gravity: f64,
    /// Armature (rotor inertia reflected to the joint, kg·m²) of each joint, added to the
    /// diagonal of `M(q)` as Pinocchio's `model.armature` is: `M + diag(I_a)`.
    pub armature: [f64; 2],
}

impl Default for PlanarTwoLink {
    /// The arm of `robots/planar_2link.urdf`.
    fn default() -> Self {
        Self {
            l1: 1.0,
            m1: 2.0,
            m2: 1.5,
            lc1: 0.5,
            lc2: 0.4,
            i1: 0.15,
            i2: 0.09,
            gravity: 9.81,
            armature: [0.0; 2],
        }
    }
}

fn check2(what: &'static str, x: &DVector<f64>) -> Result<Vector2<f64>, DynamicsError> {
    if x.len() != 2 {
        return Err(DynamicsError::DimensionMismatch {
            what,
            expected: 2,
            got: x.len(),
        });
    }
    if let Some(index) = x.iter().position(|v| !v.is_finite()) {
        return Err(DynamicsError::NonFinite { what, index });
    }
    Ok(Vector2::new(x[0], x[1]))
}

impl PlanarTwoLink {
    fn m(&self, q: &Vector2<f64>) -> Matrix2<f64> {
        let c2 = q[1].cos();
        let k = self.m2 * self.l1 * self.lc2;
        let m22 = self.i2 + self.m2 * self.lc2 * self.lc2;
        let m11 = self.i1
            + self.m1 * self.lc1 * self.lc1
            + self.m2 * self.l1 * self.l1
            + m22
            + 2.0 * k * c2;
        let m12 = m22 + k * c2;
        Matrix2::new(m11 + self.armature[0], m12, m12, m22 + self.armature[1])
    }

    fn h(&self, q: &Vector2<f64>) -> f64 {
        -self.m2 * self.l1 * self.lc2 * q[1].sin()
    }

    fn c(&self, q: &Vector2<f64>, v: &Vector2<f64>) -> Matrix2<f64> {
        let h = self.h(q);
        Matrix2::new(h * v[1], h * (v[0] + v[1]), -h * v[0], 0.0)
    }

    fn g(&self, q: &Vector2<f64>) -> Vector2<f64> {
        let c1 = q[0].cos();
        let c12 = (q[0] + q[1]).cos();
        let g2 = -self.gravity * self.m2 * self.lc2 * c12;
        Vector2::new(
            -self.gravity * (self.m1 * self.lc1 + self.m2 * self.l1) * c1 + g2,
            g2,
        )
    }

    fn accel(
        &self,
        q: &Vector2<f64>,
        v: &Vector2<f64>,
        tau: &Vector2<f64>,
    ) -> Result<(Vector2<f64>, Matrix2<f64>), DynamicsError> {
        let m_inv = self
            .m(q)
            .try_inverse()
            .ok_or(DynamicsError::NonFiniteResult { what: "M(q)⁻¹" })?;
        let a = m_inv * (tau - self.c(q, v) * v - self.g(q));
        // The parameters are public fields: NaN or huge ones end here.
        if !(a.iter().chain(m_inv.iter()).all(|x| x.is_finite())) {
            return Err(DynamicsError::NonFiniteResult {
                what: "planar 2-link forward dynamics",
            });
        }
        Ok((a, m_inv))
    }
}

impl Dynamics for PlanarTwoLink {
    fn duplicate(&self) -> Result<Option<Box<dyn Dynamics + Send>>, DynamicsError> {
        Ok(Some(Box::new(*self)))
    }
    fn nq(&self) -> usize {
        2
    }
    fn nv(&self) -> usize {
        2
    }
    fn integrate(
        &self,
        q: &DVector<f64>,
        dq: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError> {
        check2("q", q)?;
        check2("dq", dq)?;
        Ok(q + dq)
    }
    fn integrate_into(
        &self,
        q: &DVector<f64>,
        dq: &DVector<f64>,
        out: &mut DVector<f64>,
    ) -> Result<(), DynamicsError> {
        let q1 = check2("q", q)? + check2("dq", dq)?;
        check2("integrate output", out)?;
        out.copy_from_slice(q1.as_slice());
        Ok(())
    }
    fn difference(
        &self,
        q0: &DVector<f64>,
        q1: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError> {
        check2("q0", q0)?;
        check2("q1", q1)?;
        Ok(q1 - q0)
    }
    fn difference_into(
        &self,
        q0: &DVector<f64>,
        q1: &DVector<f64>,
        out: &mut DVector<f64>,
    ) -> Result<(), DynamicsError> {
        let dq = check2("q1", q1)? - check2("q0", q0)?;
        check2("difference output", out)?;
        out.copy_from_slice(dq.as_slice());
        Ok(())
    }
    fn neutral(&self) -> DVector<f64> {
        DVector::zeros(2)
    }
    fn aba(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError> {
        let (a, _) = self.accel(&check2("q", q)?, &check2("v", v)?, &check2("tau", tau)?)?;
        Ok(DVector::from_column_slice(a.as_slice()))
    }
    fn rnea(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        a: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError> {
        let (q, v, a) = (check2("q", q)?, check2("v", v)?, check2("a", a)?);
        let tau = self.m(&q) * a + self.c(&q, &v) * v + self.g(&q);
        if !tau.iter().all(|x| x.is_finite()) {
            return Err(DynamicsError::NonFiniteResult {
                what: "planar 2-link inverse dynamics",
            });
        }
        Ok(DVector::from_column_slice(tau.as_slice()))
    }
    fn mass_matrix(&mut self, q: &DVector<f64>) -> Result<DMatrix<f64>, DynamicsError> {
        let m = self.m(&check2("q", q)?);
        Ok(DMatrix::from_column_slice(2, 2, m.as_slice()))
    }
    fn coriolis(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
    ) -> Result<DMatrix<f64>, DynamicsError> {
        let c = self.c(&check2("q", q)?, &check2("v", v)?);
        Ok(DMatrix::from_column_slice(2, 2, c.as_slice()))
    }
    fn gravity(&mut self, q: &DVector<f64>) -> Result<DVector<f64>, DynamicsError> {
        let g = self.g(&check2("q", q)?);
        Ok(DVector::from_column_slice(g.as_slice()))
    }
    /// Analytic derivatives of `q̈ = M⁻¹(τ − C q̇ − g)`:
    /// `∂q̈/∂q = −M⁻¹(∂M/∂q q̈ + ∂(C q̇)/∂q + ∂g/∂q)`, `∂q̈/∂q̇ = −M⁻¹ ∂(C q̇)/∂q̇`.
    fn linearize(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
    ) -> Result<ContinuousLinearization, DynamicsError> {
        let mut out = ContinuousLinearization::zeros(2);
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
        let (q, v, tau) = (check2("q", q)?, check2("v", v)?, check2("tau", tau)?);
        let (a, m_inv) = self.accel(&q, &v, &tau)?;
        let k = self.m2 * self.l1 * self.lc2;
        let (s2, c2) = q[1].sin_cos();
        let h = self.h(&q);
        let dh = -k * c2; // ∂h/∂q₂
                          // ∂M/∂q₂ · q̈ (M depends on q₂ only)
        let dm_a = Vector2::new(-2.0 * k * s2 * a[0] - k * s2 * a[1], -k * s2 * a[0]);
        // C q̇ = [h (2 q̇₁ q̇₂ + q̇₂²); −h q̇₁²]
        let dn_dq2 = Vector2::new(dh * (2.0 * v[0] * v[1] + v[1] * v[1]), -dh * v[0] * v[0]);
        let dn_dv = Matrix2::new(
            2.0 * h * v[1],
            2.0 * h * (v[0] + v[1]),
            -2.0 * h * v[0],
            0.0,
        );
        let s1 = q[0].sin();
        let s12 = (q[0] + q[1]).sin();
        let g = self.gravity;
        let dg = Matrix2::new(
            g * ((self.m1 * self.lc1 + self.m2 * self.l1) * s1 + self.m2 * self.lc2 * s12),
            g * self.m2 * self.lc2 * s12,
            g * self.m2 * self.lc2 * s12,
            g * self.m2 * self.lc2 * s12,
        );
        let mut d_q = dg;
        d_q[(0, 1)] += dm_a[0] + dn_dq2[0];
        d_q[(1, 1)] += dm_a[1] + dn_dq2[1];
        let da_dq = -m_inv * d_q;
        let da_dv = -m_inv * dn_dv;
        if !out.fits(2) {
            *out = ContinuousLinearization::zeros(2);
        }
        out.ac.fill(0.0);
        out.bc.fill(0.0);
        out.ac[(0, 2)] = 1.0;
        out.ac[(1, 3)] = 1.0;
        for i in 0..2 {
            for j in 0..2 {
                out.ac[(2 + i, j)] = da_dq[(i, j)];
                out.ac[(2 + i, 2 + j)] = da_dv[(i, j)];
                out.bc[(2 + i, j)] = m_inv[(i, j)];
            }
        }
        out.f.copy_from_slice(&[v[0], v[1], a[0], a[1]]);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn armature_adds_to_the_diagonal_of_m_only() {
        let mut plain = PlanarTwoLink::default();
        let mut heavy = PlanarTwoLink {
            armature: [0.3, 0.05],
            ..plain
        };
        let q = DVector::from_vec(vec![0.2, -0.9]);
        let v = DVector::from_vec(vec![0.5, 1.5]);
        let mut m = plain.mass_matrix(&q).unwrap();
        m[(0, 0)] += 0.3;
        m[(1, 1)] += 0.05;
        assert_eq!(heavy.mass_matrix(&q).unwrap(), m);
        // Bias forces (Coriolis, gravity) do not depend on it.
        let z = DVector::zeros(2);
        assert_eq!(
            heavy.rnea(&q, &v, &z).unwrap(),
            plain.rnea(&q, &v, &z).unwrap()
        );
    }

    #[test]
    fn linearization_matches_finite_differences() {
        let mut arm = PlanarTwoLink::default();
        let q = DVector::from_vec(vec![0.3, -0.7]);
        let v = DVector::from_vec(vec![1.1, -0.4]);
        let tau = DVector::from_vec(vec![5.0, -2.0]);
        let lin = arm.linearize(&q, &v, &tau).unwrap();
        let h = 1e-6;
        for j in 0..4 {
            let mut xp = [q[0], q[1], v[0], v[1]];
            let mut xm = xp;
            xp[j] += h;
            xm[j] -= h;
            let ap = arm
                .aba(
                    &DVector::from_row_slice(&xp[..2]),
                    &DVector::from_row_slice(&xp[2..]),
                    &tau,
                )
                .unwrap();
            let am = arm
                .aba(
                    &DVector::from_row_slice(&xm[..2]),
                    &DVector::from_row_slice(&xm[2..]),
                    &tau,
                )
                .unwrap();
            for i in 0..2 {
                let fd = (ap[i] - am[i]) / (2.0 * h);
                // Central differences: O(h²) ≈ 1e-12 truncation plus O(eps/h) ≈ 1e-10 rounding.
                assert!(
                    (lin.ac[(2 + i, j)] - fd).abs() < 1e-7 * (1.0 + fd.abs()),
                    "Ac[{}, {j}]",
                    2 + i
                );
            }
        }
        for j in 0..2 {
            let mut tp = tau.clone();
            tp[j] += h;
            let mut tm = tau.clone();
            tm[j] -= h;
            let fd = (arm.aba(&q, &v, &tp).unwrap() - arm.aba(&q, &v, &tm).unwrap()) / (2.0 * h);
            for i in 0..2 {
                assert!((lin.bc[(2 + i, j)] - fd[i]).abs() < 1e-7);
            }
        }
    }

    #[test]
    fn energy_identity_holds() {
        // Ṁ − 2C skew-symmetric: vᵀ(Ṁ − 2C)v = 0 with Ṁ = ∂M/∂q₂ q̇₂.
        let mut arm = PlanarTwoLink::default();
        let q = DVector::from_vec(vec![0.2, 1.3]);
        let v = DVector::from_vec(vec![-0.8, 0.5]);
        let h = 1e-6;
        let mp = arm.mass_matrix(&(&q + &v * h)).unwrap();
        let mm = arm.mass_matrix(&(&q - &v * h)).unwrap();
        let m_dot = (mp - mm) / (2.0 * h);
        let s = m_dot - arm.coriolis(&q, &v).unwrap() * 2.0;
        assert!((&s + s.transpose()).amax() < 1e-8);
    }
}
