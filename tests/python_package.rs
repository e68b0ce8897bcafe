//! The Python package's metadata agrees with the project's pins and build.
use std::path::Path;

fn read(path: &str) -> String {
    let full = Path::new(env!("CARGO_MANIFEST_DIR")).join(path);
    std::fs::read_to_string(&full).unwrap_or_else(|e| panic!("{}: {e}", full.display()))
}

/// `pip install ./python` installs the dependencies at the versions the venv pins.
#[test]
fn the_package_depends_on_the_pinned_versions() {
    let pyproject = read("python/pyproject.toml");
    let requirements = read("python/requirements.txt");
    let start = pyproject
        .find("dependencies = [")
        .expect("pyproject.toml declares dependencies");
    let block = &pyproject[start..start + pyproject[start..].find(']').expect("closing ]")];
    let declared: Vec<&str> = block
        .lines()
        .skip(1)
        .map(|l| l.trim().trim_end_matches(',').trim_matches('"'))
        .filter(|l| !l.is_empty())
        .collect();
    for package in [
        "numpy",
        "pin",
        "example-robot-data",
        "example-robot-data-loaders",
    ] {
        let pin = requirements
            .lines()
            .find(|l| l.split("==").next() == Some(package))
            .unwrap_or_else(|| panic!("requirements.txt does not pin {package}"));
        assert!(
            declared.contains(&pin),
            "pyproject.toml should depend on {pin}, declares {declared:?}"
        );
    }
    assert_eq!(declared.len(), 4, "unexpected dependencies {declared:?}");
}

/// The build backend the venv installs is the one pyproject.toml asks for, and maturin
/// builds the crate of the native module with its extension-module feature.
#[test]
fn maturin_builds_the_native_module_crate() {
    let pyproject = read("python/pyproject.toml");
    let requirements = read("python/requirements.txt");
    let maturin = requirements
        .lines()
        .find_map(|l| l.strip_prefix("maturin=="))
        .expect("requirements.txt pins maturin");
    assert!(pyproject.contains("build-backend = \"maturin\""));
    let minimum = pyproject
        .split("\"maturin>=")
        .nth(1)
        .and_then(|s| s.split(',').next())
        .expect("a maturin lower bound");
    assert!(
        maturin.starts_with(minimum),
        "requirements pin maturin {maturin}, pyproject asks for >= {minimum}"
    );
    assert!(pyproject.contains("manifest-path = \"../crates/python/Cargo.toml\""));
    assert!(pyproject.contains("module-name = \"recede._recede\""));
    let crate_toml = read("crates/python/Cargo.toml");
    assert!(crate_toml.contains("name = \"_recede\""));
    assert!(crate_toml.contains("extension-module = [\"pyo3/abi3-py310\"]"));
    assert!(pyproject.contains("features = [\"extension-module\"]"));
    assert!(pyproject.contains("requires-python = \">=3.10\""));
}
