//! References that change while the tracker runs.
//!
//! 1. A planner replaces the reference half way: the planar arm tracks a slow sinusoid, and
//!    at t = 1 s a faster one around another centre takes over from node 120 on (0.2 s
//!    ahead, so the horizon sees it coming). Only the stages that use a new node are
//!    prepared again.
//! 2. A teleoperation stream: the tracker starts with N + 1 samples and gets one more per
//!    step, as an operator's device would send them.
//!
//! `cargo run --example online_reference`
use recede::nalgebra::DVector;
use recede::robot::{NominalTrajectory, PlanarTwoLink, Sinusoid};
use recede::tracker::RobotPlant;
use recede::tracker::{ConstraintMode, LtvTracker, TrackerConfig};

fn sinusoid(center: [f64; 2], amplitude: f64, frequency: f64, nodes: usize) -> NominalTrajectory {
    let path = Sinusoid {
        center: DVector::from_row_slice(&center),
        amplitude: DVector::from_element(2, amplitude),
        frequency: DVector::from_element(2, frequency),
    };
    let ts = TrackerConfig::default_for(2).ts;
    NominalTrajectory::sample(&PlanarTwoLink::default(), &path, ts, nodes)
        .expect("a valid sinusoid")
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let arm = PlanarTwoLink::default();
    let mut config = TrackerConfig::default_for(2);
    config.constraints = ConstraintMode::None;
    let (steps, n) = (400, config.horizon);

    // 1. Replaced from node 120 on, at step 80.
    let slow = sinusoid([0.3, 0.5], 0.3, 0.5, steps + n + 1);
    let fast = sinusoid([0.0, 0.8], 0.2, 1.0, steps + n + 1);
    let mut tracker = LtvTracker::new(arm, slow.clone(), &config)?;
    let mut plant = RobotPlant::new(arm, slow.q[0].clone(), slow.v[0].clone(), config.ts, 4)?;
    let mut worst: f64 = 0.0;
    for k in 0..steps {
        if k == 80 {
            let started = std::time::Instant::now();
            let stages = tracker.replace_reference(120, &fast.slice(120..fast.len())?)?;
            println!(
                "step {k}: reference replaced from node 120 on ({stages} stages of the horizon \
                 prepared again, {:.0} µs)",
                started.elapsed().as_secs_f64() * 1e6
            );
        }
        let u = tracker.step(k, &plant.q, &plant.v)?.u.clone();
        plant.step(&u)?;
        let reference = if k + 1 >= 120 { &fast } else { &slow };
        if k >= 300 {
            worst = worst.max((&plant.q - &reference.q[k + 1]).amax());
        }
    }
    println!("replaced: max error on the new reference over the last 0.5 s: {worst:.2e} rad");

    // 2. Streamed: one sample per step after the first N + 1.
    let stream = sinusoid([0.3, 0.5], 0.3, 0.5, steps + n);
    let mut tracker = LtvTracker::new(arm, stream.slice(0..n + 1)?, &config)?;
    let mut plant = RobotPlant::new(arm, stream.q[0].clone(), stream.v[0].clone(), config.ts, 4)?;
    let mut worst: f64 = 0.0;
    for k in 0..steps {
        if k > 0 {
            let j = k + n;
            tracker.push_reference(&stream.theta[j], &stream.v[j], &stream.a[j])?;
        }
        let u = tracker.step(k, &plant.q, &plant.v)?.u.clone();
        plant.step(&u)?;
        worst = worst.max((&plant.q - &stream.q[k + 1]).amax());
    }
    println!("streamed: {steps} samples pushed one per step, max error {worst:.2e} rad");
    // The stream stops: the next step says what it needs.
    if let Err(e) = tracker.step(steps, &plant.q, &plant.v) {
        println!("after the stream ends: {e}");
    }
    Ok(())
}
