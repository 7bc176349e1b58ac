//! emtrack's multi-target layer: every light of a scene tracked at once over the
//! bearing-strength filters of `emtrack-core`, in Stone Soup's vocabulary.
//!
//! - [`MultiTargetTracker`]: hypothesiser (each track's predicted measurement and chi-square
//!   gates), data associator (global nearest neighbour, an optimal assignment), initiator
//!   (M of N), deleter (coasting time per stage, covariance growth), track ids, and each
//!   track's motion class (static or moving);
//! - [`select`]: the one track a planner pursues, by policy or by id, with every change an
//!   event;
//! - [`metrics`]: GOSPA and the track-identity figures (swaps, breaks, false tracks, time to
//!   confirm) against a known truth.
//!
//! Like `emtrack-core` it does no I/O and reads no clock.

#![forbid(unsafe_code)]

pub mod assign;
pub mod config;
pub mod error;
pub mod metrics;
pub mod select;
pub mod tracker;

pub use config::{MAX_TRACKS, MultiTargetConfig};
pub use error::{Error, Result};
pub use tracker::{
    Candidate, Counters, EndCause, Fate, Frame, Motion, MultiTargetTracker, Stage, StepOutput,
    TrackId, TrackReport,
};
