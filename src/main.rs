//! The `recede` command.
use anyhow::Result;
use clap::{CommandFactory, Parser, Subcommand};

use recede::cli as commands;
use recede::cli::describe;
use recede::errln;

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
    /// Closed-loop tracking of joint references on an arm: MPC on the time-varying
    /// linearization, the URDF's limits in a QP by default.
    Track(Box<commands::track::TrackArgs>),
    /// Closed-loop controller step times per solver and horizon (and the Python peer).
    Bench(commands::bench::BenchArgs),
    /// The 3D replay of a run of `recede track --out DIR`: DIR/replay.html.
    Replay(commands::replay::ReplayArgs),
    /// Many closed loops over a grid or a random design of `track` settings, on every core,
    /// into one table (CSV, Parquet) and a robustness plot.
    Sweep(commands::sweep::SweepArgs),
}

fn main() {
    // SIGPIPE keeps Rust's default (ignored): a reader that goes away turns into an EPIPE
    // error, which ends the command with a message and a non-zero exit instead of a silent
    // kill that looks like success to `set -o pipefail`-less scripts.
    // `track --config FILE`: the file's keys become flags before the command line's own.
    let command = Cli::command();
    let track = command
        .find_subcommand("track")
        .expect("recede has a track subcommand");
    let argv = match commands::scenario_file::expand(std::env::args_os().collect(), track) {
        Ok(argv) => argv,
        Err(error) => {
            errln!("error: {}", describe(&error));
            std::process::exit(2);
        }
    };
    let cli = match Cli::try_parse_from(argv) {
        Ok(cli) => cli,
        Err(error) => {
            // Help and version go to stdout: a broken stdout is an error there too.
            let code = error.exit_code();
            if let Err(io) = error.print() {
                if code == 0 {
                    fail(&commands::StdoutError(io).into());
                }
            }
            std::process::exit(code);
        }
    };
    let outcome: Result<()> = match cli.command {
        Command::Lesson(args) => commands::lesson::run(args),
        Command::Robots(args) => commands::robots::run(args),
        Command::Linearize(args) => commands::linearize::run(args),
        Command::Track(args) => commands::track::run(*args),
        Command::Bench(args) => commands::bench::run(args),
        Command::Replay(args) => commands::replay::run(args),
        Command::Sweep(args) => commands::sweep::run(args),
    };
    if let Err(error) = outcome.and_then(|()| Ok(commands::flush_stdout()?)) {
        fail(&error);
    }
}

/// Prints `error` as one line and exits with status 1.
fn fail(error: &anyhow::Error) -> ! {
    errln!("error: {}", describe(error));
    std::process::exit(1);
}
