//! The supervision state machine: start in order, readiness, reap, restart with backoff, the
//! watchdog, stop in reverse order, and every process's counters summed over its incarnations.
//! It knows nothing of what the processes compute: scoring observes the run from outside,
//! through [`Event`]s and [`Supervisor::counters`].

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Result;
use emtrack_bus::counters::{BoardSnapshot, CounterBoardView};
use emtrack_bus::{BusConfig, Names, Qos, Receiver, remove_dead_nodes};
use emtrack_msgs::{Status, process_state, str_of};
use iceoryx2::node::Node;
use nix::sys::signal::Signal;
use std::os::unix::process::ExitStatusExt;

use crate::child::{DegradedEdge, ProcessReport, Supervised, describe};
use crate::config::RunConfig;
use crate::event::Event;

/// The counters of a process's incarnations that have exited, summed.
#[derive(Debug, Clone, Default)]
struct Totals {
    counters: BTreeMap<String, u64>,
    /// False once an incarnation ended without exact final counts (killed, with no board).
    exact: bool,
}

/// A process's counters over the run so far.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Counts {
    /// Summed over every incarnation: the exited ones' final counts plus the running one's.
    pub counters: BTreeMap<String, u64>,
    /// Whether every incarnation's counts are exact (see [`Event::Exited`]).
    pub exact: bool,
}

impl Counts {
    /// Counter `name`, 0 if absent.
    pub fn get(&self, name: &str) -> u64 {
        self.counters.get(name).copied().unwrap_or(0)
    }
}

#[derive(Debug, Clone, Copy)]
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

/// Supervises the processes of one run.
pub struct Supervisor {
    config: RunConfig,
    bus: BusConfig,
    names: Names,
    /// The supervisor's own node: it creates each incarnation's counter board.
    node: Node<emtrack_bus::Ipc>,
    children: Vec<Supervised>,
    boards: Vec<CounterBoardView>,
    /// The last status of each current incarnation.
    latest: Vec<Option<Status>>,
    totals: Vec<Totals>,
    phase: Phase,
    duration: Option<Duration>,
    started: Instant,
    running_since: Option<Instant>,
    epoch_ns: u64,
    failure: Option<String>,
    /// Processes that never reported ready within `run.ready_timeout_s`.
    never_ready: Vec<String>,
    events: Vec<Event>,
}

impl Supervisor {
    /// The status receivers of `config`'s processes, by process index, to be opened before
    /// any process starts (so no status is missed) and fed to [`Supervisor::heard`]. They are
    /// the caller's, so its event loop can wait on their listeners while the supervisor changes.
    pub fn status_receivers(
        config: &RunConfig,
        bus: &BusConfig,
        node: &Node<emtrack_bus::Ipc>,
    ) -> Result<Vec<Receiver<Status>>> {
        let names = Names::new(&bus.namespace);
        config
            .processes
            .iter()
            .map(|p| Ok(Receiver::open(node, &names.status(&p.name)?, Qos::LATEST)?))
            .collect()
    }

    /// Prepares the run, nothing started yet. `files` are the processes' config files, in
    /// order.
    pub fn new(
        config: RunConfig,
        bus: &BusConfig,
        files: Vec<PathBuf>,
        duration: Option<Duration>,
    ) -> Result<Self> {
        let names = Names::new(&bus.namespace);
        let node = emtrack_bus::create_node(bus, "supervisor")?;
        // Each incarnation's board is created just before it starts (see `spawn`).
        let mut boards = Vec::new();
        for p in &config.processes {
            boards.push(CounterBoardView::create(&node, &names, &p.name, 0)?);
        }
        let backoff = Duration::from_millis(config.run.restart_backoff_ms);
        let children: Vec<Supervised> = config
            .processes
            .iter()
            .zip(files)
            .map(|(p, f)| Supervised::new(p.clone(), &config, f, backoff))
            .collect();
        let n = children.len();
        let now = Instant::now();
        Ok(Self {
            phase: Phase::Starting {
                index: 0,
                deadline: now + Duration::from_secs_f64(config.run.ready_timeout_s),
            },
            config,
            bus: bus.clone(),
            names,
            node,
            children,
            boards,
            latest: vec![None; n],
            totals: vec![
                Totals {
                    counters: BTreeMap::new(),
                    exact: true,
                };
                n
            ],
            duration,
            started: now,
            running_since: None,
            epoch_ns: emtrack_bus::monotonic_ns(),
            failure: None,
            never_ready: Vec::new(),
            events: Vec::new(),
        })
    }

    /// The run configuration.
    pub fn config(&self) -> &RunConfig {
        &self.config
    }

    /// Seconds since the launcher started.
    pub fn t_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    /// How long every process has been ready, if they are.
    pub fn running_for(&self) -> Option<Duration> {
        self.running_since.map(|s| s.elapsed())
    }

    /// Starts the first process.
    pub fn start(&mut self) -> Result<()> {
        self.spawn(0)
    }

    fn spawn(&mut self, i: usize) -> Result<()> {
        let incarnation = u64::from(self.children[i].restarts);
        if incarnation > 0 {
            // A board of its own: the previous incarnation's final counts were taken at its
            // reap, and its board goes with it.
            self.boards[i] = CounterBoardView::create(
                &self.node,
                &self.names,
                &self.children[i].spec.name,
                incarnation,
            )?;
        }
        let (pid, refused) = self.children[i].spawn(
            &self.config,
            self.epoch_ns,
            self.config.run.require_scheduling,
        )?;
        self.latest[i] = None;
        let process = self.children[i].spec.name.clone();
        self.events.push(Event::Started {
            t_s: self.t_s(),
            process: process.clone(),
            pid,
            incarnation: self.children[i].restarts,
        });
        for r in refused {
            self.events.push(Event::SchedulingRefused {
                t_s: self.t_s(),
                process: process.clone(),
                setting: r.setting,
                reason: r.reason,
                fix: r.fix,
            });
        }
        Ok(())
    }

    /// Process `i` published `s`: readiness, and the watchdog's heartbeat. A status of an
    /// earlier incarnation (another pid) is ignored.
    pub fn heard(&mut self, i: usize, s: &Status) {
        let t_s = self.t_s();
        let Some(child) = self.children.get_mut(i) else {
            return;
        };
        if Some(s.pid) != child.pid {
            return;
        }
        child.heard();
        if s.state == process_state::READY && !child.ready {
            child.ready = true;
            self.events.push(Event::Ready {
                t_s,
                process: child.spec.name.clone(),
                pid: s.pid,
            });
            let shortfall = child.read_scheduling();
            // A shortfall the refusals at its start already explained is not said twice.
            if !shortfall.is_empty() && !child.was_refused() {
                self.events.push(Event::SchedulingShort {
                    t_s,
                    process: child.spec.name.clone(),
                    shortfall,
                });
            }
        }
        match child.reported(s.state) {
            Some(DegradedEdge::Entered) => self.events.push(Event::Degraded {
                t_s,
                process: child.spec.name.clone(),
                pid: s.pid,
            }),
            Some(DegradedEdge::Left(after_s)) => self.events.push(Event::Recovered {
                t_s,
                process: child.spec.name.clone(),
                pid: s.pid,
                after_s,
            }),
            None => {}
        }
        self.latest[i] = Some(*s);
    }

    /// The events since the last call, oldest first.
    pub fn take_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.events)
    }

    /// Why the run failed, if it did (a process exited while starting, never became ready, or
    /// could not be started).
    pub fn failure(&self) -> Option<&str> {
        self.failure.as_deref()
    }

    /// The processes that never reported ready in time.
    pub fn never_ready(&self) -> &[String] {
        &self.never_ready
    }

    /// Process `name`'s counters, summed over its incarnations (the running one's from its
    /// board, live). `None` if there is no such process.
    pub fn counters(&self, name: &str) -> Option<Counts> {
        let i = self.index(name)?;
        let mut counts = Counts {
            counters: self.totals[i].counters.clone(),
            exact: self.totals[i].exact,
        };
        if self.children[i].running() {
            for (k, v) in self.current_counters(i).0 {
                *counts.counters.entry(k).or_default() += v;
            }
        }
        Some(counts)
    }

    /// What process `name`'s board holds now, if its current (or last) incarnation wrote it.
    pub fn board(&self, name: &str) -> Option<BoardSnapshot> {
        let i = self.index(name)?;
        let snapshot = self.boards[i].snapshot();
        (snapshot.pid != 0 && Some(snapshot.pid) == self.children[i].pid).then_some(snapshot)
    }

    fn index(&self, name: &str) -> Option<usize> {
        self.children.iter().position(|c| c.spec.name == name)
    }

    /// The counters of process `i`'s current (or just exited) incarnation and whether they are
    /// exact: its board if it wrote one, else its last status (exact only if it was final).
    fn current_counters(&self, i: usize) -> (BTreeMap<String, u64>, bool) {
        let snapshot = self.boards[i].snapshot();
        if snapshot.pid != 0 && Some(snapshot.pid) == self.children[i].pid {
            return (snapshot.counters, true);
        }
        match &self.latest[i] {
            Some(s) => (
                s.counters
                    .iter()
                    .take(s.counter_count as usize)
                    .map(|c| (str_of(&c.name), c.value))
                    .collect(),
                s.state == process_state::STOPPED,
            ),
            None => (BTreeMap::new(), false),
        }
    }

    /// Per-process report for the summary.
    pub fn reports(&self) -> Vec<ProcessReport> {
        self.children.iter().map(Supervised::report).collect()
    }

    /// Restarts and watchdog kills per process.
    pub fn restarts(&self) -> Vec<(String, u32, u32)> {
        self.children
            .iter()
            .map(|c| (c.spec.name.clone(), c.restarts, c.hangs))
            .collect()
    }

    /// Samples every live process's CPU time (call before stopping them).
    pub fn sample_cpu(&mut self) {
        for c in &mut self.children {
            c.sample_cpu();
        }
    }

    /// Begins the ordered stop (idempotent).
    pub fn begin_stop(&mut self, reason: &str) {
        if matches!(self.phase, Phase::Stopping { .. } | Phase::Done) {
            return;
        }
        self.sample_cpu();
        self.events.push(Event::Stopping {
            t_s: self.t_s(),
            reason: reason.to_owned(),
        });
        self.phase = Phase::Stopping {
            index: self.children.len(),
            kill_at: None,
        };
    }

    /// Whether every process has been stopped and reaped.
    pub fn done(&self) -> bool {
        matches!(self.phase, Phase::Done)
    }

    fn reap(&mut self) {
        let mut exited = Vec::new();
        for i in 0..self.children.len() {
            if let Some(status) = self.children[i].reap() {
                exited.push((i, status));
            }
        }
        if exited.is_empty() {
            return;
        }
        // A dead process's ports go at once: a publisher then stops delivering into its queue
        // (its frames count as sent to no one from here on) and its replacement can open them.
        if let Err(e) = remove_dead_nodes(&self.bus) {
            tracing::warn!("removing the resources of dead processes: {e}");
        }
        let mut finished = None;
        for (i, status) in exited {
            let (counters, exact) = self.current_counters(i);
            let totals = &mut self.totals[i];
            for (k, v) in &counters {
                *totals.counters.entry(k.clone()).or_default() += v;
            }
            totals.exact &= exact;
            self.latest[i] = None;
            let child = &mut self.children[i];
            let name = child.spec.name.clone();
            let mut expected = child.stopping || matches!(self.phase, Phase::Stopping { .. });
            let mut restart_in_ms = None;
            match self.phase {
                Phase::Running if !expected && child.spec.ends_run => {
                    // Its work is done, or it could not do it: either way the run is over
                    // (a failure says so in the summary).
                    if status.success() {
                        expected = true;
                    } else {
                        self.failure = Some(format!("{name} failed ({})", describe(&status)));
                    }
                    finished = Some(name.clone());
                }
                Phase::Starting { .. } if !expected => {
                    self.failure = Some(format!(
                        "{name} exited while starting ({})",
                        describe(&status)
                    ));
                }
                Phase::Running if !expected && child.spec.restart => {
                    let delay = child.schedule_restart(
                        child.uptime(),
                        Duration::from_secs_f64(self.config.run.restart_reset_s),
                        Duration::from_millis(self.config.run.restart_backoff_ms),
                        Duration::from_millis(self.config.run.restart_backoff_max_ms),
                    );
                    restart_in_ms = Some(delay.as_millis() as u64);
                }
                _ => {}
            }
            self.events.push(Event::Exited {
                t_s: self.started.elapsed().as_secs_f64(),
                process: name,
                pid: child.pid.unwrap_or(0),
                status: describe(&status),
                signal: status.signal(),
                expected,
                restart_in_ms,
                counters,
                counters_exact: exact,
            });
        }
        if self.failure.is_some() {
            self.begin_stop("a process exited while starting");
        }
        if let Some(name) = finished {
            self.begin_stop(&format!("{name} finished"));
        }
    }

    /// Advances the state machine (call on every wake); [`Flow::Stop`] once every process has
    /// exited.
    ///
    /// [`Flow::Stop`]: emtrack_bus::event_loop::Flow::Stop
    pub fn step(&mut self) -> emtrack_bus::event_loop::Flow {
        use emtrack_bus::event_loop::Flow;
        let now = Instant::now();
        let run = self.config.run.clone();
        self.reap();
        match self.phase {
            Phase::Starting { index, deadline } => {
                if self.children[index].ready {
                    if index + 1 == self.children.len() {
                        self.phase = Phase::Running;
                        self.running_since = Some(now);
                        self.events.push(Event::AllReady {
                            t_s: self.t_s(),
                            processes: self.children.len(),
                        });
                    } else if let Err(e) = self.spawn(index + 1) {
                        self.failure = Some(format!("{e:#}"));
                        self.begin_stop("a process could not be started");
                    } else {
                        self.phase = Phase::Starting {
                            index: index + 1,
                            deadline: now + Duration::from_secs_f64(run.ready_timeout_s),
                        };
                    }
                } else if now > deadline {
                    let name = self.children[index].spec.name.clone();
                    self.failure = Some(format!(
                        "{name} did not report ready within {} s",
                        run.ready_timeout_s
                    ));
                    self.never_ready.push(name);
                    self.begin_stop("a process never became ready");
                }
            }
            Phase::Running => {
                let hang_timeout = Duration::from_secs_f64(run.hang_timeout_s);
                for i in 0..self.children.len() {
                    if let Some(silent) = self.children[i].kill_if_hung(hang_timeout) {
                        self.events.push(Event::Hung {
                            t_s: self.t_s(),
                            process: self.children[i].spec.name.clone(),
                            pid: self.children[i].pid.unwrap_or(0),
                            silent_s: silent.as_secs_f64(),
                        });
                    }
                }
                for i in 0..self.children.len() {
                    if !self.children[i].running() && self.children[i].restart_due() {
                        self.children[i].restarts += 1;
                        if let Err(e) = self.spawn(i) {
                            tracing::error!("{e:#}");
                        }
                    }
                }
                if self
                    .duration
                    .zip(self.running_since)
                    .is_some_and(|(d, s)| now.duration_since(s) >= d)
                {
                    self.begin_stop("duration");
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
                        self.children[i].stop(Signal::SIGTERM);
                        self.phase = Phase::Stopping {
                            index,
                            kill_at: Some(now + Duration::from_secs_f64(run.stop_timeout_s)),
                        };
                    }
                    Some(t) if now >= t => {
                        tracing::warn!(process = %self.children[i].spec.name, "no exit after SIGTERM: killing");
                        self.children[i].stop(Signal::SIGKILL);
                    }
                    Some(_) => {}
                },
            }
        }
        Flow::Continue
    }
}
