//! The `recede` binary and tests embed the interpreter through recede-pinocchio:
//! put libpython's directory on their run-time search path. Built from a checkout, the
//! commit goes into `RECEDE_GIT_COMMIT` for the stamp of results.
use std::process::Command;

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    if let Ok(lib_dir) = std::env::var("DEP_RECEDE_PINOCCHIO_PYTHON_LIB_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib_dir}");
    }
    let git = |args: &[&str]| -> Option<String> {
        let out = Command::new("git")
            .arg("-C")
            .arg(env!("CARGO_MANIFEST_DIR"))
            .args(args)
            .output()
            .ok()?;
        let text = String::from_utf8(out.stdout).ok()?.trim().to_string();
        (out.status.success() && !text.is_empty()).then_some(text)
    };
    if let (Some(commit), Some(git_dir)) = (
        git(&["rev-parse", "HEAD"]),
        git(&["rev-parse", "--absolute-git-dir"]),
    ) {
        println!("cargo:rustc-env=RECEDE_GIT_COMMIT={commit}");
        // A new commit or checkout moves HEAD or a ref.
        for path in ["HEAD", "refs/heads", "packed-refs"] {
            let path = std::path::Path::new(&git_dir).join(path);
            if path.exists() {
                println!("cargo:rerun-if-changed={}", path.display());
            }
        }
    }
}
