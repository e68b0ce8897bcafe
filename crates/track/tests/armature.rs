//! The armature estimate of offset-free tracking ([`recede_track::armature`]): a rotor
//! inertia the model lacks, several times the joint's own, loses the offset-free loop
//! without it and tracks with it.
mod common;

use common::{planar_sine, planar_sine_config, TS};
use recede_robot::PlanarTwoLink;
use recede_track::nalgebra::DVector;
use recede_track::{ConstraintMode, EstimatorConfig, LtvTracker, Measurement, RobotPlant};

const STEPS: usize = 600;

struct Run {
    /// Largest position error over `t ≥ 1 s` (rad).
    error: f64,
    /// `Ĵ` at the last step.
    armature: DVector<f64>,
}

/// The planar arm tracking offset-free, its plant with `armature` the model lacks.
fn run(armature: [f64; 2], estimate: bool) -> Run {
    let model = PlanarTwoLink::default();
    let nominal = planar_sine(&model, STEPS + 21);
    let mut filter = EstimatorConfig::new(Measurement::Position, true);
    filter.armature = estimate;
    let config = planar_sine_config(ConstraintMode::None, Some(filter));
    let mut tracker = LtvTracker::new(model, nominal.clone(), &config).unwrap();
    let plant_arm = PlanarTwoLink { armature, ..model };
    let mut plant = RobotPlant::new(
        plant_arm,
        nominal.q[0].clone(),
        nominal.v[0].clone(),
        TS,
        config.substeps,
    )
    .unwrap();
    let (mut error, mut last) = (0.0_f64, DVector::zeros(2));
    for k in 0..STEPS {
        let out = tracker.step(k, &plant.q, &plant.v).unwrap();
        let u = out.u.clone();
        last.copy_from(&out.estimate.as_ref().unwrap().armature);
        if k as f64 * TS >= 1.0 {
            error = error.max((&plant.q - &nominal.q[k]).amax());
        }
        if plant.step(&u).is_err() {
            return Run {
                error: f64::INFINITY,
                armature: last,
            };
        }
    }
    Run {
        error,
        armature: last,
    }
}

#[test]
fn an_unknown_armature_is_estimated_and_tracked_offset_free() {
    // The elbow's own inertia is 0.33 kg·m²: the plant's is ten times that.
    let armature = [0.0, 3.0];
    let exact = run([0.0; 2], true).error;
    let without = run(armature, false);
    let with = run(armature, true);
    println!(
        "exact {exact:.2e}, armature unknown {:.2e}, estimated {:.2e} rad, Ĵ = {:?}",
        without.error,
        with.error,
        with.armature.as_slice()
    );
    assert_eq!(
        without.armature,
        DVector::zeros(2),
        "not estimated, not reported"
    );
    // Measured: without the estimate the plant's simulation diverges; with it 3.19e-5 rad
    // against 3.24e-5 for the exact plant, Ĵ_2 = 2.377 (the ridge's 3/(1+ρ) = 2.5 but for
    // 4.9 %, the correlation of the joints' accelerations), Ĵ_1 = 0.
    assert!(
        without.error > 1e-2,
        "without the estimate: {:e}",
        without.error
    );
    assert!(
        with.error < 1.2 * exact,
        "with {:e}, exact {exact:e}",
        with.error
    );
    let shrunk = armature[1] / (1.0 + recede_track::armature::RIDGE);
    let relative = (with.armature[1] - shrunk).abs() / shrunk;
    assert!(relative < 0.1, "Ĵ = {:?}", with.armature.as_slice());
    assert!(
        with.armature[0] < 0.05,
        "Ĵ = {:?}",
        with.armature.as_slice()
    );
}
