//! The estimator's fusion stage, in the wire types: sensor poses and measurements in, one
//! [`Estimate`] per measurement out.
//!
//! Each bearing is rotated into the world frame with the pose interpolated to the
//! measurement's stamp (lerp position, slerp attitude, never silent extrapolation), and the
//! tracker of `emtrack-core` runs on it. When measurements stop, [`Fusion::coast`] publishes a
//! predicted estimate until the tracker declares the track lost. Bad poses (NaN, non-unit
//! quaternion, stamps going backwards) and bad measurements are counted and refused, never fused.
//!
//! The estimator process runs this above its ports, and the closed-loop Monte Carlo of
//! `emtrack-sim` and the fuzz targets run the same code without a process.

#![forbid(unsafe_code)]

mod inputs;
mod multi;
mod stage;

pub use multi::{MultiFusion, MultiOutput, MultiTargetSection};
pub use stage::{Answer, Stage};

use crate::inputs::{Inputs, Refused, state_fields};

use emtrack_core::filter::{FilterKind, Measurement as CoreMeasurement};
use emtrack_core::geometry::Vec3;
use emtrack_core::tracker::{Observation, TrackOutput, TrackStatus, Tracker, TrackerConfig};
use emtrack_msgs::counters::estimator::Estimator as Counters;
use emtrack_msgs::{
    CommandAck, Estimate, EstimatorInput, Measurement, SensorPose, TrackerCommand, VERSION,
    command_kind, estimate_flags as ef, measurement_flags as mf, track_status, update_kind,
};
use serde::Deserialize;

/// What the fusion stage is configured with: the tracker and the pose lookup. The estimator's
/// configuration holds these keys at its top level (flattened), beside its ports' names.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(default)]
pub struct FusionConfig {
    /// Tracker: estimator, noise model, initialization, gating, lifecycle.
    pub tracker: TrackerConfig,
    /// Poses kept for interpolation.
    pub pose_history: usize,
    /// Largest extrapolation of the pose history allowed, ms.
    pub max_pose_extrapolation_ms: f64,
    /// Largest gap between two poses that is still interpolated, ms.
    pub max_pose_gap_ms: f64,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            tracker: TrackerConfig::default(),
            pose_history: 400,
            max_pose_extrapolation_ms: 10.0,
            max_pose_gap_ms: 100.0,
        }
    }
}

/// Why a fusion stage cannot be made from a configuration.
pub type Error = emtrack_core::Error;

/// The per-message logic, separate from the ports so tests can drive it.
pub struct Fusion {
    tracker: Tracker,
    inputs: Inputs,
    /// `(stamp, received)` of the last measurement used: what coasting continues from.
    last_measurement: Option<(u64, u64)>,
    last_output: Option<TrackOutput>,
}

pub(crate) fn status_code(s: TrackStatus) -> u32 {
    match s {
        TrackStatus::Lost => track_status::LOST,
        TrackStatus::Initializing => track_status::INITIALIZING,
        TrackStatus::Tracking => track_status::TRACKING,
        TrackStatus::Coasting => track_status::COASTING,
    }
}

pub(crate) fn filter_code(k: FilterKind) -> u32 {
    FilterKind::ALL.iter().position(|f| *f == k).unwrap_or(0) as u32
}

/// σ of sqrt(ñ) from σ of ñ: d sqrt(n) = dn / (2 sqrt(n)); none without a usable strength.
pub(crate) fn sqrt_strength_sigma(strength: Option<f64>, strength_sigma: f64) -> Option<f64> {
    strength
        .filter(|s| *s > 0.0 && strength_sigma > 0.0)
        .map(|s| strength_sigma / (2.0 * s.sqrt()))
}

impl Fusion {
    /// A fusion stage with an empty pose history.
    pub fn new(config: &FusionConfig) -> Result<Self, Error> {
        Ok(Self {
            tracker: Tracker::new(config.tracker)?,
            inputs: Inputs::new(config),
            last_measurement: None,
            last_output: None,
        })
    }

    /// Counts the measurements before the first one received as missed too: for an estimator
    /// started before its front end (the first incarnation, as `emtrack run` starts them).
    pub fn counting_from_measurement_zero(mut self, yes: bool) -> Self {
        self.inputs.counting_from_measurement_zero(yes);
        self
    }

    /// Adds a sensor pose; a bad one is counted and dropped.
    pub fn pose(&mut self, p: &SensorPose) {
        self.inputs.pose(p);
    }

    /// The estimate answering one measurement.
    pub fn measurement(&mut self, m: &Measurement, received_ns: u64) -> Estimate {
        let pose = match self.inputs.accept(m) {
            Ok(pose) => pose,
            Err(why) => {
                if why == Refused::NoPose {
                    self.last_measurement = Some((m.stamp_ns, received_ns));
                }
                return self.refused(m.frame_seq, m.stamp_ns);
            }
        };
        self.last_measurement = Some((m.stamp_ns, received_ns));
        let observation = if m.has(mf::DETECTED) && !m.has(mf::FRAME_REJECTED) {
            let strength = m.has(mf::STRENGTH_VALID).then_some(m.strength);
            Observation::Detected(CoreMeasurement {
                stamp_ns: m.stamp_ns,
                sensor_position: pose.position,
                bearing: pose.to_world(&Vec3::from(m.bearing)),
                strength,
                sqrt_strength_sigma: sqrt_strength_sigma(strength, m.strength_sigma),
            })
        } else {
            Observation::Missed {
                stamp_ns: m.stamp_ns,
                sensor_position: pose.position,
            }
        };
        self.fuse(&observation, m.frame_seq)
    }

    /// A coasting estimate when measurements have stopped: the stamp is the last measurement's
    /// advanced by the wall time since it arrived (the stream's own time base).
    pub fn coast(&mut self, now_ns: u64) -> Option<Estimate> {
        let (stamp, received) = self.last_measurement?;
        self.last_output?.state?;
        let stamp = stamp + now_ns.saturating_sub(received);
        let sensor = self.inputs.latest_position()?;
        self.inputs.counters.coasted += 1;
        Some(self.fuse(
            &Observation::Missed {
                stamp_ns: stamp,
                sensor_position: sensor,
            },
            u64::MAX,
        ))
    }

    fn fuse(&mut self, observation: &Observation, measurement_seq: u64) -> Estimate {
        match self.tracker.process(observation) {
            Ok(out) => {
                self.last_output = Some(out);
                self.estimate(&out, measurement_seq, 0)
            }
            Err(e) => {
                self.inputs.tracker_refused(measurement_seq, &e);
                self.refused(measurement_seq, observation.stamp_ns())
            }
        }
    }

    /// The last estimate again, flagged: the measurement could not be used.
    fn refused(&mut self, measurement_seq: u64, stamp_ns: u64) -> Estimate {
        match self.last_output {
            Some(out) => self.estimate(&out, measurement_seq, ef::MEASUREMENT_REFUSED),
            None => self.estimate(
                &TrackOutput::lost(stamp_ns),
                measurement_seq,
                ef::MEASUREMENT_REFUSED,
            ),
        }
    }

    fn estimate(&mut self, out: &TrackOutput, measurement_seq: u64, extra: u32) -> Estimate {
        let mut e = self
            .inputs
            .estimate(status_code(out.status), out.stamp_ns, measurement_seq);
        e.observability = out.observability;
        e.flags = extra;
        e.filter = filter_code(self.tracker.config().filter);
        if let (Some(x), Some(p)) = (out.state, out.covariance) {
            e.flags |= ef::HAS_STATE;
            (e.position, e.velocity, e.sqrt_power, e.covariance) = state_fields(&x, &p);
        }
        if out.observable {
            e.flags |= ef::OBSERVABLE;
        }
        if out.initialized {
            e.flags |= ef::INITIALIZED;
        }
        if let Some(u) = out.update {
            e.nis = u.nis;
            e.nis_dof = u32::from(u.nis_dof);
            e.update = match u.kind {
                emtrack_core::filter::UpdateKind::Full => update_kind::FULL,
                emtrack_core::filter::UpdateKind::BearingOnly => update_kind::BEARING_ONLY,
                emtrack_core::filter::UpdateKind::Rejected => update_kind::REJECTED,
            };
        }
        e
    }

    /// What `estimate` was made from: the measurement it answers (none for a coast) and the
    /// newest pose drained by then.
    pub fn input(&self, estimate: &Estimate, measurement: Option<&Measurement>) -> EstimatorInput {
        self.inputs.input(estimate, measurement)
    }

    /// Applies an operator's command (already authenticated and authorized by the gateway).
    pub fn command(&mut self, c: &TrackerCommand) -> CommandAck {
        let outcome = if c.version != VERSION {
            Err(format!("command of layout version {}", c.version))
        } else {
            match c.kind {
                command_kind::RESET => {
                    self.tracker.reset();
                    Ok("track reset".to_owned())
                }
                command_kind::SET_PRIOR_RANGE => {
                    let (mean_m, sigma_m) = (c.values[0], c.values[1]);
                    self.tracker
                        .reconfigure(|t| {
                            t.init.prior =
                                emtrack_core::filter::RangePrior::Range { mean_m, sigma_m }
                        })
                        .map(|()| format!("prior range {mean_m} ± {sigma_m} m, track reset"))
                        .map_err(|e| e.to_string())
                }
                command_kind::SET_NOISE => {
                    let v = c.values;
                    self.tracker
                        .reconfigure(|t| {
                            t.noise = emtrack_core::filter::NoiseModel {
                                bearing_sigma: v[0],
                                sqrt_strength_sigma: v[1],
                                accel_sigma: v[2],
                                power_sigma: v[3],
                            }
                        })
                        .map(|()| "noise model replaced, track reset".to_owned())
                        .map_err(|e| e.to_string())
                }
                other => Err(format!("unknown command kind {other}")),
            }
        };
        self.inputs.answer(c, outcome)
    }

    /// The counters so far, the tracker's included: what the estimator publishes on its board.
    pub fn counters(&self) -> Counters {
        let t = self.tracker.counters();
        Counters {
            full_updates: t.full_updates,
            bearing_only_updates: t.bearing_only_updates,
            gated: t.gated,
            initializations: t.initializations,
            losses: t.losses,
            strength_rejected: t.strength_rejected,
            strength_lockouts: t.strength_lockouts,
            numerical_failures: t.numerical_failures,
            ..self.inputs.counters
        }
    }

    /// Counts a measurement found waiting on a coasting deadline (a lost wake-up).
    pub fn received_on_deadline(&mut self, n: u64) {
        self.inputs.counters.received_on_deadline += n;
    }

    /// Counts an estimate published while no consumer was subscribed.
    pub fn unread(&mut self) {
        self.inputs.counters.estimates_unread += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use emtrack_msgs::{input_kind, measurement_flags};

    fn config() -> FusionConfig {
        toml::from_str("[tracker.init]\nvelocity_sigma = 0.5\nprior = { range = { mean_m = 6.0, sigma_m = 3.0 } }")
            .expect("valid")
    }

    fn pose(seq: u64, stamp_ns: u64) -> SensorPose {
        // Looking along +y from (0, 5, 0): optical z = world y, x = x, y = −z.
        let (s, c) = (
            std::f64::consts::FRAC_1_SQRT_2,
            std::f64::consts::FRAC_1_SQRT_2,
        );
        SensorPose {
            version: VERSION,
            reserved: 0,
            seq,
            stamp_ns,
            position: [0.0, 5.0, 0.0],
            orientation_wxyz: [c, -s, 0.0, 0.0],
        }
    }

    fn measurement(seq: u64, stamp_ns: u64) -> Measurement {
        Measurement {
            seq,
            flags: measurement_flags::DETECTED | measurement_flags::STRENGTH_VALID,
            bearing: [0.0, 0.0, 1.0],
            pixel: [319.5, 239.5],
            strength: 0.04,
            strength_sigma: 0.002,
            flux: 0.04,
            ..Measurement::undetected(seq, stamp_ns)
        }
    }

    #[test]
    fn the_bearing_is_rotated_into_the_world_with_the_interpolated_pose() {
        let mut f = Fusion::new(&config()).expect("valid");
        f.pose(&pose(0, 0));
        f.pose(&pose(1, 5_000_000));
        let e = f.measurement(&measurement(0, 2_500_000), 0);
        assert!(e.has(ef::HAS_STATE) && e.has(ef::INITIALIZED));
        // Started on the ray: optical z is world +y, at the prior range of 6 m.
        assert!(
            (e.position[0]).abs() < 1e-9 && (e.position[1] - 11.0).abs() < 1e-9,
            "{:?}",
            e.position
        );
        assert_eq!(e.measurement_seq, 0);
    }

    #[test]
    fn each_estimate_says_what_it_was_made_from() {
        let mut f = Fusion::new(&config()).expect("valid");
        let m = measurement(0, 1_000);
        let e = f.measurement(&m, 0);
        let none = f.input(&e, Some(&m));
        assert_eq!((none.pose_seq, none.poses_drained), (u64::MAX, 0));
        f.pose(&pose(7, 0));
        f.pose(&pose(8, 5_000_000));
        let mut refused = pose(9, 1);
        refused.position[0] = f64::NAN;
        f.pose(&refused);
        let m = Measurement {
            frame_seq: 4,
            ..measurement(1, 2_500_000)
        };
        let e = f.measurement(&m, 0);
        let input = f.input(&e, Some(&m));
        assert_eq!(input.kind, input_kind::MEASUREMENT);
        assert_eq!(
            (input.estimate_seq, input.measurement_seq, input.frame_seq),
            (e.seq, 1, 4)
        );
        assert_eq!(input.stamp_ns, 2_500_000);
        // The refused pose was drained too: it is part of what the estimator saw.
        assert_eq!(
            (input.pose_seq, input.pose_stamp_ns, input.poses_drained),
            (9, 1, 3)
        );
        let coast = f.coast(200_000_000).expect("a track coasts");
        let input = f.input(&coast, None);
        assert_eq!(input.kind, input_kind::COAST);
        assert_eq!(
            (input.frame_seq, input.stamp_ns),
            (u64::MAX, coast.stamp_ns)
        );
    }

    #[test]
    fn bad_poses_are_counted_and_never_used() {
        let mut f = Fusion::new(&config()).expect("valid");
        f.pose(&pose(0, 1_000));
        let mut nan = pose(1, 2_000);
        nan.position[0] = f64::NAN;
        let mut skewed = pose(2, 3_000);
        skewed.orientation_wxyz[0] = 2.0;
        let backwards = pose(3, 500);
        let mut old = pose(4, 4_000);
        old.version = 99;
        for p in [nan, skewed, backwards, old] {
            f.pose(&p);
        }
        assert_eq!(f.counters().poses, 1);
        assert_eq!(f.counters().poses_rejected, 4);
    }

    #[test]
    fn a_measurement_without_a_pose_is_refused_and_flagged() {
        let mut f = Fusion::new(&config()).expect("valid");
        let e = f.measurement(&measurement(0, 1_000), 0);
        assert!(e.has(ef::MEASUREMENT_REFUSED) && !e.has(ef::HAS_STATE));
        assert_eq!(f.counters().no_pose, 1);
        // Far beyond the last pose (more than 10 ms of extrapolation): refused too.
        f.pose(&pose(0, 0));
        let e = f.measurement(&measurement(1, 50_000_000), 0);
        assert!(e.has(ef::MEASUREMENT_REFUSED));
        assert_eq!(f.counters().no_pose, 2);
    }

    #[test]
    fn silence_coasts_a_track_and_gaps_are_counted() {
        let mut f = Fusion::new(&config()).expect("valid");
        assert!(f.coast(0).is_none(), "nothing to coast without a track");
        f.pose(&pose(0, 0));
        f.pose(&pose(1, 20_000_000));
        f.measurement(&measurement(0, 10_000_000), 1_000);
        let e = f.measurement(&measurement(3, 20_000_000), 2_000);
        assert_eq!(f.counters().measurements_missed, 2);
        assert_eq!(f.counters().next_measurement_seq, 4);
        // Frames the front end missed are its own to count, not lost measurements: the next
        // measurement answers frame 9 but is the front end's measurement 4.
        f.measurement(
            &Measurement {
                frame_seq: 9,
                frames_missed_before: 5,
                ..measurement(4, 20_000_000)
            },
            2_500,
        );
        assert_eq!(f.counters().measurements_missed, 2);
        // A restarted front end counts from 0 again: no gap across it.
        f.measurement(&measurement(0, 20_000_000), 3_000);
        assert_eq!(f.counters().measurements_missed, 2);
        assert!(e.has(ef::HAS_STATE));
        let c = f.coast(100_000_000).expect("a track coasts");
        assert_eq!(c.status, track_status::COASTING);
        assert_eq!(c.measurement_seq, u64::MAX);
        assert!(c.stamp_ns > 20_000_000);
    }
}
