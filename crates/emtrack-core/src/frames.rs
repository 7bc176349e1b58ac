//! Frame conventions at the vehicle edge, converted here and nowhere else (docs/design.md §3).
//!
//! emtrack's world frame is ENU and a vehicle's body frame FLU (REP-103); the camera's optical
//! frame is x right, y down, z forward. Autopilots speak NED and FRD (MAVLink `LOCAL_NED`,
//! `BODY_FRD`). The conversions follow mavros' `ftf_frame_conversions`:
//!
//! - a vector (position, velocity): `v_ENU = (y, x, −z)_NED`, and the same swap back;
//! - an attitude: `q_ENU←FLU = q_ENU←NED ⊗ q_NED←FRD ⊗ q_FRD←FLU`, where `q_ENU←NED` is half a
//!   turn about `(1, 1, 0)/√2` (wxyz `(0, √½, √½, 0)`) and `q_FRD←FLU` half a turn about x
//!   (wxyz `(0, 1, 0, 0)`).
//!
//! [`CameraMount`] then places the camera on the body: the sensor pose every estimator consumes
//! is the vehicle pose composed with that mounting.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use serde::Deserialize;

use crate::error::{Result, ensure_finite};
use crate::geometry::Vec3;

/// `q_ENU←NED`: half a turn about `(1, 1, 0)/√2`; it is its own inverse.
pub fn enu_from_ned() -> UnitQuaternion<f64> {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    UnitQuaternion::new_unchecked(Quaternion::new(0.0, h, h, 0.0))
}

/// `q_FRD←FLU`: half a turn about x; it is its own inverse.
pub fn frd_from_flu() -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(0.0, 1.0, 0.0, 0.0))
}

/// A vector in NED (north, east, down) as ENU (east, north, up).
pub fn ned_to_enu(v: &Vec3) -> Vec3 {
    Vec3::new(v.y, v.x, -v.z)
}

/// A vector in ENU as NED (the same swap: the conversion is an involution).
pub fn enu_to_ned(v: &Vec3) -> Vec3 {
    Vec3::new(v.y, v.x, -v.z)
}

/// A body attitude `q_NED←FRD` (what PX4's `ODOMETRY` and ArduPilot's `ATTITUDE_QUATERNION`
/// carry) as `q_ENU←FLU`.
pub fn attitude_ned_frd_to_enu_flu(q_ned_frd: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    enu_from_ned() * q_ned_frd * frd_from_flu()
}

/// The inverse of [`attitude_ned_frd_to_enu_flu`].
pub fn attitude_enu_flu_to_ned_frd(q_enu_flu: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    enu_from_ned() * q_enu_flu * frd_from_flu()
}

/// An angle wrapped into (−π, π]: the one definition of the wrap, shared by the heading
/// conversion here and the pursuit's heading differences, so the two cannot drift apart.
pub fn wrap_angle(rad: f64) -> f64 {
    let d = rad.rem_euclid(std::f64::consts::TAU);
    if d > std::f64::consts::PI {
        d - std::f64::consts::TAU
    } else {
        d
    }
}

/// A heading counter-clockwise from east (ENU yaw) as MAVLink's yaw: clockwise from north
/// (NED), wrapped into (−π, π].
pub fn yaw_enu_to_ned(yaw_enu_rad: f64) -> f64 {
    wrap_angle(std::f64::consts::FRAC_PI_2 - yaw_enu_rad)
}

/// A body attitude in ENU/FLU from a heading: yaw about up, counter-clockwise from east
/// (REP-103), level.
pub fn attitude_from_yaw(yaw_rad: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad)
}

/// How a camera sits on the vehicle: where its optical centre is in the body frame (FLU, m)
/// and how it is turned relative to a camera looking straight forward.
///
/// The forward-looking camera has optical z along body x (forward), optical x along body −y
/// (right) and optical y along body −z (down). `rotation` is applied in the body frame on top
/// of that: a camera pitched down by 30° is `roll_pitch_yaw(0, 30°, 0)` (in FLU a positive
/// pitch about the left axis turns the forward axis down).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraMount {
    /// Optical centre in the body frame, m.
    pub translation: Vec3,
    /// Turn of the camera in the body frame relative to the forward-looking one.
    pub rotation: UnitQuaternion<f64>,
}

impl Default for CameraMount {
    /// A forward-looking camera at the body origin.
    fn default() -> Self {
        Self {
            translation: Vec3::zeros(),
            rotation: UnitQuaternion::identity(),
        }
    }
}

/// The camera's place on the vehicle as a configuration writes it (`camera_to_body`): the
/// optical centre in the body frame and the camera's roll, pitch and yaw in degrees.
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MountConfig {
    /// Optical centre in the body frame (FLU: forward, left, up), m.
    pub translation_m: [f64; 3],
    /// Roll, pitch, yaw of the camera in the body frame relative to one looking straight
    /// forward, degrees (FLU: a positive pitch turns the camera down).
    pub rotation_rpy_deg: [f64; 3],
}

impl MountConfig {
    /// The mounting as a transform.
    pub fn mount(&self) -> Result<CameraMount> {
        CameraMount::new(
            self.translation_m,
            self.rotation_rpy_deg.map(f64::to_radians),
        )
    }
}

impl CameraMount {
    /// A mounting from a translation (m, FLU) and roll, pitch, yaw (rad, about body x, y, z,
    /// applied yaw first: `R = Rz(yaw) Ry(pitch) Rx(roll)`). Refuses non-finite numbers.
    pub fn new(translation: [f64; 3], roll_pitch_yaw: [f64; 3]) -> Result<Self> {
        ensure_finite("camera mount translation", &translation)?;
        ensure_finite("camera mount rotation", &roll_pitch_yaw)?;
        let [r, p, y] = roll_pitch_yaw;
        Ok(Self {
            translation: Vec3::from(translation),
            rotation: UnitQuaternion::from_euler_angles(r, p, y),
        })
    }

    /// `q_body←forward_optical`: the forward-looking camera's axes in the body frame.
    fn forward_optical() -> UnitQuaternion<f64> {
        let m = nalgebra::Matrix3::new(
            0.0, 0.0, 1.0, //
            -1.0, 0.0, 0.0, //
            0.0, -1.0, 0.0,
        );
        UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(m))
    }

    /// `q_body←optical` of this mounting.
    pub fn body_from_optical(&self) -> UnitQuaternion<f64> {
        self.rotation * Self::forward_optical()
    }

    /// The camera's pose in the world (`position`, `q_world←optical`) from the vehicle's
    /// (`position`, `q_ENU←FLU`).
    pub fn sensor_pose(
        &self,
        vehicle_position: &Vec3,
        vehicle_attitude: &UnitQuaternion<f64>,
    ) -> (Vec3, UnitQuaternion<f64>) {
        (
            vehicle_position + vehicle_attitude * self.translation,
            vehicle_attitude * self.body_from_optical(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const E: f64 = 1e-12;

    fn close(a: &Vec3, b: &Vec3) -> bool {
        (a - b).norm() < E
    }

    /// The body's forward axis in ENU for an autopilot attitude.
    fn nose(q_ned_frd: UnitQuaternion<f64>) -> Vec3 {
        attitude_ned_frd_to_enu_flu(&q_ned_frd) * Vec3::x()
    }

    #[test]
    fn vectors_swap_north_east_and_flip_down() {
        let ned = Vec3::new(1.0, 2.0, 3.0);
        assert_eq!(ned_to_enu(&ned), Vec3::new(2.0, 1.0, -3.0));
        assert_eq!(enu_to_ned(&ned_to_enu(&ned)), ned);
        // The rotation form and the swap agree.
        assert!(close(&(enu_from_ned() * ned), &ned_to_enu(&ned)));
    }

    #[test]
    fn a_level_vehicle_facing_north_faces_enu_y() {
        let q = attitude_ned_frd_to_enu_flu(&UnitQuaternion::identity());
        assert!(close(&(q * Vec3::x()), &Vec3::y()), "nose north");
        assert!(close(&(q * Vec3::y()), &-Vec3::x()), "left is west");
        assert!(close(&(q * Vec3::z()), &Vec3::z()), "up is up");
    }

    #[test]
    fn yaw_90_in_ned_faces_east_which_is_identity_in_enu() {
        // NED yaw is clockwise from north about down: 90° faces east.
        let q_ned = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 90f64.to_radians());
        let q = attitude_ned_frd_to_enu_flu(&q_ned);
        assert!(q.angle_to(&UnitQuaternion::identity()) < 1e-12, "{q:?}");
    }

    #[test]
    fn pitch_10_nose_up_in_frd_points_the_nose_up_in_enu() {
        // FRD pitch about the right axis: positive raises the nose.
        let q_ned = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 10f64.to_radians());
        let (s, c) = 10f64.to_radians().sin_cos();
        assert!(close(&nose(q_ned), &Vec3::new(0.0, c, s)));
        // And back.
        let q = attitude_ned_frd_to_enu_flu(&q_ned);
        assert!(attitude_enu_flu_to_ned_frd(&q).angle_to(&q_ned) < 1e-12);
    }

    #[test]
    fn a_forward_camera_looks_along_the_nose_with_image_right_to_the_right() {
        let mount = CameraMount::default();
        let yaw = attitude_from_yaw(90f64.to_radians()); // facing north
        let (_, q) = mount.sensor_pose(&Vec3::zeros(), &yaw);
        assert!(close(&(q * Vec3::z()), &Vec3::y()), "optical z north");
        assert!(close(&(q * Vec3::x()), &Vec3::x()), "image right east");
        assert!(close(&(q * Vec3::y()), &-Vec3::z()), "image down down");
    }

    #[test]
    fn a_camera_pitched_down_30_degrees_looks_30_degrees_below_the_horizon() {
        let mount = CameraMount::new([0.1, 0.0, -0.05], [0.0, 30f64.to_radians(), 0.0])
            .expect("a finite mount");
        // Vehicle level, facing east (identity in ENU/FLU), at 5 m.
        let (p, q) = mount.sensor_pose(&Vec3::new(0.0, 0.0, 5.0), &UnitQuaternion::identity());
        let (s, c) = 30f64.to_radians().sin_cos();
        assert!(
            close(&(q * Vec3::z()), &Vec3::new(c, 0.0, -s)),
            "{:?}",
            q * Vec3::z()
        );
        assert!(
            close(&(q * Vec3::x()), &Vec3::new(0.0, -1.0, 0.0)),
            "right is south"
        );
        assert!(close(&p, &Vec3::new(0.1, 0.0, 4.95)));
        // The translation turns with the vehicle: facing north, 0.1 m forward is 0.1 m north.
        let (p, _) = mount.sensor_pose(&Vec3::zeros(), &attitude_from_yaw(90f64.to_radians()));
        assert!(close(&p, &Vec3::new(0.0, 0.1, -0.05)), "{p:?}");
    }

    #[test]
    fn an_enu_heading_becomes_the_ned_yaw_that_points_the_nose_the_same_way() {
        for enu_deg in [0.0, 30.0, 90.0, 180.0, -90.0, 270.0, -170.0] {
            let enu = f64::to_radians(enu_deg);
            let ned = yaw_enu_to_ned(enu);
            assert!(ned > -std::f64::consts::PI && ned <= std::f64::consts::PI);
            // The nose of a level vehicle at that NED yaw, in ENU, against the ENU heading.
            let q_ned = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), ned);
            let want = Vec3::new(enu.cos(), enu.sin(), 0.0);
            assert!(close(&nose(q_ned), &want), "{enu_deg}°: {ned}");
        }
        assert_eq!(
            yaw_enu_to_ned(std::f64::consts::FRAC_PI_2),
            0.0,
            "north is 0"
        );
    }

    #[test]
    fn a_mount_with_nan_is_refused() {
        assert!(CameraMount::new([f64::NAN, 0.0, 0.0], [0.0; 3]).is_err());
        assert!(CameraMount::new([0.0; 3], [0.0, f64::INFINITY, 0.0]).is_err());
    }
}
