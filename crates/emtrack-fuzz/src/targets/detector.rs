//! The detector on random frames: the service's frame checks and the detection itself.

use std::cell::Cell;

use emtrack_detect::{DetectorConfig, Frame, StrengthKind, detect};
use emtrack_frontend::FrameDetector;
use emtrack_msgs::{FrameHeader, VERSION, pixel_format};
use proptest::prelude::*;
use proptest::test_runner::{TestCaseError, TestRunner};

use super::{camera_model, check_measurement};
use crate::describe;
use crate::mutate::{edge_f64, edge_u64};

/// Pixels of a frame, drawn from a seed so a case costs microseconds and shrinks to a kind.
#[derive(Debug, Clone, Copy)]
enum Content {
    Constant(u8),
    Noise(u64),
    /// A Gaussian spot at (x, y) of peak `peak` on a noisy background.
    Spot(u64, f64, f64, f64),
}

fn content() -> impl Strategy<Value = Content> {
    prop_oneof![
        prop_oneof![Just(0u8), Just(255), any::<u8>()].prop_map(Content::Constant),
        any::<u64>().prop_map(Content::Noise),
        (any::<u64>(), -4.0..70.0f64, -4.0..52.0f64, 0.0..400.0f64)
            .prop_map(|(s, x, y, p)| Content::Spot(s, x, y, p)),
    ]
}

fn fill(content: Content, width: usize, stride: usize, len: usize) -> Vec<u8> {
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = |seed: u64| {
        state ^= seed;
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    (0..len)
        .map(|i| match content {
            Content::Constant(v) => v,
            Content::Noise(seed) => next(seed) as u8,
            Content::Spot(seed, x, y, peak) => {
                let (px, py) = ((i % stride) as f64, (i / stride) as f64);
                let r2 = (px - x).powi(2) + (py - y).powi(2);
                let noise = (next(seed) % 5) as f64;
                let v = 10.0 + noise + peak * (-r2 / 2.9).exp();
                if i % stride >= width {
                    0
                } else {
                    v.min(255.0) as u8
                }
            }
        })
        .collect()
}

/// One frame offered to the detector service.
#[derive(Debug, Clone)]
struct Offered {
    header: FrameHeader,
    length_delta: i64,
    content: Content,
}

fn offered() -> impl Strategy<Value = Offered> {
    (
        prop_oneof![8 => Just(VERSION), 1 => any::<u32>()],
        prop_oneof![6 => Just(pixel_format::MONO8), 2 => Just(pixel_format::MONO16), 1 => any::<u32>()],
        prop_oneof![8 => Just((64u32, 48u32)), 1 => (any::<u32>(), any::<u32>()), 1 => (0u32..70, 0u32..52)],
        prop_oneof![6 => Just(0u32), 2 => 1u32..20, 1 => any::<u32>()],
        (edge_u64(), edge_u64()),
        prop_oneof![8 => Just(0i64), 2 => -70i64..70],
        content(),
    )
        .prop_map(|(version, format, (width, height), pad, (seq, stamp), delta, content)| Offered {
            header: FrameHeader {
                version,
                pixel_format: format,
                seq,
                stamp_ns: stamp,
                width,
                height,
                stride: width.saturating_add(pad),
                exposure_us: if seq % 4 == 0 { emtrack_msgs::EXPOSURE_AUTO } else { 1000 },
                publish_ns: stamp,
            },
            length_delta: delta,
            content,
        })
}

fn settings() -> impl Strategy<Value = DetectorConfig> {
    (
        prop_oneof![Just(5usize), Just(0), Just(usize::MAX), 0usize..100],
        edge_f64(),
        edge_f64(),
        any::<u8>(),
        edge_f64(),
        edge_f64(),
        any::<bool>(),
    )
        .prop_map(
            |(window_radius, above, sigmas, saturation_level, gain, snr, peak)| DetectorConfig {
                window_radius,
                min_peak_above_background: above,
                min_peak_sigmas: sigmas,
                saturation_level,
                gain_e_per_gray: gain,
                min_strength_snr: snr,
                strength: if peak {
                    StrengthKind::Peak
                } else {
                    StrengthKind::Flux
                },
            },
        )
}

/// Inputs: 1–4 frames to the detector service (right and wrong sizes, strides, payload lengths,
/// versions, formats, sequence numbers and stamps; constant, saturated, noise and spot content),
/// then one frame of random size through `detect` with random settings. Checks: never a panic;
/// one measurement per frame; a refused frame names its reason; a detection has a finite unit
/// bearing; a valid strength is finite and positive; a detection's centroid lies in the frame.
pub fn run(runner: &mut TestRunner, cases: &Cell<u64>) -> Result<(), String> {
    let input = (
        proptest::collection::vec(offered(), 1..5),
        settings(),
        (1usize..40, 1usize..40, 0usize..4),
        content(),
    );
    let camera = camera_model();
    describe(runner.run(&input, |(frames, config, (w, h, pad), pixels)| {
        cases.set(cases.get() + 1);
        let mut detector = FrameDetector::new(camera.clone(), DetectorConfig::default());
        for f in &frames {
            let nominal = f.header.stride as u64 * f.header.height as u64;
            let len = (nominal.min(1 << 16) as i64 + f.length_delta).max(0) as usize;
            let px = fill(
                f.content,
                f.header.width as usize,
                f.header.stride.max(1) as usize,
                len,
            );
            check_measurement(&detector.measure(&f.header, &px))?;
        }
        prop_assert_eq!(detector.counters.front_end.frames, frames.len() as u64);
        prop_assert_eq!(
            detector.counters.front_end.measurements,
            frames.len() as u64
        );

        let stride = w + pad;
        let data = fill(pixels, w, stride, stride * (h - 1) + w);
        let frame = Frame::new(&data, w, h, stride)
            .map_err(|e| TestCaseError::fail(format!("frame: {e}")))?;
        let d = detect(&frame, &config);
        if d.detected {
            let (u, v) = d.centroid;
            prop_assert!(u.is_finite() && v.is_finite(), "centroid {u}, {v}");
            prop_assert!(
                u >= -0.5 && v >= -0.5 && u <= w as f64 - 0.5 && v <= h as f64 - 0.5,
                "centroid {u}, {v} outside {w}×{h}"
            );
        }
        if d.strength_valid {
            prop_assert!(
                d.strength.is_finite() && d.strength > 0.0,
                "strength {}",
                d.strength
            );
        }
        Ok(())
    }))
}
