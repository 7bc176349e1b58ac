use super::*;
use proptest::prelude::*;

const W: usize = 640;
const H: usize = 480;

/// A deterministic noise source (no RNG dependency for the tests of a pure crate).
pub(crate) struct Lcg(pub(crate) u64);
impl Lcg {
    pub(crate) fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64) / ((1u64 << 53) as f64)
    }
    /// Approximately N(0, 1): the sum of 12 uniforms minus 6.
    pub(crate) fn normal(&mut self) -> f64 {
        (0..12).map(|_| self.uniform()).sum::<f64>() - 6.0
    }
}

/// Background 10 ± `noise`, plus a Gaussian spot of `amplitude` at `(u, v)` with σ = 1.2 px,
/// clipped at 255.
fn frame(u: f64, v: f64, amplitude: f64, noise: f64, seed: u64) -> Vec<u8> {
    let mut rng = Lcg(seed);
    let mut img = vec![0u8; W * H];
    for y in 0..H {
        for x in 0..W {
            let (dx, dy) = (x as f64 - u, y as f64 - v);
            let spot = amplitude * (-(dx * dx + dy * dy) / (2.0 * 1.2 * 1.2)).exp();
            img[y * W + x] = (10.0 + spot + noise * rng.normal())
                .round()
                .clamp(0.0, 255.0) as u8;
        }
    }
    img
}

fn detect_in(img: &[u8]) -> Detection {
    detect(
        &Frame::new(img, W, H, W).expect("valid frame"),
        &DetectorConfig::default(),
    )
}

#[test]
fn ties_resolve_to_the_first_pixel_in_row_major_order() {
    let mut img = vec![7u8; W * H];
    img[300 * W + 20] = 99;
    img[200 * W + 500] = 99;
    img[200 * W + 600] = 99;
    let f = Frame::new(&img, W, H, W).expect("valid");
    assert_eq!(f.argmax(), (500, 200, 99));
    // The idiomatic max_by_key picks the last tie, which is why it is not used.
    let last = img
        .iter()
        .enumerate()
        .max_by_key(|(_, v)| **v)
        .map(|(i, _)| i);
    assert_eq!(last, Some(300 * W + 20));
}

proptest! {
    #[test]
    fn argmax_agrees_with_a_plain_scan_on_any_geometry(
        w in 1usize..70, h in 1usize..40, pad in 0usize..9, seed in any::<u64>()
    ) {
        let stride = w + pad;
        let mut rng = Lcg(seed);
        let data: Vec<u8> = (0..stride * h).map(|_| (rng.uniform() * 256.0) as u8).collect();
        let f = Frame::new(&data, w, h, stride).expect("valid");
        let mut best = (0, 0, 0u8);
        for y in 0..h {
            for x in 0..w {
                let v = data[y * stride + x];
                if v > best.2 {
                    best = (x, y, v);
                }
            }
        }
        if best.2 == 0 {
            best = (0, 0, 0);
        }
        prop_assert_eq!(f.argmax(), best);
    }
}

#[test]
fn a_faint_spot_is_centroided_to_a_tenth_of_a_pixel_and_its_flux_measured() {
    let (u, v, amp) = (401.3, 233.7, 120.0);
    let d = detect_in(&frame(u, v, amp, 1.5, 1));
    assert!(d.detected && d.strength_valid, "{d:?}");
    assert!(
        (d.centroid.0 - u).abs() < 0.1 && (d.centroid.1 - v).abs() < 0.1,
        "{d:?}"
    );
    let flux = amp * 2.0 * std::f64::consts::PI * 1.2 * 1.2;
    assert!(
        (d.flux - flux).abs() < 0.05 * flux,
        "flux {} vs {flux}",
        d.flux
    );
    assert!((d.background - 10.0).abs() < 1.0);
    assert!(
        (d.background_sigma - 1.5).abs() < 0.6,
        "σ {}",
        d.background_sigma
    );
    assert_eq!(d.saturated_pixels, 0);
    assert_eq!(d.strength, d.flux);
    assert!(d.strength_sigma > 0.0 && d.strength_sigma < 0.1 * d.strength);
}

#[test]
fn a_saturated_plateau_reports_its_centre_and_an_invalid_strength() {
    let (u, v) = (401.3, 233.7);
    let d = detect_in(&frame(u, v, 2000.0, 1.5, 2));
    assert!(d.detected);
    assert!(d.saturated_pixels > 8, "{d:?}");
    assert!(!d.strength_valid, "a saturated strength is not ∝ 1/r²");
    // The first 255 in row-major order is a corner of the plateau...
    assert!((d.argmax.0 as f64 - u).abs() > 1.0 || (d.argmax.1 as f64 - v).abs() > 1.0);
    // ...the centroid is its centre.
    assert!(
        (d.centroid.0 - u).abs() < 0.15 && (d.centroid.1 - v).abs() < 0.15,
        "{d:?}"
    );
}

#[test]
fn spots_on_the_border_are_found_without_leaving_the_image() {
    for (u, v) in [(0.2, 100.0), (639.0, 479.0), (320.0, 0.0), (0.0, 0.0)] {
        let d = detect_in(&frame(u, v, 150.0, 1.0, 3));
        assert!(d.detected, "({u}, {v}): {d:?}");
        let (cu, cv) = d.centroid;
        assert!((0.0..W as f64).contains(&cu) && (0.0..H as f64).contains(&cv));
        assert!(
            (cu - u).abs() < 1.0 && (cv - v).abs() < 1.0,
            "({u}, {v}) → {:?}",
            d.centroid
        );
    }
}

#[test]
fn no_flare_is_reported_as_such() {
    let d = detect_in(&frame(-100.0, -100.0, 0.0, 2.0, 4));
    assert!(!d.detected, "{d:?}");
    assert!(!d.strength_valid);
    let flat = vec![10u8; W * H];
    assert!(!detect_in(&flat).detected);
}

#[test]
fn peak_strength_is_the_papers_gray_value() {
    let img = frame(100.0, 100.0, 80.0, 1.0, 5);
    let config = DetectorConfig {
        strength: StrengthKind::Peak,
        ..DetectorConfig::default()
    };
    let d = detect(&Frame::new(&img, W, H, W).expect("valid"), &config);
    assert!((d.strength - 80.0).abs() < 4.0, "{d:?}");
}

#[test]
fn frames_that_do_not_fit_their_buffer_are_refused() {
    let data = vec![0u8; 100];
    assert!(Frame::new(&data, 10, 10, 10).is_ok());
    assert!(Frame::new(&data, 10, 11, 10).is_err());
    assert!(Frame::new(&data, 10, 10, 9).is_err(), "stride below width");
    assert!(Frame::new(&data, 0, 10, 10).is_err());
    // The last row needs only `width` bytes, not a whole stride.
    assert!(Frame::new(&data[..95], 5, 10, 10).is_ok());
}

#[test]
fn strided_frames_are_read_row_by_row() {
    let (w, h, stride) = (40, 30, 64);
    let mut data = vec![5u8; stride * h];
    // A bright pixel in the padding must be ignored.
    data[3 * stride + 50] = 250;
    data[20 * stride + 30] = 90;
    let f = Frame::new(&data, w, h, stride).expect("valid");
    assert_eq!(f.argmax(), (30, 20, 90));
    assert_eq!(f.max_value(), 90);
}

#[test]
fn the_ring_visits_each_border_pixel_once() {
    let data: Vec<u8> = (0..30).collect();
    let f = Frame::new(&data, 6, 5, 6).expect("valid");
    for (x, y, want) in [
        ((1, 4), (1, 3), 10),
        ((2, 2), (0, 4), 5),
        ((0, 5), (2, 2), 6),
    ] {
        let ring = Ring { frame: &f, x, y };
        let mut seen = Vec::new();
        ring.for_each(|v| seen.push(v));
        assert_eq!(
            (seen.len(), ring.len()),
            (want, want),
            "{x:?} {y:?}: {seen:?}"
        );
    }
}

#[test]
fn twice_the_median_is_exact_for_odd_and_even_counts() {
    assert_eq!(twice_median(&mut [5, 1, 3]), 6);
    assert_eq!(twice_median(&mut [4, 1, 3, 2]), 5, "(2 + 3) / 2 = 2.5");
    assert_eq!(twice_median(&mut []), 0);
}

proptest! {
    /// The 8-bit histogram path and the 16-bit sorting path agree on the same ring (the 16-bit
    /// ring holding the same values): two implementations checked against each other.
    #[test]
    fn histogram_and_sorted_ring_statistics_agree(
        values in proptest::collection::vec(any::<u8>(), 1..64),
    ) {
        let w = values.len();
        let wide: Vec<u16> = values.iter().map(|v| u16::from(*v)).collect();
        let f8 = Frame::new(&values, w, 1, w).expect("valid");
        let f16 = Frame::new(&wide, w, 1, w).expect("valid");
        let r8 = Ring { frame: &f8, x: (0, w - 1), y: (0, 0) };
        let r16 = Ring { frame: &f16, x: (0, w - 1), y: (0, 0) };
        prop_assert_eq!(r8.len(), w);
        let mut n = 0;
        r8.for_each(|_| n += 1);
        prop_assert_eq!(n, w);
        prop_assert_eq!(u8::ring_statistics(&r8), u16::ring_statistics(&r16));
        let mut sorted: Vec<u32> = values.iter().map(|v| u32::from(*v)).collect();
        prop_assert_eq!(u8::ring_statistics(&r8).0, twice_median(&mut sorted));
    }
}

/// A 16-bit frame of a 8-bit image scaled by 257 (full scale to full scale).
fn widened(img: &[u8]) -> Vec<u16> {
    img.iter().map(|v| u16::from(*v) * 257).collect()
}

#[test]
fn a_16_bit_frame_of_the_same_scene_gives_the_same_detection_in_8_bit_units() {
    let img = frame(321.37, 101.82, 140.0, 1.5, 3);
    let wide = widened(&img);
    let d8 = detect_in(&img);
    let d16 = detect(
        &Frame::new(&wide, W, H, W).expect("valid"),
        &DetectorConfig::default(),
    );
    assert!(d8.detected && d16.detected && d16.strength_valid);
    assert_eq!(d16.argmax, d8.argmax);
    for (a, b, what) in [
        (d16.centroid.0, d8.centroid.0, "u"),
        (d16.centroid.1, d8.centroid.1, "v"),
        (d16.peak, d8.peak, "peak"),
        (d16.background, d8.background, "background"),
        (d16.flux, d8.flux, "flux"),
        (d16.strength, d8.strength, "strength"),
        (d16.strength_sigma, d8.strength_sigma, "strength σ"),
    ] {
        assert!(
            (a - b).abs() <= 1e-9 * b.abs().max(1.0),
            "{what}: {a} vs {b}"
        );
    }
}

#[test]
fn a_16_bit_frame_saturates_at_full_scale_and_resolves_below_one_gray_level() {
    // A spot whose 8-bit image would be a flat plateau of 255s is resolved in 16 bits: the
    // plateau is 65535 only where it really saturates.
    let mut wide = vec![2570u16; W * H]; // background 10 gray levels
    wide[200 * W + 300] = u16::MAX;
    for (dx, dy) in [(-1, 0), (1, 0), (0, -1), (0, 1)] {
        wide[(200 + dy) as usize * W + (300 + dx) as usize] = 40_000;
    }
    let d = detect(
        &Frame::new(&wide, W, H, W).expect("valid"),
        &DetectorConfig::default(),
    );
    assert_eq!(d.saturated_pixels, 1);
    assert!(!d.strength_valid);
    assert_eq!(d.peak, 255.0);
    wide[200 * W + 300] = 65_000;
    let d = detect(
        &Frame::new(&wide, W, H, W).expect("valid"),
        &DetectorConfig::default(),
    );
    assert_eq!(d.saturated_pixels, 0);
    assert!(d.strength_valid);
    assert!((d.peak - 65_000.0 / 257.0).abs() < 1e-9);
}

#[test]
fn ties_resolve_to_the_first_pixel_across_blocks_and_strides() {
    // The maximum appears in two 4 KiB blocks and twice in a row: the first one wins.
    let (w, h) = (640usize, 480usize);
    let mut data = vec![7u8; w * h];
    for i in [200 * w + 17, 200 * w + 300, 20 * w + 600, 400 * w + 5] {
        data[i] = 99;
    }
    let f = Frame::new(&data, w, h, w).expect("valid");
    assert_eq!(f.argmax(), (600, 20, 99));
    // The same image with 64 bytes of row padding, padding brighter than any pixel.
    let stride = w + 64;
    let mut padded = vec![255u8; stride * h];
    for y in 0..h {
        padded[y * stride..y * stride + w].copy_from_slice(&data[y * w..(y + 1) * w]);
    }
    let f = Frame::new(&padded, w, h, stride).expect("valid");
    assert_eq!(f.argmax(), (600, 20, 99));
}
