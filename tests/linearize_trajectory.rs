//! `recede linearize --reference … --out F.npz`: the archive NumPy opens holds the stages of
//! `recede_track::linearize_trajectory` bit for bit; `.npy` headers as NumPy writes them; every
//! error of the trajectory flags.
mod common;

use common::{python, recede, recede_without_venv};
use recede::npz::{write_npz, Array};
use recede::setup::{dynamics, load, RobotSpec};
use recede::track::{reference_nominal_nodes, ReferenceKind, Scenario};
use recede_robot::Dynamics;
use serde_json::Value;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// Prints every array of the archive on stdin's path: shape, dtype, C-contiguity and the bytes
/// of its values (C order, little-endian here) as hex, so that nothing is re-encoded.
const NPZ_DUMP: &str = r#"
import json, sys
import numpy as np
out = {}
with np.load(sys.stdin.read().strip()) as z:
    for name in z.files:
        a = z[name]
        out[name] = {
            "shape": list(a.shape), "dtype": a.dtype.str,
            "c_contiguous": bool(a.flags["C_CONTIGUOUS"]), "hex": a.tobytes().hex(),
        }
print(json.dumps(out))
"#;

/// Runs `script` with `input` on stdin and parses its stdout as JSON.
fn python_json(script: &str, input: &str) -> Value {
    let mut child = Command::new(python())
        .args(["-c", script])
        .env("OPENBLAS_NUM_THREADS", "1")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start Python");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(input.as_bytes())
        .expect("write stdin");
    let out = child.wait_with_output().expect("wait for Python");
    assert!(
        out.status.success(),
        "Python failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON")
}

/// A fresh directory of this test process.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("recede-lin-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch directory");
    dir
}

/// Little-endian bytes of `values` as lowercase hex, as NumPy's `tobytes().hex()` prints them.
fn hex(values: impl IntoIterator<Item = f64>) -> String {
    values
        .into_iter()
        .flat_map(f64::to_le_bytes)
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// What the archive must hold, computed in this process: shape and C-order values per array.
fn expected_arrays(
    robot: &str,
    reference: ReferenceKind,
    duration: f64,
    ts: f64,
) -> Vec<(&'static str, Vec<usize>, Vec<f64>)> {
    let loaded = load(&RobotSpec::Named(robot.into()), &[]).expect("robot");
    let dof = loaded.model.dof();
    let mut scenario = Scenario::default_for(dof);
    scenario.tracker.ts = ts;
    scenario.duration = duration;
    scenario.reference = reference;
    scenario.amplitude = loaded.reference.amplitude;
    scenario.frequency = loaded.reference.frequency;
    let stages = (duration / ts).round() as usize;
    let mut model = dynamics(&loaded).expect("dynamics");
    let nominal = reference_nominal_nodes(
        &loaded.model,
        &mut model,
        &loaded.home,
        &scenario,
        stages + 1,
    )
    .expect("nominal");
    let lin =
        recede_track::linearize_trajectory(&mut model, &nominal, 4, true).expect("linearization");
    assert_eq!(lin.len(), stages);
    let (nq, nv) = (model.nq(), model.nv());
    let nx = 2 * nv;
    let c_order = |m: &[recede::nalgebra::DMatrix<f64>]| {
        m.iter()
            .flat_map(|m| (0..m.nrows()).flat_map(move |i| (0..m.ncols()).map(move |j| m[(i, j)])))
            .collect::<Vec<_>>()
    };
    let rows = |v: &[recede::nalgebra::DVector<f64>]| {
        v[..stages]
            .iter()
            .flat_map(|v| v.iter().copied())
            .collect::<Vec<_>>()
    };
    vec![
        ("A", vec![stages, nx, nx], c_order(&lin.a)),
        ("B", vec![stages, nx, nv], c_order(&lin.b)),
        ("d", vec![stages, nx], rows(&lin.d)),
        ("tau_star", vec![stages, nv], rows(&lin.tau_star)),
        (
            "t",
            vec![stages],
            (0..stages).map(|k| k as f64 * ts).collect(),
        ),
        ("q", vec![stages, nq], rows(&nominal.q)),
        ("v", vec![stages, nv], rows(&nominal.v)),
        ("a", vec![stages, nv], rows(&nominal.a)),
    ]
}

/// The archive at `path`, opened by NumPy, against [`expected_arrays`] bit for bit.
fn assert_archive_holds(path: &Path, expected: &[(&str, Vec<usize>, Vec<f64>)]) {
    let dump = python_json(NPZ_DUMP, path.to_str().expect("UTF-8 path"));
    let names: Vec<&str> = dump
        .as_object()
        .expect("object")
        .keys()
        .map(String::as_str)
        .collect();
    let mut want: Vec<&str> = expected.iter().map(|(name, _, _)| *name).collect();
    want.sort_unstable();
    assert_eq!(names, want, "the archive's arrays");
    for (name, shape, values) in expected {
        let got = &dump[*name];
        assert_eq!(got["shape"], serde_json::json!(shape), "{name}: shape");
        assert_eq!(got["dtype"], "<f8", "{name}: dtype");
        assert_eq!(got["c_contiguous"], true, "{name}");
        assert_eq!(
            got["hex"].as_str().expect("hex"),
            hex(values.iter().copied()),
            "{name}: values"
        );
    }
}

#[test]
fn planar_archive_holds_the_library_stages_bit_for_bit_without_a_venv() {
    let dir = scratch("planar");
    let out = dir.join("planar.npz");
    // The closed-form arm: the command needs no Python (NumPy only reads the result).
    let (ok, stdout, stderr) = recede_without_venv(&[
        "linearize",
        "--robot",
        "planar_2link",
        "--reference",
        "sine",
        "--duration",
        "0.3",
        "--ts",
        "0.01",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    assert_eq!(
        stdout,
        format!(
            "wrote {}: 30 stages of planar_2link along the sine reference (0.3 s at Ts = 0.01 s): \
             A (30, 4, 4), B (30, 4, 2), d (30, 4), tau_star (30, 2), t (30,), q (30, 2), \
             v (30, 2), a (30, 2)\n",
            out.display()
        )
    );
    assert_archive_holds(
        &out,
        &expected_arrays("planar_2link", ReferenceKind::Sine, 0.3, 0.01),
    );
    let left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left, ["planar.npz"], "no temporary file left");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn panda_minjerk_archive_holds_the_library_stages_bit_for_bit() {
    let dir = scratch("panda");
    let out = dir.join("panda.npz");
    // An earlier archive is replaced whole.
    std::fs::write(&out, b"an older file").unwrap();
    let (ok, stdout, stderr) = recede(&[
        "linearize",
        "--robot",
        "panda",
        "--reference",
        "minjerk",
        "--duration",
        "0.05",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    assert!(
        stdout.starts_with(&format!(
            "wrote {}: 10 stages of panda along the minjerk reference (0.05 s at Ts = 0.005 s): \
             A (10, 14, 14), B (10, 14, 7),",
            out.display()
        )),
        "{stdout}"
    );
    assert_archive_holds(
        &out,
        &expected_arrays("panda", ReferenceKind::Minjerk, 0.05, 0.005),
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// For each entry of the archive on stdin's path: whether its header is the one `numpy.save`
/// writes for the array `numpy.load` read from it, and the array's shape and value bytes.
const HEADER_CHECK: &str = r#"
import io, json, sys, zipfile
import numpy as np
path = sys.stdin.read().strip()
out = {}
with zipfile.ZipFile(path) as archive, np.load(path) as z:
    for info in archive.infolist():
        raw = archive.read(info)
        name = info.filename[:-len(".npy")]
        a = z[name]
        saved = io.BytesIO()
        np.save(saved, a)
        saved = saved.getvalue()
        header = 10 + int.from_bytes(saved[8:10], "little")
        out[name] = {
            "entry": info.filename, "stored": info.compress_type == zipfile.ZIP_STORED,
            "header_as_numpy": raw[:header] == saved[:header], "whole_as_numpy": raw == saved,
            "shape": list(a.shape), "hex": a.tobytes().hex(),
        }
print(json.dumps(out))
"#;

#[test]
fn headers_of_0_1_and_3_dimensional_arrays_are_numpys() {
    let dir = scratch("headers");
    let path = dir.join("shapes.npz");
    let scalar = Array::scalar(-2.5);
    let vector = Array::vector(&[1.0, 0.1, f64::MAX]);
    let cube = Array::new(vec![2, 3, 4], (0..24).map(|i| i as f64 / 7.0).collect()).unwrap();
    let empty = Array::new(vec![0, 5], Vec::new()).unwrap();
    let wide = Array::new(vec![1; 36], vec![3.0]).unwrap(); // NumPy pads a full 64 here
    write_npz(
        &path,
        &[
            ("scalar", &scalar),
            ("vector", &vector),
            ("cube", &cube),
            ("empty", &empty),
            ("wide", &wide),
        ],
    )
    .expect("written");
    let check = python_json(HEADER_CHECK, path.to_str().unwrap());
    for (name, array) in [
        ("scalar", &scalar),
        ("vector", &vector),
        ("cube", &cube),
        ("empty", &empty),
        ("wide", &wide),
    ] {
        let got = &check[name];
        assert_eq!(got["entry"], format!("{name}.npy"));
        assert_eq!(got["stored"], true, "{name}");
        assert_eq!(got["header_as_numpy"], true, "{name}");
        assert_eq!(got["whole_as_numpy"], true, "{name}");
        assert_eq!(got["shape"], serde_json::json!(array.shape()), "{name}");
        assert_eq!(
            got["hex"].as_str().expect("hex"),
            hex(array.data().iter().copied()),
            "{name}: values"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `recede linearize --robot planar_2link ARGS` with no venv: fails with exactly `message`.
fn fails_with(args: &[&str], message: &str) {
    let mut all = vec!["linearize", "--robot", "planar_2link"];
    all.extend_from_slice(args);
    let (ok, stdout, stderr) = recede_without_venv(&all);
    assert!(!ok, "{args:?} succeeded: {stdout}");
    assert_eq!(stderr, format!("error: {message}\n"), "{args:?}");
}

#[test]
fn every_error_of_the_trajectory_flags_says_what_to_pass() {
    let dir = scratch("errors");
    let out = dir.join("x.npz");
    let out = out.to_str().unwrap();
    fails_with(
        &["--out", out],
        &format!(
            "--out {out} writes the linearization along a reference: pass --reference \
             sine|minjerk or --reference-csv FILE with it (the single point of --q, --v, --tau \
             prints instead)"
        ),
    );
    for (flag, value) in [
        ("--reference", "sine"),
        ("--reference-csv", "r.csv"),
        ("--duration", "1"),
        ("--amplitude", "0.1"),
        ("--frequency", "1"),
        ("--substeps", "2"),
    ] {
        fails_with(
            &[flag, value],
            &format!(
                "{flag} belongs to the linearization along a reference, written to a NumPy \
                 archive: pass --out FILE.npz too (or leave {flag} out for the single point of \
                 --q, --v, --tau)"
            ),
        );
    }
    for bad in [dir.join("x.zip"), dir.join("x"), dir.join(".npz")] {
        let bad = bad.to_str().unwrap();
        fails_with(
            &["--reference", "sine", "--out", bad],
            &format!("--out {bad}: the archive is a NumPy .npz file: give a path ending in .npz"),
        );
    }
    // The directory is checked before anything else runs: here a reference beyond the
    // limits would fail too, after it.
    let missing = dir.join("missing/x.npz");
    let missing = missing.to_str().unwrap();
    let (ok, _, stderr) = recede_without_venv(&[
        "linearize",
        "--robot",
        "planar_2link",
        "--reference",
        "sine",
        "--frequency",
        "50",
        "--out",
        missing,
    ]);
    assert!(!ok);
    assert!(
        stderr.starts_with(&format!(
            "error: --out {missing}: cannot create a file in its directory: "
        )),
        "{stderr}"
    );
    let taken = dir.join("taken.npz");
    std::fs::create_dir(&taken).unwrap();
    let taken = taken.to_str().unwrap();
    let (ok, _, stderr) = recede_without_venv(&[
        "linearize",
        "--robot",
        "planar_2link",
        "--reference",
        "sine",
        "--out",
        taken,
    ]);
    assert!(!ok);
    assert!(
        stderr.starts_with(&format!("error: --out {taken}: is a directory, not a file")),
        "{stderr}"
    );
    // The scenario's checks name their flag, as for `recede track`.
    fails_with(
        &["--reference", "sine", "--duration", "0.001", "--out", out],
        "--duration: 0.001 s is shorter than one period (0.005 s)",
    );
    // A CSV that does not cover the duration says how long it must be.
    let csv = dir.join("short.csv");
    std::fs::write(&csv, "t,q_joint1,q_joint2\n0,0.3,0.5\n1,0.3,0.5\n").unwrap();
    let csv = csv.to_str().unwrap();
    fails_with(
        &[
            "--reference-csv",
            csv,
            "--duration",
            "2",
            "--ts",
            "0.01",
            "--out",
            out,
        ],
        &format!(
            "reference CSV: {csv}: covers 1 s; 201 nodes at Ts = 0.01 s need (nodes − 1)·Ts = 2 s: \
             shorten --duration or extend the file"
        ),
    );
    // The point mode's flags are not for an archive (clap names the conflict).
    for (flag, value) in [
        ("--q", "0.1,0.2"),
        ("--v", "0,0"),
        ("--tau", "0,0"),
        ("--json", ""),
    ] {
        let mut args = vec![
            "linearize",
            "--robot",
            "planar_2link",
            "--reference",
            "sine",
            "--out",
            out,
            flag,
        ];
        if !value.is_empty() {
            args.push(value);
        }
        let (ok, _, stderr) = recede_without_venv(&args);
        assert!(!ok, "{flag}");
        assert!(
            stderr.starts_with("error: the argument '")
                && stderr.contains("cannot be used with")
                && stderr.contains(flag),
            "{flag}: {stderr}"
        );
    }
    // No error wrote anything.
    let mut left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    left.sort();
    assert_eq!(left, ["short.csv", "taken.npz"]);
    std::fs::remove_dir_all(&dir).unwrap();
}
