//! `--robot NAME | --urdf PATH [--lock NAME=VALUE,...] [--home Q,...] [--registry FILE]`,
//! shared by the arm commands.
use super::args::{parse_list_value, List};
use clap::Args;
use recede::setup::{load_with, parse_locks, LoadedRobot, RobotSpec, SetupError};
use recede_robot::{LimitOverride, Registry};
use std::path::PathBuf;

#[derive(Debug, Clone, Args)]
pub struct RobotArgs {
    /// A registry robot (see `recede robots`; with --registry, the user's too).
    #[arg(
        long,
        conflicts_with = "urdf",
        required_unless_present = "urdf",
        help_heading = "Model"
    )]
    pub robot: Option<String>,
    /// Any fixed-base URDF by path.
    #[arg(long, value_name = "PATH", help_heading = "Model")]
    pub urdf: Option<PathBuf>,
    /// Joints to lock at a position [rad or m], as NAME=VALUE,...: of the URDF, or of the
    /// registry robot beyond those its entry locks.
    #[arg(long, value_name = "NAME=VALUE,...", value_parser = parse_lock_list, allow_hyphen_values = true, help_heading = "Model")]
    pub lock: Option<Locks>,
    /// Home posture the references centre on, one coordinate per moving joint in model
    /// order [rad or m] (default: the registry's; for --urdf 0 where that leaves room to
    /// move, else mid-range).
    #[arg(long, value_name = "Q,...", value_parser = parse_list_value, allow_hyphen_values = true, help_heading = "Model")]
    pub home: Option<List>,
    /// A registry file of one's own robots, in the format of robots/registry.toml, merged
    /// over the built-in registry (default: $RECEDE_REGISTRY, if set).
    #[arg(long, value_name = "FILE", help_heading = "Model")]
    pub registry: Option<PathBuf>,
}

/// `NAME=VALUE,...` as one flag value.
#[derive(Debug, Clone, PartialEq)]
pub struct Locks(pub Vec<(String, f64)>);

fn parse_lock_list(text: &str) -> Result<Locks, String> {
    parse_locks(text).map(Locks)
}

impl RobotArgs {
    pub fn spec(&self) -> RobotSpec {
        match (&self.robot, &self.urdf) {
            (Some(name), _) => match &self.lock {
                Some(Locks(locked)) if !locked.is_empty() => RobotSpec::NamedLocked {
                    name: name.clone(),
                    locked: locked.clone(),
                },
                _ => RobotSpec::Named(name.clone()),
            },
            (None, Some(path)) => RobotSpec::Urdf {
                path: path.clone(),
                locked: self.lock.clone().map(|l| l.0).unwrap_or_default(),
            },
            (None, None) => unreachable!("clap requires --robot or --urdf"),
        }
    }

    /// The registry the names are looked up in ([`Registry::active`]).
    pub fn registry(&self) -> Result<Registry, SetupError> {
        Ok(Registry::active(self.registry.as_deref())?)
    }

    /// The robot these flags name, with `overrides` of its limits and `--home`.
    pub fn load(&self, overrides: &[LimitOverride]) -> Result<LoadedRobot, SetupError> {
        let registry = match self.robot {
            Some(_) => self.registry()?,
            None => Registry::builtin()?,
        };
        let robot = load_with(&registry, &self.spec(), overrides)?;
        match &self.home {
            Some(List(home)) => robot.with_home(home),
            None => Ok(robot),
        }
    }
}
