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
    let text = std::fs::read_to_string(path).map_err(|e| bad(path, e.to_string()))?;
    parse_reference_csv(&text, model).map_err(|message| bad(path, message))
}

/// [`read_reference_csv`] on the file's text; the error says the line and the fix.
pub fn parse_reference_csv(text: &str, model: &RobotModel) -> Result<SampledPath, String> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let Some((_, header)) = lines.next() else {
        return Err(
            "the file is empty; the first line must name the columns (t, q_<joint>, …)".into(),
        );
    };
    let columns: Vec<&str> = header.split(',').map(str::trim).collect();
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
    for (index, line) in lines {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != columns.len() {
            return Err(format!(
                "line {}: {} values, the header has {} columns",
                index + 1,
                cells.len(),
                columns.len()
            ));
        }
        let number = |col: usize| -> Result<f64, String> {
            let x: f64 = cells[col].parse().map_err(|_| {
                format!(
                    "line {}: `{}` ({}) is not a number",
                    index + 1,
                    cells[col],
                    columns[col]
                )
            })?;
            if x.is_finite() {
                Ok(x)
            } else {
                Err(format!(
                    "line {}: {} is not finite",
                    index + 1,
                    columns[col]
                ))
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
                    "line {}: t = {time} does not increase (previous {last})",
                    index + 1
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
