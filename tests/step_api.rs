//! The step API in a caller's own loop (measure → step → apply) gives `recede track`'s run
//! bit for bit, and reports the plan it applies the first move of.
use recede::robot::Dynamics;
use recede::setup::{load, pinocchio, RobotSpec};
use recede::track::{reference_nominal, run_tracking, LtvTracker, Plan, Scenario, StepReport};
use recede::tracker::RobotPlant;

#[test]
fn a_callers_loop_equals_recede_track_bit_for_bit() {
    let robot = load(&RobotSpec::Named("panda".into()), &[]).unwrap();
    let mut scenario = Scenario::for_robot(&robot.model);
    scenario.duration = 0.5;
    scenario.tracker.relinearize_first = true; // as `recede track` with the URDF limits
    let mut model = pinocchio(&robot).unwrap();
    let nominal = reference_nominal(&robot.model, &mut model, &robot.home, &scenario).unwrap();
    let plant_model = model.with_mismatch(1.0, 0.0).unwrap();
    let own_model = model.duplicate().unwrap();
    let (log, summary) = run_tracking(
        &robot.model,
        "panda",
        model,
        plant_model,
        nominal.clone(),
        &scenario,
        |_| {},
    )
    .unwrap();
    assert_eq!(summary.steps, 100);

    // The caller's loop: its own tracker, its own plant.
    let mut tracker =
        LtvTracker::for_robot(&robot.model, own_model, nominal.clone(), &scenario.tracker).unwrap();
    let mut plant_dynamics = pinocchio(&robot).unwrap();
    let offset = recede::nalgebra::DVector::from_element(7, scenario.offset);
    let q0 = plant_dynamics.integrate(&nominal.q[0], &offset).unwrap();
    plant_dynamics = plant_dynamics.with_mismatch(1.0, 0.0).unwrap();
    let mut plant = RobotPlant::new(
        plant_dynamics,
        q0,
        nominal.v[0].clone(),
        scenario.tracker.ts,
        scenario.tracker.substeps,
    )
    .unwrap();
    let mut plan = Plan::default();
    for k in 0..summary.steps {
        let out = tracker.step(k, &plant.q, &plant.v).unwrap();
        assert_eq!(out.k, k);
        assert_eq!(out.u, log.u[k], "step {k}");
        // The same QP outcome (the timing fields differ between runs).
        let untimed = |r: Option<StepReport>| {
            r.map(|r| StepReport {
                solve_us: 0.0,
                update_us: 0.0,
                ..r
            })
        };
        assert_eq!(untimed(out.report), untimed(log.reports[k]), "step {k}");
        let u = out.u.clone();
        if k % 25 == 0 {
            tracker.plan_into(&mut plan).unwrap();
            // The plan starts with the move the step returned (the QP's solution was applied).
            assert_eq!(plan.u.len(), scenario.tracker.horizon);
            assert_eq!(plan.u[0], u, "step {k}");
        }
        plant.step(&u).unwrap();
    }
}
