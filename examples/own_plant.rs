//! The tracker in a caller's own loop: measure → step → apply, with the caller's plant.
//!
//! The plant here is a planar 2-link arm whose second link is 20 % heavier than the
//! controller's model and that a constant torque pushes on, integrated by the caller with
//! a semi-implicit Euler step at 10 kHz (it could be a robot driver or a simulator). The
//! controller runs at 200 Hz with the arm's limits in its QP, and prints what each step did
//! and, now and then, the plan it applies the first move of. No Python: the closed-form
//! model of the arm.
//!
//! With `offset-free` the tracker measures the joint positions alone and runs its Kalman
//! filter with a disturbance state: the heavier link and the push are estimated as a joint
//! torque and cancelled, and the error drops from millirad to micro-rad.
//!
//! `cargo run --example own_plant [-- offset-free]`
use recede::nalgebra::DVector;
use recede::robot::{Dynamics, NominalTrajectory, PlanarTwoLink, Registry, RobotModel, Sinusoid};
use recede::tracker::{
    outcome_name, status_name, EstimatorConfig, LtvTracker, Measurement, Plan, TrackerConfig,
};

/// The caller's plant: its own integrator, its own (wrong) idea of the arm.
struct MyArm {
    dynamics: PlanarTwoLink,
    q: DVector<f64>,
    v: DVector<f64>,
    push: DVector<f64>,
}

impl MyArm {
    /// Hold `u` for `ts` seconds, in 50 semi-implicit Euler steps.
    fn apply(&mut self, u: &DVector<f64>, ts: f64) -> Result<(), Box<dyn std::error::Error>> {
        let h = ts / 50.0;
        for _ in 0..50 {
            let a = self.dynamics.aba(&self.q, &self.v, &(u + &self.push))?;
            self.v += h * a;
            self.q += h * &self.v;
        }
        Ok(())
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // The arm's joints and limits from its URDF; its dynamics in closed form.
    let urdf = Registry::builtin()?.get("planar_2link")?.urdf_path(None)?;
    let robot = RobotModel::from_urdf_file(&urdf, &Default::default())?;
    let model = PlanarTwoLink::default();

    let mut config = TrackerConfig::for_robot(&robot);
    config.relinearize_first = true; // the first stage from the measured state
    let offset_free = std::env::args().any(|a| a == "offset-free");
    if offset_free {
        config.estimator = Some(EstimatorConfig::new(Measurement::Position, true));
    }
    let steps = 400; // 2 s at Ts = 5 ms
    let path = Sinusoid {
        center: DVector::from_vec(vec![0.3, 0.5]),
        amplitude: DVector::from_vec(vec![0.3, 0.3]),
        frequency: DVector::from_vec(vec![0.5, 0.5]),
    };
    let nominal = NominalTrajectory::sample(&model, &path, config.ts, steps + config.horizon + 1)?;
    let mut tracker = LtvTracker::for_robot(&robot, model, nominal.clone(), &config)?;

    let mut arm = MyArm {
        dynamics: PlanarTwoLink {
            m2: 1.2 * model.m2,
            ..model
        },
        q: nominal.q[0].add_scalar(0.05),
        v: nominal.v[0].clone(),
        push: DVector::from_vec(vec![0.5, -0.3]),
    };
    let mut plan = Plan::default();
    let mut worst: f64 = 0.0;
    for k in 0..steps {
        // Measure (here: read the simulator), step, apply.
        // Positions alone with the estimator: the v passed is not read.
        let out = tracker.step(k, &arm.q, &arm.v)?;
        let u = out.u.clone();
        if let Some(report) = out.report.filter(|_| k % 100 == 0) {
            println!(
                "step {k:3}: u = [{:+8.3}, {:+8.3}] N·m, QP {} ({} Riccati recursion{}), applied {}, {:.0} µs",
                u[0],
                u[1],
                status_name(report.status),
                report.iterations,
                if report.iterations == 1 { "" } else { "s" },
                outcome_name(report.outcome),
                out.step_us,
            );
            tracker.plan_into(&mut plan)?;
            let last = plan.q.len() - 1;
            println!(
                "          plan: q[k+1] = [{:+.4}, {:+.4}], q[k+{}] = [{:+.4}, {:+.4}] rad",
                plan.q[0][0],
                plan.q[0][1],
                last + 1,
                plan.q[last][0],
                plan.q[last][1],
            );
        }
        arm.apply(&u, config.ts)?;
        if k >= 200 {
            worst = worst.max((&arm.q - &nominal.q[k + 1]).amax());
        }
    }
    println!("max tracking error over the last second: {worst:.2e} rad");
    if let Some(estimate) = &tracker.last_output().estimate {
        println!(
            "estimated disturbance d̂ = [{:+.4}, {:+.4}] N·m",
            estimate.disturbance[0], estimate.disturbance[1]
        );
    }
    Ok(())
}
