//! The `main` every pipeline service shares: arguments, logging, exit code.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;

use crate::config::init_logging;

/// Command line of every emtrack service.
#[derive(Debug, Clone, Parser)]
pub struct ServiceArgs {
    /// TOML configuration of this process (`emtrack run` writes one per process; see the
    /// service's README section for its keys).
    #[arg(long)]
    pub config: PathBuf,
    /// Process name: it names the status service `<namespace>/<name>/status` and tags the logs.
    #[arg(long)]
    pub name: Option<String>,
}

/// Parses the arguments (with `about` as the `--help` text), sets up logging and runs `run`;
/// an error is logged with its whole chain and ends the process with exit code 1.
pub fn service_main(
    default_name: &'static str,
    about: &'static str,
    run: impl FnOnce(&ServiceArgs, &str) -> anyhow::Result<()>,
) -> ExitCode {
    let command = <ServiceArgs as clap::CommandFactory>::command()
        .name(default_name)
        .about(about);
    let matches = command.get_matches();
    let args = match <ServiceArgs as clap::FromArgMatches>::from_arg_matches(&matches) {
        Ok(a) => a,
        Err(e) => e.exit(),
    };
    let name = args.name.clone().unwrap_or_else(|| default_name.to_owned());
    init_logging(&name);
    match run(&args, &name) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::FAILURE
        }
    }
}
