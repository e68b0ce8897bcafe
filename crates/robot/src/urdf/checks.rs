//! Physical plausibility of the parsed numbers: finiteness, then mass and inertia of every
//! link.
use nalgebra::{Matrix3, SymmetricEigen};

use super::joints::Moving;
use super::parse::Facts;
use super::tree::Tree;
use super::TRIANGLE_RTOL;
use crate::error::RobotError;

/// Finite-ness of the parsed numbers (the text pass already rejects NaN/inf; this covers a
/// `urdf_rs::Robot` built or edited in code). Limits may be infinite: urdf-rs uses inf for
/// omitted limits of URDF 1.2.
pub(super) fn check_finite(robot: &urdf_rs::Robot) -> Result<(), RobotError> {
    let non_finite = |element: String, attribute: &str, value: String| RobotError::NonFinite {
        element,
        attribute: attribute.to_string(),
        value,
        line: None,
    };
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    for link in &robot.links {
        let ctx = format!("link '{}' <inertial>", link.name);
        let i = &link.inertial;
        if !finite(&i.origin.xyz.0) {
            return Err(non_finite(
                format!("{ctx} <origin>"),
                "xyz",
                format!("{:?}", i.origin.xyz.0),
            ));
        }
        if !finite(&i.origin.rpy.0) {
            return Err(non_finite(
                format!("{ctx} <origin>"),
                "rpy",
                format!("{:?}", i.origin.rpy.0),
            ));
        }
        if !i.mass.value.is_finite() {
            return Err(non_finite(
                format!("{ctx} <mass>"),
                "value",
                i.mass.value.to_string(),
            ));
        }
        let m = &i.inertia;
        for (attr, v) in [
            ("ixx", m.ixx),
            ("ixy", m.ixy),
            ("ixz", m.ixz),
            ("iyy", m.iyy),
            ("iyz", m.iyz),
            ("izz", m.izz),
        ] {
            if !v.is_finite() {
                return Err(non_finite(format!("{ctx} <inertia>"), attr, v.to_string()));
            }
        }
    }
    for joint in &robot.joints {
        let ctx = format!("joint '{}'", joint.name);
        if !finite(&joint.origin.xyz.0) {
            return Err(non_finite(
                format!("{ctx} <origin>"),
                "xyz",
                format!("{:?}", joint.origin.xyz.0),
            ));
        }
        if !finite(&joint.origin.rpy.0) {
            return Err(non_finite(
                format!("{ctx} <origin>"),
                "rpy",
                format!("{:?}", joint.origin.rpy.0),
            ));
        }
        if !finite(&joint.axis.xyz.0) {
            return Err(non_finite(
                format!("{ctx} <axis>"),
                "xyz",
                format!("{:?}", joint.axis.xyz.0),
            ));
        }
        let l = &joint.limit;
        for (attr, v) in [
            ("lower", l.lower),
            ("upper", l.upper),
            ("velocity", l.velocity),
            ("effort", l.effort),
        ] {
            if v.is_nan() {
                return Err(non_finite(format!("{ctx} <limit>"), attr, v.to_string()));
            }
        }
    }
    Ok(())
}

/// Mass properties of every link, in file order. The child link of every joint that still
/// moves is strict: it needs an `<inertial>` (known only from the text: `facts`), positive
/// mass and a positive definite inertia ([`check_inertial`]).
pub(super) fn check_mass_properties(
    robot: &urdf_rs::Robot,
    tree: &Tree,
    moving: &[Moving],
    facts: Option<&Facts>,
) -> Result<(), RobotError> {
    let mut body_link = vec![false; robot.links.len()];
    for m in moving {
        if m.locked.is_none() {
            body_link[tree.ends[m.joint].1] = true;
        }
    }
    for (l, link) in robot.links.iter().enumerate() {
        let strict = body_link[l];
        if strict && facts.is_some_and(|f| !f.link_has_inertial.get(l).copied().unwrap_or(false)) {
            let joint = tree.parent_joints[l]
                .first()
                .map(|&j| robot.joints[j].name.clone())
                .unwrap_or_default();
            return Err(RobotError::MissingInertial {
                joint,
                link: link.name.clone(),
            });
        }
        check_inertial(&link.name, &link.inertial, strict)?;
    }
    Ok(())
}

/// Checks a link's mass and inertia. `moving`: the link is the child of a moving joint, so it
/// needs positive mass and a positive definite inertia; other links may be massless.
fn check_inertial(
    link: &str,
    inertial: &urdf_rs::Inertial,
    moving: bool,
) -> Result<(), RobotError> {
    let mass = inertial.mass.value;
    if mass < 0.0 || (moving && mass <= 0.0) {
        return Err(RobotError::NonPositiveMass {
            link: link.to_string(),
            mass,
        });
    }
    let not_pd = |principal| RobotError::InertiaNotPositiveDefinite {
        link: link.to_string(),
        principal,
    };
    let principal = principal_moments(&inertia_matrix(&inertial.inertia))
        .ok_or_else(|| not_pd([f64::NAN; 3]))?;
    let [i1, i2, i3] = principal;
    // Relative to the largest moment: eigenvalues carry rounding of that size.
    let noise = 1e-12 * i3.abs();
    let definite = if moving {
        i3 > 0.0 && i1 > noise
    } else {
        i1 >= -noise
    };
    if !definite {
        return Err(not_pd(principal));
    }
    if i1 + i2 < i3 - TRIANGLE_RTOL * (i1 + i2 + i3).abs() {
        return Err(RobotError::InertiaTriangleInequality {
            link: link.to_string(),
            principal,
        });
    }
    Ok(())
}

/// Principal moments, ascending. Scaled to unit size first so huge entries cannot overflow;
/// `None` if the eigen-solver does not converge.
fn principal_moments(m: &Matrix3<f64>) -> Option<[f64; 3]> {
    let scale = m.amax();
    if scale == 0.0 {
        return Some([0.0; 3]);
    }
    let eig = SymmetricEigen::try_new(m / scale, f64::EPSILON, 1000)?;
    let mut e = [
        eig.eigenvalues[0] * scale,
        eig.eigenvalues[1] * scale,
        eig.eigenvalues[2] * scale,
    ];
    e.sort_by(f64::total_cmp);
    Some(e)
}

/// The symmetric inertia tensor of a URDF `<inertia>`.
pub(super) fn inertia_matrix(i: &urdf_rs::Inertia) -> Matrix3<f64> {
    Matrix3::new(
        i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
    )
}

#[cfg(test)]
mod tests {
    use nalgebra::{Rotation3, Vector3};

    use super::*;

    #[test]
    fn principal_moments_of_rotated_tensor() {
        let r = Rotation3::from_euler_angles(0.3, -0.7, 1.1).into_inner();
        let d = Matrix3::from_diagonal(&Vector3::new(1.0, 2.0, 2.5));
        let e = principal_moments(&(r * d * r.transpose())).unwrap();
        for (got, want) in e.iter().zip([1.0, 2.0, 2.5]) {
            assert!((got - want).abs() < 1e-13, "{e:?}");
        }
    }

    #[test]
    fn triangle_boundary_is_accepted_and_beyond_rejected() {
        let inertial = |izz: f64| urdf_rs::Inertial {
            origin: Default::default(),
            mass: urdf_rs::Mass { value: 1.0 },
            inertia: urdf_rs::Inertia {
                ixx: 0.5,
                ixy: 0.0,
                ixz: 0.0,
                iyy: 0.5,
                iyz: 0.0,
                izz,
            },
        };
        // A thin disc sits exactly on I1 + I2 = I3.
        assert!(check_inertial("disc", &inertial(1.0), true).is_ok());
        assert!(matches!(
            check_inertial("bad", &inertial(1.01), true),
            Err(RobotError::InertiaTriangleInequality { .. })
        ));
    }
}
