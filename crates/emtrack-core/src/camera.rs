//! Camera models: pixel ↔ unit bearing in the camera optical frame (x right, y down, z forward).
//!
//! Two models, named as in ROS `camera_info` and OpenCV:
//! - `plumb_bob`: pinhole with radial-tangential distortion `(k1, k2, p1, p2, k3)`;
//! - `equidistant`: OpenCV's fisheye (Kannala–Brandt, `θ_d = θ(1 + k1θ² + k2θ⁴ + k3θ⁶ + k4θ⁸)`),
//!   valid up to 180° field of view.
//!
//! The detector works on raw (not rectified) frames, so a bearing is computed from `K` and `D`;
//! `rectification_matrix` and `projection_matrix` are read and checked for shape, and kept for
//! consumers of rectified images. Pixel coordinates follow OpenCV/ROS: integer coordinates are
//! pixel centres, `(0, 0)` is the centre of the top-left pixel.
//!
//! Undistorting a pixel is an iterative inverse. OpenCV's default of five fixed-point iterations
//! is not enough near the corners of a wide lens, so this uses Newton's method with the analytic
//! Jacobian, and refuses pixels where the distortion polynomial stops being invertible instead of
//! returning a wrong bearing.

use nalgebra::{Matrix2, Matrix3, Matrix3x4, Vector2};
use serde::Deserialize;

use crate::error::{Error, Result};
use crate::geometry::Vec3;

/// Newton iterations allowed when undistorting one pixel.
const MAX_UNDISTORT_ITERATIONS: usize = 30;
/// Convergence threshold in normalized image coordinates (≈ 3e-10 px at f = 320 px).
const UNDISTORT_TOLERANCE: f64 = 1e-12;

/// Lens distortion, as named by ROS `distortion_model`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Distortion {
    /// Radial-tangential (OpenCV's 5-coefficient model).
    PlumbBob {
        /// Radial r².
        k1: f64,
        /// Radial r⁴.
        k2: f64,
        /// Tangential.
        p1: f64,
        /// Tangential.
        p2: f64,
        /// Radial r⁶.
        k3: f64,
    },
    /// Equidistant fisheye (OpenCV `cv::fisheye`).
    Equidistant {
        /// θ³ coefficient.
        k1: f64,
        /// θ⁵ coefficient.
        k2: f64,
        /// θ⁷ coefficient.
        k3: f64,
        /// θ⁹ coefficient.
        k4: f64,
    },
}

/// A calibrated camera: intrinsics, distortion and image size.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraModel {
    /// `camera_name` from the calibration.
    pub name: String,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Skew term `K[0][1]`, pixels (zero for nearly every camera).
    pub skew: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Lens distortion.
    pub distortion: Distortion,
    /// `rectification_matrix` (identity for a monocular camera).
    pub rectification: Matrix3<f64>,
    /// `projection_matrix` of the rectified image.
    pub projection: Matrix3x4<f64>,
}

impl CameraModel {
    /// An undistorted pinhole camera with the given horizontal field of view and the principal
    /// point in the image centre: what the simulated camera uses (640×480, 90° → f = 320 px).
    pub fn pinhole_from_fov(name: &str, width: u32, height: u32, hfov_rad: f64) -> Result<Self> {
        if width == 0 || height == 0 {
            return Err(Error::InvalidParameter {
                name: "image size",
                reason: format!("{width}×{height} has no pixels"),
            });
        }
        if !(hfov_rad > 0.0 && hfov_rad < std::f64::consts::PI) {
            return Err(Error::InvalidParameter {
                name: "hfov",
                reason: format!("{hfov_rad} rad is not in (0, π)"),
            });
        }
        let f = (width as f64 / 2.0) / (hfov_rad / 2.0).tan();
        let (cx, cy) = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
        Ok(Self {
            name: name.to_owned(),
            width,
            height,
            fx: f,
            fy: f,
            skew: 0.0,
            cx,
            cy,
            distortion: Distortion::PlumbBob {
                k1: 0.0,
                k2: 0.0,
                p1: 0.0,
                p2: 0.0,
                k3: 0.0,
            },
            rectification: Matrix3::identity(),
            projection: Matrix3x4::new(f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0),
        })
    }

    /// Parses a ROS `camera_info` YAML document (the format written by `camera_calibration`).
    ///
    /// Every key is required; a missing, misspelled or extra key is an error naming it, and so is
    /// a matrix whose `rows × cols` does not match its `data` or the expected shape.
    pub fn from_camera_info_yaml(text: &str) -> Result<Self> {
        if text.trim_start().starts_with("%YAML:1.0") || text.contains("!!opencv-matrix") {
            return Err(Error::CameraInfo(
                "this is an OpenCV FileStorage file, not a ROS camera_info YAML; \
                 convert it with camera_calibration_parsers or write the ROS keys"
                    .into(),
            ));
        }
        let raw: RawCameraInfo =
            serde_saphyr::from_str(text).map_err(|e| Error::CameraInfo(e.to_string()))?;
        raw.into_model()
    }

    /// Unit bearing (optical frame) of the ray through pixel `(u, v)`.
    pub fn pixel_to_bearing(&self, u: f64, v: f64) -> Result<Vec3> {
        if !(u.is_finite() && v.is_finite()) {
            return Err(Error::Undistort {
                u,
                v,
                reason: "pixel coordinate is not finite",
            });
        }
        let yd = (v - self.cy) / self.fy;
        let xd = (u - self.cx - self.skew * yd) / self.fx;
        match self.distortion {
            Distortion::PlumbBob { .. } => {
                let (x, y) = self.undistort_plumb_bob(xd, yd).ok_or(Error::Undistort {
                    u,
                    v,
                    reason: "outside the region where the plumb_bob distortion is invertible",
                })?;
                Ok(Vec3::new(x, y, 1.0).normalize())
            }
            Distortion::Equidistant { .. } => {
                let theta_d = xd.hypot(yd);
                if theta_d == 0.0 {
                    return Ok(Vec3::z());
                }
                let theta = self.undistort_theta(theta_d).ok_or(Error::Undistort {
                    u,
                    v,
                    reason: "outside the region where the equidistant distortion is invertible",
                })?;
                let s = theta.sin() / theta_d;
                Ok(Vec3::new(s * xd, s * yd, theta.cos()))
            }
        }
    }

    /// Pixel `(u, v)` at which a point (or direction) in the optical frame is imaged.
    pub fn project(&self, p: &Vec3) -> Result<Vector2<f64>> {
        if !p.iter().all(|c| c.is_finite()) {
            return Err(Error::Projection("point is not finite"));
        }
        let (xd, yd) = match self.distortion {
            Distortion::PlumbBob { .. } => {
                if p.z <= 0.0 {
                    return Err(Error::Projection("point is not in front of the camera"));
                }
                self.distort_plumb_bob(p.x / p.z, p.y / p.z)
            }
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                let rho = p.x.hypot(p.y);
                if rho == 0.0 {
                    if p.z <= 0.0 {
                        return Err(Error::Projection("point is behind the camera"));
                    }
                    (0.0, 0.0)
                } else {
                    let theta = rho.atan2(p.z);
                    let t2 = theta * theta;
                    let theta_d = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))));
                    (theta_d * p.x / rho, theta_d * p.y / rho)
                }
            }
        };
        let pixel = Vector2::new(
            self.fx * xd + self.skew * yd + self.cx,
            self.fy * yd + self.cy,
        );
        // A finite point far off the axis (x/z near f64::MAX) overflows the distortion terms.
        if !pixel.iter().all(|c| c.is_finite()) {
            return Err(Error::Projection(
                "point projects outside any representable pixel",
            ));
        }
        Ok(pixel)
    }

    /// Whether pixel `(u, v)` lies on the sensor (centres of border pixels included).
    pub fn contains(&self, u: f64, v: f64) -> bool {
        u >= -0.5 && v >= -0.5 && u < self.width as f64 - 0.5 && v < self.height as f64 - 0.5
    }

    fn distort_plumb_bob(&self, x: f64, y: f64) -> (f64, f64) {
        let Distortion::PlumbBob { k1, k2, p1, p2, k3 } = self.distortion else {
            return (x, y);
        };
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        (
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// Newton's method on `distort(x, y) = (xd, yd)`, starting from the distorted point.
    fn undistort_plumb_bob(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        let Distortion::PlumbBob { k1, k2, p1, p2, k3 } = self.distortion else {
            return Some((xd, yd));
        };
        let (mut x, mut y) = (xd, yd);
        for _ in 0..MAX_UNDISTORT_ITERATIONS {
            let (fx, fy) = self.distort_plumb_bob(x, y);
            let residual = Vector2::new(fx - xd, fy - yd);
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            let dradial = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3); // d radial / d r²
            let jac = Matrix2::new(
                radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x,
                2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y,
                2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y,
                radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x,
            );
            // A non-positive determinant means the model folds over here: the pixel has no
            // unique ray, and any answer would be a guess.
            if jac.determinant() <= 0.0 {
                return None;
            }
            let step = jac.lu().solve(&residual)?;
            x -= step.x;
            y -= step.y;
            if !(x.is_finite() && y.is_finite()) {
                return None;
            }
            if step.norm() < UNDISTORT_TOLERANCE {
                let (fx, fy) = self.distort_plumb_bob(x, y);
                return ((fx - xd).hypot(fy - yd) < 1e-9).then_some((x, y));
            }
        }
        None
    }

    /// Newton's method on `θ(1 + k1θ² + k2θ⁴ + k3θ⁶ + k4θ⁸) = θ_d` for `θ ∈ [0, π)`.
    fn undistort_theta(&self, theta_d: f64) -> Option<f64> {
        let Distortion::Equidistant { k1, k2, k3, k4 } = self.distortion else {
            return Some(theta_d);
        };
        let mut theta = theta_d.min(std::f64::consts::PI * 0.999);
        for _ in 0..MAX_UNDISTORT_ITERATIONS {
            let t2 = theta * theta;
            let f = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d;
            let df = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)));
            if df <= 0.0 {
                return None;
            }
            let step = f / df;
            theta -= step;
            if !(0.0..std::f64::consts::PI).contains(&theta) {
                return None;
            }
            if step.abs() < UNDISTORT_TOLERANCE {
                return Some(theta);
            }
        }
        None
    }
}

/// A matrix as `camera_calibration` writes it: `{rows, cols, data}`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMatrix {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

impl RawMatrix {
    /// Checks the declared and the expected shape and returns the data row-major.
    fn checked(&self, key: &str, rows: usize, cols: Option<usize>) -> Result<&[f64]> {
        if self.rows * self.cols != self.data.len() {
            return Err(Error::CameraInfo(format!(
                "`{key}` declares {}×{} but holds {} values",
                self.rows,
                self.cols,
                self.data.len()
            )));
        }
        if self.rows != rows || cols.is_some_and(|c| c != self.cols) {
            let want = cols.map_or(format!("{rows}×N"), |c| format!("{rows}×{c}"));
            return Err(Error::CameraInfo(format!(
                "`{key}` must be {want}, found {}×{}",
                self.rows, self.cols
            )));
        }
        if let Some(bad) = self.data.iter().find(|v| !v.is_finite()) {
            return Err(Error::CameraInfo(format!("`{key}` holds {bad}")));
        }
        Ok(&self.data)
    }
}

/// The ROS `camera_info` YAML keys, exactly as `camera_calibration_parsers` reads and writes them.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCameraInfo {
    image_width: u32,
    image_height: u32,
    camera_name: String,
    camera_matrix: RawMatrix,
    distortion_model: String,
    distortion_coefficients: RawMatrix,
    rectification_matrix: RawMatrix,
    projection_matrix: RawMatrix,
}

impl RawCameraInfo {
    fn into_model(self) -> Result<CameraModel> {
        if self.image_width == 0 || self.image_height == 0 {
            return Err(Error::CameraInfo(format!(
                "`image_width` × `image_height` is {}×{}",
                self.image_width, self.image_height
            )));
        }
        let k = self.camera_matrix.checked("camera_matrix", 3, Some(3))?;
        if k[0] == 0.0 {
            return Err(Error::CameraInfo(
                "`camera_matrix` is zero: the camera is uncalibrated (ROS convention K[0] == 0)"
                    .into(),
            ));
        }
        if !(k[0] > 0.0 && k[4] > 0.0) || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
            return Err(Error::CameraInfo(format!(
                "`camera_matrix` must be [fx s cx; 0 fy cy; 0 0 1] with fx, fy > 0, got {k:?}"
            )));
        }
        let d = self
            .distortion_coefficients
            .checked("distortion_coefficients", 1, None)?;
        let distortion = match (self.distortion_model.as_str(), d) {
            ("plumb_bob", &[k1, k2, p1, p2, k3]) => Distortion::PlumbBob { k1, k2, p1, p2, k3 },
            ("equidistant", &[k1, k2, k3, k4]) => Distortion::Equidistant { k1, k2, k3, k4 },
            ("plumb_bob", _) | ("equidistant", _) => {
                return Err(Error::CameraInfo(format!(
                    "`distortion_coefficients` for `{}` needs {} values, found {}",
                    self.distortion_model,
                    if self.distortion_model == "plumb_bob" {
                        5
                    } else {
                        4
                    },
                    d.len()
                )));
            }
            (other, _) => {
                return Err(Error::CameraInfo(format!(
                    "`distortion_model` `{other}` is not supported (use `plumb_bob` or `equidistant`)"
                )));
            }
        };
        let r = self
            .rectification_matrix
            .checked("rectification_matrix", 3, Some(3))?;
        let p = self
            .projection_matrix
            .checked("projection_matrix", 3, Some(4))?;
        Ok(CameraModel {
            name: self.camera_name,
            width: self.image_width,
            height: self.image_height,
            fx: k[0],
            fy: k[4],
            skew: k[1],
            cx: k[2],
            cy: k[5],
            distortion,
            rectification: Matrix3::from_row_slice(r),
            projection: Matrix3x4::from_row_slice(p),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A 640×480 camera with a 90° lens and moderate distortion, as shipped in config/.
    const PLUMB_BOB_YAML: &str = "\
image_width: 640
image_height: 480
camera_name: test_cam
camera_matrix:
  rows: 3
  cols: 3
  data: [322.5, 0.0, 319.2, 0.0, 321.8, 241.1, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.08, 0.012, 0.0007, -0.0004, -0.001]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [322.5, 0.0, 319.2, 0.0, 0.0, 321.8, 241.1, 0.0, 0.0, 0.0, 1.0, 0.0]
";

    fn fisheye() -> CameraModel {
        let yaml = PLUMB_BOB_YAML
            .replace("plumb_bob", "equidistant")
            .replace("cols: 5", "cols: 4")
            .replace(
                "[-0.08, 0.012, 0.0007, -0.0004, -0.001]",
                "[-0.013, 0.021, -0.012, 0.002]",
            );
        CameraModel::from_camera_info_yaml(&yaml).expect("valid fisheye yaml")
    }

    fn plumb_bob() -> CameraModel {
        CameraModel::from_camera_info_yaml(PLUMB_BOB_YAML).expect("valid yaml")
    }

    #[test]
    fn parses_every_key() {
        let cam = plumb_bob();
        assert_eq!(cam.name, "test_cam");
        assert_eq!((cam.width, cam.height), (640, 480));
        assert_eq!(
            (cam.fx, cam.fy, cam.cx, cam.cy),
            (322.5, 321.8, 319.2, 241.1)
        );
        assert!(matches!(cam.distortion, Distortion::PlumbBob { k1, .. } if k1 == -0.08));
        assert_eq!(cam.projection[(1, 2)], 241.1);
    }

    #[test]
    fn the_shipped_camera_yaml_parses() {
        let text = include_str!("../../../config/camera.yaml");
        let cam = CameraModel::from_camera_info_yaml(text).expect("config/camera.yaml is valid");
        assert_eq!((cam.width, cam.height), (640, 480));
    }

    fn error_of(yaml: &str) -> String {
        CameraModel::from_camera_info_yaml(yaml)
            .expect_err("must be refused")
            .to_string()
    }

    #[test]
    fn a_missing_key_is_named() {
        for key in [
            "image_width",
            "image_height",
            "camera_name",
            "camera_matrix",
            "distortion_model",
            "distortion_coefficients",
            "rectification_matrix",
            "projection_matrix",
        ] {
            let yaml: String = PLUMB_BOB_YAML
                .split_inclusive('\n')
                .scan(false, |skipping, line| {
                    if line.starts_with(key) {
                        *skipping = true;
                        return Some(String::new());
                    }
                    if *skipping && line.starts_with("  ") {
                        return Some(String::new());
                    }
                    *skipping = false;
                    Some(line.to_owned())
                })
                .collect();
            let msg = error_of(&yaml);
            assert!(msg.contains(key), "error for missing `{key}` was: {msg}");
        }
    }

    #[test]
    fn a_misspelled_key_is_named() {
        let msg =
            error_of(&PLUMB_BOB_YAML.replace("distortion_coefficients", "distortion_coefficents"));
        assert!(msg.contains("distortion_coefficents"), "{msg}");
        let msg = error_of(&PLUMB_BOB_YAML.replace("distortion_model", "camera_model"));
        assert!(msg.contains("camera_model"), "{msg}");
    }

    #[test]
    fn bad_shapes_and_models_are_refused() {
        assert!(error_of(&PLUMB_BOB_YAML.replace("cols: 5", "cols: 4")).contains("declares"));
        assert!(
            error_of(&PLUMB_BOB_YAML.replace("plumb_bob", "rational_polynomial"))
                .contains("rational_polynomial")
        );
        assert!(error_of(&PLUMB_BOB_YAML.replace("plumb_bob", "equidistant")).contains("needs 4"));
        assert!(
            error_of(&PLUMB_BOB_YAML.replace("[322.5, 0.0, 319.2", "[0.0, 0.0, 319.2"))
                .contains("uncalibrated")
        );
        assert!(error_of("%YAML:1.0\ncamera_matrix: !!opencv-matrix\n").contains("OpenCV"));
        assert!(error_of("image_width: [").contains("camera_info"));
        assert!(error_of("").contains("camera_info"));
    }

    fn assert_round_trip(
        cam: &CameraModel,
        u: f64,
        v: f64,
    ) -> std::result::Result<(), TestCaseError> {
        let g = cam
            .pixel_to_bearing(u, v)
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert!((g.norm() - 1.0).abs() < 1e-12);
        let px = cam
            .project(&g)
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        let err = (px - Vector2::new(u, v)).norm();
        prop_assert!(err < 1e-3, "({u}, {v}) came back as {px:?}, error {err} px");
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4096))]
        #[test]
        fn plumb_bob_round_trips_everywhere_in_the_image(
            u in -0.5f64..639.5, v in -0.5f64..479.5
        ) {
            assert_round_trip(&plumb_bob(), u, v)?;
        }

        #[test]
        fn equidistant_round_trips_everywhere_in_the_image(
            u in -0.5f64..639.5, v in -0.5f64..479.5
        ) {
            assert_round_trip(&fisheye(), u, v)?;
        }
    }

    #[test]
    fn corners_round_trip_exactly() {
        for cam in [plumb_bob(), fisheye()] {
            for (u, v) in [(-0.5, -0.5), (639.5, -0.5), (-0.5, 479.5), (639.5, 479.5)] {
                assert_round_trip(&cam, u, v).expect("corner");
            }
        }
    }

    #[test]
    fn the_principal_point_looks_straight_ahead() {
        for cam in [plumb_bob(), fisheye()] {
            let g = cam.pixel_to_bearing(cam.cx, cam.cy).expect("centre");
            assert!((g - Vec3::z()).norm() < 1e-12);
        }
    }

    #[test]
    fn optical_frame_axes_are_x_right_y_down() {
        let cam = CameraModel::pinhole_from_fov("sim", 640, 480, 90f64.to_radians()).expect("ok");
        assert!((cam.fx - 320.0).abs() < 1e-9);
        let right = cam.pixel_to_bearing(639.0, cam.cy).expect("ok");
        let down = cam.pixel_to_bearing(cam.cx, 479.0).expect("ok");
        assert!(right.x > 0.0 && right.y.abs() < 1e-12);
        assert!(down.y > 0.0 && down.x.abs() < 1e-12);
        // 90° horizontal field of view: the right image edge is 45° off axis.
        let edge = cam.pixel_to_bearing(639.5, cam.cy).expect("ok");
        assert!((edge.x.atan2(edge.z) - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    }

    #[test]
    fn points_behind_the_camera_and_garbage_are_refused() {
        let cam = plumb_bob();
        assert!(cam.project(&Vec3::new(0.0, 0.0, -1.0)).is_err());
        assert!(cam.project(&Vec3::new(f64::NAN, 0.0, 1.0)).is_err());
        assert!(cam.pixel_to_bearing(f64::INFINITY, 0.0).is_err());
        // Far outside the image a strong barrel distortion folds over: refuse, don't guess.
        let strong = CameraModel {
            distortion: Distortion::PlumbBob {
                k1: -0.4,
                k2: 0.0,
                p1: 0.0,
                p2: 0.0,
                k3: 0.0,
            },
            ..cam
        };
        assert!(strong.pixel_to_bearing(5000.0, 5000.0).is_err());
    }
}
