//! From a robot name (registry) or a URDF path to the models the commands use: the urdf-rs
//! [`RobotModel`] (joints, limits) and the Pinocchio model built from the same URDF with the
//! same locked joints, checked to agree on joint names and order.
use nalgebra::{DMatrix, DVector};
use recede_pinocchio::PinocchioModel;
use recede_robot::display::Num;
use recede_robot::registry::{robot_data_dir_from_env, ReferenceDefaults, UrdfSource};
use recede_robot::simulate::JointValues;
use recede_robot::urdf::{LimitOverride, LoadOptions};
use recede_robot::{
    ContinuousLinearization, Dynamics, DynamicsError, LessonJoint, NativeModel, PlanarTwoLink,
};
use recede_robot::{Registry, RobotEntry, RobotModel};
use std::path::{Path, PathBuf};

/// What a command was asked to load.
#[derive(Debug, Clone, PartialEq)]
pub enum RobotSpec {
    /// A registry robot by name.
    Named(String),
    /// A registry robot with joints locked beyond those the registry locks (the closed-form
    /// model of the entry, if any, then gives way to Pinocchio).
    NamedLocked {
        name: String,
        locked: Vec<(String, f64)>,
    },
    /// Any URDF by path, with joints to lock.
    Urdf {
        path: PathBuf,
        locked: Vec<(String, f64)>,
    },
}

/// A loaded robot.
#[derive(Debug, Clone)]
pub struct LoadedRobot {
    /// Registry name, or the URDF's robot name.
    pub name: String,
    pub urdf: PathBuf,
    pub model: RobotModel,
    /// Registry entry, when loaded by name.
    pub entry: Option<RobotEntry>,
    /// Home joint coordinates (registry, or zero for a bare URDF).
    pub home: DVector<f64>,
    /// Default reference (registry, or 0.3 rad at 0.5 Hz for a bare URDF).
    pub reference: ReferenceDefaults,
}

/// Errors of robot setup.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SetupError {
    #[error(transparent)]
    Robot(#[from] recede_robot::RobotError),
    #[error(transparent)]
    Pinocchio(#[from] recede_pinocchio::PinocchioError),
    #[error(transparent)]
    Dynamics(#[from] DynamicsError),
    #[error("{what} = {value}: the plant's {what} must be finite and {}", match *what { "payload" => ">= 0 kg", "armature" => ">= 0 kg·m²", _ => "> 0" })]
    Mismatch { what: &'static str, value: f64 },
    #[error("the plant's {what}: {source}")]
    JointValues {
        what: &'static str,
        source: recede_robot::simulate::JointValuesError,
    },
    #[error(
        "{what} needs about {:.3} GiB and {:.3} GiB is available{}",
        Num(gib(*needed)),
        Num(gib(*available)),
        pinocchio_share(*dof)
    )]
    OutOfMemory {
        what: String,
        needed: usize,
        available: usize,
        /// Joints of the Pinocchio models counted in (0: none).
        dof: usize,
    },
    #[error(
        "robot `{robot}`: joint {joint} is locked by the registry already: leave it out of --lock"
    )]
    AlreadyLocked { robot: String, joint: String },
    #[error("robot `{robot}`: home has {got} values but the model has {expected} joints: give one per moving joint, in model order")]
    HomeSize {
        robot: String,
        expected: usize,
        got: usize,
    },
    #[error("robot `{robot}`: home position {value} of joint {joint} is outside its limits [{lower}, {upper}]")]
    HomeOutsideLimits {
        robot: String,
        joint: String,
        value: f64,
        lower: f64,
        upper: f64,
    },
}

/// example-robot-data's `robots/` directory: `$RECEDE_ROBOT_DATA`, else asked from the installed
/// Python package.
pub fn robot_data_dir() -> Result<PathBuf, SetupError> {
    match robot_data_dir_from_env() {
        Some(dir) => Ok(dir),
        None => Ok(recede_pinocchio::example_robot_data_dir()?),
    }
}

/// The URDF path of a registry entry.
pub fn entry_urdf(entry: &RobotEntry) -> Result<PathBuf, SetupError> {
    let data = match entry.source {
        UrdfSource::ExampleRobotData => Some(robot_data_dir()?),
        UrdfSource::Project => None,
    };
    Ok(entry.urdf_path(data.as_deref())?)
}

/// Load the urdf-rs model of `spec` (no Python needed for project URDFs or URDF paths),
/// names looked up in [`Registry::active`] (the built-in registry, with `$RECEDE_REGISTRY`'s
/// file over it).
pub fn load(
    spec: &RobotSpec,
    extra_overrides: &[LimitOverride],
) -> Result<LoadedRobot, SetupError> {
    match spec {
        RobotSpec::Urdf { .. } => load_with(&Registry::builtin()?, spec, extra_overrides),
        _ => load_with(&Registry::active(None)?, spec, extra_overrides),
    }
}

/// [`load`] with names looked up in `registry`.
pub fn load_with(
    registry: &Registry,
    spec: &RobotSpec,
    extra_overrides: &[LimitOverride],
) -> Result<LoadedRobot, SetupError> {
    match spec {
        RobotSpec::Named(name) => load_with(
            registry,
            &RobotSpec::NamedLocked {
                name: name.clone(),
                locked: Vec::new(),
            },
            extra_overrides,
        ),
        RobotSpec::NamedLocked { name, locked } => {
            let mut entry = registry.get(name)?.clone();
            let urdf = entry_urdf(&entry)?;
            let mut options = entry.load_options();
            options.limit_overrides.extend_from_slice(extra_overrides);
            if !locked.is_empty() {
                // The registry's home is per joint of its model: keep the entries of the
                // joints that stay free.
                let free = RobotModel::from_urdf_file(&urdf, &options)?;
                if entry.home.len() != free.dof() {
                    return Err(SetupError::HomeSize {
                        robot: name.clone(),
                        expected: free.dof(),
                        got: entry.home.len(),
                    });
                }
                for (joint, _) in locked {
                    if options.locked.iter().any(|(j, _)| j == joint) {
                        return Err(SetupError::AlreadyLocked {
                            robot: name.clone(),
                            joint: joint.clone(),
                        });
                    }
                }
                options.locked.extend(locked.iter().cloned());
                let model = RobotModel::from_urdf_file(&urdf, &options)?;
                entry.home = free
                    .joints
                    .iter()
                    .zip(&entry.home)
                    .filter(|(j, _)| model.joint_index(&j.name).is_some())
                    .map(|(_, &h)| h)
                    .collect();
                entry.native = None;
            }
            let model = RobotModel::from_urdf_file(&urdf, &options)?;
            if entry.home.len() != model.dof() {
                return Err(SetupError::HomeSize {
                    robot: name.clone(),
                    expected: model.dof(),
                    got: entry.home.len(),
                });
            }
            for (joint, &value) in model.joints.iter().zip(&entry.home) {
                if value < joint.limits.lower || value > joint.limits.upper {
                    return Err(SetupError::HomeOutsideLimits {
                        robot: name.clone(),
                        joint: joint.name.clone(),
                        value,
                        lower: joint.limits.lower,
                        upper: joint.limits.upper,
                    });
                }
            }
            Ok(LoadedRobot {
                name: name.clone(),
                urdf,
                home: DVector::from_row_slice(&entry.home),
                reference: entry.reference,
                model,
                entry: Some(entry),
            })
        }
        RobotSpec::Urdf { path, locked } => {
            let options = LoadOptions {
                locked: locked.clone(),
                limit_overrides: extra_overrides.to_vec(),
            };
            let model = RobotModel::from_urdf_file(path, &options)?;
            // Zero when it leaves room to move (a tenth of the range on each side), else mid-range.
            let home = DVector::from_iterator(
                model.dof(),
                model.joints.iter().map(|j| {
                    let (lo, hi) = (j.limits.lower, j.limits.upper);
                    if !(lo.is_finite() && hi.is_finite())
                        || (lo + 0.1 * (hi - lo) <= 0.0 && 0.0 <= hi - 0.1 * (hi - lo))
                    {
                        0.0
                    } else {
                        0.5 * (lo + hi)
                    }
                }),
            );
            Ok(LoadedRobot {
                name: model.name.clone(),
                urdf: path.clone(),
                model,
                entry: None,
                home,
                reference: ReferenceDefaults {
                    amplitude: 0.3,
                    frequency: 0.5,
                },
            })
        }
    }
}

impl LoadedRobot {
    /// `self` with the reference centred on `home` (one coordinate per joint, within its
    /// position limits) instead of the registry's or the URDF default.
    pub fn with_home(mut self, home: &[f64]) -> Result<Self, SetupError> {
        if home.len() != self.model.dof() {
            return Err(SetupError::HomeSize {
                robot: self.name.clone(),
                expected: self.model.dof(),
                got: home.len(),
            });
        }
        for (joint, &value) in self.model.joints.iter().zip(home) {
            let (lower, upper) = (joint.limits.lower, joint.limits.upper);
            if !(value >= lower && value <= upper) {
                return Err(SetupError::HomeOutsideLimits {
                    robot: self.name.clone(),
                    joint: joint.name.clone(),
                    value,
                    lower,
                    upper,
                });
            }
        }
        self.home = DVector::from_row_slice(home);
        Ok(self)
    }
}

/// The Pinocchio model of a loaded robot, checked against its urdf-rs model. Refused before
/// Pinocchio allocates when its data would not fit in the memory budget.
pub fn pinocchio(robot: &LoadedRobot) -> Result<PinocchioModel, SetupError> {
    check_memory(
        &format!("the Pinocchio model of {}", robot.name),
        pinocchio_data_bytes(robot.model.dof()),
        robot.model.dof(),
    )?;
    Ok(PinocchioModel::from_robot_model(&robot.urdf, &robot.model)?)
}

/// Bytes of one `pinocchio.Data` for `nv` joints: it holds eight `nv × nv × nv` tensors
/// (second-order derivatives), 64 nv³ bytes, whichever algorithm runs (measured: 1.70 GiB
/// at nv = 300).
pub fn pinocchio_data_bytes(nv: usize) -> usize {
    64usize.saturating_mul(nv.saturating_pow(3))
}

/// The memory a command may use: `$RECEDE_MAX_MEMORY_GIB` when set, else `MemAvailable` of
/// /proc/meminfo, where there is one.
pub fn memory_budget() -> Option<usize> {
    if let Some(gib) = std::env::var("RECEDE_MAX_MEMORY_GIB")
        .ok()
        .and_then(|v| v.trim().parse::<f64>().ok())
        .filter(|g| g.is_finite() && *g >= 0.0)
    {
        return Some((gib * (1u64 << 30) as f64) as usize);
    }
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: usize = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

/// Refuses `needed` bytes beyond the [`memory_budget`] before they are allocated; `dof` > 0
/// adds what Pinocchio's data takes to the message.
pub fn check_memory(what: &str, needed: usize, dof: usize) -> Result<(), SetupError> {
    match memory_budget() {
        Some(available) if needed > available => Err(SetupError::OutOfMemory {
            what: what.to_string(),
            needed,
            available,
            dof,
        }),
        _ => Ok(()),
    }
}

fn pinocchio_share(dof: usize) -> String {
    if dof == 0 {
        return String::new();
    }
    format!(
        ": Pinocchio's data for {dof} joints alone takes {:.3} GiB per model (eight nv³ \
         tensors of second derivatives); lock joints (--lock) to reduce the DOF",
        Num(gib(pinocchio_data_bytes(dof)))
    )
}

fn gib(bytes: usize) -> f64 {
    bytes as f64 / (1u64 << 30) as f64
}

/// The dynamics of a loaded robot: the closed-form model where the registry names one
/// ([`recede_robot::NativeModel`]; no Python is loaded), else Pinocchio.
pub fn dynamics(robot: &LoadedRobot) -> Result<RobotDynamics, SetupError> {
    let native = robot.entry.as_ref().and_then(|e| e.native);
    Ok(match native {
        Some(NativeModel::LessonJoint) => RobotDynamics::Joint(LessonJoint::new(1.0)?),
        Some(NativeModel::PlanarTwoLink) => RobotDynamics::Planar(PlanarTwoLink::default()),
        None => RobotDynamics::Pinocchio(Box::new(pinocchio(robot)?)),
    })
}

/// A robot's dynamics backend: Pinocchio, or one of the closed-form models.
pub enum RobotDynamics {
    Pinocchio(Box<PinocchioModel>),
    Planar(PlanarTwoLink),
    Joint(LessonJoint),
}

impl RobotDynamics {
    /// The simulated robot of a mismatch experiment: every body's mass and rotational
    /// inertia scaled by `mass_scale`, plus a point mass `payload` at the centre of mass of
    /// the last body (as [`PinocchioModel::with_mismatch`] does).
    pub fn with_mismatch(&self, mass_scale: f64, payload: f64) -> Result<Self, SetupError> {
        for (what, value, ok) in [
            (
                "mass scale",
                mass_scale,
                mass_scale.is_finite() && mass_scale > 0.0,
            ),
            ("payload", payload, payload.is_finite() && payload >= 0.0),
        ] {
            if !ok {
                return Err(SetupError::Mismatch { what, value });
            }
        }
        Ok(match self {
            Self::Pinocchio(model) => {
                Self::Pinocchio(Box::new(model.with_mismatch(mass_scale, payload)?))
            }
            // The centre of mass is on the axis: a point mass there adds no inertia.
            Self::Joint(joint) => Self::Joint(LessonJoint::new(joint.inertia() * mass_scale)?),
            Self::Planar(arm) => Self::Planar(PlanarTwoLink {
                m1: arm.m1 * mass_scale,
                m2: arm.m2 * mass_scale + payload,
                i1: arm.i1 * mass_scale,
                i2: arm.i2 * mass_scale,
                ..*arm
            }),
        })
    }

    /// The simulated robot with an armature (rotor inertia, kg·m²) added to each joint, one
    /// value for every joint or one per joint: the joint-space inertia becomes
    /// `M(q) + diag(armature)` in the forward dynamics (Pinocchio's `model.armature`, the
    /// [`PlanarTwoLink::armature`] field, the lesson joint's inertia).
    pub fn with_armature(&self, armature: &JointValues) -> Result<Self, SetupError> {
        if let Some(value) = armature.first_invalid() {
            return Err(SetupError::Mismatch {
                what: "armature",
                value,
            });
        }
        let values = armature
            .values(self.nv())
            .map_err(|source| SetupError::JointValues {
                what: "armature",
                source,
            })?;
        Ok(match self {
            Self::Pinocchio(model) => Self::Pinocchio(Box::new(model.with_armature(&values)?)),
            Self::Joint(joint) => Self::Joint(LessonJoint::new(joint.inertia() + values[0])?),
            Self::Planar(arm) => Self::Planar(PlanarTwoLink {
                armature: [arm.armature[0] + values[0], arm.armature[1] + values[1]],
                ..*arm
            }),
        })
    }
}

/// `$body` with `$m` bound to the backend inside `$self`.
macro_rules! each_backend {
    ($self:expr, $m:ident => $body:expr) => {
        match $self {
            RobotDynamics::Pinocchio($m) => $body,
            RobotDynamics::Planar($m) => $body,
            RobotDynamics::Joint($m) => $body,
        }
    };
}

type Vector = DVector<f64>;
type DynResult<T> = Result<T, DynamicsError>;

impl Dynamics for RobotDynamics {
    fn nq(&self) -> usize {
        each_backend!(self, m => m.nq())
    }
    fn nv(&self) -> usize {
        each_backend!(self, m => m.nv())
    }
    fn integrate(&self, q: &Vector, dq: &Vector) -> DynResult<Vector> {
        each_backend!(self, m => m.integrate(q, dq))
    }
    fn difference(&self, q0: &Vector, q1: &Vector) -> DynResult<Vector> {
        each_backend!(self, m => m.difference(q0, q1))
    }
    fn integrate_into(&self, q: &Vector, dq: &Vector, out: &mut Vector) -> DynResult<()> {
        // The trait's methods, not PinocchioModel's inherent ones of the same name.
        match self {
            Self::Pinocchio(m) => Dynamics::integrate_into(m.as_ref(), q, dq, out),
            Self::Planar(m) => m.integrate_into(q, dq, out),
            Self::Joint(m) => m.integrate_into(q, dq, out),
        }
    }
    fn difference_into(&self, q0: &Vector, q1: &Vector, out: &mut Vector) -> DynResult<()> {
        // The trait's methods, not PinocchioModel's inherent ones of the same name.
        match self {
            Self::Pinocchio(m) => Dynamics::difference_into(m.as_ref(), q0, q1, out),
            Self::Planar(m) => m.difference_into(q0, q1, out),
            Self::Joint(m) => m.difference_into(q0, q1, out),
        }
    }
    fn neutral(&self) -> Vector {
        each_backend!(self, m => m.neutral())
    }
    fn aba(&mut self, q: &Vector, v: &Vector, tau: &Vector) -> DynResult<Vector> {
        each_backend!(self, m => m.aba(q, v, tau))
    }
    fn rnea(&mut self, q: &Vector, v: &Vector, a: &Vector) -> DynResult<Vector> {
        each_backend!(self, m => m.rnea(q, v, a))
    }
    fn mass_matrix(&mut self, q: &Vector) -> DynResult<DMatrix<f64>> {
        each_backend!(self, m => m.mass_matrix(q))
    }
    fn coriolis(&mut self, q: &Vector, v: &Vector) -> DynResult<DMatrix<f64>> {
        each_backend!(self, m => m.coriolis(q, v))
    }
    fn gravity(&mut self, q: &Vector) -> DynResult<Vector> {
        each_backend!(self, m => m.gravity(q))
    }
    fn linearize(
        &mut self,
        q: &Vector,
        v: &Vector,
        tau: &Vector,
    ) -> DynResult<ContinuousLinearization> {
        each_backend!(self, m => m.linearize(q, v, tau))
    }
    fn linearize_into(
        &mut self,
        q: &Vector,
        v: &Vector,
        tau: &Vector,
        out: &mut ContinuousLinearization,
    ) -> DynResult<()> {
        each_backend!(self, m => m.linearize_into(q, v, tau, out))
    }
    fn linearize_at_acceleration_into(
        &mut self,
        q: &Vector,
        v: &Vector,
        a: &Vector,
        tau: &Vector,
        out: &mut ContinuousLinearization,
    ) -> DynResult<()> {
        each_backend!(self, m => m.linearize_at_acceleration_into(q, v, a, tau, out))
    }
    fn duplicate(&self) -> DynResult<Option<Box<dyn Dynamics + Send>>> {
        match self {
            Self::Pinocchio(m) => Dynamics::duplicate(m.as_ref()),
            Self::Planar(m) => m.duplicate(),
            Self::Joint(m) => m.duplicate(),
        }
    }
    fn linearize_batch(
        &mut self,
        points: &[(Vector, Vector, Vector)],
    ) -> DynResult<Vec<ContinuousLinearization>> {
        each_backend!(self, m => m.linearize_batch(points))
    }
    fn aba_batch(&mut self, points: &[(Vector, Vector, Vector)]) -> DynResult<Vec<Vector>> {
        each_backend!(self, m => m.aba_batch(points))
    }
    fn rnea_batch(&mut self, points: &[(Vector, Vector, Vector)]) -> DynResult<Vec<Vector>> {
        each_backend!(self, m => m.rnea_batch(points))
    }
}

/// Parse `NAME=VALUE,NAME=VALUE` (locked joints).
pub fn parse_locks(text: &str) -> Result<Vec<(String, f64)>, String> {
    text.split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|item| {
            let (name, value) = item
                .split_once('=')
                .ok_or_else(|| format!("`{item}` is not NAME=VALUE"))?;
            let value: f64 = value
                .trim()
                .parse()
                .map_err(|_| format!("`{value}` (joint {name}) is not a number"))?;
            if !value.is_finite() {
                return Err(format!("lock value of joint {name} is not finite"));
            }
            Ok((name.trim().to_string(), value))
        })
        .collect()
}

/// Display a path relative to the working directory when it is below it.
pub fn display_path(path: &Path) -> String {
    std::env::current_dir()
        .ok()
        .and_then(|cwd| {
            path.strip_prefix(&cwd)
                .ok()
                .map(|p| p.display().to_string())
        })
        .unwrap_or_else(|| path.display().to_string())
}
