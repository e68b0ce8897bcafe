//! The `recede` command.
use anyhow::Result;
use clap::{Parser, Subcommand};

mod commands;

/// Receding-horizon (model predictive) control of robot manipulators.
#[derive(Debug, Parser)]
#[command(name = "recede", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The lesson's example: receding-horizon control of the 1-DOF joint.
    Lesson(commands::lesson::LessonArgs),
}

fn main() {
    let cli = Cli::parse();
    let outcome: Result<()> = match cli.command {
        Command::Lesson(args) => commands::lesson::run(args),
    };
    if let Err(error) = outcome {
        eprintln!("error: {error:#}");
        std::process::exit(1);
    }
}
