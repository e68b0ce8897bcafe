//! Tracking a sinusoid on every joint of an example-robot-data arm through the library API:
//! registry → urdf-rs model + Pinocchio model → reference inside the limits → LTV MPC loop.
//!
//! `cargo run --example track_arm -- panda` (or `ur5`, `z1`, …)
use recede::setup::{load, pinocchio, RobotSpec};
use recede::track::{reference_nominal, run_tracking, Scenario};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let name = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "panda".to_string());
    let robot = load(&RobotSpec::Named(name), &[])?;
    let mut model = pinocchio(&robot)?;
    // The simulated robot: 10 % heavier links than the controller's model.
    let plant = model.with_mismatch(1.1, 0.0)?;

    let mut scenario = Scenario::for_robot(&robot.model);
    scenario.amplitude = robot.reference.amplitude;
    scenario.frequency = robot.reference.frequency;
    let nominal = reference_nominal(&robot.model, &mut model, &robot.home, &scenario)?;
    let (log, summary) = run_tracking(
        &robot.model,
        &robot.name,
        model,
        plant,
        nominal,
        &scenario,
        |_| {},
    )?;

    println!(
        "{}: {} steps, plant links +10 %",
        summary.robot,
        log.t.len()
    );
    println!(
        "max tracking error after {} s: {:.3e} rad",
        scenario.settle_time, summary.max_tracking_error_rad
    );
    for (joint, rms) in summary
        .joint_names
        .iter()
        .zip(&summary.rms_tracking_error_rad)
    {
        println!("  {joint:<24} RMS error {rms:.3e} rad");
    }
    println!(
        "controller step median {:.0} µs, max |u|/effort {:.2}",
        summary.step_time_us.median, summary.max_torque_ratio
    );
    Ok(())
}
