//! `recede.Robot`: a registry robot or any URDF, with its dynamics.
use crate::convert::{array1, error, vector, OrRaise};
use nalgebra::DVector;
use numpy::PyArray1;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString};
use recede::setup::{dynamics, load, LoadedRobot, RobotDynamics, RobotSpec};
use recede_robot::{Dynamics, JointKind};
use std::path::PathBuf;
use std::sync::Mutex;

/// An arm: the urdf-rs model (joints, limits) and its dynamics (Pinocchio, or the
/// closed-form model of `planar_2link` and `joint_1dof`).
///
/// `Robot(name)` loads a registry robot (`recede.robots()`), with the registry's locked
/// joints, home and reference defaults; `Robot.from_urdf(path, lock=None, home=None)` any
/// fixed-base URDF.
#[pyclass(module = "recede._recede", name = "Robot", frozen)]
pub struct PyRobot {
    pub(crate) loaded: LoadedRobot,
    /// Built on first use by the methods that need the dynamics.
    dynamics: Mutex<Option<RobotDynamics>>,
}

impl PyRobot {
    fn new(loaded: LoadedRobot) -> Self {
        Self {
            loaded,
            dynamics: Mutex::new(None),
        }
    }

    pub(crate) fn nv(&self) -> usize {
        self.loaded.model.dof()
    }

    pub(crate) fn nq(&self) -> usize {
        self.nv()
            + self
                .loaded
                .model
                .joints
                .iter()
                .filter(|j| j.kind == JointKind::Continuous)
                .count()
    }

    /// A new instance of the robot's dynamics (one per tracker: each has its own data).
    pub(crate) fn new_dynamics(&self) -> PyResult<RobotDynamics> {
        dynamics(&self.loaded).or_raise()
    }

    /// Runs `f` on the robot's own dynamics instance (built on first use).
    pub(crate) fn with_dynamics<T>(
        &self,
        f: impl FnOnce(&mut RobotDynamics) -> PyResult<T>,
    ) -> PyResult<T> {
        // Waits for the lock detached: its holder may need the GIL to finish a Pinocchio call.
        use pyo3::sync::MutexExt;
        let mut guard = Python::attach(|py| {
            self.dynamics
                .lock_py_attached(py)
                .unwrap_or_else(|poisoned| poisoned.into_inner())
        });
        if guard.is_none() {
            *guard = Some(self.new_dynamics()?);
        }
        match guard.as_mut() {
            Some(d) => f(d),
            None => Err(error("the robot's dynamics could not be built")),
        }
    }

    fn limits(&self, pick: impl Fn(&recede_robot::JointLimits) -> f64) -> DVector<f64> {
        DVector::from_iterator(
            self.nv(),
            self.loaded.model.joints.iter().map(|j| pick(&j.limits)),
        )
    }
}

/// Joints to lock: a name → position mapping, or names (locked at 0).
fn parse_lock(lock: Option<&Bound<'_, PyAny>>) -> PyResult<Vec<(String, f64)>> {
    let Some(lock) = lock else {
        return Ok(Vec::new());
    };
    if lock.is_none() {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    if let Ok(map) = lock.cast::<PyDict>() {
        for (name, value) in map.iter() {
            let name: String = name
                .extract()
                .map_err(|_| error(format!("lock: joint names are strings, got {name}")))?;
            let value: f64 = value.extract().map_err(|_| {
                error(format!(
                    "lock: the position of {name} is not a number: {value}"
                ))
            })?;
            if !value.is_finite() {
                return Err(error(format!(
                    "lock: the position of {name} is {value}: pass a finite number"
                )));
            }
            out.push((name, value));
        }
        return Ok(out);
    }
    if lock.is_instance_of::<PyString>() {
        return Err(error(
            "lock: pass a list of joint names or a {name: position} dict, not one string",
        ));
    }
    let items = lock
        .try_iter()
        .map_err(|_| error("lock: pass a list of joint names or a {name: position} dict"))?;
    for item in items {
        let item = item?;
        let name: String = item
            .extract()
            .map_err(|_| error(format!("lock: joint names are strings, got {item}")))?;
        out.push((name, 0.0));
    }
    Ok(out)
}

#[pymethods]
impl PyRobot {
    #[new]
    fn py_new(py: Python<'_>, name: &str) -> PyResult<Self> {
        let spec = RobotSpec::Named(name.to_owned());
        let loaded = py.detach(|| load(&spec, &[])).or_raise()?;
        Ok(Self::new(loaded))
    }

    /// Any fixed-base URDF; `lock` fixes joints (a name → position dict, or names locked at
    /// 0); `home` (`nv`) is the position the sine and minimum-jerk references move around
    /// (default: 0 where that leaves room to move, else mid-range).
    #[staticmethod]
    #[pyo3(signature = (path, lock = None, home = None))]
    fn from_urdf(
        py: Python<'_>,
        path: PathBuf,
        lock: Option<&Bound<'_, PyAny>>,
        home: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let locked = parse_lock(lock)?;
        let spec = RobotSpec::Urdf { path, locked };
        let mut loaded = py.detach(|| load(&spec, &[])).or_raise()?;
        if let Some(home) = home.filter(|h| !h.is_none()) {
            let home = vector("home", home, Some(loaded.model.dof()))?;
            for (joint, &value) in loaded.model.joints.iter().zip(home.iter()) {
                let (lo, hi) = (joint.limits.lower, joint.limits.upper);
                if value < lo || value > hi {
                    return Err(error(format!(
                        "home: {value} of joint {} is outside its limits [{lo}, {hi}]",
                        joint.name
                    )));
                }
            }
            loaded.home = home;
        }
        Ok(Self::new(loaded))
    }

    /// Registry name, or the URDF's robot name.
    #[getter]
    fn name(&self) -> &str {
        &self.loaded.name
    }

    /// Path of the URDF file.
    #[getter]
    fn urdf(&self) -> String {
        self.loaded.urdf.display().to_string()
    }

    /// The moving joints, in the order of every array (`nv` names).
    #[getter]
    fn joint_names<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        PyList::new(py, self.loaded.model.joint_names())
    }

    /// Configuration size (`nv` plus one per continuous joint).
    #[getter(nq)]
    fn py_nq(&self) -> usize {
        self.nq()
    }

    /// Tangent size: the number of moving joints.
    #[getter(nv)]
    fn py_nv(&self) -> usize {
        self.nv()
    }

    /// Home joint coordinates (`nv`).
    #[getter]
    fn home<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array1(py, &self.loaded.home)
    }

    /// Lower position limits (`nv`; `-inf` where there is none).
    #[getter]
    fn lower<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array1(py, &self.limits(|l| l.lower))
    }

    /// Upper position limits (`nv`; `inf` where there is none).
    #[getter]
    fn upper<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array1(py, &self.limits(|l| l.upper))
    }

    /// Velocity limits (`nv`, rad/s or m/s).
    #[getter]
    fn velocity_limit<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array1(py, &self.limits(|l| l.velocity))
    }

    /// Torque limits (`nv`, N·m or N).
    #[getter]
    fn effort_limit<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array1(py, &self.limits(|l| l.effort))
    }

    /// Joints locked out of the model (the registry's and `lock=`): name → position.
    #[getter]
    fn locked<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        for (name, value) in &self.loaded.model.locked {
            out.set_item(name, value)?;
        }
        Ok(out)
    }

    /// `"pinocchio"`, or the registry name of the closed-form model.
    #[getter(dynamics)]
    fn dynamics_name(&self) -> &'static str {
        // The registry's names of the closed-form models.
        match self.loaded.entry.as_ref().and_then(|e| e.native) {
            Some(recede_robot::NativeModel::LessonJoint) => "joint_1dof",
            Some(recede_robot::NativeModel::PlanarTwoLink) => "planar_2link",
            None => "pinocchio",
        }
    }

    /// The reference amplitude of `recede track` for this robot (rad).
    #[getter]
    fn default_amplitude(&self) -> f64 {
        self.loaded.reference.amplitude
    }

    /// The reference frequency of `recede track` for this robot (Hz).
    #[getter]
    fn default_frequency(&self) -> f64 {
        self.loaded.reference.frequency
    }

    /// The dynamics' neutral configuration (`nq`).
    fn neutral<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let q = self.with_dynamics(|d| Ok(d.neutral()))?;
        Ok(array1(py, &q))
    }

    /// The configuration (`nq`) of joint coordinates `theta` (`nv`).
    fn configuration<'py>(
        &self,
        py: Python<'py>,
        theta: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let theta = vector("theta", theta, Some(self.nv()))?;
        let q = self.with_dynamics(|d| d.integrate(&d.neutral(), &theta).or_raise())?;
        Ok(array1(py, &q))
    }

    fn __repr__(&self) -> String {
        format!(
            "Robot({:?}: {} joints, {})",
            self.loaded.name,
            self.nv(),
            self.dynamics_name()
        )
    }
}
