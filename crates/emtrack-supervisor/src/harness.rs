//! The one harness that runs `emtrack run` for the test suite and for `emtrack bench`: it
//! isolates a run config (a unique iceoryx2 prefix and namespace, the gateway on free loopback
//! ports), starts the launcher with `--events`, and reads its machine-readable events from a
//! thread, so readiness, pids, exits and progress come from typed events, never from scraping
//! text or from sleeps. Every wait is bounded, and dropping a [`Run`] stops the launcher and
//! kills every process it started, so a failed assertion leaks nothing into later runs.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use emtrack_bus::BusConfig;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;

use crate::event::Event;

/// A free TCP port on loopback (bound and released: a small race, accepted in tests).
pub fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// Where an isolated run meets and is reached.
#[derive(Debug, Clone)]
pub struct Isolation {
    /// Its iceoryx2 prefix and namespace.
    pub bus: BusConfig,
    /// The gateway's vehicle name, public endpoint and command endpoint, if it has a gateway.
    pub gateway: Option<GatewayEndpoints>,
}

/// A gateway's vehicle name and endpoints.
#[derive(Debug, Clone)]
pub struct GatewayEndpoints {
    /// Vehicle name in the Zenoh keys.
    pub vehicle: String,
    /// The public session, e.g. `tcp/127.0.0.1:40123`.
    pub public: String,
    /// The authenticated command session.
    pub command: String,
}

/// The `[[process]]` table named `name` of a run config.
pub fn process_table<'a>(config: &'a mut toml::Table, name: &str) -> Option<&'a mut toml::Table> {
    config
        .get_mut("process")?
        .as_array_mut()?
        .iter_mut()
        .filter_map(|p| p.as_table_mut())
        .find(|p| p.get("name").and_then(|n| n.as_str()) == Some(name))
}

/// Makes `config` a run of its own: namespace and iceoryx2 prefix from `id`, processes working
/// in `working_dir` (where the config's relative paths, `camera.yaml` and `zenoh/`, resolve),
/// and a gateway, if there is one, named `<id>` on free loopback ports.
pub fn isolate(config: &mut toml::Table, id: &str, working_dir: &Path) -> Result<Isolation> {
    let bus = BusConfig {
        iceoryx2_prefix: format!("emtrack_{id}_"),
        namespace: format!("ns{id}"),
    };
    let run = config
        .entry("run")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()))
        .as_table_mut()
        .ok_or_else(|| anyhow!("[run] is not a table"))?;
    run.insert("namespace".into(), bus.namespace.clone().into());
    run.insert("iceoryx2_prefix".into(), bus.iceoryx2_prefix.clone().into());
    run.insert(
        "working_dir".into(),
        std::fs::canonicalize(working_dir)
            .with_context(|| format!("resolving {}", working_dir.display()))?
            .display()
            .to_string()
            .into(),
    );
    let Some(gateway) = process_table(config, "gateway") else {
        return Ok(Isolation { bus, gateway: None });
    };
    let g = gateway
        .get_mut("config")
        .and_then(|c| c.as_table_mut())
        .ok_or_else(|| anyhow!("the gateway has no [process.config]"))?;
    let (public, command) = (free_port()?, free_port()?);
    let vehicle = format!("v{id}");
    g.insert("vehicle".into(), vehicle.clone().into());
    let listen = |port: u16| {
        let mut set = toml::Table::new();
        set.insert(
            "listen/endpoints".into(),
            format!("[\"tcp/127.0.0.1:{port}\"]").into(),
        );
        toml::Value::Table(set)
    };
    g.get_mut("zenoh")
        .and_then(|v| v.as_table_mut())
        .ok_or_else(|| anyhow!("the gateway has no [process.config.zenoh]"))?
        .insert("set".into(), listen(public));
    if let Some(link) = g.get_mut("command").and_then(|v| v.as_table_mut()) {
        link.insert("endpoint".into(), format!("tcp/127.0.0.1:{command}").into());
        link.get_mut("zenoh")
            .and_then(|v| v.as_table_mut())
            .ok_or_else(|| anyhow!("the gateway has no [process.config.command.zenoh]"))?
            .insert("set".into(), listen(command));
    }
    Ok(Isolation {
        bus,
        gateway: Some(GatewayEndpoints {
            vehicle,
            public: format!("tcp/127.0.0.1:{public}"),
            command: format!("tcp/127.0.0.1:{command}"),
        }),
    })
}

/// Whether process `pid` still exists (a zombie counts as gone: it has exited).
pub fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            !s.split(')')
                .nth(1)
                .is_some_and(|r| r.trim_start().starts_with('Z'))
        })
        .unwrap_or(false)
}

/// Sends `signal` to `pid`.
pub fn signal(pid: u32, signal: Signal) {
    if let Ok(pid) = i32::try_from(pid) {
        let _ = kill(Pid::from_raw(pid), signal);
    }
}

/// A running `emtrack run --events`.
pub struct Run {
    launcher: Option<Child>,
    events: mpsc::Receiver<Event>,
    /// Every event so far, in order.
    pub seen: Vec<Event>,
    summary: Option<serde_json::Value>,
    /// The run's bus (its iceoryx2 prefix and namespace).
    pub bus: BusConfig,
    dir: PathBuf,
}

impl Run {
    /// Writes `config` to `dir/run.toml` and starts `emtrack run` on it for `duration_s` (none:
    /// until stopped). The launcher's stderr (its processes' logs, the human lines) goes to
    /// `stderr`.
    pub fn start(
        emtrack: &Path,
        config: &toml::Table,
        bus: &BusConfig,
        duration_s: Option<f64>,
        dir: &Path,
        stderr: Stdio,
    ) -> Result<Self> {
        Self::start_with_args(emtrack, config, bus, duration_s, dir, stderr, &[])
    }

    /// [`Run::start`] with more arguments of `emtrack run` (e.g. `--record FILE`).
    pub fn start_with_args(
        emtrack: &Path,
        config: &toml::Table,
        bus: &BusConfig,
        duration_s: Option<f64>,
        dir: &Path,
        stderr: Stdio,
        args: &[std::ffi::OsString],
    ) -> Result<Self> {
        Self::start_wrapped(&[], emtrack, config, bus, duration_s, dir, stderr, args)
    }

    /// [`Run::start_with_args`] with the launcher started through `wrapper` (a command that
    /// execs the rest of its command line, such as `prlimit --rtprio=0 --`), so that it runs
    /// with the limits or capabilities the wrapper sets.
    #[allow(clippy::too_many_arguments)]
    pub fn start_wrapped(
        wrapper: &[std::ffi::OsString],
        emtrack: &Path,
        config: &toml::Table,
        bus: &BusConfig,
        duration_s: Option<f64>,
        dir: &Path,
        stderr: Stdio,
        args: &[std::ffi::OsString],
    ) -> Result<Self> {
        let config_path = dir.join("run.toml");
        std::fs::write(&config_path, toml::to_string(config)?)
            .with_context(|| format!("writing {}", config_path.display()))?;
        let mut command = match wrapper.split_first() {
            Some((program, rest)) => {
                let mut c = Command::new(program);
                c.args(rest).arg(emtrack);
                c
            }
            None => Command::new(emtrack),
        };
        command
            .arg("run")
            .arg(&config_path)
            .arg("--events")
            .args(args);
        match duration_s {
            Some(d) => command.arg("--duration").arg(d.to_string()),
            None => command.arg("--forever"),
        };
        let mut launcher = command
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .with_context(|| format!("starting {}", emtrack.display()))?;
        let stdout = launcher.stdout.take().context("piped stdout")?;
        let (tx, events) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                match serde_json::from_str::<Event>(&line) {
                    Ok(e) => {
                        if tx.send(e).is_err() {
                            break;
                        }
                    }
                    Err(e) => {
                        eprintln!("emtrack run printed a line that is no event ({e}): {line}")
                    }
                }
            }
        });
        Ok(Self {
            launcher: Some(launcher),
            events,
            seen: Vec::new(),
            summary: None,
            bus: bus.clone(),
            dir: dir.to_owned(),
        })
    }

    /// The directory the run config was written to.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn record(&mut self, e: Event) {
        if let Event::Summary { summary } = &e {
            self.summary = Some(summary.clone());
        }
        self.seen.push(e);
    }

    /// Waits (at most `timeout`) for an event `matching`; returns it.
    pub fn wait(&mut self, timeout: Duration, matching: impl Fn(&Event) -> bool) -> Option<Event> {
        let end = Instant::now() + timeout;
        loop {
            let left = end.checked_duration_since(Instant::now())?;
            let e = self.events.recv_timeout(left).ok()?;
            let hit = matching(&e);
            self.record(e.clone());
            if hit {
                return Some(e);
            }
        }
    }

    /// Waits for every process to be ready; false after `timeout` or if the run ended first.
    pub fn wait_ready(&mut self, timeout: Duration) -> bool {
        self.wait(timeout, |e| matches!(e, Event::AllReady { .. }))
            .is_some()
    }

    /// Waits for `n` progress events (one per second of the run); false if one does not come
    /// within 5 s.
    pub fn wait_seconds(&mut self, n: usize) -> bool {
        (0..n).all(|_| self.progress(Duration::from_secs(5)).is_some())
    }

    /// The next progress event's `(t_s, frames, estimates)`.
    pub fn progress(&mut self, timeout: Duration) -> Option<(f64, u64, u64)> {
        match self.wait(timeout, |e| matches!(e, Event::Progress { .. }))? {
            Event::Progress {
                t_s,
                frames,
                estimates,
                ..
            } => Some((t_s, frames, estimates)),
            _ => None,
        }
    }

    /// Waits for process `name` to exit; returns the event.
    pub fn wait_exit(&mut self, name: &str, timeout: Duration) -> Option<Event> {
        self.wait(
            timeout,
            |e| matches!(e, Event::Exited { process, .. } if process == name),
        )
    }

    /// Waits for process `name` to be started again (an incarnation after the first).
    pub fn wait_restart(&mut self, name: &str, timeout: Duration) -> Option<u32> {
        match self.wait(timeout, |e| {
            matches!(e, Event::Started { process, incarnation, .. } if process == name && *incarnation > 0)
        })? {
            Event::Started { pid, .. } => Some(pid),
            _ => None,
        }
    }

    /// The launcher's pid.
    pub fn launcher_pid(&self) -> u32 {
        self.launcher.as_ref().map_or(0, Child::id)
    }

    /// The latest pid of process `name`.
    pub fn pid(&self, name: &str) -> Option<u32> {
        self.started()
            .rev()
            .find(|(n, _)| *n == name)
            .map(|(_, p)| p)
    }

    /// Every process start so far: `(name, pid)`.
    pub fn started(&self) -> impl DoubleEndedIterator<Item = (&str, u32)> {
        self.seen.iter().filter_map(|e| match e {
            Event::Started { process, pid, .. } => Some((process.as_str(), *pid)),
            _ => None,
        })
    }

    /// What the launcher said so far, one human line per event (for failure messages).
    pub fn output(&self) -> String {
        self.seen
            .iter()
            .filter_map(Event::human)
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// Asks the launcher to stop its processes in order (SIGINT).
    pub fn interrupt(&self) {
        signal(self.launcher_pid(), Signal::SIGINT);
    }

    /// Waits (at most `timeout`) for the launcher to exit; returns its status and the summary.
    pub fn finish(&mut self, timeout: Duration) -> Result<(ExitStatus, serde_json::Value)> {
        let end = Instant::now() + timeout;
        let mut launcher = self.launcher.take().context("finished already")?;
        // The summary is its last event; after it the launcher only removes files and exits.
        while self.summary.is_none() {
            let Some(left) = end.checked_duration_since(Instant::now()) else {
                let _ = launcher.kill();
                let _ = launcher.wait();
                bail!(
                    "emtrack run gave no summary within {timeout:?}:\n{}",
                    self.output()
                );
            };
            match self.events.recv_timeout(left) {
                Ok(e) => self.record(e),
                // The event stream closed: the launcher exited without a summary.
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
                Err(mpsc::RecvTimeoutError::Timeout) => {}
            }
        }
        let status = launcher.wait().context("waiting for emtrack run")?;
        let summary = self
            .summary
            .clone()
            .ok_or_else(|| anyhow!("emtrack run ({status}) gave no summary:\n{}", self.output()))?;
        Ok((status, summary))
    }

    /// Files of this run's prefix left in `/dev/shm` and `/tmp/iceoryx2`.
    pub fn leftovers(&self) -> Vec<PathBuf> {
        fn walk(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
            let Ok(entries) = std::fs::read_dir(dir) else {
                return;
            };
            for e in entries.flatten() {
                let path = e.path();
                if path.is_dir() {
                    walk(&path, prefix, out);
                } else if e.file_name().to_string_lossy().starts_with(prefix) {
                    out.push(path);
                }
            }
        }
        let mut out = Vec::new();
        walk(Path::new("/dev/shm"), &self.bus.iceoryx2_prefix, &mut out);
        walk(
            Path::new("/tmp/iceoryx2"),
            &self.bus.iceoryx2_prefix,
            &mut out,
        );
        out
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        if let Some(mut launcher) = self.launcher.take() {
            // Ask the launcher to stop its children in order, then make sure of it.
            signal(launcher.id(), Signal::SIGTERM);
            let end = Instant::now() + Duration::from_secs(15);
            while Instant::now() < end && launcher.try_wait().ok().flatten().is_none() {
                // Its event stream ends when it exits: wait on that, not on a sleep.
                if let Err(mpsc::RecvTimeoutError::Disconnected) =
                    self.events.recv_timeout(Duration::from_millis(100))
                {
                    break;
                }
            }
            let _ = launcher.kill();
            let _ = launcher.wait();
        }
        let pids: Vec<u32> = self.started().map(|(_, p)| p).collect();
        for pid in pids {
            if alive(pid) {
                signal(pid, Signal::SIGKILL);
            }
        }
    }
}
