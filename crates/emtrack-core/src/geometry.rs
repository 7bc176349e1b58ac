//! Geometry shared by every estimator and by the pipeline: the bearing projector `P_g`, a
//! tangent-plane basis, quaternions stored `[w, x, y, z]`, poses and their interpolation.
//!
//! Conventions (see DESIGN.md §4): world frame ENU, camera optical frame x right, y down,
//! z forward; a pose's attitude rotates vectors from the sensor frame into the world frame.

use nalgebra::{Matrix3, Matrix3x2, Quaternion, UnitQuaternion, Vector3};
use std::collections::VecDeque;

use crate::error::{Error, Result, ensure_finite};

/// A 3-vector of `f64` (positions in metres, bearings unitless).
pub type Vec3 = Vector3<f64>;

/// How far a vector handed in as a unit bearing may be from unit length before it is refused.
///
/// Wide enough for bearings that went through `f32` on the wire (relative error ~1e-7), narrow
/// enough to catch a caller that forgot to normalize.
pub const UNIT_TOLERANCE: f64 = 1e-4;

/// The orthogonal projector onto the plane perpendicular to the unit vector `g`:
/// `P_g = I - g gᵀ`. It annihilates `g` and is the core of every pseudo-linear bearing row.
pub fn projector(g: &Vec3) -> Matrix3<f64> {
    Matrix3::identity() - g * g.transpose()
}

/// An orthonormal basis `T` (3×2) of the plane perpendicular to the unit vector `g`, so that
/// `T Tᵀ = P_g` and `Tᵀ g = 0`.
///
/// Uses the branch-free construction of Duff et al. (2017), "Building an Orthonormal Basis,
/// Revisited": exact to rounding for every unit `g`, no normalization, no special cases. The
/// basis flips once where `g.z` changes sign; every estimator in this crate is invariant to a
/// rotation of `T` within the plane (its tangent noise is isotropic), so that flip is harmless.
pub fn tangent_basis(g: &Vec3) -> Matrix3x2<f64> {
    let sign = 1.0_f64.copysign(g.z);
    let a = -1.0 / (sign + g.z);
    let b = g.x * g.y * a;
    let t1 = Vec3::new(1.0 + sign * g.x * g.x * a, sign * b, -sign * g.x);
    let t2 = Vec3::new(b, sign + g.y * g.y * a, -g.y);
    Matrix3x2::from_columns(&[t1, t2])
}

/// Checks that `g` is finite and of unit length (within [`UNIT_TOLERANCE`]) and returns it
/// renormalized, so downstream algebra can rely on `‖g‖ = 1` exactly.
pub fn unit_bearing(what: &'static str, g: &Vec3) -> Result<Vec3> {
    ensure_finite(what, g.as_slice())?;
    let norm = g.norm();
    if (norm - 1.0).abs() > UNIT_TOLERANCE {
        return Err(Error::NotUnit { what, norm });
    }
    Ok(g / norm)
}

/// Builds a rotation from a quaternion stored `[w, x, y, z]` (the order used on every emtrack
/// wire type). Refuses non-finite input and quaternions whose norm is off by more than
/// [`UNIT_TOLERANCE`]: a non-unit quaternion on the wire means a broken producer, and silently
/// normalizing it would hide that.
pub fn quaternion_from_wxyz(q: [f64; 4]) -> Result<UnitQuaternion<f64>> {
    ensure_finite("quaternion", &q)?;
    let raw = Quaternion::new(q[0], q[1], q[2], q[3]);
    let norm = raw.norm();
    if (norm - 1.0).abs() > UNIT_TOLERANCE {
        return Err(Error::NotUnit {
            what: "quaternion",
            norm,
        });
    }
    Ok(UnitQuaternion::from_quaternion(raw))
}

/// The `[w, x, y, z]` components of a rotation (inverse of [`quaternion_from_wxyz`]).
pub fn quaternion_to_wxyz(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

/// The attitude (optical frame → world) of a camera at `eye` looking at `target`, image "up"
/// toward world `up` (ENU: +z): optical z along the line of sight, x to the right, y down.
/// Falls back to world +y as the up reference when the line of sight is vertical.
pub fn look_at(eye: &Vec3, target: &Vec3, up: &Vec3) -> Result<UnitQuaternion<f64>> {
    ensure_finite(
        "look_at",
        &[eye.x, eye.y, eye.z, target.x, target.y, target.z],
    )?;
    let z = (target - eye)
        .try_normalize(1e-12)
        .ok_or(Error::InvalidParameter {
            name: "look_at",
            reason: "eye and target coincide".into(),
        })?;
    let x = z
        .cross(up)
        .try_normalize(1e-9)
        .or_else(|| z.cross(&Vec3::y()).try_normalize(1e-9))
        .ok_or(Error::InvalidParameter {
            name: "look_at",
            reason: "no up direction off the line of sight".into(),
        })?;
    let y = z.cross(&x);
    let m = nalgebra::Matrix3::from_columns(&[x, y, z]);
    Ok(UnitQuaternion::from_rotation_matrix(
        &nalgebra::Rotation3::from_matrix_unchecked(m),
    ))
}

/// Sensor pose in the world frame: where the sensor is and how it is turned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Sensor (camera optical centre) position in the world frame, metres.
    pub position: Vec3,
    /// Rotation from the sensor frame to the world frame.
    pub attitude: UnitQuaternion<f64>,
}

impl Pose {
    /// Rotates a sensor-frame direction into the world frame.
    pub fn to_world(&self, direction_sensor: &Vec3) -> Vec3 {
        self.attitude * direction_sensor
    }
}

/// A pose with its stamp (nanoseconds, the clock domain of the pipeline).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StampedPose {
    /// Stamp in nanoseconds.
    pub stamp_ns: u64,
    /// The pose at that stamp.
    pub pose: Pose,
}

/// A time of `s` seconds (finite, ≥ 0) as nanoseconds, rounded; negative or NaN gives 0, beyond
/// `u64` saturates (a float-to-int cast saturates, it never wraps).
pub fn ns_from_seconds(s: f64) -> u64 {
    (s * 1e9).round() as u64
}

/// Signed time from `from_ns` to `to_ns` in seconds.
pub fn seconds_between(from_ns: u64, to_ns: u64) -> f64 {
    if to_ns >= from_ns {
        (to_ns - from_ns) as f64 * 1e-9
    } else {
        -((from_ns - to_ns) as f64 * 1e-9)
    }
}

/// Interpolates between two stamped poses: linear in position, spherical-linear (slerp, the
/// shorter arc) in attitude, exactly as tf2 does. `a` must not be later than `b`. Stamps outside
/// `[a, b]` are extrapolated along the same segment; the caller decides how much of that it
/// tolerates ([`PoseHistory::at`] enforces the limit).
pub fn interpolate(a: &StampedPose, b: &StampedPose, stamp_ns: u64) -> Pose {
    let span = seconds_between(a.stamp_ns, b.stamp_ns);
    if span <= 0.0 {
        return a.pose;
    }
    let s = seconds_between(a.stamp_ns, stamp_ns) / span;
    let position = a.pose.position.lerp(&b.pose.position, s);
    // nalgebra's slerp takes the shorter arc (it flips the sign of `b` when the dot product is
    // negative) and falls back to nlerp for nearly equal rotations.
    let attitude = a
        .pose
        .attitude
        .try_slerp(&b.pose.attitude, s, 1e-12)
        .unwrap_or_else(|| a.pose.attitude.nlerp(&b.pose.attitude, s));
    Pose { position, attitude }
}

/// Limits for looking a pose up at a measurement stamp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseLookupLimits {
    /// How far (ns) beyond the newest (or before the oldest) pose a lookup may extrapolate.
    /// Zero refuses any extrapolation.
    pub max_extrapolation_ns: u64,
    /// Largest gap (ns) between two bracketing poses that is still interpolated.
    pub max_gap_ns: u64,
}

impl Default for PoseLookupLimits {
    /// 10 ms of extrapolation (half a frame at 50 Hz, two pose periods at 200 Hz) and 100 ms of
    /// gap: beyond that the attitude error of a manoeuvring drone exceeds the bearing noise.
    fn default() -> Self {
        Self {
            max_extrapolation_ns: 10_000_000,
            max_gap_ns: 100_000_000,
        }
    }
}

/// A bounded, time-ordered history of sensor poses, looked up by stamp.
///
/// Pure data structure: it never reads a clock. Poses must arrive with strictly increasing
/// stamps; an out-of-order pose is refused (the caller counts it) rather than reordered, because
/// on a vehicle a pose going back in time means a clock reset or a broken producer.
#[derive(Debug, Clone)]
pub struct PoseHistory {
    poses: VecDeque<StampedPose>,
    capacity: usize,
}

impl PoseHistory {
    /// An empty history keeping at most `capacity` poses (at least 2).
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(2);
        Self {
            poses: VecDeque::with_capacity(capacity),
            capacity,
        }
    }

    /// Number of poses held.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// Whether no pose is held.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// The newest pose, if any.
    pub fn latest(&self) -> Option<&StampedPose> {
        self.poses.back()
    }

    /// Appends a pose. Refuses non-finite positions and stamps that do not increase; the
    /// attitude is already a unit quaternion by construction.
    pub fn push(&mut self, pose: StampedPose) -> Result<()> {
        ensure_finite("pose position", pose.pose.position.as_slice())?;
        ensure_finite("pose attitude", pose.pose.attitude.coords.as_slice())?;
        if let Some(last) = self.poses.back()
            && pose.stamp_ns <= last.stamp_ns
        {
            return Err(Error::StampNotIncreasing {
                stamp_ns: pose.stamp_ns,
                current_ns: last.stamp_ns,
            });
        }
        if self.poses.len() == self.capacity {
            self.poses.pop_front();
        }
        self.poses.push_back(pose);
        Ok(())
    }

    /// The pose at `stamp_ns`: interpolated between the bracketing poses, or extrapolated from
    /// the nearest segment by at most `limits.max_extrapolation_ns`.
    pub fn at(&self, stamp_ns: u64, limits: &PoseLookupLimits) -> Result<Pose> {
        let (first, last) = match (self.poses.front(), self.poses.back()) {
            (Some(f), Some(l)) => (f, l),
            _ => return Err(Error::NoPose),
        };
        // How far outside [first, last] the stamp lies (0 inside).
        let outside =
            stamp_ns.saturating_sub(last.stamp_ns) + first.stamp_ns.saturating_sub(stamp_ns);
        if outside > limits.max_extrapolation_ns {
            return Err(Error::Extrapolation {
                stamp_ns,
                gap_ns: outside,
                limit_ns: limits.max_extrapolation_ns,
            });
        }
        if self.poses.len() == 1 {
            return Ok(first.pose);
        }
        // Index of the first pose with stamp >= stamp_ns, clamped to a valid segment.
        let upper = self
            .poses
            .partition_point(|p| p.stamp_ns < stamp_ns)
            .clamp(1, self.poses.len() - 1);
        let (a, b) = (&self.poses[upper - 1], &self.poses[upper]);
        let gap = b.stamp_ns - a.stamp_ns;
        if outside == 0 && gap > limits.max_gap_ns {
            return Err(Error::PoseGap {
                stamp_ns,
                gap_ns: gap,
                limit_ns: limits.max_gap_ns,
            });
        }
        Ok(interpolate(a, b, stamp_ns))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn unit(x: f64, y: f64, z: f64) -> Vec3 {
        Vec3::new(x, y, z).normalize()
    }

    proptest! {
        #[test]
        fn tangent_basis_is_orthonormal_and_spans_the_projector(
            x in -1.0f64..1.0, y in -1.0f64..1.0, z in -1.0f64..1.0
        ) {
            prop_assume!(x * x + y * y + z * z > 1e-6);
            let g = unit(x, y, z);
            let t = tangent_basis(&g);
            let tt = t.transpose() * t;
            prop_assert!((tt - nalgebra::Matrix2::identity()).norm() < 1e-12);
            prop_assert!((t.transpose() * g).norm() < 1e-12);
            prop_assert!((t * t.transpose() - projector(&g)).norm() < 1e-12);
        }
    }

    #[test]
    fn tangent_basis_handles_the_poles() {
        for g in [Vec3::z(), -Vec3::z(), Vec3::x(), -Vec3::y()] {
            let t = tangent_basis(&g);
            assert_relative_eq!(t * t.transpose(), projector(&g), epsilon = 1e-15);
        }
    }

    #[test]
    fn projector_annihilates_its_bearing() {
        let g = unit(0.3, -0.4, 0.8);
        assert!((projector(&g) * g).norm() < 1e-15);
        let p = projector(&g);
        assert_relative_eq!(p * p, p, epsilon = 1e-15);
    }

    #[test]
    fn unit_bearing_refuses_garbage() {
        assert!(matches!(
            unit_bearing("b", &Vec3::new(f64::NAN, 0.0, 1.0)),
            Err(Error::NotFinite { .. })
        ));
        assert!(matches!(
            unit_bearing("b", &Vec3::new(0.0, 0.0, 2.0)),
            Err(Error::NotUnit { .. })
        ));
        assert!(matches!(
            unit_bearing("b", &Vec3::zeros()),
            Err(Error::NotUnit { .. })
        ));
        let g = unit_bearing("b", &Vec3::new(0.0, 0.0, 1.0 + 1e-6)).expect("near-unit accepted");
        assert_relative_eq!(g.norm(), 1.0, epsilon = 1e-15);
    }

    #[test]
    fn quaternions_round_trip_in_wxyz_order() {
        let q = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3);
        let back = quaternion_from_wxyz(quaternion_to_wxyz(&q)).expect("unit");
        assert_relative_eq!(q, back, epsilon = 1e-15);
        // w first: the identity is [1, 0, 0, 0].
        let id = quaternion_from_wxyz([1.0, 0.0, 0.0, 0.0]).expect("unit");
        assert_relative_eq!(id, UnitQuaternion::identity());
        assert!(quaternion_from_wxyz([2.0, 0.0, 0.0, 0.0]).is_err());
        assert!(quaternion_from_wxyz([f64::NAN, 0.0, 0.0, 1.0]).is_err());
    }

    fn pose_at(stamp_ns: u64, x: f64, yaw: f64) -> StampedPose {
        StampedPose {
            stamp_ns,
            pose: Pose {
                position: Vec3::new(x, 0.0, 0.0),
                attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            },
        }
    }

    #[test]
    fn look_at_puts_the_target_on_the_optical_axis_with_y_down() {
        let eye = Vec3::new(0.0, 5.0, 0.0);
        let q = look_at(&eye, &Vec3::new(0.0, 10.0, 0.0), &Vec3::z()).expect("valid");
        assert_relative_eq!(q * Vec3::z(), Vec3::y(), epsilon = 1e-12);
        assert_relative_eq!(q * Vec3::x(), Vec3::x(), epsilon = 1e-12);
        assert_relative_eq!(q * Vec3::y(), -Vec3::z(), epsilon = 1e-12);
        let up = look_at(&eye, &Vec3::new(0.0, 5.0, 3.0), &Vec3::z()).expect("vertical is fine");
        assert_relative_eq!(up * Vec3::z(), Vec3::z(), epsilon = 1e-12);
        assert!(look_at(&eye, &eye, &Vec3::z()).is_err());
    }

    #[test]
    fn interpolation_is_lerp_and_slerp() {
        let a = pose_at(0, 0.0, 0.0);
        let b = pose_at(1_000, 2.0, 1.0);
        let mid = interpolate(&a, &b, 250);
        assert_relative_eq!(mid.position.x, 0.5, epsilon = 1e-12);
        assert_relative_eq!(mid.attitude.angle(), 0.25, epsilon = 1e-12);
    }

    #[test]
    fn slerp_takes_the_short_arc() {
        let a = pose_at(0, 0.0, 3.0);
        let b = pose_at(1_000, 0.0, -3.0); // 0.283 rad apart through ±π
        let mid = interpolate(&a, &b, 500);
        let (_, _, yaw) = mid.attitude.euler_angles();
        assert_relative_eq!(yaw.abs(), std::f64::consts::PI, epsilon = 1e-9);
    }

    #[test]
    fn history_refuses_extrapolation_beyond_the_limit() {
        let limits = PoseLookupLimits {
            max_extrapolation_ns: 100,
            max_gap_ns: 10_000,
        };
        let mut h = PoseHistory::new(8);
        assert_eq!(h.at(0, &limits), Err(Error::NoPose));
        h.push(pose_at(1_000, 0.0, 0.0)).expect("first");
        h.push(pose_at(2_000, 1.0, 0.0)).expect("second");
        assert!(matches!(
            h.push(pose_at(2_000, 1.0, 0.0)),
            Err(Error::StampNotIncreasing { .. })
        ));
        assert_relative_eq!(
            h.at(1_500, &limits).expect("inside").position.x,
            0.5,
            epsilon = 1e-12
        );
        // 100 ns past the newest pose is allowed and extrapolated along the last segment.
        assert_relative_eq!(
            h.at(2_100, &limits).expect("edge").position.x,
            1.1,
            epsilon = 1e-12
        );
        assert!(matches!(
            h.at(2_101, &limits),
            Err(Error::Extrapolation { gap_ns: 101, .. })
        ));
        assert!(matches!(
            h.at(899, &limits),
            Err(Error::Extrapolation { .. })
        ));
    }

    #[test]
    fn history_refuses_wide_gaps_and_stays_bounded() {
        let limits = PoseLookupLimits {
            max_extrapolation_ns: 0,
            max_gap_ns: 500,
        };
        let mut h = PoseHistory::new(3);
        for (i, t) in [0u64, 100, 200, 1_200].iter().enumerate() {
            h.push(pose_at(*t, i as f64, 0.0)).expect("increasing");
        }
        assert_eq!(h.len(), 3);
        assert!(matches!(h.at(700, &limits), Err(Error::PoseGap { .. })));
        assert!(h.at(150, &limits).is_ok());
        assert!(h.at(50, &limits).is_err(), "oldest pose was evicted");
    }
}
