//! `recede robots`: the registry, with DOF counts and the URDF each entry resolves to.
use anyhow::Result;
use clap::Args;
use recede::setup::{display_path, entry_urdf, load_with, RobotSpec};
use recede_robot::Registry;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct RobotsArgs {
    /// Print a JSON array instead of the table.
    #[arg(long)]
    json: bool,
    /// A registry file of one's own robots merged over the built-in registry (default:
    /// $RECEDE_REGISTRY, if set).
    #[arg(long, value_name = "FILE")]
    registry: Option<PathBuf>,
}

pub fn run(args: RobotsArgs) -> Result<()> {
    let registry = Registry::active(args.registry.as_deref())?;
    let mut rows = Vec::new();
    for entry in registry.robots() {
        let urdf = entry_urdf(entry);
        let loaded = load_with(&registry, &RobotSpec::Named(entry.name.clone()), &[]);
        let (dof, nq, status) = match &loaded {
            Ok(robot) => (
                Some(robot.model.dof()),
                Some(robot.model.nq()),
                "ok".to_string(),
            ),
            Err(e) => (None, None, e.to_string()),
        };
        rows.push((
            entry,
            urdf.map(|p| display_path(&p))
                .unwrap_or_else(|e| format!("({e})")),
            dof,
            nq,
            status,
        ));
    }
    if args.json {
        let out: Vec<_> = rows
            .iter()
            .map(|(entry, urdf, dof, nq, status)| {
                serde_json::json!({
                    "name": entry.name, "description": entry.description, "dof": dof, "nq": nq,
                    "urdf": urdf, "status": status,
                })
            })
            .collect();
        outln!("{}", serde_json::to_string_pretty(&out)?)?;
        return Ok(());
    }
    outln!(
        "{:<16} {:>4} {:>4}  {:<58}  urdf",
        "robot",
        "dof",
        "nq",
        "description"
    )?;
    for (entry, urdf, dof, nq, status) in &rows {
        let show = |v: &Option<usize>| v.map_or("-".to_string(), |v| v.to_string());
        outln!(
            "{:<16} {:>4} {:>4}  {:<58}  {}",
            entry.name,
            show(dof),
            show(nq),
            entry.description,
            urdf
        )?;
        if status != "ok" {
            outln!("{:<16} error: {status}", "")?;
        }
    }
    Ok(())
}
