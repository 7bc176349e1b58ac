//! `emtrack`: the command-line entry point of emtrack.
//!
//! - `emtrack run <config>` launches and supervises the pipeline processes;
//! - `emtrack sim` runs the estimators on Monte Carlo runs of a scenario and scores them against
//!   the truth and the posterior Cramér–Rao bound;
//! - `emtrack watch` and `emtrack query` are remote clients of a vehicle's gateway over Zenoh;
//! - `emtrack view` serves a vehicle's live track to the Foxglove app (Foxglove's WebSocket
//!   protocol), from Zenoh;
//! - `emtrack replay` runs a recording through the detector and estimator again, exactly;
//! - `emtrack report` turns a recording into plots and figures;
//! - `emtrack bench` measures the detector, the estimators, the pipeline and the remote link.

#![forbid(unsafe_code)]

mod camera_check;
#[cfg(test)]
mod docs_check;
mod plot;
mod remote;
mod replay;
mod report;
mod run;
mod sim;
mod spin;

use std::io::IsTerminal;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// emtrack: tracking unknown energy emitters from bearing and strength.
#[derive(Debug, Parser)]
#[command(name = "emtrack", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Launch and supervise the pipeline processes of a run config (e.g. config/demo.toml).
    Run(run::RunArgs),
    /// Monte Carlo study of the estimators on a simulated scenario.
    Sim(sim::SimArgs),
    /// Print a vehicle's estimates (or liveliness tokens) live, over Zenoh; Ctrl-C stops.
    Watch(remote::WatchArgs),
    /// Serve a vehicle's live track (from Zenoh) to the Foxglove app over Foxglove's WebSocket
    /// protocol: 3D scene, plots of uncertainty, NIS and observability, the image patches.
    View(remote::ViewArgs),
    /// Query a vehicle over Zenoh: latest estimate, health, config, or an operator command.
    Query(remote::QueryArgs),
    /// The camera linearity test: strength against a stepped exposure (or simulated power);
    /// fails when strength cannot be trusted.
    CameraCheck(camera_check::CameraCheckArgs),
    /// A recorded flight as plots and a JSON summary: path, error, NIS, observability,
    /// strength against range (`emtrack run --record FILE.mcap` makes the recording).
    Report(report::ReportArgs),
    /// A recorded flight through the real detector and estimator again: lossless, exact with
    /// the recording's config, or with another one (`--config`); compares the estimates.
    Replay(replay::ReplayArgs),
    /// Measure speed: detector, estimators, the pipeline's latency and rate, remote latency.
    Bench(emtrack_bench::BenchArgs),
    /// Soak: a million frames at a sustained rate; every frame accounted for, few lost, no
    /// process growing.
    Soak(emtrack_bench::soak::SoakArgs),
    /// Flood a vehicle's command key over its public and command links (a measuring tool:
    /// `emtrack bench` runs it against its own gateway).
    #[command(hide = true)]
    Flood(emtrack_bench::flood::FloodArgs),
    /// A process that reports ready and then spins without blocking (the real-time safety
    /// test's stuck process).
    #[command(hide = true)]
    Spin(spin::SpinArgs),
}

/// The launcher's own log level when `RUST_LOG` does not say: the commands that run a pipeline
/// print their progress themselves and log only what goes wrong (`--verbose`: more); the remote
/// tools say what they do (waiting for a vehicle, say). Zenoh's warning that gossip is off,
/// which every peer session without gossip routing prints, says nothing and is left out.
fn default_log(command: &Command) -> &'static str {
    match command {
        Command::Run(a) if a.verbose() => emtrack_launch::execute::VERBOSE_LOG,
        Command::Replay(a) if a.verbose() => emtrack_launch::execute::VERBOSE_LOG,
        Command::Run(_) | Command::Replay(_) | Command::Bench(_) | Command::Soak(_) => {
            emtrack_launch::execute::QUIET_LOG
        }
        // The remote tools and the rest log at `--verbose`'s level.
        _ => emtrack_launch::execute::VERBOSE_LOG,
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_log(&cli.command))),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    let result = match cli.command {
        Command::Run(args) => run::run(&args),
        Command::Sim(args) => sim::run(&args),
        Command::Watch(args) => remote::watch(&args),
        Command::View(args) => remote::view(&args),
        Command::Query(args) => remote::query(&args),
        Command::CameraCheck(args) => camera_check::run(&args),
        Command::Report(args) => report::run(&args),
        Command::Replay(args) => replay::run(&args),
        Command::Bench(args) => emtrack_bench::run(&args),
        Command::Soak(args) => emtrack_bench::soak::run(&args),
        Command::Flood(args) => emtrack_bench::flood::run(&args),
        Command::Spin(args) => spin::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("emtrack: {e:#}");
            ExitCode::FAILURE
        }
    }
}
