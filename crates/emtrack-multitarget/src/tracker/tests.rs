use super::*;
use emtrack_core::filter::NoiseModel;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal, Uniform};

const DT_NS: u64 = 20_000_000;

fn noise() -> NoiseModel {
    NoiseModel {
        bearing_sigma: 0.002,
        sqrt_strength_sigma: 0.005,
        accel_sigma: 0.1,
        power_sigma: 1e-4,
    }
}

fn config() -> MultiTargetConfig {
    let mut c = MultiTargetConfig::default();
    c.track.noise = noise();
    c
}

/// A light: position at time t (s) and `c = sqrt(power)`.
struct Light {
    at: fn(f64) -> Vec3,
    c: f64,
}

/// The sensor weaves across the scene so that bearings alone range it too.
fn sensor(t: f64) -> Vec3 {
    Vec3::new(2.0 * (0.7 * t).sin(), 0.3 * t, 1.0 + 0.5 * (0.5 * t).sin())
}

fn emitter(t: f64) -> Vec3 {
    Vec3::new(-2.0 + 0.6 * t, 12.0, 0.5)
}

fn lamp(_: f64) -> Vec3 {
    Vec3::new(3.0, 14.0, 2.0)
}

struct Scene {
    rng: ChaCha8Rng,
    lights: Vec<Light>,
    glints_per_frame: f64,
}

impl Scene {
    fn new(seed: u64, lights: Vec<Light>, glints_per_frame: f64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            lights,
            glints_per_frame,
        }
    }

    fn normal(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }

    fn measure(&mut self, k: u64, position: Vec3, c: f64) -> Candidate {
        let t = k as f64 * DT_NS as f64 * 1e-9;
        let s = sensor(t);
        let n = noise();
        let d = position - s;
        let noise_vec = Vec3::new(self.normal(), self.normal(), self.normal());
        let sqrt_n = c / d.norm() + self.normal() * n.sqrt_strength_sigma;
        Candidate {
            measurement: Measurement {
                stamp_ns: k * DT_NS,
                sensor_position: s,
                bearing: (d.normalize() + noise_vec * n.bearing_sigma).normalize(),
                strength: (sqrt_n > 0.0).then_some(sqrt_n * sqrt_n),
                sqrt_strength_sigma: None,
            },
            extended: false,
        }
    }

    /// Frame `k`'s candidates: every light, and glints at random bearings ahead.
    fn candidates(&mut self, k: u64) -> Vec<Candidate> {
        let t = k as f64 * DT_NS as f64 * 1e-9;
        let lights: Vec<(Vec3, f64)> = self.lights.iter().map(|l| ((l.at)(t), l.c)).collect();
        let mut out: Vec<Candidate> = lights
            .into_iter()
            .map(|(p, c)| self.measure(k, p, c))
            .collect();
        // A Poisson count by inversion (the rate is small).
        let u: f64 = Uniform::new(0.0, 1.0).expect("range").sample(&mut self.rng);
        let (mut count, mut p, mut cdf) = (0, (-self.glints_per_frame).exp(), 0.0);
        cdf += p;
        while u > cdf && count < 20 {
            count += 1;
            p *= self.glints_per_frame / count as f64;
            cdf += p;
        }
        for _ in 0..count {
            let spread = Uniform::new(-0.4, 0.4).expect("range");
            let ahead = Vec3::new(
                spread.sample(&mut self.rng),
                1.0,
                spread.sample(&mut self.rng),
            ) * 10.0;
            let c = Uniform::new(0.2, 3.0).expect("range").sample(&mut self.rng);
            out.push(self.measure(k, sensor(t) + ahead, c));
        }
        out
    }
}

fn frame(k: u64, candidates: &[Candidate]) -> Frame<'_> {
    Frame {
        stamp_ns: k * DT_NS,
        sensor_position: sensor(k as f64 * DT_NS as f64 * 1e-9),
        candidates,
        blinded: false,
    }
}

/// Runs `frames` frames; returns the tracker and the confirmed tracks' ids seen.
fn run(scene: &mut Scene, frames: u64) -> (MultiTargetTracker, BTreeSet<TrackId>) {
    let mut tracker = MultiTargetTracker::new(config()).expect("valid");
    let mut confirmed = BTreeSet::new();
    for k in 1..=frames {
        let candidates = scene.candidates(k);
        let out = tracker.step(&frame(k, &candidates)).expect("valid frame");
        assert_eq!(out.fates.len(), candidates.len());
        confirmed.extend(
            out.tracks
                .iter()
                .filter(|t| t.stage == Stage::Confirmed)
                .map(|t| t.id),
        );
    }
    (tracker, confirmed)
}

use std::collections::BTreeSet;

/// The confirmed track nearest `truth`, and its distance.
fn nearest(tracks: &[TrackReport], truth: Vec3) -> Option<(TrackId, f64)> {
    tracks
        .iter()
        .filter(|t| t.stage == Stage::Confirmed)
        .map(|t| (t.id, (t.position() - truth).norm()))
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

#[test]
fn two_lights_in_clutter_are_two_confirmed_tracks_and_the_glints_none() {
    let mut scene = Scene::new(
        1,
        vec![
            Light {
                at: emitter,
                c: 1.0,
            },
            Light { at: lamp, c: 3.0 },
        ],
        2.0,
    );
    let mut tracker = MultiTargetTracker::new(config()).expect("valid");
    let (mut emitter_ids, mut lamp_ids) = (BTreeSet::new(), BTreeSet::new());
    let mut last = Vec::new();
    let mut associated = 0;
    for k in 1..=500 {
        let candidates = scene.candidates(k);
        let out = tracker.step(&frame(k, &candidates)).expect("valid frame");
        let t = k as f64 * 0.02;
        if k > 100 {
            let (e, de) = nearest(out.tracks, emitter(t)).expect("a track on the emitter");
            let (l, dl) = nearest(out.tracks, lamp(t)).expect("a track on the lamp");
            assert!(de < 0.5 && dl < 0.8, "frame {k}: errors {de} {dl}");
            emitter_ids.insert(e);
            lamp_ids.insert(l);
            // The light's own candidate (listed first) updated its track, but for the
            // gates' 0.1 % refusals per test (bearing, full, strength).
            associated += u32::from(out.fates[0] == Fate::Associated(e));
        }
        last = out.tracks.to_vec();
    }
    assert!(associated >= 396, "{associated} of 400");
    assert_eq!(
        emitter_ids.len(),
        1,
        "one id for the emitter: {emitter_ids:?}"
    );
    assert_eq!(lamp_ids.len(), 1, "one id for the lamp: {lamp_ids:?}");
    assert_ne!(emitter_ids, lamp_ids);
    // The moving emitter is classed moving, the lamp static.
    let by_id = |ids: &BTreeSet<TrackId>| {
        *last
            .iter()
            .find(|t| ids.contains(&t.id))
            .expect("still tracked")
    };
    assert_eq!(by_id(&emitter_ids).motion, Motion::Moving);
    assert_eq!(by_id(&lamp_ids).motion, Motion::Static);
    let c = tracker.counters();
    // Every candidate ended in exactly one way, and every track started ended or lives.
    assert_eq!(c.candidates, c.fated());
    assert_eq!(c.tracks_alive(), last.len() as u64);
    // About a thousand glints started tentative tracks; none was confirmed.
    assert!(c.initiated > 500, "{c:?}");
    assert_eq!(c.tracks_confirmed, 2, "{c:?}");
    assert!(c.ended_not_confirmed + c.ended_coasted >= c.initiated - 2 - 32);
}

#[test]
fn a_light_that_is_gone_ends_and_a_new_one_never_reuses_its_id() {
    let mut scene = Scene::new(2, vec![Light { at: lamp, c: 3.0 }], 0.0);
    let mut tracker = MultiTargetTracker::new(config()).expect("valid");
    let mut first = None;
    for k in 1..=100 {
        let candidates = scene.candidates(k);
        let out = tracker.step(&frame(k, &candidates)).expect("valid");
        first = out.tracks.first().map(|t| t.id);
    }
    let first = first.expect("tracked");
    // 1.2 s without it: a confirmed track coasts 1 s, then ends `coasted`.
    let mut ended = Vec::new();
    for k in 101..=160 {
        let out = tracker.step(&frame(k, &[])).expect("valid");
        ended.extend_from_slice(out.ended);
    }
    assert_eq!(ended, vec![(first, EndCause::Coasted)]);
    for k in 161..=200 {
        let candidates = scene.candidates(k);
        let out = tracker.step(&frame(k, &candidates)).expect("valid");
        if let Some(t) = out.tracks.first() {
            assert!(t.id > first, "{} after {first}", t.id);
        }
    }
    assert_eq!(tracker.counters().ended_coasted, 1);
}

#[test]
fn a_brighter_lamp_on_the_emitters_line_of_sight_does_not_update_its_track() {
    let mut scene = Scene::new(
        3,
        vec![Light {
            at: emitter,
            c: 1.0,
        }],
        0.0,
    );
    let mut tracker = MultiTargetTracker::new(config()).expect("valid");
    for k in 1..=200 {
        let candidates = scene.candidates(k);
        tracker.step(&frame(k, &candidates)).expect("valid");
    }
    for k in 201..=260 {
        let mut candidates = scene.candidates(k);
        // The lamp: the emitter's bearing, four times its strength, listed first.
        let mut lamp = candidates[0];
        lamp.measurement.strength = lamp.measurement.strength.map(|s| 4.0 * s);
        candidates.insert(0, lamp);
        let out = tracker.step(&frame(k, &candidates)).expect("valid");
        let id = out.tracks[0].id;
        assert!(
            !matches!(out.fates[0], Fate::Associated(i) if i == id),
            "frame {k}: the lamp updated the emitter's track"
        );
        assert_eq!(out.fates[1], Fate::Associated(id), "frame {k}");
        let t = k as f64 * 0.02;
        assert!((out.tracks[0].position() - emitter(t)).norm() < 0.3);
    }
}

#[test]
fn extended_blinded_and_invalid_candidates_never_start_tracks() {
    let mut scene = Scene::new(4, vec![Light { at: lamp, c: 3.0 }], 0.0);
    let mut tracker = MultiTargetTracker::new(config()).expect("valid");
    for k in 1..=50 {
        let mut candidates = scene.candidates(k);
        candidates[0].extended = true;
        let mut nan = candidates[0];
        nan.extended = false;
        nan.measurement.bearing.x = f64::NAN;
        let mut other_frame = candidates[0];
        other_frame.extended = false;
        other_frame.measurement.stamp_ns += 1;
        candidates.extend([nan, other_frame]);
        let out = tracker.step(&frame(k, &candidates)).expect("valid");
        assert_eq!(out.fates, &[Fate::Extended, Fate::Invalid, Fate::Invalid]);
        assert!(out.tracks.is_empty());
    }
    // A tracked light, then blinded frames: nothing starts, the track coasts.
    for k in 51..=150 {
        let candidates = scene.candidates(k);
        tracker.step(&frame(k, &candidates)).expect("valid");
    }
    for k in 151..=160 {
        let candidates = scene.candidates(k);
        let out = tracker
            .step(&Frame {
                blinded: true,
                ..frame(k, &candidates)
            })
            .expect("valid");
        assert_eq!(out.fates, &[Fate::Blinded]);
        assert_eq!(out.tracks.len(), 1);
        assert_eq!(out.tracks[0].status, TrackStatus::Coasting);
    }
    let c = tracker.counters();
    assert_eq!((c.extended, c.invalid_candidates), (50, 100));
    assert_eq!((c.blinded_frames, c.blinded_candidates), (10, 10));
    assert_eq!(c.tracks_started, 1);
}

#[test]
fn a_frame_back_in_time_is_refused_and_changes_nothing() {
    let mut scene = Scene::new(5, vec![Light { at: lamp, c: 3.0 }], 0.0);
    let (mut tracker, _) = run(&mut scene, 60);
    let before = tracker
        .step(&frame(61, &scene.candidates(61)))
        .expect("ok")
        .tracks[0];
    let old = scene.candidates(30);
    assert!(matches!(
        tracker.step(&frame(30, &old)),
        Err(Error::StampBackwards { .. })
    ));
    let mut nan = frame(62, &[]);
    nan.sensor_position.y = f64::NAN;
    assert!(matches!(tracker.step(&nan), Err(Error::SensorNotFinite)));
    assert_eq!(tracker.counters().invalid_frames, 2);
    let after = tracker
        .step(&frame(62, &scene.candidates(62)))
        .expect("ok")
        .tracks[0];
    assert_eq!(after.id, before.id);
    assert_eq!(after.hits, before.hits + 1);
}

#[test]
fn a_short_glint_stays_tentative_and_ends() {
    // A light seen for 3 frames (M = 8 of N = 10): tentative, then `not_confirmed`.
    let mut scene = Scene::new(6, vec![Light { at: lamp, c: 3.0 }], 0.0);
    let mut tracker = MultiTargetTracker::new(config()).expect("valid");
    let mut ended = Vec::new();
    for k in 1..=20 {
        let candidates = if k <= 3 {
            scene.candidates(k)
        } else {
            Vec::new()
        };
        let out = tracker.step(&frame(k, &candidates)).expect("valid");
        assert!(out.tracks.iter().all(|t| t.stage == Stage::Tentative));
        ended.extend_from_slice(out.ended);
    }
    assert_eq!(ended, vec![(TrackId(1), EndCause::NotConfirmed)]);
    assert_eq!(tracker.counters().tracks_confirmed, 0);
}

#[test]
fn a_bad_configuration_names_its_value() {
    for (change, name) in [
        (
            (|c: &mut MultiTargetConfig| c.confirm_hits = 11) as fn(&mut MultiTargetConfig),
            "confirm_hits",
        ),
        (|c| c.confirm_window = 0, "confirm_window"),
        (|c| c.max_tracks = 65, "max_tracks"),
        (
            |c| c.tentative_max_coast_s = f64::NAN,
            "tentative_max_coast_s",
        ),
        (
            |c| c.track.gate_probability = None,
            "track.gate_probability",
        ),
        (
            |c| c.track.observability_window_ns = 1,
            "track.observability_window_ns",
        ),
    ] {
        let mut c = config();
        change(&mut c);
        let e = MultiTargetTracker::new(c).expect_err(name);
        assert!(e.to_string().contains(name), "{e}");
    }
}
