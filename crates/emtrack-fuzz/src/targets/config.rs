//! The TOML tables of the services' configurations, and what the libraries build from them:
//! each process's table of the demo (and of the pursuit) mutated, read as the library types it
//! holds (the estimator's fusion settings, the detector's, the simulated camera's, the
//! planner's guidance, the vehicle's gate, airframe and script), and built.

use std::cell::Cell;
use std::sync::OnceLock;

use emtrack_core::frames::MountConfig;
use emtrack_frontend::FrameDetector;
use emtrack_fusion::{Fusion, FusionConfig};
use emtrack_msgs::{FrameHeader, VERSION, pixel_format};
use emtrack_pursuit::multirotor::SimVehicleConfig;
use emtrack_pursuit::{CommandGate, GateConfig, Setpoint};
use emtrack_sim::closed_loop::{CameraView, PlannerView};
use emtrack_sim::render::{Renderer, Spot};
use emtrack_sim::{ScriptConfig, ScriptedSensor};
use proptest::prelude::*;
use proptest::test_runner::{TestCaseError, TestRunner};
use serde::Deserialize;

use super::{camera_model, feed, scenario_events};
use crate::describe;
use crate::mutate::{Edit, TOKENS, apply, apply_toml, toml_changes};

/// The processes whose tables hold what a library builds.
const EXERCISED: [&str; 5] = ["estimator", "detector", "camera", "planner", "vehicle"];

const DEMO: &str = include_str!("../../../../config/demo.toml");
const PURSUIT: &str = include_str!("../../../../config/pursuit.toml");

/// Each process's `[process.config]` table of the demo configuration, by name.
fn bases() -> &'static Vec<(String, toml::Table)> {
    static BASES: OnceLock<Vec<(String, toml::Table)>> = OnceLock::new();
    BASES.get_or_init(|| {
        let mut bases = Vec::new();
        for (file, text) in [("demo", DEMO), ("pursuit", PURSUIT)] {
            let run: toml::Table = toml::from_str(text).expect("the config parses");
            let processes = run["process"].as_array().expect("[[process]] tables");
            bases.extend(processes.iter().filter_map(|p| {
                let name = p.get("name")?.as_str()?.to_owned();
                // The gateway's table holds no library's settings (its sessions and rates are
                // its own): nothing to build here.
                if !EXERCISED.contains(&name.as_str()) {
                    return None;
                }
                let mut config = p.get("config")?.as_table()?.clone();
                config.insert(
                    "bus".into(),
                    toml::Value::Table(
                        toml::from_str("iceoryx2_prefix = \"fuzz_\"\nnamespace = \"emtrack\"")
                            .expect("bus"),
                    ),
                );
                Some((format!("{file}/{name}"), config))
            }));
        }
        bases
    })
}

// The camera's and the planner's tables are read as the closed loop of `emtrack-sim` reads them
// (`CameraView`: the simulated camera; `PlannerView`: the guidance), the same types.

/// What the detector's table holds of the library: its detection settings.
#[derive(Debug, Deserialize)]
struct DetectorView {
    #[serde(default)]
    detector: emtrack_detect::DetectorConfig,
}

/// What the vehicle's table holds of the libraries: the gate, the mounting, the airframe or the
/// script.
#[derive(Debug, Deserialize)]
struct VehicleView {
    #[serde(default)]
    gate: GateConfig,
    #[serde(default)]
    camera_to_body: MountConfig,
    source: VehicleSource,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "snake_case")]
enum VehicleSource {
    Sim(SimVehicleConfig),
    Script(ScriptConfig),
}

/// What the fuzzer builds a configuration file from.
#[derive(Debug, Clone)]
struct ConfigInput {
    process: usize,
    changes: Vec<crate::mutate::TomlChange>,
    edits: Vec<(usize, usize)>,
}

/// Parses `text` as the configuration of `process` and builds what that process builds from it.
fn exercise(process: &str, text: &str) -> Result<(), TestCaseError> {
    match process.rsplit('/').next().unwrap_or(process) {
        "estimator" => {
            let Ok(config) = toml::from_str::<FusionConfig>(text) else {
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
            let Ok(view) = toml::from_str::<DetectorView>(text) else {
                return Ok(());
            };
            let camera = camera_model();
            let mut detector = FrameDetector::new(camera.clone(), view.detector);
            let (w, h) = (camera.width, camera.height);
            let mut pixels = vec![10u8; (w * h) as usize];
            pixels[(h / 2 * w + w / 2) as usize] = 200;
            for seq in 1..3 {
                let header = FrameHeader {
                    version: VERSION,
                    pixel_format: pixel_format::MONO8,
                    seq,
                    stamp_ns: seq * 20_000_000,
                    width: w,
                    height: h,
                    stride: w,
                    exposure_us: 1000,
                    publish_ns: 0,
                };
                let m = detector.measure(&header, &pixels);
                super::check_measurement(&m)?;
            }
        }
        "camera" => {
            let Ok(CameraView { sim }) = toml::from_str::<CameraView>(text) else {
                return Ok(());
            };
            // What the simulated camera builds: the scenario's script, the emitter's path and
            // the image model, which renders a frame with the flare in it.
            if let Ok(script) = ScriptedSensor::new(&sim.script()) {
                for t in [0.0, 1.0, 1e6] {
                    if let Ok((p, q)) = script.pose_at(t) {
                        prop_assert!(
                            p.iter().chain(q.coords.iter()).all(|v| v.is_finite()),
                            "pose at {t}: {p:?} {q:?}"
                        );
                    }
                }
            }
            let _ = sim.emitter.validated();
            let camera = camera_model();
            let (w, h) = (camera.width as usize, camera.height as usize);
            let mut renderer = Renderer::new(sim.image, w, h, sim.seed);
            let mut pixels = vec![0u8; w * h];
            renderer.render(
                &mut pixels,
                Some(Spot {
                    u: 31.5,
                    v: 23.5,
                    amplitude: sim.image.peak_above_background(5.0, 0.1),
                }),
            );
        }
        "planner" => {
            let Ok(view) = toml::from_str::<PlannerView>(text) else {
                return Ok(());
            };
            let Ok(guidance) = view.guidance.validated() else {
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
        "vehicle" => {
            let Ok(view) = toml::from_str::<VehicleView>(text) else {
                return Ok(());
            };
            let (Ok(gate), Ok(_mount)) = (view.gate.validated(), view.camera_to_body.mount())
            else {
                return Ok(());
            };
            match view.source {
                // A script that builds gives a finite pose or a clear error.
                VehicleSource::Script(script) => {
                    let Ok(script) = ScriptedSensor::new(&script) else {
                        return Ok(());
                    };
                    for t in [0.0, 1.0, 17.3, 1e6] {
                        if let Ok((p, q)) = script.pose_at(t) {
                            prop_assert!(
                                p.iter().chain(q.coords.iter()).all(|v| v.is_finite()),
                                "pose at {t}: {p:?} {q:?}"
                            );
                        }
                    }
                }
                // An airframe that checks stays finite under full-speed commands through the
                // gate.
                VehicleSource::Sim(sim) => {
                    if sim.validated().is_err() {
                        return Ok(());
                    }
                    let mut vehicle = sim.multirotor();
                    let fast = gate.max_speed_mps;
                    let mut gate = CommandGate::new(gate, 0);
                    for k in 0..50u64 {
                        let now = k * 5_000_000;
                        gate.offer(
                            &emtrack_msgs::VelocityCommand {
                                version: VERSION,
                                valid: u32::from(k % 7 != 0),
                                stamp_ns: now,
                                estimate_seq: k,
                                velocity: [fast, -fast, 0.5 * fast],
                                time_to_go_s: 1.0,
                            },
                            now,
                        );
                        let v = match gate.setpoint(now) {
                            Setpoint::Velocity(v) => Some(v),
                            Setpoint::Hold | Setpoint::Release => None,
                        };
                        vehicle.step(0.005, v, Some(k as f64));
                    }
                    prop_assert!(
                        vehicle.position.iter().all(|v| v.is_finite()),
                        "{:?}",
                        vehicle.position
                    );
                }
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
    fn every_process_has_a_base_that_builds_unchanged() {
        let names: Vec<&str> = bases().iter().map(|(n, _)| n.as_str()).collect();
        for expected in [
            "demo/estimator",
            "demo/planner",
            "demo/vehicle",
            "demo/detector",
            "demo/camera",
            "pursuit/vehicle",
        ] {
            assert!(names.contains(&expected), "{names:?}");
        }
        for (name, table) in bases() {
            let text = toml::to_string(table).unwrap();
            let parses = match name.rsplit('/').next().unwrap_or(name) {
                "estimator" => toml::from_str::<FusionConfig>(&text).is_ok(),
                "detector" => toml::from_str::<DetectorView>(&text).is_ok(),
                "camera" => toml::from_str::<CameraView>(&text).is_ok(),
                "planner" => toml::from_str::<PlannerView>(&text).is_ok(),
                "vehicle" => toml::from_str::<VehicleView>(&text).is_ok(),
                _ => true,
            };
            assert!(parses, "{name}: {text}");
            exercise(name, &text).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
    }
}
