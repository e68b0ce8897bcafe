//! Linearization along the plan (real-time iteration and SQP) on the planar two-link arm,
//! whose dynamics are closed-form: the closed loops against the RK4 plant, the SQP plan
//! against an RK4 simulation of its own inputs, and the preparation split.

mod common;

use common::planar_tracking_setup;
use recede_track::{Linearization, LtvTracker, Plan, RobotPlant, Solver, TrackerConfig};

/// A closed loop of `steps` from every joint `offset` rad off the nominal: the cost
/// `Σ δxᵀQδx + δuᵀRδu` (computed here from the weights), the largest joint error over the
/// second half, and the most QPs a step after the first took.
fn closed_loop(linearization: Linearization, offset: f64, steps: usize) -> (f64, f64, u32) {
    let (arm, nominal, mut config, steps) = planar_tracking_setup(Solver::Riccati, steps);
    config.linearization = linearization;
    let mut tracker = LtvTracker::new(arm, nominal.clone(), &config).unwrap();
    let q0 = nominal.q[0].add_scalar(offset);
    let mut plant = RobotPlant::new(arm, q0, nominal.v[0].clone(), config.ts, 4).unwrap();
    let w = &config.weights;
    let (mut cost, mut late_error, mut most) = (0.0, 0.0_f64, 0);
    for k in 0..steps {
        let out = tracker.step(k, &plant.q, &plant.v).unwrap();
        if k > 0 {
            most = most.max(out.sqp_iterations);
        }
        let u = out.u.clone();
        for j in 0..2 {
            let e = plant.q[j] - nominal.q[k][j];
            let ev = plant.v[j] - nominal.v[k][j];
            let du = u[j] - tracker.tau_star()[k][j];
            cost += w.position[j] * e * e + w.velocity[j] * ev * ev + w.torque[j] * du * du;
            if k >= steps / 2 {
                late_error = late_error.max(e.abs());
            }
        }
        plant.step(&u).unwrap();
    }
    (cost, late_error, most)
}

fn sqp(tolerance: f64, max_iterations: u32) -> Linearization {
    Linearization::Sqp {
        tolerance,
        max_iterations,
    }
}

/// From 0.5 rad off the reference, where the nominal's linearization is poor: RTI's cost
/// is within 5 % of SQP's and below the nominal's, and SQP converges within its limit.
#[test]
fn rti_costs_about_what_sqp_costs_and_less_than_the_nominal_far_from_the_reference() {
    let steps = 150;
    let (nominal, _, _) = closed_loop(Linearization::Nominal, 0.5, steps);
    let (rti, _, one) = closed_loop(Linearization::Rti, 0.5, steps);
    let (converged, _, most) = closed_loop(sqp(1e-9, 30), 0.5, steps);
    // The first step has no plan to start from and iterates (8 QPs); the others take one.
    assert_eq!(one, 1);
    assert!(most < 30, "SQP took {most} QPs in a step");
    // Measured: nominal 2.3470e4, RTI 2.33969e4, SQP 2.33969e4.
    assert!(rti <= 1.05 * converged, "rti {rti:e}, sqp {converged:e}");
    assert!(rti < nominal, "rti {rti:e}, nominal {nominal:e}");
}

/// Near the reference RTI tracks as well as the nominal linearization does.
#[test]
fn rti_tracks_as_well_as_the_nominal_near_the_reference() {
    let (_, nominal, _) = closed_loop(Linearization::Nominal, 0.02, 200);
    let (_, rti, _) = closed_loop(Linearization::Rti, 0.02, 200);
    assert!(
        rti <= 1.1 * nominal,
        "rti {rti:e} rad, nominal {nominal:e} rad"
    );
}

/// The converged SQP plan meets the nonlinear dynamics: its inputs, held over each period
/// from the measured state by RK4 (an integrator independent of the exponential Euler
/// step the stages take), reach the plan's states to the integrators' difference.
#[test]
fn the_sqp_plan_meets_the_nonlinear_dynamics() {
    let (arm, nominal, mut config, _) = planar_tracking_setup(Solver::Riccati, 20);
    config.linearization = sqp(1e-11, 50);
    config.weights.torque = vec![1e-1; 2];
    let mut tracker = LtvTracker::new(arm, nominal.clone(), &config).unwrap();
    let q0 = nominal.q[0].add_scalar(0.5);
    let out = tracker.step(0, &q0, &nominal.v[0]).unwrap();
    assert!(out.sqp_iterations < 50, "{} QPs", out.sqp_iterations);
    let mut plan = Plan::default();
    tracker.plan_into(&mut plan).unwrap();
    let mut plant = RobotPlant::new(arm, q0.clone(), nominal.v[0].clone(), config.ts, 16).unwrap();
    let mut worst = 0.0_f64;
    for i in 0..config.horizon {
        plant.step(&plan.u[i]).unwrap();
        worst = worst.max((&plant.q - &plan.q[i]).amax());
    }
    // Exponential Euler against RK4 at Ts = 10 ms over 10 periods, torques up to 93 N·m:
    // measured 2.5e-3 rad (the local error of exponential Euler is third order in Ts).
    assert!(worst < 7.5e-3, "{worst:e} rad");
    // The nominal's linearization predicts the same inputs far worse.
    config.linearization = Linearization::Nominal;
    let mut along_nominal = LtvTracker::new(arm, nominal.clone(), &config).unwrap();
    along_nominal.step(0, &q0, &nominal.v[0]).unwrap();
    along_nominal.plan_into(&mut plan).unwrap();
    let mut plant = RobotPlant::new(arm, q0.clone(), nominal.v[0].clone(), config.ts, 16).unwrap();
    let mut nominal_worst = 0.0_f64;
    for i in 0..config.horizon {
        plant.step(&plan.u[i]).unwrap();
        nominal_worst = nominal_worst.max((&plant.q - &plan.q[i]).amax());
    }
    // Measured 5.6e-2 rad.
    assert!(nominal_worst > 10.0 * worst, "{nominal_worst:e} rad");
}

/// [`LtvTracker::prepare`] before the measurement does the step's preparation: the step
/// then gives the bits of a step that prepares itself, and a prepared step linearizes
/// nothing.
#[test]
fn preparing_before_the_measurement_gives_the_same_torques() {
    let (arm, nominal, mut config, steps) = planar_tracking_setup(Solver::Riccati, 30);
    config.linearization = Linearization::Rti;
    let mut split = LtvTracker::new(arm, nominal.clone(), &config).unwrap();
    let mut whole = LtvTracker::new(arm, nominal.clone(), &config).unwrap();
    let q0 = nominal.q[0].add_scalar(0.3);
    let mut plant = RobotPlant::new(arm, q0, nominal.v[0].clone(), config.ts, 4).unwrap();
    for k in 0..steps {
        split.prepare(k).unwrap();
        let u = split.step(k, &plant.q, &plant.v).unwrap().u.clone();
        let whole_out = whole.step(k, &plant.q, &plant.v).unwrap();
        assert_eq!(u, whole_out.u, "step {k}");
        plant.step(&u).unwrap();
    }
}

/// Settings that cannot work are refused by name.
#[test]
fn bad_sqp_settings_are_refused() {
    for (linearization, open_loop, what) in [
        (sqp(0.0, 10), false, "SQP tolerance"),
        (sqp(f64::NAN, 10), false, "SQP tolerance"),
        (sqp(1e-8, 0), false, "SQP iterations"),
        (Linearization::Rti, true, "linearization"),
    ] {
        let mut config = TrackerConfig::default_for(2);
        config.linearization = linearization;
        config.open_loop = open_loop;
        match config.validate(2) {
            Err(recede_track::TrackError::Setting { what: w, .. }) => assert_eq!(w, what),
            other => panic!("{linearization:?}: {other:?}"),
        }
    }
}

/// With prefetch the second thread discretizes each stage while the step linearizes the
/// next: the torques are those of one thread, bit for bit, for RTI and SQP, and the thread
/// did the work (the step's own ZOH time is zero).
#[test]
fn the_second_thread_gives_the_torques_of_one() {
    for linearization in [Linearization::Rti, sqp(1e-9, 10)] {
        let (arm, nominal, mut config, steps) = planar_tracking_setup(Solver::Riccati, 40);
        config.linearization = linearization;
        let mut one = LtvTracker::new(arm, nominal.clone(), &config).unwrap();
        let mut two = LtvTracker::new(arm, nominal.clone(), &config).unwrap();
        two.enable_prefetch().unwrap();
        assert!(two.prefetching());
        let q0 = nominal.q[0].add_scalar(0.3);
        let mut plant = RobotPlant::new(arm, q0, nominal.v[0].clone(), config.ts, 4).unwrap();
        for k in 0..steps {
            let u = one.step(k, &plant.q, &plant.v).unwrap().u.clone();
            let out = two.step(k, &plant.q, &plant.v).unwrap();
            assert_eq!(u, out.u, "{linearization:?}, step {k}");
            assert_eq!(out.timing.zoh_us, 0.0, "{linearization:?}, step {k}");
            assert!(
                out.timing.prefetch_zoh_us > 0.0,
                "{linearization:?}, step {k}"
            );
            plant.step(&u).unwrap();
        }
        assert!(two.prefetching(), "{:?}", two.prefetch_stopped());
    }
}
