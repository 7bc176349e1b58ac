//! emtrack's pursuit, without processes: what turns an estimate into a velocity command, what
//! decides whether a vehicle flies that command, and how a simulated multirotor answers it.
//!
//! - [`guidance`]: the planner's guidance (intercept, standoff, orbit, acquisition along the
//!   bearing), in the wire types it reads and writes.
//! - [`gate`]: the one safety gate every vehicle link (simulated, MAVLink, motion capture)
//!   flies commands through: refused, held, released.
//! - [`multirotor`]: the simulated airframe under an autopilot's velocity loop.
//! - [`heading`]: which way the vehicle faces.
//!
//! The planner and vehicle processes run these; so does the closed-loop Monte Carlo of
//! `emtrack-sim`, which is why they live in a library rather than in the services.

#![forbid(unsafe_code)]

pub mod gate;
pub mod guidance;
pub mod heading;
pub mod multirotor;

pub use gate::{CommandGate, GateConfig, Setpoint};
pub use guidance::Guidance;
pub use heading::{YawMode, heading_to};
pub use multirotor::{Multirotor, MultirotorConfig};

/// What a pursuit setting can be wrong with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A number outside what can fly.
    #[error("`{key}` {expected}: got {value}")]
    OutOfRange {
        /// The config key, e.g. `guidance.speed_mps`.
        key: &'static str,
        /// The allowed range, in words.
        expected: String,
        /// What was given.
        value: f64,
    },
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, Error>;
