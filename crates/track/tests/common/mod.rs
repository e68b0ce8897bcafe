//! The planar 2-link arm setup the tracker's tests share.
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
