//! The autopilot's pose from its MAVLink messages, checked before anything uses it.
//!
//! PX4 streams `ODOMETRY` (#331) with `frame_id = MAV_FRAME_LOCAL_NED` and `child_frame_id =
//! MAV_FRAME_BODY_FRD`: position and attitude in one message. ArduPilot does not send ODOMETRY
//! (it only takes it in); its pose is `ATTITUDE_QUATERNION` (#31) and `LOCAL_POSITION_NED`
//! (#32), two messages paired here by their `time_boot_ms`. Both carry the attitude as
//! `q_NED←FRD` (w, x, y, z), converted to ENU/FLU by [`emtrack_core::frames`], the one place
//! that does it.
//!
//! A message is rejected, counted by cause, and never becomes a pose when it comes from another
//! system or component, holds a non-finite number, a quaternion whose norm is off by more than
//! [`MAX_QUATERNION_NORM_ERROR`], a time not after the last accepted one of its kind, or (for
//! ODOMETRY) frames other than LOCAL_NED/BODY_FRD; a LOCAL_POSITION_NED without an attitude
//! within `max_pair_gap_ms` is rejected too.

use emtrack_core::frames::{attitude_ned_frd_to_enu_flu, ned_to_enu};
use emtrack_core::geometry::Vec3;
use mavlink::MavHeader;
use mavlink::dialects::common::{MavFrame, MavMessage};
use nalgebra::{Quaternion, UnitQuaternion};
use serde::Deserialize;

/// Largest accepted `| |q| − 1 |`: MAVLink floats hold a unit quaternion to about 1e-7, so
/// anything worse than this is a corrupted or uninitialised attitude, not rounding.
pub const MAX_QUATERNION_NORM_ERROR: f64 = 1e-3;

/// Which messages carry the pose.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AutopilotKind {
    /// PX4: `ODOMETRY`.
    #[default]
    Px4,
    /// ArduPilot: `ATTITUDE_QUATERNION` + `LOCAL_POSITION_NED`.
    Ardupilot,
}

impl AutopilotKind {
    /// The message ids whose streams the vehicle asks for with `MAV_CMD_SET_MESSAGE_INTERVAL`.
    pub fn pose_message_ids(self) -> &'static [u32] {
        match self {
            Self::Px4 => &[331],
            Self::Ardupilot => &[31, 32],
        }
    }
}

/// The vehicle's pose as the autopilot reported it, in emtrack's frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehiclePose {
    /// When, on the autopilot's clock, ns.
    pub autopilot_ns: u64,
    /// Position, ENU, m.
    pub position: Vec3,
    /// `q_ENU←FLU`.
    pub attitude: UnitQuaternion<f64>,
}

/// Why a message did not become a pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// Another system id, or another component of the autopilot's system.
    ForeignSource,
    /// A NaN or infinity.
    NonFinite,
    /// A quaternion that is not a unit one.
    Quaternion,
    /// A time not after the last accepted one of its kind.
    TimeBackwards,
    /// Wrong frames (ODOMETRY), or a position with no attitude near it in time.
    Unusable,
}

/// What one message was.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decoded {
    /// A pose.
    Pose(VehiclePose),
    /// The autopilot's heartbeat.
    Heartbeat,
    /// The autopilot's `TIMESYNC` (a reply when `tc1 ≠ 0`, a request of its own when 0).
    TimeSync {
        /// The autopilot's time (a reply), or 0 (a request).
        tc1: i64,
        /// The requester's time.
        ts1: i64,
    },
    /// An ArduPilot attitude, kept for the next position.
    Attitude,
    /// A message this process has no use for (COMMAND_ACK, SYS_STATUS, ...), from the autopilot.
    Other,
    /// Rejected.
    Rejected(Rejection),
}

/// Decodes the messages of one autopilot.
#[derive(Debug, Clone)]
pub struct Decoder {
    kind: AutopilotKind,
    system_id: u32,
    component_id: u8,
    max_pair_gap_ms: u32,
    last_odometry_us: Option<u64>,
    last_position_ms: Option<u32>,
    last_attitude_ms: Option<u32>,
    attitude: Option<(u32, UnitQuaternion<f64>)>,
}

fn finite(values: &[f32]) -> bool {
    values.iter().all(|v| v.is_finite())
}

/// `q_NED←FRD` from MAVLink's (w, x, y, z), if finite and unit.
fn quaternion(wxyz: [f32; 4]) -> Result<UnitQuaternion<f64>, Rejection> {
    if !finite(&wxyz) {
        return Err(Rejection::NonFinite);
    }
    let [w, x, y, z] = wxyz.map(f64::from);
    let q = Quaternion::new(w, x, y, z);
    if (q.norm() - 1.0).abs() > MAX_QUATERNION_NORM_ERROR {
        return Err(Rejection::Quaternion);
    }
    Ok(UnitQuaternion::from_quaternion(q))
}

/// Accepts `t` if after `last`, and remembers it.
fn advance<T: PartialOrd + Copy>(last: &mut Option<T>, t: T) -> Result<(), Rejection> {
    if last.is_some_and(|l| t <= l) {
        return Err(Rejection::TimeBackwards);
    }
    *last = Some(t);
    Ok(())
}

impl Decoder {
    /// A decoder for the autopilot `system_id`/`component_id`.
    pub fn new(kind: AutopilotKind, system_id: u8, component_id: u8, max_pair_gap_ms: u32) -> Self {
        Self {
            kind,
            system_id: u32::from(system_id),
            component_id,
            max_pair_gap_ms,
            last_odometry_us: None,
            last_position_ms: None,
            last_attitude_ms: None,
            attitude: None,
        }
    }

    /// Forgets the last times and attitude: the autopilot restarted (its clock started again).
    pub fn reset(&mut self) {
        *self = Self::new(
            self.kind,
            self.system_id as u8,
            self.component_id,
            self.max_pair_gap_ms,
        );
    }

    /// What `message` from `header` is.
    pub fn offer(&mut self, header: &MavHeader, message: &MavMessage) -> Decoded {
        if header.system_id != self.system_id || header.component_id != self.component_id {
            return Decoded::Rejected(Rejection::ForeignSource);
        }
        let decoded = match (self.kind, message) {
            (_, MavMessage::HEARTBEAT(_)) => Ok(Decoded::Heartbeat),
            (_, MavMessage::TIMESYNC(t)) => Ok(Decoded::TimeSync {
                tc1: t.tc1,
                ts1: t.ts1,
            }),
            (AutopilotKind::Px4, MavMessage::ODOMETRY(o)) => self.odometry(o),
            (AutopilotKind::Ardupilot, MavMessage::ATTITUDE_QUATERNION(a)) => self.attitude(a),
            (AutopilotKind::Ardupilot, MavMessage::LOCAL_POSITION_NED(p)) => self.position(p),
            _ => Ok(Decoded::Other),
        };
        decoded.unwrap_or_else(Decoded::Rejected)
    }

    fn odometry(
        &mut self,
        o: &mavlink::dialects::common::ODOMETRY_DATA,
    ) -> Result<Decoded, Rejection> {
        if o.frame_id != MavFrame::MAV_FRAME_LOCAL_NED
            || o.child_frame_id != MavFrame::MAV_FRAME_BODY_FRD
        {
            return Err(Rejection::Unusable);
        }
        if !finite(&[o.x, o.y, o.z]) {
            return Err(Rejection::NonFinite);
        }
        let q = quaternion(o.q)?;
        advance(&mut self.last_odometry_us, o.time_usec)?;
        Ok(Decoded::Pose(VehiclePose {
            autopilot_ns: o.time_usec.saturating_mul(1_000),
            position: ned_to_enu(&Vec3::new(o.x.into(), o.y.into(), o.z.into())),
            attitude: attitude_ned_frd_to_enu_flu(&q),
        }))
    }

    fn attitude(
        &mut self,
        a: &mavlink::dialects::common::ATTITUDE_QUATERNION_DATA,
    ) -> Result<Decoded, Rejection> {
        let q = quaternion([a.q1, a.q2, a.q3, a.q4])?;
        advance(&mut self.last_attitude_ms, a.time_boot_ms)?;
        self.attitude = Some((a.time_boot_ms, q));
        Ok(Decoded::Attitude)
    }

    fn position(
        &mut self,
        p: &mavlink::dialects::common::LOCAL_POSITION_NED_DATA,
    ) -> Result<Decoded, Rejection> {
        if !finite(&[p.x, p.y, p.z]) {
            return Err(Rejection::NonFinite);
        }
        let Some((at_ms, q)) = self.attitude else {
            return Err(Rejection::Unusable);
        };
        if at_ms.abs_diff(p.time_boot_ms) > self.max_pair_gap_ms {
            return Err(Rejection::Unusable);
        }
        advance(&mut self.last_position_ms, p.time_boot_ms)?;
        Ok(Decoded::Pose(VehiclePose {
            autopilot_ns: u64::from(p.time_boot_ms) * 1_000_000,
            position: ned_to_enu(&Vec3::new(p.x.into(), p.y.into(), p.z.into())),
            attitude: attitude_ned_frd_to_enu_flu(&q),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{
        ATTITUDE_QUATERNION_DATA, LOCAL_POSITION_NED_DATA, ODOMETRY_DATA,
    };

    const AP: MavHeader = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };

    fn odometry(time_usec: u64, xyz: [f32; 3], q: [f32; 4]) -> MavMessage {
        MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec,
            x: xyz[0],
            y: xyz[1],
            z: xyz[2],
            q,
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            ..Default::default()
        })
    }

    fn pose(d: Decoded) -> VehiclePose {
        match d {
            Decoded::Pose(p) => p,
            other => panic!("not a pose: {other:?}"),
        }
    }

    /// Yaw 90° in NED (nose east): q = (cos 45°, 0, 0, sin 45°).
    const YAW_EAST: [f32; 4] = [
        std::f32::consts::FRAC_1_SQRT_2,
        0.0,
        0.0,
        std::f32::consts::FRAC_1_SQRT_2,
    ];

    #[test]
    fn px4_odometry_becomes_an_enu_pose() {
        let mut d = Decoder::new(AutopilotKind::Px4, 1, 1, 50);
        // 3 m north, 4 m east, 2 m up; nose east.
        let p = pose(d.offer(&AP, &odometry(1_500_000, [3.0, 4.0, -2.0], YAW_EAST)));
        assert_eq!(p.autopilot_ns, 1_500_000_000);
        assert!((p.position - Vec3::new(4.0, 3.0, 2.0)).norm() < 1e-6);
        // Nose east in ENU is +x; the body's left is north (+y).
        assert!((p.attitude * Vec3::x() - Vec3::x()).norm() < 1e-6);
        assert!((p.attitude * Vec3::y() - Vec3::y()).norm() < 1e-6);
    }

    #[test]
    fn every_bad_message_is_rejected_by_cause() {
        let mut d = Decoder::new(AutopilotKind::Px4, 1, 1, 50);
        let good = odometry(2_000, [0.0; 3], [1.0, 0.0, 0.0, 0.0]);
        let foreign = MavHeader { system_id: 2, ..AP };
        let camera = MavHeader {
            component_id: 100,
            ..AP
        };
        let rejected = |r| Decoded::Rejected(r);
        assert_eq!(d.offer(&foreign, &good), rejected(Rejection::ForeignSource));
        assert_eq!(d.offer(&camera, &good), rejected(Rejection::ForeignSource));
        assert_eq!(
            d.offer(
                &AP,
                &odometry(2_000, [f32::NAN, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
            ),
            rejected(Rejection::NonFinite)
        );
        assert_eq!(
            d.offer(
                &AP,
                &odometry(2_000, [0.0; 3], [f32::INFINITY, 0.0, 0.0, 0.0])
            ),
            rejected(Rejection::NonFinite)
        );
        assert_eq!(
            d.offer(&AP, &odometry(2_000, [0.0; 3], [0.9, 0.0, 0.0, 0.0])),
            rejected(Rejection::Quaternion)
        );
        assert_eq!(
            d.offer(&AP, &odometry(2_000, [0.0; 3], [0.0; 4])),
            rejected(Rejection::Quaternion),
            "an uninitialised attitude"
        );
        let MavMessage::ODOMETRY(mut body_ned) = good.clone() else {
            unreachable!()
        };
        body_ned.child_frame_id = MavFrame::MAV_FRAME_LOCAL_FRD;
        assert_eq!(
            d.offer(&AP, &MavMessage::ODOMETRY(body_ned)),
            rejected(Rejection::Unusable)
        );
        // None of the rejected ones moved the clock: the good one is still accepted.
        pose(d.offer(&AP, &good));
        assert_eq!(
            d.offer(&AP, &good),
            rejected(Rejection::TimeBackwards),
            "repeated"
        );
        assert_eq!(
            d.offer(&AP, &odometry(1_000, [0.0; 3], [1.0, 0.0, 0.0, 0.0])),
            rejected(Rejection::TimeBackwards)
        );
        d.reset();
        pose(d.offer(&AP, &odometry(1_000, [0.0; 3], [1.0, 0.0, 0.0, 0.0])));
    }

    #[test]
    fn ardupilot_pairs_position_with_a_nearby_attitude() {
        let mut d = Decoder::new(AutopilotKind::Ardupilot, 1, 1, 50);
        let position = |t| {
            MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: t,
                x: 1.0,
                y: 2.0,
                z: -3.0,
                ..Default::default()
            })
        };
        let attitude = |t, q: [f32; 4]| {
            MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms: t,
                q1: q[0],
                q2: q[1],
                q3: q[2],
                q4: q[3],
                ..Default::default()
            })
        };
        assert_eq!(
            d.offer(&AP, &position(100)),
            Decoded::Rejected(Rejection::Unusable),
            "no attitude yet"
        );
        assert_eq!(d.offer(&AP, &attitude(110, YAW_EAST)), Decoded::Attitude);
        let p = pose(d.offer(&AP, &position(120)));
        assert_eq!(p.autopilot_ns, 120_000_000);
        assert!((p.position - Vec3::new(2.0, 1.0, 3.0)).norm() < 1e-6);
        assert!((p.attitude * Vec3::x() - Vec3::x()).norm() < 1e-6);
        assert_eq!(
            d.offer(&AP, &position(500)),
            Decoded::Rejected(Rejection::Unusable),
            "the attitude is 390 ms old"
        );
        assert_eq!(
            d.offer(&AP, &attitude(100, YAW_EAST)),
            Decoded::Rejected(Rejection::TimeBackwards)
        );
        // ODOMETRY is not ArduPilot's pose.
        assert_eq!(
            d.offer(&AP, &odometry(1, [0.0; 3], YAW_EAST)),
            Decoded::Other
        );
    }
}
