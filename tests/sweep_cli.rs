//! `recede sweep`: the same table for any number of workers, failed scenarios as rows, the
//! Parquet files read back.
mod common;

use common::recede;
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::RowAccessor;
use std::path::{Path, PathBuf};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("recede-sweep-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// sweep.csv without its wall-clock columns (`step_us_*`): everything else is simulation.
fn table_without_timing(dir: &Path) -> Vec<Vec<String>> {
    let mut reader = csv::Reader::from_path(dir.join("sweep.csv")).unwrap();
    let header: Vec<String> = reader.headers().unwrap().iter().map(String::from).collect();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| !header[i].starts_with("step_us"))
        .collect();
    let mut rows = vec![keep.iter().map(|&i| header[i].clone()).collect()];
    for record in reader.records() {
        let record = record.unwrap();
        rows.push(keep.iter().map(|&i| record[i].to_string()).collect());
    }
    rows
}

const SWEEP: &str = "[scenario]\nrobot = \"planar_2link\"\nduration = 0.6\nsettle-time = 0.3\n\
                     [sweep]\npayload = [0, 0.5]\nmismatch = { uniform = [0.8, 1.2] }\n\
                     noise = { loguniform = [1e-6, 1e-4] }\nsamples = 6\nseed = 3\n";

/// One worker and three give the same table bit for bit (but for the step times), and the
/// Parquet file holds the CSV's rows.
#[test]
fn the_table_is_the_same_for_any_number_of_workers() {
    let dir = scratch("workers");
    let file = dir.join("sweep.toml");
    std::fs::write(&file, SWEEP).unwrap();
    let mut tables = Vec::new();
    for workers in ["1", "3"] {
        let out = dir.join(format!("w{workers}"));
        let (ok, stdout, stderr) = recede(&[
            "sweep",
            path(&file),
            "--workers",
            workers,
            "--out",
            path(&out),
            "--save-trajectories",
        ]);
        assert!(ok, "{stderr}");
        assert!(stdout.starts_with("12 scenarios on "), "{stdout}");
        assert!(stdout.contains("12 ok, 0 stopped, 0 errors"), "{stdout}");
        tables.push(table_without_timing(&out));
    }
    assert_eq!(tables[0], tables[1]);
    let table = &tables[0];
    assert_eq!(table.len(), 13);
    assert_eq!(
        table[0][..5],
        ["index", "mismatch", "noise", "payload", "status"].map(String::from)
    );
    // The grid's first axis varies slowest: six draws at payload 0, then six at 0.5.
    let payloads: Vec<&str> = table[1..].iter().map(|r| r[3].as_str()).collect();
    assert_eq!(payloads, [["0.0"; 6], ["0.5"; 6]].concat());
    for row in &table[1..] {
        let mismatch: f64 = row[1].parse().unwrap();
        assert!((0.8..=1.2).contains(&mismatch), "{row:?}");
        let error: f64 = row[6].parse().unwrap();
        assert!(error.is_finite() && error > 0.0, "{row:?}");
    }

    let out = dir.join("w1");
    let reader =
        SerializedFileReader::new(std::fs::File::open(out.join("sweep.parquet")).unwrap()).unwrap();
    let metadata = reader.metadata();
    assert_eq!(metadata.file_metadata().num_rows(), 12);
    let columns: Vec<String> = metadata
        .file_metadata()
        .schema_descr()
        .columns()
        .iter()
        .map(|c| c.name().to_string())
        .collect();
    assert_eq!(columns[..5], table[0][..5]);
    for (k, row) in reader.get_row_iter(None).unwrap().enumerate() {
        let row = row.unwrap();
        let mismatch = row.get_double(1).unwrap();
        assert_eq!(format!("{mismatch:?}"), table[k + 1][1]);
        assert_eq!(row.get_string(4).unwrap(), "ok");
    }

    // The trajectories: 120 steps of each of the 12 scenarios.
    let trajectories =
        SerializedFileReader::new(std::fs::File::open(out.join("trajectories.parquet")).unwrap())
            .unwrap();
    let meta = trajectories.metadata().file_metadata();
    assert_eq!(meta.num_rows(), 12 * 120);
    let names: Vec<String> = meta
        .schema_descr()
        .columns()
        .iter()
        .map(|c| c.name().to_string())
        .collect();
    assert_eq!(
        names[..4],
        ["index", "step", "t", "q_joint1"].map(String::from)
    );
    assert_eq!(names.len(), 3 + 5 * 2);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A scenario that cannot run is a row with its error; the sweep goes on.
#[test]
fn a_failed_scenario_is_a_row() {
    let dir = scratch("failed");
    let file = dir.join("sweep.toml");
    std::fs::write(
        &file,
        "[scenario]\nrobot = \"planar_2link\"\nduration = 0.2\n[sweep]\nmismatch = [1.0, 5000.0, 1.1]\n",
    )
    .unwrap();
    let out = dir.join("out");
    let (ok, stdout, stderr) = recede(&["sweep", path(&file), "--out", path(&out)]);
    assert!(ok, "{stderr}");
    assert!(stdout.contains("2 ok, 0 stopped, 1 errors"), "{stdout}");
    let table = table_without_timing(&out);
    let status = table[0].iter().position(|h| h == "status").unwrap();
    assert_eq!(table[1][status], "ok");
    assert_eq!(table[2][status], "error");
    assert!(table[2][status + 1].contains("mismatch"), "{:?}", table[2]);
    assert_eq!(table[3][status], "ok");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A bad sweep file is refused before any scenario runs, naming the file and the key.
#[test]
fn bad_sweep_files_are_refused_up_front() {
    let dir = scratch("bad");
    let file = dir.join("bad.toml");
    std::fs::write(&file, "[sweep]\nhorizn = [10, 20]\n").unwrap();
    let (ok, _, stderr) = recede(&["sweep", path(&file), "--out", path(&dir.join("out"))]);
    assert!(!ok);
    assert!(
        stderr.contains("bad.toml") && stderr.contains("did you mean `horizon`?"),
        "{stderr}"
    );
    assert!(!dir.join("out").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `--workers 1,2` runs the sweep on each count, checks the tables agree and reports the
/// wall time against the first.
#[test]
fn a_list_of_worker_counts_compares_them() {
    let dir = scratch("counts");
    let file = dir.join("sweep.toml");
    std::fs::write(&file, SWEEP).unwrap();
    let record = dir.join("record.md");
    let (ok, stdout, stderr) = recede(&[
        "sweep",
        path(&file),
        "--workers",
        "1,2",
        "--out",
        path(&dir.join("out")),
        "--record",
        path(&record),
    ]);
    assert!(ok, "{stderr}");
    let lines: Vec<&str> = stdout.lines().collect();
    assert!(
        lines[0].starts_with("12 scenarios on 1 worker in "),
        "{stdout}"
    );
    assert!(
        lines[1].starts_with("12 scenarios on 2 workers in "),
        "{stdout}"
    );
    assert!(
        lines[1].ends_with("the wall time on 1, the same table)"),
        "{stdout}"
    );
    let text = std::fs::read_to_string(&record).unwrap();
    assert!(
        text.contains("## `recede sweep ") && text.contains(lines[1]),
        "{text}"
    );
    let (ok, _, stderr) = recede(&["sweep", path(&file), "--workers", "0", "--out", path(&dir)]);
    assert!(
        !ok && stderr.contains("`0` is not a number of workers"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
