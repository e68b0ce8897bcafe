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
    /// List the registry's robots with their DOF and URDF.
    Robots(commands::robots::RobotsArgs),
    /// M, C, g and the linearization (Ac, Bc, c) and its ZOH (A, B) at one point.
    Linearize(commands::linearize::LinearizeArgs),
    /// Closed-loop tracking of joint references on an arm (LTV condensed MPC).
    Track(Box<commands::track::TrackArgs>),
    /// Closed-loop controller step times per solver and horizon (and the Python peer).
    Bench(commands::bench::BenchArgs),
}

fn main() {
    // Output piped into `head` and the like: end quietly when the reader goes away, as other
    // command-line tools do, instead of failing on the closed pipe.
    // SAFETY: restores the default disposition of one signal before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    let outcome: Result<()> = match cli.command {
        Command::Lesson(args) => commands::lesson::run(args),
        Command::Robots(args) => commands::robots::run(args),
        Command::Linearize(args) => commands::linearize::run(args),
        Command::Track(args) => commands::track::run(*args),
        Command::Bench(args) => commands::bench::run(args),
    };
    if let Err(error) = outcome {
        eprintln!("error: {error:#}");
        std::process::exit(1);
    }
}
