//! The simulated camera's settings (the camera process's `[sim]` table): which scenario it
//! sees, where its pose comes from, how the image forms, and which faults it injects. A type of
//! the simulator's, not of the camera process's, so the closed-loop Monte Carlo and the fuzz
//! targets read the same table the camera does.

use serde::Deserialize;

use crate::image_scene::ImageScene;
use crate::render::ImageModel;
use crate::{EmitterPath, ScriptConfig};

/// Injected faults, to prove the consumers count and reject bad input. Bad poses are the pose
/// owner's to inject: the vehicle's `[faults]`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Faults {
    /// Every n-th frame gets a bad header (cycling wrong width, wrong stride, unknown pixel
    /// format); 0 never.
    pub bad_frame_every: u64,
}

/// Where the camera's pose comes from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseFrom {
    /// The scenario's scripted sensor path, aimed at the emitter ([`ScriptedSensor`]); the
    /// camera publishes it. A rig without a vehicle process (the bench, camera-only tests).
    #[default]
    Scenario,
    /// The vehicle process's pose (`<ns>/<sensor>/pose`), which the camera only reads.
    Vehicle,
}

/// Settings of the simulated source.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Scenario (circle, radial, approach, pursuit-3d): the sensor path with `pose =
    /// "scenario"`, and the scenario's emitter.
    pub scenario: String,
    /// Where the pose comes from.
    pub pose: PoseFrom,
    /// How the emitter moves (the scenario's emitter by default).
    pub emitter: EmitterPath,
    /// Frames per second.
    pub frame_rate_hz: f64,
    /// Poses per second (an integer multiple of the frame rate).
    pub pose_rate_hz: f64,
    /// Exposure, µs.
    pub exposure_us: u32,
    /// Image formation.
    pub image: ImageModel,
    /// Constant aim offset `[pan, tilt]`, degrees (`pose = "scenario"`).
    pub aim_offset_deg: [f64; 2],
    /// Amplitude of the pan/tilt oscillation, degrees (`pose = "scenario"`).
    pub pointing_jitter_deg: f64,
    /// Its frequency, Hz (`pose = "scenario"`).
    pub pointing_jitter_hz: f64,
    /// Seed of the image noise.
    pub seed: u64,
    /// Fault injection.
    pub faults: Faults,
    /// Lights beside the scenario's emitter: distractors, other emitters, glints, the sun,
    /// missed detections (none by default).
    pub scene: ImageScene,
}

impl Default for SimConfig {
    fn default() -> Self {
        let script = ScriptConfig::default();
        Self {
            scenario: script.scenario,
            pose: PoseFrom::Scenario,
            emitter: script.emitter,
            frame_rate_hz: 50.0,
            pose_rate_hz: 200.0,
            exposure_us: 5000,
            image: ImageModel::default(),
            aim_offset_deg: script.aim_offset_deg,
            pointing_jitter_deg: script.pointing_jitter_deg,
            pointing_jitter_hz: script.pointing_jitter_hz,
            seed: 1,
            faults: Faults::default(),
            scene: ImageScene::default(),
        }
    }
}

impl SimConfig {
    /// The scripted path and aim these settings describe (the vehicle's `[script]` table has
    /// the same fields).
    pub fn script(&self) -> ScriptConfig {
        ScriptConfig {
            scenario: self.scenario.clone(),
            emitter: self.emitter,
            aim_offset_deg: self.aim_offset_deg,
            pointing_jitter_deg: self.pointing_jitter_deg,
            pointing_jitter_hz: self.pointing_jitter_hz,
        }
    }
}
