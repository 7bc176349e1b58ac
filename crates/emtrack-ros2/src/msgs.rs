//! The ROS 2 messages emtrack publishes and subscribes, with their CDR encoding (field order and
//! types as in Jazzy's `common_interfaces`; [`crate::types`] holds the same definitions for the
//! type hashes).

use crate::cdr::{CdrError, CdrReader, CdrWriter};

/// A ROS 2 message: its type name and CDR encoding.
pub trait Message {
    /// `package/msg/Name`.
    const TYPE: &'static str;
    /// Appends the fields to a sample.
    fn write(&self, w: &mut CdrWriter);
    /// The whole CDR sample (encapsulation header and fields).
    fn to_cdr(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.write(&mut w);
        w.finish()
    }
}

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds since the UNIX epoch (ROS time).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, `< 1e9`.
    pub nanosec: u32,
}

impl Time {
    /// From nanoseconds since the epoch (saturating at `i32` seconds: the year 2038).
    pub fn from_ns(ns: i64) -> Self {
        let sec = ns.div_euclid(1_000_000_000);
        Self {
            sec: i32::try_from(sec).unwrap_or(if sec < 0 { i32::MIN } else { i32::MAX }),
            nanosec: ns.rem_euclid(1_000_000_000) as u32,
        }
    }
    /// Nanoseconds since the epoch.
    pub fn as_ns(&self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }
    fn write(&self, w: &mut CdrWriter) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }
    fn read(r: &mut CdrReader) -> Result<Self, CdrError> {
        Ok(Self {
            sec: r.i32()?,
            nanosec: r.u32()?,
        })
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Header {
    /// When the data was valid.
    pub stamp: Time,
    /// The frame it is expressed in.
    pub frame_id: String,
}

impl Header {
    fn write(&self, w: &mut CdrWriter) {
        self.stamp.write(w);
        w.string(&self.frame_id);
    }
    fn read(r: &mut CdrReader) -> Result<Self, CdrError> {
        Ok(Self {
            stamp: Time::read(r)?,
            frame_id: r.string()?,
        })
    }
}

/// `geometry_msgs/msg/Pose`: a position and an orientation quaternion (stored `x, y, z, w` on
/// the wire, as ROS does).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position, m.
    pub position: [f64; 3],
    /// Orientation `[x, y, z, w]`.
    pub orientation_xyzw: [f64; 4],
}

impl Default for Pose {
    fn default() -> Self {
        Self {
            position: [0.0; 3],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
        }
    }
}

impl Pose {
    fn write(&self, w: &mut CdrWriter) {
        w.f64s(&self.position);
        w.f64s(&self.orientation_xyzw);
    }
    fn read(r: &mut CdrReader) -> Result<Self, CdrError> {
        let mut p = Self::default();
        for v in p.position.iter_mut().chain(p.orientation_xyzw.iter_mut()) {
            *v = r.f64()?;
        }
        Ok(p)
    }
}

/// `geometry_msgs/msg/PoseWithCovariance`: the covariance is 6×6, row-major, over
/// `(x, y, z, rotation about X, about Y, about Z)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseWithCovariance {
    /// The pose.
    pub pose: Pose,
    /// Its covariance.
    pub covariance: [f64; 36],
}

impl PoseWithCovariance {
    fn write(&self, w: &mut CdrWriter) {
        self.pose.write(w);
        w.f64s(&self.covariance);
    }
}

/// `geometry_msgs/msg/PoseWithCovarianceStamped`.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseWithCovarianceStamped {
    /// Stamp and frame.
    pub header: Header,
    /// Pose and covariance.
    pub pose: PoseWithCovariance,
}

impl Message for PoseWithCovarianceStamped {
    const TYPE: &'static str = "geometry_msgs/msg/PoseWithCovarianceStamped";
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        self.pose.write(w);
    }
}

/// `geometry_msgs/msg/Twist`: linear (m/s) and angular (rad/s) velocity.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    /// Linear velocity.
    pub linear: [f64; 3],
    /// Angular velocity.
    pub angular: [f64; 3],
}

impl Twist {
    fn write(&self, w: &mut CdrWriter) {
        w.f64s(&self.linear);
        w.f64s(&self.angular);
    }
}

/// `geometry_msgs/msg/TwistWithCovariance`: 6×6 row-major over `(vx, vy, vz, wx, wy, wz)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwistWithCovariance {
    /// The twist.
    pub twist: Twist,
    /// Its covariance.
    pub covariance: [f64; 36],
}

/// `nav_msgs/msg/Odometry`: the pose in `header.frame_id`, the twist in `child_frame_id`.
#[derive(Debug, Clone, PartialEq)]
pub struct Odometry {
    /// Stamp and the pose's frame.
    pub header: Header,
    /// The frame of the twist.
    pub child_frame_id: String,
    /// Pose and covariance.
    pub pose: PoseWithCovariance,
    /// Twist and covariance.
    pub twist: TwistWithCovariance,
}

impl Message for Odometry {
    const TYPE: &'static str = "nav_msgs/msg/Odometry";
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.string(&self.child_frame_id);
        self.pose.write(w);
        self.twist.twist.write(w);
        w.f64s(&self.twist.covariance);
    }
}

/// `geometry_msgs/msg/TwistStamped`.
#[derive(Debug, Clone, PartialEq)]
pub struct TwistStamped {
    /// Stamp and the twist's frame.
    pub header: Header,
    /// The twist.
    pub twist: Twist,
}

impl Message for TwistStamped {
    const TYPE: &'static str = "geometry_msgs/msg/TwistStamped";
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        self.twist.write(w);
    }
}

/// `diagnostic_msgs/msg/DiagnosticStatus` levels.
pub mod level {
    /// Working.
    pub const OK: u8 = 0;
    /// Working, with a problem.
    pub const WARN: u8 = 1;
    /// Not working.
    pub const ERROR: u8 = 2;
    /// No recent report.
    pub const STALE: u8 = 3;
}

/// `diagnostic_msgs/msg/DiagnosticStatus`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DiagnosticStatus {
    /// [`level`].
    pub level: u8,
    /// What is reported on.
    pub name: String,
    /// A human-readable state.
    pub message: String,
    /// The hardware it runs on.
    pub hardware_id: String,
    /// `(key, value)` pairs.
    pub values: Vec<(String, String)>,
}

/// `diagnostic_msgs/msg/DiagnosticArray`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DiagnosticArray {
    /// Stamp (frame unused).
    pub header: Header,
    /// One status per component.
    pub status: Vec<DiagnosticStatus>,
}

impl Message for DiagnosticArray {
    const TYPE: &'static str = "diagnostic_msgs/msg/DiagnosticArray";
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.count(self.status.len());
        for s in &self.status {
            w.u8(s.level);
            w.string(&s.name);
            w.string(&s.message);
            w.string(&s.hardware_id);
            w.count(s.values.len());
            for (k, v) in &s.values {
                w.string(k);
                w.string(v);
            }
        }
    }
}

/// `geometry_msgs/msg/TransformStamped`: where `child_frame_id` is in `header.frame_id`.
#[derive(Debug, Clone, PartialEq)]
pub struct TransformStamped {
    /// Stamp and the parent frame.
    pub header: Header,
    /// The frame placed.
    pub child_frame_id: String,
    /// Its origin in the parent, m.
    pub translation: [f64; 3],
    /// Its rotation into the parent, `[x, y, z, w]`.
    pub rotation_xyzw: [f64; 4],
}

/// `tf2_msgs/msg/TFMessage`: what `/tf` carries.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

impl Message for TfMessage {
    const TYPE: &'static str = "tf2_msgs/msg/TFMessage";
    fn write(&self, w: &mut CdrWriter) {
        w.count(self.transforms.len());
        for t in &self.transforms {
            t.header.write(w);
            w.string(&t.child_frame_id);
            w.f64s(&t.translation);
            w.f64s(&t.rotation_xyzw);
        }
    }
}

/// `geometry_msgs/msg/PoseStamped`: what a motion-capture system publishes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PoseStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}

impl Message for PoseStamped {
    const TYPE: &'static str = "geometry_msgs/msg/PoseStamped";
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        self.pose.write(w);
    }
}

impl PoseStamped {
    /// Decodes a whole sample (refusing one with bytes left over).
    pub fn from_cdr(sample: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(sample)?;
        let m = Self {
            header: Header::read(&mut r)?,
            pose: Pose::read(&mut r)?,
        };
        r.finish()?;
        Ok(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_splits_nanoseconds_as_ros_does() {
        let t = Time::from_ns(1_766_300_000_123_456_789);
        assert_eq!((t.sec, t.nanosec), (1_766_300_000, 123_456_789));
        assert_eq!(t.as_ns(), 1_766_300_000_123_456_789);
        let before = Time::from_ns(-1);
        assert_eq!((before.sec, before.nanosec), (-1, 999_999_999));
    }

    #[test]
    fn a_pose_stamped_decodes_and_a_truncated_or_padded_one_does_not() {
        let m = PoseStamped {
            header: Header {
                stamp: Time {
                    sec: 12,
                    nanosec: 34,
                },
                frame_id: "mocap".into(),
            },
            pose: Pose {
                position: [1.0, -2.0, 3.5],
                orientation_xyzw: [0.0, 0.0, 0.6, 0.8],
            },
        };
        let bytes = m.to_cdr();
        // Header: 8 bytes of time, a 4-byte length, "mocap\0" (6), padding to 8-alignment
        // (body offset 18 → 24), then 7 doubles.
        assert_eq!(bytes.len(), 4 + 24 + 56);
        assert_eq!(PoseStamped::from_cdr(&bytes), Ok(m));
        assert!(PoseStamped::from_cdr(&bytes[..bytes.len() - 1]).is_err());
        let mut longer = bytes.clone();
        longer.extend_from_slice(&[0; 8]);
        assert!(PoseStamped::from_cdr(&longer).is_err());
    }
}
