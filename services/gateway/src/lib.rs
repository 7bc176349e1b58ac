//! The gateway: the vehicle's face to the network.
//!
//! It subscribes locally (iceoryx2) to the estimates and to the status of every pipeline
//! process, and republishes them on Zenoh:
//!
//! | key | what |
//! |---|---|
//! | `emtrack/<vehicle>/<target>/estimate` | estimates, JSON (`application/json`); a get returns the latest |
//! | `emtrack/<vehicle>/<target>/estimate/bincode` | the same, bincode (`application/octet-stream;emtrack.Estimate.v1`) |
//! | `emtrack/<vehicle>/<process>/status` (`/bincode`) | each process's status, JSON and bincode |
//! | `emtrack/<vehicle>/alive/<process>` | liveliness token, present while that process runs |
//! | `emtrack/<vehicle>/health` | queryable: every process, alive or not, with its last status |
//! | `emtrack/<vehicle>/config` | queryable: the running configuration |
//! | `emtrack/<vehicle>/<target>/command` | queryable for operator commands: see below |
//! | `emtrack/<vehicle>/<sensor>/truth` (`/bincode`) | a simulated run's truth, one per frame, just before the estimate of that frame (a real flight has none) |
//! | `<domain>/<namespace>/<target>/pose/…`, `…/odom/…`, `<namespace>/<vehicle>/cmd_vel/…`, `tf/…`, `diagnostics/…` | with a `[ros2]` table: ROS 2 topics in rmw_zenoh's layout, CDR, with their liveliness tokens under `@ros2_lv/<domain>/…` ([`ros2`], docs/ros2.md) |
//! | `emtrack/<vehicle>/<sensor>/patch` | the detector's low-rate image patches (crop or thumbnail), bincode (`…;emtrack.ImagePatch.v1`); full frames never leave the vehicle |
//!
//! Estimates go out express, at real-time priority, dropped under congestion: a slow or lost
//! remote link must never hold up the vehicle.
//!
//! **Who may do what.** Everything above is on the *public* session, open to any peer:
//! reading needs no credentials, and its access control (`config/zenoh/vehicle.json5`) drops
//! every put, delete, queryable and liveliness token a connecting peer declares, so no peer can
//! publish into what other subscribers of the vehicle read. Commands (reset the track, set the prior range or the noise
//! levels) are served only on a second, *command* session, which requires Zenoh user/password
//! authentication on every link and applies an access-control list (only the users it lists
//! may query the command key). A command sent on the public session gets an error reply
//! naming the command endpoint, and is logged and counted. Commands are size-limited, parsed
//! strictly, rate-limited, forwarded to the estimator over iceoryx2 and answered with the
//! estimator's own acknowledgement.

//!
//! The decisions (liveliness, health, rate limiting, command bookkeeping) are in [`state`],
//! unit-tested without a transport; what it answers is in [`queryables`], what it publishes in
//! [`outlets`] (emtrack's encodings) and [`ros2`] (ROS 2's); [`Gateway`] is the loop that moves
//! samples between the transports and carries the decisions out.

#![forbid(unsafe_code)]

pub mod outlets;
pub mod queryables;
pub mod ros2;
pub mod state;

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::{Arc, PoisonError};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};
use emtrack_bus::event_loop::{Flow, Wake};
use emtrack_bus::service::{Context, Service, Sources};
use emtrack_bus::{BusConfig, Qos, Receiver, Sampler, Sender, StatusReporter};
use emtrack_msgs::Failures;
use emtrack_msgs::counters::gateway::Gateway as Counters;
use emtrack_msgs::{
    CommandAck, Estimate, ImagePatch, SensorPose, Status, TrackerCommand, Truth, VelocityCommand,
};
use emtrack_remote::Keys;
pub use emtrack_remote::ZenohSession;
use serde::Deserialize;
use state::{Admission, CommandDesk, Liveliness};
use zenoh::query::Query;

use outlets::ZenohOut;
use queryables::{Answers, CommandLink, reply_err, reply_json};

/// The authenticated command link.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandLinkConfig {
    /// Its session (must configure `transport/auth/usrpwd` and `access_control`).
    pub zenoh: ZenohSession,
    /// Where remote operators connect (named in the refusal on the public session).
    pub endpoint: String,
    /// How long to wait for the estimator's acknowledgement, ms.
    #[serde(default = "default_timeout")]
    pub timeout_ms: u64,
    /// Commands accepted per second (a burst of as many is allowed); more are refused.
    #[serde(default = "default_rate")]
    pub max_per_second: f64,
}

fn default_timeout() -> u64 {
    500
}
fn default_rate() -> f64 {
    5.0
}

/// The gateway's configuration.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GatewayConfig {
    /// iceoryx2 prefix and namespace.
    #[serde(default)]
    pub bus: BusConfig,
    /// Vehicle name in the Zenoh keys.
    #[serde(default = "emtrack_bus::names::defaults::vehicle")]
    pub vehicle: String,
    /// Target whose estimates are forwarded.
    #[serde(default = "emtrack_bus::names::defaults::target")]
    pub target: String,
    /// Sensor whose pose is forwarded (for a remote planner).
    #[serde(default = "emtrack_bus::names::defaults::sensor")]
    pub sensor: String,
    /// Rate of the forwarded pose, Hz (the local stream runs at 200 Hz).
    #[serde(default = "default_pose_rate")]
    pub pose_rate_hz: f64,
    /// Pipeline processes whose status and liveliness are forwarded.
    #[serde(default)]
    pub processes: Vec<String>,
    /// A process silent for this long (no status) loses its liveliness token, ms.
    #[serde(default = "default_liveness")]
    pub liveness_timeout_ms: u64,
    /// The public (read-only) session.
    #[serde(default)]
    pub zenoh: ZenohSession,
    /// The authenticated command session; none disables commands.
    pub command: Option<CommandLinkConfig>,
    /// ROS 2 topics on the public session (rmw_zenoh's layout); none publishes none.
    pub ros2: Option<ros2::Ros2Config>,
}

impl GatewayConfig {
    /// Checks what can be checked before anything is opened, with relative paths resolved
    /// against `dir`: both Zenoh configs load, the rates are positive (for `emtrack run
    /// --check`, and before the gateway starts).
    pub fn check(&self, dir: &Path) -> Result<()> {
        self.zenoh.config(dir).context("[zenoh]")?;
        if let Some(link) = &self.command {
            link.zenoh.config(dir).context("[command.zenoh]")?;
            anyhow::ensure!(
                link.max_per_second.is_finite() && link.max_per_second > 0.0,
                "`command.max_per_second` must be > 0, got {}",
                link.max_per_second
            );
        }
        if let Some(r) = &self.ros2 {
            r.check(&self.target).context("[ros2]")?;
        }
        anyhow::ensure!(
            self.pose_rate_hz.is_finite() && self.pose_rate_hz > 0.0,
            "`pose_rate_hz` must be > 0, got {}",
            self.pose_rate_hz
        );
        Ok(())
    }
}

fn default_pose_rate() -> f64 {
    20.0
}
fn default_liveness() -> u64 {
    2500
}

/// Whether process `pid` exists (a zombie counts until it is reaped).
fn pid_alive(pid: u32) -> bool {
    // Signal 0 checks existence without a file read per process per tick. An exited child of
    // the launcher is reaped the moment it exits (the launcher waits on SIGCHLD).
    i32::try_from(pid).is_ok_and(|p| {
        p > 0
            && !matches!(
                nix::sys::signal::kill(nix::unistd::Pid::from_raw(p), None),
                Err(nix::errno::Errno::ESRCH)
            )
    })
}

/// The gateway's iceoryx2 ports.
pub struct Ports {
    estimates: Receiver<Estimate>,
    statuses: Vec<Receiver<Status>>,
    commands: Sender<TrackerCommand>,
    acks: Receiver<CommandAck>,
    poses: Sampler<SensorPose>,
    /// The simulator's truth, when the run has one (a real camera publishes none).
    truths: Sampler<Truth>,
    patches: Receiver<ImagePatch>,
    /// The planner's commands, read only to republish them on ROS 2.
    planner_commands: Option<Receiver<VelocityCommand>>,
}

/// The gateway's loop sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// Estimates arrived (the pose and truth are drained with them).
    Estimates,
    /// The estimator answered a command.
    Acks,
    /// Image patches arrived.
    Patches,
    /// The planner's commands (for ROS 2).
    PlannerCommands,
    /// The status of watched process `i`.
    Status(usize),
    /// Liveliness, health and the command link: 20 Hz.
    Housekeeping,
    /// The ROS 2 diagnostics: 1 Hz.
    Diagnostics,
}

/// What the gateway's loop counts of failures, by kind (each counted, the first logged).
#[derive(Debug, Default)]
struct Failed {
    puts: Failures,
    tokens: Failures,
    forwards: Failures,
    reads: Failures,
}

/// The gateway process.
pub struct Gateway {
    vehicle: String,
    keys: Keys,
    public: zenoh::Session,
    out: ZenohOut,
    ros2: Option<ros2::Ros2Out>,
    answers: Arc<Answers>,
    _queryables: queryables::Public,
    command_link: Option<CommandLink>,
    desk: CommandDesk<Query>,
    command_key: String,
    liveliness: Liveliness,
    /// Whether what the health answer is made of (a status, a token) changed since it was
    /// stored: rebuilding it allocates per process and per counter, and housekeeping runs at
    /// 20 Hz while statuses come at about 1 Hz per process.
    health_changed: bool,
    tokens: Vec<Option<zenoh::liveliness::LivelinessToken>>,
    _own_token: zenoh::liveliness::LivelinessToken,
    counters: Counters,
    failed: Failed,
}

impl Service for Gateway {
    type Config = GatewayConfig;
    type Ports = Ports;
    type Key = Key;
    const NAME: &'static str = "gateway";
    const ABOUT: &'static str =
        "emtrack gateway: estimates, status and liveliness on Zenoh; authenticated commands";

    fn bus(config: &Self::Config) -> &BusConfig {
        &config.bus
    }

    fn check(config: &Self::Config, dir: &Path) -> Result<()> {
        config.check(dir)
    }

    fn open(config: Self::Config, cx: &Context<'_>) -> Result<(Ports, Self)> {
        let (n, node) = (cx.names, cx.node);
        let ros2 = config.ros2.as_ref().filter(|r| r.enabled);
        let ports = Ports {
            estimates: Receiver::open(node, &n.estimate(&config.target)?, Qos::STREAM)?,
            statuses: config
                .processes
                .iter()
                .map(|p| Receiver::open(node, &n.status(p)?, Qos::LATEST))
                .collect::<emtrack_bus::Result<_>>()?,
            commands: Sender::open(node, &n.command(&config.target)?, Qos::LATEST)?,
            acks: Receiver::open(node, &n.command_ack(&config.target)?, Qos::LATEST)?,
            poses: Sampler::open(node, &n.pose(&config.sensor)?, Qos::POSE)?,
            truths: Sampler::open(node, &n.truth(&config.sensor)?, Qos::STREAM)?,
            patches: Receiver::open(node, &n.patch(&config.sensor)?, Qos::PATCH)?,
            planner_commands: match ros2 {
                Some(r) => Some(Receiver::open(node, &n.cmd_vel(&r.vehicle)?, Qos::LATEST)?),
                None => None,
            },
        };
        let keys = Keys::new(&config.vehicle);
        let public = config
            .zenoh
            .open()
            .context("opening the public Zenoh session")?;
        let out = ZenohOut::declare(
            &public,
            &keys,
            &config.target,
            &config.sensor,
            config.pose_rate_hz,
            &config.processes,
        )?;
        let ros2 = match ros2 {
            Some(r) => Some(
                ros2::Ros2Out::declare(&public, r, &config.target, &config.sensor)
                    .context("declaring the ROS 2 topics")?,
            ),
            None => None,
        };
        let liveliness = Liveliness::new(
            &config.processes,
            Duration::from_millis(config.liveness_timeout_ms),
        );
        let answers = Arc::new(Answers::new(liveliness.health(&config.vehicle)));
        // The run's whole configuration when the launcher started it, else this process's.
        let running_config = std::env::var_os("EMTRACK_RUN_CONFIG")
            .map(PathBuf::from)
            .unwrap_or_else(|| cx.config_path.to_owned());
        let config_text = std::fs::read_to_string(&running_config)
            .with_context(|| format!("reading {}", running_config.display()))?;
        let command_endpoint = config
            .command
            .as_ref()
            .map_or("(commands disabled)".to_owned(), |c| c.endpoint.clone());
        let queryables = queryables::Public::declare(
            &public,
            &keys,
            &config.target,
            &answers,
            config_text,
            command_endpoint,
        )?;
        let own_token = emtrack_remote::declare_token(&public, &keys.alive(cx.name))
            .context("declaring the gateway's liveliness token")?;
        let command_link = match &config.command {
            Some(link) => Some(CommandLink::open(link, &keys, &config.target)?),
            None => None,
        };
        let (timeout, rate) = config.command.as_ref().map_or(
            (Duration::from_millis(default_timeout()), default_rate()),
            |c| (Duration::from_millis(c.timeout_ms), c.max_per_second),
        );
        tracing::info!(vehicle = %config.vehicle, target = %config.target, commands = command_link.is_some(), "gateway up");
        Ok((
            ports,
            Self {
                command_key: keys.command(&config.target),
                tokens: config.processes.iter().map(|_| None).collect(),
                vehicle: config.vehicle,
                keys,
                public,
                out,
                ros2,
                answers,
                _queryables: queryables,
                command_link,
                desk: CommandDesk::new(rate, timeout, Instant::now()),
                liveliness,
                health_changed: false,
                _own_token: own_token,
                counters: Counters::default(),
                failed: Failed::default(),
            },
        ))
    }

    fn sources<'p>(
        ports: &'p Ports,
        sources: &mut Sources<'_, 'p, Key>,
    ) -> emtrack_bus::Result<()> {
        sources.input(Key::Estimates, ports.estimates.listener());
        sources.input(Key::Acks, ports.acks.listener());
        sources.input(Key::Patches, ports.patches.listener());
        if let Some(c) = &ports.planner_commands {
            sources.input(Key::PlannerCommands, c.listener());
        }
        for (i, s) in ports.statuses.iter().enumerate() {
            sources.input(Key::Status(i), s.listener());
        }
        sources.tick(Key::Housekeeping, Duration::from_millis(50))?;
        sources.tick(Key::Diagnostics, Duration::from_secs(1))
    }

    fn wake(&mut self, ports: &Ports, wake: Wake<Key>, _status: &StatusReporter) -> Result<Flow> {
        let now = Instant::now();
        match wake {
            Wake::Input(Key::Estimates) => self.estimates(ports, now),
            Wake::Input(Key::Patches) => self.patches(ports),
            Wake::Input(Key::PlannerCommands) => self.planner_commands(ports),
            Wake::Input(Key::Acks) => self.acks(ports),
            Wake::Input(Key::Status(i)) => self.statuses(ports, i, now),
            Wake::Tick(Key::Housekeeping) => self.housekeeping(ports, now),
            Wake::Tick(Key::Diagnostics) => self.diagnostics(),
            _ => {}
        }
        Ok(Flow::Continue)
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        Counters {
            commands_applied: self.desk.applied,
            commands_refused: self.desk.refused,
            commands_rate_limited: self.desk.rate_limited,
            commands_unauthenticated: self.answers.refused_public.load(Ordering::Relaxed),
            replies_failed: self.answers.failures.get(),
            puts_failed: self.failed.puts.count,
            tokens_failed: self.failed.tokens.count,
            commands_not_forwarded: self.failed.forwards.count,
            reads_failed: self.failed.reads.count,
            ..self.counters
        }
        .list()
        .to_vec()
    }
}

impl Gateway {
    /// The estimates, and before them the decimated pose (for remote planners) and the truth
    /// (a frame's truth goes out before the estimate answering it, on the same session and
    /// priority, so a remote scorer has it when the estimate arrives).
    fn estimates(&mut self, ports: &Ports, now: Instant) {
        let mut latest_pose = None;
        let drained = ports.poses.drain(|p| latest_pose = Some(*p));
        self.failed.reads.check("reading poses", drained);
        if let Some(p) = latest_pose
            && self.out.pose_due(now)
        {
            self.failed
                .puts
                .check("pose not published", self.out.pose(&p));
            if let Some(ros2) = self.ros2.as_mut()
                && self
                    .failed
                    .puts
                    .check("ROS 2 transform not published", ros2.sensor_pose(&p))
                    .is_some()
            {
                self.counters.ros2_transforms += 1;
            }
        }
        let (out, failed, counters) = (&self.out, &mut self.failed, &mut self.counters);
        let drained = ports.truths.drain(|t| {
            if failed
                .puts
                .check("truth not published", out.truth(t))
                .is_some()
            {
                counters.truths += 1;
            }
        });
        failed.reads.check("reading truth", drained);
        let (answers, ros2) = (&self.answers, &mut self.ros2);
        let drained = ports.estimates.drain(|e| {
            if let Some((json, bincode)) =
                failed.puts.check("estimate not published", out.estimate(e))
            {
                counters.estimates += 1;
                if let Ok(mut l) = answers.latest_json.lock() {
                    *l = Some(json);
                }
                if let Ok(mut l) = answers.latest_bincode.lock() {
                    *l = Some(bincode);
                }
            }
            if let Some(ros2) = ros2.as_mut() {
                match failed
                    .puts
                    .check("ROS 2 estimate not published", ros2.estimate(e))
                {
                    Some(true) => counters.ros2_estimates += 1,
                    Some(false) => counters.ros2_no_state += 1,
                    None => {}
                }
            }
        });
        failed.reads.check("reading estimates", drained);
    }

    fn patches(&mut self, ports: &Ports) {
        let (out, failed, counters) = (&self.out, &mut self.failed, &mut self.counters);
        let drained =
            ports.patches.drain(
                |p| match failed.puts.check("patch not published", out.patch(p)) {
                    Some(true) => counters.patches += 1,
                    Some(false) => counters.patches_refused += 1,
                    None => {}
                },
            );
        failed.reads.check("reading image patches", drained);
    }

    fn planner_commands(&mut self, ports: &Ports) {
        let (Some(receiver), Some(ros2)) = (&ports.planner_commands, self.ros2.as_mut()) else {
            return;
        };
        let (failed, counters) = (&mut self.failed, &mut self.counters);
        let drained = receiver.drain(|c| {
            if failed
                .puts
                .check("ROS 2 command not published", ros2.command(c))
                .is_some()
            {
                counters.ros2_commands += 1;
            }
        });
        failed.reads.check("reading planner commands", drained);
    }

    fn acks(&mut self, ports: &Ports) {
        let (desk, answers, key) = (&mut self.desk, &self.answers, &self.command_key);
        let drained = ports.acks.drain(|a| {
            if let Some((query, reply)) = desk.on_ack(a) {
                reply_json(&query, key, &reply, &answers.failures);
            }
        });
        self.failed.reads.check("reading command answers", drained);
    }

    /// The statuses of watched process `i`: forwarded, and its liveliness token declared when
    /// it comes up.
    fn statuses(&mut self, ports: &Ports, i: usize, now: Instant) {
        let mut heard = Vec::new();
        let drained = ports.statuses[i].drain(|s| heard.push(*s));
        self.failed.reads.check("reading statuses", drained);
        for s in &heard {
            self.counters.statuses += 1;
            self.failed
                .puts
                .check("status not published", self.out.status(i, s));
            self.health_changed = true;
            if !self.liveliness.on_status(i, s, now, pid_alive) {
                continue;
            }
            let name = self.liveliness.name(i).to_owned();
            match emtrack_remote::declare_token(&self.public, &self.keys.alive(&name)) {
                Ok(t) => {
                    self.counters.tokens_declared += 1;
                    tracing::info!(process = %name, "alive");
                    self.liveliness.declared(i);
                    self.tokens[i] = Some(t);
                }
                Err(e) => {
                    if self.failed.tokens.count() {
                        tracing::warn!(process = %name, "{e}");
                    }
                }
            }
        }
    }

    /// 20 Hz: withdraws the token of a process that died, stopped or went silent; updates the
    /// health answer if a status or a token changed (here, after the withdrawals, so that an
    /// answer never holds a stopped process's status beside its token); takes the
    /// authenticated link's commands; times out unanswered ones.
    fn housekeeping(&mut self, ports: &Ports, now: Instant) {
        for i in self.liveliness.expire(now, pid_alive) {
            self.health_changed = true;
            if self.tokens[i].take().is_some() {
                self.counters.tokens_withdrawn += 1;
                // A process that said it stopped is the end of a run or a planned restart, not
                // news a user must read beside the progress lines; one that died or went
                // silent is.
                let process = self.liveliness.name(i);
                if self.liveliness.stopped(i) {
                    tracing::info!(%process, "stopped: liveliness token withdrawn");
                } else {
                    tracing::warn!(%process, "gone: liveliness token withdrawn");
                }
            }
        }
        if self.health_changed
            && let Ok(mut h) = self.answers.health.lock()
        {
            *h = self.liveliness.health(&self.vehicle);
            self.health_changed = false;
        }
        while let Some(query) = self.command_link.as_ref().and_then(CommandLink::take) {
            self.command(ports, query, now);
        }
        for query in self.desk.expire(now) {
            reply_err(
                &query,
                "the estimator did not answer in time",
                &self.answers.failures,
            );
        }
    }

    /// One query of the authenticated link: refused, rate-limited, or forwarded to the
    /// estimator (its answer is the reply).
    fn command(&mut self, ports: &Ports, query: Query, now: Instant) {
        let failures = &self.answers.failures;
        let payload = query
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        match self.desk.admit(&payload, now) {
            Admission::Forward(command) => {
                tracing::info!(id = command.id, kind = command.kind, "command received");
                match ports.commands.send(command) {
                    Ok(_) => self.desk.wait_for_ack(command.id, query, now),
                    Err(e) => {
                        self.desk.not_forwarded();
                        if self.failed.forwards.count() {
                            tracing::warn!("command not forwarded: {e}");
                        }
                        reply_err(&query, format!("not forwarded: {e}"), failures);
                    }
                }
            }
            Admission::Refuse(why) => {
                tracing::warn!("command refused: {why}");
                reply_err(&query, why, failures);
            }
            Admission::RateLimited(Some(message)) => reply_err(&query, message, failures),
            Admission::RateLimited(None) => {}
        }
    }

    /// The ROS 2 diagnostics, of the processes' health as it is now: the stored answer, unless
    /// a status was heard since housekeeping last stored it.
    fn diagnostics(&mut self) {
        if let Some(ros2) = self.ros2.as_mut() {
            let put = if self.health_changed {
                ros2.diagnostics(&self.liveliness.health(&self.vehicle))
            } else {
                // Unchanged since it was stored, even if a panicking reader poisoned it.
                let h = self
                    .answers
                    .health
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner);
                ros2.diagnostics(&h)
            };
            if self
                .failed
                .puts
                .check("ROS 2 diagnostics not published", put)
                .is_some()
            {
                self.counters.ros2_diagnostics += 1;
            }
        }
    }
}
