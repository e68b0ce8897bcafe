//! `recede track --html` and `recede replay DIR`: the 3D replay page of a run (its pictures
//! are checked in headless Chromium by python/tests/test_replay_cli.py).
mod common;

use common::recede;
use std::path::{Path, PathBuf};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("recede-replay-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The page holds the viewer and the scene (no address to fetch anything from), and
/// `recede replay` writes the same scene for the run afterwards.
#[test]
fn a_run_with_html_writes_a_self_contained_replay() {
    let dir = scratch("track");
    let run = dir.join("run");
    let (ok, stdout, stderr) = recede(&[
        "track",
        "--robot",
        "panda",
        "--duration",
        "0.3",
        "--out",
        path(&run),
        "--html",
    ]);
    assert!(ok, "{stderr}");
    assert!(stdout.contains("replay.html"), "{stdout}");
    let page = std::fs::read_to_string(run.join("replay.html")).unwrap();
    // Meshes inlined: the Panda's page is megabytes, and loads nothing from a network.
    assert!(page.len() > 1_000_000, "{} bytes", page.len());
    assert!(page.contains("MeshCat"), "no viewer in the page");
    for remote in ["src=\"http", "href=\"http", "src='http"] {
        assert!(!page.contains(remote), "the page loads {remote}…");
    }

    let (ok, stdout, stderr) = recede(&[
        "replay",
        path(&run),
        "--html",
        path(&dir.join("again.html")),
    ]);
    assert!(ok, "{stderr}");
    assert!(stdout.contains("the URDF's meshes"), "{stdout}");
    assert!(stdout.contains("frames over 0.295 s"), "{stdout}");
    let again = std::fs::read_to_string(dir.join("again.html")).unwrap();
    assert!(again.len() > 1_000_000);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A directory that is no run, and a run whose log is gone, are errors that say so.
#[test]
fn replay_refuses_what_is_no_run() {
    let dir = scratch("errors");
    let (ok, _, stderr) = recede(&["replay", path(&dir)]);
    assert!(!ok);
    assert!(
        stderr.contains("is no run directory of `recede track --out`"),
        "{stderr}"
    );
    let run = dir.join("run");
    let (ok, _, stderr) = recede(&[
        "track",
        "--robot",
        "planar_2link",
        "--duration",
        "0.05",
        "--out",
        path(&run),
    ]);
    assert!(ok, "{stderr}");
    std::fs::remove_file(run.join("track.csv")).unwrap();
    let (ok, _, stderr) = recede(&["replay", path(&run)]);
    assert!(!ok && stderr.contains("track.csv"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!run.join("replay.html").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}
