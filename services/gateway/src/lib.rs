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
//! unit-tested without a transport; [`run`] is the event loop that carries them out.

#![forbid(unsafe_code)]

pub mod ros2;
pub mod state;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use emtrack_bus::event_loop::{EventLoop, Flow, Wake};
use emtrack_bus::{
    BusConfig, Names, Qos, Receiver, Sampler, Sender, StatusReporter, create_node, load_config,
};
use emtrack_msgs::remote::{
    ESTIMATE_SCHEMA, Health, PATCH_SCHEMA, RemoteEstimate, RemotePatch, RemotePose, RemoteStatus,
    RemoteTruth, STATUS_SCHEMA, TRUTH_SCHEMA,
};
use emtrack_msgs::{
    CommandAck, Estimate, ImagePatch, SensorPose, Status, TrackerCommand, Truth, VelocityCommand,
    process_state,
};
pub use emtrack_remote::ZenohSession;
use emtrack_remote::{DualPublisher, Keys};
use serde::Deserialize;
use state::{
    Admission, CommandDesk, Failures, Liveliness, REFUSALS_REPLIED_PER_SECOND, ReplyBudget,
};
use zenoh::Wait;
use zenoh::query::Query;

/// The authenticated command link.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandLink {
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
    pub command: Option<CommandLink>,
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

/// Failures the Zenoh callbacks (on Zenoh's threads) and the loop count, by kind.
#[derive(Debug, Default)]
struct SharedFailures {
    replies: AtomicU64,
}

impl SharedFailures {
    /// Counts a failed reply; logs the first one.
    fn reply(&self, what: &str, e: impl std::fmt::Display) {
        if self.replies.fetch_add(1, Ordering::Relaxed) == 0 {
            tracing::warn!("a reply failed ({what}): {e}; further failures are only counted");
        }
    }
}

/// Replies `value` as JSON under `key` (the queryable's own key: replying under the query's,
/// possibly wildcard, key would let Zenoh's consolidation merge the replies of different
/// queryables to one `emtrack/**` get).
fn reply_json<T: serde::Serialize>(query: &Query, key: &str, value: &T, failures: &SharedFailures) {
    let sent = match serde_json::to_vec(value) {
        Ok(bytes) => query
            .reply(key.to_owned(), bytes)
            .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
            .wait(),
        Err(e) => query.reply_err(format!("encoding the reply: {e}")).wait(),
    };
    if let Err(e) = sent {
        failures.reply(key, e);
    }
}

fn reply_err(query: &Query, message: impl Into<String>, failures: &SharedFailures) {
    if let Err(e) = query.reply_err(message.into()).wait() {
        failures.reply("error reply", e);
    }
}

/// What the gateway counts.
#[derive(Debug, Default)]
struct Counters {
    estimates: u64,
    statuses: u64,
    patches: u64,
    truths: u64,
    /// Patches of a kind or pixel format with no remote name (a newer detector).
    patches_refused: u64,
    tokens_declared: u64,
    tokens_withdrawn: u64,
    /// Estimates published as ROS 2 pose and odometry.
    ros2_estimates: u64,
    /// Estimates without a state, which have no ROS 2 form.
    ros2_no_state: u64,
    /// Planner commands published as ROS 2 `cmd_vel`.
    ros2_commands: u64,
    /// ROS 2 diagnostics published.
    ros2_diagnostics: u64,
    /// Sensor poses published on ROS 2 `/tf`.
    ros2_transforms: u64,
    puts_failed: Failures,
    tokens_failed: Failures,
    forward_failed: Failures,
    reads_failed: Failures,
}

/// The gateway's inputs and ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Key {
    Estimates,
    Acks,
    Patches,
    /// The planner's commands (for ROS 2).
    Commands,
    /// The status of watched process `i`.
    Status(usize),
    /// Liveliness, health and the command link: 20 Hz.
    Housekeeping,
    /// The gateway's own status: 1 Hz.
    Report,
}

/// Runs the gateway until SIGINT/SIGTERM.
pub fn run(config_path: &Path, name: &str) -> Result<()> {
    let config: GatewayConfig = load_config(config_path)?;
    config
        .check(Path::new("."))
        .with_context(|| config_path.display().to_string())?;
    let keys = Keys::new(&config.vehicle);
    let names = Names::new(&config.bus.namespace);
    let node = create_node(&config.bus, name)?;
    let status = StatusReporter::open(&node, &names, name)?;
    let estimates: Receiver<Estimate> =
        Receiver::open(&node, &names.estimate(&config.target)?, Qos::STREAM)?;
    let statuses: Vec<Receiver<Status>> = config
        .processes
        .iter()
        .map(|p| Receiver::open(&node, &names.status(p)?, Qos::LATEST))
        .collect::<emtrack_bus::Result<_>>()?;
    let commands: Sender<TrackerCommand> =
        Sender::open(&node, &names.command(&config.target)?, Qos::LATEST)?;
    let acks: Receiver<CommandAck> =
        Receiver::open(&node, &names.command_ack(&config.target)?, Qos::LATEST)?;
    let poses: Sampler<SensorPose> = Sampler::open(&node, &names.pose(&config.sensor)?, Qos::POSE)?;
    // The simulator's truth, when the run has one (a real camera publishes none).
    let truths: Sampler<Truth> = Sampler::open(&node, &names.truth(&config.sensor)?, Qos::STREAM)?;
    let patches: Receiver<ImagePatch> =
        Receiver::open(&node, &names.patch(&config.sensor)?, Qos::PATCH)?;

    let public = config
        .zenoh
        .open()
        .context("opening the public Zenoh session")?;
    let estimate_out =
        DualPublisher::declare(&public, &keys.estimate(&config.target), ESTIMATE_SCHEMA)?;
    let pose_out = DualPublisher::declare(&public, &keys.pose(&config.sensor), "emtrack.Pose.v1")?;
    let truth_out = DualPublisher::declare(&public, &keys.truth(&config.sensor), TRUTH_SCHEMA)?;
    // Pictures for people: low priority, dropped under congestion, never ahead of estimates.
    let patch_key = keys.patch(&config.sensor);
    let patch_out = public
        .declare_publisher(patch_key.clone())
        .encoding(emtrack_remote::bincode_encoding(PATCH_SCHEMA))
        .priority(zenoh::qos::Priority::DataLow)
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .wait()
        .map_err(|e| anyhow::anyhow!("publisher on {patch_key}: {e}"))?;
    let mut ros2_out = match &config.ros2 {
        Some(r) if r.enabled => Some(
            ros2::Ros2Out::declare(&public, r, &config.target, &config.sensor)
                .context("declaring the ROS 2 topics")?,
        ),
        _ => None,
    };
    // The planner's commands, read only to republish them on ROS 2.
    let ros2_commands: Option<Receiver<VelocityCommand>> = match &config.ros2 {
        Some(r) if r.enabled => Some(Receiver::open(
            &node,
            &names.cmd_vel(&r.vehicle)?,
            Qos::LATEST,
        )?),
        _ => None,
    };
    let pose_period = Duration::from_secs_f64(1.0 / config.pose_rate_hz);
    let mut last_pose_put: Option<Instant> = None;
    let status_out: Vec<DualPublisher> = config
        .processes
        .iter()
        .map(|p| {
            Ok(DualPublisher::declare(
                &public,
                &keys.status(p),
                STATUS_SCHEMA,
            )?)
        })
        .collect::<Result<_>>()?;
    let mut tokens: Vec<Option<zenoh::liveliness::LivelinessToken>> =
        config.processes.iter().map(|_| None).collect();
    let mut liveliness = Liveliness::new(
        &config.processes,
        Duration::from_millis(config.liveness_timeout_ms),
    );
    let _own_token = public
        .liveliness()
        .declare_token(keys.alive(name))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the gateway's liveliness token: {e}"))?;

    // What the queryables answer from, updated by this thread.
    let latest_json: Arc<Mutex<Option<Vec<u8>>>> = Arc::default();
    let latest_bincode: Arc<Mutex<Option<Vec<u8>>>> = Arc::default();
    let health: Arc<Mutex<Health>> = Arc::new(Mutex::new(liveliness.health(&config.vehicle)));
    let running_config = std::env::var_os("EMTRACK_RUN_CONFIG")
        .map(PathBuf::from)
        .unwrap_or_else(|| config_path.to_owned());
    let config_text = std::fs::read_to_string(&running_config)
        .with_context(|| format!("reading {}", running_config.display()))?;
    let refused_public = Arc::new(AtomicU64::new(0));
    let failures = Arc::new(SharedFailures::default());

    let queryable =
        |key: String, bytes: Arc<Mutex<Option<Vec<u8>>>>, encoding: zenoh::bytes::Encoding| {
            let reply_key = key.clone();
            let failures = failures.clone();
            public
                .declare_queryable(key.clone())
                .callback(move |q: Query| {
                    let value = bytes.lock().ok().and_then(|b| b.clone());
                    let sent = match value {
                        Some(b) => q
                            .reply(reply_key.clone(), b)
                            .encoding(encoding.clone())
                            .wait(),
                        None => q.reply_err("no estimate yet").wait(),
                    };
                    if let Err(e) = sent {
                        failures.reply(&reply_key, e);
                    }
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("queryable on {key}: {e}"))
        };
    let _q_estimate = queryable(
        keys.estimate(&config.target),
        latest_json.clone(),
        zenoh::bytes::Encoding::APPLICATION_JSON,
    )?;
    let _q_estimate_bin = queryable(
        keys.estimate_bincode(&config.target),
        latest_bincode.clone(),
        emtrack_remote::bincode_encoding(ESTIMATE_SCHEMA),
    )?;
    let (health_for_query, health_key, f) = (health.clone(), keys.health(), failures.clone());
    let _q_health = public
        .declare_queryable(keys.health())
        .callback(move |q: Query| {
            if let Ok(h) = health_for_query.lock() {
                reply_json(&q, &health_key, &*h, &f);
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("health queryable: {e}"))?;
    let (config_key, f) = (keys.config(), failures.clone());
    let _q_config = public
        .declare_queryable(keys.config())
        .callback(move |q: Query| {
            let sent = q
                .reply(config_key.clone(), config_text.clone())
                .encoding(zenoh::bytes::Encoding::TEXT_PLAIN)
                .wait();
            if let Err(e) = sent {
                f.reply(&config_key, e);
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("config queryable: {e}"))?;
    let command_endpoint = config
        .command
        .as_ref()
        .map_or("(commands disabled)".to_owned(), |c| c.endpoint.clone());
    let (refused_counter, f) = (refused_public.clone(), failures.clone());
    let refusals = Mutex::new(ReplyBudget::new(
        REFUSALS_REPLIED_PER_SECOND,
        Instant::now(),
    ));
    let _q_refuse = public
        .declare_queryable(keys.command(&config.target))
        .callback(move |q: Query| {
            // A get without a payload (e.g. `emtrack/**`) is a read, not a command attempt.
            if q.payload().is_none() {
                return;
            }
            refused_counter.fetch_add(1, Ordering::Relaxed);
            // A flood is counted in full but answered (and logged) only up to the budget:
            // beyond it the query is dropped unanswered, which costs Zenoh a final reply only.
            let Ok((answer, unanswered)) = refusals.lock().map(|mut b| b.take(Instant::now()))
            else {
                return;
            };
            if let Some(n) = unanswered {
                tracing::warn!(
                    unanswered = n,
                    "command flood: refusals beyond {REFUSALS_REPLIED_PER_SECOND} a second dropped unanswered"
                );
            }
            if answer {
                tracing::warn!(key = %q.key_expr(), "command refused: unauthenticated link");
                reply_err(
                    &q,
                    format!(
                        "commands need an authenticated link: connect with credentials to {command_endpoint}"
                    ),
                    &f,
                );
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("command refusal queryable: {e}"))?;

    // The authenticated command session, its queryable polled from this thread.
    let command_session = match &config.command {
        Some(link) => Some(
            link.zenoh
                .open()
                .context("opening the command Zenoh session")?,
        ),
        None => None,
    };
    let command_queries = match &command_session {
        Some(s) => Some(
            s.declare_queryable(keys.command(&config.target))
                .with(zenoh::handlers::FifoChannel::new(64))
                .wait()
                .map_err(|e| anyhow::anyhow!("command queryable: {e}"))?,
        ),
        None => None,
    };
    let (timeout, rate) = config
        .command
        .as_ref()
        .map_or((Duration::from_millis(500), 5.0), |c| {
            (Duration::from_millis(c.timeout_ms), c.max_per_second)
        });
    let mut desk: CommandDesk<Query> = CommandDesk::new(rate, timeout, Instant::now());
    let command_key = keys.command(&config.target);
    let mut counters = Counters::default();
    tracing::info!(vehicle = %config.vehicle, target = %config.target, commands = command_session.is_some(), "gateway up");
    let counter_list = |c: &Counters, desk: &CommandDesk<Query>| {
        [
            ("estimates", c.estimates),
            ("statuses", c.statuses),
            ("patches", c.patches),
            ("truths", c.truths),
            ("patches_refused", c.patches_refused),
            ("commands_applied", desk.applied),
            ("commands_refused", desk.refused),
            ("commands_rate_limited", desk.rate_limited),
            (
                "commands_unauthenticated",
                refused_public.load(Ordering::Relaxed),
            ),
            ("tokens_declared", c.tokens_declared),
            ("tokens_withdrawn", c.tokens_withdrawn),
            ("ros2_estimates", c.ros2_estimates),
            ("ros2_no_state", c.ros2_no_state),
            ("ros2_commands", c.ros2_commands),
            ("ros2_diagnostics", c.ros2_diagnostics),
            ("ros2_transforms", c.ros2_transforms),
            ("replies_failed", failures.replies.load(Ordering::Relaxed)),
            ("puts_failed", c.puts_failed.count),
            ("tokens_failed", c.tokens_failed.count),
            ("commands_not_forwarded", c.forward_failed.count),
            ("reads_failed", c.reads_failed.count),
        ]
    };
    status.ready(&counter_list(&counters, &desk))?;

    let mut events = EventLoop::new();
    events
        .input(Key::Estimates, estimates.listener())
        .input(Key::Acks, acks.listener())
        .input(Key::Patches, patches.listener());
    if let Some(c) = &ros2_commands {
        events.input(Key::Commands, c.listener());
    }
    for (i, s) in statuses.iter().enumerate() {
        events.input(Key::Status(i), s.listener());
    }
    events
        .tick(Key::Housekeeping, Duration::from_millis(50))?
        .tick(Key::Report, Duration::from_secs(1))?;
    events.run(|wake| {
        let now = Instant::now();
        match wake {
            Wake::Input(Key::Estimates) => {
                // The pose, decimated, for remote planners.
                let mut latest_pose = None;
                let drained = poses.drain(|p| latest_pose = Some(*p));
                counters.reads_failed.check("reading poses", drained);
                if let Some(p) = latest_pose
                    && last_pose_put.is_none_or(|t| now.duration_since(t) >= pose_period)
                {
                    last_pose_put = Some(now);
                    let pose = RemotePose {
                        stamp_ns: p.stamp_ns,
                        position: p.position,
                        orientation_wxyz: p.orientation_wxyz,
                    };
                    counters
                        .puts_failed
                        .check("pose not published", pose_out.put(&pose));
                    if let Some(out) = ros2_out.as_mut()
                        && counters
                            .puts_failed
                            .check("ROS 2 transform not published", out.sensor_pose(&p))
                            .is_some()
                    {
                        counters.ros2_transforms += 1;
                    }
                }
                // Truth first: a frame's truth goes out before the estimate answering it, on
                // the same session and priority, so a remote scorer has it when the estimate
                // arrives.
                let drained = truths.drain(|t| {
                    let put = truth_out.put(&RemoteTruth::from(t));
                    if counters.puts_failed.check("truth not published", put).is_some() {
                        counters.truths += 1;
                    }
                });
                counters.reads_failed.check("reading truth", drained);
                let drained = estimates.drain(|e| {
                    let remote = RemoteEstimate::from(e);
                    let put = estimate_out.put(&remote);
                    if let Some(json) = counters.puts_failed.check("estimate not published", put) {
                        counters.estimates += 1;
                        if let Ok(mut l) = latest_json.lock() {
                            *l = Some(json);
                        }
                        if let Ok(mut l) = latest_bincode.lock() {
                            *l = Some(emtrack_msgs::remote::to_bincode(&remote));
                        }
                    }
                    if let Some(out) = ros2_out.as_mut() {
                        match counters.puts_failed.check("ROS 2 estimate not published", out.estimate(e)) {
                            Some(true) => counters.ros2_estimates += 1,
                            Some(false) => counters.ros2_no_state += 1,
                            None => {}
                        }
                    }
                });
                counters.reads_failed.check("reading estimates", drained);
            }
            Wake::Input(Key::Patches) => {
                let drained = patches.drain(|p| {
                    let Some(remote) = RemotePatch::from_patch(p) else {
                        counters.patches_refused += 1;
                        return;
                    };
                    let put = patch_out.put(emtrack_msgs::remote::to_bincode(&remote)).wait();
                    if counters.puts_failed.check("patch not published", put).is_some() {
                        counters.patches += 1;
                    }
                });
                counters.reads_failed.check("reading image patches", drained);
            }
            Wake::Input(Key::Commands) => {
                if let (Some(receiver), Some(out)) = (&ros2_commands, ros2_out.as_mut()) {
                    let drained = receiver.drain(|c| {
                        let put = out.command(c);
                        if counters.puts_failed.check("ROS 2 command not published", put).is_some() {
                            counters.ros2_commands += 1;
                        }
                    });
                    counters.reads_failed.check("reading planner commands", drained);
                }
            }
            Wake::Input(Key::Acks) => {
                let drained = acks.drain(|a| {
                    if let Some((query, reply)) = desk.on_ack(a) {
                        reply_json(&query, &command_key, &reply, &failures);
                    }
                });
                counters.reads_failed.check("reading command answers", drained);
            }
            Wake::Input(Key::Status(i)) => {
                let drained = statuses[i].drain(|s| {
                    counters.statuses += 1;
                    counters
                        .puts_failed
                        .check("status not published", status_out[i].put(&RemoteStatus::from(s)));
                    if liveliness.on_status(i, s, now, pid_alive) {
                        match public
                            .liveliness()
                            .declare_token(keys.alive(liveliness.name(i)))
                            .wait()
                        {
                            Ok(t) => {
                                counters.tokens_declared += 1;
                                tracing::info!(process = %liveliness.name(i), "alive");
                                liveliness.declared(i);
                                tokens[i] = Some(t);
                            }
                            Err(e) => {
                                if counters.tokens_failed.count() {
                                    tracing::warn!(process = %liveliness.name(i), "liveliness token: {e}");
                                }
                            }
                        }
                    }
                });
                counters.reads_failed.check("reading statuses", drained);
            }
            Wake::Tick(Key::Housekeeping) => {
                // Liveliness: withdraw the token of a process that died, stopped or went silent.
                for i in liveliness.expire(now, pid_alive) {
                    if tokens[i].take().is_some() {
                        counters.tokens_withdrawn += 1;
                        tracing::warn!(process = %liveliness.name(i), "gone: liveliness token withdrawn");
                    }
                }
                if let Ok(mut h) = health.lock() {
                    *h = liveliness.health(&config.vehicle);
                }
                // Commands from the authenticated session.
                if let Some(queries) = &command_queries {
                    while let Ok(Some(query)) = queries.try_recv() {
                        let payload = query
                            .payload()
                            .map(|p| p.to_bytes().into_owned())
                            .unwrap_or_default();
                        match desk.admit(&payload, now) {
                            Admission::Forward(command) => {
                                tracing::info!(id = command.id, kind = command.kind, "command received");
                                match commands.send(command) {
                                    Ok(_) => desk.wait_for_ack(command.id, query, now),
                                    Err(e) => {
                                        desk.not_forwarded();
                                        if counters.forward_failed.count() {
                                            tracing::warn!("command not forwarded: {e}");
                                        }
                                        reply_err(&query, format!("not forwarded: {e}"), &failures);
                                    }
                                }
                            }
                            Admission::Refuse(why) => {
                                tracing::warn!("command refused: {why}");
                                reply_err(&query, why, &failures);
                            }
                            Admission::RateLimited(Some(message)) => {
                                reply_err(&query, message, &failures);
                            }
                            Admission::RateLimited(None) => {}
                        }
                    }
                }
                for query in desk.expire(now) {
                    reply_err(&query, "the estimator did not answer in time", &failures);
                }
            }
            // The 1 s report (the loop has no other source).
            _ => {
                if let Some(out) = ros2_out.as_mut() {
                    let put = out.diagnostics(&liveliness.health(&config.vehicle));
                    if counters.puts_failed.check("ROS 2 diagnostics not published", put).is_some() {
                        counters.ros2_diagnostics += 1;
                    }
                }
                status.heartbeat(process_state::READY, &counter_list(&counters, &desk));
            }
        }
        Flow::Continue
    })?;
    status.stopped(&counter_list(&counters, &desk))?;
    Ok(())
}
