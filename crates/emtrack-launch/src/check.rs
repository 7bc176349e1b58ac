//! `emtrack run --check`: every process's `[process.config]` table checked against its
//! service's configuration, before anything starts, with errors that point at the user's own
//! file: its path, the process, the table and the line.
//!
//! The launcher links no service: it asks each one. Every executable of the [`registry`]
//! answers `EXECUTABLE --check --config RUNFILE --process NAME` (the service skeleton,
//! `emtrack_bus::service`) by deserializing its table straight from the user's text, so an
//! unknown key, a wrong type or a missing field is reported where it was written, then running
//! its own check (the camera model loads, the source opens, the tracker accepts its noise, the
//! Zenoh configs load) as the process itself would at start. Executables emtrack does not know
//! (a detector in another language) are not checked: they report their own errors when they
//! start.

use std::path::Path;
use std::process::{Command, Stdio};

use anyhow::{Context, Result, bail};
use emtrack_supervisor::RunConfig;

use crate::{TempFile, registry};

/// The problems of every registered process's table of `config`, one line each
/// (`FILE:LINE: process `NAME`, [TABLE]: MESSAGE`, FILE as the user named it: `shown`), in the
/// order of the processes.
fn check(config: &RunConfig, shown: &Path) -> Result<Vec<String>> {
    // The services read the run config from a file: the user's when it still holds the text
    // the launcher has (a recording's embedded config may not), else a copy, whose name in
    // the services' answers is replaced by the user's.
    let on_disk = std::fs::read_to_string(&config.path).ok();
    let copy = match on_disk.as_deref() == Some(config.text.as_str()) {
        true => None,
        false => Some(TempFile::write("run-config.toml", &config.text)?),
    };
    let file = copy
        .as_ref()
        .map_or(config.path.as_path(), |c| c.0.as_path());
    let (asked, shown) = (file.display().to_string(), shown.display().to_string());
    let mut checks = Vec::new();
    for spec in &config.processes {
        if registry::service(&spec.executable).is_none() {
            tracing::debug!(process = %spec.name, executable = %spec.executable, "not checked: not an emtrack service");
            continue;
        }
        let exe = config.executable(spec);
        let child = check_command(&exe, file, &config.dir)
            .args(["--process", &spec.name])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| {
                format!(
                    "process `{}`: running {} to check its table (build the workspace's binaries)",
                    spec.name,
                    exe.display()
                )
            })?;
        checks.push((spec.name.clone(), child));
    }
    let mut problems = Vec::new();
    for (name, child) in checks {
        let out = child
            .wait_with_output()
            .with_context(|| format!("process `{name}`: its check"))?;
        let text = String::from_utf8_lossy(&out.stderr);
        let lines: Vec<String> = text
            .lines()
            .filter(|l| !l.trim().is_empty())
            .map(|l| l.replace(&asked, &shown))
            .collect();
        match (out.status.success(), lines.is_empty()) {
            (true, _) => {}
            (false, false) => problems.extend(lines),
            (false, true) => problems.push(format!(
                "{shown}: process `{name}`: its check failed ({}) without saying why",
                out.status
            )),
        }
    }
    Ok(problems)
}

/// Checks every process's table (`check`), printing each problem on stderr against the file
/// as the user named it (`shown`); an error when there is one, so nothing starts.
pub fn check_tables(config: &RunConfig, shown: &Path) -> Result<()> {
    let problems = check(config, shown)?;
    if problems.is_empty() {
        return Ok(());
    }
    for p in &problems {
        eprintln!("{p}");
    }
    bail!(
        "{}: {} problem(s) in the process tables; nothing was started",
        shown.display(),
        problems.len()
    );
}

/// Checks one process table the launcher made itself (not in the user's file: `--record`'s
/// recorder) with its service's own check, relative paths against `dir`.
pub fn check_table(executable: &Path, table: &toml::Table, dir: &Path, what: &str) -> Result<()> {
    let file = TempFile::write("table.toml", &toml::to_string(table)?)?;
    let out = check_command(executable, &file.0, dir)
        .output()
        .with_context(|| format!("{what}: running {} to check it", executable.display()))?;
    if out.status.success() {
        return Ok(());
    }
    let text = String::from_utf8_lossy(&out.stderr);
    bail!(
        "{what}: {}",
        text.trim()
            .replace(&file.0.display().to_string(), "its table")
    );
}

/// `EXECUTABLE --check --config FILE` run from `dir`, logging only errors (its answer is its
/// stderr) and reading nothing: what both checks ask a service, before their own arguments and
/// where its output goes.
fn check_command(executable: &Path, file: &Path, dir: &Path) -> Command {
    let mut command = Command::new(executable);
    command
        .args(["--check", "--config"])
        .arg(file)
        .current_dir(dir)
        .env("RUST_LOG", "error")
        .stdin(Stdio::null());
    command
}
