//! A remote peer flooding the command key: as fast as it can, over the public (unauthenticated)
//! link and over the authenticated command link at once. What the bench measures beside it is
//! whether the estimator slowed down; what this returns is how hard it was pushed and what the
//! gateway answered.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use clap::Args;
use serde_json::{Value, json};

use super::pipeline::Derived;
use emtrack_remote::client_config;

/// Queries in flight per link before the flooder waits for answers (its own memory bound).
const IN_FLIGHT: u64 = 512;

/// Replies to one link's queries.
#[derive(Default)]
struct Tally {
    sent: AtomicU64,
    finished: AtomicU64,
    ok: AtomicU64,
    errors: AtomicU64,
}

/// Counts a query as finished when Zenoh drops its reply callback (query complete or timed
/// out).
struct Finished(Arc<Tally>);

impl Drop for Finished {
    fn drop(&mut self) {
        self.0.finished.fetch_add(1, Ordering::Relaxed);
    }
}

async fn flood_link(
    session: &zenoh::Session,
    key: &str,
    payload: &str,
    until: Instant,
    tally: Arc<Tally>,
) -> Result<()> {
    while Instant::now() < until {
        if tally.sent.load(Ordering::Relaxed) - tally.finished.load(Ordering::Relaxed) >= IN_FLIGHT
        {
            tokio::time::sleep(Duration::from_micros(200)).await;
            continue;
        }
        let t = tally.clone();
        let done = Finished(tally.clone());
        session
            .get(key)
            .payload(payload.to_owned())
            .timeout(Duration::from_secs(1))
            .callback(move |reply| {
                let _keep = &done;
                if reply.result().is_ok() {
                    t.ok.fetch_add(1, Ordering::Relaxed);
                } else {
                    t.errors.fetch_add(1, Ordering::Relaxed);
                }
            })
            .await
            .map_err(|e| anyhow!("flood get: {e}"))?;
        tally.sent.fetch_add(1, Ordering::Relaxed);
    }
    Ok(())
}

fn figures(tally: &Tally, seconds: f64) -> Value {
    let sent = tally.sent.load(Ordering::Relaxed);
    json!({
        "sent": sent,
        "sent_per_s": sent as f64 / seconds,
        "replies_ok": tally.ok.load(Ordering::Relaxed),
        "replies_error": tally.errors.load(Ordering::Relaxed),
    })
}

/// Arguments of `emtrack flood`.
#[derive(Debug, Args)]
pub struct FloodArgs {
    /// The vehicle's public endpoint (no credentials).
    #[arg(long)]
    public: String,
    /// The vehicle's command endpoint (authenticated with `--operator`).
    #[arg(long)]
    command: String,
    /// Zenoh config with the operator's credentials (e.g. config/zenoh/operator.json5).
    #[arg(long)]
    operator: PathBuf,
    /// Command key to flood, e.g. emtrack/demo/target0/command.
    #[arg(long)]
    key: String,
    /// How long, s.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
}

/// Runs `emtrack flood`: floods `"reset"` at `--key` over both links at once, as fast as
/// Zenoh takes the queries, and prints what it sent and what came back as one JSON line. A
/// measuring tool for a vehicle on the bench, never for one in the air.
pub fn run(args: &FloodArgs) -> Result<()> {
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        anyhow::bail!("--seconds must be > 0");
    }
    let anonymous = client_config(None, std::slice::from_ref(&args.public), &[])?;
    let authenticated = client_config(
        Some(&args.operator),
        std::slice::from_ref(&args.command),
        &[],
    )?;
    let window = Duration::from_secs_f64(args.seconds);
    let key = args.key.as_str();
    let report = emtrack_remote::runtime()?.block_on(async {
        let open = |c| async {
            zenoh::open(c)
                .await
                .map_err(|e| anyhow!("opening a flood session: {e}"))
        };
        let (a, b) = (open(anonymous).await?, open(authenticated).await?);
        let (ta, tb) = (Arc::new(Tally::default()), Arc::new(Tally::default()));
        let started = Instant::now();
        let until = started + window;
        let (ra, rb) = tokio::join!(
            flood_link(&a, key, "\"reset\"", until, ta.clone()),
            flood_link(&b, key, "\"reset\"", until, tb.clone()),
        );
        ra?;
        rb?;
        let seconds = started.elapsed().as_secs_f64();
        // Let the last queries finish (or time out) before counting.
        tokio::time::sleep(Duration::from_millis(1200)).await;
        let report = json!({
            "seconds": seconds,
            "unauthenticated": figures(&ta, seconds),
            "authenticated": figures(&tb, seconds),
        });
        let _ = a.close().await;
        let _ = b.close().await;
        anyhow::Ok(report)
    })?;
    println!("{report}");
    Ok(())
}

/// Floods the bench's gateway for `window` from a separate `emtrack flood` process at the
/// lowest priority (`nice -n 19`): the flooding peer stands in for one on another machine, so
/// it should not compete for this machine's cores with the pipeline it attacks.
pub fn flood(derived: &Derived, base: &Path, window: Duration) -> Result<Value> {
    let (vehicle, public) = derived
        .gateway
        .as_ref()
        .ok_or_else(|| anyhow!("no gateway in the flood run"))?;
    let command = derived
        .command_endpoint
        .as_ref()
        .ok_or_else(|| anyhow!("the gateway has no command link"))?;
    let operator = base
        .parent()
        .unwrap_or(Path::new("."))
        .join("zenoh/operator.json5");
    let out = Command::new("nice")
        .args(["-n", "19"])
        .arg(std::env::current_exe()?)
        .args([
            "flood",
            "--public",
            public,
            "--command",
            command,
            "--operator",
        ])
        .arg(&operator)
        .args([
            "--key",
            &format!("emtrack/{vehicle}/{}/command", derived.target),
        ])
        .arg("--seconds")
        .arg(
            window
                .saturating_sub(Duration::from_millis(500))
                .as_secs_f64()
                .to_string(),
        )
        .env("RUST_LOG", "warn,zenoh=error")
        .output()
        .context("starting emtrack flood")?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(stdout.lines().last().unwrap_or("")).map_err(|_| {
        anyhow!(
            "emtrack flood ({}) printed no figures; it said:\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        )
    })
}
