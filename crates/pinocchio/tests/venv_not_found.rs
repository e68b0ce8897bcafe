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
    assert!(msg.contains("/nonexistent/recede-venv-for-tests"), "{msg}");
    assert!(
        msg.contains("make venv") && msg.contains("VIRTUAL_ENV"),
        "{msg}"
    );
    assert!(matches!(
        example_robot_data_dir(),
        Err(PinocchioError::VenvNotFound { .. })
    ));
}
