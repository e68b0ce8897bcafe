//! `recede linearize`: M, C, g and the continuous and discrete linearization at one point.
use super::args::{parse_list_value, parse_positive, List};
use super::robot_args::RobotArgs;
use super::StdoutError;
use anyhow::{bail, Context, Result};
use clap::Args;
use nalgebra::{DMatrix, DVector};
use recede::setup::{load, pinocchio};
use recede_robot::display::Num;
use recede_robot::Dynamics;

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
    #[arg(long)]
    json: bool,
}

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
    let robot = load(&args.robot.spec(), &[])?;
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
