//! The real processes, timed: `emtrack bench` writes a run config derived from the demo's (on a
//! private iceoryx2 prefix and namespace, the demo's files as working directory), starts
//! `emtrack run` on it as a child, waits for every process to report ready, and subscribes
//! itself to the estimates, as a pursuit planner would. Every latency is CLOCK_MONOTONIC on
//! this host: the frame's `publish_ns` (stamped by the bus once the pixels are written) to the
//! moment this subscriber holds the estimate.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use emtrack_bus::event_loop::{EventLoop, Flow, Wake};
use emtrack_bus::{BusConfig, Names, Qos, Receiver, create_node, monotonic_ns, remove_run_files};
use emtrack_msgs::Estimate;
use emtrack_supervisor::scheduling::{self, Policy, Scheduling};
use emtrack_supervisor::{cpu_seconds, cpu_seconds_precise, harness, procfs};
use serde::Serialize;

use emtrack_core::stats::Spread;

/// What a run of the pipeline is asked to do.
pub struct Plan<'a> {
    /// The demo config the bench derives its own from.
    pub base: &'a Path,
    /// Processes to keep from it (the others are removed).
    pub processes: &'a [&'a str],
    /// Camera frame rate, Hz.
    pub frame_rate_hz: f64,
    /// Discarded after readiness (track initialization, page faults, caches).
    pub warmup: Duration,
    /// Measured.
    pub window: Duration,
    /// Applied to the derived run config last (the recorder's run adds its process).
    pub edit: Option<&'a dyn Fn(&mut toml::Table)>,
}

/// Per-process figures over the measurement window.
#[derive(Debug, Clone, Serialize)]
pub struct ProcessFigures {
    /// CPU time over the window / window, % of one core.
    pub cpu_percent: f64,
    /// Resident set at the end of the window, kB.
    pub rss_kb: u64,
    /// Of which shared memory (its share of the run's `/dev/shm`), kB.
    pub rss_shmem_kb: u64,
    /// Growth of the private resident set (heap, stacks, file pages: `VmRSS − RssShmem`) from
    /// the baseline (the window's start; with a remote client, once it has been receiving for
    /// a quarter of the window, at most 10 s) to the window's end, kB: the leak figure.
    pub private_growth_kb: i64,
    /// Growth of the shared-memory pages mapped, kB: first touches of the preallocated iceoryx2
    /// segments as publishers cycle through their sample slots, bounded by the segment sizes.
    pub shmem_growth_kb: i64,
}

/// What one run measured.
#[derive(Debug, Clone, Serialize)]
pub struct RunFigures {
    /// Requested camera rate, Hz.
    pub frame_rate_hz: f64,
    /// Measurement window, s.
    pub window_s: f64,
    /// Frame publish → estimate received here, µs.
    pub latency_us: Spread,
    /// Frame publish → estimate published by the estimator, µs (the pipeline's own work and
    /// two iceoryx2 hops).
    pub in_pipeline_us: Spread,
    /// Estimate published → received here, µs (the last hop).
    pub last_hop_us: Spread,
    /// Estimates answering a measurement that arrived here in the window, per second.
    pub estimates_per_s: f64,
    /// Estimate `seq` gaps seen here (estimates this subscriber missed).
    pub estimates_missed: u64,
    /// Frames the camera published in the window (the span of the measured frame seqs).
    pub window_frames: u64,
    /// Of which the estimates seen here answer (the rest were dropped before the estimator,
    /// or missed by this subscriber: see `estimates_missed`).
    pub window_measured: u64,
    /// `emtrack run`'s summary of the whole run (its `accounting`, counters, ...).
    #[serde(skip)]
    pub summary: serde_json::Value,
    /// Per process.
    pub processes: BTreeMap<String, ProcessFigures>,
    /// `/dev/shm` bytes of the run (the launcher's figure).
    pub shm_bytes: u64,
}

/// The largest share of the frames sent a whole run (warm-up included) may lose, to counted
/// overflows, and still count as keeping up: 1 in 200, the bound the measurement window of a
/// rate is held to as well. At 4 kHz on 2 vCPUs a detector not scheduled for 1.25 ms loses
/// frames; the soak measured 0.33 % (RELIABILITY.md).
pub const MAX_LOSS_RATE: f64 = 5e-3;

impl RunFigures {
    /// The run's frame accounting reconciled (every frame the camera sent is an estimate or a
    /// loss with a cause, from the processes' own counts), and it lost at most
    /// [`MAX_LOSS_RATE`] of them.
    pub fn accounted(&self) -> bool {
        self.accounted_within(MAX_LOSS_RATE)
    }

    /// [`RunFigures::accounted`] with another bound on the share of frames lost.
    pub fn accounted_within(&self, max_loss_rate: f64) -> bool {
        let a = &self.summary["accounting"];
        a["reconciled"] == true
            && a["sent"].as_u64().unwrap_or(0) > 0
            && a["loss_rate"].as_f64().is_some_and(|r| r <= max_loss_rate)
    }

    /// `sent`, `estimated` and the losses, for a line of output.
    pub fn accounting_line(&self) -> String {
        let a = &self.summary["accounting"];
        format!(
            "sent {} estimated {} lost {} (rate {:.2e}) reconciled {}",
            a["sent"],
            a["estimated"],
            a["lost"],
            a["loss_rate"].as_f64().unwrap_or(f64::NAN),
            a["reconciled"]
        )
    }

    /// Frames of the window that no estimate answered, over the window's frames.
    pub fn window_drop_fraction(&self) -> f64 {
        1.0 - self.window_measured as f64 / self.window_frames.max(1) as f64
    }

    /// Every figure as JSON, with the run's frame accounting from the launcher's summary.
    pub fn report(&self) -> serde_json::Value {
        let mut v = serde_json::to_value(self).unwrap_or_default();
        v["accounting"] = self.summary["accounting"].clone();
        v["frames"] = self.summary["frames"].clone();
        v
    }

    /// Frames per second the camera published in the window.
    pub fn window_frame_rate(&self) -> f64 {
        self.window_frames as f64 / self.window_s
    }
}

/// A temp directory removed on drop.
pub struct Scratch(pub PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The bench's run config, its bus, and (when a gateway runs) its vehicle and endpoints.
pub struct Derived {
    /// The config.
    pub config: toml::Table,
    /// Prefix and namespace of the run.
    pub bus: BusConfig,
    /// Target whose estimates are measured.
    pub target: String,
    /// `(vehicle, endpoint)` of the gateway, if kept.
    pub gateway: Option<(String, String)>,
    /// The gateway's authenticated command endpoint, if kept.
    pub command_endpoint: Option<String>,
}

/// Derives the bench's run config from `plan.base`: isolated by the harness, only the plan's
/// processes, the camera at the plan's rate.
pub fn derive(plan: &Plan<'_>, id: &str) -> Result<Derived> {
    let text = std::fs::read_to_string(plan.base)
        .with_context(|| format!("reading {}", plan.base.display()))?;
    let mut config: toml::Table =
        toml::from_str(&text).map_err(|e| anyhow!("{}: {e}", plan.base.display()))?;
    let base_dir = std::fs::canonicalize(plan.base)?
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    if let Some(list) = config.get_mut("process").and_then(|p| p.as_array_mut()) {
        list.retain(|p| {
            p.get("name")
                .and_then(|n| n.as_str())
                .is_some_and(|n| plan.processes.contains(&n))
        });
        if list.len() != plan.processes.len() {
            bail!(
                "{} lacks some of the processes {:?}",
                plan.base.display(),
                plan.processes
            );
        }
    }
    let isolation = harness::isolate(&mut config, &format!("bench_{id}"), &base_dir)?;
    let run = config
        .get_mut("run")
        .and_then(|r| r.as_table_mut())
        .ok_or_else(|| anyhow!("[run] is not a table"))?;
    run.insert("progress".into(), false.into());
    let target = run
        .get("target")
        .and_then(|t| t.as_str())
        .unwrap_or("target0")
        .to_owned();
    process_config(&mut config, "camera")?
        .get_mut("sim")
        .and_then(|s| s.as_table_mut())
        .ok_or_else(|| anyhow!("the camera has no [process.config.sim]"))?
        .extend([
            // The camera flies the script itself: the bench measures the frame path, and a
            // vehicle process would share the two cores without being on it.
            ("pose".to_owned(), "scenario".into()),
            ("frame_rate_hz".to_owned(), plan.frame_rate_hz.into()),
            // The sim emits at most one frame per pose tick.
            (
                "pose_rate_hz".to_owned(),
                plan.frame_rate_hz.max(200.0).into(),
            ),
            // ...and needs the exposure shorter than two pose periods: half a frame period.
            (
                "exposure_us".to_owned(),
                ((0.5e6 / plan.frame_rate_hz).min(5000.0) as i64).into(),
            ),
        ]);
    if plan.processes.contains(&"gateway") {
        let others: Vec<toml::Value> = plan
            .processes
            .iter()
            .filter(|p| **p != "gateway")
            .map(|p| (*p).into())
            .collect();
        process_config(&mut config, "gateway")?.insert("processes".into(), others.into());
    }
    if let Some(edit) = plan.edit {
        edit(&mut config);
    }
    Ok(Derived {
        config,
        bus: isolation.bus,
        target,
        gateway: isolation
            .gateway
            .as_ref()
            .map(|g| (g.vehicle.clone(), g.public.clone())),
        command_endpoint: isolation.gateway.map(|g| g.command),
    })
}

/// The `[process.config]` table of process `name`.
fn process_config<'c>(config: &'c mut toml::Table, name: &str) -> Result<&'c mut toml::Table> {
    harness::process_table(config, name)
        .and_then(|p| p.get_mut("config"))
        .and_then(|c| c.as_table_mut())
        .ok_or_else(|| {
            anyhow!("the base config has no [[process]] `{name}` with a [process.config]")
        })
}

/// A running `emtrack run`, through the harness: stopped and reaped on drop.
pub struct Launch {
    run: harness::Run,
    log_path: PathBuf,
    /// The derived config.
    pub derived: Derived,
    _dir: Scratch,
}

impl Launch {
    /// Writes the config and starts `emtrack run`; returns once every process is ready.
    pub fn start(plan: &Plan<'_>, id: &str) -> Result<Self> {
        Self::start_with(plan, id, |_| {})
    }

    /// Like [`Launch::start`], with `edit` applied to the derived config first.
    pub fn start_with(
        plan: &Plan<'_>,
        id: &str,
        edit: impl FnOnce(&mut toml::Table),
    ) -> Result<Self> {
        let mut derived = derive(plan, id)?;
        edit(&mut derived.config);
        let dir = std::env::temp_dir().join(format!("emtrack_bench_{id}"));
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let scratch = Scratch(dir.clone());
        let log_path = dir.join("run.log");
        let bound = plan.warmup + plan.window + Duration::from_secs(40);
        let run = harness::Run::start(
            &std::env::current_exe()?,
            &derived.config,
            &derived.bus,
            Some(bound.as_secs_f64()),
            &dir,
            Stdio::from(std::fs::File::create(&log_path)?),
        )?;
        let mut launch = Self {
            run,
            log_path,
            derived,
            _dir: scratch,
        };
        if !launch.run.wait_ready(Duration::from_secs(30)) {
            bail!(
                "the pipeline did not come up within 30 s; emtrack run said:\n{}\n{}",
                launch.run.output(),
                launch.log_tail()
            );
        }
        Ok(launch)
    }

    fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log_path).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(20)..].join("\n")
    }

    /// Pids of the pipeline processes, by name.
    pub fn pids(&self) -> BTreeMap<String, u32> {
        self.run.started().map(|(n, p)| (n.to_owned(), p)).collect()
    }

    /// SIGINT, then the summary (bounded wait); an unhealthy run is an error.
    pub fn stop(&mut self) -> Result<serde_json::Value> {
        self.run.interrupt();
        let (status, summary) = self.run.finish(Duration::from_secs(20))?;
        if !status.success() {
            bail!(
                "emtrack run ended with {status}: {}\n{}",
                summary["unhealthy"],
                self.log_tail()
            );
        }
        // Files of the run are the launcher's to remove; this makes sure (no node is left).
        let _ = remove_run_files(&self.derived.bus);
        Ok(summary)
    }
}

/// Runs `plan`, SIGKILLs each of `victims` in turn (each after `settle` seconds of the run,
/// and once its predecessor's replacement is up), and returns how long each took to resume:
/// from its restart to the first estimate answering a measurement published after it, s (the
/// summary's `resume_s`, measured by the launcher from the estimates' own publish stamps).
pub fn restarts(
    plan: &Plan<'_>,
    id: &str,
    victims: &[&str],
    settle: usize,
) -> Result<BTreeMap<String, f64>> {
    let mut launch = Launch::start_with(plan, id, |config| {
        if let Some(run) = config.get_mut("run").and_then(|r| r.as_table_mut()) {
            // Progress events pace the kills.
            run.insert("progress".into(), true.into());
        }
    })?;
    for victim in victims {
        if !launch.run.wait_seconds(settle) {
            bail!(
                "no progress before killing {victim}:\n{}",
                launch.run.output()
            );
        }
        let pid = launch
            .run
            .pid(victim)
            .ok_or_else(|| anyhow!("no process `{victim}` in the run"))?;
        harness::signal(pid, nix::sys::signal::Signal::SIGKILL);
        if launch
            .run
            .wait_restart(victim, Duration::from_secs(10))
            .is_none()
        {
            bail!("{victim} was not restarted:\n{}", launch.run.output());
        }
    }
    launch.run.wait_seconds(settle);
    let summary = launch.stop()?;
    victims
        .iter()
        .map(|v| {
            let resume = summary["processes"]
                .as_array()
                .and_then(|ps| ps.iter().find(|p| p["name"] == *v))
                .and_then(|p| p["resume_s"].as_f64())
                .ok_or_else(|| anyhow!("{v}: estimates never resumed: {}", summary["processes"]))?;
            Ok(((*v).to_owned(), resume))
        })
        .collect()
}

/// `VmRSS` and `RssShmem` of a live process, kB.
pub fn rss_kb(pid: u32) -> Option<(u64, u64)> {
    Some((
        procfs::status_kb(pid, "VmRSS:")?,
        procfs::status_kb(pid, "RssShmem:").unwrap_or(0),
    ))
}

/// The bench subscriber's input and tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Key {
    Estimates,
    Clock,
}

/// Work run beside a measurement window (the remote subscriber), given the run's config.
pub type During<'a> = dyn Fn(&Derived) -> Result<serde_json::Value> + Sync + 'a;

/// Runs `plan` and measures it; `during` runs once the window has started (the remote
/// subscriber of the remote figure), on its own thread.
pub fn measure(
    plan: &Plan<'_>,
    id: &str,
    during: Option<&During<'_>>,
) -> Result<(RunFigures, Option<serde_json::Value>)> {
    let mut launch = Launch::start(plan, id)?;
    let _priority = ConsumerPriority::take_on(&launch.derived.config);
    let names = Names::new(&launch.derived.bus.namespace);
    let node = create_node(&launch.derived.bus, "bench")?;
    let estimates: Receiver<Estimate> =
        Receiver::open(&node, &names.estimate(&launch.derived.target)?, Qos::STREAM)?;
    let (mut latency, mut in_pipeline, mut last_hop) = (Vec::new(), Vec::new(), Vec::new());
    let (mut answered, mut missed, mut last_seq) = (0u64, 0u64, None::<u64>);
    let mut frame_span: Option<(u64, u64)> = None;
    let warm_end = Instant::now() + plan.warmup;
    let window_end = warm_end + plan.window;
    // With a remote client, the memory and CPU baseline waits until it has been connected and
    // receiving for a while: a Zenoh session grows its buffers once when a client connects,
    // which is warm-up, not a leak.
    let baseline_at = warm_end
        + if during.is_some() {
            (plan.window / 4).min(Duration::from_secs(10))
        } else {
            Duration::ZERO
        };
    let mut baseline_instant = None;
    let mut at_start: BTreeMap<String, (f64, i64, i64)> = BTreeMap::new();
    let mut at_end: BTreeMap<String, (f64, u64, u64)> = BTreeMap::new();
    let pids = launch.pids();
    let mut started = false;
    let mut failure = None;
    let derived = &launch.derived;
    let remote = std::thread::scope(|scope| -> Result<Option<serde_json::Value>> {
        let mut remote = None;
        let mut events = EventLoop::new();
        events
            .input(Key::Estimates, estimates.listener())
            .tick(Key::Clock, Duration::from_millis(50))?;
        events.run(|wake| {
            let now = Instant::now();
            if !started && now >= warm_end {
                started = true;
                if let Some(f) = during {
                    remote = Some(scope.spawn(move || {
                        // The remote client or flooder it starts is not on the hot path: it
                        // must not inherit the subscriber's real-time policy.
                        let _ = scheduling::take_on(&Scheduling::default());
                        f(derived)
                    }));
                }
            }
            if baseline_instant.is_none() && now >= baseline_at {
                baseline_instant = Some(now);
                for (name, pid) in &pids {
                    let cpu = process_cpu_s(*pid);
                    let (rss, shm) = rss_kb(*pid).unwrap_or((0, 0));
                    at_start.insert(name.clone(), (cpu, rss as i64, shm as i64));
                }
            }
            if let Wake::Input(_) = wake {
                let counting = started && now < window_end;
                let r = estimates.drain(|e| {
                    let received = monotonic_ns();
                    if let Some(s) = last_seq
                        && e.seq > s + 1
                        && counting
                    {
                        missed += e.seq - s - 1;
                    }
                    last_seq = Some(e.seq);
                    if !counting || e.measurement_seq == u64::MAX || e.frame_publish_ns == 0 {
                        return;
                    }
                    answered += 1;
                    let m = e.measurement_seq;
                    frame_span = Some(frame_span.map_or((m, m), |(a, b)| (a.min(m), b.max(m))));
                    let us = |a: u64, b: u64| a.saturating_sub(b) as f64 / 1e3;
                    latency.push(us(received, e.frame_publish_ns));
                    in_pipeline.push(us(e.publish_ns, e.frame_publish_ns));
                    last_hop.push(us(received, e.publish_ns));
                });
                if let Err(e) = r {
                    failure = Some(anyhow!("reading estimates: {e}"));
                    return Flow::Stop;
                }
            }
            if now >= window_end {
                for (name, pid) in &pids {
                    let cpu = process_cpu_s(*pid);
                    let (rss, shm) = rss_kb(*pid).unwrap_or((0, 0));
                    at_end.insert(name.clone(), (cpu, rss, shm));
                }
                return Flow::Stop;
            }
            Flow::Continue
        })?;
        match remote {
            Some(handle) => {
                Ok(Some(handle.join().map_err(|_| {
                    anyhow!("the remote subscriber panicked")
                })??))
            }
            None => Ok(None),
        }
    })?;
    if let Some(e) = failure {
        return Err(e);
    }
    drop(estimates);
    drop(node);
    let summary = launch.stop()?;
    let window_s = plan.window.as_secs_f64();
    // CPU and memory are measured from the baseline to the window's end.
    let baseline_s =
        baseline_instant.map_or(window_s, |b| (window_end - b).as_secs_f64().max(1e-3));
    let processes = at_end
        .iter()
        .map(|(name, (cpu1, rss1, shm))| {
            let (cpu0, rss0, shm0) = at_start.get(name).copied().unwrap_or((f64::NAN, 0, 0));
            let (rss1, shm1) = (*rss1 as i64, *shm as i64);
            (
                name.clone(),
                ProcessFigures {
                    cpu_percent: 100.0 * (cpu1 - cpu0) / baseline_s,
                    rss_kb: rss1 as u64,
                    rss_shmem_kb: shm1 as u64,
                    private_growth_kb: (rss1 - shm1) - (rss0 - shm0),
                    shmem_growth_kb: shm1 - shm0,
                },
            )
        })
        .collect();
    Ok((
        RunFigures {
            frame_rate_hz: plan.frame_rate_hz,
            window_s,
            latency_us: Spread::of(&latency),
            in_pipeline_us: Spread::of(&in_pipeline),
            last_hop_us: Spread::of(&last_hop),
            estimates_per_s: answered as f64 / window_s,
            estimates_missed: missed,
            window_frames: frame_span.map_or(0, |(a, b)| b - a + 1),
            window_measured: answered,
            shm_bytes: summary["shm_bytes"].as_u64().unwrap_or(0),
            summary,
            processes,
        },
        remote,
    ))
}

/// The bench's subscriber stands in for a consumer of the estimates on the hot path (a pursuit
/// planner): where the run's estimator is real-time, it runs real-time too, just below it, as
/// such a consumer would be deployed; otherwise its latency figure would measure its own wait
/// for the fair scheduler, not the pipeline. Back on the fair scheduler when dropped.
struct ConsumerPriority(bool);

impl ConsumerPriority {
    fn take_on(config: &toml::Table) -> Self {
        let estimator = config
            .get("run")
            .and_then(|r| r.get("estimator"))
            .and_then(|e| e.as_str())
            .unwrap_or("estimator");
        let Some(p) = config
            .get("process")
            .and_then(|p| p.as_array())
            .into_iter()
            .flatten()
            .filter_map(|p| p.as_table())
            .find(|p| p.get("name").and_then(|n| n.as_str()) == Some(estimator))
        else {
            return Self(false);
        };
        let policy = match p.get("sched").and_then(|s| s.as_str()) {
            Some("fifo") => Policy::Fifo,
            Some("rr") => Policy::Rr,
            _ => return Self(false),
        };
        let priority = p
            .get("priority")
            .and_then(|v| v.as_integer())
            .unwrap_or(2)
            .clamp(2, 99) as u8
            - 1;
        let refused = scheduling::take_on(&Scheduling {
            policy,
            priority,
            ..Scheduling::default()
        });
        for r in &refused {
            tracing::warn!(
                "the bench's subscriber stays on the fair scheduler: `{}` refused: {}",
                r.setting,
                r.reason
            );
        }
        Self(refused.is_empty())
    }
}

impl Drop for ConsumerPriority {
    fn drop(&mut self) {
        if self.0 {
            // Back to `other`: always allowed.
            let _ = scheduling::take_on(&Scheduling::default());
        }
    }
}

/// A process's CPU time for a window's figure: the scheduler's exact account where the kernel
/// keeps it, else the tick-sampled one.
fn process_cpu_s(pid: u32) -> f64 {
    cpu_seconds_precise(pid)
        .or_else(|| cpu_seconds(pid))
        .unwrap_or(f64::NAN)
}
