//! A venv without `pin` gives `PackageMissing` naming `pin` and the fix. Its own file: the
//! bridge's setup runs once per process, and this one must see the empty venv first.
use recede_pinocchio::{python_environment, PinocchioError, PinocchioModel};
use std::path::Path;
use std::process::Command;

#[test]
fn an_empty_venv_reports_the_missing_pin_package() {
    let venv = std::env::temp_dir().join(format!("recede-empty-venv-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&venv);
    // No packages at all (not even pip): `python3 -m venv` is what users run.
    let status = Command::new("python3")
        .args(["-m", "venv", "--without-pip"])
        .arg(&venv)
        .status()
        .expect("python3 runs");
    assert!(status.success(), "python3 -m venv failed");
    std::env::set_var("VIRTUAL_ENV", &venv);

    let err = python_environment().expect_err("pin is not installed in an empty venv");
    let canonical = std::fs::canonicalize(&venv).expect("venv exists");
    match &err {
        PinocchioError::PackageMissing {
            package,
            venv: reported,
            detail,
        } => {
            assert_eq!(*package, "pin");
            assert_eq!(reported, &canonical);
            // Asked for first: an empty venv lacks NumPy too, but `pin` is the fix to name.
            assert!(
                detail.starts_with("module `pinocchio` is not importable from "),
                "{detail}"
            );
        }
        other => panic!("expected PackageMissing, got {other:?}"),
    }
    let msg = err.to_string();
    assert!(
        msg.ends_with(&format!(
            "fix: `{}/bin/pip install -r python/requirements.txt` (Pinocchio's PyPI name is \
             `pin`, not `pinocchio`, which is an unrelated package)",
            canonical.display()
        )),
        "{msg}"
    );

    // The outcome is remembered: every later call fails the same way, without panicking.
    let again = PinocchioModel::from_urdf(Path::new("/any.urdf"), &[]).expect_err("no bridge");
    assert!(matches!(
        again,
        PinocchioError::PackageMissing { package: "pin", .. }
    ));

    let _ = std::fs::remove_dir_all(&venv);
}
