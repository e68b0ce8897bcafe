//! Closed-loop timing of the tracker (`recede bench`), and the Python peer baseline run in the
//! same invocation (`python/baselines/ltv_mpc_peer.py`: Pinocchio + NumPy/SciPy, condensed,
//! `scipy.linalg.expm`), so that ratios come from one machine at one time.
use crate::setup::LoadedRobot;
use crate::track::{
    reference_nominal, run_tracking, LtvTracker, Percentiles, Scenario, Solver, TrackError,
    TrackSummary,
};
use nalgebra::DVector;
use recede_pinocchio::PinocchioModel;
use recede_robot::linearization::discrete_defects;
use recede_robot::Dynamics;
use recede_robot::NominalTrajectory;
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// One solver × horizon combination.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchResult {
    pub solver: String,
    /// The entering stages prepared on a second thread (`wait_us`: what the step waited
    /// for it; `prefetch_linearize_us`, `prefetch_zoh_us`: that thread's work per stage,
    /// beside the step; `linearize_us`, `zoh_us` stay the step's own).
    pub prefetch: bool,
    /// The offset-free Kalman filter ran with the step (positions measured).
    pub offset_free: bool,
    pub horizon: usize,
    /// Closed loops timed (`recede bench --runs`); the step figures pool their steps.
    pub runs: usize,
    pub steps: usize,
    pub step_us: Percentiles,
    pub linearize_us: f64,
    pub zoh_us: f64,
    pub build_us: f64,
    pub solve_us: f64,
    pub wait_us: f64,
    pub prefetch_linearize_us: f64,
    pub prefetch_zoh_us: f64,
    /// Max tracking error after the settling time (a correctness check of the run).
    pub max_tracking_error_rad: f64,
    /// Steps (after the first) whose QP had a limit active, and their step times: the
    /// steps a saturating start or a push makes (`None` without limits or without such a
    /// step).
    pub active_steps: usize,
    pub active_step_us: Option<Percentiles>,
    /// Replacing the reference from node 1 on (every stage of the first window uses a new
    /// node): median over repetitions of the whole call divided by the stages it prepared
    /// again, µs. Each such stage costs its linearization and ZOH plus `τ*` and the defect
    /// of one new node; nothing is rebuilt.
    pub replace_us_per_stage: f64,
}

/// Repetitions of the reference replacement that [`bench_solver`] times.
const REPLACEMENTS: usize = 50;

/// The peer's figures for one horizon.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PeerResult {
    pub solver: String,
    pub horizon: usize,
    pub steps: usize,
    pub step_us: Percentiles,
    pub linearize_us: f64,
    pub zoh_us: f64,
    pub build_us: f64,
    pub solve_us: f64,
    /// Median step of the peer / median step of recede's condensed solver, same horizon.
    pub ratio_to_condensed: Option<f64>,
    /// Median step of the peer / median step of recede's Riccati solver, same horizon.
    pub ratio_to_riccati: Option<f64>,
    /// The same against the Riccati solver with prefetch (two threads).
    pub ratio_to_riccati_prefetch: Option<f64>,
    /// Largest difference between the peer's and recede's closed-loop joint positions.
    pub max_trajectory_difference: Option<f64>,
}

/// Errors of a benchmark run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BenchError {
    #[error(transparent)]
    Track(#[from] TrackError),
    #[error(transparent)]
    Pinocchio(#[from] recede_pinocchio::PinocchioError),
    #[error(transparent)]
    Dynamics(#[from] recede_robot::DynamicsError),
    #[error("peer baseline: {0}")]
    Peer(String),
}

/// Time `runs` (≥ 1) closed loops of `scenario` with `solver`; returns the figures, which
/// pool the steps of every run, and the plant's joint coordinates along the run. The runs
/// are one computation repeated: a run whose trajectory differs in one bit is an error.
pub fn bench_solver(
    robot: &LoadedRobot,
    scenario: &Scenario,
    solver: Solver,
    runs: usize,
) -> Result<(BenchResult, Vec<DVector<f64>>), BenchError> {
    let mut scenario = scenario.clone();
    scenario.tracker.solver = solver;
    let mut model = PinocchioModel::from_robot_model(&robot.urdf, &robot.model)?;
    let nominal = reference_nominal(&robot.model, &mut model, &robot.home, &scenario)?;
    let replace_us_per_stage = time_replacement(robot, &model, &nominal, &scenario)?;
    let (mut step_us, mut active) = (Vec::new(), Vec::new());
    let mut timing: Vec<crate::track::StepTiming> = Vec::new();
    let mut first: Option<(Vec<DVector<f64>>, TrackSummary)> = None;
    for _ in 0..runs.max(1) {
        let model = model.duplicate()?;
        let plant = model.with_mismatch(1.0, 0.0)?;
        let (log, summary) = run_tracking(
            &robot.model,
            &robot.name,
            model,
            plant,
            nominal.clone(),
            &scenario,
            |_| {},
        )?;
        if let Some(why) = &summary.prefetch_stopped {
            // The row would time the sequential path under the prefetch label.
            return Err(BenchError::Track(TrackError::Setting {
                what: "prefetch",
                message: format!("the prefetch thread stopped during the run: {why}"),
            }));
        }
        active.extend(
            log.reports
                .iter()
                .zip(&log.step_us)
                .skip(1)
                .filter(|(r, _)| r.as_ref().is_some_and(|r| r.active > 0))
                .map(|(_, us)| *us),
        );
        // Step 0 builds the first window; the steady state is what a loop sees.
        step_us.extend_from_slice(steady(&log.step_us));
        timing.extend_from_slice(steady(&log.timing));
        match &first {
            Some((q, _)) if *q != log.q => {
                return Err(BenchError::Track(TrackError::Setting {
                    what: "runs",
                    message: "two runs of the same scenario gave different trajectories: \
                              their timings would pool two computations"
                        .into(),
                }))
            }
            Some(_) => {}
            None => first = Some((log.q, summary)),
        }
    }
    let (q, summary) = first.expect("runs.max(1) ≥ 1 loop ran");
    let part = |f: fn(&crate::track::StepTiming) -> f64| {
        Percentiles::of(&timing.iter().map(f).collect::<Vec<_>>()).median
    };
    Ok((
        BenchResult {
            solver: solver.name().to_string(),
            prefetch: scenario.tracker.prefetch,
            offset_free: scenario
                .tracker
                .estimator
                .as_ref()
                .is_some_and(|e| e.offset_free),
            horizon: scenario.tracker.horizon,
            runs: runs.max(1),
            steps: summary.steps,
            step_us: Percentiles::of(&step_us),
            linearize_us: part(|t| t.linearize_us),
            zoh_us: part(|t| t.zoh_us),
            build_us: part(|t| t.build_us),
            solve_us: part(|t| t.solve_us),
            wait_us: part(|t| t.wait_us),
            prefetch_linearize_us: part(|t| t.prefetch_linearize_us),
            prefetch_zoh_us: part(|t| t.prefetch_zoh_us),
            max_tracking_error_rad: summary.max_tracking_error_rad,
            active_steps: active.len(),
            active_step_us: (!active.is_empty()).then(|| Percentiles::of(&active)),
            replace_us_per_stage,
        },
        q,
    ))
}

/// [`BenchResult::replace_us_per_stage`]: a tracker of the scenario (its own Pinocchio
/// data) replaces nodes 1 … N + 1 of its reference with the same values, repeatedly.
fn time_replacement(
    robot: &LoadedRobot,
    model: &PinocchioModel,
    nominal: &NominalTrajectory,
    scenario: &Scenario,
) -> Result<f64, BenchError> {
    let mut config = scenario.tracker.clone();
    config.prefetch = false;
    let mut tracker =
        LtvTracker::for_robot(&robot.model, model.duplicate()?, nominal.clone(), &config)?;
    let tail = nominal.slice(1..config.horizon + 2)?;
    let mut per_stage = Vec::with_capacity(REPLACEMENTS);
    for _ in 0..REPLACEMENTS {
        let start = std::time::Instant::now();
        let stages = tracker.replace_reference(1, &tail)?;
        per_stage.push(start.elapsed().as_secs_f64() * 1e6 / stages.max(1) as f64);
    }
    Ok(Percentiles::of(&per_stage).median)
}

/// Every step but the first (which builds the whole window), unless there is only one.
fn steady<T>(values: &[T]) -> &[T] {
    if values.len() > 1 {
        &values[1..]
    } else {
        values
    }
}

/// The peer script, built in so that a binary moved away from the source tree still has it.
const PEER_SOURCE: &str = include_str!("../python/baselines/ltv_mpc_peer.py");

/// The peer script's path: in the source tree when it is there, else written from the built-in
/// copy to the temporary directory.
pub fn peer_script() -> Result<PathBuf, BenchError> {
    in_tree_or_temp(
        "python/baselines/ltv_mpc_peer.py",
        PEER_SOURCE,
        "recede-ltv_mpc_peer.py",
    )
}

/// The venv's Python interpreter (the same venv the bridge uses).
pub fn venv_python() -> Result<PathBuf, BenchError> {
    let env = recede_pinocchio::python_environment()?;
    Ok(env.venv.join("bin").join("python"))
}

/// The closed loop both Python peers run: the nominal, its torques and defects, the
/// weights and the start, as JSON; and the nominal joint coordinates `θ*_k`.
fn peer_input(
    robot: &LoadedRobot,
    scenario: &Scenario,
    steps: usize,
) -> Result<(serde_json::Value, Vec<DVector<f64>>), BenchError> {
    let mut model = PinocchioModel::from_robot_model(&robot.urdf, &robot.model)?;
    let nominal = reference_nominal(&robot.model, &mut model, &robot.home, scenario)?;
    let tau = nominal.inverse_dynamics(&mut model)?;
    let defects = if scenario.tracker.use_defect {
        discrete_defects(&mut model, &nominal, &tau, scenario.tracker.substeps)?
    } else {
        vec![DVector::zeros(2 * model.nv()); nominal.len() - 1]
    };
    let rows = |v: &[DVector<f64>]| v.iter().map(|x| x.as_slice().to_vec()).collect::<Vec<_>>();
    let offset = DVector::from_element(model.nv(), scenario.offset);
    let q0 = model.integrate(&nominal.q[0], &offset)?;
    let w = &scenario.tracker.weights;
    let effort: Vec<f64> = robot.model.joints.iter().map(|j| j.limits.effort).collect();
    let input = serde_json::json!({
        "urdf": robot.urdf, "locked": robot.model.locked, "ts": scenario.tracker.ts, "horizon": scenario.tracker.horizon,
        "steps": steps, "substeps": scenario.tracker.substeps,
        "q_weights": w.position.iter().chain(&w.velocity).collect::<Vec<_>>(), "r_weights": w.torque,
        "q_nominal": rows(&nominal.q), "v_nominal": rows(&nominal.v), "tau_nominal": rows(&tau),
        "defects": rows(&defects), "x0_q": q0.as_slice(), "x0_v": nominal.v[0].as_slice(),
        "theta_nominal": rows(&nominal.theta), "effort": effort,
    });
    Ok((input, nominal.theta))
}

/// Run the Python peer on the same scenario (condensed, P = Q as the peer writes it).
pub fn bench_peer(
    robot: &LoadedRobot,
    scenario: &Scenario,
    steps: usize,
) -> Result<(PeerResult, Vec<Vec<f64>>), BenchError> {
    let (input, _) = peer_input(robot, scenario, steps)?;
    let output = run_script(&venv_python()?, &peer_script()?, &input.to_string())?;
    let out: serde_json::Value = serde_json::from_str(&output)
        .map_err(|e| BenchError::Peer(format!("unreadable output: {e}")))?;
    let floats = |key: &str| -> Result<Vec<f64>, BenchError> {
        out[key]
            .as_array()
            .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
            .ok_or_else(|| BenchError::Peer(format!("output has no `{key}`")))
    };
    let median = |key: &str| -> Result<f64, BenchError> {
        Ok(Percentiles::of(steady(&floats(key)?)).median)
    };
    let q: Vec<Vec<f64>> = out["theta"]
        .as_array()
        .ok_or_else(|| BenchError::Peer("output has no `theta`".into()))?
        .iter()
        .map(|r| {
            r.as_array()
                .map(|r| r.iter().filter_map(|x| x.as_f64()).collect())
                .unwrap_or_default()
        })
        .collect();
    Ok((
        PeerResult {
            solver: "python-condensed".into(),
            horizon: scenario.tracker.horizon,
            steps,
            step_us: Percentiles::of(steady(&floats("step_us")?)),
            linearize_us: median("linearize_us")?,
            zoh_us: median("zoh_us")?,
            build_us: median("build_us")?,
            solve_us: median("solve_us")?,
            ratio_to_condensed: None,
            ratio_to_riccati: None,
            ratio_to_riccati_prefetch: None,
            max_trajectory_difference: None,
        },
        q,
    ))
}

/// One Crocoddyl solver's run on the scenario ([`bench_crocoddyl`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DdpPeerResult {
    /// `crocoddyl-fddp` or `crocoddyl-boxfddp`.
    pub solver: String,
    pub horizon: usize,
    pub steps: usize,
    /// The whole step: the window's references moved, one iteration from the shifted
    /// solution, the first torque read.
    pub step_us: Percentiles,
    /// Max |θ − θ*| after the settling time.
    pub max_tracking_error_rad: f64,
    /// Every applied torque within the effort limits.
    pub within_effort: bool,
    /// Crocoddyl's and Pinocchio's versions and the nodes' integrator.
    pub versions: String,
}

const CROCODDYL_SOURCE: &str = include_str!("../python/benchmarks/crocoddyl_peer.py");

/// Runs the Crocoddyl peer script on `input` with `python` (the script, and the condensed
/// peer it imports the model and the plant's RK4 from, in the source tree or written from
/// the built-in copies); its JSON output.
fn run_crocoddyl(
    python: &Path,
    input: &serde_json::Value,
) -> Result<serde_json::Value, BenchError> {
    let script = in_tree_or_temp(
        "python/benchmarks/crocoddyl_peer.py",
        CROCODDYL_SOURCE,
        "recede-peers/benchmarks/crocoddyl_peer.py",
    )?;
    in_tree_or_temp(
        "python/baselines/ltv_mpc_peer.py",
        PEER_SOURCE,
        "recede-peers/baselines/ltv_mpc_peer.py",
    )?;
    let output = run_script(python, &script, &input.to_string())?;
    serde_json::from_str(&output)
        .map_err(|e| BenchError::Peer(format!("unreadable Crocoddyl output: {e}")))
}

/// A JSON array of number arrays as rows (missing or non-numeric entries left out).
fn json_rows(v: &serde_json::Value) -> Vec<Vec<f64>> {
    v.as_array()
        .map(|rows| {
            rows.iter()
                .map(|r| {
                    r.as_array()
                        .map(|r| r.iter().filter_map(|x| x.as_f64()).collect())
                        .unwrap_or_default()
                })
                .collect()
        })
        .unwrap_or_default()
}

/// recede's SQP against Crocoddyl's FDDP, both to convergence, on the first step's problem
/// ([`sqp_against_crocoddyl`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConvergedComparison {
    pub horizon: usize,
    /// `Σ_{i=1}^{N} δx_iᵀQδx_i + Σ_{i=0}^{N−1} δu_iᵀRδu_i` of each plan (`P = Q` at `i = N`).
    pub sqp_cost: f64,
    pub fddp_cost: f64,
    /// `|sqp − fddp| / fddp`.
    pub relative_difference: f64,
    pub sqp_iterations: u32,
    pub fddp_iterations: u64,
    pub fddp_converged: bool,
    /// Largest difference of the two plans' inputs (N·m).
    pub max_input_difference: f64,
    /// The discretizations: Crocoddyl's RK4 nodes (one RK4 step per node) and recede's
    /// defect (`PlanDefect`, RK4 of `substeps` steps or exponential Euler).
    pub discretization: String,
}

/// The first step of `scenario` solved to convergence by recede's SQP (its tolerance and
/// iteration limit from the scenario, or 1e-10 N·m and 100 if it is not SQP) and by
/// Crocoddyl's FDDP on RK4 nodes (no torque box, `th_stop` 1e-16, at most 500 iterations)
/// from the same state, with the same nominal, weights and `P = Q`; both plans' costs in
/// one formula. With `PlanDefect::Rk4` and one substep the two discretize alike, and the
/// plans differ by what recede's Jacobians (of the linearized flow, not of the RK4 map)
/// leave: second order in `Ts` in the plan, of higher order in the cost.
pub fn sqp_against_crocoddyl(
    robot: &LoadedRobot,
    scenario: &Scenario,
    python: &Path,
) -> Result<ConvergedComparison, BenchError> {
    use recede_track::{ConstraintMode, Linearization, Plan, PlanDefect, Terminal};
    let mut scenario = scenario.clone();
    let n = scenario.tracker.horizon;
    scenario.tracker.constraints = ConstraintMode::None;
    scenario.tracker.solver = Solver::Riccati;
    scenario.tracker.terminal = Terminal::Q;
    scenario.tracker.prefetch = false;
    if !matches!(scenario.tracker.linearization, Linearization::Sqp { .. }) {
        scenario.tracker.linearization = Linearization::Sqp {
            tolerance: 1e-10,
            max_iterations: 100,
        };
    }
    let mut model = PinocchioModel::from_robot_model(&robot.urdf, &robot.model)?;
    let nominal = reference_nominal(&robot.model, &mut model, &robot.home, &scenario)?;
    let offset = DVector::from_element(model.nv(), scenario.offset);
    let q0 = model.integrate(&nominal.q[0], &offset)?;
    let v0 = nominal.v[0].clone();
    let mut tracker =
        LtvTracker::for_robot(&robot.model, model, nominal.clone(), &scenario.tracker)?;
    let sqp_iterations = tracker.step(0, &q0, &v0)?.sqp_iterations;
    let mut plan = Plan::default();
    tracker.plan_into(&mut plan)?;
    let tau = tracker.tau_star().to_vec();

    let (mut input, _) = peer_input(robot, &scenario, 1)?;
    input["integrator"] = serde_json::json!("rk4");
    input["converge"] = serde_json::json!({"iterations": 500, "tolerance": 1e-16});
    let out = run_crocoddyl(python, &input)?;
    let c = &out["converged"];
    let vectors = |v: &serde_json::Value| -> Vec<DVector<f64>> {
        json_rows(v).into_iter().map(DVector::from_vec).collect()
    };
    let (xs, us) = (vectors(&c["xs"]), vectors(&c["us"]));
    let nq = robot.model.dof();
    if xs.len() != n + 1 || us.len() != n {
        return Err(BenchError::Peer(format!(
            "Crocoddyl's converged plan has {} states and {} torques for N = {n}",
            xs.len(),
            us.len()
        )));
    }
    let w = &scenario.tracker.weights;
    let dynamics = tracker.dynamics_mut();
    let cost = |q: &[DVector<f64>], v: &[DVector<f64>], u: &[DVector<f64>]| {
        let mut j = 0.0;
        for i in 0..n {
            let dq = dynamics.difference(&nominal.q[i + 1], &q[i])?;
            for m in 0..nq {
                let dv = v[i][m] - nominal.v[i + 1][m];
                let du = u[i][m] - tau[i][m];
                j +=
                    w.position[m] * dq[m] * dq[m] + w.velocity[m] * dv * dv + w.torque[m] * du * du;
            }
        }
        Ok::<f64, recede_robot::DynamicsError>(j)
    };
    let sqp_cost = cost(&plan.q, &plan.v, &plan.u)?;
    let fq: Vec<DVector<f64>> = xs[1..]
        .iter()
        .map(|x| x.rows(0, x.len() - nq).into_owned())
        .collect();
    let fv: Vec<DVector<f64>> = xs[1..]
        .iter()
        .map(|x| x.rows(x.len() - nq, nq).into_owned())
        .collect();
    let fddp_cost = cost(&fq, &fv, &us)?;
    let max_input_difference = plan
        .u
        .iter()
        .zip(&us)
        .map(|(a, b)| (a - b).amax())
        .fold(0.0, f64::max);
    let defect = match scenario.tracker.plan_defect {
        PlanDefect::Rk4 => format!("RK4 of {} substeps", scenario.tracker.substeps),
        PlanDefect::ExpEuler => "exponential Euler".to_string(),
    };
    Ok(ConvergedComparison {
        horizon: n,
        sqp_cost,
        fddp_cost,
        relative_difference: (sqp_cost - fddp_cost).abs() / fddp_cost.abs(),
        sqp_iterations,
        fddp_iterations: c["iterations"].as_u64().unwrap_or(0),
        fddp_converged: c["converged"].as_bool().unwrap_or(false),
        max_input_difference,
        discretization: format!(
            "Crocoddyl {} RK4 nodes (one step each), recede's defect {defect}",
            out["versions"]["crocoddyl"].as_str().unwrap_or("?")
        ),
    })
}

/// Run Crocoddyl's FDDP and BoxFDDP (one iteration per step, warm-started with the shifted
/// solution) in the closed loop of `scenario`, with `python`: the interpreter of a venv with
/// the pinned Crocoddyl and `pin` (`make crocoddyl-venv`).
pub fn bench_crocoddyl(
    robot: &LoadedRobot,
    scenario: &Scenario,
    python: &Path,
) -> Result<Vec<DdpPeerResult>, BenchError> {
    let steps = scenario.steps();
    let (mut input, theta_nominal) = peer_input(robot, scenario, steps)?;
    input["solvers"] = serde_json::json!(["fddp", "boxfddp"]);
    input["integrator"] = serde_json::json!("euler");
    let out = run_crocoddyl(python, &input)?;
    let versions = format!(
        "Crocoddyl {}, pin {}, {} nodes",
        out["versions"]["crocoddyl"].as_str().unwrap_or("?"),
        out["versions"]["pin"].as_str().unwrap_or("?"),
        out["versions"]["integrator"].as_str().unwrap_or("?")
    );
    let effort: Vec<f64> = robot.model.joints.iter().map(|j| j.limits.effort).collect();
    let first_settled = (scenario.settle_time / scenario.tracker.ts).ceil() as usize;
    ["fddp", "boxfddp"]
        .iter()
        .map(|solver| {
            let run = &out[*solver];
            let step_us: Vec<f64> = run["step_us"]
                .as_array()
                .ok_or_else(|| BenchError::Peer(format!("Crocoddyl output has no `{solver}`")))?
                .iter()
                .filter_map(|x| x.as_f64())
                .collect();
            let theta = json_rows(&run["theta"]);
            let u = json_rows(&run["u"]);
            if theta.len() != steps || u.len() != steps {
                return Err(BenchError::Peer(format!(
                    "Crocoddyl {solver}: {} states and {} torques for {steps} steps",
                    theta.len(),
                    u.len()
                )));
            }
            let error = theta
                .iter()
                .zip(&theta_nominal)
                .skip(first_settled)
                .flat_map(|(a, b)| a.iter().zip(b.iter()).map(|(x, y)| (x - y).abs()))
                .fold(0.0, f64::max);
            let within_effort = u.iter().all(|u| {
                u.iter()
                    .zip(&effort)
                    .all(|(u, e)| u.abs() <= *e * (1.0 + 1e-12))
            });
            Ok(DdpPeerResult {
                solver: format!("crocoddyl-{solver}"),
                horizon: scenario.tracker.horizon,
                steps,
                step_us: Percentiles::of(steady(&step_us)),
                max_tracking_error_rad: error,
                within_effort,
                versions: versions.clone(),
            })
        })
        .collect()
}

/// `relative` under the source tree when it is there, else `source` written to `temp`
/// under the temporary directory.
fn in_tree_or_temp(relative: &str, source: &str, temp: &str) -> Result<PathBuf, BenchError> {
    let in_tree = Path::new(env!("CARGO_MANIFEST_DIR")).join(relative);
    if in_tree.is_file() {
        return Ok(in_tree);
    }
    let path = std::env::temp_dir().join(temp);
    let written = path
        .parent()
        .map_or(Ok(()), std::fs::create_dir_all)
        .and_then(|_| std::fs::write(&path, source));
    written.map_err(|e| BenchError::Peer(format!("cannot write {}: {e}", path.display())))?;
    Ok(path)
}

fn run_script(python: &Path, script: &Path, input: &str) -> Result<String, BenchError> {
    // One control loop is one thread: keep NumPy's BLAS from spreading over (and spinning on)
    // the other cores, as recede's own step does not either.
    let mut child = Command::new(python)
        .arg(script)
        .env("OPENBLAS_NUM_THREADS", "1")
        .env("OMP_NUM_THREADS", "1")
        .env("MKL_NUM_THREADS", "1")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| BenchError::Peer(format!("cannot start {}: {e}", python.display())))?;
    if let Some(mut stdin) = child.stdin.take() {
        stdin
            .write_all(input.as_bytes())
            .map_err(|e| BenchError::Peer(e.to_string()))?;
    }
    let out = child
        .wait_with_output()
        .map_err(|e| BenchError::Peer(e.to_string()))?;
    if !out.status.success() {
        return Err(BenchError::Peer(
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("failed")
                .to_string(),
        ));
    }
    String::from_utf8(out.stdout).map_err(|e| BenchError::Peer(e.to_string()))
}
