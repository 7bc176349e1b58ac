use proptest::prelude::*;

use super::*;
use crate::detect;
// The single-spot tests' noise source (the crate has no RNG dependency).
use crate::tests::Lcg;

const W: usize = 640;
const H: usize = 480;

/// Background 10 ± `noise` with Gaussian spots `(u, v, amplitude)` of σ 1.2 px, clipped at 255.
fn scene(spots: &[(f64, f64, f64)], noise: f64, seed: u64) -> Vec<u8> {
    let mut rng = Lcg(seed);
    let mut img = vec![0u8; W * H];
    for y in 0..H {
        for x in 0..W {
            let light: f64 = spots
                .iter()
                .map(|(u, v, a)| {
                    let (dx, dy) = (x as f64 - u, y as f64 - v);
                    a * (-(dx * dx + dy * dy) / (2.0 * 1.2 * 1.2)).exp()
                })
                .sum();
            img[y * W + x] = (10.0 + light + noise * rng.normal())
                .round()
                .clamp(0.0, 255.0) as u8;
        }
    }
    img
}

fn find(img: &[u8], config: CandidateConfig, mask: Option<&Mask>) -> Candidates {
    let frame = Frame::new(img, W, H, W).expect("valid frame");
    let mut out = Candidates::default();
    CandidateDetector::new(config)
        .expect("valid config")
        .find(&frame, &DetectorConfig::default(), mask, &mut out)
        .expect("found");
    out
}

fn near(a: (f64, f64), b: (f64, f64), tol: f64) -> bool {
    (a.0 - b.0).abs() < tol && (a.1 - b.1).abs() < tol
}

#[test]
fn an_isolated_spot_gets_exactly_what_detect_reports() {
    let img = scene(&[(301.3, 200.6, 150.0)], 1.5, 1);
    let found = find(&img, CandidateConfig::default(), None);
    assert_eq!(found.list.len(), 1, "{found:?}");
    let frame = Frame::new(&img, W, H, W).expect("valid");
    assert_eq!(
        found.list[0].detection,
        detect(&frame, &DetectorConfig::default())
    );
    assert!(!found.list[0].shape.extended);
    assert!(found.list[0].detection.strength_valid);
}

#[test]
fn every_spot_is_found_brightest_first_each_at_its_centroid() {
    let spots = [
        (100.4, 80.2, 60.0),
        (500.7, 90.1, 200.0),
        (320.0, 240.5, 120.0),
        (50.3, 400.8, 90.0),
        (600.2, 420.6, 40.0),
        (250.9, 350.3, 160.0),
    ];
    let found = find(&scene(&spots, 1.5, 2), CandidateConfig::default(), None);
    assert_eq!(
        found.list.len(),
        spots.len(),
        "no more, no fewer: {found:?}"
    );
    assert_eq!(found.beyond_capacity, 0);
    let mut by_brightness = spots.to_vec();
    by_brightness.sort_by(|a, b| b.2.total_cmp(&a.2));
    for (c, (u, v, a)) in found.list.iter().zip(&by_brightness) {
        // Each measured as `detect` measures it alone in the frame: the same noise (drawn per
        // pixel, whatever the spots), the other spots far outside its window.
        let alone = scene(&[(*u, *v, *a)], 1.5, 2);
        let frame = Frame::new(&alone, W, H, W).expect("valid");
        assert_eq!(
            c.detection,
            detect(&frame, &DetectorConfig::default()),
            "spot {a}"
        );
        assert!(
            near(c.detection.centroid, (*u, *v), 0.15),
            "spot {a} at ({u}, {v}): {:?}",
            c.detection.centroid
        );
        // The component's own centroid (its pixels above the threshold) agrees too.
        assert!(near(c.shape.centroid, (*u, *v), 0.15), "{:?}", c.shape);
        assert!(!c.shape.extended, "{:?}", c.shape);
        // About σ² = 1.44 px² of the profile's core (the pixels above the cut).
        assert!((0.2..1.6).contains(&c.shape.moments.0), "{:?}", c.shape);
        assert!(c.shape.moments.2.abs() < 0.2, "{:?}", c.shape);
    }
    assert!(
        (found.background - 10.0).abs() <= 0.5,
        "{}",
        found.background
    );
}

#[test]
fn a_lamp_brighter_than_the_emitter_hides_it_from_detect_but_not_from_candidates() {
    let (emitter, lamp) = ((200.2, 150.7, 70.0), (420.0, 300.0, 230.0));
    let img = scene(&[emitter, lamp], 1.5, 3);
    let frame = Frame::new(&img, W, H, W).expect("valid");
    let d = detect(&frame, &DetectorConfig::default());
    assert!(
        near(d.centroid, (lamp.0, lamp.1), 0.1),
        "detect sees the lamp"
    );
    let found = find(&img, CandidateConfig::default(), None);
    assert_eq!(found.list.len(), 2);
    assert!(near(
        found.list[1].detection.centroid,
        (emitter.0, emitter.1),
        0.1
    ));
}

#[test]
fn a_saturated_glare_is_extended_and_the_point_beside_it_is_measured() {
    let mut img = scene(&[(330.4, 200.3, 100.0)], 1.5, 4);
    // A disc of radius 12 px at the saturation level, 30 px to the left of the point.
    for y in 0..H {
        for x in 0..W {
            let (dx, dy) = (x as f64 - 300.0, y as f64 - 200.0);
            if dx * dx + dy * dy <= 144.0 {
                img[y * W + x] = 255;
            }
        }
    }
    let frame = Frame::new(&img, W, H, W).expect("valid");
    let d = detect(&frame, &DetectorConfig::default());
    assert_eq!(d.peak, 255.0, "detect measures the glare: {d:?}");
    let found = find(&img, CandidateConfig::default(), None);
    assert_eq!(found.list.len(), 2, "{found:?}");
    let (glare, point) = (&found.list[0], &found.list[1]);
    assert!(
        glare.shape.extended && glare.shape.area >= 400,
        "{:?}",
        glare.shape
    );
    assert!(glare.shape.saturated >= 400, "{:?}", glare.shape);
    // A uniform disc of radius r has second moments r²/4 = 36 px².
    assert!(
        (glare.shape.moments.0 - 36.0).abs() < 3.0,
        "{:?}",
        glare.shape
    );
    assert!(
        !glare.detection.strength_valid,
        "a saturated candidate has no strength"
    );
    assert!(!point.shape.extended, "{:?}", point.shape);
    assert!(point.detection.strength_valid, "{:?}", point.detection);
    assert!(
        near(point.detection.centroid, (330.4, 200.3), 0.1),
        "{:?}",
        point.detection
    );
}

#[test]
fn candidates_beyond_capacity_are_the_faintest_and_are_counted() {
    // 40 spots on a grid, each brighter than the last.
    let spots: Vec<(f64, f64, f64)> = (0..40)
        .map(|i| {
            let (col, row) = (i % 8, i / 8);
            (
                40.0 + 75.0 * col as f64,
                40.0 + 90.0 * row as f64,
                40.0 + 5.0 * i as f64,
            )
        })
        .collect();
    let config = CandidateConfig {
        max_candidates: 32,
        ..CandidateConfig::default()
    };
    let found = find(&scene(&spots, 1.0, 5), config, None);
    assert_eq!(found.list.len(), 32);
    assert_eq!(found.beyond_capacity, 8);
    // The 32 kept are the 32 brightest: the faintest kept is spot 8.
    let faintest = found.list.last().expect("32");
    assert!(near(
        faintest.detection.centroid,
        (spots[8].0, spots[8].1),
        0.1
    ));
}

#[test]
fn a_masked_spot_is_left_out_and_its_pixels_counted() {
    let spots = [(100.0, 100.0, 150.0), (400.0, 300.0, 150.0)];
    let img = scene(&spots, 1.0, 6);
    let open = find(&img, CandidateConfig::default(), None);
    assert_eq!(open.list.len(), 2);
    let area = open
        .list
        .iter()
        .find(|c| near(c.detection.centroid, (100.0, 100.0), 0.1))
        .expect("the first spot")
        .shape
        .area;
    let mask = Mask::rectangles(W, H, &[(80, 80, 120, 120)]);
    let masked = find(&img, CandidateConfig::default(), Some(&mask));
    assert_eq!(masked.list.len(), 1);
    assert!(near(masked.list[0].detection.centroid, (400.0, 300.0), 0.1));
    assert_eq!(masked.masked_pixels, area);
}

#[test]
fn runs_that_touch_join_one_component_and_diagonals_touch() {
    let mut img = vec![10u8; W * H];
    // A U: two bars 2 px wide, rows 10..=30, joined by the bottom row; rows 10..=29 hold two
    // runs each, which only row 30 joins.
    for y in 10..=30 {
        for x in [10, 11, 20, 21] {
            img[y * W + x] = 200;
        }
    }
    for x in 10..=21 {
        img[30 * W + x] = 200;
    }
    // Two pixels touching at a corner only.
    img[50 * W + 50] = 220;
    img[51 * W + 51] = 220;
    let found = find(&img, CandidateConfig::default(), None);
    assert_eq!(found.list.len(), 2, "{found:?}");
    assert_eq!(found.list[0].shape.area, 2);
    let u = &found.list[1].shape;
    assert_eq!(u.area, 2 * 2 * 21 + 8);
    assert_eq!(u.bbox, (10, 10, 21, 30));
}

#[test]
fn a_white_frame_is_blinded_and_reports_nothing() {
    let img = vec![255u8; W * H];
    let found = find(&img, CandidateConfig::default(), None);
    assert!(found.blinded);
    assert!(found.list.is_empty());
}

#[test]
fn sixteen_bit_frames_give_the_same_candidates() {
    let img = scene(&[(200.3, 100.8, 150.0), (500.1, 400.4, 80.0)], 1.5, 7);
    let wide: Vec<u16> = img.iter().map(|v| u16::from(*v) * 257).collect();
    let eight = find(&img, CandidateConfig::default(), None);
    let mut sixteen = Candidates::default();
    CandidateDetector::new(CandidateConfig::default())
        .expect("valid")
        .find(
            &Frame::new(&wide, W, H, W).expect("valid"),
            &DetectorConfig::default(),
            None,
            &mut sixteen,
        )
        .expect("found");
    assert_eq!(eight.list.len(), sixteen.list.len());
    for (a, b) in eight.list.iter().zip(&sixteen.list) {
        assert_eq!(a.shape.area, b.shape.area);
        assert!(near(a.shape.centroid, b.shape.centroid, 1e-9));
        assert!(near(a.detection.centroid, b.detection.centroid, 1e-9));
    }
}

#[test]
fn a_bad_configuration_or_mask_is_refused_with_the_reason() {
    for n in [0, MAX_CANDIDATES + 1] {
        let e = CandidateDetector::new(CandidateConfig {
            max_candidates: n,
            ..CandidateConfig::default()
        })
        .expect_err("refused");
        assert!(e.contains("max_candidates"), "{e}");
    }
    let img = vec![10u8; W * H];
    let frame = Frame::new(&img, W, H, W).expect("valid");
    let mask = Mask::rectangles(W / 2, H / 2, &[]);
    let e = CandidateDetector::new(CandidateConfig::default())
        .expect("valid")
        .find(
            &frame,
            &DetectorConfig::default(),
            Some(&mask),
            &mut Candidates::default(),
        )
        .expect_err("refused");
    assert!(e.contains("mask"), "{e}");
    assert!(Mask::new(4, 4, vec![false; 15]).is_err());
}

/// The components by an independent method: a breadth-first flood fill over the 8 neighbours
/// of every pixel above `threshold`; their areas, sorted.
fn flood_fill_areas(img: &[u8], w: usize, h: usize, threshold: u8) -> Vec<u32> {
    let mut seen = vec![false; w * h];
    let mut areas = Vec::new();
    for start in 0..w * h {
        if seen[start] || img[start] <= threshold {
            continue;
        }
        seen[start] = true;
        let (mut queue, mut area) = (std::collections::VecDeque::from([start]), 0);
        while let Some(i) = queue.pop_front() {
            area += 1;
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            for (dx, dy) in (-1..=1).flat_map(|dx| (-1..=1).map(move |dy| (dx, dy))) {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                    continue;
                }
                let j = ny as usize * w + nx as usize;
                if !seen[j] && img[j] > threshold {
                    seen[j] = true;
                    queue.push_back(j);
                }
            }
        }
        areas.push(area);
    }
    areas.sort_unstable();
    areas
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    /// On random sparse images (a pixel lit with probability `p`), the one-pass labelling finds
    /// the components a flood fill finds, with the same areas.
    #[test]
    fn components_match_a_flood_fill(seed in any::<u64>(), p in 0.02f64..0.3, w in 33usize..90, h in 2usize..40) {
        let mut rng = Lcg(seed);
        let img: Vec<u8> = (0..w * h).map(|_| if rng.uniform() < p { 200 } else { 0 }).collect();
        let frame = Frame::new(&img, w, h, w).expect("valid");
        let mut out = Candidates::default();
        let mut detector = CandidateDetector::new(CandidateConfig { max_candidates: MAX_CANDIDATES, max_point_area: 64, background_step: 1, max_components: 1 << 16, mask: Vec::new() })
            .expect("valid");
        detector
            .find(&frame, &DetectorConfig::default(), None, &mut out)
            .expect("found");
        // Background 0 and σ 0.5: the threshold is 12 gray, every lit pixel is above it.
        let want = flood_fill_areas(&img, w, h, 12);
        // Every component is listed, beyond the capacity, or merged into a listed one.
        prop_assert_eq!(
            out.list.len() + (out.beyond_capacity + out.merged) as usize,
            want.len()
        );
        prop_assert_eq!(detector.component_areas(), want);
    }
}

/// A faint spot whose pixels above the threshold are two, two pixels apart (noise broke it): one
/// candidate, the other piece counted `merged`. Listed twice, both would be measured on the same
/// window pixels and report the same centroid (what a consumer refuses as a duplicate).
#[test]
fn pieces_of_one_spot_inside_a_brighter_ones_window_are_merged_not_listed_twice() {
    let mut img = vec![10u8; W * H];
    img[179 * W + 172] = 26;
    img[179 * W + 174] = 25;
    // A second spot far away stays a candidate of its own.
    img[300 * W + 500] = 40;
    let found = find(&img, CandidateConfig::default(), None);
    assert_eq!(found.list.len(), 2, "{found:?}");
    assert_eq!(found.merged, 1);
    assert_eq!(found.list[0].detection.argmax, (500, 300));
    assert_eq!(found.list[1].detection.argmax, (172, 179));
    // Both pieces' light is in the one candidate's photometry.
    let flux = found.list[1].detection.flux;
    assert!((flux - 31.0).abs() < 1e-9, "flux {flux}");
}
