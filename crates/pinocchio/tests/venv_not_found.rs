//! An explicitly set `VIRTUAL_ENV` that does not exist gives `VenvNotFound` (no silent
//! fallback to another venv). Its own file: setup runs once per process.
use recede_pinocchio::{example_robot_data_dir, python_environment, PinocchioError};
use std::path::PathBuf;

#[test]
fn a_nonexistent_virtual_env_is_reported_with_the_fix() {
    let missing = PathBuf::from("/nonexistent/recede-venv-for-tests");
    std::env::set_var("VIRTUAL_ENV", &missing);
    let err = python_environment().expect_err("the venv does not exist");
    match &err {
        PinocchioError::VenvNotFound { tried } => assert_eq!(tried, &vec![missing.clone()]),
        other => panic!("expected VenvNotFound, got {other:?}"),
    }
    let msg = err.to_string();
    assert!(
        msg.starts_with("no Python venv found (tried /nonexistent/recede-venv-for-tests); "),
        "{msg}"
    );
    assert!(
        msg.ends_with(
            "fix: run `make venv` (creates .venv from python/requirements.txt) or set \
             VIRTUAL_ENV (or RECEDE_VENV) to a venv with `pin` installed"
        ),
        "{msg}"
    );
    // The outcome is remembered: later calls fail the same way.
    match example_robot_data_dir() {
        Err(PinocchioError::VenvNotFound { tried }) => assert_eq!(tried, vec![missing]),
        other => panic!("expected VenvNotFound, got {other:?}"),
    }
}
