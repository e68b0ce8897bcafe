//! The sweep's pieces for `recede.sweep`: the size of a design, scenarios run by number, and
//! the table written from their outcomes, the same code as `recede sweep`'s.
use crate::convert::error;
use pyo3::prelude::*;
use recede::cli::sweep::{run_one, write_results, Design, Outcome};
use std::path::PathBuf;

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(sweep_size, m)?)?;
    m.add_function(wrap_pyfunction!(sweep_parameters, m)?)?;
    m.add_function(wrap_pyfunction!(sweep_run, m)?)?;
    m.add_function(wrap_pyfunction!(sweep_write, m)?)?;
    Ok(())
}

fn design(text: &str, dir: PathBuf, name: &str) -> PyResult<Design> {
    Design::parse(text, dir, name).map_err(|e| error(format!("{e:#}")))
}

/// Number of scenarios of the sweep file `text` (relative paths in it from `dir`).
#[pyfunction(name = "_sweep_size")]
fn sweep_size(text: &str, dir: PathBuf, name: &str) -> PyResult<usize> {
    Ok(design(text, dir, name)?.len())
}

/// The swept values of every scenario, in order, as a JSON array of objects.
#[pyfunction(name = "_sweep_parameters")]
fn sweep_parameters(text: &str, dir: PathBuf, name: &str) -> PyResult<String> {
    let design = design(text, dir, name)?;
    let tables: Vec<toml::Table> = (0..design.len())
        .map(|i| design.parameters(i).into_iter().collect())
        .collect();
    serde_json::to_string(&tables).map_err(|e| error(e.to_string()))
}

/// Runs scenarios `indices` of the sweep; their outcomes as a JSON array. Releases the GIL
/// between calls into Pinocchio.
#[pyfunction(name = "_sweep_run")]
fn sweep_run(
    py: Python<'_>,
    text: &str,
    dir: PathBuf,
    name: &str,
    indices: Vec<usize>,
    trajectories: bool,
) -> PyResult<String> {
    let design = design(text, dir, name)?;
    if let Some(&bad) = indices.iter().find(|&&i| i >= design.len()) {
        return Err(error(format!(
            "no scenario {bad}: the sweep has {}",
            design.len()
        )));
    }
    let outcomes: Vec<Outcome> = py.detach(|| {
        indices
            .iter()
            .map(|&i| run_one(&design, i, trajectories))
            .collect()
    });
    serde_json::to_string(&outcomes).map_err(|e| error(e.to_string()))
}

/// Writes sweep.csv, sweep.parquet, robustness.png (and trajectories.parquet) into `out`
/// from the outcomes of every scenario, in order (a JSON array; missing fields take their
/// defaults). Returns the outcomes as written, without trajectories, as a JSON array.
#[pyfunction(name = "_sweep_write")]
fn sweep_write(
    py: Python<'_>,
    text: &str,
    dir: PathBuf,
    name: &str,
    outcomes: &str,
    out: PathBuf,
) -> PyResult<String> {
    let design = design(text, dir, name)?;
    let mut outcomes: Vec<Outcome> =
        serde_json::from_str(outcomes).map_err(|e| error(format!("outcomes: {e}")))?;
    py.detach(|| write_results(&design, &outcomes, &out))
        .map_err(|e| error(format!("{e:#}")))?;
    for outcome in &mut outcomes {
        outcome.trajectory = None;
    }
    serde_json::to_string(&outcomes).map_err(|e| error(e.to_string()))
}
