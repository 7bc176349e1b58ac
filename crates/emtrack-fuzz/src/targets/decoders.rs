//! Decoders of what travels over Zenoh: bincode and JSON estimates and statuses, JSON health and
//! poses, and the planner's use of a decoded remote estimate.

use std::cell::Cell;

use emtrack_msgs::Estimate;
use emtrack_msgs::remote::{
    ESTIMATE_BINCODE_LEN, Health, ProcessHealth, ProcessState, RemoteEstimate, RemotePose,
    RemoteStatus, from_bincode, to_bincode,
};
use emtrack_pursuit::Guidance;
use proptest::prelude::*;
use proptest::test_runner::{TestCaseError, TestRunner};

use super::{check_velocity, tracking_estimate};
use crate::describe;
use crate::mutate::hostile_bytes;

fn status() -> RemoteStatus {
    RemoteStatus {
        version: emtrack_msgs::remote::REMOTE_VERSION,
        process: "estimator".into(),
        state: ProcessState::Ready,
        stamp_ns: 123,
        pid: 42,
        counters: vec![("measurements".into(), 10), ("invalid".into(), 0)],
    }
}

/// What a remote estimate drives: the planner's guidance, as the planner's remote source runs it.
fn plan(r: &RemoteEstimate) -> Result<(), TestCaseError> {
    let guidance = Guidance::default();
    let estimate = Estimate::from(r);
    for sensor in [
        Some([0.0; 3]),
        Some([f64::NAN, 0.0, 0.0]),
        Some([1e300, -1e300, 0.0]),
    ] {
        check_velocity(&guidance.command(&estimate, sensor), guidance.speed_mps)?;
    }
    Ok(())
}

/// Inputs: valid encodings of each type with byte edits, raw bytes. Checks: never a panic; an
/// accepted bincode message re-encodes to the same bytes (the layout is canonical, estimates
/// are exactly [`ESTIMATE_BINCODE_LEN`] bytes); an accepted JSON message survives a round trip;
/// a decoded estimate never makes the planner command a non-finite or over-speed velocity.
pub fn run(runner: &mut TestRunner, cases: &Cell<u64>) -> Result<(), String> {
    let estimate = RemoteEstimate::from(&tracking_estimate());
    let health = Health {
        vehicle: "demo".into(),
        processes: vec![ProcessHealth {
            process: "estimator".into(),
            alive: true,
            status: Some(status()),
        }],
    };
    let pose = RemotePose {
        stamp_ns: 5,
        position: [1.0, 2.0, 3.0],
        orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
    };
    let bases: Vec<Vec<Vec<u8>>> = vec![
        vec![to_bincode(&estimate)],
        vec![to_bincode(&status())],
        vec![json(&estimate)],
        vec![json(&status())],
        vec![json(&health)],
        vec![json(&pose)],
    ];
    let input = (0..bases.len())
        .prop_flat_map(move |kind| (Just(kind), hostile_bytes(bases[kind].clone(), 1024)));
    describe(runner.run(&input, |(kind, bytes)| {
        cases.set(cases.get() + 1);
        match kind {
            0 => {
                if let Ok(r) = from_bincode::<RemoteEstimate>(&bytes) {
                    prop_assert_eq!(bytes.len(), ESTIMATE_BINCODE_LEN);
                    prop_assert_eq!(&to_bincode(&r), &*bytes);
                    plan(&r)?;
                }
            }
            1 => {
                if let Ok(s) = from_bincode::<RemoteStatus>(&bytes) {
                    prop_assert_eq!(&to_bincode(&s), &*bytes);
                }
            }
            2 => {
                if let Ok(r) = serde_json::from_slice::<RemoteEstimate>(&bytes) {
                    let again: RemoteEstimate =
                        serde_json::from_slice(&serde_json::to_vec(&r).expect("encode"))
                            .map_err(|e| TestCaseError::fail(format!("round trip: {e}")))?;
                    prop_assert_eq!(to_bincode(&again), to_bincode(&r));
                    plan(&r)?;
                }
            }
            3 => round_trip::<RemoteStatus>(&bytes)?,
            4 => round_trip::<Health>(&bytes)?,
            _ => round_trip::<RemotePose>(&bytes)?,
        }
        Ok(())
    }))
}

fn round_trip<T>(bytes: &[u8]) -> Result<(), TestCaseError>
where
    T: serde::Serialize + serde::de::DeserializeOwned + PartialEq + std::fmt::Debug,
{
    if let Ok(v) = serde_json::from_slice::<T>(bytes) {
        let again: T = serde_json::from_slice(&serde_json::to_vec(&v).expect("encode"))
            .map_err(|e| TestCaseError::fail(format!("round trip: {e}")))?;
        prop_assert_eq!(again, v);
    }
    Ok(())
}

/// JSON of a valid base message.
fn json<T: serde::Serialize>(value: &T) -> Vec<u8> {
    serde_json::to_vec(value).expect("JSON of a valid message")
}
