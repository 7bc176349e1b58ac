//! The summary of a run: what `emtrack run --summary FILE` writes and `--events` prints last,
//! whether the run was healthy, and the few lines a person sees at the end of a run.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use emtrack_bus::BusConfig;
use emtrack_msgs::counters::estimator::{Estimator, Tracks};
use emtrack_msgs::counters::front_end::FrontEnd;
use emtrack_msgs::counters::planner::Planner;
use emtrack_supervisor::{ProcessReport, Supervisor, cpu_seconds, scheduling};
use serde::Serialize;

use crate::accounting::{Accounting, FramePath, Kill, reconcile};
use crate::pursuit::{PursuitLog, PursuitSummary};
use crate::registry;
use crate::score::{ObserverLosses, Scoreboard, status_name};
use crate::tracks::{MultiTargetSummary, TrackScoreboard};

/// The summary `emtrack run` prints and writes.
#[derive(Debug, Serialize)]
pub struct Summary {
    /// Whether the run was healthy: every process became ready, none hung or restarted more
    /// than `run.max_restarts`, and every frame was accounted for.
    pub healthy: bool,
    /// Why not, if not.
    pub unhealthy: Vec<String>,
    /// Every process: the supervisor's report and its resumption after restarts.
    pub processes: Vec<ProcessSummary>,
    /// The frame accounting, from the processes' own counts.
    pub accounting: Accounting,
    /// Frames the camera sent (`accounting.sent`).
    pub frames: u64,
    /// Measurements the detector published (`accounting.measured`).
    pub measurements: u64,
    /// Estimates the estimator published (its own count).
    pub estimates: u64,
    /// Detections among the measurements (the detector's count).
    pub detections: u64,
    /// Frames the detector refused, each still answered (its count).
    pub rejected_frames: u64,
    /// What the launcher's own samplers missed: an observer's losses, not the pipeline's.
    pub observer: ObserverLosses,
    /// Estimates the launcher observed since the last restart of any process.
    pub estimates_after_last_restart: u64,
    /// Error of the last estimate against the simulated truth, m.
    pub final_position_error_m: Option<f64>,
    /// RMSE over the second half of the scored span, m.
    pub rmse_last_half_m: Option<f64>,
    /// Seconds from every process ready to the stop.
    pub duration_s: f64,
    /// Measurements the launcher observed with a valid strength.
    pub strength_valid: u64,
    /// Estimates the launcher observed with a state.
    pub estimates_with_state: u64,
    /// The last estimate's track status.
    pub final_status: Option<&'static str>,
    /// Every process's CPU and the launcher's, % of one core.
    pub cpu_percent_total: f64,
    /// `/dev/shm` bytes of the run's prefix when the stop began.
    pub shm_bytes: u64,
    /// The run's iceoryx2 prefix.
    pub iceoryx2_prefix: String,
    /// Its files removed at the end.
    pub iceoryx2_files_removed: usize,
    /// Final counters of every process (summed over restarts).
    pub counters: BTreeMap<String, BTreeMap<String, u64>>,
    /// How the pursuit went, in a run with a vehicle process and a planner.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pursuit: Option<PursuitSummary>,
    /// Every track against every light, in a run whose estimator tracks several lights.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub multitarget: Option<MultiTargetSummary>,
    /// Whether every process runs with the scheduling it asked for (each process's
    /// `scheduling` has the details).
    pub scheduling: SchedulingSummary,
}

/// The run's scheduling, in the summary.
#[derive(Debug, Serialize)]
pub struct SchedulingSummary {
    /// Processes that did not get what they asked for (a refusal, or the kernel's view of
    /// them at their ready falls short), with how.
    pub without_policy: BTreeMap<String, Vec<String>>,
    /// `run.require_scheduling`.
    pub required: bool,
    /// The kernel's RT throttling, µs of real-time run time per period (−1: off).
    pub rt_runtime_us: Option<i64>,
    /// Its period, µs.
    pub rt_period_us: Option<i64>,
}

/// A process in the summary: the supervisor's report and the scoring's resumption figure.
#[derive(Debug, Serialize)]
pub struct ProcessSummary {
    #[serde(flatten)]
    /// The supervisor's report.
    pub report: ProcessReport,
    /// Longest time from a restart of this process to the first estimate answering a new
    /// measurement, s (`null` if never restarted, or estimates never resumed).
    pub resume_s: Option<f64>,
}

/// What the launcher observed of a run beside the supervisor.
pub(crate) struct Observed<'a> {
    pub board: &'a Scoreboard,
    pub kills: &'a [Kill],
    pub shm_bytes: u64,
    pub pursuit: Option<&'a PursuitLog>,
    pub tracks: Option<TrackScoreboard>,
}

/// The summary of a run that has ended.
pub(crate) fn summarize(
    sup: &Supervisor,
    obs: Observed<'_>,
    started: Instant,
    bus: &BusConfig,
) -> Summary {
    let run = &sup.config().run;
    let count = |name: &str| sup.counters(name).unwrap_or_default();
    let (camera, detector, estimator) = (
        count(&run.camera),
        count(&run.detector),
        count(&run.estimator),
    );
    let accounting = reconcile(
        FramePath {
            camera: (&run.camera, &camera),
            detector: (&run.detector, &detector),
            estimator: (&run.estimator, &estimator),
        },
        obs.kills,
    );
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
    let b = obs.board;
    let pursuit = obs.pursuit.map(|log| {
        let planner = registry::process_of(sup.config(), registry::PLANNER)
            .map(|p| (p.name.clone(), count(&p.name)));
        let typed = planner
            .as_ref()
            .map(|(name, c)| Planner::read(&c.counters).map_err(|m| (name, m)));
        match typed {
            Some(Ok(p)) => log.summary(p.estimates, p.commands_valid),
            Some(Err((name, m))) => {
                unhealthy.push(format!("the planner `{name}` publishes {m}"));
                log.summary(0, 0)
            }
            None => log.summary(0, 0),
        }
    });
    let multitarget = obs.tracks.map(|board| {
        let counts = Tracks::read(&estimator.counters).unwrap_or_else(|m| {
            unhealthy.push(format!(
                "the estimator `{}` tracks several lights but publishes {m}",
                run.estimator
            ));
            Tracks::default()
        });
        let s = board.summary(counts);
        if !s.every_candidate_fated {
            unhealthy.push(format!(
                "candidates not accounted for: the estimator was offered {} and counted a fate for {}",
                s.counts.candidates,
                s.counts.fated()
            ));
        }
        s
    });
    // The frame path's own figures; a counter missing there already made the accounting
    // unreconciled, naming it.
    let front = FrontEnd::read(&detector.counters).unwrap_or_default();
    let estimates = Estimator::read(&estimator.counters).map_or(0, |e| e.estimates);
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
        estimates,
        detections: front.detections,
        rejected_frames: front.rejected,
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
        multitarget,
        scheduling,
    }
}

/// Writes the summary (`summary`, with `extra` sections a command adds) to `path`, prints it
/// as JSON on stdout with `events` (the machine-readable stream's last event), else the
/// closing lines; fails when the run was not healthy.
pub fn finish(
    summary: &Summary,
    extra: serde_json::Map<String, serde_json::Value>,
    path: Option<&Path>,
    events: bool,
) -> Result<()> {
    let mut value = serde_json::to_value(summary)?;
    if let Some(map) = value.as_object_mut() {
        map.extend(extra);
    }
    if let Some(path) = path {
        std::fs::write(path, serde_json::to_string_pretty(&value)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if events {
        crate::emit_json(&emtrack_supervisor::Event::Summary { summary: value });
    } else {
        for line in closing_lines(summary, path) {
            println!("{line}");
        }
    }
    if !summary.healthy {
        bail!("the run was not healthy: {}", summary.unhealthy.join("; "));
    }
    Ok(())
}

/// What a person reads at the end of a run: whether it was healthy, the frames' accounting,
/// the track, the processes, and where the whole summary is.
fn closing_lines(s: &Summary, path: Option<&Path>) -> Vec<String> {
    let a = &s.accounting;
    let mut lines = vec![if s.healthy {
        "healthy: yes".to_owned()
    } else {
        format!("healthy: NO ({} problem(s))", s.unhealthy.len())
    }];
    lines.extend(s.unhealthy.iter().take(4).map(|u| format!("  - {u}")));
    let lost: Vec<String> = a.lost.iter().map(|(k, v)| format!("{v} {k}")).collect();
    lines.push(format!(
        "frames: {} sent, {} measured, {} estimated, {} lost{}; {}",
        a.sent,
        a.measured,
        a.estimated,
        a.lost.values().sum::<u64>(),
        if lost.is_empty() {
            String::new()
        } else {
            format!(" ({})", lost.join(", "))
        },
        if a.reconciled {
            "every frame accounted for"
        } else {
            "NOT reconciled"
        }
    ));
    let metres = |v: Option<f64>| v.map_or("-".to_owned(), |e| format!("{e:.3} m"));
    lines.push(format!(
        "track: {}, final error {}, RMSE over the last half {}",
        s.final_status.unwrap_or("none"),
        metres(s.final_position_error_m),
        metres(s.rmse_last_half_m)
    ));
    let restarts: u32 = s.processes.iter().map(|p| p.report.restarts).sum();
    let hangs: u32 = s.processes.iter().map(|p| p.report.hangs).sum();
    lines.push(format!(
        "processes: {}, {restarts} restart(s), {hangs} hang(s); CPU {:.0} % of a core",
        s.processes.len(),
        s.cpu_percent_total
    ));
    if !s.scheduling.without_policy.is_empty() {
        lines.push(format!(
            "scheduling: {} without the scheduling they asked for ({})",
            s.scheduling.without_policy.len(),
            s.scheduling
                .without_policy
                .keys()
                .cloned()
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    if let Some(p) = &s.pursuit {
        lines.push(format!(
            "pursuit: closest approach {}, standoff reached: {}",
            metres(p.closest_approach_m),
            if p.reached_standoff { "yes" } else { "no" }
        ));
    }
    lines.push(match path {
        Some(p) => format!("summary: {}", p.display()),
        None => "summary: not written (--summary FILE keeps it)".to_owned(),
    });
    lines
}
