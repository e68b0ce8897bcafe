//! The LTV tracker on native (Python-free) models: the lesson's joint.
use nalgebra::DVector;
use recede::mpc::receding::RecedingHorizonLoop;
use recede::robot::simulate::RobotPlant;
use recede::robot::{LessonJoint, NominalTrajectory, Sinusoid};
use recede::track::{LtvTracker, Scenario, Solver, TrackWeights, TrackedPlant};

fn run(use_defect: bool, offset: f64, solver: Solver) -> f64 {
    let joint = LessonJoint::new(1.0).unwrap();
    let ts = 0.005;
    let horizon = 20;
    let steps = 600;
    let path = Sinusoid {
        center: DVector::from_element(1, 0.0),
        amplitude: DVector::from_element(1, 0.3),
        frequency: DVector::from_element(1, 0.5),
    };
    let nominal = NominalTrajectory::sample(&joint, &path, ts, steps + horizon + 1).unwrap();
    let q0 = nominal.q[0].add_scalar(offset);
    let v0 = nominal.v[0].clone();
    let mut scenario = Scenario::default_for(1);
    scenario.ts = ts;
    scenario.horizon = horizon;
    scenario.weights = TrackWeights::uniform(1, 1e4, 1.0, 1e-3);
    scenario.substeps = 2;
    scenario.use_defect = use_defect;
    scenario.solver = solver;
    let mut tracker = LtvTracker::new(joint, nominal.clone(), &scenario).unwrap();
    let mut plant = TrackedPlant::new(RobotPlant::new(joint, q0, v0, ts, 2).unwrap(), 0.0, 0.0, 1);
    let mut worst: f64 = 0.0;
    let closed = RecedingHorizonLoop::new()
        .run(
            &mut plant,
            &mut tracker,
            &recede::mpc::receding::ConstantReference::zeros(2),
            steps,
            |_| {},
        )
        .unwrap();
    for (k, x) in closed.states.iter().enumerate().skip(200) {
        worst = worst.max((x[0] - nominal.q[k][0]).abs());
    }
    worst
}

#[test]
fn double_integrator_tracks_a_sinusoid() {
    // For the double integrator the ZOH model and the defect are exact, so what remains is the
    // optimal compromise: a sampled sinusoid is not exactly reachable with piecewise-constant
    // torque (measured 3.1e-7 rad). Ignoring the defect leaves a model error (8.5e-6 rad).
    let with = run(true, 0.0, Solver::Condensed);
    let without = run(false, 0.0, Solver::Condensed);
    assert!(with < 1e-6, "with defect: {with:e}");
    assert!(
        without > 10.0 * with,
        "without defect: {without:e}, with: {with:e}"
    );
    // An initial offset decays as the closed loop of the exact LTI model.
    let offset = run(true, 0.05, Solver::Condensed);
    assert!(offset < 1e-5, "after an offset: {offset:e}");
}

#[test]
fn riccati_and_condensed_give_the_same_closed_loop() {
    let (a, b) = (
        run(true, 0.05, Solver::Condensed),
        run(true, 0.05, Solver::Riccati),
    );
    assert!((a - b).abs() < 1e-12, "{a:e} vs {b:e}");
}
