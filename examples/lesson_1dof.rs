//! The lesson's 1-DOF example through the library API, step by step:
//! ZOH model → condensed MPC (`H`, `F`, `K_N`) → DARE → receding-horizon loop.
//!
//! `cargo run --example lesson_1dof`
use nalgebra::{DMatrix, DVector};
use recede::mpc::receding::{ConstantReference, LinearPlant, RecedingHorizonLoop};
use recede::mpc::{solve_dare, CondensedMpc, Weights};
use recede::robot::LessonJoint;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (ts, horizon, steps) = (0.02, 20, 50);
    // §2: the joint's continuous model, discretized by zero-order hold.
    let joint = LessonJoint::new(1.0)?;
    let model = joint.discretize(ts)?;
    println!("A = {}B = {}", model.a, model.b);

    // §3: the condensed problem with P = Q, factored once.
    let q = DMatrix::from_diagonal(&DVector::from_vec(vec![10.0, 1.0]));
    let r = DMatrix::from_element(1, 1, 0.1);
    let weights = Weights::new(q.clone(), r.clone(), q.clone())?;
    let mut mpc = CondensedMpc::lti(&model.a, &model.b, &weights, horizon)?;

    // §5: the receding-horizon law is the state feedback K_N; with P = DARE it is K_∞.
    let dare = solve_dare(&model.a, &model.b, &q, &r)?;
    println!("K_N = {}K_∞ = {}", mpc.k_n(), dare.k);

    // §4: measure → reference → solve → apply the first move → advance.
    let mut plant = LinearPlant::new(
        model.a.clone(),
        model.b.clone(),
        DVector::from_vec(vec![0.5, 0.0]),
    )?;
    let closed = RecedingHorizonLoop::new().run(
        &mut plant,
        &mut mpc,
        &ConstantReference::zeros(2)?,
        steps,
        |step| {
            if step.k % 10 == 0 {
                println!(
                    "t = {:.2} s  q = {:+.6}  q̇ = {:+.6}  u = {:+.6}",
                    step.k as f64 * ts,
                    step.x[0],
                    step.x[1],
                    step.u[0]
                );
            }
        },
    )?;
    println!(
        "final state after {} steps: {}",
        closed.len(),
        closed.final_state.transpose()
    );
    Ok(())
}
