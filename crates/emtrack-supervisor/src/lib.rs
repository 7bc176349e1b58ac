//! emtrack's process supervision, as a library with machine-readable events.
//!
//! - [`RunConfig`]: the run configuration `emtrack run` reads (`config/demo.toml`).
//! - [`Supervisor`]: starts the processes in order, each once the one before reported ready;
//!   reaps them the moment they exit (SIGCHLD) and restarts them with exponential backoff;
//!   kills a process that stopped reporting (the watchdog); stops them in reverse order; and
//!   keeps every process's counters, summed over its incarnations, from counter boards that
//!   outlive the processes (`emtrack_bus::counters`). Everything it does is an [`Event`].
//! - [`harness`]: runs `emtrack run --events` as a child and waits on its events: the test
//!   suite and `emtrack bench` both drive the pipeline through it.
//!
//! What the processes compute (frames, estimates, errors) is not the supervisor's business:
//! `emtrack run`'s scoring observes the run beside it.

#![forbid(unsafe_code)]

mod child;
mod config;
mod event;
pub mod harness;
pub mod procfs;
pub mod scheduling;
mod supervisor;

pub use child::{ProcessReport, cpu_seconds, cpu_seconds_precise};
pub use config::{ProcessSpec, Readiness, RunConfig, RunSection};
pub use event::Event;
pub use supervisor::{Counts, Supervisor};
