//! The one error type of `emtrack-bus`.

use thiserror::Error;

/// Everything the bus can fail at.
#[derive(Debug, Error)]
pub enum Error {
    /// An iceoryx2 call failed.
    #[error("iceoryx2: {what}: {detail}")]
    Iceoryx2 {
        /// What was being done.
        what: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// A service name or prefix that iceoryx2 does not accept.
    #[error("invalid {what} `{value}`: {detail}")]
    InvalidName {
        /// Which kind of name.
        what: &'static str,
        /// The value.
        value: String,
        /// Why.
        detail: String,
    },
    /// A configuration file that cannot be used.
    #[error("{file}: {message}")]
    Config {
        /// The file.
        file: String,
        /// What is wrong, naming the key where the parser knows it.
        message: String,
    },
    /// A frame payload whose length differs from the service's fixed frame size.
    #[error("frame of {got} bytes on a service of {expected}-byte frames")]
    FrameSize {
        /// The service's frame size.
        expected: usize,
        /// What was offered.
        got: usize,
    },
    /// No shared-memory sample could be loaned for a frame (every sample in use). The frame
    /// is not sent and takes no sequence number; the camera counts it (`loan_failures`).
    #[error("iceoryx2: no frame could be loaned: {0}")]
    LoanFailed(String),
    /// An operating-system call outside iceoryx2 failed (the loop's timerfd).
    #[error("{0}")]
    Os(String),
}

impl Error {
    /// Wraps an iceoryx2 error with what was being done.
    pub fn iox(what: impl Into<String>, e: impl std::fmt::Debug) -> Self {
        Error::Iceoryx2 {
            what: what.into(),
            detail: format!("{e:?}"),
        }
    }
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, Error>;
