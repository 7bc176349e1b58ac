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
//!
//! Estimates go out express, at real-time priority, dropped under congestion: a slow or lost
//! remote link must never hold up the vehicle.
//!
//! **Who may do what.** Everything above is on the *public* session, open to any peer:
//! reading needs no credentials. Commands (reset the track, set the prior range or the noise
//! levels) are served only on a second, *command* session, which requires Zenoh user/password
//! authentication on every link and applies an access-control list (only the users it lists
//! may query the command key). A command sent on the public session gets an error reply
//! naming the command endpoint, and is logged and counted. Commands are size-limited, parsed
//! strictly, rate-limited, forwarded to the estimator over iceoryx2 and answered with the
//! estimator's own acknowledgement.

#![forbid(unsafe_code)]

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use emtrack_bus::event_loop::{self, Flow, Input, Wake};
use emtrack_bus::{
    BusConfig, Names, Qos, Receiver, Sampler, Sender, StatusReporter, create_node, load_config,
};
use emtrack_msgs::remote::{
    CommandReply, ESTIMATE_SCHEMA, Health, ProcessHealth, RemoteCommand, RemoteEstimate,
    RemotePose, RemoteStatus, STATUS_SCHEMA,
};
use emtrack_msgs::{
    CommandAck, Estimate, SensorPose, Status, TrackerCommand, process_state, str_of,
};
use emtrack_remote::{DualPublisher, Keys, session_config};
use serde::Deserialize;
use zenoh::Wait;
use zenoh::query::Query;

/// One Zenoh session: a JSON5 config file and `key = json5 value` overrides.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSession {
    /// Zenoh JSON5 config (relative to the working directory); Zenoh's defaults without.
    pub config: Option<PathBuf>,
    /// Overrides, e.g. `"listen/endpoints" = '["tcp/127.0.0.1:7447"]'`.
    #[serde(default)]
    pub set: BTreeMap<String, String>,
}

impl ZenohSession {
    fn open(&self) -> Result<zenoh::Session> {
        let overrides: Vec<(&str, String)> = self
            .set
            .iter()
            .map(|(k, v)| (k.as_str(), v.clone()))
            .collect();
        Ok(emtrack_remote::open(session_config(
            self.config.as_deref(),
            &overrides,
        )?)?)
    }
}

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
    #[serde(default = "default_vehicle")]
    pub vehicle: String,
    /// Target whose estimates are forwarded.
    #[serde(default = "default_target")]
    pub target: String,
    /// Sensor whose pose is forwarded (for a remote planner).
    #[serde(default = "default_sensor")]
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
}

fn default_vehicle() -> String {
    "vehicle0".into()
}
fn default_target() -> String {
    "target0".into()
}
fn default_sensor() -> String {
    "cam0".into()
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
    // the launcher stays a zombie only until the launcher reaps it, within its 100 ms tick.
    i32::try_from(pid).is_ok_and(|p| {
        p > 0
            && !matches!(
                nix::sys::signal::kill(nix::unistd::Pid::from_raw(p), None),
                Err(nix::errno::Errno::ESRCH)
            )
    })
}

/// A watched process: its last status, when it was seen, and its liveliness token.
struct Watched {
    name: String,
    publisher: DualPublisher,
    last: Option<Status>,
    seen: Option<Instant>,
    token: Option<zenoh::liveliness::LivelinessToken>,
}

/// Counters of the gateway.
#[derive(Debug, Default)]
struct Counters {
    estimates: u64,
    statuses: u64,
    commands_applied: u64,
    commands_refused: u64,
    commands_rate_limited: u64,
    tokens_declared: u64,
    tokens_withdrawn: u64,
}

struct Pending {
    id: u64,
    query: Query,
    deadline: Instant,
}

/// A token bucket.
struct RateLimit {
    tokens: f64,
    per_second: f64,
    last: Instant,
}

impl RateLimit {
    fn allow(&mut self) -> bool {
        let now = Instant::now();
        self.tokens = (self.tokens + now.duration_since(self.last).as_secs_f64() * self.per_second)
            .min(self.per_second.max(1.0));
        self.last = now;
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// Replies `value` as JSON under `key` (the queryable's own key: replying under the query's,
/// possibly wildcard, key would let Zenoh's consolidation merge the replies of different
/// queryables to one `emtrack/**` get).
fn reply_json<T: serde::Serialize>(query: &Query, key: &str, value: &T) {
    match serde_json::to_vec(value) {
        Ok(bytes) => {
            let _ = query
                .reply(key.to_owned(), bytes)
                .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
                .wait();
        }
        Err(e) => {
            let _ = query.reply_err(format!("encoding the reply: {e}")).wait();
        }
    }
}

/// Refusals answered (and logged) per second on each link; the rest of a flood is counted and
/// dropped unanswered, so a flooding peer costs the gateway a counter increment per query
/// instead of a reply and a log line.
const REFUSALS_REPLIED_PER_SECOND: u32 = 20;

/// At most `per_second` answers in each one-second window; logs how many went unanswered.
struct ReplyBudget {
    per_second: u32,
    window: Instant,
    used: u32,
    dropped: u64,
}

impl ReplyBudget {
    fn new(per_second: u32) -> Self {
        Self {
            per_second,
            window: Instant::now(),
            used: 0,
            dropped: 0,
        }
    }

    /// Whether a refusal at `now` may be answered.
    fn take(&mut self, now: Instant) -> bool {
        if now.duration_since(self.window) >= Duration::from_secs(1) {
            if self.dropped > 0 {
                tracing::warn!(
                    unanswered = self.dropped,
                    "command flood: refusals beyond {} a second dropped unanswered",
                    self.per_second
                );
            }
            self.window = now;
            self.used = 0;
            self.dropped = 0;
        }
        if self.used < self.per_second {
            self.used += 1;
            true
        } else {
            self.dropped += 1;
            false
        }
    }
}

/// Runs the gateway until SIGINT/SIGTERM.
pub fn run(config_path: &Path, name: &str) -> Result<()> {
    let config: GatewayConfig = load_config(config_path)?;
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

    let public = config
        .zenoh
        .open()
        .context("opening the public Zenoh session")?;
    let estimate_out =
        DualPublisher::declare(&public, &keys.estimate(&config.target), ESTIMATE_SCHEMA)?;
    let pose_out = DualPublisher::declare(&public, &keys.pose(&config.sensor), "emtrack.Pose.v1")?;
    let pose_period = Duration::from_secs_f64(1.0 / config.pose_rate_hz.max(0.1));
    let mut last_pose_put: Option<Instant> = None;
    let mut watched: Vec<Watched> = config
        .processes
        .iter()
        .map(|p| {
            Ok(Watched {
                name: p.clone(),
                publisher: DualPublisher::declare(&public, &keys.status(p), STATUS_SCHEMA)?,
                last: None,
                seen: None,
                token: None,
            })
        })
        .collect::<Result<_>>()?;
    let _own_token = public
        .liveliness()
        .declare_token(keys.alive(name))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the gateway's liveliness token: {e}"))?;

    // What the queryables answer from, updated by this thread.
    let latest_json: Arc<Mutex<Option<Vec<u8>>>> = Arc::default();
    let latest_bincode: Arc<Mutex<Option<Vec<u8>>>> = Arc::default();
    let health: Arc<Mutex<Health>> = Arc::new(Mutex::new(Health {
        vehicle: config.vehicle.clone(),
        processes: Vec::new(),
    }));
    let running_config = std::env::var_os("EMTRACK_RUN_CONFIG")
        .map(PathBuf::from)
        .unwrap_or_else(|| config_path.to_owned());
    let config_text = std::fs::read_to_string(&running_config)
        .with_context(|| format!("reading {}", running_config.display()))?;
    let refused_public = Arc::new(AtomicU64::new(0));

    let queryable =
        |key: String, bytes: Arc<Mutex<Option<Vec<u8>>>>, encoding: zenoh::bytes::Encoding| {
            let reply_key = key.clone();
            public
                .declare_queryable(key.clone())
                .callback(move |q: Query| {
                    let value = bytes.lock().ok().and_then(|b| b.clone());
                    let _ = match value {
                        Some(b) => q
                            .reply(reply_key.clone(), b)
                            .encoding(encoding.clone())
                            .wait(),
                        None => q.reply_err("no estimate yet").wait(),
                    };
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
    let health_for_query = health.clone();
    let health_key = keys.health();
    let _q_health = public
        .declare_queryable(keys.health())
        .callback(move |q: Query| {
            if let Ok(h) = health_for_query.lock() {
                reply_json(&q, &health_key, &*h);
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("health queryable: {e}"))?;
    let config_key = keys.config();
    let _q_config = public
        .declare_queryable(keys.config())
        .callback(move |q: Query| {
            let _ = q
                .reply(config_key.clone(), config_text.clone())
                .encoding(zenoh::bytes::Encoding::TEXT_PLAIN)
                .wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("config queryable: {e}"))?;
    let command_endpoint = config
        .command
        .as_ref()
        .map_or("(commands disabled)".to_owned(), |c| c.endpoint.clone());
    let refused_counter = refused_public.clone();
    let refusals = Mutex::new(ReplyBudget::new(REFUSALS_REPLIED_PER_SECOND));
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
            let answer = refusals.lock().is_ok_and(|mut b| b.take(Instant::now()));
            if answer {
                tracing::warn!(key = %q.key_expr(), "command refused: unauthenticated link");
                let _ = q
                    .reply_err(format!(
                        "commands need an authenticated link: connect with credentials to {command_endpoint}"
                    ))
                    .wait();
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
    let mut limited_replies = ReplyBudget::new(REFUSALS_REPLIED_PER_SECOND);
    let mut limiter = RateLimit {
        tokens: rate.max(1.0),
        per_second: rate,
        last: Instant::now(),
    };
    let command_key = keys.command(&config.target);
    let mut pending: VecDeque<Pending> = VecDeque::new();
    let mut next_id = 1u64;
    let mut counters = Counters::default();
    let liveness = Duration::from_millis(config.liveness_timeout_ms);
    tracing::info!(vehicle = %config.vehicle, target = %config.target, commands = command_session.is_some(), "gateway up");
    let counter_list = |c: &Counters, refused: u64| {
        vec![
            ("estimates", c.estimates),
            ("statuses", c.statuses),
            ("commands_applied", c.commands_applied),
            ("commands_refused", c.commands_refused),
            ("commands_rate_limited", c.commands_rate_limited),
            ("commands_unauthenticated", refused),
            ("tokens_declared", c.tokens_declared),
            ("tokens_withdrawn", c.tokens_withdrawn),
        ]
    };
    status.ready(&counter_list(&counters, 0))?;

    let mut inputs = vec![
        Input {
            listener: estimates.listener(),
            deadline: None,
        },
        Input {
            listener: acks.listener(),
            deadline: None,
        },
    ];
    inputs.extend(statuses.iter().map(|s| Input {
        listener: s.listener(),
        deadline: None,
    }));
    event_loop::run(
        &inputs,
        &[Duration::from_millis(50), Duration::from_secs(1)],
        |wake| {
            match wake {
                Wake::Input(0) => {
                    // The pose, decimated, for remote planners.
                    let mut latest_pose = None;
                    let _ = poses.drain(|p| latest_pose = Some(*p));
                    if let Some(p) = latest_pose
                        && last_pose_put.is_none_or(|t| t.elapsed() >= pose_period)
                    {
                        last_pose_put = Some(Instant::now());
                        let _ = pose_out.put(&RemotePose {
                            stamp_ns: p.stamp_ns,
                            position: p.position,
                            orientation_wxyz: p.orientation_wxyz,
                        });
                    }
                    let _ = estimates.drain(|e| {
                        let remote = RemoteEstimate::from(e);
                        match estimate_out.put(&remote) {
                            Ok(json) => {
                                counters.estimates += 1;
                                if let Ok(mut l) = latest_json.lock() {
                                    *l = Some(json);
                                }
                                if let Ok(mut l) = latest_bincode.lock() {
                                    *l = Some(emtrack_msgs::remote::to_bincode(&remote));
                                }
                            }
                            Err(err) => tracing::warn!("estimate not published: {err}"),
                        }
                    });
                }
                Wake::Input(1) => {
                    let _ = acks.drain(|a| {
                        if let Some(i) = pending.iter().position(|p| p.id == a.id)
                            && let Some(p) = pending.remove(i)
                        {
                            let applied = a.applied == 1;
                            if applied {
                                counters.commands_applied += 1;
                            } else {
                                counters.commands_refused += 1;
                            }
                            reply_json(
                                &p.query,
                                &command_key,
                                &CommandReply {
                                    applied,
                                    message: str_of(&a.message),
                                },
                            );
                        }
                    });
                }
                Wake::Input(i) => {
                    let w = &mut watched[i - 2];
                    let _ = statuses[i - 2].drain(|s| {
                        counters.statuses += 1;
                        let _ = w.publisher.put(&RemoteStatus::from(s));
                        w.last = Some(*s);
                        w.seen = Some(Instant::now());
                        if s.state != process_state::STOPPED
                            && w.token.is_none()
                            && pid_alive(s.pid)
                        {
                            match public
                                .liveliness()
                                .declare_token(keys.alive(&w.name))
                                .wait()
                            {
                                Ok(t) => {
                                    counters.tokens_declared += 1;
                                    tracing::info!(process = %w.name, "alive");
                                    w.token = Some(t);
                                }
                                Err(e) => {
                                    tracing::warn!(process = %w.name, "liveliness token: {e}")
                                }
                            }
                        }
                    });
                }
                Wake::Tick(0) => {
                    // Liveliness: withdraw the token of a process that died, stopped or went silent.
                    for w in &mut watched {
                        let dead = w.last.is_some_and(|s| {
                            s.state == process_state::STOPPED || !pid_alive(s.pid)
                        }) || w.seen.is_some_and(|t| t.elapsed() > liveness);
                        if dead && w.token.take().is_some() {
                            counters.tokens_withdrawn += 1;
                            tracing::warn!(process = %w.name, "gone: liveliness token withdrawn");
                        }
                    }
                    if let Ok(mut h) = health.lock() {
                        h.processes = watched
                            .iter()
                            .map(|w| ProcessHealth {
                                process: w.name.clone(),
                                alive: w.token.is_some(),
                                status: w.last.as_ref().map(RemoteStatus::from),
                            })
                            .collect();
                    }
                    // Commands from the authenticated session.
                    if let Some(queries) = &command_queries {
                        while let Ok(Some(query)) = queries.try_recv() {
                            if !limiter.allow() {
                                counters.commands_rate_limited += 1;
                                if limited_replies.take(Instant::now()) {
                                    let _ =
                                        query.reply_err("rate limited: too many commands").wait();
                                }
                                continue;
                            }
                            let payload = query
                                .payload()
                                .map(|p| p.to_bytes().into_owned())
                                .unwrap_or_default();
                            match RemoteCommand::parse(&payload) {
                                Ok(command) => {
                                    let id = next_id;
                                    next_id += 1;
                                    tracing::info!(id, ?command, "command received");
                                    if let Err(e) = commands.send(command.to_tracker_command(id)) {
                                        let _ =
                                            query.reply_err(format!("not forwarded: {e}")).wait();
                                        continue;
                                    }
                                    pending.push_back(Pending {
                                        id,
                                        query,
                                        deadline: Instant::now() + timeout,
                                    });
                                }
                                Err(why) => {
                                    counters.commands_refused += 1;
                                    tracing::warn!("command refused: {why}");
                                    let _ = query.reply_err(why).wait();
                                }
                            }
                        }
                    }
                    while pending.front().is_some_and(|p| Instant::now() > p.deadline) {
                        if let Some(p) = pending.pop_front() {
                            counters.commands_refused += 1;
                            let _ = p
                                .query
                                .reply_err("the estimator did not answer in time")
                                .wait();
                        }
                    }
                }
                Wake::Tick(_) => {
                    let _ = status.report(
                        process_state::READY,
                        &counter_list(&counters, refused_public.load(Ordering::Relaxed)),
                    );
                }
                Wake::Silent(_) => {}
            }
            Flow::Continue
        },
    )?;
    status.stopped(&counter_list(
        &counters,
        refused_public.load(Ordering::Relaxed),
    ))?;
    Ok(())
}
