//! What the gateway answers on Zenoh: the latest estimate (JSON and bincode), the health of
//! every watched process and the running configuration on the public session; the refusal of
//! a command sent there; and the authenticated command session's queryable, whose queries the
//! loop takes ([`CommandLink::take`]).
//!
//! The public queryables answer from [`Answers`], which the loop keeps current; their
//! callbacks run on Zenoh's threads and only read it, count and reply.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{Context, Result};
use emtrack_msgs::SharedFailures;
use emtrack_msgs::remote::{ESTIMATE_SCHEMA, Health};
use emtrack_remote::Keys;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::handlers::FifoChannelHandler;
use zenoh::query::{Query, Queryable};

use crate::CommandLinkConfig;
use crate::state::{REFUSALS_REPLIED_PER_SECOND, ReplyBudget};

/// What the public queryables answer from, and what their callbacks count.
#[derive(Debug)]
pub struct Answers {
    /// The latest estimate as JSON.
    pub latest_json: Mutex<Option<Vec<u8>>>,
    /// The latest estimate as bincode.
    pub latest_bincode: Mutex<Option<Vec<u8>>>,
    /// The health query's answer.
    pub health: Mutex<Health>,
    /// Commands sent on the public session (refused).
    pub refused_public: AtomicU64,
    /// Replies that failed.
    pub failures: SharedFailures,
}

impl Answers {
    /// Nothing to answer yet but `health`.
    pub fn new(health: Health) -> Self {
        Self {
            latest_json: Mutex::default(),
            latest_bincode: Mutex::default(),
            health: Mutex::new(health),
            refused_public: AtomicU64::new(0),
            failures: SharedFailures::default(),
        }
    }
}

/// Replies `value` as JSON under `key` (the queryable's own key: replying under the query's,
/// possibly wildcard, key would let Zenoh's consolidation merge the replies of different
/// queryables to one `emtrack/**` get).
pub fn reply_json<T: serde::Serialize>(
    query: &Query,
    key: &str,
    value: &T,
    failures: &SharedFailures,
) {
    let sent = match serde_json::to_vec(value) {
        Ok(bytes) => query
            .reply(key.to_owned(), bytes)
            .encoding(Encoding::APPLICATION_JSON)
            .wait(),
        Err(e) => query.reply_err(format!("encoding the reply: {e}")).wait(),
    };
    if let Err(e) = sent {
        failures.record(&format!("a reply failed ({key})"), e);
    }
}

/// Replies an error.
pub fn reply_err(query: &Query, message: impl Into<String>, failures: &SharedFailures) {
    if let Err(e) = query.reply_err(message.into()).wait() {
        failures.record("an error reply failed", e);
    }
}

/// The public session's queryables; dropping this undeclares them.
pub struct Public {
    _estimate: Queryable<()>,
    _estimate_bincode: Queryable<()>,
    _health: Queryable<()>,
    _config: Queryable<()>,
    _command_refusal: Queryable<()>,
}

/// A queryable on `key` answering the latest bytes of `latest` with `encoding`.
fn latest(
    public: &zenoh::Session,
    key: String,
    answers: &Arc<Answers>,
    pick: fn(&Answers) -> &Mutex<Option<Vec<u8>>>,
    encoding: Encoding,
) -> Result<Queryable<()>> {
    let (answers, reply_key) = (answers.clone(), key.clone());
    public
        .declare_queryable(key.clone())
        .callback(move |q: Query| {
            let value = pick(&answers).lock().ok().and_then(|b| b.clone());
            let sent = match value {
                Some(b) => q
                    .reply(reply_key.clone(), b)
                    .encoding(encoding.clone())
                    .wait(),
                None => q.reply_err("no estimate yet").wait(),
            };
            if let Err(e) = sent {
                answers
                    .failures
                    .record(&format!("a reply failed ({reply_key})"), e);
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("queryable on {key}: {e}"))
}

impl Public {
    /// Declares them on `public` for `target`; `config_text` is what the config query answers,
    /// `command_endpoint` what a command sent here is told to connect to.
    pub fn declare(
        public: &zenoh::Session,
        keys: &Keys,
        target: &str,
        answers: &Arc<Answers>,
        config_text: String,
        command_endpoint: String,
    ) -> Result<Self> {
        let estimate = latest(
            public,
            keys.estimate(target),
            answers,
            |a| &a.latest_json,
            Encoding::APPLICATION_JSON,
        )?;
        let estimate_bincode = latest(
            public,
            keys.estimate_bincode(target),
            answers,
            |a| &a.latest_bincode,
            emtrack_remote::bincode_encoding(ESTIMATE_SCHEMA),
        )?;
        let (a, health_key) = (answers.clone(), keys.health());
        let health = public
            .declare_queryable(keys.health())
            .callback(move |q: Query| {
                if let Ok(h) = a.health.lock() {
                    reply_json(&q, &health_key, &*h, &a.failures);
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("health queryable: {e}"))?;
        let (a, config_key) = (answers.clone(), keys.config());
        let config = public
            .declare_queryable(keys.config())
            .callback(move |q: Query| {
                let sent = q
                    .reply(config_key.clone(), config_text.clone())
                    .encoding(Encoding::TEXT_PLAIN)
                    .wait();
                if let Err(e) = sent {
                    a.failures
                        .record(&format!("a reply failed ({config_key})"), e);
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("config queryable: {e}"))?;
        let command_refusal = refuse_commands(public, keys, target, answers, command_endpoint)?;
        Ok(Self {
            _estimate: estimate,
            _estimate_bincode: estimate_bincode,
            _health: health,
            _config: config,
            _command_refusal: command_refusal,
        })
    }
}

/// The command key on the public session: every command sent there is counted and refused
/// with the endpoint to use instead; a flood is answered (and logged) only up to
/// [`REFUSALS_REPLIED_PER_SECOND`], the rest dropped unanswered, which costs Zenoh a final reply
/// only.
fn refuse_commands(
    public: &zenoh::Session,
    keys: &Keys,
    target: &str,
    answers: &Arc<Answers>,
    command_endpoint: String,
) -> Result<Queryable<()>> {
    let a = answers.clone();
    let budget = Mutex::new(ReplyBudget::new(
        REFUSALS_REPLIED_PER_SECOND,
        Instant::now(),
    ));
    public
        .declare_queryable(keys.command(target))
        .callback(move |q: Query| {
            // A get without a payload (e.g. `emtrack/**`) is a read, not a command attempt.
            if q.payload().is_none() {
                return;
            }
            a.refused_public.fetch_add(1, Ordering::Relaxed);
            let Ok((answer, unanswered)) = budget.lock().map(|mut b| b.take(Instant::now()))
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
                    &a.failures,
                );
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("command refusal queryable: {e}"))
}

/// The authenticated command session and its queryable, whose queries the loop takes.
pub struct CommandLink {
    queries: Queryable<FifoChannelHandler<Query>>,
    _session: zenoh::Session,
}

impl CommandLink {
    /// Opens the command session of `link` and declares the command key of `target` on it.
    pub fn open(link: &CommandLinkConfig, keys: &Keys, target: &str) -> Result<Self> {
        let session = link
            .zenoh
            .open()
            .context("opening the command Zenoh session")?;
        let queries = session
            .declare_queryable(keys.command(target))
            .with(zenoh::handlers::FifoChannel::new(64))
            .wait()
            .map_err(|e| anyhow::anyhow!("command queryable: {e}"))?;
        Ok(Self {
            queries,
            _session: session,
        })
    }

    /// The next command query waiting, if any (never blocks).
    pub fn take(&self) -> Option<Query> {
        self.queries.try_recv().ok().flatten()
    }
}
