//! The ROS camera_info YAML parser, and the camera model it builds.

use std::cell::Cell;

use emtrack_core::camera::CameraModel;
use emtrack_core::geometry::Vec3;
use proptest::prelude::*;
use proptest::test_runner::TestRunner;

use crate::describe;
use crate::mutate::{Bytes, edge_f64, hostile_bytes};

const SHIPPED: &str = include_str!("../../../../config/camera.yaml");

/// A camera_info document with every number chosen by the fuzzer.
fn document(width: &str, height: &str, model: &str, k: &[String], d: &[String]) -> String {
    format!(
        "image_width: {width}\nimage_height: {height}\ncamera_name: fuzz\n\
         camera_matrix:\n  rows: 3\n  cols: 3\n  data: [{}]\n\
         distortion_model: {model}\n\
         distortion_coefficients:\n  rows: 1\n  cols: {}\n  data: [{}]\n\
         rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n\
         projection_matrix:\n  rows: 3\n  cols: 4\n  data: [{}, 0, {}, 0, 0, {}, {}, 0, 0, 0, 1, 0]\n",
        k.join(", "),
        d.len(),
        d.join(", "),
        k[0],
        k[2],
        k[4],
        k[5],
    )
}

fn number() -> impl Strategy<Value = String> {
    prop_oneof![
        edge_f64().prop_map(|v| format!("{v:?}")),
        Just(".nan".to_owned()),
        Just("-.inf".to_owned()),
        Just("1e400".to_owned()),
        (-2000i64..2000).prop_map(|v| v.to_string()),
    ]
}

fn structured() -> impl Strategy<Value = Bytes> {
    (
        prop_oneof![
            Just("640".to_owned()),
            Just("0".to_owned()),
            Just("4294967296".to_owned()),
            number()
        ],
        prop_oneof![Just("480".to_owned()), Just("-1".to_owned()), number()],
        proptest::sample::select(vec![
            "plumb_bob",
            "equidistant",
            "rational_polynomial",
            "fisheye",
            "\"\"",
        ]),
        proptest::collection::vec(number(), 9),
        proptest::collection::vec(number(), 0..9),
    )
        .prop_map(|(w, h, model, k, d)| Bytes(document(&w, &h, model, &k, &d).into_bytes()))
}

/// Inputs: the shipped camera.yaml and a fisheye variant with byte edits, structured documents
/// with hostile numbers, raw bytes. Checks: never a panic; a model that parses has a positive
/// size and gives finite unit bearings and finite projections (or a clear error) everywhere.
pub fn run(runner: &mut TestRunner, cases: &Cell<u64>) -> Result<(), String> {
    let fisheye = SHIPPED.replace("plumb_bob", "equidistant").replace(
        "cols: 5\n  data: [0.0, 0.0, 0.0, 0.0, 0.0]",
        "cols: 4\n  data: [0.1, -0.02, 0.003, 0.0]",
    );
    let bases = vec![SHIPPED.as_bytes().to_vec(), fisheye.into_bytes()];
    let input = (
        prop_oneof![3 => hostile_bytes(bases, 2048), 1 => structured()],
        (edge_f64(), edge_f64()),
    );
    describe(runner.run(&input, |(bytes, (u, v))| {
        cases.set(cases.get() + 1);
        let text = String::from_utf8_lossy(&bytes);
        let Ok(model) = CameraModel::from_camera_info_yaml(&text) else {
            return Ok(());
        };
        prop_assert!(model.width > 0 && model.height > 0);
        let (w, h) = (f64::from(model.width), f64::from(model.height));
        for (pu, pv) in [
            (u, v),
            (0.0, 0.0),
            (w - 1.0, h - 1.0),
            (w / 2.0, h / 2.0),
            (u % w, v % h),
        ] {
            if let Ok(b) = model.pixel_to_bearing(pu, pv) {
                prop_assert!(
                    b.iter().all(|c| c.is_finite()),
                    "bearing {b:?} at ({pu}, {pv})"
                );
                prop_assert!((b.norm() - 1.0).abs() < 1e-9, "bearing {b:?} not unit");
            }
        }
        for p in [
            Vec3::new(u, v, 1.0),
            Vec3::new(0.1, -0.2, 1.0),
            Vec3::new(u, 0.0, v),
        ] {
            if let Ok(px) = model.project(&p) {
                prop_assert!(px.iter().all(|c| c.is_finite()), "pixel {px:?} of {p:?}");
            }
        }
        Ok(())
    }))
}
