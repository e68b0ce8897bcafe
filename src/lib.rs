//! recede: receding-horizon (model predictive) control of robot manipulators.
//!
//! This facade re-exports the workspace crates:
//!
//! | crate | what |
//! |---|---|
//! | [`zoh`] | continuous → discrete by zero-order hold (matrix exponential), affine term included |
//! | [`mpc`] | condensed LTI/LTV MPC, `K_N`, DARE/LQR, the receding-horizon loop |
//! | [`robot`] | URDF models, registry, dynamics traits, the lesson's 1-DOF joint, trajectories, simulation |
//! | [`tracker`] | the LTV tracker: configuration, step API, limits as a QP, prefetch |
//! | [`pinocchio`] | the Pinocchio bridge (pyo3) |
//!
//! and holds the pieces behind the `recede` command:
//!
//! | module | what |
//! |---|---|
//! | [`lesson`] | the lesson's 1-DOF example (`recede lesson`) |
//! | [`setup`] | registry name or URDF path → urdf-rs model + Pinocchio model, checked to agree |
//! | [`track`] | tracking experiments: scenario, simulated plant, run loop, log and summary (`recede track`) |
//! | [`bench`](mod@bench) | closed-loop timing and the Python peer baseline (`recede bench`) |
//! | [`output`] | a run's results written whole into `--out`, never mixed with another run's |
//! | [`npz`] | NumPy `.npz` archives of float64 arrays, written whole or not at all (`recede linearize --out`) |
//! | [`plot`] | PNG plots |
//! | [`provenance`] | the stamp of a result: version, commit, time, machine |
//! | [`replay`] | the 3D replay of a run as one HTML page (`--html`, `recede replay`) |
//! | [`reference_file`] | a reference trajectory from a CSV file (`--reference-csv`) |
// The command-line modules name the library as their users do.
extern crate self as recede;

pub use nalgebra;
pub use recede_mpc as mpc;
pub use recede_pinocchio as pinocchio;
pub use recede_robot as robot;
pub use recede_track as tracker;
pub use recede_zoh as zoh;

pub mod bench;
#[doc(hidden)]
#[macro_use]
pub mod cli;
pub mod lesson;
pub mod npz;
pub mod output;
pub mod plot;
pub mod provenance;
pub mod reference_file;
pub mod replay;
pub mod setup;
pub mod track;
