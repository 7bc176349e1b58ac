//! The estimator's entry points: poses, measurements, commands and coasting ticks, for every
//! filter, with the stream corrupted the ways a bus or a foreign front end can corrupt it.

use std::cell::Cell;

use emtrack_core::filter::FilterKind;
use emtrack_fusion::{Fusion, FusionConfig};
use emtrack_msgs::TrackerCommand;
use emtrack_msgs::remote::{ESTIMATE_BINCODE_LEN, RemoteEstimate, to_bincode};
use emtrack_pursuit::Guidance;
use proptest::prelude::*;
use proptest::test_runner::TestRunner;

use super::{Event, check_estimate, check_velocity, feed, scenario_events};
use crate::describe;
use crate::mutate::{edge_f64, edge_u64};

/// One corruption of the event stream.
#[derive(Debug, Clone)]
enum Corruption {
    /// Measurement field `field` (0–2 bearing, 3 strength, 4 σ, 5 pixel) set to `value`.
    MeasurementValue(usize, usize, f64),
    /// Measurement flags, version, frame seq or stamp replaced.
    MeasurementWord(usize, usize, u64),
    /// Pose field (0–2 position, 3–6 quaternion) set to `value`.
    PoseValue(usize, usize, f64),
    /// Pose version, seq or stamp replaced.
    PoseWord(usize, usize, u64),
    /// Two events swapped: stamps go backwards.
    Swap(usize, usize),
    /// An event dropped.
    Drop(usize),
    /// A local command (any kind, version and values) inserted.
    Command(usize, u32, u32, [f64; 4]),
    /// A coasting tick at any time inserted.
    Coast(usize, u64),
}

fn corruption() -> impl Strategy<Value = Corruption> {
    let at = any::<usize>();
    prop_oneof![
        4 => (at, 0usize..6, edge_f64()).prop_map(|(i, f, v)| Corruption::MeasurementValue(i, f, v)),
        2 => (at, 0usize..4, edge_u64()).prop_map(|(i, f, v)| Corruption::MeasurementWord(i, f, v)),
        3 => (at, 0usize..7, edge_f64()).prop_map(|(i, f, v)| Corruption::PoseValue(i, f, v)),
        1 => (at, 0usize..3, edge_u64()).prop_map(|(i, f, v)| Corruption::PoseWord(i, f, v)),
        1 => (at, at).prop_map(|(i, j)| Corruption::Swap(i, j)),
        1 => at.prop_map(Corruption::Drop),
        1 => (at, prop_oneof![Just(2u32), any::<u32>()], 0u32..5, proptest::array::uniform4(edge_f64()))
            .prop_map(|(i, version, kind, values)| Corruption::Command(i, version, kind, values)),
        1 => (at, edge_u64()).prop_map(|(i, t)| Corruption::Coast(i, t)),
    ]
}

/// Applies `c` to `events`, picking the `i`-th measurement or pose (modulo their count).
fn corrupt(events: &mut Vec<Event>, c: &Corruption) {
    let nth = |events: &Vec<Event>, i: usize, pose: bool| {
        let idx: Vec<usize> = (0..events.len())
            .filter(|&k| {
                matches!(
                    (&events[k], pose),
                    (Event::Pose(_), true) | (Event::Measurement(_), false)
                )
            })
            .collect();
        (!idx.is_empty()).then(|| idx[i % idx.len()])
    };
    match *c {
        Corruption::MeasurementValue(i, f, v) => {
            if let Some(k) = nth(events, i, false)
                && let Event::Measurement(m) = &mut events[k]
            {
                match f {
                    0..=2 => m.bearing[f] = v,
                    3 => m.strength = v,
                    4 => m.strength_sigma = v,
                    _ => m.pixel[0] = v,
                }
            }
        }
        Corruption::MeasurementWord(i, f, v) => {
            if let Some(k) = nth(events, i, false)
                && let Event::Measurement(m) = &mut events[k]
            {
                match f {
                    0 => m.flags = v as u32,
                    1 => m.version = v as u32,
                    2 => m.frame_seq = v,
                    _ => m.stamp_ns = v,
                }
            }
        }
        Corruption::PoseValue(i, f, v) => {
            if let Some(k) = nth(events, i, true)
                && let Event::Pose(p) = &mut events[k]
            {
                match f {
                    0..=2 => p.position[f] = v,
                    _ => p.orientation_wxyz[f - 3] = v,
                }
            }
        }
        Corruption::PoseWord(i, f, v) => {
            if let Some(k) = nth(events, i, true)
                && let Event::Pose(p) = &mut events[k]
            {
                match f {
                    0 => p.version = v as u32,
                    1 => p.seq = v,
                    _ => p.stamp_ns = v,
                }
            }
        }
        Corruption::Swap(i, j) if !events.is_empty() => {
            let n = events.len();
            events.swap(i % n, j % n);
        }
        Corruption::Drop(i) if !events.is_empty() => {
            let n = events.len();
            events.remove(i % n);
        }
        Corruption::Command(i, version, kind, values) => {
            let n = events.len();
            events.insert(
                i % (n + 1),
                Event::Command(TrackerCommand {
                    version,
                    kind,
                    id: 1,
                    values,
                }),
            );
        }
        Corruption::Coast(i, t) => {
            let n = events.len();
            events.insert(i % (n + 1), Event::Coast(t));
        }
        Corruption::Swap(..) | Corruption::Drop(_) => {}
    }
}

/// Inputs: a 40-frame closing-in scenario for a random filter, with up to 8 corruptions (NaN,
/// ±∞, huge and zero values in measurements and poses, bad versions, wrapped sequence numbers,
/// stamps backwards, dropped events, local commands of any kind and value, coasting ticks at any
/// time). Checks: never a panic; every estimate holding a state is finite with a non-negative
/// covariance diagonal; it encodes to the fixed remote layout; the planner's command from it is
/// finite and within its speed; every measurement offered is counted.
pub fn run(runner: &mut TestRunner, cases: &Cell<u64>) -> Result<(), String> {
    let clean = scenario_events(40);
    let guidance = Guidance::default();
    let input = (
        proptest::sample::select(FilterKind::ALL.to_vec()),
        proptest::collection::vec(corruption(), 0..8),
    );
    describe(runner.run(&input, |(filter, corruptions)| {
        cases.set(cases.get() + 1);
        let mut config: FusionConfig = toml::from_str("").expect("default estimator config");
        config.tracker.filter = filter;
        let mut fusion = Fusion::new(&config).expect("default fusion");
        let mut events = clean.clone();
        for c in &corruptions {
            corrupt(&mut events, c);
        }
        let mut offered = 0u64;
        for event in &events {
            offered += u64::from(matches!(event, Event::Measurement(_)));
            let Some(estimate) = feed(&mut fusion, event) else {
                continue;
            };
            check_estimate(&estimate)?;
            prop_assert_eq!(
                to_bincode(&RemoteEstimate::from(&estimate)).len(),
                ESTIMATE_BINCODE_LEN
            );
            check_velocity(
                &guidance.command(&estimate, Some([0.0; 3])),
                guidance.speed_mps,
            )?;
        }
        prop_assert_eq!(fusion.counters().measurements, offered);
        Ok(())
    }))
}
