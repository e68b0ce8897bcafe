//! `recede lesson`: the lesson's 1-DOF example.
use super::args::{
    choice, parse_finite, parse_horizon, parse_pair, parse_positive, parse_weight_pair, TERMINALS,
};
use anyhow::{Context, Result};
use clap::Args;
use recede::lesson::{self, LessonReport, LessonSettings, Terminal};
use recede::plot::{self, Panel, Series};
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
    /// Diagonal of Q: weight on q, weight on q̇.
    #[arg(long, default_value = "10,1", value_parser = parse_weight_pair)]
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
    let report = lesson::run(&settings)?;
    if let Some(path) = &args.plot {
        write_plot(&report, path)
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("writing the plot {}", path.display()))?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_summary(&report);
        if let Some(path) = &args.plot {
            println!("plot: {}", path.display());
        }
    }
    Ok(())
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

fn print_summary(report: &LessonReport) {
    let s = &report.settings;
    println!("The lesson's receding-horizon controller on the 1-DOF joint (double integrator)");
    println!(
        "  Ts = {} s, I = {} kg·m², Q = diag({}, {}), R = {}, P = {}, N = {}, x0 = [{}, {}], target = {} rad, {} steps",
        s.ts,
        s.inertia,
        s.q[0],
        s.q[1],
        s.r,
        match s.terminal {
            Terminal::Q => "Q",
            Terminal::Dare => "DARE",
        },
        s.horizon,
        s.x0[0],
        s.x0[1],
        s.target,
        report.steps
    );
    println!();
    println!(
        "  A     = {}   (ZOH of Ac = [[0, 1], [0, 0]])",
        matrix(&report.a)
    );
    println!("  B     = {}", matrix(&report.b));
    println!("  K_N   = {}   (−S H⁻¹ F)", matrix(&report.k_n));
    println!("  K_∞   = {}   (LQR, DARE)", matrix(&report.k_lqr));
    println!(
        "  K_N = K_∞: {}  (max |K_N − K_∞| = {:.3e}{})",
        if report.k_n_equals_k_lqr { "yes" } else { "no" },
        report.k_n_minus_k_lqr,
        if matches!(s.terminal, Terminal::Q) {
            "; with P = Q they differ, --terminal dare makes them equal"
        } else {
            ""
        }
    );
    println!(
        "  Lyapunov decrease V_N(x+) − V_N(x) ≤ −ℓ(x, u) at every step: {} (worst margin {:.3e})",
        if report.lyapunov_decrease_holds {
            "holds"
        } else {
            "does not hold"
        },
        report.lyapunov_worst_margin
    );
    println!();
    println!(
        "  {:>6}  {:>12}  {:>12}  {:>12}",
        "t [s]", "q [rad]", "dq/dt [rad/s]", "u [N·m]"
    );
    let n = report.trajectory.len();
    let shown: Vec<usize> = if n <= 12 {
        (0..n).collect()
    } else {
        (0..6).chain(n - 5..n).collect()
    };
    for (i, &k) in shown.iter().enumerate() {
        if i > 0 && k != shown[i - 1] + 1 {
            println!("  {:>6}  {:>12}  {:>12}  {:>12}", "⋮", "⋮", "⋮", "⋮");
        }
        let p = &report.trajectory[k];
        println!(
            "  {:>6.3}  {:>12.6}  {:>12.6}  {:>12.6}",
            p.t, p.q, p.qdot, p.u
        );
    }
    println!(
        "  final state after {} s: q = {:.6} rad, q̇ = {:.6} rad/s",
        report.steps as f64 * s.ts,
        report.final_state[0],
        report.final_state[1]
    );
}

fn write_plot(
    report: &LessonReport,
    path: &std::path::Path,
) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let t: Vec<f64> = report.trajectory.iter().map(|p| p.t).collect();
    let target = report.settings.target;
    let panels = [
        Panel {
            y_label: "q [rad]".into(),
            log_scale: false,
            series: vec![
                Series {
                    label: "q".into(),
                    t: &t,
                    y: report.trajectory.iter().map(|p| p.q).collect(),
                    dashed: false,
                    color: 0,
                },
                Series {
                    label: "target".into(),
                    t: &t,
                    y: vec![target; t.len()],
                    dashed: true,
                    color: 7,
                },
            ],
        },
        Panel {
            y_label: "dq/dt [rad/s]".into(),
            log_scale: false,
            series: vec![Series {
                label: String::new(),
                t: &t,
                y: report.trajectory.iter().map(|p| p.qdot).collect(),
                dashed: false,
                color: 1,
            }],
        },
        Panel {
            y_label: "u [N·m]".into(),
            log_scale: false,
            series: vec![Series {
                label: String::new(),
                t: &t,
                y: report.trajectory.iter().map(|p| p.u).collect(),
                dashed: false,
                color: 2,
            }],
        },
    ];
    let title = format!(
        "1-DOF joint, receding-horizon MPC (N = {}, Ts = {} s)",
        report.settings.horizon, report.settings.ts
    );
    plot::time_series(path, &title, &panels, 900, 260)
}
