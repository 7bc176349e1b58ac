//! emtrack's estimation core: the math of the bearing-strength method, and nothing else.
//!
//! A moving passive sensor sees an emitter of unknown power. Each frame gives a bearing `g̃`
//! (unit vector to the emitter) and a strength `ñ` falling off as `n_e / r²`. The state
//! `[p_e, v_e, c = sqrt(n_e)]` is estimated by Kalman filters ([`filter`]) whose strength row
//! makes the range observable even when the sensor flies straight down the line of sight,
//! where bearing-only tracking fails ([`observability`]). The posterior Cramér–Rao bound
//! ([`pcrlb`]) and chi-square statistics ([`stats`]) are here so every claim about the filters
//! can be checked against Monte Carlo figures.
//!
//! Frame conventions at the vehicle edge (NED/FRD to ENU/FLU, the camera mounting) are in
//! [`frames`].
//!
//! This crate does no I/O, reads no clock and spawns nothing: the services and the CLI wire it
//! up. That is what keeps it testable and benchmarkable.

#![forbid(unsafe_code)]

pub mod camera;
pub mod error;
pub mod filter;
pub mod frames;
pub mod geometry;
pub mod observability;
pub mod pcrlb;
pub mod stats;
pub mod tracker;

pub use error::{Error, Result};
