//! The `recede` binary and tests embed the interpreter through recede-pinocchio:
//! put libpython's directory on their run-time search path.
fn main() {
    if let Ok(lib_dir) = std::env::var("DEP_RECEDE_PINOCCHIO_PYTHON_LIB_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib_dir}");
    }
}
