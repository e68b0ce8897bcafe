//! `recede bench`: closed-loop step times per solver and horizon, optionally against the
//! Python peer baseline in the same invocation.
use super::args::{
    choice, parse_count, parse_horizon, parse_non_negative, parse_positive, parse_substeps,
    QpChoice, CONSTRAINTS, LINEARIZATIONS, PLAN_DEFECTS, QP_SOLVERS, SOLVERS,
};
use super::robot_args::RobotArgs;
use anyhow::{Context, Result};
use clap::Args;
use recede::bench::{
    bench_crocoddyl, bench_peer, bench_solver, sqp_against_crocoddyl, BenchResult,
    ConvergedComparison, DdpPeerResult, PeerResult,
};
use recede::track::{ConstraintMode, Linearization, PlanDefect, Scenario, Solver, TrackError};
use recede_robot::display::Num;

#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct BenchArgs {
    #[command(flatten)]
    robot: RobotArgs,
    /// Control period Ts [s].
    #[arg(long, default_value = "0.001", value_parser = parse_positive)]
    ts: f64,
    /// Horizons to time, comma-separated.
    #[arg(long, default_value = "20", value_delimiter = ',', value_parser = parse_horizon)]
    horizon: Vec<usize>,
    /// Solvers to time, comma-separated.
    #[arg(
        long,
        default_value = "riccati,condensed",
        value_delimiter = ',',
        value_parser = choice(SOLVERS)
    )]
    solver: Vec<Solver>,
    /// Prepare the entering stages on a second thread: `off`, `on`, or `both` (each
    /// solver both ways).
    #[arg(long, value_enum, default_value = "off")]
    prefetch: Runs,
    /// Time the offset-free estimator (positions measured, the Kalman filter with the
    /// disturbance state): `off`, `on`, or `both` (each run without and with it; the report
    /// gives what the filter adds to the step median).
    #[arg(long, value_enum, default_value = "off")]
    offset_free: Runs,
    /// Where the stages are linearized, as `recede track --linearize`: `nominal`, `rti` (every
    /// stage every step along the shifted plan; its linearize and ZOH columns are that work)
    /// or `sqp`.
    #[arg(long, default_value = "nominal", value_parser = choice(LINEARIZATIONS))]
    linearize: Linearization,
    /// With --linearize rti|sqp: the step whose end a stage's defect takes, as `recede track
    /// --plan-defect`.
    #[arg(long, default_value = "exp-euler", value_parser = choice(PLAN_DEFECTS))]
    plan_defect: PlanDefect,
    /// Limits in the optimization: `none` (the closed-form solvers) or `urdf` (the QP).
    #[arg(long, default_value = "none", value_parser = choice(CONSTRAINTS))]
    constraints: ConstraintMode,
    /// QP solvers to time with --constraints urdf, comma-separated.
    #[arg(
        long,
        default_value = "ipm,clarabel",
        value_delimiter = ',',
        value_parser = choice(QP_SOLVERS)
    )]
    qp_solver: Vec<QpChoice>,
    /// RK4 steps per control period (plant and defect), as `recede track --substeps`.
    #[arg(long, default_value = "4", value_parser = parse_substeps)]
    substeps: usize,
    /// Simulated time of each run [s].
    #[arg(long, default_value = "1.0", value_parser = parse_positive)]
    duration: f64,
    /// Closed loops per row, the same computation each time (checked): the step figures
    /// pool their steps, so that a few saturated steps per run still give a median.
    #[arg(long, default_value = "1", value_parser = parse_count)]
    runs: usize,
    /// Initial offset of every joint from the reference [rad]; 0.3 on Panda saturates the
    /// torques at the start (the report then gives the steps with an active limit apart).
    #[arg(long, value_parser = parse_non_negative)]
    offset: Option<f64>,
    /// Also run Crocoddyl's FDDP and BoxFDDP (one iteration per step, warm-started with the
    /// shifted solution, the torque box in BoxFDDP) on the same scenario, with this Python:
    /// a venv with Crocoddyl and the `pin` it works with (`make crocoddyl-venv` makes
    /// .venv-crocoddyl).
    #[arg(long, value_name = "PYTHON")]
    crocoddyl: Option<std::path::PathBuf>,
    /// Also run the Python peer (Pinocchio + NumPy/SciPy, condensed) on the same scenario.
    #[arg(long)]
    peer: bool,
    /// Steps of each peer run (the peer is slow).
    #[arg(long, default_value = "300", value_parser = parse_count)]
    peer_steps: usize,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
    /// Also append the report to this Markdown file (`make bench` writes
    /// docs/benchmarks.md): the command, the UTC time, the commit and the machine.
    #[arg(long, value_name = "FILE", conflicts_with = "json")]
    record: Option<std::path::PathBuf>,
}

/// Which runs `--prefetch` and `--offset-free` ask for: without, with, or both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Runs {
    Off,
    On,
    Both,
}

impl Runs {
    fn settings(self) -> &'static [bool] {
        match self {
            Runs::Off => &[false],
            Runs::On => &[true],
            Runs::Both => &[false, true],
        }
    }
}

pub fn run(args: BenchArgs) -> Result<()> {
    let robot = args.robot.load(&[])?;
    let base = |horizon: usize| {
        let mut s = Scenario::for_robot(&robot.model);
        s.tracker.ts = args.ts;
        s.tracker.horizon = horizon;
        s.tracker.substeps = args.substeps;
        s.duration = args.duration;
        s.tracker.constraints = args.constraints;
        // As `recede track` does: with limits, the first stage from the measured state.
        s.tracker.relinearize_first = args.constraints == ConstraintMode::Urdf;
        s.tracker.linearization = args.linearize;
        s.tracker.plan_defect = args.plan_defect;
        s.amplitude = robot.reference.amplitude;
        s.frequency = robot.reference.frequency;
        if let Some(offset) = args.offset {
            s.offset = offset;
        }
        // A short run still reports a tracking error: over its second half at least.
        s.settle_time = s.settle_time.min(0.5 * s.duration);
        s
    };
    // Every setting is checked before a model is built or a log allocated.
    if let Some(python) = args.crocoddyl.as_ref().filter(|p| !p.is_file()) {
        anyhow::bail!(
            "--crocoddyl {}: no such interpreter; `make crocoddyl-venv` makes .venv-crocoddyl/bin/python with the pinned Crocoddyl",
            python.display()
        );
    }
    if let Some(file) = args.record.as_ref().filter(|f| f.is_dir()) {
        anyhow::bail!(
            "--record {}: is a directory; give a Markdown file such as docs/benchmarks.md",
            file.display()
        );
    }
    for &horizon in &args.horizon {
        check_scenario(&base(horizon), robot.model.dof(), &robot.name)?;
    }
    let mut results: Vec<BenchResult> = Vec::new();
    let mut peers: Vec<PeerResult> = Vec::new();
    let mut ddp: Vec<DdpPeerResult> = Vec::new();
    let mut converged: Vec<ConvergedComparison> = Vec::new();
    let mut qp_agreement: Vec<String> = Vec::new();
    for &horizon in &args.horizon {
        let scenario = base(horizon);
        let mut trajectories = Vec::new();
        let mut qp_trajectories: Vec<(String, Vec<nalgebra::DVector<f64>>)> = Vec::new();
        // With limits the QP replaces both closed-form solvers: one run per QP solver.
        let solvers: Vec<(Solver, Option<QpChoice>)> = if args.constraints == ConstraintMode::Urdf {
            args.qp_solver
                .iter()
                .map(|&qp| (Solver::Condensed, Some(qp)))
                .collect()
        } else {
            args.solver.iter().map(|&s| (s, None)).collect()
        };
        for &(solver, qp) in &solvers {
            for (&prefetch, &offset_free) in args
                .prefetch
                .settings()
                .iter()
                .flat_map(|p| args.offset_free.settings().iter().map(move |o| (p, o)))
            {
                let mut scenario = scenario.clone();
                scenario.tracker.prefetch = prefetch;
                scenario.tracker.estimator = offset_free.then(|| {
                    recede::track::EstimatorConfig::new(recede::track::Measurement::Position, true)
                });
                let name = match qp {
                    Some((qp_solver, qp_formulation)) => {
                        scenario.tracker.qp_solver = qp_solver;
                        scenario.tracker.qp_formulation = qp_formulation;
                        scenario.tracker.qp_name()
                    }
                    None => solver.name().to_string(),
                };
                let name = if args.linearize.along_plan() {
                    format!("{name}, {}", args.linearize.name())
                } else {
                    name
                };
                let label = run_label(&name, prefetch, offset_free);
                if !args.json {
                    let runs = if args.runs > 1 {
                        format!(" × {} runs", args.runs)
                    } else {
                        String::new()
                    };
                    errln!(
                        "timing {label} N = {horizon} ({} steps{runs})…",
                        scenario.steps()
                    );
                }
                let (mut result, q) = bench_solver(&robot, &scenario, solver, args.runs)
                    .with_context(|| format!("{label} N = {horizon}"))?;
                result.solver = name;
                if qp.is_none() && !offset_free {
                    trajectories.push((solver, prefetch, q));
                } else if qp.is_some() && !offset_free && !prefetch {
                    qp_trajectories.push((result.solver.clone(), q));
                }
                results.push(result);
            }
        }
        // The QP solvers solve one problem: their closed loops agree to their tolerances.
        if let Some(((first, q0), rest)) = qp_trajectories.split_first() {
            for (name, q) in rest {
                let diff = q0
                    .iter()
                    .zip(q)
                    .map(|(a, b)| (a - b).amax())
                    .fold(0.0, f64::max);
                qp_agreement.push(format!(
                    "N = {horizon}: the closed loops of {first} and {name} differ by {diff:.1e} rad at most"
                ));
            }
        }
        // Prefetch changes where the stages are computed, not what they are.
        for (solver, _, q) in trajectories.iter().filter(|(_, prefetch, _)| *prefetch) {
            let alone = trajectories.iter().find(|(s, p, _)| s == solver && !p);
            if let Some((_, _, q_alone)) = alone {
                if q != q_alone {
                    anyhow::bail!(
                        "{} N = {horizon}: the runs with and without prefetch gave different trajectories",
                        solver.name()
                    );
                }
            }
        }
        if args.peer {
            if !args.json {
                errln!(
                    "timing the Python peer N = {horizon} ({} steps)…",
                    args.peer_steps.min(scenario.steps())
                );
            }
            let mut peer_scenario = scenario.clone();
            peer_scenario.tracker.terminal = recede::track::Terminal::Q;
            peer_scenario.tracker.constraints = ConstraintMode::None;
            let (mut peer, q_peer) = bench_peer(
                &robot,
                &peer_scenario,
                args.peer_steps.min(scenario.steps()),
            )
            .context("Python peer")?;
            let ours = |s: Solver, prefetch: bool| {
                results
                    .iter()
                    .find(|r| {
                        r.solver == s.name()
                            && !r.offset_free
                            && r.prefetch == prefetch
                            && r.horizon == horizon
                    })
                    .map(|r| peer.step_us.median / r.step_us.median)
            };
            peer.ratio_to_condensed = ours(Solver::Condensed, false);
            peer.ratio_to_riccati = ours(Solver::Riccati, false);
            peer.ratio_to_riccati_prefetch = ours(Solver::Riccati, true);
            let condensed = trajectories
                .iter()
                .find(|(s, _, _)| *s == Solver::Condensed);
            if let Some((_, _, q)) = condensed {
                if q_peer.len() > q.len() || q_peer.iter().zip(q).any(|(a, b)| a.len() != b.len()) {
                    anyhow::bail!("the peer's trajectory does not match recede's in size");
                }
                let diff = q_peer
                    .iter()
                    .zip(q)
                    .flat_map(|(a, b)| a.iter().zip(b.iter()).map(|(x, y)| (x - y).abs()))
                    .fold(0.0, f64::max);
                peer.max_trajectory_difference = Some(diff);
            }
            peers.push(peer);
        }
        if let Some(python) = &args.crocoddyl {
            if !args.json {
                errln!(
                    "timing Crocoddyl FDDP and BoxFDDP N = {horizon} ({} steps)…",
                    scenario.steps()
                );
            }
            ddp.extend(bench_crocoddyl(&robot, &scenario, python).context("Crocoddyl peer")?);
            if matches!(args.linearize, Linearization::Sqp { .. }) {
                if !args.json {
                    errln!("solving step 0 to convergence: recede's SQP and Crocoddyl's FDDP N = {horizon}…");
                }
                converged.push(
                    sqp_against_crocoddyl(&robot, &scenario, python)
                        .context("SQP against Crocoddyl")?,
                );
            }
        }
    }
    let machine = machine_description();
    if args.json {
        let out = serde_json::json!({
            "robot": robot.name, "ts": args.ts, "machine": machine,
            "results": results,
            "peer": peers,
            "crocoddyl": ddp,
            "converged": converged,
        });
        outln!("{}", serde_json::to_string_pretty(&out)?)?;
        return Ok(());
    }
    let mut report = Vec::new();
    report.push(format!(
        "{}: closed-loop controller step, Ts = {} s, {} ({machine})",
        robot.name,
        Num(args.ts),
        if cfg!(debug_assertions) {
            "debug assertions on"
        } else {
            "release"
        }
    ));
    // The first column fits the longest run name.
    let width = results
        .iter()
        .map(|r| {
            run_label(&r.solver, r.prefetch, r.offset_free)
                .chars()
                .count()
        })
        .chain(peers.iter().map(|p| p.solver.chars().count()))
        .chain(ddp.iter().map(|p| p.solver.chars().count()))
        .fold(18, usize::max);
    report.push(format!(
        "{:<width$} {:>4} {:>10} {:>10} {:>10}   {:>9} {:>7} {:>8} {:>8} {:>6}",
        "solver",
        "N",
        "median µs",
        "p99 µs",
        "max µs",
        "linearize",
        "ZOH",
        "build",
        "solve",
        "wait"
    ));
    for r in &results {
        report.push(format!(
            "{:<width$} {:>4} {:>10.1} {:>10.1} {:>10.1}   {:>9.1} {:>7.1} {:>8.1} {:>8.1} {:>6}",
            run_label(&r.solver, r.prefetch, r.offset_free),
            r.horizon,
            r.step_us.median,
            r.step_us.p99,
            r.step_us.max,
            r.linearize_us,
            r.zoh_us,
            r.build_us,
            r.solve_us,
            if r.prefetch {
                format!("{:.1}", r.wait_us)
            } else {
                "-".into()
            }
        ));
    }
    for p in &peers {
        report.push(format!(
            "{:<width$} {:>4} {:>10.1} {:>10.1} {:>10.1}   {:>9.1} {:>7.1} {:>8.1} {:>8.1} {:>6}",
            p.solver,
            p.horizon,
            p.step_us.median,
            p.step_us.p99,
            p.step_us.max,
            p.linearize_us,
            p.zoh_us,
            p.build_us,
            p.solve_us,
            "-"
        ));
    }
    for p in &ddp {
        report.push(format!(
            "{:<width$} {:>4} {:>10.1} {:>10.1} {:>10.1}   {:>9} {:>7} {:>8} {:>8} {:>6}",
            p.solver,
            p.horizon,
            p.step_us.median,
            p.step_us.p99,
            p.step_us.max,
            "-",
            "-",
            "-",
            "-",
            "-"
        ));
    }
    report.extend(qp_agreement.iter().cloned());
    for r in results.iter().filter(|r| r.active_steps > 0) {
        if let Some(active) = &r.active_step_us {
            report.push(format!(
                "{} N = {}: {} step{} after the first with a limit active{}: median {:.1} µs, p99 {:.1} µs, max {:.1} µs",
                run_label(&r.solver, r.prefetch, r.offset_free),
                r.horizon,
                r.active_steps,
                if r.active_steps == 1 { "" } else { "s" },
                if r.runs > 1 { format!(" (over {} runs)", r.runs) } else { String::new() },
                active.median,
                active.p99,
                active.max
            ));
        }
    }
    for p in &ddp {
        let ours: Vec<String> = results
            .iter()
            .filter(|r| r.horizon == p.horizon && !r.offset_free)
            .map(|r| {
                format!(
                    "{:.1}× {}",
                    p.step_us.median / r.step_us.median,
                    run_label(&r.solver, r.prefetch, false)
                )
            })
            .collect();
        report.push(format!(
            "N = {}: {} ({}, 1 iteration per step) median {:.1} µs = {} (same run); max tracking error {:.2e} rad{}",
            p.horizon,
            p.solver,
            p.versions,
            p.step_us.median,
            if ours.is_empty() { "-".into() } else { ours.join(", ") },
            p.max_tracking_error_rad,
            if p.within_effort { "" } else { ", torque beyond the effort limit" }
        ));
    }
    for c in &converged {
        report.push(format!(
            "N = {}: step 0 to convergence: recede's SQP {:.10e} ({} QPs), Crocoddyl's FDDP {:.10e} ({} iterations{}); relative difference {:.1e}, inputs {:.1e} N·m apart ({})",
            c.horizon,
            c.sqp_cost,
            c.sqp_iterations,
            c.fddp_cost,
            c.fddp_iterations,
            if c.fddp_converged { "" } else { ", not converged" },
            c.relative_difference,
            c.max_input_difference,
            c.discretization
        ));
    }
    for r in results.iter().filter(|r| !r.prefetch && !ddp.is_empty()) {
        report.push(format!(
            "{} N = {}: max tracking error {:.2e} rad",
            run_label(&r.solver, false, r.offset_free),
            r.horizon,
            r.max_tracking_error_rad
        ));
    }
    for r in results.iter().filter(|r| !r.prefetch) {
        report.push(format!(
            "{} N = {}: replacing the reference costs {:.1} µs per stage of the horizon that uses a new node (linearize + ZOH + τ* and defect of the node; the step: {:.1} µs)",
            run_label(&r.solver, false, r.offset_free),
            r.horizon,
            r.replace_us_per_stage,
            r.step_us.median
        ));
    }
    for r in results.iter().filter(|r| r.offset_free) {
        let base = results.iter().find(|b| {
            !b.offset_free
                && b.solver == r.solver
                && b.horizon == r.horizon
                && b.prefetch == r.prefetch
        });
        if let Some(base) = base {
            report.push(format!(
                "{} N = {}: the offset-free estimator adds {:.1} µs to the step median ({:.1} → {:.1} µs, same run)",
                run_label(&r.solver, r.prefetch, false),
                r.horizon,
                r.step_us.median - base.step_us.median,
                base.step_us.median,
                r.step_us.median
            ));
        }
    }
    for r in results.iter().filter(|r| r.prefetch) {
        report.push(if args.linearize.along_plan() {
            format!(
                "{} N = {}: the second thread's ZOHs of the step's {} stages took {:.1} µs beside its linearizations; wait: what the step waited for them after its last",
                run_label(&r.solver, true, r.offset_free),
                r.horizon,
                r.horizon,
                r.prefetch_zoh_us
            )
        } else {
            format!(
                "{} N = {}: the prefetch thread's linearize {:.1} µs and ZOH {:.1} µs per stage ran beside the step; wait: what the step waited for it",
                run_label(&r.solver, true, r.offset_free),
                r.horizon,
                r.prefetch_linearize_us,
                r.prefetch_zoh_us
            )
        });
    }
    for p in &peers {
        let ratio = |r: Option<f64>| r.map_or("-".to_string(), |r| format!("{r:.0}×"));
        let prefetch = p
            .ratio_to_riccati_prefetch
            .map(|r| format!(", {r:.0}× slower than Riccati with prefetch"))
            .unwrap_or_default();
        report.push(format!(
            "N = {}: the Python peer is {} slower than condensed, {} slower than Riccati{prefetch} (same run); trajectories differ by {}",
            p.horizon,
            ratio(p.ratio_to_condensed),
            ratio(p.ratio_to_riccati),
            p.max_trajectory_difference.map_or("-".into(), |d| format!("{d:.1e} rad")),
        ));
    }
    for line in &report {
        outln!("{line}")?;
    }
    if let Some(file) = &args.record {
        record(file, &report).with_context(|| format!("--record: writing {}", file.display()))?;
    }
    Ok(())
}

/// Largest number of steps of one timed run: a run holds about `BYTES_PER_STEP` per step
/// (log, nominal, defects), so this caps it near 540 MB and 100 s on Panda; far fewer steps
/// already give stable percentiles.
pub const MAX_BENCH_STEPS: usize = 200_000;

/// Memory of a run per step, bytes: Panda (7 joints, Riccati) peaks at 93 MB for 2 000 steps
/// and 200 MB for 42 000.
const BYTES_PER_STEP: usize = 2_700;

/// The checks of `recede track` plus the bench's own, in the flags' words.
fn check_scenario(scenario: &Scenario, dof: usize, robot: &str) -> Result<()> {
    let (ts, duration) = (scenario.tracker.ts, scenario.duration);
    // The ratio, not `steps()`: it is what a huge --duration makes overflow.
    let steps = (duration / ts).round();
    if steps < 2.0 {
        anyhow::bail!(
            "--duration {} s is fewer than 2 periods of --ts {} s: nothing to time after the first step; give a longer --duration",
            Num(duration),
            Num(ts)
        );
    }
    if steps > MAX_BENCH_STEPS as f64 {
        anyhow::bail!(
            "--duration {} s at --ts {} s is more than the {MAX_BENCH_STEPS} steps a bench run takes at most (about {} MB of log): shorten --duration or lengthen --ts",
            Num(duration),
            Num(ts),
            MAX_BENCH_STEPS * BYTES_PER_STEP / 1_000_000
        );
    }
    // The reference's frequency is the registry's (bench has no flag for it): the fix is Ts.
    if scenario.frequency > 0.5 / ts {
        anyhow::bail!(
            "--ts {} s: {robot}'s reference at {} Hz needs Ts below 1/(2f) = {} s (Nyquist); give a shorter --ts",
            Num(ts),
            Num(scenario.frequency),
            Num(0.5 / scenario.frequency)
        );
    }
    scenario.validate(dof).map_err(|e| match e {
        TrackError::Setting { what, message } => {
            anyhow::anyhow!("--{}: {message}", what.replace(' ', "-"))
        }
        other => other.into(),
    })
}

/// A run's name in the table: the solver, and whether it prefetched.
fn run_label(solver: &str, prefetch: bool, offset_free: bool) -> String {
    let filter = if offset_free { " + offset-free" } else { "" };
    let thread = if prefetch { ", prefetch" } else { "" };
    format!("{solver}{filter}{thread}")
}

fn machine_description() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    format!("{cpu}, {cores} cores")
}

/// Appends `report` to the Markdown record `file` (created with its title if new).
pub(super) fn record(file: &std::path::Path, report: &[String]) -> Result<()> {
    use std::io::Write;
    let new = !file.exists();
    let mut out = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(file)?;
    if new {
        writeln!(
            out,
            "# Benchmarks\n\nWritten by `make bench` (release build): every figure of this \
             record comes from one run on one machine; compare rows of one run, not runs.\n"
        )?;
    }
    // The command as run, without the --record flag itself.
    let mut command = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        if arg == "--record" {
            args.next();
        } else if !arg.starts_with("--record=") {
            command.push(arg);
        }
    }
    writeln!(out, "## `recede {}`\n", command.join(" "))?;
    writeln!(
        out,
        "{} UTC, commit {}, {}\n",
        utc_now(),
        commit(),
        machine_description()
    )?;
    writeln!(out, "```text")?;
    for line in report {
        writeln!(out, "{line}")?;
    }
    writeln!(out, "```\n")?;
    Ok(())
}

/// The current UTC time as `YYYY-MM-DD HH:MM`.
fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rest) = ((secs / 86_400) as i64, secs % 86_400);
    // Days since 1970-01-01 to a civil date (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1_460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02} {:02}:{:02}",
        rest / 3_600,
        rest % 3_600 / 60
    )
}

/// The checked-out commit, if this is a git work tree.
fn commit() -> String {
    std::process::Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}
