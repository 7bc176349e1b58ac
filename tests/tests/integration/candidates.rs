//! The detector's candidate lists (`[candidates]`): one per frame beside the measurement, read
//! by a subscriber of the test's own, each list's spots the frame's spots.

use std::collections::BTreeMap;
use std::time::Duration;

use emtrack_bus::event_loop::{EventLoop, Flow, Wake};
use emtrack_bus::{Names, Qos, Receiver, create_node};
use emtrack_msgs::Measurement;
use emtrack_msgs::candidates::{CandidateList, spot_flags};
use emtrack_tests::summary::{counter, reconciled};
use emtrack_tests::{Pipeline, demo_config, pipeline_slot, process};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Key {
    Measurements,
    Candidates,
    Done,
}

/// What one run with `[candidates]` on showed: the summary, and the measurements and lists a
/// subscriber of the test's own received, by frame.
struct Seen {
    summary: serde_json::Value,
    measurements: BTreeMap<u64, Measurement>,
    lists: BTreeMap<u64, CandidateList>,
}

/// Runs the demo for 8 s with `[candidates]` in the detector's table (after `edit` of its
/// process table), subscribed to both of the detector's streams.
fn run_with_candidates(edit: impl FnOnce(&mut toml::Table)) -> Seen {
    let (mut config, iso) = demo_config();
    let detector = process(&mut config, "detector");
    edit(detector);
    let table: toml::Table = toml::from_str("max_candidates = 8").expect("valid");
    detector["config"]
        .as_table_mut()
        .expect("config")
        .insert("candidates".into(), table.into());
    let duration_s = 8.0;
    let mut run = Pipeline::start(&config, &iso, duration_s);
    run.ready();
    let node = create_node(&iso.bus, "candidates-test").expect("node");
    let names = Names::new(&iso.bus.namespace);
    let measurements: Receiver<Measurement> = Receiver::open(
        &node,
        &names.measurement("cam0").expect("name"),
        Qos::STREAM,
    )
    .expect("measurement subscriber");
    let lists: Receiver<CandidateList> =
        Receiver::open(&node, &names.candidates("cam0").expect("name"), Qos::STREAM)
            .expect("candidates subscriber");
    let (mut seen_m, mut seen_c) = (BTreeMap::new(), BTreeMap::new());
    let mut events = EventLoop::new();
    events
        .input(Key::Measurements, measurements.listener())
        .input(Key::Candidates, lists.listener())
        .tick(Key::Done, Duration::from_secs_f64(duration_s - 2.0))
        .expect("tick");
    let mut failed = None;
    events
        .run(|wake| {
            let drained = match wake {
                Wake::Input(Key::Measurements) => {
                    measurements.drain(|m| _ = seen_m.insert(m.frame_seq, *m))
                }
                Wake::Input(Key::Candidates) => lists.drain(|l| _ = seen_c.insert(l.frame_seq, *l)),
                _ => return Flow::Stop,
            };
            match drained {
                Ok(_) => Flow::Continue,
                Err(e) => {
                    failed = Some(e);
                    Flow::Stop
                }
            }
        })
        .expect("event loop");
    assert!(failed.is_none(), "{failed:?}");
    let summary = run.finish_ok(Duration::from_secs(60));
    assert!(
        reconciled(&summary).is_empty(),
        "{:#}",
        summary["accounting"]
    );
    // One list per measurement, by the detector's own counts.
    assert_eq!(
        counter(&summary, "detector", "candidate_lists"),
        counter(&summary, "detector", "measurements")
    );
    assert!(seen_c.len() >= 200, "{} lists received", seen_c.len());
    for (frame, list) in &seen_c {
        assert_eq!(list.check(), Ok(()), "frame {frame}");
    }
    let compared = seen_c.keys().filter(|f| seen_m.contains_key(f)).count();
    assert!(
        compared * 10 >= seen_c.len() * 9,
        "{compared} of {}",
        seen_c.len()
    );
    Seen {
        summary,
        measurements: seen_m,
        lists: seen_c,
    }
}

/// The pairs of a measurement that detected its spot and the same frame's list.
fn detected_pairs(seen: &Seen) -> impl Iterator<Item = (u64, &Measurement, &CandidateList)> {
    seen.lists.iter().filter_map(|(frame, list)| {
        let m = seen.measurements.get(frame)?;
        m.has(emtrack_msgs::measurement_flags::DETECTED)
            .then_some((*frame, m, list))
    })
}

/// The demo with `[candidates]` on: the detector publishes a list for every frame it measures
/// (its own counts), a subscriber receives them, each passes the reader's check, and the one
/// light of the demo's scene is each list's only spot, at the measurement's pixel.
#[test]
fn the_detector_publishes_every_frames_candidates_beside_its_measurement() {
    let _slot = pipeline_slot();
    let seen = run_with_candidates(|_| {});
    let s = &seen.summary;
    assert_eq!(counter(s, "detector", "candidates_overflow"), 0);
    assert_eq!(counter(s, "detector", "blinded_frames"), 0);
    let mut pairs = 0;
    for (frame, m, list) in detected_pairs(&seen) {
        pairs += 1;
        assert_eq!(
            list.count, 1,
            "frame {frame}: one light, one spot: {list:?}"
        );
        let spot = &list.spots()[0];
        // The same spot: the candidate's window is grown to hold its whole component (the
        // demo's spot at close range is larger than the measurement's fixed 11×11 window),
        // so the centroids agree to a few hundredths of a pixel, not to the bit.
        let apart = (spot.pixel[0] - m.pixel[0]).hypot(spot.pixel[1] - m.pixel[1]);
        assert!(
            apart < 0.05,
            "frame {frame}: {:?} and {:?}",
            spot.pixel,
            m.pixel
        );
        // And the bearings as far apart as those pixels through the camera (config/camera.yaml:
        // pinhole, f = 320 px; an angle of `apart / f` at most, less off the axis).
        let chord = spot
            .bearing
            .iter()
            .zip(&m.bearing)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(
            chord <= apart / 320.0 * 1.001 + 1e-12,
            "frame {frame}: bearings {chord} rad apart for {apart} px"
        );
        assert!(spot.flags & spot_flags::EXTENDED == 0, "frame {frame}");
    }
    assert!(pairs >= 200, "{pairs} frames compared");
}

/// `examples/python/detector.py` with `[candidates]`: its lists hold its one spot, exactly the
/// measurement's, in the layout the Rust reader checks.
#[test]
fn the_python_detector_publishes_the_same_form() {
    let python = emtrack_tests::python();
    let _slot = pipeline_slot();
    let seen = run_with_candidates(|detector| {
        detector.insert("executable".into(), python.display().to_string().into());
        let script = emtrack_tests::repo_dir().join("examples/python/detector.py");
        detector.insert("args".into(), vec![script.display().to_string()].into());
    });
    let mut pairs = 0;
    for (frame, m, list) in detected_pairs(&seen) {
        pairs += 1;
        assert_eq!(list.count, 1, "frame {frame}: {list:?}");
        let spot = &list.spots()[0];
        assert_eq!(
            (spot.pixel, spot.bearing),
            (m.pixel, m.bearing),
            "frame {frame}"
        );
        assert_eq!(
            (spot.strength, spot.flux),
            (m.strength, m.flux),
            "frame {frame}"
        );
    }
    assert!(pairs >= 200, "{pairs} frames compared");
}
