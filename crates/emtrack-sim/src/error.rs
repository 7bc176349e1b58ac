//! The one error type of `emtrack-sim`.

use thiserror::Error;

/// Everything the simulator can refuse.
#[derive(Debug, Error)]
pub enum Error {
    /// A name (scenario, truth mode) that does not exist.
    #[error("unknown {what} `{name}`; expected one of: {expected}")]
    UnknownName {
        /// What kind of name.
        what: &'static str,
        /// The name given.
        name: String,
        /// The valid names.
        expected: String,
    },
    /// A study that cannot run as configured.
    #[error("{0}")]
    Config(String),
    /// The estimation core refused something.
    #[error(transparent)]
    Core(#[from] emtrack_core::Error),
    /// The multi-target layer refused something.
    #[error(transparent)]
    MultiTarget(#[from] emtrack_multitarget::Error),
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, Error>;
