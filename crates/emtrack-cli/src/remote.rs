//! The remote commands: `emtrack watch` (subscribe to estimates, or watch liveliness tokens) and
//! `emtrack query` (a Zenoh get, e.g. the latest estimate, health, or an operator command).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use emtrack_msgs::remote::RemoteEstimate;

use emtrack_core::stats::Spread;
use emtrack_remote::client_config;
use serde_json::{Value, json};
use zenoh::sample::{Sample, SampleKind};

/// How to reach the vehicle.
#[derive(Debug, Clone, Args)]
pub struct Link {
    /// Endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447; client mode, no scouting.
    #[arg(long)]
    connect: Vec<String>,
    /// Zenoh JSON5 config (e.g. config/zenoh/ground.json5 or operator.json5).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Wait at most this long for the vehicle, s (default: until it comes; a ground tool is
    /// often started before the vehicle). Once connected it rides through the vehicle's
    /// restarts whatever this says.
    #[arg(long, value_name = "S")]
    wait_s: Option<f64>,
}

impl Link {
    /// How long to wait for the vehicle.
    fn wait(&self) -> Result<Option<Duration>> {
        match self.wait_s {
            Some(s) if s.is_finite() && s > 0.0 && s < 1e9 => Ok(Some(Duration::from_secs_f64(s))),
            Some(s) => bail!("--wait-s must be > 0, got {s}"),
            None => Ok(None),
        }
    }

    /// The session to the vehicle, once it is up (see `emtrack_remote::open_waiting`), waiting
    /// at most `--wait-s` and at most `within` (a command's own duration).
    async fn open(&self, within: Option<Duration>) -> Result<zenoh::Session> {
        let what = self.describe();
        let wait = match (self.wait()?, within) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        Ok(emtrack_remote::open_waiting(self.config()?, &what, wait).await?)
    }

    /// What it connects to, in words.
    fn describe(&self) -> String {
        match (&self.config, self.connect.is_empty()) {
            (_, false) => format!("the vehicle at {}", self.connect.join(", ")),
            (Some(c), true) => format!("the vehicle of {}", c.display()),
            (None, true) => "the vehicle at tcp/127.0.0.1:7447".into(),
        }
    }

    /// The session's config: the `--config` file, and client mode to the `--connect`
    /// endpoints (the demo's `tcp/127.0.0.1:7447` when neither is given).
    pub fn config(&self) -> Result<zenoh::Config> {
        let default = ["tcp/127.0.0.1:7447".to_owned()];
        let endpoints: &[String] = if !self.connect.is_empty() {
            &self.connect
        } else if self.config.is_none() {
            &default
        } else {
            &[]
        };
        Ok(client_config(self.config.as_deref(), endpoints, &[])?)
    }
}

/// Arguments of `emtrack watch`.
#[derive(Debug, Args)]
pub struct WatchArgs {
    #[command(flatten)]
    link: Link,
    /// Key expression to subscribe to.
    #[arg(long, default_value = "emtrack/*/*/estimate")]
    key: String,
    /// Print every payload as it arrived (JSON lines) instead of a summary line per estimate.
    #[arg(long)]
    json: bool,
    /// Watch the liveliness tokens under this key expression instead (e.g. `emtrack/**`):
    /// prints `alive <key>` and `gone <key>`.
    #[arg(long)]
    liveliness: Option<String>,
    /// Stop after this many samples.
    #[arg(long)]
    count: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long)]
    seconds: Option<f64>,
    /// At exit, print the latency from the estimator's publish to this receipt (p50, p99,
    /// max; valid only on the vehicle's own clock, i.e. on the same host).
    #[arg(long)]
    latency: bool,
}

/// Arguments of `emtrack query`.
#[derive(Debug, Args)]
pub struct QueryArgs {
    #[command(flatten)]
    link: Link,
    /// Selector to query, e.g. `emtrack/**` or `emtrack/demo/target0/command`.
    selector: String,
    /// Payload of the query (a command, e.g. '"reset"').
    #[arg(long)]
    payload: Option<String>,
    /// Seconds to wait for replies.
    #[arg(long, default_value_t = 2.0)]
    timeout: f64,
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    emtrack_remote::runtime().context("starting the async runtime")
}

use emtrack_remote::stop_signal;

fn payload_value(sample_payload: &[u8]) -> Value {
    serde_json::from_slice(sample_payload)
        .unwrap_or_else(|_| Value::String(String::from_utf8_lossy(sample_payload).into_owned()))
}

fn describe_estimate(key: &str, bytes: &[u8]) -> String {
    match serde_json::from_slice::<RemoteEstimate>(bytes) {
        Ok(e) if e.has_state => {
            let sigma = (e.covariance[0][0] + e.covariance[1][1] + e.covariance[2][2]).sqrt();
            format!(
                "{key} seq={} {:?} position=[{:.3}, {:.3}, {:.3}] m σ={sigma:.3} m power={:.1} nis={:.2} observability={:.1}",
                e.seq,
                e.status,
                e.position[0],
                e.position[1],
                e.position[2],
                e.power,
                e.nis,
                e.observability
            )
        }
        Ok(e) => format!("{key} seq={} {:?} (no track)", e.seq, e.status),
        Err(_) => format!("{key} {}", String::from_utf8_lossy(bytes)),
    }
}

/// Arguments of `emtrack view`.
#[derive(Debug, Args)]
pub struct ViewArgs {
    #[command(flatten)]
    link: Link,
    /// The vehicle to show (`*`: every vehicle on the link).
    #[arg(long, default_value = "*")]
    vehicle: String,
    /// Address to serve Foxglove's WebSocket protocol on (`host:port`; port 0: any free one,
    /// printed). 127.0.0.1 keeps it to this computer.
    #[arg(long, default_value = "127.0.0.1:8765")]
    listen: String,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    seconds: Option<f64>,
    /// At exit, write what the view counted (JSON) to this file.
    #[arg(long)]
    summary: Option<PathBuf>,
}

/// Runs `emtrack view`.
pub fn view(args: &ViewArgs) -> Result<()> {
    let (host, port) = args
        .listen
        .rsplit_once(':')
        .and_then(|(h, p)| {
            Some((
                h.trim_matches(['[', ']']).to_owned(),
                p.parse::<u16>().ok()?,
            ))
        })
        .with_context(|| format!("--listen {}: expected host:port", args.listen))?;
    anyhow::ensure!(
        args.seconds.is_none_or(|s| s.is_finite() && s > 0.0),
        "--seconds must be > 0"
    );
    let settings = emtrack_view::ViewSettings {
        zenoh: args.link.config()?,
        vehicle: args.vehicle.clone(),
        host: host.clone(),
        port,
        seconds: args.seconds,
        wait: args.link.wait()?,
    };
    let counts = runtime()?.block_on(emtrack_view::serve(settings, |port| {
        // One line on stdout, for people and for scripts that asked for port 0.
        println!("serving Foxglove on ws://{host}:{port} (subprotocol foxglove.sdk.v1)");
        use std::io::Write;
        let _ = std::io::stdout().flush();
    }))?;
    eprintln!(
        "emtrack view: {} estimates, {} poses, {} patches shown on {} topics, {} malformed dropped; {} clients at most",
        counts.estimates,
        counts.poses,
        counts.patches,
        counts.topics,
        counts.malformed,
        counts.clients_max
    );
    if let Some(path) = &args.summary {
        std::fs::write(path, serde_json::to_vec_pretty(&counts)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// Runs `emtrack watch`.
pub fn watch(args: &WatchArgs) -> Result<()> {
    if args
        .seconds
        .is_some_and(|s| !(s.is_finite() && s > 0.0 && s < 1e9))
    {
        bail!("--seconds must be > 0");
    }
    runtime()?.block_on(async {
        let started = Instant::now();
        // `--seconds` bounds the whole watch, the wait for the vehicle included.
        let session = args
            .link
            .open(args.seconds.map(Duration::from_secs_f64))
            .await?;
        let deadline = args.seconds.map(|s| started + Duration::from_secs_f64(s));
        let until = async {
            match deadline {
                Some(d) => tokio::time::sleep_until(d.into()).await,
                None => std::future::pending::<()>().await,
            }
        };
        tokio::pin!(until);
        let stop = stop_signal();
        tokio::pin!(stop);
        let mut n = 0u64;
        let mut latencies_us: Vec<f64> = Vec::new();
        if let Some(key) = &args.liveliness {
            let current = session
                .liveliness()
                .get(key.as_str())
                .await
                .map_err(|e| anyhow::anyhow!("liveliness get: {e}"))?;
            while let Ok(reply) = current.recv_async().await {
                if let Ok(sample) = reply.result() {
                    println!("alive {}", sample.key_expr());
                }
            }
            let subscriber = session
                .liveliness()
                .declare_subscriber(key.as_str())
                .await
                .map_err(|e| anyhow::anyhow!("liveliness subscriber: {e}"))?;
            println!("watching liveliness of {key}");
            loop {
                tokio::select! {
                    sample = subscriber.recv_async() => {
                        let Ok(sample) = sample else { break };
                        let word = if sample.kind() == SampleKind::Put { "alive" } else { "gone" };
                        println!("{word} {}", sample.key_expr());
                        n += 1;
                        if args.count.is_some_and(|c| n >= c) { break; }
                    }
                    _ = &mut until => break,
                    _ = &mut stop => break,
                }
            }
        } else {
            // Stamped on Zenoh's receiving thread, the moment the sample is delivered: the
            // latency measured is the transport's, not this task's wake-up.
            let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<(u64, Sample)>();
            let _subscriber = session
                .declare_subscriber(args.key.as_str())
                .callback(move |sample| {
                    let _ = tx.send((emtrack_bus::monotonic_ns(), sample));
                })
                .await
                .map_err(|e| anyhow::anyhow!("subscribing to {}: {e}", args.key))?;
            eprintln!("subscribed to {}", args.key);
            loop {
                tokio::select! {
                    sample = rx.recv() => {
                        let Some((received, sample)) = sample else { break };
                        let bytes = sample.payload().to_bytes();
                        let key = sample.key_expr().to_string();
                        if args.latency
                            && let Ok(e) = serde_json::from_slice::<RemoteEstimate>(&bytes)
                            && e.publish_ns > 0
                            && received >= e.publish_ns
                        {
                            latencies_us.push((received - e.publish_ns) as f64 / 1e3);
                        }
                        if args.json {
                            println!("{}", json!({
                                "key": key,
                                "encoding": sample.encoding().to_string(),
                                "payload": payload_value(&bytes),
                            }));
                        } else {
                            println!("{}", describe_estimate(&key, &bytes));
                        }
                        n += 1;
                        if args.count.is_some_and(|c| n >= c) { break; }
                    }
                    _ = &mut until => break,
                    _ = &mut stop => break,
                }
            }
        }
        let seconds = started.elapsed().as_secs_f64();
        let mut summary =
            json!({"samples": n, "seconds": seconds, "rate_hz": n as f64 / seconds.max(1e-9)});
        if args.latency {
            summary["latency_us"] = json!(Spread::of(&latencies_us));
        }
        println!("{summary}");
        session
            .close()
            .await
            .map_err(|e| anyhow::anyhow!("closing the session: {e}"))?;
        Ok(())
    })
}

/// Runs `emtrack query`; exits non-zero when no reply succeeded.
pub fn query(args: &QueryArgs) -> Result<()> {
    if !(args.timeout.is_finite() && args.timeout > 0.0) {
        bail!("--timeout must be > 0");
    }
    runtime()?.block_on(async {
        let session = args.link.open(None).await?;
        let mut get = session
            .get(args.selector.as_str())
            .timeout(Duration::from_secs_f64(args.timeout));
        if let Some(p) = &args.payload {
            get = get.payload(p.clone());
        }
        let replies = get
            .await
            .map_err(|e| anyhow::anyhow!("query {}: {e}", args.selector))?;
        let (mut ok, mut errors) = (0, 0);
        while let Ok(reply) = replies.recv_async().await {
            match reply.result() {
                Ok(sample) => {
                    ok += 1;
                    let bytes = sample.payload().to_bytes();
                    println!(
                        "{}",
                        json!({
                            "ok": true,
                            "key": sample.key_expr().to_string(),
                            "encoding": sample.encoding().to_string(),
                            "payload": payload_value(&bytes),
                        })
                    );
                }
                Err(err) => {
                    errors += 1;
                    let bytes = err.payload().to_bytes();
                    println!("{}", json!({"ok": false, "error": payload_value(&bytes)}));
                }
            }
        }
        session
            .close()
            .await
            .map_err(|e| anyhow::anyhow!("closing the session: {e}"))?;
        match (ok, errors) {
            (0, 0) => bail!("no reply to {} within {} s", args.selector, args.timeout),
            (0, _) => bail!("every reply to {} was an error", args.selector),
            _ => Ok(()),
        }
    })
}
