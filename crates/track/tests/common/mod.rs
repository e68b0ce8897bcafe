//! The planar 2-link arm setups the tracker's tests share.
#![allow(dead_code)]
use recede_robot::{NominalTrajectory, PlanarTwoLink, Sinusoid};
use recede_track::nalgebra::DVector;
use recede_track::{Solver, TrackWeights, TrackerConfig};

/// The planar arm tracking a two-frequency sinusoid at Ts = 10 ms, N = 10, with `solver`
/// and no limits: the arm, a nominal of `steps + N + 1` nodes, the configuration, `steps`.
pub fn planar_tracking_setup(
    solver: Solver,
    steps: usize,
) -> (PlanarTwoLink, NominalTrajectory, TrackerConfig, usize) {
    let arm = PlanarTwoLink::default();
    let (ts, horizon) = (0.01, 10);
    let path = Sinusoid {
        center: DVector::from_vec(vec![0.3, -0.4]),
        amplitude: DVector::from_vec(vec![0.4, 0.5]),
        frequency: DVector::from_vec(vec![0.7, 0.9]),
    };
    let nominal = NominalTrajectory::sample(&arm, &path, ts, steps + horizon + 1).unwrap();
    let mut config = TrackerConfig::default_for(2);
    config.ts = ts;
    config.horizon = horizon;
    config.weights = TrackWeights::uniform(2, 1e4, 1.0, 1e-3);
    config.solver = solver;
    (arm, nominal, config, steps)
}

/// Control period of the friction and delay tests (s).
pub const TS: f64 = 0.005;

/// A sinusoid on both joints of the planar arm (0.8 and 0.55 Hz: the velocities reverse every
/// 0.6 and 0.9 s), `nodes` samples at [`TS`].
pub fn planar_sine(model: &PlanarTwoLink, nodes: usize) -> NominalTrajectory {
    let path = Sinusoid {
        center: DVector::from_vec(vec![0.3, -0.4]),
        amplitude: DVector::from_vec(vec![0.4, 0.5]),
        frequency: DVector::from_vec(vec![0.8, 0.55]),
    };
    NominalTrajectory::sample(model, &path, TS, nodes).unwrap()
}

/// The controller of the friction and delay tests: Ts = [`TS`], the Riccati solver, weights
/// 1e4 / 1 / 1e-3, with `constraints` and `estimator`.
pub fn planar_sine_config(
    constraints: recede_track::ConstraintMode,
    estimator: Option<recede_track::EstimatorConfig>,
) -> TrackerConfig {
    let mut config = TrackerConfig::default_for(2);
    config.ts = TS;
    config.weights = TrackWeights::uniform(2, 1e4, 1.0, 1e-3);
    config.solver = Solver::Riccati;
    config.constraints = constraints;
    config.estimator = estimator;
    config
}
