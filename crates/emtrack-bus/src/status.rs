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
}

impl StatusReporter {
    /// Opens `<ns>/<process>/status`.
    pub fn open(node: &Node<Ipc>, names: &Names, process: &str) -> Result<Self> {
        Ok(Self {
            name: process.to_owned(),
            sender: Sender::open(node, &names.status(process)?, Qos::LATEST)?,
        })
    }

    /// Publishes `state` (a [`process_state`] code) with `counters`.
    pub fn report(&self, state: u32, counters: &[(&str, u64)]) -> Result<()> {
        self.sender
            .send(Status::new(&self.name, state, monotonic_ns(), counters))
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
