//! What every fusion stage takes in before its tracker sees anything: the sensor poses (checked,
//! kept for interpolation), the measurement stream's sequence (gaps counted), each
//! measurement's pose looked up at its stamp, and the estimate counter. One intake for the
//! single-target [`crate::Fusion`] and the multi-target [`crate::MultiFusion`].

use emtrack_core::geometry::{
    Pose, PoseHistory, PoseLookupLimits, StampedPose, Vec3, quaternion_from_wxyz,
};
use emtrack_msgs::counters::estimator::Estimator as Counters;
use emtrack_msgs::{
    CommandAck, Estimate, EstimatorInput, Failures, Measurement, SensorPose, SequenceGaps,
    TrackerCommand, VERSION, fixed_str, input_kind, update_kind,
};

use crate::FusionConfig;

/// Why a measurement could not be fused (counted and logged once by [`Inputs::accept`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Refused {
    /// Another layout version.
    Version,
    /// No pose at its stamp.
    NoPose,
}

/// The intake. See the module's doc.
pub(crate) struct Inputs {
    poses: PoseHistory,
    limits: PoseLookupLimits,
    /// The measurements the front end published that never arrived.
    gaps: SequenceGaps,
    /// `(seq, stamp)` of the newest pose drained, accepted or not: what an estimate was made
    /// with, for [`Inputs::input`].
    newest_pose: Option<(u64, u64)>,
    poses_drained: u64,
    estimate_seq: u64,
    /// The stage's own counters (a tracker's are added by its stage).
    pub counters: Counters,
    /// Measurements of another version: logged once, counted in `invalid`.
    versions: Failures,
    /// Measurements (or frames) the tracker refused: logged once, counted in `invalid`.
    refusals: Failures,
}

impl Inputs {
    pub fn new(config: &FusionConfig) -> Self {
        Self {
            poses: PoseHistory::new(config.pose_history),
            limits: PoseLookupLimits {
                max_extrapolation_ns: (config.max_pose_extrapolation_ms * 1e6) as u64,
                max_gap_ns: (config.max_pose_gap_ms * 1e6) as u64,
            },
            gaps: SequenceGaps::new(false),
            newest_pose: None,
            poses_drained: 0,
            estimate_seq: 0,
            counters: Counters::default(),
            versions: Failures::default(),
            refusals: Failures::default(),
        }
    }

    /// Counts the measurements before the first one received as missed too.
    pub fn counting_from_measurement_zero(&mut self, yes: bool) {
        self.gaps = SequenceGaps::new(yes);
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

    /// Counts a measurement received and looks up the pose at its stamp.
    pub fn accept(&mut self, m: &Measurement) -> Result<Pose, Refused> {
        self.counters.measurements += 1;
        // Saturating: a sender that jumps its sequence to near u64::MAX must not overflow us.
        self.gaps.see(m.seq);
        self.counters.measurements_missed = self.gaps.missed();
        self.counters.next_measurement_seq = self.gaps.next();
        if m.version != VERSION {
            self.counters.invalid += 1;
            if self.versions.count() {
                tracing::warn!(
                    version = m.version,
                    "measurement of another layout version; further ones are counted (`invalid`)"
                );
            }
            return Err(Refused::Version);
        }
        self.poses.at(m.stamp_ns, &self.limits).map_err(|e| {
            if Failures::first(&mut self.counters.no_pose) {
                tracing::warn!(
                    seq = m.frame_seq,
                    "no pose for the measurement: {e}; further ones are counted (`no_pose`)"
                );
            }
            Refused::NoPose
        })
    }

    /// The newest pose's position, for a coast.
    pub fn latest_position(&self) -> Option<Vec3> {
        self.poses.latest().map(|p| p.pose.position)
    }

    /// Counts what the tracker refused (`seq`: the measurement's frame), logging the first.
    pub fn tracker_refused(&mut self, seq: u64, e: &dyn std::fmt::Display) {
        self.counters.invalid += 1;
        if self.refusals.count() {
            tracing::warn!(
                seq,
                "refused by the tracker: {e}; further refusals are counted (`invalid`)"
            );
        }
    }

    /// A new estimate, numbered and counted: no state, no update.
    pub fn estimate(&mut self, status: u32, stamp_ns: u64, measurement_seq: u64) -> Estimate {
        let e = Estimate {
            version: VERSION,
            status,
            seq: self.estimate_seq,
            stamp_ns,
            measurement_seq,
            update: update_kind::NONE,
            ..bytemuck::Zeroable::zeroed()
        };
        self.estimate_seq += 1;
        self.counters.estimates += 1;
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
}

impl Inputs {
    /// Counts and logs an operator command's outcome and makes its answer.
    pub fn answer(&mut self, c: &TrackerCommand, outcome: Result<String, String>) -> CommandAck {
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
}

/// A 7-state mean and covariance as the wire's fields: position, velocity, `sqrt_power` and
/// the row-major covariance.
pub(crate) fn state_fields(
    x: &emtrack_core::filter::State,
    p: &emtrack_core::filter::Covariance,
) -> ([f64; 3], [f64; 3], f64, [f64; 49]) {
    (
        [x[0], x[1], x[2]],
        [x[3], x[4], x[5]],
        x[6],
        std::array::from_fn(|i| p[(i / 7, i % 7)]),
    )
}
