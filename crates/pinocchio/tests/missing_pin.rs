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
    match &err {
        PinocchioError::PackageMissing {
            package,
            venv: reported,
            ..
        } => {
            assert_eq!(*package, "pin");
            assert_eq!(
                reported,
                &std::fs::canonicalize(&venv).expect("venv exists")
            );
        }
        other => panic!("expected PackageMissing, got {other:?}"),
    }
    let msg = err.to_string();
    assert!(msg.contains("`pin`"), "{msg}");
    assert!(
        msg.contains("pip install -r python/requirements.txt"),
        "{msg}"
    );
    assert!(msg.contains("not `pinocchio`"), "{msg}");

    // The outcome is remembered: every later call fails the same way, without panicking.
    let again = PinocchioModel::from_urdf(Path::new("/any.urdf"), &[]).expect_err("no bridge");
    assert!(matches!(
        again,
        PinocchioError::PackageMissing { package: "pin", .. }
    ));

    let _ = std::fs::remove_dir_all(&venv);
}
