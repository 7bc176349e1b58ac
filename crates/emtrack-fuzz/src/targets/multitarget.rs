//! The multi-target tracker and its selector on a corrupted clutter scene.

use std::cell::Cell;
use std::collections::BTreeSet;

use emtrack_core::geometry::Vec3;
use emtrack_multitarget::select::{SelectConfig, Selector};
use emtrack_multitarget::{Candidate, Frame, MultiTargetConfig, MultiTargetTracker};
use emtrack_sim::scene::{SceneConfig, SceneRun};
use proptest::prelude::*;
use proptest::test_runner::TestRunner;

use crate::describe;
use crate::mutate::{edge_f64, edge_u64};

/// One corruption of the clean frames.
#[derive(Debug, Clone)]
enum Corruption {
    /// Component `axis` of candidate `which`'s bearing of frame `frame` becomes `value`.
    Bearing {
        frame: usize,
        which: usize,
        axis: usize,
        value: f64,
    },
    /// Its strength (and σ) become these.
    Strength {
        frame: usize,
        which: usize,
        strength: Option<f64>,
        sigma: Option<f64>,
    },
    /// The frame's sensor position component becomes `value` (the candidates keep theirs).
    Sensor {
        frame: usize,
        axis: usize,
        value: f64,
    },
    /// The frame's stamp becomes `stamp`.
    Stamp { frame: usize, stamp: u64 },
    /// Candidate `which` is listed twice.
    Duplicate { frame: usize, which: usize },
    /// Candidate `which` is marked extended.
    Extended { frame: usize, which: usize },
    /// The frame is blinded.
    Blinded { frame: usize },
}

const FRAMES: usize = 60;

fn corruption() -> impl Strategy<Value = Corruption> {
    let frame = 0..FRAMES;
    let which = 0..8usize;
    prop_oneof![
        (frame.clone(), which.clone(), 0..3usize, edge_f64()).prop_map(
            |(frame, which, axis, value)| Corruption::Bearing {
                frame,
                which,
                axis,
                value
            }
        ),
        (
            frame.clone(),
            which.clone(),
            proptest::option::of(edge_f64()),
            proptest::option::of(edge_f64())
        )
            .prop_map(|(frame, which, strength, sigma)| Corruption::Strength {
                frame,
                which,
                strength,
                sigma
            }),
        (frame.clone(), 0..3usize, edge_f64())
            .prop_map(|(frame, axis, value)| Corruption::Sensor { frame, axis, value }),
        (frame.clone(), edge_u64()).prop_map(|(frame, stamp)| Corruption::Stamp { frame, stamp }),
        (frame.clone(), which.clone())
            .prop_map(|(frame, which)| Corruption::Duplicate { frame, which }),
        (frame.clone(), which).prop_map(|(frame, which)| Corruption::Extended { frame, which }),
        frame.prop_map(|frame| Corruption::Blinded { frame }),
    ]
}

struct CleanFrame {
    stamp_ns: u64,
    sensor: Vec3,
    candidates: Vec<Candidate>,
    blinded: bool,
}

fn clean_frames() -> Vec<CleanFrame> {
    let scene = SceneConfig::named("clutter").expect("a built-in scene");
    let mut run = SceneRun::new(&scene, 3, 0).expect("valid");
    std::iter::from_fn(|| run.next_frame())
        .take(FRAMES)
        .map(|f| {
            let mut candidates = Vec::new();
            f.tracker_candidates(&mut candidates);
            CleanFrame {
                stamp_ns: f.stamp_ns,
                sensor: f.sensor,
                candidates,
                blinded: false,
            }
        })
        .collect()
}

fn corrupt(frames: &mut [CleanFrame], c: &Corruption) {
    let pick = |f: &mut CleanFrame, which: usize| {
        let n = f.candidates.len();
        (n > 0).then(|| which % n)
    };
    match *c {
        Corruption::Bearing {
            frame,
            which,
            axis,
            value,
        } => {
            let f = &mut frames[frame];
            if let Some(i) = pick(f, which) {
                f.candidates[i].measurement.bearing[axis] = value;
            }
        }
        Corruption::Strength {
            frame,
            which,
            strength,
            sigma,
        } => {
            let f = &mut frames[frame];
            if let Some(i) = pick(f, which) {
                let m = &mut f.candidates[i].measurement;
                m.strength = strength;
                m.sqrt_strength_sigma = sigma;
            }
        }
        Corruption::Sensor { frame, axis, value } => frames[frame].sensor[axis] = value,
        Corruption::Stamp { frame, stamp } => frames[frame].stamp_ns = stamp,
        Corruption::Duplicate { frame, which } => {
            let f = &mut frames[frame];
            if let Some(i) = pick(f, which) {
                let c = f.candidates[i];
                f.candidates.push(c);
            }
        }
        Corruption::Extended { frame, which } => {
            let f = &mut frames[frame];
            if let Some(i) = pick(f, which) {
                f.candidates[i].extended = true;
            }
        }
        Corruption::Blinded { frame } => frames[frame].blinded = true,
    }
}

/// Inputs: the first 60 frames of a `clutter` run with up to 10 corruptions (NaN, ±∞ and
/// extreme values in bearings, strengths, strength σ's and sensor positions; stamps anywhere;
/// duplicated, extended candidates; blinded frames). Checks: never a panic; a refused frame is
/// counted and changes no track; every track's state finite with a non-negative covariance
/// diagonal; one fate per candidate and the fate counters add up; ids never reused (a new track's
/// id above every earlier one, and no ended id alive again); the chosen track is a live one.
pub fn run(runner: &mut TestRunner, cases: &Cell<u64>) -> Result<(), String> {
    let clean = clean_frames();
    let input = proptest::collection::vec(corruption(), 0..10);
    describe(runner.run(&input, |corruptions| {
        cases.set(cases.get() + 1);
        let mut frames: Vec<CleanFrame> = clean
            .iter()
            .map(|f| CleanFrame {
                candidates: f.candidates.clone(),
                ..*f
            })
            .collect();
        for c in &corruptions {
            corrupt(&mut frames, c);
        }
        let mut mtt = MultiTargetTracker::new(MultiTargetConfig::default()).expect("default");
        let mut selector = Selector::new(SelectConfig::default()).expect("default");
        let (mut seen, mut ended) = (BTreeSet::new(), BTreeSet::new());
        let mut refused = 0u64;
        for f in &frames {
            let before = mtt.counters().tracks_started;
            let out = mtt.step(&Frame {
                stamp_ns: f.stamp_ns,
                sensor_position: f.sensor,
                candidates: &f.candidates,
                blinded: f.blinded,
            });
            let Ok(out) = out else {
                refused += 1;
                prop_assert_eq!(mtt.counters().tracks_started, before);
                continue;
            };
            prop_assert_eq!(out.fates.len(), f.candidates.len());
            ended.extend(out.ended.iter().map(|e| e.0));
            for t in out.tracks {
                prop_assert!(t.state.iter().all(|v| v.is_finite()), "{:?}", t);
                prop_assert!(
                    t.covariance.iter().all(|v| v.is_finite())
                        && t.covariance.diagonal().iter().all(|v| *v >= 0.0),
                    "{:?}",
                    t
                );
                prop_assert!(
                    !ended.contains(&t.id),
                    "{} lives again after it ended",
                    t.id
                );
                if seen.insert(t.id) {
                    prop_assert!(seen.iter().all(|id| *id <= t.id), "{} reused", t.id);
                }
            }
            selector.update(f.stamp_ns, &f.sensor, out.tracks);
            if let Some(id) = selector.chosen() {
                prop_assert!(out.tracks.iter().any(|t| t.id == id), "{} chosen", id);
            }
        }
        let c = mtt.counters();
        prop_assert_eq!(c.candidates, c.fated(), "{:?}", c);
        prop_assert_eq!(c.invalid_frames, refused);
        prop_assert_eq!(c.frames, FRAMES as u64);
        Ok(())
    }))
}
