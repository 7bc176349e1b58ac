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

use emtrack_core::filter::{FilterKind, Measurement as CoreMeasurement};
use emtrack_core::geometry::{
    Pose, PoseHistory, PoseLookupLimits, StampedPose, Vec3, quaternion_from_wxyz,
};
use emtrack_core::tracker::{Observation, TrackOutput, TrackStatus, Tracker, TrackerConfig};
use emtrack_msgs::counters::estimator::Estimator as Counters;
use emtrack_msgs::{
    CommandAck, Estimate, EstimatorInput, Failures, Measurement, SensorPose, SequenceGaps,
    TrackerCommand, VERSION, command_kind, estimate_flags as ef, fixed_str, input_kind,
    measurement_flags as mf, track_status, update_kind,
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
    poses: PoseHistory,
    limits: PoseLookupLimits,
    /// The measurements the front end published that never arrived.
    gaps: SequenceGaps,
    /// `(stamp, received)` of the last measurement used: what coasting continues from.
    last_measurement: Option<(u64, u64)>,
    estimate_seq: u64,
    last_output: Option<TrackOutput>,
    /// `(seq, stamp)` of the newest pose drained, accepted or not: what an estimate was made
    /// with, for [`Fusion::input`].
    newest_pose: Option<(u64, u64)>,
    poses_drained: u64,
    /// The stage's own counters (the tracker's are added by [`Fusion::counters`]).
    counters: Counters,
    /// Which refusals were logged: each kind once, counted always (they can come at the
    /// frame or pose rate).
    logged: Logged,
}

/// The first of each kind of refusal is logged. A refused pose and a measurement without a pose
/// are told apart by their own counters (`poses_rejected`, `no_pose`: [`Failures::first`]);
/// the two kinds below share `invalid`, so each needs its own count to be logged once.
#[derive(Debug, Default)]
struct Logged {
    versions: Failures,
    refused: Failures,
}

fn status_code(s: TrackStatus) -> u32 {
    match s {
        TrackStatus::Lost => track_status::LOST,
        TrackStatus::Initializing => track_status::INITIALIZING,
        TrackStatus::Tracking => track_status::TRACKING,
        TrackStatus::Coasting => track_status::COASTING,
    }
}

fn filter_code(k: FilterKind) -> u32 {
    FilterKind::ALL.iter().position(|f| *f == k).unwrap_or(0) as u32
}

impl Fusion {
    /// A fusion stage with an empty pose history.
    pub fn new(config: &FusionConfig) -> Result<Self, Error> {
        Ok(Self {
            tracker: Tracker::new(config.tracker)?,
            poses: PoseHistory::new(config.pose_history),
            limits: PoseLookupLimits {
                max_extrapolation_ns: (config.max_pose_extrapolation_ms * 1e6) as u64,
                max_gap_ns: (config.max_pose_gap_ms * 1e6) as u64,
            },
            gaps: SequenceGaps::new(false),
            last_measurement: None,
            estimate_seq: 0,
            last_output: None,
            newest_pose: None,
            poses_drained: 0,
            counters: Counters::default(),
            logged: Logged::default(),
        })
    }

    /// Counts the measurements before the first one received as missed too: for an estimator
    /// started before its front end (the first incarnation, as `emtrack run` starts them).
    pub fn counting_from_measurement_zero(mut self, yes: bool) -> Self {
        self.gaps = SequenceGaps::new(yes);
        self
    }

    /// Adds a sensor pose; a bad one is counted and dropped.
    pub fn pose(&mut self, p: &SensorPose) {
        self.newest_pose = Some((p.seq, p.stamp_ns));
        self.poses_drained += 1;
        let accepted = (p.version == VERSION)
            .then(|| quaternion_from_wxyz(p.orientation_wxyz))
            // Lazily: the error's message is formatted only for a pose refused, not for each
            // of the 200 a second accepted.
            .ok_or_else(|| emtrack_core::Error::InvalidParameter {
                name: "pose version",
                reason: format!("{} is not {VERSION}", p.version),
            })
            .and_then(|q| q)
            .and_then(|attitude| {
                self.poses.push(StampedPose {
                    stamp_ns: p.stamp_ns,
                    pose: Pose {
                        position: Vec3::from(p.position),
                        attitude,
                    },
                })
            });
        match accepted {
            Ok(()) => self.counters.poses += 1,
            Err(e) => {
                if Failures::first(&mut self.counters.poses_rejected) {
                    tracing::warn!(
                        seq = p.seq,
                        stamp_ns = p.stamp_ns,
                        "pose refused: {e}; further refusals are counted (`poses_rejected`)"
                    );
                }
            }
        }
    }

    /// The estimate answering one measurement.
    pub fn measurement(&mut self, m: &Measurement, received_ns: u64) -> Estimate {
        self.counters.measurements += 1;
        // Saturating: a sender that jumps its sequence to near u64::MAX must not overflow us.
        self.gaps.see(m.seq);
        self.counters.measurements_missed = self.gaps.missed();
        self.counters.next_measurement_seq = self.gaps.next();
        if m.version != VERSION {
            self.counters.invalid += 1;
            if self.logged.versions.count() {
                tracing::warn!(
                    version = m.version,
                    "measurement of another layout version; further ones are counted (`invalid`)"
                );
            }
            return self.refused(m.frame_seq, m.stamp_ns);
        }
        self.last_measurement = Some((m.stamp_ns, received_ns));
        let pose = match self.poses.at(m.stamp_ns, &self.limits) {
            Ok(p) => p,
            Err(e) => {
                if Failures::first(&mut self.counters.no_pose) {
                    tracing::warn!(
                        seq = m.frame_seq,
                        "no pose for the measurement: {e}; further ones are counted (`no_pose`)"
                    );
                }
                return self.refused(m.frame_seq, m.stamp_ns);
            }
        };
        let observation = if m.has(mf::DETECTED) && !m.has(mf::FRAME_REJECTED) {
            let strength = m.has(mf::STRENGTH_VALID).then_some(m.strength);
            Observation::Detected(CoreMeasurement {
                stamp_ns: m.stamp_ns,
                sensor_position: pose.position,
                bearing: pose.to_world(&Vec3::from(m.bearing)),
                strength,
                // σ of sqrt(ñ) from σ of ñ: d sqrt(n) = dn / (2 sqrt(n)).
                sqrt_strength_sigma: strength
                    .filter(|s| *s > 0.0 && m.strength_sigma > 0.0)
                    .map(|s| m.strength_sigma / (2.0 * s.sqrt())),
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
        let sensor = self.poses.latest()?.pose.position;
        self.counters.coasted += 1;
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
                self.counters.invalid += 1;
                if self.logged.refused.count() {
                    tracing::warn!(
                        seq = measurement_seq,
                        "measurement refused: {e}; further refusals are counted (`invalid`)"
                    );
                }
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
        let mut e = Estimate {
            version: VERSION,
            status: status_code(out.status),
            seq: self.estimate_seq,
            stamp_ns: out.stamp_ns,
            measurement_seq,
            position: [0.0; 3],
            velocity: [0.0; 3],
            sqrt_power: 0.0,
            covariance: [0.0; 49],
            nis: 0.0,
            observability: out.observability,
            nis_dof: 0,
            update: update_kind::NONE,
            flags: extra,
            filter: filter_code(self.tracker.config().filter),
            publish_ns: 0,
            frame_publish_ns: 0,
        };
        self.estimate_seq += 1;
        self.counters.estimates += 1;
        if let (Some(x), Some(p)) = (out.state, out.covariance) {
            e.flags |= ef::HAS_STATE;
            e.position = [x[0], x[1], x[2]];
            e.velocity = [x[3], x[4], x[5]];
            e.sqrt_power = x[6];
            for r in 0..7 {
                for c in 0..7 {
                    e.covariance[r * 7 + c] = p[(r, c)];
                }
            }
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
        let (pose_seq, pose_stamp_ns) = self.newest_pose.unwrap_or((u64::MAX, 0));
        EstimatorInput {
            version: VERSION,
            kind: if measurement.is_some() {
                input_kind::MEASUREMENT
            } else {
                input_kind::COAST
            },
            estimate_seq: estimate.seq,
            measurement_seq: measurement.map_or(u64::MAX, |m| m.seq),
            frame_seq: measurement.map_or(u64::MAX, |m| m.frame_seq),
            stamp_ns: measurement.map_or(estimate.stamp_ns, |m| m.stamp_ns),
            pose_seq,
            pose_stamp_ns,
            poses_drained: self.poses_drained,
        }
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
        match &outcome {
            Ok(m) => {
                self.counters.commands += 1;
                tracing::info!(id = c.id, "command applied: {m}");
            }
            Err(m) => {
                self.counters.commands_refused += 1;
                tracing::warn!(id = c.id, "command refused: {m}");
            }
        }
        let (applied, message) = match outcome {
            Ok(m) => (1, m),
            Err(m) => (0, m),
        };
        CommandAck {
            version: VERSION,
            applied,
            id: c.id,
            message: fixed_str(&message),
        }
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
            ..self.counters
        }
    }

    /// Counts a measurement found waiting on a coasting deadline (a lost wake-up).
    pub fn received_on_deadline(&mut self, n: u64) {
        self.counters.received_on_deadline += n;
    }

    /// Counts an estimate published while no consumer was subscribed.
    pub fn unread(&mut self) {
        self.counters.estimates_unread += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use emtrack_msgs::measurement_flags;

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
        assert_eq!(f.counters.poses, 1);
        assert_eq!(f.counters.poses_rejected, 4);
    }

    #[test]
    fn a_measurement_without_a_pose_is_refused_and_flagged() {
        let mut f = Fusion::new(&config()).expect("valid");
        let e = f.measurement(&measurement(0, 1_000), 0);
        assert!(e.has(ef::MEASUREMENT_REFUSED) && !e.has(ef::HAS_STATE));
        assert_eq!(f.counters.no_pose, 1);
        // Far beyond the last pose (more than 10 ms of extrapolation): refused too.
        f.pose(&pose(0, 0));
        let e = f.measurement(&measurement(1, 50_000_000), 0);
        assert!(e.has(ef::MEASUREMENT_REFUSED));
        assert_eq!(f.counters.no_pose, 2);
    }

    #[test]
    fn silence_coasts_a_track_and_gaps_are_counted() {
        let mut f = Fusion::new(&config()).expect("valid");
        assert!(f.coast(0).is_none(), "nothing to coast without a track");
        f.pose(&pose(0, 0));
        f.pose(&pose(1, 20_000_000));
        f.measurement(&measurement(0, 10_000_000), 1_000);
        let e = f.measurement(&measurement(3, 20_000_000), 2_000);
        assert_eq!(f.counters.measurements_missed, 2);
        assert_eq!(f.counters.next_measurement_seq, 4);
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
        assert_eq!(f.counters.measurements_missed, 2);
        // A restarted front end counts from 0 again: no gap across it.
        f.measurement(&measurement(0, 20_000_000), 3_000);
        assert_eq!(f.counters.measurements_missed, 2);
        assert!(e.has(ef::HAS_STATE));
        let c = f.coast(100_000_000).expect("a track coasts");
        assert_eq!(c.status, track_status::COASTING);
        assert_eq!(c.measurement_seq, u64::MAX);
        assert!(c.stamp_ns > 20_000_000);
    }
}
