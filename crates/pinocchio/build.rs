//! Embeds the run-time search path of the libpython that pyo3 links against, so
//! binaries and tests find it without `LD_LIBRARY_PATH`.
fn main() {
    pyo3_build_config::use_pyo3_cfgs();
    let config = pyo3_build_config::get();
    if let Some(lib_dir) = config.lib_dir() {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib_dir}");
        // Dependents read this as DEP_RECEDE_PINOCCHIO_PYTHON_LIB_DIR.
        println!("cargo:python_lib_dir={lib_dir}");
    }
}
