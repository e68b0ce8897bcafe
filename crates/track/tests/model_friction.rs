//! Joint friction the model knows ([`TrackerConfig::model_friction`]): compensated on top of
//! the solve, it makes a plant with that friction track as the frictionless plant does, and
//! the estimator's `d̂` does not count it a second time.
mod common;

use common::{planar_sine, planar_sine_config, TS};
use recede_robot::simulate::JointFriction;
use recede_robot::{NominalTrajectory, PlanarTwoLink};
use recede_track::nalgebra::DVector;
use recede_track::{
    ConstraintMode, EstimatorConfig, LtvTracker, Measurement, RobotPlant, TrackerConfig,
};

const STEPS: usize = 600;

/// The velocities reverse within the run: Coulomb friction flips sign.
fn nominal(model: &PlanarTwoLink) -> NominalTrajectory {
    planar_sine(model, STEPS + 21)
}

struct Run {
    /// Largest position error over `t ≥ 1 s` (rad).
    error: f64,
    /// The same per joint.
    joint_error: [f64; 2],
    /// Largest |d̂| over `t ≥ 1 s` (N·m), with the estimator.
    disturbance: f64,
    /// Steps whose torque reached the effort limit.
    at_effort: usize,
}

/// `model_friction` in the controller, `plant_friction` in the plant, the planar arm; one
/// friction for both joints.
fn run(
    model_friction: JointFriction,
    plant_friction: JointFriction,
    estimator: Option<EstimatorConfig>,
    constraints: ConstraintMode,
) -> Run {
    run_per_joint(
        [model_friction; 2],
        [plant_friction; 2],
        estimator,
        constraints,
    )
}

/// [`run`] with a friction per joint.
fn run_per_joint(
    model_friction: [JointFriction; 2],
    plant_friction: [JointFriction; 2],
    estimator: Option<EstimatorConfig>,
    constraints: ConstraintMode,
) -> Run {
    let model = PlanarTwoLink::default();
    let nominal = nominal(&model);
    let mut config = planar_sine_config(constraints, estimator);
    config.model_friction = model_friction.to_vec();
    let mut tracker = LtvTracker::new(model, nominal.clone(), &config).unwrap();
    if constraints == ConstraintMode::Urdf {
        let bounds = recede_track::JointBounds {
            lower: DVector::from_element(2, -3.0),
            upper: DVector::from_element(2, 3.0),
            velocity: DVector::from_element(2, 10.0),
            effort: DVector::from_element(2, 60.0),
            margin: 0.0,
            torque_rate: None,
        };
        tracker = tracker
            .with_constraints(bounds, config.qp_settings())
            .unwrap();
    }
    let mut plant = RobotPlant::new(
        model,
        nominal.q[0].clone(),
        nominal.v[0].clone(),
        TS,
        config.substeps,
    )
    .unwrap();
    plant.friction = plant_friction.to_vec();
    let (mut error, mut disturbance, mut at_effort) = (0.0_f64, 0.0_f64, 0);
    let mut joint_error = [0.0_f64; 2];
    for k in 0..STEPS {
        let out = tracker.step(k, &plant.q, &plant.v).unwrap();
        let u = out.u.clone();
        if constraints == ConstraintMode::Urdf {
            assert!(u.amax() <= 60.0, "step {k}: u = {u}");
            at_effort += usize::from(u.amax() >= 60.0 * (1.0 - 1e-9));
        }
        if k as f64 * TS >= 1.0 {
            let e = &plant.q - &nominal.q[k];
            error = error.max(e.amax());
            for (j, worst) in joint_error.iter_mut().enumerate() {
                *worst = worst.max(e[j].abs());
            }
            if let Some(estimate) = &out.estimate {
                disturbance = disturbance.max(estimate.disturbance.amax());
            }
        }
        plant.step(&u).unwrap();
    }
    Run {
        error,
        joint_error,
        disturbance,
        at_effort,
    }
}

fn offset_free() -> Option<EstimatorConfig> {
    Some(EstimatorConfig::new(Measurement::Position, true))
}

const FRICTION: JointFriction = JointFriction {
    damping: 2.0,
    coulomb: 1.5,
};

#[test]
fn known_friction_tracks_as_the_frictionless_plant() {
    let none = JointFriction::NONE;
    let exact = run(none, none, None, ConstraintMode::None).error;
    let unknown = run(none, FRICTION, None, ConstraintMode::None).error;
    let known = run(FRICTION, FRICTION, None, ConstraintMode::None).error;
    println!("exact {exact:.2e}, friction unknown {unknown:.2e}, known {known:.2e} rad");
    // Measured 3.25e-5, 4.47e-3 and 3.23e-5 rad: known, the friction leaves nothing the
    // frictionless plant does not show.
    assert!(unknown > 1e-3, "unknown friction: {unknown:e}");
    assert!(known < 3.0 * exact, "known {known:e}, exact {exact:e}");
    // Within a torque box the start reaches (the compensated torque is clamped to the
    // effort): measured 3.48e-5 rad after 1 s, 21 steps at the effort.
    let limited = run(FRICTION, FRICTION, None, ConstraintMode::Urdf);
    println!(
        "with limits {:.2e} rad, {} steps at the effort",
        limited.error, limited.at_effort
    );
    assert!(limited.at_effort > 0, "the effort limit never bound");
    assert!(
        limited.error < 3.0 * exact,
        "with limits {:e}",
        limited.error
    );
}

#[test]
fn the_estimator_does_not_count_known_friction_twice() {
    let none = JointFriction::NONE;
    let unknown = run(none, FRICTION, offset_free(), ConstraintMode::None);
    let known = run(FRICTION, FRICTION, offset_free(), ConstraintMode::None);
    println!(
        "offset-free: friction unknown {:.2e} rad (|d̂| ≤ {:.2} N·m), known {:.2e} rad (|d̂| ≤ {:.2e})",
        unknown.error, unknown.disturbance, known.error, known.disturbance
    );
    // Unknown, d̂ carries the friction torque (≈ b v + f_c, up to 5.5 N·m measured); known,
    // the filter's model sees compensation and friction cancel, and d̂ keeps only what the
    // compensation misses: the Coulomb term at a reversal, where the plant's velocity
    // crosses zero a little off the reference's (0.35 N·m measured).
    assert!(unknown.disturbance > 1.0, "{:e}", unknown.disturbance);
    assert!(
        known.disturbance < 0.1 * unknown.disturbance,
        "d̂ {:e} with the friction known",
        known.disturbance
    );
    assert!(
        known.error < unknown.error,
        "{} vs {}",
        known.error,
        unknown.error
    );
}

#[test]
fn negative_or_non_finite_model_friction_is_refused() {
    let model = PlanarTwoLink::default();
    let nominal = nominal(&model);
    for friction in [
        JointFriction {
            damping: -1.0,
            coulomb: 0.0,
        },
        JointFriction {
            damping: 0.0,
            coulomb: f64::NAN,
        },
    ] {
        let mut config = TrackerConfig::default_for(2);
        config.constraints = ConstraintMode::None;
        config.model_friction = vec![friction; 2];
        let message = LtvTracker::new(model, nominal.clone(), &config)
            .err()
            .expect("refused")
            .to_string();
        assert!(message.contains("model friction"), "{message}");
    }
}

#[test]
fn friction_is_compensated_joint_by_joint() {
    let none = JointFriction::NONE;
    // Friction on the shoulder only, in the plant.
    let plant = [FRICTION, none];
    let exact = run(none, none, None, ConstraintMode::None);
    let known = run_per_joint(plant, plant, None, ConstraintMode::None);
    // The model credits the elbow with the shoulder's friction: the compensation pushes a
    // joint that has none.
    let everywhere = run_per_joint([FRICTION; 2], plant, None, ConstraintMode::None);
    println!(
        "per joint: exact {:.4e}, known per joint {:.4e}, credited to both {:.2e} (elbow {:.2e}) rad",
        exact.error, known.error, everywhere.error, everywhere.joint_error[1]
    );
    // Measured 3.19e-5 rad per joint (3.25e-5 exact); credited to both, the elbow 3.67e-3.
    assert!(known.error < 1.05 * exact.error, "{:e}", known.error);
    assert!(
        everywhere.joint_error[1] > 10.0 * known.joint_error[1],
        "elbow {:e} vs {:e}",
        everywhere.joint_error[1],
        known.joint_error[1]
    );
}

#[test]
fn model_friction_of_the_wrong_length_is_refused() {
    let model = PlanarTwoLink::default();
    let mut config = TrackerConfig::default_for(2);
    config.constraints = ConstraintMode::None;
    config.model_friction = vec![FRICTION; 3];
    let message = LtvTracker::new(model, nominal(&model), &config)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        message.contains("model friction") && message.contains("3 joints"),
        "{message}"
    );
}
