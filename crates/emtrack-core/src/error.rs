//! The one error type of `emtrack-core`.
//!
//! Every variant says what was wrong with which input, so a caller several processes away (a
//! detector written in another language, a remote client) can tell a bad message from a bad
//! configuration without reading this crate's source.

use thiserror::Error;

/// Everything `emtrack-core` can refuse.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum Error {
    /// A value that must be finite was NaN or infinite.
    #[error("{what} is not finite ({value})")]
    NotFinite {
        /// Which quantity.
        what: &'static str,
        /// The offending value (first non-finite component for vectors).
        value: f64,
    },
    /// A vector that must have unit length does not.
    #[error("{what} must be a unit vector, its norm is {norm}")]
    NotUnit {
        /// Which quantity.
        what: &'static str,
        /// Its Euclidean norm.
        norm: f64,
    },
    /// A time step that must be positive was zero or negative.
    #[error("time step must be positive and finite, got {dt_s} s")]
    BadTimeStep {
        /// The step in seconds.
        dt_s: f64,
    },
    /// Stamps went backwards (or repeated where they must increase).
    #[error("stamp {stamp_ns} ns is not after the current stamp {current_ns} ns")]
    StampNotIncreasing {
        /// The rejected stamp.
        stamp_ns: u64,
        /// The stamp already reached.
        current_ns: u64,
    },
    /// A measurement was offered at a stamp the filter has not been predicted to.
    #[error("measurement at {stamp_ns} ns but the filter is at {filter_ns} ns: predict first")]
    StampMismatch {
        /// The measurement stamp.
        stamp_ns: u64,
        /// The filter stamp.
        filter_ns: u64,
    },
    /// A pose lookup would need more extrapolation than configured.
    #[error(
        "pose lookup at {stamp_ns} ns would extrapolate {gap_ns} ns beyond the pose history \
         (limit {limit_ns} ns)"
    )]
    Extrapolation {
        /// The requested stamp.
        stamp_ns: u64,
        /// How far outside the history it lies.
        gap_ns: u64,
        /// The configured limit.
        limit_ns: u64,
    },
    /// Two poses bracketing a lookup are too far apart to interpolate between.
    #[error("pose gap of {gap_ns} ns around {stamp_ns} ns exceeds the limit of {limit_ns} ns")]
    PoseGap {
        /// The requested stamp.
        stamp_ns: u64,
        /// The gap between the bracketing poses.
        gap_ns: u64,
        /// The configured limit.
        limit_ns: u64,
    },
    /// A pose history lookup found nothing at all.
    #[error("no pose received yet")]
    NoPose,
    /// A configuration or model parameter is out of its domain.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter {
        /// Parameter name as it appears in configuration.
        name: &'static str,
        /// What was expected.
        reason: String,
    },
    /// A camera calibration file could not be used.
    #[error("camera_info: {0}")]
    CameraInfo(String),
    /// A pixel could not be turned into a bearing (outside the model's valid domain).
    #[error("pixel ({u}, {v}) cannot be undistorted: {reason}")]
    Undistort {
        /// Column.
        u: f64,
        /// Row.
        v: f64,
        /// Why.
        reason: &'static str,
    },
    /// A point behind the camera or outside the model's field of view cannot be projected.
    #[error("point cannot be projected: {0}")]
    Projection(&'static str),
    /// A linear-algebra step failed (a covariance lost positive definiteness, a solve failed);
    /// the filter state is left as it was before the step.
    #[error("numerical failure in {0}; the filter state was left unchanged")]
    Numerical(&'static str),
    /// The filter has not been initialized yet.
    #[error("the filter has no state yet: initialize it first")]
    Uninitialized,
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, Error>;

/// Checks that every component of `values` is finite.
pub(crate) fn ensure_finite(what: &'static str, values: &[f64]) -> Result<()> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(&value) => Err(Error::NotFinite { what, value }),
        None => Ok(()),
    }
}
