//! `recede linearize`: M, C, g and the continuous and discrete linearization at one point;
//! with `--reference`/`--reference-csv` and `--out F.npz`, the tracker's stages
//! `(A_k, B_k, d_k, τ*_k)` along a whole reference, as a NumPy archive.
use super::args::{
    choice, parse_list_value, parse_non_negative, parse_positive, parse_substeps, List, REFERENCES,
};
use super::robot_args::RobotArgs;
use super::StdoutError;
use anyhow::{bail, Context, Result};
use clap::Args;
use nalgebra::{DMatrix, DVector};
use recede::npz::{self, Array};
use recede::setup::{dynamics, pinocchio, pinocchio_data_bytes, LoadedRobot};
use recede::track::{reference_nominal_nodes, ReferenceKind, Scenario};
use recede_robot::display::Num;
use recede_robot::Dynamics;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct LinearizeArgs {
    #[command(flatten)]
    robot: RobotArgs,
    /// Joint coordinates, one per DOF (rad, or m for prismatic joints); default: home.
    #[arg(long, value_parser = parse_list_value, allow_hyphen_values = true)]
    q: Option<List>,
    /// Joint velocities, one per DOF; default: zero.
    #[arg(long, value_parser = parse_list_value, allow_hyphen_values = true)]
    v: Option<List>,
    /// Joint torques, one per DOF; default: zero.
    #[arg(long, value_parser = parse_list_value, allow_hyphen_values = true)]
    tau: Option<List>,
    /// Sampling time of the ZOH [s].
    #[arg(long, default_value = "0.005", value_parser = parse_positive)]
    ts: f64,
    /// Print one JSON object.
    #[arg(long, conflicts_with = "out")]
    json: bool,
    /// Linearize a whole reference of this shape (with --out) instead of one point.
    #[arg(long, value_parser = choice(REFERENCES), conflicts_with_all = ["q", "v", "tau"])]
    reference: Option<ReferenceKind>,
    /// Linearize the reference of a CSV file (with --out; the format of `recede track
    /// --reference-csv`).
    #[arg(long, value_name = "FILE", conflicts_with_all = ["reference", "amplitude", "frequency", "q", "v", "tau"])]
    reference_csv: Option<PathBuf>,
    /// Reference amplitude per joint [rad], clipped to each joint's position range
    /// (default: the registry's, 0.3).
    #[arg(long, value_parser = parse_non_negative)]
    amplitude: Option<f64>,
    /// Reference frequency [Hz] (default: the registry's, 0.5).
    #[arg(long, value_parser = parse_non_negative)]
    frequency: Option<f64>,
    /// Length of the reference [s]: K = round(duration / ts) stages (default 3).
    #[arg(long, value_parser = parse_positive)]
    duration: Option<f64>,
    /// RK4 steps per period of the discrete defect d_k (default 4).
    #[arg(long, value_parser = parse_substeps)]
    substeps: Option<usize>,
    /// Write the stages along the reference to this NumPy archive (.npz): A (K, nx, nx),
    /// B (K, nx, nu), d (K, nx), tau_star (K, nu), t (K,), q (K, nq), v (K, nv), a (K, nv).
    #[arg(long, value_name = "FILE.npz", conflicts_with_all = ["q", "v", "tau"])]
    out: Option<PathBuf>,
}

/// `--duration` when not given, as for `recede track`.
const DEFAULT_DURATION: f64 = 3.0;

fn vector(
    name: &str,
    values: &Option<List>,
    default: DVector<f64>,
    joints: &[&str],
) -> Result<DVector<f64>> {
    match values {
        None => Ok(default),
        Some(List(v)) if v.len() == default.len() => Ok(DVector::from_row_slice(v)),
        Some(List(v)) => bail!(
            "--{name} takes one value per DOF: {} values ({}), got {}",
            default.len(),
            joints.join(", "),
            v.len()
        ),
    }
}

fn rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| m.row(i).iter().copied().collect())
        .collect()
}

fn print_matrix(name: &str, m: &DMatrix<f64>) -> Result<(), StdoutError> {
    outln!("{name} ({}×{}):", m.nrows(), m.ncols())?;
    for i in 0..m.nrows() {
        outln!(
            "  {}",
            m.row(i)
                .iter()
                .map(|v| format!("{v:>11.4e}"))
                .collect::<Vec<_>>()
                .join(" ")
        )?;
    }
    Ok(())
}

pub fn run(args: LinearizeArgs) -> Result<()> {
    if let Some(out) = trajectory_out(&args)? {
        return run_trajectory(&args, &out);
    }
    let robot = args.robot.load(&[])?;
    for warning in &robot.model.warnings {
        errln!("warning: {warning}");
    }
    let names = robot.model.joint_names();
    let n = robot.model.dof();
    // Registry robots default to home, a bare URDF to zero.
    let default_q = if robot.entry.is_some() {
        robot.home.clone()
    } else {
        DVector::zeros(n)
    };
    // The flags are checked before Python starts.
    let theta = vector("q", &args.q, default_q, &names)?;
    let v = vector("v", &args.v, DVector::zeros(n), &names)?;
    let tau = vector("tau", &args.tau, DVector::zeros(n), &names)?;
    let mut dynamics = pinocchio(&robot)?;
    let point = || {
        let list = |x: &DVector<f64>| {
            x.iter()
                .map(|v| Num(*v).to_string())
                .collect::<Vec<_>>()
                .join(",")
        };
        format!("--q {} --v {} --tau {}", list(&theta), list(&v), list(&tau))
    };
    let at = || format!("the dynamics at {}", point());
    let q = dynamics
        .integrate(&dynamics.neutral(), &theta)
        .with_context(at)?;
    let m = dynamics.mass_matrix(&q).with_context(at)?;
    let c = dynamics.coriolis(&q, &v).with_context(at)?;
    let g = dynamics.gravity(&q).with_context(at)?;
    let lin = dynamics.linearize(&q, &v, &tau).with_context(at)?;
    // At a single point the nominal is at rest in the model's eyes (ẋ* = 0): c = f(x*, u*).
    let discrete = recede_zoh::discretize_affine(&lin.ac, &lin.bc, &lin.f, args.ts)
        .with_context(|| format!("the ZOH over --ts {} s at {}", Num(args.ts), point()))?;
    if args.json {
        let out = serde_json::json!({
            "robot": robot.name, "joint_names": names, "ts": args.ts,
            "q": theta.as_slice(), "v": v.as_slice(), "tau": tau.as_slice(),
            "M": rows(&m), "C": rows(&c), "g": g.as_slice(),
            "Ac": rows(&lin.ac), "Bc": rows(&lin.bc), "c": lin.f.as_slice(),
            "A": rows(&discrete.a), "B": rows(&discrete.b), "d": discrete.d.as_slice(),
        });
        outln!("{}", serde_json::to_string_pretty(&out)?)?;
        return Ok(());
    }
    outln!(
        "{}: {} joints ({}), Ts = {} s",
        robot.name,
        n,
        names.join(", "),
        Num(args.ts)
    )?;
    outln!(
        "q = {:?}\nv = {:?}\ntau = {:?}",
        theta.as_slice(),
        v.as_slice(),
        tau.as_slice()
    )?;
    print_matrix("M(q)", &m)?;
    print_matrix("C(q, v)", &c)?;
    outln!("g(q) = {:?}", g.as_slice())?;
    print_matrix("Ac", &lin.ac)?;
    print_matrix("Bc", &lin.bc)?;
    outln!("c = f(x, u) = {:?}", lin.f.as_slice())?;
    print_matrix("A = e^{Ac Ts}", &discrete.a)?;
    print_matrix("B", &discrete.b)?;
    Ok(())
}

/// The archive of the trajectory mode, or `None` for the point mode; refuses a mix of the
/// two and an `--out` that is not a `.npz` path (no Python has started yet).
fn trajectory_out(args: &LinearizeArgs) -> Result<Option<PathBuf>> {
    let has_reference = args.reference.is_some() || args.reference_csv.is_some();
    let Some(out) = &args.out else {
        let given = [
            ("--reference", args.reference.is_some()),
            ("--reference-csv", args.reference_csv.is_some()),
            ("--duration", args.duration.is_some()),
            ("--amplitude", args.amplitude.is_some()),
            ("--frequency", args.frequency.is_some()),
            ("--substeps", args.substeps.is_some()),
        ];
        if let Some((flag, _)) = given.iter().find(|(_, given)| *given) {
            bail!(
                "{flag} belongs to the linearization along a reference, written to a NumPy \
                 archive: pass --out FILE.npz too (or leave {flag} out for the single point of \
                 --q, --v, --tau)"
            );
        }
        return Ok(None);
    };
    if !has_reference {
        bail!(
            "--out {} writes the linearization along a reference: pass --reference sine|minjerk \
             or --reference-csv FILE with it (the single point of --q, --v, --tau prints \
             instead)",
            out.display()
        );
    }
    if out.extension().is_none_or(|e| e != "npz") || out.file_stem().is_none() {
        bail!(
            "--out {}: the archive is a NumPy .npz file: give a path ending in .npz",
            out.display()
        );
    }
    Ok(Some(out.clone()))
}

/// The trajectory mode: the nominal of `recede track` over `K + 1` nodes, its `K` stages
/// ([`recede_track::linearize_trajectory`]), written to `out`.
fn run_trajectory(args: &LinearizeArgs, out: &Path) -> Result<()> {
    // An unusable --out fails now, not after the linearization.
    npz::check_target(out).map_err(|e| anyhow::anyhow!("--out {e}"))?;
    let robot = args.robot.load(&[])?;
    for warning in &robot.model.warnings {
        errln!("warning: {warning}");
    }
    let dof = robot.model.dof();
    // The scenario of `recede track` with these flags: its reference, its checks.
    let mut scenario = Scenario::default_for(dof);
    scenario.tracker.ts = args.ts;
    scenario.duration = args.duration.unwrap_or(DEFAULT_DURATION);
    scenario.tracker.substeps = args.substeps.unwrap_or(scenario.tracker.substeps);
    scenario.reference = args.reference.unwrap_or(ReferenceKind::Sine);
    scenario.reference_csv = args.reference_csv.clone();
    scenario.amplitude = args.amplitude.unwrap_or(robot.reference.amplitude);
    scenario.frequency = args.frequency.unwrap_or(robot.reference.frequency);
    scenario.validate(dof).map_err(super::track::with_flag)?;
    let stages = scenario.steps();
    check_memory(&robot, stages)?;
    let mut model = dynamics(&robot)?;
    let nominal =
        reference_nominal_nodes(&robot.model, &mut model, &robot.home, &scenario, stages + 1)?;
    let lin = recede_track::linearize_trajectory(
        &mut model,
        &nominal,
        scenario.tracker.substeps,
        scenario.tracker.use_defect,
    )
    .with_context(|| format!("linearizing the reference of {}", robot.name))?;
    let (nq, nv) = (model.nq(), model.nv());
    let nx = 2 * nv;
    let node = |column: &[DVector<f64>], n| Array::rows(&column[..stages], n);
    let t: Vec<f64> = (0..stages).map(|k| k as f64 * nominal.ts).collect();
    let arrays = [
        ("A", Array::stack(&lin.a, nx, nx)?),
        ("B", Array::stack(&lin.b, nx, nv)?),
        ("d", Array::rows(&lin.d, nx)?),
        ("tau_star", Array::rows(&lin.tau_star, nv)?),
        ("t", Array::vector(&t)),
        ("q", node(&nominal.q, nq)?),
        ("v", node(&nominal.v, nv)?),
        ("a", node(&nominal.a, nv)?),
    ];
    let named: Vec<(&str, &Array)> = arrays.iter().map(|(name, a)| (*name, a)).collect();
    npz::write_npz(out, &named).map_err(|e| anyhow::anyhow!("--out {e}"))?;
    let reference = match &args.reference_csv {
        Some(file) => file.display().to_string(),
        None => match scenario.reference {
            ReferenceKind::Sine => "sine".into(),
            ReferenceKind::Minjerk => "minjerk".into(),
            ReferenceKind::Step => "step".into(),
        },
    };
    outln!(
        "wrote {}: {stages} stages of {} along the {reference} reference ({} s at Ts = {} s): \
         A ({stages}, {nx}, {nx}), B ({stages}, {nx}, {nv}), d ({stages}, {nx}), \
         tau_star ({stages}, {nv}), t ({stages},), q ({stages}, {nq}), v ({stages}, {nv}), \
         a ({stages}, {nv})",
        out.display(),
        robot.name,
        Num(scenario.duration),
        Num(scenario.tracker.ts),
    )?;
    Ok(())
}

/// Refuses a linearization whose stages, nominal and archive would not fit in memory, before
/// any of it is allocated.
fn check_memory(robot: &LoadedRobot, stages: usize) -> Result<()> {
    let nv = robot.model.dof();
    let nx = 2 * nv;
    // A, B, d, τ* and the nominal's columns, each held about three times at the peak (the
    // stages, the arrays, the archive's bytes of one array).
    let per_stage = 3 * 8 * (nx * nx + nx * nv + nx + 6 * nv + 1);
    let native = robot.entry.as_ref().is_some_and(|e| e.native.is_some());
    let pinocchio = if native { 0 } else { pinocchio_data_bytes(nv) };
    let needed = stages
        .saturating_add(1)
        .saturating_mul(per_stage)
        .saturating_add(pinocchio);
    let what = format!("the linearization ({stages} stages of {nv} joints)");
    recede::setup::check_memory(&what, needed, if native { 0 } else { nv })
        .map_err(|e| anyhow::anyhow!("{e}: shorten --duration or raise --ts"))
}
