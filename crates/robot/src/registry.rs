//! The robot registry (`robots/registry.toml`): name → URDF, locked joints, home posture,
//! default tracking reference and per-joint limit overrides.
//!
//! URDFs of `source = "example-robot-data"` are found under example-robot-data's `robots/`
//! directory, which the caller supplies (the Pinocchio bridge asks the installed Python package;
//! `$RECEDE_ROBOT_DATA` overrides). URDFs of `source = "project"` live in this repository's
//! `robots/` directory.
//!
//! A user registry file of the same format (`--registry FILE`, or [`USER_REGISTRY_ENV`]) is
//! merged over the built-in one ([`Registry::active`]): an entry of the same name replaces
//! the built-in entry, others are added. Its `source = "project"` URDFs are relative to that
//! file's directory (or absolute).
use crate::error::RobotError;
use crate::urdf::{LimitOverride, LoadOptions};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The registry shipped with recede.
pub const BUILTIN_REGISTRY: &str = include_str!("../robots/registry.toml");

/// Environment variable naming example-robot-data's `robots/` directory.
pub const ROBOT_DATA_ENV: &str = "RECEDE_ROBOT_DATA";

/// Environment variable naming a user registry file merged over the built-in one.
pub const USER_REGISTRY_ENV: &str = "RECEDE_REGISTRY";

/// Where a registry URDF comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum UrdfSource {
    /// example-robot-data's `robots/` directory.
    ExampleRobotData,
    /// This repository's `robots/` directory.
    Project,
}

/// Default tracking reference: a sinusoid on every joint around home.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceDefaults {
    /// rad (or m for prismatic joints).
    pub amplitude: f64,
    /// Hz.
    pub frequency: f64,
}

/// Override of one joint's `<limit>`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitSpec {
    pub lower: Option<f64>,
    pub upper: Option<f64>,
    pub velocity: Option<f64>,
    pub effort: Option<f64>,
}

/// One robot of the registry.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotEntry {
    pub name: String,
    pub description: String,
    pub source: UrdfSource,
    /// Path relative to the source's directory.
    pub urdf: String,
    #[serde(default)]
    pub lock: BTreeMap<String, f64>,
    /// Home joint coordinates, one per moving joint in model order.
    pub home: Vec<f64>,
    pub reference: ReferenceDefaults,
    #[serde(default)]
    pub limits: BTreeMap<String, LimitSpec>,
    /// The closed-form model of this URDF, when the project has one: it runs without
    /// Python (Pinocchio is not needed for this robot).
    #[serde(default)]
    pub native: Option<NativeModel>,
    /// The directory `source = "project"` paths start from: that of the user registry file
    /// the entry comes from (`None`: the project's `robots/`).
    #[serde(skip)]
    pub base_dir: Option<PathBuf>,
}

/// A closed-form dynamics model of a project URDF.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum NativeModel {
    /// [`crate::LessonJoint`] with the URDF's inertia about the axis, 1 kg·m².
    #[serde(rename = "joint_1dof")]
    LessonJoint,
    /// [`crate::PlanarTwoLink::default`], the parameters of `planar_2link.urdf`.
    #[serde(rename = "planar_2link")]
    PlanarTwoLink,
}

impl RobotEntry {
    /// The URDF's path given example-robot-data's `robots/` directory (needed only for
    /// `source = "example-robot-data"`).
    pub fn urdf_path(&self, robot_data_dir: Option<&Path>) -> Result<PathBuf, RobotError> {
        match (self.source, &self.base_dir) {
            (UrdfSource::Project, Some(dir)) => Ok(dir.join(&self.urdf)),
            (UrdfSource::Project, None) => project_urdf(&self.urdf),
            (UrdfSource::ExampleRobotData, _) => match robot_data_dir {
                Some(dir) => Ok(dir.join(&self.urdf)),
                None => Err(RobotError::RobotDataNotFound {
                    robot: self.name.clone(),
                }),
            },
        }
    }

    /// Locked joints and limit overrides, as loader options.
    pub fn load_options(&self) -> LoadOptions {
        LoadOptions {
            locked: self.lock.iter().map(|(k, v)| (k.clone(), *v)).collect(),
            limit_overrides: self
                .limits
                .iter()
                .map(|(joint, spec)| LimitOverride {
                    joint: joint.clone(),
                    lower: spec.lower,
                    upper: spec.upper,
                    velocity: spec.velocity,
                    effort: spec.effort,
                })
                .collect(),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RegistryFile {
    robot: Vec<RobotEntry>,
}

/// The registry: robots by name, in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct Registry {
    robots: Vec<RobotEntry>,
}

impl Registry {
    /// The registry shipped with recede.
    pub fn builtin() -> Result<Self, RobotError> {
        Self::from_toml_str(BUILTIN_REGISTRY)
    }

    /// Parse a registry file's text.
    pub fn from_toml_str(text: &str) -> Result<Self, RobotError> {
        let file: RegistryFile = toml::from_str(text).map_err(|e| RobotError::Registry {
            message: e.to_string(),
        })?;
        let mut seen = std::collections::BTreeSet::new();
        for entry in &file.robot {
            if !seen.insert(entry.name.as_str()) {
                return Err(RobotError::Registry {
                    message: format!("robot `{}` is listed twice", entry.name),
                });
            }
            let r = &entry.reference;
            if !(r.amplitude.is_finite()
                && r.amplitude >= 0.0
                && r.frequency.is_finite()
                && r.frequency >= 0.0)
            {
                return Err(RobotError::Registry {
                    message: format!(
                        "robot `{}`: reference amplitude and frequency must be finite and >= 0",
                        entry.name
                    ),
                });
            }
            if entry.home.iter().any(|h| !h.is_finite()) {
                return Err(RobotError::Registry {
                    message: format!("robot `{}`: home must be finite", entry.name),
                });
            }
        }
        Ok(Self { robots: file.robot })
    }

    /// A user registry file: the format of the built-in one, its project URDFs relative to
    /// the file's directory.
    pub fn from_file(path: &Path) -> Result<Self, RobotError> {
        let error = |message: String| RobotError::UserRegistry {
            path: path.to_path_buf(),
            message,
        };
        let text = std::fs::read_to_string(path).map_err(|e| {
            error(match e.kind() {
                std::io::ErrorKind::NotFound => {
                    "file not found; check the path given to --registry or $RECEDE_REGISTRY".into()
                }
                _ => format!("cannot read it: {e}"),
            })
        })?;
        let mut registry = Self::from_toml_str(&text).map_err(|e| match e {
            RobotError::Registry { message } => error(message),
            other => other,
        })?;
        let dir = path
            .parent()
            .map(|d| std::fs::canonicalize(d).unwrap_or_else(|_| d.to_path_buf()));
        for entry in &mut registry.robots {
            entry.base_dir = Some(dir.clone().unwrap_or_default());
        }
        Ok(registry)
    }

    /// `self` with the entries of `user` over it: one of the same name replaces it (in its
    /// place), the others follow in their file order.
    pub fn merged(mut self, user: Self) -> Self {
        for entry in user.robots {
            match self.robots.iter_mut().find(|r| r.name == entry.name) {
                Some(slot) => *slot = entry,
                None => self.robots.push(entry),
            }
        }
        self
    }

    /// The registry in use: the built-in one with the user file `file` merged over it, else
    /// the one [`USER_REGISTRY_ENV`] names, if set and not empty.
    pub fn active(file: Option<&Path>) -> Result<Self, RobotError> {
        let builtin = Self::builtin()?;
        match Self::user_file(file) {
            Some(path) => Ok(builtin.merged(Self::from_file(&path)?)),
            None => Ok(builtin),
        }
    }

    /// The user registry file [`Self::active`] reads for `file`: `file`, else
    /// [`USER_REGISTRY_ENV`]'s.
    pub fn user_file(file: Option<&Path>) -> Option<PathBuf> {
        file.map(Path::to_path_buf).or_else(|| {
            std::env::var_os(USER_REGISTRY_ENV)
                .filter(|v| !v.is_empty())
                .map(PathBuf::from)
        })
    }

    /// All robots, in file order.
    pub fn robots(&self) -> &[RobotEntry] {
        &self.robots
    }

    /// The robot called `name`, or an error listing the known names.
    pub fn get(&self, name: &str) -> Result<&RobotEntry, RobotError> {
        self.robots
            .iter()
            .find(|r| r.name == name)
            .ok_or_else(|| RobotError::UnknownRobot {
                name: name.to_string(),
                known: self.robots.iter().map(|r| r.name.clone()).collect(),
            })
    }
}

/// The project's `robots/` directory (URDFs the project writes itself): the crate's
/// `robots/`, which in the repository links to the top-level `robots/`.
pub fn project_robots_dir() -> PathBuf {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/robots"));
    std::fs::canonicalize(&dir).unwrap_or(dir)
}

/// The URDFs the project writes itself, built into the library so that a binary moved away
/// from the source tree still has them.
const PROJECT_URDFS: [(&str, &str); 2] = [
    ("joint_1dof.urdf", include_str!("../robots/joint_1dof.urdf")),
    (
        "planar_2link.urdf",
        include_str!("../robots/planar_2link.urdf"),
    ),
];

/// The path of a project URDF: in the source tree when it is there, else written once from
/// the built-in copy to the temporary directory.
fn project_urdf(file: &str) -> Result<PathBuf, RobotError> {
    let in_tree = project_robots_dir().join(file);
    if in_tree.is_file() {
        return Ok(in_tree);
    }
    let Some((_, text)) = PROJECT_URDFS.iter().find(|(name, _)| *name == file) else {
        return Err(RobotError::FileNotFound { path: in_tree });
    };
    let dir = std::env::temp_dir().join("recede-robots");
    let path = dir.join(file);
    std::fs::create_dir_all(&dir)
        .and_then(|_| std::fs::write(&path, text))
        .map_err(|source| RobotError::Io {
            path: path.clone(),
            source,
        })?;
    Ok(path)
}

/// example-robot-data's `robots/` directory from `$RECEDE_ROBOT_DATA`, if set.
pub fn robot_data_dir_from_env() -> Option<PathBuf> {
    std::env::var_os(ROBOT_DATA_ENV)
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::model::RobotModel;

    /// The robots of the README's tables with their DOF, and the two project models (the
    /// lesson's 1-DOF joint, the planar 2-link arm).
    const README_ROBOTS: [(&str, usize); 11] = [
        ("panda", 7),
        ("ur3", 6),
        ("ur5", 6),
        ("ur10", 6),
        ("z1", 6),
        ("xarm7", 7),
        ("kinova", 6),
        ("talos_arm", 6),
        ("double_pendulum", 2),
        ("joint_1dof", 1),
        ("planar_2link", 2),
    ];

    #[test]
    fn builtin_registry_lists_the_readme_robots_with_their_dof() {
        let registry = Registry::builtin().unwrap();
        let mut names: Vec<&str> = registry.robots().iter().map(|r| r.name.as_str()).collect();
        names.sort_unstable();
        let mut want = README_ROBOTS.map(|(name, _)| name);
        want.sort_unstable();
        assert_eq!(names, want);
        let dir = Path::new("/erd/robots");
        for (name, dof) in README_ROBOTS {
            let entry = registry.get(name).unwrap();
            // One home coordinate per moving joint.
            assert_eq!(entry.home.len(), dof, "{name}: home {:?}", entry.home);
            let r = entry.reference;
            assert!(r.amplitude > 0.0 && r.frequency > 0.0, "{name}: {r:?}");
            match entry.source {
                UrdfSource::ExampleRobotData => {
                    // The description says the joint count the table gives.
                    let d = &entry.description;
                    assert!(
                        d.contains(&format!("{dof} joints"))
                            || d.contains(&format!("{dof} arm joints")),
                        "{name}: {d}"
                    );
                    assert_eq!(entry.urdf_path(Some(dir)).unwrap(), dir.join(&entry.urdf));
                    match entry.urdf_path(None) {
                        Err(RobotError::RobotDataNotFound { robot }) => assert_eq!(robot, name),
                        other => panic!("{name}: {other:?}"),
                    }
                }
                UrdfSource::Project => {
                    let path = entry.urdf_path(None).unwrap();
                    let model = RobotModel::from_urdf_file(&path, &entry.load_options()).unwrap();
                    assert_eq!(model.dof(), dof, "{name}: {}", path.display());
                }
            }
        }
        // README: the Panda demo has 7 arm joints with the fingers locked, and tracks a
        // 0.3 rad, 0.5 Hz sinusoid.
        let panda = registry.get("panda").unwrap();
        assert_eq!(
            panda.lock,
            BTreeMap::from([
                ("panda_finger_joint1".to_string(), 0.0),
                ("panda_finger_joint2".to_string(), 0.0)
            ])
        );
        assert_eq!(
            panda.reference,
            ReferenceDefaults {
                amplitude: 0.3,
                frequency: 0.5
            }
        );
    }

    /// The built-in copies of the project URDFs (what a binary away from the source tree
    /// loads) describe the models their docs give: the lesson's joint with `I = 1 kg·m²`
    /// about its axis, and the planar arm's masses, centers of mass and inertias.
    #[test]
    fn built_in_project_urdfs_are_the_documented_models() {
        let options = LoadOptions::default();
        let (_, text) = PROJECT_URDFS[0];
        let joint = RobotModel::from_urdf_str(text, &options).unwrap();
        assert_eq!(joint.joint_names(), ["joint"]);
        assert_eq!(joint.joints[0].axis, [0.0, 0.0, 1.0]);
        let body = joint.links[0].body;
        assert_eq!((body.mass, body.com), (1.0, [0.0; 3]));
        assert_eq!(body.inertia[2][2], 1.0);
        let (_, text) = PROJECT_URDFS[1];
        let arm = RobotModel::from_urdf_str(text, &options).unwrap();
        assert_eq!(arm.joint_names(), ["joint1", "joint2"]);
        assert_eq!(arm.body_masses(), [2.0, 1.5]);
        let bodies = [arm.links[0].body, arm.links[1].body];
        assert_eq!(bodies.map(|b| b.com[0]), [0.5, 0.4]);
        assert_eq!(bodies.map(|b| b.inertia[1][1]), [0.15, 0.09]);
        assert_eq!(arm.links[1].placement.translation, [1.0, 0.0, 0.0]);
        assert!(matches!(
            project_urdf("no_such_robot.urdf"),
            Err(RobotError::FileNotFound { path }) if path.ends_with("robots/no_such_robot.urdf")
        ));
    }

    #[test]
    fn unknown_robot_lists_known_names() {
        let registry = Registry::builtin().unwrap();
        match registry.get("pandaa") {
            Err(RobotError::UnknownRobot { name, known }) => {
                assert_eq!(name, "pandaa");
                // Every robot, in file order.
                let names: Vec<&str> = registry.robots().iter().map(|r| r.name.as_str()).collect();
                assert_eq!(known, names);
                assert_eq!(known.len(), README_ROBOTS.len());
            }
            other => panic!("expected UnknownRobot, got {other:?}"),
        }
    }

    #[test]
    fn malformed_registry_is_a_typed_error() {
        let entry = |name: &str, extra: &str| {
            format!(
                "[[robot]]\nname = '{name}'\ndescription = ''\nsource = 'project'\nurdf = ''\n\
                 home = [0.0]\nreference = {{ amplitude = 0.1, frequency = 1 }}\n{extra}"
            )
        };
        let message = |text: &str| match Registry::from_toml_str(text) {
            Err(RobotError::Registry { message }) => message,
            other => panic!("{text}: {other:?}"),
        };
        // The registry's own checks, word for word.
        assert_eq!(
            message(&format!("{}{}", entry("a", ""), entry("a", ""))),
            "robot `a` is listed twice"
        );
        assert_eq!(
            message(&entry("a", "").replace("amplitude = 0.1", "amplitude = -0.1")),
            "robot `a`: reference amplitude and frequency must be finite and >= 0"
        );
        assert_eq!(
            message(&entry("a", "").replace("frequency = 1", "frequency = inf")),
            "robot `a`: reference amplitude and frequency must be finite and >= 0"
        );
        assert_eq!(
            message(&entry("a", "").replace("home = [0.0]", "home = [nan]")),
            "robot `a`: home must be finite"
        );
        // TOML and schema errors: the message names the offending key or value.
        for (text, names) in [
            ("[[robot]]\nname = 1".to_string(), "integer `1`"),
            ("robot = []\nextra = 2".to_string(), "unknown field `extra`"),
            (
                entry("a", "").replace("'project'", "'nowhere'"),
                "unknown variant `nowhere`",
            ),
            (entry("a", "colour = 'red'"), "unknown field `colour`"),
        ] {
            let m = message(&text);
            assert!(m.contains(names), "{text}: {m}");
        }
    }

    #[test]
    fn a_user_file_is_merged_over_the_builtin_registry() {
        let dir = std::env::temp_dir().join(format!("recede-registry-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("mine.toml");
        std::fs::write(
            &file,
            "[[robot]]\nname = 'myarm'\ndescription = 'mine'\nsource = 'project'\n\
             urdf = 'arm/arm.urdf'\nhome = [0.1]\nreference = { amplitude = 0.2, frequency = 1 }\n\
             [[robot]]\nname = 'panda'\ndescription = 'replaced'\nsource = 'project'\n\
             urdf = '/abs/panda.urdf'\nhome = [0.0]\nreference = { amplitude = 0.1, frequency = 1 }\n",
        )
        .unwrap();
        let builtin = Registry::builtin().unwrap();
        let merged = builtin.clone().merged(Registry::from_file(&file).unwrap());
        // Same length plus the new entry; the replaced one keeps its place.
        assert_eq!(merged.robots().len(), builtin.robots().len() + 1);
        assert_eq!(merged.robots()[0].name, "panda");
        assert_eq!(merged.get("panda").unwrap().description, "replaced");
        assert_eq!(merged.robots().last().unwrap().name, "myarm");
        // Project paths start at the file's directory; absolute ones stay.
        let canonical = std::fs::canonicalize(&dir).unwrap();
        let mine = merged.get("myarm").unwrap();
        assert_eq!(
            mine.urdf_path(None).unwrap(),
            canonical.join("arm/arm.urdf")
        );
        assert_eq!(
            merged.get("panda").unwrap().urdf_path(None).unwrap(),
            PathBuf::from("/abs/panda.urdf")
        );
        assert_eq!(
            Registry::active(Some(&file)).unwrap().robots().len(),
            merged.robots().len()
        );
        // Errors name the file.
        let missing = dir.join("missing.toml");
        let message = Registry::from_file(&missing).unwrap_err().to_string();
        assert!(
            message.contains("missing.toml") && message.contains("not found"),
            "{message}"
        );
        std::fs::write(&file, "[[robot]]\nname = 'x'\n").unwrap();
        let message = Registry::from_file(&file).unwrap_err().to_string();
        assert!(
            message.contains("mine.toml") && message.contains("missing field"),
            "{message}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
