//! emtrack's Zenoh plumbing, kept in its own crate so that Zenoh stays out of the hot
//! processes (camera, detector, estimator link iceoryx2 only): only the gateway, the planner's
//! remote mode, the vehicle's ROS 2 pose source and the remote CLI commands depend on this.
//!
//! - [`Keys`]: the key expressions of DESIGN.md §3 (`emtrack/<vehicle>/...`).
//! - [`session_config`]: a Zenoh config from a JSON5 file plus `key = json5` overrides (how
//!   tests bind a free port and turn multicast scouting off).
//! - [`DualPublisher`]: the JSON and bincode publishers of one datum, with the QoS the vehicle
//!   uses for estimates (express, real-time priority, drop under congestion: a remote link must
//!   never block the vehicle).

#![forbid(unsafe_code)]

use std::path::Path;

use emtrack_msgs::remote;
use serde::Serialize;
use thiserror::Error;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::{CongestionControl, Priority};

/// Everything the remote plumbing can fail at.
#[derive(Debug, Error)]
pub enum Error {
    /// A Zenoh configuration that cannot be used.
    #[error("zenoh config {file}: {message}")]
    Config {
        /// The file (or `<override>`).
        file: String,
        /// Zenoh's message.
        message: String,
    },
    /// A Zenoh call failed.
    #[error("zenoh: {what}: {message}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// Zenoh's message.
        message: String,
    },
}

impl Error {
    /// Wraps a Zenoh error with what was being done.
    pub fn zenoh(what: impl Into<String>, e: impl std::fmt::Display) -> Self {
        Error::Zenoh {
            what: what.into(),
            message: e.to_string(),
        }
    }
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, Error>;

/// Root of every emtrack key.
pub const ROOT: &str = "emtrack";

/// Key expressions of one vehicle.
#[derive(Debug, Clone)]
pub struct Keys {
    vehicle: String,
}

impl Keys {
    /// Keys of `vehicle`.
    pub fn new(vehicle: &str) -> Self {
        Self {
            vehicle: vehicle.trim_matches('/').to_owned(),
        }
    }
    /// The vehicle name.
    pub fn vehicle(&self) -> &str {
        &self.vehicle
    }
    /// JSON estimates of a target (also queryable: the latest).
    pub fn estimate(&self, target: &str) -> String {
        format!("{ROOT}/{}/{target}/estimate", self.vehicle)
    }
    /// bincode estimates of a target.
    pub fn estimate_bincode(&self, target: &str) -> String {
        format!("{}/bincode", self.estimate(target))
    }
    /// JSON status of a process.
    pub fn status(&self, process: &str) -> String {
        format!("{ROOT}/{}/{process}/status", self.vehicle)
    }
    /// bincode status of a process.
    pub fn status_bincode(&self, process: &str) -> String {
        format!("{}/bincode", self.status(process))
    }
    /// Liveliness token of a process.
    pub fn alive(&self, process: &str) -> String {
        format!("{ROOT}/{}/alive/{process}", self.vehicle)
    }
    /// Queryable: health of every process.
    pub fn health(&self) -> String {
        format!("{ROOT}/{}/health", self.vehicle)
    }
    /// Queryable: the running configuration.
    pub fn config(&self) -> String {
        format!("{ROOT}/{}/config", self.vehicle)
    }
    /// The sensor pose, decimated (JSON; `/bincode` too).
    pub fn pose(&self, sensor: &str) -> String {
        format!("{ROOT}/{}/{sensor}/pose", self.vehicle)
    }
    /// A simulated flight's truth (JSON; `/bincode` too).
    pub fn truth(&self, sensor: &str) -> String {
        format!("{ROOT}/{}/{sensor}/truth", self.vehicle)
    }
    /// Image patches of a sensor (bincode [`emtrack_msgs::remote::RemotePatch`]).
    pub fn patch(&self, sensor: &str) -> String {
        format!("{ROOT}/{}/{sensor}/patch", self.vehicle)
    }
    /// Velocity commands of a remote planner (JSON).
    pub fn cmd_vel(&self) -> String {
        format!("{ROOT}/{}/cmd_vel", self.vehicle)
    }
    /// Queryable (authenticated link only): commands to a target's estimator.
    pub fn command(&self, target: &str) -> String {
        format!("{ROOT}/{}/{target}/command", self.vehicle)
    }
}

/// A Zenoh config: the JSON5 file if given (Zenoh's defaults otherwise), then each
/// `(key, json5 value)` override, e.g. `("listen/endpoints", r#"["tcp/127.0.0.1:0"]"#)`.
pub fn session_config(file: Option<&Path>, overrides: &[(&str, String)]) -> Result<zenoh::Config> {
    let mut config = match file {
        Some(path) => zenoh::Config::from_file(path).map_err(|e| Error::Config {
            file: path.display().to_string(),
            message: e.to_string(),
        })?,
        None => zenoh::Config::default(),
    };
    for (key, value) in overrides {
        config.insert_json5(key, value).map_err(|e| Error::Config {
            file: format!("<override {key} = {value}>"),
            message: e.to_string(),
        })?;
    }
    Ok(config)
}

/// One Zenoh session as a config file names it: a JSON5 Zenoh config and `key = json5 value`
/// overrides (the `[zenoh]` tables of the gateway and the vehicle's ROS 2 source).
#[derive(Debug, Clone, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSession {
    /// Zenoh JSON5 config (relative to the working directory); Zenoh's defaults without.
    pub config: Option<std::path::PathBuf>,
    /// Overrides, e.g. `"listen/endpoints" = '["tcp/127.0.0.1:7447"]'`.
    #[serde(default)]
    pub set: std::collections::BTreeMap<String, String>,
}

impl ZenohSession {
    /// The session's Zenoh config (file, relative to `dir`, and overrides), checked but not
    /// opened.
    pub fn config(&self, dir: &Path) -> Result<zenoh::Config> {
        let overrides: Vec<(&str, String)> = self
            .set
            .iter()
            .map(|(k, v)| (k.as_str(), v.clone()))
            .collect();
        let file = self.config.as_ref().map(|f| dir.join(f));
        session_config(file.as_deref(), &overrides)
    }

    /// Opens the session (paths relative to the working directory).
    pub fn open(&self) -> Result<zenoh::Session> {
        open(self.config(Path::new("."))?)
    }
}

/// Resolves when SIGINT or SIGTERM arrives (for the async remote clients).
pub async fn stop_signal() {
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term => {}
    }
}

/// A multi-thread async runtime for the remote clients (Zenoh panics in a current-thread one).
pub fn runtime() -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
}

/// Opens a session (Zenoh's own runtime; callable from any thread, no async needed).
pub fn open(config: zenoh::Config) -> Result<zenoh::Session> {
    zenoh::open(config)
        .wait()
        .map_err(|e| Error::zenoh("opening a session", e))
}

/// Opens a session to a vehicle that may not be up yet, as a ground tool must (a ground station
/// is often started before the vehicle, and a vehicle reboots): one attempt first; if it cannot
/// connect, says once that it waits for `what`, then keeps trying with Zenoh's own backoff
/// (1, 2, 4, 4, … s) for at most `wait` (without: until it connects, or a signal). Once open, a
/// client whose vehicle restarts reconnects by itself and declares its subscribers and
/// queryables again (Zenoh's orchestrator does both), so the tool rides through it.
pub async fn open_waiting(
    config: zenoh::Config,
    what: &str,
    wait: Option<std::time::Duration>,
) -> Result<zenoh::Session> {
    let with_timeout = |ms: i64| {
        let mut c = config.clone();
        c.insert_json5("connect/timeout_ms", &ms.to_string())
            .map_err(|e| Error::Config {
                file: "<override connect/timeout_ms>".into(),
                message: e.to_string(),
            })
            .map(|()| c)
    };
    match zenoh::open(with_timeout(0)?).await {
        Ok(session) => return Ok(session),
        Err(e) => tracing::info!(
            "waiting for {what}: {e} (retrying every 1–4 s{})",
            wait.map_or(String::new(), |w| format!(
                ", for at most {:.0} s",
                w.as_secs_f64()
            ))
        ),
    }
    let ms = wait.map_or(-1, |w| {
        i64::try_from(w.as_millis()).unwrap_or(i64::MAX).max(1)
    });
    zenoh::open(with_timeout(ms)?)
        .await
        .map_err(|e| Error::zenoh(format!("connecting to {what}"), e))
}

/// A Zenoh client config: `file` (if any); when `endpoints` is not empty, client mode
/// connecting to them with multicast scouting off (a ground tool, a peer of the bench); then,
/// when `listen` is not empty, peer mode listening on it with multicast scouting off (a remote
/// planner the gateway connects to). Both given: a peer (the later override) that connects
/// and listens.
pub fn client_config(
    file: Option<&std::path::Path>,
    endpoints: &[String],
    listen: &[String],
) -> Result<zenoh::Config> {
    let json = |key: &str, list: &[String]| {
        serde_json::to_string(list).map_err(|e| Error::Config {
            file: format!("<{key}>"),
            message: e.to_string(),
        })
    };
    let mut overrides = Vec::new();
    if !endpoints.is_empty() {
        overrides.push(("mode", "\"client\"".to_owned()));
        overrides.push(("connect/endpoints", json("connect/endpoints", endpoints)?));
        overrides.push(("scouting/multicast/enabled", "false".to_owned()));
    }
    if !listen.is_empty() {
        overrides.push(("mode", "\"peer\"".to_owned()));
        overrides.push(("listen/endpoints", json("listen/endpoints", listen)?));
        overrides.push(("scouting/multicast/enabled", "false".to_owned()));
    }
    session_config(file, &overrides)
}

/// Declares a liveliness token on `key`.
pub fn declare_token(
    session: &zenoh::Session,
    key: &str,
) -> Result<zenoh::liveliness::LivelinessToken> {
    session
        .liveliness()
        .declare_token(key.to_owned())
        .wait()
        .map_err(|e| Error::zenoh(format!("liveliness token {key}"), e))
}

/// The ROS 2 node `namespace`/`name` of domain `domain` on `session` (rmw_zenoh's identity of a
/// node: the session's Zenoh id, no security enclave), with its liveliness token declared.
pub fn ros2_node(
    session: &zenoh::Session,
    domain: u32,
    namespace: &str,
    name: &str,
) -> Result<(
    emtrack_ros2::graph::Node,
    zenoh::liveliness::LivelinessToken,
)> {
    let node = emtrack_ros2::graph::Node {
        domain,
        zid: session.zid().to_string(),
        namespace: namespace.to_owned(),
        name: name.to_owned(),
        enclave: "/".into(),
    };
    let token = declare_token(session, &node.token())?;
    Ok((node, token))
}

/// The encoding of a bincode sample of `schema`.
pub fn bincode_encoding(schema: &str) -> Encoding {
    Encoding::APPLICATION_OCTET_STREAM.with_schema(schema.to_owned())
}

/// The JSON and bincode publishers of one datum.
pub struct DualPublisher {
    json: zenoh::pubsub::Publisher<'static>,
    bincode: zenoh::pubsub::Publisher<'static>,
}

impl DualPublisher {
    /// Publishers on `key` (JSON) and `key/bincode` with `schema`: express, real-time
    /// priority, dropped rather than blocking under congestion.
    pub fn declare(session: &zenoh::Session, key: &str, schema: &str) -> Result<Self> {
        let declare = |k: String, encoding: Encoding| {
            session
                .declare_publisher(k.clone())
                .encoding(encoding)
                .express(true)
                .priority(Priority::RealTime)
                .congestion_control(CongestionControl::Drop)
                .wait()
                .map_err(|e| Error::zenoh(format!("publisher on {k}"), e))
        };
        Ok(Self {
            json: declare(key.to_owned(), Encoding::APPLICATION_JSON)?,
            bincode: declare(format!("{key}/bincode"), bincode_encoding(schema))?,
        })
    }

    /// Puts `value` in both encodings.
    pub fn put<T: Serialize>(&self, value: &T) -> Result<()> {
        let json = serde_json::to_vec(value).map_err(|e| Error::zenoh("encoding JSON", e))?;
        self.put_bytes(json, remote::to_bincode(value))
    }

    /// Puts one datum already encoded, JSON first: for a caller that keeps the bytes (the
    /// latest estimate, for queries), so that the datum is encoded only once.
    pub fn put_bytes(&self, json: Vec<u8>, bincode: Vec<u8>) -> Result<()> {
        self.json
            .put(json)
            .wait()
            .map_err(|e| Error::zenoh("put JSON", e))?;
        self.bincode
            .put(bincode)
            .wait()
            .map_err(|e| Error::zenoh("put bincode", e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped(name: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../config/zenoh")
            .join(name)
    }

    #[test]
    fn every_shipped_zenoh_config_loads_with_multicast_scouting_off() {
        let dir = shipped("");
        let mut loaded = 0;
        for entry in std::fs::read_dir(&dir).expect("config/zenoh") {
            let path = entry.expect("entry").path();
            if path.extension().is_some_and(|e| e == "json5") {
                let config = session_config(Some(&path), &[])
                    .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                // Peers connect to the endpoints they are given; nothing is discovered.
                assert_eq!(
                    config
                        .get_json("scouting/multicast/enabled")
                        .ok()
                        .as_deref(),
                    Some("false"),
                    "{}",
                    path.display()
                );
                loaded += 1;
            }
        }
        assert!(loaded >= 6, "{loaded} configs in {}", dir.display());
    }

    #[test]
    fn a_broken_config_or_override_names_what_is_wrong() {
        let missing = session_config(Some(Path::new("/nonexistent/vehicle.json5")), &[])
            .expect_err("missing file");
        assert!(
            missing.to_string().contains("/nonexistent/vehicle.json5"),
            "{missing}"
        );
        let bad_key =
            session_config(None, &[("listen/endpoint", "[]".into())]).expect_err("misspelled key");
        assert!(bad_key.to_string().contains("listen/endpoint"), "{bad_key}");
    }

    #[test]
    fn keys_follow_the_documented_layout() {
        let k = Keys::new("uav7");
        assert_eq!(k.estimate("target0"), "emtrack/uav7/target0/estimate");
        assert_eq!(
            k.estimate_bincode("target0"),
            "emtrack/uav7/target0/estimate/bincode"
        );
        assert_eq!(k.status("camera"), "emtrack/uav7/camera/status");
        assert_eq!(k.alive("camera"), "emtrack/uav7/alive/camera");
        assert_eq!(k.command("target0"), "emtrack/uav7/target0/command");
    }
}
