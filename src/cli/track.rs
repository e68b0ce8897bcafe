//! `recede track`: closed-loop tracking of joint references on an arm.
use super::args::{
    choice, name_of, parse_finite, parse_horizon, parse_joint_source, parse_joint_values,
    parse_joint_values_non_negative, parse_list_value, parse_non_negative, parse_positive,
    parse_push, parse_substeps, JointSource, List, QpChoice, CONSTRAINTS, LINEARIZATIONS,
    MEASUREMENTS, PLAN_DEFECTS, QP_SOLVERS, REFERENCES, SOLVERS, TERMINALS,
};
use super::robot_args::RobotArgs;
use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use recede::output::RunDirectory;
use recede::plot::{self, Panel, Series};
use recede::setup::{display_path, dynamics, pinocchio_data_bytes, LoadedRobot};
use recede::track::{
    estimator, reference_nominal, run_tracking_until, ConstraintMode, EstimatorConfig,
    Linearization, Measurement, PlanDefect, QpSolver, ReferenceKind, Scenario, Solver, StopReason,
    Terminal, TrackError, TrackLog, TrackSummary, TrackWeights,
};
use recede_robot::simulate::JointValues;
use recede_robot::LimitOverride;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct TrackArgs {
    #[command(flatten)]
    robot: RobotArgs,
    /// Simulated time [s].
    #[arg(long, default_value = "3.0", value_parser = parse_positive, help_heading = "Reference")]
    duration: f64,
    /// Control period Ts [s].
    #[arg(long, default_value = "0.005", value_parser = parse_positive, help_heading = "Controller")]
    ts: f64,
    /// Prediction horizon N (steps).
    #[arg(long, default_value = "20", value_parser = parse_horizon, help_heading = "Controller")]
    horizon: usize,
    /// Reference shape.
    #[arg(long, default_value = "sine", value_parser = choice(REFERENCES), help_heading = "Reference")]
    reference: ReferenceKind,
    /// Reference from a CSV file instead: a header `t,q_<joint>,…` (every joint; optionally
    /// `v_<joint>`, `a_<joint>` for every joint), one row per sample at increasing t [s];
    /// resampled at Ts by the natural cubic spline through q (v, a its derivatives, or the
    /// file's v, a interpolated linearly).
    #[arg(long, value_name = "FILE", conflicts_with_all = ["amplitude", "frequency"], help_heading = "Reference")]
    reference_csv: Option<PathBuf>,
    /// Reference amplitude per joint [rad], clipped to each joint's position range
    /// (default: the registry's, 0.3).
    #[arg(long, value_parser = parse_non_negative, help_heading = "Reference")]
    amplitude: Option<f64>,
    /// Reference frequency [Hz] (default: the registry's, 0.5).
    #[arg(long, value_parser = parse_non_negative, help_heading = "Reference")]
    frequency: Option<f64>,
    /// Limits in the optimization: `urdf` (a QP: effort hard, position and velocity soft) or
    /// `none` (the closed-form solvers; limits are only reported).
    #[arg(long, default_value = "urdf", value_parser = choice(CONSTRAINTS), help_heading = "Limits")]
    constraints: ConstraintMode,
    /// Back-off of the soft position and velocity limits in the QP, as a fraction of each
    /// limit (default 0.02; 0.05 with --offset-free, whose model is known to be wrong).
    #[arg(long, value_parser = parse_non_negative, help_heading = "Limits")]
    limit_margin: Option<f64>,
    /// Largest torque change between two periods [N·m] (with --constraints urdf).
    #[arg(long, value_parser = parse_positive, help_heading = "Limits")]
    torque_rate: Option<f64>,
    /// Override URDF limits per joint: JOINT:KIND=VALUE,... with KIND one of lower, upper,
    /// velocity, effort (e.g. panda_joint1:effort=40).
    #[arg(long = "limit", value_name = "JOINT:KIND=VALUE,...", value_parser = parse_limit_overrides, allow_hyphen_values = true, help_heading = "Limits")]
    limits: Option<Overrides>,
    /// Scale every link's mass and inertia of the simulated robot by this factor (1.2 = +20 %).
    #[arg(long, default_value = "1.0", value_parser = parse_positive, help_heading = "Simulation")]
    mismatch: f64,
    /// Payload at the last link of the simulated robot [kg].
    #[arg(long, default_value = "0", value_parser = parse_non_negative, help_heading = "Simulation")]
    payload: f64,
    /// Viscous damping of the simulated robot's joints, torque −b·q̇ [N·m·s/rad]: one value
    /// for every joint, one per joint as B1,B2,… in model order, or `urdf` for the URDF's
    /// dynamics element (its damping).
    #[arg(long, value_name = "B[,...]|urdf", default_value = "0", value_parser = parse_joint_source, help_heading = "Simulation")]
    damping: JointSource,
    /// Coulomb (dry) friction of the simulated robot's joints, torque
    /// −f_c·tanh(q̇ / 1e-3 rad/s) [N·m]: one value for every joint, one per joint, or `urdf`
    /// for the URDF's dynamics element (its friction).
    #[arg(long, value_name = "F[,...]|urdf", default_value = "0", value_parser = parse_joint_source, help_heading = "Simulation")]
    friction: JointSource,
    /// Armature (rotor inertia) added to the simulated robot's joints: M(q) + diag(I_a)
    /// [kg·m²]; one value for every joint, or one per joint.
    #[arg(long, value_name = "I[,...]", default_value = "0", value_parser = parse_joint_values_non_negative, help_heading = "Simulation")]
    armature: JointValues,
    /// Armature the controller's model knows (the plant has it too, plus --armature):
    /// M(q) + diag(I_m) in the model [kg·m²]; one value for every joint, or one per joint.
    #[arg(long, value_name = "I[,...]", default_value = "0", value_parser = parse_joint_values_non_negative, help_heading = "Simulation")]
    model_armature: JointValues,
    /// Viscous damping the controller's model knows (the plant has it too, plus --damping):
    /// the controller adds b·v̄ to its torque, v̄ the velocity it plans over the period
    /// [N·m·s/rad]; one value for every joint, one per joint, or `urdf`.
    #[arg(long, value_name = "B[,...]|urdf", default_value = "0", value_parser = parse_joint_source, help_heading = "Simulation")]
    model_damping: JointSource,
    /// Coulomb friction the controller's model knows (the plant has it too, plus
    /// --friction): the controller adds f_c·tanh(v̄* / 1e-3 rad/s), v̄* the reference's
    /// velocity over the period [N·m]; one value for every joint, one per joint, or `urdf`.
    #[arg(long, value_name = "F[,...]|urdf", default_value = "0", value_parser = parse_joint_source, help_heading = "Simulation")]
    model_friction: JointSource,
    /// Encoder resolution of the measured joint positions [rad]: the controller sees
    /// round(q / r)·r (0 = exact).
    #[arg(long, default_value = "0", value_parser = parse_non_negative, help_heading = "Simulation")]
    encoder_resolution: f64,
    /// Constant torque bias of the simulated robot's joints, added to the commanded torque
    /// [N·m]: one value for every joint, or one per joint (also --disturbance).
    #[arg(long = "bias", visible_alias = "disturbance", value_name = "N·m[,...]", default_value = "0", value_parser = parse_joint_values, allow_hyphen_values = true, help_heading = "Simulation")]
    disturbance: JointValues,
    /// Standard deviation of a random torque disturbance drawn each period [N·m].
    #[arg(long, default_value = "0", value_parser = parse_non_negative, help_heading = "Simulation")]
    random_disturbance: f64,
    /// Standard deviation of measurement noise on q [rad] and q̇ [rad/s].
    #[arg(long, default_value = "0", value_parser = parse_non_negative, help_heading = "Simulation")]
    noise: f64,
    /// Standard deviation of encoder noise on the measured q only [rad] (q̇ untouched),
    /// added after --noise and before --encoder-resolution; drawn from its own stream of
    /// --seed, so that 0 leaves the run as it is without it.
    #[arg(long, value_name = "SIGMA", default_value = "0", value_parser = parse_non_negative, help_heading = "Simulation")]
    encoder_noise: f64,
    /// One-period input delay: the torque computed at step k drives the simulated robot
    /// during period k+1 (the first also drives period 0). The log keeps the commanded torque.
    #[arg(long, help_heading = "Simulation", num_args = 0..=1, require_equals = true, value_name = "BOOL", default_value = "false", default_missing_value = "true", hide_default_value = true, hide_possible_values = true, action = clap::ArgAction::Set)]
    delay: bool,
    /// The controller knows the one-period input delay (and the simulated robot has it: sets
    /// --delay): each step predicts the state at the end of the current period under the
    /// torque already sent, and plans the next period from there.
    #[arg(long, help_heading = "Simulation", num_args = 0..=1, require_equals = true, value_name = "BOOL", default_value = "false", default_missing_value = "true", hide_default_value = true, hide_possible_values = true, action = clap::ArgAction::Set)]
    model_delay: bool,
    /// An impulse on one joint of the simulated robot, JOINT=N·m·s@t: the torque impulse/Ts
    /// during the period that starts at the step nearest t (repeat the flag for more).
    #[arg(long = "push", value_name = "JOINT=N·m·s@t", value_parser = parse_push, allow_hyphen_values = true, help_heading = "Simulation")]
    pushes: Vec<recede::track::Push>,
    /// When the step reference (--reference step) steps [s].
    #[arg(long, default_value = "0.1", value_parser = parse_non_negative, help_heading = "Reference")]
    step_time: f64,
    /// Initial position offset on every joint [rad].
    #[arg(long, default_value = "0.05", value_parser = parse_finite, allow_hyphen_values = true, help_heading = "Reference")]
    offset: f64,
    /// Apply the nominal torque τ* without feedback (lesson, Problem 5).
    #[arg(long, help_heading = "Controller", num_args = 0..=1, require_equals = true, value_name = "BOOL", default_value = "false", default_missing_value = "true", hide_default_value = true, hide_possible_values = true, action = clap::ArgAction::Set)]
    open_loop: bool,
    /// Leave the discrete defect d_k out of the prediction model.
    #[arg(long, help_heading = "Controller", num_args = 0..=1, require_equals = true, value_name = "BOOL", default_value = "false", default_missing_value = "true", hide_default_value = true, hide_possible_values = true, action = clap::ArgAction::Set)]
    no_defect: bool,
    /// Offset-free tracking: a Kalman filter estimates a joint-torque disturbance (random
    /// walk) with the state, and the controller cancels it; a constant torque the model
    /// lacks (a bias, the gravity of a mass error or payload) then leaves no steady error.
    #[arg(long, help_heading = "Controller", num_args = 0..=1, require_equals = true, value_name = "BOOL", default_value = "false", default_missing_value = "true", hide_default_value = true, hide_possible_values = true, action = clap::ArgAction::Set)]
    offset_free: bool,
    /// With --offset-free: estimate the rotor inertia (armature) the model lacks from the
    /// measured motion and the applied torques, and apply it with the planned acceleration
    /// (not with --model-delay). `--estimate-armature=false` leaves the model's inertia as
    /// it is.
    #[arg(long, help_heading = "Controller", num_args = 0..=1, require_equals = true, value_name = "BOOL", default_value = "true", default_missing_value = "true", hide_default_value = true, hide_possible_values = true, action = clap::ArgAction::Set)]
    estimate_armature: bool,
    /// What the controller measures: `position` (encoders; a Kalman filter estimates the
    /// velocities) or `state`. Default: position with --offset-free; else state, used as
    /// measured without a filter.
    #[arg(long, value_parser = choice(MEASUREMENTS), help_heading = "Controller")]
    measure: Option<Measurement>,
    /// Kalman filter: measurement noise of the joint positions σ_q [rad].
    #[arg(long, default_value_t = estimator::DEFAULT_POSITION_NOISE, value_parser = parse_positive, help_heading = "Controller")]
    kf_position_noise: f64,
    /// Kalman filter: measurement noise of the joint velocities σ_v [rad/s] (--measure state).
    #[arg(long, default_value_t = estimator::DEFAULT_VELOCITY_NOISE, value_parser = parse_positive, help_heading = "Controller")]
    kf_velocity_noise: f64,
    /// Kalman filter: the model's acceleration error σ_a [rad/s²], white over each period.
    #[arg(long, default_value_t = estimator::DEFAULT_ACCELERATION_NOISE, value_parser = parse_positive, help_heading = "Controller")]
    kf_acceleration_noise: f64,
    /// Kalman filter: random-walk rate of the torque disturbance, as the acceleration it
    /// causes, σ_d [rad/s²/√s] (--offset-free; the torque's covariance per step is
    /// σ_d² Ts³ B_v⁻¹ B_v⁻ᵀ ≈ σ_d² Ts M M, from the stage's velocity rows B_v of B):
    /// how fast the estimate may follow a changing disturbance.
    #[arg(long, default_value_t = estimator::DEFAULT_DISTURBANCE_RATE, value_parser = parse_positive, help_heading = "Controller")]
    kf_disturbance_rate: f64,
    /// Solver of the unconstrained problem (--constraints none): the lesson's condensed form,
    /// or the Riccati recursion. With limits the QP solves it.
    #[arg(long, value_parser = choice(SOLVERS), help_heading = "Controller")]
    solver: Option<Solver>,
    /// Prepare the stages that enter the horizon (linearization and ZOH) on a second thread
    /// while the step runs the recursion; with --linearize rti|sqp, discretize each stage
    /// there while the step linearizes the next: the same moves, a shorter step.
    #[arg(long, help_heading = "Controller", num_args = 0..=1, require_equals = true, value_name = "BOOL", default_value = "false", default_missing_value = "true", hide_default_value = true, hide_possible_values = true, action = clap::ArgAction::Set)]
    prefetch: bool,
    /// Where the stages are linearized: `nominal` (along the reference), `rti` (real-time
    /// iteration: every stage, every step, along the last plan shifted by one period; one
    /// QP) or `sqp` (that iterated at each new plan until it settles).
    #[arg(long, default_value = "nominal", value_parser = choice(LINEARIZATIONS), help_heading = "Controller")]
    linearize: Linearization,
    /// With --linearize sqp: stop when no input of the plan moves by more than this [N·m]
    /// and no state by more than it [rad, rad/s].
    #[arg(long, default_value_t = recede::track::SQP_TOLERANCE, value_parser = parse_positive, help_heading = "Controller")]
    sqp_tolerance: f64,
    /// With --linearize sqp: at most this many QPs per step.
    #[arg(long, default_value_t = recede::track::SQP_MAX_ITERATIONS, help_heading = "Controller")]
    sqp_iterations: u32,
    /// With --linearize rti|sqp: the step whose end a stage's defect takes, `exp-euler`
    /// (x̄ ⊕ Γ f, no further call) or `rk4` (--substeps RK4 steps).
    #[arg(long, default_value = "exp-euler", value_parser = choice(PLAN_DEFECTS), help_heading = "Controller")]
    plan_defect: PlanDefect,
    /// Model of the first stage of each horizon: `measured` (the ZOH of the linearization at
    /// the measured state, with its affine term) or `nominal`. Default: measured with
    /// constraints, else nominal.
    #[arg(long, value_enum, help_heading = "Controller")]
    first_stage: Option<FirstStage>,
    /// QP solver (with --constraints urdf): `ipm`, the interior point with one Riccati
    /// recursion per Newton step; `clarabel` on the sparse QP; `clarabel-condensed` on the
    /// lesson's condensed QP (slow: every soft state row is dense in U).
    /// A --torque-rate limit is always solved by Clarabel.
    #[arg(long, default_value = "ipm", value_parser = choice(QP_SOLVERS), help_heading = "Controller")]
    qp_solver: QpChoice,
    /// Interior-point iteration limit of each QP.
    #[arg(long, default_value = "100", help_heading = "Controller")]
    qp_iterations: u32,
    /// Time limit of each QP solve [s].
    #[arg(long, value_parser = parse_positive, help_heading = "Controller")]
    qp_time_limit: Option<f64>,
    /// Terminal weight: `q` (P = Q) or `dare` (DARE of the first stage's linearization).
    #[arg(long, default_value = "q", value_parser = choice(TERMINALS), help_heading = "Controller")]
    terminal: Terminal,
    /// Weight on position deviation: one value for every joint, or one per joint (default 1e4).
    #[arg(long, value_parser = parse_list_value, help_heading = "Controller")]
    w_position: Option<List>,
    /// Weight on velocity deviation: one value, or one per joint (default 30).
    #[arg(long, value_parser = parse_list_value, help_heading = "Controller")]
    w_velocity: Option<List>,
    /// Weight on torque deviation relative to each joint's effort limit, R_ii = w_i / effort_i²:
    /// one value, or one per joint (default 50).
    #[arg(long, value_parser = parse_list_value, help_heading = "Controller")]
    w_torque: Option<List>,
    /// RK4 steps per control period (plant and defect); the plant takes more where a joint's
    /// damping needs them to stay stable.
    #[arg(long, default_value = "4", value_parser = parse_substeps, help_heading = "Simulation")]
    substeps: usize,
    /// Tracking errors are summarized over t ≥ this [s].
    #[arg(long, default_value = "1.0", value_parser = parse_non_negative, help_heading = "Output")]
    settle_time: f64,
    /// Seed of the noise, random disturbance and encoder noise.
    #[arg(long, default_value = "1", help_heading = "Simulation")]
    seed: u64,
    /// Directory for the CSV log, summary.json and plots.
    #[arg(long, value_name = "DIR", help_heading = "Output")]
    out: Option<PathBuf>,
    /// Print summary.json to stdout instead of the report.
    #[arg(long, help_heading = "Output", num_args = 0..=1, require_equals = true, value_name = "BOOL", default_value = "false", default_missing_value = "true", hide_default_value = true, hide_possible_values = true, action = clap::ArgAction::Set)]
    json: bool,
    /// Also write replay.html to --out: the arm in 3D along the run with the reference as a
    /// translucent ghost and the end-effector traces, one self-contained page.
    #[arg(long, requires = "out", help_heading = "Output", num_args = 0..=1, require_equals = true, value_name = "BOOL", default_value = "false", default_missing_value = "true", hide_default_value = true, hide_possible_values = true, action = clap::ArgAction::Set)]
    html: bool,
    /// A scenario file (TOML, or a run's summary.json): each key is the long name of one of
    /// these flags (`ts = 0.001`, `w-position = [1e4, 1e4]`, `push = ["j2=1@0.5"]`, `delay =
    /// true`); flags given with it override its keys. Relative paths in it start at its
    /// directory.
    #[arg(long, value_name = "FILE", help_heading = "Scenario file")]
    config: Option<PathBuf>,
    /// Write the run's scenario, every setting resolved (defaults and registry values filled
    /// in), to FILE as TOML for --config.
    #[arg(long, value_name = "FILE", help_heading = "Scenario file")]
    save_config: Option<PathBuf>,
}

/// Where the first stage of each horizon is linearized.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FirstStage {
    Measured,
    Nominal,
}

/// Limit overrides as one flag value.
#[derive(Debug, Clone)]
pub struct Overrides(pub Vec<LimitOverride>);

fn parse_limit_overrides(text: &str) -> Result<Overrides, String> {
    let mut out: Vec<LimitOverride> = Vec::new();
    for item in text.split(',').filter(|s| !s.trim().is_empty()) {
        let (joint, rest) = item
            .split_once(':')
            .ok_or_else(|| format!("`{item}` is not JOINT:KIND=VALUE"))?;
        let (kind, value) = rest
            .split_once('=')
            .ok_or_else(|| format!("`{item}` is not JOINT:KIND=VALUE"))?;
        // `inf` removes a bound (velocity or effort); NaN is never a limit.
        let value: f64 = value
            .trim()
            .parse()
            .map_err(|_| format!("`{value}` (joint {joint}) is not a number"))?;
        if value.is_nan() {
            return Err(format!("the {} limit of joint {joint} is NaN", kind.trim()));
        }
        let joint = joint.trim();
        let index = match out.iter().position(|o| o.joint == joint) {
            Some(i) => i,
            None => {
                out.push(LimitOverride::new(joint));
                out.len() - 1
            }
        };
        let o = &mut out[index];
        match kind.trim() {
            "lower" => o.lower = Some(value),
            "upper" => o.upper = Some(value),
            "velocity" => o.velocity = Some(value),
            "effort" => o.effort = Some(value),
            other => {
                return Err(format!(
                    "unknown limit `{other}` (use lower, upper, velocity or effort)"
                ))
            }
        }
    }
    Ok(Overrides(out))
}

pub fn run(args: TrackArgs) -> Result<()> {
    // Ctrl-C from here on stops the run at its next step with the results kept.
    interrupt::install();
    // An unusable --out fails now, not after the run.
    let out = args.out.as_deref().map(RunDirectory::prepare).transpose()?;
    let robot = args
        .robot
        .load(args.limits.as_ref().map_or(&[][..], |o| &o.0[..]))?;
    for warning in &robot.model.warnings {
        errln!("warning: {warning}");
    }
    let settings = settings(&args, &robot)?;
    let scenario = settings.scenario.clone();
    let resolved = resolved_scenario(&args, &settings, &robot)?;
    let scenario_text = super::scenario_file::to_toml(
        &resolved,
        &command(),
        &format!(
            "A scenario of `recede track` (recede {}): run it with `recede track --config FILE`.\n\
             Every setting is resolved; flags given with --config override its keys.",
            env!("CARGO_PKG_VERSION")
        ),
    );
    if let Some(path) = &args.save_config {
        std::fs::write(path, &scenario_text)
            .with_context(|| format!("writing the scenario to {}", path.display()))?;
    }
    let (model, plant, nominal) = simulation(&scenario, &robot)?;
    let steps = scenario.steps();
    let bar = ProgressBar::new(steps as u64);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} steps ({eta})")
            .map(|s| s.progress_chars("=> "))
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_prefix(format!("tracking {}", robot.name));
    if interrupt::requested() {
        // Nothing was simulated: no results, and an earlier run in --out stays as it was.
        drop(out);
        errln!("interrupted before the first step: nothing written");
        std::process::exit(130);
    }
    let started = std::time::Instant::now();
    let (log, summary) = run_tracking_until(
        &robot.model,
        &robot.name,
        model,
        plant,
        nominal,
        &scenario,
        |k| {
            // Show the bar only once the run has taken more than a second.
            if started.elapsed().as_secs_f64() > 1.0 || k + 1 == steps {
                bar.set_position(k as u64 + 1);
            }
            if interrupt::requested() {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        },
    )?;
    bar.finish_and_clear();

    let document = summary_document(&summary, &resolved)?;
    let mut replay_failed = None;
    if let Some(dir) = out {
        write_outputs(&dir, &robot.model, &log, &summary, &document)
            .with_context(|| format!("writing results to {}", dir.target().display()))?;
        std::fs::write(dir.file("scenario.toml"), &scenario_text)
            .with_context(|| format!("writing results to {}", dir.target().display()))?;
        // A replay that fails leaves the rest of the results, and the run then fails with why.
        if args.html && !log.t.is_empty() {
            let motion = recede::replay::Motion {
                t: &log.t,
                q: &log.q,
                q_ref: &log.q_ref,
            };
            replay_failed = recede::replay::write_html(
                &robot.model,
                &robot.urdf,
                &motion,
                &dir.file("replay.html"),
                &format!("{}: recede track", robot.name),
            )
            .err();
        }
        dir.commit()?;
    }
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&document)?)?;
    } else {
        print_report(
            &summary,
            args.out.as_deref(),
            args.html && replay_failed.is_none(),
        )?;
    }
    if let (Some(error), Some(dir)) = (replay_failed, &args.out) {
        anyhow::bail!(
            "no replay.html: {error}; the other results are in {}",
            display_path(dir)
        );
    }
    let Some(stopped) = &summary.stopped else {
        return Ok(());
    };
    let kept = match &args.out {
        Some(dir) if stopped.step > 0 => format!(
            "; the log of steps 0 … {} and summary.json (\"completed\": false) are in {}",
            stopped.step - 1,
            display_path(dir)
        ),
        Some(dir) => format!(
            "; {} holds summary.json (\"completed\": false) and no step",
            display_path(dir)
        ),
        None => "; run with --out DIR to keep the log up to that step".into(),
    };
    if stopped.reason == StopReason::Interrupted {
        super::flush_stdout()?;
        errln!("{}{kept}", stopped.message);
        std::process::exit(130);
    }
    anyhow::bail!("{}{kept}", stopped.message)
}

/// One scenario from its flags (those of `recede track`), run to its end with no output:
/// what a sweep runs for each of its scenarios. A run that stops early is in the summary
/// (`stopped`); a setting the flags cannot make is an error.
pub fn run_quietly(flags: &[std::ffi::OsString]) -> Result<(LoadedRobot, TrackLog, TrackSummary)> {
    use clap::FromArgMatches;
    let first_line = |e: clap::Error| {
        let text = e.to_string();
        let line = text.lines().next().unwrap_or_default().to_string();
        anyhow::anyhow!("{}", line.strip_prefix("error: ").unwrap_or(&line))
    };
    let matches = command()
        .no_binary_name(true)
        .try_get_matches_from(flags)
        .map_err(first_line)?;
    let args = TrackArgs::from_arg_matches(&matches).map_err(first_line)?;
    let robot = args
        .robot
        .load(args.limits.as_ref().map_or(&[][..], |o| &o.0[..]))?;
    let settings = settings(&args, &robot)?;
    let scenario = &settings.scenario;
    let (model, plant, nominal) = simulation(scenario, &robot)?;
    let (log, summary) = run_tracking_until(
        &robot.model,
        &robot.name,
        model,
        plant,
        nominal,
        scenario,
        |_| ControlFlow::Continue(()),
    )?;
    Ok((robot, log, summary))
}

/// The controller's model, the simulated plant and the nominal of `scenario` on `robot`,
/// once the run is known to fit in memory: the closed-form model where the registry has one
/// (no Python), else Pinocchio.
fn simulation(
    scenario: &Scenario,
    robot: &LoadedRobot,
) -> Result<(
    recede::setup::RobotDynamics,
    recede::setup::RobotDynamics,
    recede_robot::NominalTrajectory,
)> {
    check_memory(scenario, robot)?;
    let (mut model, plant) = scenario.model_and_plant(&dynamics(robot)?)?;
    let nominal = reference_nominal(&robot.model, &mut model, &robot.home, scenario)?;
    Ok((model, plant, nominal))
}

/// The run's scenario from the flags, and the per-joint weights as the flags give them.
struct Settings {
    scenario: Scenario,
    /// `--w-position`, `--w-velocity`, `--w-torque`, one value per joint.
    weights: [Vec<f64>; 3],
}

fn settings(args: &TrackArgs, robot: &LoadedRobot) -> Result<Settings> {
    let dof = robot.model.dof();
    let mut scenario = Scenario::default_for(dof);
    scenario.tracker.ts = args.ts;
    scenario.tracker.horizon = args.horizon;
    scenario.duration = args.duration;
    scenario.tracker.substeps = args.substeps;
    scenario.reference = args.reference;
    scenario.reference_csv = args.reference_csv.clone();
    scenario.amplitude = args.amplitude.unwrap_or(robot.reference.amplitude);
    scenario.frequency = args.frequency.unwrap_or(robot.reference.frequency);
    let per_joint = |flag: &str, values: &Option<List>, default: f64| -> Result<Vec<f64>> {
        match values {
            None => Ok(vec![default; dof]),
            Some(List(v)) if v.len() == 1 => Ok(vec![v[0]; dof]),
            Some(List(v)) if v.len() == dof => Ok(v.clone()),
            Some(List(v)) => anyhow::bail!(
                "--{flag} takes one value or one per joint ({dof}), got {}",
                v.len()
            ),
        }
    };
    let weights = [
        per_joint(
            "w-position",
            &args.w_position,
            recede::track::DEFAULT_POSITION_WEIGHT,
        )?,
        per_joint(
            "w-velocity",
            &args.w_velocity,
            recede::track::DEFAULT_VELOCITY_WEIGHT,
        )?,
        per_joint(
            "w-torque",
            &args.w_torque,
            recede::track::DEFAULT_TORQUE_WEIGHT,
        )?,
    ];
    scenario.tracker.weights = TrackWeights::normalized_per_joint(
        &robot.model,
        weights[0].clone(),
        weights[1].clone(),
        &weights[2],
    );
    scenario.tracker.terminal = args.terminal;
    (scenario.tracker.qp_solver, scenario.tracker.qp_formulation) = args.qp_solver;
    if args.solver.is_some() && args.constraints == ConstraintMode::Urdf {
        errln!(
            "note: --solver applies to --constraints none; with the URDF limits the QP ({}) solves each step",
            scenario.tracker.qp_label()
        );
    }
    scenario.tracker.solver = args.solver.unwrap_or(Solver::Condensed);
    scenario.tracker.constraints = args.constraints;
    scenario.tracker.torque_rate = args.torque_rate;
    scenario.tracker.relinearize_first = match args.first_stage {
        Some(FirstStage::Measured) => true,
        Some(FirstStage::Nominal) => false,
        None => args.constraints == ConstraintMode::Urdf,
    };
    scenario.tracker.linearization = match args.linearize {
        Linearization::Sqp { .. } => Linearization::Sqp {
            tolerance: args.sqp_tolerance,
            max_iterations: args.sqp_iterations,
        },
        other => other,
    };
    scenario.tracker.plan_defect = args.plan_defect;
    scenario.pushes = args.pushes.clone();
    scenario.step_time = args.step_time;
    scenario.tracker.limit_margin = args
        .limit_margin
        .unwrap_or(recede::track::default_limit_margin(args.offset_free));
    scenario.tracker.qp_max_iterations = args.qp_iterations;
    scenario.tracker.qp_time_limit = args.qp_time_limit.unwrap_or(f64::INFINITY);
    scenario.tracker.prefetch = args.prefetch;
    scenario.tracker.use_defect = !args.no_defect;
    scenario.tracker.open_loop = args.open_loop;
    scenario.tracker.estimator = estimator_config(args);
    scenario.offset = args.offset;
    scenario.disturbance = args.disturbance.clone();
    scenario.random_disturbance = args.random_disturbance;
    scenario.noise = args.noise;
    scenario.encoder_noise = args.encoder_noise;
    scenario.delay = args.delay || args.model_delay;
    scenario.tracker.model_delay = args.model_delay;
    scenario.mismatch = args.mismatch;
    scenario.payload = args.payload;
    // `urdf`: each joint's <dynamics>, as the URDF gives it (checked as the numbers are).
    let model = &robot.model;
    scenario.damping = args.damping.resolve(model, |j| j.damping);
    scenario.friction = args.friction.resolve(model, |j| j.friction);
    scenario.armature = args.armature.clone();
    scenario.model_armature = args.model_armature.clone();
    let model_damping = args.model_damping.resolve(model, |j| j.damping);
    let model_friction = args.model_friction.resolve(model, |j| j.friction);
    if let Some(bad) = model_damping
        .first_invalid()
        .or(model_friction.first_invalid())
    {
        anyhow::bail!(
            "--model-damping, --model-friction: {bad} must be >= 0 (the URDF's <dynamics>: \
             give the values instead)"
        );
    }
    scenario.tracker.model_friction =
        recede_robot::simulate::joint_frictions(&model_damping, &model_friction, dof)
            .map_err(|e| anyhow::anyhow!("--model-damping, --model-friction: {e}"))?;
    scenario.encoder_resolution = args.encoder_resolution;
    scenario.seed = args.seed;
    scenario.settle_time = args.settle_time;
    scenario.validate(dof).map_err(with_flag)?;
    Ok(Settings { scenario, weights })
}

/// The run's settings as the keys of a scenario file ([`super::scenario_file`]), every one
/// resolved: defaults, the registry's reference and the weights per joint filled in, paths
/// absolute. Output flags (`--out`, `--json`, `--html`) are left out.
fn resolved_scenario(
    args: &TrackArgs,
    settings: &Settings,
    robot: &LoadedRobot,
) -> Result<Vec<(&'static str, toml::Value)>> {
    use toml::Value as V;
    let scenario = &settings.scenario;
    let tracker = &scenario.tracker;
    let float = V::Float;
    let text = |s: &str| V::String(s.to_string());
    let path = |p: &Path| -> Result<V> {
        let absolute = std::path::absolute(p)
            .with_context(|| format!("cannot resolve the path {}", p.display()))?;
        Ok(V::String(absolute.to_string_lossy().into_owned()))
    };
    let floats = |v: &[f64]| V::Array(v.iter().copied().map(V::Float).collect());
    let mut out: Vec<(&'static str, V)> = Vec::new();
    match (&args.robot.robot, &args.robot.urdf) {
        (Some(name), _) => {
            out.push(("robot", text(name)));
            if let Some(file) = recede_robot::Registry::user_file(args.robot.registry.as_deref()) {
                out.push(("registry", path(&file)?));
            }
        }
        (None, Some(urdf)) => out.push(("urdf", path(urdf)?)),
        (None, None) => {}
    }
    if let Some(locks) = &args.robot.lock {
        out.push((
            "lock",
            V::Table(
                locks
                    .0
                    .iter()
                    .map(|(joint, value)| (joint.clone(), float(*value)))
                    .collect(),
            ),
        ));
    }
    out.push(("home", floats(robot.home.as_slice())));
    out.push(("duration", float(scenario.duration)));
    out.push(("ts", float(tracker.ts)));
    out.push(("horizon", V::Integer(tracker.horizon as i64)));
    out.push((
        "reference",
        text(name_of(REFERENCES, |r| *r == scenario.reference)),
    ));
    match &scenario.reference_csv {
        Some(file) => out.push(("reference-csv", path(file)?)),
        None => {
            out.push(("amplitude", float(scenario.amplitude)));
            out.push(("frequency", float(scenario.frequency)));
        }
    }
    let joint_values = |values: &JointValues| match values {
        JointValues::Every(x) => float(*x),
        JointValues::Each(values) => floats(values),
    };
    let known = &tracker.model_friction;
    for (key, value) in [
        ("damping", scenario.damping.clone()),
        ("friction", scenario.friction.clone()),
        ("armature", scenario.armature.clone()),
        ("model-armature", scenario.model_armature.clone()),
        (
            "model-damping",
            JointValues::from_joints(known.iter().map(|f| f.damping)),
        ),
        (
            "model-friction",
            JointValues::from_joints(known.iter().map(|f| f.coulomb)),
        ),
        ("bias", scenario.disturbance.clone()),
    ] {
        out.push((key, joint_values(&value)));
    }
    for (key, value) in [
        ("mismatch", scenario.mismatch),
        ("payload", scenario.payload),
        ("encoder-resolution", scenario.encoder_resolution),
        ("random-disturbance", scenario.random_disturbance),
        ("noise", scenario.noise),
        ("encoder-noise", scenario.encoder_noise),
    ] {
        out.push((key, float(value)));
    }
    out.push(("delay", V::Boolean(scenario.delay)));
    out.push(("model-delay", V::Boolean(tracker.model_delay)));
    out.push((
        "push",
        V::Array(
            scenario
                .pushes
                .iter()
                .map(|p| V::String(p.to_string()))
                .collect(),
        ),
    ));
    out.push(("step-time", float(scenario.step_time)));
    out.push(("offset", float(scenario.offset)));
    out.push(("open-loop", V::Boolean(tracker.open_loop)));
    out.push(("no-defect", V::Boolean(!tracker.use_defect)));
    out.push(("offset-free", V::Boolean(args.offset_free)));
    out.push(("estimate-armature", V::Boolean(args.estimate_armature)));
    if let Some(measure) = args.measure {
        out.push(("measure", text(name_of(MEASUREMENTS, |m| *m == measure))));
    }
    for (key, value) in [
        ("kf-position-noise", args.kf_position_noise),
        ("kf-velocity-noise", args.kf_velocity_noise),
        ("kf-acceleration-noise", args.kf_acceleration_noise),
        ("kf-disturbance-rate", args.kf_disturbance_rate),
    ] {
        out.push((key, float(value)));
    }
    // The unconstrained solver only where it solves (with limits the QP does).
    if args.solver.is_some() || tracker.constraints == ConstraintMode::None {
        out.push(("solver", text(name_of(SOLVERS, |s| *s == tracker.solver))));
    }
    out.push(("prefetch", V::Boolean(tracker.prefetch)));
    out.push((
        "constraints",
        text(name_of(CONSTRAINTS, |c| *c == tracker.constraints)),
    ));
    out.push((
        "linearize",
        text(name_of(LINEARIZATIONS, |l| {
            std::mem::discriminant(l) == std::mem::discriminant(&tracker.linearization)
        })),
    ));
    out.push(("sqp-tolerance", float(args.sqp_tolerance)));
    out.push(("sqp-iterations", V::Integer(i64::from(args.sqp_iterations))));
    out.push((
        "plan-defect",
        text(name_of(PLAN_DEFECTS, |d| *d == tracker.plan_defect)),
    ));
    out.push((
        "first-stage",
        text(if tracker.relinearize_first {
            "measured"
        } else {
            "nominal"
        }),
    ));
    out.push(("limit-margin", float(tracker.limit_margin)));
    if let Some(rate) = tracker.torque_rate {
        out.push(("torque-rate", float(rate)));
    }
    if let Some(Overrides(overrides)) = &args.limits {
        let mut table = toml::Table::new();
        for o in overrides {
            let mut kinds = toml::Table::new();
            for (kind, value) in [
                ("lower", o.lower),
                ("upper", o.upper),
                ("velocity", o.velocity),
                ("effort", o.effort),
            ] {
                if let Some(v) = value {
                    kinds.insert(kind.into(), float(v));
                }
            }
            table.insert(o.joint.clone(), V::Table(kinds));
        }
        out.push(("limit", V::Table(table)));
    }
    out.push((
        "qp-solver",
        text(name_of(QP_SOLVERS, |q| {
            *q == (tracker.qp_solver, tracker.qp_formulation)
        })),
    ));
    out.push((
        "qp-iterations",
        V::Integer(i64::from(tracker.qp_max_iterations)),
    ));
    if let Some(limit) = args.qp_time_limit {
        out.push(("qp-time-limit", float(limit)));
    }
    out.push((
        "terminal",
        text(name_of(TERMINALS, |t| *t == tracker.terminal)),
    ));
    out.push(("w-position", floats(&settings.weights[0])));
    out.push(("w-velocity", floats(&settings.weights[1])));
    out.push(("w-torque", floats(&settings.weights[2])));
    out.push(("substeps", V::Integer(tracker.substeps as i64)));
    out.push(("settle-time", float(scenario.settle_time)));
    // TOML integers are i64: a larger seed goes as its digits.
    out.push((
        "seed",
        i64::try_from(scenario.seed)
            .map_or_else(|_| V::String(scenario.seed.to_string()), V::Integer),
    ));
    Ok(out)
}

/// The joint friction, encoder, torque bias and input delay of the simulated robot, for the
/// run's summary line: e.g. `", damping 1 N·m·s/rad, friction 0.3 N·m"`; empty when there
/// are none.
fn plant_effects(set: &Scenario) -> String {
    let mut out = String::new();
    let known = &set.tracker.model_friction;
    for (what, value, unit) in [
        ("damping", set.damping.clone(), "N·m·s/rad"),
        ("friction", set.friction.clone(), "N·m"),
        ("armature", set.armature.clone(), "kg·m²"),
        ("model armature", set.model_armature.clone(), "kg·m²"),
        (
            "model damping",
            JointValues::from_joints(known.iter().map(|f| f.damping)),
            "N·m·s/rad",
        ),
        (
            "model friction",
            JointValues::from_joints(known.iter().map(|f| f.coulomb)),
            "N·m",
        ),
        ("encoder", set.encoder_resolution.into(), "rad"),
        ("encoder noise", set.encoder_noise.into(), "rad"),
        ("bias", set.disturbance.clone(), "N·m"),
    ] {
        if !value.is_zero() {
            let shown: Vec<String> = value
                .iter()
                .map(|x| recede_robot::display::Num(x).to_string())
                .collect();
            out += &format!(", {what} {} {unit}", shown.join(","));
        }
    }
    if set.delay {
        out += ", input delay 1 period";
        if set.tracker.model_delay {
            out += " (known)";
        }
    }
    for p in &set.pushes {
        out += &format!(
            ", push {} N·m·s on {} at {} s",
            recede_robot::display::Num(p.impulse),
            p.joint,
            recede_robot::display::Num(p.time)
        );
    }
    out
}

/// A setting's error under the name of its flag.
pub(super) fn with_flag(error: TrackError) -> anyhow::Error {
    const FLAGS: &[(&str, &str)] = &[
        ("duration", "--duration"),
        ("ts", "--ts"),
        ("horizon", "--horizon"),
        ("substeps", "--substeps"),
        ("frequency", "--frequency"),
        ("amplitude", "--amplitude"),
        ("mismatch", "--mismatch"),
        ("payload", "--payload"),
        ("damping", "--damping"),
        ("friction", "--friction"),
        ("armature", "--armature"),
        ("model armature", "--model-armature"),
        ("model damping", "--model-damping"),
        ("model friction", "--model-friction"),
        ("model delay", "--model-delay"),
        ("encoder resolution", "--encoder-resolution"),
        ("bias", "--bias (--disturbance)"),
        ("random disturbance", "--random-disturbance"),
        ("noise", "--noise"),
        ("encoder noise", "--encoder-noise"),
        ("offset", "--offset"),
        ("settle time", "--settle-time"),
        ("limit margin", "--limit-margin"),
        ("torque rate", "--torque-rate"),
        ("QP iterations", "--qp-iterations"),
        ("QP time limit", "--qp-time-limit"),
        ("position weights", "--w-position"),
        ("velocity weights", "--w-velocity"),
        ("torque weights", "--w-torque"),
        ("SQP tolerance", "--sqp-tolerance"),
        ("SQP iterations", "--sqp-iterations"),
        ("linearization", "--linearize"),
        ("step time", "--step-time"),
        ("push", "--push"),
    ];
    match &error {
        TrackError::Setting { what, message } => {
            match FLAGS.iter().find(|(name, _)| name == what) {
                Some((_, flag)) => anyhow::anyhow!("{flag}: {message}"),
                None => error.into(),
            }
        }
        _ => error.into(),
    }
}

/// Refuses a run whose log, reference, plots and Pinocchio models (the controller's, the
/// plant's and, with prefetch, the thread's) would not fit in the memory budget, before any
/// of it is allocated.
fn check_memory(scenario: &Scenario, robot: &LoadedRobot) -> Result<()> {
    let dof = robot.model.dof();
    let native = robot.entry.as_ref().is_some_and(|e| e.native.is_some());
    let models = if native {
        0
    } else {
        2 + usize::from(scenario.tracker.prefetch)
    };
    let needed = scenario
        .memory_estimate(dof)
        .saturating_add(models.saturating_mul(pinocchio_data_bytes(dof)));
    let what = format!(
        "the run ({} steps of {dof} joints: log, reference and plots{})",
        scenario.steps(),
        if models > 0 {
            format!(", {models} Pinocchio models")
        } else {
            String::new()
        }
    );
    let pinocchio = models.saturating_mul(pinocchio_data_bytes(dof));
    recede::setup::check_memory(&what, needed, if models > 0 { dof } else { 0 }).map_err(|e| {
        if pinocchio >= needed / 2 {
            anyhow::anyhow!("{e}")
        } else {
            anyhow::anyhow!("{e}: shorten --duration or raise --ts")
        }
    })
}

/// Ctrl-C during the run: the loop stops at the next step and the results so far are
/// written. A second Ctrl-C ends the process at once (the earlier `--out` stays untouched).
mod interrupt {
    use std::sync::atomic::{AtomicBool, Ordering};

    static REQUESTED: AtomicBool = AtomicBool::new(false);

    extern "C" fn on_interrupt(_: libc::c_int) {
        REQUESTED.store(true, Ordering::SeqCst);
        // SAFETY: signal() is async-signal-safe; the default action ends the process.
        unsafe {
            libc::signal(libc::SIGINT, libc::SIG_DFL);
        }
    }

    pub fn install() {
        // SAFETY: the handler only stores to an atomic and resets the disposition.
        unsafe {
            libc::signal(
                libc::SIGINT,
                on_interrupt as extern "C" fn(libc::c_int) as libc::sighandler_t,
            );
        }
    }

    pub fn requested() -> bool {
        REQUESTED.load(Ordering::SeqCst)
    }
}

fn print_report(
    s: &TrackSummary,
    out: Option<&Path>,
    html: bool,
) -> Result<(), super::StdoutError> {
    use recede_robot::display::Num;
    let set = &s.settings;
    outln!(
        "{}: {} joints, Ts = {} s, N = {}, {} steps ({} s), {}, offset {} rad{}{}{}",
        s.robot,
        s.dof,
        Num(s.settings.tracker.ts),
        s.settings.tracker.horizon,
        s.steps,
        Num(set.duration),
        match (&set.reference_csv, set.reference) {
            (Some(file), _) => format!("reference from {}", display_path(file)),
            (None, ReferenceKind::Sine) => {
                format!(
                    "sine reference {} rad at {} Hz",
                    Num(set.amplitude),
                    Num(set.frequency)
                )
            }
            (None, ReferenceKind::Minjerk) => {
                format!(
                    "min-jerk reference {} rad at {} Hz",
                    Num(set.amplitude),
                    Num(set.frequency)
                )
            }
            (None, ReferenceKind::Step) => {
                format!(
                    "step reference {} rad at t = {} s",
                    Num(set.amplitude),
                    Num(set.step_time)
                )
            }
        },
        Num(set.offset),
        if set.mismatch != 1.0 || set.payload > 0.0 {
            format!(
                ", plant mass ×{} + {} kg payload",
                Num(set.mismatch),
                Num(set.payload)
            )
        } else {
            String::new()
        },
        plant_effects(set),
        if set.tracker.open_loop {
            ", OPEN LOOP (τ* only)"
        } else if !set.tracker.use_defect {
            ", defect ignored"
        } else {
            ""
        },
    )?;
    if s.max_tracking_error_rad.is_nan() {
        outln!(
            "  max tracking error: no step after t = {} s (see --settle-time)",
            Num(set.settle_time)
        )?;
    } else {
        outln!(
            "  max tracking error (t ≥ {} s): {:.3e} rad",
            Num(set.settle_time),
            s.max_tracking_error_rad
        )?;
    }
    // NaN RMS: no step at or after the settle time, as for the max error above.
    if s.rms_tracking_error_rad.iter().any(|e| e.is_nan()) {
        outln!(
            "  RMS tracking error per joint: no step after t = {} s (see --settle-time)",
            Num(set.settle_time)
        )?;
    } else {
        outln!(
            "  RMS tracking error per joint:  {}",
            s.rms_tracking_error_rad
                .iter()
                .map(|e| format!("{e:.2e}"))
                .collect::<Vec<_>>()
                .join(" ")
        )?;
    }
    outln!("  max |u| / effort limit:        {:.3}", s.max_torque_ratio)?;
    if let Some(cost) = s.closed_loop_cost {
        outln!(
            "  closed-loop cost Σ δxᵀQδx + δuᵀRδu: {cost:.6e} (linearized along the {})",
            match s.settings.tracker.linearization {
                Linearization::Nominal => "nominal".to_string(),
                Linearization::Rti => "plan, one QP per step (RTI)".to_string(),
                Linearization::Sqp { .. } => format!(
                    "plan to convergence (SQP, median {} QPs per step)",
                    s.sqp_iterations_median
                ),
            }
        )?;
    }
    if s.limits_violated {
        for v in &s.violations {
            outln!(
                "  LIMIT EXCEEDED: joint {} {} {:.4} beyond {:.4} at step {}",
                v.joint,
                v.kind,
                v.value,
                v.limit,
                v.step
            )?;
        }
    } else {
        outln!("  limits: none exceeded (position, velocity, effort)")?;
    }
    if !s.qp_status.is_empty() {
        let counts = |m: &std::collections::BTreeMap<String, usize>| {
            m.iter()
                .map(|(k, v)| format!("{k} {v}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        outln!(
            "  QP (URDF limits, {}): {}; applied: {}; constraint active at {} steps, {} fallbacks; median {} iteration{}{}",
            s.settings.tracker.qp_label(),
            counts(&s.qp_status),
            counts(&s.applied),
            s.constraint_active_steps,
            s.fallback_count,
            s.qp_iterations_median,
            if s.qp_iterations_median == 1 { "" } else { "s" },
            if s.qp_by_clarabel > 0 && s.settings.tracker.qp_solver == QpSolver::InteriorPoint {
                format!(", {} steps by Clarabel", s.qp_by_clarabel)
            } else {
                String::new()
            }
        )?;
        for v in &s.soft_limit_slack {
            outln!(
                "  soft {} limit of {} relaxed by {:.3e} at step {} (stage {})",
                v.kind,
                v.joint,
                v.slack,
                v.step,
                v.stage
            )?;
        }
    }
    let preparation = if s.settings.tracker.prefetch {
        format!(
            "linearize {:.0}, ZOH {:.0}, wait {:.0} (p99 {:.0}, max {:.0}) for the prefetch thread (its linearize {:.0}, ZOH {:.0})",
            s.linearize_us.median,
            s.zoh_us.median,
            s.wait_us.median,
            s.wait_us.p99,
            s.wait_us.max,
            s.prefetch_linearize_us.median,
            s.prefetch_zoh_us.median
        )
    } else {
        format!(
            "linearize {:.0}, ZOH {:.0}",
            s.linearize_us.median, s.zoh_us.median
        )
    };
    outln!(
        "  controller step: median {:.0} µs, p99 {:.0} µs, max {:.0} µs  ({preparation}, build {:.0}, solve {:.0} µs median)",
        s.step_time_us.median, s.step_time_us.p99, s.step_time_us.max, s.build_us.median, s.solve_us.median
    )?;
    if let Some(why) = &s.prefetch_stopped {
        outln!("  prefetch stopped, the steps prepared their stages themselves: {why}")?;
    }
    if let Some(dir) = out {
        outln!("  results: {}/ (track.csv, summary.json, scenario.toml, positions.png, velocities.png, error.png, torques.png, step_times.png{}{})", display_path(dir), if s.settings.tracker.estimator.is_some() { ", estimate.png" } else { "" }, if html { ", replay.html" } else { "" })?;
    }
    Ok(())
}

/// The clap command of `recede track`, for its flags' names and headings.
pub(super) fn command() -> clap::Command {
    <TrackArgs as clap::Args>::augment_args(clap::Command::new("track"))
}

/// summary.json: the summary with the stamp of what produced it (`recede`) and the resolved
/// scenario (`scenario`), which `--config` reads back.
fn summary_document(
    summary: &TrackSummary,
    resolved: &[(&str, toml::Value)],
) -> Result<serde_json::Value> {
    #[derive(serde::Serialize)]
    struct Document<'a> {
        recede: serde_json::Value,
        scenario: serde_json::Value,
        #[serde(flatten)]
        summary: &'a TrackSummary,
    }
    Ok(serde_json::to_value(Document {
        recede: recede::provenance::stamp(),
        scenario: super::scenario_file::to_json(resolved),
        summary,
    })?)
}

fn write_outputs(
    dir: &RunDirectory,
    robot: &recede_robot::RobotModel,
    log: &TrackLog,
    summary: &TrackSummary,
    document: &serde_json::Value,
) -> Result<()> {
    let names = robot.joint_names();
    // The csv crate quotes a joint name that holds a comma, a quote or a line break.
    let mut csv = csv::Writer::from_path(dir.file("track.csv"))?;
    let mut header = vec!["t".to_string()];
    for prefix in ["q", "q_ref", "v", "v_ref", "u"] {
        header.extend(names.iter().map(|n| format!("{prefix}_{n}")));
    }
    // With an estimator: its estimates, and the true disturbance the simulation knows.
    let estimated = !log.estimates.is_empty() && log.estimates.len() == log.t.len();
    let offset_free = summary
        .settings
        .tracker
        .estimator
        .as_ref()
        .is_some_and(|e| e.offset_free);
    let with_truth = estimated && offset_free && log.disturbance.len() == log.t.len();
    let armature = estimated && recede::track::armature_estimated(&summary.settings.tracker);
    if estimated {
        for prefix in ["q_est", "v_est"] {
            header.extend(names.iter().map(|n| format!("{prefix}_{n}")));
        }
        if offset_free {
            header.extend(names.iter().map(|n| format!("d_est_{n}")));
        }
        if with_truth {
            header.extend(names.iter().map(|n| format!("d_true_{n}")));
        }
        if armature {
            header.extend(names.iter().map(|n| format!("armature_est_{n}")));
        }
    }
    header.extend(
        [
            "step_us",
            "qp_status",
            "applied",
            "qp_iterations",
            "qp_solver",
            "sqp_iterations",
        ]
        .map(String::from),
    );
    csv.write_record(&header)?;
    let mut row: Vec<String> = Vec::with_capacity(header.len());
    for k in 0..log.t.len() {
        row.clear();
        row.push(format!("{}", log.t[k]));
        for series in [&log.q, &log.q_ref, &log.v, &log.v_ref, &log.u] {
            row.extend(series[k].iter().map(|x| format!("{x:.12e}")));
        }
        if estimated {
            let e = &log.estimates[k];
            let mut columns = vec![&e.theta, &e.v];
            if offset_free {
                columns.push(&e.disturbance);
            }
            if with_truth {
                columns.push(&log.disturbance[k]);
            }
            if armature {
                columns.push(&e.armature);
            }
            for x in columns {
                row.extend(x.iter().map(|x| format!("{x:.12e}")));
            }
        }
        row.push(format!("{:.3}", log.step_us[k]));
        match &log.reports[k] {
            Some(r) => {
                row.push(recede::track::status_name(r.status).into());
                row.push(recede::track::outcome_name(r.outcome).into());
                row.push(r.iterations.to_string());
                row.push(
                    if r.by_clarabel {
                        "clarabel"
                    } else {
                        "riccati_ipm"
                    }
                    .into(),
                );
            }
            // The first step of a delayed loop sends τ* (no solve).
            None if k == 0 && summary.settings.tracker.model_delay => {
                row.extend(["nominal", "nominal", "0", "none"].map(String::from))
            }
            None => row.extend(["unconstrained", "unconstrained", "0", "none"].map(String::from)),
        }
        row.push(log.sqp_iterations.get(k).copied().unwrap_or(1).to_string());
        csv.write_record(&row)?;
    }
    csv.flush()?;
    std::fs::write(
        dir.file("summary.json"),
        serde_json::to_string_pretty(document)? + "\n",
    )?;
    if log.t.is_empty() {
        return Ok(());
    }

    write_plots(dir, robot, log, summary, estimated, offset_free, with_truth)
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// A solid curve of a per-joint panel.
fn curve<'a>(label: &str, t: &'a [f64], y: Vec<f64>, color: usize) -> Series<'a> {
    Series {
        label: label.into(),
        t,
        y,
        dashed: false,
        color,
        step: false,
    }
}

/// One linear panel per joint, titled with its name: `series(i)` of joint `i`.
fn joint_panels<'a>(
    names: &[&str],
    y_label: &str,
    series: impl Fn(usize) -> Vec<Series<'a>>,
) -> Vec<Panel<'a>> {
    (0..names.len())
        .map(|i| Panel {
            title: names[i].to_string(),
            y_label: y_label.into(),
            log_scale: false,
            series: series(i),
        })
        .collect()
}

/// `±limit` as two dashed lines labelled once, or nothing for an infinite limit.
fn limit_lines<'a>(label: &str, t: &'a [f64], limit: f64) -> Vec<Series<'a>> {
    if !limit.is_finite() {
        return Vec::new();
    }
    [limit, -limit]
        .into_iter()
        .enumerate()
        .map(|(i, value)| Series {
            label: if i == 0 { label.into() } else { String::new() },
            t,
            y: vec![value; t.len()],
            dashed: true,
            color: 3,
            step: false,
        })
        .collect()
}

/// positions.png, velocities.png, error.png, torques.png, estimate.png (with an estimator)
/// and step_times.png.
fn write_plots(
    dir: &RunDirectory,
    robot: &recede_robot::RobotModel,
    log: &TrackLog,
    summary: &TrackSummary,
    estimated: bool,
    offset_free: bool,
    with_truth: bool,
) -> plot::PlotResult {
    let names = robot.joint_names();
    let t = &log.t;
    let column = |series: &[nalgebra::DVector<f64>], i: usize| -> Vec<f64> {
        series.iter().map(|x| x[i]).collect()
    };
    let positions = joint_panels(&names, "q [rad]", |i| {
        vec![
            curve("q", t, column(&log.q, i), 0),
            Series {
                dashed: true,
                ..curve("reference", t, column(&log.q_ref, i), 1)
            },
        ]
    });
    plot::time_series(
        &dir.file("positions.png"),
        &format!("{}: joint positions and reference", summary.robot),
        &positions,
        1000,
        170,
    )?;

    let velocities = joint_panels(&names, "v [rad/s]", |i| {
        let mut series = vec![
            curve("v", t, column(&log.v, i), 0),
            Series {
                dashed: true,
                ..curve("reference", t, column(&log.v_ref, i), 1)
            },
        ];
        series.extend(limit_lines(
            "velocity limit",
            t,
            robot.joints[i].limits.velocity,
        ));
        series
    });
    plot::time_series(
        &dir.file("velocities.png"),
        &format!("{}: joint velocities, reference and limits", summary.robot),
        &velocities,
        1000,
        170,
    )?;

    let error = [Panel {
        title: String::new(),
        y_label: "|q − q_ref| [rad]".into(),
        log_scale: true,
        series: (0..names.len())
            .map(|i| {
                curve(
                    names[i],
                    t,
                    log.q
                        .iter()
                        .zip(&log.q_ref)
                        .map(|(q, r)| (q[i] - r[i]).abs().max(1e-12))
                        .collect(),
                    i,
                )
            })
            .collect(),
    }];
    plot::time_series(
        &dir.file("error.png"),
        &format!(
            "{}: tracking error (max after {} s: {:.2e} rad)",
            summary.robot, summary.settings.settle_time, summary.max_tracking_error_rad
        ),
        &error,
        1000,
        430,
    )?;

    let torques = joint_panels(&names, "u [N·m]", |i| {
        let mut series = vec![Series {
            step: true,
            ..curve("u (held)", t, column(&log.u, i), 2)
        }];
        series.extend(limit_lines(
            "effort limit",
            t,
            robot.joints[i].limits.effort,
        ));
        series
    });
    plot::time_series(
        &dir.file("torques.png"),
        &format!(
            "{}: joint torques (held over each period) and effort limits",
            summary.robot
        ),
        &torques,
        1000,
        170,
    )?;

    if estimated {
        estimate_plot(dir, &names, log, summary, offset_free, with_truth)?;
    }

    let ts_us = summary.settings.tracker.ts * 1e6;
    plot::step_time_histogram(
        &dir.file("step_times.png"),
        &format!(
            "{}: controller step time, median {:.0} µs, p99 {:.0} µs, max {:.0} µs",
            summary.robot,
            summary.step_time_us.median,
            summary.step_time_us.p99,
            summary.step_time_us.max
        ),
        &log.step_us,
        ts_us,
        60,
    )
}

/// The Kalman filter the flags ask for ([`estimator::requested`]).
fn estimator_config(args: &TrackArgs) -> Option<EstimatorConfig> {
    let mut config = estimator::requested(
        args.offset_free,
        args.measure,
        estimator::FilterNoise {
            position: args.kf_position_noise,
            velocity: args.kf_velocity_noise,
            acceleration: args.kf_acceleration_noise,
            disturbance_rate: args.kf_disturbance_rate,
        },
    )?;
    config.armature = config.offset_free && args.estimate_armature;
    Some(config)
}

/// `estimate.png`: per joint the estimated against the true disturbance (offset-free), and
/// the estimation errors of position and velocity.
fn estimate_plot(
    dir: &RunDirectory,
    names: &[&str],
    log: &TrackLog,
    summary: &TrackSummary,
    offset_free: bool,
    with_truth: bool,
) -> plot::PlotResult {
    let t = &log.t;
    let mut panels: Vec<Panel> = Vec::new();
    if offset_free {
        for (i, name) in names.iter().enumerate() {
            let mut series = vec![curve(
                "estimate",
                t,
                log.estimates.iter().map(|e| e.disturbance[i]).collect(),
                0,
            )];
            if with_truth {
                series.push(Series {
                    dashed: true,
                    ..curve("true", t, log.disturbance.iter().map(|d| d[i]).collect(), 3)
                });
            }
            panels.push(Panel {
                title: format!("{name}: torque disturbance"),
                y_label: "d [N·m]".into(),
                log_scale: false,
                series,
            });
        }
    }
    if recede::track::armature_estimated(&summary.settings.tracker) {
        let lacking = summary
            .settings
            .armature
            .values(names.len())
            .unwrap_or_default();
        let mut series: Vec<Series> = (0..names.len())
            .map(|i| {
                curve(
                    names[i],
                    t,
                    log.estimates.iter().map(|e| e.armature[i]).collect(),
                    i,
                )
            })
            .collect();
        // The plant's armature beyond the model's, where every joint has the same.
        if let Some(&value) = lacking.first() {
            if lacking.iter().all(|&x| x == value) {
                series.push(Series {
                    dashed: true,
                    ..curve("plant − model", t, vec![value; t.len()], names.len())
                });
            }
        }
        panels.push(Panel {
            title: "armature estimate".into(),
            y_label: "Ĵ [kg·m²]".into(),
            log_scale: false,
            series,
        });
    }
    let error = |pick: &dyn Fn(usize) -> f64| -> Vec<f64> {
        (0..t.len()).map(|k| pick(k).abs().max(1e-12)).collect()
    };
    for (what, label, position) in [
        ("position estimation error", "|q_est − q| [rad]", true),
        ("velocity estimation error", "|v_est − v| [rad/s]", false),
    ] {
        panels.push(Panel {
            title: what.into(),
            y_label: label.into(),
            log_scale: true,
            series: (0..names.len())
                .map(|i| {
                    curve(
                        names[i],
                        t,
                        if position {
                            error(&|k| log.estimates[k].theta[i] - log.q[k][i])
                        } else {
                            error(&|k| log.estimates[k].v[i] - log.v[k][i])
                        },
                        i,
                    )
                })
                .collect(),
        });
    }
    let title = if recede::track::armature_estimated(&summary.settings.tracker) {
        format!(
            "{}: estimated and true joint-torque disturbance, armature estimate, estimation \
             errors",
            summary.robot
        )
    } else if offset_free {
        format!(
            "{}: estimated and true joint-torque disturbance, estimation errors",
            summary.robot
        )
    } else {
        format!("{}: estimation errors", summary.robot)
    };
    plot::time_series(&dir.file("estimate.png"), &title, &panels, 1000, 170)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::FromArgMatches;

    fn parse(flags: &[&str]) -> TrackArgs {
        let matches = command()
            .no_binary_name(true)
            .try_get_matches_from(flags)
            .unwrap();
        TrackArgs::from_arg_matches(&matches).unwrap()
    }

    /// With every optional flag given, the saved scenario has a key for every flag of
    /// `recede track` but the outputs and the scenario file's own: no setting can be left
    /// out of a file that is to reproduce a run.
    #[test]
    fn the_resolved_scenario_has_a_key_for_every_setting() {
        let common = [
            "--lock=joint2=0",
            "--home=0.1",
            "--measure=state",
            "--solver=riccati",
            "--torque-rate=5",
            "--limit=joint1:effort=40",
            "--qp-time-limit=0.01",
            "--duration=1",
        ];
        let mut keys = std::collections::BTreeSet::new();
        let urdf = recede_robot::registry::project_robots_dir().join("planar_2link.urdf");
        for robot in [
            vec![
                "--robot=planar_2link".to_string(),
                "--registry=/dev/null".into(),
            ],
            vec![
                format!("--urdf={}", urdf.display()),
                "--reference-csv=ref.csv".into(),
            ],
        ] {
            let mut flags: Vec<&str> = robot.iter().map(String::as_str).collect();
            flags.extend(common);
            let args = parse(&flags);
            let loaded = RobotArgs {
                registry: None,
                ..args.robot.clone()
            }
            .load(&[])
            .unwrap();
            let settings = settings(&args, &loaded).unwrap();
            let resolved = resolved_scenario(&args, &settings, &loaded).unwrap();
            keys.extend(resolved.iter().map(|(k, _)| k.to_string()));
        }
        let outputs = ["out", "json", "html", "config", "save-config", "help"];
        for arg in command().get_arguments() {
            let Some(long) = arg.get_long() else { continue };
            assert!(
                keys.contains(long) || outputs.contains(&long),
                "--{long} has no key in the saved scenario"
            );
        }
        // And every key names a flag.
        for key in &keys {
            assert!(
                command().get_arguments().any(|a| a.get_long() == Some(key)),
                "`{key}` is no flag"
            );
        }
    }
}
