//! The Python environment: the venv is found, the pinned versions are the ones imported,
//! example-robot-data is located through its installed package.
mod common;

use recede_pinocchio::{example_robot_data_dir, python_environment, PinocchioModel};
use std::collections::HashMap;

/// `name==version` pins of python/requirements.txt.
fn pins() -> HashMap<String, String> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../python/requirements.txt");
    let text = std::fs::read_to_string(path).expect("python/requirements.txt");
    text.lines()
        .filter_map(|l| l.split('#').next())
        .filter_map(|l| l.trim().split_once("=="))
        .map(|(n, v)| (n.trim().to_lowercase(), v.trim().to_string()))
        .collect()
}

#[test]
fn the_venv_provides_the_pinned_pin_and_numpy() {
    let env = python_environment().expect("the project's venv is set up");
    let pins = pins();
    assert_eq!(Some(&env.pin_version), pins.get("pin"), "{env:?}");
    assert_eq!(Some(&env.numpy_version), pins.get("numpy"), "{env:?}");
    assert!(env.python_version.starts_with("3."), "{env:?}");
    // Packages come from the venv, not from the base interpreter.
    assert!(env.site_packages.starts_with(&env.venv), "{env:?}");
    assert!(env.pin_location.starts_with(&env.venv), "{env:?}");
    // Once per process: the same environment every time.
    assert!(std::ptr::eq(env, python_environment().expect("again")));
}

#[test]
fn example_robot_data_is_found_through_its_package() {
    let env = python_environment().expect("venv");
    let dir = example_robot_data_dir().expect("example-robot-data-loaders installed");
    assert!(dir.is_absolute() && dir.is_dir(), "{}", dir.display());
    assert!(
        dir.starts_with(&env.venv),
        "{} outside the venv",
        dir.display()
    );
    for arm in &common::ARMS {
        assert!(
            dir.join(arm.urdf).is_file(),
            "{} missing under {}",
            arm.urdf,
            dir.display()
        );
    }
}

#[test]
fn the_model_is_send_and_sync() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<PinocchioModel>();
    // And usable from another thread.
    let model = common::load(&common::UR5);
    let names = std::thread::spawn(move || model.joint_names().to_vec())
        .join()
        .expect("thread");
    assert_eq!(names.len(), 6);
}

#[test]
fn the_base_interpreter_site_packages_are_not_on_sys_path() {
    use pyo3::prelude::*;
    let env = python_environment().expect("venv");
    Python::attach(|py| {
        let sys_path: Vec<String> = py
            .import("sys")
            .unwrap()
            .getattr("path")
            .unwrap()
            .extract()
            .unwrap();
        let base: Vec<String> = py
            .import("site")
            .unwrap()
            .call_method0("getsitepackages")
            .unwrap()
            .extract()
            .unwrap();
        for b in &base {
            assert!(!sys_path.contains(b), "{b} is on sys.path: {sys_path:?}");
        }
        let venv = env.site_packages.to_string_lossy().into_owned();
        assert!(sys_path.contains(&venv), "{venv} missing from {sys_path:?}");
    });
}
