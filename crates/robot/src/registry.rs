//! The robot registry (`robots/registry.toml`): name → URDF, locked joints, home posture,
//! default tracking reference and per-joint limit overrides.
//!
//! URDFs of `source = "example-robot-data"` are found under example-robot-data's `robots/`
//! directory, which the caller supplies (the Pinocchio bridge asks the installed Python package;
//! `$RECEDE_ROBOT_DATA` overrides). URDFs of `source = "project"` live in this repository's
//! `robots/` directory.
use crate::error::RobotError;
use crate::urdf::{LimitOverride, LoadOptions};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The registry shipped with recede.
pub const BUILTIN_REGISTRY: &str = include_str!("../../../robots/registry.toml");

/// Environment variable naming example-robot-data's `robots/` directory.
pub const ROBOT_DATA_ENV: &str = "RECEDE_ROBOT_DATA";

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
}

impl RobotEntry {
    /// The URDF's path given example-robot-data's `robots/` directory (needed only for
    /// `source = "example-robot-data"`).
    pub fn urdf_path(&self, robot_data_dir: Option<&Path>) -> Result<PathBuf, RobotError> {
        match self.source {
            UrdfSource::Project => project_urdf(&self.urdf),
            UrdfSource::ExampleRobotData => match robot_data_dir {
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

/// This repository's `robots/` directory (URDFs the project writes itself).
pub fn project_robots_dir() -> PathBuf {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../robots"));
    std::fs::canonicalize(&dir).unwrap_or(dir)
}

/// The URDFs the project writes itself, built into the library so that a binary moved away
/// from the source tree still has them.
const PROJECT_URDFS: [(&str, &str); 2] = [
    (
        "joint_1dof.urdf",
        include_str!("../../../robots/joint_1dof.urdf"),
    ),
    (
        "planar_2link.urdf",
        include_str!("../../../robots/planar_2link.urdf"),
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

    #[test]
    fn builtin_registry_parses_and_lists_the_arms() {
        let registry = Registry::builtin().unwrap();
        for name in [
            "panda",
            "ur3",
            "ur5",
            "ur10",
            "z1",
            "xarm7",
            "kinova",
            "talos_arm",
            "double_pendulum",
            "joint_1dof",
            "planar_2link",
        ] {
            registry.get(name).unwrap();
        }
        assert_eq!(registry.get("panda").unwrap().home.len(), 7);
    }

    #[test]
    fn built_in_project_urdfs_equal_the_files() {
        for (file, text) in PROJECT_URDFS {
            let on_disk = std::fs::read_to_string(project_robots_dir().join(file)).unwrap();
            assert_eq!(on_disk, text, "{file}");
        }
        assert!(matches!(
            project_urdf("no_such_robot.urdf"),
            Err(RobotError::FileNotFound { .. })
        ));
    }

    #[test]
    fn unknown_robot_lists_known_names() {
        let registry = Registry::builtin().unwrap();
        match registry.get("pandaa") {
            Err(RobotError::UnknownRobot { name, known }) => {
                assert_eq!(name, "pandaa");
                assert!(known.iter().any(|k| k == "panda"));
            }
            other => panic!("expected UnknownRobot, got {other:?}"),
        }
    }

    #[test]
    fn malformed_registry_is_a_typed_error() {
        for text in ["[[robot]]\nname = 1", "robot = []\nextra = 2", "[[robot]]\nname='a'\ndescription=''\nsource='nowhere'\nurdf=''\nhome=[]\nreference={amplitude=0.1,frequency=1}"] {
            assert!(matches!(Registry::from_toml_str(text), Err(RobotError::Registry { .. })), "{text}");
        }
    }
}
