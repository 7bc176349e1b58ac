//! How a multi-target tracker is run: the per-track filter, the association, and the lifecycle
//! of a track (Stone Soup's initiator and deleter as numbers).

use emtrack_core::geometry::ns_from_seconds;
use emtrack_core::tracker::TrackerConfig;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The most tracks a tracker holds at once (the capacity of the tracks message).
pub const MAX_TRACKS: usize = 64;

/// The configuration of a [`crate::MultiTargetTracker`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MultiTargetConfig {
    /// Every track's filter, initialization and gate (`gate_probability` is also the
    /// association gate; it must be set). Its `max_coast_ns` is raised to the confirmed
    /// tracks' coasting time if below it. Its `observability_window_ns` must be 0 (the
    /// default here): the live observability figure costs about 5 µs a track a frame, half a
    /// tracker step's budget for each of ten tracks.
    pub track: TrackerConfig,
    /// A tentative track is confirmed once `confirm_hits` of its last `confirm_window` frames
    /// brought it a candidate (M of N). A glint lives a few frames, and a tentative track's
    /// wide gate picks up a random one now and then: 8 of 10 is what keeps the `clutter`
    /// scene's glints (2 a frame) from confirming (5 of 8 confirmed 0.75 false tracks a run),
    /// while a light detected 9 frames in 10 is confirmed within 0.2 s in 95 % of its starts.
    pub confirm_hits: u32,
    /// N of the M-of-N rule, frames (at most 64).
    pub confirm_window: u32,
    /// A tentative track without a candidate for this long is deleted, s.
    pub tentative_max_coast_s: f64,
    /// A confirmed track without a candidate for this long is deleted, s.
    pub confirmed_max_coast_s: f64,
    /// Tracks held at once; candidates that would start more are counted `track_capacity`.
    pub max_tracks: usize,
    /// Speed that tells a moving light from a static one, m/s: `moving` when the speed less
    /// twice its σ is above it, `static` when the speed plus twice its σ is below it.
    pub moving_speed_mps: f64,
}

impl Default for MultiTargetConfig {
    fn default() -> Self {
        Self {
            track: TrackerConfig {
                observability_window_ns: 0,
                ..TrackerConfig::default()
            },
            confirm_hits: 8,
            confirm_window: 10,
            tentative_max_coast_s: 0.2,
            confirmed_max_coast_s: 1.0,
            max_tracks: 32,
            moving_speed_mps: 0.25,
        }
    }
}

impl MultiTargetConfig {
    /// Checks every number, naming the first that is wrong.
    pub fn validated(mut self) -> Result<Self> {
        let bad = |name: &'static str, reason: String| Err(Error::Config { name, reason });
        if self.track.gate_probability.is_none() {
            return bad(
                "track.gate_probability",
                "must be set: it is the association gate".into(),
            );
        }
        if self.track.observability_window_ns != 0 {
            return bad(
                "track.observability_window_ns",
                format!(
                    "{} must be 0: tracks of a multi-target tracker compute no live observability figure",
                    self.track.observability_window_ns
                ),
            );
        }
        if !(1..=64).contains(&self.confirm_window) {
            return bad(
                "confirm_window",
                format!("{} is not in 1..=64", self.confirm_window),
            );
        }
        if !(1..=self.confirm_window).contains(&self.confirm_hits) {
            return bad(
                "confirm_hits",
                format!(
                    "{} is not in 1..=confirm_window ({})",
                    self.confirm_hits, self.confirm_window
                ),
            );
        }
        for (name, v) in [
            ("tentative_max_coast_s", self.tentative_max_coast_s),
            ("confirmed_max_coast_s", self.confirmed_max_coast_s),
            ("moving_speed_mps", self.moving_speed_mps),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 3600.0) {
                return bad(name, format!("{v} must be finite, > 0 and ≤ 3600"));
            }
        }
        if !(1..=MAX_TRACKS).contains(&self.max_tracks) {
            return bad(
                "max_tracks",
                format!("{} is not in 1..={MAX_TRACKS}", self.max_tracks),
            );
        }
        if self.tentative_max_coast_s > self.confirmed_max_coast_s {
            return bad(
                "tentative_max_coast_s",
                format!(
                    "{} is above confirmed_max_coast_s ({}): a tentative track would outlive a confirmed one",
                    self.tentative_max_coast_s, self.confirmed_max_coast_s
                ),
            );
        }
        let confirmed_ns = ns_from_seconds(self.confirmed_max_coast_s);
        self.track.max_coast_ns = self.track.max_coast_ns.max(confirmed_ns);
        Ok(self)
    }
}
