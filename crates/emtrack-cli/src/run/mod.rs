//! `emtrack run <config.toml>`: the launcher of the vehicle pipeline.
//!
//! Before anything starts it checks every process's table (`check`: errors point at the line
//! of the user's file). Then the supervision (`emtrack_supervisor::Supervisor`) starts the
//! processes in order, each once the one before reported ready, restarts crashed ones with
//! backoff, kills hung ones and stops them all in reverse order; this module runs its event
//! loop, hands each process its config table (plus the `[bus]` table) as a file, and removes
//! the run's iceoryx2 files at the end.
//!
//! Beside the supervision, two observers: the scoring (`score`: estimates against the truth,
//! progress, resumption after restarts, what its own samplers missed) and the accounting
//! (`accounting`: every frame reconciled from the processes' own counts). The summary says
//! whether the run was `healthy`, and `emtrack run` exits non-zero when it was not.

mod accounting;
mod check;
mod pursuit;
mod score;

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use emtrack_bus::event_loop::{EventLoop, Exit, Flow, Wake};
use emtrack_bus::{
    BusConfig, Names, Qos, Receiver, Sampler, create_node, monotonic_ns, remove_run_files,
};
use emtrack_msgs::{Estimate, Measurement, Status, Truth};
use emtrack_supervisor::{
    Event, ProcessReport, ProcessSpec, RunConfig, Supervisor, cpu_seconds, scheduling,
};
use serde::Serialize;

use accounting::{Accounting, Kill, Peers, Role};
use pursuit::{PursuitLog, PursuitSummary};
use score::{ObserverLosses, Scoreboard, status_name};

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
}

/// The summary `emtrack run` prints and writes.
#[derive(Debug, Serialize)]
pub struct Summary {
    /// Whether the run was healthy: every process became ready, none hung or restarted more
    /// than `run.max_restarts`, and every frame was accounted for.
    healthy: bool,
    /// Why not, if not.
    unhealthy: Vec<String>,
    processes: Vec<ProcessSummary>,
    /// The frame accounting, from the processes' own counts.
    accounting: Accounting,
    /// Frames the camera sent (`accounting.sent`).
    frames: u64,
    /// Measurements the detector published (`accounting.measured`).
    measurements: u64,
    /// Estimates the estimator published (its own count).
    estimates: u64,
    /// Detections among the measurements (the detector's count).
    detections: u64,
    /// Frames the detector refused, each still answered (its count).
    rejected_frames: u64,
    /// What the launcher's own samplers missed: an observer's losses, not the pipeline's.
    observer: ObserverLosses,
    /// Estimates the launcher observed since the last restart of any process.
    estimates_after_last_restart: u64,
    final_position_error_m: Option<f64>,
    rmse_last_half_m: Option<f64>,
    /// Seconds from every process ready to the stop.
    duration_s: f64,
    /// Measurements the launcher observed with a valid strength.
    strength_valid: u64,
    /// Estimates the launcher observed with a state.
    estimates_with_state: u64,
    final_status: Option<&'static str>,
    cpu_percent_total: f64,
    shm_bytes: u64,
    iceoryx2_prefix: String,
    iceoryx2_files_removed: usize,
    /// Final counters of every process (summed over restarts).
    counters: BTreeMap<String, BTreeMap<String, u64>>,
    /// How the pursuit went, in a run with a vehicle process and a planner.
    #[serde(skip_serializing_if = "Option::is_none")]
    pursuit: Option<PursuitSummary>,
    /// Whether every process runs with the scheduling it asked for (each process's
    /// `scheduling` has the details).
    scheduling: SchedulingSummary,
}

/// The run's scheduling, in the summary.
#[derive(Debug, Serialize)]
struct SchedulingSummary {
    /// Processes that did not get what they asked for (a refusal, or the kernel's view of
    /// them at their ready falls short), with how.
    without_policy: BTreeMap<String, Vec<String>>,
    /// `run.require_scheduling`.
    required: bool,
    /// The kernel's RT throttling, µs of real-time run time per period (−1: off).
    rt_runtime_us: Option<i64>,
    /// Its period, µs.
    rt_period_us: Option<i64>,
}

/// A process in the summary: the supervisor's report and the scoring's resumption figure.
#[derive(Debug, Serialize)]
struct ProcessSummary {
    #[serde(flatten)]
    report: ProcessReport,
    /// Longest time from a restart of this process to the first estimate answering a new
    /// measurement, s (`null` if never restarted, or estimates never resumed).
    resume_s: Option<f64>,
}

/// What the launcher samples without being woken (the 100 ms tick drains them; their
/// 512-deep buffers hold 10 s at 50 Hz and 100 ms up to 5 kHz).
struct Samplers {
    measurements: Sampler<Measurement>,
    estimates: Sampler<Estimate>,
    truth: Sampler<Truth>,
}

/// Where the events go: human lines, or JSON lines on stdout.
struct Output {
    json: bool,
}

impl Output {
    fn emit(&self, e: &Event) {
        let mut out = std::io::stdout().lock();
        let written = if self.json {
            serde_json::to_string(e)
                .map_err(std::io::Error::other)
                .and_then(|line| writeln!(out, "{line}"))
        } else {
            match e.human() {
                Some(line) => writeln!(out, "{line}"),
                None => Ok(()),
            }
        };
        // A closed stdout (the reader went away) must not stop the supervision.
        let _ = written.and_then(|()| out.flush());
    }
}

/// The observers of the run: scoring and the kills the accounting needs.
struct Observer {
    board: Scoreboard,
    kills: Vec<Kill>,
    out: Output,
    last_progress: Instant,
    progress: bool,
    /// `/dev/shm` bytes of the run's prefix when the stop began (every process still up).
    shm_bytes: u64,
    prefix: String,
    /// The pursuit's truth, in a run with a vehicle process and a planner.
    pursuit: Option<PursuitLog>,
}

impl Observer {
    fn drain(&mut self, s: &Samplers, sup: &mut Supervisor) {
        let board = &mut self.board;
        let pursuit = &mut self.pursuit;
        let mut resumed = Vec::new();
        let losses = [
            s.truth
                .drain(|t| {
                    board.truth(t);
                    if let Some(p) = pursuit.as_mut() {
                        p.truth(t);
                    }
                })
                .err(),
            s.measurements.drain(|m| board.measurement(m)).err(),
            s.estimates
                .drain(|e| resumed.extend(board.estimate(e)))
                .err(),
        ];
        for e in losses.into_iter().flatten() {
            tracing::warn!("the launcher's sampler failed: {e}");
        }
        for (process, after_s) in resumed {
            self.out.emit(&Event::Resumed {
                t_s: sup.t_s(),
                process,
                after_s,
            });
        }
    }

    /// Takes the supervisor's events: prints them, and acts on restarts and kills.
    fn events(&mut self, sup: &mut Supervisor) {
        for e in sup.take_events() {
            match &e {
                Event::Started {
                    process,
                    incarnation,
                    ..
                } if *incarnation > 0 => self.board.restarted(process, monotonic_ns()),
                Event::Exited {
                    process,
                    expected: false,
                    t_s,
                    signal,
                    counters,
                    ..
                } => {
                    let run = &sup.config().run;
                    let role = if *process == run.camera {
                        Some(Role::Camera)
                    } else if *process == run.detector {
                        Some(Role::Detector)
                    } else if *process == run.estimator {
                        Some(Role::Estimator)
                    } else {
                        None
                    };
                    if let Some(role) = role {
                        self.kills.push(Kill {
                            role,
                            process: process.clone(),
                            t_s: *t_s,
                            signal: *signal,
                            victim: counters.clone(),
                            // Read right after the dead process's ports were removed.
                            at_kill: peers(sup),
                            at_replacement: None,
                        });
                    }
                }
                Event::Ready { process, .. } => {
                    let peers = peers(sup);
                    for k in self.kills.iter_mut() {
                        if k.process == *process && k.at_replacement.is_none() {
                            k.at_replacement = Some(peers.clone());
                        }
                    }
                }
                Event::Stopping { .. } => {
                    self.shm_bytes = shm_usage(&self.prefix);
                    // A killed process whose replacement never became ready: its producer's
                    // sends up to the stop count for the kill.
                    let peers = peers(sup);
                    for k in self.kills.iter_mut() {
                        if k.at_replacement.is_none() {
                            k.at_replacement = Some(peers.clone());
                        }
                    }
                }
                _ => {}
            }
            self.out.emit(&e);
        }
    }

    fn maybe_progress(&mut self, sup: &Supervisor) {
        let Some(running) = sup.running_for() else {
            return;
        };
        if !self.progress || self.last_progress.elapsed() < Duration::from_secs(1) {
            return;
        }
        self.last_progress = Instant::now();
        let frames = sup
            .counters(&sup.config().run.camera)
            .map_or(0, |c| c.get("frames"));
        let e = Event::Progress {
            t_s: running.as_secs_f64(),
            frames,
            detected: self.board.take_window(),
            estimates: self.board.estimates,
            error_m: self.board.final_error(),
            status: self.board.last_status.map(|s| status_name(s).to_owned()),
            observability: self.board.last_observability,
        };
        self.out.emit(&e);
    }
}

/// The frame path's boards now.
fn peers(sup: &Supervisor) -> Peers {
    let run = &sup.config().run;
    Peers {
        camera: sup.board(&run.camera),
        detector: sup.board(&run.detector),
        estimator: sup.board(&run.estimator),
    }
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
    };
    let summary = execute(config, &launch)?;
    finish(
        serde_json::to_value(&summary)?,
        args.summary.as_deref(),
        args.events,
    )
}

/// Checks every process's table (`check`), printing each problem against the line of `file`.
pub fn check_tables(config: &RunConfig, file: &Path) -> Result<()> {
    let problems = check::check(config);
    if !problems.is_empty() {
        for p in &problems {
            eprintln!("{}", p.render(file));
        }
        bail!(
            "{}: {} problem(s) in the process tables; nothing was started",
            file.display(),
            problems.len()
        );
    }
    Ok(())
}

/// How a checked run config is launched (what `emtrack run` and `emtrack replay` share).
pub struct Launch {
    /// Stop after this many seconds (`None`: at a signal, or when a process with `ends_run`
    /// finishes).
    pub duration: Option<f64>,
    /// Overrides `run.iceoryx2_prefix`.
    pub iceoryx2_prefix: Option<String>,
    /// Overrides `run.namespace`.
    pub namespace: Option<String>,
    /// JSON events on stdout instead of human lines.
    pub events: bool,
}

/// Runs `config` to its end under supervision and summarizes it; the run's iceoryx2 files
/// and process configs are removed whatever happened.
pub fn execute(mut config: RunConfig, launch: &Launch) -> Result<Summary> {
    if let Some(p) = &launch.iceoryx2_prefix {
        config.run.iceoryx2_prefix = p.clone();
    }
    if let Some(n) = &launch.namespace {
        config.run.namespace = n.clone();
    }
    if let Some(d) = launch.duration
        && !(d.is_finite() && d > 0.0)
    {
        bail!("--duration must be > 0, got {d}");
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
    let out = Output {
        json: launch.events,
    };
    let result = write_process_configs(&config, &bus, &run_dir).and_then(|files| {
        supervise(
            config,
            &bus,
            files,
            launch.duration.map(Duration::from_secs_f64),
            out,
        )
    });
    // Whatever happened, every child has exited (Supervised kills and reaps on drop): the run's
    // iceoryx2 files can go.
    let removed = remove_run_files(&bus).unwrap_or(0);
    let _ = std::fs::remove_dir_all(&run_dir);
    let mut summary = result?;
    summary.iceoryx2_files_removed = removed;
    Ok(summary)
}

/// Prints the summary (`value`, a [`Summary`] with whatever a command adds), writes it to
/// `path`, and fails when the run was not healthy.
pub fn finish(value: serde_json::Value, path: Option<&Path>, events: bool) -> Result<()> {
    // The pursuit's paths (hundreds of rows) go to the summary file and the JSON events, not
    // onto a terminal.
    let mut shown = value.clone();
    if !events && let Some(p) = shown.get_mut("pursuit").and_then(|p| p.as_object_mut()) {
        for key in ["emitter_path", "sensor_path"] {
            if let Some(rows) = p.get(key).and_then(|r| r.as_array()).map(Vec::len) {
                p.insert(
                    key.into(),
                    format!("{rows} rows, in the summary file").into(),
                );
            }
        }
    }
    Output { json: events }.emit(&Event::Summary { summary: shown });
    if let Some(path) = path {
        std::fs::write(path, serde_json::to_string_pretty(&value)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if value["healthy"] != true {
        let why: Vec<&str> = value["unhealthy"]
            .as_array()
            .map(|a| a.iter().filter_map(|v| v.as_str()).collect())
            .unwrap_or_default();
        bail!("the run was not healthy: {}", why.join("; "));
    }
    Ok(())
}

/// Name of the recorder process `--record` adds.
const RECORDER: &str = "recorder";

/// Adds the flight recorder `--record FILE` asks for, first in the start order (so it listens
/// before any producer starts, and is stopped last), at nice 10 like the gateway: under
/// contention the hot path gets the cores. `settings` are added to its table (`run_config`,
/// `frames`, ...). The file and its directory are checked now, before anything starts.
pub fn add_recorder(config: &mut RunConfig, file: &Path, settings: toml::Table) -> Result<()> {
    if config.processes.iter().any(|p| p.name == RECORDER) {
        bail!(
            "--record: the config already has a process `{RECORDER}`; record with that one \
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
    let vehicle = service(config, "emtrack-vehicle")
        .or_else(|| service(config, "emtrack-planner"))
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
    let recorder: emtrack_recorder::RecorderConfig = table
        .clone()
        .try_into()
        .context("--record: the recorder's table")?;
    emtrack_recorder::check(&recorder, &config.dir).context("--record")?;
    config.processes.insert(
        0,
        ProcessSpec {
            name: RECORDER.into(),
            executable: "emtrack-recorder".into(),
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
        },
    );
    Ok(())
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

/// The launcher loop's sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Key {
    /// The status of process `i`.
    Status(usize),
    /// The supervision tick: backoff and stop deadlines, the watchdog, the samplers.
    Tick,
    /// A child exited (SIGCHLD).
    Child,
}

fn supervise(
    config: RunConfig,
    bus: &BusConfig,
    files: Vec<PathBuf>,
    duration: Option<Duration>,
    out: Output,
) -> Result<Summary> {
    let names = Names::new(&bus.namespace);
    let node = create_node(bus, "launcher")?;
    let run = config.run.clone();
    let samplers = Samplers {
        measurements: Sampler::open(&node, &names.measurement(&run.sensor)?, Qos::STREAM)?,
        estimates: Sampler::open(&node, &names.estimate(&run.target)?, Qos::STREAM)?,
        truth: Sampler::open(&node, &names.truth(&run.sensor)?, Qos::STREAM)?,
    };
    let statuses: Vec<Receiver<Status>> = Supervisor::status_receivers(&config, bus, &node)?;
    let pursuit = pursuit_of(&config);
    warn_if_rt_unthrottled(&config);
    let mut sup = Supervisor::new(config, bus, files, duration)?;
    let mut events = EventLoop::new();
    // Before anything could start a thread: SIGCHLD is blocked for the signalfd.
    events.child_exits(Key::Child)?;
    for (i, s) in statuses.iter().enumerate() {
        events.input(Key::Status(i), s.listener());
    }
    events.tick(Key::Tick, Duration::from_millis(100))?;
    let started = Instant::now();
    let mut obs = Observer {
        board: Scoreboard::default(),
        kills: Vec::new(),
        out,
        last_progress: Instant::now(),
        progress: run.progress,
        shm_bytes: 0,
        prefix: bus.iceoryx2_prefix.clone(),
        pursuit,
    };
    sup.start()?;
    obs.events(&mut sup);
    let exit = events.run(|wake| on_wake(wake, &statuses, &samplers, &mut sup, &mut obs))?;
    if exit == Exit::Signal {
        // Stop in order; signals no longer end the loop (every stop is bounded by
        // stop_timeout_s and then SIGKILL, so this ends).
        sup.begin_stop("signal");
        obs.events(&mut sup);
        events
            .run_ignoring_signals(|wake| on_wake(wake, &statuses, &samplers, &mut sup, &mut obs))?;
    }
    obs.drain(&samplers, &mut sup);
    Ok(summarize(&sup, &obs, started, bus))
}

/// `--check`: what this launcher, with its capabilities and limits, would be refused of each
/// process's scheduling; an error if `run.require_scheduling` is set and something would be.
fn check_scheduling(config: &RunConfig) -> Result<()> {
    let mut refused = 0;
    for p in &config.processes {
        for r in scheduling::preflight(&p.scheduling()) {
            refused += 1;
            println!(
                "warning: {}: `{}` would be refused: {}. Fix: {}",
                p.name, r.setting, r.reason, r.fix
            );
        }
    }
    if refused == 0 {
        println!("scheduling: every process's settings are within this launcher's permissions");
    } else if config.run.require_scheduling {
        anyhow::bail!(
            "{refused} scheduling setting(s) would be refused and `run.require_scheduling` is set"
        );
    }
    Ok(())
}

/// The kernel's RT throttling is what keeps a real-time process stuck in a loop from owning a
/// core: a run with real-time processes says so when it is off (emtrack never turns it off).
fn warn_if_rt_unthrottled(config: &RunConfig) {
    if config.processes.iter().any(|p| p.sched.realtime())
        && let Some((runtime, _)) = scheduling::rt_throttling()
        && runtime < 0
    {
        tracing::warn!(
            "the kernel's RT throttling is off (kernel.sched_rt_runtime_us = -1): a real-time \
             process stuck in a loop would hold its core until the watchdog kills it; turn it \
             back on with `sysctl kernel.sched_rt_runtime_us=950000`"
        );
    }
}

/// One wake of the launcher: statuses to the supervisor, a supervision step, the observers.
fn on_wake(
    wake: Wake<Key>,
    statuses: &[Receiver<Status>],
    samplers: &Samplers,
    sup: &mut Supervisor,
    obs: &mut Observer,
) -> Flow {
    if let Wake::Input(Key::Status(i)) = wake {
        let mut heard = Vec::new();
        if let Err(e) = statuses[i].drain(|s| heard.push(*s)) {
            tracing::warn!("reading statuses: {e}");
        }
        for s in &heard {
            sup.heard(i, s);
        }
    }
    let flow = sup.step();
    obs.events(sup);
    obs.drain(samplers, sup);
    obs.maybe_progress(sup);
    flow
}

/// The process of `config` whose executable is `name` (an emtrack service), if any.
fn service<'c>(config: &'c RunConfig, name: &str) -> Option<&'c ProcessSpec> {
    config
        .processes
        .iter()
        .find(|p| Path::new(&p.executable).file_name() == Some(std::ffi::OsStr::new(name)))
}

/// A pursuit log when the run flies: it has a vehicle process and a planner (whose standoff it
/// judges the approach by).
fn pursuit_of(config: &RunConfig) -> Option<PursuitLog> {
    service(config, "emtrack-vehicle")?;
    let planner = service(config, "emtrack-planner")?;
    let standoff = planner
        .config
        .get("guidance")
        .and_then(|g| g.get("standoff_m"))
        .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
        .unwrap_or(emtrack_planner::Guidance::default().standoff_m);
    Some(PursuitLog::new(standoff))
}

fn summarize(sup: &Supervisor, obs: &Observer, started: Instant, bus: &BusConfig) -> Summary {
    let run = &sup.config().run;
    let count = |name: &str| sup.counters(name).unwrap_or_default();
    let (camera, detector, estimator) = (
        count(&run.camera),
        count(&run.detector),
        count(&run.estimator),
    );
    let accounting = accounting::reconcile(&camera, &detector, &estimator, &obs.kills);
    let mut unhealthy = Vec::new();
    if let Some(f) = sup.failure() {
        unhealthy.push(f.to_owned());
    }
    for (name, restarts, hangs) in sup.restarts() {
        if hangs > 0 {
            unhealthy.push(format!(
                "{name} hung {hangs} time(s) (no status for run.hang_timeout_s {} s)",
                run.hang_timeout_s
            ));
        }
        if restarts > run.max_restarts {
            unhealthy.push(format!(
                "{name} restarted {restarts} times (run.max_restarts {})",
                run.max_restarts
            ));
        }
    }
    if !accounting.reconciled {
        unhealthy.push(format!(
            "frames not accounted for: {}",
            accounting.why_not.join("; ")
        ));
    }
    let counters: BTreeMap<String, BTreeMap<String, u64>> = sup
        .config()
        .processes
        .iter()
        .map(|p| (p.name.clone(), count(&p.name).counters))
        .collect();
    let reports = sup.reports();
    let throttling = scheduling::rt_throttling();
    let scheduling = SchedulingSummary {
        without_policy: reports
            .iter()
            .filter_map(|r| {
                let s = &r.scheduling;
                let mut why: Vec<String> = s
                    .refused
                    .iter()
                    .map(|f| format!("`{}` refused: {}", f.setting, f.reason))
                    .collect();
                why.extend(s.shortfall.iter().cloned());
                (!why.is_empty()).then(|| (r.name.clone(), why))
            })
            .collect(),
        required: run.require_scheduling,
        rt_runtime_us: throttling.map(|t| t.0),
        rt_period_us: throttling.map(|t| t.1),
    };
    let launcher_cpu = cpu_seconds(std::process::id()).unwrap_or(0.0);
    let total_wall = started.elapsed().as_secs_f64().max(1e-9);
    let b = &obs.board;
    let pursuit = obs.pursuit.as_ref().map(|log| {
        let planner = service(sup.config(), "emtrack-planner")
            .map(|p| count(&p.name))
            .unwrap_or_default();
        log.summary(planner.get("estimates"), planner.get("commands_valid"))
    });
    Summary {
        healthy: unhealthy.is_empty(),
        unhealthy,
        cpu_percent_total: reports.iter().map(|p| p.cpu_percent).sum::<f64>()
            + 100.0 * launcher_cpu / total_wall,
        processes: reports
            .into_iter()
            .map(|report| ProcessSummary {
                resume_s: b.resume_s(&report.name),
                report,
            })
            .collect(),
        frames: accounting.sent,
        measurements: accounting.measured,
        estimates: estimator.get("estimates"),
        detections: detector.get("detections"),
        rejected_frames: detector.get("rejected"),
        accounting,
        observer: b.observer_losses(),
        estimates_after_last_restart: b.estimates_since_mark,
        final_position_error_m: b.final_error(),
        rmse_last_half_m: b.rmse_last_half(),
        duration_s: sup.running_for().map_or(0.0, |d| d.as_secs_f64()),
        strength_valid: b.strength_valid,
        estimates_with_state: b.estimates_with_state,
        final_status: b.last_status.map(status_name),
        shm_bytes: obs.shm_bytes,
        iceoryx2_prefix: bus.iceoryx2_prefix.clone(),
        iceoryx2_files_removed: 0,
        counters,
        pursuit,
        scheduling,
    }
}
