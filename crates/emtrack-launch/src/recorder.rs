//! `emtrack run --record FILE`: the flight recorder the launcher adds to a run.

use std::path::Path;

use anyhow::{Context, Result, bail};
use emtrack_supervisor::{ProcessSpec, RunConfig, scheduling};

use crate::registry;

/// Name of the recorder process `--record` adds.
pub const RECORDER_PROCESS: &str = "recorder";

/// Adds the flight recorder `--record FILE` asks for, first in the start order (so it listens
/// before any producer starts, and is stopped last), at nice 10 like the gateway: under
/// contention the hot path gets the cores. `settings` are added to its table (`run_config`,
/// `frames`, ...). The file and its directory are checked now, before anything starts.
pub fn add_recorder(config: &mut RunConfig, file: &Path, settings: toml::Table) -> Result<()> {
    if config.processes.iter().any(|p| p.name == RECORDER_PROCESS) {
        bail!(
            "--record: the config already has a process `{RECORDER_PROCESS}`; record with that one \
             (its `path`), or rename it"
        );
    }
    let path = std::env::current_dir()
        .context("--record: the working directory")?
        .join(file);
    let run = &config.run;
    let from = |process: &str, key: &str| {
        config
            .processes
            .iter()
            .find(|p| p.name == process)
            .and_then(|p| p.config.get(key).cloned())
    };
    let vehicle = registry::process_of(config, registry::VEHICLE)
        .or_else(|| registry::process_of(config, registry::PLANNER))
        .and_then(|p| p.config.get("vehicle").cloned());
    let mut table = toml::Table::new();
    table.insert("path".into(), path.to_string_lossy().into_owned().into());
    table.insert("sensor".into(), run.sensor.clone().into());
    table.insert("target".into(), run.target.clone().into());
    if let Some(v) = vehicle {
        table.insert("vehicle".into(), v);
    }
    if let Some(c) = from(&run.camera, "camera_info") {
        table.insert("camera_info".into(), c);
    }
    table.extend(settings);
    let spec = ProcessSpec {
        name: RECORDER_PROCESS.into(),
        executable: registry::RECORDER.into(),
        args: Vec::new(),
        ready: emtrack_supervisor::Readiness::Status,
        restart: true,
        ends_run: false,
        nice: 10,
        sched: scheduling::Policy::Other,
        priority: None,
        cpu_affinity: Vec::new(),
        lock_memory: false,
        config: table,
    };
    crate::check::check_table(
        &config.executable(&spec),
        &spec.config,
        &config.dir,
        "--record",
    )?;
    config.processes.insert(0, spec);
    Ok(())
}
