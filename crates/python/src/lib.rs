//! recede-python: the native module `recede._recede` of the Python package `recede`
//! (`pip install ./python`), built by maturin as one abi3 wheel for CPython ≥ 3.10.
//!
//! The module runs inside the interpreter that imports it: Pinocchio, NumPy and
//! example-robot-data come from that interpreter's `sys.path` (recede-pinocchio's host
//! mode), never from a venv of its own. Arrays cross as NumPy float64 arrays; a contiguous
//! float64 vector given to `Tracker.step` is read in place.
//!
//! | Python | Rust |
//! |---|---|
//! | `Robot(name)`, `Robot.from_urdf(path, lock, home)` | [`recede::setup::load`] |
//! | `Reference(q, v, a, ts=)`, `.sine`, `.minjerk` | [`recede_robot::SampledPath`], [`recede_robot::Sinusoid`], [`recede_robot::MinimumJerk`] |
//! | `Tracker(robot, reference, …)`, `.step(q, v)` | [`recede_track::LtvTracker::for_robot`], [`recede_track::LtvTracker::step`] |
//! | `Tracker.set_reference`, `.push_reference` | [`recede_track::LtvTracker::replace_reference`], [`recede_track::LtvTracker::push_reference`] |
//! | `track(robot, **scenario)` | [`recede::track::run_tracking_until`] |
//! | `linearize(robot, q, v, tau, ts)` | [`recede_robot::Dynamics::linearize`], [`recede_zoh::discretize_affine`] |
//! | `linearize_trajectory(robot, reference, ts)` | [`recede_track::linearize_trajectory`] |
//! | `lesson(**settings)` | [`recede::lesson::run`] |
//!
//! # Notation
//!
//! | symbol | meaning |
//! |---|---|
//! | `nq`, `nv` | configuration / tangent size (`nq = nv` + one per continuous joint) |
//! | `nx = 2 nv`, `nu = nv` | state `x = [q; v]` (tangent), input `u = τ` |
//! | `K` | samples of a reference, steps of a run, or stages of a linearization |
//! | `N`, `Ts` | horizon (steps), control period (s) |
//! | `θ` | joint coordinates (`nv`): `q = integrate(neutral, θ)` |
//!
//! A tracker on a reference of duration `T` holds its `round(T / Ts) + 1` nodes and `N` more
//! that hold the last one at rest, so that steps `0 … round(T / Ts) − 1` (those of
//! `recede track --duration T`) see a full horizon; a pushed sample takes the place of the
//! first held node.
//!
//! # The GIL
//!
//! Every call that runs the Rust core (a step, a tracker's construction, a whole `track`
//! run, a trajectory's linearization) releases the GIL; Pinocchio's calls take it back for
//! their own duration. A call that uses a `Tracker` itself (`step`, `set_reference`,
//! `push_reference`, `reset`, `prediction`) made while another thread is inside one raises
//! `recede.Error` at once; `k`, `steps` and `stats` read what the last finished call left.
//!
//! # Errors
//!
//! Every error is `recede.Error` (a `ValueError`) with the Rust error's message and its
//! causes; no Rust panic reaches the interpreter.
use pyo3::prelude::*;

mod convert;
mod functions;
mod reference;
mod robot;
mod sweep;
mod tracker;

pub use convert::Error;
pub use reference::PyReference;
pub use robot::PyRobot;
pub use tracker::PyTracker;

#[pymodule]
fn _recede(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("Error", m.py().get_type::<Error>())?;
    m.add_class::<PyRobot>()?;
    m.add_class::<PyReference>()?;
    m.add_class::<PyTracker>()?;
    functions::register(m)?;
    sweep::register(m)?;
    Ok(())
}
