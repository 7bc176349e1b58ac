//! The TOML configurations of the services, and what each builds from its configuration.

use std::cell::Cell;
use std::sync::OnceLock;

use emtrack_camera::sim::SimSource;
use emtrack_camera::{CameraConfig, FrameSource, SourceOutput};
use emtrack_detector::{DetectorServiceConfig, FrameDetector};
use emtrack_estimator::{EstimatorConfig, Fusion};
use emtrack_gateway::GatewayConfig;
use emtrack_msgs::{FrameHeader, SensorPose, Truth};
use emtrack_planner::PlannerConfig;
use emtrack_sim::ScriptedSensor;
use emtrack_vehicle::VehicleConfig;
use emtrack_vehicle::multirotor::Multirotor;
use proptest::prelude::*;
use proptest::test_runner::{TestCaseError, TestRunner};

use super::{camera_model, feed, scenario_events};
use crate::describe;
use crate::mutate::{Edit, TOKENS, apply, apply_toml, toml_changes};

const DEMO: &str = include_str!("../../../../config/demo.toml");

/// Each process's `[process.config]` table of the demo configuration, by name.
fn bases() -> &'static Vec<(String, toml::Table)> {
    static BASES: OnceLock<Vec<(String, toml::Table)>> = OnceLock::new();
    BASES.get_or_init(|| {
        let demo: toml::Table = toml::from_str(DEMO).expect("config/demo.toml parses");
        let processes = demo["process"].as_array().expect("[[process]] tables");
        processes
            .iter()
            .filter_map(|p| {
                let name = p.get("name")?.as_str()?.to_owned();
                let mut config = p.get("config")?.as_table()?.clone();
                config.insert(
                    "bus".into(),
                    toml::Value::Table(
                        toml::from_str("iceoryx2_prefix = \"fuzz_\"\nnamespace = \"emtrack\"")
                            .expect("bus"),
                    ),
                );
                Some((name, config))
            })
            .collect()
    })
}

/// What the fuzzer builds a configuration file from.
#[derive(Debug, Clone)]
struct ConfigInput {
    process: usize,
    changes: Vec<crate::mutate::TomlChange>,
    edits: Vec<(usize, usize)>,
}

/// Collects what a simulated camera emits.
#[derive(Default)]
struct Collect {
    poses: u64,
    frames: u64,
}

impl SourceOutput for Collect {
    fn pose(&mut self, pose: SensorPose) -> anyhow::Result<()> {
        self.poses += 1;
        anyhow::ensure!(pose.stamp_ns > 0 || self.poses == 1, "pose stamp 0");
        Ok(())
    }

    fn frame(
        &mut self,
        header: FrameHeader,
        draw: &mut dyn FnMut(&mut [u8]),
        _truth: Option<Truth>,
    ) -> anyhow::Result<()> {
        let mut pixels = vec![0u8; header.stride as usize * header.height as usize];
        draw(&mut pixels);
        self.frames += 1;
        Ok(())
    }
}

/// Parses `text` as the configuration of `process` and builds what that process builds from it.
fn exercise(process: &str, text: &str) -> Result<(), TestCaseError> {
    match process {
        "estimator" => {
            let Ok(config) = toml::from_str::<EstimatorConfig>(text) else {
                return Ok(());
            };
            let Ok(mut fusion) = Fusion::new(&config) else {
                return Ok(());
            };
            for event in scenario_events(12) {
                if let Some(e) = feed(&mut fusion, &event) {
                    super::check_estimate(&e)?;
                }
            }
        }
        "detector" => {
            let Ok(config) = toml::from_str::<DetectorServiceConfig>(text) else {
                return Ok(());
            };
            let camera = camera_model();
            let mut detector = FrameDetector::new(camera.clone(), config.detector);
            let (w, h) = (camera.width, camera.height);
            let mut pixels = vec![10u8; (w * h) as usize];
            pixels[(h / 2 * w + w / 2) as usize] = 200;
            for seq in 1..3 {
                let header = FrameHeader {
                    seq,
                    ..emtrack_camera::mono8_header(w, h, seq * 20_000_000, 1000)
                };
                let m = detector.measure(&header, &pixels);
                super::check_measurement(&m)?;
            }
        }
        "camera" => {
            let Ok(config) = toml::from_str::<CameraConfig>(text) else {
                return Ok(());
            };
            let Ok(mut source) = SimSource::new(&config.sim, camera_model()) else {
                return Ok(());
            };
            let mut out = Collect::default();
            // Three frame periods of a vehicle clock that has run for 1 s, with a vehicle pose
            // at each (looking north from 5 m south of the origin) when the camera reads them.
            let period_ns = ((1e9 / config.sim.frame_rate_hz) as u64).min(100_000_000_000);
            let q = std::f64::consts::FRAC_1_SQRT_2;
            for k in 0..3u64 {
                let now = period_ns.saturating_mul(k).saturating_add(1_000_000_000);
                source.offer_pose(&SensorPose {
                    version: emtrack_msgs::VERSION,
                    reserved: 0,
                    seq: k,
                    stamp_ns: now,
                    position: [0.0, -5.0, 0.0],
                    orientation_wxyz: [q, -q, 0.0, 0.0],
                });
                if source.advance(now, &mut out).is_err() {
                    break;
                }
            }
            prop_assert!(out.frames <= 4, "{} frames in 3 periods", out.frames);
        }
        "planner" => {
            let Ok(config) = toml::from_str::<PlannerConfig>(text) else {
                return Ok(());
            };
            let Ok(guidance) = config.guidance.validated() else {
                return Ok(());
            };
            let estimate = super::tracking_estimate();
            for sensor in [
                None,
                Some([0.0, 0.0, 0.0]),
                Some([5.0, 0.0, 0.0]),
                Some([f64::NAN; 3]),
            ] {
                let cmd = guidance.command(&estimate, sensor);
                super::check_velocity(&cmd, guidance.speed_mps)?;
            }
        }
        "gateway" => {
            let _ = toml::from_str::<GatewayConfig>(text);
        }
        "vehicle" => {
            let Ok(config) = toml::from_str::<VehicleConfig>(text) else {
                return Ok(());
            };
            if emtrack_vehicle::check(&config, std::path::Path::new(".")).is_err() {
                return Ok(());
            }
            // What passed the check flies: a script gives a finite pose or a clear error, a
            // commanded airframe stays finite under full-speed commands.
            if let Some(script) = &config.script {
                let script = ScriptedSensor::new(script).map_err(|e| {
                    TestCaseError::fail(format!("checked, yet the script fails: {e}"))
                })?;
                for t in [0.0, 1.0, 17.3, 1e6] {
                    if let Ok((p, q)) = script.pose_at(t) {
                        prop_assert!(
                            p.iter().chain(q.coords.iter()).all(|v| v.is_finite()),
                            "pose at {t}: {p:?} {q:?}"
                        );
                    }
                }
            }
            if let Some(start) = config.start_enu {
                let mut vehicle = Multirotor::new(
                    config.multirotor,
                    start.into(),
                    config.start_yaw_deg.to_radians(),
                );
                let fast = config.gate.max_speed_mps;
                for k in 0..50 {
                    let v = emtrack_core::geometry::Vec3::new(fast, -fast, 0.5 * fast);
                    vehicle.step(0.005, (k % 7 != 0).then_some(v), Some(f64::from(k)));
                }
                prop_assert!(
                    vehicle.position.iter().all(|v| v.is_finite()),
                    "{:?}",
                    vehicle.position
                );
            }
        }
        other => prop_assert!(false, "no exercise for process {other}"),
    }
    Ok(())
}

/// Inputs: each process's table of config/demo.toml with values replaced by hostile ones (NaN,
/// ±∞, negative, huge, wrong types, empty tables), keys removed or misspelled, then byte edits of
/// the text. Checks: parsing never panics, and whatever parses builds (fusion, detector,
/// simulated camera, guidance) without a panic, a non-finite published value or a runaway source.
pub fn run(runner: &mut TestRunner, cases: &Cell<u64>) -> Result<(), String> {
    let n = bases().len();
    let input = (
        0..n,
        toml_changes(),
        proptest::collection::vec((any::<usize>(), 0..TOKENS.len()), 0..2),
    )
        .prop_map(|(process, changes, edits)| ConfigInput {
            process,
            changes,
            edits,
        });
    describe(runner.run(&input, |input| {
        cases.set(cases.get() + 1);
        let (name, base) = &bases()[input.process];
        let table = apply_toml(base, &input.changes);
        let text = toml::to_string(&table).unwrap_or_default();
        let edits: Vec<Edit> = input
            .edits
            .iter()
            .map(|&(p, t)| Edit::Token(p, t))
            .collect();
        let bytes = apply(text.as_bytes(), &edits);
        let text = String::from_utf8_lossy(&bytes);
        exercise(name, &text)
            .map_err(|e| TestCaseError::fail(format!("{e}\n--- {name} config:\n{text}")))
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_demo_process_has_a_base_and_parses_unchanged() {
        let names: Vec<&str> = bases().iter().map(|(n, _)| n.as_str()).collect();
        for expected in [
            "estimator",
            "planner",
            "vehicle",
            "gateway",
            "detector",
            "camera",
        ] {
            assert!(names.contains(&expected), "{names:?}");
        }
        for (name, table) in bases() {
            let text = toml::to_string(table).unwrap();
            let parses = match name.as_str() {
                "estimator" => toml::from_str::<EstimatorConfig>(&text).is_ok(),
                "detector" => toml::from_str::<DetectorServiceConfig>(&text).is_ok(),
                "camera" => toml::from_str::<CameraConfig>(&text).is_ok(),
                "planner" => toml::from_str::<PlannerConfig>(&text).is_ok(),
                "gateway" => toml::from_str::<GatewayConfig>(&text).is_ok(),
                "vehicle" => toml::from_str::<VehicleConfig>(&text).is_ok(),
                _ => true,
            };
            assert!(parses, "{name}: {text}");
        }
    }
}
