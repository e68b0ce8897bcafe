//! `recede lesson`: the lesson's 1-DOF example.
use super::args::{
    choice, parse_finite, parse_horizon, parse_pair, parse_positive, parse_weight_pair, TERMINALS,
};
use super::StdoutError;
use anyhow::Result;
use clap::Args;
use recede::lesson::{self, LessonError, LessonReport, LessonSettings, Terminal};
use recede::plot::{self, Panel, Series};
use recede_robot::display::Num;
use std::path::PathBuf;

#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct LessonArgs {
    /// Sampling time Ts [s].
    #[arg(long, default_value = "0.02", value_parser = parse_positive)]
    ts: f64,
    /// Joint inertia I [kg·m²].
    #[arg(long, default_value = "1.0", value_parser = parse_positive)]
    inertia: f64,
    /// Prediction horizon N (steps).
    #[arg(long, default_value = "20", value_parser = parse_horizon)]
    horizon: usize,
    /// Diagonal of Q: weight on q (> 0), weight on q̇ (≥ 0).
    #[arg(long, default_value = "10,1", value_parser = parse_weight_pair, allow_hyphen_values = true)]
    q: [f64; 2],
    /// Input weight R (> 0).
    #[arg(long, default_value = "0.1", value_parser = parse_positive)]
    r: f64,
    /// Terminal weight P: `q` (P = Q, the lesson's listing) or `dare` (P = DARE solution).
    #[arg(long, default_value = "q", value_parser = choice(TERMINALS))]
    terminal: Terminal,
    /// Initial state q,q̇ [rad, rad/s].
    #[arg(long, default_value = "0.5,0", value_parser = parse_pair, allow_hyphen_values = true)]
    x0: [f64; 2],
    /// Simulated time [s] (steps = duration / Ts).
    #[arg(long, default_value = "1.0", value_parser = parse_positive)]
    duration: f64,
    /// Constant joint target [rad].
    #[arg(long, default_value = "0", value_parser = parse_finite, allow_hyphen_values = true)]
    target: f64,
    /// Write a PNG of q, q̇ and u against t.
    #[arg(long, value_name = "FILE.png")]
    plot: Option<PathBuf>,
    /// Print one JSON object instead of the summary.
    #[arg(long)]
    json: bool,
}

pub fn run(args: LessonArgs) -> Result<()> {
    check_weights(args.q, args.r)?;
    check_state(args.x0, args.target)?;
    if let Some(path) = &args.plot {
        // Before the run: a wrong name is reported without waiting for the solve.
        plot::check_target(path, "lesson.png").map_err(|e| anyhow::anyhow!("--plot: {e}"))?;
    }
    let settings = LessonSettings {
        ts: args.ts,
        inertia: args.inertia,
        horizon: args.horizon,
        q: args.q,
        r: args.r,
        terminal: args.terminal,
        x0: args.x0,
        duration: args.duration,
        target: args.target,
    };
    let report = lesson::run(&settings).map_err(|e| explain(e, &args))?;
    if let Some(path) = &args.plot {
        write_plot(&report, path).map_err(|e| anyhow::anyhow!("--plot: {e}"))?;
    }
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        print_summary(&report)?;
        if let Some(path) = &args.plot {
            outln!("plot: {}", path.display())?;
        }
    }
    Ok(())
}

/// Largest `q_i / r` (and smallest position weight over `r`) the CLI accepts. Measured on
/// the lesson's model (Ts = 0.02, I = 1): up to 1e8 the DARE gives `K_N = K_∞` to 1e-9 with
/// `--terminal dare`; at 1e10 they differ by 1.6e-8 and at 1e16 the DARE fails. A position
/// weight of 1e-60 R leaves the double integrator's mode on the unit circle in f64 (1e-30
/// still solves): the same factor both ways keeps a wide margin.
const MAX_WEIGHT_RATIO: f64 = 1e8;

/// Weights beyond 1e±100: the DARE's products overflow (1e160 fails, measured) or underflow.
const WEIGHT_RANGE: (f64, f64) = (1e-100, 1e100);

/// The lesson's weights as the DARE needs them: `Q = diag(q_q, q_v) ⪰ 0` (the parser checked
/// the signs) with a weight on the position, else `(A, Q^{1/2})` is not detectable: the
/// double integrator's position is never seen by the cost and no gain stabilizes it.
fn check_weights(q: [f64; 2], r: f64) -> Result<()> {
    let flags = format!("--q {},{} --r {}", Num(q[0]), Num(q[1]), Num(r));
    if q == [0.0, 0.0] {
        anyhow::bail!(
            "{flags}: Q = 0 weighs nothing, so the controller has no reason to move and the DARE \
             (K_∞, --terminal dare) has no stabilizing solution; give the position a positive \
             weight, e.g. --q 10,1 (the lesson's)"
        );
    }
    if q[0] == 0.0 {
        anyhow::bail!(
            "{flags}: the weight on q is 0, so the cost never sees the position and the DARE \
             (K_∞, --terminal dare) has no stabilizing solution; give q a positive weight, \
             e.g. --q 10,{}",
            Num(q[1])
        );
    }
    let (low, high) = WEIGHT_RANGE;
    if [q[0], q[1], r]
        .iter()
        .any(|&w| w != 0.0 && !(low..=high).contains(&w))
    {
        anyhow::bail!(
            "{flags}: weights beyond {} or below {} overflow the DARE (K_∞) in f64; only the \
             ratio of --q to --r shapes the gain: scale them together, e.g. --q 10,1 --r 0.1",
            Num(high),
            Num(low)
        );
    }
    if q[0].max(q[1]) > MAX_WEIGHT_RATIO * r || q[0] < r / MAX_WEIGHT_RATIO {
        anyhow::bail!(
            "{flags}: --q and --r are more than {} apart, beyond what the DARE (K_∞) solves \
             accurately in f64; bring them closer, e.g. --q 10,1 --r 0.1 (the lesson's)",
            Num(MAX_WEIGHT_RATIO)
        );
    }
    Ok(())
}

/// Largest |x0|, |target|: the cost `xᵀQx` with weights up to 1e100 stays finite in f64.
const MAX_STATE: f64 = 1e50;

fn check_state(x0: [f64; 2], target: f64) -> Result<()> {
    for (flag, values) in [("--x0", &x0[..]), ("--target", &[target][..])] {
        if values.iter().any(|v| v.abs() > MAX_STATE) {
            let shown: Vec<String> = values.iter().map(|v| Num(*v).to_string()).collect();
            anyhow::bail!(
                "{flag} {}: values beyond ±{} overflow the cost xᵀQx in f64; give a state in \
                 rad and rad/s, e.g. --x0 0.5,0 --target 0",
                shown.join(","),
                Num(MAX_STATE)
            );
        }
    }
    Ok(())
}

/// A failure of the example with the flags that lead to it.
fn explain(error: LessonError, args: &LessonArgs) -> anyhow::Error {
    match error {
        LessonError::Setting {
            what,
            value,
            requirement,
        } => {
            let flag = what.split('[').next().unwrap_or(what);
            anyhow::anyhow!("--{flag} {value}: {requirement}")
        }
        // The model, the ZOH, the DARE or the loop failed on numbers f64 cannot hold.
        error => anyhow::anyhow!(
            "{error}; with --ts {} --inertia {} --q {},{} --r {} the problem is too badly \
             scaled for f64: keep the flags near the lesson's (--ts 0.02 --inertia 1 --q 10,1 --r 0.1)",
            Num(args.ts),
            Num(args.inertia),
            Num(args.q[0]),
            Num(args.q[1]),
            Num(args.r)
        ),
    }
}

fn matrix(m: &nalgebra::DMatrix<f64>) -> String {
    let rows: Vec<String> = (0..m.nrows())
        .map(|i| {
            format!(
                "[{}]",
                m.row(i)
                    .iter()
                    .map(|v| format!("{v:.12}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })
        .collect();
    format!("[{}]", rows.join(", "))
}

fn print_summary(report: &LessonReport) -> Result<(), StdoutError> {
    let s = &report.settings;
    outln!("The lesson's receding-horizon controller on the 1-DOF joint (double integrator)")?;
    outln!(
        "  Ts = {} s, I = {} kg·m², Q = diag({}, {}), R = {}, P = {}, N = {}, x0 = [{}, {}], target = {} rad, {} steps",
        Num(s.ts),
        Num(s.inertia),
        Num(s.q[0]),
        Num(s.q[1]),
        Num(s.r),
        match s.terminal {
            Terminal::Q => "Q",
            Terminal::Dare => "DARE",
        },
        s.horizon,
        Num(s.x0[0]),
        Num(s.x0[1]),
        Num(s.target),
        report.steps
    )?;
    outln!()?;
    outln!(
        "  A     = {}   (ZOH of Ac = [[0, 1], [0, 0]])",
        matrix(&report.a)
    )?;
    outln!("  B     = {}", matrix(&report.b))?;
    outln!("  K_N   = {}   (−S H⁻¹ F)", matrix(&report.k_n))?;
    outln!("  K_∞   = {}   (LQR, DARE)", matrix(&report.k_lqr))?;
    outln!(
        "  K_N = K_∞: {}  (max |K_N − K_∞| = {:.3e}{})",
        if report.k_n_equals_k_lqr { "yes" } else { "no" },
        report.k_n_minus_k_lqr,
        if matches!(s.terminal, Terminal::Q) {
            "; with P = Q they differ, --terminal dare makes them equal"
        } else {
            ""
        }
    )?;
    outln!(
        "  Lyapunov decrease V_N(x+) − V_N(x) ≤ −ℓ(x, u) at every step: {} (worst margin {:.3e})",
        if report.lyapunov_decrease_holds {
            "holds"
        } else {
            "does not hold"
        },
        report.lyapunov_worst_margin
    )?;
    outln!()?;
    outln!(
        "  {:>6}  {:>12}  {:>12}  {:>12}",
        "t [s]",
        "q [rad]",
        "dq/dt [rad/s]",
        "u [N·m]"
    )?;
    let n = report.trajectory.len();
    let shown: Vec<usize> = if n <= 12 {
        (0..n).collect()
    } else {
        (0..6).chain(n - 5..n).collect()
    };
    for (i, &k) in shown.iter().enumerate() {
        if i > 0 && k != shown[i - 1] + 1 {
            outln!("  {:>6}  {:>12}  {:>12}  {:>12}", "⋮", "⋮", "⋮", "⋮")?;
        }
        let p = &report.trajectory[k];
        outln!(
            "  {:>6.3}  {:>12.6}  {:>12.6}  {:>12.6}",
            p.t,
            p.q,
            p.qdot,
            p.u
        )?;
    }
    outln!(
        "  final state after {} s: q = {:.6} rad, q̇ = {:.6} rad/s",
        Num(report.steps as f64 * s.ts),
        report.final_state[0],
        report.final_state[1]
    )?;
    Ok(())
}

fn write_plot(
    report: &LessonReport,
    path: &std::path::Path,
) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let t: Vec<f64> = report.trajectory.iter().map(|p| p.t).collect();
    let target = report.settings.target;
    let panels = [
        Panel {
            title: "position".into(),
            y_label: "q [rad]".into(),
            log_scale: false,
            series: vec![
                Series {
                    label: "q".into(),
                    t: &t,
                    y: report.trajectory.iter().map(|p| p.q).collect(),
                    dashed: false,
                    color: 0,
                    step: false,
                },
                Series {
                    label: "target".into(),
                    t: &t,
                    y: vec![target; t.len()],
                    dashed: true,
                    color: 7,
                    step: false,
                },
            ],
        },
        Panel {
            title: "velocity".into(),
            y_label: "dq/dt [rad/s]".into(),
            log_scale: false,
            series: vec![Series {
                label: String::new(),
                t: &t,
                y: report.trajectory.iter().map(|p| p.qdot).collect(),
                dashed: false,
                color: 1,
                step: false,
            }],
        },
        Panel {
            title: "torque (held over each period)".into(),
            y_label: "u [N·m]".into(),
            log_scale: false,
            series: vec![Series {
                label: String::new(),
                t: &t,
                y: report.trajectory.iter().map(|p| p.u).collect(),
                dashed: false,
                color: 2,
                step: true,
            }],
        },
    ];
    let title = format!(
        "1-DOF joint, receding-horizon MPC (N = {}, Ts = {} s)",
        report.settings.horizon,
        Num(report.settings.ts)
    );
    plot::time_series(path, &title, &panels, 900, 260)
}
