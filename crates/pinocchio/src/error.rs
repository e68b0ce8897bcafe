//! The error type of recede-pinocchio.
use recede_robot::{DynamicsError, JointKind};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Everything that can go wrong between Rust, the embedded Python and Pinocchio.
///
/// Every message says what is wrong and how to fix it. Python exceptions never unwind
/// into Rust: they arrive here as [`PinocchioError::Python`].
#[derive(Debug, Clone, Error)]
#[non_exhaustive]
pub enum PinocchioError {
    /// No venv at any of the places looked at (see the crate docs for the order).
    #[error(
        "no Python venv found (tried {}); fix: run `make venv` (creates .venv from \
         python/requirements.txt) or set VIRTUAL_ENV (or RECEDE_VENV) to a venv with `pin` installed",
        show_paths(tried)
    )]
    VenvNotFound { tried: Vec<PathBuf> },

    /// The venv was made for another Python than the one embedded here.
    #[error(
        "the venv {} has no site-packages for the embedded Python {python} (found: {}); fix: \
         recreate it with python{} -m venv and `pip install -r python/requirements.txt`",
        venv.display(), show_paths(found), major_minor(python)
    )]
    SitePackagesNotFound {
        venv: PathBuf,
        python: String,
        found: Vec<PathBuf>,
    },

    /// A required Python package is not installed in the venv.
    #[error(
        "Python package `{package}` is missing from the venv {} ({detail}); fix: `{} install -r \
         python/requirements.txt`{}",
        venv.display(), pip(venv).display(), package_hint(package)
    )]
    PackageMissing {
        package: &'static str,
        venv: PathBuf,
        detail: String,
    },

    /// A required Python package is not importable from the interpreter that imported
    /// `recede` (the Python package: no venv of its own).
    #[error(
        "Python package `{package}` is not importable from {} ({detail}); fix: `{} -m pip \
         install {}`{}",
        python.display(), python.display(), pinned(package), package_hint(package)
    )]
    HostPackageMissing {
        package: &'static str,
        /// `sys.executable` of the host interpreter.
        python: PathBuf,
        detail: String,
    },

    /// `import pinocchio` found something that is not Pinocchio.
    #[error(
        "`import pinocchio` loaded {found}, which is not Pinocchio (no `buildModelFromUrdf`): the \
         PyPI package `pinocchio` is unrelated; fix: `pip uninstall pinocchio` and \
         `pip install -r python/requirements.txt` (Pinocchio's PyPI name is `{package}`)"
    )]
    WrongPackage {
        package: &'static str,
        found: String,
    },

    /// A Python or Pinocchio exception; `message` is the traceback's last line.
    #[error("{context}: {message}")]
    Python { context: String, message: String },

    /// A joint type the bridge does not handle (fixed-base arms: revolute, prismatic,
    /// continuous).
    #[error(
        "joint `{joint}` has Pinocchio type {kind}, which recede does not support (revolute, \
         prismatic and continuous joints only); fix: lock it or use a fixed-base arm"
    )]
    UnsupportedJoint { joint: String, kind: String },

    /// A joint to lock is not in the model.
    #[error("cannot lock joint `{joint}`: no such joint in the URDF (joints: {})", known.join(", "))]
    UnknownJoint { joint: String, known: Vec<String> },

    /// The same joint is locked twice.
    #[error("joint `{joint}` is locked twice; fix: list it once")]
    DuplicateLock { joint: String },

    /// The joint lists of the URDF model and of Pinocchio differ in length.
    #[error(
        "the URDF model has {urdf} moving joints but Pinocchio has {pinocchio} ([{}] vs [{}]); \
         fix: lock the same joints on both sides",
        urdf_names.join(", "), pinocchio_names.join(", ")
    )]
    JointCountMismatch {
        urdf: usize,
        pinocchio: usize,
        urdf_names: Vec<String>,
        pinocchio_names: Vec<String>,
    },

    /// The joint orders of the URDF model and of Pinocchio differ.
    #[error(
        "joint {index} is `{urdf}` in the URDF model but `{pinocchio}` in Pinocchio; the two \
         must list the moving joints in the same (depth-first) order"
    )]
    JointMismatch {
        index: usize,
        urdf: String,
        pinocchio: String,
    },

    /// A joint is of a different kind in the URDF model and in Pinocchio.
    #[error("joint `{joint}` is {urdf:?} in the URDF model but {pinocchio:?} in Pinocchio")]
    JointKindMismatch {
        joint: String,
        urdf: JointKind,
        pinocchio: JointKind,
    },

    /// An input has the wrong size; `point` is the batch index where there is one.
    #[error("{what}{}: expected length {expected}, got {got}", at_point(point))]
    DimensionMismatch {
        what: &'static str,
        point: Option<usize>,
        expected: usize,
        got: usize,
    },

    /// An input holds NaN or infinity.
    #[error(
        "{what}{} contains a non-finite value at index {index}",
        at_point(point)
    )]
    NonFinite {
        what: &'static str,
        point: Option<usize>,
        index: usize,
    },

    /// A matrix that must be symmetric positive definite is not (to working precision).
    #[error(
        "{what} is not positive definite (Cholesky pivot {pivot} is not > 0): check the \
         URDF's link masses and inertias"
    )]
    NotPositiveDefinite { what: &'static str, pivot: usize },

    /// Pinocchio returned NaN or infinity (the state left the model's domain).
    #[error("{what}{} produced a non-finite result", at_point(point))]
    NonFiniteResult {
        what: &'static str,
        point: Option<usize>,
    },

    /// A scalar argument outside its domain.
    #[error("{what} = {} is invalid: it must be {requirement}", recede_robot::display::Num(*.value))]
    InvalidParameter {
        what: &'static str,
        value: f64,
        requirement: &'static str,
    },
}

fn show_paths(paths: &[PathBuf]) -> String {
    if paths.is_empty() {
        return "none".to_owned();
    }
    paths
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

fn major_minor(version: &str) -> String {
    version.split('.').take(2).collect::<Vec<_>>().join(".")
}

fn pip(venv: &Path) -> PathBuf {
    venv.join("bin").join("pip")
}

/// The versions `python/requirements.txt` pins (a test keeps the two the same).
pub(crate) const PINNED: &[(&str, &str)] = &[
    ("pin", "4.1.0"),
    ("numpy", "2.4.6"),
    ("example-robot-data-loaders", "5.0.0"),
];

/// `package==version` as the project pins it.
fn pinned(package: &str) -> String {
    match PINNED.iter().find(|(name, _)| *name == package) {
        Some((name, version)) => format!("{name}=={version}"),
        None => package.to_owned(),
    }
}

fn package_hint(package: &str) -> &'static str {
    match package {
        "pin" => {
            " (Pinocchio's PyPI name is `pin`, not `pinocchio`, which is an unrelated package)"
        }
        "example-robot-data-loaders" => {
            " (`example-robot-data-loaders` provides `import example_robot_data` and its URDFs)"
        }
        _ => "",
    }
}

fn at_point(point: &Option<usize>) -> String {
    match point {
        Some(k) => format!(" (point {k})"),
        None => String::new(),
    }
}

/// Structured variants go to their [`DynamicsError`] twins when nothing is lost (single
/// points); everything else travels as [`DynamicsError::Backend`], from which
/// `downcast_ref::<PinocchioError>()` recovers it.
impl From<PinocchioError> for DynamicsError {
    fn from(err: PinocchioError) -> Self {
        match err {
            PinocchioError::DimensionMismatch {
                what,
                point: None,
                expected,
                got,
            } => DynamicsError::DimensionMismatch {
                what,
                expected,
                got,
            },
            PinocchioError::NonFinite {
                what,
                point: None,
                index,
            } => DynamicsError::NonFinite { what, index },
            PinocchioError::NonFiniteResult { what, point: None } => {
                DynamicsError::NonFiniteResult { what }
            }
            PinocchioError::InvalidParameter {
                what,
                value,
                requirement,
            } => DynamicsError::OutOfRange {
                what,
                value,
                requirement,
            },
            other => DynamicsError::Backend(Box::new(other)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn package_missing_names_pin_and_the_fix() {
        let err = PinocchioError::PackageMissing {
            package: "pin",
            venv: PathBuf::from("/x/.venv"),
            detail: "not importable".into(),
        };
        assert_eq!(
            err.to_string(),
            "Python package `pin` is missing from the venv /x/.venv (not importable); fix: \
             `/x/.venv/bin/pip install -r python/requirements.txt` (Pinocchio's PyPI name is \
             `pin`, not `pinocchio`, which is an unrelated package)"
        );
    }

    #[test]
    fn single_point_errors_keep_their_structure_through_the_trait() {
        let e: DynamicsError = PinocchioError::DimensionMismatch {
            what: "q",
            point: None,
            expected: 7,
            got: 6,
        }
        .into();
        assert!(matches!(
            e,
            DynamicsError::DimensionMismatch {
                what: "q",
                expected: 7,
                got: 6
            }
        ));
        let e: DynamicsError = PinocchioError::NonFinite {
            what: "tau",
            point: None,
            index: 4,
        }
        .into();
        assert!(matches!(
            e,
            DynamicsError::NonFinite {
                what: "tau",
                index: 4
            }
        ));
        let e: DynamicsError = PinocchioError::NonFiniteResult {
            what: "pinocchio.aba",
            point: None,
        }
        .into();
        assert!(matches!(
            e,
            DynamicsError::NonFiniteResult {
                what: "pinocchio.aba"
            }
        ));
        let e: DynamicsError = PinocchioError::NonFinite {
            what: "v",
            point: Some(3),
            index: 1,
        }
        .into();
        match e {
            DynamicsError::Backend(b) => {
                let inner = b.downcast_ref::<PinocchioError>();
                assert!(matches!(
                    inner,
                    Some(PinocchioError::NonFinite {
                        what: "v",
                        point: Some(3),
                        index: 1
                    })
                ));
            }
            other => panic!("expected Backend, got {other:?}"),
        }
    }

    #[test]
    fn site_packages_message_names_the_python_to_use() {
        let err = PinocchioError::SitePackagesNotFound {
            venv: "/v".into(),
            python: "3.11.7".into(),
            found: vec!["/v/lib/python3.12/site-packages".into()],
        };
        assert_eq!(
            err.to_string(),
            "the venv /v has no site-packages for the embedded Python 3.11.7 (found: \
             /v/lib/python3.12/site-packages); fix: recreate it with python3.11 -m venv and \
             `pip install -r python/requirements.txt`"
        );
    }

    #[test]
    fn the_pinned_versions_are_those_of_the_requirements() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../python/requirements.txt");
        let Ok(text) = std::fs::read_to_string(path) else {
            return; // packaged alone, without the workspace
        };
        for (name, version) in PINNED {
            assert!(
                text.lines()
                    .any(|l| l.trim() == format!("{name}=={version}")),
                "python/requirements.txt does not pin {name}=={version}"
            );
        }
    }

    #[test]
    fn a_package_missing_from_the_host_names_the_pinned_install() {
        let err = PinocchioError::HostPackageMissing {
            package: "pin",
            python: PathBuf::from("/usr/bin/python3"),
            detail: "No module named 'pinocchio'".into(),
        };
        let text = err.to_string();
        assert!(
            text.contains("/usr/bin/python3 -m pip install pin==4.1.0"),
            "{text}"
        );
    }
}
