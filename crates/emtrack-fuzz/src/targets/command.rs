//! The remote command decoder, and the command applied to a live track.

use std::cell::Cell;

use emtrack_fusion::{Fusion, FusionConfig};
use emtrack_msgs::remote::{MAX_COMMAND_BYTES, RemoteCommand};
use proptest::prelude::*;
use proptest::test_runner::TestRunner;

use super::{check_estimate, feed, scenario_events};
use crate::describe;
use crate::mutate::{Bytes, hostile_bytes};

const VALID: &[&str] = &[
    "\"reset\"",
    r#"{"set_prior_range": {"mean_m": 8.0, "sigma_m": 3.0}}"#,
    r#"{"set_noise": {"bearing_sigma": 0.001, "sqrt_strength_sigma": 0.5, "accel_sigma": 0.05, "power_sigma": 0.01}}"#,
];

/// Inputs: the documented commands with byte edits and hostile tokens, raw bytes, payloads past
/// the size limit. Checks: never a panic; an accepted command has finite positive parameters;
/// applied to a fusion stage that is tracking, it leaves it publishing finite estimates.
pub fn run(runner: &mut TestRunner, cases: &Cell<u64>) -> Result<(), String> {
    let bases = VALID.iter().map(|c| c.as_bytes().to_vec()).collect();
    let input = prop_oneof![
        20 => hostile_bytes(bases, 256),
        1 => (MAX_COMMAND_BYTES - 2..MAX_COMMAND_BYTES + 64).prop_map(|n| {
            let mut v = b"\"reset\"".to_vec();
            v.resize(n, b' ');
            Bytes(v)
        }),
    ];
    let events = scenario_events(30);
    let config: FusionConfig = toml::from_str("").expect("default estimator config");
    describe(runner.run(&input, |payload| {
        cases.set(cases.get() + 1);
        let Ok(command) = RemoteCommand::parse(&payload) else {
            return Ok(());
        };
        prop_assert!(payload.len() <= MAX_COMMAND_BYTES);
        let values = command.to_tracker_command(7).values;
        prop_assert!(
            values.iter().all(|v| v.is_finite() && *v >= 0.0),
            "{command:?}"
        );
        let mut fusion = Fusion::new(&config).expect("default fusion");
        for (i, event) in events.iter().enumerate() {
            if i == 40 {
                let ack = fusion.command(&command.to_tracker_command(7));
                prop_assert_eq!(ack.id, 7);
            }
            if let Some(e) = feed(&mut fusion, event) {
                check_estimate(&e)?;
            }
        }
        Ok(())
    }))
}
