//! The `dojo` command line: `serve`, `train`, `envs`, `bench`.

use clap::{Parser, Subcommand};

mod cli;

/// dojo: train continuous-control agents on physics-simulated tasks.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List the environments with their spaces and parameters.
    Envs {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Run the gRPC training server (jobs, metrics streams, policies).
    Serve(cli::serve::ServeArgs),
    /// Train one agent locally, without a server.
    Train(cli::train::TrainArgs),
    /// Measure dojo's speed.
    Bench {
        #[command(subcommand)]
        what: cli::bench::Bench,
    },
}

fn main() -> std::process::ExitCode {
    let run = match Cli::parse().command {
        Command::Envs { json } => cli::envs::run(json),
        Command::Serve(args) => cli::serve::run(args),
        Command::Train(args) => cli::train::run(args),
        Command::Bench { what } => cli::bench::run(what),
    };
    match run {
        Ok(()) => std::process::ExitCode::SUCCESS,
        // The error and its causes on one line, never a backtrace (which anyhow's Debug adds
        // when RUST_BACKTRACE is set): these are a user's problems, not dojo's bugs.
        Err(e) => {
            eprintln!("dojo: {}", one_line(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// The error and those of its causes its message does not already quote, joined by ": ".
fn one_line(e: &anyhow::Error) -> String {
    let mut line = e.to_string();
    for cause in e.chain().skip(1) {
        let cause = cause.to_string();
        if !line.contains(&cause) {
            line.push_str(": ");
            line.push_str(&cause);
        }
    }
    line
}
