//! `import pinocchio` finding something that is not Pinocchio (the unrelated PyPI package
//! `pinocchio`) gives `WrongPackage`. Its own file: setup runs once per process.
use recede_pinocchio::{python_environment, PinocchioError};
use std::process::Command;

#[test]
fn an_impostor_pinocchio_is_recognized() {
    let venv = std::env::temp_dir().join(format!("recede-impostor-venv-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&venv);
    let status = Command::new("python3")
        .args(["-m", "venv", "--without-pip"])
        .arg(&venv)
        .status()
        .expect("python3 runs");
    assert!(status.success(), "python3 -m venv failed");
    let lib = venv.join("lib");
    let site_packages = std::fs::read_dir(&lib)
        .expect("venv/lib")
        .filter_map(Result::ok)
        .map(|e| e.path().join("site-packages"))
        .find(|p| p.is_dir())
        .expect("site-packages");
    // Stand-ins: a `pinocchio` without Pinocchio's API, and a `numpy` that imports.
    for (module, source) in [
        ("pinocchio", "__version__ = '0.4.3'\n"),
        ("numpy", "__version__ = '0.0'\n"),
    ] {
        let dir = site_packages.join(module);
        std::fs::create_dir_all(&dir).expect("package dir");
        std::fs::write(dir.join("__init__.py"), source).expect("write");
    }
    std::env::set_var("VIRTUAL_ENV", &venv);

    let err = python_environment().expect_err("the impostor is not Pinocchio");
    match &err {
        PinocchioError::WrongPackage { package, found } => {
            assert_eq!(*package, "pin");
            let init = site_packages.join("pinocchio").join("__init__.py");
            assert_eq!(found, &format!("`pinocchio` 0.4.3 at {}", init.display()));
        }
        other => panic!("expected WrongPackage, got {other:?}"),
    }
    let msg = err.to_string();
    assert!(
        msg.ends_with(
            "fix: `pip uninstall pinocchio` and `pip install -r python/requirements.txt` \
             (Pinocchio's PyPI name is `pin`)"
        ),
        "{msg}"
    );
    let _ = std::fs::remove_dir_all(&venv);
}
