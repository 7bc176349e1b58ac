//! Bus configuration, service config files, logging and the clock.

use std::io::IsTerminal;
use std::path::Path;

use iceoryx2::config::Config;
use iceoryx2::prelude::{FileName, SemanticString};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Where a run's processes meet.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BusConfig {
    /// iceoryx2 file prefix: every shared-memory segment and service file of the run starts with
    /// it, so runs (and tests) with different prefixes never see each other, and a run's files
    /// can be removed by prefix.
    pub iceoryx2_prefix: String,
    /// Root of every service name (`<namespace>/<sensor>/frame`, ...).
    pub namespace: String,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            iceoryx2_prefix: "emtrack_".into(),
            namespace: "emtrack".into(),
        }
    }
}

impl BusConfig {
    /// The iceoryx2 configuration of this bus: iceoryx2's built-in defaults with our prefix.
    /// Built explicitly rather than with `Config::global_config()`, which would read an
    /// `iceoryx2.toml` from the working directory, `~/.config` or `/etc` if one exists.
    pub fn iceoryx2_config(&self) -> Result<Config> {
        let mut config = Config::default();
        config.global.prefix =
            FileName::new(self.iceoryx2_prefix.as_bytes()).map_err(|e| Error::InvalidName {
                what: "iceoryx2 prefix",
                value: self.iceoryx2_prefix.clone(),
                detail: format!("{e:?}"),
            })?;
        Ok(config)
    }
}

/// Reads a TOML service configuration. Unknown keys, wrong types and missing files are errors
/// that name the file and (through the TOML parser) the key and line.
pub fn load_config<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| Error::Config {
        file: file.clone(),
        message: e.to_string(),
    })?;
    toml::from_str(&text).map_err(|e| Error::Config {
        file,
        message: e.to_string().trim_end().to_owned(),
    })
}

/// Reads the camera model of a front end from a ROS `camera_info` YAML file; a missing file,
/// bad YAML or a missing or misspelled key is an error naming the file (and the key).
pub fn load_camera_info(path: &Path) -> Result<emtrack_core::camera::CameraModel> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| Error::Config {
        file: file.clone(),
        message: format!("reading camera_info: {e}"),
    })?;
    emtrack_core::camera::CameraModel::from_camera_info_yaml(&text).map_err(|e| Error::Config {
        file,
        message: e.to_string(),
    })
}

/// Logs to stderr through `tracing` (level from `RUST_LOG`, default `info`; iceoryx2's own
/// log lines arrive through its `tracing` feature), every line tagged with the process name.
pub fn init_logging(process: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false)
        .try_init();
    // The process name as a span around everything keeps foreign-language processes and ours
    // readable side by side in the launcher's merged output.
    let span = tracing::info_span!("", process = process);
    std::mem::forget(span.entered());
}

/// The environment variable holding the run's start on CLOCK_MONOTONIC, ns (set by `emtrack run`
/// for every process it starts).
pub const EPOCH_ENV: &str = "EMTRACK_EPOCH_NS";

/// The run's start (CLOCK_MONOTONIC, ns) if the launcher set it: the zero of simulated time, so
/// the vehicle's script and the camera's world agree on the time, and a restarted process
/// continues where the run is rather than starting over.
pub fn run_epoch_ns() -> Option<u64> {
    std::env::var(EPOCH_ENV).ok().and_then(|v| v.parse().ok())
}

/// CLOCK_REALTIME (the system clock, ns since the UNIX epoch) minus CLOCK_MONOTONIC, now: what
/// maps a stamp between emtrack's time base and the wall-clock time ROS 2 and other foreign
/// systems stamp with. Read both clocks back to back; it moves when the system clock is
/// stepped or slewed.
pub fn realtime_minus_monotonic_ns() -> i64 {
    // `time_t` is 32 bits on some targets: the conversions are not useless there.
    #[allow(clippy::useless_conversion)]
    let ns = |clock| {
        nix::time::clock_gettime(clock).map_or(0, |t| {
            i64::from(t.tv_sec()).saturating_mul(1_000_000_000) + i64::from(t.tv_nsec())
        })
    };
    let real = ns(nix::time::ClockId::CLOCK_REALTIME);
    real - ns(nix::time::ClockId::CLOCK_MONOTONIC)
}

/// CLOCK_MONOTONIC in nanoseconds: the time base of every stamp on a vehicle.
pub fn monotonic_ns() -> u64 {
    match nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC) {
        Ok(t) => t.tv_sec() as u64 * 1_000_000_000 + t.tv_nsec() as u64,
        // CLOCK_MONOTONIC cannot fail on Linux; fall back to a clock that is at least monotonic.
        Err(_) => {
            static START: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
            START
                .get_or_init(std::time::Instant::now)
                .elapsed()
                .as_nanos() as u64
        }
    }
}
