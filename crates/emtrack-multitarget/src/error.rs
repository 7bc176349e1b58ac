//! Errors of the multi-target layer.

/// What went wrong.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration value is out of range.
    #[error("multi-target config `{name}`: {reason}")]
    Config {
        /// The key.
        name: &'static str,
        /// Why.
        reason: String,
    },
    /// A frame older than the last one.
    #[error("frame stamp {stamp_ns} ns is before the last frame's {last_ns} ns")]
    StampBackwards {
        /// This frame's stamp.
        stamp_ns: u64,
        /// The last accepted frame's.
        last_ns: u64,
    },
    /// A frame with a non-finite sensor position.
    #[error("frame sensor position is not finite")]
    SensorNotFinite,
    /// The estimation core refused something.
    #[error(transparent)]
    Core(#[from] emtrack_core::Error),
}

/// Result of this crate.
pub type Result<T> = std::result::Result<T, Error>;
