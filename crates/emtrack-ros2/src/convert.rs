//! emtrack's messages as ROS 2 messages, with frames per REP-103/105: positions and velocities
//! in `map` (ENU, emtrack's world frame), an estimate's twist in a child frame of the target
//! that has `map`'s axes, so ROS tools draw the velocity as emtrack computed it.
//!
//! A target's orientation is not estimated: its quaternion is the identity and the rotation
//! variances are [`UNKNOWN_VARIANCE`], far beyond any angle, so a consumer that weighs by the
//! covariance ignores it (REP-145's convention for an unmeasured quantity that is still sent).

use emtrack_msgs::remote::{Health, ProcessState};
use emtrack_msgs::{Estimate, SensorPose, VelocityCommand, estimate_flags};

use crate::msgs::{
    DiagnosticArray, DiagnosticStatus, Header, Odometry, Pose, PoseWithCovariance,
    PoseWithCovarianceStamped, TfMessage, Time, TransformStamped, Twist, TwistStamped,
    TwistWithCovariance, level,
};

/// The name of a sensor's optical frame (REP-103's `_optical` suffix: x right, y down, z
/// forward, as emtrack's camera frame is).
pub fn optical_frame(sensor: &str) -> String {
    format!("{sensor}_optical_frame")
}

/// The camera's optical frame in `map`, for `/tf` (emtrack stores quaternions `[w, x, y, z]`,
/// ROS `[x, y, z, w]`).
pub fn sensor_transform(p: &SensorPose, stamp: Time, sensor: &str) -> TfMessage {
    let [w, x, y, z] = p.orientation_wxyz;
    TfMessage {
        transforms: vec![TransformStamped {
            header: Header {
                stamp,
                frame_id: MAP_FRAME.into(),
            },
            child_frame_id: optical_frame(sensor),
            translation: p.position,
            rotation_xyzw: [x, y, z, w],
        }],
    }
}

/// The variance (rad², or (rad/s)²) of what is not estimated.
pub const UNKNOWN_VARIANCE: f64 = 1e6;

/// emtrack's world frame (ENU) in ROS.
pub const MAP_FRAME: &str = "map";

/// A 6×6 covariance with the 3×3 block of the 7×7 state covariance at `offset` (0 position,
/// 3 velocity) in its top-left and [`UNKNOWN_VARIANCE`] on the rest of the diagonal.
fn covariance6(p: &[f64; 49], offset: usize) -> [f64; 36] {
    let mut c = [0.0; 36];
    for r in 0..3 {
        for k in 0..3 {
            c[r * 6 + k] = p[(offset + r) * 7 + offset + k];
        }
    }
    for d in 3..6 {
        c[d * 6 + d] = UNKNOWN_VARIANCE;
    }
    c
}

fn position_with_covariance(e: &Estimate) -> PoseWithCovariance {
    PoseWithCovariance {
        pose: Pose {
            position: e.position,
            ..Pose::default()
        },
        covariance: covariance6(&e.covariance, 0),
    }
}

/// A target's position and covariance, stamped `stamp` (ROS time), or `None` for an estimate
/// without a state (before the first fix, or after the track was lost).
pub fn target_pose(e: &Estimate, stamp: Time) -> Option<PoseWithCovarianceStamped> {
    e.has(estimate_flags::HAS_STATE)
        .then(|| PoseWithCovarianceStamped {
            header: Header {
                stamp,
                frame_id: MAP_FRAME.into(),
            },
            pose: position_with_covariance(e),
        })
}

/// A target's position and velocity with their covariances; the twist is in `child_frame`,
/// which has `map`'s axes. `None` without a state.
pub fn target_odometry(e: &Estimate, stamp: Time, child_frame: &str) -> Option<Odometry> {
    e.has(estimate_flags::HAS_STATE).then(|| Odometry {
        header: Header {
            stamp,
            frame_id: MAP_FRAME.into(),
        },
        child_frame_id: child_frame.into(),
        pose: position_with_covariance(e),
        twist: TwistWithCovariance {
            twist: Twist {
                linear: e.velocity,
                angular: [0.0; 3],
            },
            covariance: covariance6(&e.covariance, 3),
        },
    })
}

/// The planner's velocity command in `map`; a hold (no valid command) is a zero twist, which is
/// what the vehicle flies on one.
pub fn command_twist(c: &VelocityCommand, stamp: Time) -> TwistStamped {
    TwistStamped {
        header: Header {
            stamp,
            frame_id: MAP_FRAME.into(),
        },
        twist: Twist {
            linear: if c.valid != 0 { c.velocity } else { [0.0; 3] },
            angular: [0.0; 3],
        },
    }
}

/// One status per watched process: OK while it runs and is ready, WARN while starting or
/// degraded, ERROR when its process is gone, STALE before its first status; its counters as
/// values.
pub fn diagnostics(h: &Health, stamp: Time) -> DiagnosticArray {
    let status = h
        .processes
        .iter()
        .map(|p| {
            let (lvl, message) = match (&p.status, p.alive) {
                (None, _) => (level::STALE, "no status yet".to_owned()),
                (Some(_), false) => (level::ERROR, "not running".to_owned()),
                (Some(s), true) => match s.state {
                    ProcessState::Ready => (level::OK, "ready".to_owned()),
                    ProcessState::Starting => (level::WARN, "starting".to_owned()),
                    ProcessState::Degraded => {
                        (level::WARN, "degraded: an input is late".to_owned())
                    }
                    ProcessState::Stopped => (level::ERROR, "stopped".to_owned()),
                },
            };
            DiagnosticStatus {
                level: lvl,
                name: format!("emtrack: {}", p.process),
                message,
                hardware_id: h.vehicle.clone(),
                values: p
                    .status
                    .iter()
                    .flat_map(|s| s.counters.iter())
                    .map(|(k, v)| (k.clone(), v.to_string()))
                    .collect(),
            }
        })
        .collect();
    DiagnosticArray {
        header: Header {
            stamp,
            frame_id: String::new(),
        },
        status,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn estimate() -> Estimate {
        let mut covariance = [0.0; 49];
        for (i, v) in covariance.iter_mut().enumerate() {
            *v = i as f64;
        }
        Estimate {
            version: emtrack_msgs::VERSION,
            status: emtrack_msgs::track_status::TRACKING,
            seq: 3,
            stamp_ns: 5,
            measurement_seq: 3,
            position: [1.0, 2.0, 3.0],
            velocity: [0.1, 0.2, 0.3],
            sqrt_power: 135.0,
            covariance,
            nis: 1.0,
            observability: 9.0,
            nis_dof: 3,
            update: emtrack_msgs::update_kind::FULL,
            flags: estimate_flags::HAS_STATE,
            filter: 1,
            publish_ns: 6,
            frame_publish_ns: 4,
        }
    }

    #[test]
    fn the_covariance_blocks_come_from_the_right_rows_and_columns() {
        let e = estimate();
        let pose = target_pose(&e, Time::default()).expect("has a state");
        // P[1][2] of the 7×7 is element 9; in the 6×6 it is element 1·6 + 2.
        assert_eq!(pose.pose.covariance[8], 9.0);
        assert_eq!(pose.pose.covariance[6 + 2], 9.0);
        assert_eq!(pose.pose.covariance[21], UNKNOWN_VARIANCE);
        assert_eq!(pose.pose.covariance[3], 0.0);
        let odom = target_odometry(&e, Time::default(), "target0").expect("has a state");
        // The velocity block starts at P[3][3] = element 24.
        assert_eq!(odom.twist.covariance[0], 24.0);
        assert_eq!(odom.twist.covariance[1], 25.0);
        assert_eq!(odom.twist.covariance[6], 31.0);
        assert_eq!(odom.twist.twist.linear, e.velocity);
        let no_state = Estimate { flags: 0, ..e };
        assert!(target_pose(&no_state, Time::default()).is_none());
    }

    #[test]
    fn the_optical_frame_goes_to_tf_with_the_quaternion_reordered() {
        let p = SensorPose::new(7, [1.0, 2.0, 3.0], [0.5, -0.5, 0.5, -0.5]);
        let tf = sensor_transform(&p, Time::default(), "cam0");
        let t = &tf.transforms[0];
        assert_eq!(
            (t.header.frame_id.as_str(), t.child_frame_id.as_str()),
            ("map", "cam0_optical_frame")
        );
        assert_eq!(t.rotation_xyzw, [-0.5, 0.5, -0.5, 0.5]);
        assert_eq!(t.translation, [1.0, 2.0, 3.0]);
    }

    #[test]
    fn a_hold_is_a_zero_twist() {
        let c = VelocityCommand {
            version: emtrack_msgs::VERSION,
            valid: 0,
            stamp_ns: 1,
            estimate_seq: 1,
            velocity: [1.0, 2.0, 3.0],
            time_to_go_s: f64::INFINITY,
        };
        assert_eq!(command_twist(&c, Time::default()).twist.linear, [0.0; 3]);
        let go = VelocityCommand { valid: 1, ..c };
        assert_eq!(
            command_twist(&go, Time::default()).twist.linear,
            [1.0, 2.0, 3.0]
        );
    }
}
