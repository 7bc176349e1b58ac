//! What the Foxglove app shows of a flight: emtrack's messages in Foxglove's well-known
//! schemas, so a recording opens with no plugin. Pure functions, one per schema.
//!
//! Frames of reference: the world is `map` (ENU, REP-105's name for the fixed frame), the
//! camera is `<sensor>_optical_frame` (REP-103's optical convention, which is emtrack's: x
//! right, y down, z forward). Timestamps are the messages' own (CLOCK_MONOTONIC), so an image,
//! its annotation and its calibration carry the same stamp and Foxglove pairs them.
//!
//! Beside `emtrack-ros2` (the same messages in ROS 2's types): the flight recorder writes these
//! into its MCAP view channels, and `emtrack view` serves them live over Foxglove's WebSocket
//! protocol.

#![forbid(unsafe_code)]

use emtrack_core::camera::{CameraModel, Distortion};
use emtrack_msgs::{
    Estimate, FrameHeader, Measurement, SensorPose, Truth, estimate_flags, measurement_flags,
    pixel_format,
};
use foxglove::Encode;
use foxglove::bytes::Bytes;
use foxglove::messages::{
    ArrowPrimitive, CameraCalibration, CircleAnnotation, Color, FrameTransform, ImageAnnotations,
    Point2, Pose, PoseInFrame, Quaternion, RawImage, SceneEntity, SceneUpdate, SpherePrimitive,
    Timestamp, Vector3,
};
use nalgebra::{Matrix3, Rotation3, SymmetricEigen, UnitQuaternion};

/// The names of the two frames of reference.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameIds {
    /// The fixed world frame (ENU).
    pub world: String,
    /// The camera's optical frame.
    pub optical: String,
}

impl FrameIds {
    /// `map` and `<sensor>_optical_frame`.
    pub fn for_sensor(sensor: &str) -> Self {
        Self {
            world: "map".into(),
            optical: format!("{sensor}_optical_frame"),
        }
    }
}

/// How many standard deviations the covariance ellipsoid spans on each side of the estimate.
pub const ELLIPSOID_SIGMAS: f64 = 3.0;

/// A CLOCK_MONOTONIC stamp, ns, as Foxglove's `(sec, nsec)` (seconds saturate at `u32::MAX`,
/// 136 years of uptime).
pub fn timestamp(ns: u64) -> Timestamp {
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, (ns % 1_000_000_000) as u32)
}

/// The frame as a `foxglove.RawImage` (`mono8` or `mono16`, little-endian in both), or `None`
/// for a pixel format Foxglove has no name for or a payload shorter than its header says.
pub fn raw_image(header: &FrameHeader, pixels: &[u8], ids: &FrameIds) -> Option<RawImage> {
    let (mut image, data) = raw_image_head(header, pixels, ids)?;
    image.data = Bytes::copy_from_slice(data);
    Some(image)
}

/// The protobuf key of `RawImage.data` (field 6, length-delimited).
const RAW_IMAGE_DATA_KEY: u8 = (6 << 3) | 2;

/// The frame encoded as a `foxglove.RawImage` into `out` (replacing what it held), its pixels
/// copied once, straight from shared memory: the other fields encoded, then the `data` field
/// appended (protobuf decoders take fields in any order). At 50 Hz with images every 5th frame
/// this is 3 MB/s, and [`raw_image`] followed by its encoding would copy it twice more. `false`
/// for what [`raw_image`] refuses.
pub fn encode_raw_image(
    header: &FrameHeader,
    pixels: &[u8],
    ids: &FrameIds,
    out: &mut Vec<u8>,
) -> bool {
    let Some((image, data)) = raw_image_head(header, pixels, ids) else {
        return false;
    };
    out.clear();
    out.reserve(image.encoded_len().unwrap_or(64) + 11 + data.len());
    if foxglove::Encode::encode(&image, out).is_err() {
        return false;
    }
    out.push(RAW_IMAGE_DATA_KEY);
    let mut len = data.len() as u64;
    while len >= 0x80 {
        out.push((len as u8 & 0x7f) | 0x80);
        len >>= 7;
    }
    out.push(len as u8);
    out.extend_from_slice(data);
    true
}

/// Every field of the image but its data, and the pixels its data is.
fn raw_image_head<'a>(
    header: &FrameHeader,
    pixels: &'a [u8],
    ids: &FrameIds,
) -> Option<(RawImage, &'a [u8])> {
    let encoding = match header.pixel_format {
        pixel_format::MONO8 => "mono8",
        pixel_format::MONO16 => "mono16",
        _ => return None,
    };
    let len = header.stride as usize * header.height as usize;
    let data = pixels.get(..len)?;
    let image = RawImage {
        timestamp: Some(timestamp(header.stamp_ns)),
        frame_id: ids.optical.clone(),
        width: header.width,
        height: header.height,
        encoding: encoding.into(),
        step: header.stride,
        data: Bytes::new(),
    };
    Some((image, data))
}

/// The camera model as a `foxglove.CameraCalibration` (ROS `CameraInfo`'s K, D, R, P).
pub fn calibration(camera: &CameraModel, stamp_ns: u64, ids: &FrameIds) -> CameraCalibration {
    let (model, d) = match camera.distortion {
        Distortion::PlumbBob { k1, k2, p1, p2, k3 } => ("plumb_bob", vec![k1, k2, p1, p2, k3]),
        Distortion::Equidistant { k1, k2, k3, k4 } => ("kannala_brandt", vec![k1, k2, k3, k4]),
    };
    let k = vec![
        camera.fx,
        camera.skew,
        camera.cx,
        0.0,
        camera.fy,
        camera.cy,
        0.0,
        0.0,
        1.0,
    ];
    let r = camera.rectification;
    let p = camera.projection;
    CameraCalibration {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: ids.optical.clone(),
        width: camera.width,
        height: camera.height,
        distortion_model: model.into(),
        d,
        k,
        r: (0..3)
            .flat_map(|i| (0..3).map(move |j| r[(i, j)]))
            .collect(),
        p: (0..3)
            .flat_map(|i| (0..4).map(move |j| p[(i, j)]))
            .collect(),
    }
}

/// Diameter of the circle drawn around a detection, px.
const DETECTION_CIRCLE_PX: f64 = 16.0;

fn color(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

/// The detection drawn on its frame: a circle around the centroid, green when its strength is
/// used, orange when only its bearing is, red when saturated. A frame without a detection gets
/// an empty annotation, which clears the previous circle.
pub fn annotation(m: &Measurement) -> ImageAnnotations {
    let mut circles = Vec::new();
    if m.flags & measurement_flags::DETECTED != 0 {
        let outline = if m.flags & measurement_flags::SATURATED != 0 {
            color(1.0, 0.1, 0.1, 1.0)
        } else if m.flags & measurement_flags::STRENGTH_VALID != 0 {
            color(0.1, 1.0, 0.2, 1.0)
        } else {
            color(1.0, 0.6, 0.0, 1.0)
        };
        circles.push(CircleAnnotation {
            timestamp: Some(timestamp(m.stamp_ns)),
            // emtrack's pixel coordinates put (0, 0) at the centre of the top-left pixel,
            // Foxglove's at its top-left corner.
            position: Some(Point2 {
                x: m.pixel[0] + 0.5,
                y: m.pixel[1] + 0.5,
            }),
            diameter: DETECTION_CIRCLE_PX,
            thickness: 2.0,
            fill_color: None,
            outline_color: outline,
            metadata: Vec::new(),
        });
    }
    ImageAnnotations {
        timestamp: Some(timestamp(m.stamp_ns)),
        circles,
        ..Default::default()
    }
}

fn vector([x, y, z]: [f64; 3]) -> Option<Vector3> {
    Some(Vector3 { x, y, z })
}

fn quaternion([w, x, y, z]: [f64; 4]) -> Option<Quaternion> {
    Some(Quaternion { x, y, z, w })
}

fn unit_quaternion(q: UnitQuaternion<f64>) -> Option<Quaternion> {
    quaternion([q.w, q.i, q.j, q.k])
}

/// The sensor pose as the transform `map` → optical frame (the optical frame's pose in the
/// world, as ROS tf and Foxglove define a transform).
pub fn transform(pose: &SensorPose, ids: &FrameIds) -> FrameTransform {
    FrameTransform {
        timestamp: Some(timestamp(pose.stamp_ns)),
        parent_frame_id: ids.world.clone(),
        child_frame_id: ids.optical.clone(),
        translation: vector(pose.position),
        rotation: quaternion(pose.orientation_wxyz),
    }
}

/// The sensor pose in the world frame, for Foxglove's pose and plot panels.
pub fn pose_in_frame(pose: &SensorPose, ids: &FrameIds) -> PoseInFrame {
    PoseInFrame {
        timestamp: Some(timestamp(pose.stamp_ns)),
        frame_id: ids.world.clone(),
        pose: Some(Pose {
            position: vector(pose.position),
            orientation: quaternion(pose.orientation_wxyz),
        }),
    }
}

/// The position covariance as an ellipsoid: the rotation whose columns are its principal
/// axes (a proper rotation) and the full lengths of those axes, ±[`ELLIPSOID_SIGMAS`] σ.
/// `None` for a covariance that is not finite.
pub fn ellipsoid(covariance: &[f64; 49]) -> Option<(UnitQuaternion<f64>, [f64; 3])> {
    let p = Matrix3::from_fn(|i, j| 0.5 * (covariance[i * 7 + j] + covariance[j * 7 + i]));
    if !p.iter().all(|v| v.is_finite()) {
        return None;
    }
    let eig = SymmetricEigen::new(p);
    let mut axes = eig.eigenvectors;
    if axes.determinant() < 0.0 {
        let flipped = -axes.column(2);
        axes.set_column(2, &flipped);
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(axes));
    let size = eig
        .eigenvalues
        .map(|l| 2.0 * ELLIPSOID_SIGMAS * l.max(0.0).sqrt());
    Some((rotation, [size[0], size[1], size[2]]))
}

/// Diameter of the sphere marking an estimate or the truth, m.
const MARKER_M: f64 = 0.15;

/// The rotation taking +x (the direction a Foxglove arrow points) to `v`.
fn towards(v: [f64; 3]) -> UnitQuaternion<f64> {
    let v = nalgebra::Vector3::from(v);
    UnitQuaternion::rotation_between(&nalgebra::Vector3::x(), &v).unwrap_or_else(|| {
        // v points along −x: half a turn about z.
        UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), std::f64::consts::PI)
    })
}

fn sphere(
    position: [f64; 3],
    orientation: UnitQuaternion<f64>,
    size: [f64; 3],
    c: Option<Color>,
) -> SpherePrimitive {
    SpherePrimitive {
        pose: Some(Pose {
            position: vector(position),
            orientation: unit_quaternion(orientation),
        }),
        size: vector(size),
        color: c,
    }
}

/// A marker sphere at `position`.
fn marker_at(position: [f64; 3], c: Option<Color>) -> SpherePrimitive {
    sphere(position, UnitQuaternion::identity(), [MARKER_M; 3], c)
}

/// The estimate in the 3D scene: the entity `estimate` (a marker at the position, the 3σ
/// covariance ellipsoid, an arrow for the velocity, 1 s long) and, in simulation, the entity
/// `truth` (a marker at the emitter's true position). An estimate without a state deletes the
/// `estimate` entity.
pub fn scene(e: &Estimate, truth: Option<&Truth>, ids: &FrameIds) -> SceneUpdate {
    let mut update = SceneUpdate::default();
    let entity = |id: &str| SceneEntity {
        timestamp: Some(timestamp(e.stamp_ns)),
        frame_id: ids.world.clone(),
        id: id.into(),
        frame_locked: false,
        ..Default::default()
    };
    if let Some(t) = truth {
        let mut marker = entity("truth");
        marker
            .spheres
            .push(marker_at(t.emitter_position, color(0.2, 0.9, 0.2, 1.0)));
        update.entities.push(marker);
    }
    if e.flags & estimate_flags::HAS_STATE == 0 {
        update
            .deletions
            .push(foxglove::messages::SceneEntityDeletion {
                timestamp: Some(timestamp(e.stamp_ns)),
                r#type: foxglove::messages::scene_entity_deletion::Type::MatchingId as i32,
                id: "estimate".into(),
            });
        return update;
    }
    let mut est = entity("estimate");
    est.spheres
        .push(marker_at(e.position, color(0.1, 0.5, 1.0, 1.0)));
    if let Some((rotation, size)) = ellipsoid(&e.covariance) {
        est.spheres.push(sphere(
            e.position,
            rotation,
            size,
            color(0.1, 0.5, 1.0, 0.25),
        ));
    }
    let speed = e.velocity.iter().map(|v| v * v).sum::<f64>().sqrt();
    if speed.is_finite() && speed > 1e-6 {
        est.arrows.push(ArrowPrimitive {
            pose: Some(Pose {
                position: vector(e.position),
                orientation: unit_quaternion(towards(e.velocity)),
            }),
            shaft_length: speed,
            shaft_diameter: 0.03,
            head_length: 0.1,
            head_diameter: 0.08,
            color: color(1.0, 0.8, 0.1, 1.0),
        });
    }
    update.entities.push(est);
    update
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ellipsoid_has_the_covariances_axes_and_3_sigma_lengths() {
        // σ = 2, 1, 0.5 m along axes rotated 30° about z.
        let r = Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), 30f64.to_radians());
        let d = Matrix3::from_diagonal(&nalgebra::Vector3::new(4.0, 1.0, 0.25));
        let p = r.matrix() * d * r.matrix().transpose();
        let mut cov = [0.0; 49];
        for i in 0..3 {
            for j in 0..3 {
                cov[i * 7 + j] = p[(i, j)];
            }
        }
        let (q, size) = ellipsoid(&cov).expect("finite");
        // Each axis of the ellipsoid, rotated into the world, has variance (size / 6)².
        for (k, s) in size.iter().enumerate() {
            let axis = q * nalgebra::Vector3::ith(k, 1.0);
            let variance = (axis.transpose() * p * axis)[(0, 0)];
            assert!(
                (variance.sqrt() - s / 6.0).abs() < 1e-9,
                "axis {k}: σ {} against size {s}",
                variance.sqrt()
            );
        }
        let mut sorted = size;
        sorted.sort_by(f64::total_cmp);
        for (got, want) in sorted.iter().zip([3.0, 6.0, 12.0]) {
            assert!((got - want).abs() < 1e-9, "{size:?}");
        }
        cov[0] = f64::NAN;
        assert!(ellipsoid(&cov).is_none());
    }

    #[test]
    fn the_velocity_arrow_points_along_the_velocity() {
        for v in [
            [1.0, 0.0, 0.0],
            [0.0, 2.0, 0.0],
            [-3.0, 0.0, 0.0],
            [1.0, -1.0, 2.0],
        ] {
            let q = towards(v);
            let x = q * nalgebra::Vector3::x();
            let unit = nalgebra::Vector3::from(v).normalize();
            assert!((x - unit).norm() < 1e-12, "{v:?} -> {x:?}");
        }
    }

    #[test]
    fn a_detection_is_circled_at_its_centroid_in_foxgloves_pixel_convention() {
        let mut m = Measurement::undetected(7, 1_500_000_000);
        m.flags = measurement_flags::DETECTED | measurement_flags::STRENGTH_VALID;
        m.pixel = [100.0, 50.25];
        let a = annotation(&m);
        assert_eq!(a.circles.len(), 1);
        let c = &a.circles[0];
        let at = c.position.expect("position");
        assert_eq!((at.x, at.y), (100.5, 50.75));
        assert_eq!(c.outline_color.expect("color").g, 1.0);
        let stamp = a.timestamp.expect("stamp");
        assert_eq!((stamp.sec(), stamp.nsec()), (1, 500_000_000));
        m.flags = 0;
        assert!(annotation(&m).circles.is_empty(), "no detection: cleared");
    }

    #[test]
    fn images_carry_their_format_and_refuse_short_payloads() {
        let ids = FrameIds::for_sensor("cam0");
        let mut h = FrameHeader {
            version: emtrack_msgs::VERSION,
            pixel_format: pixel_format::MONO16,
            seq: 0,
            stamp_ns: 42,
            width: 3,
            height: 2,
            stride: 8,
            exposure_us: 100,
            publish_ns: 0,
        };
        let px: Vec<u8> = (0..16).collect();
        let img = raw_image(&h, &px, &ids).expect("mono16");
        assert_eq!(
            (img.encoding.as_str(), img.step, img.data.len()),
            ("mono16", 8, 16)
        );
        assert_eq!(img.frame_id, "cam0_optical_frame");
        assert!(raw_image(&h, &px[..15], &ids).is_none(), "short payload");
        h.pixel_format = 77;
        assert!(raw_image(&h, &px, &ids).is_none(), "unknown format");
    }

    #[test]
    fn the_single_copy_image_encoding_decodes_to_the_same_image() {
        use prost::Message;
        let ids = FrameIds::for_sensor("cam0");
        // A payload long enough for a 3-byte length varint, and a short one.
        for (width, height) in [(640u32, 480u32), (3, 2)] {
            let h = FrameHeader {
                version: emtrack_msgs::VERSION,
                pixel_format: pixel_format::MONO8,
                seq: 5,
                stamp_ns: 1_234_567_890,
                width,
                height,
                stride: width,
                exposure_us: 100,
                publish_ns: 0,
            };
            let px: Vec<u8> = (0..width * height + 7)
                .map(|i| (i * 7 % 256) as u8)
                .collect();
            let mut out = vec![1, 2, 3];
            assert!(encode_raw_image(&h, &px, &ids, &mut out));
            let decoded = RawImage::decode(out.as_slice()).expect("protobuf");
            assert_eq!(decoded, raw_image(&h, &px, &ids).expect("image"));
            assert_eq!(decoded.data.len(), (width * height) as usize);
            assert!(
                !encode_raw_image(&h, &px[..5], &ids, &mut out),
                "short payload"
            );
        }
    }
}
