//! A Pinocchio model built from a URDF: loading, the joint layout and the native Lie-group
//! operations. Its Python calls are in `calls.rs`, the numerics on their results in
//! `numerics.rs`, the [`recede_robot::Dynamics`] impl in `dynamics.rs`.
use crate::calls::point_inputs;
use crate::convert::{check_len, read_array, vector_in};
use crate::env::{bridge, python_error, Bridge};
use crate::error::PinocchioError;
use crate::numerics::InertiaWork;
use numpy::PyArray1;
use pyo3::prelude::*;
use recede_robot::{JointKind, RobotModel};
use std::path::{Path, PathBuf};

/// Where one joint's coordinates live in `q` and in the tangent space.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JointLayout {
    /// Joint name, as in the URDF.
    pub name: String,
    /// Revolute, prismatic or continuous.
    pub kind: JointKind,
    /// Pinocchio's joint type, e.g. `JointModelRZ`, `JointModelRUBZ`.
    pub pinocchio_type: String,
    /// First index in `q`.
    pub idx_q: usize,
    /// Entries in `q` (2 for continuous joints: `cos θ, sin θ`).
    pub nq: usize,
    /// First index in `v`, `τ` and tangent vectors.
    pub idx_v: usize,
    /// Entries in the tangent space (1).
    pub nv: usize,
}

/// The supported kind of a Pinocchio joint type, from its `shortname()`.
pub(crate) fn classify(pinocchio_type: &str, nq: usize, nv: usize) -> Option<JointKind> {
    let kind = match pinocchio_type {
        "JointModelRX" | "JointModelRY" | "JointModelRZ" | "JointModelRevoluteUnaligned" => {
            JointKind::Revolute
        }
        "JointModelPX" | "JointModelPY" | "JointModelPZ" | "JointModelPrismaticUnaligned" => {
            JointKind::Prismatic
        }
        "JointModelRUBX"
        | "JointModelRUBY"
        | "JointModelRUBZ"
        | "JointModelRevoluteUnboundedUnaligned" => JointKind::Continuous,
        _ => return None,
    };
    (nq == kind.nq() && nv == 1).then_some(kind)
}

/// `(name, shortname, idx_q, nq, idx_v, nv)` per joint, as `recede_pin._layout` returns it.
type RawLayout = Vec<(String, String, usize, usize, usize, usize)>;

/// A Pinocchio model and data, loaded from a URDF with some joints locked.
///
/// `integrate`, `difference` and `neutral` run natively in Rust; the dynamics are one
/// Python call per point or per batch. The model holds only `Py` handles, so it is
/// `Send + Sync`; methods that write Pinocchio's `data` take `&mut self`.
pub struct PinocchioModel {
    pub(crate) bridge: &'static Bridge,
    pub(crate) model: Py<PyAny>,
    pub(crate) data: Py<PyAny>,
    pub(crate) joints: Vec<JointLayout>,
    pub(crate) names: Vec<String>,
    pub(crate) nq: usize,
    pub(crate) nv: usize,
    pub(crate) urdf: PathBuf,
    pub(crate) locked: Vec<(String, f64)>,
    /// NumPy inputs `q` (nq), `v` and `τ` (nv) of the single-point linearization, written in
    /// place each call instead of three new arrays.
    pub(crate) point_in: [Py<PyArray1<f64>>; 3],
    /// Scratch of [`Self::linearize_at_acceleration_point_into`]: `M`, its Cholesky factor
    /// and `M⁻¹`.
    pub(crate) inertia_work: InertiaWork,
}

impl std::fmt::Debug for PinocchioModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PinocchioModel")
            .field("urdf", &self.urdf)
            .field("locked", &self.locked)
            .field("nq", &self.nq)
            .field("nv", &self.nv)
            .field("joints", &self.names)
            .finish_non_exhaustive()
    }
}

impl PinocchioModel {
    /// `pin.buildModelFromUrdf(path)`, then `pin.buildReducedModel` locking each
    /// `(joint, position)` (a continuous joint is locked at `(cos θ, sin θ)`).
    ///
    /// Errors: the environment errors of [`crate::python_environment`]; `Python` if
    /// Pinocchio cannot read the URDF; `UnknownJoint`, `DuplicateLock`, `NonFinite` for bad
    /// locks; `UnsupportedJoint` if a remaining joint is not revolute, prismatic or
    /// continuous.
    pub fn from_urdf(path: &Path, locked: &[(String, f64)]) -> Result<Self, PinocchioError> {
        let bridge = bridge()?;
        if let Some(index) = locked.iter().position(|(_, value)| !value.is_finite()) {
            return Err(PinocchioError::NonFinite {
                what: "locked joint positions",
                point: None,
                index,
            });
        }
        let ctx = format!("pinocchio.buildModelFromUrdf({})", path.display());
        Python::attach(|py| {
            let loaded = bridge
                .load_urdf
                .bind(py)
                .call1((path,))
                .map_err(|e| python_error(py, &ctx, &e))?;
            let (full, full_layout): (Bound<'_, PyAny>, RawLayout) =
                loaded.extract().map_err(|e| python_error(py, &ctx, &e))?;

            let neutral = bridge
                .neutral
                .bind(py)
                .call1((&full,))
                .map_err(|e| python_error(py, "pinocchio.neutral", &e))?;
            let full_nq = full_layout.iter().map(|j| j.2 + j.3).max().unwrap_or(0);
            let mut q_reference = read_array(&neutral, &[full_nq], "pinocchio.neutral")?;

            let mut lock_ids: Vec<usize> = Vec::with_capacity(locked.len());
            for (name, value) in locked {
                let Some(pos) = full_layout.iter().position(|j| &j.0 == name) else {
                    return Err(PinocchioError::UnknownJoint {
                        joint: name.clone(),
                        known: full_layout.iter().map(|j| j.0.clone()).collect(),
                    });
                };
                let id = pos + 1; // joint 0 is the universe
                if lock_ids.contains(&id) {
                    return Err(PinocchioError::DuplicateLock {
                        joint: name.clone(),
                    });
                }
                let (_, ref ty, idx_q, nq, _, nv) = full_layout[pos];
                let unsupported = || PinocchioError::UnsupportedJoint {
                    joint: name.clone(),
                    kind: ty.clone(),
                };
                match (
                    classify(ty, nq, nv).ok_or_else(unsupported)?,
                    q_reference.get_mut(idx_q..idx_q + nq),
                ) {
                    (JointKind::Continuous, Some([c, s])) => {
                        *c = value.cos();
                        *s = value.sin();
                    }
                    (JointKind::Revolute | JointKind::Prismatic, Some([x])) => *x = *value,
                    _ => return Err(unsupported()),
                }
                lock_ids.push(id);
            }

            let finished = bridge
                .finish_model
                .bind(py)
                .call1((&full, lock_ids, vector_in(py, &q_reference)))
                .map_err(|e| python_error(py, "pinocchio.buildReducedModel", &e))?;
            let (model, data, layout): (Bound<'_, PyAny>, Bound<'_, PyAny>, RawLayout) = finished
                .extract()
                .map_err(|e| python_error(py, "pinocchio.buildReducedModel", &e))?;
            let nq: usize = model
                .getattr("nq")
                .and_then(|x| x.extract())
                .map_err(|e| python_error(py, "model.nq", &e))?;
            let nv: usize = model
                .getattr("nv")
                .and_then(|x| x.extract())
                .map_err(|e| python_error(py, "model.nv", &e))?;

            let joints = build_layout(layout, nq, nv)?;
            Ok(PinocchioModel {
                point_in: point_inputs(py, nq, nv),
                inertia_work: InertiaWork::new(nv),
                bridge,
                names: joints.iter().map(|j| j.name.clone()).collect(),
                model: model.unbind(),
                data: data.unbind(),
                joints,
                nq,
                nv,
                urdf: path.to_path_buf(),
                locked: locked.to_vec(),
            })
        })
    }

    /// Loads the URDF with `robot.locked` and checks that Pinocchio's joints are the
    /// URDF model's, in the same order and of the same kinds.
    pub fn from_robot_model(urdf: &Path, robot: &RobotModel) -> Result<Self, PinocchioError> {
        let model = Self::from_urdf(urdf, &robot.locked)?;
        model.check_robot_model(robot)?;
        Ok(model)
    }

    /// A copy for simulating model mismatch: every body's mass and rotational inertia scaled
    /// by `mass_scale` (centres of mass kept), plus a point mass of `payload` kg at the centre
    /// of mass of the last body. `(1, 0)` gives an identical, independent model.
    pub fn with_mismatch(&self, mass_scale: f64, payload: f64) -> Result<Self, PinocchioError> {
        if !(mass_scale.is_finite() && mass_scale > 0.0) {
            return Err(PinocchioError::InvalidParameter {
                what: "mass scale",
                value: mass_scale,
                requirement: "finite and > 0 (1 for the model as loaded)",
            });
        }
        if !(payload.is_finite() && payload >= 0.0) {
            return Err(PinocchioError::InvalidParameter {
                what: "payload",
                value: payload,
                requirement: "finite and >= 0 kg",
            });
        }
        self.modified(mass_scale, payload, vec![0.0; self.nv])
    }

    /// A copy for simulating unmodelled rotor inertia: `armature[j]` kg·m² added to joint
    /// `j`'s `model.armature` (one per moving joint), which Pinocchio's ABA and CRBA add to
    /// the diagonal of the joint-space inertia (`q̈ = (M + diag(armature))⁻¹ (τ − C v − g)`).
    /// Zeros give an identical, independent model.
    pub fn with_armature(&self, armature: &[f64]) -> Result<Self, PinocchioError> {
        if armature.len() != self.nv {
            return Err(PinocchioError::DimensionMismatch {
                what: "armature",
                point: None,
                expected: self.nv,
                got: armature.len(),
            });
        }
        if let Some(&value) = armature.iter().find(|a| !(a.is_finite() && **a >= 0.0)) {
            return Err(PinocchioError::InvalidParameter {
                what: "armature",
                value,
                requirement: "finite and >= 0 kg·m²",
            });
        }
        self.modified(1.0, 0.0, armature.to_vec())
    }

    /// The copy `recede_pin.with_mismatch` makes (arguments checked by the callers).
    fn modified(
        &self,
        mass_scale: f64,
        payload: f64,
        armature: Vec<f64>,
    ) -> Result<Self, PinocchioError> {
        Python::attach(|py| {
            let ctx = "recede_pin.with_mismatch";
            let out = self
                .bridge
                .with_mismatch
                .bind(py)
                .call1((self.model.bind(py), mass_scale, payload, armature))
                .map_err(|e| python_error(py, ctx, &e))?;
            let (model, data): (Bound<'_, PyAny>, Bound<'_, PyAny>) =
                out.extract().map_err(|e| python_error(py, ctx, &e))?;
            Ok(self.sibling(py, model.unbind(), data.unbind()))
        })
    }

    /// A model with `self`'s joints, URDF and locks around another `pin.Model` and
    /// `pin.Data`, with input arrays of its own.
    fn sibling(&self, py: Python<'_>, model: Py<PyAny>, data: Py<PyAny>) -> Self {
        PinocchioModel {
            point_in: point_inputs(py, self.nq, self.nv),
            inertia_work: InertiaWork::new(self.nv),
            bridge: self.bridge,
            model,
            data,
            joints: self.joints.clone(),
            names: self.names.clone(),
            nq: self.nq,
            nv: self.nv,
            urdf: self.urdf.clone(),
            locked: self.locked.clone(),
        }
    }

    /// An independent instance of the same model: the same `pin.Model` (the algorithms
    /// only read it) with a `pin.Data` and input arrays of its own, so the results are
    /// those of `self` bit for bit. Each Pinocchio call holds the GIL, so two threads with
    /// one instance each take turns inside Pinocchio.
    pub fn duplicate(&self) -> Result<Self, PinocchioError> {
        Python::attach(|py| {
            let data = self
                .model
                .bind(py)
                .call_method0("createData")
                .map_err(|e| python_error(py, "model.createData", &e))?;
            Ok(self.sibling(py, self.model.clone_ref(py), data.unbind()))
        })
    }

    /// Names of the moving joints, in Pinocchio's order (`model.names[1:]`).
    pub fn joint_names(&self) -> &[String] {
        &self.names
    }

    /// Per-joint layout of `q` and the tangent space.
    pub fn joints(&self) -> &[JointLayout] {
        &self.joints
    }

    /// The URDF this model was read from.
    pub fn urdf_path(&self) -> &Path {
        &self.urdf
    }

    /// The locked joints and their positions.
    pub fn locked(&self) -> &[(String, f64)] {
        &self.locked
    }

    /// Checks that `names` (e.g. `RobotModel::joint_names()` of the urdf-rs model) lists
    /// Pinocchio's joints in Pinocchio's order.
    pub fn check_joint_order(&self, names: &[&str]) -> Result<(), PinocchioError> {
        if names.len() != self.names.len() {
            return Err(PinocchioError::JointCountMismatch {
                urdf: names.len(),
                pinocchio: self.names.len(),
                urdf_names: names.iter().map(|s| s.to_string()).collect(),
                pinocchio_names: self.names.clone(),
            });
        }
        for (index, (urdf, pin)) in names.iter().zip(&self.names).enumerate() {
            if *urdf != pin.as_str() {
                return Err(PinocchioError::JointMismatch {
                    index,
                    urdf: urdf.to_string(),
                    pinocchio: pin.clone(),
                });
            }
        }
        Ok(())
    }

    /// [`check_joint_order`](Self::check_joint_order) for the names, then the joint kinds
    /// (revolute, continuous, prismatic) one by one.
    pub fn check_joints(&self, joints: &[(&str, JointKind)]) -> Result<(), PinocchioError> {
        let names: Vec<&str> = joints.iter().map(|j| j.0).collect();
        self.check_joint_order(&names)?;
        for ((name, kind), layout) in joints.iter().zip(&self.joints) {
            if *kind != layout.kind {
                return Err(PinocchioError::JointKindMismatch {
                    joint: name.to_string(),
                    urdf: *kind,
                    pinocchio: layout.kind,
                });
            }
        }
        Ok(())
    }

    /// [`check_joints`](Self::check_joints) against the urdf-rs model's moving joints.
    pub fn check_robot_model(&self, robot: &RobotModel) -> Result<(), PinocchioError> {
        let joints: Vec<(&str, JointKind)> = robot
            .joints
            .iter()
            .map(|j| (j.name.as_str(), j.kind))
            .collect();
        self.check_joints(&joints)
    }

    /// `out = q ⊕ dq` without allocating (see the crate docs for continuous joints).
    pub fn integrate_into(
        &self,
        q: &[f64],
        dq: &[f64],
        out: &mut [f64],
    ) -> Result<(), PinocchioError> {
        check_len("q", None, self.nq, q.len())?;
        check_len("dq", None, self.nv, dq.len())?;
        check_len("output q", None, self.nq, out.len())?;
        for j in &self.joints {
            let w = dq[j.idx_v];
            if j.kind == JointKind::Continuous {
                let (c, s) = (q[j.idx_q], q[j.idx_q + 1]);
                let (sw, cw) = w.sin_cos();
                let (c1, s1) = (c * cw - s * sw, s * cw + c * sw);
                // Stay on the unit circle (Pinocchio applies the first-order correction
                // (3 − ‖·‖²)/2, equal to rounding for unit inputs).
                let norm = c1.hypot(s1);
                let k = if norm > 0.0 { 1.0 / norm } else { 1.0 };
                out[j.idx_q] = c1 * k;
                out[j.idx_q + 1] = s1 * k;
            } else {
                out[j.idx_q] = q[j.idx_q] + w;
            }
        }
        Ok(())
    }

    /// `out = q1 ⊖ q0` without allocating.
    pub fn difference_into(
        &self,
        q0: &[f64],
        q1: &[f64],
        out: &mut [f64],
    ) -> Result<(), PinocchioError> {
        check_len("q0", None, self.nq, q0.len())?;
        check_len("q1", None, self.nq, q1.len())?;
        check_len("output dq", None, self.nv, out.len())?;
        for j in &self.joints {
            out[j.idx_v] = if j.kind == JointKind::Continuous {
                let (c0, s0) = (q0[j.idx_q], q0[j.idx_q + 1]);
                let (c1, s1) = (q1[j.idx_q], q1[j.idx_q + 1]);
                // Angle of R(θ0)ᵀ R(θ1), in (−π, π].
                (c0 * s1 - s0 * c1).atan2(c0 * c1 + s0 * s1)
            } else {
                q1[j.idx_q] - q0[j.idx_q]
            };
        }
        Ok(())
    }
}

/// Checks a raw layout from Python against `nq`, `nv` and classifies each joint.
fn build_layout(
    layout: RawLayout,
    nq: usize,
    nv: usize,
) -> Result<Vec<JointLayout>, PinocchioError> {
    let mut joints = Vec::with_capacity(layout.len());
    let (mut next_q, mut next_v) = (0, 0);
    for (name, ty, idx_q, jnq, idx_v, jnv) in layout {
        let Some(kind) = classify(&ty, jnq, jnv) else {
            return Err(PinocchioError::UnsupportedJoint {
                joint: name,
                kind: ty,
            });
        };
        // The native Lie-group operations index q and v with these: they must tile them.
        if idx_q != next_q || idx_v != next_v {
            return Err(PinocchioError::Python {
                context: "reading Pinocchio's joint layout".into(),
                message: format!("joint `{name}` at idx_q {idx_q}, idx_v {idx_v}: not contiguous"),
            });
        }
        next_q += jnq;
        next_v += jnv;
        joints.push(JointLayout {
            name,
            kind,
            pinocchio_type: ty,
            idx_q,
            nq: jnq,
            idx_v,
            nv: jnv,
        });
    }
    if next_q != nq || next_v != nv {
        return Err(PinocchioError::Python {
            context: "reading Pinocchio's joint layout".into(),
            message: format!("joints cover nq = {next_q}, nv = {next_v}; model has {nq}, {nv}"),
        });
    }
    Ok(joints)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_types_are_classified_by_pinocchio_name_and_size() {
        assert_eq!(classify("JointModelRZ", 1, 1), Some(JointKind::Revolute));
        assert_eq!(
            classify("JointModelRevoluteUnaligned", 1, 1),
            Some(JointKind::Revolute)
        );
        assert_eq!(
            classify("JointModelPrismaticUnaligned", 1, 1),
            Some(JointKind::Prismatic)
        );
        assert_eq!(
            classify("JointModelRUBZ", 2, 1),
            Some(JointKind::Continuous)
        );
        assert_eq!(classify("JointModelRUBZ", 1, 1), None);
        assert_eq!(classify("JointModelFreeFlyer", 7, 6), None);
        assert_eq!(classify("JointModelSpherical", 4, 3), None);
        assert_eq!(classify("JointModelMimic", 0, 0), None);
    }

    fn layout(rows: &[(&str, &str, usize, usize, usize, usize)]) -> RawLayout {
        rows.iter()
            .map(|r| (r.0.into(), r.1.into(), r.2, r.3, r.4, r.5))
            .collect()
    }

    #[test]
    fn layouts_must_tile_q_and_v() {
        let ok = layout(&[
            ("a", "JointModelRUBZ", 0, 2, 0, 1),
            ("b", "JointModelRY", 2, 1, 1, 1),
        ]);
        let joints = build_layout(ok.clone(), 3, 2).expect("valid layout");
        assert_eq!(joints[1].idx_q, 2);
        let layout_error =
            |result: Result<Vec<JointLayout>, PinocchioError>, want: &str| match result {
                Err(PinocchioError::Python { context, message }) => {
                    assert_eq!(context, "reading Pinocchio's joint layout");
                    assert_eq!(message, want);
                }
                other => panic!("expected a layout error, got {other:?}"),
            };
        layout_error(
            build_layout(ok, 4, 2),
            "joints cover nq = 3, nv = 2; model has 4, 2",
        );
        let gap = layout(&[("a", "JointModelRX", 1, 1, 0, 1)]);
        layout_error(
            build_layout(gap, 2, 1),
            "joint `a` at idx_q 1, idx_v 0: not contiguous",
        );
        let ff = layout(&[("root", "JointModelFreeFlyer", 0, 7, 0, 6)]);
        let err = build_layout(ff, 7, 6).expect_err("free flyer");
        assert!(
            matches!(
                &err,
                PinocchioError::UnsupportedJoint { joint, kind }
                    if joint == "root" && kind == "JointModelFreeFlyer"
            ),
            "{err:?}"
        );
    }
}
