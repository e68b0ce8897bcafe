//! `recede track --out`: results are never lost or mixed, a failing run still leaves what it
//! made with the reason, and the run is refused up front when it cannot finish.
mod common;

use common::recede;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("recede-out-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn summary(dir: &Path) -> Value {
    let text = std::fs::read_to_string(dir.join("summary.json"))
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    serde_json::from_str(&text).unwrap()
}

/// The log's rows, read with the csv crate (quoted fields included).
fn csv_rows(dir: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let mut reader = csv::Reader::from_path(dir.join("track.csv")).unwrap();
    let header = reader.headers().unwrap().iter().map(String::from).collect();
    let rows = reader
        .records()
        .map(|r| r.unwrap().iter().map(String::from).collect())
        .collect();
    (header, rows)
}

/// A directory is consistent when its log, summary and plots are of one run.
fn assert_consistent(dir: &Path) {
    let s = summary(dir);
    let (header, rows) = csv_rows(dir);
    let steps = s["steps"].as_u64().unwrap() as usize;
    assert_eq!(
        rows.len(),
        steps,
        "track.csv and summary.json of different runs"
    );
    assert!(rows.iter().all(|r| r.len() == header.len()));
    if s["completed"] == true {
        assert_eq!(s["stopped"], Value::Null);
        // t of the last row is that of the summary's last step.
        let ts = s["ts"].as_f64().unwrap();
        let last: f64 = rows[steps - 1][0].parse().unwrap();
        assert!((last - (steps - 1) as f64 * ts).abs() < 1e-9);
    } else {
        assert_eq!(s["stopped"]["step"].as_u64().unwrap() as usize, steps);
    }
}

fn planar(out: &Path, duration: &str) -> Vec<String> {
    [
        "track",
        "--robot",
        "planar_2link",
        "--duration",
        duration,
        "--out",
        out.to_str().unwrap(),
    ]
    .map(String::from)
    .to_vec()
}

#[test]
fn out_that_holds_other_files_is_refused_before_the_run() {
    let root = scratch("foreign");
    std::fs::write(root.join("thesis.tex"), "mine").unwrap();
    // A run that would take minutes: refused at once, before any simulation.
    let (ok, _, stderr) = recede(&[
        "track",
        "--robot",
        "planar_2link",
        "--duration",
        "3000",
        "--out",
        root.to_str().unwrap(),
    ]);
    assert!(!ok);
    assert!(
        stderr.contains("thesis.tex") && stderr.contains("not a file of a run"),
        "{stderr}"
    );
    assert_eq!(
        std::fs::read_to_string(root.join("thesis.tex")).unwrap(),
        "mine"
    );
    let file = root.join("thesis.tex");
    let (ok, _, stderr) = recede(&[
        "track",
        "--robot",
        "planar_2link",
        "--out",
        file.to_str().unwrap(),
    ]);
    assert!(!ok);
    assert!(stderr.contains("is a file, not a directory"), "{stderr}");
}

#[test]
fn an_earlier_run_in_out_is_replaced_whole() {
    let root = scratch("replace");
    let out = root.join("run");
    let args = planar(&out, "1.0");
    let (ok, _, stderr) = recede(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(ok, "{stderr}");
    assert_eq!(summary(&out)["steps"], 200);
    // A shorter run writes no plots when it has no step to plot: nothing of the first remains.
    let args = planar(&out, "0.5");
    let (ok, _, stderr) = recede(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(ok, "{stderr}");
    assert_eq!(summary(&out)["steps"], 100);
    assert_consistent(&out);
    let left: Vec<_> = std::fs::read_dir(&root)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        left,
        vec![std::ffi::OsString::from("run")],
        "staging left behind"
    );
}

#[test]
fn two_concurrent_runs_on_one_out_never_mix() {
    let root = scratch("concurrent");
    let out = root.join("run");
    for round in 0..3 {
        let children: Vec<_> = ["0.6", "0.9"]
            .iter()
            .map(|duration| {
                Command::new(env!("CARGO_BIN_EXE_recede"))
                    .args(planar(&out, duration))
                    .stdout(Stdio::null())
                    .stderr(Stdio::piped())
                    .spawn()
                    .unwrap()
            })
            .collect();
        for child in children {
            let output = child.wait_with_output().unwrap();
            assert!(
                output.status.success(),
                "round {round}: {}",
                String::from_utf8_lossy(&output.stderr)
            );
        }
        assert_consistent(&out);
        let steps = summary(&out)["steps"].as_u64().unwrap();
        assert!(steps == 120 || steps == 180, "{steps}");
    }
    assert_eq!(
        std::fs::read_dir(&root).unwrap().count(),
        1,
        "staging left behind"
    );
}

#[test]
fn interrupt_at_any_moment_leaves_out_complete_or_marked_incomplete() {
    let root = scratch("interrupt");
    let mut interrupted = 0;
    // From right after the start to well into the loop.
    for (i, delay_ms) in [0u64, 30, 400, 1000, 2000].into_iter().enumerate() {
        let out = root.join(format!("run{i}"));
        let child = Command::new(env!("CARGO_BIN_EXE_recede"))
            .args(planar(&out, "400"))
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        // SAFETY: signals the child this test started.
        unsafe {
            libc::kill(child.id() as libc::pid_t, libc::SIGINT);
        }
        let output = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            !output.status.success(),
            "an interrupted run reports success"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
        if out.exists() {
            assert_consistent(&out);
            let s = summary(&out);
            assert_eq!(s["completed"], false, "after {delay_ms} ms");
            assert_eq!(s["stopped"]["reason"], "interrupted");
            assert_eq!(output.status.code(), Some(130), "{stderr}");
            assert!(stderr.contains("interrupted at step"), "{stderr}");
            interrupted += 1;
        }
    }
    // The later signals reach the loop (the earliest may come before it starts: then the
    // process ends with nothing written).
    assert!(
        interrupted >= 2,
        "{interrupted} of 5 runs were interrupted in the loop"
    );
    // Only the run directories: a killed run leaves no visible partial directory.
    for entry in std::fs::read_dir(&root).unwrap() {
        let name = entry.unwrap().file_name().to_string_lossy().into_owned();
        assert!(name.starts_with("run") || name.starts_with('.'), "{name}");
    }
}

#[test]
fn diverging_closed_loop_is_named_and_its_log_kept() {
    let root = scratch("diverged");
    let out = root.join("run");
    // A plant with 1 % of the model's masses: every torque flings it.
    let (ok, _, stderr) = recede(&[
        "track",
        "--robot",
        "planar_2link",
        "--mismatch",
        "0.01",
        "--duration",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!ok, "a diverging run succeeded");
    assert!(stderr.contains("closed loop diverged at step"), "{stderr}");
    assert!(stderr.contains("joint "), "{stderr}");
    assert!(
        !stderr.contains("non-finite result"),
        "reported as a backend failure: {stderr}"
    );
    let s = summary(&out);
    assert_eq!(s["completed"], false);
    assert_eq!(s["stopped"]["reason"], "diverged");
    assert_consistent(&out);
    assert!(s["steps"].as_u64().unwrap() < 100);
}

#[test]
fn joint_names_that_need_quoting_keep_the_columns() {
    let root = scratch("quoting");
    let urdf = std::fs::read_to_string(common::repo().join("robots/planar_2link.urdf")).unwrap();
    let urdf = urdf
        .replace("\"joint1\"", "\"j,1\"")
        .replace("\"joint2\"", "\"j&#10;&quot;2\"");
    assert!(
        urdf.contains("j,1"),
        "the planar URDF names its joints joint1, joint2"
    );
    let file = root.join("quoted.urdf");
    std::fs::write(&file, urdf).unwrap();
    let out = root.join("run");
    let (ok, _, stderr) = recede(&[
        "track",
        "--urdf",
        file.to_str().unwrap(),
        "--duration",
        "0.2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    let (header, rows) = csv_rows(&out);
    assert!(header.contains(&"q_j,1".to_string()), "{header:?}");
    assert!(header.contains(&"u_j\n\"2".to_string()), "{header:?}");
    assert_eq!(header.len(), 1 + 5 * 2 + 6);
    assert_consistent(&out);
    assert_eq!(rows.len(), 40);
}

#[test]
fn a_run_larger_than_the_memory_budget_is_refused_up_front() {
    let output = Command::new(env!("CARGO_BIN_EXE_recede"))
        .args(["track", "--robot", "planar_2link", "--duration", "500"])
        .env("RECEDE_MAX_MEMORY_GIB", "0.01")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(
        stderr.contains("needs about") && stderr.contains("--duration"),
        "{stderr}"
    );
}

#[test]
fn lock_with_a_registry_robot_locks_further_joints() {
    let (ok, stdout, stderr) = recede(&[
        "track",
        "--robot",
        "panda",
        "--lock",
        "panda_joint7=0.3",
        "--duration",
        "0.05",
        "--json",
    ]);
    assert!(ok, "{stderr}");
    let s: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(s["dof"], 6);
    assert!(!s["joint_names"]
        .as_array()
        .unwrap()
        .iter()
        .any(|n| n == "panda_joint7"));
    // A joint the registry locks already, and one that does not exist: refused.
    let (ok, _, stderr) = recede(&[
        "track",
        "--robot",
        "panda",
        "--lock",
        "panda_finger_joint1=0.01",
        "--duration",
        "0.05",
    ]);
    assert!(!ok);
    assert!(
        stderr.contains("locked by the registry already"),
        "{stderr}"
    );
    let (ok, _, stderr) = recede(&[
        "track",
        "--robot",
        "panda",
        "--lock",
        "no_such_joint=0",
        "--duration",
        "0.05",
    ]);
    assert!(!ok);
    assert!(stderr.contains("no_such_joint"), "{stderr}");
}

/// A serial chain of `n` revolute joints.
fn chain_urdf(n: usize) -> String {
    let inertial = |mass: f64| {
        format!(
            r#"<inertial><origin xyz="0.05 0 0"/><mass value="{mass}"/><inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>"#
        )
    };
    let mut urdf = format!(
        "<?xml version=\"1.0\"?>\n<robot name=\"chain\">\n<link name=\"l0\">{}</link>\n",
        inertial(1.0)
    );
    for i in 1..=n {
        urdf += &format!(
            "<link name=\"l{i}\">{}</link>\n<joint name=\"j{i}\" type=\"revolute\"><parent link=\"l{}\"/><child link=\"l{i}\"/><origin xyz=\"0.1 0 0\"/><axis xyz=\"0 0 1\"/><limit lower=\"-3\" upper=\"3\" velocity=\"10\" effort=\"100\"/></joint>\n",
            inertial(0.1),
            i - 1
        );
    }
    urdf + "</robot>\n"
}

/// pinocchio.Data holds eight nv³ tensors: 64 nv³ bytes, 110 MB at 120 joints, refused
/// against a 50 MB budget before Pinocchio allocates it.
#[test]
fn a_pinocchio_model_beyond_the_memory_budget_is_refused_before_it_is_built() {
    let root = scratch("pinocchio-memory");
    let file = root.join("chain120.urdf");
    std::fs::write(&file, chain_urdf(120)).unwrap();
    for command in ["linearize", "track"] {
        let output = Command::new(env!("CARGO_BIN_EXE_recede"))
            .args([command, "--urdf", file.to_str().unwrap()])
            .env("RECEDE_MAX_MEMORY_GIB", "0.05")
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{command}");
        assert!(
            stderr.contains("Pinocchio's data for 120 joints alone takes 0.103 GiB per model"),
            "{command}: {stderr}"
        );
    }
}
