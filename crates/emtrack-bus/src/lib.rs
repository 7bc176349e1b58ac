//! emtrack's iceoryx2 plumbing, shared by every pipeline process and the launcher.
//!
//! - [`BusConfig`]: the iceoryx2 prefix (which isolates a run's `/dev/shm` and `/tmp/iceoryx2`
//!   files) and the namespace at the root of every service name. Every process builds its
//!   iceoryx2 config from this explicitly, so a run never depends on an `iceoryx2.toml` lying in
//!   the working directory, `~/.config` or `/etc`.
//! - [`Names`]: the service names (docs/messages.md) under that namespace.
//! - [`Sender`] / [`Receiver`]: a publish-subscribe service paired with an event service of the
//!   same name; senders notify after every send so receivers sleep in a WaitSet. [`FrameSender`]
//!   / [`FrameReceiver`] do the same for `[u8]` frames with a [`emtrack_msgs::FrameHeader`].
//! - [`event_loop::EventLoop`]: the WaitSet loop over named inputs, per-input deadlines,
//!   periodic ticks and (for a supervisor) child exits.
//! - [`StatusReporter`]: readiness, health and counters on `<ns>/<process>/status`, and the
//!   process's [`counters`] board, which outlives it.
//! - [`service::Service`] and [`service::serve`]: the one skeleton every service runs on
//!   (arguments, logging, config, node, status, readiness, loop, heartbeat, final counters).
//! - [`load_config`], [`init_logging`], [`monotonic_ns`]: what every process needs.

#![forbid(unsafe_code)]

mod config;
pub mod counters;
pub mod csv;
mod error;
pub mod event_loop;
mod memory_lock;
pub mod names;
mod node;
pub mod service;
mod status;
mod topic;

pub use config::{
    BusConfig, EPOCH_ENV, init_logging, load_camera_info, load_config, monotonic_ns,
    realtime_minus_monotonic_ns, run_epoch_ns,
};
pub use error::{Error, Result};
pub use memory_lock::{LOCK_MEMORY_ENV, lock_memory_if_asked};
pub use names::Names;
pub use node::{create_node, remove_dead_nodes, remove_run_files};
pub use status::{RESTART_ENV, StatusReporter, restart};
pub use topic::{FrameReceiver, FrameSender, Qos, Receiver, Sampler, Sender, frame_qos};

/// The iceoryx2 service flavour every emtrack process uses (inter-process, single-threaded).
pub type Ipc = iceoryx2::service::ipc::Service;
