//! Readiness, health and counters of a process on `<ns>/<process>/status`.

use emtrack_msgs::{Status, process_state};
use iceoryx2::node::Node;

use crate::Ipc;
use crate::config::monotonic_ns;
use crate::error::Result;
use crate::names::Names;
use crate::topic::{Qos, Sender};

/// Publishes one process's [`Status`]; history 1, so a launcher that subscribes late still sees
/// the latest.
#[derive(Debug)]
pub struct StatusReporter {
    name: String,
    sender: Sender<Status>,
    /// Which restart of this process within its run this incarnation is (0: the first start),
    /// from `EMTRACK_RESTART`, set by `emtrack run`.
    restart: u64,
}

/// Environment variable through which `emtrack run` tells a process which restart it is.
pub const RESTART_ENV: &str = "EMTRACK_RESTART";

impl StatusReporter {
    /// Opens `<ns>/<process>/status`.
    pub fn open(node: &Node<Ipc>, names: &Names, process: &str) -> Result<Self> {
        let restart = std::env::var(RESTART_ENV)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        if restart > 0 {
            tracing::info!(
                restart,
                "restarted by the launcher: starting from a clean state (nothing carried over \
                 from the previous incarnation but the configuration)"
            );
        }
        Ok(Self {
            name: process.to_owned(),
            sender: Sender::open(node, &names.status(process)?, Qos::LATEST)?,
            restart,
        })
    }

    /// Which restart this incarnation is (0: first start).
    pub fn restart(&self) -> u64 {
        self.restart
    }

    /// Publishes `state` (a [`process_state`] code) with `counters`, and `restarted` (1 when
    /// this incarnation is a restart: summed over a run's incarnations it counts the restarts).
    pub fn report(&self, state: u32, counters: &[(&str, u64)]) -> Result<()> {
        let mut all = counters.to_vec();
        all.push(("restarted", u64::from(self.restart > 0)));
        self.sender
            .send(Status::new(&self.name, state, monotonic_ns(), &all))
            .map(|_| ())
    }

    /// Ports open, entering the loop.
    pub fn ready(&self, counters: &[(&str, u64)]) -> Result<()> {
        tracing::info!("ready");
        self.report(process_state::READY, counters)
    }

    /// Leaving the loop: the final counters.
    pub fn stopped(&self, counters: &[(&str, u64)]) -> Result<()> {
        tracing::info!(?counters, "stopped");
        self.report(process_state::STOPPED, counters)
    }
}
