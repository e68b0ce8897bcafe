//! `recede replay DIR`: the 3D replay of a run that `recede track --out DIR` wrote.
use super::robot_args::{Locks, RobotArgs};
use anyhow::{bail, Context, Result};
use clap::Args;
use nalgebra::DVector;
use recede::replay::{write_html, Motion};
use recede::setup::display_path;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// A run directory of `recede track --out` (track.csv and summary.json).
    #[arg(value_name = "DIR")]
    dir: PathBuf,
    /// Where the page goes (default: DIR/replay.html).
    #[arg(long, value_name = "FILE", num_args = 0..=1)]
    html: Option<Option<PathBuf>>,
}

pub fn run(args: ReplayArgs) -> Result<()> {
    let out = match &args.html {
        Some(Some(file)) => file.clone(),
        _ => args.dir.join("replay.html"),
    };
    let summary = args.dir.join("summary.json");
    let scenario = super::scenario_file::read(&summary).with_context(|| {
        format!(
            "{} is no run directory of `recede track --out`",
            display_path(&args.dir)
        )
    })?;
    let robot = robot_of(&scenario)
        .with_context(|| format!("{}: the robot of the run", display_path(&summary)))?
        .load(&[])?;
    let motion = read_log(&args.dir.join("track.csv"), &robot.model.joint_names())?;
    let info = write_html(
        &robot.model,
        &robot.urdf,
        &Motion {
            t: &motion.0,
            q: &motion.1,
            q_ref: &motion.2,
        },
        &out,
        &format!("{}: {}", robot.name, display_path(&args.dir)),
    )
    .with_context(|| format!("writing {}", display_path(&out)))?;
    outln!(
        "{}: {} frames over {} s, {}, {:.1} MB",
        display_path(&out),
        info.frames,
        recede_robot::display::Num(info.duration),
        if info.meshes {
            "the URDF's meshes"
        } else {
            "a skeleton (the URDF's meshes were not found)"
        },
        info.bytes as f64 / 1e6
    )?;
    Ok(())
}

/// The robot flags a summary's `scenario` holds.
fn robot_of(scenario: &toml::Table) -> Result<RobotArgs> {
    let text = |key: &str| scenario.get(key).and_then(|v| v.as_str()).map(String::from);
    let lock = match scenario.get("lock") {
        None => None,
        Some(toml::Value::Table(joints)) => Some(Locks(
            joints
                .iter()
                .map(|(name, value)| {
                    let value = value
                        .as_float()
                        .or_else(|| value.as_integer().map(|i| i as f64))
                        .with_context(|| format!("lock `{name}` is not a number"))?;
                    Ok((name.clone(), value))
                })
                .collect::<Result<_>>()?,
        )),
        Some(other) => bail!("`lock` is {other}, not a table of joint positions"),
    };
    let args = RobotArgs {
        robot: text("robot"),
        urdf: text("urdf").map(PathBuf::from),
        lock,
        home: None,
        registry: text("registry").map(PathBuf::from),
    };
    if args.robot.is_none() && args.urdf.is_none() {
        bail!("the scenario names no `robot` or `urdf`");
    }
    Ok(args)
}

/// Times, positions and references of track.csv.
type Log = (Vec<f64>, Vec<DVector<f64>>, Vec<DVector<f64>>);

fn read_log(path: &Path, joints: &[&str]) -> Result<Log> {
    let mut reader = csv::Reader::from_path(path)
        .with_context(|| format!("cannot read {}", display_path(path)))?;
    let header = reader.headers()?.clone();
    let column = |name: &str| -> Result<usize> {
        header
            .iter()
            .position(|h| h == name)
            .with_context(|| format!("{} has no column `{name}`", display_path(path)))
    };
    let t_column = column("t")?;
    let q_columns: Vec<usize> = joints
        .iter()
        .map(|j| column(&format!("q_{j}")))
        .collect::<Result<_>>()?;
    let ref_columns: Vec<usize> = joints
        .iter()
        .map(|j| column(&format!("q_ref_{j}")))
        .collect::<Result<_>>()?;
    let (mut t, mut q, mut q_ref) = (Vec::new(), Vec::new(), Vec::new());
    for (row, record) in reader.records().enumerate() {
        let record = record?;
        let number = |i: usize| -> Result<f64> {
            record
                .get(i)
                .and_then(|v| v.parse().ok())
                .with_context(|| format!("{} row {}: not a number", display_path(path), row + 2))
        };
        let joint_values = |columns: &[usize]| -> Result<DVector<f64>> {
            let values = columns
                .iter()
                .map(|&i| number(i))
                .collect::<Result<Vec<_>>>()?;
            Ok(DVector::from_vec(values))
        };
        t.push(number(t_column)?);
        q.push(joint_values(&q_columns)?);
        q_ref.push(joint_values(&ref_columns)?);
    }
    if t.is_empty() {
        bail!("{} holds no step", display_path(path));
    }
    Ok((t, q, q_ref))
}
