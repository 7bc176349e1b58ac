//! A single-target track around an [`Estimator`]: initialization from the first detection,
//! gating, coasting through missed frames, loss and re-initialization, counters, and the live
//! observability figure.
//!
//! Lifecycle (`TrackStatus`):
//! - no track → first usable detection → **initializing** (mean on the ray at the prior range);
//! - **initializing** → **tracking** once the position std is below
//!   `converged_sigma_ratio × range` (and it stays tracking while measurements are fused, even
//!   when the range later shrinks below what that ratio would demand);
//! - a frame without a fused measurement (no detection, or gated out) → **coasting**
//!   (prediction only, the covariance grows through `Q`);
//! - no fused measurement for `max_coast_ns`, or the position std beyond
//!   `max_position_sigma_m` → **lost**; the track is dropped and the next detection starts a new
//!   one;
//! - `strength_lockout_frames` valid strengths in a row refused by the gate → the track is
//!   inconsistent (typically: range and power drifted through a stretch of bearing-only
//!   updates, e.g. while the flare saturated, and the now-precise strength disagrees with
//!   them). Gating it forever would lock out the one measurement that can fix the range, so the
//!   track is restarted from the current frame, with a range prior centred on the current
//!   estimate and at least half of it wide.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::filter::{
    Covariance, Degradation, Estimator, FilterKind, FilterOptions, Gate, InitConfig, Measurement,
    NoiseModel, RangePrior, State, UpdateKind, UpdateReport, initial_belief, new_estimator,
};
use crate::geometry::Vec3;
use crate::observability::{NOT_OBSERVABLE_BELOW, ObservabilityWindow};

/// How a track is run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// Estimator (`default` → [`FilterKind::DEFAULT`]).
    pub filter: FilterKind,
    /// Noise model.
    pub noise: NoiseModel,
    /// Initialization from the first detection.
    pub init: InitConfig,
    /// Probability with which a consistent filter passes each innovation gate; `None` gates
    /// nothing.
    pub gate_probability: Option<f64>,
    /// A track with no fused measurement for this long is lost, ns.
    pub max_coast_ns: u64,
    /// A track whose position std (sqrt of the trace) exceeds this is lost, m.
    pub max_position_sigma_m: f64,
    /// Initializing → tracking when the position std is below this fraction of the range.
    pub converged_sigma_ratio: f64,
    /// Window of the live observability figure, ns; 0 computes no figure (it costs about 5 µs
    /// a frame with a 2 s window at 50 Hz, which a tracker of many tracks does not spend on
    /// each): `observability` is then 0 and `observable` false.
    pub observability_window_ns: u64,
    /// Floor of `c = sqrt(n_e)`.
    pub min_sqrt_power: f64,
    /// Restart the track after this many valid strengths in a row refused by the gate (0 never).
    pub strength_lockout_frames: u32,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            filter: FilterKind::DEFAULT,
            noise: NoiseModel::paper(),
            init: InitConfig::default(),
            gate_probability: Some(0.999),
            max_coast_ns: 1_000_000_000,
            max_position_sigma_m: 100.0,
            converged_sigma_ratio: 0.1,
            observability_window_ns: 2_000_000_000,
            min_sqrt_power: 1e-6,
            strength_lockout_frames: 10,
        }
    }
}

impl TrackerConfig {
    fn filter_options(&self) -> Result<FilterOptions> {
        Ok(FilterOptions {
            noise: self.noise.validated()?,
            gate: self
                .gate_probability
                .map(Gate::with_probability)
                .transpose()?,
            min_sqrt_power: self.min_sqrt_power,
        })
    }
}

/// Where a track stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackStatus {
    /// Started from one frame; range and power not yet resolved.
    Initializing,
    /// Converged and fusing measurements.
    Tracking,
    /// No measurement fused this frame; predicting.
    Coasting,
    /// No track (never started, or dropped).
    Lost,
}

/// What a frame brought.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Observation {
    /// The emitter was detected.
    Detected(Measurement),
    /// The frame was processed but nothing was found.
    Missed {
        /// Frame stamp, ns.
        stamp_ns: u64,
        /// Sensor position at that stamp.
        sensor_position: Vec3,
    },
}

impl TrackOutput {
    /// The output of a frame without a track.
    pub fn lost(stamp_ns: u64) -> Self {
        Self {
            stamp_ns,
            status: TrackStatus::Lost,
            state: None,
            covariance: None,
            update: None,
            observability: 0.0,
            observable: false,
            initialized: false,
        }
    }
}

impl Observation {
    /// Stamp of the frame.
    pub fn stamp_ns(&self) -> u64 {
        match self {
            Observation::Detected(m) => m.stamp_ns,
            Observation::Missed { stamp_ns, .. } => *stamp_ns,
        }
    }

    fn sensor_position(&self) -> Vec3 {
        match self {
            Observation::Detected(m) => m.sensor_position,
            Observation::Missed {
                sensor_position, ..
            } => *sensor_position,
        }
    }
}

/// Counters of everything a tracker did, so no frame disappears silently.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TrackerCounters {
    /// Observations offered.
    pub frames: u64,
    /// Updates with bearing and strength.
    pub full_updates: u64,
    /// Updates with the bearing only.
    pub bearing_only_updates: u64,
    /// Detections refused by the bearing gate.
    pub gated: u64,
    /// Frames without detection.
    pub missed: u64,
    /// Observations refused as invalid (NaN, non-unit bearing, stamps backwards, numerical
    /// failure).
    pub invalid: u64,
    /// Strengths that were offered but unusable (non-finite, ≤ 0) or gated.
    pub strength_rejected: u64,
    /// Tracks started.
    pub initializations: u64,
    /// Tracks dropped.
    pub losses: u64,
    /// Updates after which `c` had to be held at its floor.
    pub power_clamped: u64,
    /// Tracks restarted because the gate kept refusing valid strengths.
    pub strength_lockouts: u64,
    /// Tracks dropped because a predict or update left a non-finite state or a negative
    /// variance (an absurd configuration or input the checks could not foresee): the track is
    /// restarted from the next detection rather than published corrupted.
    #[serde(default)]
    pub numerical_failures: u64,
}

/// The result of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackOutput {
    /// Frame stamp, ns.
    pub stamp_ns: u64,
    /// Status after the frame.
    pub status: TrackStatus,
    /// The estimate (also the last one when the track was just lost); `None` without a track.
    pub state: Option<State>,
    /// Its covariance.
    pub covariance: Option<Covariance>,
    /// What the update did, if one ran.
    pub update: Option<UpdateReport>,
    /// The live observability figure (see [`crate::observability`]).
    pub observability: f64,
    /// `observability >= NOT_OBSERVABLE_BELOW`.
    pub observable: bool,
    /// Whether this frame started a new track.
    pub initialized: bool,
}

/// A single-target tracker.
///
/// # Example
///
/// A track started from one detection with a range prior, then fed frames; a frame with
/// nothing detected only predicts.
///
/// ```
/// use emtrack_core::filter::Measurement;
/// use emtrack_core::geometry::Vec3;
/// use emtrack_core::tracker::{Observation, TrackStatus, Tracker, TrackerConfig};
///
/// let mut tracker = Tracker::new(TrackerConfig::default())?;
/// let detection = |k: u64| {
///     Observation::Detected(Measurement {
///         stamp_ns: k * 20_000_000,
///         sensor_position: Vec3::new(0.0, 5.0 + 0.02 * k as f64, 0.0),
///         bearing: Vec3::new(0.0, 1.0, 0.0),
///         strength: Some((1.0 / (5.0 - 0.02 * k as f64)).powi(2)),
///         sqrt_strength_sigma: None,
///     })
/// };
/// let first = tracker.process(&detection(0))?;
/// assert!(first.initialized && first.state.is_some());
/// for k in 1..100 {
///     tracker.process(&detection(k))?;
/// }
/// let out = tracker.process(&Observation::Missed {
///     stamp_ns: 100 * 20_000_000,
///     sensor_position: Vec3::new(0.0, 7.0, 0.0),
/// })?;
/// assert_eq!(out.status, TrackStatus::Coasting);
/// assert_eq!(tracker.counters().frames, 101);
/// # Ok::<(), emtrack_core::Error>(())
/// ```
#[derive(Debug)]
pub struct Tracker {
    config: TrackerConfig,
    options: FilterOptions,
    filter: Option<Box<dyn Estimator>>,
    last_fused_ns: u64,
    converged: bool,
    strength_gated_run: u32,
    window: ObservabilityWindow,
    counters: TrackerCounters,
    last_stamp_ns: Option<u64>,
}

impl Tracker {
    /// A tracker without a track yet. Fails on an invalid configuration.
    pub fn new(config: TrackerConfig) -> Result<Self> {
        let options = config.filter_options()?;
        for (name, v) in [
            ("max_position_sigma_m", config.max_position_sigma_m),
            ("converged_sigma_ratio", config.converged_sigma_ratio),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::InvalidParameter {
                    name,
                    reason: format!("{v} must be finite and > 0"),
                });
            }
        }
        Ok(Self {
            window: ObservabilityWindow::new(config.observability_window_ns),
            config,
            options,
            filter: None,
            last_fused_ns: 0,
            converged: false,
            strength_gated_run: 0,
            counters: TrackerCounters::default(),
            last_stamp_ns: None,
        })
    }

    /// Counters so far.
    pub fn counters(&self) -> &TrackerCounters {
        &self.counters
    }

    /// The configuration.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// Changes the configuration (an operator's command: new noise levels, a new prior) and
    /// drops the track, so the next detection starts one under the new settings. An invalid
    /// configuration is refused and the tracker left as it was.
    pub fn reconfigure(&mut self, change: impl FnOnce(&mut TrackerConfig)) -> Result<()> {
        let mut config = self.config;
        change(&mut config);
        let checked = Tracker::new(config)?;
        self.options = checked.options;
        self.config = config;
        self.window = ObservabilityWindow::new(config.observability_window_ns);
        self.reset();
        Ok(())
    }

    /// Drops the track (e.g. on an operator's reset); the next detection starts a new one.
    pub fn reset(&mut self) {
        if self.filter.take().is_some() {
            self.counters.losses += 1;
        }
        self.converged = false;
        self.window.clear();
    }

    /// Whether the current track has converged (its status became `Tracking`: the position
    /// std below `converged_sigma_ratio` × range once). What a planner waits for before it
    /// pursues a track.
    pub fn converged(&self) -> bool {
        self.filter.is_some() && self.converged
    }

    /// The current track's state, covariance and stamp (`None` without a track).
    pub fn belief(&self) -> Option<(State, Covariance, u64)> {
        self.filter
            .as_ref()
            .map(|f| (f.state(), f.covariance(), f.stamp_ns()))
    }

    /// Predicts the track to `stamp_ns` without fusing anything, so that a multi-target
    /// tracker can test the frame's candidates against the prediction before it chooses which
    /// one this track gets; the frame's [`Tracker::process`] then only updates. Nothing happens
    /// without a track or for a stamp not after the belief's. A failed prediction (a time step
    /// the motion model refuses, a non-finite result) is an error and leaves the belief as it
    /// was.
    pub fn predict_to(&mut self, stamp_ns: u64) -> Result<()> {
        if let Some(filter) = self.filter.as_mut()
            && stamp_ns > filter.stamp_ns()
        {
            filter.predict(stamp_ns)?;
        }
        Ok(())
    }

    /// Processes one frame. An `Err` means the observation was refused (and counted as
    /// `invalid`). One refused by its checks (a non-finite or non-unit bearing, a non-finite
    /// sensor position or strength σ, a stamp going back) changes nothing but the counters.
    /// One that passes them but that the filter then refuses leaves the track predicted to its
    /// stamp (the time has passed); a numerical failure of the update drops the track
    /// (`numerical_failures`), since its state can no longer be trusted.
    pub fn process(&mut self, obs: &Observation) -> Result<TrackOutput> {
        self.counters.frames += 1;
        let result = self.process_inner(obs);
        if result.is_err() {
            self.counters.invalid += 1;
        }
        result
    }

    fn process_inner(&mut self, obs: &Observation) -> Result<TrackOutput> {
        let stamp = obs.stamp_ns();
        if let Some(last) = self.last_stamp_ns
            && stamp < last
        {
            return Err(Error::StampNotIncreasing {
                stamp_ns: stamp,
                current_ns: last,
            });
        }
        if let Observation::Detected(m) = obs {
            m.checked(&self.config.noise)?;
        } else if !obs.sensor_position().iter().all(|v| v.is_finite()) {
            return Err(Error::NotFinite {
                what: "sensor position",
                value: f64::NAN,
            });
        }
        self.last_stamp_ns = Some(stamp);

        self.predict_to(stamp)?;
        let Some(filter) = self.filter.as_mut() else {
            return self.start(obs, self.config.init);
        };
        let update = match obs {
            Observation::Detected(m) => Some(filter.update(m)?),
            Observation::Missed { .. } => {
                self.counters.missed += 1;
                None
            }
        };
        let (x, p) = (filter.state(), filter.covariance());
        if !(x.iter().all(|v| v.is_finite())
            && p.iter().all(|v| v.is_finite())
            && p.diagonal().iter().all(|v| *v >= 0.0))
        {
            self.counters.numerical_failures += 1;
            self.reset();
            return Err(Error::NotFinite {
                what: "filter state after the update (track dropped)",
                value: x
                    .iter()
                    .chain(p.diagonal().iter())
                    .copied()
                    .find(|v| !(v.is_finite() && *v >= 0.0))
                    .unwrap_or(f64::NAN),
            });
        }
        let fused = update.is_some_and(|u| u.kind != UpdateKind::Rejected);
        if let Some(u) = update {
            match (u.kind, u.degradation) {
                (UpdateKind::Full, _) => self.strength_gated_run = 0,
                (_, Some(Degradation::StrengthGated)) => self.strength_gated_run += 1,
                _ => {}
            }
            let lockout = self.config.strength_lockout_frames;
            if lockout > 0
                && self.strength_gated_run >= lockout
                && let Observation::Detected(m) = obs
            {
                self.count(&u);
                return self.restart_from(obs, (x.fixed_rows::<3>(0) - m.sensor_position).norm());
            }
            self.count(&u);
            if fused {
                self.last_fused_ns = stamp;
                self.window
                    .push(stamp, obs.sensor_position(), u.kind == UpdateKind::Full);
            }
        }
        Ok(self.output(obs, (x, p), update, fused, false))
    }

    fn count(&mut self, u: &UpdateReport) {
        match u.kind {
            UpdateKind::Full => self.counters.full_updates += 1,
            UpdateKind::BearingOnly => self.counters.bearing_only_updates += 1,
            UpdateKind::Rejected => self.counters.gated += 1,
        }
        if matches!(
            u.degradation,
            Some(
                crate::filter::Degradation::StrengthInvalid
                    | crate::filter::Degradation::StrengthGated
            )
        ) {
            self.counters.strength_rejected += 1;
        }
        if u.power_clamped {
            self.counters.power_clamped += 1;
        }
    }

    /// Drops the track and starts a new one from `obs` with a range prior at `range_m`.
    fn restart_from(&mut self, obs: &Observation, range_m: f64) -> Result<TrackOutput> {
        self.counters.strength_lockouts += 1;
        self.reset();
        let sigma = match self.config.init.prior {
            RangePrior::Range { sigma_m, .. } => sigma_m.max(0.5 * range_m),
            RangePrior::SqrtPower { .. } => 0.5 * range_m,
        };
        let init = InitConfig {
            prior: RangePrior::Range {
                mean_m: range_m.max(1e-3),
                sigma_m: sigma.max(1e-3),
            },
            ..self.config.init
        };
        self.start(obs, init)
    }

    fn start(&mut self, obs: &Observation, init: InitConfig) -> Result<TrackOutput> {
        let Observation::Detected(m) = obs else {
            self.counters.missed += 1;
            return Ok(TrackOutput::lost(obs.stamp_ns()));
        };
        let prior = initial_belief(m, &init, &self.config.noise)?;
        let filter = new_estimator(self.config.filter, &prior, self.options)?;
        let belief = (filter.state(), filter.covariance());
        self.filter = Some(filter);
        self.counters.initializations += 1;
        self.last_fused_ns = m.stamp_ns;
        self.converged = false;
        self.strength_gated_run = 0;
        self.window.clear();
        let with_strength = self.config.filter.uses_strength()
            && m.checked(&self.config.noise)?.sqrt_strength.is_some();
        self.window
            .push(m.stamp_ns, m.sensor_position, with_strength);
        Ok(self.output(obs, belief, None, true, true))
    }

    fn output(
        &mut self,
        obs: &Observation,
        (x, p): (State, Covariance),
        update: Option<UpdateReport>,
        fused: bool,
        initialized: bool,
    ) -> TrackOutput {
        let stamp = obs.stamp_ns();
        let sensor = obs.sensor_position();
        let pos_sigma = (p[(0, 0)] + p[(1, 1)] + p[(2, 2)]).sqrt();
        let range = (x.fixed_rows::<3>(0) - sensor).norm();
        // 0 with the figure off (`observability_window_ns = 0`: an empty window).
        let observability = self.window.figure(&x, stamp, &sensor, &self.config.noise);
        let lost = stamp.saturating_sub(self.last_fused_ns) > self.config.max_coast_ns
            || pos_sigma.is_nan()
            || pos_sigma > self.config.max_position_sigma_m;
        let status = if lost {
            TrackStatus::Lost
        } else if !fused {
            TrackStatus::Coasting
        } else if self.converged || pos_sigma < self.config.converged_sigma_ratio * range {
            self.converged = true;
            TrackStatus::Tracking
        } else {
            TrackStatus::Initializing
        };
        if lost {
            self.reset();
        }
        TrackOutput {
            stamp_ns: stamp,
            status,
            state: Some(x),
            covariance: Some(p),
            update,
            observability,
            observable: observability >= NOT_OBSERVABLE_BELOW,
            initialized,
        }
    }
}

#[cfg(test)]
mod tests;
