//! Readiness, health and counters of a process on `<ns>/<process>/status`, and its counter
//! board.

use emtrack_msgs::{Status, process_state};
use iceoryx2::node::Node;

use crate::Ipc;
use crate::config::monotonic_ns;
use crate::counters::CounterBoard;
use crate::error::Result;
use crate::names::Names;
use crate::topic::{Qos, Sender};

/// Publishes one process's [`Status`] (history 1, so a launcher that subscribes late still sees
/// the latest) and keeps its counter board (see [`crate::counters`]) up to date.
///
/// ```no_run
/// use emtrack_bus::{BusConfig, Names, StatusReporter, create_node};
///
/// let bus = BusConfig::default();
/// let node = create_node(&bus, "detector")?;
/// let status = StatusReporter::open(&node, &Names::new(&bus.namespace), "detector")?;
/// let mut frames = 0;
/// status.ready([("frames", frames)])?;
/// // For every frame: count it before its effect, on the board (cheap, no wake-up).
/// frames += 1;
/// status.record([("frames", frames)]);
/// // Once a second: the status, which the launcher's watchdog waits for.
/// status.report(emtrack_msgs::process_state::READY, [("frames", frames)])?;
/// # Ok::<(), emtrack_bus::Error>(())
/// ```
#[derive(Debug)]
pub struct StatusReporter {
    name: String,
    sender: Sender<Status>,
    board: Option<CounterBoard>,
    /// Which restart of this process within its run this incarnation is (0: the first start),
    /// from `EMTRACK_RESTART`, set by `emtrack run`.
    restart: u64,
}

/// Environment variable through which `emtrack run` tells a process which restart it is.
pub const RESTART_ENV: &str = "EMTRACK_RESTART";

/// Which restart of this process within its run this incarnation is, from [`RESTART_ENV`]
/// (0: the first start, or a process started without the launcher).
pub fn restart() -> u64 {
    std::env::var(RESTART_ENV)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

impl StatusReporter {
    /// Opens `<ns>/<process>/status`.
    pub fn open(node: &Node<Ipc>, names: &Names, process: &str) -> Result<Self> {
        let restart = restart();
        if restart > 0 {
            tracing::info!(
                restart,
                "restarted by the launcher: starting from a clean state (nothing carried over \
                 from the previous incarnation but the configuration)"
            );
        }
        let board = CounterBoard::open(node, names, process, restart)?;
        if board.is_none() {
            tracing::debug!(
                "no counter board (not started by emtrack run): counters in the status only"
            );
        }
        Ok(Self {
            name: process.to_owned(),
            sender: Sender::open(node, &names.status(process)?, Qos::LATEST)?,
            board,
            restart,
        })
    }

    /// Which restart this incarnation is (0: first start).
    pub fn restart(&self) -> u64 {
        self.restart
    }

    /// Writes `counters` to the counter board, if there is one: call it as the work is done
    /// (per frame), before the effect counted, so the board is exact whenever the process dies.
    pub fn record<'n>(&self, counters: impl IntoIterator<Item = (&'n str, u64)>) {
        if let Some(board) = &self.board {
            board.write(counters.into_iter().chain(self.restarted()));
        }
    }

    fn restarted(&self) -> [(&'static str, u64); 1] {
        [(
            emtrack_msgs::counters::RESTARTED,
            u64::from(self.restart > 0),
        )]
    }

    /// Publishes `state` (a [`process_state`] code) with `counters`, and `restarted` (1 when
    /// this incarnation is a restart: summed over a run's incarnations it counts the restarts);
    /// writes the counters to the board too.
    pub fn report<'n>(
        &self,
        state: u32,
        counters: impl IntoIterator<Item = (&'n str, u64)>,
    ) -> Result<()> {
        let mut all: Vec<(&str, u64)> = counters.into_iter().collect();
        self.record(all.iter().copied());
        all.extend(self.restarted());
        self.sender
            .send(Status::new(&self.name, state, monotonic_ns(), &all))
            .map(|_| ())
    }

    /// The 1 Hz report of a running process: like [`StatusReporter::report`], but a failure
    /// is only logged, because the next report is a second away and the launcher's watchdog
    /// waits `hang_timeout_s` before it acts on a silent process.
    pub fn heartbeat<'n>(&self, state: u32, counters: impl IntoIterator<Item = (&'n str, u64)>) {
        if let Err(e) = self.report(state, counters) {
            tracing::warn!("status not published: {e}");
        }
    }

    /// Ports open, entering the loop: the memory locked first if the launcher asks for it
    /// (see [`crate::lock_memory_if_asked`]).
    pub fn ready<'n>(&self, counters: impl IntoIterator<Item = (&'n str, u64)>) -> Result<()> {
        crate::lock_memory_if_asked()?;
        tracing::info!("ready");
        self.report(process_state::READY, counters)
    }

    /// Leaving the loop: the final counters.
    pub fn stopped<'n>(&self, counters: impl IntoIterator<Item = (&'n str, u64)>) -> Result<()> {
        let counters: Vec<(&str, u64)> = counters.into_iter().collect();
        tracing::info!(?counters, "stopped");
        self.report(process_state::STOPPED, counters)
    }
}
