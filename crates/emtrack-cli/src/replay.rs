//! `emtrack replay FILE.mcap`: a recorded flight through the real detector and estimator again
//! (`emtrack_launch::replay`): lossless, exact with the recording's config, or with another
//! one (`--config`), the estimates compared with the recorded ones.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use emtrack_launch::Launch;
use emtrack_launch::replay::{Request, replay};

/// Arguments of `emtrack replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The recording (`emtrack run --record FILE.mcap`, with its native frames).
    file: PathBuf,
    /// Run config to replay with (default: the one the flight was recorded with): another
    /// filter, noise model or detector setting on the same flight.
    #[arg(long)]
    config: Option<PathBuf>,
    /// `max` (default: each frame as soon as the previous one's estimate is out) or a factor
    /// of real time (1: as recorded).
    #[arg(long, default_value = "max")]
    speed: String,
    /// Write the summary JSON to this file.
    #[arg(long)]
    summary: Option<PathBuf>,
    /// How long each frame waits for its estimate before the replay goes on without it, ms
    /// (five in a row unanswered end the replay with an error).
    #[arg(long, default_value_t = 2000)]
    wait_ms: u64,
    /// Keep the replay's own recording (estimates, measurements, poses; no frames) here;
    /// default: a temporary file, removed at the end.
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// iceoryx2 prefix of the replay (overrides the config's).
    #[arg(long)]
    iceoryx2_prefix: Option<String>,
    /// Service-name namespace (overrides the config's).
    #[arg(long)]
    namespace: Option<String>,
    /// Machine-readable events on stdout, as `emtrack run --events`.
    #[arg(long)]
    events: bool,
    /// The processes' logs at `info` too, as `emtrack run --verbose`.
    #[arg(long, short)]
    verbose: bool,
}

impl ReplayArgs {
    /// Whether the processes log their life too.
    pub fn verbose(&self) -> bool {
        self.verbose
    }
}

/// Runs `emtrack replay`.
pub fn run(args: &ReplayArgs) -> Result<()> {
    // `replay` checks `--speed` first thing, before anything starts.
    replay(&Request {
        file: args.file.clone(),
        config: args.config.clone(),
        speed: args.speed.clone(),
        summary: args.summary.clone(),
        wait_ms: args.wait_ms,
        record: args.record.clone(),
        launch: Launch {
            duration: None,
            iceoryx2_prefix: args.iceoryx2_prefix.clone(),
            namespace: args.namespace.clone(),
            events: args.events,
            verbose: args.verbose,
        },
    })
}
