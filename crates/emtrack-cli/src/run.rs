//! `emtrack run <config.toml>`: the launcher of the vehicle pipeline (`emtrack_launch`): every
//! process's table checked by its own service, then the run under supervision, its progress
//! lines, and a short closing summary (the whole summary in `--summary FILE`).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use emtrack_launch::{Launch, add_recorder, check_scheduling, check_tables, execute, finish};
use emtrack_supervisor::RunConfig;

/// Arguments of `emtrack run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Run configuration (e.g. config/demo.toml).
    config: PathBuf,
    /// Stop after this many seconds (overrides `run.duration_s`).
    #[arg(long, conflicts_with = "forever")]
    duration: Option<f64>,
    /// Run until SIGINT/SIGTERM whatever `run.duration_s` says: for a service manager.
    #[arg(long)]
    forever: bool,
    /// Write the summary JSON to this file (the terminal gets its closing lines).
    #[arg(long)]
    summary: Option<PathBuf>,
    /// iceoryx2 prefix of the run (overrides `run.iceoryx2_prefix`).
    #[arg(long)]
    iceoryx2_prefix: Option<String>,
    /// Service-name namespace (overrides `run.namespace`).
    #[arg(long)]
    namespace: Option<String>,
    /// Only check the config (every process's table, against its service), then exit: 0 if
    /// it is good, 1 with the problems otherwise.
    #[arg(long)]
    check: bool,
    /// Print machine-readable events on stdout, one JSON object per line (started, ready,
    /// exited, hung, progress, ..., and the summary last), instead of the human lines.
    #[arg(long)]
    events: bool,
    /// Record the run into this MCAP file (a new file: an existing one is refused): the
    /// launcher adds a flight recorder process (`emtrack-recorder`, docs/recording.md).
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// The processes' logs at `info` too (their life: up, ready, stopped with their counters),
    /// not only their warnings and errors; `RUST_LOG` overrides both.
    #[arg(long, short)]
    verbose: bool,
}

impl RunArgs {
    /// Whether the processes log their life too.
    pub fn verbose(&self) -> bool {
        self.verbose
    }
}

/// Runs `emtrack run`.
pub fn run(args: &RunArgs) -> Result<()> {
    let mut config = RunConfig::load(&args.config)?;
    check_tables(&config, &args.config)?;
    if let Some(file) = &args.record {
        let mut keep = toml::Table::new();
        keep.insert(
            "run_config".into(),
            config.path.to_string_lossy().into_owned().into(),
        );
        add_recorder(&mut config, file, keep)?;
    }
    if args.check {
        println!(
            "{}: every process's table checks ({} processes)",
            args.config.display(),
            config.processes.len()
        );
        return check_scheduling(&config);
    }
    let duration = if args.forever {
        None
    } else {
        args.duration.or(config.run.duration_s)
    };
    let launch = Launch {
        duration,
        iceoryx2_prefix: args.iceoryx2_prefix.clone(),
        namespace: args.namespace.clone(),
        events: args.events,
        verbose: args.verbose,
    };
    let summary = execute(config, &launch)?;
    finish(
        &summary,
        serde_json::Map::new(),
        args.summary.as_deref(),
        args.events,
    )
}
