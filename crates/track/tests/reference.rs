//! References that change while the tracker runs: replaced from a node on, or streamed one
//! sample at a time. Both must give the closed loop of a tracker built from the start on the
//! reference that results.
use recede_robot::{NominalTrajectory, PlanarTwoLink, Sinusoid};
use recede_track::nalgebra::DVector;
use recede_track::RobotPlant;
use recede_track::{ConstraintMode, LtvTracker, Solver, TrackError, TrackWeights, TrackerConfig};

const STEPS: usize = 80;

fn config(solver: Solver, constraints: ConstraintMode) -> TrackerConfig {
    let mut config = TrackerConfig::default_for(2);
    config.ts = 0.01;
    config.horizon = 10;
    config.weights = TrackWeights::uniform(2, 1e4, 1.0, 1e-3);
    config.solver = solver;
    config.constraints = constraints;
    config
}

fn sampled(
    center: [f64; 2],
    amplitude: [f64; 2],
    frequency: f64,
    nodes: usize,
) -> NominalTrajectory {
    let path = Sinusoid {
        center: DVector::from_row_slice(&center),
        amplitude: DVector::from_row_slice(&amplitude),
        frequency: DVector::from_element(2, frequency),
    };
    NominalTrajectory::sample(&PlanarTwoLink::default(), &path, 0.01, nodes).unwrap()
}

/// `a` up to node `at`, `b` from there on.
fn spliced(a: &NominalTrajectory, b: &NominalTrajectory, at: usize) -> NominalTrajectory {
    let mut out = a.slice(0..at).unwrap();
    let tail = b.slice(at..b.len()).unwrap();
    out.theta.extend(tail.theta);
    out.q.extend(tail.q);
    out.v.extend(tail.v);
    out.a.extend(tail.a);
    out
}

/// Runs `STEPS` steps on a plant started 0.02 rad off the first node; `before(k, tracker)`
/// runs before step k.
fn closed_loop(
    mut tracker: LtvTracker<PlanarTwoLink>,
    start: &NominalTrajectory,
    mut before: impl FnMut(usize, &mut LtvTracker<PlanarTwoLink>),
) -> Vec<DVector<f64>> {
    let arm = PlanarTwoLink::default();
    let mut plant = RobotPlant::new(
        arm,
        start.q[0].add_scalar(0.02),
        start.v[0].clone(),
        0.01,
        4,
    )
    .unwrap();
    let mut inputs = Vec::new();
    for k in 0..STEPS {
        before(k, &mut tracker);
        let u = tracker.step(k, &plant.q, &plant.v).unwrap().u.clone();
        plant.step(&u).unwrap();
        inputs.push(u);
    }
    inputs
}

fn bounds() -> recede_track::JointBounds {
    recede_track::JointBounds {
        lower: DVector::from_element(2, -3.0),
        upper: DVector::from_element(2, 3.0),
        velocity: DVector::from_element(2, 10.0),
        effort: DVector::from_element(2, 200.0),
        torque_rate: None,
        margin: 0.02,
    }
}

fn build(config: &TrackerConfig, nominal: &NominalTrajectory) -> LtvTracker<PlanarTwoLink> {
    let tracker = LtvTracker::new(PlanarTwoLink::default(), nominal.clone(), config).unwrap();
    match config.constraints {
        ConstraintMode::Urdf => tracker
            .with_constraints(bounds(), config.qp_settings())
            .unwrap(),
        ConstraintMode::None => tracker,
    }
}

/// The two references of these tests and the node where the second replaces the first.
fn references() -> (NominalTrajectory, NominalTrajectory, usize) {
    let nodes = STEPS + 11;
    (
        sampled([0.3, -0.4], [0.4, 0.5], 0.7, nodes),
        sampled([0.1, 0.2], [0.2, 0.3], 1.1, nodes),
        25,
    )
}

#[test]
fn a_reference_replaced_ahead_of_the_horizon_gives_the_loop_of_one_built_on_it() {
    // Replaced before step 10 from node 25 on: the window (nodes 9 … 18) has not reached the
    // new part, so no stage is prepared again and every move is that of a tracker built on
    // the spliced reference, bit for bit (also with the limits in a QP).
    let (first, second, at) = references();
    for (solver, constraints) in [
        (Solver::Riccati, ConstraintMode::None),
        (Solver::Condensed, ConstraintMode::None),
        (Solver::Riccati, ConstraintMode::Urdf),
    ] {
        let config = config(solver, constraints);
        let want = closed_loop(
            build(&config, &spliced(&first, &second, at)),
            &first,
            |_, _| {},
        );
        let got = closed_loop(build(&config, &first), &first, |k, tracker| {
            if k == 10 {
                let replaced = tracker
                    .replace_reference(at, &second.slice(at..second.len()).unwrap())
                    .unwrap();
                assert_eq!(replaced, 0);
            }
        });
        assert_eq!(got, want, "{solver:?}, {constraints:?}");
    }
}

#[test]
fn a_reference_replaced_inside_the_horizon_prepares_only_the_stages_that_use_it() {
    // Replaced before step 20 from node 25 on: the window (nodes 19 … 28, as step 19 left
    // it) holds five stages that use a new node (stage 24 through its defect); step 20 then
    // brings stage 29 in from the new reference. From then on the moves are those of a
    // tracker built on the spliced reference and started at step 20 at the same states.
    let (first, second, at) = references();
    for solver in [Solver::Riccati, Solver::Condensed] {
        let config = config(solver, ConstraintMode::None);
        let mut replaced_run = build(&config, &first);
        // With the stages prepared on a second thread, which restarts on the new reference.
        let mut prefetched = build(&config, &first);
        prefetched.enable_prefetch().unwrap();
        let mut fresh = build(&config, &spliced(&first, &second, at));
        let arm = PlanarTwoLink::default();
        let mut plant = RobotPlant::new(
            arm,
            first.q[0].add_scalar(0.02),
            first.v[0].clone(),
            0.01,
            4,
        )
        .unwrap();
        for k in 0..STEPS {
            if k == 20 {
                let replaced = replaced_run
                    .replace_reference(at, &second.slice(at..second.len()).unwrap())
                    .unwrap();
                assert_eq!(replaced, 5, "{solver:?}");
                let tail = second.slice(at..second.len()).unwrap();
                assert_eq!(prefetched.replace_reference(at, &tail).unwrap(), 5);
            }
            let u = replaced_run.step(k, &plant.q, &plant.v).unwrap().u.clone();
            let with_thread = prefetched.step(k, &plant.q, &plant.v).unwrap();
            assert_eq!(with_thread.u, u, "{solver:?}, step {k}, prefetch");
            if k >= 20 {
                let want = fresh.step(k, &plant.q, &plant.v).unwrap();
                assert_eq!(u, want.u, "{solver:?}, step {k}");
            }
            plant.step(&u).unwrap();
        }
        assert!(
            prefetched.prefetching(),
            "{:?}",
            prefetched.prefetch_stopped()
        );
    }
}

#[test]
fn a_streamed_reference_gives_the_loop_of_the_whole_one() {
    let config = config(Solver::Riccati, ConstraintMode::None);
    let nodes = STEPS + config.horizon;
    let whole = sampled([0.3, -0.4], [0.4, 0.5], 0.7, nodes);
    let want = closed_loop(
        LtvTracker::new(PlanarTwoLink::default(), whole.clone(), &config).unwrap(),
        &whole,
        |_, _| {},
    );
    // The tracker starts with N + 1 nodes and gets one sample before each later step.
    let start = whole.slice(0..config.horizon + 1).unwrap();
    let tracker = LtvTracker::new(PlanarTwoLink::default(), start, &config).unwrap();
    let got = closed_loop(tracker, &whole, |k, tracker| {
        if k > 0 {
            let j = k + config.horizon;
            tracker
                .push_reference(&whole.theta[j], &whole.v[j], &whole.a[j])
                .unwrap();
        }
    });
    assert_eq!(got, want);
}

#[test]
fn a_step_past_the_streamed_reference_says_what_to_push() {
    let config = config(Solver::Riccati, ConstraintMode::None);
    let whole = sampled([0.3, -0.4], [0.4, 0.5], 0.7, config.horizon + 3);
    let mut tracker = LtvTracker::new(PlanarTwoLink::default(), whole.clone(), &config).unwrap();
    let mut plant = RobotPlant::new(
        PlanarTwoLink::default(),
        whole.q[0].clone(),
        whole.v[0].clone(),
        0.01,
        4,
    )
    .unwrap();
    for k in 0..3 {
        let u = tracker.step(k, &plant.q, &plant.v).unwrap().u.clone();
        plant.step(&u).unwrap();
    }
    let err = tracker.step(3, &plant.q, &plant.v).unwrap_err();
    assert!(
        matches!(
            err,
            TrackError::ReferenceTooShort {
                step: 3,
                needed: 13,
                last: 12
            }
        ),
        "{err}"
    );
    assert!(
        err.to_string()
            .contains("push more samples (push_reference)"),
        "{err}"
    );
    // The past cannot change; a gap after the end is refused; both leave the tracker as it was.
    let tail = whole.slice(0..2).unwrap();
    for (from, message) in [
        (
            2,
            "node 2 is at or before the last step (2): only later nodes can change",
        ),
        (14, "node 14 leaves a gap after the last node 12"),
    ] {
        let err = tracker.replace_reference(from, &tail).unwrap_err();
        assert!(
            matches!(&err, TrackError::Setting { what: "reference", message: m } if m == message),
            "{err}"
        );
    }
    // One more sample and the step runs.
    let j = 13;
    let next = sampled([0.3, -0.4], [0.4, 0.5], 0.7, j + 1);
    tracker
        .push_reference(&next.theta[j], &next.v[j], &next.a[j])
        .unwrap();
    tracker.step(3, &plant.q, &plant.v).unwrap();
}
