//! Running a checked run config: the supervision (`emtrack_supervisor::Supervisor`) starts the
//! processes in order, each once the one before reported ready, restarts crashed ones with
//! backoff, kills hung ones and stops them all in reverse order; this module runs its event
//! loop, hands each process its config table (plus the `[bus]` table) as a file, and removes
//! the run's iceoryx2 files at the end.
//!
//! Beside the supervision, two observers: the scoring (`score`: estimates against the truth,
//! progress, resumption after restarts, what its own samplers missed) and the accounting
//! (`accounting`: every frame reconciled from the processes' own counts). The summary says
//! whether the run was `healthy`, and `emtrack run` exits non-zero when it was not.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use emtrack_bus::event_loop::{EventLoop, Exit, Flow, Wake};
use emtrack_bus::{
    BusConfig, Names, Qos, Receiver, Sampler, create_node, monotonic_ns, remove_run_files,
};
use emtrack_msgs::tracks::{SceneTruth, TrackList};
use emtrack_msgs::{Estimate, Measurement, Status, Truth};
use emtrack_supervisor::{Event, RunConfig, Supervisor, scheduling};

use crate::accounting::{Kill, Peers, Role};
use crate::pursuit::PursuitLog;
use crate::registry;
use crate::score::{Scoreboard, status_name};
use crate::summary::{Observed, Summary, summarize};
use crate::tracks::TrackScoreboard;

/// What the launcher samples without being woken (the 100 ms tick drains them; their
/// 512-deep buffers hold 10 s at 50 Hz and 100 ms up to 5 kHz).
struct Samplers {
    measurements: Sampler<Measurement>,
    estimates: Sampler<Estimate>,
    truth: Sampler<Truth>,
    /// A multi-target estimator's track lists and the scene's truth of every light.
    multi: Option<(Sampler<TrackList>, Sampler<SceneTruth>)>,
}

/// Where the events go: human lines, or JSON lines on stdout.
struct Output {
    json: bool,
}

impl Output {
    fn emit(&self, e: &Event) {
        if self.json {
            crate::emit_json(e);
            return;
        }
        if let Some(line) = e.human() {
            crate::print_line(&line);
        }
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
    /// The scoring of every track, in a run whose estimator tracks several lights.
    tracks: Option<TrackScoreboard>,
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
        if let (Some((lists, truths)), Some(tracks)) = (&s.multi, self.tracks.as_mut()) {
            let pursuit = &mut self.pursuit;
            // Truths first: a list is scored against its frame's truth.
            let losses = [
                truths
                    .drain(|t| {
                        tracks.truth(t);
                        if let Some(p) = pursuit.as_mut() {
                            p.scene_truth(t);
                        }
                    })
                    .err(),
                lists.drain(|l| tracks.tracks(l)).err(),
            ];
            for e in losses.into_iter().flatten() {
                tracing::warn!("the launcher's track sampler failed: {e}");
            }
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

/// The log filter of the processes when neither `RUST_LOG` nor `--verbose` says otherwise:
/// warnings and errors (a run's terminal shows the progress, not every process's life), without
/// Zenoh's warning that gossip is off, which every peer session of a vehicle without gossip
/// routing prints and which says nothing about the run.
pub const QUIET_LOG: &str = "warn,zenoh::net::routing::hat::peer=error";

/// With `--verbose`: every process's life too.
pub const VERBOSE_LOG: &str = "info,zenoh=warn,zenoh::net::routing::hat::peer=error";

/// How a checked run config is launched (what `emtrack run` and `emtrack replay` share).
#[derive(Debug, Clone, Default)]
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
    /// The processes log their life (`info`), not only their warnings; `RUST_LOG` overrides
    /// both.
    pub verbose: bool,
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
    if std::env::var_os("RUST_LOG").is_none() {
        let filter = if launch.verbose {
            VERBOSE_LOG
        } else {
            QUIET_LOG
        };
        config.env.push(("RUST_LOG".into(), filter.into()));
    }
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
        multi: if is_multitarget(&config) {
            Some((
                Sampler::open(&node, &names.tracks(&run.target)?, Qos::TRACKS)?,
                Sampler::open(&node, &names.scene_truth(&run.sensor)?, Qos::STREAM)?,
            ))
        } else {
            None
        },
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
        tracks: samplers.multi.is_some().then(TrackScoreboard::default),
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
    let observed = Observed {
        board: &obs.board,
        kills: &obs.kills,
        shm_bytes: obs.shm_bytes,
        pursuit: obs.pursuit.as_ref(),
        tracks: obs.tracks.take(),
    };
    Ok(summarize(&sup, observed, started, bus))
}

/// `--check`: what this launcher, with its capabilities and limits, would be refused of each
/// process's scheduling; an error if `run.require_scheduling` is set and something would be.
pub fn check_scheduling(config: &RunConfig) -> Result<()> {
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

/// Whether the run's estimator tracks several lights (its `[multitarget]` table).
fn is_multitarget(config: &RunConfig) -> bool {
    registry::process_of(config, registry::ESTIMATOR)
        .is_some_and(|e| e.config.get("multitarget").is_some())
}

/// A pursuit log when the run flies: it has a vehicle process and a planner (whose standoff it
/// judges the approach by).
fn pursuit_of(config: &RunConfig) -> Option<PursuitLog> {
    registry::process_of(config, registry::VEHICLE)?;
    let planner = registry::process_of(config, registry::PLANNER)?;
    let standoff = planner
        .config
        .get("guidance")
        .and_then(|g| g.get("standoff_m"))
        .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
        .unwrap_or(emtrack_pursuit::Guidance::default().standoff_m);
    Some(PursuitLog::new(standoff))
}
