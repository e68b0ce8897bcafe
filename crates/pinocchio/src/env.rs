//! The embedded interpreter: venv lookup, one-time setup, cached Python functions.
use crate::error::PinocchioError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyModule};
use std::ffi::{CString, OsString};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The bridge's Python module, embedded so binaries do not depend on the working directory.
const MODULE_SOURCE: &str = include_str!("recede_pin.py");

/// The project's venv, as seen from this crate's source tree.
const WORKSPACE_VENV: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../.venv");

/// The Python environment the bridge runs in, found and checked once per process.
#[derive(Debug, Clone)]
pub struct PythonEnvironment {
    /// The venv whose packages are used; `sys.prefix` of the host interpreter when
    /// [`Self::embedded`] is false.
    pub venv: PathBuf,
    /// Whether this process embeds the interpreter (the `recede` binary, Rust tests), as
    /// opposed to running inside the Python that imported the `recede` package, whose
    /// `sys.path` is used as it is.
    pub embedded: bool,
    /// `sys.executable`.
    pub python_executable: PathBuf,
    /// Its site-packages directory (added with `site.addsitedir`).
    pub site_packages: PathBuf,
    /// Version of the embedded CPython, e.g. `3.11.7`.
    pub python_version: String,
    /// `pinocchio.__version__` (PyPI package `pin`).
    pub pin_version: String,
    /// `numpy.__version__`.
    pub numpy_version: String,
    /// Where `import pinocchio` was loaded from.
    pub pin_location: PathBuf,
}

/// Cached Python callables: looked up once, called many times.
pub(crate) struct Bridge {
    pub(crate) env: PythonEnvironment,
    pub(crate) load_urdf: Py<PyAny>,
    pub(crate) finish_model: Py<PyAny>,
    pub(crate) with_mismatch: Py<PyAny>,
    pub(crate) neutral: Py<PyAny>,
    pub(crate) linearize_batch: Py<PyAny>,
    pub(crate) rnea_batch: Py<PyAny>,
    pub(crate) aba_batch: Py<PyAny>,
    pub(crate) crba_batch: Py<PyAny>,
    pub(crate) coriolis_batch: Py<PyAny>,
    pub(crate) gravity_batch: Py<PyAny>,
    pub(crate) integrate_batch: Py<PyAny>,
    pub(crate) difference_batch: Py<PyAny>,
    pub(crate) example_robot_data_dir: Py<PyAny>,
    // Pinocchio's own functions for single points: no Python frame in between.
    pub(crate) pin_rnea: Py<PyAny>,
    pub(crate) pin_aba: Py<PyAny>,
    pub(crate) pin_aba_derivatives: Py<PyAny>,
    pub(crate) pin_rnea_derivatives: Py<PyAny>,
    pub(crate) pin_crba: Py<PyAny>,
    pub(crate) pin_coriolis: Py<PyAny>,
    pub(crate) pin_gravity: Py<PyAny>,
}

static BRIDGE: OnceLock<Result<Bridge, PinocchioError>> = OnceLock::new();

/// Finds the venv, starts the interpreter, imports `pin` and NumPy — once per process.
///
/// The outcome, success or failure, is remembered: later calls return the same.
pub fn python_environment() -> Result<&'static PythonEnvironment, PinocchioError> {
    bridge().map(|b| &b.env)
}

pub(crate) fn bridge() -> Result<&'static Bridge, PinocchioError> {
    if let Some(done) = BRIDGE.get() {
        return done.as_ref().map_err(Clone::clone);
    }
    // SAFETY: Py_IsInitialized may be called at any time, with or without the GIL.
    let hosted = unsafe { pyo3::ffi::Py_IsInitialized() } != 0;
    let done = if hosted {
        // Inside a Python that imported us: another thread may hold the GIL and wait for
        // this initialization, so wait for it attached (the GIL is released while waiting).
        use pyo3::sync::OnceLockExt;
        Python::attach(|py| BRIDGE.get_or_init_py_attached(py, || init_in_python(py, None)))
    } else {
        BRIDGE.get_or_init(init_bridge)
    };
    done.as_ref().map_err(Clone::clone)
}

/// The directory holding example-robot-data's robots (`panda_description/`, `ur_description/`,
/// ...), asked from the installed `example_robot_data` package (`getModelPath`).
pub fn example_robot_data_dir() -> Result<PathBuf, PinocchioError> {
    example_robot_data_root("panda_description")
}

/// The absolute path of a file of example-robot-data, e.g.
/// `example_robot_data_file("ur_description/urdf/ur5_robot.urdf")`.
pub fn example_robot_data_file(subpath: &str) -> Result<PathBuf, PinocchioError> {
    let root = example_robot_data_root(subpath)?;
    Ok(root.join(subpath.trim_start_matches('/')))
}

fn example_robot_data_root(subpath: &str) -> Result<PathBuf, PinocchioError> {
    let bridge = bridge()?;
    let (status, value): (String, String) = Python::attach(|py| {
        bridge
            .example_robot_data_dir
            .bind(py)
            .call1((subpath,))
            .and_then(|r| r.extract())
            .map_err(|e| python_error(py, "example_robot_data.getModelPath", &e))
    })?;
    match status.as_str() {
        "ok" => {
            let dir = PathBuf::from(value);
            // getModelPath returns `<prefix>/lib/python3.11/site-packages/../../../share/...`.
            Ok(std::fs::canonicalize(&dir).unwrap_or(dir))
        }
        "missing" => Err(missing(&bridge.env, "example-robot-data-loaders", value)),
        _ => Err(PinocchioError::Python {
            context: format!("example_robot_data.getModelPath({subpath:?})"),
            message: value,
        }),
    }
}

/// A package the environment lacks, with the fix for how it runs.
fn missing(env: &PythonEnvironment, package: &'static str, detail: String) -> PinocchioError {
    if env.embedded {
        PinocchioError::PackageMissing {
            package,
            venv: env.venv.clone(),
            detail,
        }
    } else {
        PinocchioError::HostPackageMissing {
            package,
            python: env.python_executable.clone(),
            detail,
        }
    }
}

/// Converts a Python exception into [`PinocchioError::Python`].
pub(crate) fn python_error(_py: Python<'_>, context: &str, err: &PyErr) -> PinocchioError {
    PinocchioError::Python {
        context: context.to_owned(),
        message: err.to_string(),
    }
}

/// Where to look for the venv: an explicitly set `VIRTUAL_ENV` or `RECEDE_VENV` is the only
/// candidate; otherwise the workspace's `.venv`, then `./.venv`.
pub(crate) fn venv_candidates(
    virtual_env: Option<OsString>,
    recede_venv: Option<OsString>,
    workspace_venv: &Path,
    cwd: Option<PathBuf>,
) -> Vec<PathBuf> {
    let set = |v: Option<OsString>| v.filter(|s| !s.is_empty()).map(PathBuf::from);
    if let Some(p) = set(virtual_env) {
        return vec![p];
    }
    if let Some(p) = set(recede_venv) {
        return vec![p];
    }
    let mut out = vec![normalize(workspace_venv)];
    if let Some(cwd) = cwd {
        let local = cwd.join(".venv");
        if !out.contains(&local) {
            out.push(local);
        }
    }
    out
}

/// Resolves `..` for display and comparison when the path exists.
fn normalize(p: &Path) -> PathBuf {
    std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf())
}

pub(crate) fn find_venv(candidates: &[PathBuf]) -> Result<PathBuf, PinocchioError> {
    candidates
        .iter()
        .find(|p| p.is_dir())
        .map(|p| normalize(p))
        .ok_or_else(|| PinocchioError::VenvNotFound {
            tried: candidates.to_vec(),
        })
}

fn init_bridge() -> Result<Bridge, PinocchioError> {
    let candidates = venv_candidates(
        std::env::var_os("VIRTUAL_ENV"),
        std::env::var_os("RECEDE_VENV"),
        Path::new(WORKSPACE_VENV),
        std::env::current_dir().ok(),
    );
    let venv = find_venv(&candidates)?;
    // The bridge makes small calls from one control thread: BLAS worker threads would only
    // spin on the other cores between calls. A value the user set is kept.
    for var in ["OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"] {
        if std::env::var_os(var).is_none() {
            std::env::set_var(var, "1");
        }
    }
    Python::attach(|py| init_in_python(py, Some(venv)))
}

/// Sets the bridge up in `venv` (embedded), or with the host interpreter's `sys.path` as it
/// is (`None`: the `recede` Python package).
fn init_in_python(py: Python<'_>, venv: Option<PathBuf>) -> Result<Bridge, PinocchioError> {
    let ctx = |what: &str| format!("loading the bridge module python/recede_pin.py ({what})");
    let source = CString::new(MODULE_SOURCE).map_err(|e| PinocchioError::Python {
        context: ctx("source"),
        message: e.to_string(),
    })?;
    let module = PyModule::from_code(py, &source, c"python/recede_pin.py", c"recede_pin")
        .map_err(|e| python_error(py, &ctx("compile"), &e))?;

    let outcome = module
        .getattr("bootstrap")
        .and_then(|f| f.call1((venv.as_deref(),)))
        .map_err(|e| python_error(py, "setting up the venv (recede_pin.bootstrap)", &e))?;
    let outcome = outcome
        .cast_into::<PyDict>()
        .map_err(|e| PinocchioError::Python {
            context: "recede_pin.bootstrap".into(),
            message: format!("expected a dict: {e}"),
        })?;
    let get = |key: &str| -> String {
        outcome
            .get_item(key)
            .ok()
            .flatten()
            .and_then(|v| v.extract::<String>().ok())
            .unwrap_or_default()
    };
    let python_version = get("python");
    let embedded = venv.is_some();
    let python_executable = PathBuf::from(get("executable"));
    let venv = venv.unwrap_or_else(|| PathBuf::from(get("prefix")));
    let probe = PythonEnvironment {
        venv: venv.clone(),
        embedded,
        python_executable: python_executable.clone(),
        site_packages: PathBuf::new(),
        python_version: python_version.clone(),
        pin_version: String::new(),
        numpy_version: String::new(),
        pin_location: PathBuf::new(),
    };
    match get("status").as_str() {
        "ok" => {}
        "no_site_packages" => {
            let found: Vec<PathBuf> = outcome
                .get_item("found")
                .ok()
                .flatten()
                .and_then(|v| v.extract::<Vec<String>>().ok())
                .unwrap_or_default()
                .into_iter()
                .map(PathBuf::from)
                .collect();
            return Err(PinocchioError::SitePackagesNotFound {
                venv,
                python: python_version,
                found,
            });
        }
        "missing" => {
            let package = match get("package").as_str() {
                "numpy" => "numpy",
                _ => "pin",
            };
            return Err(missing(&probe, package, get("detail")));
        }
        "wrong" => {
            return Err(PinocchioError::WrongPackage {
                package: "pin",
                found: get("found"),
            })
        }
        other => {
            return Err(PinocchioError::Python {
                context: "recede_pin.bootstrap".into(),
                message: format!("unexpected status {other:?}"),
            })
        }
    }
    let env = PythonEnvironment {
        venv,
        embedded,
        python_executable,
        site_packages: PathBuf::from(get("site_packages")),
        python_version,
        pin_version: get("pin_version"),
        numpy_version: get("numpy_version"),
        pin_location: PathBuf::from(get("pin_file")),
    };

    let func = |name: &str| -> Result<Py<PyAny>, PinocchioError> {
        module
            .getattr(name)
            .map(Bound::unbind)
            .map_err(|e| python_error(py, &ctx(name), &e))
    };
    let pin = module
        .getattr("pin")
        .map_err(|e| python_error(py, &ctx("pin"), &e))?;
    let pin_func = |name: &str| -> Result<Py<PyAny>, PinocchioError> {
        pin.getattr(name)
            .map(Bound::unbind)
            .map_err(|e| python_error(py, &format!("looking up pinocchio.{name}"), &e))
    };
    Ok(Bridge {
        env,
        load_urdf: func("load_urdf")?,
        finish_model: func("finish_model")?,
        with_mismatch: func("with_mismatch")?,
        neutral: func("neutral")?,
        linearize_batch: func("linearize_batch")?,
        rnea_batch: func("rnea_batch")?,
        aba_batch: func("aba_batch")?,
        crba_batch: func("crba_batch")?,
        coriolis_batch: func("coriolis_batch")?,
        gravity_batch: func("gravity_batch")?,
        integrate_batch: func("integrate_batch")?,
        difference_batch: func("difference_batch")?,
        example_robot_data_dir: func("example_robot_data_dir")?,
        pin_rnea: pin_func("rnea")?,
        pin_aba: pin_func("aba")?,
        pin_aba_derivatives: pin_func("computeABADerivatives")?,
        pin_rnea_derivatives: pin_func("computeRNEADerivatives")?,
        pin_crba: pin_func("crba")?,
        pin_coriolis: pin_func("computeCoriolisMatrix")?,
        pin_gravity: pin_func("computeGeneralizedGravity")?,
    })
}

/// Runs `function` of the Python module `source` (compiled as `file`, named `module`) in the
/// bridge's environment, with the keyword arguments of the JSON object `arguments`, and
/// returns its result as JSON: for Python work beside the dynamics (the 3D replay) that
/// needs the venv's packages but no model.
pub fn call_python_json(
    source: &str,
    file: &str,
    module: &str,
    function: &str,
    arguments: &str,
) -> Result<String, PinocchioError> {
    bridge()?;
    let context = format!("{module}.{function} ({file})");
    let text = |what: &str, s: &str| {
        CString::new(s).map_err(|e| PinocchioError::Python {
            context: format!("{context}: {what}"),
            message: e.to_string(),
        })
    };
    let (source, file_c, module_c) = (
        text("source", source)?,
        text("file name", file)?,
        text("module name", module)?,
    );
    Python::attach(|py| {
        let run = || -> PyResult<String> {
            let json = py.import("json")?;
            let kwargs = json
                .call_method1("loads", (arguments,))?
                .cast_into::<PyDict>()?;
            let module = PyModule::from_code(py, &source, &file_c, &module_c)?;
            let result = module.getattr(function)?.call((), Some(&kwargs))?;
            json.call_method1("dumps", (result,))?.extract()
        };
        run().map_err(|e| python_error(py, &context, &e))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_explicit_virtual_env_is_the_only_candidate() {
        let c = venv_candidates(
            Some("/a".into()),
            Some("/b".into()),
            Path::new("/w/.venv"),
            Some("/c".into()),
        );
        assert_eq!(c, vec![PathBuf::from("/a")]);
    }

    #[test]
    fn recede_venv_comes_before_the_defaults() {
        let c = venv_candidates(
            Some("".into()),
            Some("/b".into()),
            Path::new("/w/.venv"),
            None,
        );
        assert_eq!(c, vec![PathBuf::from("/b")]);
    }

    #[test]
    fn defaults_are_the_workspace_then_the_working_directory() {
        let c = venv_candidates(
            None,
            None,
            Path::new("/nonexistent-w/.venv"),
            Some("/c".into()),
        );
        assert_eq!(
            c,
            vec![
                PathBuf::from("/nonexistent-w/.venv"),
                PathBuf::from("/c/.venv")
            ]
        );
    }

    #[test]
    fn missing_venvs_are_all_reported() {
        let tried = vec![
            PathBuf::from("/nonexistent-1"),
            PathBuf::from("/nonexistent-2"),
        ];
        match find_venv(&tried) {
            Err(PinocchioError::VenvNotFound { tried: t }) => assert_eq!(t, tried),
            other => panic!("expected VenvNotFound, got {other:?}"),
        }
    }

    /// The default venv is the one `make venv` creates: `.venv` at the workspace root,
    /// beside `Cargo.lock`, the Makefile and `python/requirements.txt`.
    #[test]
    fn the_workspace_venv_is_the_one_make_venv_creates() {
        let root = Path::new(WORKSPACE_VENV)
            .parent()
            .expect("a path with a parent");
        assert_eq!(
            Path::new(WORKSPACE_VENV).file_name(),
            Some(".venv".as_ref())
        );
        let read = |file: &str| {
            std::fs::read_to_string(root.join(file))
                .unwrap_or_else(|e| panic!("{}: {e}", root.join(file).display()))
        };
        assert!(read("Cargo.toml").contains("\n[workspace]\n"));
        assert!(root.join("Cargo.lock").is_file());
        assert!(read("python/requirements.txt").contains("\npin=="));
        let makefile = read("Makefile");
        assert!(
            makefile
                .lines()
                .any(|l| l.split_whitespace().collect::<String>() == "VENV:=.venv"),
            "the Makefile's venv is not .venv"
        );
    }

    /// Every function `init_in_python` looks up in the embedded module is defined there.
    #[test]
    fn the_embedded_module_defines_the_functions_the_bridge_calls() {
        for name in [
            "bootstrap",
            "load_urdf",
            "finish_model",
            "with_mismatch",
            "neutral",
            "linearize_batch",
            "rnea_batch",
            "aba_batch",
            "crba_batch",
            "coriolis_batch",
            "gravity_batch",
            "integrate_batch",
            "difference_batch",
            "example_robot_data_dir",
        ] {
            assert!(
                MODULE_SOURCE.contains(&format!("\ndef {name}(")),
                "python/recede_pin.py defines no top-level `{name}`"
            );
        }
        // `pin` is the module global the Pinocchio functions are looked up on.
        assert!(MODULE_SOURCE.contains("\npin = None\n"));
    }
}
