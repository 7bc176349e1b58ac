//! What a run says about itself, one event at a time: what `emtrack run --events` prints as JSON
//! lines, what its human output is made from, and what the harness waits on.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// One event of a run. `t_s` is seconds since the launcher started.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// A process was started (`incarnation` 0 the first time, n after its n-th restart).
    Started {
        /// Seconds since the launcher started.
        t_s: f64,
        /// Process name.
        process: String,
        /// Its pid (the process's own: the launcher execs it directly).
        pid: u32,
        /// Which start this is.
        incarnation: u32,
    },
    /// A process reported ready (its status, with its own pid, in state READY).
    Ready {
        /// Seconds since the launcher started.
        t_s: f64,
        /// Process name.
        process: String,
        /// Its pid.
        pid: u32,
    },
    /// Every process is ready: the run proper begins.
    AllReady {
        /// Seconds since the launcher started.
        t_s: f64,
        /// How many processes.
        processes: usize,
    },
    /// The watchdog found a ready process silent past `run.hang_timeout_s` and killed it.
    Hung {
        /// Seconds since the launcher started.
        t_s: f64,
        /// Process name.
        process: String,
        /// Its pid.
        pid: u32,
        /// How long it had been silent, s.
        silent_s: f64,
    },
    /// A ready process reported DEGRADED (running, but not doing its job: a lost link, a
    /// silent input).
    Degraded {
        /// Seconds since the launcher started.
        t_s: f64,
        /// Process name.
        process: String,
        /// Its pid.
        pid: u32,
    },
    /// A degraded process reported READY again (or stopped, or exited).
    Recovered {
        /// Seconds since the launcher started.
        t_s: f64,
        /// Process name.
        process: String,
        /// Its pid.
        pid: u32,
        /// How long it had been degraded, s (to within its 1 Hz status).
        after_s: f64,
    },
    /// A process exited and was reaped.
    Exited {
        /// Seconds since the launcher started.
        t_s: f64,
        /// Process name.
        process: String,
        /// Its pid.
        pid: u32,
        /// `exit code N` or `signal N`.
        status: String,
        /// The signal that ended it, if one did.
        signal: Option<i32>,
        /// Whether the launcher was stopping it (else it crashed, was killed, or ended).
        expected: bool,
        /// When it will be restarted, ms from now (`None`: not restarted).
        restart_in_ms: Option<u64>,
        /// Its final counters, from its counter board (or its last status if it has no board).
        counters: BTreeMap<String, u64>,
        /// Whether those counters are exact: read from its board, or from a final status
        /// (a process without a board that was killed reported no final counts).
        counters_exact: bool,
    },
    /// The launcher begins to stop every process, in reverse start order.
    Stopping {
        /// Seconds since the launcher started.
        t_s: f64,
        /// Why: `duration`, `signal`, or what failed.
        reason: String,
    },
    /// Estimates answering new measurements resumed after a restart (from the scoring).
    Resumed {
        /// Seconds since the launcher started.
        t_s: f64,
        /// The restarted process.
        process: String,
        /// From its restart to the first estimate answering a measurement published after it, s.
        after_s: f64,
    },
    /// The system refused a process a scheduling setting (`sched`, `priority`, `nice`,
    /// `cpu_affinity`, `lock_memory`): it runs without it (a refused real-time policy: under
    /// `other`, at its `nice`).
    SchedulingRefused {
        /// Seconds since the launcher started.
        t_s: f64,
        /// Process name.
        process: String,
        /// The setting refused.
        setting: String,
        /// Why, with the kernel's error and what the launcher lacks.
        reason: String,
        /// What grants it.
        fix: String,
    },
    /// A ready process does not run with what it asked for, in the kernel's own words
    /// (`/proc/<pid>/stat` and `status`, read at its ready).
    SchedulingShort {
        /// Seconds since the launcher started.
        t_s: f64,
        /// Process name.
        process: String,
        /// How it falls short, one line per setting.
        shortfall: Vec<String>,
    },
    /// Once a second: what the run has done so far (from the scoring).
    Progress {
        /// Seconds since every process was ready.
        t_s: f64,
        /// Frames the camera sent (its own count).
        frames: u64,
        /// Detections over measurements in the last second, if any arrived.
        detected: Option<f64>,
        /// Estimates the launcher observed.
        estimates: u64,
        /// Position error of the latest estimate with a truth, m.
        error_m: Option<f64>,
        /// Track status of the latest estimate.
        status: Option<String>,
        /// Its observability figure.
        observability: f64,
    },
    /// The run's summary (the last event).
    Summary {
        /// What `--summary` writes.
        summary: serde_json::Value,
    },
}

impl Event {
    /// The process an event is about, if it is about one.
    pub fn process(&self) -> Option<&str> {
        match self {
            Event::Started { process, .. }
            | Event::Ready { process, .. }
            | Event::Hung { process, .. }
            | Event::Degraded { process, .. }
            | Event::Recovered { process, .. }
            | Event::Exited { process, .. }
            | Event::Resumed { process, .. }
            | Event::SchedulingRefused { process, .. }
            | Event::SchedulingShort { process, .. } => Some(process),
            _ => None,
        }
    }

    /// The line `emtrack run` prints for it without `--events`, if any.
    pub fn human(&self) -> Option<String> {
        Some(match self {
            Event::Started { process, pid, .. } => format!("started {process} pid={pid}"),
            Event::Ready { .. } => return None,
            Event::AllReady { processes, .. } => format!("all {processes} processes ready"),
            Event::Hung {
                process, silent_s, ..
            } => format!("{process} hung: no status for {silent_s:.1} s, killing it"),
            Event::Degraded { process, .. } => format!("{process} degraded"),
            Event::Recovered {
                process, after_s, ..
            } => format!("{process} no longer degraded, after {after_s:.1} s"),
            Event::Exited {
                process,
                status,
                expected,
                restart_in_ms,
                signal,
                ..
            } => match (expected, restart_in_ms) {
                // A clean stop the launcher asked for is the normal end: the summary says it.
                (true, _) if signal.is_none() && status == "exit code 0" => return None,
                (true, _) => format!("{process} exited ({status})"),
                (false, Some(ms)) => format!("{process} exited ({status}), restarting in {ms} ms"),
                (false, None) => format!("{process} exited ({status}), not restarted"),
            },
            Event::Stopping { reason, .. } => format!("stopping ({reason})"),
            Event::SchedulingRefused {
                process,
                setting,
                reason,
                fix,
                ..
            } => format!("warning: {process}: `{setting}` refused: {reason}. Fix: {fix}"),
            Event::SchedulingShort {
                process, shortfall, ..
            } => format!(
                "warning: {process} runs without its scheduling: {}",
                shortfall.join("; ")
            ),
            Event::Resumed {
                process, after_s, ..
            } => format!(
                "{process}: estimates resumed {:.0} ms after the restart",
                after_s * 1e3
            ),
            Event::Progress {
                t_s,
                frames,
                detected,
                estimates,
                error_m,
                status,
                observability,
            } => format!(
                "t={t_s:5.1} s  frames {frames:6}  detected {}  estimates {estimates:6}  error {:>9}  {}  observability {observability:.1}",
                detected.map_or("  - ".to_owned(), |r| format!("{:3.0} %", 100.0 * r)),
                error_m.map_or("-".to_owned(), |e| format!("{e:.3} m")),
                status.as_deref().unwrap_or("-"),
            ),
            // The whole summary is for machines (`--events`, `--summary FILE`); people get the
            // launcher's closing lines.
            Event::Summary { .. } => return None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_are_tagged_json_lines_that_read_back() {
        let e = Event::Exited {
            t_s: 1.5,
            process: "detector".into(),
            pid: 42,
            status: "signal 9".into(),
            signal: Some(9),
            expected: false,
            restart_in_ms: Some(200),
            counters: [("frames".to_owned(), 7)].into(),
            counters_exact: true,
        };
        let line = serde_json::to_string(&e).expect("serializable");
        assert!(line.starts_with(r#"{"event":"exited","#), "{line}");
        assert_eq!(serde_json::from_str::<Event>(&line).expect("parses"), e);
        assert_eq!(
            e.human().as_deref(),
            Some("detector exited (signal 9), restarting in 200 ms")
        );
        assert_eq!(e.process(), Some("detector"));
    }
}
