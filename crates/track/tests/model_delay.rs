//! The one-period input delay the model knows ([`TrackerConfig::model_delay`]): each step
//! predicts the end of the current period under the command already sent and plans the next
//! one, so that a plant applying every torque one period late tracks as the plant without
//! the delay does.
mod common;

use common::{planar_sine, planar_sine_config, TS};
use recede_robot::{NominalTrajectory, PlanarTwoLink};
use recede_track::nalgebra::DVector;
use recede_track::{
    ConstraintMode, EstimatorConfig, LtvTracker, Measurement, RobotPlant, TrackerConfig,
};

const STEPS: usize = 400;

fn nominal(model: &PlanarTwoLink) -> NominalTrajectory {
    planar_sine(model, STEPS + 22)
}

/// Largest position error over `t ≥ 1 s` of the planar arm started 0.05 rad off, with a
/// constant torque `bias` on the plant; `late`: the plant applies each command one period
/// late (the first one also in period 0); `known`: the tracker knows it.
fn run(late: bool, known: bool, estimator: Option<EstimatorConfig>, bias: f64) -> f64 {
    let model = PlanarTwoLink::default();
    let nominal = nominal(&model);
    let mut config = planar_sine_config(ConstraintMode::None, estimator);
    config.model_delay = known;
    let mut tracker = LtvTracker::new(model, nominal.clone(), &config).unwrap();
    let q0 = &nominal.q[0] + DVector::from_element(2, 0.05);
    let mut plant = RobotPlant::new(model, q0, nominal.v[0].clone(), TS, 4).unwrap();
    plant.disturbance = DVector::from_element(2, bias);
    let mut sent: Option<DVector<f64>> = None;
    let mut error = 0.0_f64;
    for k in 0..STEPS {
        if k as f64 * TS >= 1.0 {
            error = error.max((&plant.q - &nominal.q[k]).amax());
        }
        let u = tracker.step(k, &plant.q, &plant.v).unwrap().u.clone();
        let applied = match (&sent, late) {
            (Some(previous), true) => previous.clone(),
            _ => u.clone(),
        };
        plant.step(&applied).unwrap();
        sent = Some(u);
    }
    error
}

#[test]
fn a_known_delay_tracks_as_no_delay() {
    let exact = run(false, false, None, 0.0);
    let unknown = run(true, false, None, 0.0);
    let known = run(true, true, None, 0.0);
    println!("max error: no delay {exact:.4e}, delay unknown {unknown:.2e}, known {known:.4e} rad");
    // Measured 3.2527e-5, 1.17 (the loop is lost) and 3.2543e-5 rad: known, 0.05 % off.
    assert!(unknown > 30.0 * exact, "unknown {unknown:e}");
    assert!(known < 1.05 * exact, "known {known:e}, exact {exact:e}");
}

#[test]
fn offset_free_with_a_known_delay_leaves_no_steady_error() {
    let filter = || Some(EstimatorConfig::new(Measurement::Position, true));
    let exact = run(false, false, None, 0.0);
    let biased = run(true, true, None, 2.0);
    let offset_free = run(true, true, filter(), 2.0);
    println!(
        "bias 2 N·m, delay known: {biased:.2e} rad, offset-free {offset_free:.4e} (exact {exact:.4e})"
    );
    // Measured 2.87e-3 and 3.24e-5 rad: the filter's time update takes the torque the plant
    // got, the one sent a step before.
    assert!(biased > 1e-3, "{biased:e}");
    // (3.2447e-5 against 3.2527e-5 exact.)
    assert!(offset_free < 1.05 * exact, "{offset_free:e}");
}

#[test]
fn the_delay_is_compensated_along_the_nominal_with_feedback() {
    let model = PlanarTwoLink::default();
    for (linearization, open_loop) in [
        (recede_track::Linearization::Rti, false),
        (recede_track::Linearization::Nominal, true),
    ] {
        let mut config = TrackerConfig::default_for(2);
        config.model_delay = true;
        config.linearization = linearization;
        config.open_loop = open_loop;
        let message = LtvTracker::new(model, nominal(&model), &config)
            .err()
            .expect("refused")
            .to_string();
        assert!(message.contains("model delay"), "{message}");
    }
    // One step fewer: step k plans from node k + 1.
    let mut config = TrackerConfig::default_for(2);
    config.constraints = ConstraintMode::None;
    let plain = LtvTracker::new(model, nominal(&model), &config).unwrap();
    config.model_delay = true;
    let delayed = LtvTracker::new(model, nominal(&model), &config).unwrap();
    assert_eq!(delayed.max_steps() + 1, plain.max_steps());
}

#[test]
fn a_skipped_step_starts_the_delayed_loop_again() {
    let model = PlanarTwoLink::default();
    let nominal = nominal(&model);
    for horizon in [1, 20] {
        let mut config = planar_sine_config(ConstraintMode::Urdf, None);
        config.horizon = horizon;
        config.model_delay = true;
        let mut tracker = LtvTracker::new(model, nominal.clone(), &config).unwrap();
        let tau = tracker.tau_star().to_vec();
        // Steps 0, 1, 2, then 40 (a skip past the window), 41.
        for (k, sends_nominal) in [(0, true), (1, false), (2, false), (40, true), (41, false)] {
            let u = tracker
                .step(k, &nominal.q[k], &nominal.v[k])
                .unwrap()
                .u
                .clone();
            // The first command after a start or a skip is the reference's torque; the
            // others are planned (the plant ran period 1 on τ*_0, ~1 N·m off τ*_1 here).
            if sends_nominal {
                assert_eq!(u, tau[k], "N = {horizon}, step {k}");
            } else {
                assert!(
                    u.iter().all(|x| x.is_finite()) && u != tau[k],
                    "N = {horizon}, step {k}"
                );
            }
        }
        // A step before the last one's stages is refused, not a panic.
        assert!(tracker.step(5, &nominal.q[5], &nominal.v[5]).is_err());
    }
}
