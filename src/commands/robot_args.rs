//! `--robot NAME | --urdf PATH [--lock NAME=VALUE,...]`, shared by the arm commands.
use clap::Args;
use recede::setup::{parse_locks, RobotSpec};
use std::path::PathBuf;

#[derive(Debug, Clone, Args)]
pub struct RobotArgs {
    /// A registry robot (see `recede robots`).
    #[arg(long, conflicts_with = "urdf", required_unless_present = "urdf")]
    pub robot: Option<String>,
    /// Any fixed-base URDF by path.
    #[arg(long, value_name = "PATH")]
    pub urdf: Option<PathBuf>,
    /// Joints to lock at a position [rad or m], as NAME=VALUE,...: of the URDF, or of the
    /// registry robot beyond those its entry locks.
    #[arg(long, value_name = "NAME=VALUE,...", value_parser = parse_lock_list, allow_hyphen_values = true)]
    pub lock: Option<Locks>,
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
}
