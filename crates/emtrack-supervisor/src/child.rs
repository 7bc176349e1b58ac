//! One supervised child process: spawn, reap, restart with backoff, the watchdog, stop.

use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use emtrack_msgs::process_state;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use serde::Serialize;

use super::config::{ProcessSpec, Readiness, RunConfig};
use super::procfs;
use super::scheduling::{self, InEffect, Refusal, Scheduling};

/// One supervised process.
pub struct Supervised {
    pub spec: ProcessSpec,
    executable: PathBuf,
    config_file: PathBuf,
    child: Option<Child>,
    pub pid: Option<u32>,
    pub restarts: u32,
    started: Option<Instant>,
    backoff: Duration,
    restart_at: Option<Instant>,
    pub last_exit: Option<ExitStatus>,
    /// CPU time (user + system) of past incarnations, s.
    cpu_past_s: f64,
    /// Wall time of past incarnations, s.
    wall_past_s: f64,
    /// When its current incarnation reported ready (or was started, for `Started`).
    pub ready: bool,
    /// When its current incarnation last published a status (the watchdog's heartbeat).
    last_heard: Option<Instant>,
    /// Incarnations killed by the watchdog for not reporting (hung or stopped).
    pub hangs: u32,
    /// The watchdog killed the current incarnation; it is not yet reaped.
    hang_killed: bool,
    /// Whether the launcher signalled the current incarnation to stop.
    pub stopping: bool,
    /// Since when its current incarnation has reported DEGRADED, if it does.
    degraded_since: Option<Instant>,
    /// Spells of DEGRADED after ready, over its incarnations.
    degraded_spells: u32,
    /// Their length, of the spells that ended, s.
    degraded_past_s: f64,
    /// Scheduling settings the system refused it, over its incarnations (each once).
    refused: Vec<Refusal>,
    /// What the kernel said its latest incarnation runs with, read when it became ready.
    in_effect: Option<InEffect>,
}

/// An edge into or out of DEGRADED that a status made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DegradedEdge {
    /// The process now says it is degraded.
    Entered,
    /// It no longer does, after this long, s.
    Left(f64),
}

/// What the summary says of a process.
#[derive(Debug, Clone, Serialize)]
pub struct ProcessReport {
    /// Process name.
    pub name: String,
    /// Pid of its last incarnation.
    pub pid: Option<u32>,
    /// How often it was restarted.
    pub restarts: u32,
    /// Incarnations the watchdog killed because they stopped reporting.
    pub hangs: u32,
    /// How its last incarnation ended (`running` while it runs).
    pub exit: String,
    /// CPU time over wall time of its incarnations, % of one core.
    pub cpu_percent: f64,
    /// Times it reported DEGRADED after it was ready, and for how long in all, s (to within
    /// its 1 Hz status).
    pub degraded_spells: u32,
    /// See `degraded_spells`.
    pub degraded_s: f64,
    /// What it asked of the scheduler, what the kernel says it got, what was refused.
    pub scheduling: SchedulingReport,
}

/// A process's scheduling in the summary.
#[derive(Debug, Clone, Serialize)]
pub struct SchedulingReport {
    /// Its `sched`, `priority`, `nice`, `cpu_affinity`, `lock_memory`.
    pub asked: Scheduling,
    /// The kernel's view of its latest incarnation when it became ready (`/proc`).
    pub in_effect: Option<InEffect>,
    /// Settings the system refused, with the reason and the fix.
    pub refused: Vec<Refusal>,
    /// How `in_effect` falls short of `asked` (empty: it got its policy).
    pub shortfall: Vec<String>,
}

/// `utime + stime` of a live process, seconds (USER_HZ is 100 in the Linux ABI for /proc).
pub fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = procfs::Stat::of(pid)?;
    // Fields 14 and 15: utime and stime, in clock ticks.
    Some((stat.number(14)? + stat.number(15)?) as f64 / 100.0)
}

/// The CPU time of a live process's threads, seconds, to the nanosecond: the sum of each
/// thread's time on a CPU (`/proc/<pid>/task/*/schedstat`, the scheduler's own account).
/// `cpu_seconds` is the kernel's tick-sampled `utime + stime`, 10 ms steps: over a bench's
/// 4 s window that is 0.25 % of a core, too coarse for a figure whose target is 1 %. Threads
/// that ended are not in it (emtrack's processes start theirs at start-up); `None` where the
/// kernel keeps no schedstat.
pub fn cpu_seconds_precise(pid: u32) -> Option<f64> {
    let mut ns: u64 = 0;
    for task in std::fs::read_dir(format!("/proc/{pid}/task")).ok()? {
        let path = task.ok()?.path().join("schedstat");
        // A thread that ended since the listing: not counted.
        let Ok(text) = std::fs::read_to_string(&path) else {
            continue;
        };
        ns += text.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(ns as f64 / 1e9)
}

pub fn describe(status: &ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(s)) => format!("signal {s}"),
        _ => "unknown".into(),
    }
}

impl Supervised {
    pub fn new(
        spec: ProcessSpec,
        run: &RunConfig,
        config_file: PathBuf,
        initial_backoff: Duration,
    ) -> Self {
        Self {
            executable: run.executable(&spec),
            spec,
            config_file,
            child: None,
            pid: None,
            restarts: 0,
            started: None,
            backoff: initial_backoff,
            restart_at: None,
            last_exit: None,
            cpu_past_s: 0.0,
            wall_past_s: 0.0,
            ready: false,
            last_heard: None,
            hangs: 0,
            hang_killed: false,
            stopping: false,
            degraded_since: None,
            degraded_spells: 0,
            degraded_past_s: 0.0,
            refused: Vec::new(),
            in_effect: None,
        }
    }

    pub fn running(&self) -> bool {
        self.child.is_some()
    }

    /// Starts the process in its own process group (a terminal's Ctrl-C reaches only the
    /// launcher, which stops the children in order), in the run config's directory, with its
    /// scheduling settings (see [`scheduling`]); returns its pid and what the system refused
    /// it that it had not refused an earlier incarnation (an error instead when `required`).
    pub fn spawn(
        &mut self,
        run: &RunConfig,
        epoch_ns: u64,
        required: bool,
    ) -> Result<(u32, Vec<Refusal>)> {
        let asked = self.spec.scheduling();
        let mut refused = Vec::new();
        let mut command = Command::new(&self.executable);
        if asked.lock_memory {
            // Locked by the process itself once ready: `mlockall` does not survive an exec.
            match scheduling::why_no_memory_lock() {
                Some(refusal) if required => anyhow::bail!(
                    "starting {}: {}: {} (fix: {}); `run.require_scheduling` is set",
                    self.spec.name,
                    refusal.setting,
                    refusal.reason,
                    refusal.fix
                ),
                Some(refusal) => refused.push(refusal),
                None => {
                    command.env(
                        emtrack_bus::LOCK_MEMORY_ENV,
                        if required { "required" } else { "1" },
                    );
                }
            }
        }
        command
            .args(&self.spec.args)
            .arg("--config")
            .arg(&self.config_file)
            .arg("--name")
            .arg(&self.spec.name)
            .current_dir(&run.dir)
            .envs(run.env.iter().map(|(k, v)| (k, v)))
            .env(emtrack_bus::EPOCH_ENV, epoch_ns.to_string())
            .env("EMTRACK_RUN_CONFIG", &run.path)
            .env(emtrack_bus::RESTART_ENV, self.restarts.to_string())
            .process_group(0);
        let (child, more) =
            scheduling::spawn_with(&asked, required, &mut command).with_context(|| {
                format!(
                    "starting {} ({})",
                    self.spec.name,
                    self.executable.display()
                )
            })?;
        refused.extend(more);
        // Each refusal is said once per run, at the first incarnation it happens to.
        refused.retain(|r| !self.refused.contains(r));
        self.refused.extend(refused.iter().cloned());
        let pid = child.id();
        self.child = Some(child);
        self.pid = Some(pid);
        self.started = Some(Instant::now());
        self.restart_at = None;
        self.ready = self.spec.ready == Readiness::Started;
        self.last_heard = Some(Instant::now());
        self.hang_killed = false;
        self.stopping = false;
        self.in_effect = None;
        Ok((pid, refused))
    }

    /// Whether the system refused it a scheduling setting in this run.
    pub fn was_refused(&self) -> bool {
        !self.refused.is_empty()
    }

    /// Reads what the kernel says the current incarnation runs with (at its ready: a process
    /// locks its memory just before it reports ready); returns how that falls short of what
    /// it asked.
    pub fn read_scheduling(&mut self) -> Vec<String> {
        self.in_effect = self.pid.filter(|_| self.running()).and_then(InEffect::of);
        self.shortfall()
    }

    /// How what the kernel said at its ready falls short of what it asked.
    fn shortfall(&self) -> Vec<String> {
        self.in_effect
            .as_ref()
            .map(|seen| seen.shortfall(&self.spec.scheduling()))
            .unwrap_or_default()
    }

    /// Reaps the process if it exited; returns its exit status then.
    pub fn reap(&mut self) -> Option<ExitStatus> {
        let child = self.child.as_mut()?;
        match child.try_wait() {
            Ok(Some(status)) => {
                self.account();
                // An exit ends a spell of DEGRADED: the `Exited` event says the rest.
                let _ = self.end_degraded_spell();
                self.child = None;
                self.ready = false;
                self.last_exit = Some(status);
                Some(status)
            }
            _ => None,
        }
    }

    fn account(&mut self) {
        if let Some(started) = self.started.take() {
            self.wall_past_s += started.elapsed().as_secs_f64();
        }
    }

    /// Samples the CPU time of the live incarnation into the totals (call before it exits).
    pub fn sample_cpu(&mut self) {
        if let Some(cpu) = self.pid.filter(|_| self.running()).and_then(cpu_seconds) {
            self.cpu_past_s += cpu;
        }
    }

    /// Schedules a restart after the current backoff, doubling it (reset after a long run).
    pub fn schedule_restart(
        &mut self,
        ran_for: Duration,
        reset_after: Duration,
        initial: Duration,
        max: Duration,
    ) -> Duration {
        if ran_for >= reset_after {
            self.backoff = initial;
        }
        let delay = self.backoff;
        self.restart_at = Some(Instant::now() + delay);
        self.backoff = (self.backoff * 2).min(max);
        delay
    }

    pub fn restart_due(&self) -> bool {
        self.restart_at.is_some_and(|t| Instant::now() >= t)
    }

    /// Its current incarnation published a status.
    pub fn heard(&mut self) {
        self.last_heard = Some(Instant::now());
    }

    /// The current incarnation, ready, reported `state`: the edge into or out of DEGRADED it
    /// makes, if any. Before ready a process may say DEGRADED while it waits for its inputs
    /// (the MAVLink vehicle before the autopilot's heartbeat); that is starting, not a spell.
    pub fn reported(&mut self, state: u32) -> Option<DegradedEdge> {
        if !self.ready {
            return None;
        }
        match (state == process_state::DEGRADED, self.degraded_since) {
            (true, None) => {
                self.degraded_since = Some(Instant::now());
                self.degraded_spells += 1;
                Some(DegradedEdge::Entered)
            }
            (false, Some(_)) => self.end_degraded_spell().map(DegradedEdge::Left),
            _ => None,
        }
    }

    /// Ends the current incarnation's spell of DEGRADED, if it is in one: how long it lasted.
    pub fn end_degraded_spell(&mut self) -> Option<f64> {
        let spell = self.degraded_since.take()?.elapsed().as_secs_f64();
        self.degraded_past_s += spell;
        Some(spell)
    }

    /// The watchdog: a running, ready process that reports status (readiness `status`) and
    /// has been silent for longer than `timeout` is hung (stopped, deadlocked, spinning in one
    /// callback): it is SIGKILLed once, and the reap restarts it like any crash. Returns how
    /// long it was silent when it was killed.
    pub fn kill_if_hung(&mut self, timeout: Duration) -> Option<Duration> {
        if timeout.is_zero()
            || self.hang_killed
            || !self.running()
            || !self.ready
            || self.spec.ready != Readiness::Status
        {
            return None;
        }
        let silent = self.last_heard?.elapsed();
        if silent <= timeout {
            return None;
        }
        self.signal(Signal::SIGKILL);
        self.hang_killed = true;
        self.hangs += 1;
        Some(silent)
    }

    pub fn uptime(&self) -> Duration {
        self.started.map_or(Duration::ZERO, |s| s.elapsed())
    }

    /// Asks the current incarnation to stop (SIGTERM), or forces it (SIGKILL).
    pub fn stop(&mut self, signal: Signal) {
        self.stopping = true;
        self.signal(signal);
    }

    pub fn signal(&self, signal: Signal) {
        if let Some(pid) = self.pid.filter(|_| self.running()) {
            let _ = kill(Pid::from_raw(pid as i32), signal);
        }
    }

    /// Kills and reaps (used when the launcher itself fails, so no child outlives it).
    pub fn kill_and_reap(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            if let Ok(status) = child.wait() {
                self.last_exit = Some(status);
            }
            self.account();
        }
    }

    pub fn report(&self) -> ProcessReport {
        let exit = match (&self.child, &self.last_exit) {
            (Some(_), _) => "running".into(),
            (None, Some(s)) => describe(s),
            (None, None) => "not started".into(),
        };
        ProcessReport {
            name: self.spec.name.clone(),
            pid: self.pid,
            restarts: self.restarts,
            hangs: self.hangs,
            exit,
            cpu_percent: if self.wall_past_s > 0.0 {
                100.0 * self.cpu_past_s / self.wall_past_s
            } else {
                0.0
            },
            scheduling: SchedulingReport {
                asked: self.spec.scheduling(),
                in_effect: self.in_effect.clone(),
                refused: self.refused.clone(),
                shortfall: self.shortfall(),
            },
            degraded_spells: self.degraded_spells,
            degraded_s: self.degraded_past_s
                + self
                    .degraded_since
                    .map_or(0.0, |t| t.elapsed().as_secs_f64()),
        }
    }
}

impl Drop for Supervised {
    fn drop(&mut self) {
        self.kill_and_reap();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_precise_cpu_time_is_the_schedulers_own_account_of_this_process() {
        use nix::time::{ClockId, clock_gettime};
        let process_s = || {
            let t = clock_gettime(ClockId::CLOCK_PROCESS_CPUTIME_ID).expect("clock");
            t.tv_sec() as f64 + t.tv_nsec() as f64 / 1e9
        };
        let pid = std::process::id();
        let (p0, c0) = (process_s(), cpu_seconds_precise(pid).expect("schedstat"));
        // Some work on this thread and on a second one: 60 ms of this process's CPU time.
        let spin = move || {
            let thread_s = || {
                let t = clock_gettime(ClockId::CLOCK_THREAD_CPUTIME_ID).expect("clock");
                t.tv_sec() as f64 + t.tv_nsec() as f64 / 1e9
            };
            let start = thread_s();
            while thread_s() < start + 0.03 {
                std::hint::spin_loop();
            }
        };
        let other = std::thread::spawn(move || {
            spin();
            std::thread::park_timeout(std::time::Duration::from_millis(50));
        });
        spin();
        let c1 = cpu_seconds_precise(pid).expect("schedstat");
        let p1 = process_s();
        other.join().expect("joined");
        // Read between the two clock readings, the schedstat sum lies within them, give or take
        // the reads themselves.
        let (worked, counted) = (p1 - p0, c1 - c0);
        assert!(worked > 0.03, "the work took {worked} s");
        assert!(
            counted <= worked + 2e-3 && counted >= 0.5 * worked,
            "schedstat {counted} s against the process clock's {worked} s"
        );
    }
}
