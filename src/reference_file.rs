//! A reference trajectory from a CSV file (`recede track --reference-csv FILE`).
//!
//! The header names the columns: `t` (s), then `q_<joint>` for every joint of the robot
//! (rad or m, in any order), optionally `v_<joint>` and `a_<joint>` for every joint. Rows
//! are samples at strictly increasing `t`; the first row is `t = 0` of the run (the times
//! are shifted). The samples are resampled at the controller's `Ts` by
//! [`recede_robot::SampledPath`]: `q` by the natural cubic spline through them, `v` and `a`
//! its derivatives, or the file's `v` / `a` interpolated linearly where it has them.
use nalgebra::DVector;
use recede_robot::{RobotModel, SampledPath};
use std::path::Path;

use crate::track::TrackError;

/// Largest file read (a reference of 10⁶ samples of 7 joints is ~100 MB of text).
pub const MAX_BYTES: u64 = 256 << 20;

fn bad(path: &Path, message: String) -> TrackError {
    TrackError::Setting {
        what: "reference CSV",
        message: format!("{}: {message}", path.display()),
    }
}

/// The reference in `path` for the joints of `model`.
pub fn read_reference_csv(path: &Path, model: &RobotModel) -> Result<SampledPath, TrackError> {
    let metadata = std::fs::metadata(path).map_err(|e| bad(path, e.to_string()))?;
    if !metadata.is_file() {
        return Err(bad(path, "not a regular file".into()));
    }
    if metadata.len() > MAX_BYTES {
        return Err(bad(
            path,
            format!("{} bytes, more than the {MAX_BYTES} read", metadata.len()),
        ));
    }
    // Bounded: the file may grow after the check.
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| {
            std::io::Read::read_to_end(&mut std::io::Read::take(f, MAX_BYTES + 1), &mut bytes)
        })
        .map_err(|e| bad(path, e.to_string()))?;
    if bytes.len() as u64 > MAX_BYTES {
        return Err(bad(path, format!("grew beyond the {MAX_BYTES} bytes read")));
    }
    let text = String::from_utf8(bytes).map_err(|e| {
        bad(
            path,
            format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
        )
    })?;
    parse_reference_csv(&text, model).map_err(|message| bad(path, message))
}

/// [`read_reference_csv`] on the file's text (CSV with the quoting of the `csv` crate: a
/// joint name with a comma is a quoted header field); the error says the line and the fix.
pub fn parse_reference_csv(text: &str, model: &RobotModel) -> Result<SampledPath, String> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let mut records = reader.records().filter(|r| {
        // Blank lines are skipped.
        !matches!(r, Ok(record) if record.iter().all(str::is_empty))
    });
    // The line from the byte offset: the csv crate's own count leaves blank lines out.
    let line_at = |position: Option<&csv::Position>| {
        position.map_or(0, |p| {
            let bytes = text.as_bytes();
            let mut start = (p.byte() as usize).min(bytes.len());
            // The record's position is where the reader started: before any blank line.
            while start < bytes.len() && matches!(bytes[start], b'\n' | b'\r') {
                start += 1;
            }
            1 + bytes[..start].iter().filter(|&&b| b == b'\n').count()
        })
    };
    let line_of = |e: &csv::Error| line_at(e.position());
    let header = match records.next() {
        None => {
            return Err(
                "the file is empty; the first line must name the columns (t, q_<joint>, …)".into(),
            )
        }
        Some(Err(e)) => return Err(format!("line {}: {e}", line_of(&e))),
        Some(Ok(header)) => header,
    };
    let columns: Vec<&str> = header.iter().collect();
    let find = |name: &str| columns.iter().position(|c| *c == name);
    let t_col = find("t").ok_or("no `t` column in the header")?;
    let dof = model.dof();
    let mut q_cols = Vec::with_capacity(dof);
    for joint in &model.joints {
        let name = format!("q_{}", joint.name);
        q_cols.push(find(&name).ok_or_else(|| {
            format!(
                "no `{name}` column: the header needs q_<joint> for every joint ({})",
                model.joint_names().join(", ")
            )
        })?);
    }
    let optional = |prefix: &str| -> Result<Option<Vec<usize>>, String> {
        let found: Vec<Option<usize>> = model
            .joints
            .iter()
            .map(|j| find(&format!("{prefix}_{}", j.name)))
            .collect();
        match found.iter().filter(|c| c.is_some()).count() {
            0 => Ok(None),
            n if n == dof => Ok(Some(found.into_iter().flatten().collect())),
            _ => Err(format!(
                "`{prefix}_` columns for some joints only: give {prefix}_<joint> for every joint or for none"
            )),
        }
    };
    let (v_cols, a_cols) = (optional("v")?, optional("a")?);
    let known: Vec<usize> = std::iter::once(t_col)
        .chain(q_cols.iter().copied())
        .chain(v_cols.iter().flatten().copied())
        .chain(a_cols.iter().flatten().copied())
        .collect();
    if let Some(unknown) = (0..columns.len()).find(|i| !known.contains(i)) {
        return Err(format!(
            "unknown column `{}` (the columns are t, q_<joint>, and optionally v_<joint>, a_<joint>)",
            columns[unknown]
        ));
    }
    let (mut t, mut q, mut v, mut a) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for record in records {
        let record = record.map_err(|e| format!("line {}: {e}", line_of(&e)))?;
        let line = line_at(record.position());
        let cells: Vec<&str> = record.iter().collect();
        if cells.len() != columns.len() {
            return Err(format!(
                "line {line}: {} values, the header has {} columns",
                cells.len(),
                columns.len()
            ));
        }
        let number = |col: usize| -> Result<f64, String> {
            let x: f64 = cells[col].parse().map_err(|_| {
                format!(
                    "line {line}: `{}` ({}) is not a number",
                    cells[col], columns[col]
                )
            })?;
            if x.is_finite() {
                Ok(x)
            } else {
                Err(format!("line {line}: {} is not finite", columns[col]))
            }
        };
        let vector = |cols: &[usize]| -> Result<DVector<f64>, String> {
            cols.iter()
                .map(|&c| number(c))
                .collect::<Result<Vec<_>, _>>()
                .map(DVector::from_vec)
        };
        let time = number(t_col)?;
        if let Some(&last) = t.last() {
            if time <= last {
                return Err(format!(
                    "line {line}: t = {time} does not increase (previous {last})"
                ));
            }
        }
        t.push(time);
        q.push(vector(&q_cols)?);
        if let Some(cols) = &v_cols {
            v.push(vector(cols)?);
        }
        if let Some(cols) = &a_cols {
            a.push(vector(cols)?);
        }
    }
    if t.len() < 2 {
        return Err(format!("{} samples; a reference needs at least 2", t.len()));
    }
    SampledPath::new(&t, q, v_cols.map(|_| v), a_cols.map(|_| a)).map_err(|e| e.to_string())
}
