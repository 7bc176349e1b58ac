//! The real processes, timed: `emtrack bench` writes a run config derived from the demo's (on a
//! private iceoryx2 prefix and namespace, the demo's files as working directory), starts
//! `emtrack run` on it as a child, waits for every process to report ready, and subscribes
//! itself to the estimates, as a pursuit planner would. Every latency is CLOCK_MONOTONIC on
//! this host: the frame's `publish_ns` (stamped by the bus once the pixels are written) to the
//! moment this subscriber holds the estimate.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use emtrack_bus::event_loop::{self, Flow, Input, Wake};
use emtrack_bus::{BusConfig, Names, Qos, Receiver, create_node, monotonic_ns, remove_run_files};
use emtrack_msgs::Estimate;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use serde::Serialize;

use crate::measure::Spread;
use crate::run::cpu_seconds;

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
    /// `emtrack run`'s summary of the whole run (frames, frames_dropped, measurements, ...).
    #[serde(skip)]
    pub summary: serde_json::Value,
    /// Per process.
    pub processes: BTreeMap<String, ProcessFigures>,
    /// `/dev/shm` bytes of the run (the launcher's figure).
    pub shm_bytes: u64,
}

impl RunFigures {
    fn count(&self, key: &str) -> u64 {
        self.summary[key].as_u64().unwrap_or(0)
    }

    /// Every frame is a measurement or a counted drop.
    pub fn accounted(&self) -> bool {
        let frames = self.count("frames");
        frames > 0 && self.count("measurements") + self.count("frames_dropped") == frames
    }

    /// Frames of the window that no estimate answered, over the window's frames.
    pub fn window_drop_fraction(&self) -> f64 {
        1.0 - self.window_measured as f64 / self.window_frames.max(1) as f64
    }

    /// Every figure as JSON, with the run's frame accounting from the launcher's summary.
    pub fn report(&self) -> serde_json::Value {
        let mut v = serde_json::to_value(self).unwrap_or_default();
        for key in ["frames", "frames_dropped", "measurements"] {
            v[key] = self.summary[key].clone();
        }
        v
    }

    /// Frames per second the camera published in the window.
    pub fn window_frame_rate(&self) -> f64 {
        self.window_frames as f64 / self.window_s
    }
}

/// A temp directory removed on drop.
struct Scratch(PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A free TCP port on loopback (bound, then released for the gateway to bind).
fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// The table of process `name` in `config`.
fn process_table<'c>(config: &'c mut toml::Table, name: &str) -> Result<&'c mut toml::Table> {
    config
        .get_mut("process")
        .and_then(|p| p.as_array_mut())
        .and_then(|ps| {
            ps.iter_mut()
                .filter_map(|p| p.as_table_mut())
                .find(|p| p.get("name").and_then(|n| n.as_str()) == Some(name))
        })
        .and_then(|p| p.get_mut("config"))
        .and_then(|c| c.as_table_mut())
        .ok_or_else(|| {
            anyhow!("the base config has no [[process]] `{name}` with a [process.config]")
        })
}

/// The bench's run config, its bus, and (when a gateway runs) its vehicle and public endpoint.
pub struct Derived {
    /// The TOML text.
    pub text: String,
    /// Prefix and namespace of the run.
    pub bus: BusConfig,
    /// Target whose estimates are measured.
    pub target: String,
    /// `(vehicle, endpoint)` of the gateway, if kept.
    pub gateway: Option<(String, String)>,
    /// The gateway's authenticated command endpoint, if kept.
    pub command_endpoint: Option<String>,
}

/// Derives the bench's run config from `plan.base`.
pub fn derive(plan: &Plan<'_>, id: &str) -> Result<Derived> {
    let text = std::fs::read_to_string(plan.base)
        .with_context(|| format!("reading {}", plan.base.display()))?;
    let mut config: toml::Table =
        toml::from_str(&text).map_err(|e| anyhow!("{}: {e}", plan.base.display()))?;
    let base_dir = std::fs::canonicalize(plan.base)?
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    let bus = BusConfig {
        iceoryx2_prefix: format!("emtrack_bench_{id}_"),
        namespace: format!("bench{id}"),
    };
    let run = config
        .entry("run")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()))
        .as_table_mut()
        .ok_or_else(|| anyhow!("[run] is not a table"))?;
    run.insert("iceoryx2_prefix".into(), bus.iceoryx2_prefix.clone().into());
    run.insert("namespace".into(), bus.namespace.clone().into());
    run.insert("working_dir".into(), base_dir.display().to_string().into());
    run.insert("progress".into(), false.into());
    let target = run
        .get("target")
        .and_then(|t| t.as_str())
        .unwrap_or("target0")
        .to_owned();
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
    process_table(&mut config, "camera")?
        .get_mut("sim")
        .and_then(|s| s.as_table_mut())
        .ok_or_else(|| anyhow!("the camera has no [process.config.sim]"))?
        .extend([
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
    let mut gateway = None;
    let mut command_endpoint = None;
    if plan.processes.contains(&"gateway") {
        let (public, command) = (free_port()?, free_port()?);
        let g = process_table(&mut config, "gateway")?;
        let vehicle = format!("bench{id}");
        g.insert("vehicle".into(), vehicle.clone().into());
        let others: Vec<toml::Value> = plan
            .processes
            .iter()
            .filter(|p| **p != "gateway")
            .map(|p| (*p).into())
            .collect();
        g.insert("processes".into(), others.into());
        let listen = |port: u16| -> toml::Value {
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
        let link = g
            .get_mut("command")
            .and_then(|v| v.as_table_mut())
            .ok_or_else(|| anyhow!("the gateway has no [process.config.command]"))?;
        link.insert("endpoint".into(), format!("tcp/127.0.0.1:{command}").into());
        link.get_mut("zenoh")
            .and_then(|v| v.as_table_mut())
            .ok_or_else(|| anyhow!("the gateway has no [process.config.command.zenoh]"))?
            .insert("set".into(), listen(command));
        gateway = Some((vehicle, format!("tcp/127.0.0.1:{public}")));
        command_endpoint = Some(format!("tcp/127.0.0.1:{command}"));
    }
    Ok(Derived {
        text: toml::to_string(&config)?,
        bus,
        target,
        gateway,
        command_endpoint,
    })
}

/// A running `emtrack run`, stopped (SIGINT, then SIGKILL) and reaped on drop.
pub struct Launch {
    child: Child,
    lines: mpsc::Receiver<String>,
    pids: BTreeMap<String, u32>,
    summary_path: PathBuf,
    log_path: PathBuf,
    /// The derived config.
    pub derived: Derived,
    _dir: Scratch,
}

impl Launch {
    /// Writes the config and starts `emtrack run`; returns once every process is ready.
    pub fn start(plan: &Plan<'_>, id: &str) -> Result<Self> {
        let derived = derive(plan, id)?;
        let dir = std::env::temp_dir().join(format!("emtrack_bench_{id}"));
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let scratch = Scratch(dir.clone());
        let config_path = dir.join("run.toml");
        std::fs::write(&config_path, &derived.text)?;
        let summary_path = dir.join("summary.json");
        let log_path = dir.join("run.log");
        let bound = plan.warmup + plan.window + Duration::from_secs(40);
        let mut child = Command::new(std::env::current_exe()?)
            .arg("run")
            .arg(&config_path)
            .arg("--duration")
            .arg(bound.as_secs_f64().to_string())
            .arg("--summary")
            .arg(&summary_path)
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&log_path)?)
            .spawn()
            .context("starting emtrack run")?;
        let stdout = child.stdout.take().context("piped stdout")?;
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut launch = Self {
            child,
            lines,
            pids: BTreeMap::new(),
            summary_path,
            log_path,
            derived,
            _dir: scratch,
        };
        let want = format!("all {} processes ready", plan.processes.len());
        let end = Instant::now() + Duration::from_secs(30);
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match launch.lines.recv_timeout(left) {
                Ok(line) => {
                    if let Some(rest) = line.strip_prefix("started ")
                        && let Some((name, pid)) = rest.split_once(" pid=")
                        && let Ok(pid) = pid.trim().parse()
                    {
                        launch.pids.insert(name.to_owned(), pid);
                    }
                    if line.contains(&want) {
                        return Ok(launch);
                    }
                }
                Err(_) => bail!(
                    "the pipeline did not come up within 30 s; emtrack run said:\n{}",
                    launch.log_tail()
                ),
            }
        }
    }

    fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log_path).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(20)..].join("\n")
    }

    /// Pids of the pipeline processes, by name.
    pub fn pids(&self) -> &BTreeMap<String, u32> {
        &self.pids
    }

    /// SIGINT, then the summary (bounded wait).
    pub fn stop(&mut self) -> Result<serde_json::Value> {
        let _ = kill(Pid::from_raw(self.child.id() as i32), Signal::SIGINT);
        let end = Instant::now() + Duration::from_secs(20);
        loop {
            if let Some(status) = self.child.try_wait()? {
                if !status.success() {
                    bail!("emtrack run ended with {status}:\n{}", self.log_tail());
                }
                break;
            }
            if Instant::now() > end {
                bail!("emtrack run did not stop within 20 s of SIGINT");
            }
            // The launcher's own shutdown has no event to wait on from here but its exit.
            std::thread::sleep(Duration::from_millis(20));
        }
        let text = std::fs::read_to_string(&self.summary_path)
            .with_context(|| format!("reading {}", self.summary_path.display()))?;
        // Files of the run are the launcher's to remove; this makes sure (no node is left).
        let _ = remove_run_files(&self.derived.bus);
        Ok(serde_json::from_str(&text)?)
    }
}

impl Drop for Launch {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = kill(Pid::from_raw(self.child.id() as i32), Signal::SIGINT);
            let end = Instant::now() + Duration::from_secs(10);
            while matches!(self.child.try_wait(), Ok(None)) && Instant::now() < end {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// `VmRSS` and `RssShmem` of a live process, kB.
pub fn rss_kb(pid: u32) -> Option<(u64, u64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse::<u64>().ok())
    };
    Some((field("VmRSS:")?, field("RssShmem:").unwrap_or(0)))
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
    let pids = launch.pids().clone();
    let mut started = false;
    let mut failure = None;
    let derived = &launch.derived;
    let remote = std::thread::scope(|scope| -> Result<Option<serde_json::Value>> {
        let mut remote = None;
        event_loop::run(
            &[Input {
                listener: estimates.listener(),
                deadline: None,
            }],
            &[Duration::from_millis(50)],
            |wake| {
                let now = Instant::now();
                if !started && now >= warm_end {
                    started = true;
                    if let Some(f) = during {
                        remote = Some(scope.spawn(move || f(derived)));
                    }
                }
                if baseline_instant.is_none() && now >= baseline_at {
                    baseline_instant = Some(now);
                    for (name, pid) in &pids {
                        let cpu = cpu_seconds(*pid).unwrap_or(f64::NAN);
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
                        let cpu = cpu_seconds(*pid).unwrap_or(f64::NAN);
                        let (rss, shm) = rss_kb(*pid).unwrap_or((0, 0));
                        at_end.insert(name.clone(), (cpu, rss, shm));
                    }
                    return Flow::Stop;
                }
                Flow::Continue
            },
        )?;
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
