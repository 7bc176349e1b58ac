//! `emtrack run <config.toml>`: the launcher and supervisor of the vehicle pipeline.
//!
//! It starts the processes the config lists, in order, each only after the previous one
//! reported ready on its status service (consumers first, so no frame is published before its
//! detector listens); hands each its config section (plus the `[bus]` table) as a file and the
//! run's iceoryx2 prefix; reaps crashed children and restarts them with exponential backoff;
//! stops everything in reverse order on SIGINT/SIGTERM or after `--duration` (SIGTERM, then
//! SIGKILL after `stop_timeout_s`); and removes the run's iceoryx2 files when all have exited.
//!
//! It also observes the run (measurements, estimates and, in simulation, the truth) to print a
//! progress line per second and the summary: every frame accounted for, the estimates' error.
//! The truth is used for scoring only.

mod children;
mod config;
mod score;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use clap::Args;
use emtrack_bus::event_loop::{self, Exit, Flow, Input, Wake};
use emtrack_bus::{
    BusConfig, Names, Qos, Receiver, Sampler, create_node, monotonic_ns, remove_run_files,
};
use emtrack_msgs::{Estimate, Measurement, Status, Truth, process_state};
use nix::sys::signal::Signal;
use serde::Serialize;

pub(crate) use children::cpu_seconds;
use children::{ProcessReport, Supervised, describe};
use config::RunConfig;
use score::{Scoreboard, status_name};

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
    /// Write the summary JSON to this file.
    #[arg(long)]
    summary: Option<PathBuf>,
    /// iceoryx2 prefix of the run (overrides `run.iceoryx2_prefix`).
    #[arg(long)]
    iceoryx2_prefix: Option<String>,
    /// Service-name namespace (overrides `run.namespace`).
    #[arg(long)]
    namespace: Option<String>,
}

/// The summary `emtrack run` prints and writes.
#[derive(Debug, Serialize)]
pub struct Summary {
    processes: Vec<ProcessReport>,
    frames: u64,
    frames_dropped: u64,
    measurements: u64,
    estimates: u64,
    estimates_after_last_restart: u64,
    final_position_error_m: Option<f64>,
    rmse_last_half_m: Option<f64>,
    duration_s: f64,
    detections: u64,
    strength_valid: u64,
    rejected_frames: u64,
    duplicate_measurements: u64,
    estimates_with_state: u64,
    final_status: Option<&'static str>,
    cpu_percent_total: f64,
    shm_bytes: u64,
    iceoryx2_prefix: String,
    iceoryx2_files_removed: usize,
    /// Final counters of every process (summed over restarts).
    counters: BTreeMap<String, BTreeMap<String, u64>>,
}

enum Phase {
    Starting {
        index: usize,
        deadline: Instant,
    },
    Running,
    Stopping {
        index: usize,
        kill_at: Option<Instant>,
    },
    Done,
}

/// What the launcher reads. Only the statuses wake it; the data streams are sampled on the
/// 100 ms tick (their 64-deep buffers hold 1.28 s at 50 Hz), so observing the run costs ten
/// wake-ups a second instead of a hundred and fifty.
struct Ports {
    statuses: Vec<Receiver<Status>>,
    measurements: Sampler<Measurement>,
    estimates: Sampler<Estimate>,
    truth: Sampler<Truth>,
}

struct Launcher {
    config: RunConfig,
    duration: Option<Duration>,
    children: Vec<Supervised>,
    phase: Phase,
    board: Scoreboard,
    latest: Vec<Option<Status>>,
    /// Counters of exited incarnations, summed.
    past: Vec<BTreeMap<String, u64>>,
    running_since: Option<Instant>,
    started: Instant,
    last_progress: Instant,
    epoch_ns: u64,
    failure: Option<anyhow::Error>,
    shm_bytes: u64,
    prefix: String,
    /// `frames` of the camera incarnation retired last (the final one, once all have exited).
    camera_frames_last_incarnation: u64,
}

fn shm_usage(prefix: &str) -> u64 {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
                .filter_map(|e| e.metadata().ok())
                .map(|m| m.len())
                .sum()
        })
        .unwrap_or(0)
}

impl Launcher {
    fn drain(&mut self, ports: &Ports) {
        for (i, receiver) in ports.statuses.iter().enumerate() {
            let _ = receiver.drain(|s| {
                let child = &mut self.children[i];
                if s.state == process_state::READY && Some(s.pid) == child.pid && !child.ready {
                    child.ready = true;
                    tracing::info!(process = %child.spec.name, pid = s.pid, "ready");
                }
                if Some(s.pid) == child.pid {
                    child.heard();
                    self.latest[i] = Some(*s);
                }
            });
        }
        let board = &mut self.board;
        let children = &mut self.children;
        let _ = ports.truth.drain(|t| board.truth(t));
        let _ = ports.measurements.drain(|m| board.measurement(m));
        let _ = ports.estimates.drain(|e| {
            board.estimate(e);
            // Tracking resumed after a restart: the first estimate answering a measurement
            // published after the restarted process was started.
            if e.measurement_seq == u64::MAX {
                return;
            }
            for c in children.iter_mut() {
                if let Some(since) = c.awaiting_resume_since_ns
                    && e.publish_ns >= since
                {
                    let s = (e.publish_ns - since) as f64 / 1e9;
                    c.resume_s = Some(c.resume_s.map_or(s, |r| r.max(s)));
                    c.awaiting_resume_since_ns = None;
                    println!(
                        "{}: estimates resumed {:.0} ms after the restart",
                        c.spec.name,
                        s * 1e3
                    );
                }
            }
        });
    }

    /// Folds the last status of an exited incarnation into the totals.
    fn retire(&mut self, i: usize) {
        if let Some(s) = self.latest[i].take() {
            if self.children[i].spec.name == self.config.run.camera {
                self.camera_frames_last_incarnation = s.counter("frames").unwrap_or(0);
            }
            for c in s.counters.iter().take(s.counter_count as usize) {
                *self.past[i]
                    .entry(emtrack_msgs::str_of(&c.name))
                    .or_default() += c.value;
            }
        }
    }

    fn counter(&self, name: &str, counter: &str) -> u64 {
        let Some(i) = self.children.iter().position(|c| c.spec.name == name) else {
            return 0;
        };
        self.past[i].get(counter).copied().unwrap_or(0)
            + self.latest[i].and_then(|s| s.counter(counter)).unwrap_or(0)
    }

    fn spawn(&mut self, i: usize) -> Result<()> {
        let pid = self.children[i].spawn(&self.config.dir, &self.config.path, self.epoch_ns)?;
        println!("started {} pid={pid}", self.children[i].spec.name);
        Ok(())
    }

    fn begin_stop(&mut self) {
        if matches!(self.phase, Phase::Stopping { .. } | Phase::Done) {
            return;
        }
        self.shm_bytes = shm_usage(&self.prefix);
        for c in &mut self.children {
            c.sample_cpu();
        }
        self.phase = Phase::Stopping {
            index: self.children.len(),
            kill_at: None,
        };
    }

    fn progress(&mut self) {
        let t = self
            .running_since
            .map_or(0.0, |s| s.elapsed().as_secs_f64());
        let frames = self.counter(&self.config.run.camera, "frames");
        let rate = self
            .board
            .take_window()
            .map_or("  - ".to_owned(), |r| format!("{:3.0} %", 100.0 * r));
        let error = self
            .board
            .final_error()
            .map_or("-".to_owned(), |e| format!("{e:.3} m"));
        let status = self.board.last_status.map_or("-", status_name);
        println!(
            "t={t:5.1} s  frames {frames:6}  detected {rate}  estimates {:6}  error {error:>9}  {status}  observability {:.1}",
            self.board.estimates, self.board.last_observability
        );
    }

    /// Advances the supervision state machine; returns `Stop` when everything has exited.
    fn step(&mut self) -> Flow {
        let now = Instant::now();
        let run = self.config.run.clone();
        // Reap whatever exited.
        for i in 0..self.children.len() {
            let Some(status) = self.children[i].reap() else {
                continue;
            };
            self.retire(i);
            let name = self.children[i].spec.name.clone();
            match self.phase {
                Phase::Stopping { .. } | Phase::Done => {
                    tracing::info!(process = %name, "exited ({})", describe(&status));
                }
                Phase::Starting { .. } => {
                    self.failure = Some(anyhow!(
                        "{name} exited while starting ({})",
                        describe(&status)
                    ));
                    self.begin_stop();
                }
                Phase::Running if self.children[i].spec.restart => {
                    let uptime = self.children[i].uptime();
                    let delay = self.children[i].schedule_restart(
                        uptime,
                        Duration::from_secs_f64(run.restart_reset_s),
                        Duration::from_millis(run.restart_backoff_ms),
                        Duration::from_millis(run.restart_backoff_max_ms),
                    );
                    println!(
                        "{name} exited ({}), restarting in {} ms",
                        describe(&status),
                        delay.as_millis()
                    );
                }
                Phase::Running => println!("{name} exited ({}), not restarted", describe(&status)),
            }
        }
        match self.phase {
            Phase::Starting { index, deadline } => {
                if self.children[index].ready {
                    if index + 1 == self.children.len() {
                        self.phase = Phase::Running;
                        self.running_since = Some(now);
                        println!("all {} processes ready", self.children.len());
                    } else if let Err(e) = self.spawn(index + 1) {
                        self.failure = Some(e);
                        self.begin_stop();
                    } else {
                        self.phase = Phase::Starting {
                            index: index + 1,
                            deadline: now + Duration::from_secs_f64(run.ready_timeout_s),
                        };
                    }
                } else if now > deadline {
                    self.failure = Some(anyhow!(
                        "{} did not report ready within {} s",
                        self.children[index].spec.name,
                        run.ready_timeout_s
                    ));
                    self.begin_stop();
                }
            }
            Phase::Running => {
                let hang_timeout = Duration::from_secs_f64(run.hang_timeout_s);
                for child in &mut self.children {
                    if let Some(silent) = child.kill_if_hung(hang_timeout) {
                        println!(
                            "{} hung: no status for {:.1} s (hang_timeout_s {}), killing it",
                            child.spec.name,
                            silent.as_secs_f64(),
                            run.hang_timeout_s
                        );
                    }
                }
                for i in 0..self.children.len() {
                    if !self.children[i].running() && self.children[i].restart_due() {
                        self.children[i].restarts += 1;
                        self.board.mark();
                        if let Err(e) = self.spawn(i) {
                            tracing::error!("{e:#}");
                        }
                    }
                }
                if run.progress && now.duration_since(self.last_progress) >= Duration::from_secs(1)
                {
                    self.last_progress = now;
                    self.progress();
                }
                if self
                    .duration
                    .zip(self.running_since)
                    .is_some_and(|(d, s)| now.duration_since(s) >= d)
                {
                    self.begin_stop();
                }
            }
            _ => {}
        }
        if let Phase::Stopping { index, kill_at } = self.phase {
            // Stop in reverse start order: the frame source first, its consumers draining after.
            match index.checked_sub(1) {
                None => {
                    self.phase = Phase::Done;
                    return Flow::Stop;
                }
                Some(i) if !self.children[i].running() => {
                    self.phase = Phase::Stopping {
                        index: i,
                        kill_at: None,
                    };
                    return self.step();
                }
                Some(i) => match kill_at {
                    None => {
                        self.children[i].signal(Signal::SIGTERM);
                        self.phase = Phase::Stopping {
                            index,
                            kill_at: Some(now + Duration::from_secs_f64(run.stop_timeout_s)),
                        };
                    }
                    Some(t) if now >= t => {
                        tracing::warn!(process = %self.children[i].spec.name, "no exit after SIGTERM: killing");
                        self.children[i].signal(Signal::SIGKILL);
                    }
                    Some(_) => {}
                },
            }
        }
        Flow::Continue
    }
}

/// Runs `emtrack run`.
pub fn run(args: &RunArgs) -> Result<()> {
    let mut config = RunConfig::load(&args.config)?;
    if let Some(p) = &args.iceoryx2_prefix {
        config.run.iceoryx2_prefix = p.clone();
    }
    if let Some(n) = &args.namespace {
        config.run.namespace = n.clone();
    }
    let duration = if args.forever {
        None
    } else {
        args.duration.or(config.run.duration_s)
    };
    if let Some(d) = duration
        && !(d.is_finite() && d > 0.0)
    {
        anyhow::bail!("--duration must be > 0, got {d}");
    }
    let prefix = if config.run.iceoryx2_prefix == "auto" {
        format!("emtrack_{}_", std::process::id())
    } else {
        config.run.iceoryx2_prefix.clone()
    };
    let bus = BusConfig {
        iceoryx2_prefix: prefix.clone(),
        namespace: config.run.namespace.clone(),
    };
    bus.iceoryx2_config()?;
    let run_dir = std::env::temp_dir().join(format!("emtrack-run-{}", std::process::id()));
    std::fs::create_dir_all(&run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    let result = write_process_configs(&config, &bus, &run_dir)
        .and_then(|files| supervise(config, &bus, files, duration.map(Duration::from_secs_f64)));
    // Whatever happened, every child has exited (Supervised kills and reaps on drop): the run's
    // iceoryx2 files can go.
    let removed = remove_run_files(&bus).unwrap_or(0);
    let _ = std::fs::remove_dir_all(&run_dir);
    let (mut summary, failure) = result?;
    summary.iceoryx2_files_removed = removed;
    let text = serde_json::to_string_pretty(&summary)?;
    println!("{text}");
    if let Some(path) = &args.summary {
        std::fs::write(path, &text).with_context(|| format!("writing {}", path.display()))?;
    }
    failure.map_or(Ok(()), Err)
}

fn write_process_configs(config: &RunConfig, bus: &BusConfig, dir: &Path) -> Result<Vec<PathBuf>> {
    let bus_table = toml::Table::try_from(bus)?;
    config
        .processes
        .iter()
        .map(|p| {
            let mut table = p.config.clone();
            table.insert("bus".into(), toml::Value::Table(bus_table.clone()));
            let path = dir.join(format!("{}.toml", p.name));
            std::fs::write(&path, toml::to_string(&table)?)
                .with_context(|| format!("writing {}", path.display()))?;
            Ok(path)
        })
        .collect()
}

fn supervise(
    config: RunConfig,
    bus: &BusConfig,
    files: Vec<PathBuf>,
    duration: Option<Duration>,
) -> Result<(Summary, Option<anyhow::Error>)> {
    let names = Names::new(&bus.namespace);
    let node = create_node(bus, "launcher")?;
    let ports = Ports {
        statuses: config
            .processes
            .iter()
            .map(|p| Receiver::open(&node, &names.status(&p.name)?, Qos::LATEST))
            .collect::<emtrack_bus::Result<_>>()?,
        measurements: Sampler::open(&node, &names.measurement(&config.run.sensor)?, Qos::STREAM)?,
        estimates: Sampler::open(&node, &names.estimate(&config.run.target)?, Qos::STREAM)?,
        truth: Sampler::open(&node, &names.truth(&config.run.sensor)?, Qos::STREAM)?,
    };
    let initial_backoff = Duration::from_millis(config.run.restart_backoff_ms);
    let children: Vec<Supervised> = config
        .processes
        .iter()
        .zip(files)
        .map(|(p, f)| Supervised::new(p.clone(), &config, f, initial_backoff))
        .collect();
    let n = children.len();
    let now = Instant::now();
    let mut launcher = Launcher {
        duration,
        phase: Phase::Starting {
            index: 0,
            deadline: now + Duration::from_secs_f64(config.run.ready_timeout_s),
        },
        config,
        children,
        board: Scoreboard::default(),
        latest: vec![None; n],
        past: vec![BTreeMap::new(); n],
        running_since: None,
        started: now,
        last_progress: now,
        epoch_ns: monotonic_ns(),
        failure: None,
        shm_bytes: 0,
        prefix: bus.iceoryx2_prefix.clone(),
        camera_frames_last_incarnation: 0,
    };
    launcher.spawn(0)?;
    let inputs: Vec<Input<'_>> = ports
        .statuses
        .iter()
        .map(|s| Input {
            listener: s.listener(),
            deadline: None,
        })
        .collect();
    // Every wake (a status or the 100 ms supervision tick) drains all inputs, then advances the
    // state machine.
    let tick = [Duration::from_millis(100)];
    let exit = event_loop::run(&inputs, &tick, |_: Wake| {
        launcher.drain(&ports);
        launcher.step()
    })?;
    if exit == Exit::Signal && !matches!(launcher.phase, Phase::Done) {
        // Stop in order; signals no longer end the loop (every stop is bounded by
        // stop_timeout_s and then SIGKILL, so this ends).
        println!("stopping on signal");
        launcher.begin_stop();
        event_loop::run_ignoring_signals(&inputs, &tick, |_: Wake| {
            launcher.drain(&ports);
            launcher.step()
        })?;
    }
    launcher.drain(&ports);
    if matches!(launcher.shm_bytes, 0) {
        launcher.shm_bytes = shm_usage(&launcher.prefix);
    }
    let summary = summarize(&mut launcher);
    drop(ports);
    drop(node);
    // A failed run still gets its summary: it says which process did what.
    Ok((summary, launcher.failure.take()))
}

fn summarize(l: &mut Launcher) -> Summary {
    for i in 0..l.children.len() {
        l.retire(i);
    }
    // A killed camera's last status is up to a second old, so its frames are taken from what
    // was measured of it; the last incarnation's count is its exact final one.
    let current = l.camera_frames_last_incarnation;
    let frames = l.board.earlier_frames + current;
    let mut counters = BTreeMap::new();
    for (i, c) in l.children.iter().enumerate() {
        counters.insert(c.spec.name.clone(), l.past[i].clone());
    }
    let processes: Vec<ProcessReport> = l.children.iter().map(|c| c.report()).collect();
    let elapsed = l.running_since.map_or(0.0, |s| s.elapsed().as_secs_f64());
    let launcher_cpu = cpu_seconds(std::process::id()).unwrap_or(0.0);
    let total_wall = l.started.elapsed().as_secs_f64().max(1e-9);
    Summary {
        cpu_percent_total: processes.iter().map(|p| p.cpu_percent).sum::<f64>()
            + 100.0 * launcher_cpu / total_wall,
        processes,
        frames,
        frames_dropped: l.board.frames_dropped(current),
        measurements: l.board.measurements,
        estimates: l.board.estimates,
        estimates_after_last_restart: l.board.estimates_since_mark,
        final_position_error_m: l.board.final_error(),
        rmse_last_half_m: l.board.rmse_last_half(),
        duration_s: elapsed,
        detections: l.board.detections,
        strength_valid: l.board.strength_valid,
        rejected_frames: l.board.rejected_frames,
        duplicate_measurements: l.board.duplicate_measurements,
        estimates_with_state: l.board.estimates_with_state,
        final_status: l.board.last_status.map(status_name),
        shm_bytes: l.shm_bytes,
        iceoryx2_prefix: l.prefix.clone(),
        iceoryx2_files_removed: 0,
        counters,
    }
}
