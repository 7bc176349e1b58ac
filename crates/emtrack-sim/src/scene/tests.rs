use super::*;

fn frames(scene: &SceneConfig, seed: u64, run: usize) -> Vec<SceneFrame> {
    let mut r = SceneRun::new(scene, seed, run).expect("valid");
    std::iter::from_fn(|| r.next_frame()).collect()
}

#[test]
fn the_named_scenes_are_valid_and_an_unknown_name_lists_them() {
    for name in SceneConfig::NAMES {
        let s = SceneConfig::named(name).expect(name);
        assert_eq!(s.frames(), 1000);
        assert_eq!(s.pursued(), (name != "crossing").then_some(0));
    }
    let e = SceneConfig::named("fog").expect_err("unknown").to_string();
    assert!(e.contains("clean, clutter, crossing, sun"), "{e}");
    let mut s = SceneConfig::named("clutter").expect("valid");
    s.detection_probability = 1.5;
    assert!(s.validated().is_err());
}

#[test]
fn a_run_is_its_seed_and_stream() {
    let s = SceneConfig::named("clutter").expect("valid");
    let (a, b, c) = (frames(&s, 7, 3), frames(&s, 7, 3), frames(&s, 7, 4));
    let bearings = |f: &[SceneFrame]| -> Vec<f64> {
        f.iter()
            .flat_map(|f| {
                f.candidates
                    .iter()
                    .map(|c| c.candidate.measurement.bearing.x)
            })
            .collect()
    };
    assert_eq!(bearings(&a), bearings(&b));
    assert_ne!(bearings(&a), bearings(&c));
}

#[test]
fn clutter_has_its_detection_rate_its_glints_and_a_lamp_brighter_than_the_emitter() {
    let s = SceneConfig::named("clutter").expect("valid");
    let (mut emitter, mut lamp_brighter, mut both, mut glints, mut n) = (0, 0, 0, 0, 0);
    for run in 0..20 {
        let f = frames(&s, 1, run);
        // The emitter drives out of the field of view in the last half second; the lamp stays.
        assert!(f[..970].iter().all(|f| f.truth.iter().all(Option::is_some)));
        assert!(
            f[980..]
                .iter()
                .all(|f| f.truth[0].is_none() && f.truth[1].is_some())
        );
        for f in f.into_iter().filter(|f| f.truth[0].is_some()) {
            n += 1;
            let peak = |i| {
                f.candidates
                    .iter()
                    .find(|c| c.source == Source::Light(i))
                    .map(|c| c.peak)
            };
            if let Some(e) = peak(0) {
                emitter += 1;
                if let Some(l) = peak(1) {
                    both += 1;
                    lamp_brighter += u32::from(l > e);
                }
            }
            glints += f
                .candidates
                .iter()
                .filter(|c| c.source == Source::Glint)
                .count();
        }
    }
    // Detected in 0.9 of the frames, less ~1.5 % occluded (0.05 spells/s × 0.3 s).
    let rate = emitter as f64 / n as f64;
    assert!((0.87..0.90).contains(&rate), "{rate}");
    // Brighter in every frame both are seen (by its peak, what today's front end ranks by).
    assert_eq!(lamp_brighter, both);
    // 2 new glints a frame living 1–3 frames: 4 in view on average.
    let per_frame = glints as f64 / n as f64;
    assert!((3.8..4.2).contains(&per_frame), "{per_frame}");
}

#[test]
fn the_crossing_emitters_images_cross_and_merge() {
    let s = SceneConfig::named("crossing").expect("valid");
    let f = frames(&s, 1, 0);
    let closest = f
        .iter()
        .filter_map(|f| {
            let (a, b) = (f.truth[0]?, f.truth[1]?);
            Some(
                (a - f.sensor)
                    .normalize()
                    .angle(&(b - f.sensor).normalize()),
            )
        })
        .fold(f64::MAX, f64::min);
    assert!(closest < s.merge_rad, "closest {closest} rad");
    let alone = |f: &SceneFrame| {
        f.candidates
            .iter()
            .filter(|c| matches!(c.source, Source::Light(_)))
            .count()
    };
    assert!(f.iter().any(|f| alone(f) == 1) && f.iter().any(|f| alone(f) == 2));
}

#[test]
fn the_sun_is_one_extended_saturated_spot_and_hides_what_is_in_its_glare() {
    let mut s = SceneConfig::named("sun").expect("valid");
    let f = frames(&s, 1, 0);
    for f in &f {
        let suns: Vec<_> = f
            .candidates
            .iter()
            .filter(|c| c.source == Source::Sun)
            .collect();
        assert_eq!(suns.len(), 1);
        assert!(suns[0].candidate.extended && suns[0].candidate.measurement.strength.is_none());
        assert!(
            suns[0].peak
                > f.candidates
                    .iter()
                    .filter(|c| c.source != Source::Sun)
                    .map(|c| c.peak)
                    .fold(0.0, f64::max)
        );
    }
    // A light inside the glare is never detected.
    s.lights[0].path = LightPath::Static {
        position: [0.0, 60.0, 13.5],
    };
    s.detection_probability = 1.0;
    let hidden = frames(&s, 1, 0);
    assert!(
        hidden
            .iter()
            .all(|f| f.candidates.iter().all(|c| c.source != Source::Light(0)))
    );
}
