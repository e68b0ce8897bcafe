//! A Pinocchio model built from a URDF, with its data, behind [`recede_robot::Dynamics`].
use crate::convert::{
    batch_in, check_batch, check_finite, check_len, check_result, read_array, symmetrize_upper,
    vector_in, with_array, with_square_array,
};
use crate::env::{bridge, python_error, Bridge};
use crate::error::PinocchioError;
use nalgebra::{DMatrix, DVector};
use numpy::prelude::*;
use numpy::PyArray1;
use pyo3::prelude::*;
use recede_robot::{ContinuousLinearization, Dynamics, DynamicsError, JointKind, RobotModel};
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
    bridge: &'static Bridge,
    model: Py<PyAny>,
    data: Py<PyAny>,
    joints: Vec<JointLayout>,
    names: Vec<String>,
    nq: usize,
    nv: usize,
    urdf: PathBuf,
    locked: Vec<(String, f64)>,
    /// NumPy inputs `q` (nq), `v` and `τ` (nv) of the single-point linearization, written in
    /// place each call instead of three new arrays.
    point_in: [Py<PyArray1<f64>>; 3],
    /// Scratch of [`Self::linearize_at_acceleration_point_into`]: the Cholesky factor of `M`
    /// and `L⁻¹` (`nv × nv` each).
    inertia_work: Vec<f64>,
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
                inertia_work: vec![0.0; 2 * nv * nv],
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
            return Err(PinocchioError::NonFinite {
                what: "mass scale (must be finite and > 0)",
                point: None,
                index: 0,
            });
        }
        if !(payload.is_finite() && payload >= 0.0) {
            return Err(PinocchioError::NonFinite {
                what: "payload (must be finite and >= 0 kg)",
                point: None,
                index: 0,
            });
        }
        Python::attach(|py| {
            let ctx = "recede_pin.with_mismatch";
            let out = self
                .bridge
                .with_mismatch
                .bind(py)
                .call1((self.model.bind(py), mass_scale, payload))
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
            inertia_work: vec![0.0; 2 * self.nv * self.nv],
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

    /// ABA derivatives at one point, as `(Ac, Bc, f)` (see the crate docs).
    pub fn linearize_point(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
    ) -> Result<ContinuousLinearization, PinocchioError> {
        let mut out = ContinuousLinearization::zeros(self.nv);
        self.linearize_point_into(q, v, tau, &mut out)?;
        Ok(out)
    }

    /// [`Self::linearize_point`] into `out`, which is resized only if its shapes are wrong:
    /// the inputs cross in NumPy arrays the model keeps, the results are read in place
    /// from Pinocchio's arrays. On error `out` is unspecified.
    pub fn linearize_point_into(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
        out: &mut ContinuousLinearization,
    ) -> Result<(), PinocchioError> {
        self.check_point(q, v, "tau", tau)?;
        let nv = self.nv;
        fit_linearization(out, nv);
        let b = self.bridge;
        Python::attach(|py| {
            let ctx = "pinocchio.computeABADerivatives";
            let [q_in, v_in, tau_in] = write_point_inputs(py, &self.point_in, [q, v, tau], ctx)?;
            // Pinocchio's binding itself (no Python frame in between); it returns views of
            // data.ddq_dq, data.ddq_dv and data.Minv, and leaves q̈ in data.ddq.
            let data = self.data.bind(py);
            let result = b
                .pin_aba_derivatives
                .bind(py)
                .call1((self.model.bind(py), data, q_in, v_in, tau_in))
                .map_err(|e| python_error(py, ctx, &e))?;
            let (dq, dv, minv): (Bound<'_, PyAny>, Bound<'_, PyAny>, Bound<'_, PyAny>) =
                result.extract().map_err(|e| python_error(py, ctx, &e))?;
            let ddq = data
                .getattr(pyo3::intern!(py, "ddq"))
                .map_err(|e| python_error(py, "data.ddq", &e))?;
            clear_linearization(out, nv);
            with_array(&dq, &[nv, nv], "data.ddq_dq", |x| {
                write_lower_block(&mut out.ac, nv, 0, x)
            })?;
            with_array(&dv, &[nv, nv], "data.ddq_dv", |x| {
                write_lower_block(&mut out.ac, nv, nv, x)
            })?;
            with_array(&minv, &[nv, nv], "data.Minv", |x| {
                write_lower_block(&mut out.bc, nv, 0, x)
            })?;
            symmetrize_minv(&mut out.bc, nv);
            with_array(&ddq, &[nv], "data.ddq", |x| {
                out.f.rows_mut(nv, nv).copy_from_slice(x)
            })?;
            out.f.rows_mut(0, nv).copy_from(v);
            let what = "computeABADerivatives";
            check_result(what, false, out.ac.as_slice(), 1)?;
            check_result(what, false, out.bc.as_slice(), 1)?;
            check_result(what, false, out.f.as_slice(), 1)
        })
    }

    /// [`Self::linearize_point_into`] at `τ = RNEA(q, v, a)`, from Pinocchio's
    /// inverse-dynamics derivatives at `(q, v, a)` (`computeRNEADerivatives`, no forward
    /// dynamics): with `M = ∂τ/∂a`,
    ///
    /// ```text
    /// ∂q̈/∂q = −M⁻¹ ∂τ/∂q,   ∂q̈/∂v = −M⁻¹ ∂τ/∂v,   Bc = [0; M⁻¹],   f = [v; a],
    /// ```
    ///
    /// the derivatives of `q̈ = M⁻¹(τ − h(q, v))` at fixed `τ`; `M⁻¹ = L⁻ᵀL⁻¹` from the
    /// Cholesky factor `M = LLᵀ`. The same model as the ABA derivatives to roundoff
    /// (`cond(M)·u`), in about three quarters of Pinocchio's time. On error `out` is
    /// unspecified; a mass matrix that is not positive definite is
    /// [`PinocchioError::NotPositiveDefinite`].
    pub fn linearize_at_acceleration_point_into(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        a: &DVector<f64>,
        out: &mut ContinuousLinearization,
    ) -> Result<(), PinocchioError> {
        self.check_point(q, v, "a", a)?;
        let nv = self.nv;
        fit_linearization(out, nv);
        let b = self.bridge;
        let work = &mut self.inertia_work;
        Python::attach(|py| {
            let ctx = "pinocchio.computeRNEADerivatives";
            let [q_in, v_in, a_in] = write_point_inputs(py, &self.point_in, [q, v, a], ctx)?;
            // Views of data.dtau_dq, data.dtau_dv and data.M.
            let result = b
                .pin_rnea_derivatives
                .bind(py)
                .call1((self.model.bind(py), self.data.bind(py), q_in, v_in, a_in))
                .map_err(|e| python_error(py, ctx, &e))?;
            let (dq, dv, m): (Bound<'_, PyAny>, Bound<'_, PyAny>, Bound<'_, PyAny>) =
                result.extract().map_err(|e| python_error(py, ctx, &e))?;
            clear_linearization(out, nv);
            let (l, l_inv) = work.split_at_mut(nv * nv);
            with_square_array(&m, nv, "data.M", |x, row_major| {
                inverse_inertia(x, row_major, nv, l, l_inv, &mut out.bc)
            })??;
            with_array(&dq, &[nv, nv], "data.dtau_dq", |x| {
                minus_minv_times(&out.bc, nv, x, &mut out.ac, 0)
            })?;
            with_array(&dv, &[nv, nv], "data.dtau_dv", |x| {
                minus_minv_times(&out.bc, nv, x, &mut out.ac, nv)
            })?;
            let (f_q, f_v) = out.f.as_mut_slice().split_at_mut(nv);
            f_q.copy_from_slice(v.as_slice());
            f_v.copy_from_slice(a.as_slice());
            let what = "computeRNEADerivatives";
            check_result(what, false, out.ac.as_slice(), 1)?;
            check_result(what, false, out.bc.as_slice(), 1)
        })
    }

    /// Linearizes at `n` points in one Python call. Column `k` of `q` (`nq × n`), `v`
    /// (`nv × n`) and `tau` (`nv × n`) is point `k`; this column-major layout is exactly the
    /// `(n, nq)` row-major NumPy array, so the inputs cross without reordering.
    pub fn linearize_batch_arrays(
        &mut self,
        q: &DMatrix<f64>,
        v: &DMatrix<f64>,
        tau: &DMatrix<f64>,
    ) -> Result<Vec<ContinuousLinearization>, PinocchioError> {
        let n = q.ncols();
        self.check_points(q, v, "tau", tau)?;
        let nv = self.nv;
        let b = self.bridge;
        Python::attach(|py| {
            let ctx = "pinocchio.computeABADerivatives (batch)";
            let out = b
                .linearize_batch
                .bind(py)
                .call1((
                    self.model.bind(py),
                    self.data.bind(py),
                    batch_in(py, q, "q")?,
                    batch_in(py, v, "v")?,
                    batch_in(py, tau, "tau")?,
                ))
                .map_err(|e| python_error(py, ctx, &e))?;
            let (dq, dv, minv, ddq): (
                Bound<'_, PyAny>,
                Bound<'_, PyAny>,
                Bound<'_, PyAny>,
                Bound<'_, PyAny>,
            ) = out.extract().map_err(|e| python_error(py, ctx, &e))?;
            let dq = read_array(&dq, &[n, nv, nv], "data.ddq_dq (batch)")?;
            let dv = read_array(&dv, &[n, nv, nv], "data.ddq_dv (batch)")?;
            let minv = read_array(&minv, &[n, nv, nv], "data.Minv (batch)")?;
            let ddq = read_array(&ddq, &[n, nv], "data.ddq (batch)")?;
            let nn = nv * nv;
            check_result("computeABADerivatives", true, &dq, nn)?;
            check_result("computeABADerivatives", true, &dv, nn)?;
            check_result("computeABADerivatives", true, &minv, nn)?;
            check_result("computeABADerivatives", true, &ddq, nv)?;
            Ok((0..n)
                .map(|k| {
                    let m = k * nn..(k + 1) * nn;
                    let vk = v.column(k);
                    assemble(
                        nv,
                        vk.as_slice(),
                        &dq[m.clone()],
                        &dv[m.clone()],
                        &minv[m],
                        &ddq[k * nv..(k + 1) * nv],
                    )
                })
                .collect())
        })
    }

    /// `τ = RNEA(q, v, a)` at `n` points (columns); returns `nv × n`.
    pub fn rnea_batch_arrays(
        &mut self,
        q: &DMatrix<f64>,
        v: &DMatrix<f64>,
        a: &DMatrix<f64>,
    ) -> Result<DMatrix<f64>, PinocchioError> {
        self.check_points(q, v, "a", a)?;
        self.call_batch_vectors(
            &self.bridge.rnea_batch,
            "pinocchio.rnea (batch)",
            &[q, v, a],
        )
    }

    /// `q̈ = ABA(q, v, τ)` at `n` points (columns); returns `nv × n`.
    pub fn aba_batch_arrays(
        &mut self,
        q: &DMatrix<f64>,
        v: &DMatrix<f64>,
        tau: &DMatrix<f64>,
    ) -> Result<DMatrix<f64>, PinocchioError> {
        self.check_points(q, v, "tau", tau)?;
        self.call_batch_vectors(
            &self.bridge.aba_batch,
            "pinocchio.aba (batch)",
            &[q, v, tau],
        )
    }

    /// `g(q)` at `n` points (columns); returns `nv × n`.
    pub fn gravity_batch(&mut self, q: &DMatrix<f64>) -> Result<DMatrix<f64>, PinocchioError> {
        check_batch("q", q, self.nq, q.ncols())?;
        self.call_batch_vectors(
            &self.bridge.gravity_batch,
            "pinocchio.computeGeneralizedGravity (batch)",
            &[q],
        )
    }

    /// `M(q)` (symmetrized) at `n` points (columns).
    pub fn mass_matrix_batch(
        &mut self,
        q: &DMatrix<f64>,
    ) -> Result<Vec<DMatrix<f64>>, PinocchioError> {
        check_batch("q", q, self.nq, q.ncols())?;
        let mut out =
            self.call_batch_matrices(&self.bridge.crba_batch, "pinocchio.crba (batch)", &[q])?;
        out.iter_mut().for_each(symmetrize_upper);
        Ok(out)
    }

    /// `C(q, v)` at `n` points (columns).
    pub fn coriolis_batch(
        &mut self,
        q: &DMatrix<f64>,
        v: &DMatrix<f64>,
    ) -> Result<Vec<DMatrix<f64>>, PinocchioError> {
        let n = q.ncols();
        check_batch("q", q, self.nq, n)?;
        check_batch("v", v, self.nv, n)?;
        self.call_batch_matrices(
            &self.bridge.coriolis_batch,
            "pinocchio.computeCoriolisMatrix (batch)",
            &[q, v],
        )
    }

    /// Pinocchio's own `pin.integrate` at `n` points (columns of `q`, `dq`); returns
    /// `nq × n`. A reference for [`Dynamics::integrate`], which runs natively.
    pub fn pinocchio_integrate(
        &self,
        q: &DMatrix<f64>,
        dq: &DMatrix<f64>,
    ) -> Result<DMatrix<f64>, PinocchioError> {
        let n = q.ncols();
        check_batch("q", q, self.nq, n)?;
        check_batch("dq", dq, self.nv, n)?;
        self.call_model_batch(
            &self.bridge.integrate_batch,
            "pinocchio.integrate",
            q,
            dq,
            self.nq,
        )
    }

    /// Pinocchio's own `pin.difference(q0, q1)` at `n` points; returns `nv × n`.
    pub fn pinocchio_difference(
        &self,
        q0: &DMatrix<f64>,
        q1: &DMatrix<f64>,
    ) -> Result<DMatrix<f64>, PinocchioError> {
        let n = q0.ncols();
        check_batch("q0", q0, self.nq, n)?;
        check_batch("q1", q1, self.nq, n)?;
        self.call_model_batch(
            &self.bridge.difference_batch,
            "pinocchio.difference",
            q0,
            q1,
            self.nv,
        )
    }

    /// Pinocchio's own `pin.neutral`.
    pub fn pinocchio_neutral(&self) -> Result<DVector<f64>, PinocchioError> {
        Python::attach(|py| {
            let out = self
                .bridge
                .neutral
                .bind(py)
                .call1((self.model.bind(py),))
                .map_err(|e| python_error(py, "pinocchio.neutral", &e))?;
            Ok(DVector::from_vec(read_array(
                &out,
                &[self.nq],
                "pinocchio.neutral",
            )?))
        })
    }

    fn check_point(
        &self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        third: &'static str,
        x: &DVector<f64>,
    ) -> Result<(), PinocchioError> {
        check_len("q", None, self.nq, q.len())?;
        check_len("v", None, self.nv, v.len())?;
        check_len(third, None, self.nv, x.len())?;
        check_finite("q", None, q.as_slice())?;
        check_finite("v", None, v.as_slice())?;
        check_finite(third, None, x.as_slice())
    }

    fn check_points(
        &self,
        q: &DMatrix<f64>,
        v: &DMatrix<f64>,
        third: &'static str,
        x: &DMatrix<f64>,
    ) -> Result<(), PinocchioError> {
        let n = q.ncols();
        check_batch("q", q, self.nq, n)?;
        check_batch("v", v, self.nv, n)?;
        check_batch(third, x, self.nv, n)
    }

    /// Calls `f(model, data, *args)` returning `(n, nv)`; returns `nv × n`.
    fn call_batch_vectors(
        &self,
        f: &Py<PyAny>,
        ctx: &'static str,
        args: &[&DMatrix<f64>],
    ) -> Result<DMatrix<f64>, PinocchioError> {
        let n = args.first().map_or(0, |a| a.ncols());
        let nv = self.nv;
        Python::attach(|py| {
            let out = self.call_with_data(py, f, ctx, args)?;
            let values = read_array(&out, &[n, nv], ctx)?;
            check_result(ctx, true, &values, nv)?;
            Ok(DMatrix::from_vec(nv, n, values))
        })
    }

    /// Calls `f(model, data, *args)` returning `(n, nv, nv)`.
    fn call_batch_matrices(
        &self,
        f: &Py<PyAny>,
        ctx: &'static str,
        args: &[&DMatrix<f64>],
    ) -> Result<Vec<DMatrix<f64>>, PinocchioError> {
        let n = args.first().map_or(0, |a| a.ncols());
        let nv = self.nv;
        Python::attach(|py| {
            let out = self.call_with_data(py, f, ctx, args)?;
            let values = read_array(&out, &[n, nv, nv], ctx)?;
            check_result(ctx, true, &values, nv * nv)?;
            Ok(values
                .chunks_exact((nv * nv).max(1))
                .take(n)
                .map(|m| DMatrix::from_row_slice(nv, nv, m))
                .collect())
        })
    }

    fn call_with_data<'py>(
        &self,
        py: Python<'py>,
        f: &Py<PyAny>,
        ctx: &'static str,
        args: &[&DMatrix<f64>],
    ) -> Result<Bound<'py, PyAny>, PinocchioError> {
        let model = self.model.bind(py);
        let data = self.data.bind(py);
        let f = f.bind(py);
        let result = match args {
            [a] => f.call1((model, data, batch_in(py, a, ctx)?)),
            [a, b] => f.call1((model, data, batch_in(py, a, ctx)?, batch_in(py, b, ctx)?)),
            [a, b, c] => f.call1((
                model,
                data,
                batch_in(py, a, ctx)?,
                batch_in(py, b, ctx)?,
                batch_in(py, c, ctx)?,
            )),
            _ => {
                return Err(PinocchioError::Python {
                    context: ctx.to_owned(),
                    message: format!("unsupported argument count {}", args.len()),
                })
            }
        };
        result.map_err(|e| python_error(py, ctx, &e))
    }

    fn call_model_batch(
        &self,
        f: &Py<PyAny>,
        ctx: &'static str,
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        rows: usize,
    ) -> Result<DMatrix<f64>, PinocchioError> {
        let n = a.ncols();
        Python::attach(|py| {
            let out = f
                .bind(py)
                .call1((
                    self.model.bind(py),
                    batch_in(py, a, ctx)?,
                    batch_in(py, b, ctx)?,
                ))
                .map_err(|e| python_error(py, ctx, &e))?;
            let values = read_array(&out, &[n, rows], ctx)?;
            check_result(ctx, true, &values, rows)?;
            Ok(DMatrix::from_vec(rows, n, values))
        })
    }

    /// Calls a Pinocchio function `f(model, data, *args)` at one point, returning an array
    /// of `shape`.
    fn call_single(
        &mut self,
        f: &Py<PyAny>,
        ctx: &'static str,
        args: &[&DVector<f64>],
        shape: &[usize],
    ) -> Result<Vec<f64>, PinocchioError> {
        Python::attach(|py| {
            let model = self.model.bind(py);
            let data = self.data.bind(py);
            let f = f.bind(py);
            let arr = |x: &DVector<f64>| vector_in(py, x.as_slice());
            let result = match args {
                [a] => f.call1((model, data, arr(a))),
                [a, b] => f.call1((model, data, arr(a), arr(b))),
                [a, b, c] => f.call1((model, data, arr(a), arr(b), arr(c))),
                _ => {
                    return Err(PinocchioError::Python {
                        context: ctx.to_owned(),
                        message: format!("unsupported argument count {}", args.len()),
                    })
                }
            }
            .map_err(|e| python_error(py, ctx, &e))?;
            let values = read_array(&result, shape, ctx)?;
            check_result(ctx, false, &values, 1)?;
            Ok(values)
        })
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

/// The model's NumPy input arrays of [`PinocchioModel::linearize_point_into`].
fn point_inputs(py: Python<'_>, nq: usize, nv: usize) -> [Py<PyArray1<f64>>; 3] {
    [nq, nv, nv].map(|n| PyArray1::<f64>::zeros(py, n, false).unbind())
}

/// `Ac = [[0, I], [∂q̈/∂q, ∂q̈/∂v]]`, `Bc = [[0], [M⁻¹]]`, `f = [v; q̈]` from row-major
/// blocks; `M⁻¹` is symmetrized from its upper triangle.
fn assemble(
    nv: usize,
    v: &[f64],
    ddq_dq: &[f64],
    ddq_dv: &[f64],
    minv: &[f64],
    ddq: &[f64],
) -> ContinuousLinearization {
    let mut out = ContinuousLinearization::zeros(nv);
    clear_linearization(&mut out, nv);
    write_lower_block(&mut out.ac, nv, 0, ddq_dq);
    write_lower_block(&mut out.ac, nv, nv, ddq_dv);
    write_lower_block(&mut out.bc, nv, 0, minv);
    symmetrize_minv(&mut out.bc, nv);
    out.f.rows_mut(0, nv).copy_from_slice(v);
    out.f.rows_mut(nv, nv).copy_from_slice(ddq);
    out
}

/// Reallocates `out` only if its shapes are not those of `nv` velocities.
fn fit_linearization(out: &mut ContinuousLinearization, nv: usize) {
    let nx = 2 * nv;
    if out.ac.shape() != (nx, nx) || out.bc.shape() != (nx, nv) || out.f.len() != nx {
        *out = ContinuousLinearization::zeros(nv);
    }
}

/// Copies one point's three vectors into the model's NumPy input arrays (see
/// [`point_inputs`]) and returns them bound, for Pinocchio's call.
fn write_point_inputs<'py>(
    py: Python<'py>,
    arrays: &[Py<PyArray1<f64>>; 3],
    values: [&DVector<f64>; 3],
    ctx: &str,
) -> Result<[Bound<'py, PyArray1<f64>>; 3], PinocchioError> {
    let inputs = arrays.each_ref().map(|a| a.bind(py).clone());
    for (array, values) in inputs.iter().zip(values) {
        // SAFETY: the GIL is held and these arrays never leave this model: no other
        // reference to their data exists while it is written.
        let slice = unsafe { array.as_slice_mut() }.map_err(|e| PinocchioError::Python {
            context: ctx.to_owned(),
            message: format!("input array: {e}"),
        })?;
        slice.copy_from_slice(values.as_slice());
    }
    Ok(inputs)
}

/// The fixed blocks of a linearization: `Ac = [[0, I], [·, ·]]`, `Bc = [[0], [·]]`.
fn clear_linearization(out: &mut ContinuousLinearization, nv: usize) {
    // On the slices: nalgebra's strided views are slower per entry here.
    let ac = out.ac.as_mut_slice();
    ac.fill(0.0);
    for i in 0..nv {
        ac[i + (nv + i) * 2 * nv] = 1.0;
    }
    for col in out.bc.as_mut_slice().chunks_exact_mut(2 * nv) {
        col[..nv].fill(0.0);
    }
}

/// A row-major `nv × nv` block into rows `nv..2nv`, columns `c0..c0 + nv` of the
/// column-major `m` (`2nv` rows).
fn write_lower_block(m: &mut DMatrix<f64>, nv: usize, c0: usize, values: &[f64]) {
    let columns = m.as_mut_slice().chunks_exact_mut(2 * nv).skip(c0).take(nv);
    for (c, col) in columns.enumerate() {
        for (dst, x) in col[nv..].iter_mut().zip(values[c..].iter().step_by(nv)) {
            *dst = *x;
        }
    }
}

/// `M⁻¹` in rows `nv..` of `Bc` from its upper triangle (Pinocchio guarantees that one).
fn symmetrize_minv(bc: &mut DMatrix<f64>, nv: usize) {
    for c in 0..nv {
        for r in c + 1..nv {
            bc[(nv + r, c)] = bc[(nv + c, r)];
        }
    }
}

/// `M⁻¹ = L⁻ᵀL⁻¹` into rows `nv..` of `Bc` from the upper triangle of `M` (row-major or
/// column-major; `M = LLᵀ` by Cholesky; `l`, `l_inv`: `nv × nv` scratch, `l[i·nv + j] =
/// L[i, j]`). `Err` when `M` is not numerically positive definite.
fn inverse_inertia(
    m: &[f64],
    row_major: bool,
    nv: usize,
    l: &mut [f64],
    l_inv: &mut [f64],
    bc: &mut DMatrix<f64>,
) -> Result<(), PinocchioError> {
    // l_inv's diagonal holds 1/L[j, j] from the factorization on (one division per pivot).
    for j in 0..nv {
        for i in j..nv {
            // M[i, j] for i ≥ j read from the upper triangle, M[j, i].
            let mut x = if row_major {
                m[j * nv + i]
            } else {
                m[i * nv + j]
            };
            let (row_i, row_j) = (&l[i * nv..i * nv + j], &l[j * nv..j * nv + j]);
            for (a, b) in row_i.iter().zip(row_j) {
                x -= a * b;
            }
            if i == j {
                // `!(x > 0)` also rejects NaN.
                if !(x > 0.0 && x.is_finite()) {
                    return Err(PinocchioError::NotPositiveDefinite {
                        what: "the joint-space inertia M(q) (computeRNEADerivatives)",
                        pivot: j,
                    });
                }
                let root = x.sqrt();
                l[j * nv + j] = root;
                l_inv[j * nv + j] = 1.0 / root;
            } else {
                l[i * nv + j] = x * l_inv[j * nv + j];
            }
        }
    }
    // L⁻¹ column by column (forward substitution), row-major like `l`.
    for j in 0..nv {
        for i in j + 1..nv {
            let mut x = 0.0;
            for k in j..i {
                x += l[i * nv + k] * l_inv[k * nv + j];
            }
            l_inv[i * nv + j] = -x * l_inv[i * nv + i];
        }
    }
    // M⁻¹[i, j] = Σ_{k ≥ max(i, j)} L⁻¹[k, i] L⁻¹[k, j]: the same sum for (i, j) and (j, i).
    for j in 0..nv {
        for i in j..nv {
            let mut x = 0.0;
            for k in i..nv {
                x += l_inv[k * nv + i] * l_inv[k * nv + j];
            }
            bc[(nv + i, j)] = x;
            bc[(nv + j, i)] = x;
        }
    }
    Ok(())
}

/// Rows `nv..` of columns `c0..c0 + nv` of `Ac` ← `−M⁻¹ D` for the row-major `D`, with `M⁻¹`
/// in rows `nv..` of `bc`: column `j` is a sum of columns of `M⁻¹`, in order of `k`.
fn minus_minv_times(bc: &DMatrix<f64>, nv: usize, d: &[f64], ac: &mut DMatrix<f64>, c0: usize) {
    let (minv, nx) = (bc.as_slice(), 2 * nv);
    macro_rules! fixed {
        ($($n:literal)*) => {
            match nv {
                $($n => return minus_minv_times_fixed::<$n>(minv, d, ac.as_mut_slice(), c0),)*
                _ => {}
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8);
    for j in 0..nv {
        let col = &mut ac.as_mut_slice()[(c0 + j) * nx + nv..(c0 + j + 1) * nx];
        col.fill(0.0);
        for k in 0..nv {
            let s = -d[k * nv + j];
            for (dst, x) in col.iter_mut().zip(&minv[k * nx + nv..(k + 1) * nx]) {
                *dst += x * s;
            }
        }
    }
}

/// [`minus_minv_times`] for `nv = N ≤ 8`: the column's sums stay in registers (same
/// operations, same order).
fn minus_minv_times_fixed<const N: usize>(minv: &[f64], d: &[f64], ac: &mut [f64], c0: usize) {
    let nx = 2 * N;
    let mut m = [[0.0; N]; N];
    for (k, col) in m.iter_mut().enumerate() {
        col.copy_from_slice(&minv[k * nx + N..(k + 1) * nx]);
    }
    let d = &d[..N * N];
    for j in 0..N {
        let mut acc = [0.0; N];
        for (k, col) in m.iter().enumerate() {
            let s = -d[k * N + j];
            for i in 0..N {
                acc[i] += col[i] * s;
            }
        }
        ac[(c0 + j) * nx + N..(c0 + j + 1) * nx].copy_from_slice(&acc);
    }
}

/// Gathers `(q, v, x)` points into three matrices whose columns are the points.
fn to_dmatrix_columns(
    points: &[(DVector<f64>, DVector<f64>, DVector<f64>)],
    rows: [usize; 3],
    names: [&'static str; 3],
) -> Result<[DMatrix<f64>; 3], PinocchioError> {
    let n = points.len();
    let mut out = [
        DMatrix::zeros(rows[0], n),
        DMatrix::zeros(rows[1], n),
        DMatrix::zeros(rows[2], n),
    ];
    for (k, p) in points.iter().enumerate() {
        for (i, x) in [&p.0, &p.1, &p.2].into_iter().enumerate() {
            check_len(names[i], Some(k), rows[i], x.len())?;
            out[i].column_mut(k).copy_from(x);
        }
    }
    Ok(out)
}

impl Dynamics for PinocchioModel {
    fn nq(&self) -> usize {
        self.nq
    }

    fn duplicate(&self) -> Result<Option<Box<dyn Dynamics + Send>>, DynamicsError> {
        Ok(Some(Box::new(PinocchioModel::duplicate(self)?)))
    }

    fn nv(&self) -> usize {
        self.nv
    }

    fn integrate(
        &self,
        q: &DVector<f64>,
        dq: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError> {
        let mut out = DVector::zeros(self.nq);
        self.integrate_into(q.as_slice(), dq.as_slice(), out.as_mut_slice())?;
        Ok(out)
    }

    fn difference(
        &self,
        q0: &DVector<f64>,
        q1: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError> {
        let mut out = DVector::zeros(self.nv);
        self.difference_into(q0.as_slice(), q1.as_slice(), out.as_mut_slice())?;
        Ok(out)
    }

    fn neutral(&self) -> DVector<f64> {
        let mut q = DVector::zeros(self.nq);
        for j in self
            .joints
            .iter()
            .filter(|j| j.kind == JointKind::Continuous)
        {
            q[j.idx_q] = 1.0; // (cos 0, sin 0)
        }
        q
    }

    fn aba(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError> {
        self.check_point(q, v, "tau", tau)?;
        let b = self.bridge;
        let out = self.call_single(&b.pin_aba, "pinocchio.aba", &[q, v, tau], &[self.nv])?;
        Ok(DVector::from_vec(out))
    }

    fn rnea(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        a: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError> {
        self.check_point(q, v, "a", a)?;
        let b = self.bridge;
        let out = self.call_single(&b.pin_rnea, "pinocchio.rnea", &[q, v, a], &[self.nv])?;
        Ok(DVector::from_vec(out))
    }

    fn mass_matrix(&mut self, q: &DVector<f64>) -> Result<DMatrix<f64>, DynamicsError> {
        check_len("q", None, self.nq, q.len())?;
        check_finite("q", None, q.as_slice())?;
        let nv = self.nv;
        let b = self.bridge;
        let out = self.call_single(&b.pin_crba, "pinocchio.crba", &[q], &[nv, nv])?;
        let mut m = DMatrix::from_row_slice(nv, nv, &out);
        symmetrize_upper(&mut m);
        Ok(m)
    }

    fn coriolis(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
    ) -> Result<DMatrix<f64>, DynamicsError> {
        check_len("q", None, self.nq, q.len())?;
        check_len("v", None, self.nv, v.len())?;
        check_finite("q", None, q.as_slice())?;
        check_finite("v", None, v.as_slice())?;
        let nv = self.nv;
        let b = self.bridge;
        let out = self.call_single(
            &b.pin_coriolis,
            "pinocchio.computeCoriolisMatrix",
            &[q, v],
            &[nv, nv],
        )?;
        Ok(DMatrix::from_row_slice(nv, nv, &out))
    }

    fn gravity(&mut self, q: &DVector<f64>) -> Result<DVector<f64>, DynamicsError> {
        check_len("q", None, self.nq, q.len())?;
        check_finite("q", None, q.as_slice())?;
        let b = self.bridge;
        let out = self.call_single(
            &b.pin_gravity,
            "pinocchio.computeGeneralizedGravity",
            &[q],
            &[self.nv],
        )?;
        Ok(DVector::from_vec(out))
    }

    fn linearize(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
    ) -> Result<ContinuousLinearization, DynamicsError> {
        Ok(self.linearize_point(q, v, tau)?)
    }

    fn linearize_into(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
        out: &mut ContinuousLinearization,
    ) -> Result<(), DynamicsError> {
        Ok(self.linearize_point_into(q, v, tau, out)?)
    }

    fn linearize_at_acceleration_into(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        a: &DVector<f64>,
        _tau: &DVector<f64>,
        out: &mut ContinuousLinearization,
    ) -> Result<(), DynamicsError> {
        Ok(self.linearize_at_acceleration_point_into(q, v, a, out)?)
    }

    fn linearize_batch(
        &mut self,
        points: &[(DVector<f64>, DVector<f64>, DVector<f64>)],
    ) -> Result<Vec<ContinuousLinearization>, DynamicsError> {
        let [q, v, tau] =
            to_dmatrix_columns(points, [self.nq, self.nv, self.nv], ["q", "v", "tau"])?;
        Ok(self.linearize_batch_arrays(&q, &v, &tau)?)
    }

    fn aba_batch(
        &mut self,
        points: &[(DVector<f64>, DVector<f64>, DVector<f64>)],
    ) -> Result<Vec<DVector<f64>>, DynamicsError> {
        let [q, v, tau] =
            to_dmatrix_columns(points, [self.nq, self.nv, self.nv], ["q", "v", "tau"])?;
        let a = self.aba_batch_arrays(&q, &v, &tau)?;
        Ok(a.column_iter().map(|c| c.into_owned()).collect())
    }

    fn rnea_batch(
        &mut self,
        points: &[(DVector<f64>, DVector<f64>, DVector<f64>)],
    ) -> Result<Vec<DVector<f64>>, DynamicsError> {
        let [q, v, a] = to_dmatrix_columns(points, [self.nq, self.nv, self.nv], ["q", "v", "a"])?;
        let tau = self.rnea_batch_arrays(&q, &v, &a)?;
        Ok(tau.column_iter().map(|c| c.into_owned()).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `M⁻¹` from either storage order of `M` (Pinocchio returns `data.M` in Fortran order),
    /// using its upper triangle only; a matrix that is not positive definite is named.
    #[test]
    fn inertia_inverse_reads_the_upper_triangle_in_either_order() {
        for nv in [3, 11] {
            let x = DMatrix::from_fn(nv, nv, |i, j| ((i * 7 + j * 3) % 5) as f64 * 0.1);
            let m = &x * x.transpose() + DMatrix::identity(nv, nv) * 2.0;
            inertia_inverse_case(nv, &m);
        }
    }

    fn inertia_inverse_case(nv: usize, m: &DMatrix<f64>) {
        let want = m.clone().try_inverse().expect("invertible");
        for row_major in [true, false] {
            // The strict lower triangle holds garbage: only the upper one may be read.
            let mut stored = m.clone();
            for j in 0..nv {
                for i in j + 1..nv {
                    stored[(i, j)] = f64::NAN;
                }
            }
            let values: Vec<f64> = if row_major {
                stored.transpose().as_slice().to_vec()
            } else {
                stored.as_slice().to_vec()
            };
            let (mut l, mut l_inv) = (vec![0.0; nv * nv], vec![0.0; nv * nv]);
            let mut bc = DMatrix::zeros(2 * nv, nv);
            inverse_inertia(&values, row_major, nv, &mut l, &mut l_inv, &mut bc).expect("SPD");
            let got = bc.rows(nv, nv).into_owned();
            // κ(M) < 4 here: a few units of roundoff of |M⁻¹| on either side (measured
            // ≤ 5.3·u against nalgebra's LU inverse): 16·u.
            let err = (&got - &want).amax() / want.amax();
            assert!(
                err <= 8.0 * f64::EPSILON,
                "nv {nv}, row-major {row_major}: {err:e}"
            );
            assert_eq!(got, got.transpose());
        }
        // Pivot 1 fails: M[1, 1] − M[1, 0]²/M[0, 0] = 1 − 4 < 0.
        let mut indefinite = m.clone();
        indefinite[(0, 0)] = 1.0;
        indefinite[(1, 1)] = 1.0;
        indefinite[(0, 1)] = 2.0;
        indefinite[(1, 0)] = 2.0;
        let values = indefinite.as_slice().to_vec();
        let (mut l, mut l_inv) = (vec![0.0; nv * nv], vec![0.0; nv * nv]);
        let mut bc = DMatrix::zeros(2 * nv, nv);
        let err = inverse_inertia(&values, true, nv, &mut l, &mut l_inv, &mut bc)
            .expect_err("indefinite");
        assert!(
            matches!(
                err,
                PinocchioError::NotPositiveDefinite {
                    what: "the joint-space inertia M(q) (computeRNEADerivatives)",
                    pivot: 1
                }
            ),
            "{err:?}"
        );
        assert!(
            err.to_string()
                .ends_with("check the URDF's link masses and inertias"),
            "{err}"
        );
    }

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

    #[test]
    fn assembled_linearization_has_the_documented_blocks() {
        let nv = 2;
        let lin = assemble(
            nv,
            &[0.5, -0.5],
            &[1.0, 2.0, 3.0, 4.0],
            &[5.0, 6.0, 7.0, 8.0],
            &[9.0, 10.0, 0.0, 11.0], // lower triangle unset, as Pinocchio leaves it
            &[12.0, 13.0],
        );
        #[rustfmt::skip]
        let ac = DMatrix::from_row_slice(4, 4, &[
            0.0, 0.0, 1.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
            1.0, 2.0, 5.0, 6.0,
            3.0, 4.0, 7.0, 8.0,
        ]);
        let bc = DMatrix::from_row_slice(4, 2, &[0.0, 0.0, 0.0, 0.0, 9.0, 10.0, 10.0, 11.0]);
        assert_eq!(lin.ac, ac);
        assert_eq!(lin.bc, bc);
        assert_eq!(lin.f.as_slice(), &[0.5, -0.5, 12.0, 13.0]);
    }
}
