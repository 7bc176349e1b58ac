//! emtrack's fuzz targets.
//!
//! Each [`Target`] is a proptest property over one entry point that meets input from outside the
//! process: the camera_info YAML parser, the TOML service configurations, the remote command
//! decoder, the bincode and JSON decoders of what travels over Zenoh, the estimator's fusion
//! entry points (poses, measurements, commands, coasting), the detector on random frames, and
//! the multi-target tracker on a corrupted scene.
//! Every property asserts more than "no panic": decoders that accept must round-trip, a filter
//! that publishes a state must publish a finite one, a refusal must be counted.
//!
//! Inputs are mostly *mutations of valid documents* (byte edits and hostile tokens spliced into a
//! real config or message), so a run reaches deep into the parsers instead of bouncing off the
//! first byte, plus raw random bytes and structured values with every float edge case.
//!
//! The full runs (`emtrack-fuzz`, 10^6 cases per target) are a separate command, not part of CI;
//! the unit tests run every target for a few thousand cases so a target that stops building or
//! starts failing is caught by `cargo test`.

#![forbid(unsafe_code)]
#![cfg_attr(test, allow(clippy::unwrap_used))]

pub mod mutate;
pub mod targets;

use std::cell::Cell;
use std::sync::Mutex;
use std::time::Instant;

use proptest::test_runner::{Config, RngAlgorithm, TestError, TestRng, TestRunner};

/// One fuzz target: a property run by proptest.
pub struct Target {
    /// Name on the command line and in reports.
    pub name: &'static str,
    /// What it feeds and what it checks.
    pub what: &'static str,
    /// Runs the property with `runner`; counts each case executed in `cases`.
    pub run: fn(&mut TestRunner, &Cell<u64>) -> Result<(), String>,
}

/// What one target's run did.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// Target name.
    pub target: &'static str,
    /// Cases proptest was asked for.
    pub cases_requested: u32,
    /// Property evaluations executed (cases, plus shrinking steps after a failure).
    pub cases_run: u64,
    /// Wall time of the run, s.
    pub seconds: f64,
    /// The failure (reason and minimal input), if any.
    pub failure: Option<String>,
}

impl Outcome {
    /// The outcome as a JSON object for reports.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "target": self.target,
            "cases_requested": self.cases_requested,
            "cases_run": self.cases_run,
            "seconds": self.seconds,
            "panics_or_failures": u32::from(self.failure.is_some()),
            "failure": self.failure,
        })
    }
}

/// Every target, in the order they run.
pub fn all_targets() -> Vec<Target> {
    targets::all()
}

/// Runs `target` for `cases` cases from `seed`: deterministic (ChaCha RNG, no failure
/// persistence files), so a failure is reproduced by the same command line.
pub fn run_target(target: &Target, cases: u32, seed: u64) -> Outcome {
    let config = Config {
        cases,
        failure_persistence: None,
        max_shrink_iters: 4096,
        max_global_rejects: u32::MAX,
        ..Config::default()
    };
    let mut bytes = [0u8; 32];
    bytes[..8].copy_from_slice(&seed.to_le_bytes());
    bytes[8..16].copy_from_slice(&fnv1a(target.name).to_le_bytes());
    let mut runner =
        TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &bytes));
    let counter = Cell::new(0);
    let start = Instant::now();
    let failure = (target.run)(&mut runner, &counter).err();
    Outcome {
        target: target.name,
        cases_requested: cases,
        cases_run: counter.get(),
        seconds: start.elapsed().as_secs_f64(),
        failure,
    }
}

/// Where the last panic of a case happened: proptest reports a panic's message only.
static LAST_PANIC: Mutex<Option<String>> = Mutex::new(None);

/// Replaces the panic hook with one that records where a panic happened instead of printing it
/// (proptest catches each panic, and every shrinking step would print it again).
pub fn record_panics_quietly() {
    std::panic::set_hook(Box::new(|info| {
        let at = info
            .location()
            .map(|l| format!("{}:{}", l.file(), l.line()));
        if let Ok(mut last) = LAST_PANIC.lock() {
            *last = at;
        }
    }));
}

/// The failure of a proptest run as text: reason, where it panicked, and the minimal (shrunk)
/// input.
pub fn describe<T: std::fmt::Debug>(result: Result<(), TestError<T>>) -> Result<(), String> {
    let at = LAST_PANIC.lock().ok().and_then(|mut l| l.take());
    let at = at.map_or(String::new(), |a| format!(" (panicked at {a})"));
    match result {
        Ok(()) => Ok(()),
        Err(TestError::Abort(reason)) => Err(format!("aborted: {reason}")),
        Err(TestError::Fail(reason, input)) => {
            Err(format!("{reason}{at}; minimal input: {input:?}"))
        }
    }
}

/// FNV-1a of a name: each target draws its own stream from the same seed.
fn fnv1a(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every target passes a short run: what CI checks; the 10^6-case runs are `emtrack-fuzz`.
    #[test]
    fn every_target_passes_a_short_run() {
        for target in all_targets() {
            let outcome = run_target(&target, 3000, 1);
            assert!(
                outcome.failure.is_none(),
                "{}: {:?}",
                target.name,
                outcome.failure
            );
            assert!(
                outcome.cases_run >= 3000,
                "{}: {}",
                target.name,
                outcome.cases_run
            );
        }
    }

    /// A property that can fail does fail, and the report names the input: the runner is not a
    /// test that cannot fail.
    #[test]
    fn a_failing_property_is_reported_with_its_input() {
        fn fails(runner: &mut TestRunner, cases: &Cell<u64>) -> Result<(), String> {
            describe(runner.run(&proptest::num::u8::ANY, |b| {
                cases.set(cases.get() + 1);
                proptest::prop_assert!(b < 200, "byte {b} too large");
                Ok(())
            }))
        }
        let target = Target {
            name: "always-fails",
            what: "test of the runner",
            run: fails,
        };
        let outcome = run_target(&target, 1000, 1);
        let failure = outcome
            .failure
            .expect("a byte >= 200 is drawn in 1000 cases");
        assert!(failure.contains("minimal input: 200"), "{failure}");
    }
}
